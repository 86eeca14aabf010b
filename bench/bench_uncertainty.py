"""Cost of the reference uncertainty propagation per sample, against the estimator's own, in
one run (issue 22).

Baselines, each timed in the same run, interleaved (drifts of the machine hit all):

* ``feed_block``: the estimator's compiled bulk path, no substeps (the replay's path);
* ``feed+substeps``: ``AttitudeEstimator.feed(sample, need_substeps=True)`` per sample, what
  the propagator needs as input (the measured-attitude check's path).

Measured: ``UncertaintyPropagator.add`` over the committed substeps of the same run (made
once, outside its timing), per sample, and the ratios. The propagator is the interpreted
reference; issue 22's bar (1.5 times the per-sample cost, compiled) is for its kernel form.

Run: ``.venv/bin/python bench/bench_uncertainty.py [--scenario antenna_axis3] [--rate 10]
[--duration 60] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from bench_common import machine, save_result

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.scenarios import make_scenario
from satphase.core.types import DenseStep
from satphase.core.uncertainty import UncertaintyPropagator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='antenna_axis3')
    parser.add_argument('--rate', type=float, default=10.0, help='telemetry rate, Hz')
    parser.add_argument('--duration', type=float, default=60.0, help='telemetry span, s')
    parser.add_argument('--repeat', type=int, default=3, help='runs; the best is kept')
    args = parser.parse_args()
    scenario = make_scenario(args.scenario)
    params = scenario.estimator_parameters()
    config = EstimatorConfig.from_parameters(params)
    samples = scenario.sample(args.duration, args.rate)
    stamps = np.array([s.stamp_ns for s in samples], np.int64)
    inertia = np.array([s.inertia for s in samples])
    internal = np.array([s.internal_momentum for s in samples])

    def block() -> None:
        estimator = AttitudeEstimator(config)
        estimator.feed_block(stamps, inertia, internal)
        estimator.finish()

    substeps: list[DenseStep] = []

    def feed() -> None:
        estimator = AttitudeEstimator(config)
        substeps.clear()
        for sample in samples:
            substeps.extend(estimator.feed(sample, need_substeps=True).substeps)
        substeps.extend(estimator.finish().substeps)

    def propagate() -> None:
        UncertaintyPropagator(1e-6, 1e-6, 1e-5).add(substeps)

    feed()
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        for name, work in (('feed_block', block), ('feed+substeps', feed),
                           ('propagator', propagate)):
            start = time.perf_counter()
            work()
            elapsed = time.perf_counter() - start
            best[name] = min(best.get(name, elapsed), elapsed)
    per = {name: t * 1e6 / len(samples) for name, t in best.items()}
    report = {
        'scenario': args.scenario, 'samples': len(samples), 'substeps': len(substeps),
        'rate_hz': args.rate, 'duration_s': args.duration, 'us_per_sample': per,
        'ratio_to_feed_block': per['propagator'] / per['feed_block'],
        'ratio_to_feed_with_substeps': per['propagator'] / per['feed+substeps'],
        'machine': machine(),
    }
    print(json.dumps(report, indent=2))
    save_result('uncertainty', report)


if __name__ == '__main__':
    main()
