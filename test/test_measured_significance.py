"""The measured-attitude check as a test of significance (issue 22 item 4), with the real
estimator, the real pipeline and the reference propagator.

Case: the boom deployment (antenna_axis3, I3 from 2.5 to 2.9 kg m^2 around 60 s), telemetry
at 10 Hz carrying white noise of 1e-6 (kg m^2 per inertia entry, kg m^2/s per L_o
component), a 4 Hz star tracker with 1e-5 rad per axis; both levels stated
(``inertia_noise``, ``internal_momentum_noise``, ``measured_attitude_noise``). The
prediction's part (turn_sigma ~1.1e-5 to 1.3e-5 rad) and the tracker's (phase_noise_gain x
1e-5, ~1.2e-5 rad) are of the same size, so the spread checks their combination, not one alone.

* Consistent: the tracker follows the scenario's truth (DOP853, ~2e-11 rad), telemetry =
  the truth's plus noise; the phase residuals stay within 5 sigma.
* Anomaly: the boom sticks at 107 s (the tracker follows
  :class:`satphase.core.scenarios.StoppedDeformation`) while the telemetry says it deploys
  on: the first loop after the stop (it ends 10 s later) is 22 to 27 sigma off over 24
  seeds, though only ~4e-4 rad, below the default 1e-3 rad floor; the loop after it is
  1.5e-3 rad. And the reverse (the telemetry of the stuck boom, the body deploying on):
  22 sigma at the same loop.
* The sigma against the seeds' spread (slow): 24 seeds of both noises.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from satphase.core.report import LEVEL_OK, LEVEL_WARN, loop_check_status
from satphase.core.rotation import quat_from_rotvec, quat_multiply, quat_normalize
from satphase.core.scenarios import (SIMULATION_EPOCH_NS, StoppedDeformation, make_scenario,
                                     measured_attitudes)
from satphase.io import messages as M
from satphase.replay import ReplayOutcome, replay_telemetry

EPOCH = SIMULATION_EPOCH_NS
SCENARIO = make_scenario('antenna_axis3')
DURATION = 145.0            # six loops (ends at 27, 53, 76, 96, 117, 138 s)
RATE = 10.0
TRACKER_RATE = 4.0
TRACKER_NOISE = 1e-5        # rad per axis
TELEMETRY_NOISE = 1e-6      # kg m^2 per inertia entry, kg m^2/s per L_o component
STOP = 107.0                # s: the boom sticks
SIGMAS = 5.0                # residual_warn_sigmas (the default)
STATED = dict(SCENARIO.estimator_parameters(), closure_gap_warn=1.0,
              inertia_noise=TELEMETRY_NOISE, internal_momentum_noise=TELEMETRY_NOISE,
              measured_attitude_noise=TRACKER_NOISE)
#: The floors at 0: the significance test alone.
NO_FLOORS = dict(STATED, phase_residual_warn=0.0, attitude_residual_warn=0.0)


@pytest.fixture(scope='module')
def inputs() -> dict[str, Any]:
    blocks = list(SCENARIO.sample_arrays(DURATION, RATE, EPOCH))
    stopped = list(StoppedDeformation(SCENARIO, STOP).sample_arrays(DURATION, RATE, EPOCH))
    return {
        # the reverse anomaly: the telemetry of a boom stuck at STOP, the body deploying on
        'stopped_inertia': np.concatenate([b[1] for b in stopped]),
        'stopped_internal': np.concatenate([b[2] for b in stopped]),
        'stamps': np.concatenate([b[0] for b in blocks]),
        'inertia': np.concatenate([b[1] for b in blocks]),
        'internal': np.concatenate([b[2] for b in blocks]),
        'truth': measured_attitudes(SCENARIO, EPOCH, DURATION, TRACKER_RATE),
        'stuck': measured_attitudes(SCENARIO, EPOCH, DURATION, TRACKER_RATE,
                                    anomaly_stop_time=STOP),
    }


def _run(inputs: dict[str, Any], seed: int, stuck: bool, params: dict[str, Any],
         reverse: bool = False) -> ReplayOutcome:
    """One seed: noisy telemetry, noisy tracker (of the stuck body or the truth), each
    measurement after the last sample stamped at or before it (as the simulator does).
    ``reverse``: the telemetry of the stuck boom, the tracker of the truth."""
    rng = np.random.default_rng(2200 + seed)
    which = 'stopped_' if reverse else ''
    inertia = inputs[which + 'inertia'] + TELEMETRY_NOISE * rng.standard_normal(
        inputs['inertia'].shape)
    internal = inputs[which + 'internal'] + TELEMETRY_NOISE * rng.standard_normal(
        inputs['internal'].shape)
    stuck = stuck and not reverse
    draws = TRACKER_NOISE * rng.standard_normal((len(inputs['truth']), 3))
    tracker = [(stamp, quat_normalize(quat_multiply(q, quat_from_rotvec(tuple(draw)))))
               for (stamp, q), draw in zip(inputs['stuck' if stuck else 'truth'],
                                           draws.tolist())]
    halves: list[tuple[str, int, str, Any]] = []
    k = 0
    for stamp, i6, lo in zip(inputs['stamps'].tolist(), inertia.tolist(), internal.tolist()):
        halves.append((M.TOPIC_INERTIA, stamp, 'body', i6))
        halves.append((M.TOPIC_INTERNAL_MOMENTUM, stamp, 'body', lo))
        while k < len(tracker) and tracker[k][0] <= stamp:
            halves.append((M.TOPIC_MEASURED_ATTITUDE, tracker[k][0], 'inertial', tracker[k][1]))
            k += 1
    halves += [(M.TOPIC_MEASURED_ATTITUDE, s, 'inertial', q) for s, q in tracker[k:]]
    return replay_telemetry(halves, params)


def _z(loop: Any) -> float:
    return abs(loop.phase_residual) / loop.phase_residual_sigma


def _first_after_stop(checks: list[Any]) -> int:
    return next(i for i, loop in enumerate(checks) if loop.end_ns > EPOCH + STOP * 1e9)


def test_each_residual_gets_its_combined_sigma_and_the_consistent_case_stays_within(inputs):
    out = _run(inputs, 0, False, NO_FLOORS)
    checks = out.loop_checks
    assert len(checks) == 6
    for loop in checks:
        # the one formula (docs/measured_attitude.md), to round-off
        expected = math.hypot(loop.turn_sigma, loop.phase_noise_gain * TRACKER_NOISE)
        assert 0.0 < loop.turn_sigma < loop.theta_m_sigma
        assert loop.phase_residual_sigma == pytest.approx(expected, rel=1e-15)
        assert _z(loop) < SIGMAS, loop
        level, _name, message, values = loop_check_status(loop, 0.0, SIGMAS)
        assert level == LEVEL_OK and values[-2:] == [('turn_sigma', repr(loop.turn_sigma)),
                                                     ('phase_residual_sigma', repr(expected))]
        assert 'sigma' in message
    # Every attitude residual has a sigma: at least the tracker's (its ellipsoid contains
    # the noise's sphere), and (angle/sigma)^2 is chi-square(3) for a right C: above 25 with
    # probability 1.5e-5 each, 581 residuals.
    assert len(out.residuals) == 581
    sigmas = np.array([r.sigma for r, _ in out.residuals])
    angles = np.array([r.angle for r, _ in out.residuals])
    assert (sigmas >= TRACKER_NOISE * (1.0 - 1e-12)).all()
    assert (angles / sigmas).max() < SIGMAS
    summary = out.measured
    assert summary['phase_warnings'] == 0 and summary['residuals_above_warn'] == 0
    assert summary['max_phase_residual_sigmas'] == max(_z(loop) for loop in checks)
    assert summary['max_residual_sigmas'] == (angles / sigmas).max()
    assert summary['residual_warn_sigmas'] == SIGMAS
    assert summary['measured_attitude_noise'] == TRACKER_NOISE


def test_without_a_noise_stated_nothing_changes(inputs):
    plain = dict(STATED, inertia_noise=0.0, internal_momentum_noise=0.0,
                 measured_attitude_noise=0.0)
    out = _run(inputs, 0, False, plain)
    assert all(loop.phase_residual_sigma is None for loop in out.loop_checks)
    assert all(r.sigma is None for r, _ in out.residuals)
    assert not {'max_residual_sigmas', 'max_phase_residual_sigmas', 'residual_warn_sigmas',
                'measured_attitude_noise'} & set(out.measured)
    _level, _name, _message, values = loop_check_status(out.loop_checks[0], 1e-3, SIGMAS)
    assert 'phase_residual_sigma' not in dict(values)


def test_the_stuck_boom_exceeds_five_sigma_at_the_first_loop_after_the_stop(inputs):
    out = _run(inputs, 0, True, NO_FLOORS)
    checks = out.loop_checks
    first = _first_after_stop(checks)
    assert all(_z(loop) < SIGMAS for loop in checks[:first])
    # 25.4 sigma measured (3.9e-4 rad); the 24 seeds of the slow test give 22.4 to 26.9
    assert _z(checks[first]) > 3 * SIGMAS
    assert loop_check_status(checks[first], 0.0, SIGMAS)[0] == LEVEL_WARN
    assert out.measured['first_phase_warning_ns'] == checks[first].end_ns
    # The floor: with the default 1e-3 rad, that loop (3.9e-4 rad) does not warn, though
    # reported at its 25 sigma; the next one (1.5e-3 rad, 96 sigma) does.
    assert abs(checks[first].phase_residual) < 1e-3
    floored = _run(inputs, 0, True, STATED)
    again = floored.loop_checks
    assert [loop.phase_residual for loop in again] == [loop.phase_residual for loop in checks]
    assert loop_check_status(again[first], 1e-3, SIGMAS)[0] == LEVEL_OK
    assert loop_check_status(again[first + 1], 1e-3, SIGMAS)[0] == LEVEL_WARN
    assert floored.measured['first_phase_warning_ns'] == again[first + 1].end_ns


def test_the_reverse_telemetry_stuck_while_the_boom_deploys_also_exceeds_five_sigma(inputs):
    # The telemetry reports the boom stopping at 107 s, the body deploys on: 22.4 sigma
    # (3.4e-4 rad) at the first loop after the stop, measured; the loops before within 5.
    out = _run(inputs, 0, True, NO_FLOORS, reverse=True)
    checks = out.loop_checks
    first = _first_after_stop(checks)
    assert all(_z(loop) < SIGMAS for loop in checks[:first])
    assert _z(checks[first]) > 3 * SIGMAS
    assert out.measured['first_phase_warning_ns'] == checks[first].end_ns


#: Monte Carlo: 24 seeds.
SEEDS = 24
#: Measurement stamps (s) where the attitude residuals' mean NEES is taken.
NEES_TIMES = (10.0, 30.0, 60.0, 90.0, 120.0, 140.0)
#: Issue 22's NEES bar: with 24 seeds, sum (angle/sigma)^2 = sum r^T C^-1 r is chi-square(72)
#: for a right C: mean / 3 within 0.70 to 1.35 with 95 %, outside 0.6 to 1.6 with 0.4 % per
#: time (union bound over 6 times: 2.2 %); a C off by 2 in variance fails with 89 % per time.
NEES_LOW, NEES_HIGH = 0.6, 1.6
#: The seeds' RMS of phase_residual (about 0: the truth is the reference) over the reported
#: sigma, loop by loop: chi(24)/sqrt(24) if the sigma is right, outside 1/1.5 to 1.5 with
#: 0.8 % per loop (6 loops: under 5 %, the fixed seeds pass); the issue's factor 1.5.
SPREAD_FACTOR = 1.5
#: Pooled over the 6 x 24 checks, mean z^2: chi-square(144) / 144 for a right sigma if the
#: loops were independent (95 %: 0.78 to 1.24); consecutive loops share their boundary's
#: measurement noise and telemetry, so fewer degrees of freedom: the NEES bar's 0.6 to 1.6.
POOLED_LOW, POOLED_HIGH = 0.6, 1.6


@pytest.mark.slow
def test_monte_carlo_the_sigmas_match_the_seeds_spread_and_the_anomaly_bar(inputs):
    consistent = [_run(inputs, seed, False, NO_FLOORS) for seed in range(SEEDS)]
    residual = np.array([[loop.phase_residual for loop in out.loop_checks]
                         for out in consistent])
    sigma = np.array([[loop.phase_residual_sigma for loop in out.loop_checks]
                      for out in consistent])
    ratio = np.sqrt((residual ** 2).mean(axis=0)) / sigma.mean(axis=0)
    pooled = float(((residual / sigma) ** 2).mean())
    stamps = np.array([r.stamp_ns for r, _ in consistent[0].residuals])
    picks = [int(np.searchsorted(stamps, EPOCH + round(t * 1e9))) for t in NEES_TIMES]
    nees = np.array([[(out.residuals[i][0].angle / out.residuals[i][0].sigma) ** 2
                      for i in picks] for out in consistent]).mean(axis=0) / 3.0
    stuck = [_run(inputs, seed, True, NO_FLOORS) for seed in range(SEEDS)]
    first = _first_after_stop(stuck[0].loop_checks)
    z_first = np.array([_z(out.loop_checks[first]) for out in stuck])
    z_before = max(_z(loop) for out in stuck for loop in out.loop_checks[:first])
    print(f'phase: seeds RMS / sigma per loop {np.round(ratio, 3)}, pooled mean z^2 '
          f'{pooled:.3f}, max |z| {np.abs(residual / sigma).max():.2f}; attitude residual '
          f'mean NEES / 3 at {NEES_TIMES} s: {np.round(nees, 3)}; stuck boom: first loop '
          f'after the stop {z_first.min():.2f} to {z_first.max():.2f} sigma, loops before '
          f'it at most {z_before:.2f}')
    assert ((1.0 / SPREAD_FACTOR <= ratio) & (ratio <= SPREAD_FACTOR)).all(), ratio
    assert POOLED_LOW <= pooled <= POOLED_HIGH, pooled
    assert ((NEES_LOW <= nees) & (nees <= NEES_HIGH)).all(), nees
    # the bar: every consistent loop within 5 sigma; the stuck boom's first loop beyond it
    assert np.abs(residual / sigma).max() < SIGMAS
    assert all(out.measured['phase_warnings'] == 0 for out in consistent)
    assert z_first.min() > SIGMAS and z_before < SIGMAS
    assert all(out.measured['first_phase_warning_ns'] == out.loop_checks[first].end_ns
               for out in stuck)
