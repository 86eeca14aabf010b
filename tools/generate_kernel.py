"""Write satphase/core/_rkmk.c, the compiled kernel, from the generated Python steps and
the constants of the compiled estimator (its hand-written part: satphase/core/_fastpath.h).

    python tools/generate_kernel.py           # (re)write the C source
    python tools/generate_kernel.py --check   # exit 1 if the committed file is stale

The C source is committed (building it needs a C compiler only, not scipy); a test checks
that it equals a fresh generation, so it cannot drift from satphase/core/integrator.py.
"""
import argparse
import sys
from pathlib import Path

from satphase.core.codegen import KERNEL_SOURCE
from satphase.core.kernel import generated_kernel_source

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='only check that the committed file is up to date')
    args = parser.parse_args()
    path = ROOT / KERNEL_SOURCE
    fresh = generated_kernel_source()
    if args.check:
        current = path.read_text(encoding='utf-8') if path.exists() else ''
        if current != fresh:
            print(f'{KERNEL_SOURCE} is stale: run python tools/generate_kernel.py',
                  file=sys.stderr)
            return 1
        print(f'{KERNEL_SOURCE} is up to date')
        return 0
    path.write_text(fresh, encoding='utf-8')
    print(f'wrote {KERNEL_SOURCE} ({len(fresh)} bytes)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
