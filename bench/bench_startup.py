"""Start-up (issue 21): ``satphase --version`` and ``satphase replay`` of a one-sample bag.

Whole processes, the commands a user types (the console script next to this interpreter),
against the interpreter's own start-up (``python -c pass``) in the same rounds; rounds
alternate and the best of ``--rounds`` is kept. ``--baseline EXE`` times another install's
``satphase`` (e.g. ``/work/main/.venv/bin/satphase``, the tree before a change) in the same
rounds and says whether its replay wrote the same bytes. Then ``python -X importtime -c
'import satphase.replay'`` (the best of the rounds, per module): the total, the largest
imports, and whether scipy was loaded (it must not be: test/test_startup.py checks that).

Reported: seconds of each command, each / the interpreter's start-up, and (with a baseline)
baseline / this install.

Run: ``.venv/bin/python bench/bench_startup.py [--rounds 7] [--baseline EXE] [--top 8]``.
"""

from __future__ import annotations

import argparse
import filecmp
import math
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_common import bytecode_note, save_result


def _timed(command: list[str], cwd: Path) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, cwd=cwd, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def _import_times(python: str, module: str) -> dict[str, tuple[int, int]]:
    """(depth, cumulative us) of each module ``python -X importtime`` reports importing
    ``module`` (its nesting depth: 0 for the module itself)."""
    err = subprocess.run([python, '-X', 'importtime', '-c', f'import {module}'], check=True,
                         capture_output=True, text=True).stderr
    times = {}
    for line in err.splitlines():
        found = re.match(r'import time:\s+\d+ \|\s+(\d+) \| ( *)(\S+)', line)
        if found:
            times[found.group(3)] = (len(found.group(2)) // 2, int(found.group(1)))
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=7)
    parser.add_argument('--baseline', help="another install's satphase executable")
    parser.add_argument('--top', type=int, default=8, help='largest imports shown')
    args = parser.parse_args()
    script = Path(sys.executable).with_name('satphase')
    satphase = [str(script)] if script.exists() else [sys.executable, '-m', 'satphase.cli']
    installs = {'this': satphase}
    if args.baseline:
        installs['baseline'] = [args.baseline]
    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        subprocess.run(satphase + ['simulate', 'rigid', '-o', 'one.mcap', '--duration', '0.01',
                                   '--rate', '20', '-q'], check=True, cwd=folder,
                       stdout=subprocess.DEVNULL)
        commands = {'interpreter': [sys.executable, '-c', 'pass']}
        for install, exe in installs.items():
            commands[f'{install} --version'] = exe + ['--version']
            commands[f'{install} replay'] = exe + ['replay', 'one.mcap', '-o', f'{install}.mcap',
                                                   '-q', '--overwrite']
        for _ in range(args.rounds):
            for key, command in commands.items():
                best[key] = min(best.get(key, math.inf), _timed(command, folder))
        same_bytes = (filecmp.cmp(folder / 'this.mcap', folder / 'baseline.mcap',
                                  shallow=False) if args.baseline else None)
    imports: dict[str, int] = {}
    depths: dict[str, int] = {}
    for _ in range(args.rounds):
        for module, (depth, us) in _import_times(sys.executable, 'satphase.replay').items():
            imports[module] = min(imports.get(module, 1 << 62), us)
            depths.setdefault(module, depth)
    floor = best['interpreter']
    print(f'start-up, best of {args.rounds} alternating rounds (whole processes)')
    print(f'  interpreter (python -c pass): {floor:.3f} s; {bytecode_note()}')
    for key, seconds in best.items():
        if key == 'interpreter':
            continue
        line = f'  {key:18s} {seconds:.3f} s  ({seconds / floor:.1f} x the interpreter)'
        install, which = key.split(' ', 1)
        if install == 'baseline':
            ratio = seconds / best['this ' + which]
            line += f', baseline / this {ratio:.2f}'
        print(line)
    if args.baseline:
        print(f'  baseline {args.baseline}: same replay bytes: {same_bytes}')
    total = imports.get('satphase.replay', 0)
    scipy_loaded = any(m == 'scipy' or m.startswith('scipy.') for m in imports)
    print(f'  import satphase.replay: {total / 1e6:.3f} s (importtime, cumulative); '
          f'scipy loaded: {scipy_loaded}')
    top = sorted(((us, m) for m, us in imports.items() if depths[m] in (1, 2)), reverse=True)
    for us, module in top[:args.top]:
        print(f'    {us / 1e6:.3f} s  {"  " * (depths[module] - 1)}{module}')
    result = {'rounds': args.rounds, 'interpreter_s': floor,
              **{key.replace(' --', '_').replace(' ', '_') + '_s': value
                 for key, value in best.items() if key != 'interpreter'},
              'import_replay_s': total / 1e6, 'import_replay_scipy': scipy_loaded,
              'import_replay_top': [[m, us / 1e6] for us, m in top[:args.top]]}
    if args.baseline:
        result.update(baseline=args.baseline, baseline_same_bytes=same_bytes)
    print(f'  written to {save_result("startup", result)}')
    return 1 if scipy_loaded else 0


if __name__ == '__main__':
    sys.exit(main())
