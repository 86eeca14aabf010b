"""Pairing the two telemetry halves (inertia, internal momentum) into samples by stamp.

Shared by the live node and the offline replay, so both pair identically. Only header
stamps matter. A half waits (bounded) for its partner with the same stamp; once a sample
with a newer stamp completes, older pending halves can never be accepted (they would be
out of order), so they are dropped at once as ``unpaired``. The node may also drop pending
halves on a wall-clock timeout (:meth:`SamplePairer.drop_all`), counted the same way.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass

from satphase.core.types import (REASON_FRAME_MISMATCH, REASON_UNPAIRED, Inertia6, TelemetrySample,
                                 Vector3)

__all__ = ['DEFAULT_MAX_PENDING', 'PairingRejection', 'SamplePairer']

#: Default bound of stamps waiting for a partner: one telemetry topic may run 0.2 s ahead of
#: the other at 5 kHz (seen live when a subscriber was starved).
DEFAULT_MAX_PENDING = 1000


@dataclass(frozen=True)
class PairingRejection:
    """A half (or a pair) the pairer discarded, with the reason code."""

    stamp_ns: int
    reason: str
    detail: str


@dataclass
class _Pending:
    inertia: Inertia6 | None = None
    inertia_frame: str | None = None
    momentum: Vector3 | None = None
    momentum_frame: str | None = None


class SamplePairer:
    """Pairs inertia and internal-momentum halves sharing a stamp.

    ``expect_internal_momentum``: when False every inertia half is a full sample with
    L_o = 0 (a bag without the internal-momentum topic). ``max_pending``: most stamps held
    waiting for a partner; beyond that the oldest is dropped as unpaired (memory bound).
    """

    def __init__(self, expect_internal_momentum: bool = True,
                 max_pending: int = DEFAULT_MAX_PENDING) -> None:
        if max_pending < 1:
            raise ValueError('max_pending must be >= 1')
        self.expect_internal_momentum = expect_internal_momentum
        self.max_pending = max_pending
        self._pending: dict[int, _Pending] = {}
        # Min-heap of pending stamps with lazy deletion: finding the halves older than a
        # completed sample costs O(log n), not a sort of everything pending.
        self._heap: list[int] = []
        self._newest_completed: int | None = None

    @property
    def pending_count(self) -> int:
        """Stamps currently waiting for their partner half."""
        return len(self._pending)

    def add_inertia(self, stamp_ns: int, inertia: Inertia6, frame_id: str = ''
                    ) -> tuple[list[TelemetrySample], list[PairingRejection]]:
        """Add an inertia half; returns the samples completed and the halves dropped."""
        if not self.expect_internal_momentum:
            return [TelemetrySample(stamp_ns, inertia, (0.0, 0.0, 0.0))], []
        entry = self._pending.get(stamp_ns)
        if entry is None or entry.inertia is not None:
            return self._insert(stamp_ns, _Pending(inertia=inertia, inertia_frame=frame_id), entry)
        entry.inertia, entry.inertia_frame = inertia, frame_id
        return self._complete(stamp_ns)

    def add_internal_momentum(self, stamp_ns: int, momentum: Vector3, frame_id: str = ''
                              ) -> tuple[list[TelemetrySample], list[PairingRejection]]:
        """Add an internal-momentum half; returns the samples completed and halves dropped."""
        if not self.expect_internal_momentum:
            return [], []
        entry = self._pending.get(stamp_ns)
        if entry is None or entry.momentum is not None:
            fresh = _Pending(momentum=momentum, momentum_frame=frame_id)
            return self._insert(stamp_ns, fresh, entry)
        entry.momentum, entry.momentum_frame = momentum, frame_id
        return self._complete(stamp_ns)

    def drop_all(self) -> list[PairingRejection]:
        """Drop every pending half as unpaired (end of stream, or a wall-clock timeout)."""
        dropped = [PairingRejection(stamp, REASON_UNPAIRED, 'partner half never arrived')
                   for stamp in sorted(self._pending)]
        self._pending.clear()
        self._heap.clear()
        return dropped

    def mark_completed(self, stamp_ns: int) -> None:
        """Samples up to ``stamp_ns`` were completed outside the pairer (the pipeline's bulk
        path, for samples whose halves it paired itself)."""
        self._newest_completed = stamp_ns

    def pending_halves(self) -> dict[int, tuple[Inertia6 | None, str | None, Vector3 | None,
                                                str | None]]:
        """The halves waiting for their partner: stamp -> (inertia, its frame_id, internal
        momentum, its frame_id), None for the half not received (a copy)."""
        return {stamp: (entry.inertia, entry.inertia_frame, entry.momentum, entry.momentum_frame)
                for stamp, entry in self._pending.items()}

    def oldest_pending(self) -> int | None:
        """The oldest stamp waiting for its partner (None: none)."""
        heap = self._heap
        while heap and heap[0] not in self._pending:
            heapq.heappop(heap)    # (stale: completed or dropped)
        return heap[0] if heap else None

    def take_pending(self, stamps: Iterable[int]) -> None:
        """Remove these waiting stamps: their partners came to a bulk feed, which was given
        the waiting halves (:meth:`pending_halves`) and completes the samples itself (then
        :meth:`mark_completed`)."""
        for stamp in stamps:
            del self._pending[stamp]

    def reset(self) -> None:
        """Forget pending halves and the newest completed stamp (no rejections counted)."""
        self._pending.clear()
        self._heap.clear()
        self._newest_completed = None

    def _insert(self, stamp_ns: int, fresh: _Pending, existing: _Pending | None
                ) -> tuple[list[TelemetrySample], list[PairingRejection]]:
        dropped: list[PairingRejection] = []
        if existing is not None:
            # The same half twice for one stamp: the first one is superseded, not merged.
            dropped.append(PairingRejection(stamp_ns, REASON_UNPAIRED,
                                            'a second message of the same half for this stamp'))
        if existing is None:
            heapq.heappush(self._heap, stamp_ns)
        self._pending[stamp_ns] = fresh
        while len(self._pending) > self.max_pending:
            oldest = self._pop_oldest()
            del self._pending[oldest]
            dropped.append(PairingRejection(oldest, REASON_UNPAIRED,
                                            f'pairing buffer full ({self.max_pending} stamps)'))
        return [], dropped

    def _pop_oldest(self) -> int:
        """The oldest pending stamp, removed from the heap (stale heap entries skipped)."""
        while True:
            stamp = heapq.heappop(self._heap)
            if stamp in self._pending:
                return stamp

    def _complete(self, stamp_ns: int) -> tuple[list[TelemetrySample], list[PairingRejection]]:
        entry = self._pending.pop(stamp_ns)
        dropped = []
        while self._heap and (self._heap[0] < stamp_ns or self._heap[0] not in self._pending):
            stamp = heapq.heappop(self._heap)
            if stamp in self._pending and stamp < stamp_ns:
                del self._pending[stamp]
                dropped.append(PairingRejection(stamp, REASON_UNPAIRED,
                                                'a newer sample completed first'))
        if entry.inertia_frame != entry.momentum_frame:
            dropped.append(PairingRejection(
                stamp_ns, REASON_FRAME_MISMATCH,
                f'inertia in frame {entry.inertia_frame!r}, internal momentum in '
                f'{entry.momentum_frame!r}'))
            return [], dropped
        assert entry.inertia is not None and entry.momentum is not None
        self._newest_completed = stamp_ns
        return [TelemetrySample(stamp_ns, entry.inertia, entry.momentum)], dropped
