"""Deforming bodies and gyrostats: the formula check, the paper's examples, accuracy bars.

Tolerances: the issue's bars (residual <= 1e-8 rad per loop; attitude <= 1e-8 rad at 10 Hz
and <= 1e-10 rad at 100 Hz over 600 s). The truth is scipy DOP853 at rtol = atol = 2.5e-14,
itself accurate to about 2e-11 rad over 600 s (measured against rtol 1e-13 runs).
"""
import math

import numpy as np
import pytest

from satphase.core.rigid_body import RigidBodyOrbit
from satphase.core.scenarios import SCENARIO_NAMES, make_scenario

from core_helpers import attitude_error, run_scenario


@pytest.mark.parametrize('name', SCENARIO_NAMES)
def test_formula_matches_integrated_attitude_on_every_loop(name):
    scenario = make_scenario(name)
    _, states, loops, _ = run_scenario(scenario, 200.0, 10.0)
    assert len(loops) >= 2, f'{name}: expected closed loops in 200 s'
    for loop in loops:
        assert abs(loop.formula_residual) <= 1e-8, (name, loop)
        assert abs(math.remainder(loop.theta_m - loop.theta_integrated, 2 * math.pi)) <= 1e-8
        assert -math.pi < loop.theta_m <= math.pi
        total = loop.theta_geometric + loop.theta_dynamic
        assert abs(math.remainder(total - loop.theta_m, 2 * math.pi)) < 1e-12
    assert [lp.start_ns for lp in loops[1:]] == [lp.end_ns for lp in loops[:-1]]


def test_vibrational_reproduces_rigid_body_phase_on_every_loop():
    scenario = make_scenario('vibrational')
    samples, _, loops, _ = run_scenario(scenario, 200.0, 10.0)
    exact = scenario.exact_loops(200.0)
    orbit = RigidBodyOrbit((1.0, 2.0, 2.5), (0.2, 0.0, 1.0))
    assert len(loops) == len(exact) >= 6
    for loop, truth in zip(loops, exact):
        assert abs(loop.theta_m - orbit.montgomery_phase()) <= 1e-9
        assert abs(loop.theta_integrated - orbit.montgomery_phase()) <= 1e-9
        # loop end from interpolated telemetry at 10 Hz: interpolation-limited
        assert abs((loop.end_ns - samples[0].stamp_ns) * 1e-9 - truth.end_time) <= 1e-6


def test_axisymmetric_expansion_matches_exact_phase():
    scenario = make_scenario('axisymmetric_expansion')
    samples, _, loops, _ = run_scenario(scenario, 150.0, 10.0)
    exact = scenario.exact_loops(150.0)
    assert len(loops) == len(exact) >= 2
    rigid_like = []
    for loop, truth in zip(loops, exact):
        assert abs(loop.theta_m - truth.theta) <= 1e-8
        assert abs((loop.end_ns - samples[0].stamp_ns) * 1e-9 - truth.end_time) <= 1e-6
        rigid_like.append(loop.theta_m)
    # the phase changes with the deformation (unlike the vibrational case)
    assert abs(rigid_like[0] - rigid_like[-1]) > 1e-3


def test_antenna_axis3_keeps_regime_and_obeys_bounds():
    scenario = make_scenario('antenna_axis3')
    _, _, loops, _ = run_scenario(scenario, 200.0, 10.0)
    assert all(lp.regime == 'axis_3' for lp in loops)
    energies = [lp.energy_max for lp in loops]
    assert all(b <= a + 1e-15 for a, b in zip(energies, energies[1:])), 'energy must decrease'
    for loop in loops:
        assert loop.theta_bound_low is not None
        assert (loop.theta_bound_low - 1e-12 <= loop.theta_m_unwrapped
                <= loop.theta_bound_high + 1e-12)


def test_gyrostat_has_no_bounds():
    _, _, loops, _ = run_scenario(make_scenario('rotor'), 150.0, 10.0)
    assert loops[-1].theta_bound_low is None and loops[-1].theta_bound_high is None


@pytest.mark.parametrize('rate,bar', [(10.0, 1e-8),
                                      pytest.param(100.0, 1e-10, marks=pytest.mark.slow)])
def test_attitude_accuracy_from_sampled_telemetry(rate, bar):
    scenario = make_scenario('antenna_axis3')
    samples, states, _, _ = run_scenario(scenario, 600.0, rate)
    every = int(rate)  # compare once a second: the truth run is the slow part
    truth = scenario.truth([s.stamp_ns for s in samples[::every]])
    worst = max(attitude_error(a.attitude, b.attitude) for a, b in zip(states[::every], truth))
    assert worst <= bar


def test_convergence_order_as_sampling_interval_halves():
    # Interpolation-limited case (order-4 stencil, fast vibration): the error must fall
    # by 2^4 per halving of the sampling interval.
    scenario = make_scenario('vibrational', {'vibration_period': 3.0})
    errors = []
    for rate in (5.0, 10.0, 20.0, 40.0):
        samples, states, _, _ = run_scenario(scenario, 30.0, rate, interpolation_order=4)
        stride = int(rate)
        truth = scenario.truth([s.stamp_ns for s in samples[::stride]])
        errors.append(max(attitude_error(a.attitude, b.attitude)
                          for a, b in zip(states[::stride], truth)))
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert all(3.5 <= p <= 4.6 for p in orders), (errors, orders)


def test_default_order_beats_cubic_accuracy_by_far():
    scenario = make_scenario('vibrational')
    errors = {}
    for order in (2, 4, 8):
        samples, states, _, _ = run_scenario(scenario, 60.0, 10.0, interpolation_order=order)
        truth = scenario.truth([s.stamp_ns for s in samples[::10]])
        errors[order] = max(attitude_error(a.attitude, b.attitude)
                            for a, b in zip(states[::10], truth))
    assert errors[8] < errors[4] / 100 < errors[2] / 10000


@pytest.mark.slow
def test_invariants_to_round_off_over_1e5_samples():
    scenario = make_scenario('moving_mass')          # deforming gyrostat: the hardest case
    samples, states, _, estimator = run_scenario(scenario, 999.99, 100.0)
    assert len(states) == 100000
    spatial = np.array(estimator.spatial_momentum)
    norm = np.linalg.norm(spatial)
    from satphase.core.rotation import quat_rotate
    pi_norms = np.array([np.linalg.norm(s.body_momentum) for s in states])
    assert np.abs(pi_norms / norm - 1.0).max() <= 1e-13
    drift = max(np.linalg.norm(np.array(quat_rotate(s.attitude, s.body_momentum)) - spatial)
                for s in states[::97])
    assert drift / norm <= 1e-13


def test_runs_are_bit_identical():
    scenario = make_scenario('rotor')
    first = run_scenario(scenario, 80.0, 10.0)
    second = run_scenario(scenario, 80.0, 10.0)
    assert first[1] == second[1] and first[2] == second[2]


def test_lookahead_run_is_consistent_and_flushes_at_finish():
    scenario = make_scenario('moving_mass')
    samples, causal, _, _ = run_scenario(scenario, 60.0, 10.0)
    _, ahead, _, _ = run_scenario(scenario, 60.0, 10.0, interpolation_lookahead=3)
    assert [s.stamp_ns for s in ahead] == [s.stamp_ns for s in samples]
    truth = scenario.truth([s.stamp_ns for s in samples[::10]])
    err_causal = max(attitude_error(a.attitude, b.attitude) for a, b in zip(causal[::10], truth))
    err_ahead = max(attitude_error(a.attitude, b.attitude) for a, b in zip(ahead[::10], truth))
    assert err_ahead < err_causal


def test_zero_angular_momentum_is_purely_geometric():
    # L = 0 with a rotor spinning up along axis 3: omega_B = -I^-1 L_o, so the body turns
    # about axis 3 by -int h(t)/I3 dt (closed form by quadrature); no loop ever closes.
    from scipy import integrate
    scenario = make_scenario('rotor')
    samples, states, loops, _ = run_scenario(scenario, 80.0, 10.0, initial_angular_velocity=[],
                                             angular_momentum=[0.0, 0.0, 0.0])
    assert loops == []
    for state in states[::50]:
        t = (state.stamp_ns - samples[0].stamp_ns) * 1e-9
        angle = -integrate.quad(lambda x: scenario.internal_momentum(np.array([x]))[0, 2] / 2.5,
                                0.0, t, epsabs=1e-13, epsrel=1e-13)[0]
        expected = (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))
        assert attitude_error(state.attitude, expected) < 1e-9
        assert max(abs(c) for c in state.body_momentum) == 0.0


def test_phase_does_not_depend_on_the_body_reference_axes():
    # The same rigid body with its principal axes rotated in the telemetry frame.
    from satphase.core.config import EstimatorConfig
    from satphase.core.estimator import AttitudeEstimator
    from satphase.core.rotation import quat_from_rotvec, quat_to_matrix
    from satphase.core.types import TelemetrySample
    q = quat_from_rotvec((0.3, -0.5, 0.8))
    rot = np.array(quat_to_matrix(q))
    inertia = rot @ np.diag([1.0, 2.0, 2.5]) @ rot.T
    six = (inertia[0, 0], inertia[0, 1], inertia[0, 2], inertia[1, 1], inertia[1, 2],
           inertia[2, 2])
    omega = rot @ np.array([0.2, 0.0, 0.4])
    samples = [TelemetrySample(k * 100_000_000, six) for k in range(700)]
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(
        {'initial_angular_velocity': omega.tolist()}))
    _, loops = estimator.run(samples)
    expected = RigidBodyOrbit((1.0, 2.0, 2.5), (0.2, 0.0, 1.0))
    assert len(loops) == 2
    for n, loop in enumerate(loops, start=1):
        assert abs(loop.theta_m - expected.montgomery_phase()) < 1e-9
        assert abs(loop.end_ns * 1e-9 - n * expected.period) < 1e-7


def test_irregular_sampling_keeps_accuracy():
    # Stamps jittered by up to +-30 % of the 0.1 s interval (telemetry rarely arrives on a
    # perfect grid): non-uniform stencils, no weight-cache hits, same accuracy class.
    import random

    from satphase.core.config import EstimatorConfig
    from satphase.core.estimator import AttitudeEstimator
    from satphase.core.types import TelemetrySample
    scenario = make_scenario('moving_mass')
    rng = random.Random(3)
    start = 1_767_225_600 * 10**9
    offsets = [0] + [k * 100_000_000 + rng.randint(-30_000_000, 30_000_000)
                     for k in range(1, 1500)]
    times = np.array(offsets) * 1e-9
    inertia = scenario.inertia(times)
    internal = scenario.internal_momentum(times)
    samples = [TelemetrySample(start + off, (m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2]),
                               tuple(lo)) for off, m, lo in zip(offsets, inertia, internal)]
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(scenario.estimator_parameters()))
    states, loops = estimator.run(samples)
    truth = scenario.truth([s.stamp_ns for s in samples[::25]])
    worst = max(attitude_error(a.attitude, b.attitude) for a, b in zip(states[::25], truth))
    assert worst <= 1e-8
    assert all(abs(lp.formula_residual) <= 1e-8 for lp in loops) and len(loops) >= 4


def test_gap_in_telemetry_degrades_gracefully():
    # 11.5 s of samples missing at 50 Hz (seen live when a recorder starved): the one-sided
    # order-8 stencil across the gap has a Lebesgue constant of ~1e14, so round-off alone
    # would wreck I(t) and the step control would crawl. The stencil is thinned instead.
    from satphase.core.config import EstimatorConfig
    from satphase.core.estimator import AttitudeEstimator
    from satphase.core.interpolation import conditioned_stencil
    scenario = make_scenario('antenna_axis3')
    samples = scenario.sample(150.0, 50.0)
    kept = samples[:4460] + samples[5037:]
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(scenario.estimator_parameters()))
    states, loops = estimator.run(kept)
    assert len(states) == len(kept)
    assert estimator.substeps < len(kept) + 500          # no crawl across the gap
    truth = scenario.truth([s.stamp_ns for s in kept[::250]])
    worst = max(attitude_error(a.attitude, b.attitude) for a, b in zip(states[::250], truth))
    assert worst < 1e-2                                     # a missing stretch costs accuracy...
    assert all(abs(lp.formula_residual) < 1e-8 for lp in loops)  # ...never consistency
    uniform = tuple(float(x) for x in range(-6, 2))
    assert conditioned_stencil(uniform) == tuple(range(8))  # regular streams keep full order


@pytest.mark.slow
def test_auto_integrator_matches_dop853_at_high_rate():
    # 'auto' takes dopri5 on short intervals (here 1 kHz): same answer to ~round-off.
    scenario = make_scenario('rotor')
    _, auto_states, _, _ = run_scenario(scenario, 20.0, 1000.0, integrator='auto')
    _, ref_states, _, _ = run_scenario(scenario, 20.0, 1000.0, integrator='dop853')
    worst = max(attitude_error(a.attitude, b.attitude)
                for a, b in zip(auto_states[::100], ref_states[::100]))
    assert auto_states != ref_states        # a different tableau really ran...
    assert worst < 1e-11                    # ...to the same accuracy
