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

:func:`active_kernel` is the one place that says which runs. The estimator resolves its
``kernel`` setting when it is built (:meth:`satphase.core.estimator.AttitudeEstimator.reset`),
not the parameter validation. The loading is a leaf of the estimator's graph: it imports
only :mod:`satphase.core.constants`, :mod:`satphase.core.fingerprints` and the generated steps
of :mod:`satphase.core.integrator`, none of which imports it back (:mod:`satphase.core.codegen`,
the translator, only when the C source is asked for).
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Mapping
from types import ModuleType
from typing import Any, Final

from satphase.core import constants as c
from satphase.core import rules
from satphase.core.fingerprints import (EXTENSION_NAME, constants_fingerprint, rules_fingerprint,
                                        source_fingerprint)
from satphase.core.integrator import PYTHON_STEPS, STEP_SOURCES, TABLEAUS, StepFunction
from satphase.errors import ParameterError

__all__ = ['KERNELS', 'active_kernel', 'compiled_unavailable', 'fast_path_constants',
           'fast_path_module', 'generated_kernel_source', 'resolve_kernel', 'rule_set',
           'step_functions']

#: Values of the ``kernel`` parameter.
KERNELS: Final = ('auto', 'compiled', 'python')
_LOG: Final = logging.getLogger('satphase')

#: (tableau name -> compiled step, or None; why not) once loaded.
_loaded: tuple[dict[str, StepFunction] | None, str] | None = None
#: Whether the notice of an 'auto' fallback to Python was given (once per process).
_notified = False
#: The loaded extension module (its compiled estimator), once loaded.
_module: ModuleType | None = None


def fast_path_constants() -> dict[str, float | tuple[float, ...]]:
    """The constants the compiled estimator shares with the Python reference
    (:mod:`satphase.core.constants`, and each tableau's nodes and step-control exponent),
    written into the generated C (``#define FP_*``), so the two cannot drift."""
    # The order is that of the generated #defines (and of the constants' fingerprint).
    constants: dict[str, float | tuple[float, ...]] = {
        'INERTIA_MIN': c.INERTIA_MIN, 'INERTIA_MAX': c.INERTIA_MAX,
        'INTERNAL_MOMENTUM_MAX': c.INTERNAL_MOMENTUM_MAX, 'NS': c.NS,
        'GAUGE_SWITCH': c.GAUGE_SWITCH, 'DIAGONAL_SLACK': c.DIAGONAL_SLACK,
        'PERIOD_STEP': c.PERIOD_STEP, 'FROZEN_ORBIT_CHANGE': c.FROZEN_ORBIT_CHANGE,
        'SAFETY': c.SAFETY, 'GROW_MAX': c.GROW_MAX, 'SHRINK_MIN': c.SHRINK_MIN,
        'MIN_REJECTABLE_STEP': c.MIN_REJECTABLE_STEP, 'AUTO_DOPRI5_TURN': c.AUTO_DOPRI5_TURN,
        'FIRST_STEP_TURN': c.FIRST_STEP_TURN, 'ROOT_XTOL': c.ROOT_XTOL,
        'ROOT_RTOL': c.ROOT_RTOL, 'ROOT_MAXITER': float(c.ROOT_MAXITER)}
    for name, tableau in TABLEAUS.items():
        constants[f'C_{name}'] = tableau.c
        constants[f'EXPONENT_{name}'] = 1.0 / (tableau.error_order + 1)
    return constants


def generated_kernel_source() -> str:
    """The C source of the extension, as tools/generate_kernel.py writes it (the translator,
    :mod:`satphase.core.codegen`, imported only here: loading the extension needs only the
    fingerprints)."""
    from satphase.core.codegen import c_module_source

    return c_module_source(STEP_SOURCES, fast_path_constants())


def _stale(prints: Mapping[str, str]) -> bool:
    """Whether an extension with these FINGERPRINTS was built from other source."""
    expected = {name: source_fingerprint(src) for name, src in STEP_SOURCES.items()}
    expected['constants'] = constants_fingerprint(fast_path_constants())
    expected['rules'] = rules_fingerprint()
    return any(prints.get(name) != value for name, value in expected.items())


def _load() -> tuple[dict[str, StepFunction] | None, str]:
    global _loaded, _module
    if _loaded is None:
        try:
            module = importlib.import_module(EXTENSION_NAME)
        except ImportError as err:
            _loaded = None, f'the C extension {EXTENSION_NAME} is not built ({err})'
        else:
            if _stale(dict(getattr(module, 'FINGERPRINTS', {}))):
                _loaded = None, (f'the C extension {EXTENSION_NAME} was built from other '
                                 'step source (a stale build: run make setup again)')
            else:
                module.bind(dict(PYTHON_STEPS))
                _module = module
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


def fast_path_module(kernel: str) -> Any:
    """The extension module of the compiled rules (``rule_<name>``, ``FINGERPRINTS``),
    for the resolved ``kernel``; None for the Python kernel."""
    if kernel != 'compiled' or _load()[0] is None:
        return None
    return _module


class _CompiledRules:
    """The compiled form of :mod:`satphase.core.rules`: its functions (``rule_<name>`` of
    the extension), same arguments and results."""

    def __init__(self, module: Any) -> None:
        for name in dir(module):
            if name.startswith('rule_'):
                setattr(self, name[5:], getattr(module, name))

    def __getattr__(self, name: str) -> Any:   # what the extension does not compile
        return getattr(rules, name)


_compiled_rules: _CompiledRules | None = None


def rule_set(kernel: str) -> Any:
    """The rules (:mod:`satphase.core.rules`) in the form of the resolved ``kernel``:
    the module itself ('python', interpreted) or its compiled translation ('compiled')."""
    global _compiled_rules
    module = fast_path_module(kernel)
    if module is None:
        return rules
    if _compiled_rules is None:
        _compiled_rules = _CompiledRules(module)
    return _compiled_rules


def active_kernel(requested: str = 'auto') -> str:
    """'compiled' or 'python': the kernel that runs for ``requested`` (default: what the
    default 'auto' picks on this installation)."""
    return resolve_kernel(requested)
