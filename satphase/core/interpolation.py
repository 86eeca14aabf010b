"""Lagrange interpolation of telemetry between samples, in normalised interval time.

The interval [t_{k-1}, t_k] is mapped to s in [0, 1]; the stencil's sample times become
nodes x_j = (t_j - t_{k-1}) / (t_k - t_{k-1}) (computed from integer ns, so a uniform
stream gives identical nodes in every interval and the weight cache hits). A stencil of m
samples gives an interpolant of order m (error O(h^m)).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np


def lagrange_weights(nodes: tuple[float, ...], points: tuple[float, ...]) -> np.ndarray:
    """W with W[i, j] = l_j(points[i]), the Lagrange basis of ``nodes``; shape (P, m)."""
    x = np.asarray(nodes, dtype=float)
    s = np.asarray(points, dtype=float)
    m = x.size
    gaps = x[:, None] - x[None, :]                 # x_j - x_l
    np.fill_diagonal(gaps, 1.0)
    factors = (s[:, None, None] - x[None, None, :]) / gaps[None, :, :]
    index = np.arange(m)
    factors[:, index, index] = 1.0                 # skip l == j
    return factors.prod(axis=2)


class WeightCache:
    """Bounded cache of Lagrange weight matrices keyed by (nodes, step span, stage nodes)."""

    def __init__(self, capacity: int = 512) -> None:
        self.capacity = capacity
        self._entries: OrderedDict[tuple, np.ndarray] = OrderedDict()

    def get(self, nodes: tuple[float, ...], span: tuple[float, float],
            fractions: tuple[float, ...]) -> np.ndarray:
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
