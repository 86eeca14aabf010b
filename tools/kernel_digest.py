"""SHA-256 digests of the estimator's outputs on the kernel identity matrix, to compare two
checkouts (e.g. main before and after a change of the rules or the kernel):

    OLD/.venv/bin/python tools/kernel_digest.py OLD/test > old.txt
    .venv/bin/python tools/kernel_digest.py test > new.txt
    diff old.txt new.txt        # no output: byte-identical outputs

The matrix is test/test_kernel.py's (every scenario and rate of ``RUNS``; every integrator;
plain, with rejections and max_substeps, with rejections and a look-ahead), each in the
interpreted form (``feed`` with substeps, ``fast``) and the compiled one (``feed``, ``fast``,
``block``). The helpers come from the test module of the checkout named on the command
line, so both sides run the same cases through their own code.
"""

from __future__ import annotations

import hashlib
import importlib
import sys
from pathlib import Path


def main(test_dir: str) -> int:
    sys.path.insert(0, str(Path(test_dir).resolve()))
    tk = importlib.import_module('test_kernel')
    for name in tk.SCENARIO_NAMES:
        for rate in sorted(tk.RUNS):
            initial, plain = tk._stream(name, rate)
            variants = ((plain, {}), (tk._perturbed(plain, True), {'max_substeps': 5}),
                        (tk._perturbed(plain, False), {'interpolation_lookahead': 2}))
            for integrator in ('dop853', 'dopri5', 'auto'):
                for number, (samples, extra) in enumerate(variants):
                    parameters = {**initial, **extra, 'integrator': integrator}
                    for kernel, modes in (('python', ('feed', 'fast')),
                                          ('compiled', ('feed', 'fast', 'block'))):
                        for mode in modes:
                            out = tk._run(samples, {**parameters, 'kernel': kernel}, mode)
                            digest = hashlib.sha256(repr(out).encode()).hexdigest()[:16]
                            print(name, rate, integrator, number, kernel, mode, digest,
                                  flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else 'test'))
