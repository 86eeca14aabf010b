"""The satphase command, run as a subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from satphase.core.kernel import active_kernel
from satphase.io import messages as M
from satphase.io.metadata import bag_parameters
from satphase.io.reader import open_bag
from satphase.io.writer import BagWriter

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / 'bags' / 'antenna_axis3_60s.mcap'


def satphase(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'satphase.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd,
                          env={**os.environ, 'PYTHONPATH': str(ROOT)})


def test_help_and_usage_errors() -> None:
    r = satphase('--help')
    assert r.returncode == 0
    for command in ('simulate', 'replay', 'recover', 'info', 'record', 'demo'):
        assert command in r.stdout
    r = satphase()
    assert r.returncode == 2
    r = satphase('replay', str(SAMPLE))   # missing -o
    assert r.returncode == 2 and '-o' in r.stderr


@pytest.mark.slow
def test_simulate_replay_info_recover(tmp_path: Path) -> None:
    bag = tmp_path / 'sim.mcap'
    r = satphase('simulate', 'rotor', '-o', bag, '--duration', '15', '--rate', '10')
    assert r.returncode == 0, r.stderr
    reader = open_bag(bag)
    assert reader.topics == {M.TOPIC_INERTIA: M.TYPE_INERTIA_STAMPED,
                             M.TOPIC_INTERNAL_MOMENTUM: M.TYPE_VECTOR3_STAMPED,
                             M.TOPIC_TRUTH_ATTITUDE: M.TYPE_QUATERNION_STAMPED}
    assert reader.message_counts == {t: 151 for t in reader.topics}
    params = bag_parameters(reader)
    assert params['scenario'] == 'rotor' and params['rate'] == 10.0
    assert params['duration'] == 15.0 and len(params['initial_attitude']) == 4
    first = next(reader.messages([M.TOPIC_INERTIA]))
    assert first.log_time_ns == 1_767_225_600 * 10**9
    assert M.decode_inertia_stamped(first.data)[1] == 'body'

    out = tmp_path / 'out.mcap'
    summary = tmp_path / 'summary.json'
    r = satphase('replay', bag, '-o', out, '--summary', summary)
    assert r.returncode == 0, r.stderr
    assert 'samples accepted: 151' in r.stdout
    doc = json.loads(summary.read_text())
    assert doc['samples'] == 151 and doc['rejected'] == 0 and doc['rejections'] == {}
    assert doc['input'] == str(bag) and doc['damage'] is None
    assert isinstance(doc['loops'], list)
    for loop in doc['loops']:
        assert {'theta_m', 'theta_integrated', 'formula_residual'} <= set(loop)
    assert open_bag(out).message_counts[M.TOPIC_ATTITUDE] == 151

    r = satphase('info', out)
    assert r.returncode == 0, r.stderr
    assert '/satphase/attitude' in r.stdout and 'geometry_msgs/msg/QuaternionStamped' in r.stdout
    assert 'damage:   none' in r.stdout and 'scenario' in r.stdout

    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(out.read_bytes()[:-100])
    r = satphase('info', cut)
    assert r.returncode == 0 and 'truncated' in r.stdout
    fixed = tmp_path / 'fixed.mcap'
    r = satphase('recover', cut, '-o', fixed)
    assert r.returncode == 0, r.stderr
    assert 'saved' in r.stdout and 'truncated' in r.stdout
    assert open_bag(fixed).damage is None


def test_replay_parameters_from_file_and_overrides(tmp_path: Path) -> None:
    params = tmp_path / 'params.yaml'
    params.write_text('/**:\n  ros__parameters:\n    integrator: dopri5\n    qos_depth: 10\n')
    out = tmp_path / 'out.mcap'
    r = satphase('replay', SAMPLE, '-o', out, '--params', params,
                 '-p', 'inertial_frame_id:=eci', '-p', 'interpolation_order:=4')
    assert r.returncode == 0, r.stderr
    used = bag_parameters(open_bag(out))
    assert used['integrator'] == 'dopri5' and used['interpolation_order'] == 4
    att = next(open_bag(out).messages([M.TOPIC_ATTITUDE]))
    assert M.decode_quaternion_stamped(att.data)[1] == 'eci'


@pytest.mark.slow
def test_error_invalid_parameter(tmp_path: Path) -> None:
    r = satphase('replay', SAMPLE, '-o', tmp_path / 'o.mcap', '-p', 'integrator:=euler')
    assert r.returncode == 1
    assert r.stderr.startswith('error: ') and "'integrator'" in r.stderr
    assert 'Traceback' not in r.stderr
    # An unknown -p name is a usage error (issue 19): exit 2.
    r = satphase('replay', SAMPLE, '-o', tmp_path / 'o.mcap', '-p', 'no_such_thing:=1')
    assert r.returncode == 2 and 'no_such_thing' in r.stderr
    r = satphase('replay', SAMPLE, '-o', tmp_path / 'o.mcap', '-p', 'broken')
    assert r.returncode == 1 and 'name:=value' in r.stderr
    assert not (tmp_path / 'o.mcap').exists()


def test_error_missing_topics(tmp_path: Path) -> None:
    bag = tmp_path / 'other.mcap'
    with BagWriter(bag) as w:
        w.add_topic('/odom/attitude', M.TYPE_QUATERNION_STAMPED)
        w.add_topic('/chatter', M.TYPE_VECTOR3_STAMPED)
    r = satphase('replay', bag, '-o', tmp_path / 'o.mcap')
    assert r.returncode == 1
    assert r.stderr.startswith('error: ')
    assert '/odom/attitude' in r.stderr and '/chatter' in r.stderr
    assert 'Traceback' not in r.stderr


@pytest.mark.slow
def test_error_refuses_overwrite(tmp_path: Path) -> None:
    out = tmp_path / 'exists.mcap'
    out.write_bytes(b'keep')
    for args in (('replay', SAMPLE, '-o', out), ('recover', SAMPLE, '-o', out),
                 ('simulate', 'rigid', '-o', out, '--duration', '1')):
        r = satphase(*args)
        assert r.returncode == 1, args
        assert 'exists' in r.stderr and r.stderr.startswith('error: ')
    assert out.read_bytes() == b'keep'
    r = satphase('simulate', 'rigid', '-o', out, '--duration', '1', '--overwrite')
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_error_bad_inputs(tmp_path: Path) -> None:
    r = satphase('info', tmp_path / 'nothing.mcap')
    assert r.returncode == 1 and 'does not exist' in r.stderr
    (tmp_path / 'text.mcap').write_text('not a bag')
    r = satphase('replay', tmp_path / 'text.mcap', '-o', tmp_path / 'o.mcap')
    assert r.returncode == 1 and 'not an MCAP' in r.stderr
    r = satphase('simulate', 'no_such_scenario', '-o', tmp_path / 's.mcap')
    assert r.returncode == 1 and 'no_such_scenario' in r.stderr
    r = satphase('simulate', 'rigid', '-o', tmp_path / 's.mcap', '-p', 'bogus_setting:=1')
    assert r.returncode == 1 and 'bogus_setting' in r.stderr
    r = satphase('simulate', 'rigid', '-o', tmp_path / 's.mcap', '--rate', '0')
    assert r.returncode == 1 and 'rate' in r.stderr


def test_console_script_installed() -> None:
    script = Path(sys.executable).parent / 'satphase'
    if not script.exists():
        pytest.skip('console script not installed in this environment')
    r = subprocess.run([str(script), '--version'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and 'satphase' in r.stdout
    # The kernel that runs by default, as the one place that decides says.
    assert f'kernel: {active_kernel()}' in r.stdout


def test_node_commands_fail_cleanly_without_nodes(tmp_path: Path) -> None:
    """record/demo import their node module lazily; if it cannot load: 'error: ...', 1."""
    shim = tmp_path / 'shim'
    shim.mkdir()
    (shim / 'sitecustomize.py').write_text(
        'import sys\n'
        'class _Block:\n'
        '    def find_spec(self, name, path=None, target=None):\n'
        "        if name in ('satphase.nodes.recorder', 'satphase.nodes.demo'):\n"
        "            raise ImportError('blocked for the test')\n"
        'sys.meta_path.insert(0, _Block())\n')
    env = {**os.environ, 'PYTHONPATH': f'{shim}{os.pathsep}{ROOT}'}
    for command in ('record', 'demo'):
        r = subprocess.run([sys.executable, '-m', 'satphase.cli', command], capture_output=True,
                           text=True, timeout=60, env=env)
        assert r.returncode == 1, r.stderr
        assert r.stderr.startswith('error: ') and command in r.stderr
    # simulate still works in the same environment
    r = subprocess.run([sys.executable, '-m', 'satphase.cli', 'simulate', 'rigid', '-o',
                        str(tmp_path / 'x.mcap'), '--duration', '1'], capture_output=True,
                       text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_issue_recipe_crossing_reports_an_event_every_60_s(tmp_path: Path) -> None:
    # The command of issue 8: before open arcs it reported 0 loops in 200 s.
    bag = tmp_path / 'c.mcap'
    r = satphase('simulate', 'antenna_axis3', '-o', bag, '--duration', '200', '--rate', '10',
                 '-p', 'i3_end:=2.99', '-p', 'deploy_width:=0.5', '-p', 'deploy_center:=16',
                 '-p', 'initial_angular_velocity:=[0.45,0.0,0.357]')
    assert r.returncode == 0, r.stderr
    summary = tmp_path / 'c.json'
    r = satphase('replay', bag, '-o', tmp_path / 'out.mcap', '--summary', summary)
    assert r.returncode == 0, r.stderr
    assert 'open arcs: 1' in r.stdout and 'open_arc separatrix_crossed' in r.stdout
    assert 'open arc 0: separatrix energy 0.2497' in r.stdout and 'crossed at 16.0' in r.stdout
    loops = json.loads(summary.read_text())['loops']
    start = loops[0]['start_ns']
    ends = [start] + [lp['end_ns'] for lp in loops] + [start + 200 * 10**9]
    assert max(b - a for a, b in zip(ends, ends[1:])) <= 60 * 10**9
    assert loops[0]['kind'] == 'open_arc' and loops[0]['regime'] == 'separatrix_crossed'
    assert loops[0]['separatrix_crossing_ns'] is not None
    assert all(lp['kind'] == 'loop' and abs(lp['formula_residual']) <= 1e-8
               for lp in loops[1:]) and len(loops) >= 5
