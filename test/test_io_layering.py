"""Layering: satphase.core imports neither rclpy nor mcap; satphase.io, replay, cli need no
rclpy."""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _loaded_after_import(modules: list[str]) -> set[str]:
    code = ('import importlib, json, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            'print(json.dumps(sorted(sys.modules)))\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                       timeout=120, env={**os.environ, 'PYTHONPATH': str(ROOT)})
    assert r.returncode == 0, r.stderr
    return set(json.loads(r.stdout))


def _submodules(package: str) -> list[str]:
    path = ROOT / package.replace('.', '/')
    return [package] + [f'{package}.{m.name}' for m in pkgutil.iter_modules([str(path)])]


def _top(names: set[str]) -> set[str]:
    return {n.split('.')[0] for n in names}


def test_core_imports_neither_rclpy_nor_mcap() -> None:
    loaded = _top(_loaded_after_import(_submodules('satphase.core')))
    assert not loaded & {'rclpy', 'mcap', 'mcap_ros2', 'rosbags', 'rosidl_runtime_py'}


def test_io_replay_cli_import_no_rclpy() -> None:
    modules = _submodules('satphase.io') + ['satphase.replay', 'satphase.cli',
                                            'satphase.simulate']
    loaded = _top(_loaded_after_import(modules))
    assert 'rclpy' not in loaded and 'rosbags' not in loaded
    assert not any(n.startswith(('geometry_msgs', 'diagnostic_msgs', 'std_msgs'))
                   for n in loaded)
