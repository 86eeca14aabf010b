"""Serialized telemetry in, serialized outputs out: the wire side of the pipeline.

The live node and the replay both hand each telemetry message's CDR bytes to
:func:`feed_message` and write what :func:`encode_outputs` gives, so they decode, reject
and encode by the very same code (and so give the same bytes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from satphase.core.pipeline import Emitted, TelemetryPipeline
from satphase.core.types import StateOutput
from satphase.errors import DecodeError
from satphase.io.messages import (STATE_TOPICS, TOPIC_ATTITUDE_RESIDUAL, TOPIC_INERTIA,
                                  TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_CHECK, TOPIC_LOOP_PHASE,
                                  TOPIC_MEASURED_ATTITUDE, decode_header, decode_inertia_stamped,
                                  decode_quaternion_stamped, decode_stamped_doubles,
                                  decode_vector3_stamped, encode_attitude_residual,
                                  encode_loop_check, encode_loop_phase, encode_state)
from satphase.io.reader import MessageBlock

__all__ = ['HALF_CODE_INERTIA', 'HALF_CODE_INTERNAL_MOMENTUM', 'FedStates', 'Output',
           'TelemetryArrays', 'decode_block', 'decode_telemetry', 'encode_outputs', 'feed_message',
           'feed_packed', 'telemetry_stamp']

#: Row codes of :func:`feed_packed`: an inertia half, an internal-momentum half (0: neither).
HALF_CODE_INERTIA = 1
HALF_CODE_INTERNAL_MOMENTUM = 2
_HALF_CODE_OF_TOPIC = {TOPIC_INERTIA: HALF_CODE_INERTIA,
                       TOPIC_INTERNAL_MOMENTUM: HALF_CODE_INTERNAL_MOMENTUM}
#: float64 fields of InertiaStamped (mass, com, inertia6) and Vector3Stamped.
_INERTIA_DOUBLES, _VECTOR3_DOUBLES = 10, 3

#: (topic, header stamp ns, CDR bytes) of one output message.
Output = tuple[str, int, bytes]


def feed_message(pipeline: TelemetryPipeline, topic: str, data: bytes | memoryview
                 ) -> Emitted:
    """Decode one telemetry message and hand it to ``pipeline``.

    Bytes that do not decode are rejected as ``malformed``; an internal-momentum message
    when the pipeline pairs none (``use_internal_momentum`` false) is ignored, and so is a
    measured attitude when it checks none (``use_measured_attitude`` false: the pipeline's
    rule). A measured attitude (``/satphase/measured_attitude``) goes to the pipeline's
    measured-attitude check.
    """
    if topic == TOPIC_INERTIA:
        try:
            stamp, frame, _mass, _com, inertia = decode_inertia_stamped(data)
        except DecodeError as err:
            return pipeline.reject_malformed(f'{topic}: {err}')
        return pipeline.add_inertia(stamp, inertia, frame)
    if topic == TOPIC_INTERNAL_MOMENTUM:
        if not pipeline.expect_internal_momentum:
            return Emitted()
        try:
            stamp, frame, vector = decode_vector3_stamped(data)
        except DecodeError as err:
            return pipeline.reject_malformed(f'{topic}: {err}')
        return pipeline.add_internal_momentum(stamp, vector, frame)
    if topic == TOPIC_MEASURED_ATTITUDE:
        try:
            stamp, frame, quaternion = decode_quaternion_stamped(data)
        except DecodeError as err:
            return pipeline.reject_malformed_measurement(f'{topic}: {err}')
        return pipeline.add_measured_attitude(stamp, quaternion, frame)
    raise ValueError(f'{topic} is not a telemetry topic')


def telemetry_stamp(data: bytes | memoryview) -> int | None:
    """Header stamp of a telemetry message, None when it does not decode."""
    try:
        return decode_header(data)[0]
    except DecodeError:
        return None


def encode_outputs(emitted: Emitted, inertial_frame_id: str, closure_gap_warn: float,
                   phase_residual_warn: float = 1e-3,
                   state_topics: Sequence[str] = STATE_TOPICS) -> list[Output]:
    """Every output message of ``emitted``: per state (in stamp order) its messages on
    ``state_topics`` (by default all of attitude, body momentum and angular velocity), then
    the loops (stamped at their end), then the attitude residuals (at their measurement's
    stamp) and the loop checks (at the loop's end)."""
    out: list[Output] = []
    append = out.append
    for state, frame in emitted.states:
        stamp = state.stamp_ns
        for topic, data in zip(state_topics,
                               encode_state(state, inertial_frame_id, frame, state_topics)):
            append((topic, stamp, data))
    for loop in emitted.loops:
        append((TOPIC_LOOP_PHASE, loop.end_ns, encode_loop_phase(loop, closure_gap_warn)))
    for residual, frame in emitted.residuals:
        append((TOPIC_ATTITUDE_RESIDUAL, residual.stamp_ns,
                encode_attitude_residual(residual, frame)))
    for loop in emitted.loop_checks:
        append((TOPIC_LOOP_CHECK, loop.end_ns, encode_loop_check(loop, phase_residual_warn)))
    return out


@dataclass(frozen=True, eq=False)
class TelemetryArrays:
    """The messages of one telemetry topic in a chunk, decoded in bulk (the block a bulk
    pipeline takes): ``rows``, their rows in the chunk (log-time order); ``log_times``;
    ``decoded``, True for those decoded here (the others are for the per-message decoder,
    which decodes or rejects each one); for the decoded ones ``stamps`` (int64 ns),
    ``frame_id`` (the same for all of them) and ``values`` (N, k): inertia6
    (ixx, ixy, ixz, iyy, iyz, izz) kg m^2, or L_o kg m^2/s."""

    rows: NDArray[np.int64]
    log_times: NDArray[np.uint64]
    decoded: NDArray[np.bool_]
    stamps: NDArray[np.int64]
    frame_id: str
    values: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.rows)


def decode_block(part: MessageBlock) -> tuple[TelemetryArrays, TelemetryArrays]:
    """The (inertia, internal-momentum) telemetry of a chunk read in bulk
    (:meth:`~satphase.io.reader.BagReader.raw_parts`), by :func:`decode_telemetry`."""
    block = part.block
    halves = part.topic_codes(_HALF_CODE_OF_TOPIC).astype(np.int8)
    return decode_telemetry(halves, block.data, block.starts, block.ends, block.log_times)


def decode_telemetry(halves: NDArray[np.int8], data: bytes | memoryview,
                     starts: NDArray[np.int64], ends: NDArray[np.int64],
                     log_times: NDArray[np.uint64]
                     ) -> tuple[TelemetryArrays, TelemetryArrays]:
    """The (inertia, internal-momentum) halves of a chunk as :class:`TelemetryArrays`: row
    ``i`` is the message ``data[starts[i]:ends[i]]``, an inertia half (``halves[i]``
    :data:`HALF_CODE_INERTIA`), an internal-momentum half
    (:data:`HALF_CODE_INTERNAL_MOMENTUM`) or neither (0)."""
    out = []
    for code, doubles, first in ((HALF_CODE_INERTIA, _INERTIA_DOUBLES, 4),
                                 (HALF_CODE_INTERNAL_MOMENTUM, _VECTOR3_DOUBLES, 0)):
        rows = np.flatnonzero(halves == code).astype(np.int64)
        decoded, stamps, frame, values = decode_stamped_doubles(data, starts[rows], ends[rows],
                                                                doubles)
        out.append(TelemetryArrays(rows, log_times[rows], decoded, stamps, frame,
                                   values[:, first:]))
    return out[0], out[1]


@dataclass
class FedStates:
    """What :func:`feed_packed` emitted, as arrays: per state its ``stamps`` (int64 ns),
    ``attitude`` (M, 4) (x, y, z, w), ``momentum`` (M, 3), ``omega`` (M, 3), telemetry
    ``frames`` and ``after``: the row whose half emitted it (its outputs follow that row's
    copy in OUT). ``others``: (row, an :class:`Emitted` holding that row's loops, residuals
    and loop checks, no states), in row order."""

    stamps: NDArray[np.int64]
    attitude: NDArray[np.float64]
    momentum: NDArray[np.float64]
    omega: NDArray[np.float64]
    frames: list[str]
    after: NDArray[np.int64]
    others: list[tuple[int, Emitted]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.after)


#: Fewest samples a run is fed in bulk (shorter ones go half by half: same result, and the
#: block's fixed cost is not worth it).
_MIN_BULK_SAMPLES = 4


def _sample_runs(kinds: NDArray[np.int8], stamps: NDArray[np.int64],
                 decoded: NDArray[np.bool_]) -> NDArray[np.int64]:
    """For each position ``q`` of a chunk's halves in row order, the number of samples in
    the run that starts there (0 if none): an inertia half at ``q`` with its internal
    momentum (same stamp) right after it, both decoded, then the same again at ``q + 2``
    with a later stamp, and so on."""
    n = kinds.shape[0]
    runs = np.zeros(n, dtype=np.int64)
    if n < 2:
        return runs
    pair = (kinds[:-1] == HALF_CODE_INERTIA) & (kinds[1:] == HALF_CODE_INTERNAL_MOMENTUM) \
        & (stamps[:-1] == stamps[1:]) & decoded[:-1] & decoded[1:]
    # link[q]: the pair at q is followed by a pair at q + 2 with a later stamp.
    link = np.zeros(n - 1, dtype=bool)
    if n >= 4:
        link[:-2] = pair[:-2] & pair[2:] & (stamps[2:-1] > stamps[:-3])
    for parity in (0, 1):
        chain = link[parity::2]
        # Links in a row from each pair on: the distance to the next break.
        breaks = np.flatnonzero(~chain)
        at = np.arange(chain.shape[0])
        following = breaks[np.searchsorted(breaks, at)] if breaks.shape[0] else \
            np.full(chain.shape[0], chain.shape[0])
        runs[parity:n - 1:2] = np.where(pair[parity::2], following - at + 1, 0)
    return runs


def feed_packed(pipeline: TelemetryPipeline, inertia: TelemetryArrays,
                internal_momentum: TelemetryArrays, data: bytes | memoryview,
                starts: NDArray[np.int64], ends: NDArray[np.int64]) -> FedStates:
    """:func:`feed_message` of a chunk's telemetry (:func:`decode_telemetry`), in row order.

    Runs of whole samples (an inertia half right before its internal momentum, same stamp,
    in one frame, stamps increasing: :func:`_sample_runs`) go to the pipeline in bulk
    (:meth:`TelemetryPipeline.feed_block`, exactly the per-half calls' result) when it takes
    them (:meth:`TelemetryPipeline.block_feedable`); every other half goes as it is, or, not
    decoded here (``data[starts[i]:ends[i]]`` of its row ``i``), through
    :func:`feed_message` (decoded or rejected one by one). A sample's outputs follow the row
    of the half that completed it, as per message."""
    counts = (len(inertia), len(internal_momentum))
    rows = np.concatenate([inertia.rows, internal_momentum.rows])
    order = np.argsort(rows, kind='stable')
    rows = rows[order]
    codes = np.array([HALF_CODE_INERTIA, HALF_CODE_INTERNAL_MOMENTUM], dtype=np.int8)
    kinds = np.repeat(codes, counts)[order]
    index = np.concatenate([np.arange(counts[0]), np.arange(counts[1])])[order]
    stamps = np.concatenate([inertia.stamps, internal_momentum.stamps])[order]
    decoded = np.concatenate([inertia.decoded, internal_momentum.decoded])[order]
    one_frame = inertia.frame_id == internal_momentum.frame_id
    runs = _sample_runs(kinds, stamps, decoded) if one_frame and \
        pipeline.expect_internal_momentum else np.zeros(len(rows), dtype=np.int64)
    parts: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64],
                      NDArray[np.float64], list[str], NDArray[np.int64]]] = []
    states: list[tuple[StateOutput, str]] = []   # per-half states not yet in ``parts``
    after: list[int] = []
    others: list[tuple[int, Emitted]] = []

    def flush_states() -> None:
        count = len(states)
        vectors = np.array([(*s.attitude, *s.body_momentum, *s.angular_velocity)
                            for s, _ in states], dtype=np.float64).reshape(count, 10)
        parts.append((np.fromiter((s.stamp_ns for s, _ in states), dtype=np.int64,
                                  count=count), vectors[:, :4], vectors[:, 4:7], vectors[:, 7:],
                      [frame for _, frame in states], np.asarray(after, dtype=np.int64)))
        states.clear()
        after.clear()

    position, total = 0, len(rows)
    while position < total:
        run = int(runs[position])
        if run >= _MIN_BULK_SAMPLES:
            first = int(index[position])
            block_stamps = inertia.stamps[first:first + run]
            if pipeline.block_feedable(block_stamps):
                momentum_first = int(index[position + 1])
                block = pipeline.feed_block(
                    block_stamps, inertia.values[first:first + run],
                    internal_momentum.values[momentum_first:momentum_first + run],
                    inertia.frame_id)
                emitting = rows[position + 1:position + 2 * run:2]
                if states:
                    flush_states()
                parts.append((block.stamps, block.attitude, block.momentum, block.omega,
                              block.state_frames(), emitting[block.sample_index]))
                others.extend((int(emitting[k]), part) for k, part in block.parts)
                position += 2 * run
                continue
        row, k = int(rows[position]), int(index[position])
        if kinds[position] == HALF_CODE_INERTIA:
            if decoded[position]:
                emitted = pipeline.add_inertia(int(stamps[position]),
                                               tuple(inertia.values[k].tolist()),
                                               inertia.frame_id)
            else:
                emitted = feed_message(pipeline, TOPIC_INERTIA,
                                       data[int(starts[row]):int(ends[row])])
        elif not pipeline.expect_internal_momentum:
            position += 1
            continue
        elif decoded[position]:
            emitted = pipeline.add_internal_momentum(
                int(stamps[position]), tuple(internal_momentum.values[k].tolist()),
                internal_momentum.frame_id)
        else:
            emitted = feed_message(pipeline, TOPIC_INTERNAL_MOMENTUM,
                                   data[int(starts[row]):int(ends[row])])
        position += 1
        if emitted.states:
            states.extend(emitted.states)
            after.extend([row] * len(emitted.states))
        if emitted.loops or emitted.residuals or emitted.loop_checks:
            rest = Emitted()
            rest.loops, rest.residuals = emitted.loops, emitted.residuals
            rest.loop_checks = emitted.loop_checks
            others.append((row, rest))
    if states or not parts:
        flush_states()
    if len(parts) == 1:
        return FedStates(*parts[0], others)
    return FedStates(np.concatenate([p[0] for p in parts]),
                     np.concatenate([p[1] for p in parts]),
                     np.concatenate([p[2] for p in parts]),
                     np.concatenate([p[3] for p in parts]),
                     [frame for p in parts for frame in p[4]],
                     np.concatenate([p[5] for p in parts]), others)
