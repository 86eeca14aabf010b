"""Lagrange interpolation of telemetry between samples, in normalised interval time.

The interval [t_{k-1}, t_k] is mapped to s in [0, 1]; the stencil's sample times become
nodes x_j = (t_j - t_{k-1}) / (t_k - t_{k-1}) (computed from integer ns, so a uniform
stream gives identical nodes in every interval and the weight cache hits). A stencil of m
samples gives an interpolant of order m (error O(h^m)).
"""

from __future__ import annotations

from collections import OrderedDict
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

__all__ = [
    'LEBESGUE_LIMIT', 'WeightCache', 'conditioned_stencil', 'interpolate', 'lagrange_weights',
]

#: WeightCache key: (stencil nodes, step span (s_a, s_b), stage fractions).
_WeightKey = tuple[tuple[float, ...], tuple[float, float], tuple[float, ...]]


def lagrange_weights(nodes: tuple[float, ...], points: tuple[float, ...]
                     ) -> NDArray[np.float64]:
    """W with W[i, j] = l_j(points[i]), the Lagrange basis of ``nodes``; shape (P, m)."""
    x = np.asarray(nodes, dtype=float)
    s = np.asarray(points, dtype=float)
    m = x.size
    gaps = x[:, None] - x[None, :]                 # x_j - x_l
    np.fill_diagonal(gaps, 1.0)
    factors = (s[:, None, None] - x[None, None, :]) / gaps[None, :, :]
    index = np.arange(m)
    factors[:, index, index] = 1.0                 # skip l == j
    # The product over l, left to right (factors[..., 0] * factors[..., 1] * ...).
    weights: NDArray[np.float64] = factors[:, :, 0].copy()
    for k in range(1, m):
        weights *= factors[:, :, k]
    return weights


def interpolate(weights: NDArray[np.float64], values: NDArray[np.float64]
                ) -> list[list[float]]:
    """Rows ``sum_j weights[i, j] values[j]``, summed left to right over j (not ``@``)."""
    products = weights[:, :, None] * values[None, :, :]
    total = products[:, 0].copy()
    for j in range(1, values.shape[0]):
        total += products[:, j]
    rows: list[list[float]] = total.tolist()
    return rows


class WeightCache:
    """Bounded cache of Lagrange weight matrices keyed by (nodes, step span, stage nodes)."""

    def __init__(self, capacity: int = 512) -> None:
        self.capacity = capacity
        self._entries: OrderedDict[_WeightKey, NDArray[np.float64]] = OrderedDict()

    def get(self, nodes: tuple[float, ...], span: tuple[float, float],
            fractions: tuple[float, ...]) -> NDArray[np.float64]:
        """Weights for ``nodes`` at s_a + c (s_b - s_a), c in ``fractions`` (computed once)."""
        key = (nodes, span, fractions)
        found = self._entries.get(key)
        if found is None:
            s_a, s_b = span
            found = lagrange_weights(nodes, tuple(s_a + c * (s_b - s_a) for c in fractions))
            self._entries[key] = found
            if len(self._entries) > self.capacity:
                self._entries.popitem(last=False)
        return found


#: Largest Lebesgue constant (sum of |l_j| over the interval) a stencil may have. Uniform
#: causal stencils of order 8 measure 6.9 (order 10: 17.8), jittered by +-30 %: up to 29.
#: A gap in the telemetry makes a one-sided stencil explode (1e13 after an 11 s gap at
#: 50 Hz: round-off alone then ruins I(t)), so such stencils lose their farthest nodes.
LEBESGUE_LIMIT = 100.0
_PROBES = tuple(k / 16 for k in range(17))


@lru_cache(maxsize=1024)
def conditioned_stencil(nodes: tuple[float, ...]) -> tuple[int, ...]:
    """Indices of ``nodes`` to keep so that interpolation on [0, 1] is well conditioned.

    Drops the node farthest from the interval (never the end points 0 and 1) until the
    Lebesgue constant is at most :data:`LEBESGUE_LIMIT`; two nodes (linear) always pass.
    """
    kept = list(range(len(nodes)))
    while len(kept) > 2:
        subset = tuple(nodes[i] for i in kept)
        if np.abs(lagrange_weights(subset, _PROBES)).sum(axis=1).max() <= LEBESGUE_LIMIT:
            break
        removable = [i for i in kept if nodes[i] not in (0.0, 1.0)]
        kept.remove(max(removable, key=lambda i: abs(nodes[i] - 0.5)))
    return tuple(kept)
