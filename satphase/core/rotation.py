"""Rotations: the ONE place that knows the quaternion convention.

Quaternions are tuples (x, y, z, w) -- the order of ROS messages -- with the Hamilton product,
and q maps body-reference coordinates to inertial ones: ``v_inertial = q v_body q*``
(i.e. the rotation matrix R of the paper). Rotation vectors are (x, y, z) in rad.
Everything is pure Python floats: for 3-vectors this is several times faster than numpy.
"""

from __future__ import annotations

import math

from satphase.core import rules
from satphase.core.types import Quaternion, Vector3

__all__ = [
    'TWO_PI', 'quat_angle_about', 'quat_between', 'quat_conjugate', 'quat_from_rotvec',
    'quat_multiply', 'quat_normalize', 'quat_rotate', 'quat_rotate_inverse', 'quat_to_matrix',
    'quat_to_rotvec', 'triangle_solid_angle', 'wrap_angle',
]

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """Wrap an angle (rad) to (-pi, pi]."""
    wrapped = math.fmod(angle, TWO_PI)
    if wrapped <= -math.pi:
        wrapped += TWO_PI
    elif wrapped > math.pi:
        wrapped -= TWO_PI
    return wrapped


def quat_normalize(q: Quaternion) -> Quaternion:
    """Unit quaternion with w >= 0 is NOT enforced (continuity matters more); just norm 1
    (rules.quat_normalize)."""
    return rules.quat_normalize(q)


def quat_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Hamilton product a * b (apply b first, then a): rules.quat_multiply."""
    return rules.quat_multiply(a, b)


def quat_conjugate(q: Quaternion) -> Quaternion:
    """Inverse of a unit quaternion."""
    return (-q[0], -q[1], -q[2], q[3])


def quat_from_rotvec(u: Vector3) -> Quaternion:
    """exp of a rotation vector u (axis * angle, rad) as a unit quaternion:
    rules.quat_from_rotvec."""
    return rules.quat_from_rotvec(u)


def quat_rotate(q: Quaternion, v: Vector3) -> Vector3:
    """R v: body-reference vector to inertial (rules.quat_rotate)."""
    return rules.quat_rotate(q, v)


def quat_rotate_inverse(q: Quaternion, v: Vector3) -> Vector3:
    """R^T v: inertial vector to body-reference coordinates."""
    return quat_rotate((-q[0], -q[1], -q[2], q[3]), v)


def quat_to_matrix(q: Quaternion) -> list[list[float]]:
    """The 3x3 rotation matrix R (rows), body reference -> inertial."""
    x, y, z, w = quat_normalize(q)
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def quat_between(a: Vector3, b: Vector3) -> Quaternion:
    """The minimal rotation taking direction a to direction b (about a x b).

    For a == -b the axis is undefined; such a call is a caller error (never a loop closure).
    """
    ax, ay, az = a
    bx, by, bz = b
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    w = math.sqrt((ax * ax + ay * ay + az * az) * (bx * bx + by * by + bz * bz)) + (
        ax * bx + ay * by + az * bz)
    return quat_normalize((cx, cy, cz, w))


def quat_angle_about(q: Quaternion, axis: Vector3) -> float:
    """Angle (rad, in (-pi, pi]) of the rotation q about the unit ``axis``.

    Exact when q is a rotation about ``axis``; otherwise the twist part of the
    swing-twist decomposition about ``axis``.
    """
    x, y, z, w = q
    projection = x * axis[0] + y * axis[1] + z * axis[2]
    return wrap_angle(2.0 * math.atan2(projection, w))


def triangle_solid_angle(a: Vector3, b: Vector3, c: Vector3) -> float:
    """Signed solid angle (sr) of the geodesic triangle a -> b -> c of unit vectors,
    positive counter-clockwise seen from outside the sphere (rules.triangle_solid_angle)."""
    return rules.triangle_solid_angle(a, b, c)


def quat_to_rotvec(q: Quaternion) -> Vector3:
    """log of a unit quaternion: the rotation vector (axis * angle, rad, angle in [0, pi])."""
    x, y, z, w = q
    if w < 0.0:   # q and -q are the same rotation: take the shorter way
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-8:
        # atan2(s, w) / s = (1 - s^2 / (3 w^2)) / w + O(s^4): the correction is below 1e-16.
        factor = 2.0 / w
    else:
        factor = 2.0 * math.atan2(s, w) / s
    return (x * factor, y * factor, z * factor)
