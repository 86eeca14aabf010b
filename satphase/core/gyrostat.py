"""The frozen gyrostat: the orbit of Pi with I and L_o held at their current values.

With J = I^-1 and v = J L_o frozen, ``dPi/dt = Pi x (J Pi - v)`` keeps |Pi| = l and
``H = 1/2 (Pi - L_o) . J (Pi - L_o)`` (the gyrostat's energy), so Pi runs along a closed
level curve of H on the sphere |Pi| = l. This module gives, for the orbit through a Pi:

* its period, by integrating that 3-vector ODE to the first return (classical RK4 at a step
  bounded by the field's Lipschitz constant; the return is the first forward crossing, near
  Pi, of the plane through Pi normal to dPi/dt); ``math.inf`` on a separatrix or equilibrium;
* the separatrix values of H: H at its saddle points on the sphere (the equilibria
  J (Pi - L_o) = lambda Pi whose Hessian restricted to the sphere is indefinite), from the
  secular equation in the eigenframe of J;
* the orbit's regime: above every saddle value it circles a maximum of H (as a rigid body
  above its separatrix energy circles axis 1), below every one a minimum; the regime names
  the principal axis (1, 2, 3 by ascending moment) nearest that extremum (the one nearest
  Pi): ``axis_1``, ``axis_2`` (a rotor along the middle axis can make it stable) or
  ``axis_3``. Between two distinct saddle values the orbit encloses two extrema:
  ``between_separatrices``. Where H has no saddle on the sphere (|L_o| large enough) every
  orbit circles the one maximum and the one minimum, and is named by the nearer.

For L_o = 0 these are the rigid body's period, separatrix energy l^2 / (2 I2) and regimes
(Landau & Lifshitz section 37); the estimator keeps the closed forms there
(:func:`satphase.core.rigid_body.rigid_body_period`). The derivation and sources are in
``docs/open_arcs.md``.

Everything here works with ``q = 1/2 Pi . J' Pi - Pi . v`` (J' = J - tr(J)/3, the part of J
that moves Pi: adding a multiple of the identity to J does not change the field), which is
H up to a constant of the frozen system: H = q + tr(J) l^2 / 6 + 1/2 L_o . v.

The estimator re-evaluates a frozen orbit only when the telemetry has moved it
(:func:`frozen_orbit_stale`, the one rule both kernels apply; see
:data:`FROZEN_ORBIT_CHANGE`). Plain floats, numpy only for the 3x3 eigenframe.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from satphase.core import rules
from satphase.core.types import Vector3

__all__ = [
    'REGIME_AXIS_1', 'REGIME_AXIS_2', 'REGIME_AXIS_3', 'REGIME_BETWEEN',
    'REGIME_NAMES', 'FrozenOrbit', 'frozen_invariant',
    'frozen_orbit', 'frozen_orbit_stale', 'frozen_period',
]

#: RK4 step times the field's Lipschitz bound: local error ~ 0.2^5 / 120 (3e-6) per step,
#: about 200 steps per period on the scenarios; the period to ~1e-4 relative (3e-5 measured:
#: the watchdog needs ~1e-3).
_STEP_SCALE: Final = 0.2
#: Steps before the orbit counts as a separatrix (period infinite): some 50 periods of an
#: ordinary orbit, which near a separatrix (T ~ log 1 / distance) is a distance ~ e^-50.
_MAX_STEPS: Final = 20000
#: A plane crossing is the return when Pi is this close to the start (fraction of the
#: largest distance on the way): the far side of the orbit crosses the plane too.
_RETURN_FRACTION: Final = 0.05
#: Components of u = Q^T v at or below this fraction of the field's scale count as zero
#: (L_o along a principal axis: the equilibria form the families lambda = d_i).
_ZERO_COMPONENT: Final = 1e-13
#: Bisection rounds of the secular equation's roots (past double resolution from any bracket).
_BISECTIONS: Final = 200

#: Regime codes (LoopRecord.regime_sign) and their names.
REGIME_AXIS_1: Final = 1
REGIME_AXIS_3: Final = -1
REGIME_BETWEEN: Final = 0
REGIME_AXIS_2: Final = 2
REGIME_NAMES: Final[dict[int, str]] = {
    REGIME_AXIS_1: 'axis_1', REGIME_AXIS_2: 'axis_2', REGIME_AXIS_3: 'axis_3',
    REGIME_BETWEEN: 'between_separatrices'}
#: The regime of an extremum along eigenvector k of J (ascending J: descending moments).
_AXIS_OF_EIGENVECTOR: Final = (REGIME_AXIS_3, REGIME_AXIS_2, REGIME_AXIS_1)


@dataclass(frozen=True)
class FrozenOrbit:
    """The frozen gyrostat's orbit through a Pi.

    Attributes
    ----------
    fields
        The (J six entries, v) it was evaluated at.
    period
        Time of the first return (s); ``math.inf`` on a separatrix, at an equilibrium, or
        past the step budget.
    invariant
        q at Pi (J), the frozen system's conserved quantity (H up to ``offset``).
    scale
        The staleness unit (J): ||J'||_F l^2 + |v| l (the spread of q over the sphere), or
        the distance of q to the nearest saddle value where smaller.
    separatrix
        q at the saddle points of H on the sphere, ascending (empty: none).
    offset
        H - q = tr(J) l^2 / 6 + 1/2 L_o . v (J).
    regime
        One of the REGIME_* codes.
    """

    fields: tuple[float, ...]
    period: float
    invariant: float
    scale: float
    separatrix: tuple[float, ...]
    offset: float
    regime: int


def frozen_invariant(fields: Sequence[float], momentum: Vector3) -> float:
    """q = 1/2 Pi . J' Pi - Pi . v for the (J six entries, v) ``fields`` at Pi (J' the
    traceless part of J): rules.frozen_invariant."""
    return rules.frozen_invariant(fields, momentum)


def frozen_orbit_stale(orbit: FrozenOrbit, fields: Sequence[float], momentum: Vector3,
                       norm: float) -> bool:
    """Whether ``orbit`` no longer describes Pi = ``momentum`` (|Pi| = ``norm``) under
    ``fields``: the traceless part of J (times l^2), v (times l) or q has moved by more than
    FROZEN_ORBIT_CHANGE of its ``scale`` (rules.frozen_stale)."""
    return rules.frozen_stale(orbit.fields, orbit.scale, orbit.invariant, fields, momentum,
                              norm)


def _field(j: tuple[float, ...], v: Vector3, p: Vector3) -> Vector3:
    """Pi x (J' Pi - v) for J' given as six entries."""
    jxx, jxy, jxz, jyy, jyz, jzz = j
    px, py, pz = p
    wx = jxx * px + jxy * py + jxz * pz - v[0]
    wy = jxy * px + jyy * py + jyz * pz - v[1]
    wz = jxz * px + jyz * py + jzz * pz - v[2]
    return (py * wz - pz * wy, pz * wx - px * wz, px * wy - py * wx)


def frozen_period(fields: Sequence[float], momentum: Vector3) -> float:
    """Period (s) of the frozen gyrostat's orbit through Pi = ``momentum``; see the module."""
    jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
    mean = (jxx + jyy + jzz) / 3.0
    j = (jxx - mean, jxy, jxz, jyy - mean, jyz, jzz - mean)
    v = (vx, vy, vz)
    p0 = (float(momentum[0]), float(momentum[1]), float(momentum[2]))
    norm = math.sqrt(p0[0] * p0[0] + p0[1] * p0[1] + p0[2] * p0[2])
    shape = math.sqrt(j[0] * j[0] + j[3] * j[3] + j[5] * j[5]
                      + 2.0 * (j[1] * j[1] + j[2] * j[2] + j[4] * j[4]))
    # |d f / d Pi| <= |omega'| + l ||J'|| <= 2 l ||J'|| + |v| (spectral <= Frobenius norm).
    lipschitz = 2.0 * norm * shape + math.sqrt(vx * vx + vy * vy + vz * vz)
    d0 = _field(j, v, p0)
    speed2 = d0[0] * d0[0] + d0[1] * d0[1] + d0[2] * d0[2]
    if not (lipschitz > 0.0 and speed2 > 0.0):
        return math.inf                       # an equilibrium: Pi never leaves
    h = _STEP_SCALE / lipschitz
    p = p0
    g = 0.0
    max_gap2 = 0.0
    for step in range(_MAX_STEPS):
        k1 = _field(j, v, p)
        a = (p[0] + 0.5 * h * k1[0], p[1] + 0.5 * h * k1[1], p[2] + 0.5 * h * k1[2])
        k2 = _field(j, v, a)
        a = (p[0] + 0.5 * h * k2[0], p[1] + 0.5 * h * k2[1], p[2] + 0.5 * h * k2[2])
        k3 = _field(j, v, a)
        a = (p[0] + h * k3[0], p[1] + h * k3[1], p[2] + h * k3[2])
        k4 = _field(j, v, a)
        sixth = h / 6.0
        q = (p[0] + sixth * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
             p[1] + sixth * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
             p[2] + sixth * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))
        dx, dy, dz = q[0] - p0[0], q[1] - p0[1], q[2] - p0[2]
        g_new = dx * d0[0] + dy * d0[1] + dz * d0[2]
        if g < 0.0 <= g_new:
            # The crossing by linear interpolation in the step (error O(h^2) of a period
            # that needs ~1e-3: the watchdog's accuracy), and the gap there.
            w = g / (g - g_new)
            cx = p[0] + w * (q[0] - p[0]) - p0[0]
            cy = p[1] + w * (q[1] - p[1]) - p0[1]
            cz = p[2] + w * (q[2] - p[2]) - p0[2]
            if cx * cx + cy * cy + cz * cz <= _RETURN_FRACTION * _RETURN_FRACTION * max_gap2:
                return (step + w) * h
        gap2 = dx * dx + dy * dy + dz * dz
        if gap2 > max_gap2:
            max_gap2 = gap2
        g = g_new
        p = q
    return math.inf


def _critical_points(fields: Sequence[float], momentum: Vector3, norm: float, scale: float,
                     q: float) -> tuple[tuple[float, ...], int]:
    """(q at the saddle points of q on the sphere |Pi| = ``norm``, ascending; the regime of
    the orbit through Pi = ``momentum``, whose invariant is ``q``)."""
    jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
    mean = (jxx + jyy + jzz) / 3.0
    shifted = np.array([[jxx - mean, jxy, jxz], [jxy, jyy - mean, jyz],
                        [jxz, jyz, jzz - mean]])
    eigenvalues, basis = np.linalg.eigh(shifted)
    d = [float(x) for x in eigenvalues]
    u = [float(x) if abs(float(x)) > _ZERO_COMPONENT * scale / max(norm, 1e-300) else 0.0
         for x in basis.T @ np.array([vx, vy, vz])]
    l2 = norm * norm
    points: list[tuple[float, list[float]]] = []   # (lambda, y) critical points
    # Families lambda = d_i where u_i = 0: y_k = u_k / (d_k - d_i), y_i = +-sqrt(rest).
    for i in range(3):
        if u[i] != 0.0:
            continue
        y = [0.0, 0.0, 0.0]
        ok = True
        for k in range(3):
            if k != i:
                if d[k] == d[i]:
                    ok = ok and u[k] == 0.0   # a continuum (equal moments): no saddle
                    continue
                y[k] = u[k] / (d[k] - d[i])
        rest = l2 - (y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
        if ok and rest > 0.0:
            for sign in (1.0, -1.0):
                yy = list(y)
                yy[i] = sign * math.sqrt(rest)
                points.append((d[i], yy))
    # Roots of phi(lambda) = sum u_k^2 / (d_k - lambda)^2 - l^2 over the poles with u_k != 0.
    active = [(d[k], u[k]) for k in range(3) if u[k] != 0.0]
    poles = sorted({dk for dk, _ in active})

    def phi(lam: float) -> float:
        """sum u_k^2 / (d_k - lambda)^2 - l^2, +inf at a pole (callers stay between them)."""
        total = 0.0
        for dk, uk in active:
            gap = dk - lam
            if gap == 0.0:
                return math.inf
            total += uk * uk / (gap * gap)
        return total - l2

    def inside(lo: float, hi: float, below: Callable[[float], bool]) -> float:
        """Bisection of [lo, hi] for the point where ``below`` turns False, strictly inside
        (NaN if the bracket holds no float strictly inside it)."""
        first, last = lo, hi
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if below(mid):
                lo = mid
            else:
                hi = mid
        for point in (0.5 * (lo + hi), lo, hi):
            if first < point < last:
                return point
        return math.nan

    if active:
        reach = math.sqrt(sum(uk * uk for _, uk in active)) / norm
        roots = [inside(poles[0] - reach, poles[0], lambda lam: phi(lam) < 0.0),
                 inside(poles[-1], poles[-1] + reach, lambda lam: phi(lam) > 0.0)]
        for a, b in zip(poles, poles[1:]):
            # phi is convex between two poles: its minimum where the slope changes sign
            # (sum u_k^2 / (d_k - lambda)^3 rises through zero), then a root on each side.
            low_point = inside(a, b, lambda lam: sum(
                uk * uk / ((dk - lam) ** 3) for dk, uk in active) < 0.0)
            if low_point == low_point and phi(low_point) < 0.0:
                roots.append(inside(a, low_point, lambda lam: phi(lam) > 0.0))
                roots.append(inside(low_point, b, lambda lam: phi(lam) < 0.0))
        for lam in roots:
            if lam == lam and all(dk != lam for dk in poles):   # not NaN, not on a pole
                points.append((lam, [u[k] / (d[k] - lam) if u[k] != 0.0 else 0.0
                                     for k in range(3)]))
    saddles = []
    extrema: list[tuple[bool, list[float]]] = []     # (a maximum, y)
    for lam, y in points:
        n2 = y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
        if not n2 > 0.0:
            continue
        e = [d[k] - lam for k in range(3)]
        # (D - lambda) on the tangent plane y-perp: det = sum_i n_i^2 prod_{k != i} e_k,
        # trace = sum_i e_i - n . (D - lambda) n (n = y / |y|).
        det = (y[0] * y[0] * e[1] * e[2] + y[1] * y[1] * e[0] * e[2]
               + y[2] * y[2] * e[0] * e[1]) / n2
        if det < 0.0:
            saddles.append(0.5 * sum(d[k] * y[k] * y[k] for k in range(3))
                           - sum(u[k] * y[k] for k in range(3)))
        elif det > 0.0:
            trace = sum(e) - sum(e[k] * y[k] * y[k] for k in range(3)) / n2
            extrema.append((trace < 0.0, y))
    separatrix = tuple(sorted(saddles))
    here = [float(c) for c in basis.T @ np.array([float(m) for m in momentum])]
    if separatrix and separatrix[0] <= q <= separatrix[-1]:
        return separatrix, REGIME_BETWEEN
    # Above every saddle value the orbit circles a maximum, below every one a minimum; with
    # no saddle, the nearer of the one maximum and the one minimum.
    wanted = None if not separatrix else q > separatrix[-1]
    candidates = [y for maximum, y in extrema if wanted is None or maximum == wanted]
    if not candidates:
        return separatrix, REGIME_BETWEEN
    nearest = min(candidates, key=lambda y: sum((y[k] - here[k]) ** 2 for k in range(3)))
    axis = max(range(3), key=lambda k: abs(nearest[k]))
    return separatrix, _AXIS_OF_EIGENVECTOR[axis]


def frozen_orbit(fields: Sequence[float], momentum: Vector3) -> FrozenOrbit:
    """The frozen gyrostat's orbit through Pi = ``momentum`` for the (J, v) ``fields``."""
    jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
    px, py, pz = momentum
    norm = math.sqrt(px * px + py * py + pz * pz)
    mean = (jxx + jyy + jzz) / 3.0
    shape = math.sqrt((jxx - mean) ** 2 + (jyy - mean) ** 2 + (jzz - mean) ** 2
                      + 2.0 * (jxy * jxy + jxz * jxz + jyz * jyz))
    scale = shape * norm * norm + math.sqrt(vx * vx + vy * vy + vz * vz) * norm
    invariant = float(frozen_invariant(fields, momentum))
    separatrix, regime = _critical_points(fields, momentum, norm, scale, invariant) \
        if norm > 0.0 else ((), REGIME_BETWEEN)
    inertia = np.linalg.inv(np.array([[jxx, jxy, jxz], [jxy, jyy, jyz], [jxz, jyz, jzz]]))
    internal = inertia @ np.array([vx, vy, vz])
    offset = mean * norm * norm / 2.0 + 0.5 * float(internal @ np.array([vx, vy, vz]))
    margin = min([scale] + [abs(invariant - value) for value in separatrix])
    return FrozenOrbit(tuple(float(f) for f in fields), frozen_period(fields, momentum),
                       invariant, margin, separatrix, offset, regime)
