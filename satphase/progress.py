"""The terminal progress bar of the long commands (``replay``, ``simulate``, ``recover``,
``report``), drawn with tqdm on stderr.

Shown only when stderr is a terminal and ``--quiet`` is not given; otherwise the commands
get no callback at all, so a pipe or a log file sees no bar and the work pays nothing.
The jobs call the hook once per batch (:data:`satphase.core.progress.PROGRESS_EVERY`
items), and tqdm redraws at most every :data:`REFRESH_S` seconds. tqdm is imported only
when a bar is drawn.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO, Any

from satphase.core.progress import Progress, ProgressCallback

__all__ = ['DEFAULT_SIZE', 'REFRESH_S', 'TerminalProgress', 'terminal_progress']

#: Least time between two redraws of the bar, s.
REFRESH_S = 0.2
#: (columns, rows) assumed for a terminal that does not say its size.
DEFAULT_SIZE = (80, 24)


class TerminalProgress:
    """A :data:`ProgressCallback` drawing one tqdm bar per stage on ``stream``.

    A new stage closes the previous stage's bar and opens its own. The bar shows the count,
    the rate (``unit``/s) and, when the total is known, the time left.
    """

    def __init__(self, stream: IO[str], label: str) -> None:
        self._stream = stream
        self._label = label
        self._stage: str | None = None
        self._bar: Any = None

    def __call__(self, progress: Progress) -> None:
        if progress.stage != self._stage or self._bar is None:
            self.close()
            self._open(progress)
        bar = self._bar
        if progress.total is not None and bar.total != progress.total:
            bar.total = progress.total
        bar.update(progress.done - bar.n)

    def _open(self, progress: Progress) -> None:
        from tqdm import tqdm

        tqdm.monitor_interval = 0   # no monitor thread: the bar lives as long as the job
        self._stage = progress.stage
        # A terminal that reports no size (a bare pty says 0 x 0, and tqdm then draws
        # nothing) gets the classic 80 x 24.
        width, rows = _terminal_size(self._stream)
        big = progress.total is None or progress.total >= 1000   # 1.20k, not 6.00 figures
        self._bar = tqdm(total=progress.total, unit=progress.unit, unit_scale=big,
                         desc=f'{self._label} {progress.stage}'.strip(), file=self._stream,
                         mininterval=REFRESH_S, ncols=width or DEFAULT_SIZE[0],
                         nrows=rows or DEFAULT_SIZE[1], dynamic_ncols=bool(width and rows),
                         leave=True)

    def close(self) -> None:
        """Close the current bar (it stays on the terminal at its last state)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._stage = None


@contextmanager
def terminal_progress(label: str, *, quiet: bool = False, stream: IO[str] | None = None
                      ) -> Iterator[ProgressCallback | None]:
    """A progress callback for a job named ``label``, or None (not a terminal, or ``quiet``).

    The bars are closed when the block ends, also on an error.
    """
    out = sys.stderr if stream is None else stream
    if quiet or not _is_terminal(out):
        yield None
        return
    bars = TerminalProgress(out, label)
    try:
        yield bars
    finally:
        bars.close()


def _is_terminal(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):   # a replaced or closed stream
        return False


def _terminal_size(stream: IO[str]) -> tuple[int, int]:
    """(columns, rows) of the terminal behind ``stream``, 0 where it does not say."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return 0, 0
    return size.columns, size.lines
