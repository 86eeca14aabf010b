"""Offline replay: a telemetry bag in, the same bag plus the estimator's outputs out.

The bag's ``/satphase/inertia`` (``geometry_msgs/msg/InertiaStamped``) and
``/satphase/internal_momentum`` (``geometry_msgs/msg/Vector3Stamped``), in log-time order, go
through the very pipeline the live node runs (:class:`satphase.core.pipeline.TelemetryPipeline`
fed by :func:`satphase.io.telemetry.feed_messages`, a block at a time); the resets and
parameter changes the node recorded on ``/satphase/events`` are applied where the node made
them. Outputs, stamped with the sample stamp and logged at that stamp:

* ``/satphase/attitude`` (QuaternionStamped, frame ``inertial_frame_id``): R, body
  reference frame -> inertial, (x, y, z, w);
* ``/satphase/body_momentum`` (Vector3Stamped, the telemetry frame): Pi, kg m^2/s;
* ``/satphase/angular_velocity`` (Vector3Stamped, the telemetry frame): omega_B, rad/s;
* ``/satphase/loop_phase`` (DiagnosticArray, one status per loop, logged at the loop end);
* with ``/satphase/measured_attitude`` in the bag: ``/satphase/attitude_residual``
  (Vector3Stamped, per accepted measurement, at its stamp) and ``/satphase/loop_check``
  (DiagnosticArray, per loop whose ends the measurements cover, at the loop end); the
  summary's loops then carry ``theta_measured`` and ``phase_residual``.

Every WARN the run raises is counted by kind (:data:`satphase.core.report.WARNING_KINDS`:
closure gap, formula check, phase residual, attitude residual, misplaced events, damage):
``ReplayResult.warnings``, the summary's ``warnings``, the output's ``satphase.replay``
metadata.

Parameters, later overriding earlier: those stored in the bag, a ROS 2 parameter file, then
``name:=value`` overrides (:func:`satphase.io.parameter_file.resolve_parameters`).

Imports satphase.core and satphase.io only (no rclpy).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import accumulate
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from satphase.core.config import merge_parameters
from satphase.core.kernel import active_kernel
from satphase.core.pipeline import (HALF_INERTIA, HALF_INTERNAL_MOMENTUM, Emitted, EventScheduler,
                                    PipelineEvent, TelemetryPipeline)
from satphase.core.progress import ProgressCallback, ProgressTicker
from satphase.core.report import WARN_DAMAGE, WARN_EVENTS_MISPLACED, warn_thresholds
from satphase.core.types import AttitudeResidual, LoopEvent, StateOutput
from satphase.errors import BagError, DecodeError, MissingTopicsError, SatphaseError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.messages import (FEW_MESSAGES, STATE_TOPICS, TOPIC_ATTITUDE_RESIDUAL,
                                  TOPIC_EVENTS, TOPIC_IMU, TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                  TOPIC_LOOP_CHECK, TOPIC_LOOP_PHASE, TOPIC_MEASURED_ATTITUDE,
                                  TOPIC_TYPES, decode_event)
from satphase.io.metadata import PARAMETERS_METADATA_NAME, bag_parameters, parameters_metadata
from satphase.io.reader import ChannelInfo, MessageBlock, RawPart, open_bag
from satphase.io.storage import RawBlock
from satphase.io.telemetry import (CODE_MEASURED_ATTITUDE, HALF_CODE_INERTIA, TELEMETRY_CODES,
                                   Outputs, encode_outputs, feed_messages, telemetry_stamp)
from satphase.io.writer import (MESSAGE_HEAD_SIZE, AtomicFile, BagWriter, bag_input_paths,
                                check_output_path, same_file)

__all__ = ['OUTPUT_TOPICS', 'ReplayOutcome', 'ReplayResult', 'merge_loop_checks', 'replay_bag',
           'replay_telemetry']

#: Topics the replay writes (an input's own copies of them are not copied).
OUTPUT_TOPICS = (*STATE_TOPICS, TOPIC_LOOP_PHASE, TOPIC_ATTITUDE_RESIDUAL, TOPIC_LOOP_CHECK,
                 TOPIC_IMU)
#: Most loose messages (a bag not read in chunks) replayed as one block.
_LOOSE_BLOCK = 1024
#: The row the outputs of the end of the stream follow (after every input row).
_END_OF_STREAM = int(np.iinfo(np.int64).max)


@dataclass
class ReplayOutcome:
    """Everything :func:`replay_telemetry` produced (no I/O)."""

    states: list[tuple[StateOutput, str]]
    loops: list[LoopEvent]
    samples: int
    rejections: dict[str, int]
    residuals: list[tuple[AttitudeResidual, str]] = field(default_factory=list)
    loop_checks: list[LoopEvent] = field(default_factory=list)
    measured: dict[str, Any] = field(default_factory=dict)


def replay_telemetry(halves: Iterable[tuple[str, int, str, Sequence[float]]],
                     parameters: Mapping[str, Any], *, expect_internal_momentum: bool = True
                     ) -> ReplayOutcome:
    """Run the pipeline on decoded telemetry halves (the pure core of a replay).

    ``halves``: ``(topic, stamp_ns, frame_id, values)`` in arrival order, ``topic`` being
    ``/satphase/inertia`` (values = inertia6), ``/satphase/internal_momentum``
    (values = L_o) or ``/satphase/measured_attitude`` (values = (x, y, z, w), ``frame_id``
    the inertial frame). ``parameters``: flat predictor parameters.
    """
    pipe = TelemetryPipeline(parameters, internal_momentum_available=expect_internal_momentum)
    emitted = Emitted()
    for topic, stamp, frame, values in halves:
        if topic == TOPIC_INERTIA:
            emitted.extend(pipe.add_inertia(stamp, tuple(values), frame))  # type: ignore
        elif topic == TOPIC_INTERNAL_MOMENTUM and pipe.expect_internal_momentum:
            emitted.extend(pipe.add_internal_momentum(stamp, tuple(values),  # type: ignore
                                                      frame))
        elif topic == TOPIC_MEASURED_ATTITUDE:
            emitted.extend(pipe.add_measured_attitude(stamp, values, frame))
    emitted.extend(pipe.finish())
    return ReplayOutcome(emitted.states, merge_loop_checks(emitted.loops, emitted.loop_checks),
                         pipe.samples, dict(pipe.rejections), emitted.residuals,
                         emitted.loop_checks, pipe.measured.summary())


def merge_loop_checks(loops: list[LoopEvent], checks: Iterable[LoopEvent]) -> list[LoopEvent]:
    """``loops`` with each checked loop replaced by its check (same loop, measured phase
    filled in), matched by (index, start_ns, end_ns)."""
    by_key = {(c.index, c.start_ns, c.end_ns): c for c in checks}
    if not by_key:
        return loops
    return [by_key.get((loop.index, loop.start_ns, loop.end_ns), loop) for loop in loops]


def replay_warnings(pipe: TelemetryPipeline, events_misplaced: int, damage: str | None
                    ) -> dict[str, int]:
    """Every WARN of a replay by kind: the pipeline's, the recorded events not placed as
    live, and the input's damage (1 if damaged)."""
    counts = pipe.warnings()
    counts[WARN_EVENTS_MISPLACED] = events_misplaced
    counts[WARN_DAMAGE] = 1 if damage else 0
    return counts


def _recorded_events(reader: Any) -> tuple[list[PipelineEvent], int]:
    """The events a bag's ``/satphase/events`` holds, and how many messages did not decode."""
    events: list[PipelineEvent] = []
    bad = 0
    if TOPIC_EVENTS not in reader.channels:
        return events, bad
    for message in reader.messages([TOPIC_EVENTS]):
        try:
            events.extend(decode_event(message.data)[1])
        except DecodeError:
            bad += 1
    return events, bad


@dataclass
class ReplayResult:
    """What :func:`replay_bag` did. ``rejections``: reason code -> count (pairing + estimator)."""

    input: str
    output: str | None
    samples: int
    rejections: dict[str, int]
    loops: list[LoopEvent]
    parameters: dict[str, Any]
    damage: str | None = None
    messages_read: int = 0
    messages_written: int = 0
    resets: int = 0
    replaced_topics: list[str] = field(default_factory=list)
    events: int = 0
    events_misplaced: int = 0
    measured: dict[str, Any] | None = None
    kernel: str = ''
    #: The WARNs raised, by kind (:data:`satphase.core.report.WARNING_KINDS`, all present).
    warnings: dict[str, int] = field(default_factory=dict)
    #: The thresholds in effect at the end (rad): closure_gap_warn, phase_residual_warn,
    #: attitude_residual_warn (which loops the terminal and the report mark).
    thresholds: dict[str, float] = field(default_factory=dict)

    @property
    def rejected(self) -> int:
        """Total rejected samples/halves."""
        return sum(self.rejections.values())

    def summary(self) -> dict[str, Any]:
        """The ``--summary`` JSON document."""
        return {
            'samples': self.samples,
            'rejected': self.rejected,
            'rejections': dict(sorted(self.rejections.items())),
            'warnings': dict(self.warnings),
            'warn_thresholds': dict(self.thresholds),
            'loops': [loop.to_dict() for loop in self.loops],
            'input': self.input,
            'output': self.output,
            'damage': self.damage,
            'messages_read': self.messages_read,
            'messages_written': self.messages_written,
            'resets': self.resets,
            'events': self.events,
            'events_misplaced': self.events_misplaced,
            'measured_attitude': self.measured,
            'kernel': self.kernel,
            'parameters': self.parameters,
        }


def _progress_units(reader: Any) -> tuple[int | None, str, float]:
    """(messages in the bag or None, unit, samples per message) for the progress hook:
    samples when the bag counts its messages per topic, else messages."""
    counts = reader.message_counts
    total = sum(counts.values()) if counts else None
    samples = counts.get(TOPIC_INERTIA) if counts else None
    if total and samples:
        return total, 'sample', samples / total
    return total, 'msg', 1.0


def _message_block(messages: Sequence[tuple[ChannelInfo, int, int, int, bytes]]
                   ) -> MessageBlock:
    """Loose messages (as :meth:`~satphase.io.reader.BagReader.raw_messages` yields them) as
    one block."""
    if len(messages) == 1:
        # A block of one (the per-message replay's every message): the same arrays, made
        # from its values directly.
        info, log_time, publish_time, sequence, data = messages[0]
        payload = b''.join((data,))
        return MessageBlock(RawBlock(payload, np.array([log_time], dtype=np.uint64),
                                     np.array([publish_time], dtype=np.uint64),
                                     np.array([sequence], dtype=np.uint32),
                                     np.zeros(1, dtype=np.uint16), np.zeros(1, dtype=np.int64),
                                     np.array([len(payload)], dtype=np.int64)), {0: info})
    sizes = np.fromiter((len(m[4]) for m in messages), dtype=np.int64, count=len(messages))
    ends = np.cumsum(sizes)
    ids: dict[int, int] = {}
    infos: dict[int, ChannelInfo] = {}
    for m in messages:
        infos.setdefault(ids.setdefault(id(m[0]), len(ids)), m[0])
    block = RawBlock(b''.join(m[4] for m in messages),
                     np.array([m[1] for m in messages], dtype=np.uint64),
                     np.array([m[2] for m in messages], dtype=np.uint64),
                     np.array([m[3] for m in messages], dtype=np.uint32),
                     np.array([ids[id(m[0])] for m in messages], dtype=np.uint16),
                     ends - sizes, ends)
    return MessageBlock(block, infos)


def _blocks(parts: Iterable[RawPart], size: int | None) -> Iterator[MessageBlock]:
    """The messages of ``parts`` as blocks: a chunk read as one stays one (``size`` None),
    loose messages are gathered up to :data:`_LOOSE_BLOCK` a block; ``size`` 1: every
    message a block of one (the reference the blocks are tested against)."""
    loose: list[tuple[ChannelInfo, int, int, int, bytes]] = []
    for part in parts:
        if isinstance(part, MessageBlock):
            if loose:
                yield _message_block(loose)
                loose = []
            if size is None:
                yield part
            else:
                yield from (_message_block([m]) for m in part.messages())
            continue
        loose.append(part)
        if len(loose) >= (size or _LOOSE_BLOCK):
            yield _message_block(loose)
            loose = []
    if loose:
        yield _message_block(loose)


class _Replay:
    """The replay of a bag's messages into OUT, a block at a time (:meth:`block`), then the
    end of the stream (:meth:`finish`): each input message's copy, then what feeding it
    emitted (per state its attitude, body momentum and angular velocity, then loops,
    residuals, loop checks), in the order and with the bytes of feeding the messages one by
    one. Recorded events are applied where the node made them (:class:`EventScheduler`)."""

    def __init__(self, pipe: TelemetryPipeline, writer: BagWriter, copy_ids: Mapping[str, int],
                 output_ids: Mapping[str, int], inertial_frame: str,
                 scheduler: EventScheduler | None) -> None:
        self.pipe = pipe
        self.writer = writer
        self.copy_ids = copy_ids
        self.output_ids = output_ids
        self.inertial_frame = inertial_frame
        self.scheduler = scheduler
        self.loops: list[LoopEvent] = []
        self.checks: list[LoopEvent] = []

    def block(self, part: MessageBlock) -> None:
        """One block of the input: its copies, then the outputs of its telemetry."""
        block = part.block
        codes = part.topic_codes(TELEMETRY_CODES)
        if self.scheduler is None:
            rows = np.flatnonzero(codes)
            fed = feed_messages(self.pipe, codes, block.data, block.starts, block.ends, rows)
            pieces: list[tuple[Outputs, NDArray[np.int64], int]] = []
            self._encode(fed, rows, 0, pieces)
            self._write(part, pieces)
            return
        # Telemetry halves are routed around the events (held back, released later); a
        # measured attitude is not: a residual depends on the measurement's stamp and value
        # only, not on where it comes among the telemetry.
        pieces = []
        held: list[tuple[int, bytes]] = []    # (code, data) of the halves to feed next
        after: list[int] = []                 # the row each follows
        position = 0
        for row in np.flatnonzero(codes).tolist():
            code = int(codes[row])
            data = block.data[int(block.starts[row]):int(block.ends[row])]
            if code == CODE_MEASURED_ATTITUDE:
                held.append((code, data))
                after.append(row)
                continue
            half = HALF_INERTIA if code == HALF_CODE_INERTIA else HALF_INTERNAL_MOMENTUM
            for kind, item in self.scheduler.route(half, telemetry_stamp(data), (code, data)):
                if kind == 'half':
                    held.append(item)
                    after.append(row)
                    continue
                position = self._feed(held, after, pieces, position)
                held, after = [], []
                self._encode(self.pipe.apply(item), np.array([row]), position, pieces)
                position += 1
        self._feed(held, after, pieces, position)
        self._write(part, pieces)

    def _feed(self, held: list[tuple[int, bytes]], after: list[int],
              pieces: list[tuple[Outputs, NDArray[np.int64], int]], position: int) -> int:
        """Feed released messages as one block; returns the next position."""
        if held:
            sizes = np.fromiter((len(d) for _, d in held), dtype=np.int64, count=len(held))
            ends = np.cumsum(sizes)
            fed = feed_messages(self.pipe, [code for code, _ in held],
                                b''.join(d for _, d in held), ends - sizes, ends)
            self._encode(fed, np.array(after, dtype=np.int64), position, pieces)
        return position + len(held)

    def finish(self) -> None:
        """End of stream: events whose marks never came, the halves they held, the flush."""
        pieces: list[tuple[Outputs, NDArray[np.int64], int]] = []
        position = 0
        if self.scheduler is not None:
            held: list[tuple[int, bytes]] = []
            for kind, item in self.scheduler.finish():
                if kind == 'half':
                    held.append(item)
                    continue
                position = self._feed(held, [-1] * len(held), pieces, position)
                held = []
                self._encode(self.pipe.apply(item), np.array([-1]), position, pieces)
                position += 1
            position = self._feed(held, [-1] * len(held), pieces, position)
        self._encode(self.pipe.finish(), np.array([-1]), position, pieces)
        self._write(None, pieces)

    def _encode(self, emitted: Emitted, rows: NDArray[np.int64], position: int,
                pieces: list[tuple[Outputs, NDArray[np.int64], int]]) -> None:
        """What a feed (or an event) emitted, encoded as it comes, with the warn thresholds
        in effect then (as the node publishes it, before a later parameter change), onto
        ``pieces``: (its outputs, per source the row its outputs follow, the position of its
        source 0 in the feed)."""
        if not emitted:
            return
        self.loops.extend(emitted.loops)
        self.checks.extend(emitted.loop_checks)
        pieces.append((encode_outputs(emitted, self.inertial_frame, self.pipe.closure_gap_warn,
                                      self.pipe.measured.phase_residual_warn,
                                      residual_warn_sigmas=self.pipe.measured.warn_sigmas),
                       rows, position))

    def _write(self, part: MessageBlock | None,
               encoded: list[tuple[Outputs, NDArray[np.int64], int]]) -> None:
        """Write a block's copies and the outputs of the pieces ``encoded``
        (:meth:`_encode`)."""
        total = (0 if part is None else len(part)) + sum(len(piece[0]) for piece in encoded)
        if total <= FEW_MESSAGES:
            self._write_few(part, encoded)
            return
        if part is None:
            none = np.zeros(0, dtype=np.int64)
            block = RawBlock(b'', none.astype(np.uint64), none.astype(np.uint64),
                             none.astype(np.uint32), none.astype(np.uint16), none, none)
            copy_to = none
        else:
            block = part.block
            copy_to = part.topic_codes(self.copy_ids, -1)
        copies = np.flatnonzero(copy_to >= 0)
        # Per message: channel, stamp, start, end (into ``buffers`` joined), row it follows,
        # rank (a copy first, then by the position in the feed of the input that made it).
        channels = [copy_to[copies]]
        stamps = [np.zeros(0, dtype=np.int64)]
        starts, ends = [block.starts[copies]], [block.ends[copies]]
        after, rank = [copies], [np.full(len(copies), -1, dtype=np.int64)]
        buffers = [block.data]
        at = len(block.data)
        made: dict[int, int] = {}   # state messages per output channel so far in this call
        for outputs, rows, position in encoded:
            per_state = len(outputs.topics)
            ids = [self.output_ids[t] for t in outputs.topics]
            channels.append(np.tile(ids, len(outputs.stamps)))
            channels.append(np.array([self.output_ids[o[0]] for o in outputs.others],
                                     dtype=np.int64))
            count = len(outputs.stamps)
            laid = self._state_records(outputs, ids, made) if count else None
            if laid is not None:
                data, offsets, sizes = laid
                buffers.append(data)
                row_at = at + (len(data) // count) * np.arange(count, dtype=np.int64)[:, None]
                starts.append((row_at + offsets).ravel())
                ends.append((row_at + offsets + sizes).ravel())
                at += len(data)
            elif count:
                for packed in outputs.states:
                    buffers.append(packed.data)
                offsets = np.cumsum([at] + [len(p.data) for p in outputs.states])[:-1]
                starts.append(np.column_stack([p.starts + o for p, o in
                                               zip(outputs.states, offsets)]).ravel())
                ends.append(np.column_stack([p.ends + o for p, o in
                                             zip(outputs.states, offsets)]).ravel())
                at += sum(len(p.data) for p in outputs.states)
            for cid in ids:
                made[cid] = made.get(cid, 0) + count
            sizes = np.array([len(o[2]) for o in outputs.others], dtype=np.int64)
            extra_ends = at + np.cumsum(sizes)
            starts.append(extra_ends - sizes)
            ends.append(extra_ends)
            at += int(sizes.sum())
            buffers.extend(o[2] for o in outputs.others)
            sources = np.concatenate([np.repeat(outputs.sources, per_state),
                                      np.array([o[3] for o in outputs.others],
                                               dtype=np.int64)])
            stamps.append(np.repeat(outputs.stamps, per_state))
            stamps.append(np.array([o[1] for o in outputs.others], dtype=np.int64))
            after.append(rows[sources])
            rank.append(position + sources)
        output_stamps = np.concatenate(stamps)
        if not len(output_stamps) and not len(copies):
            return
        if len(output_stamps) and output_stamps.min() < 0:
            # A log time no MCAP can hold (a stamp before 1970): refused (as writing that
            # message alone refuses it) with its own error.
            first = int(np.argmax(output_stamps < 0))
            channel = int(np.concatenate(channels)[len(copies) + first])
            topic = next(t for t, i in self.output_ids.items() if i == channel)
            self.writer.write(topic, int(output_stamps[first]), b'')
        output_times = output_stamps.astype(np.uint64)
        count = len(output_times)
        # Written in the per-message order: by input row (the end of the stream last), a
        # row's copy first, then what each message fed by it made, in feed order.
        after_rows = np.concatenate(after)
        after_rows = np.where(after_rows < 0, _END_OF_STREAM, after_rows)
        ranks = np.concatenate(rank)
        order = np.lexsort((np.arange(len(after_rows)), ranks, after_rows))
        channel_ids = np.concatenate(channels)
        log_times = np.concatenate([block.log_times[copies], output_times])
        publish_times = np.concatenate([block.publish_times[copies], output_times])
        sequences = np.concatenate([block.sequences[copies].astype(np.int64),
                                    np.full(count, -1, dtype=np.int64)])
        self.writer.write_messages(channel_ids[order], log_times[order], publish_times[order],
                                   sequences[order], b''.join(buffers),
                                   np.concatenate(starts)[order], np.concatenate(ends)[order])

    def _state_records(self, outputs: Outputs, ids: list[int], made: dict[int, int]
                       ) -> tuple[bytes, NDArray[np.int64], NDArray[np.int64]] | None:
        """The state messages of ``outputs`` laid state by state, each but a state's first
        after the head of its Message record as the writer will write it
        (:meth:`BagWriter.record_heads`: the sequence numbers after the ``made`` ones of this
        call), so that a state's messages are copied as one slice: (data, each topic's
        payload offset in a state's row, its size). None when a topic's messages are not of
        one size, one after the other (another frame for some states: laid as they are)."""
        count = len(outputs.stamps)
        packed = list(outputs.states)
        if len(packed) < 2:
            return None
        sizes = []
        for messages in packed:
            size = len(messages.data) // count
            if len(messages.data) != size * count or not (
                    messages.starts == size * np.arange(count, dtype=np.int64)).all() or \
                    not (messages.ends - messages.starts == size).all():
                return None
            sizes.append(size)
        stamps = np.asarray(outputs.stamps, dtype=np.int64)
        offsets = [0]
        for size in sizes[:-1]:
            offsets.append(offsets[-1] + size + MESSAGE_HEAD_SIZE)
        width = offsets[-1] + sizes[-1]
        rows = np.empty((count, width), dtype=np.uint8)
        for k, (messages, size, at) in enumerate(zip(packed, sizes, offsets)):
            if k:
                rows[:, at - MESSAGE_HEAD_SIZE:at] = self.writer.record_heads(
                    ids[k], size, stamps, made.get(ids[k], 0))
            rows[:, at:at + size] = np.frombuffer(messages.data, dtype=np.uint8).reshape(
                count, size)
        return (rows.tobytes(), np.array(offsets, dtype=np.int64),
                np.array(sizes, dtype=np.int64))

    def _write_few(self, part: MessageBlock | None,
                   encoded: list[tuple[Outputs, NDArray[np.int64], int]]) -> None:
        """:meth:`_write` of a few messages (a block of one: the per-message replay): the
        same messages in the same order, as plain lists (no arrays' fixed cost)."""
        # (row it follows, rank, channel, log time, publish time, sequence, payload): a
        # copy's rank -1, an output's its source's position in the feed; sorted stably by
        # (row, rank), the end of the stream (row -1) last.
        entries: list[tuple[int, int, int, int, int, int, bytes]] = []
        if part is not None:
            block = part.block
            data = block.data
            for row, channel in enumerate(part.topic_codes(self.copy_ids, -1).tolist()):
                if channel >= 0:
                    entries.append((row, -1, channel, int(block.log_times[row]),
                                    int(block.publish_times[row]), int(block.sequences[row]),
                                    data[int(block.starts[row]):int(block.ends[row])]))
        end = _END_OF_STREAM
        output_ids = self.output_ids
        for outputs, rows, position in encoded:
            row_list = rows.tolist()
            per_state = len(outputs.topics)
            sources = [source for source in (outputs.sources.tolist() if isinstance(
                outputs.sources, np.ndarray) else outputs.sources) for _ in range(per_state)]
            sources += [o[3] for o in outputs.others]
            for (topic, stamp, payload), source in zip(outputs, sources):
                stamp = int(stamp)
                if stamp < 0:
                    # A log time no MCAP can hold (a stamp before 1970): refused (as
                    # writing that message alone refuses it) with its own error.
                    self.writer.write(topic, stamp, b'')
                after = row_list[source]
                entries.append((end if after < 0 else after, position + source,
                                output_ids[topic], stamp, stamp, -1, payload))
        if not entries:
            return
        entries.sort(key=lambda entry: entry[:2])
        sizes = [len(entry[6]) for entry in entries]
        ends = list(accumulate(sizes))
        self.writer.write_messages([entry[2] for entry in entries],
                                   [entry[3] for entry in entries],
                                   [entry[4] for entry in entries],
                                   [entry[5] for entry in entries],
                                   b''.join(entry[6] for entry in entries),
                                   [e - n for e, n in zip(ends, sizes)], ends)


def replay_bag(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
               parameters: Mapping[str, Any] | None = None, overwrite: bool = False, *,
               use_bag_parameters: bool = True, compression: str = 'zstd',
               chunk_size: int = 1024 * 1024,
               summary_path: str | os.PathLike[str] | None = None,
               limits: ReadLimits = DEFAULT_LIMITS,
               progress: ProgressCallback | None = None, bulk: bool = True) -> ReplayResult:
    """Replay the telemetry of ``in_path`` through the estimator into ``out_path``.

    ``parameters`` (flat) override the parameters stored in the bag (unless
    ``use_bag_parameters`` is False). OUT holds every input topic copied (same channels,
    schemas, log times, sequence numbers) except the replay's own output topics, which are
    written afresh, plus the parameters used (metadata ``satphase.parameters``).
    ``summary_path``: also write :meth:`ReplayResult.summary` there (JSON). ``limits``: the
    resource limits of reading the input.
    ``progress``: called once per batch of messages (never per message), stage ``'replay'``.
    ``bulk``: read, decode, encode and write each chunk of the input as one block (the same
    output, byte for byte); False: every message a block of one (the reference the chunked
    path is tested against).

    OUT and the summary are written transactionally (:class:`~satphase.io.writer.AtomicFile`):
    on any failure neither appears; an existing one is replaced only with ``overwrite``, and
    never when it is a file of the input (or, for the summary, OUT).

    Raises :class:`MissingTopicsError` (no ``/satphase/inertia``), :class:`ParameterError`,
    :class:`BagError`. A damaged input is replayed as far as readable (``result.damage``).
    """
    src = Path(in_path)
    dst = Path(out_path)
    reader = open_bag(src, limits=limits)
    inputs = bag_input_paths(reader.path, reader.files)
    check_output_path(dst, inputs)
    summary = None if summary_path is None else Path(summary_path)
    if summary is not None:
        check_output_path(summary, inputs, what='summary', error=SatphaseError)
        if same_file(summary, dst):
            raise SatphaseError(f'summary {summary} is the output bag {dst}; not written')
    channels = reader.channels
    topics = {t: c.type_name for t, c in channels.items()}
    expected = TOPIC_TYPES[TOPIC_INERTIA]
    if topics.get(TOPIC_INERTIA) != expected:
        have = ', '.join(f'{t} ({ty})' for t, ty in sorted(topics.items())) or 'no topics'
        damage = f' (damaged: {reader.damage})' if reader.damage else ''
        raise MissingTopicsError(
            f'{src} has no {TOPIC_INERTIA} ({expected}) telemetry; it has: {have}{damage}')
    momentum_type = topics.get(TOPIC_INTERNAL_MOMENTUM)
    if momentum_type is not None and momentum_type != TOPIC_TYPES[TOPIC_INTERNAL_MOMENTUM]:
        raise MissingTopicsError(f'{src}: {TOPIC_INTERNAL_MOMENTUM} has type {momentum_type}, '
                                 f'expected {TOPIC_TYPES[TOPIC_INTERNAL_MOMENTUM]}')
    measured_type = topics.get(TOPIC_MEASURED_ATTITUDE)
    if measured_type is not None and measured_type != TOPIC_TYPES[TOPIC_MEASURED_ATTITUDE]:
        raise MissingTopicsError(f'{src}: {TOPIC_MEASURED_ATTITUDE} has type {measured_type}, '
                                 f'expected {TOPIC_TYPES[TOPIC_MEASURED_ATTITUDE]}')

    merged = merge_parameters(bag_parameters(reader, limits=limits) if use_bag_parameters
                              else None,
                              parameters)
    counts = reader.message_counts
    # A node's recording has the measured-attitude channel even when nothing was measured:
    # by the index's count, the estimator then keeps no substeps (its compiled path runs).
    measured_available = measured_type is not None and (
        counts is None or counts.get(TOPIC_MEASURED_ATTITUDE, 0) > 0)
    pipe = TelemetryPipeline(merged, internal_momentum_available=momentum_type is not None,
                             measured_attitude_available=measured_available)
    used = dict(merged)
    used.update(pipe.config.to_parameters())    # validated once, by the pipeline
    inertial_frame = str(pipe.parameters['inertial_frame_id'])
    events, bad_events = _recorded_events(reader)
    if bad_events:
        raise BagError(f'{src}: {bad_events} message(s) on {TOPIC_EVENTS} do not decode; '
                       'the resets and parameter changes of the run cannot be reproduced')
    scheduler = EventScheduler(events, pipe.expect_internal_momentum) if events else None

    writer = BagWriter(dst, overwrite=overwrite, compression=compression,
                       chunk_size=chunk_size, flush_interval_s=None, atomic=True)
    summary_file: AtomicFile | None = None
    ok = False
    try:
        if summary is not None:
            summary_file = AtomicFile(summary, overwrite=overwrite, error=SatphaseError)
        out_ids: dict[str, int] = {}
        replaced = [t for t in OUTPUT_TOPICS if t in channels]
        for topic, info in channels.items():
            if topic in OUTPUT_TOPICS:
                continue
            out_ids[topic] = writer.add_topic(
                topic, info.type_name, info.schema_data, schema_encoding=info.schema_encoding,
                message_encoding=info.message_encoding, metadata=info.metadata)
        output_ids: dict[str, int] = {}
        for topic in OUTPUT_TOPICS:
            replaced_info = channels.get(topic)
            output_ids[topic] = writer.add_topic(
                topic, TOPIC_TYPES[topic],
                metadata=None if replaced_info is None else replaced_info.metadata)
        for name, record in reader.metadata.items():
            if name not in (PARAMETERS_METADATA_NAME, 'rosbag2'):
                writer.add_metadata(name, record)
        writer.add_metadata(PARAMETERS_METADATA_NAME, parameters_metadata(used))

        replay = _Replay(pipe, writer, out_ids, output_ids, inertial_frame, scheduler)
        total, unit, scale = _progress_units(reader)
        ticker = ProgressTicker(progress, 'replay', total, unit, scale)
        for block in _blocks(reader.raw_parts(), None if bulk else 1):
            replay.block(block)
            ticker.add(len(block))
        ticker.finish()
        replay.finish()
        loops, checks = replay.loops, replay.checks
        result = ReplayResult(
            input=str(src), output=str(dst), samples=pipe.samples,
            rejections=pipe.rejections, loops=merge_loop_checks(loops, checks), parameters=used,
            damage=reader.damage, messages_read=reader.messages_read,
            messages_written=writer.messages_written, resets=pipe.resets,
            replaced_topics=replaced, events=len(events),
            events_misplaced=0 if scheduler is None else scheduler.misplaced,
            measured=pipe.measured.summary() if measured_type is not None else None,
            kernel=active_kernel(pipe.config.kernel),
            warnings=replay_warnings(pipe, 0 if scheduler is None else scheduler.misplaced,
                                     reader.damage),
            thresholds=warn_thresholds(pipe.parameters))
        writer.add_metadata('satphase.replay', {
            'input': str(src), 'samples': str(result.samples),
            'rejected': str(result.rejected), 'loops': str(len(result.loops)),
            'rejections': json.dumps(dict(sorted(result.rejections.items()))),
            'kernel': result.kernel, 'damage': result.damage or '',
            'warnings': json.dumps(result.warnings)})
        if summary_file is not None:
            try:
                summary_file.stream.write(
                    (json.dumps(result.summary(), indent=2) + '\n').encode('utf-8'))
            except OSError as err:
                raise SatphaseError(f'cannot write summary {summary}: '
                                    f'{err.strerror or err}') from err
        writer.close()
        if summary_file is not None:
            summary_file.commit()
        ok = True
        return result
    finally:
        if not ok:
            writer.discard()
            if summary_file is not None:
                summary_file.discard()
