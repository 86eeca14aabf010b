"""Write satphase/core/dop853_tableau.py, scipy's DOP853 tableau, from scipy's public class.

    python tools/generate_dop853_tableau.py           # (re)write the file
    python tools/generate_dop853_tableau.py --check   # exit 1 if the committed file is stale

The source is ``scipy.integrate.DOP853`` (its ``n_stages``, ``error_estimator_order``, ``A``,
``B``, ``C``, ``E3``, ``E5``, ``D``, ``A_EXTRA``, ``C_EXTRA``), each number written as its
``repr`` (which reads back as the same double). The truth's integrator
(satphase/core/dop853.py) reads the tableau from the generated file so that ``satphase
simulate`` does not import scipy.integrate (about 0.4 s of its start-up);
``test/test_core_dop853.py`` checks that the committed file is a fresh generation and that its
arrays are scipy's to the bit.
"""
from __future__ import annotations

import sys
import textwrap

import numpy as np
from generated_file import main
from scipy.integrate import DOP853

TABLEAU = 'satphase/core/dop853_tableau.py'
COMMAND = 'python tools/generate_dop853_tableau.py'
#: The class's arrays, in the file's order.
ARRAYS = ('A', 'B', 'C', 'E3', 'E5', 'D', 'A_EXTRA', 'C_EXTRA')
NAMES = ('N_STAGES', 'ERROR_ESTIMATOR_ORDER') + ARRAYS


def _row(values: np.ndarray, indent: str) -> str:
    """``[v0, v1, ...]``, wrapped within 99 columns."""
    return textwrap.fill(', '.join(repr(float(v)) for v in values), 97,
                         initial_indent=indent + '[', subsequent_indent=indent + ' ') + ']'


def _array(name: str, values: np.ndarray) -> str:
    if values.ndim == 1:
        return f'{name} = np.array(\n{_row(values, "    ")})\n'
    rows = ',\n'.join(_row(row, '    ') for row in values)
    return f'{name} = np.array([\n{rows},\n])\n'


def render() -> str:
    """The file's text."""
    head = ('"""scipy.integrate.DOP853\'s tableau (the truth\'s integrator, dop853.py), written\n'
            f'out by {COMMAND}: do not edit by hand. Each number is\n'
            'the repr of the class\'s double (the same bits)."""\n'
            'from __future__ import annotations\n\n'
            'import numpy as np\n\n'
            + textwrap.fill(', '.join(repr(n) for n in sorted(NAMES)), 99,
                            initial_indent='__all__ = [', subsequent_indent=' ' * 11) + ']\n\n'
            f'N_STAGES = {int(DOP853.n_stages)}\n'
            f'ERROR_ESTIMATOR_ORDER = {int(DOP853.error_estimator_order)}\n')
    return head + ''.join('\n' + _array(name, np.asarray(getattr(DOP853, name)))
                          for name in ARRAYS)


if __name__ == '__main__':
    sys.exit(main(TABLEAU, render, COMMAND, __doc__.splitlines()[0]))
