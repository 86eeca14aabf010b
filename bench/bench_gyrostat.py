"""What the gyrostat's open-arc watchdog costs in the compiled path, against the old rule.

The watchdog's period of a gyrostat is its frozen orbit's (satphase.core.gyrostat),
evaluated at a loop's start and again only once I, L_o or H have moved; the compiled kernel
checks that per sample and hands each re-evaluation to the reference. Measured here, in the
same run, with ``feed_block`` (the replay's path, compiled, no substeps) at 10 Hz:

* ``constant``: the issue's constant gyrostat, I = diag(2, 1, 1.5), L_o = (0, 0.1, 0);
* ``rotor``: the rotor scenario (a spin-up: re-evaluations while it lasts);

each also with ``internal_momentum_zero`` above its |L_o| (``/closed``): the rigid body's
closed-form period per sample, the rule before the change, on the same samples (the same
integration; only the watchdog and its events differ).

Reported: us per sample (best of ``--rounds`` alternating rounds), events, frozen-orbit
evaluations, and the cost per event above the closed form.

Run: ``.venv/bin/python bench/bench_gyrostat.py [--rounds 5] [--duration 3000]``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np

from satphase.core import gyrostat, loops
from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.scenarios import make_scenario
from satphase.core.types import TelemetrySample

RATE = 10.0


def _constant(duration: float) -> tuple[list[TelemetrySample], dict]:
    count = int(duration * RATE) + 1
    samples = [TelemetrySample(10**18 + round(k * 1e9 / RATE), (2.0, 0.0, 0.0, 1.0, 0.0, 1.5),
                               (0.0, 0.1, 0.0)) for k in range(count)]
    params = {'initial_attitude': [0.0, 0.0, 0.0, 1.0], 'initial_angular_velocity': [],
              'angular_momentum': [math.cos(1.1), 0.0, math.sin(1.1)]}
    return samples, params


def _scenario(name: str, duration: float) -> tuple[list[TelemetrySample], dict]:
    scenario = make_scenario(name)
    return scenario.sample(duration, RATE), scenario.estimator_parameters()


def _runner(samples: list[TelemetrySample], params: dict) -> Callable[[], tuple[float, int]]:
    stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
    inertia = np.array([s.inertia for s in samples], dtype=np.float64)
    internal = np.array([s.internal_momentum for s in samples], dtype=np.float64)
    config = EstimatorConfig.from_parameters({**params, 'kernel': 'compiled'})

    def run() -> tuple[float, int]:
        estimator = AttitudeEstimator(config)
        start = time.perf_counter()
        estimator.feed_block(stamps, inertia, internal)
        estimator.finish()
        elapsed = time.perf_counter() - start
        return elapsed, estimator.loops_closed
    return run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=5)
    parser.add_argument('--duration', type=float, default=3000.0)
    args = parser.parse_args()
    constant, rotor = _constant(args.duration), _scenario('rotor', args.duration)
    closed = {'internal_momentum_zero': 1.0}
    cases = {'constant': constant, 'constant/closed': (constant[0], {**constant[1], **closed}),
             'rotor': rotor, 'rotor/closed': (rotor[0], {**rotor[1], **closed})}
    evaluations = {name: 0 for name in cases}
    original = gyrostat.frozen_orbit
    best = {name: math.inf for name in cases}
    loop_counts = {}
    for _ in range(args.rounds):
        for name, (samples, params) in cases.items():
            counter = [0]

            def counted(*a, _counter=counter, **k):  # type: ignore[no-untyped-def]
                _counter[0] += 1
                return original(*a, **k)
            loops.frozen_orbit = counted   # what LoopRecord calls
            seconds, loop_counts[name] = _runner(samples, params)()
            loops.frozen_orbit = original
            evaluations[name] = counter[0]
            best[name] = min(best[name], seconds)
    print(f'feed_block, compiled, {RATE:g} Hz, {args.duration:g} s, best of {args.rounds}')
    print(f"{'case':<16} {'us/sample':>10} {'events':>7} {'orbit evaluations':>18} "
          f"{'us per event above /closed':>27}")
    for name, (samples, _) in cases.items():
        us = best[name] / len(samples) * 1e6
        base = name.split('/')[0] + '/closed'
        extra = '' if name == base else \
            f'{(best[name] - best[base]) * 1e6 / max(loop_counts[name], 1):>27.0f}'
        print(f'{name:<16} {us:>10.2f} {loop_counts[name]:>7} {evaluations[name]:>18} {extra}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
