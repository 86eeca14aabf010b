"""The estimator's rules, written once: run as they are by the Python reference, and
translated to C (:mod:`satphase.core.ctranslate`) for the compiled kernel.

Everything here is in the kernel subset of Python (see :mod:`satphase.core.ctranslate`):
floats, ints and bools, ``Vec``/``Out`` (read/written) sequences of floats and
``IVec``/``IOut`` of ints, tuples of floats as results. The Python modules call these
functions (:mod:`satphase.core.inertia`, :mod:`satphase.core.rotation`,
:mod:`satphase.core.loops`, :mod:`satphase.core.gyrostat`, :mod:`satphase.core.rigid_body`,
:mod:`satphase.core.integrator`), and :class:`satphase.core.estimator.AttitudeEstimator`
runs :func:`feed` and :func:`finish_feed` on its state record, interpreted or compiled (the
translations, ``sr_<name>``, and their generated Python-callable wrappers, ``rule_<name>``).
A change here changes both forms (a test checks that the committed C is a fresh
translation).

The loop record is a flat list of floats, ``L``, laid out as :data:`LOOP_LAYOUT` (the
``L_*`` indices); the estimator's record (``N``, ``E``, the ring's ``RS``, ``RF``, ``RX``)
as the ``N_*``, ``E_*`` and ``RING_*`` constants say, so that the two forms hold it alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableSequence, Sequence
from typing import Final

from satphase.core.constants import (AUTO_DOPRI5_TURN, DIAGONAL_SLACK, FIRST_STEP_TURN,
                                     FROZEN_ORBIT_CHANGE, GAUGE_SWITCH, GROW_MAX, INERTIA_MAX,
                                     INERTIA_MIN, INTERNAL_MOMENTUM_MAX, MIN_REJECTABLE_STEP, NS,
                                     PERIOD_STEP, ROOT_MAXITER, ROOT_RTOL, ROOT_XTOL, SAFETY,
                                     SHRINK_MIN)

__all__ = [
    'B_N', 'EXTERNAL', 'LOOP_LAYOUT', 'L_N', 'MAX_NODES', 'MAX_ROWS', 'NEEDS_ORBIT', 'NOT_DUE',
    'NO_RETURN', 'Out', 'ROOT_FOUND', 'STEPS', 'Vec', 'add_sample', 'add_step', 'advance',
    'brent_begin', 'brent_next', 'complete_elliptic_k', 'frozen_field', 'frozen_invariant',
    'frozen_period', 'frozen_stale',
    'interpolate_rows', 'lagrange_weights', 'next_step', 'omega_energy', 'quat_from_rotvec',
    'quat_multiply', 'quat_normalize', 'quat_rotate', 'return_g', 'return_root',
    'python_sum', 'return_terms', 'rigid_body_period', 'rkmk_step', 'sample_period',
    'secular_below', 'secular_between', 'secular_inside', 'secular_phi', 'secular_roots',
    'stage_rows', 'U_BLOCK', 'U_BLOCKS', 'U_CROSS', 'U_FOLDED', 'U_HAS_CROSS', 'U_STATE_N',
    'U_Y', 'UB_COLS', 'UB_FIELDS', 'UB_HAS_Q', 'UB_HAS_Y', 'UB_NCOLS', 'UB_VARIANCES',
    'UB_YROWS', 'lobatto', 'uncertainty_covariance', 'uncertainty_fold', 'uncertainty_joint',
    'uncertainty_propagate', 'uncertainty_state', 'uncertainty_step_error',
    'step_accepted', 'step_return', 'symmetric_eigenvalues', 'triangle_solid_angle',
]

#: A sequence of floats a rule reads (C: const double *).
Vec = Sequence[float]
#: A sequence of floats a rule writes (C: double *).
Out = MutableSequence[float]
#: Sequences of ints a rule reads and writes (C: const long long *, long long *).
IVec = Sequence[int]
IOut = MutableSequence[int]

# ------------------------------------------------------------------ the loop record
#: The loop record's fields, in the order of the flat record (the L_* indices below).
LOOP_LAYOUT: Final = (
    'inverse_norm', 'norm', 'start_direction.0', 'start_direction.1', 'start_direction.2',
    'start_momentum.0', 'start_momentum.1', 'start_momentum.2', 'regime_sign',
    'gauge.0', 'gauge.1', 'gauge.2', 'solid', 'dynamic', 'energy_min', 'energy_max',
    'max_gap2', 'last_g', 'internal_max', 'crossed', 'periods', 'period_time', 'period_step',
    'sample_time', 'sample_momentum.0', 'sample_momentum.1', 'sample_momentum.2', 'speed',
    'arc_length', 'bound_integral', 'bound_rate', 'inverse_smallest_max',
    'separatrix_inverse_min', 'separatrix_inverse_max', 'excess', 'separatrix_inverse',
    'has_crossing', 'crossing_time', 'crossing_energy', 'axes.0', 'axes.1', 'axes.2',
    'flipped_1', 'flipped_3', 'reversals_1', 'reversals_3', 'frozen_period',
    'frozen_fields.0', 'frozen_fields.1', 'frozen_fields.2', 'frozen_fields.3',
    'frozen_fields.4', 'frozen_fields.5', 'frozen_fields.6', 'frozen_fields.7',
    'frozen_fields.8', 'frozen_invariant', 'frozen_scale')
L_INVERSE_NORM: Final = 0
L_NORM: Final = 1
L_START_DIRECTION: Final = 2
L_START_MOMENTUM: Final = 5
L_REGIME_SIGN: Final = 8
L_GAUGE: Final = 9
L_SOLID: Final = 12
L_DYNAMIC: Final = 13
L_ENERGY_MIN: Final = 14
L_ENERGY_MAX: Final = 15
L_MAX_GAP2: Final = 16
L_LAST_G: Final = 17
L_INTERNAL_MAX: Final = 18
L_CROSSED: Final = 19
L_PERIODS: Final = 20
L_PERIOD_TIME: Final = 21
L_PERIOD_STEP: Final = 22
L_SAMPLE_TIME: Final = 23
L_SAMPLE_MOMENTUM: Final = 24
L_SPEED: Final = 27
L_ARC_LENGTH: Final = 28
L_BOUND_INTEGRAL: Final = 29
L_BOUND_RATE: Final = 30
L_INVERSE_SMALLEST_MAX: Final = 31
L_SEPARATRIX_INVERSE_MIN: Final = 32
L_SEPARATRIX_INVERSE_MAX: Final = 33
L_EXCESS: Final = 34
L_SEPARATRIX_INVERSE: Final = 35
L_HAS_CROSSING: Final = 36
L_CROSSING_TIME: Final = 37
L_CROSSING_ENERGY: Final = 38
L_AXES: Final = 39
L_FLIPPED_1: Final = 42
L_FLIPPED_3: Final = 43
L_REVERSALS_1: Final = 44
L_REVERSALS_3: Final = 45
L_FROZEN_PERIOD: Final = 46
L_FROZEN_FIELDS: Final = 47
L_FROZEN_INVARIANT: Final = 56
L_FROZEN_SCALE: Final = 57
L_N: Final = 58

#: sample_period's answers other than a period: not due yet; due, but the frozen orbit is
#: to be evaluated (by the reference: satphase.core.gyrostat).
NOT_DUE: Final = -1.0
NEEDS_ORBIT: Final = -2.0
#: step_return's answer when the loop does not return in the step (a return has g >= 0).
NO_RETURN: Final = -1.0

#: Most stencil nodes; most stage rows (dop853: 12 stages + the error stage).
MAX_NODES: Final = 16
MAX_ROWS: Final = 13

#: Functions the rules call but do not define, and their C names (generated elsewhere).
EXTERNAL: Final = {'rkmk_step': 'sp_rkmk_step', 'copy_floats': 'sp_copy_floats',
                   'copy_ints': 'sp_copy_ints'}
#: The generated Python RKMK steps by tableau code (0 dop853, 1 dopri5): registered by
#: satphase.core.integrator (which imports this module, so it cannot be imported here).
STEPS: list[Callable[..., tuple[float, ...]]] = []

#: The brentq record (brent_begin, brent_next): its fields.
B_XPRE: Final = 0
B_XCUR: Final = 1
B_XBLK: Final = 2
B_FPRE: Final = 3
B_FCUR: Final = 4
B_FBLK: Final = 5
B_SPRE: Final = 6
B_SCUR: Final = 7
B_XTOL: Final = 8
B_RTOL: Final = 9
B_ITERATION: Final = 10
B_MAXITER: Final = 11
B_STATUS: Final = 12
B_N: Final = 13
#: brentq's statuses: converged, f(a) and f(b) of one sign, no convergence, a NaN value.
ROOT_FOUND: Final = 0.0
ROOT_SIGN_ERROR: Final = 1.0
ROOT_NOT_CONVERGED: Final = 2.0
ROOT_NAN: Final = 3.0

#: The interval's working state (interval_steps), its fields: the state (R, Pi, time, E),
#: the next try's size, the interval time s reached, the tries so far in the interval, the
#: work counters, and the last committed substep's start (time, R, Pi: the dense output).
S_ATTITUDE: Final = 0
S_MOMENTUM: Final = 4
S_TIME: Final = 7
S_ENERGY: Final = 8
S_STEP_GUESS: Final = 9
S_S: Final = 10
S_TRIES: Final = 11
S_ACCEPTED: Final = 12
S_REJECTED: Final = 13
S_GAUGE_CHANGES: Final = 14
S_START_TIME: Final = 15
S_START_ATTITUDE: Final = 16
S_START_MOMENTUM: Final = 20
S_STEP: Final = 23
S_N: Final = 24
#: interval_steps' answers: the interval is done; the dense log is full (nothing of the
#: next try done: the caller grows it, then calls again); the loop returned (the state
#: committed at the return: the caller closes the loop, then calls again); more than
#: max_substeps tries; brentq did not find the return.
INTERVAL_DONE: Final = 0
INTERVAL_DENSE_FULL: Final = 1
INTERVAL_RETURNED: Final = 2
INTERVAL_TOO_MANY_SUBSTEPS: Final = 3
INTERVAL_ROOT_FAILED: Final = 4

#: sample_problem's answers (the estimator's rejection reasons: core/estimator.py _inspect).
SAMPLE_OK: Final = 0.0
SAMPLE_NON_FINITE: Final = 1.0
SAMPLE_INERTIA_RANGE: Final = 2.0
SAMPLE_INTERNAL_RANGE: Final = 3.0
SAMPLE_NOT_POSITIVE_DEFINITE: Final = 4.0
SAMPLE_BELOW_MIN: Final = 5.0
SAMPLE_TRIANGLE: Final = 6.0

#: Diagonal entries of J (six entries) along body axis 0, 1, 2; the two axes after each.
_DIAGONAL_0: Final = 0
_DIAGONAL_1: Final = 3
_DIAGONAL_2: Final = 5


# ------------------------------------------------------------------ inertia
def symmetric_eigenvalues(m: Vec) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3x3 matrix (six entries), ascending (trigonometric
    closed form)."""
    a, b, c, d, e, f = m[0], m[1], m[2], m[3], m[4], m[5]  # [[a b c] [b d e] [c e f]]
    off = b * b + c * c + e * e
    if off == 0.0:
        # sorted((a, d, f)): stable; ties are equal values.
        if d < a:
            a, d = d, a
        if f < d:
            d, f = f, d
            if d < a:
                a, d = d, a
        return a, d, f
    q = (a + d + f) / 3.0
    p2 = (a - q) ** 2.0 + (d - q) ** 2.0 + (f - q) ** 2.0 + 2.0 * off
    p = math.sqrt(p2 / 6.0)
    inv_p = 1.0 / p
    ba, bd, bf = (a - q) * inv_p, (d - q) * inv_p, (f - q) * inv_p
    bb, bc, be = b * inv_p, c * inv_p, e * inv_p
    det_b = ba * (bd * bf - be * be) - bb * (bb * bf - be * bc) + bc * (bb * be - bd * bc)
    r = max(-1.0, min(1.0, 0.5 * det_b))
    phi = math.acos(r) / 3.0
    largest = q + 2.0 * p * math.cos(phi)
    smallest = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    middle = 3.0 * q - largest - smallest
    return smallest, middle, largest


def symmetric_inverse(m: Vec) -> tuple[float, float, float, float, float, float]:
    """Inverse of a symmetric positive definite 3x3 matrix (six entries), as six entries."""
    a, b, c, d, e, f = m[0], m[1], m[2], m[3], m[4], m[5]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    inv = 1.0 / det
    return (c00 * inv, c01 * inv, c02 * inv, (a * f - c * c) * inv, (b * c - a * e) * inv,
            (a * d - b * b) * inv)


def symmetric_apply(m: Vec, v: Vec) -> tuple[float, float, float]:
    """M v for a symmetric 3x3 M given by six entries."""
    a, b, c, d, e, f = m[0], m[1], m[2], m[3], m[4], m[5]
    x, y, z = v[0], v[1], v[2]
    return a * x + b * y + c * z, b * x + d * y + e * z, c * x + e * y + f * z


# ------------------------------------------------------------------ a sample
def sample_problem(inertia: Vec, internal: Vec, triangle_tolerance: float
                   ) -> tuple[float, float, float, float]:
    """(problem, I1, I2, I3): what is physically wrong with a sample of inertia (six
    entries, kg m^2) and internal momentum (kg m^2/s), a SAMPLE_* code (SAMPLE_OK: nothing),
    and its principal moments ascending once they are computed (else 0)."""
    for k in range(6):
        if not math.isfinite(inertia[k]):
            return SAMPLE_NON_FINITE, 0.0, 0.0, 0.0
    for k in range(3):
        if not math.isfinite(internal[k]):
            return SAMPLE_NON_FINITE, 0.0, 0.0, 0.0
    # Before the eigenvalues: they square and cube the entries.
    for k in range(6):
        if inertia[k] > INERTIA_MAX or inertia[k] < -INERTIA_MAX:
            return SAMPLE_INERTIA_RANGE, 0.0, 0.0, 0.0
    for k in range(3):
        if internal[k] > INTERNAL_MOMENTUM_MAX or internal[k] < -INTERNAL_MOMENTUM_MAX:
            return SAMPLE_INTERNAL_RANGE, 0.0, 0.0, 0.0
    low, mid, high = symmetric_eigenvalues(inertia)
    if not low > 1e-12 * abs(high) or low <= 0.0:
        return SAMPLE_NOT_POSITIVE_DEFINITE, low, mid, high
    if low < INERTIA_MIN:
        return SAMPLE_BELOW_MIN, low, mid, high
    if low + mid < high * (1.0 - triangle_tolerance):
        return SAMPLE_TRIANGLE, low, mid, high
    return SAMPLE_OK, low, mid, high


def sample_fields(inertia: Vec, internal: Vec, mid: float, f: Out) -> tuple[float, float]:
    """A valid sample's (J, v) = (I^-1, I^-1 L_o) into ``f`` (nine: J's six entries, v), and
    (1/I2, |L_o|) (``mid``: I2, its middle principal moment)."""
    j0, j1, j2, j3, j4, j5 = symmetric_inverse(inertia)
    vx, vy, vz = symmetric_apply((j0, j1, j2, j3, j4, j5), internal)
    f[0] = j0
    f[1] = j1
    f[2] = j2
    f[3] = j3
    f[4] = j4
    f[5] = j5
    f[6] = vx
    f[7] = vy
    f[8] = vz
    return 1.0 / mid, math.sqrt(internal[0] ** 2.0 + internal[1] ** 2.0 + internal[2] ** 2.0)


# ------------------------------------------------------------------ rotation
def quat_multiply(a: Vec, b: Vec) -> tuple[float, float, float, float]:
    """Hamilton product a * b (apply b first, then a); quaternions (x, y, z, w)."""
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_normalize(q: Vec) -> tuple[float, float, float, float]:
    """q / |q| (w >= 0 is NOT enforced: continuity matters more)."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    inv = 1.0 / math.sqrt(x * x + y * y + z * z + w * w)
    return x * inv, y * inv, z * inv, w * inv


def advance(attitude: Vec, u: Vec, spatial: Vec
            ) -> tuple[float, float, float, float, float, float, float]:
    """(attitude, Pi) after a step's increment ``u`` (a body rotation vector): R exp(hat u),
    normalised, and Pi = R^T L for the spatial momentum L = ``spatial``."""
    qx, qy, qz, qw = quat_from_rotvec(u)
    rx, ry, rz, rw = quat_multiply(attitude, (qx, qy, qz, qw))
    x, y, z, w = quat_normalize((rx, ry, rz, rw))
    px, py, pz = quat_rotate((-x, -y, -z, w), spatial)
    return x, y, z, w, px, py, pz


def quat_rotate(q: Vec, v: Vec) -> tuple[float, float, float]:
    """R v: body-reference vector to inertial."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    vx, vy, vz = v[0], v[1], v[2]
    # t = 2 q_vec x v; v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def quat_from_rotvec(u: Vec) -> tuple[float, float, float, float]:
    """exp of a rotation vector u (axis * angle, rad) as a unit quaternion."""
    ux, uy, uz = u[0], u[1], u[2]
    angle2 = ux * ux + uy * uy + uz * uz
    if angle2 < 1e-8:
        # Taylor series of sin(a/2)/a and cos(a/2): error below 1e-20 here.
        s = 0.5 - angle2 / 48.0 + angle2 * angle2 / 3840.0
        c = 1.0 - angle2 / 8.0 + angle2 * angle2 / 384.0
    else:
        angle = math.sqrt(angle2)
        s = math.sin(0.5 * angle) / angle
        c = math.cos(0.5 * angle)
    return ux * s, uy * s, uz * s, c


def triangle_solid_angle(a: Vec, b: Vec, c: Vec) -> float:
    """Signed solid angle (sr) of the geodesic triangle a -> b -> c of unit vectors.

    Positive when a, b, c run counter-clockwise seen from outside the sphere
    (Van Oosterom & Strackee, 1983).
    """
    triple = (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
              + a[2] * (b[0] * c[1] - b[1] * c[0]))
    denominator = (1.0 + a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
                   + b[0] * c[0] + b[1] * c[1] + b[2] * c[2]
                   + c[0] * a[0] + c[1] * a[1] + c[2] * a[2])
    return 2.0 * math.atan2(triple, denominator)


# ------------------------------------------------------------------ the body
def omega_energy(f: Vec, p: Vec) -> tuple[float, float, float, float]:
    """(omega_B = J Pi - v, E = 1/2 Pi . J Pi) for the (J six entries, v) fields ``f``
    and Pi = ``p``."""
    jpx = f[0] * p[0] + f[1] * p[1] + f[2] * p[2]
    jpy = f[1] * p[0] + f[3] * p[1] + f[4] * p[2]
    jpz = f[2] * p[0] + f[4] * p[1] + f[5] * p[2]
    energy = 0.5 * (jpx * p[0] + jpy * p[1] + jpz * p[2])
    return jpx - f[6], jpy - f[7], jpz - f[8], energy


def complete_elliptic_k(m: float) -> float:
    """K(m) = int_0^{pi/2} (1 - m sin^2 x)^(-1/2) dx for 0 <= m < 1 (inf at m >= 1), by the
    arithmetic-geometric mean: K = pi / (2 AGM(1, sqrt(1 - m)))."""
    if m >= 1.0:
        return math.inf
    a = 1.0
    g = math.sqrt(1.0 - m)
    # Quadratic convergence: 1 - m = 1e-300 still needs fewer than 12 rounds.
    while a - g > 1e-15 * a:
        a, g = 0.5 * (a + g), math.sqrt(a * g)
    return 0.5 * math.pi / a


def rigid_body_period(moments: Vec, norm2: float, energy: float) -> float:
    """Period (s) of Pi of the rigid body with principal moments ``moments`` (ascending),
    |L|^2 = ``norm2`` and energy E = ``energy`` (J); inf on the separatrix and at a
    continuum of equilibria (Landau & Lifshitz section 37, docs/physics.md)."""
    a, b, c = moments[0], moments[1], moments[2]
    two_e = 2.0 * energy
    if norm2 > two_e * b:          # about axis 3
        spread = (c - b) * (norm2 - two_e * a)
        k2_top = (b - a) * (two_e * c - norm2)
    else:                          # about axis 1: indices 1 and 3 swapped
        spread = (a - b) * (norm2 - two_e * c)
        k2_top = (b - c) * (two_e * a - norm2)
    if not spread > 0.0:
        return math.inf
    return 4.0 * complete_elliptic_k(max(0.0, k2_top / spread)) * math.sqrt(a * b * c / spread)


def frozen_invariant(f: Vec, p: Vec) -> float:
    """q = 1/2 Pi . J' Pi - Pi . v for the (J six entries, v) fields at Pi (J' the traceless
    part of J)."""
    mean = (f[0] + f[3] + f[5]) / 3.0
    px, py, pz = p[0], p[1], p[2]
    ax = (f[0] - mean) * px + f[1] * py + f[2] * pz
    ay = f[1] * px + (f[3] - mean) * py + f[4] * pz
    az = f[2] * px + f[4] * py + (f[5] - mean) * pz
    return 0.5 * (px * ax + py * ay + pz * az) - (px * f[6] + py * f[7] + pz * f[8])


def frozen_stale(reference: Vec, scale: float, invariant: float, f: Vec, p: Vec,
                 norm: float) -> bool:
    """Whether the frozen orbit evaluated at the fields ``reference`` (its ``scale`` and
    ``invariant``) no longer describes Pi = ``p`` (|Pi| = ``norm``) under the fields ``f``:
    the traceless part of J (times l^2), v (times l) or q has moved by more than
    FROZEN_ORBIT_CHANGE of the scale."""
    d0 = f[0] - reference[0]
    d3 = f[3] - reference[3]
    d5 = f[5] - reference[5]
    mean = (d0 + d3 + d5) / 3.0
    d0 = d0 - mean
    d3 = d3 - mean
    d5 = d5 - mean
    d1 = f[1] - reference[1]
    d2 = f[2] - reference[2]
    d4 = f[4] - reference[4]
    dvx = f[6] - reference[6]
    dvy = f[7] - reference[7]
    dvz = f[8] - reference[8]
    limit = FROZEN_ORBIT_CHANGE * scale
    l2 = norm * norm
    shape = (d0 * d0 + d3 * d3 + d5 * d5 + 2.0 * (d1 * d1 + d2 * d2 + d4 * d4)) * (l2 * l2)
    drive = (dvx * dvx + dvy * dvy + dvz * dvz) * l2
    moved = abs(frozen_invariant(f, p) - invariant)
    return not (shape <= limit * limit and drive <= limit * limit and moved <= limit)


#: The frozen gyrostat's period (frozen_period): RK4 step times the field's Lipschitz bound:
#: local error ~ 0.2^5 / 120 (3e-6) per step, about 200 steps per period on the scenarios;
#: the period to ~1e-4 relative (3e-5 measured: the watchdog needs ~1e-3).
FROZEN_STEP_SCALE: Final = 0.2
#: Steps before the orbit counts as a separatrix (period infinite): some 50 periods of an
#: ordinary orbit, which near a separatrix (T ~ log 1 / distance) is a distance ~ e^-50.
FROZEN_MAX_STEPS: Final = 20000
#: A plane crossing is the return when Pi is this close to the start (fraction of the
#: largest distance on the way): the far side of the orbit crosses the plane too.
FROZEN_RETURN_FRACTION: Final = 0.05


def frozen_field(a: float, b: float, c: float, d: float, e: float, f: float, vx: float,
                 vy: float, vz: float, px: float, py: float, pz: float
                 ) -> tuple[float, float, float]:
    """Pi x (J' Pi - v) at Pi = (px, py, pz) for J' = (a, b, c, d, e, f) (xx, xy, xz, yy,
    yz, zz) and v = (vx, vy, vz)."""
    wx = a * px + b * py + c * pz - vx
    wy = b * px + d * py + e * pz - vy
    wz = c * px + e * py + f * pz - vz
    return py * wz - pz * wy, pz * wx - px * wz, px * wy - py * wx


def frozen_period(fields: Vec, p: Vec) -> float:
    """Period (s) of the frozen gyrostat's orbit through Pi = ``p`` for the (J six entries,
    v) ``fields`` (math.inf: an equilibrium, or no return within FROZEN_MAX_STEPS): RK4 at a
    fixed step until the plane through the start, normal to Pi', is crossed forwards close to
    the start; see satphase.core.gyrostat."""
    vx = fields[6]
    vy = fields[7]
    vz = fields[8]
    mean = (fields[0] + fields[3] + fields[5]) / 3.0
    a = fields[0] - mean
    b = fields[1]
    c = fields[2]
    d = fields[3] - mean
    e = fields[4]
    f = fields[5] - mean
    x0 = p[0]
    y0 = p[1]
    z0 = p[2]
    norm = math.sqrt(x0 * x0 + y0 * y0 + z0 * z0)
    shape = math.sqrt(a * a + d * d + f * f + 2.0 * (b * b + c * c + e * e))
    # |d f / d Pi| <= |omega'| + l ||J'|| <= 2 l ||J'|| + |v| (spectral <= Frobenius norm).
    lipschitz = 2.0 * norm * shape + math.sqrt(vx * vx + vy * vy + vz * vz)
    n0x, n0y, n0z = frozen_field(a, b, c, d, e, f, vx, vy, vz, x0, y0, z0)
    speed2 = n0x * n0x + n0y * n0y + n0z * n0z
    if not (lipschitz > 0.0 and speed2 > 0.0):
        return math.inf                       # an equilibrium: Pi never leaves
    h = FROZEN_STEP_SCALE / lipschitz
    px = x0
    py = y0
    pz = z0
    g = 0.0
    max_gap2 = 0.0
    for step in range(FROZEN_MAX_STEPS):
        k1x, k1y, k1z = frozen_field(a, b, c, d, e, f, vx, vy, vz, px, py, pz)
        k2x, k2y, k2z = frozen_field(a, b, c, d, e, f, vx, vy, vz, px + 0.5 * h * k1x,
                                     py + 0.5 * h * k1y, pz + 0.5 * h * k1z)
        k3x, k3y, k3z = frozen_field(a, b, c, d, e, f, vx, vy, vz, px + 0.5 * h * k2x,
                                     py + 0.5 * h * k2y, pz + 0.5 * h * k2z)
        k4x, k4y, k4z = frozen_field(a, b, c, d, e, f, vx, vy, vz, px + h * k3x,
                                     py + h * k3y, pz + h * k3z)
        sixth = h / 6.0
        qx = px + sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        qy = py + sixth * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        qz = pz + sixth * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
        dx = qx - x0
        dy = qy - y0
        dz = qz - z0
        g_new = dx * n0x + dy * n0y + dz * n0z
        if g < 0.0 <= g_new:
            # The crossing by linear interpolation in the step (error O(h^2) of a period
            # that needs ~1e-3: the watchdog's accuracy), and the gap there.
            w = g / (g - g_new)
            cx = px + w * (qx - px) - x0
            cy = py + w * (qy - py) - y0
            cz = pz + w * (qz - pz) - z0
            if cx * cx + cy * cy + cz * cz <= \
                    FROZEN_RETURN_FRACTION * FROZEN_RETURN_FRACTION * max_gap2:
                return (step + w) * h
        gap2 = dx * dx + dy * dy + dz * dz
        if gap2 > max_gap2:
            max_gap2 = gap2
        g = g_new
        px = qx
        py = qy
        pz = qz
    return math.inf


#: Bisection rounds of the secular equation's roots (past double resolution from any bracket).
SECULAR_BISECTIONS: Final = 200
#: What secular_inside bisects for: where phi < 0, phi > 0 or phi's slope < 0 turns False.
SECULAR_PHI_NEGATIVE: Final = 0
SECULAR_PHI_POSITIVE: Final = 1
SECULAR_SLOPE_NEGATIVE: Final = 2
#: Room for secular_roots' roots: two outside the poles, two between each pair of three.
SECULAR_ROOTS_MAX: Final = 6


def python_sum(n: int, a: float, b: float, c: float) -> float:
    """Python's ``sum()`` of the first ``n`` (1 to 3) of ``a``, ``b``, ``c``, step for step:
    CPython 3.12's float sum from the int 0 (0 + a, then Neumaier's compensated sum of the
    rest, the compensation added at the end unless it is zero or not finite)."""
    total = 0.0 + a
    if n == 1:
        return total
    compensation = 0.0
    t = total + b
    if abs(total) >= abs(b):
        compensation += (total - t) + b
    else:
        compensation += (b - t) + total
    total = t
    if n == 3:
        t = total + c
        if abs(total) >= abs(c):
            compensation += (total - t) + c
        else:
            compensation += (c - t) + total
        total = t
    if compensation != 0.0 and math.isfinite(compensation):
        total += compensation
    return total


def secular_phi(d: Vec, u: Vec, l2: float, lam: float) -> float:
    """phi(lambda) = sum u_k^2 / (d_k - lambda)^2 - l^2 over the k with u_k != 0 (+inf at a
    pole): the secular equation of the frozen gyrostat's critical points on |Pi| = l."""
    total = 0.0
    for k in range(3):
        if u[k] != 0.0:
            gap = d[k] - lam
            if gap == 0.0:
                return math.inf
            total += u[k] * u[k] / (gap * gap)
    return total - l2


def secular_below(kind: int, d: Vec, u: Vec, l2: float, lam: float) -> bool:
    """The test secular_inside bisects for (``kind``: a SECULAR_* code) at ``lam``."""
    if kind == SECULAR_SLOPE_NEGATIVE:
        # sum u_k^2 / (d_k - lambda)^3 (phi's slope over 2), as Python's sum() of the terms.
        n = 0
        a = 0.0
        b = 0.0
        c = 0.0
        for k in range(3):
            if u[k] != 0.0:
                term = u[k] * u[k] / ((d[k] - lam) ** 3)
                if n == 0:
                    a = term
                elif n == 1:
                    b = term
                else:
                    c = term
                n += 1
        return python_sum(n, a, b, c) < 0.0
    value = secular_phi(d, u, l2, lam)
    if kind == SECULAR_PHI_NEGATIVE:
        return value < 0.0
    return value > 0.0


def secular_inside(lo: float, hi: float, kind: int, d: Vec, u: Vec, l2: float) -> float:
    """Bisection of [lo, hi] for the point where secular_below(kind) turns False, strictly
    inside (NaN if the bracket holds no float strictly inside it)."""
    first = lo
    last = hi
    for _ in range(SECULAR_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if secular_below(kind, d, u, l2, mid):
            lo = mid
        else:
            hi = mid
    point = 0.5 * (lo + hi)
    if first < point < last:
        return point
    if first < lo < last:
        return lo
    if first < hi < last:
        return hi
    return math.nan


def secular_between(a: float, b: float, d: Vec, u: Vec, l2: float, roots: Out,
                    count: int) -> int:
    """The roots of phi between the poles ``a`` < ``b`` into ``roots`` from ``count``; the
    new count. phi is convex there: its minimum where the slope rises through zero, then a
    root on each side if the minimum is below zero."""
    low = secular_inside(a, b, SECULAR_SLOPE_NEGATIVE, d, u, l2)
    if low == low and secular_phi(d, u, l2, low) < 0.0:
        roots[count] = secular_inside(a, low, SECULAR_PHI_POSITIVE, d, u, l2)
        roots[count + 1] = secular_inside(low, b, SECULAR_PHI_NEGATIVE, d, u, l2)
        return count + 2
    return count


def secular_roots(d: Vec, u: Vec, l2: float, norm: float, roots: Out) -> int:
    """The roots lambda of phi (secular_phi; the eigenvalues ``d`` of J', the components
    ``u`` of v in their eigenbasis, l^2 = ``l2``, l = ``norm``), NaN where a bracket held
    none, into ``roots`` (SECULAR_ROOTS_MAX): one below the poles, one above, then two or
    none between each pair of poles, ascending pairs; returns how many were written (0 if
    no u_k != 0)."""
    n = 0
    p0 = 0.0
    p1 = 0.0
    p2 = 0.0
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for k in range(3):
        if u[k] != 0.0:
            square = u[k] * u[k]
            if n == 0:
                p0 = d[k]
                s0 = square
            elif n == 1:
                p1 = d[k]
                s1 = square
            else:
                p2 = d[k]
                s2 = square
            n += 1
    if n == 0:
        return 0
    reach = math.sqrt(python_sum(n, s0, s1, s2)) / norm
    # The distinct poles, ascending (Python's sorted(set(...))).
    swap = 0.0
    if n >= 2 and p1 < p0:
        swap = p0
        p0 = p1
        p1 = swap
    if n == 3:
        if p2 < p1:
            swap = p1
            p1 = p2
            p2 = swap
        if p1 < p0:
            swap = p0
            p0 = p1
            p1 = swap
        if p2 == p1:
            n = 2
        elif p1 == p0:
            p1 = p2
            n = 2
    if n == 2 and p1 == p0:
        n = 1
    top = p0
    if n == 2:
        top = p1
    elif n == 3:
        top = p2
    roots[0] = secular_inside(p0 - reach, p0, SECULAR_PHI_NEGATIVE, d, u, l2)
    roots[1] = secular_inside(top, top + reach, SECULAR_PHI_POSITIVE, d, u, l2)
    count = 2
    if n >= 2:
        count = secular_between(p0, p1, d, u, l2, roots, count)
    if n == 3:
        count = secular_between(p1, p2, d, u, l2, roots, count)
    return count


# ------------------------------------------------------------------ step-size control
def step_accepted(h: float, error: float, tolerance: float) -> bool:
    """Whether a step of size ``h`` with ``error`` is accepted."""
    return not (error > tolerance and h > MIN_REJECTABLE_STEP)


def next_step(h: float, error: float, tolerance: float, exponent: float,
              accepted: bool) -> float:
    """Size of the next try after a step of size ``h`` with ``error`` (``exponent``: the
    tableau's 1 / (error order + 1))."""
    factor = SAFETY * (tolerance / error) ** exponent if error > 0.0 else GROW_MAX
    if not accepted:
        return h * max(SHRINK_MIN, factor)
    return h * min(GROW_MAX, max(SHRINK_MIN, factor))


# ------------------------------------------------------------------ a loop's return
def return_terms(start: Vec, inv: float, f: Vec, p: Vec) -> tuple[float, float, float]:
    """(|Pi - Pi1|^2, (Pi - Pi1) . Pi', |Pi'|^2 / |L|^2) at Pi = ``p`` under the fields
    ``f``, for the loop that started at Pi1 = ``start`` (``inv`` = 1 / |L|; the last term is
    scaled: |Pi'|^2 itself may reach 1e300 with the extreme magnitudes accepted)."""
    px, py, pz = p[0], p[1], p[2]
    wx = f[0] * px + f[1] * py + f[2] * pz - f[6]
    wy = f[1] * px + f[3] * py + f[4] * pz - f[7]
    wz = f[2] * px + f[4] * py + f[5] * pz - f[8]
    dx = px - start[0]
    dy = py - start[1]
    dz = pz - start[2]
    # Pi' = Pi x omega
    rx = py * wz - pz * wy
    ry = pz * wx - px * wz
    rz = px * wy - py * wx
    sx = rx * inv
    sy = ry * inv
    sz = rz * inv
    return dx * dx + dy * dy + dz * dz, dx * rx + dy * ry + dz * rz, sx * sx + sy * sy + sz * sz


def step_return(L: Vec, f: Vec, p: Vec, closure_fraction: float) -> float:
    """g at the end of a step (Pi = ``p``, fields ``f``) if the loop of the record ``L``
    returns inside the step, else NO_RETURN.

    A return: g (the return function) rises through zero (a local minimum of |Pi - Pi1|)
    where the gap is below ``closure_fraction`` of the largest excursion so far.
    """
    if L[L_LAST_G] >= 0.0:
        return NO_RETURN
    gap2, g_end, scaled_speed2 = return_terms(
        L[L_START_MOMENTUM:L_START_MOMENTUM + 3],
        L[L_INVERSE_NORM], f, p)
    if g_end < 0.0 or gap2 >= closure_fraction ** 2.0 * L[L_MAX_GAP2]:
        return NO_RETURN
    return g_end


def add_step(L: Out, dynamic: float, solid: float, energy: float, f: Vec, p: Vec,
             duration: float) -> bool:
    """Add a committed step of ``duration`` s to the loop record ``L``: its quadratures,
    and its end (Pi = ``p``, energy, fields ``f``). Returns True if the gauge moved (the
    Dirac string came near)."""
    L[L_DYNAMIC] = L[L_DYNAMIC] + dynamic
    L[L_SOLID] = L[L_SOLID] + solid
    L[L_ENERGY_MIN] = min(L[L_ENERGY_MIN], energy)
    L[L_ENERGY_MAX] = max(L[L_ENERGY_MAX], energy)
    inv = L[L_INVERSE_NORM]
    dx, dy, dz = p[0] * inv, p[1] * inv, p[2] * inv
    switched = (1.0 + L[L_GAUGE] * dx + L[L_GAUGE + 1] * dy + L[L_GAUGE + 2] * dz
                < GAUGE_SWITCH)
    if switched:
        # Move the Dirac string: S_m = S_n - Omega(n, p_start, p_now) for m = p_now.
        L[L_SOLID] = L[L_SOLID] - triangle_solid_angle(
            L[L_GAUGE:L_GAUGE + 3],
            L[L_START_DIRECTION:L_START_DIRECTION + 3],
            (dx, dy, dz))
        L[L_GAUGE] = dx
        L[L_GAUGE + 1] = dy
        L[L_GAUGE + 2] = dz
    gap2, g, scaled_speed2 = return_terms(
        L[L_START_MOMENTUM:L_START_MOMENTUM + 3], inv, f, p)
    L[L_MAX_GAP2] = max(L[L_MAX_GAP2], gap2)
    L[L_LAST_G] = g
    speed = math.sqrt(scaled_speed2) * L[L_NORM]
    L[L_ARC_LENGTH] = L[L_ARC_LENGTH] + 0.5 * duration * (L[L_SPEED] + speed)
    L[L_SPEED] = speed
    return switched


# ------------------------------------------------------------------ a loop's samples
def sample_period(L: Out, time: float, p: Vec, energy: float, f: Vec, moments: Vec,
                  internal_norm: float, internal_zero: float) -> float:
    """The watchdog's period (s) at a sample (time ``time``, Pi = ``p``, E = ``energy``,
    fields ``f``, principal ``moments``, |L_o| = ``internal_norm``) if one is due (a
    hundredth of the last period has passed), else NOT_DUE; NEEDS_ORBIT for a gyrostat
    (|L_o| > ``internal_zero``) whose frozen orbit is stale or not evaluated."""
    if not time - L[L_PERIOD_TIME] >= L[L_PERIOD_STEP]:
        return NOT_DUE
    norm = L[L_NORM]
    if internal_norm <= internal_zero:
        return rigid_body_period(moments, norm * norm, energy)
    if not L[L_FROZEN_PERIOD] > 0.0 or frozen_stale(
            L[L_FROZEN_FIELDS:L_FROZEN_FIELDS + 9],
            L[L_FROZEN_SCALE], L[L_FROZEN_INVARIANT], f, p, norm):
        return NEEDS_ORBIT
    return L[L_FROZEN_PERIOD]


def add_sample(L: Out, time: float, p: Vec, energy: float, f: Vec, moments: Vec,
               separatrix_inverse: float, internal_norm: float, internal_zero: float,
               period: float) -> None:
    """Note the state at a telemetry sample in the loop record ``L`` (time ``time``,
    Pi = ``p``, E = ``energy``; the sample's fields ``f``, principal ``moments``, 1/I2 and
    |L_o|): its |L_o|, its side of the separatrix, the watchdog's period count (``period``:
    sample_period's, or NOT_DUE), the arc-length bound and the paper's conditions."""
    if internal_norm > L[L_INTERNAL_MAX]:
        L[L_INTERNAL_MAX] = internal_norm
    norm = L[L_NORM]
    # The same arithmetic as regime_sign: E > l^2 / (2 I2) exactly when excess > 0.
    excess = energy - 0.5 * norm * norm * separatrix_inverse
    above = excess > 0.0
    # A gyrostat's side of its separatrix is judged by its frozen orbit (the reference).
    rigid = internal_norm <= internal_zero
    if rigid and above != (L[L_REGIME_SIGN] > 0.0):
        L[L_CROSSED] = 1.0
    elapsed = time - L[L_SAMPLE_TIME]
    if period != NOT_DUE:
        # The period once per hundredth of a period, not per sample: a watchdog's accuracy.
        L[L_PERIODS] = L[L_PERIODS] + (time - L[L_PERIOD_TIME]) / period
        L[L_PERIOD_TIME] = time
        L[L_PERIOD_STEP] = PERIOD_STEP * period if period < math.inf else 0.0
    inverse_smallest = 1.0 / moments[0]
    rate = (norm + internal_norm) / moments[0]   # the paper's speed bound's rate
    L[L_BOUND_INTEGRAL] = L[L_BOUND_INTEGRAL] + elapsed * (
        rate if rate > L[L_BOUND_RATE] else L[L_BOUND_RATE])
    L[L_BOUND_RATE] = rate
    if inverse_smallest > L[L_INVERSE_SMALLEST_MAX]:
        L[L_INVERSE_SMALLEST_MAX] = inverse_smallest
    if separatrix_inverse < L[L_SEPARATRIX_INVERSE_MIN]:
        L[L_SEPARATRIX_INVERSE_MIN] = separatrix_inverse
    elif separatrix_inverse > L[L_SEPARATRIX_INVERSE_MAX]:
        L[L_SEPARATRIX_INVERSE_MAX] = separatrix_inverse
    last = L[L_EXCESS]
    if rigid and above != (last > 0.0) and L[L_HAS_CROSSING] == 0.0:
        weight = last / (last - excess)
        L[L_HAS_CROSSING] = 1.0
        L[L_CROSSING_TIME] = L[L_SAMPLE_TIME] + weight * elapsed
        previous = L[L_SEPARATRIX_INVERSE]
        L[L_CROSSING_ENERGY] = 0.5 * norm * norm * (
            previous + weight * (separatrix_inverse - previous))
    L[L_EXCESS] = excess
    L[L_SEPARATRIX_INVERSE] = separatrix_inverse
    if L[L_AXES] >= 0.0:
        i1, i2, i3 = int(L[L_AXES]), int(L[L_AXES + 1]), int(L[L_AXES + 2])
        d1 = f[_diagonal(i1)]
        if abs(f[1]) + abs(f[2]) + abs(f[4]) > DIAGONAL_SLACK * d1 or \
                not d1 > f[_diagonal(i2)] > f[_diagonal(i3)]:
            L[L_AXES] = -1.0   # no longer the paper's case in the same axes
            L[L_AXES + 1] = -1.0
            L[L_AXES + 2] = -1.0
        else:
            if (L[L_SAMPLE_MOMENTUM + i1] > 0.0) != (p[i1] > 0.0):
                L[L_FLIPPED_1] = 1.0
            if (L[L_SAMPLE_MOMENTUM + i3] > 0.0) != (p[i3] > 0.0):
                L[L_FLIPPED_3] = 1.0
            # The turn about e_k: (Pi_before x Pi) . e_k; angulos gives its sign as
            # -sign(Pi_i1) about e_i1 and +sign(Pi_i3) about e_i3 (I1 < I2 < I3).
            j, k = (i1 + 1) % 3, (i1 + 2) % 3
            if (L[L_SAMPLE_MOMENTUM + j] * p[k] - L[L_SAMPLE_MOMENTUM + k] * p[j]) * p[i1] > 0.0:
                L[L_REVERSALS_1] = L[L_REVERSALS_1] + 1.0
            j, k = (i3 + 1) % 3, (i3 + 2) % 3
            if (L[L_SAMPLE_MOMENTUM + j] * p[k] - L[L_SAMPLE_MOMENTUM + k] * p[j]) * p[i3] < 0.0:
                L[L_REVERSALS_3] = L[L_REVERSALS_3] + 1.0
    L[L_SAMPLE_MOMENTUM] = p[0]
    L[L_SAMPLE_MOMENTUM + 1] = p[1]
    L[L_SAMPLE_MOMENTUM + 2] = p[2]
    L[L_SAMPLE_TIME] = time


def wrap_angle(angle: float) -> float:
    """An angle (rad) wrapped to (-pi, pi] (satphase.core.rotation.wrap_angle)."""
    wrapped = math.fmod(angle, 2.0 * math.pi)
    if wrapped <= -math.pi:
        wrapped += 2.0 * math.pi
    elif wrapped > math.pi:
        wrapped -= 2.0 * math.pi
    return wrapped


def loop_close(L: Vec, attitude: Vec, p: Vec, spatial: Vec, start_attitude: Vec,
               time: float, start_time: float, period: float, internal_norm: float,
               smallest: float, rigid: bool
               ) -> tuple[float, float, float, float, float, float, float, float, float,
                          float, float, float]:
    """The phases of the loop record ``L`` closed in the state R = ``attitude``, Pi = ``p``
    (L = ``spatial``) at ``time`` (s since the run's origin), R(t1) = ``start_attitude`` at
    ``start_time``; ``internal_norm`` and ``smallest``: |L_o| and the smallest principal
    moment of the sample at or after ``time``; ``period``: the watchdog's period there;
    ``rigid``: |L_o| stayed at or below internal_momentum_zero (the paper's bounds apply).

    (theta_m, theta_geometric, theta_dynamic, theta_integrated, formula_residual,
    closure_gap, solid_angle, theta_m_unwrapped, bound_low, bound_high (0 unless
    ``rigid``), rigid_body_periods, arc_length_bound): satphase.core.loops.LoopRecord.close's
    arithmetic, in its order."""
    inv = L[L_INVERSE_NORM]
    dx = p[0] * inv
    dy = p[1] * inv
    dz = p[2] * inv
    sx = L[L_START_DIRECTION]
    sy = L[L_START_DIRECTION + 1]
    sz = L[L_START_DIRECTION + 2]
    # Close the curve with the geodesic back to the start (seen from the gauge point).
    solid = L[L_SOLID] + triangle_solid_angle(L[L_GAUGE:L_GAUGE + 3], (dx, dy, dz),
                                              (sx, sy, sz))
    solid = math.remainder(solid, 4.0 * math.pi)
    dynamic = L[L_DYNAMIC] * inv
    unwrapped = -solid + dynamic
    # The minimal body rotation G taking Pi(t2) to Pi(t1) (the horizontal lift of the
    # closing geodesic); the monodromy R(t2) G^-1 R(t1)^-1, its angle about L/|L|.
    ax = p[0]
    ay = p[1]
    az = p[2]
    bx = L[L_START_MOMENTUM]
    by = L[L_START_MOMENTUM + 1]
    bz = L[L_START_MOMENTUM + 2]
    cx, cy, cz, cw = quat_normalize((
        ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx,
        math.sqrt((ax * ax + ay * ay + az * az) * (bx * bx + by * by + bz * bz))
        + (ax * bx + ay * by + az * bz)))
    hx, hy, hz, hw = quat_multiply(attitude, (-cx, -cy, -cz, cw))
    mx, my, mz, mw = quat_multiply((hx, hy, hz, hw), (-start_attitude[0], -start_attitude[1],
                                                      -start_attitude[2], start_attitude[3]))
    theta_integrated = wrap_angle(2.0 * math.atan2(
        mx * (spatial[0] * inv) + my * (spatial[1] * inv) + mz * (spatial[2] * inv), mw))
    theta_m = wrap_angle(unwrapped)
    ex = dy * sz - dz * sy
    ey = dz * sx - dx * sz
    ez = dx * sy - dy * sx
    gap = math.atan2(math.sqrt(python_sum(3, ex * ex, ey * ey, ez * ez)),
                     python_sum(3, dx * sx, dy * sy, dz * sz))
    duration = time - start_time
    low = 0.0
    high = 0.0
    if rigid:
        low = -solid + 2.0 * L[L_ENERGY_MIN] * duration * inv
        high = -solid + 2.0 * L[L_ENERGY_MAX] * duration * inv
    # The stretch since the last sample (a loop closing inside an interval).
    norm = L[L_NORM]
    tail = time - L[L_SAMPLE_TIME]
    periods = L[L_PERIODS] + (time - L[L_PERIOD_TIME]) / period
    # (The speed bound's rate of the sample: (l + |L_o|) / I1.)
    bound = norm * (L[L_BOUND_INTEGRAL]
                    + tail * max(L[L_BOUND_RATE], (norm + internal_norm) / smallest))
    return (theta_m, wrap_angle(-solid), wrap_angle(dynamic), theta_integrated,
            wrap_angle(theta_m - theta_integrated), gap, solid, unwrapped, low, high, periods,
            bound)


def _diagonal(axis: int) -> int:
    """Index of J's diagonal entry along body ``axis`` in its six entries."""
    return _DIAGONAL_0 if axis == 0 else (_DIAGONAL_1 if axis == 1 else _DIAGONAL_2)


# ------------------------------------------------------------------ interpolation
def lagrange_weights(x: Vec, m: int, s: Vec, n: int, W: Out) -> None:
    """W[i m + j] = l_j(s[i]) for the Lagrange basis of the ``m`` nodes ``x``, at the ``n``
    points ``s``: the product over l != j of (s_i - x_l) / (x_j - x_l), left to right."""
    for i in range(n):
        for j in range(m):
            acc = 1.0
            for k in range(m):
                factor = 1.0 if k == j else (s[i] - x[k]) / (x[j] - x[k])
                acc = factor if k == 0 else acc * factor
            W[i * m + j] = acc


def interpolate_rows(W: Vec, m: int, n: int, values: Vec, rows: Out) -> None:
    """rows[9 i + k] = sum_j W[i m + j] values[9 j + k], summed left to right over the
    ``m`` nodes (their (J, v) rows of 9 in ``values``), for the ``n`` points of ``W``."""
    for i in range(n):
        # Nine sums side by side (the compiled form keeps them in registers).
        w = W[i * m]
        r0, r1, r2 = w * values[0], w * values[1], w * values[2]
        r3, r4, r5 = w * values[3], w * values[4], w * values[5]
        r6, r7, r8 = w * values[6], w * values[7], w * values[8]
        for j in range(1, m):
            w = W[i * m + j]
            b = 9 * j
            r0, r1, r2 = r0 + w * values[b], r1 + w * values[b + 1], r2 + w * values[b + 2]
            r3, r4, r5 = r3 + w * values[b + 3], r4 + w * values[b + 4], r5 + w * values[b + 5]
            r6, r7, r8 = r6 + w * values[b + 6], r7 + w * values[b + 7], r8 + w * values[b + 8]
        b = 9 * i
        rows[b] = r0
        rows[b + 1] = r1
        rows[b + 2] = r2
        rows[b + 3] = r3
        rows[b + 4] = r4
        rows[b + 5] = r5
        rows[b + 6] = r6
        rows[b + 7] = r7
        rows[b + 8] = r8


def stage_rows(x: Vec, m: int, values: Vec, s_a: float, s_b: float, c: Vec, n: int,
               rows: Out) -> None:
    """The interpolated (J, v) rows at the ``n`` stages (nodes ``c``) of the step
    [s_a, s_b] of interval time, over the stencil's ``m`` nodes ``x`` and ``values``."""
    points = [0.0] * MAX_ROWS
    W = [0.0] * (MAX_ROWS * MAX_NODES)
    for i in range(n):
        points[i] = s_a + c[i] * (s_b - s_a)
    lagrange_weights(x, m, points, n, W)
    interpolate_rows(W, m, n, values, rows)


# ------------------------------------------------------------------ the step
def rkmk_step(tab: int, h: float, p: Vec, rows: Vec, n: int, norm: float, gauge: Vec,
              out: Out) -> None:
    """The generated RKMK step of tableau ``tab`` (0 dop853, 1 dopri5) of size ``h`` from
    Pi = ``p`` over the ``n`` stage rows: out = (u, dynamic, solid, error). (External: C
    calls the generated core_<tableau>.)"""
    fields = [rows[9 * i:9 * i + 9] for i in range(n)]
    result = STEPS[tab](h, p[0], p[1], p[2], fields, norm, gauge[0], gauge[1], gauge[2])
    for k in range(6):
        out[k] = result[k]


# ------------------------------------------------------------------ a loop's return, located
def return_g(tab: int, x: Vec, m: int, values: Vec, c: Vec, n: int, s_a: float, span: float,
             tau: float, attitude: Vec, p: Vec, spatial: Vec, norm: float, L: Vec) -> float:
    """The return function g at tau s after the step's start s_a (interval time): the step
    of size tau re-taken from (``attitude``, Pi = ``p``) with its own stage fields, and g of
    the loop record ``L`` at its end; g at the start (the record's last) for tau <= 0."""
    if tau <= 0.0:
        return L[L_LAST_G]
    rows = [0.0] * (9 * MAX_ROWS)
    out = [0.0] * 6
    stage_rows(x, m, values, s_a, s_a + tau / span, c, n, rows)
    rkmk_step(tab, tau, p, rows, n, norm, L[L_GAUGE:L_GAUGE + 3], out)
    ax, ay, az, aw, px, py, pz = advance(attitude, (out[0], out[1], out[2]), spatial)
    gap2, g, scaled_speed2 = return_terms(
        L[L_START_MOMENTUM:L_START_MOMENTUM + 3],
        L[L_INVERSE_NORM], rows[9 * (n - 1):9 * n], (px, py, pz))
    return g


def return_root(tab: int, x: Vec, m: int, values: Vec, c: Vec, n: int, s_a: float,
                span: float, h: float, attitude: Vec, p: Vec, spatial: Vec, norm: float,
                L: Vec, xtol: float, rtol: float, maxiter: int) -> tuple[float, float]:
    """(tau, status): the root of return_g in [0, h] by brentq (ROOT_FOUND), or another
    brentq status (the caller then raises as scipy.optimize.brentq does)."""
    B = [0.0] * B_N
    fa = return_g(tab, x, m, values, c, n, s_a, span, 0.0, attitude, p, spatial, norm, L)
    fb = return_g(tab, x, m, values, c, n, s_a, span, h, attitude, p, spatial, norm, L)
    done = brent_begin(B, 0.0, h, fa, fb, xtol, rtol, maxiter)
    while not done:
        done = brent_next(B, return_g(tab, x, m, values, c, n, s_a, span, B[B_XCUR],
                                      attitude, p, spatial, norm, L))
    return B[B_XCUR], B[B_STATUS]


# ------------------------------------------------------------------ brentq
def brent_begin(B: Out, xa: float, xb: float, fa: float, fb: float, xtol: float,
                rtol: float, maxiter: int) -> bool:
    """Start scipy.optimize.brentq (scipy/optimize/Zeros/brentq.c, step for step) on [xa, xb]
    with f(xa) = ``fa``, f(xb) = ``fb``, in the record ``B``. True once done (B[B_STATUS],
    the root B[B_XCUR]); else f is wanted at B[B_XCUR] (brent_next)."""
    B[B_XPRE] = xa
    B[B_XCUR] = xb
    B[B_XBLK] = 0.0
    B[B_FPRE] = fa
    B[B_FCUR] = fb
    B[B_FBLK] = 0.0
    B[B_SPRE] = 0.0
    B[B_SCUR] = 0.0
    B[B_XTOL] = xtol
    B[B_RTOL] = rtol
    B[B_ITERATION] = 0.0
    B[B_MAXITER] = float(maxiter)
    if math.isnan(fa) or math.isnan(fb):
        B[B_STATUS] = ROOT_NAN
        return True
    B[B_STATUS] = ROOT_FOUND
    if fa == 0.0:
        B[B_XCUR] = xa
        return True
    if fb == 0.0:
        return True
    if (math.copysign(1.0, fa) < 0.0) == (math.copysign(1.0, fb) < 0.0):
        B[B_STATUS] = ROOT_SIGN_ERROR
        return True
    if not 0.0 < B[B_MAXITER]:
        B[B_STATUS] = ROOT_NOT_CONVERGED
        return True
    return _brent_advance(B)


def brent_next(B: Out, f: float) -> bool:
    """Continue brentq with f(B[B_XCUR]) = ``f``; True once done."""
    if math.isnan(f):
        B[B_STATUS] = ROOT_NAN
        return True
    B[B_FCUR] = f
    B[B_ITERATION] = B[B_ITERATION] + 1.0
    if not B[B_ITERATION] < B[B_MAXITER]:
        B[B_STATUS] = ROOT_NOT_CONVERGED
        return True
    return _brent_advance(B)


def _brent_advance(B: Out) -> bool:
    """One round of brentq's loop up to its next evaluation: True if it converged."""
    xpre, xcur, xblk = B[B_XPRE], B[B_XCUR], B[B_XBLK]
    fpre, fcur, fblk = B[B_FPRE], B[B_FCUR], B[B_FBLK]
    spre, scur = B[B_SPRE], B[B_SCUR]
    if fpre != 0.0 and fcur != 0.0 and \
            (math.copysign(1.0, fpre) < 0.0) != (math.copysign(1.0, fcur) < 0.0):
        xblk = xpre
        fblk = fpre
        spre = xcur - xpre
        scur = spre
    if abs(fblk) < abs(fcur):
        xpre = xcur
        xcur = xblk
        xblk = xpre
        fpre = fcur
        fcur = fblk
        fblk = fpre
    delta = (B[B_XTOL] + B[B_RTOL] * abs(xcur)) / 2.0
    sbis = (xblk - xcur) / 2.0
    if fcur == 0.0 or abs(sbis) < delta:
        _brent_store(B, xpre, xcur, xblk, fpre, fcur, fblk, spre, scur)
        B[B_STATUS] = ROOT_FOUND
        return True
    if abs(spre) > delta and abs(fcur) < abs(fpre):
        if xpre == xblk:
            stry = -fcur * (xcur - xpre) / (fcur - fpre)
        else:
            dpre = (fpre - fcur) / (xpre - xcur)
            dblk = (fblk - fcur) / (xblk - xcur)
            stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
        bound = abs(spre) if abs(spre) < 3.0 * abs(sbis) - delta else 3.0 * abs(sbis) - delta
        if 2.0 * abs(stry) < bound:
            spre = scur
            scur = stry
        else:
            spre = sbis
            scur = sbis
    else:
        spre = sbis
        scur = sbis
    xpre = xcur
    fpre = fcur
    if abs(scur) > delta:
        xcur = xcur + scur
    else:
        xcur = xcur + (delta if sbis > 0.0 else -delta)
    _brent_store(B, xpre, xcur, xblk, fpre, fcur, fblk, spre, scur)
    return False


def _brent_store(B: Out, xpre: float, xcur: float, xblk: float, fpre: float, fcur: float,
                 fblk: float, spre: float, scur: float) -> None:
    """Keep brentq's points, values and steps in its record."""
    B[B_XPRE] = xpre
    B[B_XCUR] = xcur
    B[B_XBLK] = xblk
    B[B_FPRE] = fpre
    B[B_FCUR] = fcur
    B[B_FBLK] = fblk
    B[B_SPRE] = spre
    B[B_SCUR] = scur


# ------------------------------------------------------------------ an interval
def interval_speed(f: Vec, p: Vec) -> float:
    """|omega_B| (rad/s, plus 1e-300: never 0) at Pi = ``p`` under the fields ``f``."""
    wx, wy, wz, energy = omega_energy(f, p)
    return math.sqrt(wx * wx + wy * wy + wz * wz) + 1e-300


def auto_tableau(span: float, speed: float) -> int:
    """integrator 'auto': the tableau code of an interval of ``span`` s (``speed``: |omega_B|
    at its start): dopri5 (1) below the turn AUTO_DOPRI5_TURN (5(4) has 7 stages instead of
    13 and stays far under the tolerance there), else dop853 (0)."""
    return 1 if span * speed < AUTO_DOPRI5_TURN else 0


def first_step(span: float, speed: float) -> float:
    """Size (s) of the first try of a run: the interval of ``span`` s, or less if the body
    turns fast (``speed``: |omega_B| at its start, rad/s)."""
    return min(span, FIRST_STEP_TURN / speed)


def open_arc_due(L: Vec, open_arc_periods: float) -> bool:
    """Whether the loop of the record ``L`` ends as an open arc at this sample: it has not
    returned after ``open_arc_periods`` periods (the watchdog's count)."""
    return L[L_PERIODS] >= open_arc_periods


def interval_steps(st: Out, L: Out, has_loop: bool, x: Vec, m: int, values: Vec,
                   w_full: Vec, c: Vec, n: int, tab: int, exponent: float, span: float,
                   t_left: float, t_right: float, tolerance: float, closure: float,
                   max_substeps: int, norm: float, spatial: Vec, dense: bool, D: Out,
                   P: IOut, dense_rows: int, context: int, index: int) -> int:
    """Integrate the interval from the interval time st[S_S] towards 1: adaptive RKMK
    substeps (tableau ``tab``, ``n`` stages at ``c``, error exponent ``exponent``) over the
    stencil's ``m`` nodes ``x`` and (J, v) ``values`` (``w_full``: the weights of a whole
    interval's step), each committed to the state ``st`` and (``has_loop``) the loop record
    ``L``, the loop's return located inside its substep. ``span`` s, ``t_left`` and
    ``t_right``: the interval and its ends (s since the run's origin); ``norm``: |L| (1 if
    0); ``spatial``: L. With ``dense``, each committed substep is logged to ``D`` (of
    ``dense_rows`` rows; log_substep: the interval's ``context`` offset, the block's sample
    ``index``). Returns an INTERVAL_* answer (resume by calling again)."""
    rows = [0.0] * (9 * MAX_ROWS)
    out = [0.0] * 6
    s = st[S_S]
    while s < 1.0:
        if dense and P[P_DENSE] >= dense_rows:
            return INTERVAL_DENSE_FULL
        remaining = 1.0 - s
        pieces = max(1, math.ceil(remaining * span / st[S_STEP_GUESS] - 1e-9))
        s_b = 1.0 if pieces == 1 else s + remaining / pieces
        h = (s_b - s) * span
        if s == 0.0 and s_b == 1.0:
            interpolate_rows(w_full, m, n, values, rows)
        else:
            stage_rows(x, m, values, s, s_b, c, n, rows)
        if has_loop:
            rkmk_step(tab, h, st[S_MOMENTUM:S_MOMENTUM + 3], rows, n, norm,
                      L[L_GAUGE:L_GAUGE + 3], out)
        else:
            rkmk_step(tab, h, st[S_MOMENTUM:S_MOMENTUM + 3], rows, n, norm, (0.0, 0.0, 1.0),
                      out)
        st[S_TRIES] = st[S_TRIES] + 1.0
        if st[S_TRIES] > float(max_substeps):
            return INTERVAL_TOO_MANY_SUBSTEPS
        accepted = step_accepted(h, out[5], tolerance)
        st[S_STEP_GUESS] = next_step(h, out[5], tolerance, exponent, accepted)
        if not accepted:
            st[S_REJECTED] = st[S_REJECTED] + 1.0
            continue
        st[S_ACCEPTED] = st[S_ACCEPTED] + 1.0
        ax, ay, az, aw, px, py, pz = advance(st[S_ATTITUDE:S_ATTITUDE + 4],
                                             (out[0], out[1], out[2]), spatial)
        if has_loop:
            g_end = step_return(L, rows[9 * (n - 1):9 * n], (px, py, pz), closure)
            if g_end != NO_RETURN:
                # The return inside this step: its root, the state committed there.
                tau = h
                if g_end != 0.0 and not return_g(
                        tab, x, m, values, c, n, s, span, h, st[S_ATTITUDE:S_ATTITUDE + 4],
                        st[S_MOMENTUM:S_MOMENTUM + 3], spatial, norm, L) <= 0.0:
                    tau, status = return_root(
                        tab, x, m, values, c, n, s, span, h, st[S_ATTITUDE:S_ATTITUDE + 4],
                        st[S_MOMENTUM:S_MOMENTUM + 3], spatial, norm, L, ROOT_XTOL,
                        ROOT_RTOL, ROOT_MAXITER)
                    if status != ROOT_FOUND:
                        st[S_STEP] = h
                        return INTERVAL_ROOT_FAILED
                s_star = s + tau / span
                stage_rows(x, m, values, s, s_star, c, n, rows)
                rkmk_step(tab, tau, st[S_MOMENTUM:S_MOMENTUM + 3], rows, n, norm,
                          L[L_GAUGE:L_GAUGE + 3], out)
                ax, ay, az, aw, px, py, pz = advance(st[S_ATTITUDE:S_ATTITUDE + 4],
                                                     (out[0], out[1], out[2]), spatial)
                _commit(st, L, has_loop, ax, ay, az, aw, px, py, pz, rows[9 * (n - 1):9 * n],
                        out[3], out[4], t_left + s_star * span)
                if dense:
                    log_substep(D, P, st, context, index)
                st[S_S] = s_star
                return INTERVAL_RETURNED
        _commit(st, L, has_loop, ax, ay, az, aw, px, py, pz, rows[9 * (n - 1):9 * n],
                out[3], out[4], t_left + s_b * span if s_b < 1.0 else t_right)
        if dense:
            log_substep(D, P, st, context, index)
        s = s_b
        st[S_S] = s
    return INTERVAL_DONE


def _commit(st: Out, L: Out, has_loop: bool, ax: float, ay: float, az: float, aw: float,
            px: float, py: float, pz: float, f: Vec, dynamic: float, solid: float,
            time: float) -> None:
    """Make (R, Pi) the state at ``time`` (its substep's start kept in st[S_START_*]); the
    step's quadratures and end (fields ``f``) added to the loop record."""
    st[S_START_TIME] = st[S_TIME]
    for k in range(4):
        st[S_START_ATTITUDE + k] = st[S_ATTITUDE + k]
    for k in range(3):
        st[S_START_MOMENTUM + k] = st[S_MOMENTUM + k]
    st[S_ATTITUDE] = ax
    st[S_ATTITUDE + 1] = ay
    st[S_ATTITUDE + 2] = az
    st[S_ATTITUDE + 3] = aw
    st[S_MOMENTUM] = px
    st[S_MOMENTUM + 1] = py
    st[S_MOMENTUM + 2] = pz
    duration = time - st[S_TIME]
    st[S_TIME] = time
    wx, wy, wz, energy = omega_energy(f, (px, py, pz))
    st[S_ENERGY] = energy
    if has_loop and add_step(L, dynamic, solid, energy, f, (px, py, pz), duration):
        st[S_GAUGE_CHANGES] = st[S_GAUGE_CHANGES] + 1.0


def log_substep(D: Out, P: IOut, st: Vec, context: int, index: int) -> None:
    """The substep just committed (its start st[S_START_*], its end's time) to the dense
    log's row P[P_DENSE], with its interval's ``context`` offset and the block's sample
    ``index``."""
    row = D_N * P[P_DENSE]
    D[row + D_START_TIME] = st[S_START_TIME]
    D[row + D_END_TIME] = st[S_TIME]
    copy_floats(D, row + D_ATTITUDE, st, S_START_ATTITUDE, 7)  # R (4) and Pi (3)
    D[row + D_CONTEXT] = float(context)
    D[row + D_SAMPLE] = float(index)
    P[P_DENSE] = P[P_DENSE] + 1


def log_context(DC: Out, P: IOut, N: IVec, E: Vec, x: Vec, km: int, values: Vec,
                span: float, t_left: float) -> None:
    """The interval's dense-output context (what re-stepping one of its substeps to any time
    inside it takes) to ``DC`` from P[P_CTX], which becomes P[P_CTX_KEY]."""
    row = P[P_CTX]
    low = N[N_ORIGIN] % ORIGIN_SPLIT
    # Exact: a multiple of 2**32 below 2**63 (31 bits), scaled by a power of two.
    DC[row + DC_ORIGIN_HIGH] = float(N[N_ORIGIN] - low) * ORIGIN_SCALE
    DC[row + DC_ORIGIN_LOW] = float(low)
    DC[row + DC_T_LEFT] = t_left
    DC[row + DC_SPAN] = span
    DC[row + DC_TABLEAU] = float(N[N_TABLEAU])
    DC[row + DC_NORM] = E[E_NORM]
    copy_floats(DC, row + DC_SPATIAL, E, E_SPATIAL, 3)
    DC[row + DC_KM] = float(km)
    copy_floats(DC, row + DC_NODES, x, 0, km)
    copy_floats(DC, row + DC_NODES + km, values, 0, 9 * km)
    P[P_CTX_KEY] = row
    P[P_CTX] = row + DC_NODES + 10 * km


# ------------------------------------------------------------------ the estimator's record
# The estimator's state, one record that both forms hold alike (satphase.core.estimator owns
# it; feed and finish_feed advance it): ``N``, its ints, and ``E``, its floats (the interval
# record ``st`` first, S_*), with the loop record ``L`` beside them; a sample works on a copy
# of the three (committed when it is done) and a warm-up trial on another.
#
# The ring of the last C_CAP samples is not copied: its buffers (``RS`` the stamps, ``RF``
# the (J, v) fields, nine per slot, ``RX`` the rest, R_X per slot) are shared by the record
# and its copies, its samples in slots N[N_RING_BASE] onwards. A sample is written to the
# free slot after the ring's (so a failed one leaves the record's ring as it was) and to its
# mirror RING_SLOTS further on, so that the ring's samples are always consecutive slots
# (a stencil's fields one slice of RF).
N_COUNT: Final = 0          # samples in the run
N_FIRST_INDEX: Final = 1    # absolute index (in the run) of the ring's oldest sample
N_NEXT_END: Final = 2       # absolute index of the next interval end to integrate
N_LAST_STAMP: Final = 3     # the last accepted stamp (ns), if N_HAS_STAMP
N_HAS_STAMP: Final = 4
N_ORIGIN: Final = 5         # the run's first stamp (ns), if N_HAS_ORIGIN
N_HAS_ORIGIN: Final = 6
N_RING_BASE: Final = 7      # the ring's oldest sample's slot (0 to RING_SLOTS - 1)
N_RING_LEN: Final = 8
N_TABLEAU: Final = 9        # 0 dop853, 1 dopri5
N_HAS_GUESS: Final = 10     # E[S_STEP_GUESS] set (the run's first interval has begun)
N_HAS_LOOP: Final = 11      # L holds a loop (|L| > 0)
N_ACCEPTED: Final = 12      # the work counters
N_SUBSTEPS: Final = 13
N_REJECTED: Final = 14
N_GAUGE: Final = 15
N_PHASE: Final = 16         # a work copy's sample: PHASE_*
N_STAGE: Final = 17         # its interval: STAGE_*
N_END: Final = 18           # the interval's end and its stencil's last sample (absolute)
N_LAST: Final = 19
N_SET: Final = 20           # the offset of its node set in ``sets``
N_POS: Final = 21           # the next output row of the work
N_N: Final = 22
E_NORM: Final = S_N         # |L|
E_SPATIAL: Final = S_N + 1  # L (inertial frame)
E_N: Final = S_N + 4
RING_CAP: Final = 20        # most samples kept: interpolation_order <= 10, look-ahead <= 8
RING_SLOTS: Final = 2 * RING_CAP
RS_N: Final = 2 * RING_SLOTS            # the ring's buffers: slots and their mirrors
RF_N: Final = 9 * RS_N
X_SEPARATRIX_INVERSE: Final = 0         # RX, per slot: 1 / I2, |L_o|, principal moments
X_INTERNAL_NORM: Final = 1
X_MOMENTS: Final = 2
R_X: Final = 5
RX_N: Final = R_X * RS_N

#: The settings ``C`` (floats).
C_ORDER: Final = 0
C_LOOKAHEAD: Final = 1
C_CAP: Final = 2            # order + look-ahead + 1 samples kept
C_INTEGRATOR: Final = 3     # 0 dop853, 1 dopri5, 2 auto
C_TOLERANCE: Final = 4
C_MAX_SUBSTEPS: Final = 5
C_CLOSURE: Final = 6
C_OPEN_ARC: Final = 7
C_TRIANGLE: Final = 8
C_INTERNAL_ZERO: Final = 9
C_DENSE: Final = 10         # log each committed substep (the dense output)
C_N: Final = 11
#: The tableaus ``T``: for each code, its stage rows, error exponent and stage nodes c.
T_ROWS: Final = 0
T_EXPONENT: Final = 1
T_C: Final = 2
T_N: Final = 2 + MAX_ROWS
#: The node sets met (``sets``, a cache: not part of the state): how many, the next to
#: replace, the last found, and the nodes last met that are not known (pending); then each
#: set: its nodes, those conditioned_stencil keeps (their indices and values), and the
#: weights of a whole interval's step at each tableau's stages over those.
SETS_COUNT: Final = 0
SETS_NEXT: Final = 1
SETS_LAST: Final = 2
SETS_PENDING_M: Final = 3
SETS_PENDING: Final = 4
SETS_BASE: Final = 4 + MAX_NODES
NODE_SETS: Final = 64
SET_M: Final = 0
SET_KM: Final = 1
SET_NODES: Final = 2
SET_KX: Final = 2 + MAX_NODES
SET_IDX: Final = 2 + 2 * MAX_NODES
SET_W: Final = 2 + 3 * MAX_NODES
W_N: Final = MAX_ROWS * MAX_NODES
SET_N: Final = SET_W + 2 * W_N
SETS_N: Final = SETS_BASE + NODE_SETS * SET_N
#: The block's progress ``P``: the next sample, the next output row; the dense log's rows
#: of D and floats of DC written, and those of committed samples (the block's); the
#: interval's context's offset in DC (-1: none yet).
P_NEXT: Final = 0
P_POS: Final = 1
P_DENSE: Final = 2
P_DENSE_DONE: Final = 3
P_CTX: Final = 4
P_CTX_DONE: Final = 5
P_CTX_KEY: Final = 6
P_N: Final = 7
#: The dense output's log (with C[C_DENSE]): ``D``, D_N floats per committed substep (its
#: start's time, R and Pi; its end's time; its interval's row in ``DC``; the block's
#: sample, -1 in finish_feed), and ``DC``, per interval from its offset (D_CONTEXT): the
#: run's origin in two exact parts (high * ORIGIN_SPLIT + low ns), the interval's left end
#: and span (s), its tableau, |L| and L, the kept stencil's km nodes and (J, v) values from
#: DC_NODES (DC_NODES + 10 km floats, at most DC_MAX).
D_START_TIME: Final = 0
D_END_TIME: Final = 1
D_ATTITUDE: Final = 2
D_MOMENTUM: Final = 6
D_CONTEXT: Final = 9
D_SAMPLE: Final = 10
D_N: Final = 11
DC_ORIGIN_HIGH: Final = 0
DC_ORIGIN_LOW: Final = 1
DC_T_LEFT: Final = 2
DC_SPAN: Final = 3
DC_TABLEAU: Final = 4
DC_NORM: Final = 5
DC_SPATIAL: Final = 6
DC_KM: Final = 9
DC_NODES: Final = 10
DC_MAX: Final = 10 + 10 * MAX_NODES
ORIGIN_SPLIT: Final = 4294967296
ORIGIN_SCALE: Final = 2.0 ** -32
#: An output row's state (out_state): attitude (4), Pi (3), omega_B (3).
O_N: Final = 10

#: Where a work copy's sample stands (N_PHASE).
PHASE_IDLE: Final = 0       # none begun
PHASE_TRIAL: Final = 1      # the warm-up's trial interval (on the trial copy)
PHASE_INTERVALS: Final = 2  # its intervals
PHASE_FINISH: Final = 3     # finish_feed's interval
#: Where its interval stands (N_STAGE).
STAGE_IDLE: Final = 0
STAGE_START: Final = 1
STAGE_STEPS: Final = 2
STAGE_SAMPLE: Final = 3     # the steps done: the sample at its end to note
STAGE_ARC: Final = 4        # noted: the open-arc watchdog to consult
STAGE_OUT: Final = 5        # the state to output
STEP_DONE: Final = -1

#: feed's and finish_feed's answers. DONE: every sample fed (finish_feed: no interval left);
#: FULL: the output rows are full; PYTHON: the next sample is the reference's (a run's first,
#: a problem, out of order: nothing of it done). After NODES (pending in ``sets``) the
#: sample is begun again; DENSE_FULL (the dense log full: grown by the caller), CLOSE (the
#: loop returned), ARC (an open arc), ORBIT (a gyrostat's frozen orbit to evaluate, then the
#: sample's period noted: STAGE_ARC) are resumed by calling again; TOO_MANY_SUBSTEPS,
#: ROOT_FAILED and NOT_FINITE end the sample (the caller rejects it), and FAILED is the
#: compiled form's where the interpreted one raises (the caller runs that one). COMMITTED:
#: finish_feed's interval is done (call again).
FEED_DONE: Final = 0
FEED_FULL: Final = 1
FEED_PYTHON: Final = 2
FEED_NODES: Final = 3
FEED_DENSE_FULL: Final = 4
FEED_CLOSE: Final = 5
FEED_ARC: Final = 6
FEED_ORBIT: Final = 7
FEED_TOO_MANY_SUBSTEPS: Final = 8
FEED_ROOT_FAILED: Final = 9
FEED_NOT_FINITE: Final = 10
FEED_FAILED: Final = 11
FEED_COMMITTED: Final = 12
#: The drivers whose compiled form answers FEED_FAILED where it fails (not the interpreted
#: rule on the caller's buffers).
FAIL_STATUS: Final = {'feed': FEED_FAILED, 'finish_feed': FEED_FAILED}
#: Of these, how many leading arguments (the record's buffers and sizes, the same from call to
#: call) the compiled form takes bound once (rule_<name>_bind, then rule_<name>_bound).
BOUND: Final = {'feed': 19, 'finish_feed': 16}


def copy_floats(dst: Out, d: int, src: Vec, s: int, n: int) -> None:
    """dst[d:d + n] = src[s:s + n] (external: C memmove)."""
    dst[d:d + n] = src[s:s + n]


def copy_ints(dst: IOut, d: int, src: IVec, s: int, n: int) -> None:
    """dst[d:d + n] = src[s:s + n] (external: C memmove)."""
    dst[d:d + n] = src[s:s + n]


def same_nodes(sets: Vec, base: int, x: Vec, m: int) -> bool:
    """Whether the node set at ``base`` is the ``m`` nodes ``x``."""
    if sets[base + SET_M] != float(m):
        return False
    for i in range(m):
        if sets[base + SET_NODES + i] != x[i]:
            return False
    return True


def find_set(sets: Out, x: Vec, m: int) -> int:
    """The offset of the node set of the ``m`` nodes ``x``, or -1 (then they are pending:
    the caller vets them, add_node_set)."""
    count = int(sets[SETS_COUNT])
    last = int(sets[SETS_LAST])
    # Regular telemetry meets the same set interval after interval: the last one first.
    if last < count and same_nodes(sets, SETS_BASE + last * SET_N, x, m):
        return SETS_BASE + last * SET_N
    for k in range(count):
        if same_nodes(sets, SETS_BASE + k * SET_N, x, m):
            sets[SETS_LAST] = float(k)
            return SETS_BASE + k * SET_N
    sets[SETS_PENDING_M] = float(m)
    for i in range(m):
        sets[SETS_PENDING + i] = x[i]
    return -1


def add_node_set(sets: Out, x: Vec, m: int, kept: Vec, km: int, T: Vec) -> None:
    """Remember the ``m`` nodes ``x`` and the ``km`` (increasing) indices ``kept`` of those
    conditioned_stencil keeps (all of them unless a gap or a run's first intervals make the
    stencil ill conditioned), with the weights of a whole interval's step over the kept
    nodes at each tableau's stages (``T``)."""
    count = int(sets[SETS_COUNT])
    k = count
    if count < NODE_SETS:
        sets[SETS_COUNT] = float(count + 1)
    else:
        k = int(sets[SETS_NEXT])
        sets[SETS_NEXT] = float((k + 1) % NODE_SETS)
    base = SETS_BASE + k * SET_N
    sets[base + SET_M] = 0.0    # not a set until filled
    for i in range(m):
        sets[base + SET_NODES + i] = x[i]
    for j in range(km):
        sets[base + SET_IDX + j] = kept[j]
        sets[base + SET_KX + j] = x[int(kept[j])]
    W = [0.0] * W_N
    for tab in range(2):
        lagrange_weights(sets[base + SET_KX:base + SET_KX + km], km,
                         T[tab * T_N + T_C:tab * T_N + T_C + MAX_ROWS],
                         int(T[tab * T_N + T_ROWS]), W)
        copy_floats(sets, base + SET_W + tab * W_N, W, 0, W_N)
    sets[base + SET_KM] = float(km)
    sets[base + SET_M] = float(m)


def state_finite(E: Vec) -> bool:
    """Whether the state (R, Pi, E) is finite (a NaN state is never output)."""
    return math.isfinite(E[S_ATTITUDE] + E[S_ATTITUDE + 1] + E[S_ATTITUDE + 2] +
                         E[S_ATTITUDE + 3] + E[S_MOMENTUM] + E[S_MOMENTUM + 1] +
                         E[S_MOMENTUM + 2] + E[S_ENERGY])


def interval_stencil(N: IVec, RS: IVec, RF: Vec, sets: Vec, C: Vec, x: Out, values: Out
                     ) -> tuple[float, float, float, float, float]:
    """The kept stencil of the interval N[N_END] over the stencil ending at N[N_LAST] (node
    set N[N_SET]): its nodes into ``x`` and (J, v) rows into ``values``; returns (kept
    nodes, the interval's left end among them, span (s), its ends (s since the origin))."""
    first = max(0, N[N_LAST] - int(C[C_ORDER]) + 1)
    r = N[N_RING_BASE] + first - N[N_FIRST_INDEX]    # the stencil's first slot
    left = N[N_END] - 1 - first
    m = N[N_LAST] - first + 1
    base = N[N_SET]
    km = int(sets[base + SET_KM])
    copy_floats(x, 0, sets, base + SET_KX, km)
    kleft = left
    if km == m:     # the whole stencil: its fields are consecutive
        copy_floats(values, 0, RF, 9 * r, 9 * m)
    else:
        for j in range(km):
            i = int(sets[base + SET_IDX + j])
            copy_floats(values, 9 * j, RF, 9 * (r + i), 9)
            if i == left:
                kleft = j
    t_left_ns = RS[r + left]
    t_right_ns = RS[r + left + 1]
    return (float(km), float(kleft), (t_right_ns - t_left_ns) * NS,
            (t_left_ns - N[N_ORIGIN]) * NS, (t_right_ns - N[N_ORIGIN]) * NS)


def interval_run(N: IOut, E: Out, L: Out, RS: IVec, RF: Vec, RX: Vec, sets: Out, C: Vec,
                 T: Vec, dense: bool, D: Out, DC: Out, dense_rows: int, context_size: int,
                 P: IOut, index: int) -> int:
    """Integrate the interval N[N_END] (from sample N[N_END] - 1 to it) over the stencil
    ending at N[N_LAST], the record's state advanced, from where N[N_STAGE] stands: the node
    set, the tableau and the first step chosen at the start; rules.interval_steps (with
    ``dense``, the interval's context and its substeps logged to DC and D, of
    ``context_size`` floats and ``dense_rows`` rows: the block's sample ``index``); the loop
    record's sample at the interval's end, the open-arc watchdog. Returns STEP_DONE (the
    state at the end to output: N[N_STAGE] is STAGE_OUT) or a FEED_* answer."""
    first = max(0, N[N_LAST] - int(C[C_ORDER]) + 1)
    r = N[N_RING_BASE] + first - N[N_FIRST_INDEX]    # the stencil's first slot
    left = N[N_END] - 1 - first
    right = r + left + 1                              # the interval's end's slot
    has_loop = N[N_HAS_LOOP] != 0
    if N[N_STAGE] == STAGE_START:
        m = N[N_LAST] - first + 1
        x = [0.0] * MAX_NODES
        t_left_ns = RS[r + left]
        span_ns = RS[right] - t_left_ns
        for i in range(m):
            x[i] = (RS[r + i] - t_left_ns) / span_ns
        base = find_set(sets, x, m)
        if base < 0:
            return FEED_NODES
        N[N_SET] = base
        span = span_ns * NS
        speed = interval_speed(RF[9 * (r + left):9 * (r + left) + 9],
                               E[S_MOMENTUM:S_MOMENTUM + 3])
        if int(C[C_INTEGRATOR]) == 2:
            N[N_TABLEAU] = auto_tableau(span, speed)
        if N[N_HAS_GUESS] == 0:
            E[S_STEP_GUESS] = first_step(span, speed)
            N[N_HAS_GUESS] = 1
        zero = [0.0] * (S_N - S_S)
        copy_floats(E, S_S, zero, 0, S_N - S_S)
        if dense:
            P[P_CTX_KEY] = -1   # the interval's context: logged with its first substep
        N[N_STAGE] = STAGE_STEPS
    if N[N_STAGE] == STAGE_STEPS:
        kx = [0.0] * MAX_NODES
        values = [0.0] * (9 * MAX_NODES)
        kept, kleft, span, t_left, t_right = interval_stencil(N, RS, RF, sets, C, kx, values)
        km = int(kept)
        tab = N[N_TABLEAU]
        t = tab * T_N
        w = N[N_SET] + SET_W + tab * W_N
        norm = E[E_NORM] if E[E_NORM] != 0.0 else 1.0
        if dense and P[P_CTX_KEY] < 0:
            if P[P_CTX] + DC_MAX > context_size:
                return FEED_DENSE_FULL
            log_context(DC, P, N, E, kx, km, values, span, t_left)
        status = interval_steps(E, L, has_loop, kx, km, values, sets[w:w + W_N],
                                T[t + T_C:t + T_C + MAX_ROWS], int(T[t + T_ROWS]), tab,
                                T[t + T_EXPONENT], span, t_left, t_right, C[C_TOLERANCE],
                                C[C_CLOSURE], int(C[C_MAX_SUBSTEPS]), norm,
                                E[E_SPATIAL:E_SPATIAL + 3], dense, D, P, dense_rows,
                                P[P_CTX_KEY], index)
        N[N_SUBSTEPS] = N[N_SUBSTEPS] + int(E[S_ACCEPTED])
        N[N_REJECTED] = N[N_REJECTED] + int(E[S_REJECTED])
        N[N_GAUGE] = N[N_GAUGE] + int(E[S_GAUGE_CHANGES])
        E[S_ACCEPTED] = 0.0
        E[S_REJECTED] = 0.0
        E[S_GAUGE_CHANGES] = 0.0
        if status == INTERVAL_DENSE_FULL:
            return FEED_DENSE_FULL
        if status == INTERVAL_RETURNED:
            return FEED_CLOSE
        if status == INTERVAL_TOO_MANY_SUBSTEPS:
            return FEED_TOO_MANY_SUBSTEPS
        if status == INTERVAL_ROOT_FAILED:
            return FEED_ROOT_FAILED
        N[N_STAGE] = STAGE_SAMPLE
    if N[N_STAGE] == STAGE_SAMPLE:
        N[N_STAGE] = STAGE_ARC
        if has_loop:
            f = 9 * right
            x_ = R_X * right
            wx, wy, wz, energy = omega_energy(RF[f:f + 9], E[S_MOMENTUM:S_MOMENTUM + 3])
            period = sample_period(L, E[S_TIME], E[S_MOMENTUM:S_MOMENTUM + 3], energy,
                                   RF[f:f + 9], RX[x_ + X_MOMENTS:x_ + R_X],
                                   RX[x_ + X_INTERNAL_NORM], C[C_INTERNAL_ZERO])
            if period == NEEDS_ORBIT:
                return FEED_ORBIT   # the caller notes the sample (LoopRecord.add_sample)
            add_sample(L, E[S_TIME], E[S_MOMENTUM:S_MOMENTUM + 3], energy, RF[f:f + 9],
                       RX[x_ + X_MOMENTS:x_ + R_X], RX[x_ + X_SEPARATRIX_INVERSE],
                       RX[x_ + X_INTERNAL_NORM], C[C_INTERNAL_ZERO], period)
    if N[N_STAGE] == STAGE_ARC:
        N[N_STAGE] = STAGE_OUT
        if has_loop and open_arc_due(L, C[C_OPEN_ARC]):
            return FEED_ARC
    return STEP_DONE


def _output(N: IOut, E: Vec, RS: IVec, RF: Vec, out_stamp: IOut, out_state: Out,
            out_index: IOut, index: int) -> None:
    """The state at the end of the interval just integrated, to output row N[N_POS]."""
    slot = N[N_RING_BASE] + N[N_END] - N[N_FIRST_INDEX]
    row = N[N_POS]
    wx, wy, wz, energy = omega_energy(RF[9 * slot:9 * slot + 9], E[S_MOMENTUM:S_MOMENTUM + 3])
    out_stamp[row] = RS[slot]
    out_index[row] = index
    copy_floats(out_state, O_N * row, E, S_ATTITUDE, 7)
    out_state[O_N * row + 7] = wx
    out_state[O_N * row + 8] = wy
    out_state[O_N * row + 9] = wz
    N[N_POS] = row + 1
    N[N_STAGE] = STAGE_IDLE


def _begin(N: IVec, E: Vec, L: Vec, WN: IOut, WE: Out, WL: Out, phase: int, pos: int,
           P: IOut) -> None:
    """The work copy of the record, to work on (committed by _commit_work if all goes
    well); a sample's, not a trial's, begun anew: the dense log's rows of its tries before
    (if any) dropped."""
    copy_ints(WN, 0, N, 0, N_N)
    copy_floats(WE, 0, E, 0, E_N)
    copy_floats(WL, 0, L, 0, L_N)
    WN[N_PHASE] = phase
    WN[N_STAGE] = STAGE_IDLE
    WN[N_POS] = pos
    if phase != PHASE_TRIAL:
        P[P_DENSE] = P[P_DENSE_DONE]
        P[P_CTX] = P[P_CTX_DONE]
        P[P_CTX_KEY] = -1


def _commit_work(N: IOut, E: Out, L: Out, WN: IOut, WE: Vec, WL: Vec, P: IOut) -> None:
    """The work copy becomes the record; its outputs (and dense log) are the block's."""
    WN[N_PHASE] = PHASE_IDLE
    P[P_POS] = WN[N_POS]
    P[P_DENSE_DONE] = P[P_DENSE]
    P[P_CTX_DONE] = P[P_CTX]
    copy_ints(N, 0, WN, 0, N_N)
    copy_floats(E, 0, WE, 0, E_N)
    copy_floats(L, 0, WL, 0, L_N)


def ring_write(RS: IOut, RF: Out, RX: Out, slot: int, stamp: int, f: Vec,
               separatrix_inverse: float, internal_norm: float, m0: float, m1: float,
               m2: float) -> None:
    """A sample into ring slot ``slot`` (0 to RING_SLOTS - 1) and its mirror."""
    mirror = slot + RING_SLOTS
    RS[slot] = stamp
    RS[mirror] = stamp
    copy_floats(RF, 9 * slot, f, 0, 9)
    copy_floats(RF, 9 * mirror, f, 0, 9)
    x = R_X * slot
    RX[x + X_SEPARATRIX_INVERSE] = separatrix_inverse
    RX[x + X_INTERNAL_NORM] = internal_norm
    RX[x + X_MOMENTS] = m0
    RX[x + X_MOMENTS + 1] = m1
    RX[x + X_MOMENTS + 2] = m2
    copy_floats(RX, R_X * mirror, RX, x, R_X)


def feed(N: IOut, E: Out, L: Out, WN: IOut, WE: Out, WL: Out, TN: IOut, TE: Out, TL: Out,
         RS: IOut, RF: Out, RX: Out, sets: Out, C: Vec, T: Vec, D: Out, DC: Out,
         dense_rows: int, context_size: int, stamps: IVec, inertia: Vec, internal: Vec,
         stop: int, P: IOut, out_stamp: IOut, out_state: Out, out_index: IOut,
         out_rows: int) -> int:
    """Feed the samples P[P_NEXT] to ``stop`` of the block (``stamps`` ns, ``inertia`` six
    entries and ``internal`` L_o three per sample) into the record (N, E, L; its ring RS,
    RF, RX): each on the work copy (WN, WE, WL), committed when it is done, its states to
    the output rows from P[P_POS] (``out_stamp``, ``out_state`` O_N floats, ``out_index``
    the sample), with C[C_DENSE] its substeps to the dense log (D, DC: dense_rows rows and
    context_size floats). The warm-up's trial interval runs on the trial copy (TN, TE, TL). Returns
    a FEED_* answer; after one that resumes, the caller calls again with the copies as they
    were left."""
    order = int(C[C_ORDER])
    cap = int(C[C_CAP])
    lookahead = int(C[C_LOOKAHEAD])
    f = [0.0] * 9
    while P[P_NEXT] < stop:
        i = P[P_NEXT]
        if WN[N_PHASE] == PHASE_IDLE:
            if N[N_HAS_ORIGIN] == 0 or N[N_HAS_STAMP] != 0 and stamps[i] <= N[N_LAST_STAMP]:
                return FEED_PYTHON
            problem, m0, m1, m2 = sample_problem(inertia[6 * i:6 * i + 6],
                                                 internal[3 * i:3 * i + 3], C[C_TRIANGLE])
            if problem != SAMPLE_OK:
                return FEED_PYTHON
            if P[P_POS] + RING_CAP > out_rows:
                return FEED_FULL
            separatrix_inverse, internal_norm = sample_fields(
                inertia[6 * i:6 * i + 6], internal[3 * i:3 * i + 3], m1, f)
            _begin(N, E, L, WN, WE, WL, PHASE_INTERVALS, P[P_POS], P)
            if WN[N_RING_LEN] == cap:   # the oldest sample leaves the ring
                WN[N_RING_BASE] = WN[N_RING_BASE] + 1 if WN[N_RING_BASE] < RING_SLOTS - 1 \
                    else 0
                WN[N_RING_LEN] = WN[N_RING_LEN] - 1
                WN[N_FIRST_INDEX] = WN[N_FIRST_INDEX] + 1
            slot = WN[N_RING_BASE] + WN[N_RING_LEN]
            ring_write(RS, RF, RX, slot if slot < RING_SLOTS else slot - RING_SLOTS, stamps[i],
                       f, separatrix_inverse, internal_norm, m0, m1, m2)
            WN[N_RING_LEN] = WN[N_RING_LEN] + 1
            WN[N_ACCEPTED] = WN[N_ACCEPTED] + 1
            WN[N_LAST_STAMP] = stamps[i]
            WN[N_HAS_STAMP] = 1
            WN[N_COUNT] = WN[N_COUNT] + 1
            if WN[N_COUNT] < order and WN[N_NEXT_END] == 1:
                # Warm-up: the newest interval over the samples there are, tried on a copy
                # and forgotten but for its tableau (a sample that no interval can cross is
                # rejected when it comes, not blamed later on the good samples after it).
                WN[N_PHASE] = PHASE_TRIAL
                _begin(WN, WE, WL, TN, TE, TL, PHASE_TRIAL, 0, P)
                TN[N_END] = WN[N_COUNT] - 1
                TN[N_LAST] = WN[N_COUNT] - 1
                TN[N_STAGE] = STAGE_START
        if WN[N_PHASE] == PHASE_TRIAL:
            status = interval_run(TN, TE, TL, RS, RF, RX, sets, C, T, False, D, DC,
                                  dense_rows, context_size, P, i)
            if status != STEP_DONE:
                return status
            if not state_finite(TE):
                return FEED_NOT_FINITE
            WN[N_TABLEAU] = TN[N_TABLEAU]
            WN[N_PHASE] = PHASE_INTERVALS
        # The first intervals wait for a full stencil (then they have every later one's
        # order); a look-ahead holds the newest back.
        while WN[N_COUNT] >= order and (WN[N_STAGE] != STAGE_IDLE or
                                        WN[N_NEXT_END] <= WN[N_COUNT] - 1 - lookahead):
            if WN[N_STAGE] == STAGE_IDLE:
                WN[N_END] = WN[N_NEXT_END]
                WN[N_LAST] = WN[N_COUNT] - 1
                WN[N_STAGE] = STAGE_START
            status = interval_run(WN, WE, WL, RS, RF, RX, sets, C, T, C[C_DENSE] != 0.0, D,
                                  DC, dense_rows, context_size, P, i)
            if status != STEP_DONE:
                return status
            _output(WN, WE, RS, RF, out_stamp, out_state, out_index, i)
            WN[N_NEXT_END] = WN[N_NEXT_END] + 1
        if not state_finite(WE):
            return FEED_NOT_FINITE
        _commit_work(N, E, L, WN, WE, WL, P)
        P[P_NEXT] = i + 1
    return FEED_DONE


def finish_feed(N: IOut, E: Out, L: Out, WN: IOut, WE: Out, WL: Out, RS: IVec, RF: Vec,
                RX: Vec, sets: Out, C: Vec, T: Vec, D: Out, DC: Out, dense_rows: int,
                context_size: int, P: IOut, out_stamp: IOut, out_state: Out,
                out_index: IOut, out_rows: int) -> int:
    """End of stream: the next interval a look-ahead held back, on the work copy, committed
    when done (FEED_COMMITTED: call again; FEED_DONE: none is left; else feed's answers)."""
    if WN[N_PHASE] == PHASE_IDLE:
        if N[N_HAS_ORIGIN] == 0 or N[N_NEXT_END] > N[N_COUNT] - 1:
            return FEED_DONE
        if P[P_POS] + 1 > out_rows:
            return FEED_FULL
        _begin(N, E, L, WN, WE, WL, PHASE_FINISH, P[P_POS], P)
        WN[N_END] = WN[N_NEXT_END]
        WN[N_LAST] = WN[N_COUNT] - 1
        WN[N_STAGE] = STAGE_START
    status = interval_run(WN, WE, WL, RS, RF, RX, sets, C, T, C[C_DENSE] != 0.0, D, DC,
                          dense_rows, context_size, P, -1)
    if status != STEP_DONE:
        return status
    _output(WN, WE, RS, RF, out_stamp, out_state, out_index, -1)
    WN[N_NEXT_END] = WN[N_NEXT_END] + 1
    if not state_finite(WE):
        return FEED_NOT_FINITE
    _commit_work(N, E, L, WN, WE, WL, P)
    return FEED_COMMITTED


# ------------------------------------------------------------------ attitude uncertainty
# Issue 22's linearised error-state propagation (docs/uncertainty.md), per committed substep,
# on a flat record ``U`` that both forms hold alike (satphase.core.uncertainty owns it): the
# folded covariance of (d, q) (36 floats, row-major), the folded part's cross-covariance with
# the loop snapshot (6 x U_Y, row-major) and whether there is one, then one block of U_BLOCK
# floats per source slot: its sensitivity columns (six floats (d, q) per input column, up to
# nine), its snapshot rows (U_Y floats per column), the sample's (J, v) (9), its input
# variances (9), its number of columns, whether it has q rows and snapshot rows. Which slots
# are live, in which order, and which stencil node each is, the caller says (``order``,
# ``node``): the bookkeeping of samples entering and leaving the stencils stays with it.
U_Y: Final = 7              # the loop snapshot's size: (d, q) at a boundary, its time shift
U_FOLDED: Final = 0
U_CROSS: Final = 36
U_HAS_CROSS: Final = 78
U_MOMENTUM: Final = 79      # the nominal Pi now (RK4's, between states)
U_ROW_MOMENTUM: Final = 82  # the nominal Pi reached inside the substep being propagated
U_TIME: Final = 85          # the end of the last substep done (s since the run's origin)
U_VARIANCE: Final = 86      # the sum of the substeps' squared error estimates (rad^2)
U_ROW_TIME: Final = 87      # the time reached inside the substep being propagated
U_ORIGIN_HIGH: Final = 88   # the run's origin, as the dense log's contexts hold it
U_ORIGIN_LOW: Final = 89
U_NOISE: Final = 90         # a sample's nine input variances (its six inertia entries, L_o)
U_BLOCKS: Final = 100
UB_COLS: Final = 0
UB_YROWS: Final = 54
UB_FIELDS: Final = 117
UB_VARIANCES: Final = 126
UB_NCOLS: Final = 135
UB_HAS_Q: Final = 136
UB_HAS_Y: Final = 137
U_BLOCK: Final = 140
#: Largest body turn (rad, |omega| h) of one RK4 step of the variational equations: RK4's
#: local error is ~(|omega| h)^5 / 120 relative, 3e-9 at 0.05 rad.
U_MAX_TURN: Final = 0.05
#: Most pieces of a substep, and RK4 steps between two knots: a bound on the work (a turn
#: of 51 rad in one substep, far beyond any the estimator takes: its substeps turn the body
#: a fraction of a radian), met only by hostile input.
U_MAX_SPLIT: Final = 1024
#: Most Gauss-Lobatto nodes of a piece ((m + 5) / 2 for a stencil of MAX_NODES), and the
#: piece's points (the nodes and the midpoints between them).
U_MAX_LOBATTO: Final = (MAX_NODES + 5) // 2
U_MAX_POINTS: Final = 2 * U_MAX_LOBATTO - 1
#: uncertainty_state's output: Cov(d, dPi) (36), then Cov(d omega_B) (9).
U_STATE_N: Final = 45


def lobatto(n: int, xs: Out, cs: Out) -> None:
    """The ``n``-node Gauss-Lobatto rule on [-1, 1] (exact to degree 2n - 3), n = 2 to
    U_MAX_LOBATTO: nodes ``xs``, weights ``cs``. Generated literals: the roots of the
    derivative of the Legendre polynomial P_{n-1} (numpy's, as test/test_uncertainty.py
    computes them again) and 2 / (n (n - 1) P_{n-1}(x)^2)."""
    if n == 2:
        xs[0] = -1.0
        cs[0] = 1.0
        xs[1] = 1.0
        cs[1] = 1.0
    elif n == 3:
        xs[0] = -1.0
        cs[0] = 0.3333333333333333
        xs[1] = 0.0
        cs[1] = 1.3333333333333333
        xs[2] = 1.0
        cs[2] = 0.3333333333333333
    elif n == 4:
        xs[0] = -1.0
        cs[0] = 0.16666666666666666
        xs[1] = -0.4472135954999581
        cs[1] = 0.8333333333333334
        xs[2] = 0.44721359549995804
        cs[2] = 0.8333333333333333
        xs[3] = 1.0
        cs[3] = 0.16666666666666666
    elif n == 5:
        xs[0] = -1.0
        cs[0] = 0.09999999999999991
        xs[1] = -0.6546536707079773
        cs[1] = 0.5444444444444446
        xs[2] = 5.702903427273753e-17
        cs[2] = 0.7111111111111111
        xs[3] = 0.6546536707079772
        cs[3] = 0.5444444444444445
        xs[4] = 1.0
        cs[4] = 0.09999999999999991
    elif n == 6:
        xs[0] = -1.0
        cs[0] = 0.06666666666666675
        xs[1] = -0.7650553239294647
        cs[1] = 0.37847495629784705
        xs[2] = -0.2852315164806457
        cs[2] = 0.5548583770354865
        xs[3] = 0.2852315164806453
        cs[3] = 0.5548583770354862
        xs[4] = 0.7650553239294648
        cs[4] = 0.37847495629784705
        xs[5] = 1.0
        cs[5] = 0.06666666666666675
    elif n == 7:
        xs[0] = -1.0
        cs[0] = 0.04761904761904754
        xs[1] = -0.830223896278567
        cs[1] = 0.2768260473615661
        xs[2] = -0.4688487934707144
        cs[2] = 0.43174538120986267
        xs[3] = 2.673320184990116e-18
        cs[3] = 0.4876190476190476
        xs[4] = 0.46884879347071423
        cs[4] = 0.43174538120986267
        xs[5] = 0.8302238962785671
        cs[5] = 0.2768260473615659
        xs[6] = 1.0
        cs[6] = 0.04761904761904754
    elif n == 8:
        xs[0] = -1.0
        cs[0] = 0.03571428571428571
        xs[1] = -0.8717401485096081
        cs[1] = 0.21070422714350617
        xs[2] = -0.5917001814331422
        cs[2] = 0.3411226924835044
        xs[3] = -0.20929921790247913
        cs[3] = 0.41245879465870394
        xs[4] = 0.20929921790247885
        cs[4] = 0.41245879465870394
        xs[5] = 0.5917001814331426
        cs[5] = 0.3411226924835044
        xs[6] = 0.8717401485096063
        cs[6] = 0.21070422714350578
        xs[7] = 1.0
        cs[7] = 0.03571428571428571
    elif n == 9:
        xs[0] = -1.0
        cs[0] = 0.0277777777777777
        xs[1] = -0.8997579954114603
        cs[1] = 0.1654953615608056
        xs[2] = -0.6771862795107371
        cs[2] = 0.2745387125001618
        xs[3] = -0.36311746382617804
        cs[3] = 0.34642851097304617
        xs[4] = 1.0161744716768432e-16
        cs[4] = 0.37151927437641724
        xs[5] = 0.36311746382617827
        cs[5] = 0.3464285109730465
        xs[6] = 0.6771862795107377
        cs[6] = 0.2745387125001618
        xs[7] = 0.8997579954114593
        cs[7] = 0.16549536156080544
        xs[8] = 1.0
        cs[8] = 0.0277777777777777
    elif n == 10:
        xs[0] = -1.0
        cs[0] = 0.022222222222222185
        xs[1] = -0.9195339081664609
        cs[1] = 0.13330599085107003
        xs[2] = -0.738773865105504
        cs[2] = 0.22488934206312652
        xs[3] = -0.4779249498104441
        cs[3] = 0.2920426836796838
        xs[4] = -0.16527895766638698
        cs[4] = 0.32753976118389755
        xs[5] = 0.16527895766638695
        cs[5] = 0.32753976118389744
        xs[6] = 0.4779249498104448
        cs[6] = 0.2920426836796838
        xs[7] = 0.7387738651055051
        cs[7] = 0.22488934206312663
        xs[8] = 0.9195339081664576
        cs[8] = 0.13330599085106995
        xs[9] = 1.0
        cs[9] = 0.022222222222222185


def lobatto_count(m: int) -> int:
    """Gauss-Lobatto nodes of a piece over a stencil of ``m`` nodes: (m + 5) // 2, exact to
    degree m + 1 (the Lagrange weights' m - 1 and two for the turning integrand)."""
    return int((m + 5) * 0.5)


def u_inputs(jk: Vec, jo: int, wx: float, wy: float, wz: float, scale: float, g: Out,
             base: int) -> None:
    """The nine input vectors ``scale * J_k e_c`` into ``g[base:base+27]`` (J_k the six
    entries at jk[jo:]): for the six inertia entries (xx, xy, xz, yy, yz, zz) ``e = dI
    omega_k`` per unit entry, then the three L_o components ``e = unit vector``."""
    a, b, c, d, e, f = jk[jo], jk[jo + 1], jk[jo + 2], jk[jo + 3], jk[jo + 4], jk[jo + 5]
    # columns of the symmetric J_k
    c0x, c0y, c0z = a * scale, b * scale, c * scale
    c1x, c1y, c1z = b * scale, d * scale, e * scale
    c2x, c2y, c2z = c * scale, e * scale, f * scale
    g[base] = wx * c0x
    g[base + 1] = wx * c0y
    g[base + 2] = wx * c0z
    g[base + 3] = wy * c0x + wx * c1x
    g[base + 4] = wy * c0y + wx * c1y
    g[base + 5] = wy * c0z + wx * c1z
    g[base + 6] = wz * c0x + wx * c2x
    g[base + 7] = wz * c0y + wx * c2y
    g[base + 8] = wz * c0z + wx * c2z
    g[base + 9] = wy * c1x
    g[base + 10] = wy * c1y
    g[base + 11] = wy * c1z
    g[base + 12] = wz * c1x + wy * c2x
    g[base + 13] = wz * c1y + wy * c2y
    g[base + 14] = wz * c1z + wy * c2z
    g[base + 15] = wz * c2x
    g[base + 16] = wz * c2y
    g[base + 17] = wz * c2z
    g[base + 18] = c0x
    g[base + 19] = c0y
    g[base + 20] = c0z
    g[base + 21] = c1x
    g[base + 22] = c1y
    g[base + 23] = c1z
    g[base + 24] = c2x
    g[base + 25] = c2y
    g[base + 26] = c2z


def u_derivative(st: Vec, so: int, y: Vec, has_q: bool, gx: float, gy: float, gz: float
                 ) -> tuple[float, float, float, float, float, float]:
    """(d', q') of one column ``y`` at the stage st[so:so+12] = (J six entries, Pi, omega):
    d' = J (Pi x d + q) - omega x d + g, q' = q x omega."""
    j0, j1, j2, j3, j4, j5 = st[so], st[so + 1], st[so + 2], st[so + 3], st[so + 4], st[so + 5]
    px, py, pz = st[so + 6], st[so + 7], st[so + 8]
    wx, wy, wz = st[so + 9], st[so + 10], st[so + 11]
    dx, dy, dz = y[0], y[1], y[2]
    # dPi = Pi x d + q
    ex = py * dz - pz * dy
    ey = pz * dx - px * dz
    ez = px * dy - py * dx
    qx = 0.0
    qy = 0.0
    qz = 0.0
    if has_q:
        qx, qy, qz = y[3], y[4], y[5]
        ex += qx
        ey += qy
        ez += qz
    # d' = J dPi - omega x d + g
    ddx = j0 * ex + j1 * ey + j2 * ez - (wy * dz - wz * dy) + gx
    ddy = j1 * ex + j3 * ey + j4 * ez - (wz * dx - wx * dz) + gy
    ddz = j2 * ex + j4 * ey + j5 * ez - (wx * dy - wy * dx) + gz
    if not has_q:
        return ddx, ddy, ddz, 0.0, 0.0, 0.0
    # q' = q x omega
    return ddx, ddy, ddz, qy * wz - qz * wy, qz * wx - qx * wz, qx * wy - qy * wx


def u_column_step(stages: Vec, h: float, y: Out, o: int) -> None:
    """One RK4 step of size ``h`` of the column y[o:o+6] (d and q) in place, at the four
    stages (12 floats each: J, Pi, omega)."""
    y0 = [0.0] * 6
    yt = [0.0] * 6
    for i in range(6):
        y0[i] = y[o + i]
    a0, a1, a2, a3, a4, a5 = u_derivative(stages, 0, y0, True, 0.0, 0.0, 0.0)
    hh = 0.5 * h
    yt[0] = y0[0] + hh * a0
    yt[1] = y0[1] + hh * a1
    yt[2] = y0[2] + hh * a2
    yt[3] = y0[3] + hh * a3
    yt[4] = y0[4] + hh * a4
    yt[5] = y0[5] + hh * a5
    b0, b1, b2, b3, b4, b5 = u_derivative(stages, 12, yt, True, 0.0, 0.0, 0.0)
    yt[0] = y0[0] + hh * b0
    yt[1] = y0[1] + hh * b1
    yt[2] = y0[2] + hh * b2
    yt[3] = y0[3] + hh * b3
    yt[4] = y0[4] + hh * b4
    yt[5] = y0[5] + hh * b5
    c0, c1, c2, c3, c4, c5 = u_derivative(stages, 24, yt, True, 0.0, 0.0, 0.0)
    yt[0] = y0[0] + h * c0
    yt[1] = y0[1] + h * c1
    yt[2] = y0[2] + h * c2
    yt[3] = y0[3] + h * c3
    yt[4] = y0[4] + h * c4
    yt[5] = y0[5] + h * c5
    d0, d1, d2, d3, d4, d5 = u_derivative(stages, 36, yt, True, 0.0, 0.0, 0.0)
    h6 = h / 6.0
    y[o] = y0[0] + h6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
    y[o + 1] = y0[1] + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
    y[o + 2] = y0[2] + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    y[o + 3] = y0[3] + h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
    y[o + 4] = y0[4] + h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
    y[o + 5] = y0[5] + h6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5)


def u_stages(rows: Vec, ro: int, h: float, px: float, py: float, pz: float, stages: Out
             ) -> tuple[float, float, float]:
    """RK4's four stages of size ``h`` of the nominal Pi from (px, py, pz), each as (J six
    entries, Pi, omega) into ``stages`` (12 floats each), over the (J, v) rows at
    rows[ro:] of the step's start, middle and end; returns Pi at its end."""
    k0x, k0y, k0z = 0.0, 0.0, 0.0
    k1x, k1y, k1z = 0.0, 0.0, 0.0
    k2x, k2y, k2z = 0.0, 0.0, 0.0
    k3x, k3y, k3z = 0.0, 0.0, 0.0
    for i in range(4):
        point = 0 if i == 0 else (2 if i == 3 else 1)
        qx, qy, qz = px, py, pz
        if i > 0:
            frac = 1.0 if i == 3 else 0.5
            kx, ky, kz = k0x, k0y, k0z
            if i == 2:
                kx, ky, kz = k1x, k1y, k1z
            elif i == 3:
                kx, ky, kz = k2x, k2y, k2z
            qx, qy, qz = px + frac * h * kx, py + frac * h * ky, pz + frac * h * kz
        r = ro + 9 * point
        jx, jy, jz = symmetric_apply(rows[r:], (qx, qy, qz))
        wx, wy, wz = jx - rows[r + 6], jy - rows[r + 7], jz - rows[r + 8]
        s = 12 * i
        for k in range(6):
            stages[s + k] = rows[r + k]
        stages[s + 6] = qx
        stages[s + 7] = qy
        stages[s + 8] = qz
        stages[s + 9] = wx
        stages[s + 10] = wy
        stages[s + 11] = wz
        kx, ky, kz = qy * wz - qz * wy, qz * wx - qx * wz, qx * wy - qy * wx
        if i == 0:
            k0x, k0y, k0z = kx, ky, kz
        elif i == 1:
            k1x, k1y, k1z = kx, ky, kz
        elif i == 2:
            k2x, k2y, k2z = kx, ky, kz
        else:
            k3x, k3y, k3z = kx, ky, kz
    h6 = h / 6.0
    return (px + h6 * (k0x + 2.0 * k1x + 2.0 * k2x + k3x),
            py + h6 * (k0y + 2.0 * k1y + 2.0 * k2y + k3y),
            pz + h6 * (k0z + 2.0 * k1z + 2.0 * k2z + k3z))


def u_rows(x: Vec, m: int, values: Vec, t_left: float, span: float, times: Vec, n: int,
           W: Out, rows: Out) -> None:
    """The stencil's Lagrange weights W (n x m) and the interpolated (J, v) rows (n x 9) at
    the ``n`` ``times`` (s since the origin) of the interval [t_left, t_left + span]."""
    s = [0.0] * U_MAX_POINTS
    for i in range(n):
        s[i] = (times[i] - t_left) / span
    lagrange_weights(x, m, s, n, W)
    interpolate_rows(W, m, n, values, rows)


def u_inverse3(phi: Vec) -> tuple[float, float, float, float, float, float, float, float,
                                  float]:
    """The inverse of Phi's d-to-d block (Phi column-major, six floats a column),
    row-major."""
    a, b, c = phi[0], phi[6], phi[12]
    d, e, f = phi[1], phi[7], phi[13]
    g, h, i = phi[2], phi[8], phi[14]
    c00, c01, c02 = e * i - f * h, c * h - b * i, b * f - c * e
    det = a * c00 + b * (f * g - d * i) + c * (d * h - e * g)
    inv = 1.0 / det
    return (c00 * inv, c01 * inv, c02 * inv,
            (f * g - d * i) * inv, (a * i - c * g) * inv, (c * d - a * f) * inv,
            (d * h - e * g) * inv, (b * g - a * h) * inv, (a * e - b * d) * inv)


def u_congruence(p: Out, po: int, phi: Vec) -> None:
    """p[po:po+36] <- Phi p Phi^T in place; ``phi`` column-major (column c at phi[6c:])."""
    a = [0.0] * 36
    for r in range(6):
        for c in range(6):
            acc = 0.0
            for k in range(6):
                acc += phi[6 * k + r] * p[po + 6 * k + c]
            a[6 * r + c] = acc
    for r in range(6):      # symmetric by construction: the upper triangle, mirrored
        for c in range(r, 6):
            acc = 0.0
            for k in range(6):
                acc += a[6 * r + k] * phi[6 * k + c]
            p[po + 6 * r + c] = acc
            p[po + 6 * c + r] = acc


def u_left_apply(phi: Vec, cross: Out, co: int) -> None:
    """cross[co:] (6 x U_Y, row-major) <- Phi cross in place (Phi column-major)."""
    out = [0.0] * (6 * U_Y)
    for r in range(6):
        for j in range(U_Y):
            acc = 0.0
            for k in range(6):
                acc += phi[6 * k + r] * cross[co + U_Y * k + j]
            out[U_Y * r + j] = acc
    for i in range(6 * U_Y):
        cross[co + i] = out[i]


def u_apply(phi: Vec, U: Out, base: int) -> None:
    """The block at U[base:]'s columns <- Phi columns (Phi column-major; q rows only where
    the block has them)."""
    y = [0.0] * 6
    rows = 6 if U[base + UB_HAS_Q] != 0.0 else 3
    ncols = min(int(U[base + UB_NCOLS]), 9)
    for c in range(ncols):
        o = base + UB_COLS + 6 * c
        for i in range(6):
            y[i] = U[o + i]
        for r in range(rows):
            acc = 0.0
            for k in range(rows):
                acc += phi[6 * k + r] * y[k]
            U[o + r] = acc


def u_add_inputs(U: Out, base: int, j: int, m: int, W: Vec, momenta: Vec, inverses: Vec,
                 cs: Vec, n: int, half: float) -> None:
    """The block at U[base:]'s d rows += sum_g c_g Phi_dd(s_g, ta)^-1 g_k(s_g), the sample
    being node ``j`` of the stencil (weights W at the piece's points: the knots every other
    point), over the ``n`` knots (their Pi in ``momenta``, Phi_dd^-1 in ``inverses``)."""
    f = base + UB_FIELDS
    j0, j1, j2, j3, j4, j5 = U[f], U[f + 1], U[f + 2], U[f + 3], U[f + 4], U[f + 5]
    v6, v7, v8 = U[f + 6], U[f + 7], U[f + 8]
    o = base + UB_COLS
    for g in range(n):
        w = W[2 * g * m + j]
        if w == 0.0:
            continue
        scale = -half * cs[g] * w
        p0, p1, p2 = momenta[3 * g], momenta[3 * g + 1], momenta[3 * g + 2]
        vi = 9 * g
        # omega_k = J_k Pi - v_k at the knot
        ox = j0 * p0 + j1 * p1 + j2 * p2 - v6
        oy = j1 * p0 + j3 * p1 + j4 * p2 - v7
        oz = j2 * p0 + j4 * p1 + j5 * p2 - v8
        # the scaled V J_k (row-major), then its action on the nine unit inputs
        u00 = scale * (inverses[vi] * j0 + inverses[vi + 1] * j1 + inverses[vi + 2] * j2)
        u01 = scale * (inverses[vi] * j1 + inverses[vi + 1] * j3 + inverses[vi + 2] * j4)
        u02 = scale * (inverses[vi] * j2 + inverses[vi + 1] * j4 + inverses[vi + 2] * j5)
        u10 = scale * (inverses[vi + 3] * j0 + inverses[vi + 4] * j1 + inverses[vi + 5] * j2)
        u11 = scale * (inverses[vi + 3] * j1 + inverses[vi + 4] * j3 + inverses[vi + 5] * j4)
        u12 = scale * (inverses[vi + 3] * j2 + inverses[vi + 4] * j4 + inverses[vi + 5] * j5)
        u20 = scale * (inverses[vi + 6] * j0 + inverses[vi + 7] * j1 + inverses[vi + 8] * j2)
        u21 = scale * (inverses[vi + 6] * j1 + inverses[vi + 7] * j3 + inverses[vi + 8] * j4)
        u22 = scale * (inverses[vi + 6] * j2 + inverses[vi + 7] * j4 + inverses[vi + 8] * j5)
        # e of each input (dI omega per unit entry xx, xy, xz, yy, yz, zz; then dL_o)
        U[o] += u00 * ox
        U[o + 1] += u10 * ox
        U[o + 2] += u20 * ox
        U[o + 6] += u00 * oy + u01 * ox
        U[o + 7] += u10 * oy + u11 * ox
        U[o + 8] += u20 * oy + u21 * ox
        U[o + 12] += u00 * oz + u02 * ox
        U[o + 13] += u10 * oz + u12 * ox
        U[o + 14] += u20 * oz + u22 * ox
        U[o + 18] += u01 * oy
        U[o + 19] += u11 * oy
        U[o + 20] += u21 * oy
        U[o + 24] += u01 * oz + u02 * oy
        U[o + 25] += u11 * oz + u12 * oy
        U[o + 26] += u21 * oz + u22 * oy
        U[o + 30] += u02 * oz
        U[o + 31] += u12 * oz
        U[o + 32] += u22 * oz
        U[o + 36] += u00
        U[o + 37] += u10
        U[o + 38] += u20
        U[o + 42] += u01
        U[o + 43] += u11
        U[o + 44] += u21
        U[o + 48] += u02
        U[o + 49] += u12
        U[o + 50] += u22


def u_piece(U: Out, order: IVec, node: IVec, count: int, x: Vec, m: int, values: Vec,
            t_left: float, span: float, ta: float, tb: float, px: float, py: float,
            pz: float) -> tuple[float, float, float]:
    """Every live block (the slots ``order[:count]``, each stencil node ``node[i]`` or -1),
    the folded covariance and its cross term from ta to tb; returns the nominal Pi at tb.

    The piece is cut at n = lobatto_count(m) Gauss-Lobatto nodes s_0 = ta < ... <
    s_{n-1} = tb. RK4 between the nodes (split further past U_MAX_TURN) gives the nominal
    Pi and the transition matrix Phi(s_g, ta) of (d, q). Then, per sample k of the stencil,
    S_k(tb) = Phi(tb, ta) [S_k(ta) + sum_g c_g Phi_dd(s_g, ta)^-1 g_k(s_g)], with g_k the
    input per unit of the sample's nine values (the q rows have no input; Phi's q-to-d
    block carries the rest)."""
    xs = [0.0] * U_MAX_LOBATTO
    cs = [0.0] * U_MAX_LOBATTO
    knots = [0.0] * U_MAX_LOBATTO
    times = [0.0] * U_MAX_POINTS
    W = [0.0] * (U_MAX_POINTS * MAX_NODES)
    rows = [0.0] * (9 * U_MAX_POINTS)
    sub = [0.0] * 3
    sub_w = [0.0] * (3 * MAX_NODES)
    sub_rows = [0.0] * 27
    stages = [0.0] * 48
    phi = [0.0] * 36
    momenta = [0.0] * (3 * U_MAX_LOBATTO)
    inverses = [0.0] * (9 * U_MAX_LOBATTO)
    h = tb - ta
    n = lobatto_count(m)
    lobatto(n, xs, cs)
    for g in range(n):
        knots[g] = ta + 0.5 * h * (1.0 + xs[g])
    knots[0] = ta
    knots[n - 1] = tb
    for g in range(n):
        times[2 * g] = knots[g]
        if g + 1 < n:
            times[2 * g + 1] = 0.5 * (knots[g] + knots[g + 1])
    u_rows(x, m, values, t_left, span, times, 2 * n - 1, W, rows)
    for c in range(6):
        phi[7 * c] = 1.0
    inverses[0] = 1.0
    inverses[4] = 1.0
    inverses[8] = 1.0
    momenta[0] = px
    momenta[1] = py
    momenta[2] = pz
    qx, qy, qz = px, py, pz
    for g in range(n - 1):
        t0, t1 = knots[g], knots[g + 1]
        r0 = 18 * g
        wx, wy, wz = symmetric_apply(rows[r0:], (qx, qy, qz))
        rate = math.sqrt((wx - rows[r0 + 6]) ** 2 + (wy - rows[r0 + 7]) ** 2
                         + (wz - rows[r0 + 8]) ** 2)
        split = min(max(1, int(math.ceil(rate * (t1 - t0) / U_MAX_TURN))), U_MAX_SPLIT)
        for i in range(split):
            a = t0 + (t1 - t0) * i / split
            b = t0 + (t1 - t0) * (i + 1) / split if i + 1 < split else t1
            if split == 1:
                qx, qy, qz = u_stages(rows, r0, b - a, qx, qy, qz, stages)
            else:
                sub[0] = a
                sub[1] = 0.5 * (a + b)
                sub[2] = b
                u_rows(x, m, values, t_left, span, sub, 3, sub_w, sub_rows)
                qx, qy, qz = u_stages(sub_rows, 0, b - a, qx, qy, qz, stages)
            for c in range(6):
                u_column_step(stages, b - a, phi, 6 * c)
        momenta[3 * g + 3] = qx
        momenta[3 * g + 4] = qy
        momenta[3 * g + 5] = qz
        v0, v1, v2, v3, v4, v5, v6, v7, v8 = u_inverse3(phi)
        vi = 9 * g + 9
        inverses[vi] = v0
        inverses[vi + 1] = v1
        inverses[vi + 2] = v2
        inverses[vi + 3] = v3
        inverses[vi + 4] = v4
        inverses[vi + 5] = v5
        inverses[vi + 6] = v6
        inverses[vi + 7] = v7
        inverses[vi + 8] = v8
    u_congruence(U, U_FOLDED, phi)
    if U[U_HAS_CROSS] != 0.0:
        u_left_apply(phi, U, U_CROSS)
    for i in range(count):
        base = U_BLOCKS + U_BLOCK * order[i]
        if node[i] >= 0:
            u_add_inputs(U, base, node[i], m, W, momenta, inverses, cs, n, 0.5 * h)
        u_apply(phi, U, base)
    return qx, qy, qz


def uncertainty_propagate(U: Out, order: IVec, node: IVec, count: int, x: Vec, m: int,
                          values: Vec, t_left: float, span: float, ta: float, tb: float,
                          px: float, py: float, pz: float) -> tuple[float, float, float]:
    """The record ``U`` (its live blocks ``order[:count]``, stencil nodes ``node``) from ta
    to tb inside one interval (stencil nodes ``x``, (J, v) ``values``), from the nominal
    Pi = (px, py, pz) at ta, in pieces that turn the body at most U_MAX_TURN
    (:func:`u_piece`); returns the nominal Pi at tb."""
    W = [0.0] * MAX_NODES
    rows = [0.0] * 9
    u_rows(x, m, values, t_left, span, (ta,), 1, W, rows)
    wx, wy, wz = symmetric_apply(rows, (px, py, pz))
    rate = math.sqrt((wx - rows[6]) ** 2 + (wy - rows[7]) ** 2 + (wz - rows[8]) ** 2)
    n = min(max(1, int(math.ceil(rate * (tb - ta) / U_MAX_TURN))), U_MAX_SPLIT)
    qx, qy, qz = px, py, pz
    for i in range(n):
        a = ta + (tb - ta) * i / n
        b = ta + (tb - ta) * (i + 1) / n if i + 1 < n else tb
        qx, qy, qz = u_piece(U, order, node, count, x, m, values, t_left, span, a, b,
                             qx, qy, qz)
    return qx, qy, qz


def uncertainty_step_error(tab: int, x: Vec, m: int, values: Vec, c: Vec, n: int,
                           t_left: float, span: float, t_start: float, t_end: float,
                           px: float, py: float, pz: float, norm: float) -> float:
    """A committed substep's own embedded error estimate (rad): the step re-taken from its
    start (Pi = (px, py, pz)) with its interval's stage rows (tableau ``tab``, its ``n``
    stage nodes ``c``), as satphase.core.measured.predict_in_step does."""
    rows = [0.0] * (9 * MAX_ROWS)
    out = [0.0] * 6
    tau = t_end - t_start
    s_a = (t_start - t_left) / span
    stage_rows(x, m, values, s_a, s_a + tau / span, c, n, rows)
    size = math.sqrt(px * px + py * py + pz * pz)
    nx, ny, nz = 0.0, 0.0, 1.0
    if size > 0.0:
        nx, ny, nz = px / size, py / size, pz / size
    rkmk_step(tab, tau, (px, py, pz), rows, n, norm if norm != 0.0 else 1.0, (nx, ny, nz),
              out)
    return out[5]


def u_accumulate(pq: Out, U: Vec, base: int) -> None:
    """pq += S Sigma S^T of the block at U[base:] (its columns S, input variances Sigma)."""
    rows = 6 if U[base + UB_HAS_Q] != 0.0 else 3
    ncols = min(int(U[base + UB_NCOLS]), 9)
    for c in range(ncols):
        var = U[base + UB_VARIANCES + c]
        if var == 0.0:
            continue
        o = base + UB_COLS + 6 * c
        for a in range(rows):
            ya = var * U[o + a]
            pq[7 * a] += ya * U[o + a]
            for b in range(a + 1, rows):
                term = ya * U[o + b]
                pq[6 * a + b] += term
                pq[6 * b + a] += term


def u_add_cross(cross: Out, co: int, U: Vec, base: int) -> None:
    """cross[co:] (6 x U_Y, row-major) += S Sigma Y^T of the block at U[base:] (its columns
    S, its snapshot rows Y)."""
    ncols = min(int(U[base + UB_NCOLS]), 9)
    for c in range(ncols):
        var = U[base + UB_VARIANCES + c]
        if var == 0.0:
            continue
        for r in range(6):
            sr = var * U[base + UB_COLS + 6 * c + r]
            if sr == 0.0:
                continue
            for j in range(U_Y):
                cross[co + U_Y * r + j] += sr * U[base + UB_YROWS + U_Y * c + j]


def uncertainty_fold(U: Out, slot: int) -> None:
    """Fold the block of ``slot`` (one no stencil will use again) into the folded
    covariance, and its snapshot rows into the folded cross term."""
    base = U_BLOCKS + U_BLOCK * slot
    pq = [0.0] * 36
    for i in range(36):
        pq[i] = U[U_FOLDED + i]
    u_accumulate(pq, U, base)
    for i in range(36):
        U[U_FOLDED + i] = pq[i]
    if U[U_HAS_CROSS] != 0.0 and U[base + UB_HAS_Y] != 0.0:
        u_add_cross(U, U_CROSS, U, base)


def uncertainty_joint(U: Vec, order: IVec, count: int, pq: Out) -> None:
    """pq = Cov(d, q) now (36 floats, row-major): the folded part and each live block's."""
    for i in range(36):
        pq[i] = U[U_FOLDED + i]
    for i in range(count):
        u_accumulate(pq, U, U_BLOCKS + U_BLOCK * order[i])


def u_to_momentum(px: float, py: float, pz: float, t: Out) -> None:
    """t (6 x 6, row-major) with (d, dPi) = T (d, q): dPi = Pi x d + q."""
    for i in range(36):
        t[i] = 0.0
    for i in range(6):
        t[7 * i] = 1.0
    t[19] = -pz
    t[20] = py
    t[24] = pz
    t[26] = -px
    t[30] = -py
    t[31] = px


def u_momentum_covariance(pq: Vec, px: float, py: float, pz: float, out: Out,
                          oo: int) -> None:
    """out[oo:oo+36] = T P T^T (row-major): Cov(d, dPi) of P = Cov(d, q) ``pq``, dPi = Pi x d
    + q at the nominal Pi (px, py, pz) (T taken column-major by u_congruence)."""
    t = [0.0] * 36
    columns = [0.0] * 36
    u_to_momentum(px, py, pz, t)
    for r in range(6):
        for c in range(6):
            columns[6 * c + r] = t[6 * r + c]
    for i in range(36):
        out[oo + i] = pq[i]
    u_congruence(out, oo, columns)


def uncertainty_covariance(U: Vec, order: IVec, count: int, px: float, py: float,
                           pz: float, out: Out, oo: int) -> None:
    """Cov(d, dPi) now into out[oo:oo+36] (row-major), of the folded part and the live
    blocks ``order[:count]``, at the nominal Pi (px, py, pz)."""
    pq = [0.0] * 36
    uncertainty_joint(U, order, count, pq)
    u_momentum_covariance(pq, px, py, pz, out, oo)


def uncertainty_state(U: Vec, order: IVec, count: int, state_slot: int, px: float,
                      py: float, pz: float, out: Out, oo: int) -> None:
    """The covariances at the state now (nominal Pi (px, py, pz), the state's sample at
    ``state_slot``) into out[oo:oo+U_STATE_N]: Cov(d, dPi) (36, uncertainty_covariance), then
    Cov(d omega_B) (9): omega_B = J_n Pi - v_n takes the state's dPi and the sample n's
    own noise, correlated with the state through that sample's block:
    d omega = A (d, q) + B n_n, A = J_n [hat(Pi), 1], B = -J_n [dI omega_n | dL_o]."""
    pq = [0.0] * 36
    uncertainty_joint(U, order, count, pq)
    u_momentum_covariance(pq, px, py, pz, out, oo)
    # A (3 x 6, row-major): d omega = J (Pi x d + q), J the sample's
    base = U_BLOCKS + U_BLOCK * state_slot
    f = base + UB_FIELDS
    am = [0.0] * 18
    for r in range(3):
        # row r of J (symmetric: its column r)
        jr0, jr1, jr2 = U[f], U[f + 1], U[f + 2]
        if r == 1:
            jr0, jr1, jr2 = U[f + 1], U[f + 3], U[f + 4]
        elif r == 2:
            jr0, jr1, jr2 = U[f + 2], U[f + 4], U[f + 5]
        # (J hat(Pi))[r][c] = (J (Pi x e_c))[r]
        am[6 * r] = jr1 * pz - jr2 * py
        am[6 * r + 1] = jr2 * px - jr0 * pz
        am[6 * r + 2] = jr0 * py - jr1 * px
        am[6 * r + 3] = jr0
        am[6 * r + 4] = jr1
        am[6 * r + 5] = jr2
    w = [0.0] * 9
    for r in range(3):      # A P A^T
        for c in range(r, 3):
            acc = 0.0
            for i in range(6):
                row = 0.0
                for k in range(6):
                    row += pq[6 * i + k] * am[6 * c + k]
                acc += am[6 * r + i] * row
            w[3 * r + c] = acc
    # the sample's own block: + Y Sigma Y^T - (A S) Sigma (A S)^T, Y = A S + B
    wx, wy, wz = symmetric_apply(U[f:], (px, py, pz))
    bm = [0.0] * 27
    u_inputs(U, f, wx - U[f + 6], wy - U[f + 7], wz - U[f + 8], -1.0, bm, 0)
    own = [0.0] * 27
    for col in range(9):
        o = base + UB_COLS + 6 * col
        for r in range(3):
            acc = 0.0
            for k in range(6):
                acc += am[6 * r + k] * U[o + k]
            own[3 * col + r] = acc
    for col in range(9):
        var = U[base + UB_VARIANCES + col]
        for r in range(3):
            for c in range(r, 3):
                yr = own[3 * col + r] + bm[3 * col + r]
                yc = own[3 * col + c] + bm[3 * col + c]
                w[3 * r + c] += var * (yr * yc - own[3 * col + r] * own[3 * col + c])
    for r in range(3):
        for c in range(r):
            w[3 * r + c] = w[3 * c + r]
    for i in range(9):
        out[oo + 36 + i] = w[i]


# The record's ints, ``UN``: the run's counts, then for S = UN[UN_SLOTS] block slots the
# active blocks' slots in the order they came (UN_ACTIVE of them, from UN_HEAD), the kept
# ones' (keep_sensitivities: never folded; from UN_HEAD + S), the free slots (a stack, from
# UN_HEAD + 2 S), each slot's sample key (ns since the origin; -1 the initial state; from
# UN_HEAD + 3 S) and index in the run (from UN_HEAD + 4 S), and the scratch of a substep's
# propagation: the live slots in order (from UN_HEAD + 5 S) and their stencil nodes (from
# UN_HEAD + 6 S). uncertainty_record_size(S) ints in all.
UN_COUNT: Final = 0         # samples seen (the next one's index)
UN_NEWEST: Final = 1        # the newest sample key seen
UN_FOLD_HORIZON: Final = 2  # the newest folded sample key
UN_STATE_KEY: Final = 3     # the newest state's sample key
UN_SUBSTEPS: Final = 4
UN_ORDER: Final = 5         # the estimator's interpolation_order
UN_KEEP: Final = 6          # keep_sensitivities
UN_SLOTS: Final = 7
UN_ACTIVE: Final = 8
UN_KEPT: Final = 9
UN_FREE: Final = 10
UN_ROW_BEGUN: Final = 11    # the substep at hand has had its bookkeeping (uncertainty_enter)
UN_HEAD: Final = 16
#: uncertainty_enter's and uncertainty_rows' answers.
U_OK: Final = 0
U_FULL: Final = 1           # no free slot: grow the record, call again
U_STALE: Final = 2          # a stencil holds a sample older than the newest seen
U_NO_END: Final = 3         # the interval's end is not a node of its stencil
U_NEW_RUN: Final = 4        # the row is a new run's: begin it, call again
U_NOT_CONSECUTIVE: Final = 5
U_CUT: Final = 6            # propagated to the loop end ``cut`` inside the row: call again
U_CUT_SKIPPED: Final = 7    # the loop end is in a row of no length: dropped (the reference's)
U_OUT_FULL: Final = 8       # the state outputs are full: take them, call again
U_NO_STATE: Final = 9       # an interval's end whose sample has no block


def uncertainty_record_size(slots: int) -> int:
    """The ints of the record UN for ``slots`` block slots."""
    return UN_HEAD + 7 * slots


def u_key(t_left: float, span: float, x: float) -> int:
    """A stencil node's sample key: ns since the origin, the nearest (a node is within
    1e-6 ns of a whole ns, never near a half)."""
    return math.ceil((t_left + x * span) * 1e9 - 0.5)


def u_find(UN: IVec, key: int) -> int:
    """The position of the sample ``key`` in the active list, -1 if it has no block."""
    found = -1
    for i in range(UN[UN_ACTIVE]):
        if UN[UN_HEAD + 3 * UN[UN_SLOTS] + UN[UN_HEAD + i]] == key:
            found = i
    return found


def u_take_slot(U: Out, UN: IOut, fields: Vec, fo: int, nf: int, ncols: int, has_q: bool,
                variances: Vec, vo: int) -> int:
    """A free slot, cleared, for a block of ``ncols`` columns with the ``nf`` fields at
    fields[fo:] and the variances at variances[vo:]; -1 if none is free."""
    if UN[UN_FREE] <= 0:
        return -1
    UN[UN_FREE] = UN[UN_FREE] - 1
    slot = UN[UN_HEAD + 2 * UN[UN_SLOTS] + UN[UN_FREE]]
    base = U_BLOCKS + U_BLOCK * slot
    for i in range(U_BLOCK):
        U[base + i] = 0.0
    for i in range(nf):
        U[base + UB_FIELDS + i] = fields[fo + i]
    for i in range(ncols):
        U[base + UB_VARIANCES + i] = variances[vo + i]
    U[base + UB_NCOLS] = float(ncols)
    U[base + UB_HAS_Q] = 1.0 if has_q else 0.0
    return slot


def u_retire(U: Out, UN: IOut, slot: int, key: int) -> None:
    """A block no stencil will use again (of sample ``key``): folded and its slot freed, or
    with keep_sensitivities kept."""
    s = UN[UN_SLOTS]
    UN[UN_HEAD + 3 * s + slot] = key
    if UN[UN_KEEP] != 0:
        UN[UN_HEAD + s + UN[UN_KEPT]] = slot
        UN[UN_KEPT] = UN[UN_KEPT] + 1
        return
    uncertainty_fold(U, slot)
    UN[UN_HEAD + 2 * s + UN[UN_FREE]] = slot
    UN[UN_FREE] = UN[UN_FREE] + 1


def u_new_sample(U: Out, UN: IOut, key: int, fields: Vec, fo: int) -> int:
    """A block for the sample ``key`` (its (J, v) at fields[fo:]), newer than every one
    seen: U_OK, U_STALE or U_FULL."""
    if key <= UN[UN_NEWEST]:
        return U_STALE
    slot = u_take_slot(U, UN, fields, fo, 9, 9, False, U, U_NOISE)
    if slot < 0:
        return U_FULL
    s = UN[UN_SLOTS]
    UN[UN_HEAD + UN[UN_ACTIVE]] = slot
    UN[UN_ACTIVE] = UN[UN_ACTIVE] + 1
    UN[UN_HEAD + 3 * s + slot] = key
    UN[UN_HEAD + 4 * s + slot] = UN[UN_COUNT]
    UN[UN_COUNT] = UN[UN_COUNT] + 1
    UN[UN_NEWEST] = key
    return U_OK


def uncertainty_enter(U: Out, UN: IOut, x: Vec, xo: int, m: int, values: Vec, vo: int,
                      t_left: float, span: float) -> int:
    """A substep's bookkeeping, over its interval's stencil (the ``m`` nodes at x[xo:], their
    (J, v) at values[vo:]): a block for each new sample (newer than every sample seen:
    stencils slide), then the blocks of the samples no later stencil reaches are retired. A
    stencil is the newest interpolation_order samples up to the interval's end (or after it,
    by the look-ahead; the last ones at the stream's end), less those a gap trims: no later
    stencil reaches back past index(end) - order + 1. Older samples outside this stencil are
    retired (a trimmed stencil may leave out samples the next ones use again, so being
    outside one stencil is not enough). U_OK, or U_FULL (call again on a grown record),
    U_STALE, U_NO_END."""
    s = UN[UN_SLOTS]
    for j in range(m):
        key = u_key(t_left, span, x[xo + j])
        if u_find(UN, key) < 0:
            status = u_new_sample(U, UN, key, values, vo + 9 * j)
            if status != U_OK:
                return status
    right = u_find(UN, u_key(t_left, span, 1.0))
    if right < 0:
        return U_NO_END
    limit = UN[UN_HEAD + 4 * s + UN[UN_HEAD + right]] - UN[UN_ORDER] + 1
    kept = 0
    for i in range(UN[UN_ACTIVE]):
        slot = UN[UN_HEAD + i]
        key = UN[UN_HEAD + 3 * s + slot]
        inside = False
        for j in range(m):
            if u_key(t_left, span, x[xo + j]) == key:
                inside = True
        if UN[UN_HEAD + 4 * s + slot] < limit and not inside:
            u_retire(U, UN, slot, key)
            if key > UN[UN_FOLD_HORIZON]:
                UN[UN_FOLD_HORIZON] = key
        else:
            UN[UN_HEAD + kept] = slot
            kept += 1
    UN[UN_ACTIVE] = kept
    return U_OK


def uncertainty_live(UN: IOut, x: Vec, xo: int, m: int, t_left: float, span: float) -> int:
    """The live blocks in order (the active, then the kept) into the scratch (from
    UN_HEAD + 5 S), each with its node in the stencil of ``m`` nodes at x[xo:] (-1: none;
    from UN_HEAD + 6 S); their count."""
    s = UN[UN_SLOTS]
    n = UN[UN_ACTIVE]
    for i in range(n):
        slot = UN[UN_HEAD + i]
        UN[UN_HEAD + 5 * s + i] = slot
        key = UN[UN_HEAD + 3 * s + slot]
        node = -1
        for j in range(m):
            if u_key(t_left, span, x[xo + j]) == key:
                node = j
        UN[UN_HEAD + 6 * s + i] = node
    for i in range(UN[UN_KEPT]):
        UN[UN_HEAD + 5 * s + n + i] = UN[UN_HEAD + s + i]
        UN[UN_HEAD + 6 * s + n + i] = -1
    return n + UN[UN_KEPT]


def u_row_propagate(U: Out, UN: IOut, contexts: Vec, ctx: int, t_end: float) -> None:
    """The record from the time reached in the substep at hand to ``t_end``, its interval's
    context at contexts[ctx:]."""
    s = UN[UN_SLOTS]
    m = int(contexts[ctx + DC_KM])
    xo = ctx + DC_NODES
    t_left, span = contexts[ctx + DC_T_LEFT], contexts[ctx + DC_SPAN]
    count = uncertainty_live(UN, contexts, xo, m, t_left, span)
    px, py, pz = uncertainty_propagate(
        U, UN[UN_HEAD + 5 * s:], UN[UN_HEAD + 6 * s:], count, contexts[xo:], m,
        contexts[xo + m:], t_left, span, U[U_ROW_TIME], t_end, U[U_ROW_MOMENTUM],
        U[U_ROW_MOMENTUM + 1], U[U_ROW_MOMENTUM + 2])
    U[U_ROW_MOMENTUM] = px
    U[U_ROW_MOMENTUM + 1] = py
    U[U_ROW_MOMENTUM + 2] = pz
    U[U_ROW_TIME] = t_end


def uncertainty_rows(U: Out, UN: IOut, log: Vec, first: int, stop: int, contexts: Vec,
                     c0: Vec, n0: int, c1: Vec, n1: int, with_error: bool, cut: float,
                     out_key: IOut, out_cov: Out, out_cap: int, P: IOut) -> int:
    """The record over the dense log's rows ``first`` to ``stop`` (``log``: the rows, D_N
    floats each, of the rules' D; ``contexts``: their contexts, the rules' DC; the stage
    nodes of tableaus 0 and 1 ``c0``, ``c1``): each substep's
    bookkeeping (uncertainty_enter), its propagation, its error estimate (``with_error``),
    and at each interval's end the state's sample key and covariances (uncertainty_state)
    to ``out_key``/``out_cov`` (``out_cap`` of them). ``cut``: the next loop end (s since
    the origin; inf: none). P[0] the next row, P[1] the states written. U_OK when the rows
    are done, else what to do before calling again (the ``U_*`` answers)."""
    P[1] = 0
    row = first
    while row < stop:
        P[0] = row
        d = D_N * row
        ctx = int(log[d + D_CONTEXT])
        if contexts[ctx + DC_ORIGIN_HIGH] != U[U_ORIGIN_HIGH] or \
                contexts[ctx + DC_ORIGIN_LOW] != U[U_ORIGIN_LOW]:
            return U_NEW_RUN
        t_a, t_b = log[d + D_START_TIME], log[d + D_END_TIME]
        t_left, span = contexts[ctx + DC_T_LEFT], contexts[ctx + DC_SPAN]
        m = int(contexts[ctx + DC_KM])
        if UN[UN_ROW_BEGUN] == 0:
            if abs(t_a - U[U_TIME]) > 1e-9 * max(1.0, abs(t_a)):
                return U_NOT_CONSECUTIVE
            status = uncertainty_enter(U, UN, contexts, ctx + DC_NODES, m, contexts,
                                       ctx + DC_NODES + m, t_left, span)
            if status != U_OK:
                return status
            UN[UN_ROW_BEGUN] = 1
            U[U_ROW_TIME] = t_a
            U[U_ROW_MOMENTUM] = log[d + D_MOMENTUM]
            U[U_ROW_MOMENTUM + 1] = log[d + D_MOMENTUM + 1]
            U[U_ROW_MOMENTUM + 2] = log[d + D_MOMENTUM + 2]
        h = t_b - t_a
        if cut <= t_b + 1e-9:       # the next loop end is in this substep
            if h <= 0.0:
                return U_CUT_SKIPPED
            t_cut = min(t_b, max(t_a, cut))
            if t_cut > U[U_ROW_TIME]:
                u_row_propagate(U, UN, contexts, ctx, t_cut)
            U[U_MOMENTUM] = U[U_ROW_MOMENTUM]
            U[U_MOMENTUM + 1] = U[U_ROW_MOMENTUM + 1]
            U[U_MOMENTUM + 2] = U[U_ROW_MOMENTUM + 2]
            return U_CUT
        end = abs(t_b - (t_left + span)) <= 1e-9 * span
        if end and P[1] >= out_cap:
            return U_OUT_FULL
        if h > 0.0:
            if t_b > U[U_ROW_TIME]:
                u_row_propagate(U, UN, contexts, ctx, t_b)
            U[U_MOMENTUM] = U[U_ROW_MOMENTUM]
            U[U_MOMENTUM + 1] = U[U_ROW_MOMENTUM + 1]
            U[U_MOMENTUM + 2] = U[U_ROW_MOMENTUM + 2]
            if with_error:
                tab = int(contexts[ctx + DC_TABLEAU])
                err = uncertainty_step_error(
                    tab, contexts[ctx + DC_NODES:], m, contexts[ctx + DC_NODES + m:],
                    c0 if tab == 0 else c1, n0 if tab == 0 else n1, t_left, span, t_a, t_b,
                    log[d + D_MOMENTUM], log[d + D_MOMENTUM + 1], log[d + D_MOMENTUM + 2],
                    contexts[ctx + DC_NORM])
                var = err * err
                U[U_VARIANCE] += var
                for i in range(3):
                    U[U_FOLDED + 7 * i] += var
        U[U_TIME] = t_b
        UN[UN_SUBSTEPS] = UN[UN_SUBSTEPS] + 1
        UN[UN_ROW_BEGUN] = 0
        if end:
            key = u_key(t_left, span, 1.0)
            UN[UN_STATE_KEY] = key
            right = u_find(UN, key)
            if right < 0:
                P[0] = row + 1
                return U_NO_STATE
            s = UN[UN_SLOTS]
            count = uncertainty_live(UN, contexts, ctx + DC_NODES, m, t_left, span)
            uncertainty_state(U, UN[UN_HEAD + 5 * s:], count, UN[UN_HEAD + right],
                              U[U_MOMENTUM], U[U_MOMENTUM + 1], U[U_MOMENTUM + 2], out_cov,
                              U_STATE_N * P[1])
            out_key[P[1]] = key
            P[1] = P[1] + 1
        row += 1
    P[0] = row
    return U_OK
