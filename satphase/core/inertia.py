"""Inertia tensors: validation, inverse and principal moments (pure Python, 3x3 symmetric).

An inertia is given by its six entries (ixx, ixy, ixz, iyy, iyz, izz), kg m^2, as in
``geometry_msgs/msg/Inertia`` (the matrix is [[ixx, ixy, ixz], [ixy, iyy, iyz],
[ixz, iyz, izz]]).
"""

from __future__ import annotations

from satphase.core import rules
from satphase.core.types import Inertia6, Vector3

__all__ = ['symmetric_apply', 'symmetric_eigenvalues', 'symmetric_inverse']


def symmetric_eigenvalues(m: Inertia6) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3x3 matrix, ascending (trigonometric closed form:
    rules.symmetric_eigenvalues)."""
    return rules.symmetric_eigenvalues(m)


def symmetric_inverse(m: Inertia6) -> Inertia6:
    """Inverse of a symmetric positive definite 3x3 matrix, as six entries
    (rules.symmetric_inverse)."""
    return rules.symmetric_inverse(m)


def symmetric_apply(m: Inertia6, v: Vector3) -> Vector3:
    """M v for a symmetric 3x3 M given by six entries (rules.symmetric_apply)."""
    return rules.symmetric_apply(m, v)
