"""Open arcs, the separatrix crossing and the paper's Section 4 on every scenario (issue 8).

Bars: after a crossing every revolution is a loop with |theta_m - theta_integrated| <= 1e-8;
no stretch longer than 3 rigid-body periods without an event; every bound and condition of
the paper holds on every event, and the predicted regime is the observed one wherever the
paper's conditions apply. Tolerances are given where they are used, with their reason.
"""
import functools
import math

import numpy as np
import pytest
from scipy import integrate, special

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.rigid_body import RigidBodyOrbit, complete_elliptic_k, rigid_body_period
from satphase.core.rotation import (quat_angle_about, quat_between, quat_conjugate, quat_multiply,
                                    wrap_angle)
from satphase.core.scenarios import SCENARIO_NAMES, make_scenario
from satphase.core.types import KIND_LOOP, KIND_OPEN_ARC, TelemetrySample

from core_helpers import feed_all, run_scenario

DURATION = 300.0
RATE = 10.0
#: Gyrostats beyond the scenarios' defaults: a rotor spinning up about axis 1 (its loops
#: then take about 4 rigid-body periods, one of their own orbit's) and about axis 2.
VARIANTS = {
    'rotor_axis_1': ('rotor', {'rotor_axis': [1.0, 0.0, 0.0]}),
    'rotor_axis_2': ('rotor', {'rotor_axis': [0.0, 1.0, 0.0]}),
    'rigid_axis_1': ('rigid', {'initial_angular_velocity': [0.6, 0.0, 0.1]}),
}
CASES = tuple(SCENARIO_NAMES) + tuple(VARIANTS)


def _scenario(case):
    name, overrides = VARIANTS.get(case, (case, {}))
    return make_scenario(name, overrides)


@functools.lru_cache(maxsize=None)
def _run(case):
    scenario = _scenario(case)
    samples, states, loops, estimator = run_scenario(scenario, DURATION, RATE)
    return scenario, samples, states, loops, estimator


def _seconds(stamp_ns, samples):
    return (stamp_ns - samples[0].stamp_ns) * 1e-9


def _rigid_periods_elapsed(scenario, samples, states):
    """int dt / T_RB at each sample (trapezoid), T_RB of the scenario's own inertia (numpy
    eigenvalues, not the estimator's) and of the state's |L| and energy."""
    times = np.array([_seconds(s.stamp_ns, samples) for s in states])
    inertia = scenario.inertia(times)
    rates = []
    for k, state in enumerate(states):
        p = np.array(state.body_momentum)
        energy = 0.5 * p @ np.linalg.solve(inertia[k], p)
        moments = tuple(float(m) for m in np.linalg.eigvalsh(inertia[k]))
        rates.append(1.0 / rigid_body_period(moments, float(p @ p), float(energy)))
    rates = np.array(rates)
    steps = 0.5 * (rates[1:] + rates[:-1]) * np.diff(times)
    return times, np.concatenate([[0.0], np.cumsum(steps)])


# ----------------------------------------------------------------------------- closed forms

def test_elliptic_k_and_period_match_the_closed_forms():
    for m in (0.0, 1e-8, 0.3, 0.9, 0.999999, 1.0 - 1e-12):
        assert complete_elliptic_k(m) == pytest.approx(special.ellipk(m), rel=2e-15)
    assert complete_elliptic_k(1.0) == math.inf
    moments = (1.0, 2.0, 2.5)
    for p in [(0.2, 0.0, 1.0), (0.2, 0.3, -1.0), (1.0, 0.1, 0.3), (-1.0, 0.3, 0.2),
              (0.6, 0.7, 0.05)]:
        orbit = RigidBodyOrbit(moments, p)
        period = rigid_body_period(moments, orbit.momentum_norm ** 2, orbit.energy)
        assert period == pytest.approx(orbit.period, rel=1e-13)
    # On the separatrix the homoclinic orbit never returns; a spin about axis 3 has the
    # period of the small oscillations about it.
    assert rigid_body_period(moments, 1.0, 0.5 / 2.0) == math.inf
    small = 2 * math.pi * 2.5 * math.sqrt(1.0 * 2.0 / (0.5 * 1.5))
    assert rigid_body_period(moments, 1.0, 0.5 / 2.5) == pytest.approx(small, rel=1e-14)


# ----------------------------------------------------------------------------- tiling

@pytest.mark.parametrize('case', [pytest.param(case, marks=pytest.mark.slow)
                                  if case in ('moving_mass', 'rotor_axis_2') else case
                                  for case in CASES])
def test_events_tile_time_and_their_phases_add_up_to_the_rotation_about_L(case):
    scenario, samples, _, loops, _ = _run(case)
    assert loops and loops[0].start_ns == samples[0].stamp_ns
    assert [lp.start_ns for lp in loops[1:]] == [lp.end_ns for lp in loops[:-1]]
    assert [lp.index for lp in loops] == list(range(len(loops)))
    for loop in loops:
        assert loop.kind in (KIND_LOOP, KIND_OPEN_ARC)
        # The formula holds for arcs too (closed by the geodesic): round-off only.
        assert abs(loop.formula_residual) <= 1e-11, loop

    # The total rotation about L: feed again, noting the state where each event ended
    # (the next loop starts there), and chain the closing geodesics' horizontal lifts.
    config = EstimatorConfig.from_parameters(scenario.estimator_parameters())
    estimator = AttitudeEstimator(config)
    assert estimator.feed(samples[0]).states == []   # released with the second sample
    first = None
    ends, events = [], []
    for sample in samples[1:]:
        out = estimator.feed(sample)
        first = first or out.states[0]
        assert len(out.loops) <= 1
        if out.loops:
            record = estimator.loop
            ends.append((record.start_attitude, record.start_momentum))
            events.extend(out.loops)
    assert [e.to_dict() for e in events] == [e.to_dict() for e in loops[:len(events)]]
    lifts = (0.0, 0.0, 0.0, 1.0)
    start_momentum = first.body_momentum
    for _, momentum in ends:
        lifts = quat_multiply(lifts, quat_between(momentum, start_momentum))
        start_momentum = momentum
    end_attitude = ends[-1][0]
    rotation = quat_multiply(quat_multiply(end_attitude, quat_conjugate(lifts)),
                             quat_conjugate(first.attitude))
    spatial = estimator.spatial_momentum
    norm = math.sqrt(sum(c * c for c in spatial))
    angle = quat_angle_about(rotation, tuple(c / norm for c in spatial))
    total = sum(e.theta_m_unwrapped for e in events)
    # Each event's formula holds to ~1e-13 rad; a few tens of them add up.
    assert abs(wrap_angle(total - angle)) <= 1e-11, (total, angle)


# ----------------------------------------------------------------------------- the crossing

def _true_crossing_time(scenario, samples):
    """Where E - |L|^2 / (2 I2) changes sign, from the truth at 1 kHz around the ramp."""
    start = samples[0].stamp_ns
    stamps = [start + k * 10**6 for k in range(0, 25_001)]
    truth = scenario.truth(stamps)
    times = np.array([(s - start) * 1e-9 for s in stamps])
    inertia = scenario.inertia(times)
    excess = np.array([0.5 * np.array(t.body_momentum) @ np.linalg.solve(i, t.body_momentum)
                       - 0.25 * np.dot(t.body_momentum, t.body_momentum)
                       for t, i in zip(truth, inertia)])
    k = int(np.flatnonzero(np.diff(np.sign(excess)))[0])
    return times[k] + (times[k + 1] - times[k]) * excess[k] / (excess[k] - excess[k + 1])


def test_separatrix_crossing_is_an_open_arc_then_every_revolution_a_loop():
    scenario, samples, states, loops, _ = _run('separatrix_crossing')
    arc = loops[0]
    assert arc.kind == KIND_OPEN_ARC and arc.regime == 'separatrix_crossed'
    assert arc.regime_observed == 'separatrix_crossed'
    norm = arc.momentum_norm
    assert arc.separatrix_energy == pytest.approx(norm * norm / (2 * 2.0), rel=1e-14)
    crossing = _seconds(arc.separatrix_crossing_ns, samples)
    # Linear interpolation of E between 10 Hz samples during a 0.5 s-wide ramp: the truth
    # says the error is ~1e-3 s; allow a tenth of the sample interval.
    assert abs(crossing - _true_crossing_time(scenario, samples)) <= 0.01
    assert _seconds(arc.start_ns, samples) < crossing < _seconds(arc.end_ns, samples)
    after = loops[1:]
    # After the deployment (done by 20 s: tanh tail e^-80) the body is rigid.
    final = next(s for s in states if _seconds(s.stamp_ns, samples) >= 40.0)
    orbit = RigidBodyOrbit((1.0, 2.0, 2.99), final.body_momentum)
    revolutions = int((DURATION - _seconds(arc.end_ns, samples)) // orbit.period)
    assert len(after) == revolutions >= 6
    for loop in after:
        assert loop.kind == KIND_LOOP and loop.regime == 'axis_3'
        assert loop.regime_predicted == loop.regime_observed == 'axis_3'
        assert abs(loop.formula_residual) <= 1e-8
        assert abs(wrap_angle(loop.theta_m - loop.theta_integrated)) <= 1e-8
        assert loop.separatrix_crossing_ns is None and loop.closure_gap < 1e-9
        # Loop ends found by re-stepping the integrator: ~1e-9 s on rigid bodies.
        assert abs((loop.end_ns - loop.start_ns) * 1e-9 - orbit.period) <= 1e-6
        assert loop.theta_m == pytest.approx(orbit.montgomery_phase(), abs=1e-8)
    ends = [_seconds(lp.end_ns, samples) for lp in loops]
    assert max(np.diff([0.0] + ends + [DURATION])) <= 60.0


def test_a_rejected_sample_during_an_arc_leaves_no_trace():
    scenario = _scenario('separatrix_crossing')
    samples = scenario.sample(120.0, RATE)
    config = EstimatorConfig.from_parameters(scenario.estimator_parameters())
    _, clean, _ = feed_all(AttitudeEstimator(config), samples)
    bad = TelemetrySample(samples[300].stamp_ns + 1, (float('nan'),) * 6)
    _, dirty, verdicts = feed_all(AttitudeEstimator(config),
                                  samples[:301] + [bad] + samples[301:])
    assert verdicts.count('non_finite') == 1
    assert [lp.to_dict() for lp in dirty] == [lp.to_dict() for lp in clean]
    assert clean[0].kind == KIND_OPEN_ARC


# ----------------------------------------------------------------------------- no silence

@pytest.mark.parametrize('case', CASES)
def test_no_stretch_longer_than_three_rigid_body_periods_without_an_event(case):
    scenario, samples, states, loops, estimator = _run(case)
    if not scenario.internal_momentum(np.array([0.0, DURATION])).any():
        # A rigid body's periods are its closed form's. A gyrostat's are its own orbit's,
        # which may last several rigid-body periods (issue 17): test_core_gyrostat.py
        # checks those loops against an independent reference.
        times, elapsed = _rigid_periods_elapsed(scenario, samples, states)
        marks = [0.0] + [_seconds(lp.end_ns, samples) for lp in loops] + [times[-1]]
        counts = np.diff(np.interp(marks, times, elapsed))
        assert counts.max() <= 3.0, (case, counts)
    # The watchdog counts the same periods (its own eigenvalues, energy at the samples).
    limit = estimator.config.open_arc_periods
    for loop in loops:
        if loop.kind == KIND_OPEN_ARC:
            assert limit <= loop.rigid_body_periods <= limit * 1.02
        else:
            assert loop.rigid_body_periods < limit


def test_gyrostats_report_arcs_where_pi_does_not_return():
    # About axes 1 and 2 the spin-up carries Pi to another orbit: the loop that contains it
    # never returns and ends as one arc, then the new orbit's loops (about axis 1 they take
    # ~4.3 rigid-body periods: one of their own).
    for case, after in (('rotor_axis_2', 6), ('rotor_axis_1', 1)):
        loops = _run(case)[3]
        kinds = [lp.kind for lp in loops]
        assert kinds[:2] == [KIND_LOOP, KIND_OPEN_ARC] and set(kinds[2:]) == {KIND_LOOP}, case
        assert len(kinds) >= 2 + after, case
        assert all(lp.rigid_body_periods == pytest.approx(1.0, abs=0.03) for lp in loops[2:])
        assert all(lp.theta_bound_low is None for lp in loops)


# ----------------------------------------------------------------------------- the paper

@pytest.mark.parametrize('case', CASES)
def test_paper_bounds_and_conditions_hold_on_every_event(case):
    scenario, samples, _, loops, _ = _run(case)
    for loop in loops:
        duration = (loop.end_ns - loop.start_ns) * 1e-9
        assert 0.0 < loop.arc_length <= loop.arc_length_bound, loop
        if loop.theta_bound_low is not None:
            # eq. 'bounding tita': the dynamic part lies between 2 E_min dt/l and 2 E_max
            # dt/l; 1e-12 rad of slack for the quadrature's round-off.
            assert (loop.theta_bound_low - 1e-12 <= loop.theta_m_unwrapped
                    <= loop.theta_bound_high + 1e-12), loop
        gyrostat = scenario.internal_momentum(np.array([0.0, DURATION])).any()
        if gyrostat and loop.regime_predicted not in (None, 'undetermined'):
            # The gyrostat's own rule (issue 17): H clear of its saddle values; the paper's
            # return-time bound and eq. 'angulos' are the rigid body's.
            assert loop.regime_observed in (None, loop.regime_predicted), loop
            if loop.kind == KIND_LOOP:
                assert loop.regime == loop.regime_predicted
            assert loop.return_time_bound is None and loop.azimuth_rate_sign is None
        elif loop.regime_predicted in ('axis_1', 'axis_3'):
            assert loop.regime_observed == loop.regime_predicted, loop
            if loop.kind == KIND_LOOP:
                assert loop.regime == loop.regime_predicted
                assert loop.return_time_bound is not None
                assert duration >= loop.return_time_bound, loop
            # eq. 'angulos': phi monotone about the regime's axis.
            assert loop.azimuth_rate_sign in (-1, 1) and loop.azimuth_reversals == 0, loop
        else:
            assert loop.return_time_bound is None and loop.azimuth_rate_sign is None
        if loop.regime_observed is not None and loop.kind == KIND_LOOP:
            # A closed loop around one axis is seen as such.
            assert loop.regime_observed == loop.regime, loop


def test_paper_conditions_apply_where_they_should():
    predicted = {case: {lp.regime_predicted for lp in _run(case)[3]} for case in CASES}
    assert predicted['rigid'] == predicted['antenna_axis3'] == {'axis_3'}
    assert predicted['rigid_axis_1'] == predicted['antenna_axis1'] == {'axis_1'}
    assert predicted['separatrix_crossing'] == {'undetermined', 'axis_3'}
    # I not diagonal with distinct moments and L_o zero: the paper's case does not apply.
    assert predicted['axisymmetric_expansion'] == {None}
    # L_o not zero: the gyrostat's own regimes (H against its saddle values, issue 17).
    assert predicted['moving_mass'] == predicted['rotor'] == {'axis_3'}
    # About axis 1 the spin-up carries Pi across the separatrix, about axis 2 onto an
    # orbit about axis 2 (stable once the rotor turns).
    assert predicted['rotor_axis_1'] == {'axis_3', 'undetermined', 'axis_1'}
    assert predicted['rotor_axis_2'] == {'axis_3', 'undetermined', 'axis_2'}
    assert {lp.regime_observed for lp in _run('moving_mass')[3]} == {None}
    assert {lp.regime_observed for lp in _run('rotor')[3]} == {'axis_3'}


def test_arc_length_matches_the_closed_form_orbit():
    scenario, _, _, loops, _ = _run('rigid')
    orbit = scenario.orbit()
    moments = np.array(orbit.moments)

    def speed(t):
        pi = orbit.momentum(t)
        return float(np.linalg.norm(np.cross(pi, pi / moments)))

    length = integrate.quad(speed, 0.0, orbit.period, epsabs=1e-13, epsrel=1e-13,
                            limit=500)[0]
    # Trapezoid rule on the substeps (h ~ 0.1 s, |Pi'| smooth over T / 2 pi ~ 4 s):
    # relative error ~ (h / 4)^2 / 12 ~ 5e-5.
    for loop in loops:
        assert loop.arc_length == pytest.approx(length, rel=1e-4)
    # The bound of a rigid body: l^2 T / I1.
    norm = orbit.momentum_norm
    assert loops[0].arc_length_bound == pytest.approx(norm ** 2 * orbit.period / 1.0,
                                                      rel=1e-12)


# ----------------------------------------------------------------------------- slow deformation

def _rigid_phase_at(scenario, states, samples, time):
    """The rigid-body phase of I(time) at the energy of the state at ``time``."""
    state = min(states, key=lambda s: abs(_seconds(s.stamp_ns, samples) - time))
    p = np.array(state.body_momentum)
    moments = np.diag(scenario.inertia(np.array([_seconds(state.stamp_ns, samples)]))[0])
    energy = 0.5 * p @ (p / moments)
    norm2 = p @ p
    # The same |L| and E on the orbit's crossing of the 1-3 plane.
    p1 = math.sqrt((2 * energy - norm2 / moments[2]) / (1 / moments[0] - 1 / moments[2]))
    return RigidBodyOrbit(tuple(moments), (p1, 0.0, math.sqrt(norm2 - p1 * p1))
                          ).montgomery_phase()


@pytest.mark.slow
def test_slow_deployment_converges_to_the_rigid_body_phase():
    """The antenna (I3 2.5 -> 2.9) deployed over a width W: the loop in progress at the
    ramp's centre, against the rigid-body phase of the instantaneous inertia at the loop's
    energy. Measured: at the loop's start the difference halves as W doubles (first order,
    rate ~1.0: the inertia changes by dI/dt x T over a loop); at its midpoint the first
    order cancels (rate ~2 for W >= 60 s)."""
    widths = (15.0, 30.0, 60.0, 120.0, 240.0)
    at_start, at_middle = [], []
    for width in widths:
        centre = 4.0 * width
        scenario = make_scenario('antenna_axis3', {'deploy_center': centre,
                                                   'deploy_width': width})
        samples, states, loops, _ = run_scenario(scenario, centre + 60.0, RATE)
        loop = next(lp for lp in loops if _seconds(lp.end_ns, samples) > centre)
        start, end = _seconds(loop.start_ns, samples), _seconds(loop.end_ns, samples)
        at_start.append(abs(wrap_angle(
            loop.theta_m - _rigid_phase_at(scenario, states, samples, start))))
        at_middle.append(abs(wrap_angle(
            loop.theta_m - _rigid_phase_at(scenario, states, samples, 0.5 * (start + end)))))
    rate_start = -np.polyfit(np.log(widths), np.log(at_start), 1)[0]
    rate_middle = -np.polyfit(np.log(widths[2:]), np.log(at_middle[2:]), 1)[0]
    print(f'slow deformation: |theta_m - theta_RB| at the loop start {at_start} '
          f'(rate {rate_start:.2f}), at its midpoint {at_middle} (rate {rate_middle:.2f})')
    assert all(b < a for a, b in zip(at_start, at_start[1:]))
    assert 0.85 <= rate_start <= 1.15
    assert rate_middle >= 1.5 and at_middle[-1] <= 3e-4
