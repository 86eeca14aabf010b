"""Torque-free rigid body against the closed forms (period, Jacobi Pi(t), Montgomery phase).

Bars (issue 2): per-loop theta_m and theta_integrated within 1e-9 rad of the closed form,
loop end within 1e-7 s of the closed-form period.
"""
import math

import numpy as np
import pytest

from satphase.core.rigid_body import RigidBodyOrbit
from satphase.core.scenarios import make_scenario

from core_helpers import run_scenario

PHASE_TOL = 1e-9      # rad, the bar
PERIOD_TOL = 1e-7     # s, the bar


def test_physics_md_worked_example():
    orbit = RigidBodyOrbit((1.0, 2.0, 2.5), (0.2, 0.0, 1.0))
    # docs/physics.md: T = 27.10153987785... s, theta = -1.18015351871... rad
    assert orbit.period == pytest.approx(27.10153987785, abs=1e-10)
    assert orbit.montgomery_phase() == pytest.approx(-1.18015351871, abs=1e-11)


def test_jacobi_solution_satisfies_euler_equations():
    moments = np.array([1.0, 2.0, 2.5])
    for p0 in [(0.2, 0.0, 1.0), (0.2, 0.3, -1.0), (1.0, 0.1, 0.3), (-1.0, 0.3, 0.2)]:
        orbit = RigidBodyOrbit(tuple(moments), p0)
        t = np.linspace(0.0, 2 * orbit.period, 41)
        pi = orbit.momentum(t)
        np.testing.assert_allclose(pi[0], p0, atol=1e-14)
        # d Pi/dt = Pi x I^-1 Pi, checked by a centred difference (error ~ h^2 |Pi'''|)
        h = 1e-5
        derivative = (orbit.momentum(t + h) - orbit.momentum(t - h)) / (2 * h)
        np.testing.assert_allclose(derivative, np.cross(pi, pi / moments), atol=1e-9)


@pytest.mark.parametrize('omega0', [
    [0.2, 0.0, 0.4],        # the docs/physics.md example: about axis 3
    [0.2, 0.15, -0.4],      # about axis 3, other sense and phase
    [1.0, 0.05, 0.12],      # about axis 1
    [-0.9, 0.1, 0.1],       # about axis 1, the other end
])
def test_loops_match_closed_form(omega0):
    scenario = make_scenario('rigid', {'initial_angular_velocity': omega0})
    orbit = scenario.orbit()
    expected = orbit.montgomery_phase()
    samples, states, loops, _ = run_scenario(scenario, 4.2 * orbit.period, 10.0)
    assert len(loops) == 4
    start = samples[0].stamp_ns
    for n, loop in enumerate(loops, start=1):
        assert abs(loop.theta_m - expected) <= PHASE_TOL
        assert abs(loop.theta_integrated - expected) <= PHASE_TOL
        assert abs((loop.end_ns - start) * 1e-9 - n * orbit.period) <= PERIOD_TOL
        assert loop.closure_gap < 1e-9
        assert loop.regime == ('axis_3' if abs(omega0[2]) > 0.3 else 'axis_1')
    # Pi(t) along the run agrees with the Jacobi closed form
    times = np.array([(s.stamp_ns - start) * 1e-9 for s in states])
    closed = orbit.momentum(times)
    assert np.abs(np.array([s.body_momentum for s in states]) - closed).max() < 1e-10


def test_near_separatrix_loop_exercises_gauge_change():
    # Starts near +e2 and swings round to near -e2: the curve passes within ~0.2 rad of
    # the antipode of its start, where the first Dirac string sits, so the solid-angle
    # quadrature must move its string mid-loop.
    omega0 = [0.12, 0.995 / 2.0, 0.0]
    scenario = make_scenario('rigid', {'initial_angular_velocity': omega0})
    orbit = scenario.orbit()
    samples, _, loops, estimator = run_scenario(scenario, 2.1 * orbit.period, 20.0)
    assert estimator.gauge_changes >= 2
    assert len(loops) == 2
    for loop in loops:
        assert abs(loop.theta_m - orbit.montgomery_phase()) <= PHASE_TOL
        assert abs(loop.formula_residual) <= 1e-10


def test_phase_split_matches_montgomery_terms():
    scenario = make_scenario('rigid')
    orbit = scenario.orbit()
    _, _, loops, _ = run_scenario(scenario, 1.2 * orbit.period, 10.0)
    loop = loops[0]
    dynamic = 2 * orbit.energy * orbit.period / orbit.momentum_norm
    solid = orbit.solid_angle()
    assert abs(math.remainder(loop.theta_dynamic - dynamic, 2 * math.pi)) < PHASE_TOL
    assert abs(math.remainder(loop.theta_geometric + solid, 2 * math.pi)) < PHASE_TOL
    # the paper's bounds collapse to the value for constant energy
    assert loop.theta_bound_low == pytest.approx(loop.theta_m_unwrapped, abs=1e-9)
    assert loop.theta_bound_high == pytest.approx(loop.theta_m_unwrapped, abs=1e-9)
