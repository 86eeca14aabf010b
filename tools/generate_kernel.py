"""Write satphase/core/_rkmk.c, the compiled kernel, from the generated Python steps and
the estimator's rules (satphase/core/rules.py, translated): all of it generated.

    python tools/generate_kernel.py           # (re)write the C source
    python tools/generate_kernel.py --check   # exit 1 if the committed file is stale

The C source is committed (building it needs a C compiler only, not scipy); a test checks
that it equals a fresh generation, so it cannot drift from satphase/core/integrator.py.
"""
import sys

from generated_file import main

from satphase.core.codegen import KERNEL_SOURCE
from satphase.core.kernel import generated_kernel_source

if __name__ == '__main__':
    sys.exit(main(KERNEL_SOURCE, generated_kernel_source, 'python tools/generate_kernel.py',
                  __doc__.splitlines()[0]))
