"""Write satphase/core/tableaus.py, scipy's DOP853 and RK45 tableaus, from scipy's public classes.

    python tools/generate_tableaus.py           # (re)write the file
    python tools/generate_tableaus.py --check   # exit 1 if the committed file is stale

The sources are ``scipy.integrate.DOP853`` (its ``n_stages``, ``error_estimator_order``,
``A``, ``B``, ``C``, ``E3``, ``E5``, ``D``, ``A_EXTRA``, ``C_EXTRA``) and
``scipy.integrate.RK45`` (``n_stages``, ``error_estimator_order``, ``A``, ``B``, ``C``,
``E``), each number written as its ``repr`` (which reads back as the same double), the arrays
as tuples (of rows) of Python floats: the file imports nothing. Two integrators read it, so
that neither imports scipy.integrate (about 0.4 s of start-up):

- the truth's (satphase/core/dop853.py, ``DOP853_*``: it makes its numpy arrays from them),
  for ``satphase simulate``;
- the estimator's RKMK steps (satphase/core/integrator.py, ``DOP853_*`` and ``RK45_*``), for
  ``satphase replay``, the nodes and ``satphase --version``.

``test/test_core_dop853.py`` checks that the committed file is a fresh generation and that its
arrays are scipy's to the bit (shapes included).
"""
from __future__ import annotations

import sys
import textwrap

import numpy as np
from generated_file import main
from scipy.integrate import DOP853, RK45

TABLEAUS = 'satphase/core/tableaus.py'
COMMAND = 'python tools/generate_tableaus.py'
#: Each class's arrays, in the file's order, by the prefix of their names in the file.
CLASSES = {
    'DOP853': (DOP853, ('A', 'B', 'C', 'E3', 'E5', 'D', 'A_EXTRA', 'C_EXTRA')),
    'RK45': (RK45, ('A', 'B', 'C', 'E')),
}
#: The scalars of each class, with their names in the file.
SCALARS = (('N_STAGES', 'n_stages'), ('ERROR_ESTIMATOR_ORDER', 'error_estimator_order'))


def names() -> list[str]:
    """The file's names: PREFIX_NAME for each class's scalars and arrays."""
    return [f'{prefix}_{name}' for prefix, (_, arrays) in CLASSES.items()
            for name in [scalar for scalar, _ in SCALARS] + list(arrays)]


def _items(values: np.ndarray, indent: str, width: int) -> str:
    """``v0, v1, ...``, wrapped within ``width`` columns."""
    assert values.ndim == 1 and len(values) > 1      # (a 1-tuple would need its comma)
    return textwrap.fill(', '.join(repr(float(v)) for v in values), width,
                         initial_indent=indent, subsequent_indent=indent)


def _array(name: str, values: np.ndarray) -> str:
    if values.ndim == 1:
        return f'{name} = (\n{_items(values, "    ", 98)})\n'
    rows = ''.join('    (' + _items(row, '     ', 97)[5:] + '),\n' for row in values)
    return f'{name} = (\n{rows})\n'


def render() -> str:
    """The file's text."""
    text = ('"""scipy.integrate\'s DOP853 and RK45 tableaus (the truth\'s integrator, dop853.py;\n'
            'the estimator\'s RKMK steps, integrator.py), written out by\n'
            f'{COMMAND}: do not edit by hand. Each number is the repr of\n'
            'the class\'s double (the same bits); arrays are tuples (of rows) of floats."""\n'
            'from __future__ import annotations\n\n'
            + textwrap.fill(', '.join(repr(n) for n in sorted(names())), 99,
                            initial_indent='__all__ = [', subsequent_indent=' ' * 11) + ']\n')
    for prefix, (cls, arrays) in CLASSES.items():
        text += f'\n# scipy.integrate.{prefix}\n'
        text += ''.join(f'{prefix}_{name} = {int(getattr(cls, attribute))}\n'
                        for name, attribute in SCALARS)
        text += ''.join('\n' + _array(f'{prefix}_{name}', np.asarray(getattr(cls, name)))
                        for name in arrays)
    return text


if __name__ == '__main__':
    sys.exit(main(TABLEAUS, render, COMMAND, __doc__.splitlines()[0]))
