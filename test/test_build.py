"""Set-up routes build the compiled kernel, or go on without it and say so.

* pip (the Makefile's route) with no working C compiler (``CC=/bin/false``): the build
  succeeds with a notice, and satphase then runs its Python kernel and says so;
* colcon (the ROS route) in a temporary workspace: it builds the extension, and the
  installed ``satphase replay`` runs the sample bag with it.

Both work on a copy of the package's files in a temporary directory.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from satphase.replay import replay_bag

ROOT = Path(__file__).resolve().parent.parent
SAMPLE_BAG = ROOT / 'bags' / 'antenna_axis3_60s.mcap'
#: What setup.py and colcon need of the package.
PACKAGE_FILES = ('setup.py', 'setup.cfg', 'package.xml', 'resource', 'satphase', 'config')
BIN = Path(sys.executable).parent


def _copy_package(dest: Path) -> Path:
    dest.mkdir(parents=True)
    for name in PACKAGE_FILES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns(
                '__pycache__', '*.so', '*.egg-info'))
        else:
            shutil.copy2(src, dest / name)
    return dest


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    env['PATH'] = f'{BIN}{os.pathsep}{env.get("PATH", "")}'
    env.update(extra)
    return env


@pytest.mark.slow
def test_pip_build_without_a_c_compiler_succeeds_with_the_python_kernel(tmp_path):
    package = _copy_package(tmp_path / 'satphase')
    build = subprocess.run(
        [sys.executable, '-m', 'pip', 'wheel', '--disable-pip-version-check', '--no-deps',
         '--no-build-isolation', '-v', '-w', str(tmp_path / 'dist'), '.'],
        cwd=package, env=_env(CC='/bin/false'), capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    assert 'NOTICE: the compiled kernel (satphase.core._rkmk) was not built' in \
        build.stdout + build.stderr
    wheels = list((tmp_path / 'dist').glob('satphase-*.whl'))
    assert len(wheels) == 1
    names = zipfile.ZipFile(wheels[0]).namelist()
    assert 'satphase/core/kernel.py' in names
    assert not [n for n in names if n.endswith('.so')]
    # Installed like that (no extension), satphase says it runs the Python kernel.
    version = subprocess.run([sys.executable, '-m', 'satphase.cli', '--version'],
                             cwd=package, env=_env(PYTHONPATH=str(package)),
                             capture_output=True, text=True, timeout=120)
    assert version.returncode == 0, version.stderr
    assert 'kernel: python (the C extension satphase.core._rkmk is not built' in version.stdout
    assert 'using the Python kernel' in version.stderr


@pytest.mark.slow
def test_colcon_builds_the_extension_and_the_installed_replay_uses_it(tmp_path):
    colcon = BIN / 'colcon'
    if not colcon.exists():
        pytest.skip(f'colcon is not installed next to {sys.executable} '
                    '(pip install -r requirements-test.txt)')
    compiler = shutil.which(os.environ.get('CC', 'cc'))
    workspace = tmp_path / 'ws'
    _copy_package(workspace / 'src' / 'satphase')
    build = subprocess.run([str(colcon), 'build', '--base-paths', 'src'], cwd=workspace,
                           env=_env(), capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    install = workspace / 'install' / 'satphase'
    site = install / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' / \
        'site-packages'
    built = list((site / 'satphase' / 'core').glob('_rkmk*.so'))
    assert bool(built) == bool(compiler), (built, compiler)
    summary = tmp_path / 'summary.json'
    replay = subprocess.run(
        [str(install / 'lib' / 'satphase' / 'satphase'), 'replay', str(SAMPLE_BAG),
         '-o', str(tmp_path / 'out.mcap'), '--summary', str(summary)],
        cwd=tmp_path, env=_env(PYTHONPATH=str(site)), capture_output=True, text=True,
        timeout=600)
    assert replay.returncode == 0, replay.stderr
    result = json.loads(summary.read_text())
    assert result['kernel'] == ('compiled' if compiler else 'python')
    assert result['samples'] > 100 and result['loops'] and result['rejected'] == 0
    # The colcon-built kernel gives the Python reference's loops, bit for bit.
    reference = replay_bag(SAMPLE_BAG, tmp_path / 'reference.mcap', {'kernel': 'python'})
    assert json.loads(json.dumps(reference.summary()['loops'])) == result['loops']
    # The installed package ran, not the source tree.
    where = subprocess.run([sys.executable, '-c', 'import satphase; print(satphase.__file__)'],
                           cwd=tmp_path, env=_env(PYTHONPATH=str(site)),
                           capture_output=True, text=True, timeout=60)
    assert where.stdout.strip().startswith(str(site)), where.stdout
