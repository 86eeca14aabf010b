"""The compiled kernel against the Python kernel, measured in the same run.

1. Per step: one RKMK step of each tableau, compiled vs Python (the reference), on the
   same inputs; reported in us per step and as the ratio python / compiled.
2. Per sample: the whole estimator (no I/O) over the same samples with ``kernel=python``
   and ``kernel=compiled``, at 10 Hz and 50 Hz, fed three ways: ``feed_block`` on arrays
   (what the replay uses), ``feed()`` per sample without substeps (the live node) and
   ``feed()`` with substeps (the reference path); reported in us per sample and against the
   issue's bar (3 us per sample).

The two are run in alternating rounds and the best round of each is kept (the least
disturbed by other load). The results are also checked to be bit-identical.

Run on a quiet machine: ``.venv/bin/python bench/bench_kernel.py`` (``--quick`` for a
smoke run; ``--json`` for the figures as JSON). Results: ``bench/results/kernel.json``.

3. ``--instructions``: the compiled ``feed_block``'s machine instructions per sample at
   10 Hz and 50 Hz, counted by valgrind's callgrind (a figure the machine's load does not
   change, unlike the times): exactly the timed call (Python and C) in a warm process,
   collected from its entry to its return (it is made through ``operator.call``, whose C
   function is the toggle). Slow (a minute a rate under valgrind); needs ``valgrind`` on
   the PATH. Run it with PYTHONPATH set to each tree to compare two trees.
"""

from __future__ import annotations

import argparse
import gc
import json
import operator
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.integrator import PYTHON_STEPS, TABLEAUS
from satphase.core.kernel import compiled_unavailable, step_functions
from satphase.core.scenarios import DEFAULT_SCENARIO, make_scenario

RESULTS = Path(__file__).resolve().parent / 'results'
#: The issue's bar for the estimator, us per sample.
BAR_US = 3.0


def _best_of_rounds(runs: dict[str, Callable[[], float]], rounds: int) -> dict[str, float]:
    """name -> the least seconds over ``rounds`` alternating rounds."""
    best = {name: float('inf') for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            best[name] = min(best[name], run())
    return best


def step_figures(calls: int, rounds: int) -> dict[str, Any]:
    compiled = step_functions('compiled')
    out: dict[str, Any] = {}
    for name, tableau in TABLEAUS.items():
        row = [0.5, 0.01, -0.02, 0.4, 0.015, 0.3, 0.001, -0.002, 0.003]
        fields = [list(row) for _ in range(tableau.stages + 1)]
        args = (0.1, 0.3, -0.2, 1.1, fields, 1.1566, 0.2, -0.1, 0.97)
        assert compiled[name](*args) == PYTHON_STEPS[name](*args)

        def timer(step: Callable[..., Any]) -> Callable[[], float]:
            def run() -> float:
                start = time.perf_counter()
                for _ in range(calls):
                    step(*args)
                return time.perf_counter() - start
            return run

        best = _best_of_rounds({'python': timer(PYTHON_STEPS[name]),
                                'compiled': timer(compiled[name])}, rounds)
        out[name] = {'python_us': best['python'] / calls * 1e6,
                     'compiled_us': best['compiled'] / calls * 1e6,
                     'ratio': best['python'] / best['compiled']}
    return out


def estimator_figures(duration: float, rates: tuple[float, ...], rounds: int
                      ) -> dict[str, Any]:
    """us per sample of the whole estimator (no I/O) for each kernel and way of feeding:
    ``block`` (feed_block on arrays: what the replay uses), ``feed`` (feed() per sample
    without substeps: the live node's path) and ``feed_dense`` (feed() with substeps, the
    reference path of either kernel: the cost before the compiled estimator)."""
    scenario = make_scenario(DEFAULT_SCENARIO)
    out: dict[str, Any] = {}
    for rate in rates:
        samples = scenario.sample(duration, rate)
        stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
        inertia = np.array([s.inertia for s in samples], dtype=np.float64)
        internal = np.array([s.internal_momentum for s in samples], dtype=np.float64)
        results: dict[str, Any] = {}

        def timer(kernel: str, mode: str) -> Callable[[], float]:
            parameters = dict(scenario.estimator_parameters(), kernel=kernel)

            def run() -> float:
                estimator = AttitudeEstimator(EstimatorConfig.from_parameters(parameters))
                if mode == 'block':
                    start = time.perf_counter()
                    block = estimator.feed_block(stamps, inertia, internal)
                    elapsed = time.perf_counter() - start
                    states = block.states()     # for the comparison, not timed
                else:
                    dense = mode == 'feed_dense'
                    start = time.perf_counter()
                    states = [state for sample in samples
                              for state in estimator.feed(sample, dense).states]
                    elapsed = time.perf_counter() - start
                results[f'{kernel} {mode}'] = states
                return elapsed
            return run

        runs = {f'{kernel} {mode}': timer(kernel, mode) for kernel in ('python', 'compiled')
                for mode in ('block', 'feed', 'feed_dense')}
        best = _best_of_rounds(runs, rounds)
        reference = results['python feed_dense']
        assert all(states == reference for states in results.values()), \
            'the kernels or the ways of feeding disagree'
        figures: dict[str, Any] = {'samples': len(samples)}
        for name, seconds in best.items():
            us = seconds / len(samples) * 1e6
            figures[name.replace(' ', '_') + '_us'] = us
            figures[name.replace(' ', '_') + '_over_bar'] = us / BAR_US
        figures['ratio_python_over_compiled_block'] = \
            best['python feed_dense'] / best['compiled block']
        out[f'{rate:g} Hz'] = figures
    return out


def _block_inputs(rate: float, duration: float) -> tuple[Any, ...]:
    """(parameters of the compiled kernel, stamps, inertia, internal) of the default
    scenario sampled at ``rate`` Hz for ``duration`` s."""
    scenario = make_scenario(DEFAULT_SCENARIO)
    samples = scenario.sample(duration, rate)
    return (dict(scenario.estimator_parameters(), kernel='compiled'),
            np.array([s.stamp_ns for s in samples], dtype=np.int64),
            np.array([s.inertia for s in samples], dtype=np.float64),
            np.array([s.internal_momentum for s in samples], dtype=np.float64))


#: The C function callgrind collects in (the timed call is made through operator.call).
_TOGGLE = '_operator_call'


def _instruction_child(rate: float, duration: float) -> int:
    """The run callgrind counts: the timed call of the ``block`` figure, in a process that
    has made it once already (as the timed rounds after the first: no first-call costs of
    the interpreter, lazy imports or caches), after a garbage collection."""
    parameters, stamps, inertia, internal = _block_inputs(rate, duration)
    config = EstimatorConfig.from_parameters(parameters)
    AttitudeEstimator(config).feed_block(stamps, inertia, internal)
    estimator = AttitudeEstimator(config)
    gc.collect()
    operator.call(estimator.feed_block, stamps, inertia, internal)
    return 0


def _callgrind_instructions(rate: float, duration: float) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, 'callgrind.out')
        # --trace-children: a virtual environment's python may re-execute itself.
        subprocess.run(['valgrind', '--tool=callgrind', '--trace-children=yes',
                        '--collect-atstart=no', f'--toggle-collect={_TOGGLE}',
                        f'--callgrind-out-file={out}', sys.executable, __file__,
                        '--instruction-child', f'{rate:g}', f'{duration:g}'],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       env={**os.environ, 'PYTHONHASHSEED': '0'})
        match = re.search(r'^(?:summary|totals): (\d+)', Path(out).read_text(), re.MULTILINE)
    if match is None or int(match.group(1)) == 0:
        raise RuntimeError(f'callgrind collected nothing (no symbol {_TOGGLE} in '
                           f'{sys.executable}?)')
    return int(match.group(1))


def instruction_figures(duration: float, rates: tuple[float, ...]) -> dict[str, Any]:
    """Instructions per sample of the compiled feed_block (callgrind, see the docstring)."""
    out: dict[str, Any] = {}
    for rate in rates:
        samples = len(_block_inputs(rate, duration)[1])
        out[f'{rate:g} Hz'] = {'samples': samples, 'instructions_per_sample':
                               _callgrind_instructions(rate, duration) / samples}
    return out


def main() -> int:
    if sys.argv[1:2] == ['--instruction-child']:
        return _instruction_child(float(sys.argv[2]), float(sys.argv[3]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='a smoke run (seconds)')
    parser.add_argument('--rounds', type=int, default=5, help='alternating rounds')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--duration', type=float, default=None,
                        help='seconds of telemetry per rate (default 600, --quick 20)')
    parser.add_argument('--instructions', action='store_true',
                        help='only the instructions per sample of feed_block (callgrind)')
    args, _unknown = parser.parse_known_args()   # bench/run.py passes every script's options
    why = compiled_unavailable()
    if why is not None:
        print(f'bench_kernel: no compiled kernel ({why}): nothing to compare',
              file=sys.stderr)
        return 1
    if args.instructions:
        if shutil.which('valgrind') is None:
            print('bench_kernel: --instructions needs valgrind', file=sys.stderr)
            return 1
        counts = instruction_figures(args.duration or (20.0 if args.quick else 600.0),
                                     (10.0, 50.0))
        if args.json:
            print(json.dumps(counts, indent=2))
            return 0
        print('compiled feed_block, instructions per sample (callgrind; '
              f'{DEFAULT_SCENARIO}, no I/O):')
        for rate, f in counts.items():
            print(f"  {rate} ({f['samples']} samples): {f['instructions_per_sample']:9.0f}")
        return 0
    rounds = 1 if args.quick else args.rounds
    figures: dict[str, Any] = {
        'step': step_figures(200 if args.quick else 20000, rounds),
        'estimator': estimator_figures(args.duration or (20.0 if args.quick else 600.0),
                                       (10.0, 50.0), rounds),
    }
    figures['machine'] = f'{platform.machine()} python {platform.python_version()}'
    figures['quick'] = args.quick
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / 'kernel.json').write_text(json.dumps(figures, indent=2) + '\n')
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    print('per RKMK step (same inputs, best of alternating rounds):')
    for name, f in figures['step'].items():
        print(f"  {name:7s} python {f['python_us']:8.2f} us  compiled {f['compiled_us']:7.2f} us"
              f"  ratio {f['ratio']:6.1f}")
    print(f'estimator per sample ({DEFAULT_SCENARIO}, no I/O; bar {BAR_US:g} us; block: '
          'feed_block, feed: feed() without substeps, feed_dense: feed() with them):')
    for rate, f in figures['estimator'].items():
        print(f"  {rate} ({f['samples']} samples)")
        for kernel in ('compiled', 'python'):
            cells = [(mode, f[f'{kernel}_{mode}_us'], f[f'{kernel}_{mode}_over_bar'])
                     for mode in ('block', 'feed', 'feed_dense')]
            print(f'    {kernel:8s}' + ''.join(
                f'  {mode} {us:8.2f} us ({bar:6.2f} x bar)' for mode, us, bar in cells))
        print(f"    python feed_dense / compiled block: "
              f"{f['ratio_python_over_compiled_block']:.1f}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
