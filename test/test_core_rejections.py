"""Every rejection reason: counted, and the state and all later outputs are exactly as if
the bad sample had never arrived (bit-identical)."""
import math

import pytest

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.pairing import SamplePairer
from satphase.core.scenarios import make_scenario
from satphase.core.types import (REASON_FRAME_MISMATCH, REASON_NON_FINITE,
                                 REASON_NOT_POSITIVE_DEFINITE, REASON_OUT_OF_ORDER,
                                 REASON_TRIANGLE_INEQUALITY, REASON_UNPAIRED, TelemetrySample)

from core_helpers import feed_all

SCENARIO = make_scenario('moving_mass')
SAMPLES = SCENARIO.sample(40.0, 10.0)


def _run(samples):
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(SCENARIO.estimator_parameters()))
    return (estimator, *feed_all(estimator, samples))


def _bad(kind: str, where: int) -> TelemetrySample:
    good = SAMPLES[where]
    stamp = good.stamp_ns + 50_000_000   # between two good samples
    if kind == REASON_NON_FINITE:
        return TelemetrySample(stamp, good.inertia, (math.nan, 0.0, 0.0))
    if kind == 'infinite':
        return TelemetrySample(stamp, (math.inf,) + good.inertia[1:], good.internal_momentum)
    if kind == REASON_NOT_POSITIVE_DEFINITE:
        return TelemetrySample(stamp, (1.0, 0.0, 0.0, -2.0, 0.0, 2.5), good.internal_momentum)
    if kind == 'singular':
        return TelemetrySample(stamp, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), good.internal_momentum)
    if kind == REASON_TRIANGLE_INEQUALITY:
        return TelemetrySample(stamp, (1.0, 0.0, 0.0, 1.0, 0.0, 2.5), good.internal_momentum)
    if kind == REASON_OUT_OF_ORDER:
        return TelemetrySample(SAMPLES[where - 3].stamp_ns, good.inertia, good.internal_momentum)
    if kind == 'duplicate':
        return TelemetrySample(good.stamp_ns, good.inertia, good.internal_momentum)
    raise AssertionError(kind)


EXPECTED = {REASON_NON_FINITE: REASON_NON_FINITE, 'infinite': REASON_NON_FINITE,
            REASON_NOT_POSITIVE_DEFINITE: REASON_NOT_POSITIVE_DEFINITE,
            'singular': REASON_NOT_POSITIVE_DEFINITE,
            REASON_TRIANGLE_INEQUALITY: REASON_TRIANGLE_INEQUALITY,
            REASON_OUT_OF_ORDER: REASON_OUT_OF_ORDER, 'duplicate': REASON_OUT_OF_ORDER}


@pytest.mark.parametrize('kind,where', [
    (kind, where) for kind in sorted(EXPECTED) for where in (0, 3, 150)
    if not (kind == REASON_OUT_OF_ORDER and where < 3)])   # out of order needs 3 earlier
def test_rejected_sample_leaves_no_trace(kind, where):
    clean_estimator, clean_states, clean_loops, _ = _run(SAMPLES)
    bad = _bad(kind, where)
    stream = SAMPLES[:where + 1] + [bad] + SAMPLES[where + 1:]
    estimator, states, loops, verdicts = _run(stream)
    assert verdicts[where + 1] == EXPECTED[kind]
    assert estimator.rejections == {EXPECTED[kind]: 1}
    assert estimator.accepted == len(SAMPLES) == clean_estimator.accepted
    assert states == clean_states          # dataclass equality: bit-identical floats
    assert loops == clean_loops


def test_bad_first_sample_does_not_initialise():
    bad = TelemetrySample(SAMPLES[0].stamp_ns - 1, (1.0, 0.0, 0.0, 1.0, 0.0, 2.5))
    estimator, states, _, _ = _run([bad] + SAMPLES)
    _, clean_states, _, _ = _run(SAMPLES)
    assert estimator.rejections == {REASON_TRIANGLE_INEQUALITY: 1}
    assert states == clean_states


def test_pairer_drops_unpaired_and_mismatched_halves():
    pairer = SamplePairer(max_pending=4)
    inertia = SAMPLES[0].inertia
    out, dropped = pairer.add_inertia(10, inertia, 'body')
    assert out == [] and dropped == []
    out, dropped = pairer.add_inertia(20, inertia, 'body')
    out, dropped = pairer.add_internal_momentum(20, (0.0, 0.0, 1.0), 'body')
    assert [s.stamp_ns for s in out] == [20]
    assert [(d.stamp_ns, d.reason) for d in dropped] == [(10, REASON_UNPAIRED)]
    out, dropped = pairer.add_inertia(30, inertia, 'body')
    out, dropped = pairer.add_internal_momentum(30, (0.0, 0.0, 1.0), 'other')
    assert out == [] and [d.reason for d in dropped] == [REASON_FRAME_MISMATCH]
    for stamp in range(40, 100, 10):
        pairer.add_inertia(stamp, inertia, 'body')
    assert pairer.pending_count == 4           # bounded
    assert [d.stamp_ns for d in pairer.drop_all()] == [60, 70, 80, 90]
    assert pairer.pending_count == 0


def test_pairer_without_internal_momentum_topic():
    pairer = SamplePairer(expect_internal_momentum=False)
    out, dropped = pairer.add_inertia(5, SAMPLES[0].inertia)
    assert out[0].internal_momentum == (0.0, 0.0, 0.0) and dropped == []


def test_interval_beyond_substep_budget_is_rejected_transactionally():
    from satphase.core.types import REASON_INTEGRATION_FAILED
    params = dict(SCENARIO.estimator_parameters(), max_substeps=20)
    first, rest = SAMPLES[:100], SAMPLES[100:200]
    far = TelemetrySample(SAMPLES[0].stamp_ns + 60 * 10**9, SAMPLES[100].inertia,
                          SAMPLES[100].internal_momentum)   # a 50 s gap: hundreds of substeps

    def run(stream):
        estimator = AttitudeEstimator(EstimatorConfig.from_parameters(params))
        states, verdicts = [], []
        for sample in stream:
            out = estimator.feed(sample)
            verdicts.append(out.reason)
            states.extend(out.states)
        return estimator, states, verdicts

    estimator, states, verdicts = run(first + [far] + rest)
    clean_estimator, clean_states, _ = run(first + rest)
    assert verdicts[100] == REASON_INTEGRATION_FAILED
    assert estimator.rejections == {REASON_INTEGRATION_FAILED: 1}
    assert states == clean_states and estimator.accepted == clean_estimator.accepted


def test_pairer_with_one_topic_far_ahead_stays_bounded_and_pairs_in_order():
    # One topic 600 stamps ahead of the other (a starved subscriber): every pair completes,
    # nothing is dropped, and the lazy heap never holds more than the pending bound.
    pairer = SamplePairer(max_pending=1000)
    inertia = SAMPLES[0].inertia
    completed = []
    for stamp in range(600):
        pairer.add_inertia(stamp, inertia, 'body')
    for stamp in range(600, 2000):
        pairer.add_inertia(stamp, inertia, 'body')
        out, dropped = pairer.add_internal_momentum(stamp - 600, (0.0, 0.0, 1.0), 'body')
        assert dropped == []
        completed += [s.stamp_ns for s in out]
    assert completed == list(range(1400))
    assert pairer.pending_count == 600 and len(pairer._heap) <= 1000
