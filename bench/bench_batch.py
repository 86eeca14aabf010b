"""Fleet replay speed-up: ``satphase batch`` on 2 workers against 1, in the same run.

12 bags (by default) of 20,000 samples, of several scenarios, are simulated once; the batch
then replays all of them with ``--force`` on a LocalCluster of 1 worker and of N (default 2),
alternating, ``--repeat`` times each; the best wall time of each is kept (cluster start
included: it is what a user waits for). Reported: the speed-up t(1) / t(N) (the bar on a
2-core machine: >= 1.7), fleet samples/s of each, and the per-core throughput of one replay
in this process (wall and CPU time). The machine's own scaling is measured in the same run:
the same bags replayed by a plain ``multiprocessing`` pool of 1 and of N processes (no
engine): the batch cannot scale better than the cores do. The outputs of the two runs are
checked to be the same bytes. Run on a quiet machine:

    .venv/bin/python bench/bench_batch.py                         # the bar: 12 x 20,000
    .venv/bin/python bench/bench_batch.py --bags 4 --samples 300  # smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from satphase.batch import discover_inputs, plan_jobs, run_batch
from satphase.batch_dask import DaskExecutor
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

RESULTS = Path(__file__).resolve().parent / 'results'
#: Scenarios cycled over the bags (the cheap ones to simulate at length).
SCENARIOS = ('antenna_axis3', 'rigid', 'rotor', 'antenna_axis1')


def _simulate(args: tuple[str, str, float, float]) -> str:
    scenario, path, duration, rate = args
    simulate_bag(scenario, path, duration=duration, rate=rate)
    return path


def make_bags(folder: Path, bags: int, samples: int, rate: float) -> list[Path]:
    """``bags`` bags of ``samples`` samples each: one simulation per scenario, copied."""
    folder.mkdir()
    duration = (samples - 1) / rate
    sources = folder / 'sources'
    sources.mkdir()
    scenarios = SCENARIOS[:min(bags, len(SCENARIOS))]
    todo = [(s, str(sources / f'{s}.mcap'), duration, rate) for s in scenarios]
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        made = list(pool.map(_simulate, todo))
    paths = []
    for i in range(bags):
        path = folder / f'bag{i:02d}_{scenarios[i % len(scenarios)]}.mcap'
        shutil.copyfile(made[i % len(made)], path)
        paths.append(path)
    shutil.rmtree(sources)
    return paths


def _replay(paths: tuple[str, str]) -> None:
    replay_bag(paths[0], paths[1], overwrite=True)


def pool_time(bags: list[Path], outdir: Path, processes: int) -> float:
    """Wall seconds of replaying every bag in a plain pool of ``processes`` (started and
    warmed up first: the cores' scaling alone)."""
    outdir.mkdir(exist_ok=True)
    with ProcessPoolExecutor(max_workers=processes) as pool:
        list(pool.map(_replay, [(str(bags[0]), str(outdir / f'warm{i}.mcap'))
                                for i in range(processes)]))
        start = time.perf_counter()
        list(pool.map(_replay, [(str(b), str(outdir / b.name)) for b in bags]))
        return time.perf_counter() - start


def batch_time(bags: list[Path], outdir: Path, workers: int) -> tuple[float, int]:
    """Wall seconds of one forced batch on a LocalCluster of ``workers``, and samples."""
    jobs = plan_jobs(discover_inputs([str(b) for b in bags]), str(outdir), {}, force=True)
    start = time.perf_counter()
    outcome = run_batch(jobs, str(outdir), DaskExecutor(workers=workers))
    wall = time.perf_counter() - start
    if outcome.failed:
        raise SystemExit(f'batch failed: {outcome.failed[0].name}: {outcome.failed[0].error}')
    return wall, sum(r.samples for r in outcome.records)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--bags', type=int, default=12)
    parser.add_argument('--samples', type=int, default=20_000, help='samples per bag')
    parser.add_argument('--rate', type=float, default=10.0, help='telemetry rate, Hz')
    parser.add_argument('--workers', type=int, default=2, help='compared with 1 worker')
    parser.add_argument('--repeat', type=int, default=1, help='runs of each; best kept')
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix='satphase-bench-batch-'))
    try:
        bags = make_bags(work / 'in', args.bags, args.samples, args.rate)
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        single = replay_bag(bags[0], work / 'single.mcap')
        single_wall = time.perf_counter() - start_wall
        single_cpu = time.process_time() - start_cpu
        times: dict[int, list[float]] = {1: [], args.workers: []}
        pool_times: dict[int, list[float]] = {1: [], args.workers: []}
        samples = 0
        for run in range(args.repeat):
            for workers in (1, args.workers):
                wall, samples = batch_time(bags, work / f'out{workers}', workers)
                times[workers].append(wall)
                pool_times[workers].append(pool_time(bags, work / f'pool{workers}', workers))
        for bag in bags:
            name = bag.name.removesuffix('.mcap')
            one = (work / 'out1' / f'{name}.mcap').read_bytes()
            if (work / f'out{args.workers}' / f'{name}.mcap').read_bytes() != one:
                raise SystemExit(f'{name}: outputs of 1 and {args.workers} workers differ')
    finally:
        shutil.rmtree(work, ignore_errors=True)
    t1, tn = min(times[1]), min(times[args.workers])
    p1, pn = min(pool_times[1]), min(pool_times[args.workers])
    result = {
        'pool_1_process_s': p1, f'pool_{args.workers}_processes_s': pn,
        'machine_scaling': p1 / pn,
        'bags': args.bags, 'samples_per_bag': args.samples, 'rate_hz': args.rate,
        'workers': args.workers, 'cores': os.cpu_count(), 'repeat': args.repeat,
        'wall_1_worker_s': t1, f'wall_{args.workers}_workers_s': tn, 'speedup': t1 / tn,
        'fleet_samples_per_s_1': samples / t1, f'fleet_samples_per_s_{args.workers}':
            samples / tn,
        'single_replay_samples_per_s_wall': single.samples / single_wall,
        'single_replay_samples_per_s_cpu': single.samples / single_cpu,
        # Every run, not only the best: how far the machine's minute moved the figure.
        'runs': {'wall_1_worker_s': times[1],
                 f'wall_{args.workers}_workers_s': times[args.workers],
                 'speedup': [a / b for a, b in zip(times[1], times[args.workers])],
                 'pool_1_process_s': pool_times[1],
                 f'pool_{args.workers}_processes_s': pool_times[args.workers]},
        'machine': f'{platform.machine()} {platform.processor() or ""} '
                   f'python {platform.python_version()}'.strip(),
    }
    print(f'batch benchmark: {args.bags} bags x {args.samples} samples at {args.rate:g} Hz, '
          f'{os.cpu_count()} cores (best of {args.repeat})')
    print(f'  1 worker    {t1:8.2f} s  {samples / t1:10.0f} samples/s')
    print(f'  {args.workers} workers   {tn:8.2f} s  {samples / tn:10.0f} samples/s')
    print(f"  speed-up    {result['speedup']:8.2f}   (bar >= 1.7 for 2 workers on 2 cores)")
    if args.repeat > 1:
        print('  per run     speed-up ' + ', '.join(f'{x:.2f}' for x in result['runs']['speedup'])
              + "; the machine's " + ', '.join(
                  f'{a / b:.2f}' for a, b in zip(pool_times[1], pool_times[args.workers])))
    print(f'  plain pool  {p1:8.2f} s with 1 process, {pn:.2f} s with {args.workers}: the '
          f"machine's own scaling {p1 / pn:.2f}")
    print(f"  one replay  {result['single_replay_samples_per_s_wall']:8.0f} samples/s wall, "
          f"{result['single_replay_samples_per_s_cpu']:.0f} samples/s per CPU second")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / 'batch.json').write_text(json.dumps(result, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
