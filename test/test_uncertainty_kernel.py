"""Issue 22 item 5: the uncertainty propagation in the kernel rules
(satphase.core.rules ``uncertainty_*``, the façade satphase.core.uncertainty), against the
reference it replaced, kept as the oracle in ``test/uncertainty_reference.py`` (the
propagator as it was before the move: dicts of blocks, Python lists, numpy's Gauss-Lobatto).

The rules are a transcription of the reference's arithmetic in its order (the blocks taken
in the order the reference's dicts hold them, the Gauss-Lobatto nodes numpy's own floats),
so the outputs are required equal, bit for bit, in both forms: interpreted (the record a
list) and compiled (a float64 array used in place). The compiled form equals the
interpreted one by the kernel's construction (test_rules checks each rule on perturbed and
hostile input); here the whole chain is compared on real runs: every state's Cov(d, dPi) and
Cov(d omega_B), each loop's theta_m_sigma, the summed integration error, and the
sensitivities the tests read (keep_sensitivities).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pytest

from satphase.core import kernel, rules
from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.scenarios import make_scenario
from satphase.core.types import KIND_LOOP
from satphase.core.uncertainty import UncertaintyPropagator

sys.path.insert(0, str(Path(__file__).parent))
from uncertainty_reference import _LOBATTO  # noqa: E402
from uncertainty_reference import UncertaintyPropagator as Reference  # noqa: E402

KERNELS = ['python'] + (['compiled'] if kernel.compiled_unavailable() is None else [])

#: (scenario, duration s, rate Hz, estimator parameters, propagator keywords): a boom
#: deployment with its loops (theta_m_sigma), crew motion from the spatial momentum at
#: order 4 with a look-ahead, and every block kept.
RUNS = {
    'loops': ('antenna_axis3', 60.0, 10.0, {}, {}),
    'momentum_order4': ('moving_mass', 8.0, 10.0,
                        {'interpolation_order': 4, 'interpolation_lookahead': 2},
                        {'body_rate_start': False, 'interpolation_order': 4}),
    'kept': ('moving_mass', 4.0, 10.0, {}, {'keep_sensitivities': True}),
}
LEVELS = (1e-6, 1e-6, 1e-5, 1e-6, 1e-5)


def _feeds(scenario: str, duration: float, rate: float, extra: dict[str, Any]
           ) -> list[tuple[Sequence[Any], list[tuple[int, bool]]]]:
    """Each accepted feed's (substeps, loop ends) of the estimator on the scenario."""
    case = make_scenario(scenario)
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(
        dict(case.estimator_parameters(), **extra)))
    results = [estimator.feed(s, need_substeps=True) for s in case.sample(duration, rate)]
    results.append(estimator.finish())
    return [(list(r.substeps), [(loop.end_ns, loop.kind == KIND_LOOP) for loop in r.loops])
            for r in results if r.accepted]


def _outputs(propagator: Any, feeds: Sequence[tuple[Sequence[Any], list[tuple[int, bool]]]]
             ) -> tuple[list[Any], dict[int, float]]:
    states, sigmas = [], {}
    for substeps, loop_ends in feeds:
        states.extend(propagator.add(substeps, loop_ends))
        sigmas.update(propagator.take_loop_sigmas())
    return states, sigmas


@pytest.fixture(scope='module')
def feeds() -> dict[str, Any]:
    return {name: _feeds(*run[:4]) for name, run in RUNS.items()}


@pytest.mark.parametrize('name', sorted(RUNS))
@pytest.mark.parametrize('form', KERNELS)
def test_the_kernel_rules_give_the_references_outputs(feeds: dict[str, Any], name: str,
                                                      form: str) -> None:
    keywords = RUNS[name][4]
    reference = Reference(*LEVELS, **keywords)
    propagator = UncertaintyPropagator(*LEVELS, **keywords, kernel=form)
    want_states, want_sigmas = _outputs(reference, feeds[name])
    got_states, got_sigmas = _outputs(propagator, feeds[name])
    assert len(want_states) > 30
    assert got_states == want_states        # stamps, Cov(d, dPi), Cov(d omega), exactly
    assert got_sigmas == want_sigmas
    if name == 'loops':
        assert len(want_sigmas) >= 2
    assert propagator.integration_variance == reference.integration_variance
    assert propagator.substeps == reference.substeps
    if keywords.get('keep_sensitivities'):
        first = propagator.origin_ns
        assert first is not None
        for source in ('initial', first, first + 10 ** 9):
            np.testing.assert_array_equal(propagator.sensitivity(source),
                                          reference.sensitivity(source))
        # (omega's: rebuilt with numpy's products, not the reference's loops: round-off)
        np.testing.assert_allclose(propagator.angular_velocity_sensitivity(first),
                                   reference.angular_velocity_sensitivity(first),
                                   rtol=1e-12, atol=1e-12)


def test_the_lobatto_literals_are_numpys_nodes_and_weights() -> None:
    """rules.lobatto's generated literals are the reference's numpy computation, to the bit,
    for every count a stencil of up to MAX_NODES samples takes."""
    assert set(_LOBATTO) == set(range(2, rules.U_MAX_LOBATTO + 1))
    for n, (nodes, weights) in _LOBATTO.items():
        xs, cs = [0.0] * rules.U_MAX_LOBATTO, [0.0] * rules.U_MAX_LOBATTO
        rules.lobatto(n, xs, cs)
        assert tuple(xs[:n]) == nodes and tuple(cs[:n]) == weights
    assert [rules.lobatto_count(m) for m in (2, 4, 8, 10, 16)] == [3, 4, 6, 7, 10]


@pytest.mark.parametrize('form', KERNELS)
def test_the_record_grows_when_every_block_is_kept(feeds: dict[str, Any], form: str) -> None:
    """keep_sensitivities holds a block per sample (41 here): more than the record's first
    slots, so it grows (and the outputs stay the reference's, above)."""
    propagator = UncertaintyPropagator(*LEVELS, keep_sensitivities=True, kernel=form)
    _outputs(propagator, feeds['kept'])
    slots = (len(propagator._u) - rules.U_BLOCKS) // rules.U_BLOCK
    assert slots == int(propagator._un[rules.UN_SLOTS]) > rules.RING_CAP + 2
    assert len(propagator._live()) > rules.RING_CAP + 2
