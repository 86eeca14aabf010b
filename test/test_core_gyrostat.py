"""Gyrostat loops against an independent reference (issue 17).

The reference integrates the equations straight from their statement with scipy's DOP853
(rtol 1e-12): ``dPi/dt = Pi x omega``, ``omega = I^-1 (Pi - L_o)``, ``dR/dt = R [omega]x``
(rotation matrices, not satphase's quaternions), and splits loops by itself: a loop from
``t1`` ends at the first rising root of ``(Pi - Pi(t1)) . Pi'(t1)`` near ``Pi(t1)`` (scipy's
event location), its phase is the rotation angle of ``R(t2) R(t1)^T`` about ``L``.

Bars (the issue's): every event of a constant gyrostat is a closed loop whose end lies
within 1e-4 s of the reference's and whose theta_m is within 1e-7 rad of it; a rotor
spin-up gives at most one open arc, the one containing the spin-up, then such loops.
"""
import math

import numpy as np
import pytest
from scipy import integrate

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.gyrostat import REGIME_NAMES, frozen_orbit
from satphase.core.inertia import symmetric_inverse
from satphase.core.scenarios import make_scenario
from satphase.core.types import KIND_LOOP, KIND_OPEN_ARC, TelemetrySample

RATE = 10.0
START_NS = 1_700_000_000_000_000_000
MOMENTS = np.array([2.0, 1.0, 1.5])          # the body (axes: I3, I1, I2)
PI0 = np.array([math.cos(1.1), 0.0, math.sin(1.1)])
#: Loop end times: the estimator re-steps its own integrator to the return (~1e-9 s); the
#: issue's bar.
END_TOLERANCE = 1e-4
#: theta_m: the estimator's tolerance (1e-10 per step) over a loop, far below; the bar.
THETA_TOLERANCE = 1e-7


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


#: Constant L_o (body frame) with |L_o| / |L| from 0.02 to 0.5: along each principal axis,
#: oblique, and one within 2 % of the gyrostat's separatrix (found below).
CONSTANT = {
    'x_0.02': 0.02 * _unit([1, 0, 0]),
    'y_0.1': 0.1 * _unit([0, 1, 0]),          # the case
    'z_0.2': 0.2 * _unit([0, 0, 1]),
    'y_0.5': 0.5 * _unit([0, 1, 0]),
    'oblique_0.05': 0.05 * _unit([1, 2, -1.5]),
    'oblique_0.3': 0.3 * _unit([-1, 1, 2]),
    'oblique_0.5': 0.5 * _unit([2, -1, 1]),
}


def _reference_rhs(inertia, internal):
    def rhs(t, y):
        lo = internal(t)
        pi = y[:3]
        omega = np.linalg.solve(inertia(t), pi - lo)
        r = y[3:].reshape(3, 3)
        hat = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]],
                        [-omega[1], omega[0], 0]])
        return np.concatenate([np.cross(pi, omega), (r @ hat).ravel()])
    return rhs


def _reference(inertia, internal, pi0, duration):
    """Dense solution (Pi, R) of the model from t = 0, identity attitude."""
    y0 = np.concatenate([pi0, np.eye(3).ravel()])
    return integrate.solve_ivp(_reference_rhs(inertia, internal), (0.0, duration), y0,
                               method='DOP853', rtol=1e-12, atol=1e-12, dense_output=True)


def _rotation_between(a, b):
    """The minimal rotation matrix taking direction a to direction b (Rodrigues)."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-300:
        return np.eye(3)
    k = axis / s
    hat = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * hat + (1 - c) * hat @ hat


def _reference_loop(solution, inertia, internal, t1, horizon):
    """(end time, theta) of the loop starting at t1, by the reference's own return: the
    first local minimum of |Pi(t) - Pi(t1)| near Pi(t1) (a rising root of
    (Pi - Pi(t1)) . Pi'(t)); a gap left by a changing body is closed as the loops' module
    states, by the minimal body rotation G taking Pi(t2) to Pi(t1): theta is the angle of
    R(t2) G^T R(t1)^T about L."""
    y1 = solution.sol(t1)
    p1 = y1[:3]
    rhs = _reference_rhs(inertia, internal)
    scale = np.linalg.norm(rhs(t1, y1)[:3]) * np.linalg.norm(p1)

    def event(t, y):
        return float((y[:3] - p1) @ rhs(t, y)[:3]) / scale
    event.direction = 1.0
    # Restart from t1 (events at the start are not reported by scipy).
    sub = integrate.solve_ivp(rhs, (t1, t1 + horizon), y1, method='DOP853', rtol=1e-12,
                              atol=1e-12, events=event, dense_output=True)
    for t2 in sub.t_events[0]:
        if t2 - t1 < 1e-6:
            continue
        y2 = sub.sol(t2)
        if np.linalg.norm(y2[:3] - p1) < 1e-2 * np.linalg.norm(p1):
            r1 = y1[3:].reshape(3, 3)
            r2 = y2[3:].reshape(3, 3)
            monodromy = r2 @ _rotation_between(y2[:3], p1).T @ r1.T
            axis = _unit(r1 @ p1)            # L in the inertial frame
            skew = 0.5 * np.array([monodromy[2, 1] - monodromy[1, 2],
                                   monodromy[0, 2] - monodromy[2, 0],
                                   monodromy[1, 0] - monodromy[0, 1]])
            theta = math.atan2(float(skew @ axis), 0.5 * (np.trace(monodromy) - 1.0))
            return t2, theta
    raise AssertionError(f'the reference found no return from t={t1} within {horizon} s')


def _estimate(inertia6, internal_of, duration, pi0):
    count = int(round(duration * RATE)) + 1
    samples = []
    for k in range(count):
        t = k / RATE
        lo = internal_of(t)
        samples.append(TelemetrySample(START_NS + round(k * 1e9 / RATE), inertia6,
                                       (float(lo[0]), float(lo[1]), float(lo[2]))))
    config = EstimatorConfig.from_parameters({
        'initial_attitude': [0.0, 0.0, 0.0, 1.0], 'initial_angular_velocity': [],
        'angular_momentum': [float(c) for c in pi0]})
    _, loops = AttitudeEstimator(config).run(samples)
    return loops


def _fields(lo):
    j = np.diag(1.0 / MOMENTS)
    v = j @ lo
    return (j[0, 0], 0.0, 0.0, j[1, 1], 0.0, j[2, 2], float(v[0]), float(v[1]), float(v[2]))


def _separatrix_start():
    """A Pi0 on |Pi| = 1 whose H lies within 0.1 % of the spread of H over the sphere (taken
    on a grid here) from the nearest saddle value of the constant-L_o = 0.1 y gyrostat (PI0
    itself is 0.7 % from it)."""
    lo = CONSTANT['y_0.1']
    j = np.diag(1.0 / MOMENTS)
    theta, phi = np.meshgrid(np.linspace(0, math.pi, 181), np.linspace(0, 2 * math.pi, 361))
    grid = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)],
                    axis=-1) - lo
    energy = 0.5 * np.einsum('...i,ij,...j', grid, j, grid)
    spread = float(energy.max() - energy.min())
    fields = _fields(lo)
    for angle in np.linspace(1.0, 1.2, 2001):
        p = np.array([math.cos(angle), 0.0, math.sin(angle)])
        orbit = frozen_orbit(fields, tuple(p))
        h = 0.5 * float((p - lo) @ j @ (p - lo))
        distance = min(abs(h - (s + orbit.offset)) for s in orbit.separatrix)
        if 0.0005 * spread < distance < 0.001 * spread:
            return p
    raise AssertionError('no start near the separatrix')


CASES = [(name, lo, PI0) for name, lo in CONSTANT.items()] + [
    ('near_separatrix', CONSTANT['y_0.1'], None)]


@pytest.mark.parametrize('name,lo,pi0', CASES, ids=[c[0] for c in CASES])
@pytest.mark.slow
def test_constant_gyrostat_loops_match_the_reference(name, lo, pi0):
    if pi0 is None:
        pi0 = _separatrix_start()
    inertia = np.diag(MOMENTS)
    # The reference's period first: the run covers about three loops.
    solution0 = _reference(lambda t: inertia, lambda t: lo, pi0, 1.0)
    period, _ = _reference_loop(solution0, lambda t: inertia, lambda t: lo, 0.0, 400.0)
    if name == 'near_separatrix':
        # Near the separatrix the period grows (log 1 / distance): PI0's is 52.6 s.
        assert period > 60.0, period
    duration = 3.2 * period
    solution = _reference(lambda t: inertia, lambda t: lo, pi0, duration + 1.0)
    loops = _estimate((MOMENTS[0], 0.0, 0.0, MOMENTS[1], 0.0, MOMENTS[2]), lambda t: lo,
                      duration, pi0)
    assert len(loops) == 3, [(lp.kind, lp.rigid_body_periods) for lp in loops]
    for loop in loops:
        assert loop.kind == KIND_LOOP, (name, loop.kind, loop.rigid_body_periods)
        t1 = (loop.start_ns - START_NS) * 1e-9
        t2, theta = _reference_loop(solution, lambda t: inertia, lambda t: lo, t1, 2 * period)
        assert abs((loop.end_ns - START_NS) * 1e-9 - t2) <= END_TOLERANCE, (name, loop)
        assert abs(math.remainder(loop.theta_m - theta, 2 * math.pi)) <= THETA_TOLERANCE, \
            (name, loop.theta_m, theta)
        # The watchdog counted the true period: one per loop (its RK4: ~1e-5).
        assert loop.rigid_body_periods == pytest.approx(1.0, abs=1e-3)
        assert loop.regime != 'separatrix_crossed' and loop.separatrix_crossing_ns is None


@pytest.mark.parametrize('axis', [0, 1, 2])
@pytest.mark.slow
def test_rotor_spin_ups_give_loops_after_the_spin_up(axis):
    rotor = [0.0, 0.0, 0.0]
    rotor[axis] = 1.0
    scenario = make_scenario('rotor', {'rotor_axis': rotor})
    center = scenario.settings['spinup_center']
    width = scenario.settings['spinup_width']
    duration = 330.0
    inertia = scenario.inertia(np.array([0.0]))[0]
    pi0 = scenario.initial_momentum()
    samples = scenario.sample(duration, RATE, START_NS)
    config = EstimatorConfig.from_parameters(scenario.estimator_parameters())
    _, loops = AttitudeEstimator(config).run(samples)

    def internal(t):
        return scenario.internal_momentum(np.array([t]))[0]

    solution = _reference(lambda t: inertia, internal, pi0, duration + 200.0)
    arcs = [lp for lp in loops if lp.kind == KIND_OPEN_ARC]
    assert len(arcs) <= 1, [(lp.kind, lp.rigid_body_periods) for lp in loops]
    settled = center + 3 * width          # tanh within 5e-3 of its end, L_o nearly constant
    for arc in arcs:
        # The one arc contains the spin-up (its steepest part).
        assert (arc.start_ns - START_NS) * 1e-9 <= center + width
        assert (arc.end_ns - START_NS) * 1e-9 >= center - width
    after = [lp for lp in loops if (lp.start_ns - START_NS) * 1e-9 >= settled]
    assert len(after) >= 1
    for loop in after:
        assert loop.kind == KIND_LOOP
        t1 = (loop.start_ns - START_NS) * 1e-9
        t2, theta = _reference_loop(solution, lambda t: inertia, internal, t1, 400.0)
        assert abs((loop.end_ns - START_NS) * 1e-9 - t2) <= END_TOLERANCE, loop
        assert abs(math.remainder(loop.theta_m - theta, 2 * math.pi)) <= THETA_TOLERANCE, \
            (loop.theta_m, theta)


@pytest.mark.slow
def test_frozen_period_is_the_reference_first_return():
    """The watchdog's own period (RK4 to the plane crossing) against scipy's, for every
    constant case, to 1e-4 relative (its RK4 step: ~1e-5)."""
    inertia = np.diag(MOMENTS)
    for name, lo in CONSTANT.items():
        solution = _reference(lambda t: inertia, lambda t: lo, PI0, 1.0)
        period, _ = _reference_loop(solution, lambda t: inertia, lambda t: lo, 0.0, 400.0)
        assert frozen_orbit(_fields(lo), tuple(PI0)).period == pytest.approx(period, rel=1e-4), \
            name


@pytest.mark.slow
def test_frozen_regimes_follow_the_orbit_the_reference_traces():
    """The regime from H and its saddle values against the orbit scipy traces: the axis its
    mean direction lies nearest is the regime's axis (1, 2, 3 by ascending moment)."""
    inertia = np.diag(MOMENTS)
    axis_names = {0: 'axis_3', 1: 'axis_1', 2: 'axis_2'}     # body axes: I = (2, 1, 1.5)
    seen = set()
    for lo in (CONSTANT['y_0.1'], CONSTANT['oblique_0.05'], 0.5 * _unit([0, 0, 1])):
        for angle in np.linspace(0.0, math.pi, 9)[1:-1]:
            for azimuth in (0.3, 4.0):
                p0 = np.array([math.sin(angle) * math.cos(azimuth),
                               math.sin(angle) * math.sin(azimuth), math.cos(angle)])
                orbit = frozen_orbit(_fields(lo), tuple(p0))
                if orbit.regime == 0 or orbit.period > 500.0:
                    continue                                  # between, or near a separatrix
                solution = _reference(lambda t: inertia, lambda t: lo, p0, orbit.period)
                times = np.linspace(0.0, orbit.period, 400, endpoint=False)
                mean = solution.sol(times)[:3].mean(axis=1)
                if np.linalg.norm(mean) < 0.3:
                    continue            # a wide orbit: its mean direction names no axis
                body_axis = int(np.argmax(np.abs(mean)))
                assert REGIME_NAMES[orbit.regime] == axis_names[body_axis], (lo, p0, mean)
                seen.add(orbit.regime)
    assert len(seen) == 3            # axis 1, axis 2 (the z rotor) and axis 3 all met


def test_rigid_limit_is_the_closed_form():
    """L_o = 0: the frozen orbit's period and separatrix are the rigid body's."""
    from satphase.core.rigid_body import rigid_body_period
    fields = _fields(np.zeros(3))
    moments = tuple(sorted(MOMENTS))
    for p in ([0.6, 0.0, 0.8], [0.9, 0.3, 0.3], [0.1, 0.2, 0.97]):
        p = _unit(p)
        orbit = frozen_orbit(fields, tuple(p))
        energy = 0.5 * float(p @ (p / MOMENTS))
        assert orbit.period == pytest.approx(rigid_body_period(moments, 1.0, energy), rel=1e-4)
        # H at the saddles: l^2 / (2 I2), I2 = 1.5 the middle moment.
        assert orbit.separatrix[0] + orbit.offset == pytest.approx(1.0 / 3.0, rel=1e-12)
        assert orbit.separatrix[-1] + orbit.offset == pytest.approx(1.0 / 3.0, rel=1e-12)


def test_inverse_helper_matches_numpy():
    # (guards _fields: J from the moments, not from satphase's inverse)
    j = symmetric_inverse((2.0, 0.0, 0.0, 1.0, 0.0, 1.5))
    assert j[0] == pytest.approx(0.5) and j[3] == pytest.approx(1.0)


def test_two_equal_moments_with_an_oblique_rotor_never_raise():
    """Two equal moments of J' (a rotated axisymmetric body) with L_o across both: the
    secular equation's inner interval is empty; the analysis still answers (found by the
    property test of physical telemetry)."""
    inertia = np.array([[0.5, 0, 0], [0, 0.66, -0.12], [0, -0.12, 0.59]])
    j = np.linalg.inv(inertia)
    v = j @ np.array([0.25, 0.0, 0.25])
    fields = tuple(float(x) for x in (j[0, 0], j[0, 1], j[0, 2], j[1, 1], j[1, 2], j[2, 2], *v))
    orbit = frozen_orbit(fields, (0.3, -0.2, 0.9))
    solution = _reference(lambda t: inertia, lambda t: np.array([0.25, 0.0, 0.25]),
                          np.array([0.3, -0.2, 0.9]), 1.0)
    period, _ = _reference_loop(solution, lambda t: inertia,
                                lambda t: np.array([0.25, 0.0, 0.25]), 0.0, 100.0)
    assert orbit.period == pytest.approx(period, rel=1e-4)


def _compiled_available() -> bool:
    from satphase.core.kernel import compiled_unavailable
    return compiled_unavailable() is None


@pytest.mark.slow
@pytest.mark.skipif(not _compiled_available(), reason='no compiled kernel built')
@pytest.mark.parametrize('case', ['oblique_0.3', 'rotor_axis_1'])
def test_compiled_kernel_takes_the_gyrostat_rule_bit_for_bit(case, monkeypatch):
    """The compiled path (feed_block, no substeps) gives the reference's states and loops
    exactly, and hands it only the samples whose frozen orbit is stale (plus the warm-up)."""
    if case == 'rotor_axis_1':
        scenario = make_scenario('rotor', {'rotor_axis': [1.0, 0.0, 0.0]})
        samples = scenario.sample(300.0, RATE, START_NS)
        params = scenario.estimator_parameters()
    else:
        lo = CONSTANT[case]
        samples = [TelemetrySample(START_NS + round(k * 1e9 / RATE),
                                   (MOMENTS[0], 0.0, 0.0, MOMENTS[1], 0.0, MOMENTS[2]),
                                   tuple(float(c) for c in lo)) for k in range(3001)]
        params = {'initial_attitude': [0.0, 0.0, 0.0, 1.0], 'initial_angular_velocity': [],
                  'angular_momentum': [float(c) for c in PI0]}
    stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
    inertia = np.array([s.inertia for s in samples], dtype=np.float64)
    internal = np.array([s.internal_momentum for s in samples], dtype=np.float64)

    def run(kernel):
        estimator = AttitudeEstimator(EstimatorConfig.from_parameters({**params,
                                                                       'kernel': kernel}))
        block = estimator.feed_block(stamps, inertia, internal)
        results = block.feed_results(len(samples)) + [estimator.finish()]
        return ([s for r in results for s in r.states], [lp for r in results for lp in r.loops])

    reference = run('python')
    from satphase.core import loops as loops_module
    evaluations = []
    original_orbit = loops_module.frozen_orbit
    monkeypatch.setattr(loops_module, 'frozen_orbit',
                        lambda *a: evaluations.append(1) or original_orbit(*a))
    fed = []
    original_feed = AttitudeEstimator._feed_interpreted
    monkeypatch.setattr(AttitudeEstimator, '_feed_interpreted',
                        lambda self, *a: fed.append(1) or original_feed(self, *a))
    compiled = run('compiled')
    assert compiled == reference
    assert reference[1], 'no loop closed'
    # The stale orbits are evaluated by Python (rules.feed hands them back, FEED_ORBIT), the
    # samples stay with the compiled rules.
    assert evaluations
    assert fed == []


def test_secular_roots_are_the_polynomials_real_roots():
    """rules.secular_roots (bisections) against numpy's roots of the secular equation made a
    polynomial: sum_k u_k^2 prod_(j != k) (d_j - lambda)^2 - l^2 prod_k (d_k - lambda)^2.
    Every real root is found (to 1e-9 relative of the bracket), and every root found is
    one."""
    from array import array

    from satphase.core import rules
    rng = np.random.default_rng(11)
    compared = 0
    for _ in range(300):
        d = np.sort(rng.uniform(-1.0, 1.0, 3))
        u = rng.uniform(-0.5, 0.5, 3) * (rng.random(3) > 0.2)
        if not u.any():
            continue
        norm = float(rng.uniform(0.2, 2.0))
        active = [k for k in range(3) if u[k] != 0.0]
        poly = np.poly1d([0.0])
        for k in active:
            term = np.poly1d([u[k] ** 2])
            for j in active:
                if j != k:
                    term *= np.poly1d([-1.0, d[j]]) ** 2
            poly += term
        whole = np.poly1d([1.0])
        for k in active:
            whole *= np.poly1d([-1.0, d[k]]) ** 2
        poly -= norm * norm * whole
        expected = sorted(r.real for r in poly.roots
                          if abs(r.imag) < 1e-7 * (1.0 + abs(r)) and
                          min(abs(r.real - d[k]) for k in active) > 1e-9)
        roots = array('d', bytes(8 * rules.SECULAR_ROOTS_MAX))
        count = rules.secular_roots(tuple(map(float, d)), tuple(map(float, u)), norm * norm,
                                    norm, roots)
        found = sorted(r for r in roots[:count] if r == r)
        assert len(found) == len(expected), (d, u, norm, found, expected)
        for a, b in zip(found, expected):
            assert abs(a - b) <= 1e-7 * (1.0 + abs(b)), (d, u, norm, found, expected)
        compared += 1
    assert compared > 200
