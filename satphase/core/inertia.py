"""Inertia tensors: validation, inverse and principal moments (pure Python, 3x3 symmetric).

An inertia is given by its six entries (ixx, ixy, ixz, iyy, iyz, izz), kg m^2, as in
``geometry_msgs/msg/Inertia`` (the matrix is [[ixx, ixy, ixz], [ixy, iyy, iyz],
[ixz, iyz, izz]]).
"""

from __future__ import annotations

import math
from typing import cast

from satphase.core.types import Inertia6, Vector3

__all__ = ['symmetric_apply', 'symmetric_eigenvalues', 'symmetric_inverse']


def symmetric_eigenvalues(m: Inertia6) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3x3 matrix, ascending (trigonometric closed form)."""
    a, b, c, d, e, f = m  # [[a b c] [b d e] [c e f]]
    off = b * b + c * c + e * e
    if off == 0.0:
        # sorted() of a 3-tuple is a list of three floats.
        return cast(tuple[float, float, float], tuple(sorted((a, d, f))))
    q = (a + d + f) / 3.0
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * off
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
    return (smallest, middle, largest)


def symmetric_inverse(m: Inertia6) -> Inertia6:
    """Inverse of a symmetric positive definite 3x3 matrix, as six entries."""
    a, b, c, d, e, f = m
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    inv = 1.0 / det
    return (c00 * inv, c01 * inv, c02 * inv, (a * f - c * c) * inv, (b * c - a * e) * inv,
            (a * d - b * b) * inv)


def symmetric_apply(m: Inertia6, v: Vector3) -> Vector3:
    """M v for a symmetric 3x3 M given by six entries."""
    a, b, c, d, e, f = m
    x, y, z = v
    return (a * x + b * y + c * z, b * x + d * y + e * z, c * x + e * y + f * z)
