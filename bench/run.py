"""Run every benchmark (``make bench``): the kernels, the gyrostat watchdog, a loop's closing,
replay vs the I/O floor, simulate with the truth vs replaying its bag, the start-up
(``--version``, a one-sample replay), the progress bar's cost, the report of a long run, the
live graph, then the fleet batch speed-up."""
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    status = 0
    for script in ('bench_kernel.py', 'bench_gyrostat.py', 'bench_loops.py', 'bench_replay.py',
                   'bench_simulate.py', 'bench_startup.py', 'bench_progress.py', 'bench_report.py',
                   'bench_live.py', 'bench_batch.py'):
        path = HERE / script
        if not path.exists():
            print(f'(skipping {script}: not present)')
            continue
        print(f'== {script}', flush=True)
        status |= subprocess.run([sys.executable, str(path)] + sys.argv[1:]).returncode
    return status


if __name__ == '__main__':
    sys.exit(main())
