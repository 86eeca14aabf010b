"""scipy's DOP853 stepped here: the integrator of the scenarios' truth (satphase.core.scenarios).

The algorithm of ``scipy.integrate.DOP853``, for a real state integrated forward with scalar
tolerances, no maximum step and the first step chosen by scipy's rule: ``RungeKutta.__init__``
and ``select_initial_step`` (:class:`Dop853`), ``RungeKutta._step_impl`` with ``rk_step`` and
``DOP853._estimate_error_norm`` (:meth:`Dop853.step`), ``DOP853._dense_output_impl`` with
``Dop853DenseOutput`` (:class:`DenseSteps`). The same numpy operations in the same order, on
arrays of the same layouts (the BLAS products above all), so the same bits as scipy's class
(tested on every scenario). The coefficients are the class's own (``A``, ``B``, ``C``, ``E3``,
``E5``, ``D``, ``A_EXTRA``, ``C_EXTRA``), written out from it by ``tools/generate_tableaus.py``
into :mod:`satphase.core.tableaus` (``DOP853_*``, tuples of floats made numpy arrays here;
tested to be a fresh generation, the class's bits), so that ``satphase simulate`` need not
import scipy.integrate (about 0.4 s of its start-up). What differs is only the cost:

- no wrappers around the right-hand side (scipy's ``fun_wrapped`` and its counting ``fun``)
  or the step (``OdeSolver.step``), and the stage products' operands sliced once, not per
  stage;
- the right-hand side is told the times of a step's stages before they are asked
  (:meth:`RightHandSide.prepare`), so a model of the time can be made for all of them in one
  vectorized call;
- the dense outputs of many steps are evaluated together (:class:`DenseSteps`).

Imports numpy and satphase.errors only (scipy: in the tests).
"""

from __future__ import annotations

import math
from typing import Protocol, Sequence

import numpy as np
from numpy.typing import NDArray

from satphase.core import tableaus
from satphase.errors import ScenarioError

__all__ = ['DenseSteps', 'Dop853', 'MAX_FACTOR', 'MIN_FACTOR', 'RightHandSide', 'SAFETY']

#: scipy's step-size control constants (module constants of ``scipy.integrate._ivp.rk``,
#: which are not public: tested equal): the safety factor of a new step size, and the
#: bounds of its change in one step.
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 10

_N_STAGES = tableaus.DOP853_N_STAGES
_A = np.array(tableaus.DOP853_A)         # (12, 12): the main stages
_B = np.array(tableaus.DOP853_B)
_C = np.array(tableaus.DOP853_C)         # C[0] = 0
_E3, _E5 = np.array(tableaus.DOP853_E3), np.array(tableaus.DOP853_E5)
_D = np.array(tableaus.DOP853_D)
_A_EXTRA, _C_EXTRA = np.array(tableaus.DOP853_A_EXTRA), np.array(tableaus.DOP853_C_EXTRA)
#: Rows of K: the main stages, the new derivative, the dense output's extra stages.
_N_STAGES_EXTENDED = _N_STAGES + 1 + len(_C_EXTRA)
_ERROR_EXPONENT = -1 / (tableaus.DOP853_ERROR_ESTIMATOR_ORDER + 1)
_EPS = float(np.finfo(float).eps)


class RightHandSide(Protocol):
    """dy/dt of a system, for :class:`Dop853`."""

    def prepare(self, times: NDArray[np.float64]) -> None:
        """The times (ascending, repeats possible) of the calls of the step to come."""

    def __call__(self, t: float, y: NDArray[np.float64]) -> Sequence[float]:
        """dy/dt at ``t`` of ``y`` (any time: prepared or not)."""

    def many(self, t: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`__call__` of many (t, y) at once (rows of ``y``): the same values."""


def _rms(x: NDArray[np.float64]) -> float:
    """scipy's ``norm``: the RMS norm, ``np.linalg.norm(x) / x.size ** 0.5``."""
    rms: float = np.sqrt(x.dot(x)) / x.size ** 0.5
    return rms


class Dop853:
    """scipy's ``DOP853(fun, t0, y0, t_bound, rtol=rtol, atol=atol)``, stepped by
    :meth:`step`. The attributes of scipy's solver that the dense output reads: ``t``,
    ``y``, ``f``, ``t_old``, ``y_old``, ``h_previous``, ``K`` and ``K_extended``; and
    ``status``, 'running' or 'finished'."""

    def __init__(self, fun: RightHandSide, t0: float, y0: NDArray[np.float64], t_bound: float,
                 rtol: float, atol: float) -> None:
        y = np.asarray(y0).astype(float, copy=False)
        if y.ndim != 1 or not np.isfinite(y).all() or not t_bound > t0:
            raise ScenarioError('truth integration: y0 must be one finite vector and '
                                't_bound > t0')
        self.fun = fun
        self.t, self.y, self.t_bound = t0, y, t_bound
        self.rtol = max(rtol, 100 * _EPS)         # (scipy warns and raises it so)
        self.atol = np.asarray(atol)
        self.status = 'running'
        self.t_old: float | None = None
        self.y_old: NDArray[np.float64] | None = None
        self.h_previous: float | None = None
        self.f = np.asarray(fun(t0, y), dtype=float)
        self.h_abs = self._initial_step()
        self.K_extended = np.empty((_N_STAGES_EXTENDED, len(y)))
        self.K = self.K_extended[:_N_STAGES + 1]
        # rk_step's products, np.dot(K[:s].T, a[:s]) (ndarray.dot: the same function), their
        # operands sliced once.
        self._stages = [(self.K[:s].T.dot, _A[s][:s], _C[s]) for s in range(1, _N_STAGES)]
        self._k_main = self.K[:-1].T.dot
        self._k_all = self.K.T.dot

    def _initial_step(self) -> float:
        """scipy's ``select_initial_step`` (order: the error estimator's, 7)."""
        fun, t0, y0, f0 = self.fun, self.t, self.y, self.f
        interval_length = abs(self.t_bound - t0)
        scale = self.atol + np.abs(y0) * self.rtol
        d0 = _rms(y0 / scale)
        d1 = _rms(f0 / scale)
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        h0 = min(h0, interval_length)
        y1 = y0 + h0 * f0
        f1 = np.asarray(fun(t0 + h0, y1), dtype=float)
        d2 = _rms((f1 - f0) / scale) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** (1 / (tableaus.DOP853_ERROR_ESTIMATOR_ORDER + 1))
        h_abs: float = min(100 * h0, h1, interval_length)
        return h_abs

    def step(self) -> bool:
        """One step (``_step_impl``): False if the step size fell below scipy's minimum
        (the state is then unchanged)."""
        t, y = self.t, self.y
        min_step = 10 * abs(math.nextafter(t, math.inf) - t)
        h_abs = max(self.h_abs, min_step)
        rejected = False
        while True:
            if h_abs < min_step:
                return False
            t_new = t + h_abs
            if t_new - self.t_bound > 0:
                t_new = self.t_bound
            h = t_new - t
            h_abs = abs(h)
            y_new, f_new = self._rk_step(t, y, h)
            scale = self.atol + np.maximum(np.abs(y), np.abs(y_new)) * self.rtol
            error_norm = self._error_norm(h, scale)
            if error_norm < 1:
                factor = MAX_FACTOR if error_norm == 0 else min(
                    MAX_FACTOR, SAFETY * error_norm ** _ERROR_EXPONENT)
                h_abs *= min(1, factor) if rejected else factor
                break
            h_abs *= max(MIN_FACTOR, SAFETY * error_norm ** _ERROR_EXPONENT)
            rejected = True
        self.h_previous, self.t_old, self.y_old = h, t, y
        self.t, self.y, self.h_abs, self.f = t_new, y_new, h_abs, f_new
        if self.t - self.t_bound >= 0:
            self.status = 'finished'
        return True

    def _rk_step(self, t: float, y: NDArray[np.float64], h: float
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``rk_step``: the stages into K, the new state and its derivative."""
        fun, K = self.fun, self.K
        K[0] = self.f
        fun.prepare(t + _C[1:] * h)
        for s, (k_rows_dot, a, c) in enumerate(self._stages, start=1):
            dy = k_rows_dot(a) * h
            K[s] = fun(t + c * h, y + dy)
        y_new = y + h * self._k_main(_B)
        f_new = np.asarray(fun(t + h, y_new), dtype=float)
        K[-1] = f_new
        return y_new, f_new

    def _error_norm(self, h: float, scale: NDArray[np.float64]) -> float:
        """``DOP853._estimate_error_norm`` of the stages in K."""
        err5 = self._k_all(_E5) / scale
        err3 = self._k_all(_E3) / scale
        err5_norm_2 = np.sqrt(err5.dot(err5)) ** 2        # np.linalg.norm(err5) ** 2
        err3_norm_2 = np.sqrt(err3.dot(err3)) ** 2
        if err5_norm_2 == 0 and err3_norm_2 == 0:
            return 0.0
        denom = err5_norm_2 + 0.01 * err3_norm_2
        error_norm: float = np.abs(h) * err5_norm_2 / np.sqrt(denom * len(scale))
        return error_norm


class DenseSteps:
    """The dense outputs of many steps of a :class:`Dop853`, evaluated together: what
    scipy's ``solver.dense_output()(times)`` gives for each step (``_dense_output_impl``
    and ``Dop853DenseOutput``), with one numpy call per operation for all the steps and
    times, not one per step; the dot products, which go to BLAS, stay one per step as in
    scipy, on the same layouts, so the values are the same bits."""

    def __init__(self, fun: RightHandSide) -> None:
        self._fun = fun
        stages = _A_EXTRA.shape[1] - len(_C_EXTRA)       # the rows of K before the extras
        self._extra = [(stages + j, _A_EXTRA[j, :stages + j], float(_C_EXTRA[j]))
                       for j in range(len(_C_EXTRA))]
        self._clear()

    def _clear(self) -> None:
        self._steps: list[tuple[float, float, float, NDArray[np.float64], NDArray[np.float64],
                                NDArray[np.float64]]] = []
        self._time_parts: list[NDArray[np.float64]] = []

    def add(self, solver: Dop853, times: NDArray[np.float64]) -> None:
        """``times`` within the last step of ``solver``."""
        assert solver.t_old is not None and solver.h_previous is not None \
            and solver.y_old is not None
        self._steps.append((solver.t_old, solver.t, solver.h_previous, solver.K.copy(),
                            solver.y_old, solver.y))
        self._time_parts.append(times)

    def evaluate(self) -> NDArray[np.float64]:
        """The states (rows) at the times added since the last call, in their order."""
        times = np.concatenate(self._time_parts)
        step_of = np.repeat(np.arange(len(self._steps)), [len(t) for t in self._time_parts])
        t_old = np.array([step[0] for step in self._steps])
        t_new = np.array([step[1] for step in self._steps])
        h = np.array([step[2] for step in self._steps])[:, None]
        y_old = np.array([step[4] for step in self._steps])
        y_new = np.array([step[5] for step in self._steps])
        stages = np.array([step[3] for step in self._steps])       # (M, stages, n)
        self._clear()
        count, n_stages, n = stages.shape
        k = np.empty((count, n_stages + len(self._extra), n))
        k[:, :n_stages] = stages
        # The extra stages: dy = K[:s].T a[:s] * h; K[s] = f(t_old + c * h, y_old + dy).
        for s, a, c in self._extra:
            dy = np.array([np.dot(k[m, :s].T, a) for m in range(count)]) * h
            k[:, s] = self._fun.many(t_old + c * h[:, 0], y_old + dy)
        # The interpolant F, then its Horner evaluation at x = (t - t_old) / (t_new - t_old).
        f_old, f_new = k[:, 0], k[:, n_stages - 1]
        delta_y = y_new - y_old
        powers = np.empty((count, 3 + len(_D), n))
        powers[:, 0] = delta_y
        powers[:, 1] = h * f_old - delta_y
        powers[:, 2] = 2 * delta_y - h * (f_new + f_old)
        powers[:, 3:] = h[:, :, None] * np.array([np.dot(_D, k[m]) for m in range(count)])
        x = ((times - t_old[step_of]) / (t_new - t_old)[step_of])[:, None]
        per_time = powers[step_of]
        y = np.zeros((len(times), n))
        for i in range(powers.shape[1]):
            y += per_time[:, -1 - i]
            if i % 2 == 0:
                y *= x
            else:
                y *= 1 - x
        y += y_old[step_of]
        return y
