"""The compiled RKMK kernel: generated from the Python steps, bit-identical to them.

Bit identity is checked with ``==`` on the raw doubles (no tolerance): on random steps
(hypothesis, derandomized), on the inputs where Python raises (same exception, same
message), and on whole estimator runs of every scenario at 10 and 100 Hz, causal and with
a look-ahead, with rejected samples (before and inside the integration) and a gap, for
every integrator choice. Also: the kernel parameter's rules and the committed C source.
"""
from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from satphase.core import kernel, rules
from satphase.core.codegen import KERNEL_SOURCE, c_module_source
from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.integrator import PYTHON_STEPS, STEP_SOURCES, TABLEAUS, AdaptiveStepper
from satphase.core.pipeline import TelemetryPipeline
from satphase.core.scenarios import SCENARIO_NAMES, make_scenario
from satphase.core.types import FeedResult, TelemetrySample
from satphase.errors import ParameterError, SatphaseError

ROOT = Path(__file__).resolve().parent.parent
NOT_BUILT = kernel.compiled_unavailable()
needs_compiled = pytest.mark.skipif(
    NOT_BUILT is not None, reason=f'compiled kernel not available here: {NOT_BUILT}')


def test_committed_c_source_is_a_fresh_generation():
    committed = (ROOT / KERNEL_SOURCE).read_text(encoding='utf-8')
    assert committed == kernel.generated_kernel_source(), \
        'satphase/core/_rkmk.c is stale: run python tools/generate_kernel.py'


def test_translator_refuses_what_it_cannot_translate_exactly():
    # ``**`` (Python's float_pow has its own special cases) has no translation: the
    # generator must change together with the translator, never silently.
    source = 'def step(h, F):\n    x = h ** 2.0\n    return x, x\n'
    with pytest.raises(NotImplementedError, match=r'h \*\* 2.0'):
        c_module_source({'bad': source})


def _outcome(step: Callable[..., Any], args: Sequence[Any]) -> tuple[Any, ...]:
    """The raw bits of the result, or the exception's type and message."""
    try:
        result = step(*args)
    except (ArithmeticError, ValueError, TypeError, IndexError) as err:
        return ('raised', type(err), str(err))
    return ('returned', struct.pack('6d', *result))


def _both(name: str, args: Sequence[Any]) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    compiled = kernel.step_functions('compiled')[name]
    return _outcome(PYTHON_STEPS[name], args), _outcome(compiled, args)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def step_inputs(draw: Any, name: str, wild: bool) -> tuple[Any, ...]:
    """(h, px, py, pz, F, norm, nx, ny, nz): physical (a positive inverse inertia, unit
    gauge, norm = |Pi|) or, with ``wild``, any finite doubles."""
    rows = TABLEAUS[name].stages + 1
    if wild:
        value = finite
        fields = [draw(st.lists(value, min_size=9, max_size=9)) for _ in range(rows)]
        return (draw(value), draw(value), draw(value), draw(value), fields, draw(value),
                draw(value), draw(value), draw(value))
    moment = st.floats(0.05, 20.0)
    small = st.floats(-0.5, 0.5)
    fields = []
    for _ in range(rows):
        jxx, jyy, jzz = draw(moment), draw(moment), draw(moment)
        jxy, jxz, jyz = (draw(small) * 0.1 * min(jxx, jyy, jzz) for _ in range(3))
        fields.append([jxx, jxy, jxz, jyy, jyz, jzz] + [draw(st.floats(-3.0, 3.0))
                                                        for _ in range(3)])
    momentum = [draw(st.floats(-50.0, 50.0)) for _ in range(3)]
    norm = math.sqrt(sum(c * c for c in momentum)) or 1.0
    gauge = [draw(st.floats(-1.0, 1.0)) for _ in range(3)]
    size = math.sqrt(sum(c * c for c in gauge)) or 1.0
    h = draw(st.floats(1e-6, 5.0))
    return (h, *momentum, fields, norm, *(c / size for c in gauge))


@needs_compiled
@pytest.mark.parametrize('name', sorted(TABLEAUS))
@pytest.mark.parametrize('wild', [pytest.param(False, id='physical'),
                                  pytest.param(True, id='any-finite', marks=pytest.mark.slow)])
@settings(derandomize=True, max_examples=200, deadline=None)
@given(data=st.data())
def test_compiled_step_is_bit_identical(name, wild, data):
    args = data.draw(step_inputs(name, wild))
    python, compiled = _both(name, args)
    assert compiled == python


@needs_compiled
@pytest.mark.parametrize('name', sorted(TABLEAUS))
def test_compiled_step_raises_where_python_raises(name):
    rows = TABLEAUS[name].stages + 1
    row = [1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    cases = {
        # n . p = -|L|: the solid-angle potential's Dirac string (1 + n.p/|L| = 0)
        'dirac string': (0.1, 1.0, 0.0, 0.0, [row] * rows, 1.0, -1.0, 0.0, 0.0),
        'zero norm': (0.1, 1.0, 0.0, 0.0, [row] * rows, 0.0, 0.0, 0.0, 1.0),
        'sin of inf': (1e300, 1e300, 1e300, 0.0, [row] * rows, 1.0, 0.0, 0.0, 1.0),
        'short row': (0.1, 1.0, 0.0, 0.0, [row[:8]] * rows, 1.0, 0.0, 0.0, 1.0),
        'few rows': (0.1, 1.0, 0.0, 0.0, [row] * (rows - 1), 1.0, 0.0, 0.0, 1.0),
        'not a number': (0.1, 1.0, 0.0, 0.0, [row] * rows, 'x', 0.0, 0.0, 1.0),
    }
    raised = 0
    for label, args in cases.items():
        python, compiled = _both(name, args)
        assert compiled == python, label
        raised += python[0] == 'raised'
    assert raised == len(cases)


@needs_compiled
def test_other_number_types_take_the_python_path():
    # ints and numpy scalars compute as Python computes them (the reference runs).
    np = pytest.importorskip('numpy')
    rows = TABLEAUS['dopri5'].stages + 1
    args = (np.float64(0.1), 1, 0.5, 0.25, [(1, 0, 0, 2, 0, 3, 0, 0, 0)] * rows, 1.1456,
            0.0, 0.0, 1)
    python, compiled = _both('dopri5', args)
    assert python[0] == 'returned' and compiled == python


# ------------------------------------------------------------------ whole estimator runs
#: (rate Hz, duration s, spin factor): 100 Hz runs spin 4 x faster, so that loops close
#: within a short run.
RUNS = {10: (40.0, 1.0), 100: (9.0, 4.0)}
#: The crossing's first event is the open arc that spans it (51 s at spin 1): longer runs.
LONGER_RUNS = {'separatrix_crossing': {10: 60.0, 100: 15.0}}


def _stream(name: str, rate: int) -> tuple[dict[str, Any], list[TelemetrySample]]:
    """(the estimator's initial-state parameters, the samples) of a run: the scenario
    sped up ``spin`` times (its body rate, and its deployment's time scale)."""
    duration, spin = RUNS[rate]
    duration = LONGER_RUNS.get(name, {}).get(rate, duration)
    base = make_scenario(name)
    overrides: dict[str, Any] = {'initial_angular_velocity': [
        spin * c for c in base.settings['initial_angular_velocity']]}
    for key in ('deploy_center', 'deploy_width'):
        if key in base.settings:
            overrides[key] = base.settings[key] / spin
    scenario = make_scenario(name, overrides)
    return scenario.estimator_parameters(), scenario.sample(duration, rate)


def _perturbed(samples: list[TelemetrySample], budget_breaker: bool) -> list[TelemetrySample]:
    """Rejected samples (non-finite, out of order and, with ``budget_breaker``, a jump to
    the end of the run that the substep budget cannot cross: integration_failed) and a gap
    of 5 intervals the interpolation lowers its order over."""
    n = len(samples)
    out = list(samples[: n // 3])
    last = out[-1]
    out.append(TelemetrySample(last.stamp_ns + 1, (math.nan,) * 6, last.internal_momentum))
    out.append(TelemetrySample(last.stamp_ns - 1, last.inertia, last.internal_momentum))
    if budget_breaker:
        out.append(samples[-1])
    out += samples[n // 3: n // 2]
    out += samples[n // 2 + 5:]
    return out


def _finish(estimator: AttitudeEstimator) -> FeedResult:
    """finish(), without its substeps (they hold each kernel's own step function)."""
    out = estimator.finish()
    out.substeps = []
    return out


def _results(estimator: AttitudeEstimator, samples: list[TelemetrySample], mode: str,
             reset_at: int | None = None) -> list[FeedResult]:
    """The FeedResult of each sample: ``feed`` (with substeps), ``fast`` (feed without
    substeps: the compiled path) or ``block`` (feed_block in two blocks, split at the reset
    or in the middle); ``reset_at``: reset the estimator before that sample."""
    split = len(samples) // 2 if reset_at is None else reset_at
    out: list[FeedResult] = []
    for part, chunk in enumerate((samples[:split], samples[split:])):
        if part == 1 and reset_at is not None:
            out.append(_finish(estimator))
            estimator.reset()
        if mode == 'block':
            block = estimator.feed_block(
                np.array([s.stamp_ns for s in chunk], dtype=np.int64),
                np.array([s.inertia for s in chunk], dtype=np.float64).reshape(-1, 6),
                np.array([s.internal_momentum for s in chunk], dtype=np.float64).reshape(-1, 3))
            out += block.feed_results(len(chunk))
        else:
            out += [estimator.feed(s, need_substeps=mode == 'feed') for s in chunk]
    return out


def _run(samples: list[TelemetrySample], parameters: dict[str, Any], mode: str = 'feed',
         reset_at: int | None = None) -> tuple[Any, ...]:
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(parameters))
    results = _results(estimator, samples, mode, reset_at) + [_finish(estimator)]
    states = [state for out in results for state in out.states]
    loops = [loop for out in results for loop in out.loops]
    verdicts = [(out.accepted, out.reason, out.detail, out.withdrawn) for out in results]
    return (states, loops, verdicts, estimator.rejections, estimator.accepted,
            estimator.substeps, estimator.rejected_substeps, estimator.gauge_changes,
            results if mode != 'feed' else None)


@needs_compiled
@pytest.mark.parametrize('rate', sorted(RUNS))
@pytest.mark.parametrize('name', SCENARIO_NAMES)
@pytest.mark.slow
def test_estimator_runs_are_bit_identical(name, rate):
    initial, plain = _stream(name, rate)
    variants = (
        (plain, {}, set()),
        (_perturbed(plain, True), {'max_substeps': 5},
         {'non_finite', 'out_of_order', 'integration_failed'}),
        (_perturbed(plain, False), {'interpolation_lookahead': 2},
         {'non_finite', 'out_of_order'}),
    )
    for integrator in ('dop853', 'dopri5', 'auto'):
        for samples, extra, rejected in variants:
            parameters = dict(initial)
            parameters.update(extra, integrator=integrator)
            python = _run(samples, {**parameters, 'kernel': 'python'})
            compiled = _run(samples, {**parameters, 'kernel': 'compiled'})
            assert compiled == python, (integrator, extra)   # dataclasses: field by field
            assert set(python[3]) == rejected
            if not extra:
                assert python[1], 'no loop closed: the loop events compared are empty'
            # Without substeps: the compiled estimator (feed and feed_block) runs.
            reference = _run(samples, {**parameters, 'kernel': 'python'}, 'fast')
            assert reference[:-1] == python[:-1], (integrator, extra)
            for mode in ('fast', 'block'):
                fast = _run(samples, {**parameters, 'kernel': 'compiled'}, mode)
                assert fast == reference, (integrator, extra, mode)


def _counting_python(monkeypatch: pytest.MonkeyPatch) -> tuple[list[int], list[int]]:
    """The stamps of the samples Python itself takes (_feed_python: a run's first, one to
    reject) and of those a compiled estimator hands to the interpreted rules
    (_feed_interpreted)."""
    python: list[int] = []
    interpreted: list[int] = []
    feed_python = AttitudeEstimator._feed_python
    feed_interpreted = AttitudeEstimator._feed_interpreted

    def counted_python(self: AttitudeEstimator, sample: TelemetrySample) -> FeedResult:
        python.append(sample.stamp_ns)
        return feed_python(self, sample)

    def counted_interpreted(self: AttitudeEstimator, sample: TelemetrySample,
                            *args: Any) -> Any:
        interpreted.append(sample.stamp_ns)
        return feed_interpreted(self, sample, *args)

    monkeypatch.setattr(AttitudeEstimator, '_feed_python', counted_python)
    monkeypatch.setattr(AttitudeEstimator, '_feed_interpreted', counted_interpreted)
    return python, interpreted


@needs_compiled
@pytest.mark.parametrize('mode', ['fast', 'block'])
def test_compiled_estimator_handles_the_common_case(mode, monkeypatch):
    """The compiled rules take the samples (else the bit identity above would prove nothing
    about them): Python initialises the run's first sample, the interpreted rules take
    none; loops close (their events made by Python when rules.feed hands them back)."""
    initial, samples = _stream('rigid', 10)
    python, interpreted = _counting_python(monkeypatch)
    out = _run(samples, {**initial, 'kernel': 'compiled'}, mode)
    assert out[1], 'no loop closed'
    assert python == [samples[0].stamp_ns]
    assert interpreted == []


@needs_compiled
@pytest.mark.parametrize('mode', ['fast', 'block'])
def test_warm_up_runs_in_c(mode, monkeypatch):
    """Before the first full stencil the compiled rules vet each newest interval themselves
    (on the trial copy of the record): Python takes only the run's first sample (the
    initial state), and the results are the reference's."""
    initial, samples = _stream('rigid', 10)
    reference = _run(samples, {**initial, 'kernel': 'python'}, 'fast')
    python, interpreted = _counting_python(monkeypatch)
    assert _run(samples, {**initial, 'kernel': 'compiled'}, mode) == reference
    assert python == [samples[0].stamp_ns]
    assert interpreted == []


@needs_compiled
def test_runs_that_end_inside_the_warm_up_are_bit_identical():
    """A run that ends before or just after its first full stencil (finish() then takes
    the state back from C, the first step size not yet chosen) ends as the reference's."""
    initial, samples = _stream('rigid', 10)
    order = EstimatorConfig.from_parameters(initial).interpolation_order
    for lookahead in (0, 2):
        parameters = {**initial, 'interpolation_lookahead': lookahead}
        for count in range(1, order + 4):
            reference = _run(samples[:count], {**parameters, 'kernel': 'python'}, 'fast')
            assert len(reference[0]) == count     # every state, finish() included
            for mode in ('fast', 'block'):
                assert _run(samples[:count], {**parameters, 'kernel': 'compiled'}, mode) == \
                    reference, (lookahead, count, mode)


def _warm_up_perturbed(samples: list[TelemetrySample], budget_breaker: bool
                       ) -> list[TelemetrySample]:
    """Rejections and a gap inside the warm-up (the first interpolation_order samples): a
    non-finite sample after the third, one out of order after the fifth, with
    ``budget_breaker`` a jump to the end of the run after the sixth (integration_failed
    under a small max_substeps), and a gap of two intervals after the seventh."""
    last = samples[2]
    out = samples[:3] + [TelemetrySample(last.stamp_ns + 1, (math.nan,) * 6,
                                         last.internal_momentum)]
    out += samples[3:5] + [TelemetrySample(samples[4].stamp_ns - 1, samples[4].inertia,
                                           samples[4].internal_momentum)]
    out += samples[5:6] + ([samples[-1]] if budget_breaker else []) + samples[6:7]
    return out + samples[9:]


@needs_compiled
@pytest.mark.parametrize('spin', [
    pytest.param(1.0, id='slow'),
    pytest.param(80.0, id='loops-in-warm-up', marks=pytest.mark.slow)])
def test_warm_up_in_c_is_bit_identical(spin):
    """The warm-up in C against the reference, at 10 Hz: with rejections and a gap inside
    it, a look-ahead, every integrator, and (``spin`` 80) loops that close inside the
    warm-up's trial intervals (those samples go to the reference) and right after it."""
    base = make_scenario('rigid')
    scenario = make_scenario('rigid', {'initial_angular_velocity': [
        spin * c for c in base.settings['initial_angular_velocity']]})
    plain = scenario.sample(6.0, 10)
    initial = scenario.estimator_parameters()
    variants = ((plain, {}, set()),
                (_warm_up_perturbed(plain, True), {'max_substeps': 5},
                 {'non_finite', 'out_of_order', 'integration_failed'}),
                (_warm_up_perturbed(plain, False), {'interpolation_lookahead': 2},
                 {'non_finite', 'out_of_order'}))
    for integrator in ('dop853', 'dopri5', 'auto'):
        for samples, extra, rejected in variants:
            parameters = {**initial, **extra, 'integrator': integrator}
            reference = _run(samples, {**parameters, 'kernel': 'python'}, 'fast')
            assert set(reference[3]) == rejected, (integrator, extra)
            if spin > 1.0 and not extra:   # a loop closes inside the warm-up
                order = EstimatorConfig.from_parameters(parameters).interpolation_order
                assert reference[1][0].end_ns < samples[order - 1].stamp_ns
            for mode in ('fast', 'block'):
                assert _run(samples, {**parameters, 'kernel': 'compiled'}, mode) == \
                    reference, (integrator, extra, mode)


@needs_compiled
@pytest.mark.slow
def test_a_rejection_where_the_ring_moves_is_bit_identical():
    """The compiled path keeps its samples in a buffer that every copy of its state shares,
    moving them to the buffer's start when they reach its end (after about 250 samples
    without a reload from Python): a sample rejected on any sample around that move
    (non-finite, one run per place) leaves the state as the reference's."""
    initial, samples = _stream('rigid', 10)
    for index in range(240, 272):
        bad = TelemetrySample(samples[index].stamp_ns + 1, (math.nan,) * 6,
                              samples[index].internal_momentum)
        stream = samples[:index + 1] + [bad] + samples[index + 1:]
        reference = _run(stream, {**initial, 'kernel': 'python'}, 'fast')
        assert reference[3] == {'non_finite': 1}
        for mode in ('fast', 'block'):
            assert _run(stream, {**initial, 'kernel': 'compiled'}, mode) == reference, \
                (index, mode)


@needs_compiled
@pytest.mark.parametrize('name', ['antenna_axis3', 'rigid'])
def test_feed_block_is_feed_sample_by_sample_with_resets(name):
    initial, plain = _stream(name, 100)
    samples = _perturbed(plain, False)
    for lookahead in (0, 2):
        parameters = {**initial, 'interpolation_lookahead': lookahead}
        for reset_at in (len(samples) // 3, 2 * len(samples) // 3):
            reference = _run(samples, {**parameters, 'kernel': 'python'}, 'fast', reset_at)
            for mode in ('fast', 'block'):
                assert _run(samples, {**parameters, 'kernel': 'compiled'}, mode,
                            reset_at) == reference, (lookahead, reset_at, mode)


@needs_compiled
def test_feed_block_arrays_and_states_agree():
    initial, samples = _stream('rigid', 10)
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(
        {**initial, 'kernel': 'compiled'}))
    block = estimator.feed_block([s.stamp_ns for s in samples],
                                 [s.inertia for s in samples],
                                 [s.internal_momentum for s in samples])
    states = block.states()
    assert len(states) == len(samples) == block.stamps.shape[0]   # causal: one per sample
    assert block.attitude.shape == (len(states), 4) and block.omega.shape == (len(states), 3)
    assert [s.stamp_ns for s in states] == [s.stamp_ns for s in samples]
    # The first state comes with the second sample (once its interval is vetted); the next
    # intervals wait for a full stencil, then come with its last sample.
    order = estimator.config.interpolation_order
    assert block.sample_index.tolist() == [1] + [order - 1] * (order - 1) + list(
        range(order, len(samples)))
    assert all(record.loops for _, record in block.records[1:])
    with pytest.raises(SatphaseError, match='feed_block'):
        estimator.feed_block([1, 2], [[1.0] * 6], [[0.0] * 3] * 2)


def test_run_judges_a_sample_that_is_not_numbers_on_its_own():
    """run() feeds its samples as one block; a sample numpy cannot convert is rejected
    (non_finite) like any other, and the rest is what feeding the good ones gives."""
    initial, samples = _stream('rigid', 10)
    config = EstimatorConfig.from_parameters({**initial, 'kernel': 'compiled'})
    bad = TelemetrySample(samples[10].stamp_ns + 1, ('x',) * 6, (0.0, 0.0, 0.0))
    estimator = AttitudeEstimator(config)
    states, loops = estimator.run(samples[:11] + [bad] + samples[11:])
    assert estimator.rejections == {'non_finite': 1}
    assert (states, loops) == AttitudeEstimator(config).run(samples)


# ------------------------------------------------------------------ the kernel parameter
@pytest.fixture
def without_extension(monkeypatch):
    monkeypatch.setattr(kernel, '_loaded', (None, 'the C extension is not built (test)'))
    monkeypatch.setattr(kernel, '_notified', False)


def test_python_kernel_is_always_there(without_extension):
    assert kernel.resolve_kernel('python') == 'python'
    stepper = AdaptiveStepper('dop853', 1e-12, kernel.step_functions('python'))
    assert stepper.step is PYTHON_STEPS['dop853']
    assert AttitudeEstimator(EstimatorConfig.from_parameters({'kernel': 'python'})).kernel == \
        'python'


def test_auto_falls_back_to_python_with_one_notice(without_extension, caplog):
    with caplog.at_level(logging.WARNING, logger='satphase'):
        assert kernel.active_kernel() == 'python'
        estimator = AttitudeEstimator(EstimatorConfig.from_parameters({'kernel': 'auto'}))
        estimator.reset()
        TelemetryPipeline({'kernel': 'python'}).check_parameters({'kernel': 'auto'})
    assert estimator.kernel == 'python'
    assert kernel.step_functions(estimator.kernel)['dop853'] is PYTHON_STEPS['dop853']
    notices = [r for r in caplog.records if 'Python kernel' in r.getMessage()]
    assert len(notices) == 1 and 'not built (test)' in notices[0].getMessage()


def test_compiled_without_extension_is_a_parameter_error(without_extension):
    # Resolved when the estimator is built (the validation of the parameters alone passes),
    # and refused when a run-time change asks for it (before the reset that would build it).
    config = EstimatorConfig.from_parameters({'kernel': 'compiled'})
    with pytest.raises(ParameterError, match=r"kernel.*'compiled' is not available.*not "
                                             r'built \(test\)'):
        AttitudeEstimator(config)
    with pytest.raises(ParameterError, match=r"kernel.*'compiled' is not available"):
        TelemetryPipeline({'kernel': 'compiled'})
    with pytest.raises(ParameterError, match=r"kernel.*'compiled' is not available"):
        TelemetryPipeline({'kernel': 'python'}).check_parameters({'kernel': 'compiled'})
    with pytest.raises(ParameterError, match='kernel'):
        kernel.step_functions('compiled')


def test_a_stale_extension_is_refused(monkeypatch):
    class Stale:
        FINGERPRINTS = {name: '0' * 64 for name in STEP_SOURCES}

    monkeypatch.setattr(kernel, '_loaded', None)
    monkeypatch.setattr(kernel.importlib, 'import_module', lambda name: Stale)
    assert 'stale build' in str(kernel.compiled_unavailable())


def test_unknown_kernel_is_a_parameter_error():
    with pytest.raises(ParameterError, match="kernel.*one of"):
        EstimatorConfig.from_parameters({'kernel': 'fortran'})


@needs_compiled
def test_compiled_kernel_is_chosen_when_built():
    assert kernel.active_kernel() == 'compiled'
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters({'kernel': 'auto'}))
    assert estimator.kernel == 'compiled'
    stepper = AdaptiveStepper('auto', 1e-12, kernel.step_functions(estimator.kernel))
    assert stepper.step is not PYTHON_STEPS['dop853']
    stepper.begin_interval(0.001, 1.0)    # auto: dopri5 on short turns, compiled too
    assert stepper.step is kernel.step_functions('compiled')['dopri5']


@pytest.mark.slow
@needs_compiled
@settings(derandomize=True, max_examples=300, deadline=None)
@given(a=st.floats(-2.0, 0.0), b=st.floats(0.01, 3.0), c=st.floats(-1.0, 1.0),
       k=st.integers(1, 5))
def test_compiled_brentq_is_scipys(a, b, c, k):
    """The loop return's root search (rules.brent_begin, rules.brent_next), interpreted and
    compiled, repeats scipy.optimize.brentq step for step (the same root to the bit, or
    None where scipy raises)."""
    from scipy.optimize import brentq

    def f(x: float) -> float:
        return math.tanh(k * (x - c)) + 0.1 * x ** 3

    try:
        expected = brentq(f, a, b, xtol=1e-14, rtol=8.9e-16, maxiter=200)
    except (ValueError, RuntimeError):
        expected = None
    for form in ('python', 'compiled'):
        r = kernel.rule_set(form)
        record = [0.0] * rules.B_N
        done = r.brent_begin(record, a, b, f(a), f(b), 1e-14, 8.9e-16, 200)
        while not done:
            done = r.brent_next(record, f(record[rules.B_XCUR]))
        found = record[rules.B_XCUR] if record[rules.B_STATUS] == rules.ROOT_FOUND else None
        assert found == expected, form


def test_an_extension_built_from_other_rules_is_refused(monkeypatch):
    from satphase.core.codegen import constants_fingerprint, source_fingerprint

    class Stale:
        FINGERPRINTS = {name: source_fingerprint(src) for name, src in STEP_SOURCES.items()}
        FINGERPRINTS['constants'] = constants_fingerprint(kernel.fast_path_constants())
        FINGERPRINTS['rules'] = '0' * 64

    monkeypatch.setattr(kernel, '_loaded', None)
    monkeypatch.setattr(kernel.importlib, 'import_module', lambda name: Stale)
    assert 'stale build' in str(kernel.compiled_unavailable())


@needs_compiled
def test_samples_of_other_number_types_take_the_reference_path():
    """ints (not exact floats) are computed as Python computes them: the compiled path
    hands such samples to the reference, with the same results."""
    initial, samples = _stream('rigid', 10)
    as_ints = [TelemetrySample(s.stamp_ns, tuple(int(round(v * 4)) for v in s.inertia),
                               tuple(int(v) for v in s.internal_momentum)) for s in samples]
    outs = [_run(as_ints, {**initial, 'kernel': kernel_name}, 'fast')
            for kernel_name in ('python', 'compiled')]
    assert outs[0] == outs[1] and outs[0][0]


@needs_compiled
@pytest.mark.parametrize('source,target', [('python', 'compiled'), ('compiled', 'python'),
                                           ('compiled', 'compiled'), ('python', 'python')])
def test_a_snapshot_goes_on_bit_for_bit_in_either_form(source, target):
    """One record, both forms: the state of one estimator (snapshot) restored into another
    (of either kernel, its own state replaced) goes on exactly as the first does."""
    initial, samples = _stream('rigid', 10)
    half = len(samples) // 2 + 3
    first = AttitudeEstimator(EstimatorConfig.from_parameters({**initial, 'kernel': source}))
    for sample in samples[:half]:
        first.feed(sample, need_substeps=False)
    snapshot = first.snapshot()
    second = AttitudeEstimator(EstimatorConfig.from_parameters({**initial, 'kernel': target}))
    for sample in samples[:5]:
        second.feed(sample)
    second.restore(snapshot)
    outs = []
    for estimator in (first, second):
        results = [estimator.feed(s, need_substeps=False) for s in samples[half:]]
        results.append(estimator.finish())
        outs.append(([r.states for r in results], [r.loops for r in results],
                     estimator.accepted, estimator.substeps, estimator.rejected_substeps,
                     estimator.loops_closed))
    assert outs[0] == outs[1]
    assert any(outs[0][1]), 'no loop closed after the snapshot'


@needs_compiled
@pytest.mark.parametrize('mode', ['fast', 'block', 'feed'])
def test_the_compiled_rules_hand_over_where_their_ints_do_not_hold(mode, monkeypatch):
    """Where C's ints cannot hold what Python's do (a stencil whose stamps lie more than
    2**53 ns apart: C's int / int fails; stamps beyond 2**62 ns: the record is held as lists),
    the interpreted rules take over (_feed_interpreted), with the Python kernel's results."""
    initial, samples = _stream('rigid', 10)
    gap = 2 ** 53 + 12345
    gapped = samples[:30] + [TelemetrySample(s.stamp_ns + gap, s.inertia, s.internal_momentum)
                             for s in samples[30:32]]
    late = [TelemetrySample(s.stamp_ns + 2 ** 62 - 10 ** 12, s.inertia, s.internal_momentum)
            for s in samples[:40]]
    handed = []
    for stream, parameters in ((gapped, {'max_substeps': 50}), (late, {})):
        reference = _run(stream, {**initial, **parameters, 'kernel': 'python'}, mode)
        python, interpreted = _counting_python(monkeypatch)
        compiled = _run(stream, {**initial, **parameters, 'kernel': 'compiled'}, mode)
        assert compiled[:-1] == reference[:-1]
        assert reference[0], 'no state'
        handed.append(interpreted)
    assert handed[0], 'the gap was not handed over'
