"""Run every benchmark (``make bench``): replay vs the I/O floor, the live graph, then the
fleet batch speed-up."""
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    status = 0
    for script in ('bench_replay.py', 'bench_live.py', 'bench_batch.py'):
        path = HERE / script
        if not path.exists():
            print(f'(skipping {script}: not present)')
            continue
        print(f'== {script}', flush=True)
        status |= subprocess.run([sys.executable, str(path)] + sys.argv[1:]).returncode
    return status


if __name__ == '__main__':
    sys.exit(main())
