"""The attitude estimator shared by the live node and the offline replay.

Feed telemetry samples in arrival order; get the state at each accepted sample and an event
at each closed loop of the body angular momentum Pi. No ROS, no I/O, no wall clock: the same
input gives bit-identical output.

Physics (PHYSICS.md): L = R Pi is constant; R' = R hat(omega_B) with
omega_B = I^-1(t) (R^T L - L_o(t)), integrated by RKMK (:mod:`satphase.core.integrator`)
with adaptive substeps inside each telemetry interval. I^-1(t) and I^-1 L_o (t) are
interpolated by Lagrange polynomials over the newest samples (causal) or, with a
look-ahead, over samples on both sides.

Loops: a loop starts at the first accepted sample, the next where the last closed. It closes
at the first return of Pi to its start point: the first local minimum of |Pi(t) - Pi(t1)|
(root of (Pi - Pi1) . Pi' located inside the step by re-stepping, i.e. with the integrator's
own dense output) whose gap is below ``loop_closure_fraction`` of the loop's largest
excursion. A non-zero gap is closed by the geodesic from Pi(t2) back to Pi(t1) and, on the
attitude side, by its horizontal lift (the minimal body rotation taking Pi(t2) to Pi(t1)),
so the generalized Montgomery formula holds exactly for the closed curve; the three phases
come from independent data:
- ``theta_geometric = -Lambda``: solid angle enclosed by the Pi curve (quadrature of a
  monopole potential along the steps, the Dirac string moved away from the curve by a gauge
  change when needed, plus the closing geodesic triangle);
- ``theta_dynamic = (1/|L|) int omega_B . Pi dt`` (quadrature along the steps);
- ``theta_integrated``: angle of R(t2) G^T R(t1)^T about L/|L| from the attitude alone.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from satphase.core.config import EstimatorConfig
from satphase.errors import IntegrationError
from satphase.core.inertia import symmetric_apply, symmetric_eigenvalues, symmetric_inverse
from satphase.core.integrator import COMPILED_STEPS, TABLEAUS, StepResult
from satphase.core.interpolation import WeightCache, conditioned_stencil, lagrange_weights
from satphase.core.rotation import (quat_angle_about, quat_between, quat_conjugate,
                                    quat_from_rotvec, quat_multiply, quat_normalize,
                                    quat_rotate, quat_rotate_inverse, triangle_solid_angle,
                                    wrap_angle)
from satphase.core.types import (REASON_INTEGRATION_FAILED, REASON_NON_FINITE,
                                 REASON_NOT_POSITIVE_DEFINITE,
                                 REASON_OUT_OF_ORDER, REASON_TRIANGLE_INEQUALITY, FeedResult,
                                 Inertia6, LoopEvent, Quaternion, StateOutput, TelemetrySample,
                                 Vector3)

_NS = 1e-9
_SAFETY = 0.9
_GROW_MAX = 5.0
_SHRINK_MIN = 0.2
#: integrator 'auto': intervals turning the body less than this (rad) use dopri5.
_AUTO_DOPRI5_TURN = 0.02
#: Switch the solid-angle gauge when the curve comes within 60 degrees of the Dirac string.
_GAUGE_SWITCH = 0.5


@dataclass(frozen=True)
class _Sample:
    stamp_ns: int
    fields: tuple[float, ...]          # (J six entries, v = J L_o), J = I^-1
    separatrix_inverse: float          # 1 / I2 (middle principal moment), 1/(kg m^2)
    internal_norm: float               # |L_o|, kg m^2/s


_NO_VALUES = ((0.0,) * 6, (0.0,) * 3, 0.0)


def _inspect(sample: TelemetrySample, triangle_tolerance: float
             ) -> tuple[tuple[str, str] | None, Inertia6, Vector3, float]:
    """(problem, inertia, internal momentum, middle principal moment) of a sample.

    ``problem`` is (reason, detail) if the sample is physically invalid (stamps are not
    checked here), else None and the values are the sample's, as floats.
    """
    try:
        inertia = tuple([float(v) for v in sample.inertia])
        internal = tuple([float(v) for v in sample.internal_momentum])
    except (TypeError, ValueError):
        return (REASON_NON_FINITE, 'telemetry values must be numbers'), *_NO_VALUES
    if len(inertia) != 6 or len(internal) != 3:
        return ((REASON_NON_FINITE, 'inertia needs 6 entries and internal momentum 3'),
                *_NO_VALUES)
    # A finite sum means every term is finite (NaN and inf propagate); else look closer.
    if not math.isfinite(sum(inertia) + sum(internal)) and not all(
            math.isfinite(v) for v in inertia + internal):
        return (REASON_NON_FINITE, f'non-finite value in {inertia + internal!r}'), *_NO_VALUES
    low, mid, high = symmetric_eigenvalues(inertia)  # type: ignore[arg-type]
    problem = None
    if not (low > 1e-12 * abs(high)) or low <= 0.0:
        problem = (REASON_NOT_POSITIVE_DEFINITE,
                   f'principal moments {low!r}, {mid!r}, {high!r} kg m^2 are not all positive')
    elif low + mid < high * (1.0 - triangle_tolerance):
        problem = (REASON_TRIANGLE_INEQUALITY,
                   f'principal moments {low!r} + {mid!r} < {high!r} kg m^2 (no physical body)')
    return problem, inertia, internal, mid  # type: ignore[return-value]


class _Loop:
    """Running sums of the loop in progress (memory independent of the loop length)."""

    __slots__ = ('index', 'start_time', 'start_ns', 'start_attitude', 'start_momentum',
                 'start_direction', 'gauge', 'solid', 'dynamic', 'energy_min', 'energy_max',
                 'max_gap2', 'last_g', 'internal_max', 'regime_sign', 'crossed')

    def __init__(self, index: int, time: float, stamp_ns: int, attitude: Quaternion,
                 momentum: Vector3, momentum_norm: float, energy: float, regime_sign: int,
                 internal_norm: float) -> None:
        self.index = index
        self.start_time = time
        self.start_ns = stamp_ns
        self.start_attitude = attitude
        self.start_momentum = momentum
        inv = 1.0 / momentum_norm
        self.start_direction = (momentum[0] * inv, momentum[1] * inv, momentum[2] * inv)
        self.gauge = self.start_direction
        self.solid = 0.0
        self.dynamic = 0.0
        self.energy_min = energy
        self.energy_max = energy
        self.max_gap2 = 0.0
        self.last_g = 0.0
        self.internal_max = internal_norm
        self.regime_sign = regime_sign
        self.crossed = False


_LOOP_FIELDS = operator.attrgetter(*_Loop.__slots__)


class AttitudeEstimator:
    """Predicts R(t), Pi(t), omega_B(t) and per-loop phases from telemetry samples.

    Usage: ``feed(sample)`` for each sample in arrival order, ``finish()`` at the end of a
    stream (releases outputs held back by a look-ahead). A rejected sample leaves every
    part of the state untouched.
    """

    def __init__(self, config: EstimatorConfig) -> None:
        self._cache = WeightCache()
        self.reset(config)

    # ------------------------------------------------------------------ public API
    def reset(self, config: EstimatorConfig | None = None) -> None:
        """Forget the state; the next accepted sample re-initialises (counters are kept
        only if this is not the first call)."""
        if config is not None:
            self.config = config
        self._auto = self.config.integrator == 'auto'
        self._select_tableau('dop853' if self._auto else self.config.integrator)
        self._order = self.config.interpolation_order
        self._lookahead = min(self.config.interpolation_lookahead, max(self._order - 2, 0))
        self._samples: deque[_Sample] = deque(maxlen=self._order + self._lookahead + 1)
        self._first_index = 0           # absolute index of self._samples[0]
        self._count = 0                 # samples in the current run (absolute count)
        self._next_end = 1              # absolute index of the next interval end to integrate
        self._origin_ns: int | None = None
        self._attitude: Quaternion = (0.0, 0.0, 0.0, 1.0)
        self._momentum: Vector3 = (0.0, 0.0, 0.0)
        self._spatial: Vector3 = (0.0, 0.0, 0.0)
        self._norm = 0.0
        self._time = 0.0
        self._step_guess: float | None = None
        self._loop: _Loop | None = None
        self._energy = 0.0
        if not hasattr(self, 'accepted'):
            self.accepted = 0
            self.rejections: dict[str, int] = {}
            self.loops_closed = 0
            self.last_loop: LoopEvent | None = None
            self.substeps = 0
            self.rejected_substeps = 0
            self.gauge_changes = 0
        self.last_stamp_ns: int | None = None

    @property
    def initialized(self) -> bool:
        """True once a first sample has set the initial state."""
        return self._origin_ns is not None

    @property
    def spatial_momentum(self) -> Vector3:
        """L (inertial frame, kg m^2/s), constant once initialised."""
        return self._spatial

    def feed(self, sample: TelemetrySample) -> FeedResult:
        """Validate and integrate one sample; see :class:`FeedResult`."""
        problem, inertia, internal, middle = _inspect(sample, self.config.triangle_tolerance)
        if problem is None and self.last_stamp_ns is not None and \
                sample.stamp_ns <= self.last_stamp_ns:
            problem = (REASON_OUT_OF_ORDER,
                       f'stamp {sample.stamp_ns} ns is not after the last accepted '
                       f'{self.last_stamp_ns} ns')
        if problem is not None:
            reason, detail = problem
            self.rejections[reason] = self.rejections.get(reason, 0) + 1
            return FeedResult(False, reason, detail)
        snapshot = self._snapshot()
        self.accepted += 1
        self.last_stamp_ns = sample.stamp_ns
        result = FeedResult(True)
        entry = self._prepare(sample.stamp_ns, inertia, internal, middle)
        if self._origin_ns is None:
            self._initialise(entry, sample, result)
            return result
        try:
            self._append_and_integrate(entry, result)
        except IntegrationError as err:
            # Transactional: the sample is rejected and the state is as before it came.
            self._restore(snapshot)
            self.rejections[REASON_INTEGRATION_FAILED] = \
                self.rejections.get(REASON_INTEGRATION_FAILED, 0) + 1
            return FeedResult(False, REASON_INTEGRATION_FAILED, str(err))
        return result

    def _append_and_integrate(self, entry: _Sample, result: FeedResult) -> None:
        if len(self._samples) == self._samples.maxlen:
            self._first_index += 1  # the deque drops its oldest sample on this append
        self._samples.append(entry)
        self._count += 1
        # Warm-up: the first intervals wait until a full stencil of samples is in (a one-time
        # latency of order - 2 samples), so they get the same order as every later interval;
        # a 2-point (linear) first interval alone would cost ~1e-6 rad at 10 Hz.
        if self._count >= self._order:
            while self._next_end <= self._count - 1 - self._lookahead:
                self._integrate_interval(self._next_end, self._count - 1, result)
                self._next_end += 1

    def _snapshot(self) -> tuple:
        # The loop object is mutated in place (or replaced when it closes): keep it and its
        # field values, so a rollback can put both back.
        loop = self._loop
        loop_fields = _LOOP_FIELDS(loop) if loop is not None else None
        return (self._attitude, self._momentum, self._time, self._step_guess, self._energy, loop,
                loop_fields, self._next_end, self._count, self._first_index,
                tuple(self._samples), self.last_stamp_ns, self.accepted, self.loops_closed,
                self.last_loop)

    def _restore(self, snapshot: tuple) -> None:
        (self._attitude, self._momentum, self._time, self._step_guess, self._energy, self._loop,
         loop_fields, self._next_end, self._count, self._first_index, samples,
         self.last_stamp_ns, self.accepted, self.loops_closed, self.last_loop) = snapshot
        if self._loop is not None:
            for name, value in zip(_Loop.__slots__, loop_fields):
                setattr(self._loop, name, value)
        self._samples.clear()
        self._samples.extend(samples)

    def finish(self) -> FeedResult:
        """End of stream: integrate the intervals a look-ahead was holding back."""
        result = FeedResult(True)
        while self._origin_ns is not None and self._next_end <= self._count - 1:
            try:
                self._integrate_interval(self._next_end, self._count - 1, result)
            except IntegrationError as err:
                self.rejections[REASON_INTEGRATION_FAILED] = \
                    self.rejections.get(REASON_INTEGRATION_FAILED, 0) + 1
                result.reason, result.detail = REASON_INTEGRATION_FAILED, str(err)
                break
            self._next_end += 1
        return result

    def run(self, samples) -> tuple[list[StateOutput], list[LoopEvent]]:
        """Feed every sample, then finish; returns all states and loops (for offline use)."""
        states: list[StateOutput] = []
        loops: list[LoopEvent] = []
        for sample in samples:
            out = self.feed(sample)
            states.extend(out.states)
            loops.extend(out.loops)
        out = self.finish()
        states.extend(out.states)
        loops.extend(out.loops)
        return states, loops

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _prepare(stamp_ns: int, inertia: Inertia6, internal: Vector3, middle: float) -> _Sample:
        inverse = symmetric_inverse(inertia)
        v = symmetric_apply(inverse, internal)
        return _Sample(stamp_ns, inverse + v, 1.0 / middle,
                       math.sqrt(internal[0] ** 2 + internal[1] ** 2 + internal[2] ** 2))

    def _initialise(self, entry: _Sample, sample: TelemetrySample, result: FeedResult) -> None:
        config = self.config
        attitude = quat_normalize(config.initial_attitude)  # type: ignore[arg-type]
        if config.initial_angular_velocity:
            inertia = tuple(float(v) for v in sample.inertia)
            momentum = symmetric_apply(inertia, config.initial_angular_velocity)  # type: ignore
            lo = sample.internal_momentum
            momentum = (momentum[0] + lo[0], momentum[1] + lo[1], momentum[2] + lo[2])
            spatial = quat_rotate(attitude, momentum)
        else:
            spatial = config.angular_momentum  # type: ignore[assignment]
        self._origin_ns = sample.stamp_ns
        self._attitude = attitude
        self._spatial = tuple(float(c) for c in spatial)  # type: ignore[assignment]
        self._norm = math.sqrt(sum(c * c for c in self._spatial))
        self._momentum = quat_rotate_inverse(attitude, self._spatial)
        self._time = 0.0
        self._samples.clear()
        self._samples.append(entry)
        self._first_index = 0
        self._count = 1
        self._next_end = 1
        omega, energy = self._omega_energy(entry.fields, self._momentum)
        self._energy = energy
        self._start_loop(sample.stamp_ns, energy, entry)
        result.states.append(StateOutput(sample.stamp_ns, attitude, self._momentum, omega))

    def _regime_sign(self, energy: float, separatrix_inverse: float) -> int:
        separatrix = 0.5 * self._norm * self._norm * separatrix_inverse
        return 1 if energy > separatrix else -1

    def _start_loop(self, stamp_ns: int, energy: float, entry: _Sample) -> None:
        if self._norm <= 0.0:
            self._loop = None  # L = 0: no phase, purely geometric motion (no loops)
            return
        index = 0 if self._loop is None else self._loop.index + 1
        self._loop = _Loop(index, self._time, stamp_ns, self._attitude, self._momentum,
                           self._norm, energy, self._regime_sign(energy, entry.separatrix_inverse),
                           entry.internal_norm)

    @staticmethod
    def _omega_energy(fields, momentum: Vector3) -> tuple[Vector3, float]:
        jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
        px, py, pz = momentum
        jpx = jxx * px + jxy * py + jxz * pz
        jpy = jxy * px + jyy * py + jyz * pz
        jpz = jxz * px + jyz * py + jzz * pz
        energy = 0.5 * (jpx * px + jpy * py + jpz * pz)
        return (jpx - vx, jpy - vy, jpz - vz), energy

    def _stencil(self, end: int, last: int) -> tuple[list[_Sample], int]:
        first = max(0, last - self._order + 1)
        lo = first - self._first_index
        stencil = [self._samples[i] for i in range(lo, last - self._first_index + 1)]
        return stencil, end - 1 - first

    def _stage_fields(self, nodes: tuple[float, ...], values: np.ndarray, s_a: float,
                      s_b: float, cached: bool) -> list[list[float]]:
        if cached:
            weights = self._cache.get(nodes, (s_a, s_b), self._tableau.c)
        else:
            points = tuple(s_a + c * (s_b - s_a) for c in self._tableau.c)
            weights = lagrange_weights(nodes, points)
        return (weights @ values).tolist()

    def _integrate_interval(self, end: int, last: int, result: FeedResult) -> None:
        stencil, left = self._stencil(end, last)
        t_left_ns = stencil[left].stamp_ns
        t_right_ns = stencil[left + 1].stamp_ns
        span_ns = t_right_ns - t_left_ns
        nodes = tuple((s.stamp_ns - t_left_ns) / span_ns for s in stencil)
        kept = conditioned_stencil(nodes)
        if len(kept) < len(nodes):   # a gap in the telemetry: lower the order, stay sane
            nodes = tuple(nodes[i] for i in kept)
            left = kept.index(left)
            stencil = [stencil[i] for i in kept]
        values = np.array([s.fields for s in stencil])
        span = span_ns * _NS
        t_left = (t_left_ns - self._origin_ns) * _NS  # type: ignore[operator]
        tolerance = self.config.integration_tolerance
        wx, wy, wz = self._omega_energy(stencil[left].fields, self._momentum)[0]
        speed = math.sqrt(wx * wx + wy * wy + wz * wz) + 1e-300
        if self._auto:
            # Short intervals (high-rate telemetry) need no 8th order: 5(4) has 7 stages
            # instead of 13 and, below this turn angle, stays far under the tolerance.
            self._select_tableau('dopri5' if span * speed < _AUTO_DOPRI5_TURN else 'dop853')
        exponent = 1.0 / (self._tableau.error_order + 1)
        if self._step_guess is None:
            self._step_guess = min(span, 0.1 / speed)
        s = 0.0
        substeps = 0
        right_entry = stencil[left + 1]
        while s < 1.0:
            remaining = 1.0 - s
            pieces = max(1, math.ceil(remaining * span / self._step_guess - 1e-9))
            s_b = 1.0 if pieces == 1 else s + remaining / pieces
            h = (s_b - s) * span
            fields = self._stage_fields(nodes, values, s, s_b, cached=(s == 0.0 and s_b == 1.0))
            step = self._take_step(h, fields)
            substeps += 1
            if substeps > self.config.max_substeps:
                raise IntegrationError(f'more than max_substeps={self.config.max_substeps} '
                                       'substeps in one telemetry interval')
            factor = (_SAFETY * (tolerance / step.error) ** exponent if step.error > 0
                      else _GROW_MAX)
            if step.error > tolerance and h > 1e-12:
                self.rejected_substeps += 1
                self._step_guess = h * max(_SHRINK_MIN, factor)
                continue
            self.substeps += 1
            self._step_guess = h * min(_GROW_MAX, max(_SHRINK_MIN, factor))
            advanced = self._advance(step)
            closed_at = self._try_close(advanced, h, fields[-1], nodes, values, s, span, t_left,
                                        right_entry, result)
            if closed_at is not None:
                s = closed_at
                continue
            self._commit(step, advanced, fields[-1], t_left + s_b * span if s_b < 1.0 else
                         (t_right_ns - self._origin_ns) * _NS)  # type: ignore[operator]
            s = s_b
        omega, energy = self._omega_energy(right_entry.fields, self._momentum)
        if self._loop is not None:
            self._loop.internal_max = max(self._loop.internal_max, right_entry.internal_norm)
            if self._regime_sign(energy, right_entry.separatrix_inverse) != self._loop.regime_sign:
                self._loop.crossed = True
        result.states.append(StateOutput(t_right_ns, self._attitude, self._momentum, omega))

    def _select_tableau(self, name: str) -> None:
        self._tableau = TABLEAUS[name]
        self._step = COMPILED_STEPS[name]

    def _take_step(self, h: float, fields: list[list[float]]) -> StepResult:
        px, py, pz = self._momentum
        nx, ny, nz = self._loop.gauge if self._loop is not None else (0.0, 0.0, 1.0)
        # With L = 0 there is no loop and the quadratures are unused: any norm > 0 will do.
        ux, uy, uz, dynamic, solid, error = self._step(h, px, py, pz, fields, self._norm or 1.0,
                                                       nx, ny, nz)
        return StepResult((ux, uy, uz), dynamic, solid, error)

    def _advance(self, step: StepResult) -> tuple[Quaternion, Vector3]:
        attitude = quat_normalize(quat_multiply(self._attitude, quat_from_rotvec(step.increment)))
        return attitude, quat_rotate_inverse(attitude, self._spatial)

    def _commit(self, step: StepResult, advanced: tuple[Quaternion, Vector3], end_fields,
                time: float) -> None:
        """Make ``advanced`` (= ``self._advance(step)``) the state at ``time``."""
        self._attitude, self._momentum = advanced
        self._time = time
        loop = self._loop
        _, energy = self._omega_energy(end_fields, self._momentum)
        self._energy = energy
        if loop is None:
            return
        loop.dynamic += step.dynamic
        loop.solid += step.solid
        loop.energy_min = min(loop.energy_min, energy)
        loop.energy_max = max(loop.energy_max, energy)
        inv = 1.0 / self._norm
        direction = (self._momentum[0] * inv, self._momentum[1] * inv, self._momentum[2] * inv)
        n = loop.gauge
        if 1.0 + n[0] * direction[0] + n[1] * direction[1] + n[2] * direction[2] < _GAUGE_SWITCH:
            # Move the Dirac string: S_m = S_n - Omega(n, p_start, p_now) for m = p_now.
            loop.solid -= triangle_solid_angle(n, loop.start_direction, direction)
            loop.gauge = direction
            self.gauge_changes += 1
        gap2, g = self._return_function(end_fields, self._momentum, loop)
        loop.max_gap2 = max(loop.max_gap2, gap2)
        loop.last_g = g

    @staticmethod
    def _return_function(fields, momentum: Vector3, loop: _Loop) -> tuple[float, float]:
        """(|Pi - Pi1|^2, (Pi - Pi1) . Pi'): the second's rising root is a return."""
        jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
        px, py, pz = momentum
        wx = jxx * px + jxy * py + jxz * pz - vx
        wy = jxy * px + jyy * py + jyz * pz - vy
        wz = jxz * px + jyz * py + jzz * pz - vz
        dx = px - loop.start_momentum[0]
        dy = py - loop.start_momentum[1]
        dz = pz - loop.start_momentum[2]
        # Pi' = Pi x omega
        g = dx * (py * wz - pz * wy) + dy * (pz * wx - px * wz) + dz * (px * wy - py * wx)
        return dx * dx + dy * dy + dz * dz, g

    def _try_close(self, advanced: tuple[Quaternion, Vector3], h: float, end_row: list[float],
                   nodes, values, s_a: float, span: float, t_left: float,
                   right_entry: _Sample, result: FeedResult) -> float | None:
        """If the loop returns inside this step, close it there; returns the new s.

        ``advanced``: the state at the step's end; ``end_row``: the interpolated (J, v)
        there (the step's c = 1 stage row).
        """
        loop = self._loop
        if loop is None or loop.last_g >= 0.0:
            return None
        momentum_end = advanced[1]
        gap2, g_end = self._return_function(end_row, momentum_end, loop)
        if g_end < 0.0 or gap2 >= (self.config.loop_closure_fraction ** 2) * loop.max_gap2:
            return None

        def trial(tau: float) -> tuple[StepResult, list[float]]:
            s_tau = s_a + tau / span
            rows = self._stage_fields(nodes, values, s_a, s_tau, cached=False)
            return self._take_step(tau, rows), rows[-1]

        def g_of(tau: float) -> float:
            if tau <= 0.0:
                return loop.last_g
            sub, row = trial(tau)
            _, momentum = self._advance(sub)
            return self._return_function(row, momentum, loop)[1]

        # The re-stepped end may differ from the step's own end by round-off; if that flips
        # the sign of a (near-zero) g there, the return is at the end of the step.
        if g_end == 0.0 or g_of(h) <= 0.0:
            tau_star = h
        else:
            tau_star = brentq(g_of, 0.0, h, xtol=1e-14, rtol=8.9e-16, maxiter=200)
        sub, row = trial(tau_star)
        s_star = s_a + tau_star / span
        self._commit(sub, self._advance(sub), row, t_left + s_star * span)
        self._close_loop(result, right_entry)
        return s_star

    def _close_loop(self, result: FeedResult, entry: _Sample) -> None:
        loop = self._loop
        assert loop is not None and self._origin_ns is not None
        inv = 1.0 / self._norm
        direction = (self._momentum[0] * inv, self._momentum[1] * inv, self._momentum[2] * inv)
        # Close the curve with the geodesic back to the start (seen from the gauge point).
        solid = loop.solid + triangle_solid_angle(loop.gauge, direction, loop.start_direction)
        solid = math.remainder(solid, 4.0 * math.pi)
        dynamic = loop.dynamic * inv
        unwrapped = -solid + dynamic
        # Attitude side: the horizontal lift of the closing geodesic is the minimal body
        # rotation G taking Pi(t2) to Pi(t1); R' = R(t2) G^-1 satisfies R'^T L = Pi(t1).
        closing = quat_between(self._momentum, loop.start_momentum)
        monodromy = quat_multiply(quat_multiply(self._attitude, quat_conjugate(closing)),
                                  quat_conjugate(loop.start_attitude))
        axis = (self._spatial[0] * inv, self._spatial[1] * inv, self._spatial[2] * inv)
        theta_integrated = quat_angle_about(monodromy, axis)
        theta_m = wrap_angle(unwrapped)
        gap = math.atan2(
            math.sqrt(sum(c * c for c in _cross(direction, loop.start_direction))),
            sum(a * b for a, b in zip(direction, loop.start_direction)))
        duration = self._time - loop.start_time
        if loop.internal_max <= self.config.internal_momentum_zero:
            low = -solid + 2.0 * loop.energy_min * duration * inv
            high = -solid + 2.0 * loop.energy_max * duration * inv
        else:
            low = high = None
        regime = 'separatrix_crossed' if loop.crossed else (
            'axis_1' if loop.regime_sign > 0 else 'axis_3')
        end_ns = self._origin_ns + int(round(self._time * 1e9))
        event = LoopEvent(
            index=loop.index, start_ns=loop.start_ns, end_ns=end_ns, theta_m=theta_m,
            theta_geometric=wrap_angle(-solid), theta_dynamic=wrap_angle(dynamic),
            theta_integrated=theta_integrated,
            formula_residual=wrap_angle(theta_m - theta_integrated), closure_gap=gap,
            solid_angle=solid, theta_m_unwrapped=unwrapped, energy_min=loop.energy_min,
            energy_max=loop.energy_max, theta_bound_low=low, theta_bound_high=high,
            regime=regime, momentum_norm=self._norm)
        result.loops.append(event)
        self.loops_closed += 1
        self.last_loop = event
        self._start_loop(end_ns, self._energy, entry)
        if self._loop is not None:
            # The next loop starts exactly where this one closed (time in float seconds).
            self._loop.start_time = self._time


def _cross(a: Vector3, b: Vector3) -> Vector3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
