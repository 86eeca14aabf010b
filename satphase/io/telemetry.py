"""Serialized telemetry in, serialized outputs out: the wire side of the pipeline.

The live node and the replay both hand telemetry messages' CDR bytes to
:func:`feed_messages` (a block of them; the node's one message, :func:`feed_message`, is a
block of one) and write what :func:`encode_outputs` gives, so they decode, reject and encode
by the very same code (and so give the same bytes).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from functools import partial

import numpy as np
from numpy.typing import NDArray

from satphase.core.measured import MeasuredOutput
from satphase.core.pipeline import Emitted, TelemetryPipeline
from satphase.errors import DecodeError
from satphase.io.messages import (FEW_MESSAGES, STATE_TOPICS, TOPIC_ATTITUDE_RESIDUAL, TOPIC_IMU,
                                  TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_CHECK,
                                  TOPIC_LOOP_PHASE, TOPIC_MEASURED_ATTITUDE, StateMessages,
                                  decode_header, decode_inertia_stamped, decode_quaternion_stamped,
                                  decode_stamped_doubles, decode_vector3_stamped,
                                  encode_attitude_residual, encode_imus, encode_loop_check,
                                  encode_loop_phase, encode_states)
from satphase.io.storage import sorted_distinct

__all__ = ['CODE_MEASURED_ATTITUDE', 'HALF_CODE_INERTIA', 'HALF_CODE_INTERNAL_MOMENTUM',
           'TELEMETRY_CODES', 'Outputs', 'encode_outputs', 'feed_message', 'feed_messages',
           'telemetry_stamp']

#: Row codes of :func:`feed_messages`: an inertia half, an internal-momentum half, a measured
#: attitude (0: none of them, not fed).
HALF_CODE_INERTIA = 1
HALF_CODE_INTERNAL_MOMENTUM = 2
CODE_MEASURED_ATTITUDE = 3
#: topic -> row code of :func:`feed_messages`.
TELEMETRY_CODES = {TOPIC_INERTIA: HALF_CODE_INERTIA,
                   TOPIC_INTERNAL_MOMENTUM: HALF_CODE_INTERNAL_MOMENTUM,
                   TOPIC_MEASURED_ATTITUDE: CODE_MEASURED_ATTITUDE}
#: float64 fields of InertiaStamped (mass, com, inertia6) and Vector3Stamped.
_INERTIA_DOUBLES, _VECTOR3_DOUBLES = 10, 3
#: Fewest samples a run is fed in bulk (shorter ones go half by half: same result, and the
#: block's fixed cost is not worth it).
_MIN_BULK_SAMPLES = 4


def feed_message(pipeline: TelemetryPipeline, topic: str, data: bytes | memoryview
                 ) -> Emitted:
    """:func:`feed_messages` of one message (a block of one), on ``topic``: the message
    by itself (:func:`_feed_one`, what :func:`feed_messages` does with a block of one)."""
    code = TELEMETRY_CODES.get(topic)
    if code is None:
        raise ValueError(f'{topic} is not a telemetry topic')
    return _feed_one(pipeline, code, data)


def _feed_one(pipeline: TelemetryPipeline, code: int, data: bytes | memoryview) -> Emitted:
    """Decode one telemetry message (row ``code``) and hand it to ``pipeline``.

    Bytes that do not decode are rejected as ``malformed``; an internal-momentum message
    when the pipeline pairs none (``use_internal_momentum`` false) is ignored, and so is a
    measured attitude when it checks none (``use_measured_attitude`` false: the pipeline's
    rule). A measured attitude goes to the pipeline's measured-attitude check.
    """
    if code == HALF_CODE_INERTIA:
        try:
            stamp, frame, _mass, _com, inertia = decode_inertia_stamped(data)
        except DecodeError as err:
            return pipeline.reject_malformed(f'{TOPIC_INERTIA}: {err}')
        return pipeline.add_inertia(stamp, inertia, frame)
    if code == HALF_CODE_INTERNAL_MOMENTUM:
        if not pipeline.expect_internal_momentum:
            return Emitted()
        try:
            stamp, frame, vector = decode_vector3_stamped(data)
        except DecodeError as err:
            return pipeline.reject_malformed(f'{TOPIC_INTERNAL_MOMENTUM}: {err}')
        return pipeline.add_internal_momentum(stamp, vector, frame)
    try:
        stamp, frame, quaternion = decode_quaternion_stamped(data)
    except DecodeError as err:
        return pipeline.reject_malformed_measurement(f'{TOPIC_MEASURED_ATTITUDE}: {err}')
    return pipeline.add_measured_attitude(stamp, quaternion, frame)


def _measurement_check(pipeline: TelemetryPipeline, data: bytes | memoryview
                       ) -> Callable[[], MeasuredOutput]:
    """A measured attitude's check, bound (an arrival of
    :meth:`TelemetryPipeline.feed_block`): what :func:`_feed_one` of it hands the pipeline,
    decoded now, checked when called."""
    try:
        stamp, frame, quaternion = decode_quaternion_stamped(data)
    except DecodeError as err:
        return partial(pipeline.check_malformed_measurement, f'{TOPIC_MEASURED_ATTITUDE}: {err}')
    return partial(pipeline.check_measurement, stamp, quaternion, frame)


def _payload(data: bytes | memoryview, starts: NDArray[np.int64], ends: NDArray[np.int64],
             row: int) -> bytes | memoryview:
    """Row ``row``'s message."""
    return data[int(starts[row]):int(ends[row])]


def telemetry_stamp(data: bytes | memoryview) -> int | None:
    """Header stamp of a telemetry message, None when it does not decode."""
    try:
        return decode_header(data)[0]
    except DecodeError:
        return None


class Outputs:
    """The output messages of an :class:`Emitted`, serialized: per state (``stamps``,
    ``sources``: the input of the pipeline call that made it; arrays, or lists for a few
    states) its messages on ``topics`` (``states``, a :class:`StateMessages`), then
    ``others``: (topic, stamp, bytes, source) of the states' Imu messages (those whose
    covariance is known), the loops, residuals and loop checks.
    Iterating gives every message as (topic, stamp, bytes), state by state, then the
    others."""

    # A plain slotted class: one is made per telemetry half with outputs, on the hot path.
    __slots__ = ('topics', 'stamps', 'sources', 'states', 'others')

    def __init__(self, topics: Sequence[str], stamps: NDArray[np.int64] | list[int],
                 sources: NDArray[np.int64] | list[int], states: StateMessages,
                 others: list[tuple[str, int, bytes, int]]) -> None:
        self.topics = topics
        self.stamps = stamps
        self.sources = sources
        self.states = states
        self.others = others

    def __len__(self) -> int:
        return len(self.topics) * len(self.stamps) + len(self.others)

    def __iter__(self) -> Iterator[tuple[str, int, bytes]]:
        messages = self.states.state_by_state()
        if not self.others:
            return iter(messages)
        return iter(messages + [(topic, stamp, data) for topic, stamp, data, _ in self.others])


def encode_outputs(emitted: Emitted, inertial_frame_id: str, closure_gap_warn: float,
                   phase_residual_warn: float = 1e-3,
                   state_topics: Sequence[str] = STATE_TOPICS,
                   residual_warn_sigmas: float = 5.0) -> Outputs:
    """Every output message of ``emitted``: per state (in stamp order) its messages on
    ``state_topics`` (by default all of attitude, body momentum and angular velocity), then
    the ``/satphase/imu`` messages of the states whose covariance is known (``emitted.imu``,
    in the body frame), the loops (stamped at their end), then the attitude residuals (at
    their measurement's stamp) and the loop checks (at the loop's end). What each input made,
    in that order, are the messages of its source (a stable sort by source)."""
    states = emitted.state_arrays(FEW_MESSAGES)
    messages = encode_states(states.stamps, states.attitude, states.momentum, states.omega,
                             inertial_frame_id, states.frames, state_topics)
    others: list[tuple[str, int, bytes, int]] = _imu_outputs(emitted) if emitted.imu else []
    if emitted.loops:
        others += [(TOPIC_LOOP_PHASE, loop.end_ns, encode_loop_phase(loop, closure_gap_warn),
                    source) for loop, source in zip(emitted.loops, emitted.loop_sources)]
    if emitted.residuals:
        others += [(TOPIC_ATTITUDE_RESIDUAL, residual.stamp_ns,
                    encode_attitude_residual(residual, frame), source)
                   for (residual, frame), source in zip(emitted.residuals,
                                                        emitted.residual_sources)]
    if emitted.loop_checks:
        others += [(TOPIC_LOOP_CHECK, loop.end_ns,
                    encode_loop_check(loop, phase_residual_warn, residual_warn_sigmas),
                    source) for loop, source in zip(emitted.loop_checks, emitted.check_sources)]
    return Outputs(state_topics, states.stamps, states.sources, messages, others)


def _imu_outputs(emitted: Emitted) -> list[tuple[str, int, bytes, int]]:
    """(topic, stamp, bytes, source) of ``emitted``'s Imu messages."""
    blocks = emitted.imu
    stamps = np.concatenate([block.stamps for block in blocks])
    assert all(block.covariance is not None for block in blocks)
    packed = encode_imus(stamps, [frame for block in blocks for frame in block.frames],
                         np.concatenate([block.attitude for block in blocks]),
                         np.concatenate([block.omega for block in blocks]),
                         np.concatenate([block.covariance for block in blocks]))
    sources = np.concatenate([block.sources for block in blocks]).tolist()
    return [(TOPIC_IMU, stamp, packed[k], source)
            for k, (stamp, source) in enumerate(zip(stamps.tolist(), sources))]


def _sample_runs(kinds: NDArray[np.int64], stamps: NDArray[np.int64],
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


def feed_messages(pipeline: TelemetryPipeline, codes: Sequence[int] | NDArray[np.int64],
                  data: bytes | memoryview, starts: Sequence[int] | NDArray[np.int64],
                  ends: Sequence[int] | NDArray[np.int64],
                  order: Sequence[int] | NDArray[np.int64] | None = None) -> Emitted:
    """Feed a block of messages to ``pipeline``: the one path of telemetry into it.

    Row ``i`` is the message ``data[starts[i]:ends[i]]`` of row code ``codes[i]``
    (:data:`TELEMETRY_CODES`; 0: not fed); ``order``: the rows fed, in this order (default:
    every one with a code, in row order). The Emitted's sources are positions in that order.

    The halves are decoded in bulk and paired by stamp wherever they are in the block
    (:func:`_paired_plan`: a separate recorder's interleaving too, and halves waiting in the
    pairer from the block before): the samples completed go to the pipeline in bulk
    (:meth:`TelemetryPipeline.feed_block`) in the order of their second halves, a block at
    a time between the measured attitudes (each fed by itself in its place; not at all when
    the pipeline checks none), exactly the per-half calls' result; a sample's outputs are
    its second half's. A block that cannot be fed so (a duplicate half, a half that would be
    dropped, stamps out of order, another frame, a damaged message) goes run by run: runs of
    whole samples (an inertia half right before its internal momentum, same stamp, stamps
    increasing: :func:`_sample_runs`) in bulk when the pipeline takes them
    (:meth:`TelemetryPipeline.block_feedable`), every other message as it is, decoded in
    bulk or, if not (another frame, big-endian, damaged; a block too short to hold a run),
    decoded or rejected by itself (:func:`_feed_one`)."""
    if order is None:
        order = np.flatnonzero(codes) if isinstance(codes, np.ndarray) else \
            [row for row, code in enumerate(codes) if code]
    total = len(order)
    if total == 1:
        # One message (the live node's): its Emitted.
        row = int(order[0])
        return _feed_one(pipeline, int(codes[row]), data[int(starts[row]):int(ends[row])])
    if total < 2 * _MIN_BULK_SAMPLES or not pipeline.expect_internal_momentum:
        # No run to feed in bulk: message by message.
        out = Emitted()
        for position, row in enumerate(order):
            out.extend(_feed_one(pipeline, int(codes[row]),
                                 data[int(starts[row]):int(ends[row])]), position)
        return out
    code_array = np.asarray(codes, dtype=np.int64)
    start_array = np.asarray(starts, dtype=np.int64)
    end_array = np.asarray(ends, dtype=np.int64)
    rows = np.asarray(order, dtype=np.int64)
    kinds = code_array[rows]
    # Each item's position in ``order`` (the Emitted's sources).
    positions = np.arange(total, dtype=np.int64)
    if not pipeline.expect_measured_attitude:
        # A measured attitude the pipeline does not check is a no-op (decoded or not).
        keep = kinds != CODE_MEASURED_ATTITUDE
        if not keep.all():
            rows, kinds, positions = rows[keep], kinds[keep], positions[keep]
    count = kinds.shape[0]
    decoded = np.zeros(count, dtype=np.bool_)
    stamps = np.zeros(count, dtype=np.int64)
    values = np.zeros((count, 6), dtype=np.float64)
    found = []
    for code, doubles, first in ((HALF_CODE_INERTIA, _INERTIA_DOUBLES, 4),
                                 (HALF_CODE_INTERNAL_MOMENTUM, _VECTOR3_DOUBLES, 0)):
        where = np.flatnonzero(kinds == code)
        ok, half_stamps, frame, half_values = decode_stamped_doubles(
            data, start_array[rows[where]], end_array[rows[where]], doubles)
        decoded[where], stamps[where] = ok, half_stamps
        values[where, :doubles - first] = half_values[:, first:]
        found.append(frame)
    frames = (found[0], found[1])
    out = Emitted()
    if frames[0] == frames[1]:
        plan = _paired_plan(pipeline, kinds, stamps, decoded, values, frames[0])
        if plan is not None:
            _feed_plan(pipeline, plan, kinds, stamps, values, rows, positions, frames[0], data,
                       start_array, end_array, out)
            return out
    runs = _sample_runs(kinds, stamps, decoded) if frames[0] == frames[1] \
        else np.zeros(count, dtype=np.int64)
    at = 0
    while at < count:
        run = int(runs[at])
        if run >= _MIN_BULK_SAMPLES:
            block_stamps = stamps[at:at + 2 * run:2]
            if pipeline.block_feedable(block_stamps):
                out.extend(pipeline.feed_block(
                    block_stamps, values[at:at + 2 * run:2],
                    values[at + 1:at + 2 * run:2, :3], frames[0]),
                    positions[at + 1:at + 2 * run:2])
                at += 2 * run
                continue
        kind = int(kinds[at])
        if not decoded[at]:
            row = int(rows[at])
            emitted = _feed_one(pipeline, kind, data[int(start_array[row]):int(end_array[row])])
        elif kind == HALF_CODE_INERTIA:
            emitted = pipeline.add_inertia(int(stamps[at]), tuple(values[at].tolist()),
                                           frames[0])
        else:
            emitted = pipeline.add_internal_momentum(
                int(stamps[at]), tuple(values[at, :3].tolist()), frames[1])
        out.extend(emitted, int(positions[at]))
        at += 1
    return out


class _Plan:
    """How a block's telemetry goes to the pipeline in bulk (:func:`_paired_plan`): the
    samples it completes, in completion order (``stamps``, ``inertia`` (S, 6), ``internal``
    (S, 3), ``completions``: the item whose half completes each), the waiting halves it
    completes (``taken``), the items left waiting for a partner (``waiting``) and the
    measured attitudes (``measured``), as item indices."""

    __slots__ = ('stamps', 'inertia', 'internal', 'completions', 'taken', 'waiting',
                 'measured')

    def __init__(self, stamps: NDArray[np.int64], inertia: NDArray[np.float64],
                 internal: NDArray[np.float64], completions: NDArray[np.int64],
                 taken: list[int], waiting: NDArray[np.int64], measured: NDArray[np.int64]
                 ) -> None:
        self.stamps = stamps
        self.inertia = inertia
        self.internal = internal
        self.completions = completions
        self.taken = taken
        self.waiting = waiting
        self.measured = measured


def _distinct(stamps: NDArray[np.int64]) -> bool:
    """Whether no stamp comes twice: at once when they increase (the usual block), else by
    :func:`~satphase.io.storage.sorted_distinct`."""
    if len(stamps) < 2 or bool((stamps[1:] > stamps[:-1]).all()):
        return True
    return len(sorted_distinct(stamps)) == len(stamps)


def _paired_plan(pipeline: TelemetryPipeline, kinds: NDArray[np.int64],
                 stamps: NDArray[np.int64], decoded: NDArray[np.bool_],
                 values: NDArray[np.float64], frame: str) -> _Plan | None:
    """The block's samples paired by stamp in bulk, when feeding them so gives exactly what
    feeding the items one by one gives (else None: the caller goes run by run, or half by
    half). Items: inertia and internal-momentum halves (``kinds``) and measured attitudes,
    in feed order; halves may be anywhere (a separate recorder's interleaving), and the
    pairer may hold halves from earlier blocks.

    The samples are those completed here (the second of the two halves in this block), fed
    in the order of their completions; it is the per-half feed's when every half decoded in
    ``frame`` (the waiting ones too), no half comes twice for a stamp, the completions'
    stamps increase past the estimator's last accepted one (no ``out_of_order``, no time
    jump), every half left waiting is newer than every sample completed (none is dropped
    as ``unpaired``), and the pairer never holds more than ``max_pending`` stamps. A
    measured attitude is fed between the samples completed before it and those after."""
    halves = kinds != CODE_MEASURED_ATTITUDE
    if not decoded[halves].all():
        return None
    inertia_at = np.flatnonzero(kinds == HALF_CODE_INERTIA)
    momentum_at = np.flatnonzero(kinds == HALF_CODE_INTERNAL_MOMENTUM)
    pairer = pipeline.pairer
    waiting = pairer.pending_halves() if pairer.pending_count else {}
    # Each half's stamp and item (-1: waiting in the pairer), per topic.
    inertia_stamps, momentum_stamps = stamps[inertia_at], stamps[momentum_at]
    if waiting:
        for entry in waiting.values():
            if (entry[0] is not None and entry[1] != frame) or \
                    (entry[2] is not None and entry[3] != frame):
                return None
        waiting_inertia = np.array([t for t, e in waiting.items() if e[0] is not None],
                                   dtype=np.int64)
        waiting_momentum = np.array([t for t, e in waiting.items() if e[2] is not None],
                                    dtype=np.int64)
        inertia_stamps = np.concatenate([waiting_inertia, inertia_stamps])
        momentum_stamps = np.concatenate([waiting_momentum, momentum_stamps])
        inertia_at = np.concatenate([np.full(len(waiting_inertia), -1, dtype=np.int64),
                                     inertia_at])
        momentum_at = np.concatenate([np.full(len(waiting_momentum), -1, dtype=np.int64),
                                      momentum_at])
    if not (_distinct(inertia_stamps) and _distinct(momentum_stamps)):
        return None    # a half twice for a stamp: superseded, unpaired
    paired, in_inertia, in_momentum = np.intersect1d(inertia_stamps, momentum_stamps,
                                                     assume_unique=True, return_indices=True)
    if not len(paired):
        return None
    completions = np.maximum(inertia_at[in_inertia], momentum_at[in_momentum])
    order = np.argsort(completions, kind='stable')
    completions = completions[order]
    sample_stamps = paired[order]
    last = pipeline.estimator.last_stamp_ns
    if (len(sample_stamps) > 1 and not (sample_stamps[1:] > sample_stamps[:-1]).all()) or \
            (last is not None and int(sample_stamps[0]) <= last):
        return None
    newest = int(sample_stamps[-1])
    lone_inertia = np.ones(len(inertia_stamps), dtype=np.bool_)
    lone_inertia[in_inertia] = False
    lone_momentum = np.ones(len(momentum_stamps), dtype=np.bool_)
    lone_momentum[in_momentum] = False
    if (inertia_stamps[lone_inertia] <= newest).any() or \
            (momentum_stamps[lone_momentum] <= newest).any():
        return None    # a half left waiting that a newer sample would drop
    # Stamps waiting in the pairer, item by item: +1 at a half that waits, -1 at one that
    # completes its sample.
    steps = np.zeros(len(kinds), dtype=np.int64)
    first_halves = np.concatenate([np.minimum(inertia_at[in_inertia], momentum_at[in_momentum]),
                                   inertia_at[lone_inertia], momentum_at[lone_momentum]])
    np.add.at(steps, first_halves[first_halves >= 0], 1)
    np.add.at(steps, completions, -1)
    if len(waiting) + int(np.cumsum(steps).max(initial=0)) > pairer.max_pending:
        return None
    block_inertia = np.zeros((len(paired), 6), dtype=np.float64)
    block_internal = np.zeros((len(paired), 3), dtype=np.float64)
    inertia_items = inertia_at[in_inertia][order]
    momentum_items = momentum_at[in_momentum][order]
    here = inertia_items >= 0
    block_inertia[here] = values[inertia_items[here]]
    here = momentum_items >= 0
    block_internal[here] = values[momentum_items[here], :3]
    taken: list[int] = []
    if waiting:
        for k in np.flatnonzero(inertia_items < 0).tolist():
            stamp = int(sample_stamps[k])
            block_inertia[k] = waiting[stamp][0]
            taken.append(stamp)
        for k in np.flatnonzero(momentum_items < 0).tolist():
            stamp = int(sample_stamps[k])
            block_internal[k] = waiting[stamp][2]
            taken.append(stamp)
    left = np.concatenate([inertia_at[lone_inertia], momentum_at[lone_momentum]])
    return _Plan(sample_stamps, block_inertia, block_internal, completions, taken,
                 np.sort(left[left >= 0]), np.flatnonzero(~halves))


def _feed_plan(pipeline: TelemetryPipeline, plan: _Plan, kinds: NDArray[np.int64],
               stamps: NDArray[np.int64], values: NDArray[np.float64],
               rows: NDArray[np.int64], positions: NDArray[np.int64], frame: str,
               data: bytes | memoryview, starts: NDArray[np.int64], ends: NDArray[np.int64],
               out: Emitted) -> None:
    """Feed a :func:`_paired_plan`: its samples as one block
    (:meth:`TelemetryPipeline.feed_block`) with the measured attitudes among them as its
    arrivals (each checked where it came), or, when the block is not fed whole, a block at a
    time between the measured attitudes (each by itself); then the halves left waiting, into
    the pairer; each half's topic's last stamp is that of its last half in feed order, as per
    half."""
    pairer = pipeline.pairer
    if plan.taken:
        pairer.take_pending(plan.taken)
    completions = plan.completions
    cuts = np.searchsorted(completions, plan.measured).tolist() + [len(completions)]
    if len(plan.measured) and pipeline.block_feedable(plan.stamps):
        arrivals = [(cut, _measurement_check(pipeline,
                                             _payload(data, starts, ends, int(rows[item]))))
                    for cut, item in zip(cuts, plan.measured.tolist())]
        out.extend(pipeline.feed_block(plan.stamps, plan.inertia, plan.internal, frame,
                                       arrivals),
                   np.concatenate([positions[completions], positions[plan.measured]]))
        cuts = []
    done = 0
    for k, cut in enumerate(cuts):
        if cut > done:
            out.extend(pipeline.feed_block(plan.stamps[done:cut], plan.inertia[done:cut],
                                           plan.internal[done:cut], frame),
                       positions[completions[done:cut]])
            done = cut
        if k < len(plan.measured):
            item = int(plan.measured[k])
            out.extend(_feed_one(pipeline, CODE_MEASURED_ATTITUDE,
                                 _payload(data, starts, ends, int(rows[item]))),
                       int(positions[item]))
    for item in plan.waiting.tolist():
        if kinds[item] == HALF_CODE_INERTIA:
            emitted = pipeline.add_inertia(int(stamps[item]), tuple(values[item].tolist()),
                                           frame)
        else:
            emitted = pipeline.add_internal_momentum(int(stamps[item]),
                                                     tuple(values[item, :3].tolist()), frame)
        out.extend(emitted, int(positions[item]))
    for code, mark in ((HALF_CODE_INERTIA, 'last_inertia_ns'),
                       (HALF_CODE_INTERNAL_MOMENTUM, 'last_internal_momentum_ns')):
        last = np.flatnonzero(kinds == code)
        if len(last):
            setattr(pipeline, mark, int(stamps[last[-1]]))
