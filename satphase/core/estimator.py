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
import operator
import struct
from array import array
from bisect import bisect_left
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from satphase.core import rules
from satphase.core.config import EstimatorConfig
from satphase.core.constants import (INERTIA_MAX, INERTIA_MIN, INTERNAL_MOMENTUM_MAX, ROOT_MAXITER,
                                     ROOT_RTOL, ROOT_XTOL)
from satphase.core.dense import DenseFunctions, DenseLog
from satphase.core.inertia import symmetric_apply
from satphase.core.integrator import TABLEAU_NAMES, TABLEAUS, AdaptiveStepper
from satphase.core.interpolation import conditioned_stencil
from satphase.core.kernel import fast_path_module, resolve_kernel, rule_set, step_functions
from satphase.core.loops import LoopRecord, speed_bound_rate
from satphase.core.rotation import quat_normalize, quat_rotate, quat_rotate_inverse
from satphase.core.types import (KIND_LOOP, KIND_OPEN_ARC, REASON_INTEGRATION_FAILED,
                                 REASON_NON_FINITE, REASON_NOT_POSITIVE_DEFINITE,
                                 REASON_OUT_OF_ORDER, REASON_OUT_OF_RANGE,
                                 REASON_TRIANGLE_INEQUALITY, DenseStep, FeedResult, Inertia6,
                                 LoopEvent, Quaternion, StateOutput, TelemetrySample, Vector3)
from satphase.errors import IntegrationError, SatphaseError

__all__ = ['AttitudeEstimator', 'BlockResult', 'EstimatorSnapshot', 'block_arrays']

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


#: The stamps the compiled rules take (their ints are C's: the differences of two stay
#: inside them); ROS stamps (int32 seconds) lie well inside. Others: the interpreted rules.
_STAMP_MAX = 2 ** 62
_STAMP_MIN = -_STAMP_MAX
# (Read per sample: as module globals.)
_FEED_DONE = rules.FEED_DONE
_C_DENSE = rules.C_DENSE
_O_N = rules.O_N
#: The first output row's O_N floats (attitude x, y, z, w; Pi; omega_B) as one tuple, read
#: from a buffer of the compiled rules (array.array, numpy) in one call.
_first_state = struct.Struct(f'={_O_N}d').unpack_from
# (Read per loop, by _close_loop.)
_S_ATTITUDE, _S_MOMENTUM, _S_TIME, _S_ENERGY = rules.S_ATTITUDE, rules.S_MOMENTUM, \
    rules.S_TIME, rules.S_ENERGY
_E_NORM, _E_SPATIAL, _N_ORIGIN = rules.E_NORM, rules.E_SPATIAL, rules.N_ORIGIN
_L_SPEED, _L_BOUND_RATE = rules.L_SPEED, rules.L_BOUND_RATE
#: The output rows of one sample's feed (at most a ring of intervals, and the first state).
_ONE_ROWS = rules.RING_CAP + 2
#: The dense log's first size: substeps and interval contexts (grown as needed).
_DENSE_ROWS = 64
_DENSE_CONTEXTS = 16
assert (rules.P_NEXT, rules.P_POS) == (0, 1)


_Problem = tuple[str, str]


def _failure_detail(err: Exception) -> str:
    return str(err) if isinstance(err, IntegrationError) else \
        f'the arithmetic failed ({type(err).__name__}: {err})'


_NO_VALUES = ((0.0,) * 6, (0.0,) * 3, (0.0,) * 3)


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


_INTEGRATOR_CODES = {'dop853': 0, 'dopri5': 1, 'auto': 2}
_TABLEAU_CODES = {name: code for code, name in enumerate(TABLEAU_NAMES)}


@dataclass
class BlockResult:
    """What :meth:`AttitudeEstimator.feed_block` produced: exactly what feeding its samples
    one by one gives.

    ``stamps`` (int64[M], ns), ``attitude`` (float64[M, 4], x y z w), ``momentum`` and
    ``omega`` (float64[M, 3]): every state, in output order; ``sample_index`` (int64[M]):
    the sample whose feed produced it. ``records``: (sample index, FeedResult) of the
    samples whose result had anything besides its states and substeps (a rejection, loops,
    a withdrawn sample, a reason); their states are in the arrays too. ``substeps``: every
    committed substep of the block (with ``need_substeps``), in order
    (:class:`~satphase.core.dense.DenseLog`, whose ``samples()`` are the block's samples).
    """

    stamps: npt.NDArray[np.int64]
    attitude: npt.NDArray[np.float64]
    momentum: npt.NDArray[np.float64]
    omega: npt.NDArray[np.float64]
    sample_index: npt.NDArray[np.int64]
    records: list[tuple[int, FeedResult]]
    substeps: Sequence[DenseStep] = ()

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
        if isinstance(self.substeps, DenseLog):
            for index in sorted(set(self.substeps.samples().tolist())):
                results[index].substeps = self.substeps.of_sample(index)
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


@dataclass(frozen=True)
class EstimatorSnapshot:
    """The whole state of an :class:`AttitudeEstimator` (:meth:`AttitudeEstimator.snapshot`):
    the record (rules' ``N``, ``E``, ``L`` and the ring ``RS``, ``RF``, ``RX``, as plain lists),
    the loop's Python half, the state at the run's first sample held back, and the counters.
    Either form restores it (:meth:`AttitudeEstimator.restore`) and goes on bit for bit."""

    record: tuple[tuple[float, ...] | tuple[int, ...], ...]
    loop: LoopRecord | None
    initial_output: StateOutput | None
    rejections: tuple[tuple[str, int], ...]
    loops_closed: int
    last_loop: LoopEvent | None


class _Work:
    """What Python added to the sample being fed (to its work copy): its loops and the
    loop's Python half (``loop``; ``trial_loop``: the warm-up trial's). Merged when the
    sample is committed, dropped if it fails."""

    __slots__ = ('index', 'loop', 'trial_loop', 'events')

    def __init__(self, index: int, loop: LoopRecord | None) -> None:
        self.index = index
        self.loop = loop
        self.trial_loop: LoopRecord | None = None
        self.events: list[LoopEvent] = []


class AttitudeEstimator:
    """Predicts R(t), Pi(t), omega_B(t) and per-loop phases from telemetry samples.

    Usage: ``feed(sample)`` for each sample in arrival order (or ``feed_block`` of arrays),
    ``finish()`` at the end of a stream (releases outputs held back by a look-ahead). A
    rejected sample leaves every part of the state untouched. ``reset()`` forgets the state;
    the counters below count over the estimator's life and are kept.

    The state is one record (:mod:`satphase.core.rules`: ``N``, ``E`` and the loop record
    ``L``, with their work and trial copies), which ``rules.feed`` advances sample by sample:
    interpreted (the Python kernel: lists) or compiled (numpy arrays, in place). Python does
    what the rules hand back: a run's first sample, a rejection's reason, the vetting of a
    new stencil, a loop's event, a gyrostat's frozen orbit, a failure's message. Both forms
    give bit-identical results (test/test_kernel.py); where the compiled form cannot go on
    (``FEED_FAILED``: where the interpreted one raises), the sample is fed again by the
    interpreted rules (:meth:`_feed_interpreted`, the one hand-over).

    The last three attributes below count work done, that of rolled-back samples included.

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
        self.rejections: dict[str, int] = {}
        self.loops_closed = 0
        self.last_loop: LoopEvent | None = None
        self._n: Any = None
        self._sets: Any = None
        self._compiled = False
        self._resume_compiled = False
        # The block's progress (rules.P_*), held through every change of the record: in
        # place for both forms (a compiled rule that fails leaves its progress there).
        self._p = array('q', [0] * rules.P_N)
        self._dense: Any = None     # the dense log's D and DC (rules), grown as needed
        self.reset(config)

    # ------------------------------------------------------------------ the counters
    def _counter(self, index: int) -> int:
        return int(self._n[index])

    @property
    def accepted(self) -> int:
        """Samples accepted (see the class docstring)."""
        return self._counter(rules.N_ACCEPTED)

    @property
    def substeps(self) -> int:
        """Integration substeps the step-size control accepted."""
        return self._counter(rules.N_SUBSTEPS)

    @property
    def rejected_substeps(self) -> int:
        """Integration substeps the step-size control rejected."""
        return self._counter(rules.N_REJECTED)

    @property
    def gauge_changes(self) -> int:
        """Moves of the solid-angle gauge."""
        return self._counter(rules.N_GAUGE)

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the last accepted sample since the last reset (None before one)."""
        n = self._n
        return int(n[rules.N_LAST_STAMP]) if n[rules.N_HAS_STAMP] else None

    # ------------------------------------------------------------------ public API
    def reset(self, config: EstimatorConfig | None = None) -> None:
        """Forget the state (the counters are kept); the next accepted sample re-initialises.

        ``config``: new settings, else the current ones are kept.
        """
        if config is not None:
            self.config = config
        config = self.config
        counters = [0] * 4 if self._n is None else \
            [int(v) for v in self._n[rules.N_ACCEPTED:rules.N_GAUGE + 1]]
        # The requested kernel is resolved here, as the estimator is built (ParameterError
        # for 'compiled' without the extension; 'auto' may fall back, with one notice).
        self.kernel = resolve_kernel(config.kernel)
        self._stepper = AdaptiveStepper(config.integrator, config.integration_tolerance,
                                        step_functions(self.kernel))
        self._rules = rule_set(self.kernel)
        self._dense_functions: DenseFunctions = (
            tuple(self._stepper._choices[name][1] for name in TABLEAU_NAMES),
            tuple(TABLEAUS[name].c for name in TABLEAU_NAMES), self._rules.stage_rows)
        module = fast_path_module(self.kernel)
        compiled = self._can_compile = module is not None and hasattr(module, 'rule_feed')
        self._order = config.interpolation_order
        self._lookahead = min(config.interpolation_lookahead, max(self._order - 2, 0))
        settings = [0.0] * rules.C_N
        settings[rules.C_ORDER] = float(self._order)
        settings[rules.C_LOOKAHEAD] = float(self._lookahead)
        settings[rules.C_CAP] = float(self._order + self._lookahead + 1)
        settings[rules.C_INTEGRATOR] = float(_INTEGRATOR_CODES[config.integrator])
        settings[rules.C_TOLERANCE] = float(config.integration_tolerance)
        settings[rules.C_MAX_SUBSTEPS] = float(config.max_substeps)
        settings[rules.C_CLOSURE] = float(config.loop_closure_fraction)
        settings[rules.C_OPEN_ARC] = float(config.open_arc_periods)
        settings[rules.C_TRIANGLE] = float(config.triangle_tolerance)
        settings[rules.C_INTERNAL_ZERO] = float(config.internal_momentum_zero)
        tableaus = [0.0] * (2 * rules.T_N)
        for code, name in enumerate(TABLEAU_NAMES):
            tab = TABLEAUS[name]
            base = code * rules.T_N
            tableaus[base + rules.T_ROWS] = float(len(tab.c))
            tableaus[base + rules.T_EXPONENT] = 1.0 / (tab.error_order + 1)
            tableaus[base + rules.T_C:base + rules.T_C + len(tab.c)] = tab.c
        self._settings, self._tableaus = settings, tableaus
        n = [0] * rules.N_N
        n[rules.N_ACCEPTED:rules.N_GAUGE + 1] = counters
        n[rules.N_TABLEAU] = _TABLEAU_CODES[self._stepper.tableau.name]
        n[rules.N_NEXT_END] = 1
        # Lists (the interpreted rules) or arrays (the compiled ones work on them in place).
        self._records_as(compiled, n, [0.0] * rules.E_N, [0.0] * rules.L_N,
                         ([0] * rules.RS_N, [0.0] * rules.RF_N, [0.0] * rules.RX_N))
        # The loop's Python half (its values are the record's L, copied in when used).
        self._loop: LoopRecord | None = None
        self._work: _Work | None = None
        # The state at the run's first sample, held back until the first interval has been
        # vetted: a first sample that no interval can cross never reaches an output.
        self._initial_output: StateOutput | None = None

    def _records_as(self, compiled: bool, n: Sequence[int], e: Sequence[float],
                    loop: Sequence[float], ring: tuple[Any, Any, Any]) -> None:
        """Hold the record (``n``, ``e``, ``loop``, the ``ring``'s RS, RF, RX) as the form
        ``compiled`` or not works on it; the work and trial copies and the node sets (a
        cache) go with it."""
        sets = self._sets
        if sets is None or len(sets) != rules.SETS_N or self._compiled != compiled:
            sets = [0.0] * rules.SETS_N if sets is None else _floats(sets)
        self._compiled = compiled
        if compiled:
            # array.array: buffers the compiled rules take in place (cheaper to hand over
            # than numpy's), whose elements Python reads as plain ints and floats.
            def ints(values: Sequence[int]) -> Any:
                return array('q', values)

            def floats(values: Sequence[float]) -> Any:
                return array('d', values)
            # The record's buffers bound once (_bind_args), not acquired at every call.
            self._feed_rule = self._rules.feed_bound
            self._finish_rule = self._rules.finish_feed_bound
        else:
            def ints(values: Sequence[int]) -> Any:
                return list(values)

            def floats(values: Sequence[float]) -> Any:
                return list(values)
            self._feed_rule = rules.feed
            self._finish_rule = rules.finish_feed
        self._n, self._e, self._l = ints(n), floats(e), floats(loop)
        self._rs, self._rf, self._rx = ints(ring[0]), floats(ring[1]), floats(ring[2])
        self._wn, self._we, self._wl = ints(n), floats(e), floats(loop)
        self._tn, self._te, self._tl = ints(n), floats(e), floats(loop)
        self._wn[rules.N_PHASE] = 0
        self._sets = floats(sets)
        self._c, self._t = floats(self._settings), floats(self._tableaus)
        dense = self._dense
        self._dense = [floats(dense[0]), floats(dense[1])] if dense is not None else \
            [floats([0.0] * (rules.D_N * _DENSE_ROWS)),
             floats([0.0] * (rules.DC_MAX * _DENSE_CONTEXTS))]
        self._bind_args()
        self._one = (ints([0]), floats([0.0] * 6), floats([0.0] * 3))
        self._rows = self._output_rows(_ONE_ROWS, 'array' if compiled else 'list')

    def _bind_args(self) -> None:
        """rules.feed's and rules.finish_feed's record arguments, in their order."""
        d, dc = self._dense
        dense = (d, dc, len(d) // rules.D_N, len(dc))
        feed_args: tuple[Any, ...] = (
                     self._n, self._e, self._l, self._wn, self._we, self._wl, self._tn,
                     self._te, self._tl, self._rs, self._rf, self._rx, self._sets, self._c,
                     self._t, *dense)
        finish_args: tuple[Any, ...] = (
                       self._n, self._e, self._l, self._wn, self._we, self._wl, self._rs,
                       self._rf, self._rx, self._sets, self._c, self._t, *dense)
        if self._compiled:     # one capsule of the record's buffers (rules.BOUND)
            feed_args = (self._rules.feed_bind(*feed_args),)
            finish_args = (self._rules.finish_feed_bind(*finish_args),)
        self._record_args, self._finish_args = feed_args, finish_args

    def _grow_dense(self) -> None:
        """FEED_DENSE_FULL: the dense log's buffers twice as long (their rows kept)."""
        self._dense = [v + v for v in self._dense]
        self._bind_args()

    def _begin_block(self, need_substeps: bool) -> None:
        """A call's progress from nothing (P), its substeps logged or not."""
        p = self._p
        p[0] = p[1] = 0         # P_NEXT, P_POS
        if p[2] or p[4]:        # the last call's dense log (P_DENSE, P_CTX: the rows written)
            p[2] = p[3] = p[4] = p[5] = 0
        dense = 1.0 if need_substeps else 0.0
        if self._c[_C_DENSE] != dense:
            self._c[_C_DENSE] = dense
        self._work = None

    def _dense_log(self) -> DenseLog | None:
        """The substeps the call's committed samples logged (None if none)."""
        p = self._p
        rows = p[rules.P_DENSE_DONE]
        if not rows:
            return None
        d, dc = self._dense
        if isinstance(d, list):
            steps, contexts = np.array(d[:rows * rules.D_N]), np.array(dc[:p[rules.P_CTX_DONE]])
        else:
            steps = np.frombuffer(d, np.float64, rows * rules.D_N).copy()
            contexts = np.frombuffer(dc, np.float64, p[rules.P_CTX_DONE]).copy()
        return DenseLog(steps.reshape(rows, rules.D_N), contexts, self._dense_functions)

    @staticmethod
    def _output_rows(rows: int, kind: str = 'numpy') -> list[Any]:
        """Output rows: stamps, states (O_N each), sample indices, as ``kind``: 'numpy'
        arrays (a block's), 'array' (array.array: one sample's, compiled) or 'list'."""
        if kind == 'list':
            return [[0] * rows, [0.0] * (rows * rules.O_N), [0] * rows]
        if kind == 'array':
            return [array('q', bytes(8 * rows)), array('d', bytes(8 * rows * rules.O_N)),
                    array('q', bytes(8 * rows))]
        return [np.zeros(rows, dtype=np.int64), np.zeros(rows * rules.O_N),
                np.zeros(rows, dtype=np.int64)]

    def snapshot(self) -> EstimatorSnapshot:
        """The whole state, to restore later (into this estimator or another of the same
        settings, of either kernel)."""
        records = (self._n, self._e, self._l, self._rs, self._rf, self._rx)
        return EstimatorSnapshot(
            tuple(tuple(_floats(r)) for r in records),
            self._loop.copy() if self._loop is not None else None, self._initial_output,
            tuple(self.rejections.items()), self.loops_closed, self.last_loop)

    def restore(self, snapshot: EstimatorSnapshot) -> None:
        """Go back to ``snapshot`` (its counters included)."""
        n, rs = [int(v) for v in snapshot.record[0]], [int(v) for v in snapshot.record[3]]
        e, loop, rf, rx = (_floats(snapshot.record[k]) for k in (1, 2, 4, 5))
        if len(n) != rules.N_N or len(e) != rules.E_N or len(loop) != rules.L_N:
            raise SatphaseError('restore: a snapshot of another layout')
        fits = all(_STAMP_MIN <= v <= _STAMP_MAX for v in (*n, *rs))
        self._records_as(self._can_compile and fits, n, e, loop, (rs, rf, rx))
        self._resume_compiled = self._can_compile and not fits
        self._loop = snapshot.loop.copy() if snapshot.loop is not None else None
        self._initial_output = snapshot.initial_output
        self.rejections = dict(snapshot.rejections)
        self.loops_closed = snapshot.loops_closed
        self.last_loop = snapshot.last_loop
        self._work = None

    @property
    def initialized(self) -> bool:
        """True once a first sample has set the initial state."""
        return bool(self._n[rules.N_HAS_ORIGIN])

    @property
    def loop(self) -> LoopRecord | None:
        """The current loop's record (None before a run, or with L = 0), as the state holds
        it now."""
        loop = self._loop
        if loop is not None:
            loop.values[:] = _floats(self._l)
        return loop

    @property
    def spatial_momentum(self) -> Vector3:
        """L (inertial frame, kg m^2/s), constant once initialised."""
        e = self._e
        return (float(e[rules.E_SPATIAL]), float(e[rules.E_SPATIAL + 1]),
                float(e[rules.E_SPATIAL + 2]))

    def feed(self, sample: TelemetrySample, need_substeps: bool = True) -> FeedResult:
        """Validate and integrate one sample; see :class:`FeedResult` (a block of one).

        ``need_substeps``: whether the result must carry its substeps (the dense output of
        satphase.core.measured).
        """
        stamp = sample.stamp_ns
        inertia: Sequence[float] = sample.inertia
        internal: Sequence[float] = sample.internal_momentum
        if self._compiled and type(stamp) is int and _STAMP_MIN <= stamp <= _STAMP_MAX and \
                len(inertia) == 6 and len(internal) == 3:
            try:
                if self._initial_output is None:
                    # The live node's every sample: the driver's common case, inline.
                    self._begin_block(need_substeps)
                    p = self._p
                    rows = self._rows
                    answer = self._feed_rule(self._record_args[0], (stamp,), inertia,
                                             internal, 1, p, rows[0], rows[1], rows[2],
                                             _ONE_ROWS)
                    if answer == _FEED_DONE and p[1] == 1:
                        # _first_result of the compiled rules' buffers (its list case aside)
                        v = _first_state(rows[1])
                        one = FeedResult(True, states=[StateOutput(
                            rows[0][0], v[0:4], v[4:7], v[7:10])])
                        if p[3]:    # P_DENSE_DONE: its substeps
                            one.substeps = self._dense_log() or ()
                        return one
                    return self._feed_on(answer, stamp, inertia, internal, sample,
                                         need_substeps)
                return self._feed_one(stamp, inertia, internal, sample, need_substeps)
            except TypeError:
                if all(type(v) is float for v in (*inertia, *internal)):
                    raise
                # The compiled rules take exact floats only: converted below.
        try:
            stamp = operator.index(stamp)
            inertia = [float(v) for v in inertia]
            internal = [float(v) for v in internal]
        except (TypeError, ValueError, OverflowError):
            return self._feed_python(sample)        # not numbers: rejected, with the reason
        if len(inertia) != 6 or len(internal) != 3:
            return self._feed_python(sample)
        if not _STAMP_MIN <= stamp <= _STAMP_MAX:
            self._interpreted()     # a stamp beyond what the compiled rules' ints hold
        return self._feed_one(stamp, inertia, internal, sample, need_substeps)

    def _feed_one(self, stamp: int, inertia: Sequence[float], internal: Sequence[float],
                  sample: TelemetrySample, need_substeps: bool) -> FeedResult:
        """One sample through the driver (feed's inline common case aside)."""
        self._begin_block(need_substeps)
        return self._feed_on(None, stamp, inertia, internal, sample, need_substeps)

    def _feed_on(self, answer: int | None, stamp: int, inertia: Sequence[float],
                 internal: Sequence[float], sample: TelemetrySample, need_substeps: bool
                 ) -> FeedResult:
        """One sample's feed by the driver, from rules.feed's ``answer`` to a first call
        (None: none made)."""
        records, pos, rows = self._drive((stamp,), inertia, internal, 1, self._rows,
                                         need_substeps, (sample,), answer)
        if records:
            result = records[0][1]
        elif pos == 1:    # the common case, directly
            result = _first_result(rows)
        else:
            result = FeedResult(True, states=self._states(rows, 0, pos))
        log = self._dense_log()
        if log is not None and result.accepted:
            result.substeps = log
        return result

    def feed_block(self, stamps: npt.ArrayLike, inertia: npt.ArrayLike,
                   internal: npt.ArrayLike, need_substeps: bool = False) -> BlockResult:
        """Feed N samples from arrays: ``stamps`` int64[N] (ns), ``inertia`` float64[N, 6]
        (ixx, ixy, ixz, iyy, iyz, izz, kg m^2), ``internal`` float64[N, 3] (L_o, kg m^2/s).

        Exactly what ``feed`` of each sample in turn gives (:meth:`BlockResult.feed_results`),
        with no Python per sample the rules handle. ``need_substeps``: whether the results
        must carry their substeps.
        """
        stamp_array, inertia_array, internal_array = block_arrays(stamps, inertia, internal)
        return self._feed_block(stamp_array, inertia_array, internal_array, need_substeps,
                                None)

    def _feed_block(self, stamps: npt.NDArray[np.int64], inertia: npt.NDArray[np.float64],
                    internal: npt.NDArray[np.float64], need_substeps: bool,
                    originals: Sequence[TelemetrySample] | None) -> BlockResult:
        n = stamps.shape[0]
        if n and not (_STAMP_MIN <= int(stamps.min()) and int(stamps.max()) <= _STAMP_MAX):
            self._interpreted()
        rows = self._output_rows(n + rules.RING_CAP + 8, 'numpy' if self._compiled else 'list')
        if self._compiled:
            inputs: tuple[Any, Any, Any] = (stamps, inertia.reshape(-1), internal.reshape(-1))
        else:
            inputs = (stamps.tolist(), inertia.reshape(-1).tolist(),
                      internal.reshape(-1).tolist())
        self._begin_block(need_substeps)
        records, pos, rows = self._drive(*inputs, n, rows, need_substeps, originals)
        log = self._dense_log()
        self._compiled_again()
        out_stamp, out_state, out_index = rows
        states = np.asarray(out_state[:pos * rules.O_N], dtype=np.float64).reshape(
            pos, rules.O_N)
        return BlockResult(np.array(out_stamp[:pos], dtype=np.int64), states[:, 0:4].copy(),
                           states[:, 4:7].copy(), states[:, 7:10].copy(),
                           np.array(out_index[:pos], dtype=np.int64), records,
                           log if log is not None else ())

    def finish(self) -> FeedResult:
        """End of stream: integrate the intervals a look-ahead was holding back."""
        result = FeedResult(True)
        if self._initial_output is not None:   # a run of one sample
            result.states.append(self._initial_output)
            self._initial_output = None
        rows = self._output_rows(rules.RING_CAP + 2, 'array' if self._compiled else 'list')
        p = self._p
        self._begin_block(True)
        while True:
            try:
                status = self._finish_rule(*self._finish_args, p, *rows, len(rows[0]))
                if status == rules.FEED_DONE:
                    break
                if status == rules.FEED_DENSE_FULL:
                    self._grow_dense()
                    continue
                if status == rules.FEED_FAILED:     # the interval by the interpreted rules
                    self._work = None
                    self._interpreted()
                    continue
                if status == rules.FEED_FULL:
                    result.states.extend(self._states(rows, 0, p[rules.P_POS]))
                    p[rules.P_POS] = 0
                    continue
                if status == rules.FEED_COMMITTED:
                    work, self._work = self._work, None
                    if work is not None:
                        self._adopt(work)
                        result.loops.extend(work.events)
                    continue
                self._python_step(status, -1)
            except _ARITHMETIC_FAILURES:
                self._count_failure()   # the interval is dropped, and the rest with it
                break
        result.states.extend(self._states(rows, 0, p[rules.P_POS]))
        log = self._dense_log()
        if log is not None:
            result.substeps = log
        self._compiled_again()
        return result

    def run(self, samples: Iterable[TelemetrySample]
            ) -> tuple[list[StateOutput], list[LoopEvent]]:
        """Feed every sample, then finish; returns all states and loops (for offline use)."""
        items = list(samples)
        states: list[StateOutput] = []
        loops: list[LoopEvent] = []
        arrays = None
        if items:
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

    # ------------------------------------------------------------------ the driver
    def _drive(self, stamps: Any, inertia: Any, internal: Any, n: int, rows: list[Any],
               need_substeps: bool, originals: Sequence[TelemetrySample] | None,
               answer: int | None = None
               ) -> tuple[list[tuple[int, FeedResult]], int, list[Any]]:
        """Feed samples 0 to ``n`` of the flat inputs through rules.feed into the output
        ``rows`` (grown as needed); returns the records of the samples with more than
        states, the rows written and the rows (grown or not). ``answer``: rules.feed's
        answer to a first call already made (by _feed_one), to go on from."""
        records: list[tuple[int, FeedResult]] = []
        p = self._p
        if answer is None:
            p[0] = p[1] = 0     # P_NEXT, P_POS (the dense log's rows go on)
            self._work = None
        out = rows
        while p[0] < n or answer is not None:
            failure: Exception | None = None
            if answer is not None:
                status, answer = answer, None
            else:
                # The run's second sample alone: its first state is released before its own.
                stop = n if self._initial_output is None else p[0] + 1
                try:
                    status = self._feed_rule(*self._record_args, stamps, inertia, internal,
                                             stop, p, *out, len(out[0]))
                except _ARITHMETIC_FAILURES as err:     # the interpreted rules raise
                    status, failure = rules.FEED_NOT_FINITE, err
            work = self._work
            if work is not None and work.index < p[0]:
                self._adopt(work)
                self._work = None
                if work.events:
                    records.append((work.index, FeedResult(
                        True, states=self._states(out, *self._rows_of(out, work.index)),
                        loops=work.events)))
            if status == _FEED_DONE:
                if self._initial_output is not None and self._n[rules.N_COUNT] >= 2:
                    out = self._release_initial_output(records, out)
                continue
            if status == rules.FEED_FULL:
                out = self._grow(out)
                continue
            if status == rules.FEED_DENSE_FULL:
                self._grow_dense()
                continue
            i = p[rules.P_NEXT]
            sample = originals[i] if originals is not None else TelemetrySample(
                int(stamps[i]), cast(Inertia6, tuple(_floats(inertia[6 * i:6 * i + 6]))),
                cast(Vector3, tuple(_floats(internal[3 * i:3 * i + 3]))))
            if status == rules.FEED_FAILED:
                # The compiled rules do not go on where the interpreted ones raise: this
                # sample by the interpreted rules (the one hand-over between the forms).
                out = self._feed_interpreted(sample, i, out, records, need_substeps)
                continue
            try:
                if failure is not None:
                    raise failure
                if status != rules.FEED_PYTHON:
                    self._python_step(status, i)
                    continue
                result = self._feed_python(sample)
            except _ARITHMETIC_FAILURES as err:
                result = self._failed(sample, err)
            p[rules.P_NEXT] = i + 1
            out = self._record(records, out, result, i)
        return records, p[rules.P_POS], out

    def _record(self, records: list[tuple[int, FeedResult]], out: list[Any],
                result: FeedResult, index: int) -> list[Any]:
        """A result Python made for sample ``index``: its states to the rows, and it to the
        records unless it is only states."""
        start = self._p[rules.P_POS]
        out = self._place(out, result.states, index)
        if not _plain(result):
            records.append((index, FeedResult(
                result.accepted, result.reason, result.detail,
                self._states(out, start, self._p[rules.P_POS]), result.loops,
                result.withdrawn, result.substeps)))
        return out

    def _feed_interpreted(self, sample: TelemetrySample, index: int, out: list[Any],
                          records: list[tuple[int, FeedResult]], need_substeps: bool
                          ) -> list[Any]:
        """Sample ``index`` (``sample``) fed by the interpreted rules, the record held as
        lists meanwhile."""
        self._work = None
        self._interpreted()
        p = self._p
        pos, logged = p[rules.P_POS], p[rules.P_DENSE_DONE]
        inner, written, rows = self._drive(
            [operator.index(sample.stamp_ns)], [float(v) for v in sample.inertia],
            [float(v) for v in sample.internal_momentum], 1,
            self._output_rows(rules.RING_CAP + 2, 'list'), need_substeps, (sample,))
        result = inner[0][1] if inner else FeedResult(True, states=self._states(
            rows, 0, written))
        d = self._dense[0]
        for row in range(logged, p[rules.P_DENSE_DONE]):   # the block's sample, not 0
            d[rules.D_N * row + rules.D_SAMPLE] = float(index)
        self._compiled_again()
        p[rules.P_NEXT], p[rules.P_POS] = index + 1, pos
        self._c[rules.C_DENSE] = 1.0 if need_substeps else 0.0
        return self._record(records, out, result, index)

    def _interpreted(self) -> None:
        """Hold the record as lists, for the interpreted rules (until _compiled_again)."""
        if self._compiled:
            self._resume_compiled = True
            self._records_as(False, [int(v) for v in self._n], _floats(self._e),
                             _floats(self._l), ([int(v) for v in self._rs], _floats(self._rf),
                                                _floats(self._rx)))

    def _compiled_again(self) -> None:
        """Back to the compiled rules, if they ran before and the record's ints fit theirs."""
        if self._resume_compiled and not self._compiled and \
                all(_STAMP_MIN <= v <= _STAMP_MAX for v in (*self._n, *self._rs)):
            self._resume_compiled = False
            self._records_as(True, self._n, self._e, self._l, (self._rs, self._rf, self._rx))

    def _adopt(self, work: _Work) -> None:
        """A committed sample's Python half: its loop, its events counted."""
        self._loop = work.loop
        if work.events:
            self.loops_closed += len(work.events)
            self.last_loop = work.events[-1]

    def _rows_of(self, out: list[Any], index: int) -> tuple[int, int]:
        """The output rows (start, stop) of sample ``index`` (the rows are in sample order)."""
        indices = out[2]
        pos = self._p[rules.P_POS]
        if isinstance(indices, np.ndarray):
            first, last = np.searchsorted(indices[:pos], (index, index + 1)).tolist()
            return int(first), int(last)
        return bisect_left(indices, index, 0, pos), bisect_left(indices, index + 1, 0, pos)

    def _release_initial_output(self, records: list[tuple[int, FeedResult]],
                                out: list[Any]) -> list[Any]:
        """The run's first state, once its second sample was integrated: before that
        sample's states."""
        initial = self._initial_output
        assert initial is not None
        self._initial_output = None
        p = self._p
        index = p[rules.P_NEXT] - 1
        first, last = self._rows_of(out, index)
        states = self._states(out, first, last)
        p[rules.P_POS] = first
        out = self._place(out, [initial, *states], index)
        for k, record in records:
            if k == index:
                record.states.insert(0, initial)
        return out

    def _grow(self, out: list[Any]) -> list[Any]:
        """The output rows, twice as many (the rows written kept)."""
        rows = len(out[0])
        kind = 'list' if isinstance(out[0], list) else \
            'array' if isinstance(out[0], array) else 'numpy'
        bigger = self._output_rows(2 * rows + rules.RING_CAP, kind)
        for old, new, width in zip(out, bigger, (1, rules.O_N, 1)):
            _store(new, 0, old[:rows * width])
        return bigger

    def _place(self, out: list[Any], states: Sequence[StateOutput], index: int) -> list[Any]:
        """``states`` to the output rows from P[P_POS] (sample ``index``)."""
        p = self._p
        pos = p[rules.P_POS]
        while pos + len(states) > len(out[0]):
            out = self._grow(out)
        out_stamp, out_state, out_index = out
        for state in states:
            out_stamp[pos] = state.stamp_ns
            _store(out_state, rules.O_N * pos,
                   [*state.attitude, *state.body_momentum, *state.angular_velocity])
            out_index[pos] = index
            pos += 1
        p[rules.P_POS] = pos
        return out

    @staticmethod
    def _states(out: Sequence[Any], start: int, stop: int) -> list[StateOutput]:
        """The states in output rows ``start`` to ``stop``."""
        out_stamp, out_state, _ = out
        flat = _floats(out_state[rules.O_N * start:rules.O_N * stop])
        stamps = [int(v) for v in out_stamp[start:stop]]
        return [StateOutput(stamps[k], (flat[b], flat[b + 1], flat[b + 2], flat[b + 3]),
                            (flat[b + 4], flat[b + 5], flat[b + 6]),
                            (flat[b + 7], flat[b + 8], flat[b + 9]))
                for k, b in enumerate(range(0, rules.O_N * (stop - start), rules.O_N))]

    # ------------------------------------------------------------------ the rules' answers
    def _python_step(self, status: int, index: int) -> None:
        """Do what rules.feed handed back for sample ``index`` (on the work copy, or the
        trial copy in a warm-up trial); raises where the sample fails."""
        if status == rules.FEED_NODES:
            self._wn[rules.N_PHASE] = rules.PHASE_IDLE     # the sample begins again
            self._work = None
            _vet_pending(self._form(), self._sets, self._t)
            return
        trial = self._wn[rules.N_PHASE] == rules.PHASE_TRIAL
        n, e, loop_values = (self._tn, self._te, self._tl) if trial else \
            (self._wn, self._we, self._wl)
        work = self._work
        if work is None or work.index != index:
            work = self._work = _Work(index, self._loop)
        if status == rules.FEED_TOO_MANY_SUBSTEPS:
            raise IntegrationError(f'more than max_substeps={self.config.max_substeps} '
                                   'substeps in one telemetry interval')
        if status == rules.FEED_NOT_FINITE:
            raise IntegrationError('the integration did not stay finite')
        if status == rules.FEED_ROOT_FAILED:
            self._root_failed(n, e, loop_values)
        if trial and work.trial_loop is None:
            assert work.loop is not None
            work.trial_loop = work.loop.copy()
        loop = work.trial_loop if trial else work.loop
        assert loop is not None
        loop.values[:] = _floats(loop_values)
        entry = self._entry(n, (self._rs, self._rf, self._rx), int(n[rules.N_END]))
        if status == rules.FEED_ORBIT:
            self._note_orbit(loop, n, e, entry)
        elif status in (rules.FEED_CLOSE, rules.FEED_ARC):
            event, loop = self._close_loop(loop, n, e, entry,
                                           KIND_LOOP if status == rules.FEED_CLOSE
                                           else KIND_OPEN_ARC)
            if trial:
                work.trial_loop = loop
            else:
                work.loop = loop
                work.events.append(event)
        else:
            raise AssertionError(f'rules.feed answered {status}')
        _store(loop_values, 0, loop.values)

    # ------------------------------------------------------------------ Python's part
    def _feed_python(self, sample: TelemetrySample) -> FeedResult:
        """A sample rules.feed leaves to Python: a problem (rejected with its reason), one out
        of order, or a run's first (the initial state)."""
        problem, inertia, internal, moments = _inspect(sample, self.config.triangle_tolerance)
        last = self.last_stamp_ns
        try:
            stamp = operator.index(sample.stamp_ns)
        except TypeError:
            stamp = 0
            if problem is None:
                problem = (REASON_NON_FINITE, f'stamp {sample.stamp_ns!r} is not an integer')
        if problem is None and last is not None and not stamp > last:
            problem = (REASON_OUT_OF_ORDER,
                       f'stamp {sample.stamp_ns} ns is not after the last accepted '
                       f'{last} ns')
        if problem is not None:
            reason, detail = problem
            self.rejections[reason] = self.rejections.get(reason, 0) + 1
            return FeedResult(False, reason, detail)
        if self.initialized:
            raise AssertionError('rules.feed left an integrable sample to Python')
        n = self._n
        saved = (list(n), _floats(self._e), _floats(self._l))
        n[rules.N_ACCEPTED] += 1
        n[rules.N_LAST_STAMP] = stamp
        n[rules.N_HAS_STAMP] = 1
        try:
            entry = self._prepare(stamp, inertia, internal, moments)
            self._initialise(entry, sample)
            if not rules.state_finite(_floats(self._e[:rules.S_N])):
                raise IntegrationError('the integration did not stay finite')
        except _ARITHMETIC_FAILURES as err:
            for record, values in zip((n, self._e, self._l), saved):
                _store(record, 0, values)
            self._loop = None
            self._initial_output = None
            self.rejections[REASON_INTEGRATION_FAILED] = \
                self.rejections.get(REASON_INTEGRATION_FAILED, 0) + 1
            return FeedResult(False, REASON_INTEGRATION_FAILED, _failure_detail(err))
        return FeedResult(True)

    def _count_failure(self) -> None:
        """A failed sample's work is dropped (but its substeps are counted, as ever)."""
        _store(self._n, rules.N_SUBSTEPS, self._wn[rules.N_SUBSTEPS:rules.N_GAUGE + 1])
        self._wn[rules.N_PHASE] = rules.PHASE_IDLE
        self._work = None
        self.rejections[REASON_INTEGRATION_FAILED] = \
            self.rejections.get(REASON_INTEGRATION_FAILED, 0) + 1

    def _failed(self, sample: TelemetrySample, err: Exception) -> FeedResult:
        """Sample ``sample`` failed (the state is as before it came): rejected, or, for a
        run's second sample, the run restarted at it if its first cannot be integrated."""
        prepared = self._wn[rules.N_PHASE] != rules.PHASE_IDLE
        self._count_failure()
        detail = _failure_detail(err)
        if not prepared or int(self._n[rules.N_COUNT]) != 1 or \
                self._first_sample_integrates(sample.stamp_ns):
            return FeedResult(False, REASON_INTEGRATION_FAILED, detail)
        # The run's first interval failed and its first sample cannot be integrated even
        # on its own: that sample is to blame. It is withdrawn (it produced no output yet)
        # and the run restarts at this one, as if the first had been rejected.
        withdrawn = int(self._rs[int(self._n[rules.N_RING_BASE])])
        problem, inertia, internal, moments = _inspect(sample, self.config.triangle_tolerance)
        entry = self._prepare(sample.stamp_ns, inertia, internal, moments)
        self.reset()
        result = FeedResult(True, withdrawn=(
            withdrawn, f'the first sample of a run: no interval from it can be integrated '
            f'({detail})'))
        # (The withdrawn sample stays counted as accepted, this one takes its place.)
        self._n[rules.N_LAST_STAMP] = sample.stamp_ns
        self._n[rules.N_HAS_STAMP] = 1
        self._initialise(entry, sample)
        return result

    def _first_sample_integrates(self, stamp_ns: int) -> bool:
        """Whether the run's only sample, held constant up to ``stamp_ns``, integrates (the
        interpreted rules on a copy of the record; nothing of it is kept)."""
        n, e = [int(v) for v in self._n], _floats(self._e)
        loop = _floats(self._l)
        ring = [int(v) for v in self._rs], _floats(self._rf), _floats(self._rx)
        first = n[rules.N_RING_BASE]
        second = first + 1 if first < rules.RING_SLOTS - 1 else 0
        x = rules.R_X * first
        rules.ring_write(*ring, second, stamp_ns, ring[1][9 * first:9 * first + 9],
                         *ring[2][x:x + rules.R_X])
        n[rules.N_RING_LEN] = 2
        n[rules.N_COUNT] = 2
        n[rules.N_END], n[rules.N_LAST], n[rules.N_STAGE] = 1, 1, rules.STAGE_START
        sets = _floats(self._sets)
        companion = self._loop.copy() if self._loop is not None else None
        try:
            while True:
                status = rules.interval_run(n, e, loop, *ring, sets, self._settings,
                                            self._tableaus, False, [], [], 0, 0,
                                            [0] * rules.P_N, 0)
                if status == rules.STEP_DONE:
                    return rules.state_finite(e)
                if status == rules.FEED_NODES:
                    _vet_pending(rules, sets, self._tableaus)
                    continue
                if status not in (rules.FEED_CLOSE, rules.FEED_ARC, rules.FEED_ORBIT) or \
                        companion is None:
                    return False
                companion.values[:] = loop
                entry = self._entry(n, ring, 1)
                if status == rules.FEED_ORBIT:
                    self._note_orbit(companion, n, e, entry)
                else:
                    _, companion = self._close_loop(companion, n, e, entry,
                                                    KIND_LOOP if status == rules.FEED_CLOSE
                                                    else KIND_OPEN_ARC)
                loop[:] = companion.values
        except _ARITHMETIC_FAILURES:
            return False

    def _note_orbit(self, loop: LoopRecord, n: Any, e: Sequence[float],
                    entry: _Sample) -> None:
        """FEED_ORBIT: the sample at the interval's end noted in ``loop`` with the period of
        its gyrostat's frozen orbit, evaluated anew (LoopRecord._period_at); the interval
        goes on at the open-arc watchdog."""
        time = float(e[rules.S_TIME])
        momentum = cast(Vector3, tuple(_floats(e[rules.S_MOMENTUM:rules.S_MOMENTUM + 3])))
        _, energy = _omega_energy(entry.fields, momentum)
        period = loop._period_at(time, momentum, energy, entry, self._rules)
        rules.add_sample(loop.values, time, momentum, energy, entry.fields, entry.moments,
                         entry.separatrix_inverse, entry.internal_norm,
                         self.config.internal_momentum_zero, period)
        n[rules.N_STAGE] = rules.STAGE_ARC

    def _form(self) -> Any:
        """The rules of the form that holds the record (compiled: on its arrays)."""
        return self._rules if self._compiled else rules

    def _entry(self, n: Sequence[int], ring: Sequence[Any], index: int) -> _Sample:
        """The ring's sample of absolute index ``index``."""
        slot = int(n[rules.N_RING_BASE]) + int(index) - int(n[rules.N_FIRST_INDEX])
        rs, rf, rx = ring
        x = _floats(rx[rules.R_X * slot:rules.R_X * slot + rules.R_X])
        return _Sample(int(rs[slot]), tuple(_floats(rf[9 * slot:9 * slot + 9])),
                       x[rules.X_SEPARATRIX_INVERSE], x[rules.X_INTERNAL_NORM],
                       (x[rules.X_MOMENTS], x[rules.X_MOMENTS + 1], x[rules.X_MOMENTS + 2]))

    def _root_failed(self, n: Sequence[int], e: Sequence[float], loop: Sequence[float]
                     ) -> None:
        """Raise what scipy.optimize.brentq (whose steps rules.return_root repeats) raises
        where the loop's return was not located in the step of size st[S_STEP] from st[S_S]
        (interval time)."""
        from scipy.optimize import brentq
        x = [0.0] * rules.MAX_NODES
        values = [0.0] * (9 * rules.MAX_NODES)
        kept, _, span, _, _ = self._form().interval_stencil(
            n, self._rs, self._rf, self._sets, self._c, x, values)
        km = int(kept)
        tab = int(n[rules.N_TABLEAU])
        c = TABLEAUS[TABLEAU_NAMES[tab]].c
        st = _floats(e)
        attitude, momentum = st[rules.S_ATTITUDE:rules.S_ATTITUDE + 4], \
            st[rules.S_MOMENTUM:rules.S_MOMENTUM + 3]
        spatial = st[rules.E_SPATIAL:rules.E_SPATIAL + 3]
        norm = st[rules.E_NORM] or 1.0
        record = _floats(loop)

        def g_of(tau: float) -> float:
            return float(self._rules.return_g(tab, x[:km], km, values[:9 * km], c, len(c),
                                              st[rules.S_S], span, tau, attitude, momentum,
                                              spatial, norm, record))

        brentq(g_of, 0.0, st[rules.S_STEP], xtol=ROOT_XTOL, rtol=ROOT_RTOL,
               maxiter=ROOT_MAXITER)
        raise IntegrationError('the loop return was not located in its substep')

    @staticmethod
    def _prepare(stamp_ns: int, inertia: Inertia6, internal: Vector3,
                 moments: tuple[float, float, float]) -> _Sample:
        fields = [0.0] * 9
        separatrix_inverse, internal_norm = rules.sample_fields(inertia, internal, moments[1],
                                                                fields)
        return _Sample(stamp_ns, tuple(fields), separatrix_inverse, internal_norm, moments)

    def _initialise(self, entry: _Sample, sample: TelemetrySample) -> None:
        """The run's first sample: the initial state, written to the record."""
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
        spatial = cast(Vector3, tuple(float(c) for c in spatial))
        norm = math.sqrt(sum(c * c for c in spatial))
        body = quat_rotate_inverse(attitude, spatial)
        omega, energy = _omega_energy(entry.fields, body)
        n, e = self._n, self._e
        n[rules.N_ORIGIN] = entry.stamp_ns
        n[rules.N_HAS_ORIGIN] = 1
        n[rules.N_RING_BASE] = 0
        n[rules.N_RING_LEN] = 1
        self._form().ring_write(self._rs, self._rf, self._rx, 0, entry.stamp_ns,
                                entry.fields, entry.separatrix_inverse, entry.internal_norm,
                                *entry.moments)
        n[rules.N_FIRST_INDEX] = 0
        n[rules.N_COUNT] = 1
        n[rules.N_NEXT_END] = 1
        _store(e, rules.S_ATTITUDE, attitude)
        _store(e, rules.S_MOMENTUM, body)
        e[rules.S_TIME] = 0.0
        e[rules.S_ENERGY] = energy
        e[rules.E_NORM] = norm
        _store(e, rules.E_SPATIAL, spatial)
        self._loop = None
        if norm > 0.0:   # L = 0: no phase, purely geometric motion (no loops)
            self._loop = LoopRecord(0, 0.0, entry.stamp_ns, attitude, body, norm, energy,
                                    entry, LoopRecord.speed_at(entry.fields, body),
                                    speed_bound_rate(entry, norm),
                                    config.internal_momentum_zero, None, self._rules)
            _store(self._l, 0, self._loop.values)
        n[rules.N_HAS_LOOP] = int(self._loop is not None)
        self._initial_output = StateOutput(entry.stamp_ns, attitude, body, omega)

    def _close_loop(self, loop: LoopRecord, n: Sequence[int], e: Sequence[float],
                    entry: _Sample, kind: str) -> tuple[LoopEvent, LoopRecord]:
        """End ``loop`` at the record's state as ``kind`` (a return, or an open arc) and
        start the next one there (``entry``: the sample at or after the current time)."""
        st = _floats(e[:rules.E_N])
        attitude = (st[_S_ATTITUDE], st[_S_ATTITUDE + 1], st[_S_ATTITUDE + 2],
                    st[_S_ATTITUDE + 3])
        momentum = (st[_S_MOMENTUM], st[_S_MOMENTUM + 1], st[_S_MOMENTUM + 2])
        time, energy, norm = st[_S_TIME], st[_S_ENERGY], st[_E_NORM]
        zero = self.config.internal_momentum_zero
        event = loop.close(attitude, momentum,
                           (st[_E_SPATIAL], st[_E_SPATIAL + 1], st[_E_SPATIAL + 2]), time,
                           int(n[_N_ORIGIN]), zero, energy, entry, kind, self._rules)
        values = loop.values
        following = LoopRecord(loop.index + 1, time, event.end_ns, attitude, momentum, norm,
                               energy, entry, values[_L_SPEED], values[_L_BOUND_RATE], zero,
                               loop, self._rules)
        return event, following


def _vet_pending(form: Any, sets: Any, tableaus: Any) -> None:
    """FEED_NODES: the pending stencil nodes in ``sets`` vetted (conditioned_stencil) and
    remembered with their weights (``form``'s add_node_set: the rules of the form holding
    ``sets``)."""
    m = int(sets[rules.SETS_PENDING_M])
    nodes = tuple(_floats(sets[rules.SETS_PENDING:rules.SETS_PENDING + m]))
    kept = conditioned_stencil(nodes)
    form.add_node_set(sets, list(nodes), m, [float(k) for k in kept], len(kept), tableaus)


def _first_result(rows: Sequence[Any]) -> FeedResult:
    """The accepted result of the one state in the output ``rows``' first row (lists for
    the interpreted rules, buffers for the compiled ones)."""
    state_rows = rows[1]
    v = tuple(state_rows[0:_O_N]) if isinstance(state_rows, list) else _first_state(state_rows)
    return FeedResult(True, states=[StateOutput(rows[0][0], v[0:4], v[4:7], v[7:10])])


def _floats(values: Any) -> list[float]:
    """A sequence of floats (a list, an array.array or a numpy array) as a list of Python
    floats."""
    return list(values) if isinstance(values, (list, tuple)) else values.tolist()


def _store(record: Any, start: int, values: Sequence[Any]) -> None:
    """record[start:start + len(values)] = values, for a list, an array.array or a numpy
    array."""
    if isinstance(record, array):
        values = array(record.typecode, values)
    record[start:start + len(values)] = values
