"""The telemetry simulator as a real process: exact stamps, both halves, truth, clean exit."""

from __future__ import annotations

import yaml
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped

from satphase.core.scenarios import make_scenario
from satphase.io.messages import TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_TRUTH_ATTITUDE

import node_helpers as nh

START_NS = 1_767_225_600 * 10**9 + 123


def test_publishes_the_scenario_exactly_then_exits(tmp_path):
    domain = nh.new_domain_id()
    overrides = {'initial_angular_velocity': [2.0, 0.0, 4.0]}
    params = tmp_path / 'sim.yaml'
    params.write_text(yaml.safe_dump({'telemetry_simulator': {'ros__parameters': {
        'scenario': 'antenna_axis1', 'scenario_overrides': yaml.safe_dump(overrides),
        'rate': 30.0, 'duration': 2.0, 'speed': 0.0, 'start_stamp_ns': START_NS,
        'frame_id': 'bus', 'linger': 0.5}}}))
    graph = nh.Graph(domain)
    inertia = graph.subscribe(TOPIC_INERTIA, InertiaStamped)
    momentum = graph.subscribe(TOPIC_INTERNAL_MOMENTUM, Vector3Stamped)
    truth = graph.subscribe(TOPIC_TRUTH_ATTITUDE, QuaternionStamped)
    proc = nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.telemetry_simulator', '--ros-args',
                    '--params-file', str(params)], domain, tmp_path / 'sim.log')
    try:
        code = proc.wait(timeout=60)
    finally:
        proc.kill()
        graph.close()
    assert code == 0, proc.output()
    scenario = make_scenario('antenna_axis1', overrides)
    samples = scenario.sample(2.0, 30.0, START_NS)
    # Mass and centre of mass are 0: only the tensor is telemetry.
    assert [nh.read_inertia(m) for _, m in inertia] == [
        (s.stamp_ns, 'bus', 0.0, (0.0, 0.0, 0.0), s.inertia) for s in samples]
    assert [nh.read_vector3(m) for _, m in momentum] == [
        (s.stamp_ns, 'bus', s.internal_momentum) for s in samples]
    # Stamps are start + k / rate exactly, in integer ns.
    expected = [round(k * 1e9 / 30.0) for k in range(len(samples))]
    assert [s.stamp_ns - START_NS for s in samples] == expected
    expected_truth = scenario.truth([s.stamp_ns for s in samples])
    assert [nh.read_quaternion(m) for _, m in truth] == [
        (t.stamp_ns, 'inertial', t.attitude) for t in expected_truth]


def test_unknown_scenario_is_a_clear_error(tmp_path):
    domain = nh.new_domain_id()
    proc = nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.telemetry_simulator', '--ros-args',
                    '-p', 'scenario:=warp_drive'], domain, tmp_path / 'bad.log')
    code, out = proc.exit_and_output(timeout=30)
    assert code == 2, out
    assert 'warp_drive' in out and 'Traceback' not in out
