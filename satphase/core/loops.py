"""Loops of the body angular momentum Pi and their phases (the generalized Montgomery formula).

A loop starts at the first accepted sample, the next where the last closed. It closes at the
first return of Pi to its start point: the first local minimum of |Pi(t) - Pi(t1)|, i.e. a
rising root of g = (Pi - Pi1) . Pi' (:meth:`LoopRecord.return_function`; the estimator
locates it inside the step by re-stepping, i.e. with the integrator's own dense output),
whose gap is below ``loop_closure_fraction`` of the loop's largest excursion. A non-zero gap
is closed by the geodesic from Pi(t2) back to Pi(t1) and, on the attitude side, by its
horizontal lift (the minimal body rotation taking Pi(t2) to Pi(t1)), so the generalized
Montgomery formula holds exactly for the closed curve; the three phases come from
independent data:
- ``theta_geometric = -Lambda``: solid angle enclosed by the Pi curve (quadrature of a
  monopole potential along the steps, the Dirac string moved away from the curve by a gauge
  change when needed, plus the closing geodesic triangle);
- ``theta_dynamic = (1/|L|) int omega_B . Pi dt`` (quadrature along the steps);
- ``theta_integrated``: angle of R(t2) G^T R(t1)^T about L/|L| from the attitude alone.

A loop is kept as running sums (:class:`LoopRecord`): memory independent of its length.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from satphase.core.rotation import (quat_angle_about, quat_between, quat_conjugate, quat_multiply,
                                    triangle_solid_angle, wrap_angle)
from satphase.core.types import LoopEvent, Quaternion, Vector3

#: Switch the solid-angle gauge when the curve comes within 60 degrees of the Dirac string.
_GAUGE_SWITCH = 0.5


def regime_sign(energy: float, momentum_norm: float, separatrix_inverse: float) -> int:
    """+1 above the separatrix energy |L|^2 / (2 I2) (Pi circles axis 1), else -1 (axis 3).

    ``separatrix_inverse``: 1 / I2, the inverse middle principal moment, 1/(kg m^2).
    """
    separatrix = 0.5 * momentum_norm * momentum_norm * separatrix_inverse
    return 1 if energy > separatrix else -1


class LoopRecord:
    """Running sums of the loop in progress, started at time ``start_time`` (s since the
    first sample) from attitude R(t1) and body momentum Pi(t1), |Pi| = ``norm`` (> 0).

    ``solid``: int A_n(p) . dp so far in the gauge ``gauge`` (n); ``dynamic``:
    int omega_B . Pi dt so far; ``max_gap2``: the largest |Pi - Pi1|^2 so far; ``last_g``:
    the return function g at the last committed point; ``internal_max``: the largest |L_o|
    seen; ``crossed``: Pi changed sides of the separatrix (``regime_sign``) at a sample.
    """

    __slots__ = ('index', 'start_time', 'start_ns', 'start_attitude', 'start_momentum',
                 'norm', 'inverse_norm', 'start_direction', 'gauge', 'solid', 'dynamic',
                 'energy_min', 'energy_max', 'max_gap2', 'last_g', 'internal_max',
                 'regime_sign', 'crossed')

    index: int
    start_time: float
    start_ns: int
    start_attitude: Quaternion
    start_momentum: Vector3
    norm: float
    inverse_norm: float
    start_direction: Vector3
    gauge: Vector3
    solid: float
    dynamic: float
    energy_min: float
    energy_max: float
    max_gap2: float
    last_g: float
    internal_max: float
    regime_sign: int
    crossed: bool

    def __init__(self, index: int, time: float, stamp_ns: int, attitude: Quaternion,
                 momentum: Vector3, momentum_norm: float, energy: float,
                 separatrix_inverse: float, internal_norm: float) -> None:
        self.index = index
        self.start_time = time
        self.start_ns = stamp_ns
        self.start_attitude = attitude
        self.start_momentum = momentum
        self.norm = momentum_norm
        inv = self.inverse_norm = 1.0 / momentum_norm
        self.start_direction = (momentum[0] * inv, momentum[1] * inv, momentum[2] * inv)
        self.gauge = self.start_direction
        self.solid = 0.0
        self.dynamic = 0.0
        self.energy_min = energy
        self.energy_max = energy
        self.max_gap2 = 0.0
        self.last_g = 0.0
        self.internal_max = internal_norm
        self.regime_sign = regime_sign(energy, momentum_norm, separatrix_inverse)
        self.crossed = False

    def copy(self) -> LoopRecord:
        """An independent copy (a snapshot to roll back to: the record is mutated in place)."""
        new = object.__new__(LoopRecord)
        new.index = self.index
        new.start_time = self.start_time
        new.start_ns = self.start_ns
        new.start_attitude = self.start_attitude
        new.start_momentum = self.start_momentum
        new.norm = self.norm
        new.inverse_norm = self.inverse_norm
        new.start_direction = self.start_direction
        new.gauge = self.gauge
        new.solid = self.solid
        new.dynamic = self.dynamic
        new.energy_min = self.energy_min
        new.energy_max = self.energy_max
        new.max_gap2 = self.max_gap2
        new.last_g = self.last_g
        new.internal_max = self.internal_max
        new.regime_sign = self.regime_sign
        new.crossed = self.crossed
        return new

    def return_function(self, fields: Sequence[float], momentum: Vector3
                        ) -> tuple[float, float]:
        """(|Pi - Pi1|^2, (Pi - Pi1) . Pi'): the second's rising root is a return.

        ``fields``: the interpolated (J, v) at Pi's time, J = I^-1 (six entries), v = J L_o.
        """
        jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
        px, py, pz = momentum
        wx = jxx * px + jxy * py + jxz * pz - vx
        wy = jxy * px + jyy * py + jyz * pz - vy
        wz = jxz * px + jyz * py + jzz * pz - vz
        start = self.start_momentum
        dx = px - start[0]
        dy = py - start[1]
        dz = pz - start[2]
        # Pi' = Pi x omega
        g = dx * (py * wz - pz * wy) + dy * (pz * wx - px * wz) + dz * (px * wy - py * wx)
        return dx * dx + dy * dy + dz * dz, g

    def return_in_step(self, fields: Sequence[float], momentum: Vector3,
                       closure_fraction: float) -> float | None:
        """g at the end of a step (Pi = ``momentum``, (J, v) = ``fields``) if the loop returns
        inside the step, else None.

        A return: g rises through zero (a local minimum of |Pi - Pi1|) where the gap is below
        ``closure_fraction`` of the largest excursion so far.
        """
        if self.last_g >= 0.0:
            return None
        gap2, g_end = self.return_function(fields, momentum)
        if g_end < 0.0 or gap2 >= (closure_fraction ** 2) * self.max_gap2:
            return None
        return g_end

    def add_step(self, dynamic: float, solid: float, energy: float, fields: Sequence[float],
                 momentum: Vector3) -> bool:
        """Add a committed step: its quadratures, and its end (Pi = ``momentum``, energy,
        (J, v) = ``fields``). Returns True if the gauge moved (the Dirac string came near)."""
        self.dynamic += dynamic
        self.solid += solid
        self.energy_min = min(self.energy_min, energy)
        self.energy_max = max(self.energy_max, energy)
        inv = self.inverse_norm
        direction = (momentum[0] * inv, momentum[1] * inv, momentum[2] * inv)
        n = self.gauge
        switched = (1.0 + n[0] * direction[0] + n[1] * direction[1] + n[2] * direction[2]
                    < _GAUGE_SWITCH)
        if switched:
            # Move the Dirac string: S_m = S_n - Omega(n, p_start, p_now) for m = p_now.
            self.solid -= triangle_solid_angle(n, self.start_direction, direction)
            self.gauge = direction
        gap2, g = self.return_function(fields, momentum)
        self.max_gap2 = max(self.max_gap2, gap2)
        self.last_g = g
        return switched

    def add_sample(self, energy: float, separatrix_inverse: float,
                   internal_norm: float) -> None:
        """Note the state at a telemetry sample: its |L_o| and its side of the separatrix."""
        self.internal_max = max(self.internal_max, internal_norm)
        if regime_sign(energy, self.norm, separatrix_inverse) != self.regime_sign:
            self.crossed = True

    def close(self, attitude: Quaternion, momentum: Vector3, spatial: Vector3, time: float,
              origin_ns: int, internal_momentum_zero: float) -> LoopEvent:
        """The loop's phases, closed at time ``time`` (s since ``origin_ns``, the first
        sample's stamp) in the state R = ``attitude``, Pi = ``momentum``; L = ``spatial``.

        The rigid-body bounds apply when |L_o| stayed at or below ``internal_momentum_zero``.
        """
        inv = self.inverse_norm
        direction = (momentum[0] * inv, momentum[1] * inv, momentum[2] * inv)
        # Close the curve with the geodesic back to the start (seen from the gauge point).
        solid = self.solid + triangle_solid_angle(self.gauge, direction, self.start_direction)
        solid = math.remainder(solid, 4.0 * math.pi)
        dynamic = self.dynamic * inv
        unwrapped = -solid + dynamic
        # Attitude side: the horizontal lift of the closing geodesic is the minimal body
        # rotation G taking Pi(t2) to Pi(t1); R' = R(t2) G^-1 satisfies R'^T L = Pi(t1).
        closing = quat_between(momentum, self.start_momentum)
        monodromy = quat_multiply(quat_multiply(attitude, quat_conjugate(closing)),
                                  quat_conjugate(self.start_attitude))
        axis = (spatial[0] * inv, spatial[1] * inv, spatial[2] * inv)
        theta_integrated = quat_angle_about(monodromy, axis)
        theta_m = wrap_angle(unwrapped)
        gap = math.atan2(
            math.sqrt(sum(c * c for c in _cross(direction, self.start_direction))),
            sum(a * b for a, b in zip(direction, self.start_direction)))
        duration = time - self.start_time
        low: float | None
        high: float | None
        if self.internal_max <= internal_momentum_zero:
            low = -solid + 2.0 * self.energy_min * duration * inv
            high = -solid + 2.0 * self.energy_max * duration * inv
        else:
            low = high = None
        regime = 'separatrix_crossed' if self.crossed else (
            'axis_1' if self.regime_sign > 0 else 'axis_3')
        return LoopEvent(
            index=self.index, start_ns=self.start_ns, end_ns=origin_ns + int(round(time * 1e9)),
            theta_m=theta_m, theta_geometric=wrap_angle(-solid),
            theta_dynamic=wrap_angle(dynamic), theta_integrated=theta_integrated,
            formula_residual=wrap_angle(theta_m - theta_integrated), closure_gap=gap,
            solid_angle=solid, theta_m_unwrapped=unwrapped, energy_min=self.energy_min,
            energy_max=self.energy_max, theta_bound_low=low, theta_bound_high=high,
            regime=regime, momentum_norm=self.norm)


def _cross(a: Vector3, b: Vector3) -> Vector3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
