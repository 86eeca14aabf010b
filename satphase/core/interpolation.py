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

from satphase.core import rules

__all__ = ['LEBESGUE_LIMIT', 'WeightCache', 'conditioned_stencil', 'lagrange_weights']

#: WeightCache key: (stencil nodes, step span (s_a, s_b), stage fractions).
_WeightKey = tuple[tuple[float, ...], tuple[float, float], tuple[float, ...]]


def lagrange_weights(nodes: tuple[float, ...], points: tuple[float, ...]
                     ) -> NDArray[np.float64]:
    """W with W[i, j] = l_j(points[i]), the Lagrange basis of ``nodes``; shape (P, m)
    (rules.lagrange_weights)."""
    m, n = len(nodes), len(points)
    weights = [0.0] * (n * m)
    rules.lagrange_weights(nodes, m, points, n, weights)
    return np.array(weights, dtype=np.float64).reshape(n, m)


class WeightCache:
    """Bounded cache of Lagrange weights (rules.lagrange_weights, flat: point by point)
    keyed by (nodes, step span, stage nodes)."""

    def __init__(self, capacity: int = 512) -> None:
        self.capacity = capacity
        self._entries: OrderedDict[_WeightKey, list[float]] = OrderedDict()

    def get(self, nodes: tuple[float, ...], span: tuple[float, float],
            fractions: tuple[float, ...]) -> list[float]:
        """Weights for ``nodes`` at s_a + c (s_b - s_a), c in ``fractions`` (computed once)."""
        key = (nodes, span, fractions)
        found = self._entries.get(key)
        if found is None:
            s_a, s_b = span
            found = [0.0] * (len(fractions) * len(nodes))
            rules.lagrange_weights(nodes, len(nodes),
                                   tuple(s_a + c * (s_b - s_a) for c in fractions),
                                   len(fractions), found)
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
