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
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt

from satphase.core.config import EstimatorConfig, merge_parameters, validate_parameters
from satphase.core.estimator import AttitudeEstimator, BlockResult, block_arrays
from satphase.core.kernel import resolve_kernel
from satphase.core.measured import MeasuredAttitudeCheck, MeasuredOutput
from satphase.core.pairing import PairingRejection, SamplePairer
from satphase.core.parameters import defaults, predictor_spec
from satphase.core.report import (WARN_ATTITUDE_RESIDUAL, WARN_PHASE_RESIDUAL, loop_warnings,
                                  warning_counts)
from satphase.core.types import (REASON_INTEGRATION_FAILED, REASON_MALFORMED, REASON_OUT_OF_ORDER,
                                 AttitudeResidual, FeedResult, Inertia6, LoopEvent, StateOutput,
                                 TelemetrySample, Vector3)
from satphase.errors import ParameterError

__all__ = [
    'HALF_INERTIA', 'HALF_INTERNAL_MOMENTUM', 'BlockEmitted', 'Emitted', 'EventScheduler',
    'PipelineEvent', 'Rejection', 'TelemetryPipeline',
]

HALF_INERTIA: Final = 'inertia'
HALF_INTERNAL_MOMENTUM: Final = 'internal_momentum'
Half = Literal['inertia', 'internal_momentum']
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


class Emitted:
    """What one pipeline call produced, in stamp order.

    ``states``: (state, telemetry frame_id) pairs; ``loops``: closed loops; ``rejections``:
    what was rejected by this call (telemetry and measured attitude); ``time_jumps``: stamps
    that reset the estimator (``reset_on_time_jump``); ``residuals``: (attitude residual,
    body frame_id) pairs of measured attitudes; ``loop_checks``: loops given their measured
    phase (``theta_measured``, ``phase_residual``). True when it holds outputs.
    """

    # A plain slotted class: one is made per telemetry half, on the hot path.
    __slots__ = ('states', 'loops', 'rejections', 'time_jumps', 'residuals', 'loop_checks')

    def __init__(self) -> None:
        self.states: list[tuple[StateOutput, str]] = []
        self.loops: list[LoopEvent] = []
        self.rejections: list[Rejection] = []
        self.time_jumps: list[int] = []
        self.residuals: list[tuple[AttitudeResidual, str]] = []
        self.loop_checks: list[LoopEvent] = []

    def __bool__(self) -> bool:
        return bool(self.states or self.loops or self.residuals or self.loop_checks)

    def extend(self, other: Emitted) -> None:
        """Append ``other``'s entries (a later call's) to this one's."""
        self.states.extend(other.states)
        self.loops.extend(other.loops)
        self.rejections.extend(other.rejections)
        self.time_jumps.extend(other.time_jumps)
        self.residuals.extend(other.residuals)
        self.loop_checks.extend(other.loop_checks)


@dataclass
class BlockEmitted:
    """What :meth:`TelemetryPipeline.feed_block` produced: the states as arrays (for bulk
    encoders), everything else as an :class:`Emitted` (whose ``states`` stay empty).

    ``stamps`` int64[M] (ns), ``attitude`` float64[M, 4] (x, y, z, w), ``momentum`` and
    ``omega`` float64[M, 3]: the states in output order; ``frames``: (first row, frame_id)
    runs, the telemetry frame of the states from that row on (frame_id as
    ``Emitted.states`` gives it). :meth:`to_emitted` is the per-half path's Emitted.
    """

    stamps: npt.NDArray[np.int64]
    attitude: npt.NDArray[np.float64]
    momentum: npt.NDArray[np.float64]
    omega: npt.NDArray[np.float64]
    frames: list[tuple[int, str]]
    emitted: Emitted
    #: For a block fed in bulk: the block's sample whose feed emitted each state, and
    #: (sample, Emitted) of the samples that emitted loops, residuals or loop checks (the
    #: per-half path: empty).
    sample_index: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64))
    parts: list[tuple[int, Emitted]] = field(default_factory=list)

    def state_frames(self) -> list[str]:
        """The frame_id of each state."""
        out: list[str] = []
        ends = [start for start, _ in self.frames[1:]] + [int(self.stamps.shape[0])]
        for (start, frame), end in zip(self.frames, ends):
            out.extend([frame] * (end - start))
        return out

    def to_emitted(self) -> Emitted:
        """Everything as one Emitted, the states as (StateOutput, frame_id) pairs."""
        out = Emitted()
        states = BlockResult(self.stamps, self.attitude, self.momentum, self.omega,
                             np.zeros(0, dtype=np.int64), []).states()
        out.states.extend(zip(states, self.state_frames()))
        other = self.emitted
        out.loops.extend(other.loops)
        out.rejections.extend(other.rejections)
        out.time_jumps.extend(other.time_jumps)
        out.residuals.extend(other.residuals)
        out.loop_checks.extend(other.loop_checks)
        return out

    @classmethod
    def from_emitted(cls, emitted: Emitted) -> BlockEmitted:
        """The arrays of an Emitted's states (the per-half path's result)."""
        m = len(emitted.states)
        out = cls(np.array([s.stamp_ns for s, _ in emitted.states], dtype=np.int64),
                  np.array([s.attitude for s, _ in emitted.states]).reshape(m, 4),
                  np.array([s.body_momentum for s, _ in emitted.states]).reshape(m, 3),
                  np.array([s.angular_velocity for s, _ in emitted.states]).reshape(m, 3),
                  [], Emitted())
        for row, (_, frame) in enumerate(emitted.states):
            if not out.frames or out.frames[-1][1] != frame:
                out.frames.append((row, frame))
        other = out.emitted
        other.loops, other.rejections = emitted.loops, emitted.rejections
        other.time_jumps, other.residuals = emitted.time_jumps, emitted.residuals
        other.loop_checks = emitted.loop_checks
        return out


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
                                              float(values['phase_residual_warn']))
        self.inertial_frame_id = str(values['inertial_frame_id'])
        self.body_frame = _DEFAULT_BODY_FRAME
        self.expect_measured_attitude = (measured_attitude_available
                                         and bool(values['use_measured_attitude']))
        # Without measured attitudes the estimator's dense output is not needed: the
        # compiled path then runs.
        self._need_substeps = self.expect_measured_attitude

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
        self._collect(self.estimator.finish(), out)
        out.extend(self.drop_pending())
        self._measured_output(self.measured.finish(), out)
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
        self._measured_output(self.measured.add_measurement(
            stamp_ns, quaternion, frame_id, self.inertial_frame_id), out)
        return out

    def reject_malformed_measurement(self, detail: str) -> Emitted:
        """A measured-attitude message whose bytes do not decode (ignored, as any, when
        measured attitudes are not checked)."""
        out = Emitted()
        if not self.expect_measured_attitude:
            return out
        self._measured_output(self.measured.reject(REASON_MALFORMED, None, detail), out)
        return out

    def _measured_output(self, measured: MeasuredOutput, out: Emitted) -> None:
        if not measured:
            return
        frame = self.body_frame
        out.residuals.extend((residual, frame) for residual in measured.residuals)
        out.loop_checks.extend(measured.checks)
        out.rejections.extend(Rejection(reason, stamp, f'measured attitude: {detail}')
                              for reason, stamp, detail in measured.rejected)

    def _process(self, samples: list[TelemetrySample], dropped: list[PairingRejection],
                 frame_id: str) -> Emitted:
        out = Emitted()
        for rejection in dropped:
            self._count(Rejection(rejection.reason, rejection.stamp_ns, rejection.detail), out)
        estimator = self.estimator
        for sample in samples:
            result = estimator.feed(sample, self._need_substeps)
            if not result.accepted and result.reason == REASON_OUT_OF_ORDER \
                    and self._reset_on_time_jump:
                out.time_jumps.append(sample.stamp_ns)
                self._reset_estimator(out)
                result = estimator.feed(sample, self._need_substeps)
            if not result.accepted:
                self._count(Rejection(result.reason or 'rejected', sample.stamp_ns,
                                      result.detail), out)
                continue
            if result.withdrawn is not None:
                self._withdraw(*result.withdrawn, out)
            self.samples += 1
            if self.last_stamp_ns is None:     # the run's first sample names its body frame
                self.body_frame = frame_id or _DEFAULT_BODY_FRAME
            self.last_stamp_ns = sample.stamp_ns
            self._frames.append((sample.stamp_ns, frame_id))
            self._collect(result, out)
        return out

    def feed_block(self, stamps: npt.ArrayLike, inertia: npt.ArrayLike,
                   internal: npt.ArrayLike, frame_id: str) -> BlockEmitted:
        """N telemetry samples whose two halves carry the same stamps, in this order, in the
        same ``frame_id``: ``stamps`` int64[N] (ns), ``inertia`` float64[N, 6], ``internal``
        float64[N, 3]. Exactly what ``add_inertia`` then ``add_internal_momentum`` of each
        sample in turn give (their Emitted, :meth:`BlockEmitted.to_emitted`), in bulk when
        nothing is pending, the stamps increase past the last accepted one, and both halves
        are expected; else by that per-half path. The caller applies pipeline events
        (:class:`EventScheduler`) between blocks, never inside one.
        """
        stamp_array, inertia_array, internal_array = block_arrays(stamps, inertia, internal)
        n = stamp_array.shape[0]
        if not self.block_feedable(stamp_array):
            out = Emitted()
            for k in range(n):
                stamp = int(stamp_array[k])
                out.extend(self.add_inertia(stamp, tuple(inertia_array[k].tolist()), frame_id))
                out.extend(self.add_internal_momentum(
                    stamp, tuple(internal_array[k].tolist()), frame_id))
            return BlockEmitted.from_emitted(out)
        stamp_list = stamp_array.tolist()
        self.last_inertia_ns = self.last_internal_momentum_ns = stamp_list[-1]
        self.pairer.mark_completed(stamp_list[-1])
        block = self.estimator.feed_block(stamp_array, inertia_array, internal_array,
                                          self._need_substeps)
        return self._collect_block(block, stamp_list, frame_id)

    def block_feedable(self, stamps: npt.NDArray[np.int64]) -> bool:
        """Whether :meth:`feed_block` feeds a block of samples with these ``stamps`` in bulk
        (else by the per-half path): there are some, both halves are expected, nothing is
        pending, and the stamps increase past the last accepted one."""
        n = stamps.shape[0]
        last = self.estimator.last_stamp_ns
        return n > 0 and self.expect_internal_momentum and not self.pairer.pending_count \
            and (n == 1 or bool(np.all(stamps[1:] > stamps[:-1]))) \
            and (last is None or int(stamps[0]) > last)

    def _collect_block(self, block: BlockResult, stamps: list[int], frame_id: str
                       ) -> BlockEmitted:
        """_process's bookkeeping for a block fed in bulk (no time jump can occur in it)."""
        out = Emitted()
        parts: list[tuple[int, Emitted]] = []
        rejected: set[int] = set()
        withdrawn: set[int] = set()
        for index, result in block.records:      # in sample order, as _process goes
            stamp = stamps[index]
            part = Emitted()
            if not result.accepted:
                self._count(Rejection(result.reason or 'rejected', stamp, result.detail), part)
                rejected.add(index)
            else:
                if result.withdrawn is not None:
                    withdrawn.add(result.withdrawn[0])
                    self.samples -= 1
                    self._count(Rejection(REASON_INTEGRATION_FAILED, result.withdrawn[0],
                                          result.withdrawn[1]), part)
                self._collect_events(result, part)
            out.extend(part)
            if part.loops or part.residuals or part.loop_checks:
                parts.append((index, part))
        accepted = [stamp for k, stamp in enumerate(stamps) if k not in rejected]
        if accepted:
            if self.last_stamp_ns is None:
                self.body_frame = frame_id or _DEFAULT_BODY_FRAME
            self.samples += len(accepted)
            self.last_stamp_ns = accepted[-1]
        # The frame of each state: that of the accepted sample with its stamp (_collect).
        pending = [f for f in self._frames if f[0] not in withdrawn] + \
            [(stamp, frame_id) for stamp in accepted if stamp not in withdrawn]
        names = sorted({frame or _DEFAULT_BODY_FRAME for _, frame in pending}
                       | {_DEFAULT_BODY_FRAME})
        code_of = {name: k for k, name in enumerate(names)}
        pending_stamps = np.array([stamp for stamp, _ in pending], dtype=np.int64)
        pending_codes = np.array([code_of[frame or _DEFAULT_BODY_FRAME]
                                  for _, frame in pending], dtype=np.int64)
        states = block.stamps
        where = np.searchsorted(pending_stamps, states)
        inside = where < pending_stamps.shape[0]
        found = np.zeros(states.shape[0], dtype=bool)
        found[inside] = pending_stamps[where[inside]] == states[inside]
        codes = np.full(states.shape[0], code_of[_DEFAULT_BODY_FRAME], dtype=np.int64)
        codes[found] = pending_codes[where[found]]
        frames: list[tuple[int, str]] = []
        if states.shape[0]:
            starts = [0] + (np.flatnonzero(np.diff(codes)) + 1).tolist()
            frames = [(start, names[int(codes[start])]) for start in starts]
            newest = int(states[-1])
            self._frames = deque(f for f in pending if f[0] > newest)
        else:
            self._frames = deque(pending)
        return BlockEmitted(block.stamps, block.attitude, block.momentum, block.omega, frames,
                            out, block.sample_index, parts)

    def _withdraw(self, stamp_ns: int, detail: str, out: Emitted) -> None:
        """An accepted sample (that produced no output yet) is rejected after all."""
        self.samples -= 1
        self._frames = deque(f for f in self._frames if f[0] != stamp_ns)
        self._count(Rejection(REASON_INTEGRATION_FAILED, stamp_ns, detail), out)

    def _collect(self, result: FeedResult, out: Emitted) -> None:
        frames = self._frames
        for state in result.states:
            frame = _DEFAULT_BODY_FRAME
            while frames:
                stamp, telemetry_frame = frames[0]
                if stamp > state.stamp_ns:
                    break
                frames.popleft()
                if stamp == state.stamp_ns:
                    frame = telemetry_frame or _DEFAULT_BODY_FRAME
                    break
            out.states.append((state, frame))
        self._collect_events(result, out)

    def _collect_events(self, result: FeedResult, out: Emitted) -> None:
        """Everything of a feed's result but its states: loops (counted), what the
        measured-attitude check makes of its prediction, a rejection of its last intervals."""
        if result.loops:
            out.loops.extend(result.loops)
            self.loops_closed += len(result.loops)
            self.last_loop = result.loops[-1]
            for loop in result.loops:
                for kind in loop_warnings(loop, self.closure_gap_warn):
                    self.loop_warnings[kind] = self.loop_warnings.get(kind, 0) + 1
        if result.substeps or result.loops:
            self._measured_output(self.measured.add_prediction(result.substeps, result.loops),
                                  out)
        if result.reason is not None and result.accepted:
            # finish() could not integrate the last held-back intervals.
            self._count(Rejection(result.reason, None, result.detail), out)

    # ------------------------------------------------------------------ resets and changes
    def _reset_estimator(self, out: Emitted) -> None:
        """Flush what a look-ahead holds, then restart at the next sample with the current
        parameters (run-time estimator changes take effect here)."""
        self._collect(self.estimator.finish(), out)
        self._measured_output(self.measured.reset(), out)
        self.config = validate_parameters(self.parameters)
        self.estimator.reset(self.config)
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
