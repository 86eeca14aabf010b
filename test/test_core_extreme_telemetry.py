"""Finite but extreme telemetry: rejected (out_of_range, or integration_failed when the
arithmetic of an interval fails), counted, the state untouched; never an exception, never a
non-finite output. Property tests (hypothesis, derandomized) for physical and arbitrary
samples."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from satphase.cli import main
from satphase.core.config import EstimatorConfig
from satphase.core.constants import INERTIA_MAX, INERTIA_MIN, INTERNAL_MOMENTUM_MAX
from satphase.core.estimator import AttitudeEstimator
from satphase.core.rotation import quat_normalize
from satphase.core.scenarios import make_scenario
from satphase.core.types import (REASON_INTEGRATION_FAILED, REASON_OUT_OF_RANGE, REJECTION_REASONS,
                                 TelemetrySample)
from satphase.io import messages as M
from satphase.io.writer import BagWriter

from core_helpers import feed_all

SCENARIO = make_scenario('moving_mass')
SAMPLES = SCENARIO.sample(4.0, 10.0)
PROPERTY = settings(max_examples=100, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


def _estimator(**params: object) -> AttitudeEstimator:
    settings_ = SCENARIO.estimator_parameters()
    settings_.update(params)
    return AttitudeEstimator(EstimatorConfig.from_parameters(settings_))


def _run(samples: list[TelemetrySample], **params: object):
    estimator = _estimator(**params)
    return (estimator, *feed_all(estimator, samples))


def _scaled(where: int, inertia_scale: float = 1.0, internal: tuple | None = None
            ) -> TelemetrySample:
    good = SAMPLES[where]
    return TelemetrySample(good.stamp_ns + 50_000_000,
                           tuple(v * inertia_scale for v in good.inertia),
                           good.internal_momentum if internal is None else internal)


def _assert_finite(states) -> None:
    for s in states:
        assert all(math.isfinite(v) for v in s.attitude + s.body_momentum
                   + s.angular_velocity), s


CASES = [   # the fuzz campaign's recipes, and the edges of the bounds
    ('L_o 1e20', lambda w: _scaled(w, internal=(1e20, 0.0, 0.0)), REASON_INTEGRATION_FAILED),
    ('L_o 1e300', lambda w: _scaled(w, internal=(1e300, 0.0, 0.0)), REASON_OUT_OF_RANGE),
    ('L_o -1e300', lambda w: _scaled(w, internal=(0.0, -1e300, 0.0)), REASON_OUT_OF_RANGE),
    ('I 1e-150', lambda w: _scaled(w, 1e-150), REASON_OUT_OF_RANGE),
    ('I 1e150', lambda w: _scaled(w, 1e150), REASON_OUT_OF_RANGE),
    ('I 1e300', lambda w: _scaled(w, 1e300), REASON_OUT_OF_RANGE),
    ('I 1e-320', lambda w: _scaled(w, 1e-320), REASON_OUT_OF_RANGE),   # subnormal
    ('L_o just above', lambda w: _scaled(w, internal=(0.0, 0.0, INTERNAL_MOMENTUM_MAX * 1.01)),
     REASON_OUT_OF_RANGE),
]


@pytest.mark.parametrize('name,make,reason', CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize('where', [0, 3, 20])
def test_extreme_sample_is_rejected_and_leaves_no_trace(name, make, reason, where) -> None:
    # where = 0 and 3: inside the warm-up (interpolation_order = 8 samples), where the
    # newest interval is vetted over the samples there are.
    _, clean_states, clean_loops, _ = _run(SAMPLES)
    stream = SAMPLES[:where + 1] + [make(where)] + SAMPLES[where + 1:]
    estimator, states, loops, verdicts = _run(stream)
    assert verdicts[where + 1] == reason
    assert estimator.rejections == {reason: 1}
    assert estimator.accepted == len(SAMPLES)
    assert states == clean_states and loops == clean_loops   # bit-identical


POISON = (1e20, 0.0, 0.0)   # finite, in range, but no interval can be integrated across it


@pytest.mark.parametrize('where', range(10))
def test_a_sample_no_interval_can_cross_is_rejected_on_arrival_in_the_warm_up(where) -> None:
    # Before the fix, a poison accepted in the warm-up made every later sample fail.
    _, clean_states, clean_loops, _ = _run(SAMPLES, max_substeps=100)
    stream = SAMPLES[:where + 1] + [_scaled(where, internal=POISON)] + SAMPLES[where + 1:]
    estimator, states, loops, verdicts = _run(stream, max_substeps=100)   # fail fast
    assert verdicts == [None] * (where + 1) + [REASON_INTEGRATION_FAILED] \
        + [None] * (len(SAMPLES) - where - 1)
    assert estimator.rejections == {REASON_INTEGRATION_FAILED: 1}
    assert estimator.accepted == len(SAMPLES)
    assert states == clean_states and loops == clean_loops   # bit-identical


def _poison_before(count: int) -> list[TelemetrySample]:
    step = (SAMPLES[1].stamp_ns - SAMPLES[0].stamp_ns) // (count + 1)
    return [TelemetrySample(SAMPLES[0].stamp_ns - (count - i) * step, SAMPLES[0].inertia,
                            POISON) for i in range(count)]


@pytest.mark.parametrize('count', [1, 2, 3])
@pytest.mark.parametrize('order', [2, 8])
def test_a_first_sample_no_interval_can_cross_is_withdrawn(count, order) -> None:
    # The first sample of a run is blamed only when it cannot be integrated on its own; it
    # produced no output (the first state waits for the second sample), so the run restarts
    # at the next sample exactly as if the first had never come.
    estimator_clean, clean_states, clean_loops, _ = _run(SAMPLES, max_substeps=100,
                                                         interpolation_order=order)
    estimator = _estimator(max_substeps=100, interpolation_order=order)
    states, loops, withdrawn = [], [], []
    for sample in _poison_before(count) + SAMPLES:
        result = estimator.feed(sample)
        assert result.accepted
        states += result.states
        loops += result.loops
        if result.withdrawn is not None:
            withdrawn.append(result.withdrawn[0])
    result = estimator.finish()
    states += result.states
    loops += result.loops
    assert withdrawn == [s.stamp_ns for s in _poison_before(count)]
    assert estimator.rejections == {REASON_INTEGRATION_FAILED: count}
    assert estimator.accepted == len(SAMPLES)
    assert states == clean_states and loops == clean_loops   # bit-identical


def test_a_withdrawn_sample_is_a_rejection_of_the_pipeline() -> None:
    from satphase.core.pipeline import TelemetryPipeline
    params = SCENARIO.estimator_parameters()
    params['max_substeps'] = 100
    outputs = {}
    for name, stream in (('clean', SAMPLES), ('poisoned', _poison_before(1) + SAMPLES)):
        pipeline = TelemetryPipeline(params)
        states, rejections = [], []
        for sample in stream:
            for emitted in (pipeline.add_inertia(sample.stamp_ns, sample.inertia, 'body'),
                            pipeline.add_internal_momentum(sample.stamp_ns,
                                                           sample.internal_momentum, 'body')):
                states += emitted.states
                rejections += emitted.rejections
        end = pipeline.finish()
        outputs[name] = (states + end.states, rejections + end.rejections, pipeline.samples,
                         dict(pipeline.rejections))
    states, rejections, samples, counts = outputs['poisoned']
    assert [(r.reason, r.stamp_ns) for r in rejections] == \
        [(REASON_INTEGRATION_FAILED, _poison_before(1)[0].stamp_ns)]
    assert samples == len(SAMPLES) and counts == {REASON_INTEGRATION_FAILED: 1}
    assert states == outputs['clean'][0]   # states with their frames, bit-identical


@pytest.mark.parametrize('name,make,reason', [c for c in CASES if c[2] == REASON_OUT_OF_RANGE],
                         ids=[c[0] for c in CASES if c[2] == REASON_OUT_OF_RANGE])
def test_extreme_first_sample_does_not_initialise(name, make, reason) -> None:
    bad = make(0)
    bad = TelemetrySample(SAMPLES[0].stamp_ns - 1, bad.inertia, bad.internal_momentum)
    estimator, states, loops, verdicts = _run([bad] + SAMPLES)
    _, clean_states, clean_loops, _ = _run(SAMPLES)
    assert verdicts[0] == reason and estimator.rejections == {reason: 1}
    assert states == clean_states and loops == clean_loops


def test_an_arithmetic_failure_on_the_first_sample_is_rolled_back() -> None:
    # L_o 1e20 on the first sample: the initial state (omega_B -> Pi) is computed from it.
    first = TelemetrySample(SAMPLES[0].stamp_ns - 1, SAMPLES[0].inertia, (1e20, 0.0, 0.0))
    estimator, states, _, verdicts = _run([first] + SAMPLES, max_substeps=100)
    _, clean_states, _, _ = _run(SAMPLES, max_substeps=100)
    assert verdicts[0] in (None, REASON_INTEGRATION_FAILED)
    _assert_finite(states)
    if verdicts[0] is not None:
        assert states == clean_states


def test_bounds_are_inside_what_the_arithmetic_carries() -> None:
    # The products the estimator forms (J, det, v = J L_o, |omega|^2) stay far from overflow.
    assert 1.0 / INERTIA_MIN <= 1e50 and INERTIA_MAX ** 3 < 1e200 and INERTIA_MIN ** 3 > 1e-200
    assert (INTERNAL_MOMENTUM_MAX / INERTIA_MIN) ** 2 < 1e250
    assert REASON_OUT_OF_RANGE in REJECTION_REASONS


def test_extreme_sample_in_a_replay_is_counted(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'in.mcap'
    stream = SAMPLES[:20] + [_scaled(19, internal=(1e300, 0.0, 0.0)), _scaled(25, 1e-150)] \
        + SAMPLES[20:]
    stream.sort(key=lambda s: s.stamp_ns)
    with BagWriter(bag) as w:
        w.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        w.add_topic(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED)
        for s in stream:
            w.write(M.TOPIC_INERTIA, s.stamp_ns,
                    M.encode_inertia_stamped(s.stamp_ns, 'body', 1.0, (0, 0, 0), s.inertia))
            w.write(M.TOPIC_INTERNAL_MOMENTUM, s.stamp_ns,
                    M.encode_vector3_stamped(s.stamp_ns, 'body', s.internal_momentum))
    summary = tmp_path / 'summary.json'
    params = [f'{k}:={json.dumps(v)}' for k, v in SCENARIO.estimator_parameters().items()]
    args = ['replay', str(bag), '-o', str(tmp_path / 'out.mcap'), '--summary', str(summary)]
    for p in params:
        args += ['-p', p]
    code = main(args)
    assert code == 0, capsys.readouterr().err
    report = json.loads(summary.read_text())
    assert report['rejections'] == {REASON_OUT_OF_RANGE: 2}


# ---------------------------------------------------------------- property tests
@st.composite
def _physical_stream(draw):
    """A stream of physical samples: principal moments obeying the triangle inequality,
    a random orientation of the principal axes, modest L_o, smoothly varying."""
    scale = 10.0 ** draw(st.integers(-3, 6))
    low = draw(st.floats(0.2, 1.0))
    mid = draw(st.floats(low, 1.0))
    high = draw(st.floats(mid, (low + mid) * 0.999))
    axis = quat_normalize(tuple(draw(st.floats(-1.0, 1.0)) for _ in range(3)) + (1.0,))
    lo_dir = [draw(st.floats(-1.0, 1.0)) for _ in range(3)]
    lo_size = draw(st.floats(0.0, 0.3))
    wobble = draw(st.floats(0.0, 0.05))
    x, y, z, w = axis
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
         (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
         (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))
    samples = []
    for k in range(12):
        f = 1.0 + wobble * math.sin(0.7 * k)
        # All three moments scaled together: the triangle inequality holds at every sample.
        d = (low * scale * f, mid * scale * f, high * scale * f)
        i = [[sum(r[a][m] * d[m] * r[b][m] for m in range(3)) for b in range(3)]
             for a in range(3)]
        inertia = (i[0][0], i[0][1], i[0][2], i[1][1], i[1][2], i[2][2])
        internal = tuple(c * lo_size * scale * math.cos(0.3 * k) for c in lo_dir)
        samples.append(TelemetrySample(SAMPLES[0].stamp_ns + k * 100_000_000, inertia,
                                       internal))
    return scale, samples


@pytest.mark.slow
@PROPERTY
@given(_physical_stream())
def test_physical_telemetry_never_raises_and_conserves_momentum(case) -> None:
    scale, samples = case
    # L sized to the body (|omega| ~ 1 rad/s): the integrator's budget is then ample.
    estimator = _estimator(angular_momentum=[0.3 * scale, -0.2 * scale, 0.9 * scale],
                           initial_angular_velocity=[])
    norm = math.sqrt(0.3 ** 2 + 0.2 ** 2 + 0.9 ** 2) * scale
    states = []
    for sample in samples:
        out = estimator.feed(sample)
        assert out.accepted or out.reason == REASON_INTEGRATION_FAILED, out.detail
        states.extend(out.states)
    states.extend(estimator.finish().states)
    _assert_finite(states)
    assert states
    for s in states:
        pi = math.sqrt(sum(c * c for c in s.body_momentum))
        assert abs(pi - norm) <= 1e-12 * norm


_ANY_FLOAT = st.floats(allow_nan=False, allow_infinity=False)


@PROPERTY
@given(st.tuples(*[_ANY_FLOAT] * 6), st.tuples(*[_ANY_FLOAT] * 3), st.integers(0, 25))
@pytest.mark.slow
def test_any_finite_sample_never_raises(inertia, internal, where) -> None:
    bad = TelemetrySample(SAMPLES[where].stamp_ns + 50_000_000, inertia, internal)
    stream = SAMPLES[:where + 1] + [bad] + SAMPLES[where + 1:]
    estimator, states, loops, verdicts = _run(stream)   # must not raise
    _assert_finite(states)
    if verdicts[where + 1] is not None:
        # Rejected: as if it never came.
        _, clean_states, clean_loops, _ = _run(SAMPLES)
        assert states == clean_states and loops == clean_loops
        assert sum(estimator.rejections.values()) == 1


@pytest.mark.slow
@PROPERTY
@given(st.tuples(*[_ANY_FLOAT] * 6), st.tuples(*[_ANY_FLOAT] * 3))
def test_any_finite_first_sample_never_raises(inertia, internal) -> None:
    first = TelemetrySample(SAMPLES[0].stamp_ns - 1, inertia, internal)
    estimator, states, _, verdicts = _run([first] + SAMPLES[:12])
    _assert_finite(states)
