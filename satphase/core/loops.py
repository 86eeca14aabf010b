"""Loops of the body angular momentum Pi and their phases (the generalized Montgomery formula).

A loop starts at the first accepted sample, the next where the last closed. It closes at the
first return of Pi to its start point: the first local minimum of |Pi(t) - Pi(t1)|, i.e. a
rising root of g = (Pi - Pi1) . Pi' (:func:`satphase.core.rules.return_terms`; the estimator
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

Open arcs. A loop that has not returned after ``open_arc_periods`` periods ends as an open
arc at that sample, and the next loop starts there. The count is int dt / T(t), summed at the
samples (T re-evaluated once a hundredth of it has passed), T the period of the orbit of Pi
with I and L_o frozen at the sample: the rigid body's closed form
(:func:`satphase.core.rigid_body.rigid_body_period`) where |L_o| is at or below
``internal_momentum_zero``, else the frozen gyrostat's orbit integrated to its first return
(:mod:`satphase.core.gyrostat`, re-evaluated only once I, L_o or H have moved by
FROZEN_ORBIT_CHANGE; the compiled kernel checks that and hands re-evaluations to this code).
A loop that closes takes about one such period (exactly for a constant body, 0.59 to 1.02 on
the scenarios), so a count well above one means Pi no longer comes back near its start
(after a separatrix crossing it circles another axis). The rigid energy E = 1/2 Pi . I^-1 Pi
is not conserved by a gyrostat: its closed-form period would cut genuine gyrostat loops.
The regime (``regime``, ``separatrix_crossed``, ``regime_predicted``) follows the same
split: E against l^2 / (2 I2) for a rigid body, the gyrostat's H against its own saddle
values for a gyrostat (:func:`satphase.core.gyrostat.frozen_orbit`).

An arc's phase is the paper's parallel transport: the arc is closed by the geodesic and its
horizontal lift exactly as a loop's gap, so the formula check holds for arcs too and the
events' unwrapped phases add up to the total rotation about L.

The paper's Section 4, per event: the arc length of Pi (trapezoid rule on |Pi'| at the
substep ends: relative error ~ (|omega| h)^2 / 12, below 1e-4 at the default tolerance) and
its bound l int a^-1 (l + |L_o|) dt (a^-1 (l + |L_o|) per telemetry interval taken as the
larger of its two samples'); under the paper's conditions (I diagonal in fixed body axes
with I1 < I2 < I3, L_o zero) the predicted regime, the return-time lower bound and the sign
of d phi/dt (eq. ``angulos``), checked between samples; and the observed regime from the
signs of Pi along the principal axes.

A loop is kept as running sums (:class:`LoopRecord`): memory independent of its length.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Generic, Protocol, TypeVar, overload

from satphase.core import rules
from satphase.core.constants import DIAGONAL_SLACK
from satphase.core.gyrostat import REGIME_NAMES, FrozenOrbit, frozen_orbit, frozen_orbit_stale
from satphase.core.types import KIND_LOOP, LoopEvent, Quaternion, Vector3

__all__ = ['LoopRecord', 'SampleValues', 'principal_order', 'regime_sign', 'speed_bound_rate']

#: The next two body axes of each.
_NEXT = ((1, 2), (2, 0), (0, 1))
# The record's indices (rules.LOOP_LAYOUT), read as module globals by __init__ and close.
_INVERSE_NORM, _NORM = rules.L_INVERSE_NORM, rules.L_NORM
_START_DIRECTION, _START_MOMENTUM = rules.L_START_DIRECTION, rules.L_START_MOMENTUM
_REGIME_SIGN, _GAUGE, _SOLID, _DYNAMIC = rules.L_REGIME_SIGN, rules.L_GAUGE, rules.L_SOLID, \
    rules.L_DYNAMIC
_ENERGY_MIN, _ENERGY_MAX, _INTERNAL_MAX = rules.L_ENERGY_MIN, rules.L_ENERGY_MAX, \
    rules.L_INTERNAL_MAX
_CROSSED, _PERIODS, _PERIOD_TIME = rules.L_CROSSED, rules.L_PERIODS, rules.L_PERIOD_TIME
_SAMPLE_TIME, _SAMPLE_MOMENTUM, _SPEED = rules.L_SAMPLE_TIME, rules.L_SAMPLE_MOMENTUM, \
    rules.L_SPEED
_ARC_LENGTH, _BOUND_INTEGRAL, _BOUND_RATE = rules.L_ARC_LENGTH, rules.L_BOUND_INTEGRAL, \
    rules.L_BOUND_RATE
_INVERSE_SMALLEST_MAX = rules.L_INVERSE_SMALLEST_MAX
_SEPARATRIX_INVERSE_MIN, _SEPARATRIX_INVERSE_MAX = rules.L_SEPARATRIX_INVERSE_MIN, \
    rules.L_SEPARATRIX_INVERSE_MAX
_EXCESS, _SEPARATRIX_INVERSE = rules.L_EXCESS, rules.L_SEPARATRIX_INVERSE
_HAS_CROSSING, _CROSSING_TIME, _CROSSING_ENERGY = rules.L_HAS_CROSSING, \
    rules.L_CROSSING_TIME, rules.L_CROSSING_ENERGY
_AXES, _FLIPPED_1, _FLIPPED_3 = rules.L_AXES, rules.L_FLIPPED_1, rules.L_FLIPPED_3
_REVERSALS_1, _REVERSALS_3 = rules.L_REVERSALS_1, rules.L_REVERSALS_3
_L_N = rules.L_N
_T = TypeVar('_T')


class _Field(Generic[_T]):
    """A field of the loop record, kept in its flat list ``values`` (rules.LOOP_LAYOUT) at
    ``index``; subclasses convert from and to the float held there."""

    def __init__(self, index: int) -> None:
        self.index = index

    @overload
    def __get__(self, record: None, owner: Any) -> _Field[_T]: ...
    @overload
    def __get__(self, record: LoopRecord, owner: Any) -> _T: ...

    def __get__(self, record: LoopRecord | None, owner: Any) -> _T | _Field[_T]:
        if record is None:
            return self
        return self.load(record.values)

    def __set__(self, record: LoopRecord, value: _T) -> None:
        self.store(record.values, value)

    def load(self, values: list[float]) -> _T:
        raise NotImplementedError

    def store(self, values: list[float], value: _T) -> None:
        raise NotImplementedError


class _Float(_Field[float]):
    def load(self, values: list[float]) -> float:
        return values[self.index]

    def store(self, values: list[float], value: float) -> None:
        values[self.index] = value


class _Vector(_Field[Vector3]):
    def load(self, values: list[float]) -> Vector3:
        i = self.index
        return values[i], values[i + 1], values[i + 2]

    def store(self, values: list[float], value: Vector3) -> None:
        i = self.index
        values[i], values[i + 1], values[i + 2] = value


class _Int(_Field[int]):
    def load(self, values: list[float]) -> int:
        return int(values[self.index])

    def store(self, values: list[float], value: int) -> None:
        values[self.index] = float(value)


class _Flag(_Field[bool]):
    def load(self, values: list[float]) -> bool:
        return values[self.index] != 0.0

    def store(self, values: list[float], value: bool) -> None:
        values[self.index] = float(value)


class _Crossing(_Field['float | None']):
    """The crossing's time or energy: None while rules.L_HAS_CROSSING is 0; setting the
    time marks the crossing."""

    def load(self, values: list[float]) -> float | None:
        return values[self.index] if values[rules.L_HAS_CROSSING] != 0.0 else None

    def store(self, values: list[float], value: float | None) -> None:
        if value is None:
            values[rules.L_HAS_CROSSING] = 0.0
            values[self.index] = 0.0
            return
        if self.index == rules.L_CROSSING_TIME:
            values[rules.L_HAS_CROSSING] = 1.0
        values[self.index] = value


class _Axes(_Field['tuple[int, int, int] | None']):
    def load(self, values: list[float]) -> tuple[int, int, int] | None:
        i = self.index
        if values[i] < 0.0:
            return None
        return int(values[i]), int(values[i + 1]), int(values[i + 2])

    def store(self, values: list[float], value: tuple[int, int, int] | None) -> None:
        i = self.index
        values[i], values[i + 1], values[i + 2] = (-1.0, -1.0, -1.0) if value is None else \
            (float(value[0]), float(value[1]), float(value[2]))


class SampleValues(Protocol):
    """What a loop needs of a telemetry sample (the estimator's accepted sample)."""

    @property
    def fields(self) -> tuple[float, ...]:
        """(J six entries, v = J L_o), J = I^-1."""

    @property
    def moments(self) -> tuple[float, float, float]:
        """Principal moments, ascending, kg m^2."""

    @property
    def separatrix_inverse(self) -> float:
        """1 / I2, 1/(kg m^2)."""

    @property
    def internal_norm(self) -> float:
        """|L_o|, kg m^2/s."""


def principal_order(fields: Sequence[float]) -> tuple[int, int, int] | None:
    """Body axes (i1, i2, i3) of the principal moments I1 < I2 < I3 when J = I^-1
    (``fields``' first six entries) is diagonal with distinct entries, else None."""
    jxx, jxy, jxz, jyy, jyz, jzz = fields[0], fields[1], fields[2], fields[3], fields[4], \
        fields[5]
    if abs(jxy) + abs(jxz) + abs(jyz) > DIAGONAL_SLACK * max(jxx, jyy, jzz):
        return None
    if jxx == jyy or jyy == jzz or jxx == jzz:
        return None
    # The smallest moment has the largest entry of J.
    (_, i3), (_, i2), (_, i1) = sorted(((jxx, 0), (jyy, 1), (jzz, 2)))
    return i1, i2, i3


def speed_bound_rate(sample: SampleValues, momentum_norm: float) -> float:
    """a^-1 (l + |L_o|) at a sample (1/s), a the smallest principal moment: |Pi'| <= l times
    this (the paper's arc-length bound)."""
    return (momentum_norm + sample.internal_norm) / sample.moments[0]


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

    Open arcs and the paper's Section 4: ``periods``: int dt / T_RB to ``period_time`` (T_RB
    evaluated at a sample once ``period_step``, a hundredth of the last T_RB, has passed);
    ``sample_time``, ``sample_momentum``: time and Pi of the last sample (the start at
    first); ``speed``: |Pi'| at the last committed point; ``arc_length``: int |Pi'| dt;
    ``bound_integral``: int a^-1 (l + |L_o|) dt to ``sample_time``; ``bound_rate``: its
    integrand at the last sample; ``inverse_smallest_max``: the largest a^-1;
    ``separatrix_inverse_min``/``_max``: the range of 1/I2; ``excess``,
    ``separatrix_inverse``: E - l^2/(2 I2) and 1/I2 at the last sample; ``crossing_time``,
    ``crossing_energy``: the first crossing of the separatrix energy (None before one);
    ``axes``: the body axes (i1, i2, i3) of I1 < I2 < I3 while I stayed diagonal in them
    (None once it did not); ``flipped_1``/``_3``: Pi_i1 / Pi_i3 changed sign at a sample;
    ``reversals_1``/``_3``: sample intervals whose turn about e_i1 / e_i3 had the sign
    opposite to the one ``angulos`` gives.
    """

    __slots__ = ('index', 'start_time', 'start_ns', 'start_attitude', 'values',
                 'internal_momentum_zero', '_frozen', 'invariant_min', 'invariant_max',
                 'separatrix_low_min', 'separatrix_high_max')

    index: int
    start_time: float
    start_ns: int
    start_attitude: Quaternion
    #: The record's numbers, laid out as rules.LOOP_LAYOUT (the rules and the compiled
    #: kernel work on this list; the fields below read and write it).
    values: list[float]
    internal_momentum_zero: float
    _frozen: FrozenOrbit | None
    invariant_min: float
    invariant_max: float
    separatrix_low_min: float
    separatrix_high_max: float

    inverse_norm = _Float(rules.L_INVERSE_NORM)
    norm = _Float(rules.L_NORM)
    start_direction = _Vector(rules.L_START_DIRECTION)
    start_momentum = _Vector(rules.L_START_MOMENTUM)
    regime_sign = _Int(rules.L_REGIME_SIGN)
    gauge = _Vector(rules.L_GAUGE)
    solid = _Float(rules.L_SOLID)
    dynamic = _Float(rules.L_DYNAMIC)
    energy_min = _Float(rules.L_ENERGY_MIN)
    energy_max = _Float(rules.L_ENERGY_MAX)
    max_gap2 = _Float(rules.L_MAX_GAP2)
    last_g = _Float(rules.L_LAST_G)
    internal_max = _Float(rules.L_INTERNAL_MAX)
    crossed = _Flag(rules.L_CROSSED)
    periods = _Float(rules.L_PERIODS)
    period_time = _Float(rules.L_PERIOD_TIME)
    period_step = _Float(rules.L_PERIOD_STEP)
    sample_time = _Float(rules.L_SAMPLE_TIME)
    sample_momentum = _Vector(rules.L_SAMPLE_MOMENTUM)
    speed = _Float(rules.L_SPEED)
    arc_length = _Float(rules.L_ARC_LENGTH)
    bound_integral = _Float(rules.L_BOUND_INTEGRAL)
    bound_rate = _Float(rules.L_BOUND_RATE)
    inverse_smallest_max = _Float(rules.L_INVERSE_SMALLEST_MAX)
    separatrix_inverse_min = _Float(rules.L_SEPARATRIX_INVERSE_MIN)
    separatrix_inverse_max = _Float(rules.L_SEPARATRIX_INVERSE_MAX)
    excess = _Float(rules.L_EXCESS)
    separatrix_inverse = _Float(rules.L_SEPARATRIX_INVERSE)
    crossing_time = _Crossing(rules.L_CROSSING_TIME)
    crossing_energy = _Crossing(rules.L_CROSSING_ENERGY)
    axes = _Axes(rules.L_AXES)
    flipped_1 = _Flag(rules.L_FLIPPED_1)
    flipped_3 = _Flag(rules.L_FLIPPED_3)
    reversals_1 = _Int(rules.L_REVERSALS_1)
    reversals_3 = _Int(rules.L_REVERSALS_3)

    @property
    def frozen(self) -> FrozenOrbit | None:
        """The frozen gyrostat orbit held (None: none evaluated in this loop yet); its period,
        fields, invariant and scale are mirrored in ``values`` (a period of 0: none)."""
        return self._frozen

    @frozen.setter
    def frozen(self, orbit: FrozenOrbit | None) -> None:
        self._frozen = orbit
        v = self.values
        if orbit is None:
            v[rules.L_FROZEN_PERIOD:rules.L_N] = [0.0] * (rules.L_N - rules.L_FROZEN_PERIOD)
        else:
            v[rules.L_FROZEN_PERIOD] = orbit.period
            v[rules.L_FROZEN_FIELDS:rules.L_FROZEN_FIELDS + 9] = orbit.fields
            v[rules.L_FROZEN_INVARIANT] = orbit.invariant
            v[rules.L_FROZEN_SCALE] = orbit.scale

    def __init__(self, index: int, time: float, stamp_ns: int, attitude: Quaternion,
                 momentum: Vector3, momentum_norm: float, energy: float,
                 sample: SampleValues, speed: float, bound_rate: float,
                 internal_momentum_zero: float = 0.0,
                 previous: LoopRecord | None = None, form: Any = rules) -> None:
        """``sample``: the telemetry sample at or after the start; ``speed``: |Pi'| at the
        start; ``bound_rate``: a^-1 (l + |L_o|) of the sample at or before the start;
        ``internal_momentum_zero``: |L_o| at or below which a sample is a rigid body's;
        ``previous``: the loop that ended here, whose frozen orbit is kept if still valid;
        ``form``: the rules that evaluate a frozen orbit (LoopRecord.close's)."""
        # The values written straight into the record's list (what the fields' setters
        # store: floats, ints and flags as floats, no axes as -1.0; no crossing, no frozen
        # orbit: zeros), in the arithmetic the fields are documented with.
        separatrix_inverse = sample.separatrix_inverse
        internal_norm = sample.internal_norm
        v = self.values = [0.0] * _L_N
        self.index = index
        self.start_time = time
        self.start_ns = stamp_ns
        self.start_attitude = attitude
        mx, my, mz = momentum
        v[_START_MOMENTUM] = mx
        v[_START_MOMENTUM + 1] = my
        v[_START_MOMENTUM + 2] = mz
        v[_NORM] = momentum_norm
        inv = v[_INVERSE_NORM] = 1.0 / momentum_norm
        v[_START_DIRECTION] = v[_GAUGE] = mx * inv
        v[_START_DIRECTION + 1] = v[_GAUGE + 1] = my * inv
        v[_START_DIRECTION + 2] = v[_GAUGE + 2] = mz * inv
        v[_ENERGY_MIN] = energy
        v[_ENERGY_MAX] = energy
        v[_INTERNAL_MAX] = internal_norm
        v[_REGIME_SIGN] = float(regime_sign(energy, momentum_norm, separatrix_inverse))
        v[_PERIOD_TIME] = time
        v[_SAMPLE_TIME] = time
        v[_SAMPLE_MOMENTUM] = mx
        v[_SAMPLE_MOMENTUM + 1] = my
        v[_SAMPLE_MOMENTUM + 2] = mz
        v[_SPEED] = speed
        v[_BOUND_RATE] = bound_rate
        v[_INVERSE_SMALLEST_MAX] = 1.0 / sample.moments[0]
        v[_SEPARATRIX_INVERSE_MIN] = separatrix_inverse
        v[_SEPARATRIX_INVERSE_MAX] = separatrix_inverse
        # The same arithmetic as regime_sign, so that its sign agrees with ``crossed``.
        v[_EXCESS] = energy - 0.5 * momentum_norm * momentum_norm * separatrix_inverse
        v[_SEPARATRIX_INVERSE] = separatrix_inverse
        axes = principal_order(sample.fields)
        if axes is None:
            v[_AXES] = v[_AXES + 1] = v[_AXES + 2] = -1.0
        else:
            v[_AXES], v[_AXES + 1], v[_AXES + 2] = float(axes[0]), float(axes[1]), \
                float(axes[2])
        self.internal_momentum_zero = internal_momentum_zero
        self._frozen = None                # no frozen orbit evaluated in this loop yet
        self.invariant_min = math.inf
        self.invariant_max = -math.inf
        self.separatrix_low_min = math.inf
        self.separatrix_high_max = -math.inf
        if sample.internal_norm > internal_momentum_zero:
            # A gyrostat: its own regime from the start (the rigid one above otherwise).
            orbit = self._orbit_at(previous.frozen if previous is not None else None,
                                   sample.fields, momentum, form)
            self.regime_sign = orbit.regime

    def _orbit_at(self, held: FrozenOrbit | None, fields: Sequence[float],
                  momentum: Vector3, form: Any = rules) -> FrozenOrbit:
        """The frozen orbit through Pi = ``momentum`` under ``fields``: ``held`` while it is
        not stale, else evaluated anew; held by the loop, its invariant and separatrix values
        noted in the loop's ranges (the predicted regime)."""
        if held is not None and not frozen_orbit_stale(held, fields, momentum, self.norm):
            orbit = held
        else:
            orbit = frozen_orbit(fields, momentum, form)
        if orbit is not self.frozen:
            self.frozen = orbit
            self.invariant_min = min(self.invariant_min, orbit.invariant)
            self.invariant_max = max(self.invariant_max, orbit.invariant)
            if orbit.separatrix:
                self.separatrix_low_min = min(self.separatrix_low_min, orbit.separatrix[0])
                self.separatrix_high_max = max(self.separatrix_high_max, orbit.separatrix[-1])
        return orbit

    def _period_at(self, time: float, momentum: Vector3, energy: float,
                   sample: SampleValues, form: Any = rules) -> float:
        """The watchdog's period at a gyrostat's sample (|L_o| above internal_momentum_zero)
        whose frozen orbit rules.sample_period found stale or not evaluated: the frozen
        gyrostat orbit's, re-evaluated (a change of its regime is a separatrix crossing)."""
        held = self.frozen
        orbit = self._orbit_at(held, sample.fields, momentum, form)
        if orbit is not held and orbit.regime != self.regime_sign:
            self.crossed = True
            if self.crossing_time is None and orbit.separatrix:
                # Noticed at the re-evaluation: the time of this sample, the saddle value
                # nearest the orbit's H.
                self.crossing_time = time
                self.crossing_energy = orbit.offset + min(
                    orbit.separatrix, key=lambda s: abs(s - orbit.invariant))
        return orbit.period

    def copy(self) -> LoopRecord:
        """An independent copy (a snapshot to roll back to: the record is mutated in place)."""
        new = object.__new__(LoopRecord)
        new.index = self.index
        new.start_time = self.start_time
        new.start_ns = self.start_ns
        new.start_attitude = self.start_attitude
        new.values = self.values.copy()
        new.internal_momentum_zero = self.internal_momentum_zero
        new._frozen = self._frozen          # immutable
        new.invariant_min = self.invariant_min
        new.invariant_max = self.invariant_max
        new.separatrix_low_min = self.separatrix_low_min
        new.separatrix_high_max = self.separatrix_high_max
        return new

    @staticmethod
    def speed_at(fields: Sequence[float], momentum: Vector3) -> float:
        """|Pi'| = |Pi x (J Pi - v)| for the (J, v) ``fields`` at Pi = ``momentum``."""
        jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
        px, py, pz = momentum
        wx = jxx * px + jxy * py + jxz * pz - vx
        wy = jxy * px + jyy * py + jyz * pz - vy
        wz = jxz * px + jyz * py + jzz * pz - vz
        return math.sqrt(sum(c * c for c in _cross(momentum, (wx, wy, wz))))

    def add_sample(self, time: float, momentum: Vector3, energy: float,
                   sample: SampleValues) -> None:
        """Note the state at a telemetry sample (time ``time``, Pi = ``momentum``, E =
        ``energy``): its |L_o|, its side of the separatrix, the watchdog's period count, the
        arc-length bound and the paper's conditions (rules.sample_period, rules.add_sample;
        a gyrostat's frozen orbit, when it is to be evaluated, by _period_at)."""
        fields, moments, internal_norm = sample.fields, sample.moments, sample.internal_norm
        zero = self.internal_momentum_zero
        period = rules.sample_period(self.values, time, momentum, energy, fields, moments,
                                     internal_norm, zero)
        if period == rules.NEEDS_ORBIT:
            period = self._period_at(time, momentum, energy, sample)
        rules.add_sample(self.values, time, momentum, energy, fields, moments,
                         sample.separatrix_inverse, internal_norm, zero, period)

    def close(self, attitude: Quaternion, momentum: Vector3, spatial: Vector3, time: float,
              origin_ns: int, internal_momentum_zero: float, energy: float,
              sample: SampleValues, kind: str = KIND_LOOP, form: Any = rules) -> LoopEvent:
        """The event's phases, closed at time ``time`` (s since ``origin_ns``, the first
        sample's stamp) in the state R = ``attitude``, Pi = ``momentum``, E = ``energy``;
        L = ``spatial``; ``sample``: the telemetry sample at or after ``time``; ``kind``:
        KIND_LOOP (a return) or KIND_OPEN_ARC.

        The rigid-body bounds apply when |L_o| stayed at or below ``internal_momentum_zero``.
        ``form``: the rules (satphase.core.kernel.rule_set: interpreted, or their compiled
        translation, bit for bit the same) that run the arithmetic (rules.loop_close, the
        rigid body's period).
        """
        v = self.values
        rigid = v[_INTERNAL_MAX] <= internal_momentum_zero
        internal_norm = sample.internal_norm
        moments = sample.moments
        if internal_norm <= self.internal_momentum_zero:
            norm = v[_NORM]
            period = form.rigid_body_period(moments, norm * norm, energy)
        else:   # the orbit the watchdog counted with (no re-evaluation at a close)
            period = (self._frozen if self._frozen is not None
                      else frozen_orbit(sample.fields, momentum, form)).period
        # The geodesic closing the curve, the phases, the bounds: rules.loop_close.
        theta_m, geometric, dynamic, theta_integrated, residual, gap, solid, unwrapped, \
            low_bound, high_bound, periods, bound = form.loop_close(
                v, attitude, momentum, spatial, self.start_attitude, time, self.start_time,
                period, internal_norm, moments[0], rigid)
        low: float | None = low_bound if rigid else None
        high: float | None = high_bound if rigid else None
        regime = 'separatrix_crossed' if v[_CROSSED] != 0.0 else \
            REGIME_NAMES[int(v[_REGIME_SIGN])]
        predicted, observed, return_bound, azimuth_sign, reversals = self._conditions(
            rigid, kind)
        crossed = v[_HAS_CROSSING] != 0.0
        return LoopEvent(
            index=self.index, start_ns=self.start_ns, end_ns=origin_ns + int(round(time * 1e9)),
            theta_m=theta_m, theta_geometric=geometric,
            theta_dynamic=dynamic, theta_integrated=theta_integrated,
            formula_residual=residual, closure_gap=gap,
            solid_angle=solid, theta_m_unwrapped=unwrapped, energy_min=v[_ENERGY_MIN],
            energy_max=v[_ENERGY_MAX], theta_bound_low=low, theta_bound_high=high,
            regime=regime, momentum_norm=v[_NORM],
            kind=kind, separatrix_crossing_ns=(
                origin_ns + int(round(v[_CROSSING_TIME] * 1e9)) if crossed else None),
            separatrix_energy=v[_CROSSING_ENERGY] if crossed else None,
            arc_length=v[_ARC_LENGTH], arc_length_bound=bound, return_time_bound=return_bound,
            regime_predicted=predicted, regime_observed=observed,
            azimuth_rate_sign=azimuth_sign, azimuth_reversals=reversals,
            rigid_body_periods=periods)

    def _conditions(self, rigid: bool, kind: str
                    ) -> tuple[str | None, str | None, float | None, int | None, int | None]:
        """(regime predicted, regime observed, return-time bound, sign of d phi/dt, its
        reversals) of the paper's Section 4; None where they do not apply."""
        v = self.values
        predicted = None if rigid else self._gyrostat_prediction()
        if v[_AXES] < 0.0:       # the axes: I did not stay diagonal in fixed axes
            return predicted, None, None, None, None
        flipped_3 = v[_FLIPPED_3] != 0.0
        if v[_FLIPPED_1] != 0.0:
            # Both signs changed: a crossing, or a gyrostat's closed loop about axis 2.
            observed = 'axis_2' if flipped_3 and not rigid and kind == KIND_LOOP else (
                'separatrix_crossed' if flipped_3 else 'axis_3')
        else:
            observed = 'axis_1' if flipped_3 else 'undetermined'
        if not rigid:
            return predicted, observed, None, None, None
        norm = v[_NORM]
        half_l2 = 0.5 * norm * norm
        if v[_ENERGY_MIN] > half_l2 * v[_SEPARATRIX_INVERSE_MAX]:
            # E_min > l^2 / (2 I2,min): Pi orbits axis 1, phi decreases where Pi_1 > 0.
            axis = int(v[_AXES])
            sign = -1 if v[_START_MOMENTUM + axis] > 0.0 else 1
            reversals = int(v[_REVERSALS_1])
            predicted = 'axis_1'
        elif v[_ENERGY_MAX] < half_l2 * v[_SEPARATRIX_INVERSE_MIN]:
            # E_max < l^2 / (2 I2,max): Pi orbits axis 3, its azimuth grows where Pi_3 > 0.
            axis = int(v[_AXES + 2])
            sign = 1 if v[_START_MOMENTUM + axis] > 0.0 else -1
            reversals = int(v[_REVERSALS_3])
            predicted = 'axis_3'
        else:
            return 'undetermined', observed, None, None, None
        return_bound = None
        if kind == KIND_LOOP:
            # The paper's remark: T >= 2 pi |Pi(t1) x e_k| / (l^2 max a^-1).
            j, k = _NEXT[axis]
            pj, pk = v[_START_MOMENTUM + j], v[_START_MOMENTUM + k]
            off_axis = math.sqrt(pj * pj + pk * pk)
            return_bound = 2.0 * math.pi * off_axis / (norm * norm * v[_INVERSE_SMALLEST_MAX])
        return predicted, observed, return_bound, sign, reversals

    def _gyrostat_prediction(self) -> str:
        """The gyrostat's predicted regime: the start's, where its invariant H stayed clear of
        every separatrix value of the frozen orbits evaluated in the loop (the range of H
        against the range of the saddle values, as the rigid rule compares E with
        l^2 / (2 I2)), or where H had no saddle on the sphere at all."""
        if self.invariant_min > self.invariant_max or self.crossed:
            return 'undetermined'
        clear = (self.separatrix_low_min > self.separatrix_high_max
                 or self.invariant_min > self.separatrix_high_max
                 or self.invariant_max < self.separatrix_low_min)
        return REGIME_NAMES[self.regime_sign] if clear else 'undetermined'


def _cross(a: Vector3, b: Vector3) -> Vector3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
