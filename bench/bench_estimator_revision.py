"""Estimator cost per substep: this tree against a git revision, alternating runs.

Each run is a fresh interpreter that times ``AttitudeEstimator.run`` (CPU time of the
process, less sensitive to other load than wall time) over the same 10,000-sample scenario
(default: ``antenna_axis3`` at 10 Hz, 1000 s), best of ``--repeat``; the trees alternate
(base, this, base, this, ...) so that a change in machine load hits both. Reported:
microseconds per accepted substep of each tree (median over ``--rounds``, and every round),
and the ratio this / base. The base tree is ``git archive REV`` of this
repository, unpacked in a temporary folder.

Run: ``.venv/bin/python bench/bench_estimator_revision.py [--rev main] [--rounds 7]``
(on a quiet machine: the figures are ratios, but a loaded machine makes them noisy).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

_CHILD = r'''
import json, sys, time
from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.scenarios import make_scenario
name, duration, rate = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
repeat = int(sys.argv[4])
scenario = make_scenario(name)
samples = scenario.sample(duration, rate)
config = EstimatorConfig.from_parameters(scenario.estimator_parameters())
best = float('inf')
for _ in range(repeat):
    estimator = AttitudeEstimator(config)
    start = time.process_time()
    estimator.run(samples)
    best = min(best, time.process_time() - start)
print(json.dumps({'seconds': best, 'substeps': estimator.substeps, 'samples': len(samples)}))
'''


def _run(tree: Path, args: argparse.Namespace) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, '-c', _CHILD, args.scenario, str(args.duration), str(args.rate),
         str(args.repeat)], cwd=tree, env={'PYTHONPATH': str(tree), 'PATH': '/usr/bin:/bin'},
        check=True, capture_output=True, text=True)
    result: dict[str, float] = json.loads(out.stdout)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rev', default='main', help='git revision of the base tree')
    parser.add_argument('--rounds', type=int, default=7)
    parser.add_argument('--repeat', type=int, default=3, help='runs per round (best kept)')
    parser.add_argument('--scenario', default='antenna_axis3')
    parser.add_argument('--duration', type=float, default=999.9)
    parser.add_argument('--rate', type=float, default=10.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / 'base'
        base.mkdir()
        archive = Path(tmp) / 'base.tar'
        subprocess.run(['git', '-C', str(ROOT), 'archive', '-o', str(archive), args.rev],
                       check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(base, filter='data')
        per: dict[str, list[float]] = {'base': [], 'this': []}
        runs: dict[str, dict[str, float]] = {}
        for _ in range(args.rounds):
            for label, tree in (('base', base), ('this', ROOT)):
                runs[label] = _run(tree, args)
                per[label].append(runs[label]['seconds'] / runs[label]['substeps'] * 1e6)
    report = {
        'rev': args.rev, 'scenario': args.scenario, 'samples': runs['this']['samples'],
        'substeps': {k: runs[k]['substeps'] for k in runs},
        'us_per_substep': {k: statistics.median(v) for k, v in per.items()},
        'us_per_substep_runs': per,
    }
    report['ratio'] = report['us_per_substep']['this'] / report['us_per_substep']['base']
    print(json.dumps(report, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
