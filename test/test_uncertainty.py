"""Issue 22's groundwork: the reference propagation of the attitude uncertainty
(satphase.core.uncertainty, derivation in docs/uncertainty.md), checked against the real
estimator.

* Sensitivities: one telemetry value (an inertia entry or an L_o component of one sample) or
  one initial-state component perturbed by +-eps, the estimator re-run, and the central
  difference of its states (the attitude as the body-frame rotation vector of
  R_nom^T R_pert, and Pi) compared with the propagated sensitivity, at states during the
  warm-up, while the sample is in the stencils, and after it has left them.
* Folding a sample's block into the covariance once the stencils have passed it gives the
  covariance of the individual blocks.
* Calibration by Monte Carlo (slow): 24 noise seeds on a deforming body at 10 Hz over 300 s;
  the mean NEES lies within issue 22's 0.6 to 1.6 at several times.
"""
from __future__ import annotations

import itertools
import math
from typing import Any, Iterator, Sequence

import numpy as np
import pytest

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_rotvec
from satphase.core.scenarios import make_scenario
from satphase.core.types import StateOutput, TelemetrySample
from satphase.core.uncertainty import StateCovariance, UncertaintyPropagator

RATE = 10.0
#: Crew motion: I(t) and L_o(t) both change (a gyrostat), so every input path is exercised.
FD_SCENARIO = 'moving_mass'
#: 41 samples: the warm-up (the first 7 intervals share the first stencil of 8 samples),
#: then 33 intervals on sliding causal stencils.
FD_DURATION = 4.0
#: States compared: the run's first, the end of the first interval, one in the warm-up, the
#: perturbed sample 20's own (t = 2 s: omega_B takes its noise directly), one while it is in
#: the stencils, and one after every perturbed sample has left them.
FD_TIMES = (0.0, 0.1, 0.5, 2.0, 2.3, 4.0)
#: Relative tolerance of the propagated sensitivity against the central difference, of the
#: largest entry of the compared column (d and dPi together; omega_B on its own). Budget,
#: each measured or bounded: the central difference's truncation (Richardson from eps and
#: 2 eps: 1.2e-8 at most, asserted below TRUNCATION_LIMIT),
#: its round-off (~1e-15 rad / 2 eps = 5e-11 absolute against columns of 3e-3 and more),
#: the RK4 transition of the variational equations (local error ~(|omega| h)^5/120 =
#: 3e-9 per step at MAX_TURN = 0.05 rad, 40 steps: 1e-7), the estimator's own truncation
#: (integration_tolerance 1e-12 rad per substep). Measured: 4.5e-8 at worst (121 states).
FD_TOLERANCE = 1e-6
#: The truncation estimate |D(2 eps) - D(eps)| / 3 (central differences: error ~ eps^2),
#: relative as above, must stay an order below FD_TOLERANCE.
TRUNCATION_LIMIT = 1e-7
INERTIA_EPS = 1e-5     # kg m^2 (inertia ~1 to 2.6 kg m^2: relative 1e-5)
INTERNAL_EPS = 1e-5    # kg m^2/s (L_o ~ 0.03 kg m^2/s)
ATTITUDE_EPS = 1e-6    # rad
RATE_EPS = 1e-6        # rad/s (omega0 ~ 0.45 rad/s)
MOMENTUM_EPS = 1e-5    # kg m^2/s (|L| ~ 1.06 kg m^2/s)


def _rotvec(nominal: Sequence[float], perturbed: Sequence[float]) -> np.ndarray:
    """Body-frame rotation vector d of R_pert = R_nom exp(hat d)."""
    return np.array(quat_to_rotvec(quat_multiply(quat_conjugate(tuple(nominal)),  # type: ignore
                                                 tuple(perturbed))))  # type: ignore


def _states(params: dict[str, Any], samples: Sequence[TelemetrySample]) -> list[StateOutput]:
    states, _loops = AttitudeEstimator(EstimatorConfig.from_parameters(params)).run(samples)
    return states


def _propagated(params: dict[str, Any], samples: Sequence[TelemetrySample],
                propagator: UncertaintyPropagator, watch: Sequence[int | str] = (),
                omega_covariances: dict[int, np.ndarray] | None = None
                ) -> tuple[list[StateOutput], dict[int, np.ndarray],
                           dict[tuple[int, int | str], np.ndarray]]:
    """The estimator fed sample by sample with its substeps into ``propagator``: (states,
    Cov(d, dPi) by state stamp, the sensitivities of (d, dPi, omega_B) to the ``watch``
    sources at each state); Cov(d omega_B) into ``omega_covariances`` if given."""
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(params))
    states: list[StateOutput] = []
    covariances: dict[int, np.ndarray] = {}
    if omega_covariances is None:
        omega_covariances = {}
    sensitivities: dict[tuple[int, int | str], np.ndarray] = {}
    results = [estimator.feed(sample, need_substeps=True) for sample in samples]
    results.append(estimator.finish())
    for result in results:
        if not result.accepted:     # a rejected sample: rolled back, no substeps
            assert not result.substeps
            continue
        states.extend(result.states)
        for step in result.substeps:
            # One substep at a time, the run's start first: each state's sensitivities are
            # read when it is the newest.
            starts = [propagator.begin(step)] if step[4][0] != propagator.origin_ns else []
            for state in itertools.chain(starts, _lazy(propagator, step)):
                stamp = state.stamp_ns
                covariances[stamp] = np.array(state.covariance).reshape(6, 6)
                omega_covariances[stamp] = np.array(state.angular_velocity).reshape(3, 3)
                for source in watch:
                    sensitivities[(stamp, source)] = np.vstack([
                        propagator.sensitivity(source),
                        propagator.angular_velocity_sensitivity(source)])
    return states, covariances, sensitivities


def _lazy(propagator: UncertaintyPropagator, step: Any) -> Iterator[StateCovariance]:
    yield from propagator.add([step])


def _perturbed_samples(samples: Sequence[TelemetrySample], k: int, component: int,
                       eps: float) -> list[TelemetrySample]:
    sample = samples[k]
    inertia = list(sample.inertia)
    internal = list(sample.internal_momentum)
    if component < 6:
        inertia[component] += eps
    else:
        internal[component - 6] += eps
    out = list(samples)
    out[k] = TelemetrySample(sample.stamp_ns, tuple(inertia),  # type: ignore[arg-type]
                             tuple(internal))  # type: ignore[arg-type]
    return out


def _perturbed_params(params: dict[str, Any], component: int, eps: float) -> dict[str, Any]:
    """The initial state perturbed: component 0-2 the body-frame attitude (R0 exp(eps e_i)),
    3-5 the body rate or the spatial momentum (whichever is given)."""
    out = dict(params)
    if component < 3:
        axis = [0.0, 0.0, 0.0]
        axis[component] = eps
        out['initial_attitude'] = list(quat_multiply(tuple(params['initial_attitude']),
                                                     quat_from_rotvec(tuple(axis))))
    else:
        key = 'initial_angular_velocity' if params['initial_angular_velocity'] \
            else 'angular_momentum'
        value = list(params[key])
        value[component - 3] += eps
        out[key] = value
    return out


def _difference(plus: Sequence[StateOutput], minus: Sequence[StateOutput],
                nominal: Sequence[StateOutput], index: int, eps: float) -> np.ndarray:
    d = (_rotvec(nominal[index].attitude, plus[index].attitude)
         - _rotvec(nominal[index].attitude, minus[index].attitude)) / (2.0 * eps)
    p = (np.array(plus[index].body_momentum) - np.array(minus[index].body_momentum)) / (2.0 * eps)
    w = (np.array(plus[index].angular_velocity)
         - np.array(minus[index].angular_velocity)) / (2.0 * eps)
    return np.concatenate([d, p, w])


START_BODY_RATE = 'body_rate'
START_MOMENTUM = 'angular_momentum'
START_LOOKAHEAD = 'lookahead'
#: A gap of 0.6 s (samples 14 to 19 missing): the stencil of the interval across it is
#: trimmed to 5 nodes (Lebesgue constant), the next ones reach back past it again.
GAP = 'gap'
#: 1 Hz: intervals of 1 s turn the body ~0.45 rad (several RK4 steps per Lobatto piece,
#: several substeps per interval), interpolation order 4 (3 Lobatto nodes) and 10 (the largest, 6).
SLOW_ORDER_4 = 'slow_order_4'
SLOW_ORDER_10 = 'slow_order_10'


def _case(name: str) -> tuple[dict[str, Any], list[TelemetrySample]]:
    scenario = make_scenario(FD_SCENARIO)
    params = scenario.estimator_parameters()
    samples = scenario.sample(FD_DURATION, RATE)
    if name == START_MOMENTUM:
        # R0 is the identity: L = Pi0
        params['angular_momentum'] = [float(c) for c in scenario.initial_momentum()]
        params['initial_angular_velocity'] = []
    elif name == START_LOOKAHEAD:
        params['interpolation_lookahead'] = 3
    elif name == GAP:
        samples = samples[:14] + samples[20:]
    elif name in (SLOW_ORDER_4, SLOW_ORDER_10):
        samples = scenario.sample(10 * FD_DURATION, RATE / 10)
        params['interpolation_order'] = 4 if name == SLOW_ORDER_4 else 10
    return params, samples


#: The samples whose sensitivities are watched, by index in the case's samples.
WATCHED = (0, 3, 9, 12, 20)


@pytest.fixture(scope='module')
def fd_runs() -> dict[str, Any]:
    runs = {}
    for name in (START_BODY_RATE, START_MOMENTUM, START_LOOKAHEAD, GAP, SLOW_ORDER_4,
                 SLOW_ORDER_10):
        params, samples = _case(name)
        propagator = UncertaintyPropagator(
            keep_sensitivities=True, body_rate_start=name != START_MOMENTUM,
            interpolation_order=params.get('interpolation_order', 8))
        watch: list[int | str] = [samples[k].stamp_ns for k in WATCHED] + ['initial']
        states, _cov, sensitivities = _propagated(params, samples, propagator, watch)
        runs[name] = (params, samples, states, sensitivities)
    return runs


# (case, source: a sample index or 'initial', component). Inertia entries are
# (xx, xy, xz, yy, yz, zz) = 0..5, L_o 6..8; the initial state's 0..2 attitude, 3..5 the rate
# or the spatial momentum.
FD_CASES = [
    (START_BODY_RATE, 0, 0),      # the first sample: in the stencils and in Pi0 = I0 w0 + Lo0
    (START_BODY_RATE, 0, 1),
    (START_BODY_RATE, 0, 8),
    (START_BODY_RATE, 3, 4),      # a warm-up sample (the first stencil, held 7 intervals)
    (START_BODY_RATE, 20, 5),     # a sample of the sliding stencils
    (START_BODY_RATE, 20, 7),
    (START_BODY_RATE, 'initial', 0),
    (START_BODY_RATE, 'initial', 2),
    (START_BODY_RATE, 'initial', 3),
    (START_BODY_RATE, 'initial', 5),
    (START_MOMENTUM, 0, 2),       # the first sample in the stencils only
    (START_MOMENTUM, 20, 6),
    (START_MOMENTUM, 'initial', 1),
    (START_MOMENTUM, 'initial', 4),
    (START_LOOKAHEAD, 3, 0),      # centred stencils
    (START_LOOKAHEAD, 20, 3),
    (GAP, 9, 1),                  # outside the trimmed stencil, back in the next ones
    (GAP, 12, 6),                 # in the trimmed stencil too
    (GAP, 20, 2),                 # after the gap
    (SLOW_ORDER_4, 0, 3),
    (SLOW_ORDER_4, 12, 8),
    (SLOW_ORDER_4, 'initial', 4),
    (SLOW_ORDER_10, 3, 5),
    (SLOW_ORDER_10, 20, 0),
]


@pytest.mark.parametrize('start,source,component', FD_CASES)
def test_sensitivities_match_central_differences(fd_runs: dict[str, Any], start: str,
                                                 source: int | str, component: int) -> None:
    params, samples, nominal, sensitivities = fd_runs[start]
    slow = start in (SLOW_ORDER_4, SLOW_ORDER_10)

    def run(eps: float) -> list[StateOutput]:
        if source == 'initial':
            return _states(_perturbed_params(params, component, eps), samples)
        assert isinstance(source, int)
        return _states(params, _perturbed_samples(samples, source, component, eps))

    if source == 'initial':
        eps = ATTITUDE_EPS if component < 3 else (
            RATE_EPS if start != START_MOMENTUM else MOMENTUM_EPS)
        key: int | str = 'initial'
    else:
        eps = INERTIA_EPS if component < 6 else INTERNAL_EPS
        key = samples[source].stamp_ns
    runs = {e: run(e) for e in (eps, -eps, 2.0 * eps, -2.0 * eps)}
    origin = samples[0].stamp_ns
    for t in FD_TIMES:
        t = 10.0 * t if slow else t     # the same sample indices
        index = next(i for i, s in enumerate(nominal) if s.stamp_ns == origin + round(t * 1e9))
        fd = _difference(runs[eps], runs[-eps], nominal, index, eps)
        fd2 = _difference(runs[2.0 * eps], runs[-2.0 * eps], nominal, index, 2.0 * eps)
        propagated = sensitivities[(nominal[index].stamp_ns, key)][:, component]
        scale = np.abs(propagated[:6]).max()
        if scale == 0.0:
            # A sample no stencil has used yet, or the first sample at the first state of a
            # momentum start: the state cannot depend on it, to the bit.
            assert (fd[:6] == 0.0).all() and (fd2[:6] == 0.0).all(), (t, fd)
            error = truncation = 0.0
        else:
            truncation = np.abs(fd2[:6] - fd[:6]).max() / 3.0 / scale
            assert truncation < TRUNCATION_LIMIT, (t, truncation)
            error = np.abs(fd[:6] - propagated[:6]).max() / scale
        # omega_B (rad/s per unit input) on its own scale; it can vanish exactly (the first
        # state of a body-rate start: omega_B(t0) = omega0 whatever the first sample), then
        # the difference is round-off: 1e-16 * 0.5 rad/s / 1e-5 = 5e-12.
        omega_scale = np.abs(propagated[6:]).max()
        if omega_scale < 1e-9:
            omega_error = np.abs(fd[6:]).max()
            assert omega_error < 1e-9, (t, fd[6:], propagated[6:])
        else:
            omega_error = np.abs(fd[6:] - propagated[6:]).max() / omega_scale
            assert np.abs(fd2[6:] - fd[6:]).max() / 3.0 / omega_scale < TRUNCATION_LIMIT
        print(f'FD {start} {source} {component} t={t}: error {error:.1e}, '
              f'omega {omega_error:.1e}, truncation {truncation:.1e}')
        assert error < FD_TOLERANCE, (t, error, fd, propagated)
        assert omega_error < FD_TOLERANCE, (t, omega_error, fd[6:], propagated[6:])


def test_sensitivity_fails_without_the_first_samples_momentum_path(fd_runs: dict[str, Any]
                                                                   ) -> None:
    """The check above can fail: the first sample's noise reaching Pi0 (q0 = dI0 omega0 +
    dLo0) is a large part of its sensitivity; the momentum-start run (no such path) differs
    from the body-rate one by far more than FD_TOLERANCE."""
    _p, samples, _s, rate_run = fd_runs[START_BODY_RATE]
    _p, _samples, _s, momentum_run = fd_runs[START_MOMENTUM]
    key = (samples[-1].stamp_ns, samples[0].stamp_ns)
    a, b = rate_run[key], momentum_run[key]
    assert np.abs(a - b).max() > 1e3 * FD_TOLERANCE * np.abs(a).max()


def test_folding_gives_the_blocks_covariance() -> None:
    """Folding a block into the covariance once the stencils have passed it, then
    propagating that covariance by the transition matrix, equals carrying every block: to
    round-off (1e-12 relative; both sum the same ~40 products of ~3000 terms)."""
    scenario = make_scenario(FD_SCENARIO)
    params = scenario.estimator_parameters()
    samples = scenario.sample(FD_DURATION, RATE)
    levels = (1e-6, 2e-6, 1e-5, 3e-6)
    _s, folded, _x = _propagated(params, samples, UncertaintyPropagator(*levels))
    _s, kept, _x = _propagated(params, samples,
                               UncertaintyPropagator(*levels, keep_sensitivities=True))
    assert folded.keys() == kept.keys() and len(folded) == len(samples)
    for stamp, cov in folded.items():
        assert np.abs(cov - kept[stamp]).max() <= 1e-12 * np.abs(cov).max()
        assert (cov == cov.T).all()    # symmetric by construction
        assert np.linalg.eigvalsh(cov).min() >= -1e-12 * np.abs(cov).max()


def test_no_noise_no_covariance_and_the_integration_error_is_added() -> None:
    scenario = make_scenario(FD_SCENARIO)
    params = scenario.estimator_parameters()
    samples = scenario.sample(2.0, RATE)
    _s, cov, _x = _propagated(params, samples, UncertaintyPropagator(integration_error=False))
    assert all((c == 0.0).all() for c in cov.values())
    propagator = UncertaintyPropagator()
    _s, cov, _x = _propagated(params, samples, propagator)
    last = cov[max(cov)]
    # The error estimates of the accepted substeps (each at most integration_tolerance,
    # 1e-12 rad) are all there is.
    assert 0.0 < propagator.integration_variance <= propagator.substeps * 1e-24
    assert 0.0 < np.trace(last[:3, :3])


def test_substeps_must_be_consecutive() -> None:
    scenario = make_scenario(FD_SCENARIO)
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(
        scenario.estimator_parameters()))
    steps = [step for sample in scenario.sample(1.5, RATE)
             for step in estimator.feed(sample).substeps]
    propagator = UncertaintyPropagator(1e-6)
    propagator.add(steps[:3])
    with pytest.raises(ValueError, match='consecutive'):
        propagator.add(steps[4:5])


def test_rejected_samples_and_a_new_run() -> None:
    """A rejected sample commits no substep (the estimator rolls back), so the covariance is
    that of the run without it; substeps of a new run (another origin) start afresh."""
    scenario = make_scenario(FD_SCENARIO)
    params = scenario.estimator_parameters()
    samples = scenario.sample(2.0, RATE)
    bad = TelemetrySample(samples[10].stamp_ns + 50_000_000, (math.nan,) * 6)
    levels = (1e-6, 1e-6, 1e-5, 1e-6)
    _s, plain, _x = _propagated(params, samples, UncertaintyPropagator(*levels))
    propagator = UncertaintyPropagator(*levels)
    _s, rejected, _x = _propagated(params, samples[:11] + [bad] + samples[11:], propagator)
    assert plain.keys() == rejected.keys()
    assert all((plain[k] == rejected[k]).all() for k in plain)
    later = [TelemetrySample(s.stamp_ns + 10 ** 12, s.inertia, s.internal_momentum)
             for s in samples]
    _s, again, _x = _propagated(params, later, propagator)
    assert all((plain[k] == again[k + 10 ** 12]).all() for k in plain)


# ------------------------------------------------------------------ Monte Carlo calibration
#: Boom deployment (I3 from 2.5 to 2.9 kg m^2 around t = 60 s), 10 Hz, 300 s.
MC_SCENARIO = 'antenna_axis3'
MC_DURATION = 300.0
MC_SEEDS = 24
INERTIA_NOISE = 1e-6     # kg m^2 per entry (relative ~5e-7 to 1e-6)
INTERNAL_NOISE = 1e-6    # kg m^2/s per component
ATTITUDE_SIGMA = 1e-5    # rad per axis, the second case
RATE_SIGMA = 1e-6        # rad/s per axis of initial_angular_velocity, the third case
MC_TIMES = (10.0, 30.0, 60.0, 90.0, 120.0, 200.0, 300.0)
#: Issue 22's bar. With 24 seeds the sum of d^T P^-1 d is chi-square with 72 degrees of
#: freedom if P is right: mean NEES / 3 = chi2_72 / 72, whose 95 % range is 0.70 to 1.35;
#: P(outside 0.6..1.6) = 0.0028 + 0.0009 per time, below 3 % over the 7 times (union
#: bound), so a right P passes. A P off by a factor 2 in variance fails at each time with
#: probability 0.89 (by 1.6: 0.48), so the test can fail.
NEES_LOW, NEES_HIGH = 0.6, 1.6


def _mc_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    blocks = list(make_scenario(MC_SCENARIO).sample_arrays(MC_DURATION, RATE))
    return (np.concatenate([b[0] for b in blocks]), np.concatenate([b[1] for b in blocks]),
            np.concatenate([b[2] for b in blocks]))


def _block_run(params: dict[str, Any], stamps: np.ndarray, inertia: np.ndarray,
               internal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, attitudes, omega_B) of every state."""
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(params))
    block = estimator.feed_block(stamps, inertia, internal)
    rest = estimator.finish().states
    return (np.concatenate([block.stamps, np.array([s.stamp_ns for s in rest], np.int64)]),
            np.concatenate([block.attitude, np.array([s.attitude for s in rest]).reshape(-1, 4)]),
            np.concatenate([block.omega,
                            np.array([s.angular_velocity for s in rest]).reshape(-1, 3)]))


@pytest.mark.slow
@pytest.mark.parametrize('attitude_sigma,rate_sigma',
                         [(0.0, 0.0), (ATTITUDE_SIGMA, 0.0), (0.0, RATE_SIGMA)],
                         ids=['telemetry_noise', 'with_initial_attitude_error',
                              'with_initial_rate_error'])
def test_monte_carlo_nees(attitude_sigma: float, rate_sigma: float) -> None:
    """Truth: the estimator's prediction from the noiseless telemetry (and the true initial
    attitude). The covariance states the error the stated noise causes, not the estimator's
    discretization against the continuous motion; here that makes no difference anyway:
    the noiseless prediction is within 7e-12 rad of the scenario's DOP853 truth over the
    300 s (measured), against errors of 1e-6 to 1e-4 rad. P: propagated along the noiseless
    run, the linearisation point of the first-order statement; along a noisy run it differs
    by second-order terms (test_covariance_along_a_noisy_run)."""
    scenario = make_scenario(MC_SCENARIO)
    params = scenario.estimator_parameters()
    stamps, inertia, internal = _mc_arrays()
    samples = [TelemetrySample(int(s), tuple(i), tuple(lo))  # type: ignore[arg-type]
               for s, i, lo in zip(stamps.tolist(), inertia.tolist(), internal.tolist())]
    propagator = UncertaintyPropagator(INERTIA_NOISE, INTERNAL_NOISE, attitude_sigma,
                                       rate_sigma)
    omega_covariances: dict[int, np.ndarray] = {}
    _s, covariances, _x = _propagated(params, samples, propagator,
                                      omega_covariances=omega_covariances)
    truth_stamps, truth, truth_omega = _block_run(params, stamps, inertia, internal)
    indices = [int(np.searchsorted(truth_stamps, stamps[0] + round(t * 1e9)))
               for t in MC_TIMES]
    nees = np.zeros((MC_SEEDS, len(MC_TIMES)))
    nees_omega = np.zeros((MC_SEEDS, len(MC_TIMES)))
    for seed in range(MC_SEEDS):
        rng = np.random.default_rng(22_000 + seed)
        noisy_inertia = inertia + INERTIA_NOISE * rng.standard_normal(inertia.shape)
        noisy_internal = internal + INTERNAL_NOISE * rng.standard_normal(internal.shape)
        # R_true = R_given exp(hat d0): the estimator is given R_true exp(-hat d0).
        d0 = attitude_sigma * rng.standard_normal(3)
        given = dict(params, initial_attitude=list(quat_multiply(
            tuple(params['initial_attitude']), quat_from_rotvec(tuple(-d0)))))
        # the given body rate: the true one plus its noise
        given['initial_angular_velocity'] = list(
            np.array(params['initial_angular_velocity']) + rate_sigma * rng.standard_normal(3))
        run_stamps, attitude, omega = _block_run(given, stamps, noisy_inertia, noisy_internal)
        assert (run_stamps == truth_stamps).all()
        for c, i in enumerate(indices):
            d = _rotvec(attitude[i], truth[i])
            p = covariances[int(truth_stamps[i])][:3, :3]
            nees[seed, c] = d @ np.linalg.solve(p, d)
            w = omega[i] - truth_omega[i]
            nees_omega[seed, c] = w @ np.linalg.solve(omega_covariances[int(truth_stamps[i])], w)
    mean = nees.mean(axis=0) / 3.0
    mean_omega = nees_omega.mean(axis=0) / 3.0
    print('mean NEES / 3 at', MC_TIMES, ':', np.round(mean, 3), 'omega_B:',
          np.round(mean_omega, 3))
    assert ((NEES_LOW <= mean) & (mean <= NEES_HIGH)).all(), mean
    # omega_B's covariance (the Imu message's angular_velocity_covariance), the same bar
    assert ((NEES_LOW <= mean_omega) & (mean_omega <= NEES_HIGH)).all(), mean_omega


def test_covariance_along_a_noisy_run() -> None:
    """P along a run on noisy telemetry (what a user's run computes) against P along the
    noiseless one: they differ by second-order terms. The trajectory moves by
    |d| ~ 1e-5 rad and |dPi| / |Pi| ~ 1e-5 (sigma 1e-6 over 30 s), so P moves by ~1e-5 of
    itself times the sensitivities' own relative derivative (order 1 to 10 here): bound
    1e-4 (measured: 3e-6). This is what lets the Monte Carlo use one P for every seed."""
    scenario = make_scenario(MC_SCENARIO)
    params = scenario.estimator_parameters()
    samples = scenario.sample(30.0, RATE)
    rng = np.random.default_rng(7)
    noisy = [TelemetrySample(s.stamp_ns,
                             tuple(np.array(s.inertia) + INERTIA_NOISE  # type: ignore[arg-type]
                                   * rng.standard_normal(6)),
                             tuple(np.array(s.internal_momentum)  # type: ignore[arg-type]
                                   + INTERNAL_NOISE * rng.standard_normal(3)))
             for s in samples]
    _s, nominal, _x = _propagated(params, samples,
                                  UncertaintyPropagator(INERTIA_NOISE, INTERNAL_NOISE))
    _s, along, _x = _propagated(params, noisy,
                                UncertaintyPropagator(INERTIA_NOISE, INTERNAL_NOISE))
    worst = 0.0
    for stamp in list(nominal)[10::20]:
        a, b = nominal[stamp][:3, :3], along[stamp][:3, :3]
        worst = max(worst, float(np.abs(a - b).max() / np.abs(a).max()))
    print('largest relative change of P_dd along the noisy run:', worst)
    assert worst < 1e-4
    assert math.isfinite(worst)
