"""The measured-attitude check (satphase.core.measured) through the pipeline and the replay.

Reference: the scenario's truth (scipy DOP853, rtol = atol = 2.5e-14: ~2e-11 rad over 600 s),
so a noise-free "star tracker" is the truth itself and every residual measures the
prediction's own error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from satphase.core.measured import MeasuredAttitudeCheck, PredictionHistory, predict_in_step
from satphase.core.pipeline import TelemetryPipeline
from satphase.core.report import LEVEL_OK, LEVEL_WARN
from satphase.core.rotation import quat_from_rotvec, quat_multiply, quat_normalize
from satphase.core.scenarios import (SIMULATION_EPOCH_NS, StoppedDeformation, make_scenario,
                                     measured_attitudes)
from satphase.core.types import (REASON_FRAME_MISMATCH, REASON_INTEGRATION_FAILED,
                                 REASON_MALFORMED, REASON_NON_FINITE, REASON_NOT_COVERED,
                                 REASON_NOT_UNIT, REASON_OUT_OF_ORDER, TelemetrySample)
from satphase.io import messages as M
from satphase.io.reader import open_bag
from satphase.io.telemetry import feed_message
from satphase.replay import replay_bag, replay_telemetry
from satphase.simulate import simulate_bag

from core_helpers import attitude_error

EPOCH = SIMULATION_EPOCH_NS
SCENARIO = make_scenario('antenna_axis3')
DURATION = 200.0
RATE = 20.0
MEASURED_RATE = 4.0
NOISE = 1e-5
PARAMS = dict(SCENARIO.estimator_parameters(), closure_gap_warn=1.0)


@pytest.fixture(scope='module')
def samples() -> list[TelemetrySample]:
    return SCENARIO.sample(DURATION, RATE, EPOCH)


@pytest.fixture(scope='module')
def truth_4hz() -> list[tuple[int, tuple[float, float, float, float]]]:
    """A noise-free 4 Hz star tracker: the truth itself (about 3 s to integrate)."""
    return measured_attitudes(SCENARIO, EPOCH, DURATION, MEASURED_RATE)


def _halves(samples, measurements, delay_ns: int = 0):
    """Telemetry halves with each measurement placed after the last sample stamped at or
    before its stamp + ``delay_ns`` (0: as the simulator publishes them)."""
    out = []
    pending = list(measurements)
    for sample in samples:
        out.append((M.TOPIC_INERTIA, sample.stamp_ns, 'body', sample.inertia))
        out.append((M.TOPIC_INTERNAL_MOMENTUM, sample.stamp_ns, 'body',
                    sample.internal_momentum))
        while pending and pending[0][0] + delay_ns <= sample.stamp_ns:
            stamp, q = pending.pop(0)
            out.append((M.TOPIC_MEASURED_ATTITUDE, stamp, 'inertial', q))
    out += [(M.TOPIC_MEASURED_ATTITUDE, stamp, 'inertial', q) for stamp, q in pending]
    return out


def _noisy(measurements, noise: float, seed: int, bias=(0.0, 0.0, 0.0)):
    """R exp(b) exp(n): the simulator's noise model, drawn here for many seeds at the cost of
    one truth."""
    draws = np.random.default_rng(seed).normal(0.0, noise, size=(len(measurements), 3))
    offset = quat_from_rotvec(tuple(bias))
    return [(stamp, quat_normalize(quat_multiply(quat_multiply(q, offset),
                                                 quat_from_rotvec(tuple(map(float, d))))))
            for (stamp, q), d in zip(measurements, draws)]


def _key(outcome):
    return ([(r.stamp_ns, r.rotation_vector, f) for r, f in outcome.residuals],
            [repr(c) for c in outcome.loop_checks])


# ---------------------------------------------------------------------- dense output


def test_residual_uses_the_dense_output_not_the_nearest_sample(samples):
    # Stamps between the telemetry samples (13 ms after each 250 ms tick).
    duration = 60.0
    stamps = [EPOCH + k * 250_000_000 + 13_000_000 for k in range(int(duration * 4))]
    truth = SCENARIO.truth([EPOCH] + stamps)[1:]
    tracker = [(s.stamp_ns, s.attitude) for s in truth]
    telemetry = [s for s in samples if s.stamp_ns <= EPOCH + int(duration * 1e9)]
    outcome = replay_telemetry(_halves(telemetry, tracker), PARAMS)
    assert len(outcome.residuals) == len(tracker)
    # The estimator's own error against the truth is ~1e-11 rad over 60 s and the re-step
    # of a substep adds at most its local error (integration_tolerance 1e-12 rad).
    assert max(r.angle for r, _ in outcome.residuals) < 1e-9
    # The nearest sample is 13 ms away: |omega| ~ 0.45 rad/s turns the body ~6e-3 rad.
    nearest = {s.stamp_ns: s.attitude for s, _ in outcome.states}
    worst = max(attitude_error(nearest[stamp - 13_000_000], q) for stamp, q in tracker[:-1])
    assert worst > 1e-3


def test_predict_in_step_reproduces_the_committed_state():
    pipe = TelemetryPipeline(PARAMS)
    telemetry = SCENARIO.sample(20.0, RATE, EPOCH)
    states = {}
    history = []
    for sample in telemetry:
        result = pipe.estimator.feed(sample)
        history += result.substeps
        states.update({s.stamp_ns: s for s in result.states})
    for step in history[5:200]:
        end_ns = EPOCH + round(step[1] * 1e9)
        if end_ns not in states:
            continue                          # a substep ending between two samples
        attitude, momentum = predict_in_step(step, end_ns)
        # Re-stepping the whole substep: round-off of the repeated arithmetic only.
        assert attitude_error(attitude, states[end_ns].attitude) < 1e-14
        assert max(abs(a - b) for a, b in zip(momentum, states[end_ns].body_momentum)) < 1e-13


# ---------------------------------------------------------------------- per-loop phase


def test_noise_free_tracker_gives_the_integrated_phase(samples, truth_4hz):
    outcome = replay_telemetry(_halves(samples, truth_4hz), PARAMS)
    assert len(outcome.loops) >= 8
    assert len(outcome.loop_checks) == len(outcome.loops)       # the first loop too
    assert outcome.measured['loops_unchecked'] == 0 and outcome.measured['rejected'] == 0
    for loop in outcome.loops:
        assert loop.theta_measured is not None and loop.phase_residual is not None
        # The loop's ends are rounded to integer ns (<= 0.5 ns): the phase moves ~0.5 rad/s
        # at each end, 2.5e-10 rad; the residuals between measurements are ~1e-11.
        assert abs(loop.phase_residual) < 1e-9, loop
        assert 1.0 <= loop.phase_noise_gain <= math.sqrt(2.0) + 1e-12


def test_phase_residual_noise_matches_the_derived_level(samples, truth_4hz):
    """phase_residual / (phase_noise_gain * sigma) is a standard normal (README derivation):
    12 noise draws x 9 loops."""
    pipe = TelemetryPipeline(PARAMS)
    batches = []
    for sample in samples:
        result = pipe.estimator.feed(sample)
        batches.append((sample.stamp_ns, result.substeps, result.loops))
    z = []
    for seed in range(1, 13):
        check = MeasuredAttitudeCheck(5.0, 1.0, 1.0)
        tracker = _noisy(truth_4hz, NOISE, seed)
        k = 0
        for stamp_ns, substeps, loops in batches:
            checks = check.add_prediction(substeps, loops).checks
            while k < len(tracker) and tracker[k][0] <= stamp_ns:
                checks += check.add_measurement(*tracker[k], '', 'inertial').checks
                k += 1
            z += [c.phase_residual / (c.phase_noise_gain * NOISE) for c in checks]
    assert len(z) >= 100
    # The standard deviation of 100+ standard normals is within 25 % of 1 with probability
    # 1 - 1e-6; the mean within 0.5 (5 sigma of the mean).
    assert 0.75 < float(np.std(z)) < 1.25, np.std(z)
    assert abs(float(np.mean(z))) < 0.5
    assert max(abs(v) for v in z) < 5.0       # the bar itself, on every loop of every draw


def test_a_constant_bias_shows_in_the_residuals_not_in_the_phase(samples, truth_4hz):
    bias = (1e-3, -2e-3, 5e-4)
    outcome = replay_telemetry(_halves(samples, _noisy(truth_4hz, 0.0, 1, bias)), PARAMS)
    size = math.sqrt(sum(b * b for b in bias))
    for residual, _frame in outcome.residuals:
        assert max(abs(a - b) for a, b in zip(residual.rotation_vector, bias)) < 1e-9
        assert abs(residual.angle - size) < 1e-9
    gap = max(loop.closure_gap for loop in outcome.loops)
    for loop in outcome.loop_checks:
        # exp(b) G^-1 exp(-b) differs from G^-1 by a rotation of at most |b| * gap.
        assert abs(loop.phase_residual) <= size * gap + 1e-9, (loop.phase_residual, gap)


# ---------------------------------------------------------------------- determinism


def test_results_do_not_depend_on_arrival_order(samples, truth_4hz):
    tracker = _noisy(truth_4hz, NOISE, 3)
    window = samples[:1200]                             # 60 s
    prompt = replay_telemetry(_halves(window, tracker), PARAMS)
    late = replay_telemetry(_halves(window, tracker, delay_ns=2 * 10**9), PARAMS)
    early = replay_telemetry(
        [(M.TOPIC_MEASURED_ATTITUDE, s, 'inertial', q) for s, q in tracker]
        + _halves(window, []), PARAMS)
    assert prompt.residuals and prompt.loop_checks
    assert _key(prompt) == _key(late) == _key(early)
    # Only the measurements after the last sample are left unevaluated.
    last = window[-1].stamp_ns
    assert prompt.measured['rejections'] == {
        REASON_NOT_COVERED: sum(1 for s, _ in tracker if s > last)}


def test_bad_measurements_are_rejected_and_change_nothing(samples, truth_4hz):
    window = samples[:800]                              # 40 s
    tracker = _noisy(truth_4hz, NOISE, 5)[:150]
    clean = replay_telemetry(_halves(window, tracker), PARAMS)
    x, y, z, w = tracker[10][1]
    bad = [
        (tracker[10][0] + 1, (math.nan, y, z, w), 'inertial', REASON_NON_FINITE),
        (tracker[10][0] + 2, (1.01 * x, 1.01 * y, 1.01 * z, 1.01 * w), 'inertial',
         REASON_NOT_UNIT),
        (tracker[10][0], (x, y, z, w), 'inertial', REASON_OUT_OF_ORDER),   # a repeat
        (tracker[10][0] + 3, (x, y, z, w), 'J2000', REASON_FRAME_MISMATCH),
    ]
    halves = _halves(window, tracker)
    at = next(i for i, h in enumerate(halves) if h[0] == M.TOPIC_MEASURED_ATTITUDE
              and h[1] == tracker[10][0]) + 1
    halves[at:at] = [(M.TOPIC_MEASURED_ATTITUDE, s, f, q) for s, q, f, _ in bad]
    # Before the first sample, and 10 s late (the history keeps 5 s): not covered.
    halves.insert(0, (M.TOPIC_MEASURED_ATTITUDE, EPOCH - 10**9, 'inertial', tracker[0][1]))
    dirty = replay_telemetry(halves, PARAMS)
    expected = {reason: 1 for *_, reason in bad}
    expected[REASON_NOT_COVERED] = 1 + clean.measured['rejections'].get(REASON_NOT_COVERED, 0)
    assert dirty.measured['rejections'] == expected
    assert _key(dirty) == _key(clean)
    assert dirty.states == clean.states and dirty.loops == clean.loops

    pipe = TelemetryPipeline(PARAMS)
    for sample in window[:300]:
        pipe.add_inertia(sample.stamp_ns, sample.inertia, 'body')
        pipe.add_internal_momentum(sample.stamp_ns, sample.internal_momentum, 'body')
    old = pipe.add_measured_attitude(window[50].stamp_ns, tracker[0][1], 'inertial')
    assert [r.reason for r in old.rejections] == [REASON_NOT_COVERED]
    broken = feed_message(pipe, M.TOPIC_MEASURED_ATTITUDE, b'\x00\x01\x00\x00\x01')
    assert [r.reason for r in broken.rejections] == [REASON_MALFORMED]
    assert pipe.measured.rejections == {REASON_NOT_COVERED: 1, REASON_MALFORMED: 1}
    assert pipe.rejections == {}              # telemetry counters untouched


def test_a_rolled_back_interval_leaves_no_prediction_behind(samples, truth_4hz):
    params = dict(PARAMS, max_substeps=20)
    window = samples[:400]
    tracker = _noisy(truth_4hz, NOISE, 9)[:80]
    far = TelemetrySample(window[0].stamp_ns + 60 * 10**9, window[100].inertia,
                          window[100].internal_momentum)   # a 50 s gap: hundreds of substeps
    clean = _halves(window, tracker)
    at = next(i for i, h in enumerate(clean) if h[1] > window[100].stamp_ns)
    dirty = clean[:at] + [(M.TOPIC_INERTIA, far.stamp_ns, 'body', far.inertia),
                          (M.TOPIC_INTERNAL_MOMENTUM, far.stamp_ns, 'body',
                           far.internal_momentum)] + clean[at:]
    a, b = replay_telemetry(clean, params), replay_telemetry(dirty, params)
    assert b.rejections == {REASON_INTEGRATION_FAILED: 1}
    assert _key(a) == _key(b) and a.residuals


# ---------------------------------------------------------------------- the bars, replayed


def _simulated(tmp_path, name: str, **measured):
    bag = tmp_path / f'{name}.mcap'
    simulate_bag('antenna_axis3', bag, duration=DURATION, rate=RATE, overrides={
        'measured_attitude_rate': MEASURED_RATE, 'measured_attitude_noise': NOISE,
        **measured})
    out = tmp_path / f'{name}_out.mcap'
    result = replay_bag(bag, out, {'closure_gap_warn': 1.0})
    with open_bag(out) as reader:
        checks = [(m.log_time_ns, M.decode_loop_check(m.data)[0])
                  for m in reader.messages([M.TOPIC_LOOP_CHECK])]
        residuals = reader.message_counts[M.TOPIC_ATTITUDE_RESIDUAL]
    return result, checks, residuals


def test_consistent_tracker_replayed_stays_within_five_times_the_noise(tmp_path):
    result, checks, residuals = _simulated(tmp_path, 'consistent')
    assert residuals == int(DURATION * MEASURED_RATE) + 1
    assert len(checks) == len(result.loops) >= 8
    for loop in result.loops:
        assert abs(loop.phase_residual) <= 5.0 * loop.phase_noise_gain * NOISE, loop
    assert all(check['level'] == LEVEL_OK for _, check in checks)
    summary = result.summary()['measured_attitude']
    assert summary['phase_warnings'] == 0 and summary['residuals_above_warn'] == 0
    assert summary['max_residual'] < 10 * NOISE


def test_boom_stopping_halfway_replayed_warns_within_two_loops(tmp_path):
    stop = 60.0                       # the deployment's centre: the boom stops halfway
    result, checks, _ = _simulated(tmp_path, 'anomaly', anomaly_stop_time=stop)
    stop_ns = EPOCH + int(stop * 1e9)
    before = [c for _, c in checks if c['end_ns'] <= stop_ns]
    after = [c for _, c in checks if c['end_ns'] > stop_ns]
    assert before and all(c['level'] == LEVEL_OK for c in before)
    assert LEVEL_WARN in (after[0]['level'], after[1]['level'])
    summary = result.summary()['measured_attitude']
    assert summary['first_phase_warning_ns'] in (after[0]['end_ns'], after[1]['end_ns'])
    assert summary['residuals_above_warn'] > 0


def test_stopped_deformation_holds_the_inertia():
    stopped = StoppedDeformation(SCENARIO, 60.0)
    times = np.array([0.0, 30.0, 60.0, 90.0, 150.0])
    held = stopped.inertia(times)
    assert np.array_equal(held[:3], SCENARIO.inertia(times[:3]))
    assert np.array_equal(held[3], SCENARIO.inertia(np.array([60.0]))[0])
    assert np.array_equal(held[4], held[3])
    assert not np.array_equal(SCENARIO.inertia(np.array([90.0]))[0], held[3])


def test_a_reset_starts_the_check_afresh(truth_4hz):
    # Two runs of the same 40 s, the second after a time jump back (reset_on_time_jump):
    # measurements jump back with the telemetry and the second run is checked like the first.
    params = dict(PARAMS, reset_on_time_jump=True)
    window = SCENARIO.sample(40.0, RATE, EPOCH)
    tracker = _noisy(truth_4hz, NOISE, 11)[:161]
    one = replay_telemetry(_halves(window, tracker), params)
    two = replay_telemetry(_halves(window, tracker) * 2, params)
    assert one.loop_checks and one.measured['rejected'] == 0
    assert two.measured['rejections'] == {}        # nothing out_of_order, nothing lost
    assert len(two.loop_checks) == 2 * len(one.loop_checks)
    assert _key(two)[1] == _key(one)[1] * 2
    assert [r for r, _ in two.residuals] == [r for r, _ in one.residuals] * 2


@pytest.mark.parametrize('kernel', ['python', 'compiled'])
def test_a_blocks_prediction_at_once_is_each_samples_in_turn(kernel):
    """add_prediction_block (the bulk path: the history only, but where an output can come)
    gives what add_prediction of each sample's substeps and loops gives, output by output.
    The measurements sit where the shortcut's edges are: exactly at interval ends (a substep's
    end: covered, not ahead), just after them, at and just after a loop's end, and many
    samples apart."""
    from satphase.core.config import EstimatorConfig
    from satphase.core.estimator import AttitudeEstimator
    if kernel == 'compiled':
        pytest.importorskip('satphase.core._rkmk')
    window = SCENARIO.sample(120.0, 10.0)
    config = EstimatorConfig.from_parameters(dict(PARAMS, kernel=kernel))
    per_sample = AttitudeEstimator(config)
    results = [per_sample.feed(sample, need_substeps=True) for sample in window]
    block = AttitudeEstimator(config).feed_block(
        [s.stamp_ns for s in window], [s.inertia for s in window],
        [s.internal_momentum for s in window], need_substeps=True)
    assert len(block.substeps) == sum(len(r.substeps) for r in results) > len(window)
    loop_ends = [loop.end_ns for r in results for loop in r.loops]
    assert len(loop_ends) >= 3
    stamps = sorted({window[k].stamp_ns for k in (5, 6, 40, 300, 301, 900)} |
                    {window[50].stamp_ns + 1, loop_ends[1], loop_ends[2] + 7})
    identity = (0.0, 0.0, 0.0, 1.0)

    def checked() -> MeasuredAttitudeCheck:
        check = MeasuredAttitudeCheck(60.0, 1e-3, 1e-3)
        for stamp in stamps:
            assert not check.add_measurement(stamp, identity, '', '')
        return check

    one = checked()
    expected = [(k, out) for k, r in enumerate(results)
                for out in [one.add_prediction(r.substeps, r.loops)] if out]
    loops = {k: record.loops for k, record in block.records if record.loops}
    every = checked()
    got = every.add_prediction_block(block.substeps, loops)
    assert [k for k, _ in got] == [k for k, _ in expected]
    assert [(o.residuals, o.checks, o.rejected) for _, o in got] == \
        [(o.residuals, o.checks, o.rejected) for _, o in expected]
    assert sum(len(o.residuals) for _, o in got) == len(stamps)
    assert every.summary() == one.summary()


def test_prediction_history_locates_like_a_search_of_every_substep_through_compactions():
    """The history's parts released one by one and its arrays compacted (thousands of parts
    of one to three substeps, a 2 s window, a new run in the middle) locate every probe as a
    plain search over all substeps added, kept by the same window rule, does."""
    rng = np.random.default_rng(7)
    window = 2.0
    history = PredictionHistory(window)
    every: list[tuple] = []        # (origin, start, end, step) of every substep added
    origin, t = 1_000, 0.0
    for part_index in range(12_000):
        if part_index == 7_000:    # a reset: a new run starts afresh
            origin, t = 5_000, 0.0
        steps = []
        for _ in range(int(rng.integers(1, 4))):
            h = float(rng.uniform(1e-4, 2e-3))
            steps.append((t, t + h, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0), (origin,)))
            t += h
        history.add(steps)
        every.extend((origin, s[0], s[1], s) for s in steps)
        if part_index % 97:
            continue
        run = [e for e in every if e[0] == origin]
        last_end = run[-1][2]
        head = 0
        while head < len(run) - 1 and run[head][2] < last_end - window:
            head += 1
        kept = run[head:]
        for probe in rng.uniform(max(0.0, kept[0][1] - 0.01), last_end + 0.01, 5):
            stamp_ns = origin + int(probe * 1e9)
            probe_t = (stamp_ns - origin) * 1e-9
            expected: tuple[int, object] = (1, None)
            if probe_t <= last_end:
                found = next(e for e in kept if e[2] >= probe_t)
                expected = (-1, None) if probe_t < found[1] else (0, found[3])
            assert history.locate(stamp_ns) == expected
