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
:data:`FROZEN_ORBIT_CHANGE`). The scalar work is kernel rules, run in the estimator's form
(interpreted or compiled, bit for bit the same): the period (``rules.frozen_period``) and
the secular equation's roots (``rules.secular_roots``, its bisections). Here: numpy's 3x3
eigenframe (whose LAPACK rounding no loop repeats), the critical points' classification and
the regime.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from satphase.core import rules
from satphase.core.types import Vector3

__all__ = [
    'REGIME_AXIS_1', 'REGIME_AXIS_2', 'REGIME_AXIS_3', 'REGIME_BETWEEN',
    'REGIME_NAMES', 'FrozenOrbit', 'frozen_invariant',
    'frozen_orbit', 'frozen_orbit_stale', 'frozen_period',
]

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


def frozen_period(fields: Sequence[float], momentum: Vector3, form: Any = rules) -> float:
    """Period (s) of the frozen gyrostat's orbit through Pi = ``momentum``; see the module
    (rules.frozen_period, run by ``form``: the rules interpreted or compiled, bit for bit the
    same)."""
    return float(form.frozen_period(tuple(float(f) for f in fields),
                                    (float(momentum[0]), float(momentum[1]),
                                     float(momentum[2]))))


def _critical_points(fields: Sequence[float], momentum: Vector3, norm: float, scale: float,
                     q: float, form: Any = rules) -> tuple[tuple[float, ...], int]:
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
    # Roots of phi(lambda) = sum u_k^2 / (d_k - lambda)^2 - l^2 over the poles with u_k != 0
    # (rules.secular_roots: bisections between and beyond the poles).
    roots = array('d', bytes(8 * rules.SECULAR_ROOTS_MAX))
    count = form.secular_roots(tuple(d), tuple(u), l2, norm, roots)
    poles = [d[k] for k in range(3) if u[k] != 0.0]
    for lam in roots[:count]:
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


def frozen_orbit(fields: Sequence[float], momentum: Vector3, form: Any = rules) -> FrozenOrbit:
    """The frozen gyrostat's orbit through Pi = ``momentum`` for the (J, v) ``fields``
    (``form``: the rules that run its period, :func:`frozen_period`)."""
    jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = fields
    px, py, pz = momentum
    norm = math.sqrt(px * px + py * py + pz * pz)
    mean = (jxx + jyy + jzz) / 3.0
    shape = math.sqrt((jxx - mean) ** 2 + (jyy - mean) ** 2 + (jzz - mean) ** 2
                      + 2.0 * (jxy * jxy + jxz * jxz + jyz * jyz))
    scale = shape * norm * norm + math.sqrt(vx * vx + vy * vy + vz * vz) * norm
    invariant = float(frozen_invariant(fields, momentum))
    separatrix, regime = _critical_points(fields, momentum, norm, scale, invariant, form) \
        if norm > 0.0 else ((), REGIME_BETWEEN)
    inertia = np.linalg.inv(np.array([[jxx, jxy, jxz], [jxy, jyy, jyz], [jxz, jyz, jzz]]))
    internal = inertia @ np.array([vx, vy, vz])
    offset = mean * norm * norm / 2.0 + 0.5 * float(internal @ np.array([vx, vy, vz]))
    margin = min([scale] + [abs(invariant - value) for value in separatrix])
    return FrozenOrbit(tuple(float(f) for f in fields), frozen_period(fields, momentum, form),
                       invariant, margin, separatrix, offset, regime)
