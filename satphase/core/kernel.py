"""Which implementation of the estimator's arithmetic runs: the one place that knows.

Today every kernel is plain Python/numpy (``'python'``). Compiled kernels (issue 9) extend
:func:`active_kernel` here, so that the replay summary, ``satphase replay`` and the report's
header name the kernel that actually ran, from this one function.
"""

from __future__ import annotations

from typing import Final

__all__ = ['KERNEL_PYTHON', 'active_kernel']

#: The pure Python/numpy kernel of :mod:`satphase.core.integrator` and
#: :mod:`satphase.core.estimator`.
KERNEL_PYTHON: Final = 'python'


def active_kernel() -> str:
    """The name of the kernel the estimator runs with in this process."""
    return KERNEL_PYTHON
