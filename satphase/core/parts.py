"""From measured part trajectories to telemetry (the paper's ground-lab measurement of d_0(t)).

A deforming spacecraft is a set of parts (point masses m_i at positions x_i(t) in a body
reference frame, metres), optionally plus a rigid base of known inertia about the frame's
origin and known mass, with its centre of mass at ``base_center``. Telemetry is about the
*moving* centre of mass c(t): with r_i = x_i - c,

    I(t)   = I_base(about c) + sum_i m_i (|r_i|^2 1 - r_i r_i^T)        (kg m^2)
    L_o(t) = sum_i m_i r_i x r_i'                                         (kg m^2/s)

(the base is rigid in the frame, so it contributes to L_o only through the CM motion,
which the formula with r_i = x_i - c and r_i' = x_i' - c' accounts for).
"""

from __future__ import annotations

from typing import Sequence, TypedDict, Unpack, cast

import numpy as np
from numpy.typing import NDArray

from satphase.core.types import Inertia6, TelemetrySample, Vector3

__all__ = [
    'BaseBody', 'inertia6', 'inertia6_rows', 'parts_telemetry', 'samples_from_parts',
    'velocities_from_positions',
]


class BaseBody(TypedDict, total=False):
    """The optional rigid base of :func:`parts_telemetry` (keyword arguments)."""

    base_mass: float
    base_inertia: NDArray[np.float64] | None
    base_center: Sequence[float]


def _skew_inertia(mass: NDArray[np.float64], offsets: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
    """sum_i m_i (|r|^2 1 - r r^T) for offsets of shape (..., n, 3) -> (..., 3, 3)."""
    r2 = np.einsum('...ni,...ni->...n', offsets, offsets)
    eye = np.eye(3)
    outer = np.einsum('...ni,...nj->...nij', offsets, offsets)
    total: NDArray[np.float64] = np.einsum('n,...nij->...ij', mass,
                                           r2[..., None, None] * eye - outer)
    return total


def parts_telemetry(masses: Sequence[float], positions: NDArray[np.float64],
                    velocities: NDArray[np.float64], base_mass: float = 0.0,
                    base_inertia: NDArray[np.float64] | None = None,
                    base_center: Sequence[float] = (0.0, 0.0, 0.0)
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Inertia about the moving CM and internal momentum, for each time.

    ``positions``/``velocities``: shape (T, n, 3) in m and m/s (body reference frame).
    ``base_inertia``: 3x3 about the base's own centre of mass ``base_center`` (kg m^2).
    Returns (inertia (T, 3, 3), internal momentum (T, 3)).
    """
    mass = np.asarray(masses, dtype=float)
    x = np.asarray(positions, dtype=float)
    v = np.asarray(velocities, dtype=float)
    if x.ndim != 3 or x.shape[-1] != 3 or x.shape != v.shape or x.shape[1] != mass.size:
        raise ValueError('positions and velocities must have shape (T, n_parts, 3) '
                         'matching the masses')
    center_base = np.asarray(base_center, dtype=float)
    total = mass.sum() + base_mass
    if total <= 0.0:
        raise ValueError('total mass must be positive')
    center = (np.einsum('n,tni->ti', mass, x) + base_mass * center_base) / total
    center_rate = np.einsum('n,tni->ti', mass, v) / total
    r = x - center[:, None, :]
    r_rate = v - center_rate[:, None, :]
    inertia = _skew_inertia(mass, r)
    base_lo: NDArray[np.float64] | float
    if base_mass > 0.0 or base_inertia is not None:
        base = np.zeros((3, 3)) if base_inertia is None else np.asarray(base_inertia, float)
        d = center_base[None, :] - center          # base CM relative to the system CM
        d2 = np.einsum('ti,ti->t', d, d)
        inertia = inertia + base + base_mass * (d2[:, None, None] * np.eye(3)
                                                - np.einsum('ti,tj->tij', d, d))
        # The base moves relative to the CM too (when the parts move): its share of L_o.
        d_rate = -center_rate
        base_lo = base_mass * np.cross(d, d_rate)
    else:
        base_lo = 0.0
    internal = np.einsum('n,tni->ti', mass, np.cross(r, r_rate)) + base_lo
    return inertia, internal


#: The (row, column) of each of (ixx, ixy, ixz, iyy, iyz, izz) in a 3x3 inertia matrix.
_INERTIA6_ROWS, _INERTIA6_COLUMNS = (0, 0, 0, 1, 1, 2), (0, 1, 2, 1, 2, 2)


def inertia6_rows(matrices: NDArray[np.float64]) -> NDArray[np.float64]:
    """(ixx, ixy, ixz, iyy, iyz, izz) of each of the 3x3 matrices ``matrices`` (..., 3, 3),
    symmetrised: shape (..., 6)."""
    m = np.asarray(matrices, float)
    rows: NDArray[np.float64] = (0.5 * (m + np.swapaxes(m, -1, -2)))[
        ..., _INERTIA6_ROWS, _INERTIA6_COLUMNS]
    return rows


def inertia6(matrix: NDArray[np.float64]) -> Inertia6:
    """(ixx, ixy, ixz, iyy, iyz, izz) of a 3x3 matrix (symmetrised): :func:`inertia6_rows`
    of one matrix."""
    # Six entries by construction.
    return cast(Inertia6, tuple(inertia6_rows(matrix).tolist()))


def velocities_from_positions(times: NDArray[np.float64], positions: NDArray[np.float64]
                              ) -> NDArray[np.float64]:
    """Velocities from sampled positions (m/s): 4th-order finite differences (np.gradient
    with 2nd-order edges applied to a quartic-accurate stencil in the interior).

    For measured trajectories without velocity channels; shapes (T,) and (T, n, 3).
    """
    t = np.asarray(times, dtype=float)
    x = np.asarray(positions, dtype=float)
    if t.size < 5:
        edges: NDArray[np.float64] = np.gradient(x, t, axis=0, edge_order=2)
        return edges
    v: NDArray[np.float64] = np.gradient(x, t, axis=0, edge_order=2)
    h = np.diff(t)
    if np.allclose(h, h[0], rtol=1e-9, atol=0.0):
        step = h[0]
        v[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12.0 * step)
    return v


def samples_from_parts(stamps_ns: Sequence[int], masses: Sequence[float],
                       positions: NDArray[np.float64],
                       velocities: NDArray[np.float64] | None = None,
                       **base: Unpack[BaseBody]) -> list[TelemetrySample]:
    """Telemetry samples from part trajectories at ``stamps_ns`` (velocities estimated from
    the positions when not measured). ``base``: see :func:`parts_telemetry`."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if velocities is None:
        velocities = velocities_from_positions((stamps - stamps[0]) * 1e-9, positions)
    inertia, internal = parts_telemetry(masses, positions, velocities, **base)
    out = []
    for k, stamp in enumerate(stamps.tolist()):
        lo: Vector3 = (float(internal[k, 0]), float(internal[k, 1]), float(internal[k, 2]))
        out.append(TelemetrySample(int(stamp), inertia6(inertia[k]), lo))
    return out
