"""Cost of the measured-attitude check, against the same pipeline without it, in one run.

The baseline: the telemetry pipeline (``satphase.replay.replay_telemetry``) over a simulated
stream, no measured attitude. The same stream with a star tracker at each ``--measured-rate``:
its time / the baseline's. The measurements are the truth (made once, outside the timing).

Run: ``.venv/bin/python bench/bench_measured.py [--rate 20] [--duration 600] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Sequence
from pathlib import Path

from satphase.core.scenarios import DEFAULT_SCENARIO, SIMULATION_EPOCH_NS, make_scenario
from satphase.io.messages import TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_MEASURED_ATTITUDE
from satphase.replay import replay_telemetry

RESULTS = Path(__file__).resolve().parent / 'results'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=20.0, help='telemetry rate, Hz')
    parser.add_argument('--duration', type=float, default=600.0, help='telemetry span, s')
    parser.add_argument('--measured-rate', type=float, action='append',
                        help='star tracker rate, Hz (repeatable; default 4 and 20)')
    parser.add_argument('--repeat', type=int, default=3, help='runs; the best is kept')
    args = parser.parse_args()
    rates = args.measured_rate or [4.0, 20.0]
    scenario = make_scenario(DEFAULT_SCENARIO)
    samples = scenario.sample(args.duration, args.rate, SIMULATION_EPOCH_NS)
    params = scenario.estimator_parameters()
    Half = tuple[str, int, str, Sequence[float]]
    telemetry: list[Half] = []
    for s in samples:
        telemetry.append((TOPIC_INERTIA, s.stamp_ns, 'body', s.inertia))
        telemetry.append((TOPIC_INTERNAL_MOMENTUM, s.stamp_ns, 'body', s.internal_momentum))
    streams: dict[str, list[Half]] = {'none': telemetry}
    for rate in rates:
        count = int(args.duration * rate) + 1
        stamps = [SIMULATION_EPOCH_NS + round(k * 1e9 / rate) for k in range(count)]
        tracker: list[Half] = [(TOPIC_MEASURED_ATTITUDE, t.stamp_ns, 'inertial', t.attitude)
                               for t in scenario.truth(stamps)]
        merged = sorted(telemetry + tracker, key=lambda h: (h[1], h[0] == TOPIC_MEASURED_ATTITUDE))
        streams[f'{rate:g} Hz'] = merged
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        for name, stream in streams.items():    # interleaved: drifts of the machine hit all
            start = time.perf_counter()
            replay_telemetry(stream, params)
            elapsed = time.perf_counter() - start
            best[name] = min(best.get(name, elapsed), elapsed)
    report = {
        'samples': len(samples), 'rate_hz': args.rate, 'duration_s': args.duration,
        'us_per_sample': {name: t * 1e6 / len(samples) for name, t in best.items()},
        'ratio_to_no_measurements': {name: t / best['none'] for name, t in best.items()},
        'python': platform.python_version(), 'machine': platform.machine(),
    }
    print(json.dumps(report, indent=2))
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / 'measured.json').write_text(json.dumps(report, indent=2) + '\n')


if __name__ == '__main__':
    main()
