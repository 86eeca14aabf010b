"""The numeric constants of the estimator's rules, shared by the Python reference and the
compiled kernel.

The reference modules (:mod:`satphase.core.estimator`, :mod:`satphase.core.loops`,
:mod:`satphase.core.integrator`, :mod:`satphase.core.gyrostat`) import them from here, and
:func:`satphase.core.kernel.fast_path_constants` writes them into the generated C
(``#define FP_*`` in ``core/_rkmk.c``), so the two forms cannot drift. A leaf: it imports
nothing of satphase.
"""

from __future__ import annotations

from typing import Final

__all__ = [
    'AUTO_DOPRI5_TURN', 'DIAGONAL_SLACK', 'FIRST_STEP_TURN', 'FROZEN_ORBIT_CHANGE',
    'GAUGE_SWITCH', 'GROW_MAX', 'INERTIA_MAX', 'INERTIA_MIN', 'INTERNAL_MOMENTUM_MAX',
    'MIN_REJECTABLE_STEP', 'NS', 'PERIOD_STEP', 'ROOT_MAXITER', 'ROOT_RTOL', 'ROOT_XTOL',
    'SAFETY', 'SHRINK_MIN',
]

#: Seconds per nanosecond (stamps are integer ns; times in the integration are float s).
NS: Final = 1e-9

# ------------------------------------------------------------------ the sample checks
# Magnitudes a sample may have (else it is rejected as out_of_range). The arithmetic forms,
# per sample: products of three inertia entries (the determinant, <= 1e150 here) and of two
# (cofactors), J = I^-1 (entries <= 1 / smallest principal moment <= 1e50), v = J L_o
# (<= 3e100), and per step omega = J Pi - v, E = 1/2 Pi.J Pi and squares of omega h: with
# |L| and |L_o| up to 1e50 every one stays below 1e201, and the determinant above 1e-150,
# far (>= 1e100) from overflow (1.8e308) and from the loss of precision of subnormal
# numbers (2.2e-308). Any real body (a 1 g chip: 1e-9 kg m^2; a space station: 1e9) is
# well inside.
#: Smallest principal moment of inertia accepted, kg m^2.
INERTIA_MIN: Final = 1e-50
#: Largest magnitude of an inertia entry (so of a principal moment), kg m^2.
INERTIA_MAX: Final = 1e50
#: Largest magnitude of an internal momentum (L_o) component, kg m^2/s.
INTERNAL_MOMENTUM_MAX: Final = 1e50

# ------------------------------------------------------------------ loops (core/loops.py)
#: Switch the solid-angle gauge when the curve comes within 60 degrees of the Dirac string.
GAUGE_SWITCH: Final = 0.5
#: I^-1 counts as diagonal when its off-diagonal entries sum to at most this fraction of its
#: largest entry (the paper's case I = diag(I1, I2, I3); round-off of a rotated frame).
DIAGONAL_SLACK: Final = 1e-12
#: The watchdog's period count is updated once this fraction of a rigid-body period has passed.
PERIOD_STEP: Final = 0.01

# ------------------------------------------------------------------ the frozen orbit
#: A frozen orbit is re-evaluated once the traceless part of J, v or q has moved by more
#: than this fraction of its margin: the field's scale ||J'|| l^2 + |v| l, or the distance of
#: q to the nearest saddle value where that is smaller. Away from a separatrix the period is
#: a smooth function of them (relative sensitivity of order one); near one it goes as
#: log 1 / distance, whose relative sensitivity to a change of q is about 1 / (distance
#: log(scale / distance)): measured in the distance, it stays below one too. So the count
#: errs by about this fraction per period, against the half period between a closing loop
#: (count <= 1.02 on the scenarios) and the default cut (1.5). Each re-evaluation costs
#: about 0.1 ms compiled (core/gyrostat.py: numpy's eigenframe, the period and the secular
#: roots as rules): a spin-up pays it a few dozen times, a continuous deformation of a
#: gyrostat at every few samples.
FROZEN_ORBIT_CHANGE: Final = 1e-2

# ------------------------------------------------------------------ step-size control
#: Safety factor on the step size the error estimate predicts (the estimate is asymptotic).
SAFETY: Final = 0.9
#: Largest growth of the step size from one step to the next (keeps the estimate valid).
GROW_MAX: Final = 5.0
#: Largest shrink of the step size from one try to the next.
SHRINK_MIN: Final = 0.2
#: Steps of at most this size (s) are accepted whatever their error, so an interval ends.
MIN_REJECTABLE_STEP: Final = 1e-12
#: integrator 'auto': intervals turning the body less than this (rad) use dopri5.
AUTO_DOPRI5_TURN: Final = 0.02
#: The first step of a run turns the body at most this much (rad).
FIRST_STEP_TURN: Final = 0.1

# ------------------------------------------------------------------ a loop's return
#: brentq's settings for a loop's return inside a step.
ROOT_XTOL: Final = 1e-14
ROOT_RTOL: Final = 8.9e-16
ROOT_MAXITER: Final = 200
