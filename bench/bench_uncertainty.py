"""Cost of the uncertainty propagation per sample, noise on against noise off, in one run
(issue 22 item 5).

Each timed in the same run, interleaved (drifts of the machine hit all), the best of
``--repeat``, per telemetry sample, compiled kernel:

* ``feed_block``: the estimator's compiled bulk path, no substeps (the replay's path with
  every noise at 0): the baseline of the bar;
* ``feed_block+substeps``: the same with the dense log, what the propagation takes as input;
* ``propagation``: ``UncertaintyPropagator.add`` of that block's dense log at once (the
  rule ``uncertainty_rows``, compiled);
* ``propagation_by_sample``: the same log fed sample by sample (``DenseLog.of_sample``),
  as ``TelemetryPipeline`` feeds it today;
* ``reference``: the Python propagator the rules replaced (``test/uncertainty_reference.py``),
  on the same substeps (``--no-reference`` skips it: about 0.8 ms a sample);
* ``pipeline_off`` / ``pipeline_on``: ``TelemetryPipeline.feed_block`` of the samples and
  ``finish`` (the replay's pipeline, no measured attitudes), every noise at 0 / the five
  levels stated; ``pipeline_off_process`` / ``pipeline_off_base``: noise 0 in a fresh
  process of this tree / of the tree given by ``--base`` (a checkout with its extension
  built, e.g. main before the change), alternately.

Issue 22's bars: noise on at most 1.5 times the per-sample cost of the compiled path without
noise (``ratio_on``: (feed_block+substeps + propagation) / feed_block; and the pipeline's,
``pipeline_ratio``); noise 0 within 5 % of today (``pipeline_off_process`` against
``pipeline_off_base``).

Run: ``.venv/bin/python bench/bench_uncertainty.py [--scenario antenna_axis3] [--rate 10]
[--duration 60] [--repeat 5] [--base /path/to/tree]``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from bench_common import machine, save_result

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.pipeline import TelemetryPipeline
from satphase.core.scenarios import make_scenario
from satphase.core.uncertainty import UncertaintyPropagator

LEVELS = {'inertia_noise': 1e-6, 'internal_momentum_noise': 1e-6,
          'initial_attitude_sigma': 1e-5, 'initial_angular_velocity_sigma': 1e-6}

#: The pipeline with noise 0, timed in another tree (``--base``): its best of ``repeat``.
_BASE_SCRIPT = '''
import sys, time
import numpy as np
from satphase.core.pipeline import TelemetryPipeline
from satphase.core.scenarios import make_scenario
scenario = make_scenario(sys.argv[1])
samples = scenario.sample(float(sys.argv[2]), float(sys.argv[3]))
stamps = np.array([s.stamp_ns for s in samples], np.int64)
inertia = np.array([s.inertia for s in samples])
internal = np.array([s.internal_momentum for s in samples])
best = 1e9
for _ in range(int(sys.argv[4])):
    pipeline = TelemetryPipeline(scenario.estimator_parameters(),
                                 measured_attitude_available=False)
    start = time.process_time()
    pipeline.feed_block(stamps, inertia, internal, 'body')
    pipeline.finish()
    best = min(best, time.process_time() - start)
print(best)
'''


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='antenna_axis3')
    parser.add_argument('--rate', type=float, default=10.0, help='telemetry rate, Hz')
    parser.add_argument('--duration', type=float, default=60.0, help='telemetry span, s')
    parser.add_argument('--repeat', type=int, default=5, help='runs; the best is kept')
    parser.add_argument('--base', type=Path, help='a tree to time the noise-0 pipeline in')
    parser.add_argument('--no-reference', action='store_true')
    args = parser.parse_args()
    scenario = make_scenario(args.scenario)
    params = dict(scenario.estimator_parameters(), kernel='compiled')
    config = EstimatorConfig.from_parameters(params)
    samples = scenario.sample(args.duration, args.rate)
    stamps = np.array([s.stamp_ns for s in samples], np.int64)
    inertia = np.array([s.inertia for s in samples])
    internal = np.array([s.internal_momentum for s in samples])
    levels = (LEVELS['inertia_noise'], LEVELS['internal_momentum_noise'],
              LEVELS['initial_attitude_sigma'], LEVELS['initial_angular_velocity_sigma'])

    def block(substeps: bool) -> Any:
        estimator = AttitudeEstimator(config)
        log = estimator.feed_block(stamps, inertia, internal, need_substeps=substeps).substeps
        estimator.finish()
        return log

    log = block(True)
    steps = list(log)

    def propagate() -> None:
        UncertaintyPropagator(*levels, kernel='compiled').add(log)

    def by_sample() -> None:
        propagator = UncertaintyPropagator(*levels, kernel='compiled')
        for index in sorted(set(log.samples().tolist())):
            propagator.add(log.of_sample(index))

    def pipeline(noise: bool) -> None:
        p = dict(params, **LEVELS) if noise else params
        run = TelemetryPipeline(p, measured_attitude_available=False)
        run.feed_block(stamps, inertia, internal, 'body')
        run.finish()

    works: dict[str, Callable[[], Any]] = {
        'feed_block': lambda: block(False), 'feed_block+substeps': lambda: block(True),
        'propagation': propagate, 'propagation_by_sample': by_sample,
        'pipeline_off': lambda: pipeline(False), 'pipeline_on': lambda: pipeline(True)}
    if not args.no_reference:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
        reference = importlib.import_module('uncertainty_reference').UncertaintyPropagator
        works['reference'] = lambda: reference(*levels).add(steps)
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        for name, work in works.items():
            start = time.process_time()
            work()
            elapsed = time.process_time() - start
            best[name] = min(best.get(name, elapsed), elapsed)
    if args.base is not None:
        # The noise-0 pipeline in a fresh process of each tree, alternately (a process of
        # its own: this one's heap, grown by the runs above, slows its collections).
        here = Path(__file__).resolve().parents[1]
        for _ in range(args.repeat):
            for name, tree in (('pipeline_off_process', here), ('pipeline_off_base', args.base)):
                elapsed = float(subprocess.run(
                    [sys.executable, '-c', _BASE_SCRIPT, args.scenario, str(args.duration),
                     str(args.rate), str(args.repeat)], env=dict(os.environ,
                                                                 PYTHONPATH=str(tree)),
                    cwd=tree, check=True, capture_output=True, text=True).stdout)
                best[name] = min(best.get(name, elapsed), elapsed)
    per = {name: t * 1e6 / len(samples) for name, t in best.items()}
    report: dict[str, Any] = {
        'scenario': args.scenario, 'samples': len(samples), 'substeps': len(log),
        'rate_hz': args.rate, 'duration_s': args.duration, 'us_per_sample': per,
        'ratio_on': (per['feed_block+substeps'] + per['propagation']) / per['feed_block'],
        'ratio_on_by_sample':
            (per['feed_block+substeps'] + per['propagation_by_sample']) / per['feed_block'],
        'pipeline_ratio': per['pipeline_on'] / per['pipeline_off'],
        'bar_on': 1.5,
    }
    if 'reference' in per:
        report['speedup_over_reference'] = per['reference'] / per['propagation']
    if 'pipeline_off_base' in per:
        report['pipeline_off_over_base'] = per['pipeline_off_process'] / per['pipeline_off_base']
        report['bar_off'] = 1.05
    report['machine'] = machine()
    print(json.dumps(report, indent=2))
    save_result('uncertainty', report)


if __name__ == '__main__':
    main()
