"""Which RKMK step kernel runs: the compiled C extension or the Python reference.

The Python steps (:data:`satphase.core.integrator.PYTHON_STEPS`) are the reference. The
compiled ones (the extension ``satphase.core._rkmk``, C translated from the same generated
source by :mod:`satphase.core.codegen` and built by setup.py) give bit-identical results.
The ``kernel`` parameter chooses:

* ``python``: the reference;
* ``compiled``: the extension; a :class:`~satphase.errors.ParameterError` if it is not
  importable (not built: no C compiler at set-up) or was built from other source;
* ``auto``: the extension if importable, else the reference with a one-time notice (a
  warning on the ``satphase`` logger).

:func:`active_kernel` is the one place that says which runs.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Mapping
from typing import Final

from satphase.core.codegen import EXTENSION_NAME, source_fingerprint
from satphase.core.integrator import PYTHON_STEPS, STEP_SOURCES, StepFunction
from satphase.errors import ParameterError

__all__ = ['KERNELS', 'active_kernel', 'compiled_unavailable', 'resolve_kernel',
           'step_functions']

#: Values of the ``kernel`` parameter.
KERNELS: Final = ('auto', 'compiled', 'python')
_LOG: Final = logging.getLogger('satphase')

#: (tableau name -> compiled step, or None; why not) once loaded.
_loaded: tuple[dict[str, StepFunction] | None, str] | None = None
#: Whether the notice of an 'auto' fallback to Python was given (once per process).
_notified = False


def _load() -> tuple[dict[str, StepFunction] | None, str]:
    global _loaded
    if _loaded is None:
        try:
            module = importlib.import_module(EXTENSION_NAME)
        except ImportError as err:
            _loaded = None, f'the C extension {EXTENSION_NAME} is not built ({err})'
        else:
            expected = {name: source_fingerprint(src) for name, src in STEP_SOURCES.items()}
            if dict(getattr(module, 'FINGERPRINTS', {})) != expected:
                _loaded = None, (f'the C extension {EXTENSION_NAME} was built from other '
                                 'step source (a stale build: run make setup again)')
            else:
                module.bind(dict(PYTHON_STEPS))
                _loaded = {name: getattr(module, name) for name in STEP_SOURCES}, ''
    return _loaded


def compiled_unavailable() -> str | None:
    """Why the compiled kernel cannot run, or None if it can."""
    steps, reason = _load()
    return None if steps is not None else reason


def resolve_kernel(requested: str) -> str:
    """The kernel that runs for the ``kernel`` parameter value ``requested``: 'compiled'
    or 'python' (ParameterError for 'compiled' when the extension is missing)."""
    global _notified
    if requested not in KERNELS:
        raise ParameterError('kernel', f'must be one of {KERNELS}, got {requested!r}')
    if requested == 'python':
        return 'python'
    reason = compiled_unavailable()
    if reason is None:
        return 'compiled'
    if requested == 'compiled':
        raise ParameterError('kernel', f"'compiled' is not available: {reason}")
    if not _notified:
        _notified = True
        _LOG.warning('satphase: using the Python kernel (slower, same results): %s', reason)
    return 'python'


def step_functions(kernel: str) -> Mapping[str, StepFunction]:
    """Tableau name -> step function of the resolved ``kernel`` ('compiled' or 'python')."""
    if kernel == 'python':
        return PYTHON_STEPS
    steps = _load()[0]
    if kernel != 'compiled' or steps is None:
        raise ParameterError('kernel', f'no step functions for kernel {kernel!r}')
    return steps


def active_kernel(requested: str = 'auto') -> str:
    """'compiled' or 'python': the kernel that runs for ``requested`` (default: what the
    default 'auto' picks on this installation)."""
    return resolve_kernel(requested)
