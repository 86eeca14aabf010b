"""``satphase simulate`` with the truth against replaying the bag it wrote, in the same run.

The bar (issue 19): simulate with ``/satphase/truth/attitude`` at least half the speed of
``satphase replay`` of the same bag, i.e. simulate wall time <= 2 x replay wall time. Each
round runs, as whole processes (the commands a user types), ``satphase simulate SCENARIO -o
s.mcap --duration D --rate R``, then ``satphase replay s.mcap -o r.mcap -q``, and
``simulate --no-truth``; rounds alternate, the best of ``--rounds`` is kept. Then the same in
process (``simulate_bag``, ``replay_bag``: without the interpreter's start-up and imports,
which both commands pay). ``--baseline EXE`` also times another install's ``satphase``
simulate (e.g. ``/work/main/.venv/bin/satphase``, the tree before a change) in the same
rounds and says whether its bag has the same bytes.

Reported: seconds of each, simulate / replay (the bar: <= 2.0) and replay / simulate (the
"speed" ratio, the bar: >= 0.5).

Run: ``.venv/bin/python bench/bench_simulate.py [--rounds 3] [--duration 3600] [--rate 10]
[--scenario antenna_axis3] [--baseline EXE]``.
"""

from __future__ import annotations

import argparse
import filecmp
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_common import save_result

ROOT = Path(__file__).resolve().parent.parent
BAR = 2.0   # simulate wall time / replay wall time, at most


def _timed(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--duration', type=float, default=3600.0)
    parser.add_argument('--rate', type=float, default=10.0)
    parser.add_argument('--scenario', default='antenna_axis3')
    parser.add_argument('--baseline', help="another install's satphase executable")
    args = parser.parse_args()
    satphase = [sys.executable, '-m', 'satphase.cli']
    common = [args.scenario, '--duration', f'{args.duration:g}', '--rate', f'{args.rate:g}',
              '--overwrite']
    best = {'simulate': math.inf, 'replay': math.inf, 'no_truth': math.inf,
            'baseline': math.inf}
    same_bytes = None
    with tempfile.TemporaryDirectory() as folder:
        bag, out = Path(folder) / 's.mcap', Path(folder) / 'r.mcap'
        other = Path(folder) / 'baseline.mcap'
        for _ in range(args.rounds):
            best['simulate'] = min(best['simulate'], _timed(
                satphase + ['simulate', *common, '-o', str(bag)]))
            best['replay'] = min(best['replay'], _timed(
                satphase + ['replay', str(bag), '-o', str(out), '-q', '--overwrite']))
            no_truth = str(Path(folder) / 'n.mcap')
            best['no_truth'] = min(best['no_truth'], _timed(
                satphase + ['simulate', *common, '--no-truth', '-o', no_truth]))
            if args.baseline:
                best['baseline'] = min(best['baseline'], _timed(
                    [args.baseline, 'simulate', *common, '-o', str(other)]))
        if args.baseline:
            same_bytes = filecmp.cmp(bag, other, shallow=False)
        # In process: the same work without start-up and imports.
        from satphase.replay import replay_bag
        from satphase.simulate import simulate_bag
        inproc = {'simulate': math.inf, 'replay': math.inf}
        for _ in range(args.rounds):
            start = time.perf_counter()
            simulate_bag(args.scenario, bag, duration=args.duration, rate=args.rate,
                         overwrite=True)
            inproc['simulate'] = min(inproc['simulate'], time.perf_counter() - start)
            start = time.perf_counter()
            replay_bag(bag, out, overwrite=True)
            inproc['replay'] = min(inproc['replay'], time.perf_counter() - start)
    ratio = best['simulate'] / best['replay']
    inproc_ratio = inproc['simulate'] / inproc['replay']
    print(f"{args.scenario}, {args.duration:g} s at {args.rate:g} Hz, best of {args.rounds}")
    print(f"  commands:   simulate {best['simulate']:.2f} s, replay {best['replay']:.2f} s, "
          f"simulate --no-truth {best['no_truth']:.2f} s")
    print(f"  simulate / replay {ratio:.2f} (bar <= {BAR:g}), replay / simulate "
          f"{1 / ratio:.2f} (bar >= {1 / BAR:g}): {'PASS' if ratio <= BAR else 'FAIL'}")
    print(f"  in process: simulate {inproc['simulate']:.2f} s, replay {inproc['replay']:.2f} s,"
          f" simulate / replay {inproc_ratio:.2f}")
    result = {'scenario': args.scenario, 'duration_s': args.duration, 'rate_hz': args.rate,
              'rounds': args.rounds, 'simulate_s': best['simulate'],
              'replay_s': best['replay'], 'no_truth_s': best['no_truth'],
              'simulate_over_replay': ratio, 'in_process_simulate_s': inproc['simulate'],
              'in_process_replay_s': inproc['replay'],
              'in_process_simulate_over_replay': inproc_ratio, 'pass': ratio <= BAR}
    if args.baseline:
        print(f"  baseline {args.baseline}: simulate {best['baseline']:.2f} s "
              f"({best['baseline'] / best['replay']:.2f} x the replay), "
              f"same bytes: {same_bytes}")
        result.update(baseline=args.baseline, baseline_simulate_s=best['baseline'],
                      baseline_same_bytes=same_bytes)
    print(f'  written to {save_result("simulate", result)}')
    return 0 if ratio <= BAR else 1


if __name__ == '__main__':
    sys.exit(main())
