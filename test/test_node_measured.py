"""The measured-attitude check live: simulator and predictor as real processes.

The simulator publishes telemetry and a 4 Hz star tracker (1e-5 rad noise) made from its
truth; the predictor records itself. Checked live: per-loop phase residuals within 5 times
the noise level (consistent case), WARN on /satphase/loop_check and /diagnostics within two
loops of a boom stopping halfway (anomaly case); then the recording, replayed offline from
what it holds alone, gives the very same residuals and loop checks, bit for bit.
"""

from __future__ import annotations

import math

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped

from satphase.core.report import LEVEL_OK, LEVEL_WARN
from satphase.core.scenarios import make_scenario
from satphase.io.compare import compare_bags
from satphase.io.messages import (TOPIC_ATTITUDE_RESIDUAL, TOPIC_DIAGNOSTICS, TOPIC_LOOP_CHECK,
                                  TOPIC_MEASURED_ATTITUDE)
from satphase.io.reader import open_bag
from satphase.replay import replay_bag

import node_helpers as nh

SCENARIO = 'antenna_axis3'
# Ten times faster than the defaults (loops in ~2.5 s, the boom deploys around 6 s).
OVERRIDES = {'initial_angular_velocity': [2.0, 0.0, 4.0], 'deploy_center': 6.0,
             'deploy_width': 1.5}
START_NS = 1_767_225_600 * 10**9
DURATION = 14.0
MEASURED_RATE = 4.0
NOISE = 1e-5
#: The boom stops halfway: at the centre of its deployment.
STOP_TIME = 6.0


def _run(tmp_path, anomaly: bool):
    """Run simulator + predictor; (loop checks, residual messages, diagnostics, recording)."""
    domain = nh.new_domain_id()
    scenario = make_scenario(SCENARIO, OVERRIDES)
    record = tmp_path / 'live.mcap'
    proc = nh.predictor(domain, tmp_path / 'predictor.log', dict(
        scenario.estimator_parameters(), record_path=str(record), closure_gap_warn=0.5,
        diagnostics_period=0.2, stale_timeout=60.0,
        # the tracker's noise stated: the check is a test of significance (issue 22)
        measured_attitude_noise=NOISE))
    sim_params = tmp_path / 'sim.yaml'
    sim_params.write_text(yaml.safe_dump({'telemetry_simulator': {'ros__parameters': {
        'scenario': SCENARIO, 'scenario_overrides': yaml.safe_dump(OVERRIDES),
        'rate': 100.0, 'duration': DURATION, 'speed': 3.0, 'start_stamp_ns': START_NS,
        'publish_truth': False, 'wait_for_subscribers': 30.0, 'linger': 1.0,
        'measured_attitude_rate': MEASURED_RATE, 'measured_attitude_noise': NOISE,
        'measured_attitude_seed': 7, 'anomaly_stop_time': STOP_TIME if anomaly else -1.0}}}))
    graph = nh.Graph(domain)
    checks = graph.subscribe(TOPIC_LOOP_CHECK, DiagnosticArray, nh.reliable(100, True))
    residuals = graph.subscribe(TOPIC_ATTITUDE_RESIDUAL, Vector3Stamped)
    diagnostics = graph.subscribe(TOPIC_DIAGNOSTICS, DiagnosticArray, nh.reliable(100))
    expected = int(DURATION * MEASURED_RATE) + 1
    sim = None
    try:
        graph.wait_for_publishers(TOPIC_ATTITUDE_RESIDUAL, timeout=30)
        graph.wait_for_publishers(TOPIC_LOOP_CHECK, timeout=30)
        sim = nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.telemetry_simulator', '--ros-args',
                       '--params-file', str(sim_params)], domain, tmp_path / 'sim.log')
        code, out = sim.exit_and_output(timeout=120)
        assert code == 0, out
        graph.wait_for(lambda: len(residuals) >= expected, 30,
                       f'{expected} residuals (have {len(residuals)})')
        graph.wait_for(lambda: len(diagnostics) >= 2 and diagnostics[-1][0] > residuals[-1][0],
                       10, 'a /diagnostics after the last residual')
    finally:
        if sim is not None:
            sim.kill()
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()
    statuses = [status for _, msg in checks for status in nh.read_diagnostic_array(msg)[2]]
    diag = [nh.read_diagnostic_array(msg)[2][0] for _, msg in diagnostics]
    return statuses, residuals, diag, record


def _replay_matches(record, tmp_path):
    out = tmp_path / 'replay.mcap'
    result = replay_bag(record, out)              # parameters from the bag alone
    comparison = compare_bags(record, out)
    assert comparison.identical, comparison.describe()
    assert comparison.counts_live[TOPIC_ATTITUDE_RESIDUAL] == int(DURATION * MEASURED_RATE) + 1
    with open_bag(record) as reader:
        assert reader.message_counts[TOPIC_MEASURED_ATTITUDE] == int(DURATION * MEASURED_RATE) + 1
    return result


def test_consistent_star_tracker_live_and_replayed(tmp_path):
    statuses, residuals, diag, record = _run(tmp_path, anomaly=False)
    assert len(statuses) >= 4, statuses           # ~5 loops in 14 s, the first one included
    for level, name, _message, _hw, pairs in statuses:
        values = dict(pairs)
        assert name == 'satphase/loop_check' and level == LEVEL_OK, values
        # The bar: within 5 times the noise predicted from the measurement noise (README).
        limit = 5.0 * float(values['phase_noise_gain']) * NOISE
        assert abs(float(values['phase_residual'])) <= limit, values
        # stated noise, no telemetry noise: the combined sigma is the tracker's part alone
        assert float(values['phase_residual_sigma']) == \
            float(values['phase_noise_gain']) * NOISE, values
    angles = [sum(c * c for c in nh.read_vector3(m)[2]) ** 0.5 for _, m in residuals]
    # |n| of 3 independent N(0, sigma^2) components: above 10 sigma with probability ~1e-20.
    assert max(angles) < 10 * NOISE
    assert all(level == LEVEL_OK for level, *_ in diag), [d[2] for d in diag if d[0]]
    last = dict(diag[-1][4])
    # without a prediction covariance the residual's sigma is the tracker's sphere
    assert float(last['last_attitude_residual_sigma']) == NOISE
    assert math.isclose(float(last['max_attitude_residual_sigmas']), max(angles) / NOISE,
                        rel_tol=1e-12)
    assert float(last['residual_warn_sigmas']) == 5.0
    result = _replay_matches(record, tmp_path)
    checked = [loop for loop in result.loops if loop.phase_residual is not None]
    assert len(checked) == len(statuses)
    assert [repr(loop.phase_residual) for loop in checked] == \
        [dict(s[4])['phase_residual'] for s in statuses]
    assert result.measured['rejected'] == 0 and result.measured['phase_warnings'] == 0


def test_boom_stopping_halfway_warns_within_two_loops_live_and_replayed(tmp_path):
    statuses, _residuals, diag, record = _run(tmp_path, anomaly=True)
    stop_ns = START_NS + int(STOP_TIME * 1e9)
    after = [(level, dict(pairs)) for level, _n, _m, _h, pairs in statuses
             if int(dict(pairs)['end_ns']) > stop_ns]
    assert len(after) >= 2, statuses
    assert LEVEL_WARN in (after[0][0], after[1][0]), after[:2]
    before = [level for level, _n, _m, _h, pairs in statuses
              if int(dict(pairs)['end_ns']) <= stop_ns]
    assert before and all(level == LEVEL_OK for level in before)   # no false alarm before
    warned = [message for level, _name, message, _hw, _values in diag if level == LEVEL_WARN]
    assert any('phase residual' in m for m in warned), [d[2] for d in diag]
    result = _replay_matches(record, tmp_path)
    assert result.measured['phase_warnings'] >= 1
    assert result.measured['first_phase_warning_ns'] == int(after[0][1]['end_ns']) or \
        result.measured['first_phase_warning_ns'] == int(after[1][1]['end_ns'])
