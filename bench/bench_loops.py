"""What closing a loop costs, per loop: this tree against a baseline tree, in the same run.

Each event of Pi (a closed loop or an open arc) is handed back by the compiled rules to
Python, which makes the event (``LoopRecord.close`` and its ``LoopEvent``) and the next
loop's record (``AttitudeEstimator._close_loop``). Measured in a fresh interpreter per tree
and round, the trees alternating (base, this, base, this, ...) so that a change in the
machine's load hits both, on scenarios that close many loops (the body spun 10 times
faster than the scenario's default: a loop every 1 to 3 s; 10 Hz):

1. **Per call** (the least disturbed figure): the arguments of every ``_close_loop`` call of
   a run are captured, then each is timed again in a tight loop, as a whole and in parts:
   ``close`` (``LoopRecord.close``, its event included), ``event`` (``LoopEvent(...)`` alone,
   with the same fields: the event's own construction), ``record`` (the next loop's
   ``LoopRecord``); ``rest`` is the whole less ``close`` and ``record``, and ``outside``
   the whole less ``event``: what the issue's bar (a few us) is about.
2. **Per loop, end to end**: ``feed_block`` of the whole run (the replay's path, compiled,
   no substeps), against the same run with the loop record off (after the first sample: the
   same integration of R and Pi, no loop sums, return tests or events). ``python``: the
   time outside the compiled ``rules.feed`` calls, less the same in the run without loops,
   per event: what each hand-back to Python costs, of which ``python_step`` in
   ``AttitudeEstimator._python_step`` (``_close_loop`` in it) and ``drive`` the rest (the
   sample's record in ``_drive``, re-entering the rules). ``marginal``: the whole
   difference per event, the compiled rules' loop work per substep and per sample (sums,
   return tests, the watchdog's period) included. ``run_us_per_sample`` and
   ``bare_us_per_sample``: the two runs.

Times are the process's CPU time (``time.process_time``: the time other processes take the
cores is not counted; their effect on the caches is). Reported: us per loop, the median
over ``--rounds`` of the best of ``--repeat`` passes (every round in the JSON), for each
tree, and the ratio this / base. Without ``--base`` this tree alone is measured.

3. ``--instructions``: the per-call parts of the ``rigid`` case (120 s: 44 loops) counted
   in machine instructions by valgrind's callgrind instead (a figure the machine's load does
   not move): each part's pass is one ``operator.call`` (its C function the toggle and the
   dump point), in a process that made the pass once already; and ``marginal``: the
   ``feed_block`` run less the run without the loop record, per event, counted the same
   way. Needs ``valgrind``.

Run: ``.venv/bin/python bench/bench_loops.py --base /work/wt-loops-base [--rounds 5]``
(``--base``: a checkout with its own ``make setup``, e.g. ``git worktree add DIR main``;
``--quick``: a smoke run). Results: ``bench/results/loops.json``.
"""

from __future__ import annotations

import argparse
import gc
import inspect
import json
import statistics
import subprocess
import time
from array import array
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: (scenario, its initial omega scaled by SPIN): rigid (the closed-form period), a
#: deforming body (closure gaps), a gyrostat (the frozen orbit's period).
CASES = ('rigid', 'antenna_axis3', 'rotor')
SPIN = 10.0
RATE = 10.0
PARTS = ('whole', 'close', 'event', 'record', 'rest', 'outside')
#: Issue 21's bar: no per-loop cost above "a few microseconds" outside the event's own
#: construction, taken as this many us.
BAR_US = 5.0


def _case(name: str, duration: float) -> tuple[Any, Any, Any, Any]:
    import numpy as np

    from satphase.core.config import EstimatorConfig
    from satphase.core.scenarios import make_scenario
    omega = make_scenario(name).settings['initial_angular_velocity']
    scenario = make_scenario(name, {'initial_angular_velocity': [SPIN * w for w in omega]})
    samples = scenario.sample(duration, RATE)
    config = EstimatorConfig.from_parameters({**scenario.estimator_parameters(),
                                              'kernel': 'compiled'})
    return (config, np.array([s.stamp_ns for s in samples], dtype=np.int64),
            np.array([s.inertia for s in samples], dtype=np.float64),
            np.array([s.internal_momentum for s in samples], dtype=np.float64))


def _copy(values: Any) -> Any:
    return array(values.typecode, values) if isinstance(values, array) else list(values)


def _end_to_end(config: Any, stamps: Any, inertia: Any, internal: Any, loops: bool
                ) -> tuple[float, float, float, int]:
    """(seconds, of which inside the compiled rules.feed, of which in _python_step, events)
    of ``feed_block`` of all but the first two samples (fed first), with the loop record
    on, or off (``loops`` False: rules.N_HAS_LOOP cleared after the first sample; the same
    integration of R and Pi, without the loop's sums, its return test, its events)."""
    from satphase.core import rules
    from satphase.core.estimator import AttitudeEstimator
    estimator = AttitudeEstimator(config)
    estimator.feed_block(stamps[:2], inertia[:2], internal[:2])
    if not loops:
        estimator._n[rules.N_HAS_LOOP] = 0
    clock = time.process_time
    inner = [0.0, 0.0]

    def timed(index: int, call: Any) -> Any:
        def run(*args: Any) -> Any:
            start = clock()
            try:
                return call(*args)
            finally:
                inner[index] += clock() - start
        return run
    estimator._feed_rule = timed(0, estimator._feed_rule)   # type: ignore[method-assign]
    estimator._python_step = timed(1, estimator._python_step)   # type: ignore[method-assign]
    rest = stamps[2:], inertia[2:], internal[2:]
    gc.collect()
    start = clock()
    estimator.feed_block(*rest)
    estimator.finish()
    return clock() - start, inner[0], inner[1], estimator.loops_closed


def _captured(config: Any, stamps: Any, inertia: Any, internal: Any) -> tuple[Any, list[Any]]:
    """An estimator and the arguments of every _close_loop call of a run (copies)."""
    from satphase.core.estimator import AttitudeEstimator
    estimator = AttitudeEstimator(config)
    calls: list[Any] = []
    close_loop = estimator._close_loop

    def capture(loop: Any, n: Any, e: Any, entry: Any, kind: str) -> Any:
        calls.append((loop.copy(), _copy(n), _copy(e), entry, kind))
        return close_loop(loop, n, e, entry, kind)
    estimator._close_loop = capture   # type: ignore[method-assign]
    estimator.feed_block(stamps, inertia, internal)
    estimator.finish()
    del estimator._close_loop
    return estimator, calls


def _per_call(estimator: Any, calls: list[Any], repeat: int) -> dict[str, float]:
    """us per call of each part, the least over ``repeat`` passes over ``calls``."""
    parts = _parts(estimator, calls)
    clock = time.process_time
    best = {name: float('inf') for name in parts}
    for _ in range(repeat):
        gc.collect()
        for name, run in parts.items():
            start = clock()
            run()
            best[name] = min(best[name], clock() - start)
    us = {name: seconds / len(calls) * 1e6 for name, seconds in best.items()}
    us['rest'] = us['whole'] - us['close'] - us['record']
    us['outside'] = us['whole'] - us['event']
    return us


def _parts(estimator: Any, calls: list[Any]) -> dict[str, Any]:
    """name -> a pass of that part over ``calls`` (as _per_call times them)."""
    from satphase.core import rules
    from satphase.core.loops import LoopRecord
    from satphase.core.types import LoopEvent
    zero = estimator.config.internal_momentum_zero
    form = (estimator._rules,) if 'form' in inspect.signature(LoopRecord.close).parameters \
        else ()
    measured = ('theta_measured', 'phase_residual', 'phase_noise_gain')
    close_args: list[tuple[Any, tuple[Any, ...]]] = []
    record_args: list[tuple[Any, ...]] = []
    event_kwargs: list[dict[str, Any]] = []
    for loop, n, e, entry, kind in calls:
        st = list(e[:rules.E_N])
        attitude = tuple(st[rules.S_ATTITUDE:rules.S_ATTITUDE + 4])
        momentum = tuple(st[rules.S_MOMENTUM:rules.S_MOMENTUM + 3])
        args = (attitude, momentum, tuple(st[rules.E_SPATIAL:rules.E_SPATIAL + 3]),
                st[rules.S_TIME], int(n[rules.N_ORIGIN]), zero, st[rules.S_ENERGY], entry, kind,
                *form)
        close_args.append((loop, args))
        closed = loop.close(*args)
        event_kwargs.append({k: getattr(closed, k) for k in LoopEvent.__dataclass_fields__
                             if k not in measured})
        record_args.append((loop.index + 1, st[rules.S_TIME], closed.end_ns, attitude, momentum,
                            st[rules.E_NORM], st[rules.S_ENERGY], entry, loop.speed,
                            loop.bound_rate, zero, loop))
    close_loop = estimator._close_loop

    def whole() -> None:
        for call in calls:
            close_loop(*call)

    def close() -> None:
        for loop, args in close_args:
            loop.close(*args)

    def event() -> None:
        for kwargs in event_kwargs:
            LoopEvent(**kwargs)

    def record() -> None:
        for args in record_args:
            LoopRecord(*args)
    return {'whole': whole, 'close': close, 'event': event, 'record': record}


#: The C function callgrind collects in and dumps after (each part's pass is one call).
_TOGGLE = '_operator_call'


def instruction_child() -> dict[str, Any]:
    """The parts' passes, each made once then once through operator.call (counted)."""
    import operator
    config, stamps, inertia, internal = _case('rigid', 120.0)
    estimator, calls = _captured(config, stamps, inertia, internal)
    parts = _parts(estimator, calls)

    def fed(loops: bool) -> Any:
        """feed_block of the run but its first two samples, the loop record on or off."""
        from satphase.core import rules
        from satphase.core.estimator import AttitudeEstimator
        fresh = AttitudeEstimator(config)
        fresh.feed_block(stamps[:2], inertia[:2], internal[:2])
        if not loops:
            fresh._n[rules.N_HAS_LOOP] = 0
        return lambda: fresh.feed_block(stamps[2:], inertia[2:], internal[2:])
    for run in (*parts.values(), fed(True), fed(False)):
        run()
    runs = {**parts, 'run': fed(True), 'bare': fed(False)}
    gc.collect()
    for run in runs.values():
        operator.call(run)
    return {'calls': len(calls), 'parts': list(runs)}


def _instructions(python: Path, tree: Path) -> dict[str, float]:
    """Instructions per call of each part, for the tree (callgrind)."""
    import re
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'callgrind.out'
        done = subprocess.run(
            ['valgrind', '--tool=callgrind', '--trace-children=yes', '--collect-atstart=no',
             f'--toggle-collect={_TOGGLE}', f'--dump-after={_TOGGLE}',
             f'--callgrind-out-file={out}', str(python), str(Path(__file__).resolve()),
             '--instruction-child'], cwd=tree,
            env={'PYTHONPATH': str(tree), 'PATH': '/usr/bin:/bin', 'PYTHONHASHSEED': '0'},
            check=True, capture_output=True, text=True)
        info = json.loads(done.stdout.strip().splitlines()[-1])
        dumps = sorted(Path(tmp).glob('callgrind.out*'),
                       key=lambda p: int(p.name.rsplit('.', 1)[-1]) if
                       p.name.rsplit('.', 1)[-1].isdigit() else 0)
        totals = []
        for dump in dumps:
            match = re.search(r'^(?:summary|totals): (\d+)', dump.read_text(), re.MULTILINE)
            if match is not None and int(match.group(1)) > 0:
                totals.append(int(match.group(1)))
    parts = info['parts']
    if len(totals) != len(parts):
        raise RuntimeError(f'callgrind: {len(totals)} dumps for {len(parts)} parts')
    per = {name: total / info['calls'] for name, total in zip(parts, totals)}
    per['rest'] = per['whole'] - per['close'] - per['record']
    per['outside'] = per['whole'] - per['event']
    per['marginal'] = per.pop('run') - per.pop('bare')
    return per


def child(duration: float, repeat: int) -> dict[str, Any]:
    """The figures of the tree this interpreter imports satphase from."""
    from satphase.core.estimator import AttitudeEstimator
    assert AttitudeEstimator(_case('rigid', 1.0)[0]).kernel == 'compiled'
    result: dict[str, Any] = {}
    for name in CASES:
        config, stamps, inertia, internal = _case(name, duration)
        estimator, calls = _captured(config, stamps, inertia, internal)
        figures: dict[str, Any] = _per_call(estimator, calls, repeat)
        with_loops = [_end_to_end(config, stamps, inertia, internal, True)
                      for _ in range(repeat)]
        without = [_end_to_end(config, stamps, inertia, internal, False)
                   for _ in range(repeat)]
        seconds, kernel, steps, events = min(with_loops)
        bare, bare_kernel, _, none = min(without)
        assert none == 0 and events == len(calls), (none, events, len(calls))
        python = (seconds - kernel) - (bare - bare_kernel)
        figures.update(events=events, samples=len(stamps),
                       run_us_per_sample=seconds / len(stamps) * 1e6,
                       bare_us_per_sample=bare / len(stamps) * 1e6,
                       marginal=(seconds - bare) / events * 1e6,
                       python=python / events * 1e6, python_step=steps / events * 1e6,
                       drive=(python - steps) / events * 1e6)
        result[name] = figures
    return result


def _run(python: Path, tree: Path, duration: float, repeat: int) -> dict[str, Any]:
    out = subprocess.run(
        [str(python), str(Path(__file__).resolve()), '--child', '--duration', str(duration),
         '--repeat', str(repeat)], cwd=tree,
        env={'PYTHONPATH': str(tree), 'PATH': '/usr/bin:/bin'},
        check=True, capture_output=True, text=True)
    result: dict[str, Any] = json.loads(out.stdout)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--base', type=Path, default=None,
                        help='a baseline checkout with its own .venv (make setup)')
    parser.add_argument('--rounds', type=int, default=5, help='alternating rounds')
    parser.add_argument('--repeat', type=int, default=5, help='passes per round (best kept)')
    parser.add_argument('--duration', type=float, default=1200.0, help='s of telemetry')
    parser.add_argument('--quick', action='store_true', help='a smoke run')
    parser.add_argument('--instructions', action='store_true',
                        help='the per-call parts in instructions (valgrind callgrind)')
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--instruction-child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.instruction_child:
        print(json.dumps(instruction_child()))
        return 0
    if args.quick:
        args.rounds, args.repeat, args.duration = 1, 2, 120.0
    if args.child:
        print(json.dumps(child(args.duration, args.repeat)))
        return 0
    trees = {'this': ROOT}
    if args.base is not None:
        trees = {'base': args.base.resolve(), **trees}
    if args.instructions:
        counts = {label: _instructions(tree / '.venv' / 'bin' / 'python', tree)
                  for label, tree in trees.items()}
        print('loop closing, rigid case (120 s, 10 Hz, spin x10), instructions per loop '
              '(callgrind)')
        print(f"{'':<10}" + ''.join(f'{label:>12}' for label in trees) +
              ('  this/base' if 'base' in trees else ''))
        for key in (*PARTS, 'marginal'):
            row = f'{key:<10}' + ''.join(f'{counts[label][key]:>12.0f}' for label in trees)
            if 'base' in trees:
                row += f'{counts["this"][key] / counts["base"][key]:>11.2f}'
            print(row)
        from bench_common import save_result
        print(f"(written to {save_result('loops_instructions', {'counts': counts})})")
        return 0
    rounds: dict[str, list[dict[str, Any]]] = {label: [] for label in trees}
    for _ in range(args.rounds):
        for label, tree in trees.items():
            rounds[label].append(_run(tree / '.venv' / 'bin' / 'python', tree,
                                      args.duration, args.repeat))
    median: dict[str, dict[str, dict[str, float]]] = {
        label: {case: {key: statistics.median(r[case][key] for r in runs)
                       for key in runs[0][case]} for case in CASES}
        for label, runs in rounds.items()}
    print(f'loop closing, us per loop, median of {args.rounds} alternating rounds '
          f'(best of {args.repeat} passes each); {RATE:g} Hz, {args.duration:g} s, '
          f'spin x{SPIN:g}')
    keys = (*PARTS, 'python', 'python_step', 'drive', 'marginal', 'run_us_per_sample',
            'bare_us_per_sample')
    for case in CASES:
        events = int(median['this'][case]['events'])
        print(f'\n{case} ({events} events, {int(median["this"][case]["samples"])} samples)')
        print(f"{'':<22}" + ''.join(f'{label:>10}' for label in trees) +
              ('  this/base' if 'base' in trees else ''))
        for key in keys:
            row = f'{key:<22}' + ''.join(f'{median[label][case][key]:>10.2f}'
                                         for label in trees)
            if 'base' in trees:
                row += f'{median["this"][case][key] / median["base"][case][key]:>11.2f}'
            print(row)
    print(f'\nbar: at most {BAR_US:g} us per loop outside the event\'s construction')
    for case in CASES:
        for key, what in (('outside', '_close_loop'),
                          ('python', 'the hand-back to Python')):
            event = median['this'][case]['event'] if key == 'python' else 0.0
            value = median['this'][case][key] - event
            print(f"  {case:<14} {what + ', less the event':<42} {value:>8.2f} us  "
                  f"{'PASS' if value <= BAR_US else 'FAIL'}")
    from bench_common import save_result
    path = save_result('loops', {'trees': {k: str(v) for k, v in trees.items()},
                                 'rounds': rounds, 'median': median,
                                 'duration': args.duration, 'rate': RATE, 'spin': SPIN})
    print(f'\n(written to {path})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
