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

__all__ = ['PROGRESS_EVERY', 'Progress', 'ProgressCallback', 'batched_progress']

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


def _batches(items: Iterator[T], progress: ProgressCallback, stage: str, total: int | None,
             unit: str, scale: float, every: int) -> Iterator[T]:
    scaled_total = None if total is None else total * scale
    done = 0
    progress(Progress(stage, 0.0, scaled_total, unit))
    while True:
        batch = list(islice(items, every))
        if not batch:
            break
        yield from batch
        done += len(batch)
        progress(Progress(stage, done * scale, scaled_total, unit))
    if scaled_total is not None and done * scale != scaled_total:
        # The bag held fewer (damage) or more messages than it said: end the bar honestly.
        progress(Progress(stage, done * scale, done * scale, unit))
