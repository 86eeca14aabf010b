"""Time of ``satphase report`` on a long run (70,000 samples by default), against reading it.

Simulates ``--samples`` samples of the default scenario, replays them (the report of a replay
output reads the recorded outputs, as for any recorded run), then times, in this process and
interleaved: reading every message of that bag once (the floor: what any report must do)
and :func:`satphase.html_report.write_report` of it (read, decode, decimate, draw six
figures, write the HTML). matplotlib is imported before the timing (a fresh process pays
~0.7 s more, reported apart). Reported: seconds of each (and the report's CPU time, which a
loaded machine does not inflate), their ratio; the bar: the report under 10 s.

Run: ``make bench`` (or ``.venv/bin/python bench/bench_report.py [--samples N]``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from bench_common import save_result

from satphase.core.scenarios import DEFAULT_SCENARIO
from satphase.io.reader import open_bag
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

#: The bar: a 70,000-sample run's report, seconds.
BAR_S = 10.0


def _read_all(path: Path) -> float:
    start = time.perf_counter()
    with open_bag(path) as reader:
        for _message in reader.raw_messages():
            pass
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=70_000)
    parser.add_argument('--rate', type=float, default=20.0, help='telemetry rate, Hz')
    parser.add_argument('--repeat', type=int, default=2, help='runs of each; best kept')
    args = parser.parse_args()
    start = time.perf_counter()
    import matplotlib  # noqa: F401  (the import, timed apart)

    import satphase.figures  # noqa: F401
    from satphase.html_report import write_report
    import_s = time.perf_counter() - start
    work = Path(tempfile.mkdtemp(prefix='satphase-bench-report-'))
    floors, reports, cpus = [], [], []
    try:
        bag, replayed = work / 'in.mcap', work / 'replayed.mcap'
        duration = (args.samples - 1) / args.rate
        simulate_bag(DEFAULT_SCENARIO, bag, duration=duration, rate=args.rate)
        result = replay_bag(bag, replayed)
        for run in range(args.repeat):
            floors.append(_read_all(replayed))
            start, cpu = time.perf_counter(), time.process_time()
            report = write_report(replayed, work / 'report.html', overwrite=True,
                                  png_dir=work / 'png')
            reports.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
        html_bytes = (work / 'report.html').stat().st_size
    finally:
        shutil.rmtree(work, ignore_errors=True)
    floor_s, report_s = min(floors), min(reports)
    out = {
        'scenario': DEFAULT_SCENARIO, 'samples': result.samples, 'loops': report.loops,
        'read_all_s': floor_s, 'report_s': report_s, 'report_cpu_s': min(cpus),
        'ratio_report_to_read': report_s / floor_s,
        'matplotlib_import_s': import_s, 'html_bytes': html_bytes, 'bar_s': BAR_S,
    }
    print(f'report benchmark: {result.samples} samples, {report.loops} loops '
          f'({DEFAULT_SCENARIO}, {args.rate:g} Hz), best of {args.repeat}')
    print(f'  read every message (floor)  {floor_s:8.3f} s')
    print(f'  satphase report             {report_s:8.3f} s   (bar < {BAR_S:g} s; '
          f'+{import_s:.2f} s matplotlib import in a fresh process)')
    print(f'  satphase report, CPU time   {min(cpus):8.3f} s   (the wall time on a loaded machine '
          'is longer)')
    print(f'  ratio report/read           {report_s / floor_s:8.2f}')
    print(f'  HTML                        {html_bytes / 1e6:8.2f} MB')
    save_result('report', out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
