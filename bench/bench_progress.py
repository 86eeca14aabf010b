"""The progress bar's cost on replay: progress on (drawn on a pseudo-terminal) vs off.

Both runs replay the same simulated bag in this process with
:func:`satphase.replay.replay_bag`: "off" passes no callback (what ``--quiet`` or a pipe
gives), "on" passes the very bar ``satphase replay`` draws on a terminal
(:class:`satphase.progress.TerminalProgress`), writing to a pty whose other end a separate
process drains, as a terminal emulator would (a thread of this process would compete with
the replay for the GIL, which no terminal does). The runs alternate (off, on, on, off, ...)
and the best of each is kept. Reported: seconds of each, ratio on/off (the bar: <= 1.02),
and the ratio of CPU times (less sensitive to a loaded machine).

Run: ``make bench`` (or ``.venv/bin/python bench/bench_progress.py [--duration S]``).
"""

from __future__ import annotations

import argparse
import os
import pty
import shutil
import sys
import tempfile
import time
from pathlib import Path

from bench_common import save_result

from satphase.core.progress import Progress
from satphase.core.scenarios import DEFAULT_SCENARIO
from satphase.progress import TerminalProgress
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

#: The bar: replay with the bar takes at most this times replay without it.
BAR_RATIO = 1.02


def _start_drain(master: int, slave: int) -> int:
    """Fork the terminal: a process reading the pty's master side until it closes."""
    pid = os.fork()
    if pid == 0:
        os.close(slave)
        try:
            while os.read(master, 65536):
                pass
        except OSError:
            pass
        os._exit(0)
    os.close(master)
    return pid


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=10.0, help='telemetry rate, Hz')
    parser.add_argument('--duration', type=float, default=1000.0, help='telemetry span, s')
    parser.add_argument('--repeat', type=int, default=4, help='runs of each; best kept')
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix='satphase-bench-progress-'))
    master, slave = pty.openpty()
    drain = _start_drain(master, slave)   # before anything starts a thread
    terminal = os.fdopen(slave, 'w', encoding='utf-8', errors='replace')
    times: dict[str, list[float]] = {'off': [], 'on': []}
    cpu_times: dict[str, list[float]] = {'off': [], 'on': []}
    try:
        bag = work / 'in.mcap'
        samples = simulate_bag(DEFAULT_SCENARIO, bag, duration=args.duration,
                               rate=args.rate).samples
        # tqdm is imported (once per process, ~0.1 s) before any timing: the bar's cost on
        # the replay is what is measured, not the import.
        warm_up = TerminalProgress(terminal, 'warm-up')
        warm_up(Progress('import', 0, 1, 'msg'))
        warm_up.close()
        order = []
        for run in range(args.repeat):
            order += ['off', 'on'] if run % 2 == 0 else ['on', 'off']
        for k, mode in enumerate(order):
            bar = TerminalProgress(terminal, '') if mode == 'on' else None
            start, cpu = time.perf_counter(), time.process_time()
            replay_bag(bag, work / f'out_{k}.mcap', overwrite=True, progress=bar)
            times[mode].append(time.perf_counter() - start)
            cpu_times[mode].append(time.process_time() - cpu)
            if bar is not None:
                bar.close()
            (work / f'out_{k}.mcap').unlink()
    finally:
        terminal.close()
        os.waitpid(drain, 0)
        shutil.rmtree(work, ignore_errors=True)
    off, on = min(times['off']), min(times['on'])
    result = {
        'scenario': DEFAULT_SCENARIO, 'rate_hz': args.rate, 'samples': samples,
        'repeat': args.repeat, 'off_s': off, 'on_s': on, 'ratio_on_to_off': on / off,
        'cpu_ratio_on_to_off': min(cpu_times['on']) / min(cpu_times['off']),
        'bar_ratio': BAR_RATIO, 'off_all_s': times['off'], 'on_all_s': times['on'],
    }
    print(f'progress benchmark: replay of {samples} samples ({DEFAULT_SCENARIO}, '
          f'{args.rate:g} Hz), best of {args.repeat} each, interleaved')
    print(f'  progress off (no callback)      {off:8.3f} s')
    print(f'  progress on (tqdm bar on a pty) {on:8.3f} s')
    print(f'  ratio on/off                    {on / off:8.4f}   (bar <= {BAR_RATIO})')
    print(f"  ratio on/off, CPU time          {result['cpu_ratio_on_to_off']:8.4f}   (the "
          'replaying process)')
    save_result('progress', result)
    return 0


if __name__ == '__main__':
    sys.exit(main())
