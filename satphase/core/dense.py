"""The dense output: the committed substeps of the estimator's integration, as the rules log
them (satphase.core.rules ``D`` and ``DC``), for satphase.core.measured to re-step any one of
them to a stamp inside it.

A :class:`DenseLog` holds a block's substeps as two float arrays, one row a substep and one
row an interval's context, and builds a substep's :data:`~satphase.core.types.DenseStep`
tuple only when it is asked for one: most substeps are never looked at (only those that
cover a measurement or a loop's end are), so none costs a Python object on its way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, cast, overload

import numpy as np
import numpy.typing as npt

from satphase.core import rules
from satphase.core.types import DenseInterval, DenseStep

__all__ = ['DenseFunctions', 'DenseLog']

# Up to this many substeps, a log's columns are read as Python lists (numpy's per-call cost
# is more than the work).
_FEW = 32

#: What a context needs besides the log's numbers: each tableau code's step function and
#: stage nodes (c), and stage_rows, of the kernel that integrated it.
DenseFunctions = tuple[tuple[Callable[..., Any], ...], tuple[Sequence[float], ...],
                       Callable[..., Any]]


class DenseLog(Sequence[DenseStep]):
    """Committed substeps in order: ``steps`` float64[n, rules.D_N] (rows of the rules' D),
    ``contexts`` float64[m] (their intervals' contexts, the rules' DC, at the offsets of the
    steps' D_CONTEXT column) and the kernel's ``functions``. Indexing gives a substep's
    DenseStep; slicing, a DenseLog of those substeps (the same contexts)."""

    __slots__ = ('steps', 'contexts', 'functions', '_cache', '_origins', '_ends')

    def __init__(self, steps: npt.NDArray[np.float64], contexts: npt.NDArray[np.float64],
                 functions: DenseFunctions) -> None:
        self.steps = steps
        self.contexts = contexts
        self.functions = functions
        self._cache: dict[int, DenseInterval] = {}
        # origins() and ends() once asked (a slice of a log takes its part of them).
        self._origins: list[int] | None = None
        self._ends: list[float] | None = None

    def __len__(self) -> int:
        return int(self.steps.shape[0])

    @overload
    def __getitem__(self, index: int) -> DenseStep: ...

    @overload
    def __getitem__(self, index: slice) -> DenseLog: ...

    def __getitem__(self, index: int | slice) -> DenseStep | DenseLog:
        if isinstance(index, slice):
            part = DenseLog(self.steps[index], self.contexts, self.functions)
            part._cache = self._cache
            if self._origins is not None:
                part._origins = self._origins[index]
            if self._ends is not None:
                part._ends = self._ends[index]
            return part
        r = self.steps[index].tolist()
        return (r[rules.D_START_TIME], r[rules.D_END_TIME],
                (r[rules.D_ATTITUDE], r[rules.D_ATTITUDE + 1], r[rules.D_ATTITUDE + 2],
                 r[rules.D_ATTITUDE + 3]),
                (r[rules.D_MOMENTUM], r[rules.D_MOMENTUM + 1], r[rules.D_MOMENTUM + 2]),
                self.context(int(r[rules.D_CONTEXT])))

    def __iter__(self) -> Iterator[DenseStep]:
        return (self[i] for i in range(len(self)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Sequence):
            return NotImplemented
        return list(self) == list(other)

    __hash__ = None     # type: ignore[assignment]

    def __repr__(self) -> str:
        return f'DenseLog({len(self)} substeps)'

    def context(self, row: int) -> DenseInterval:
        """The DenseInterval of the context at offset ``row``."""
        cached = self._cache.get(row)
        if cached is not None:
            return cached
        km = int(self.contexts[row + rules.DC_KM])
        c = self.contexts[row:row + rules.DC_NODES + 10 * km].tolist()
        tableau = int(c[rules.DC_TABLEAU])
        steps, stage_nodes, stage_rows = self.functions
        origin = int(c[rules.DC_ORIGIN_HIGH]) * rules.ORIGIN_SPLIT + int(c[rules.DC_ORIGIN_LOW])
        context = cast(DenseInterval, (
            origin, c[rules.DC_T_LEFT], c[rules.DC_SPAN],
            tuple(c[rules.DC_NODES:rules.DC_NODES + km]),
            c[rules.DC_NODES + km:rules.DC_NODES + 10 * km], steps[tableau],
            stage_nodes[tableau],
            (c[rules.DC_SPATIAL], c[rules.DC_SPATIAL + 1], c[rules.DC_SPATIAL + 2]),
            c[rules.DC_NORM], stage_rows))
        self._cache[row] = context
        return context

    def ends(self) -> list[float]:
        """Each substep's end time (s since its run's origin). (The list is the log's: not
        to be changed.)"""
        if self._ends is None:
            self._ends = self.steps[:, rules.D_END_TIME].tolist()
        return self._ends

    def origins(self) -> list[int]:
        """Each substep's run origin (ns). (The list is the log's: not to be changed.)"""
        if self._origins is None:
            self._origins = self._find_origins()
        return self._origins

    def _find_origins(self) -> list[int]:
        if len(self) > _FEW:
            offsets = self.steps[:, rules.D_CONTEXT].astype(np.int64)
            origins = (self.contexts[offsets + rules.DC_ORIGIN_HIGH].astype(np.int64) *
                       rules.ORIGIN_SPLIT +
                       self.contexts[offsets + rules.DC_ORIGIN_LOW].astype(np.int64))
            return cast(list[int], origins.tolist())
        contexts = self.contexts
        found: dict[float, int] = {}
        for offset in self.steps[:, rules.D_CONTEXT].tolist():
            if offset not in found:
                high, low = contexts[int(offset):int(offset) + 2].tolist()
                found[offset] = int(high) * rules.ORIGIN_SPLIT + int(low)
        return [found[offset] for offset in self.steps[:, rules.D_CONTEXT].tolist()]

    def samples(self) -> npt.NDArray[np.int64]:
        """Each substep's sample (its index in the block; -1: finish's)."""
        return self.steps[:, rules.D_SAMPLE].astype(np.int64)

    def of_sample(self, index: int) -> DenseLog:
        """The substeps of the block's sample ``index`` (the rows are in sample order)."""
        samples = self.steps[:, rules.D_SAMPLE]
        start, stop = np.searchsorted(samples, (index, index + 1)).tolist()
        return self[start:stop]
