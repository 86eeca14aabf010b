"""The attitude estimator shared by the live node and the offline replay.

Feed telemetry samples in arrival order; get the state at each accepted sample and an event
at each closed loop of the body angular momentum Pi. No ROS, no I/O, no wall clock: the same
input gives bit-identical output.

Physics (docs/physics.md): L = R Pi is constant; R' = R hat(omega_B) with
omega_B = I^-1(t) (R^T L - L_o(t)), integrated by RKMK (:mod:`satphase.core.integrator`)
with adaptive substeps inside each telemetry interval (its :class:`AdaptiveStepper` chooses
the tableau and the substep sizes). I^-1(t) and I^-1 L_o (t) are interpolated by Lagrange
polynomials over the newest samples (causal) or, with a look-ahead, over samples on both
sides.

Loops and their phases are accounted in :mod:`satphase.core.loops`; this module finds the
return of Pi inside a substep (a root of the return function, by re-stepping: the
integrator's own dense output) and closes the loop there, or ends it as an open arc at a
sample once it has run ``open_arc_periods`` periods of its frozen orbit without a return.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from satphase.core import rules
from satphase.core.config import EstimatorConfig
from satphase.core.constants import (INERTIA_MAX, INERTIA_MIN, INTERNAL_MOMENTUM_MAX, NS,
                                     ROOT_MAXITER, ROOT_RTOL, ROOT_XTOL)
from satphase.core.inertia import symmetric_apply
from satphase.core.integrator import AdaptiveStepper
from satphase.core.interpolation import WeightCache, conditioned_stencil
from satphase.core.kernel import fast_path_module, resolve_kernel, rule_set, step_functions
from satphase.core.loops import LoopRecord, speed_bound_rate
from satphase.core.rotation import quat_normalize, quat_rotate, quat_rotate_inverse
from satphase.core.types import (KIND_LOOP, KIND_OPEN_ARC, REASON_INTEGRATION_FAILED,
                                 REASON_NON_FINITE, REASON_NOT_POSITIVE_DEFINITE,
                                 REASON_OUT_OF_ORDER, REASON_OUT_OF_RANGE,
                                 REASON_TRIANGLE_INEQUALITY, DenseInterval, DenseStep, FeedResult,
                                 Inertia6, LoopEvent, Quaternion, StateOutput, TelemetrySample,
                                 Vector3)
from satphase.errors import IntegrationError, SatphaseError

__all__ = ['AttitudeEstimator', 'BlockResult', 'block_arrays']

# What a failing integration's arithmetic may raise besides IntegrationError (a NaN the
# root finder meets, a math domain error, an overflow in ``**`` or a division by zero).
_ARITHMETIC_FAILURES = (IntegrationError, ArithmeticError, ValueError)


@dataclass(slots=True)
class _Sample:
    """An accepted sample, as the integration uses it (never mutated once made)."""

    # Not frozen: a frozen dataclass's __init__ goes through object.__setattr__, which
    # costs about 1 % of the time per sample.
    stamp_ns: int
    fields: tuple[float, ...]          # (J six entries, v = J L_o), J = I^-1
    separatrix_inverse: float          # 1 / I2 (middle principal moment), 1/(kg m^2)
    internal_norm: float               # |L_o|, kg m^2/s
    moments: tuple[float, float, float]  # principal moments, ascending, kg m^2


@dataclass(slots=True)
class _Snapshot:
    """What one :meth:`AttitudeEstimator.feed` may change, to roll a failed sample back."""

    attitude: Quaternion
    momentum: Vector3
    time: float
    step_guess: float | None
    energy: float
    loop: LoopRecord | None             # a copy: the live record is mutated in place
    next_end: int
    count: int
    first_index: int
    samples: tuple[_Sample, ...]
    last_stamp_ns: int | None
    accepted: int
    loops_closed: int
    last_loop: LoopEvent | None
    initial_output: StateOutput | None


#: Placeholder dense-output context before the first interval (never re-stepped).
#: rules.interval_steps' record after the state and the next try's size: s, the counters,
#: the last substep's start and size.
_INTERVAL_START = (0.0,) * (rules.S_N - rules.S_S)
#: The loop record passed when there is no loop (never read).
_NO_LOOP = [0.0] * rules.L_N


def _quaternion(v: Sequence[float], i: int) -> Quaternion:
    return v[i], v[i + 1], v[i + 2], v[i + 3]


def _vector(v: Sequence[float], i: int) -> Vector3:
    return v[i], v[i + 1], v[i + 2]


_NO_INTERVAL: DenseInterval = (0, 0.0, 1.0, (), None, None, (), (0.0, 0.0, 0.0), 0.0, None)

_Problem = tuple[str, str]


def _failure_detail(err: Exception) -> str:
    return str(err) if isinstance(err, IntegrationError) else \
        f'the arithmetic failed ({type(err).__name__}: {err})'


_NO_VALUES = ((0.0,) * 6, (0.0,) * 3, (0.0,) * 3)
#: Statuses of the compiled path (the extension's NODES and FULL).
_NODES = 2
_FULL = 3
#: Most stencils one feed() of the compiled path may vet (a sample integrates at most
#: interpolation_order + interpolation_lookahead intervals, <= 18).
_NODE_ROUNDS = 24


def _inspect(sample: TelemetrySample, triangle_tolerance: float
             ) -> tuple[_Problem | None, Inertia6, Vector3, tuple[float, float, float]]:
    """(problem, inertia, internal momentum, principal moments ascending) of a sample.

    ``problem`` is (reason, detail) if the sample is physically invalid (stamps are not
    checked here), else None and the values are the sample's, as floats.
    """
    try:
        inertia = tuple([float(v) for v in sample.inertia])
        internal = tuple([float(v) for v in sample.internal_momentum])
    except (TypeError, ValueError):
        return (REASON_NON_FINITE, 'telemetry values must be numbers'), *_NO_VALUES
    if len(inertia) != 6 or len(internal) != 3:
        return ((REASON_NON_FINITE, 'inertia needs 6 entries and internal momentum 3'),
                *_NO_VALUES)
    code, low, mid, high = rules.sample_problem(inertia, internal, triangle_tolerance)
    problem = None
    if code == rules.SAMPLE_NON_FINITE:
        return (REASON_NON_FINITE, f'non-finite value in {inertia + internal!r}'), *_NO_VALUES
    if code == rules.SAMPLE_INERTIA_RANGE:
        return ((REASON_OUT_OF_RANGE, f'inertia {inertia!r} has an entry above '
                 f'{INERTIA_MAX!r} kg m^2 in magnitude'), *_NO_VALUES)
    if code == rules.SAMPLE_INTERNAL_RANGE:
        return ((REASON_OUT_OF_RANGE, f'internal momentum {internal!r} has a component above '
                 f'{INTERNAL_MOMENTUM_MAX!r} kg m^2/s in magnitude'), *_NO_VALUES)
    if code == rules.SAMPLE_NOT_POSITIVE_DEFINITE:
        problem = (REASON_NOT_POSITIVE_DEFINITE,
                   f'principal moments {low!r}, {mid!r}, {high!r} kg m^2 are not all positive')
    elif code == rules.SAMPLE_BELOW_MIN:
        problem = (REASON_OUT_OF_RANGE, f'principal moment {low!r} kg m^2 is below '
                   f'{INERTIA_MIN!r} kg m^2')
    elif code == rules.SAMPLE_TRIANGLE:
        problem = (REASON_TRIANGLE_INEQUALITY,
                   f'principal moments {low!r} + {mid!r} < {high!r} kg m^2 (no physical body)')
    return problem, inertia, internal, (low, mid, high)


def _omega_energy(fields: Sequence[float], momentum: Vector3) -> tuple[Vector3, float]:
    """(omega_B = J Pi - v, E = 1/2 Pi . J Pi) for the (J, v) ``fields`` and Pi
    (rules.omega_energy)."""
    wx, wy, wz, energy = rules.omega_energy(fields, momentum)
    return (wx, wy, wz), energy


#: The compiled estimator's state (satphase.core._rkmk.FastPath; typed loosely: an
#: extension type without stubs).
_FastPath = Any
_INTEGRATOR_CODES = {'dop853': 0, 'dopri5': 1, 'auto': 2}
_TABLEAU_CODES = {'dop853': 0, 'dopri5': 1}
_TABLEAU_NAMES = ('dop853', 'dopri5')


@dataclass
class BlockResult:
    """What :meth:`AttitudeEstimator.feed_block` produced: exactly what feeding its samples
    one by one gives.

    ``stamps`` (int64[M], ns), ``attitude`` (float64[M, 4], x y z w), ``momentum`` and
    ``omega`` (float64[M, 3]): every state, in output order; ``sample_index`` (int64[M]):
    the sample whose feed produced it. ``records``: (sample index, FeedResult) of the
    samples whose result had anything besides its states (a rejection, loops, a withdrawn
    sample, substeps, a reason); their states are in the arrays too.
    """

    stamps: npt.NDArray[np.int64]
    attitude: npt.NDArray[np.float64]
    momentum: npt.NDArray[np.float64]
    omega: npt.NDArray[np.float64]
    sample_index: npt.NDArray[np.int64]
    records: list[tuple[int, FeedResult]]

    def states(self) -> list[StateOutput]:
        """The states as :class:`StateOutput`."""
        return [StateOutput(stamp, (a[0], a[1], a[2], a[3]), (m[0], m[1], m[2]),
                            (w[0], w[1], w[2]))
                for stamp, a, m, w in zip(self.stamps.tolist(), self.attitude.tolist(),
                                          self.momentum.tolist(), self.omega.tolist())]

    def feed_results(self, samples: int) -> list[FeedResult]:
        """The FeedResult of each of the block's ``samples`` samples, as feed() gives them."""
        results = [FeedResult(True) for _ in range(samples)]
        for index, record in self.records:
            results[index] = record
        recorded = {index for index, _ in self.records}
        for index, state in zip(self.sample_index.tolist(), self.states()):
            if index not in recorded:
                results[index].states.append(state)
        return results


def block_arrays(stamps: npt.ArrayLike, inertia: npt.ArrayLike, internal: npt.ArrayLike
                 ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64],
                            npt.NDArray[np.float64]]:
    """A block of samples as contiguous arrays: stamps int64[N], inertia float64[N, 6],
    internal momentum float64[N, 3] (SatphaseError for anything else)."""
    try:
        stamp_array = np.ascontiguousarray(stamps, dtype=np.int64)
        inertia_array = np.ascontiguousarray(inertia, dtype=np.float64)
        internal_array = np.ascontiguousarray(internal, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise SatphaseError(f'feed_block: {err}') from err
    n = stamp_array.shape[0] if stamp_array.ndim == 1 else -1
    if n < 0 or inertia_array.shape != (n, 6) or internal_array.shape != (n, 3):
        raise SatphaseError(
            f'feed_block: stamps [N], inertia [N, 6] and internal [N, 3] expected, got '
            f'{stamp_array.shape}, {inertia_array.shape} and {internal_array.shape}')
    return stamp_array, inertia_array, internal_array


def _plain(result: FeedResult) -> bool:
    """Whether a result is nothing but accepted states."""
    return result.accepted and result.reason is None and not result.detail and \
        not result.loops and result.withdrawn is None and not result.substeps


class AttitudeEstimator:
    """Predicts R(t), Pi(t), omega_B(t) and per-loop phases from telemetry samples.

    Usage: ``feed(sample)`` for each sample in arrival order, ``finish()`` at the end of a
    stream (releases outputs held back by a look-ahead). A rejected sample leaves every
    part of the state untouched. ``reset()`` forgets the state; the counters below count
    over the estimator's life and are kept.

    The last three attributes below count work done, that of rolled-back samples included.

    With the compiled kernel, the common case of :meth:`feed` runs in C (the extension's
    ``FastPath``, the state then held there and handed back to Python only when the
    reference path has to run: a rejection, a run's first two samples, a loop closing in a
    warm-up trial); the results are bit-identical to the Python reference
    (test/test_kernel.py). :meth:`feed_block` feeds arrays of samples with no Python per
    handled sample.

    Attributes
    ----------
    config : EstimatorConfig
        The settings in use (``reset(config)`` replaces them).
    kernel : str
        The kernel that runs, 'compiled' or 'python' (the ``kernel`` setting resolved by
        :func:`satphase.core.kernel.resolve_kernel` at each ``reset``).
    accepted : int
        Samples accepted (a sample rolled back after an integration failure is not).
    rejections : dict[str, int]
        Rejected samples by reason code (``REASON_*`` of :mod:`satphase.core.types`).
    last_stamp_ns : int or None
        Stamp of the last accepted sample since the last reset, None before one.
    loops_closed : int
        Events of Pi reported: closed loops and open arcs (``LoopEvent.kind``).
    last_loop : LoopEvent or None
        The last event reported.
    substeps : int
        Integration substeps the step-size control accepted.
    rejected_substeps : int
        Integration substeps it rejected (retried shorter).
    gauge_changes : int
        Moves of the solid-angle gauge (the Dirac string) away from the Pi curve.
    """

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        # The compiled estimator's state (None: the Python kernel), set by reset().
        self._fast: _FastPath | None = None
        self._accepted = 0
        self.rejections: dict[str, int] = {}
        self.loops_closed = 0
        self.last_loop: LoopEvent | None = None
        self._substeps = 0
        self._rejected_substeps = 0
        self._gauge_changes = 0
        self.last_stamp_ns: int | None = None
        self._cache = WeightCache()
        self._fast_owns = False     # the C state is the authoritative one
        # Loops the compiled path closed (through _close_from_c): (sample index, event), and
        # what to restore if that sample is then not handled after all.
        self._fast_events: list[tuple[int, LoopEvent]] = []
        self._close_undo: tuple[int, LoopRecord | None, int, LoopEvent | None, int] | None = None
        self.reset(config)

    # The work counters: those of the compiled path are added when read.
    @property
    def accepted(self) -> int:
        """Samples accepted (see the class docstring)."""
        self._take_work()
        return self._accepted

    @accepted.setter
    def accepted(self, value: int) -> None:
        self._take_work()
        self._accepted = value

    @property
    def substeps(self) -> int:
        """Integration substeps the step-size control accepted."""
        self._take_work()
        return self._substeps

    @substeps.setter
    def substeps(self, value: int) -> None:
        self._take_work()
        self._substeps = value

    @property
    def rejected_substeps(self) -> int:
        """Integration substeps the step-size control rejected."""
        self._take_work()
        return self._rejected_substeps

    @rejected_substeps.setter
    def rejected_substeps(self, value: int) -> None:
        self._take_work()
        self._rejected_substeps = value

    @property
    def gauge_changes(self) -> int:
        """Moves of the solid-angle gauge."""
        self._take_work()
        return self._gauge_changes

    @gauge_changes.setter
    def gauge_changes(self, value: int) -> None:
        self._take_work()
        self._gauge_changes = value

    # ------------------------------------------------------------------ public API
    def reset(self, config: EstimatorConfig | None = None) -> None:
        """Forget the state (the counters are kept); the next accepted sample re-initialises.

        ``config``: new settings, else the current ones are kept.
        """
        if config is not None:
            self.config = config
        self._take_work()
        # The requested kernel is resolved here, as the estimator is built (ParameterError
        # for 'compiled' without the extension; 'auto' may fall back, with one notice).
        self.kernel = resolve_kernel(self.config.kernel)
        self._stepper = AdaptiveStepper(self.config.integrator, self.config.integration_tolerance,
                                        step_functions(self.kernel))
        self._order = self.config.interpolation_order
        self._lookahead = min(self.config.interpolation_lookahead, max(self._order - 2, 0))
        self._fast = self._new_fast_path()
        self._fast_owns = False
        self._rules = rule_set(self.kernel)
        self._samples: deque[_Sample] = deque(maxlen=self._order + self._lookahead + 1)
        self._first_index = 0           # absolute index of self._samples[0]
        self._count = 0                 # samples in the current run (absolute count)
        self._next_end = 1              # absolute index of the next interval end to integrate
        self._origin_ns: int | None = None
        self._attitude: Quaternion = (0.0, 0.0, 0.0, 1.0)
        self._momentum: Vector3 = (0.0, 0.0, 0.0)
        self._spatial: Vector3 = (0.0, 0.0, 0.0)
        self._norm = 0.0
        self._time = 0.0
        self._step_guess: float | None = None
        # Dense output: the current interval's context and the list its substeps go to.
        self._dense: tuple[DenseInterval, list[DenseStep]] = (_NO_INTERVAL, [])
        self._loop: LoopRecord | None = None
        self._energy = 0.0
        self.last_stamp_ns = None
        # The state at the run's first sample, held back until the first interval has been
        # vetted: a first sample that no interval can cross never reaches an output.
        self._initial_output: StateOutput | None = None

    @property
    def initialized(self) -> bool:
        """True once a first sample has set the initial state."""
        return self._origin_ns is not None

    @property
    def spatial_momentum(self) -> Vector3:
        """L (inertial frame, kg m^2/s), constant once initialised."""
        return self._spatial

    def feed(self, sample: TelemetrySample, need_substeps: bool = True) -> FeedResult:
        """Validate and integrate one sample; see :class:`FeedResult`.

        ``need_substeps``: whether the result must carry its substeps (the dense output of
        satphase.core.measured); False: it carries none, and the compiled path can run.
        """
        if not need_substeps:
            if self._fast is not None:
                fast_result = self._feed_fast(sample)
                if fast_result is not None:
                    return fast_result
            result = self._feed_reference(sample)
            result.substeps = []
            return result
        return self._feed_reference(sample)

    def _feed_reference(self, sample: TelemetrySample) -> FeedResult:
        self._pull()
        problem, inertia, internal, moments = _inspect(sample, self.config.triangle_tolerance)
        if problem is None and self.last_stamp_ns is not None and \
                sample.stamp_ns <= self.last_stamp_ns:
            problem = (REASON_OUT_OF_ORDER,
                       f'stamp {sample.stamp_ns} ns is not after the last accepted '
                       f'{self.last_stamp_ns} ns')
        if problem is not None:
            reason, detail = problem
            self.rejections[reason] = self.rejections.get(reason, 0) + 1
            return FeedResult(False, reason, detail)
        snapshot = self._snapshot()
        origin_ns = self._origin_ns
        self.accepted += 1
        self.last_stamp_ns = sample.stamp_ns
        result = FeedResult(True)
        entry: _Sample | None = None
        try:
            entry = self._prepare(sample.stamp_ns, inertia, internal, moments)
            if origin_ns is None:
                self._initialise(entry, sample, result)
            else:
                self._append_and_integrate(entry, result)
            self._check_finite()
        except _ARITHMETIC_FAILURES as err:
            # Transactional: the sample is rejected and the state is as before it came.
            self._restore(snapshot)
            self._origin_ns = origin_ns
            self.rejections[REASON_INTEGRATION_FAILED] = \
                self.rejections.get(REASON_INTEGRATION_FAILED, 0) + 1
            detail = _failure_detail(err)
            if entry is None or origin_ns is None or self._count != 1 or \
                    self._first_sample_integrates(sample.stamp_ns):
                return FeedResult(False, REASON_INTEGRATION_FAILED, detail)
            # The run's first interval failed and its first sample cannot be integrated even
            # on its own: that sample is to blame. It is withdrawn (it produced no output
            # yet) and the run restarts at this one, as if the first had been rejected.
            return self._restart_at(entry, sample, detail)
        self._release_initial_output(result)
        return result

    # ------------------------------------------------------------------ the compiled path
    def _new_fast_path(self) -> _FastPath | None:
        module = fast_path_module(self.kernel)
        if module is None or tuple(module.LOOP_LAYOUT) != rules.LOOP_LAYOUT:
            return None
        config = self.config
        return module.new_fast_path(
            self._order, self._lookahead, _INTEGRATOR_CODES[config.integrator],
            float(config.integration_tolerance), int(config.max_substeps),
            float(config.loop_closure_fraction), float(config.open_arc_periods),
            float(config.triangle_tolerance), float(config.internal_momentum_zero))

    def _take_work(self) -> None:
        """Add the compiled path's work counters to the Python ones."""
        fast = self._fast
        if fast is not None:
            accepted, substeps, rejected, gauge = fast.take_work()
            self._accepted += accepted
            self._substeps += substeps
            self._rejected_substeps += rejected
            self._gauge_changes += gauge

    def _push(self) -> bool:
        """Hand the state to the compiled path (False where it cannot take it: before a
        run's first interval has been vetted, with the state at its first sample held back)."""
        fast = self._fast
        origin = self._origin_ns
        if fast is None or origin is None or self._initial_output is not None or \
                self._count < 2 or self.last_stamp_ns is None:
            return False
        loop = self._loop
        stepper = self._stepper
        step_guess = self._step_guess
        fast.load(origin, self._spatial, self._norm,
                  (*self._attitude, *self._momentum, self._time,
                   0.0 if step_guess is None else step_guess, self._energy),
                  (self._count, self._first_index, self._next_end, self.last_stamp_ns,
                   _TABLEAU_CODES[stepper.tableau.name], step_guess is not None),
                  [(e.stamp_ns, e.fields, e.separatrix_inverse, e.internal_norm, e.moments)
                   for e in self._samples],
                  None if loop is None else tuple(loop.values))
        self._fast_owns = True
        return True

    def _pull(self) -> None:
        """Take the state back from the compiled path (before Python works on it)."""
        if not self._fast_owns:
            return
        self._fast_owns = False
        fast = self._fast
        assert fast is not None
        self._take_work()
        d, i, ring, loop = fast.dump()
        self._attitude = (d[0], d[1], d[2], d[3])
        self._momentum = (d[4], d[5], d[6])
        self._count, self._first_index, self._next_end, self.last_stamp_ns, tableau, \
            has_guess = i
        self._time, self._energy = d[7], d[9]
        self._step_guess = d[8] if has_guess else None
        stepper = self._stepper
        stepper.tableau, stepper.step, stepper._exponent = stepper._choices[
            _TABLEAU_NAMES[tableau]]
        self._samples.clear()
        self._samples.extend(_Sample(stamp, fields, separatrix, norm, moments)
                             for stamp, fields, separatrix, norm, moments in ring)
        if loop is not None:
            assert self._loop is not None
            self._loop.values[:] = loop

    def _close_from_c(self, index: int, kind: int, vector: tuple[float, ...],
                      attitude: Quaternion, momentum: Vector3, time: float, energy: float,
                      entry: tuple[Any, ...]) -> tuple[float, ...] | None:
        """The compiled path met a loop's return (``kind`` 0) or an open arc (1) in sample
        ``index`` at this state: _close_loop, as the reference does there. Returns the next
        loop's record for C, or None (then C does not handle the sample)."""
        undo = self._close_undo
        if undo is None or undo[0] != index:
            self._close_undo = (index, self._loop, self.loops_closed, self.last_loop,
                                len(self._fast_events))
        loop = self._loop
        if loop is None:
            return None
        loop.values[:] = vector
        self._attitude, self._momentum, self._time, self._energy = attitude, momentum, time, \
            energy
        result = FeedResult(True)
        try:
            self._close_loop(_Sample(*entry), result, KIND_LOOP if kind == 0 else KIND_OPEN_ARC)
        except _ARITHMETIC_FAILURES:
            return None
        self._fast_events.extend((index, event) for event in result.loops)
        assert self._loop is not None
        return tuple(self._loop.values)

    def _undo_closes(self, index: int) -> None:
        """Sample ``index`` was not handled: forget the loops closed in it."""
        undo = self._close_undo
        self._close_undo = None
        if undo is not None and undo[0] == index:
            _, self._loop, self.loops_closed, self.last_loop, kept = undo
            del self._fast_events[kept:]

    def _vet_pending_nodes(self) -> None:
        """Tell the compiled path which nodes of the stencil it met to keep (all of them
        unless a gap, or a run's first intervals, make it ill conditioned)."""
        fast = self._fast
        assert fast is not None
        nodes = fast.pending_nodes()
        fast.add_nodes(nodes, conditioned_stencil(nodes))

    def _feed_fast(self, sample: TelemetrySample) -> FeedResult | None:
        """feed() by the compiled path, or None where the reference has to run."""
        fast = self._fast
        assert fast is not None
        if not self._fast_owns and not self._push():
            return None
        self._close_undo = None
        # A sample may meet several new stencils (the first full stencil's: one per
        # interval it integrates); each is vetted, then the sample fed again.
        for _ in range(_NODE_ROUNDS):
            out = fast.feed(sample.stamp_ns, sample.inertia, sample.internal_momentum,
                            self._close_from_c)
            if out.__class__ is not int:
                break
            self._undo_closes(-1)
            if out != _NODES:
                return None
            self._vet_pending_nodes()
        else:
            return None
        self.last_stamp_ns = sample.stamp_ns
        result = FeedResult(True)
        result.states.extend(StateOutput(*state) for state in out)
        if self._fast_events:
            result.loops.extend(event for _, event in self._fast_events)
            self._fast_events.clear()
        return result

    def feed_block(self, stamps: npt.ArrayLike, inertia: npt.ArrayLike,
                   internal: npt.ArrayLike, need_substeps: bool = False) -> BlockResult:
        """Feed N samples from arrays: ``stamps`` int64[N] (ns), ``inertia`` float64[N, 6]
        (ixx, ixy, ixz, iyy, iyz, izz, kg m^2), ``internal`` float64[N, 3] (L_o, kg m^2/s).

        Exactly what ``feed`` of each sample in turn gives (:meth:`BlockResult.feed_results`),
        with no Python per sample the compiled path handles. ``need_substeps``: whether the
        results must carry their substeps (then every sample takes the reference path).
        """
        stamp_array, inertia_array, internal_array = block_arrays(stamps, inertia, internal)
        return self._feed_block(stamp_array, inertia_array, internal_array, need_substeps,
                                None)

    def _fast_records(self, stamps: npt.NDArray[np.int64], attitude: npt.NDArray[np.float64],
                      momentum: npt.NDArray[np.float64], omega: npt.NDArray[np.float64],
                      index: npt.NDArray[np.int64], start: int, stop: int
                      ) -> list[tuple[int, FeedResult]]:
        """The records of the samples whose loops the compiled path closed (rows start to
        stop of the block's outputs so far)."""
        records: list[tuple[int, FeedResult]] = []
        rows = index[start:stop]    # nondecreasing: the outputs come in sample order
        for sample, event in self._fast_events:
            if records and records[-1][0] == sample:
                records[-1][1].loops.append(event)
                continue
            result = FeedResult(True, loops=[event])
            first, last = np.searchsorted(rows, (sample, sample + 1)).tolist()
            for row in range(start + first, start + last):
                a, m, w = attitude[row].tolist(), momentum[row].tolist(), omega[row].tolist()
                result.states.append(StateOutput(int(stamps[row]), (a[0], a[1], a[2], a[3]),
                                                 (m[0], m[1], m[2]), (w[0], w[1], w[2])))
            records.append((sample, result))
        self._fast_events.clear()
        return records

    def _feed_block(self, stamps: npt.NDArray[np.int64], inertia: npt.NDArray[np.float64],
                    internal: npt.NDArray[np.float64], need_substeps: bool,
                    originals: Sequence[TelemetrySample] | None) -> BlockResult:
        n = stamps.shape[0]
        size = n + 8
        out_stamps = np.empty(size, dtype=np.int64)
        out_att = np.empty((size, 4))
        out_mom = np.empty((size, 3))
        out_omega = np.empty((size, 3))
        out_index = np.empty(size, dtype=np.int64)
        records: list[tuple[int, FeedResult]] = []
        fast = None if need_substeps else self._fast
        i = pos = 0
        while i < n:
            if fast is not None and (self._fast_owns or self._push()):
                start, start_pos = i, pos
                self._close_undo = None
                i, pos, status = fast.feed_block(stamps, inertia, internal, i, out_stamps,
                                                 out_att, out_mom, out_omega, out_index, pos,
                                                 self._close_from_c)
                if i > start:
                    self.last_stamp_ns = int(stamps[i - 1])
                self._undo_closes(i)
                if self._fast_events:
                    records.extend(self._fast_records(out_stamps, out_att, out_mom, out_omega,
                                                      out_index, start_pos, pos))
                if status == _NODES:
                    self._vet_pending_nodes()
                    continue
                if status == _FULL:
                    size *= 2
                    out_stamps, out_att, out_mom, out_omega, out_index = (
                        np.resize(a, (size,) + a.shape[1:]) for a in
                        (out_stamps, out_att, out_mom, out_omega, out_index))
                    continue
                if i >= n:
                    break
            sample = originals[i] if originals is not None else TelemetrySample(
                int(stamps[i]), tuple(inertia[i].tolist()), tuple(internal[i].tolist()))
            result = self._feed_reference(sample)
            if not need_substeps:
                result.substeps = []
            if pos + len(result.states) > size:
                size = 2 * size + len(result.states)
                out_stamps, out_att, out_mom, out_omega, out_index = (
                    np.resize(a, (size,) + a.shape[1:]) for a in
                    (out_stamps, out_att, out_mom, out_omega, out_index))
            for state in result.states:
                out_stamps[pos] = state.stamp_ns
                out_att[pos] = state.attitude
                out_mom[pos] = state.body_momentum
                out_omega[pos] = state.angular_velocity
                out_index[pos] = i
                pos += 1
            if not _plain(result):
                records.append((i, result))
            i += 1
        return BlockResult(out_stamps[:pos].copy(), out_att[:pos].copy(), out_mom[:pos].copy(),
                           out_omega[:pos].copy(), out_index[:pos].copy(), records)

    def _restart_at(self, entry: _Sample, sample: TelemetrySample, detail: str) -> FeedResult:
        withdrawn = self._samples[0].stamp_ns
        self.reset()
        self.last_stamp_ns = sample.stamp_ns
        result = FeedResult(True, withdrawn=(
            withdrawn, f'the first sample of a run: no interval from it can be integrated '
            f'({detail})'))
        self._initialise(entry, sample, result)
        return result

    def _release_initial_output(self, result: FeedResult) -> None:
        if self._initial_output is not None and self._count >= 2:
            result.states.insert(0, self._initial_output)
            self._initial_output = None

    def _check_finite(self) -> None:
        """Raise IntegrationError if the state is not finite (never output a NaN state)."""
        a, m = self._attitude, self._momentum
        if not math.isfinite(a[0] + a[1] + a[2] + a[3] + m[0] + m[1] + m[2] + self._energy):
            raise IntegrationError('the integration did not stay finite')

    def finish(self) -> FeedResult:
        """End of stream: integrate the intervals a look-ahead was holding back."""
        self._pull()
        result = FeedResult(True)
        if self._initial_output is not None:   # a run of one sample
            result.states.append(self._initial_output)
            self._initial_output = None
        while self._origin_ns is not None and self._next_end <= self._count - 1:
            snapshot = self._snapshot()
            interval = FeedResult(True)   # merged only if the interval succeeds
            try:
                self._integrate_interval(self._next_end, self._count - 1, interval)
                self._check_finite()
            except _ARITHMETIC_FAILURES as err:
                self._restore(snapshot)
                self.rejections[REASON_INTEGRATION_FAILED] = \
                    self.rejections.get(REASON_INTEGRATION_FAILED, 0) + 1
                result.reason, result.detail = REASON_INTEGRATION_FAILED, _failure_detail(err)
                break
            result.states.extend(interval.states)
            result.loops.extend(interval.loops)
            result.substeps.extend(interval.substeps)
            self._next_end += 1
        return result

    def run(self, samples: Iterable[TelemetrySample]
            ) -> tuple[list[StateOutput], list[LoopEvent]]:
        """Feed every sample, then finish; returns all states and loops (for offline use)."""
        items = list(samples)
        states: list[StateOutput] = []
        loops: list[LoopEvent] = []
        arrays = None
        if items and self._fast is not None:
            try:
                arrays = block_arrays([s.stamp_ns for s in items], [s.inertia for s in items],
                                      [s.internal_momentum for s in items])
            except SatphaseError:
                arrays = None   # not numbers, or ragged: each sample is judged on its own
        if arrays is not None:
            block = self._feed_block(*arrays, False, items)
            states.extend(block.states())
            for _, record in block.records:
                loops.extend(record.loops)
        else:
            for sample in items:
                out = self.feed(sample, need_substeps=False)
                states.extend(out.states)
                loops.extend(out.loops)
        out = self.finish()
        states.extend(out.states)
        loops.extend(out.loops)
        return states, loops

    # ------------------------------------------------------------------ bookkeeping
    def _append_and_integrate(self, entry: _Sample, result: FeedResult) -> None:
        if len(self._samples) == self._samples.maxlen:
            self._first_index += 1  # the deque drops its oldest sample on this append
        self._samples.append(entry)
        self._count += 1
        # Warm-up: the first intervals wait until a full stencil of samples is in (a one-time
        # latency of order - 2 samples), so they get the same order as every later interval;
        # a 2-point (linear) first interval alone would cost ~1e-6 rad at 10 Hz.
        if self._count >= self._order:
            while self._next_end <= self._count - 1 - self._lookahead:
                self._integrate_interval(self._next_end, self._count - 1, result)
                self._next_end += 1
        elif self._next_end == 1:
            self._vet_newest_interval()

    def _trial(self, end: int, last: int) -> None:
        """Integrate interval ``end`` over the stencil ending at ``last``, then undo it all
        (the work counters included): raises as the integration would."""
        snapshot = self._snapshot()
        work = (self.substeps, self.rejected_substeps, self.gauge_changes)
        try:
            self._integrate_interval(end, last, FeedResult(True))
            self._check_finite()
        finally:
            self._restore(snapshot)
            self.substeps, self.rejected_substeps, self.gauge_changes = work

    def _vet_newest_interval(self) -> None:
        """Warm-up (before the first full stencil): try the newest interval over the
        samples there are, so that a sample no interval can cross is rejected when it comes,
        not blamed later on the good samples after it."""
        self._trial(self._count - 1, self._count - 1)

    def _first_sample_integrates(self, stamp_ns: int) -> bool:
        """Whether the run's only sample, held constant up to ``stamp_ns``, integrates."""
        first = self._samples[0]
        self._samples.append(replace(first, stamp_ns=stamp_ns))
        self._count += 1
        try:
            self._trial(1, 1)
        except _ARITHMETIC_FAILURES:
            return False
        finally:
            self._samples.pop()
            self._count -= 1
        return True

    def _snapshot(self) -> _Snapshot:
        loop = self._loop
        return _Snapshot(self._attitude, self._momentum, self._time, self._step_guess,
                         self._energy, loop.copy() if loop is not None else None,
                         self._next_end, self._count, self._first_index, tuple(self._samples),
                         self.last_stamp_ns, self.accepted, self.loops_closed, self.last_loop,
                         self._initial_output)

    def _restore(self, snapshot: _Snapshot) -> None:
        self._attitude = snapshot.attitude
        self._momentum = snapshot.momentum
        self._time = snapshot.time
        self._step_guess = snapshot.step_guess
        self._energy = snapshot.energy
        self._loop = snapshot.loop
        self._next_end = snapshot.next_end
        self._count = snapshot.count
        self._first_index = snapshot.first_index
        self._samples.clear()
        self._samples.extend(snapshot.samples)
        self.last_stamp_ns = snapshot.last_stamp_ns
        self.accepted = snapshot.accepted
        self.loops_closed = snapshot.loops_closed
        self.last_loop = snapshot.last_loop
        self._initial_output = snapshot.initial_output

    @staticmethod
    def _prepare(stamp_ns: int, inertia: Inertia6, internal: Vector3,
                 moments: tuple[float, float, float]) -> _Sample:
        fields = [0.0] * 9
        separatrix_inverse, internal_norm = rules.sample_fields(inertia, internal, moments[1],
                                                                fields)
        return _Sample(stamp_ns, tuple(fields), separatrix_inverse, internal_norm, moments)

    def _initialise(self, entry: _Sample, sample: TelemetrySample, result: FeedResult) -> None:
        config = self.config
        attitude = quat_normalize(cast(Quaternion, config.initial_attitude))
        spatial: Sequence[float]
        if config.initial_angular_velocity:
            inertia = cast(Inertia6, tuple(float(v) for v in sample.inertia))
            momentum = symmetric_apply(inertia, cast(Vector3, config.initial_angular_velocity))
            lo = sample.internal_momentum
            momentum = (momentum[0] + lo[0], momentum[1] + lo[1], momentum[2] + lo[2])
            spatial = quat_rotate(attitude, momentum)
        else:
            spatial = config.angular_momentum
        self._origin_ns = sample.stamp_ns
        self._attitude = attitude
        self._spatial = cast(Vector3, tuple(float(c) for c in spatial))
        self._norm = math.sqrt(sum(c * c for c in self._spatial))
        self._momentum = quat_rotate_inverse(attitude, self._spatial)
        self._time = 0.0
        self._samples.clear()
        self._samples.append(entry)
        self._first_index = 0
        self._count = 1
        self._next_end = 1
        omega, energy = _omega_energy(entry.fields, self._momentum)
        self._energy = energy
        self._start_loop(sample.stamp_ns, energy, entry)
        self._initial_output = StateOutput(sample.stamp_ns, attitude, self._momentum, omega)

    def _start_loop(self, stamp_ns: int, energy: float, entry: _Sample) -> None:
        """Start the next loop at the current state (``entry``: the sample ahead of it)."""
        if self._norm <= 0.0:
            self._loop = None  # L = 0: no phase, purely geometric motion (no loops)
            return
        previous = self._loop
        if previous is None:
            index = 0
            speed = LoopRecord.speed_at(entry.fields, self._momentum)
            bound_rate = speed_bound_rate(entry, self._norm)
        else:   # the state where the previous event ended
            index, speed, bound_rate = previous.index + 1, previous.speed, previous.bound_rate
        self._loop = LoopRecord(index, self._time, stamp_ns, self._attitude, self._momentum,
                                self._norm, energy, entry, speed, bound_rate,
                                self.config.internal_momentum_zero, previous)

    # ------------------------------------------------------------------ integration
    def _stencil(self, end: int, last: int) -> tuple[list[_Sample], int]:
        first = max(0, last - self._order + 1)
        lo = first - self._first_index
        stencil = [self._samples[i] for i in range(lo, last - self._first_index + 1)]
        return stencil, end - 1 - first

    def _integrate_interval(self, end: int, last: int, result: FeedResult) -> None:
        """Integrate from sample ``end - 1`` to ``end`` (absolute indices), interpolating
        over the stencil that ends at sample ``last``."""
        origin_ns = self._origin_ns
        assert origin_ns is not None
        stencil, left = self._stencil(end, last)
        t_left_ns = stencil[left].stamp_ns
        t_right_ns = stencil[left + 1].stamp_ns
        span_ns = t_right_ns - t_left_ns
        nodes = tuple((s.stamp_ns - t_left_ns) / span_ns for s in stencil)
        kept = conditioned_stencil(nodes)
        if len(kept) < len(nodes):   # a gap in the telemetry: lower the order, stay sane
            nodes = tuple(nodes[i] for i in kept)
            left = kept.index(left)
            stencil = [stencil[i] for i in kept]
        values = [f for s in stencil for f in s.fields]
        span = span_ns * NS
        t_left = (t_left_ns - origin_ns) * NS
        speed = rules.interval_speed(stencil[left].fields, self._momentum)
        stepper = self._stepper
        stepper.begin_interval(span, speed)
        c = stepper.tableau.c
        # Dense output (satphase.core.measured re-steps a substep to any stamp inside it):
        # the interval's context; its substeps go to the result, so they roll back with it.
        context: DenseInterval = (origin_ns, t_left, span, nodes, values, stepper.step, c,
                                  self._spatial, self._norm, self._rules.stage_rows)
        self._dense = (context, result.substeps)
        if self._step_guess is None:
            self._step_guess = stepper.first_step(span, speed)
        st = [*self._attitude, *self._momentum, self._time, self._energy, self._step_guess,
              *_INTERVAL_START]
        tab = _TABLEAU_CODES[stepper.tableau.name]
        # The rest of rules.interval_steps' arguments, after (st, L, has_loop).
        arguments = (nodes, len(nodes), values, self._cache.get(nodes, (0.0, 1.0), c), c,
                     len(c), tab, stepper.exponent, span,
                     t_left, (t_right_ns - origin_ns) * NS, stepper.tolerance,
                     self.config.loop_closure_fraction, self.config.max_substeps,
                     self._norm or 1.0, self._spatial, True)
        right_entry = stencil[left + 1]
        while True:
            loop = self._loop
            status = self._rules.interval_steps(
                st, loop.values if loop is not None else _NO_LOOP, loop is not None, *arguments)
            self._take_interval_state(st)
            if status == rules.INTERVAL_DONE:
                break
            if status in (rules.INTERVAL_COMMITTED, rules.INTERVAL_RETURNED):
                result.substeps.append((st[rules.S_START_TIME], st[rules.S_TIME],
                                        _quaternion(st, rules.S_START_ATTITUDE),
                                        _vector(st, rules.S_START_MOMENTUM), context))
                if status == rules.INTERVAL_RETURNED:
                    self._close_loop(right_entry, result)
                continue
            if status == rules.INTERVAL_TOO_MANY_SUBSTEPS:
                raise IntegrationError(f'more than max_substeps={self.config.max_substeps} '
                                       'substeps in one telemetry interval')
            assert loop is not None
            self._root_failed(nodes, values, c, tab, span, st, loop)
        omega, energy = _omega_energy(right_entry.fields, self._momentum)
        loop = self._loop
        if loop is not None:
            loop.add_sample(self._time, self._momentum, energy, right_entry)
            if rules.open_arc_due(loop.values, self.config.open_arc_periods):
                self._close_loop(right_entry, result, KIND_OPEN_ARC)
        result.states.append(StateOutput(t_right_ns, self._attitude, self._momentum, omega))

    def _take_interval_state(self, st: list[float]) -> None:
        """The state, and the work counted, from rules.interval_steps' record ``st`` (its
        counters then start again from 0)."""
        self._attitude = _quaternion(st, rules.S_ATTITUDE)
        self._momentum = _vector(st, rules.S_MOMENTUM)
        self._time = st[rules.S_TIME]
        self._energy = st[rules.S_ENERGY]
        self._step_guess = st[rules.S_STEP_GUESS]
        self.substeps += int(st[rules.S_ACCEPTED])
        self.rejected_substeps += int(st[rules.S_REJECTED])
        self.gauge_changes += int(st[rules.S_GAUGE_CHANGES])
        st[rules.S_ACCEPTED] = st[rules.S_REJECTED] = st[rules.S_GAUGE_CHANGES] = 0.0

    def _root_failed(self, nodes: tuple[float, ...], values: list[float],
                     c: tuple[float, ...], tab: int, span: float, st: list[float],
                     loop: LoopRecord) -> None:
        """Raise what scipy.optimize.brentq (whose steps rules.return_root repeats) raises
        where the loop's return was not located in the step of size st[S_STEP] from
        st[S_S] (interval time; tableau code ``tab``, stage nodes ``c``)."""
        from scipy.optimize import brentq
        attitude, momentum = self._attitude, self._momentum

        def g_of(tau: float) -> float:
            return float(self._rules.return_g(tab, nodes, len(nodes), values, c, len(c),
                                              st[rules.S_S], span, tau, attitude, momentum,
                                              self._spatial, self._norm or 1.0, loop.values))

        brentq(g_of, 0.0, st[rules.S_STEP], xtol=ROOT_XTOL, rtol=ROOT_RTOL,
               maxiter=ROOT_MAXITER)
        raise IntegrationError('the loop return was not located in its substep')

    def _close_loop(self, entry: _Sample, result: FeedResult, kind: str = KIND_LOOP) -> None:
        """End the loop at the current state as ``kind`` (a return, or an open arc) and start
        the next one there (``entry``: the sample at or after the current time)."""
        loop = self._loop
        assert loop is not None and self._origin_ns is not None
        event = loop.close(self._attitude, self._momentum, self._spatial, self._time,
                           self._origin_ns, self.config.internal_momentum_zero, self._energy,
                           entry, kind)
        result.loops.append(event)
        self.loops_closed += 1
        self.last_loop = event
        self._start_loop(event.end_ns, self._energy, entry)
