"""The nodes as a user runs them by hand: a misspelled parameter stops them with its name,
SIGTERM and SIGINT stop them cleanly (recordings finalised), and the simulator waits for
every subscriber it is told to, so a recorder and the predictor see the same first sample."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
from geometry_msgs.msg import QuaternionStamped

from satphase.io.messages import TOPIC_ATTITUDE, TOPIC_INERTIA, decode_inertia_stamped
from satphase.io.reader import open_bag

import node_helpers as nh

START_NS = 1_767_225_600 * 10**9
SIMULATOR = [nh.PYTHON, '-m', 'satphase.nodes.telemetry_simulator', '--ros-args']
PREDICTOR = [nh.PYTHON, '-m', 'satphase.nodes.attitude_predictor', '--ros-args']


def _args(params: dict[str, object]) -> list[str]:
    out: list[str] = []
    for name, value in params.items():
        out += ['-p', f'{name}:={nh.ros_value(value)}']
    return out


def _simulator(domain: int, log: Path, **params: object) -> nh.Proc:
    return nh.Proc(SIMULATOR + _args(params), domain, log)


def _recorder(domain: int, log: Path, out: Path) -> nh.Proc:
    return nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.recorder', '-o', str(out), '--poll', '0.2'],
                   domain, log)


def _inertia_stamps(path: Path) -> list[int]:
    with open_bag(path) as reader:
        assert reader.damage is None, reader.damage
        return [decode_inertia_stamped(m.data)[0] for m in reader.messages()
                if m.topic == TOPIC_INERTIA]


def _finalised(path: Path) -> int:
    """Messages counted by the MCAP summary (the file was closed properly: summary, index)."""
    from mcap.reader import make_reader

    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None, f'{path}: no summary'
    assert summary.chunk_indexes, f'{path}: no chunk index'
    return summary.statistics.message_count


@pytest.mark.parametrize('node, how, bad, closest', [
    ('predictor', '-p', 'integration_tolerence', 'integration_tolerance'),
    ('predictor', '--params-file', 'closure_gap_wran', 'closure_gap_warn'),
    ('simulator', '-p', 'sceanrio', 'scenario'),
    # The example of the shipped file unquoted: a mapping, which rcl reads as nested names.
    ('simulator', '--params-file', 'scenario_overrides.deploy_center', 'scenario_overrides'),
])
def test_misspelled_parameter_stops_the_node_with_its_name(tmp_path, node, how, bad, closest):
    domain = nh.new_domain_id()
    argv = list(PREDICTOR if node == 'predictor' else SIMULATOR)
    # rclpy's own names and the shipped file are accepted next to the misspelled one.
    config = nh.ROOT / 'config' / ('attitude_predictor.yaml' if node == 'predictor'
                                   else 'telemetry_simulator.yaml')
    argv += ['--params-file', str(config), '-p', 'use_sim_time:=false']
    if how == '-p':
        argv += ['-p', f'{bad}:=1']
    else:
        extra = tmp_path / 'extra.yaml'
        nested = bad.split('.')    # 'a.b' written as the mapping a: {b: 0.5}
        value = '0.5' if len(nested) == 1 else f'{{{nested[1]}: 0.5}}'
        extra.write_text(f'/**:\n  ros__parameters:\n    {nested[0]}: {value}\n')
        argv += ['--params-file', str(extra)]
    code, out = nh.Proc(argv, domain, tmp_path / 'node.log').exit_and_output(timeout=30)
    assert code == 2, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1, out
    assert f"parameter '{bad}'" in lines[0] and f"did you mean '{closest}'?" in lines[0], out
    assert 'Traceback' not in out


@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_every_node_cleanly_and_finalises_the_recordings(tmp_path, signum):
    domain = nh.new_domain_id()
    own, recorded = tmp_path / 'predictor.mcap', tmp_path / 'recorder.mcap'
    graph = nh.Graph(domain)
    attitudes = graph.subscribe(TOPIC_ATTITUDE, QuaternionStamped)
    procs = {
        'predictor': nh.predictor(domain, tmp_path / 'predictor.log',
                                  {'record_path': str(own), 'use_sim_time': False}),
        'recorder': _recorder(domain, tmp_path / 'recorder.log', recorded),
        'simulator': _simulator(domain, tmp_path / 'simulator.log', rate=50.0, duration=60.0,
                                speed=1.0, start_stamp_ns=START_NS, min_subscribers=2,
                                wait_for_subscribers=30.0),
    }
    codes = {}
    try:
        # Mid-stream: the predictor publishing, every node busy.
        graph.wait_for(lambda: len(attitudes) >= 25, 45, 'attitudes from the predictor')
        for proc in procs.values():
            proc.popen.send_signal(signum)
        codes = {name: proc.wait(timeout=20) for name, proc in procs.items()}
    finally:
        for proc in procs.values():
            proc.kill()
        graph.close()
    outputs = {name: proc.output() for name, proc in procs.items()}
    for name, out in outputs.items():
        assert codes[name] == 0, (name, out)
        assert 'Traceback' not in out and 'Error' not in out and 'failed' not in out, (name, out)
    assert _finalised(own) > 0 and _finalised(recorded) > 0
    assert _inertia_stamps(own)[0] == START_NS


def test_simulator_waits_for_the_recorder_started_after_it(tmp_path):
    """By hand: simulator and predictor first, ``satphase record`` a few seconds later;
    with ``min_subscribers: 2`` the simulator waits, and both see every sample."""
    domain = nh.new_domain_id()
    own, recorded = tmp_path / 'predictor.mcap', tmp_path / 'recorder.mcap'
    predictor = nh.predictor(domain, tmp_path / 'predictor.log', {'record_path': str(own)})
    simulator = _simulator(domain, tmp_path / 'simulator.log', rate=50.0, duration=1.0,
                           speed=0.0, start_stamp_ns=START_NS, min_subscribers=2,
                           wait_for_subscribers=60.0, linger=2.0)
    recorder = None
    try:
        time.sleep(3.0)
        assert simulator.returncode is None, simulator.output()
        recorder = _recorder(domain, tmp_path / 'recorder.log', recorded)
        assert simulator.wait(timeout=60) == 0, simulator.output()
        time.sleep(1.0)
        assert recorder.stop() == 0, recorder.output()
        assert predictor.stop() == 0, predictor.output()
    finally:
        for proc in (predictor, simulator, recorder):
            if proc is not None:
                proc.kill()
    expected = [START_NS + k * 20_000_000 for k in range(51)]
    assert _inertia_stamps(recorded) == expected
    assert _inertia_stamps(own) == expected
    assert 'waiting up to 60 s for 2 subscriber(s)' in simulator.output()
