"""Progress of long work, as a hook (no terminal here: the command line draws the bar).

Long jobs (replay, simulate, recover, report) take an optional :data:`ProgressCallback` and
call it with a :class:`Progress` snapshot once per batch of :data:`PROGRESS_EVERY` items,
never per item: the hook costs one call per batch, whatever it does.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from itertools import islice
from typing import Final, TypeVar

__all__ = ['PROGRESS_EVERY', 'Progress', 'ProgressCallback', 'ProgressTicker',
           'batched_progress']

#: Items (bag messages, samples) per progress call.
PROGRESS_EVERY: Final = 4096

T = TypeVar('T')


@dataclass(frozen=True)
class Progress:
    """Where a job stands: ``done`` of ``total`` ``unit`` (``total`` None when unknown) in
    its ``stage`` (``'replay'``, ``'simulate'``, ...)."""

    stage: str
    done: float
    total: float | None
    unit: str


ProgressCallback = Callable[[Progress], None]


def batched_progress(items: Iterable[T], progress: ProgressCallback | None, stage: str, *,
                     total: int | None, unit: str = 'msg', scale: float = 1.0,
                     every: int = PROGRESS_EVERY) -> Iterator[T]:
    """``items`` unchanged, calling ``progress`` after each batch of ``every`` and at the end.

    ``scale`` converts items to ``unit`` (e.g. samples per bag message), so ``done`` and
    ``total`` are ``items * scale``. Without ``progress`` the items are passed through as
    they are (no cost at all).
    """
    if progress is None:
        return iter(items)
    return _batches(iter(items), progress, stage, total, unit, scale, every)


class ProgressTicker:
    """Items counted as they are done, in parts of any size: ``progress`` is called at the
    start, each time another ``every`` items are done (at most once per :meth:`add`) and at
    :meth:`finish`; never per item. Without ``progress`` it does nothing."""

    def __init__(self, progress: ProgressCallback | None, stage: str, total: int | None,
                 unit: str = 'msg', scale: float = 1.0, every: int = PROGRESS_EVERY) -> None:
        self._progress = progress
        self._stage, self._unit, self._scale, self._every = stage, unit, scale, every
        self._total = None if total is None else total * scale
        self._done = 0
        self._reported = 0     # items done at the last call
        if progress is not None:
            progress(Progress(stage, 0.0, self._total, unit))

    def add(self, items: int) -> None:
        self._done += items
        if self._progress is not None and \
                self._done // self._every > self._reported // self._every:
            self._report()

    def _report(self) -> None:
        assert self._progress is not None
        self._reported = self._done
        self._progress(Progress(self._stage, self._done * self._scale, self._total,
                                self._unit))

    def finish(self) -> None:
        if self._progress is None:
            return
        if self._reported != self._done:
            self._report()
        done = self._done * self._scale
        if self._total is not None and done != self._total:
            # The bag held fewer (damage) or more messages than it said: end it honestly.
            self._progress(Progress(self._stage, done, done, self._unit))


def _batches(items: Iterator[T], progress: ProgressCallback, stage: str, total: int | None,
             unit: str, scale: float, every: int) -> Iterator[T]:
    ticker = ProgressTicker(progress, stage, total, unit, scale, every)
    while True:
        batch = list(islice(items, every))
        if not batch:
            break
        yield from batch
        ticker.add(len(batch))
    ticker.finish()
