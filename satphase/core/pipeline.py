"""The telemetry pipeline shared by the live node and the offline replay (no ROS, no I/O).

One telemetry half in (an inertia or internal-momentum record, already decoded), outputs out:

1. pairing: :class:`SamplePairer` joins the two halves by ``header.stamp``; the frame of a
   pair is checked there (``frame_mismatch``);
2. the estimator feed; a stamp not after the last accepted one is ``out_of_order``, or, with
   ``reset_on_time_jump``, flushes, resets and restarts from that sample;
3. frame bookkeeping: each state carries the telemetry frame of the sample that made it
   (a look-ahead emits states samples later);
4. rejection counting by reason code, for every reason of :mod:`satphase.core.types`;
5. explicit resets and run-time parameter changes, as :class:`PipelineEvent` records: the
   node makes them (``~/reset``, a parameter set) and records them; the replay applies the
   recorded ones at the same place in the telemetry stream (see
   :class:`EventScheduler`), so a run that used them replays bit for bit;
6. measured attitude (optional): :class:`satphase.core.measured.MeasuredAttitudeCheck` gets
   every accepted result's substeps and loops and every measurement, and gives attitude
   residuals and checked loops (their measured phase).

Run-time changes of estimator parameters take effect at the next reset (explicit or time
jump); pipeline parameters (``closure_gap_warn``, ``reset_on_time_jump``) at once; node
parameters are kept (so they are recorded) but used by the node only.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from operator import itemgetter
from typing import Any, Final, Literal, Protocol

import numpy as np
import numpy.typing as npt

from satphase.core.config import EstimatorConfig, merge_parameters, validate_parameters
from satphase.core.dense import DenseLog
from satphase.core.estimator import AttitudeEstimator, BlockResult, block_arrays
from satphase.core.kernel import resolve_kernel
from satphase.core.measured import MeasuredAttitudeCheck, MeasuredOutput
from satphase.core.pairing import PairingRejection, SamplePairer
from satphase.core.parameters import defaults, predictor_spec
from satphase.core.report import (WARN_ATTITUDE_RESIDUAL, WARN_PHASE_RESIDUAL, loop_warnings,
                                  warning_counts)
from satphase.core.types import (KIND_LOOP, REASON_INTEGRATION_FAILED, REASON_MALFORMED,
                                 REASON_OUT_OF_ORDER, AttitudeResidual, DenseStep, FeedResult,
                                 Inertia6, LoopEvent, Quaternion, StateOutput, TelemetrySample,
                                 Vector3)
from satphase.core.uncertainty import StateCovariance, UncertaintyPropagator
from satphase.errors import ParameterError

__all__ = [
    'COVARIANCE_WIDTH', 'HALF_INERTIA', 'HALF_INTERNAL_MOMENTUM', 'Arrival', 'Emitted',
    'EventScheduler', 'PipelineEvent', 'Rejection', 'StateArrays', 'TelemetryPipeline',
    'UncertaintySource', 'uncertainty_source',
]

HALF_INERTIA: Final = 'inertia'
HALF_INTERNAL_MOMENTUM: Final = 'internal_momentum'
Half = Literal['inertia', 'internal_momentum']
#: A measured attitude among a block's samples (:meth:`TelemetryPipeline.feed_block`): after
#: how many of them it came, and its check (bound, run then).
Arrival = tuple[int, Callable[[], MeasuredOutput]]
#: Sort key of (sample, output) pairs: the sample.
_first = itemgetter(0)
EventKind = Literal['reset', 'parameters']
#: Frame given to a state whose sample's frame is unknown (an empty frame_id).
_DEFAULT_BODY_FRAME: Final = 'body'


@dataclass(frozen=True)
class Rejection:
    """A rejected half or sample: reason code, its stamp (None if it did not decode), why."""

    reason: str
    stamp_ns: int | None
    detail: str


@dataclass(frozen=True)
class PipelineEvent:
    """An explicit reset or a run-time parameter change, where it happened in the stream.

    ``after_inertia_ns`` / ``after_internal_momentum_ns``: header stamps of the last half of
    each telemetry topic the pipeline had received before the event (None: none yet). The
    replay applies the event right after it has processed those two halves.
    ``parameters``: for ``parameters``, the new values (name -> plain value).
    """

    kind: EventKind
    after_inertia_ns: int | None
    after_internal_momentum_ns: int | None
    parameters: Mapping[str, Any] = field(default_factory=dict)
    reason: str = ''


#: Width of a state's covariance row (:attr:`StateArrays.covariance`): Cov(d) (9, row-major,
#: rad^2) then Cov(omega_B) (9, row-major, (rad/s)^2).
COVARIANCE_WIDTH: Final = 18


class StateArrays:
    """States in output order, as columns: ``stamps`` (ns), ``attitude`` (M, 4) (x, y, z, w),
    ``momentum`` and ``omega`` (M, 3), ``frames`` the telemetry frame_id of each,
    ``sources`` the input of the call that emitted each (see :class:`Emitted`);
    ``covariance``: None, or (the states of :attr:`Emitted.imu`) float64[M,
    :data:`COVARIANCE_WIDTH`], each state's Cov(d) then Cov(omega_B), row-major.

    The columns are arrays (int64[M], float64[M, 4], float64[M, 3], int64[M]), or, for a
    few states made one feed at a time (:meth:`Emitted.state_arrays` with ``few``), the
    same values as plain lists (ints, tuples of floats): what the encoders take either way,
    the lists without numpy's fixed cost (the live node's block of one)."""

    # A plain slotted class: one is made per telemetry half with outputs, on the hot path.
    __slots__ = ('stamps', 'attitude', 'momentum', 'omega', 'frames', 'sources', 'covariance')

    def __init__(self, stamps: npt.NDArray[np.int64] | list[int],
                 attitude: npt.NDArray[np.float64] | list[Quaternion],
                 momentum: npt.NDArray[np.float64] | list[Vector3],
                 omega: npt.NDArray[np.float64] | list[Vector3], frames: list[str],
                 sources: npt.NDArray[np.int64] | list[int],
                 covariance: npt.NDArray[np.float64] | None = None) -> None:
        self.stamps = stamps
        self.attitude = attitude
        self.momentum = momentum
        self.omega = omega
        self.frames = frames
        self.sources = sources
        self.covariance = covariance

    def __len__(self) -> int:
        return len(self.stamps)


def _state_arrays(stamps: npt.NDArray[np.int64], vectors: npt.NDArray[np.float64],
                  frames: list[str], sources: npt.NDArray[np.int64]) -> StateArrays:
    """StateArrays of (M, 10) rows (attitude, momentum, omega)."""
    return StateArrays(stamps, vectors[:, :4], vectors[:, 4:7], vectors[:, 7:], frames,
                       sources)


class Emitted:
    """What one pipeline call produced, in stamp order: the one result of every call, a
    block of inputs (:meth:`TelemetryPipeline.feed_block`) or one half (a block of one).

    States: :meth:`state_arrays` (columns, for the encoders), :attr:`states` the same as
    (state, telemetry frame_id) pairs; ``loops``: closed loops; ``rejections``: what was
    rejected by this call (telemetry and measured attitude); ``time_jumps``: stamps that
    reset the estimator (``reset_on_time_jump``); ``residuals``: (attitude residual, body
    frame_id) pairs of measured attitudes; ``loop_checks``: loops given their measured phase
    (``theta_measured``, ``phase_residual``); ``imu``: states whose covariance is now known
    (:class:`StateArrays` with ``covariance``; only with a noise level stated; a state's
    comes with it, or, for a run's first state, with the substeps that reach it).
    ``loop_sources``, ``residual_sources``, ``check_sources`` (and the states' ``sources``):
    the input of the call whose feed made each one (a block's sample, or half, index; 0 for
    a call of one input), which the replay turns into the input message its outputs follow.
    True when it holds outputs.

    States come as they were made: a feed's :class:`StateOutput` records (kept as they are)
    or a block's arrays; :meth:`state_arrays` joins them.
    """

    # A plain slotted class: one is made per telemetry half, on the hot path.
    __slots__ = ('_rows', '_blocks', 'loops', 'loop_sources', 'rejections', 'time_jumps',
                 'residuals', 'residual_sources', 'loop_checks', 'check_sources', 'imu')

    def __init__(self) -> None:
        # States made one feed at a time, not yet in ``_blocks``: list columns (None: none).
        self._rows: StateArrays | None = None
        self._blocks: list[StateArrays] = []
        self.loops: list[LoopEvent] = []
        self.loop_sources: list[int] = []
        self.rejections: list[Rejection] = []
        self.time_jumps: list[int] = []
        self.residuals: list[tuple[AttitudeResidual, str]] = []
        self.residual_sources: list[int] = []
        self.loop_checks: list[LoopEvent] = []
        self.check_sources: list[int] = []
        self.imu: list[StateArrays] = []

    def __bool__(self) -> bool:
        # (``_rows`` is None or holds states: no len() of it per call)
        return bool(self._rows is not None or self._blocks or self.loops or self.residuals
                    or self.loop_checks or self.imu)

    def add_states(self, states: StateArrays) -> None:
        """Append a block's states (a later feed's), as arrays."""
        if not len(states):
            return
        self._flush_rows()
        self._blocks.append(states)

    def add_records(self, states: Sequence[StateOutput], frames: list[str], source: int
                    ) -> None:
        """Append a feed's states (a later feed's), all made by input ``source``."""
        if not states:
            return
        rows = self._rows
        if rows is None and len(states) == 1:
            # (the live node's every state)
            state = states[0]
            self._rows = StateArrays([state.stamp_ns], [state.attitude], [state.body_momentum],
                                     [state.angular_velocity], frames, [source])
            return
        if rows is None:
            self._rows = StateArrays([state.stamp_ns for state in states],
                                     [state.attitude for state in states],
                                     [state.body_momentum for state in states],
                                     [state.angular_velocity for state in states], frames,
                                     [source] * len(states))
            return
        rows.stamps.extend([state.stamp_ns for state in states])  # type: ignore[union-attr]
        rows.attitude.extend([state.attitude for state in states])  # type: ignore[union-attr]
        rows.momentum.extend([state.body_momentum for state in states])  # type: ignore
        rows.omega.extend([state.angular_velocity for state in states])  # type: ignore
        rows.frames.extend(frames)
        rows.sources.extend([source] * len(states))  # type: ignore[union-attr]

    def _flush_rows(self) -> None:
        rows = self._rows
        if rows:
            self._blocks.append(StateArrays(
                np.array(rows.stamps, dtype=np.int64),
                np.array(rows.attitude, dtype=np.float64).reshape(-1, 4),
                np.array(rows.momentum, dtype=np.float64).reshape(-1, 3),
                np.array(rows.omega, dtype=np.float64).reshape(-1, 3), rows.frames,
                np.array(rows.sources, dtype=np.int64)))
        self._rows = None

    def state_arrays(self, few: int = 0) -> StateArrays:
        """Every state, as arrays; or, when there are at most ``few``, all of them made one
        feed at a time (never a block's), as lists (the same values)."""
        if few and not self._blocks:
            rows = self._rows
            if rows is None:
                return StateArrays([], [], [], [], [], [])
            if len(rows.stamps) <= few:
                return rows
        self._flush_rows()
        blocks = self._blocks
        if len(blocks) == 1:
            return blocks[0]
        if not blocks:
            return _state_arrays(np.zeros(0, dtype=np.int64), np.zeros((0, 10)), [],
                                 np.zeros(0, dtype=np.int64))
        # (every block here holds arrays: lists are only ever returned, never kept)
        merged = StateArrays(np.concatenate([b.stamps for b in blocks]),
                             np.concatenate([b.attitude for b in blocks]),
                             np.concatenate([b.momentum for b in blocks]),
                             np.concatenate([b.omega for b in blocks]),
                             [frame for b in blocks for frame in b.frames],
                             np.concatenate([b.sources for b in blocks]))
        self._blocks = [merged]
        return merged

    @property
    def states(self) -> list[tuple[StateOutput, str]]:
        """The states as (state, telemetry frame_id) pairs (a view of :meth:`state_arrays`)."""
        arrays = self.state_arrays()
        return [(StateOutput(stamp, (a[0], a[1], a[2], a[3]), (m[0], m[1], m[2]),
                             (w[0], w[1], w[2])), frame)
                for stamp, a, m, w, frame in zip(np.asarray(arrays.stamps).tolist(),
                                                 np.asarray(arrays.attitude).tolist(),
                                                 np.asarray(arrays.momentum).tolist(),
                                                 np.asarray(arrays.omega).tolist(),
                                                 arrays.frames)]

    def extend(self, other: Emitted, sources: int | npt.NDArray[np.int64] | None = None
               ) -> None:
        """Append ``other``'s entries (a later call's); ``sources``: what its sources become
        here (None: kept; an int: that one for all; an array: indexed by them)."""
        def moved(values: list[int]) -> list[int]:
            if sources is None:
                return values
            if isinstance(sources, int):
                return [sources] * len(values)
            return sources[values].tolist() if values else []

        def moved_block(block: StateArrays) -> StateArrays:
            return block if sources is None else StateArrays(
                block.stamps, block.attitude, block.momentum, block.omega, block.frames,
                np.full(len(block), sources, dtype=np.int64) if isinstance(sources, int)
                else sources[block.sources], block.covariance)

        if other._blocks:
            self._flush_rows()
            for block in other._blocks:
                self._blocks.append(moved_block(block))
        if other.imu:
            self.imu.extend(moved_block(block) for block in other.imu)
        rows = other._rows
        if rows:
            sources_of_rows = list(moved(rows.sources))  # type: ignore[arg-type]
            if self._rows is None:
                self._rows = StateArrays(list(rows.stamps), list(rows.attitude),
                                         list(rows.momentum), list(rows.omega),
                                         list(rows.frames), sources_of_rows)
            else:
                mine = self._rows
                mine.stamps.extend(rows.stamps)  # type: ignore[union-attr]
                mine.attitude.extend(rows.attitude)  # type: ignore[union-attr]
                mine.momentum.extend(rows.momentum)  # type: ignore[union-attr]
                mine.omega.extend(rows.omega)  # type: ignore[union-attr]
                mine.frames.extend(rows.frames)
                mine.sources.extend(sources_of_rows)  # type: ignore[union-attr]
        self.loops.extend(other.loops)
        self.loop_sources.extend(moved(other.loop_sources))
        self.rejections.extend(other.rejections)
        self.time_jumps.extend(other.time_jumps)
        self.residuals.extend(other.residuals)
        self.residual_sources.extend(moved(other.residual_sources))
        self.loop_checks.extend(other.loop_checks)
        self.check_sources.extend(moved(other.check_sources))


class UncertaintySource(Protocol):
    """Where the pipeline gets each state's covariance: fed every accepted estimator
    result's committed substeps in order (a run's first substep starts it afresh), it gives
    the covariances at the states those substeps reach:
    :class:`satphase.core.uncertainty.UncertaintyPropagator`, the kernel rules' propagation
    in the estimator's kernel (:func:`uncertainty_source`)."""

    def add(self, substeps: Iterable[DenseStep], loop_ends: Sequence[tuple[int, bool]] = ()
            ) -> list[StateCovariance]:
        """Propagate over ``substeps``; the covariances at the states they reach.
        ``loop_ends``: (end stamp ns, closed loop or open arc) of the events ending inside
        them, whose theta_m_sigma :meth:`take_loop_sigmas` then gives."""

    def take_loop_sigmas(self) -> dict[int, float]:
        """theta_m_sigma (rad) of the loops ended since the last call, by end stamp."""

    def take_turn_sigmas(self) -> dict[int, float]:
        """The 1-sigma (rad) of n . (d2 - d1) of those loops (the ends held), by end stamp."""


def uncertainty_source(config: EstimatorConfig) -> UncertaintySource | None:
    """The covariance source for ``config``'s noise levels; None when none is stated (no
    propagation, no substeps kept for it, no /satphase/imu)."""
    if not config.uncertainty:
        return None
    return UncertaintyPropagator(
        config.inertia_noise, config.internal_momentum_noise, config.initial_attitude_sigma,
        config.initial_angular_velocity_sigma, config.angular_momentum_sigma,
        body_rate_start=bool(config.initial_angular_velocity),
        interpolation_order=config.interpolation_order, kernel=config.kernel)


#: Cov(d)'s entries in a StateCovariance's Cov(d, dPi) (6 x 6, row-major).
_ATTITUDE_BLOCK: Final = (0, 1, 2, 6, 7, 8, 12, 13, 14)


def _frame_at(frames: deque[tuple[int, str]], state_stamp: int) -> str:
    """The body frame of the state at ``state_stamp``: its sample's frame_id, the pending
    (stamp, frame_id) entries up to it dropped from ``frames``; else the default."""
    while frames:
        stamp, telemetry_frame = frames[0]
        if stamp > state_stamp:
            break
        frames.popleft()
        if stamp == state_stamp:
            return telemetry_frame or _DEFAULT_BODY_FRAME
    return _DEFAULT_BODY_FRAME


class TelemetryPipeline:
    """Pairer + estimator + rules + counters.

    ``parameters``: flat predictor parameters (names of :mod:`satphase.core.parameters`);
    missing ones take their defaults. ``internal_momentum_available``: False when the input
    has no internal-momentum topic at all (every inertia half is then a sample, L_o = 0).

    Attributes
    ----------
    parameters : dict
        The current values of every predictor parameter (run-time changes included).
    config : EstimatorConfig
        The estimator configuration in effect (changes wait for the next reset).
    expect_internal_momentum : bool
        Whether samples pair an inertia half with an internal-momentum half.
    expect_measured_attitude : bool
        Whether measured attitudes are checked (``use_measured_attitude`` and, for a
        replay, the input has them); if not, the estimator keeps no substeps.
    closure_gap_warn : float
        Loop closure gap (rad) above which a loop's status warns.
    samples : int
        Samples accepted by the estimator.
    rejections : dict
        Rejections by reason code (pairing, frame, estimator and malformed), non-zero only.
    resets : int
        Estimator resets (explicit and time jumps).
    loops_closed : int
        Events reported (closed loops and open arcs, ``LoopEvent.kind``); ``last_loop`` is
        the newest (None before the first).
    loop_warnings : dict
        WARNs of the loops reported, by kind (``closure_gap``, ``formula_residual``);
        :meth:`warnings` adds the measured-attitude check's.
    last_stamp_ns : int or None
        Stamp of the last accepted sample since the last reset.
    last_inertia_ns, last_internal_momentum_ns : int or None
        Header stamps of the last half received on each topic (the position of an event).
    measured : MeasuredAttitudeCheck
        The measured-attitude check and its counters (rejected measurements are counted
        there, not in ``rejections``).
    body_frame : str
        frame_id of the attitude residuals: that of the current run's first sample.
    """

    def __init__(self, parameters: Mapping[str, Any] | None = None, *,
                 internal_momentum_available: bool = True,
                 measured_attitude_available: bool = True) -> None:
        values = merge_parameters(defaults('estimator', 'pipeline', 'node'), parameters)
        self.config: EstimatorConfig = validate_parameters(values)
        self.parameters: dict[str, Any] = values
        self.expect_internal_momentum = (internal_momentum_available
                                         and bool(values['use_internal_momentum']))
        self.closure_gap_warn = float(values['closure_gap_warn'])
        self._reset_on_time_jump = bool(values['reset_on_time_jump'])
        self.pairer = SamplePairer(self.expect_internal_momentum, int(values['max_pending']))
        self.estimator = AttitudeEstimator(self.config)
        self._frames: deque[tuple[int, str]] = deque()
        self.samples = 0
        self.rejections: dict[str, int] = {}
        self.resets = 0
        self.loops_closed = 0
        self.loop_warnings: dict[str, int] = {}
        self.last_loop: LoopEvent | None = None
        self.last_stamp_ns: int | None = None
        self.last_inertia_ns: int | None = None
        self.last_internal_momentum_ns: int | None = None
        self.measured = MeasuredAttitudeCheck(float(values['measured_attitude_history']),
                                              float(values['attitude_residual_warn']),
                                              float(values['phase_residual_warn']),
                                              float(values['measured_attitude_noise']),
                                              float(values['residual_warn_sigmas']))
        self.inertial_frame_id = str(values['inertial_frame_id'])
        self.body_frame = _DEFAULT_BODY_FRAME
        self.expect_measured_attitude = (measured_attitude_available
                                         and bool(values['use_measured_attitude']))
        self._start_uncertainty()

    def _start_uncertainty(self) -> None:
        """The covariance source of the current config (None: no noise stated). Without
        measured attitudes and without it, the estimator's dense output is not needed: the
        compiled path then runs."""
        self.uncertainty = uncertainty_source(self.config)
        # (the check's residuals take the prediction's Cov(d) at the states: _advance)
        self.measured.prediction_covariance = self.uncertainty is not None
        # By state stamp: the covariances made before their state came out, (source, row),
        # and the states out before their covariance was made (a run's first, in the
        # warm-up), (source, attitude, momentum, omega, frame).
        self._covariances: dict[int, tuple[int, list[float]]] = {}
        self._uncovered: dict[int, tuple[int, Quaternion, Vector3, Vector3, str]] = {}
        self._need_substeps = self.expect_measured_attitude or self.uncertainty is not None

    def _advance(self, substeps: Sequence[DenseStep], loops: Mapping[int, list[LoopEvent]],
                 source: int | None) -> None:
        """Propagate the covariance over a result's ``substeps`` (a block's sample by
        sample: ``source`` None), keeping the covariances at the states they reach; the
        ``loops`` ending in them (by sample index; a feed's under ``source``) get their
        theta_m_sigma, in place."""
        uncertainty = self.uncertainty
        assert uncertainty is not None
        if not substeps:
            return
        found = self._covariances
        if source is None and isinstance(substeps, DenseLog):
            groups: Iterable[tuple[int, Sequence[DenseStep]]] = [
                (index, substeps.of_sample(index))
                for index in sorted(set(substeps.samples().tolist()))]
        else:
            groups = [(source or 0, substeps)]
        check = self.measured if self.expect_measured_attitude else None
        for group_source, steps in groups:
            ended = loops.get(group_source, [])
            states = uncertainty.add(steps, [(loop.end_ns, loop.kind == KIND_LOOP)
                                             for loop in ended])
            for state in states:
                flat = state.covariance
                found[state.stamp_ns] = (group_source, [flat[i] for i in _ATTITUDE_BLOCK]
                                         + list(state.angular_velocity))
            if check is not None and states:
                check.add_covariances(steps[-1][4][0], [
                    (state.stamp_ns, found[state.stamp_ns][1][:9]) for state in states])
            if ended:
                sigmas = uncertainty.take_loop_sigmas()
                turns = uncertainty.take_turn_sigmas()
                ended[:] = [replace(loop, theta_m_sigma=sigmas[loop.end_ns],
                                    turn_sigma=turns[loop.end_ns])
                            if loop.end_ns in sigmas else loop for loop in ended]

    def _cover(self, states: Iterable[tuple[int, Quaternion, Vector3, Vector3, str, int]],
               out: Emitted) -> None:
        """Put the ``states`` (stamp, attitude, momentum, omega, frame, source) whose
        covariance is known now (:meth:`_advance`) into ``out.imu``, in stamp order, each
        with the source of the later of the two, state and covariance."""
        found = self._covariances
        uncovered = self._uncovered
        for stamp, attitude, momentum, omega, frame, state_source in states:
            uncovered[stamp] = (state_source, attitude, momentum, omega, frame)
        ready = sorted(uncovered.keys() & found.keys())
        if not ready:
            return
        rows = [(uncovered.pop(stamp), found.pop(stamp)) for stamp in ready]
        out.imu.append(StateArrays(
            np.array(ready, dtype=np.int64),
            np.array([state[1] for state, _ in rows], dtype=np.float64).reshape(-1, 4),
            np.array([state[2] for state, _ in rows], dtype=np.float64).reshape(-1, 3),
            np.array([state[3] for state, _ in rows], dtype=np.float64).reshape(-1, 3),
            [state[4] for state, _ in rows],
            np.array([max(state[0], made[0]) for state, made in rows], dtype=np.int64),
            np.array([made[1] for _, made in rows],
                     dtype=np.float64).reshape(-1, COVARIANCE_WIDTH)))

    # ------------------------------------------------------------------ counters
    @property
    def rejected(self) -> int:
        """Total rejections."""
        return sum(self.rejections.values())

    @property
    def pending_count(self) -> int:
        """Halves waiting for their partner."""
        return self.pairer.pending_count

    def warnings(self) -> dict[str, int]:
        """The WARNs raised so far by kind (:data:`satphase.core.report.WARNING_KINDS`, every
        kind present): the loops' (closure gap, formula check, with the thresholds in effect
        when each loop was reported) and the measured-attitude check's."""
        return warning_counts({**self.loop_warnings,
                               WARN_PHASE_RESIDUAL: self.measured.phase_warnings,
                               WARN_ATTITUDE_RESIDUAL: self.measured.residual_warnings})

    def _count(self, rejection: Rejection, out: Emitted) -> None:
        self.rejections[rejection.reason] = self.rejections.get(rejection.reason, 0) + 1
        out.rejections.append(rejection)

    # ------------------------------------------------------------------ telemetry
    def add_inertia(self, stamp_ns: int, inertia: Inertia6, frame_id: str) -> Emitted:
        """An inertia half: (ixx, ixy, ixz, iyy, iyz, izz) kg m^2 in ``frame_id``."""
        self.last_inertia_ns = stamp_ns
        samples, dropped = self.pairer.add_inertia(stamp_ns, inertia, frame_id)
        return self._process(samples, dropped, frame_id)

    def add_internal_momentum(self, stamp_ns: int, momentum: Vector3, frame_id: str
                              ) -> Emitted:
        """An internal-momentum half: L_o kg m^2/s in ``frame_id``."""
        self.last_internal_momentum_ns = stamp_ns
        samples, dropped = self.pairer.add_internal_momentum(stamp_ns, momentum, frame_id)
        return self._process(samples, dropped, frame_id)

    def reject_malformed(self, detail: str) -> Emitted:
        """A telemetry message whose bytes do not decode."""
        out = Emitted()
        self._count(Rejection(REASON_MALFORMED, None, detail), out)
        return out

    def drop_pending(self) -> Emitted:
        """Drop every waiting half as ``unpaired`` (the node's wall-clock pairing timeout)."""
        out = Emitted()
        for dropped in self.pairer.drop_all():
            self._count(Rejection(dropped.reason, dropped.stamp_ns, dropped.detail), out)
        return out

    def finish(self) -> Emitted:
        """End of stream: flush the estimator's look-ahead, drop waiting halves as unpaired,
        reject the measurements the prediction never reached."""
        out = Emitted()
        self._take(self.estimator.finish(), [], '', out, 0)
        out.extend(self.drop_pending())
        self._measured_output(self.measured.finish(), out, 0)
        return out

    # ------------------------------------------------------------------ measured attitude
    def add_measured_attitude(self, stamp_ns: int, quaternion: Sequence[float],
                              frame_id: str) -> Emitted:
        """A measured attitude (x, y, z, w), body reference frame -> ``frame_id`` (which must
        be ``inertial_frame_id`` or empty). Ignored when measured attitudes are not checked
        (``expect_measured_attitude`` false)."""
        out = Emitted()
        if not self.expect_measured_attitude:
            return out
        self._measured_output(self.check_measurement(stamp_ns, quaternion, frame_id), out, 0)
        return out

    def reject_malformed_measurement(self, detail: str) -> Emitted:
        """A measured-attitude message whose bytes do not decode (ignored, as any, when
        measured attitudes are not checked)."""
        out = Emitted()
        if not self.expect_measured_attitude:
            return out
        self._measured_output(self.check_malformed_measurement(detail), out, 0)
        return out

    def check_measurement(self, stamp_ns: int, quaternion: Sequence[float], frame_id: str
                          ) -> MeasuredOutput:
        """What :meth:`add_measured_attitude` hands the measured-attitude check, and its
        answer (not yet an Emitted): an arrival of :meth:`feed_block`."""
        return self.measured.add_measurement(stamp_ns, quaternion, frame_id,
                                             self.inertial_frame_id)

    def check_malformed_measurement(self, detail: str) -> MeasuredOutput:
        """:meth:`reject_malformed_measurement`'s answer of the check (an arrival of
        :meth:`feed_block`)."""
        return self.measured.reject(REASON_MALFORMED, None, detail)

    def _measured_output(self, measured: MeasuredOutput, out: Emitted, source: int) -> None:
        if not measured:
            return
        frame = self.body_frame
        out.residuals.extend((residual, frame) for residual in measured.residuals)
        out.residual_sources.extend([source] * len(measured.residuals))
        out.loop_checks.extend(measured.checks)
        out.check_sources.extend([source] * len(measured.checks))
        out.rejections.extend(Rejection(reason, stamp, f'measured attitude: {detail}')
                              for reason, stamp, detail in measured.rejected)

    def _process(self, samples: list[TelemetrySample], dropped: list[PairingRejection],
                 frame_id: str) -> Emitted:
        """A half's paired samples, each a block of one (source 0, the half)."""
        out = Emitted()
        for rejection in dropped:
            self._count(Rejection(rejection.reason, rejection.stamp_ns, rejection.detail), out)
        for sample in samples:
            result = self._estimate(sample)
            if isinstance(result, FeedResult) and not result.accepted \
                    and result.reason == REASON_OUT_OF_ORDER and self._reset_on_time_jump:
                out.time_jumps.append(sample.stamp_ns)
                self._reset_estimator(out)
                result = self._estimate(sample)
            self._take(result, [sample.stamp_ns], frame_id, out, 0)
        return out

    def feed_block(self, stamps: npt.ArrayLike, inertia: npt.ArrayLike,
                   internal: npt.ArrayLike, frame_id: str,
                   arrivals: Sequence[Arrival] = ()) -> Emitted:
        """N telemetry samples whose two halves carry the same stamps, in this order, in the
        same ``frame_id``: ``stamps`` int64[N] (ns), ``inertia`` float64[N, 6], ``internal``
        float64[N, 3]. Exactly what ``add_inertia`` then ``add_internal_momentum`` of each
        sample in turn give (the sources: the samples' indices), in bulk when no half is
        pending but for newer stamps, the stamps increase past the last accepted one, and
        both halves are expected (:meth:`block_feedable`); else half by half. The caller
        applies pipeline events (:class:`EventScheduler`) between blocks, never inside one.

        ``arrivals``: measured attitudes among the samples, (cut, check) in order: after the
        first ``cut`` samples, ``check()`` (:meth:`check_measurement` or
        :meth:`check_malformed_measurement` of the measurement, bound) runs, exactly as
        :meth:`add_measured_attitude` there would (the source of arrival ``j``: N + j). The
        estimator, which never sees a measurement, takes the block whole: a star tracker
        does not split it.
        """
        stamp_array, inertia_array, internal_array = block_arrays(stamps, inertia, internal)
        n = stamp_array.shape[0]
        out = Emitted()
        if not self.block_feedable(stamp_array):
            pending = list(enumerate(arrivals))
            for k in range(n + 1):
                while pending and pending[0][1][0] <= k:
                    j, (_cut, check) = pending.pop(0)
                    self._measured_output(check(), out, n + j)
                if k == n:
                    break
                stamp = int(stamp_array[k])
                out.extend(self.add_inertia(stamp, tuple(inertia_array[k].tolist()), frame_id),
                           k)
                out.extend(self.add_internal_momentum(
                    stamp, tuple(internal_array[k].tolist()), frame_id), k)
            return out
        stamp_list = stamp_array.tolist()
        self.last_inertia_ns = self.last_internal_momentum_ns = stamp_list[-1]
        self.pairer.mark_completed(stamp_list[-1])
        self._take(self._estimate((stamp_array, inertia_array, internal_array)), stamp_list,
                   frame_id, out, None, arrivals)
        return out

    def block_feedable(self, stamps: npt.NDArray[np.int64]) -> bool:
        """Whether :meth:`feed_block` feeds a block of samples with these ``stamps`` in bulk
        (else half by half): there are some, both halves are expected, the stamps increase
        past the last accepted one, and no half is pending but for stamps newer than the
        block's (with room for one more in the pairer)."""
        n = stamps.shape[0]
        last = self.estimator.last_stamp_ns
        if not (n > 0 and self.expect_internal_momentum
                and (n == 1 or bool((stamps[1:] > stamps[:-1]).all()))
                and (last is None or int(stamps[0]) > last)):
            return False
        pairer = self.pairer
        waiting = pairer.pending_count
        if not waiting:
            return True
        # Halves waiting for partners newer than the whole block (a separate recorder's
        # interleaving): each of its samples, half by half, would wait beside them (room for
        # one more) and drop none of them (none older).
        oldest = pairer.oldest_pending()
        return waiting < pairer.max_pending and oldest is not None and oldest > int(stamps[-1])

    def _estimate(self, samples: TelemetrySample | tuple[
            npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]
                  ) -> FeedResult | BlockResult:
        """The one call of the estimator: one sample by ``feed``, a block by ``feed_block``
        (the same results; a block of one costs feed_block ~8 us more than feed, the live
        node's every sample)."""
        if isinstance(samples, TelemetrySample):
            return self.estimator.feed(samples, self._need_substeps)
        return self.estimator.feed_block(*samples, self._need_substeps)

    def _take(self, result: FeedResult | BlockResult, stamps: list[int], frame_id: str,
              out: Emitted, source: int | None, arrivals: Sequence[Arrival] = ()) -> None:
        """The one collector: the bookkeeping of what the estimator made of samples with
        these ``stamps`` (none: a flush), all in ``frame_id``, in sample order: rejections
        counted, withdrawn samples, the accepted ones' count, body frame and frames, each
        state's frame (that of the accepted sample with its stamp), loops and measured
        outputs. ``source``: the source of every output (None: its sample's index; an
        arrival's, :meth:`feed_block`'s, N + its index)."""
        if type(result) is FeedResult:
            # A block of one (the live node's every sample, a flush): the same bookkeeping,
            # directly on the one record (no per-sample lists, sets or arrays).
            self._take_one(result, stamps, frame_id, out, 0 if source is None else source)
            return
        assert isinstance(result, BlockResult)
        records = result.records
        state_stamps = result.stamps.tolist()
        if self.uncertainty is not None:
            # (before the loops are counted and checked: they get their theta_m_sigma)
            self._advance(result.substeps, {index: record.loops for index, record in records
                                            if record.accepted and record.loops}, None)
        rejected = [index for index, record in records if not record.accepted]
        if rejected:
            skip = set(rejected)
            accepted = [stamp for k, stamp in enumerate(stamps) if k not in skip]
        else:
            accepted = stamps
        if accepted and self.last_stamp_ns is None:
            # the run's first sample names its body frame
            self.body_frame = frame_id or _DEFAULT_BODY_FRAME
        withdrawn: list[int] = []
        loops = {index: record.loops for index, record in records
                 if record.accepted and record.loops}
        # What the measured-attitude check makes of the block's substeps and loops, by sample
        # (and of the arrivals among them, each where it came: its outputs by N + its index,
        # after the samples'). Substeps kept for the uncertainty alone are not the check's.
        substeps = result.substeps if self.expect_measured_attitude else ()
        measured = self.measured.add_prediction_block(
            substeps, loops, [(cut, check, len(stamps) + j)
                              for j, (cut, check) in enumerate(arrivals)]) \
            if substeps or loops or arrivals else []
        if arrivals:
            measured.sort(key=_first)
        m = 0
        for index, record in records:
            while m < len(measured) and measured[m][0] < index:
                self._measured_output(measured[m][1], out,
                                      measured[m][0] if source is None else source)
                m += 1
            if not record.accepted:
                self._count(Rejection(record.reason or 'rejected', stamps[index],
                                      record.detail), out)
                continue
            if record.withdrawn is not None:
                # An accepted sample (that produced no output yet) is rejected after all.
                withdrawn.append(record.withdrawn[0])
                self.samples -= 1
                self._count(Rejection(REASON_INTEGRATION_FAILED, record.withdrawn[0],
                                      record.withdrawn[1]), out)
            self._count_loops(record.loops, out, index if source is None else source)
            if record.reason is not None:
                self._count(Rejection(record.reason, None, record.detail), out)
        for index, output in measured[m:]:
            self._measured_output(output, out, index if source is None else source)
        frames = self._frames
        if withdrawn:
            frames = self._frames = deque(f for f in frames if f[0] not in withdrawn)
        if accepted:
            self.samples += len(accepted)
            self.last_stamp_ns = accepted[-1]
            frames.extend([(stamp, frame_id) for stamp in accepted if stamp not in withdrawn]
                          if withdrawn else [(stamp, frame_id) for stamp in accepted])
        if not state_stamps:
            return
        state_frames = [_frame_at(frames, state_stamp) for state_stamp in state_stamps]
        state_sources = result.sample_index if source is None \
            else np.full(len(state_frames), source, dtype=np.int64)
        out.add_states(StateArrays(
            result.stamps, result.attitude, result.momentum, result.omega, state_frames,
            state_sources))
        if self.uncertainty is not None:
            self._cover(zip(state_stamps, result.attitude.tolist(), result.momentum.tolist(),
                            result.omega.tolist(), state_frames, state_sources.tolist()), out)

    def _take_one(self, result: FeedResult, stamps: list[int], frame_id: str, out: Emitted,
                  source: int) -> None:
        """:meth:`_take` of one feed's result (``stamps``: its sample's, or none for a
        flush), step for step as :meth:`_take` goes through a block's records."""
        if not result.accepted:
            self._count(Rejection(result.reason or 'rejected', stamps[0], result.detail), out)
            return
        if stamps and self.last_stamp_ns is None:
            # the run's first sample names its body frame
            self.body_frame = frame_id or _DEFAULT_BODY_FRAME
        withdrawn = result.withdrawn
        if withdrawn is not None:
            # An accepted sample (that produced no output yet) is rejected after all.
            self.samples -= 1
            self._count(Rejection(REASON_INTEGRATION_FAILED, withdrawn[0], withdrawn[1]), out)
        if self.uncertainty is not None:
            self._advance(result.substeps, {source: result.loops}, source)
        if result.loops or result.substeps or result.reason is not None:
            self._collect_events(result, out, source)
        frames = self._frames
        if withdrawn is not None:
            gone = withdrawn[0]
            frames = self._frames = deque(f for f in frames if f[0] != gone)
        if stamps:
            stamp = stamps[0]
            self.samples += 1
            self.last_stamp_ns = stamp
            if withdrawn is None or stamp != withdrawn[0]:
                frames.append((stamp, frame_id))
        states = result.states
        if not states:
            return
        state_frames = [_frame_at(frames, state.stamp_ns) for state in states]
        out.add_records(states, state_frames, source)
        if self.uncertainty is not None:
            self._cover([(state.stamp_ns, state.attitude, state.body_momentum,
                          state.angular_velocity, frame, source)
                         for state, frame in zip(states, state_frames)], out)

    def _count_loops(self, loops: list[LoopEvent], out: Emitted, source: int) -> None:
        """A result's loops, to the output and counted."""
        if loops:
            out.loops.extend(loops)
            out.loop_sources.extend([source] * len(loops))
            self.loops_closed += len(loops)
            self.last_loop = loops[-1]
            for loop in loops:
                for kind in loop_warnings(loop, self.closure_gap_warn):
                    self.loop_warnings[kind] = self.loop_warnings.get(kind, 0) + 1

    def _collect_events(self, result: FeedResult, out: Emitted, source: int) -> None:
        """Everything of a feed's result but its states: loops (counted), what the
        measured-attitude check makes of its prediction, a rejection of its last intervals."""
        self._count_loops(result.loops, out, source)
        substeps = result.substeps if self.expect_measured_attitude else ()
        if substeps or result.loops:
            self._measured_output(self.measured.add_prediction(substeps, result.loops),
                                  out, source)
        if result.reason is not None and result.accepted:
            # finish() could not integrate the last held-back intervals.
            self._count(Rejection(result.reason, None, result.detail), out)

    # ------------------------------------------------------------------ resets and changes
    def _reset_estimator(self, out: Emitted) -> None:
        """Flush what a look-ahead holds, then restart at the next sample with the current
        parameters (run-time estimator changes take effect here)."""
        self._take(self.estimator.finish(), [], '', out, 0)
        self._measured_output(self.measured.reset(), out, 0)
        self.config = validate_parameters(self.parameters)
        self.estimator.reset(self.config)
        self._start_uncertainty()
        self._frames.clear()
        self.last_stamp_ns = None
        self.resets += 1

    def reset(self, reason: str = '') -> tuple[PipelineEvent, Emitted]:
        """An explicit reset: forget waiting halves, flush, restart at the next sample.

        Returns the event to record and what the flush emitted.
        """
        event = PipelineEvent('reset', self.last_inertia_ns, self.last_internal_momentum_ns,
                              reason=reason)
        return event, self._apply_reset()

    def _apply_reset(self) -> Emitted:
        out = Emitted()
        self.pairer.reset()
        self._reset_estimator(out)
        return out

    def check_parameters(self, changes: Mapping[str, Any]) -> None:
        """ParameterError if ``changes`` may not be applied (read-only, unknown, invalid)."""
        for name in changes:
            try:
                spec = predictor_spec(name)
            except KeyError:
                raise ParameterError(name, 'unknown parameter') from None
            if spec.read_only and changes[name] != self.parameters.get(name):
                raise ParameterError(name, 'is read-only (fixed at start-up)')
        config = validate_parameters({**self.parameters, **changes})
        if config.kernel == 'compiled':
            # The estimator resolves its kernel when the next reset rebuilds it: refuse the
            # change now, not there (ParameterError if the extension is not built).
            resolve_kernel(config.kernel)

    def set_parameters(self, changes: Mapping[str, Any], reason: str = '') -> PipelineEvent:
        """Apply checked run-time changes; returns the event to record."""
        self.check_parameters(changes)
        event = PipelineEvent('parameters', self.last_inertia_ns,
                              self.last_internal_momentum_ns, dict(changes), reason)
        self._apply_parameters(changes)
        return event

    def _apply_parameters(self, changes: Mapping[str, Any]) -> None:
        self.parameters.update(changes)
        self.closure_gap_warn = float(self.parameters['closure_gap_warn'])
        self._reset_on_time_jump = bool(self.parameters['reset_on_time_jump'])
        self.measured.attitude_residual_warn = float(self.parameters['attitude_residual_warn'])
        self.measured.phase_residual_warn = float(self.parameters['phase_residual_warn'])
        self.measured.measurement_noise = float(self.parameters['measured_attitude_noise'])
        self.measured.warn_sigmas = float(self.parameters['residual_warn_sigmas'])

    def apply(self, event: PipelineEvent) -> Emitted:
        """Apply a recorded event (the replay), as the node did when it made it."""
        if event.kind == 'reset':
            return self._apply_reset()
        self.check_parameters(event.parameters)
        self._apply_parameters(event.parameters)
        return Emitted()


class EventScheduler:
    """Places recorded events in a replayed telemetry stream where the node made them.

    An event applies right after the halves named by its ``after_*`` stamps. Halves of a
    topic that come (in the bag's order) after that topic's mark but before the other
    topic's mark are held back and processed after the event, so the interleaving the
    pipeline sees around an event is the node's. A mark that never comes (a recording that
    lost it) applies the event at the end of the stream; such events are counted in
    ``misplaced``. Duplicate stamps resolve to the first occurrence after the previous event.
    """

    def __init__(self, events: list[PipelineEvent], internal_momentum_expected: bool) -> None:
        self._events: deque[PipelineEvent] = deque(events)
        self._momentum = internal_momentum_expected
        self._last: dict[str, int | None] = {HALF_INERTIA: None, HALF_INTERNAL_MOMENTUM: None}
        self._held: deque[tuple[str, int | None, Any]] = deque()
        self.applied = 0
        self.misplaced = 0

    def _mark(self, event: PipelineEvent, half: str) -> int | None:
        return event.after_inertia_ns if half == HALF_INERTIA else \
            event.after_internal_momentum_ns

    def _reached(self, event: PipelineEvent, half: str) -> bool:
        if half == HALF_INTERNAL_MOMENTUM and not self._momentum:
            return True
        return self._last[half] == self._mark(event, half)

    def route(self, half: str, stamp_ns: int | None, item: Any
              ) -> Iterator[tuple[str, Any]]:
        """Feed one half (``stamp_ns`` None: it did not decode); yields, in order,
        ``('half', item)`` to process and ``('event', event)`` to apply."""
        self._held.append((half, stamp_ns, item))
        yield from self._drain()

    def _drain(self) -> Iterator[tuple[str, Any]]:
        while True:
            event = self._events[0] if self._events else None
            if event is not None and all(self._reached(event, h)
                                         for h in (HALF_INERTIA, HALF_INTERNAL_MOMENTUM)):
                self._events.popleft()
                self.applied += 1
                yield 'event', event
                continue
            released = None
            for index, (half, stamp, item) in enumerate(self._held):
                if event is not None and self._reached(event, half):
                    continue   # past its mark: waits for the event
                released = index
                break
            if released is None:
                return
            half, stamp, item = self._held[released]
            del self._held[released]
            if stamp is not None:
                self._last[half] = stamp
            yield 'half', item

    def finish(self) -> Iterator[tuple[str, Any]]:
        """End of stream: events whose marks never came apply now, then the held halves."""
        while self._events:
            event = self._events.popleft()
            self.applied += 1
            self.misplaced += 1
            yield 'event', event
            yield from self._drain()
        yield from self._drain()
