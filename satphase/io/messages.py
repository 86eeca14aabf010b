"""Message schemas and fast CDR codecs for satphase's topics (no ROS install needed).

This is the one place that converts between CDR bytes and satphase records.

CDR here is XCDR1 (plain CDR) as written by rmw_fastrtps / rosbag2: a 4-byte
encapsulation header (``00 01 00 00`` little-endian, ``00 00 00 00`` big-endian), then the
fields, each aligned to its own size *relative to the end of that header*. Strings are a
uint32 length that counts the terminating NUL, the bytes, then the NUL. Padding bytes may
hold anything (rclpy leaves garbage in them); decoders ignore them and encoders write zeros.

Records:

* stamps are integer nanoseconds ``sec * 10**9 + nanosec`` (``sec`` is int32 and may be
  negative: ``sec = stamp_ns // 10**9`` floors);
* inertia as ``(ixx, ixy, ixz, iyy, iyz, izz)`` kg m^2 about the centre of mass, mass in kg,
  centre of mass in m, all in the message's ``frame_id``;
* quaternions (x, y, z, w), the ``geometry_msgs/Quaternion`` order, never reordered.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator, Sequence
from itertools import accumulate
from typing import TYPE_CHECKING, Any, Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from satphase.core.report import LEVEL_OK, loop_check_status, loop_from_values, loop_status
from satphase.core.types import AttitudeResidual, Inertia6, LoopEvent, Quaternion, Vector3
from satphase.errors import DecodeError
# The schemas live in satphase.io.definitions; re-exported for the users of this module.
from satphase.io.definitions import (DEFINITIONS, DIAGNOSTIC_ARRAY_DEFINITION,  # noqa: F401
                                     INERTIA_STAMPED_DEFINITION, QUATERNION_STAMPED_DEFINITION,
                                     VECTOR3_STAMPED_DEFINITION)
from satphase.io.storage import byte_rows

if TYPE_CHECKING:
    # Imported where it is made (decode_event): the pipeline imports the estimator, which
    # the simulation's encoders do not need (satphase simulate's start-up).
    from satphase.core.pipeline import PipelineEvent

__all__ = [
    'DecodeError', 'DiagnosticStatusRecord', 'DEFINITIONS', 'TOPIC_EVENTS',
    'TOPIC_INERTIA', 'TOPIC_INTERNAL_MOMENTUM', 'TOPIC_ATTITUDE', 'TOPIC_BODY_MOMENTUM',
    'TOPIC_ANGULAR_VELOCITY', 'TOPIC_LOOP_PHASE', 'TOPIC_TRUTH_ATTITUDE', 'TOPIC_DIAGNOSTICS',
    'TYPE_INERTIA_STAMPED', 'TYPE_VECTOR3_STAMPED', 'TYPE_QUATERNION_STAMPED',
    'TYPE_DIAGNOSTIC_ARRAY', 'TOPIC_TYPES',
    'stamp_to_sec_nanosec', 'decode_header', 'decode_inertia_stamped',
    'decode_vector3_stamped', 'decode_quaternion_stamped', 'decode_diagnostic_array',
    'encode_inertia_stamped', 'encode_vector3_stamped', 'encode_quaternion_stamped',
    'encode_diagnostic_array', 'encode_loop_phase', 'decode_loop_phase',
    'encode_event', 'decode_event', 'EVENT_STATUS_NAMES', 'TOPIC_MEASURED_ATTITUDE',
    'TOPIC_ATTITUDE_RESIDUAL', 'TOPIC_LOOP_CHECK', 'encode_attitude_residual',
    'decode_attitude_residual', 'encode_loop_check', 'decode_loop_check',
    'FEW_MESSAGES', 'PackedMessages', 'StateMessages', 'encode_inertias_stamped',
    'encode_stamped_doubles', 'encode_states', 'decode_stamped_doubles',
    'STATE_TOPICS', 'TOPIC_IMU', 'TYPE_IMU', 'IMU_DOUBLES', 'ImuMessage', 'imu_rows',
    'encode_imu', 'encode_imus', 'decode_imu',
]


# --------------------------------------------------------------------------- names

TOPIC_INERTIA = '/satphase/inertia'
TOPIC_INTERNAL_MOMENTUM = '/satphase/internal_momentum'
TOPIC_ATTITUDE = '/satphase/attitude'
TOPIC_BODY_MOMENTUM = '/satphase/body_momentum'
TOPIC_ANGULAR_VELOCITY = '/satphase/angular_velocity'
TOPIC_LOOP_PHASE = '/satphase/loop_phase'
#: The topics of each state's outputs, in the order they are published (the attitude first).
STATE_TOPICS: Final = (TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY)
TOPIC_TRUTH_ATTITUDE = '/satphase/truth/attitude'
TOPIC_DIAGNOSTICS = '/diagnostics'
#: Resets and run-time parameter changes of the predictor (see :func:`encode_event`).
TOPIC_EVENTS = '/satphase/events'
#: Optional input: determined attitude (a star tracker), body reference frame -> inertial.
TOPIC_MEASURED_ATTITUDE = '/satphase/measured_attitude'
#: Rotation vector of R_pred^T R_meas per accepted measurement (body frame, rad).
TOPIC_ATTITUDE_RESIDUAL = '/satphase/attitude_residual'
#: One status per loop whose ends measurements cover: theta_measured, phase_residual.
TOPIC_LOOP_CHECK = '/satphase/loop_check'
#: Each state with its covariance (sensor_msgs/Imu), when a noise level is stated (issue 22).
TOPIC_IMU = '/satphase/imu'

TYPE_INERTIA_STAMPED = 'geometry_msgs/msg/InertiaStamped'
TYPE_VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
TYPE_QUATERNION_STAMPED = 'geometry_msgs/msg/QuaternionStamped'
TYPE_DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
TYPE_IMU = 'sensor_msgs/msg/Imu'

#: The type of every satphase topic.
TOPIC_TYPES: dict[str, str] = {
    TOPIC_INERTIA: TYPE_INERTIA_STAMPED,
    TOPIC_INTERNAL_MOMENTUM: TYPE_VECTOR3_STAMPED,
    TOPIC_ATTITUDE: TYPE_QUATERNION_STAMPED,
    TOPIC_BODY_MOMENTUM: TYPE_VECTOR3_STAMPED,
    TOPIC_ANGULAR_VELOCITY: TYPE_VECTOR3_STAMPED,
    TOPIC_LOOP_PHASE: TYPE_DIAGNOSTIC_ARRAY,
    TOPIC_TRUTH_ATTITUDE: TYPE_QUATERNION_STAMPED,
    TOPIC_DIAGNOSTICS: TYPE_DIAGNOSTIC_ARRAY,
    TOPIC_EVENTS: TYPE_DIAGNOSTIC_ARRAY,
    TOPIC_MEASURED_ATTITUDE: TYPE_QUATERNION_STAMPED,
    TOPIC_ATTITUDE_RESIDUAL: TYPE_VECTOR3_STAMPED,
    TOPIC_LOOP_CHECK: TYPE_DIAGNOSTIC_ARRAY,
    TOPIC_IMU: TYPE_IMU,
}

# --------------------------------------------------------------------------- primitives

_NS = 1_000_000_000
_INT32_MIN, _INT32_MAX = -2**31, 2**31 - 1
_ENCAP_LE = b'\x00\x01\x00\x00'
# Offsets below are absolute (into the message bytes); CDR alignment is relative to byte 4.
_LE_HEADER = struct.Struct('<iII')     # sec, nanosec, frame_id length (at byte 4, aligned)
_BE_HEADER = struct.Struct('>iII')
_LE_U32, _BE_U32 = struct.Struct('<I'), struct.Struct('>I')
_LE_D3, _BE_D3 = struct.Struct('<3d'), struct.Struct('>3d')
_LE_D4, _BE_D4 = struct.Struct('<4d'), struct.Struct('>4d')
_LE_D10, _BE_D10 = struct.Struct('<10d'), struct.Struct('>10d')
#: float64 of sensor_msgs/Imu after its header: orientation (4), its covariance (9),
#: angular_velocity (3), its covariance (9), linear_acceleration (3), its covariance (9);
#: fixed-size arrays have no length in CDR, so the message is a header and a run of doubles.
IMU_DOUBLES: Final = 37
_LE_D37, _BE_D37 = struct.Struct(f'<{IMU_DOUBLES}d'), struct.Struct(f'>{IMU_DOUBLES}d')


def stamp_to_sec_nanosec(stamp_ns: int) -> tuple[int, int]:
    """Integer ns -> (sec, nanosec) of ``builtin_interfaces/Time`` (floor; exact).

    Raises :class:`DecodeError` when ``sec`` does not fit an int32.
    """
    sec, nanosec = divmod(int(stamp_ns), _NS)
    if not (_INT32_MIN <= sec <= _INT32_MAX):
        raise DecodeError(f'stamp {stamp_ns} ns does not fit builtin_interfaces/Time (int32 sec)')
    return sec, nanosec


def _encapsulation(data: bytes | bytearray | memoryview) -> bool:
    """True for little-endian, False for big-endian; DecodeError for anything else."""
    if len(data) < 4:
        raise DecodeError(f'CDR message of {len(data)} bytes is shorter than its 4-byte header')
    kind = data[1]
    if data[0] != 0 or kind not in (0, 1):
        raise DecodeError(f'unsupported CDR encapsulation {bytes(data[:4]).hex(" ")} '
                          '(expected 00 01 little-endian or 00 00 big-endian plain CDR)')
    return kind == 1


def _header(data: bytes | bytearray | memoryview, little: bool, what: str
            ) -> tuple[int, str, int]:
    """(stamp_ns, frame_id, offset after the frame_id string) of a std_msgs/Header at 4."""
    try:
        sec, nanosec, length = (_LE_HEADER if little else _BE_HEADER).unpack_from(data, 4)
    except struct.error as err:
        raise DecodeError(f'{what}: truncated header ({len(data)} bytes)') from err
    end = 16 + length
    if end > len(data):
        raise DecodeError(f'{what}: frame_id length {length} runs past the end '
                          f'({len(data)} bytes)')
    if length == 0:
        frame = ''
    else:
        try:
            frame = bytes(data[16:end - 1]).decode('utf-8')
        except UnicodeDecodeError as err:
            raise DecodeError(f'{what}: frame_id is not UTF-8') from err
    if nanosec >= _NS:
        raise DecodeError(f'{what}: header.stamp.nanosec {nanosec} is not below 10**9')
    return sec * _NS + nanosec, frame, end


def _align8(offset: int) -> int:
    """Absolute offset rounded up to 8-byte alignment relative to byte 4."""
    return ((offset - 4 + 7) & ~7) + 4


def decode_header(data: bytes | bytearray | memoryview) -> tuple[int, str]:
    """(stamp_ns, frame_id) of any message that starts with a std_msgs/Header."""
    little = _encapsulation(data)
    stamp, frame, _ = _header(data, little, 'message')
    return stamp, frame


def decode_inertia_stamped(data: bytes | bytearray | memoryview
                           ) -> tuple[int, str, float, Vector3, Inertia6]:
    """geometry_msgs/msg/InertiaStamped CDR -> (stamp_ns, frame_id, mass, com, inertia6).

    ``mass`` kg, ``com`` m, ``inertia6`` (ixx, ixy, ixz, iyy, iyz, izz) kg m^2, all in
    ``frame_id``.
    """
    little = _encapsulation(data)
    stamp, frame, offset = _header(data, little, 'InertiaStamped')
    offset = ((offset - 4 + 7) & ~7) + 4    # (_align8, inline: every message)
    try:
        v = (_LE_D10 if little else _BE_D10).unpack_from(data, offset)
    except struct.error as err:
        raise DecodeError(f'InertiaStamped: truncated body ({len(data)} bytes, '
                          f'need {offset + 80})') from err
    return stamp, frame, v[0], (v[1], v[2], v[3]), (v[4], v[5], v[6], v[7], v[8], v[9])


def _decode_stamped_doubles(data: bytes | bytearray | memoryview, name: str,
                            little_struct: struct.Struct, big_struct: struct.Struct
                            ) -> tuple[int, str, tuple[float, ...]]:
    """Header + a run of float64 (Vector3Stamped, QuaternionStamped) -> (stamp, frame, values)."""
    little = _encapsulation(data)
    stamp, frame, offset = _header(data, little, name)
    offset = ((offset - 4 + 7) & ~7) + 4    # (_align8, inline: every message)
    layout = little_struct if little else big_struct
    try:
        values = layout.unpack_from(data, offset)
    except struct.error as err:
        raise DecodeError(f'{name}: truncated body ({len(data)} bytes, '
                          f'need {offset + layout.size})') from err
    return stamp, frame, values


def decode_vector3_stamped(data: bytes | bytearray | memoryview) -> tuple[int, str, Vector3]:
    """geometry_msgs/msg/Vector3Stamped CDR -> (stamp_ns, frame_id, (x, y, z))."""
    return _decode_stamped_doubles(data, 'Vector3Stamped', _LE_D3, _BE_D3)  # type: ignore


def decode_quaternion_stamped(data: bytes | bytearray | memoryview
                              ) -> tuple[int, str, Quaternion]:
    """geometry_msgs/msg/QuaternionStamped CDR -> (stamp_ns, frame_id, (x, y, z, w))."""
    return _decode_stamped_doubles(data, 'QuaternionStamped', _LE_D4, _BE_D4)  # type: ignore


# Encoders: one precompiled Struct per (layout, frame_id length), cached.
_STAMPED_STRUCTS: dict[tuple[int, int], struct.Struct] = {}
_FRAME_BYTES: dict[str, bytes] = {}


def _frame_bytes(frame_id: str) -> bytes:
    raw = _FRAME_BYTES.get(frame_id)
    if raw is None:
        if not isinstance(frame_id, str):
            raise DecodeError(f'frame_id must be a str, got {frame_id!r}')
        raw = frame_id.encode('utf-8') + b'\x00'
        if len(_FRAME_BYTES) < 1024:
            _FRAME_BYTES[frame_id] = raw
    return raw


def _stamped_struct(n_doubles: int, frame_len: int) -> struct.Struct:
    """Struct for encap + header(frame of frame_len bytes incl. NUL) + pad + n doubles."""
    key = (n_doubles, frame_len)
    s = _STAMPED_STRUCTS.get(key)
    if s is None:
        end = 16 + frame_len
        pad = _align8(end) - end
        s = struct.Struct(f'<4siII{frame_len}s{pad}x{n_doubles}d')
        _STAMPED_STRUCTS[key] = s
    return s


def _encode_stamped(stamp_ns: int, frame_id: str, values: Sequence[float], what: str) -> bytes:
    sec, nanosec = stamp_to_sec_nanosec(stamp_ns)
    raw = _frame_bytes(frame_id)
    s = _stamped_struct(len(values), len(raw))
    try:
        return s.pack(_ENCAP_LE, sec, nanosec, len(raw), raw, *values)
    except struct.error as err:
        raise DecodeError(f'{what}: cannot encode values {tuple(values)!r}: {err}') from err


def encode_vector3_stamped(stamp_ns: int, frame_id: str, vector: Sequence[float]) -> bytes:
    """(stamp_ns, frame_id, (x, y, z)) -> geometry_msgs/msg/Vector3Stamped CDR."""
    if len(vector) != 3:
        raise DecodeError(f'Vector3Stamped: expected 3 components, got {len(vector)}')
    return _encode_stamped(stamp_ns, frame_id, vector, 'Vector3Stamped')


def encode_quaternion_stamped(stamp_ns: int, frame_id: str, quaternion: Sequence[float]
                              ) -> bytes:
    """(stamp_ns, frame_id, (x, y, z, w)) -> geometry_msgs/msg/QuaternionStamped CDR.

    ``quaternion`` is in (x, y, z, w) order, as in ``StateOutput.attitude``; not reordered.
    """
    if len(quaternion) != 4:
        raise DecodeError(f'QuaternionStamped: expected 4 components (x, y, z, w), '
                          f'got {len(quaternion)}')
    return _encode_stamped(stamp_ns, frame_id, quaternion, 'QuaternionStamped')


def encode_inertia_stamped(stamp_ns: int, frame_id: str, mass: float, com: Sequence[float],
                           inertia: Sequence[float]) -> bytes:
    """(stamp_ns, frame_id, mass kg, com m, (ixx, ixy, ixz, iyy, iyz, izz) kg m^2) -> CDR."""
    if len(com) != 3 or len(inertia) != 6:
        raise DecodeError('InertiaStamped: com needs 3 and inertia 6 components, got '
                          f'{len(com)} and {len(inertia)}')
    return _encode_stamped(stamp_ns, frame_id, (mass, *com, *inertia), 'InertiaStamped')


# --------------------------------------------------------------------------- in bulk
# The same layouts as the encoders and decoders above, over arrays of messages: a header and
# a run of float64 (Vector3Stamped, QuaternionStamped, InertiaStamped). The bulk encoder
# gives the very bytes of the per-message one; the bulk decoder takes only the messages it
# can decode exactly as the per-message decoder would, and leaves every other one to it.


class PackedMessages:
    """Serialized messages in one buffer: message ``i`` is ``data[starts[i]:ends[i]]``
    (``starts``, ``ends``: int64 arrays).

    :meth:`of` holds a few messages as they were packed, one by one, and joins them into
    ``data``, ``starts`` and ``ends`` only when asked for them: ``packed[i]`` is then that
    message itself (the live node's block of one never pays for the buffer)."""

    __slots__ = ('_data', '_starts', '_ends', '_messages')

    def __init__(self, data: bytes, starts: NDArray[np.int64], ends: NDArray[np.int64]
                 ) -> None:
        self._data: bytes | None = data
        self._starts: NDArray[np.int64] | None = starts
        self._ends: NDArray[np.int64] | None = ends
        self._messages: list[bytes] | None = None

    @classmethod
    def of(cls, messages: list[bytes]) -> PackedMessages:
        """The messages ``messages``, in this order."""
        packed = cls.__new__(cls)
        packed._data = packed._starts = packed._ends = None
        packed._messages = messages
        return packed

    def _join(self) -> None:
        messages = self._messages or []
        ends = np.fromiter(accumulate(map(len, messages)), dtype=np.int64, count=len(messages))
        self._data = b''.join(messages)
        self._starts = ends - np.fromiter(map(len, messages), dtype=np.int64,
                                          count=len(messages))
        self._ends = ends

    @property
    def data(self) -> bytes:
        """Every message, one after the other."""
        if self._data is None:
            self._join()
        assert self._data is not None
        return self._data

    @property
    def starts(self) -> NDArray[np.int64]:
        """Where each message starts in ``data``."""
        if self._starts is None:
            self._join()
        assert self._starts is not None
        return self._starts

    @property
    def ends(self) -> NDArray[np.int64]:
        """Where each message ends in ``data``."""
        if self._ends is None:
            self._join()
        assert self._ends is not None
        return self._ends

    def __len__(self) -> int:
        messages = self._messages
        return len(messages) if messages is not None else len(self.starts)

    def __getitem__(self, i: int) -> bytes:
        messages = self._messages
        if messages is not None:
            return messages[i]
        return self.data[int(self.starts[i]):int(self.ends[i])]


def _stamped_dtype(n_doubles: int, frame_len: int) -> np.dtype[Any]:
    """The structured dtype of a stamped run of doubles (see :func:`_stamped_struct`)."""
    values_at = _align8(16 + frame_len)
    return np.dtype({'names': ['encapsulation', 'sec', 'nanosec', 'length', 'frame', 'values'],
                     'formats': ['V4', '<i4', '<u4', '<u4', f'V{max(frame_len, 1)}',
                                 ('<f8', (n_doubles,))],
                     'offsets': [0, 4, 8, 12, 16, values_at],
                     'itemsize': values_at + 8 * n_doubles})


def _stamps_sec_nanosec(stamps: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Bulk :func:`stamp_to_sec_nanosec` (the same DecodeError for the first bad stamp)."""
    sec, nanosec = np.divmod(stamps, _NS)
    bad = (sec < _INT32_MIN) | (sec > _INT32_MAX)
    if bad.any():
        stamp_to_sec_nanosec(int(stamps[int(np.argmax(bad))]))
    return sec, nanosec


#: Most states :func:`encode_states` packs one by one, from plain lists (numpy's fixed cost
#: is worth it only above).
FEW_MESSAGES: Final = 16


def encode_stamped_doubles(stamps: NDArray[np.int64] | Sequence[int],
                           frame_ids: str | Sequence[str],
                           values: NDArray[np.float64] | Sequence[Sequence[float]]
                           ) -> PackedMessages:
    """Messages of a header and ``values.shape[1]`` float64 each (Vector3Stamped: 3,
    QuaternionStamped: 4, InertiaStamped: 10, see :func:`encode_inertias_stamped`), byte for
    byte those of :func:`encode_vector3_stamped` / :func:`encode_quaternion_stamped` /
    :func:`encode_inertia_stamped`. ``frame_ids``: one for all, or one per message."""
    stamp_array = np.asarray(stamps, dtype=np.int64).reshape(-1)
    value_array = np.asarray(values, dtype=np.float64)
    count = len(stamp_array)
    if value_array.ndim != 2 or value_array.shape[0] != count:
        raise DecodeError(f'expected {count} rows of values, got an array of shape '
                          f'{value_array.shape}')
    sec, nanosec = _stamps_sec_nanosec(stamp_array)
    # (frame_id, its messages: all of them as a slice, or their indices)
    if isinstance(frame_ids, str):
        groups: list[tuple[str, NDArray[np.intp] | slice]] = [(frame_ids, slice(None))]
    else:
        frames = list(frame_ids)
        if len(frames) != count:
            raise DecodeError(f'{len(frames)} frame_ids for {count} messages')
        if not frames or frames.count(frames[0]) == count:
            groups = [(frames[0] if frames else '', slice(None))]
        else:
            first: dict[str, list[int]] = {}
            for i, frame in enumerate(frames):
                first.setdefault(frame, []).append(i)
            groups = [(frame, np.asarray(rows, dtype=np.intp)) for frame, rows in first.items()]
    parts: list[bytes] = []
    starts = np.empty(count, dtype=np.int64)
    ends = np.empty(count, dtype=np.int64)
    at = 0
    for frame, rows in groups:
        raw = _frame_bytes(frame)
        dtype = _stamped_dtype(value_array.shape[1], len(raw))
        n = count if isinstance(rows, slice) else len(rows)
        packed = np.zeros(n, dtype=dtype)
        packed['encapsulation'] = np.void(_ENCAP_LE)
        packed['sec'] = sec[rows]
        packed['nanosec'] = nanosec[rows]
        packed['length'] = len(raw)
        packed['frame'] = np.void(raw.ljust(max(len(raw), 1), b'\x00'))
        packed['values'] = value_array[rows]
        where = at + dtype.itemsize * np.arange(n, dtype=np.int64)
        starts[rows] = where
        ends[rows] = where + dtype.itemsize
        parts.append(packed.tobytes())
        at += dtype.itemsize * n
    return PackedMessages(b''.join(parts), starts, ends)


class StateMessages:
    """The messages of states on ``topics`` (:func:`encode_states`), in one of two layouts
    behind one interface: per topic, a :class:`PackedMessages` of every state's message
    (``messages[k]``; ``len`` and iterating: the topics'), or state by state, each state's
    messages on ``topics`` in order as (topic, stamp, bytes) (:meth:`state_by_state`).
    Each layout is made from the other when asked for; :func:`encode_states` makes the
    first for a block and the second for a few states (the live node's one)."""

    __slots__ = ('topics', '_packed', '_stamps', '_flat')

    def __init__(self, topics: Sequence[str], packed: tuple[PackedMessages, ...] | None = None,
                 stamps: NDArray[np.int64] | Sequence[int] = (),
                 flat: list[tuple[str, int, bytes]] | None = None) -> None:
        self.topics = topics
        self._packed = packed
        self._stamps = stamps     # (of the packed layout)
        self._flat = flat

    def _per_topic(self) -> tuple[PackedMessages, ...]:
        if self._packed is None:
            flat, n = self._flat or [], len(self.topics)
            self._packed = tuple(PackedMessages.of([data for _, _, data in flat[k::n]])
                                 for k in range(n))
        return self._packed

    def __len__(self) -> int:
        return len(self.topics)

    def __getitem__(self, k: int) -> PackedMessages:
        return self._per_topic()[k]

    def __iter__(self) -> Iterator[PackedMessages]:
        return iter(self._per_topic())

    def state_by_state(self) -> list[tuple[str, int, bytes]]:
        """Every message as (topic, stamp, bytes): state by state, each state's on
        ``topics`` in order."""
        if self._flat is None:
            stamps = self._stamps
            stamp_list = stamps.tolist() if isinstance(stamps, np.ndarray) else list(stamps)
            columns = [[packed.data[a:b] for a, b in zip(packed.starts.tolist(),
                                                         packed.ends.tolist())]
                       for packed in self._per_topic()]
            topics = self.topics
            self._flat = [(topic, stamp, data) for stamp, row in zip(stamp_list, zip(*columns))
                          for topic, data in zip(topics, row)]
        return self._flat


#: Each state topic's column of :func:`encode_states`: its index (0, the attitude, is the
#: one in the inertial frame), name and width.
_STATE_COLUMNS: Final = {TOPIC_ATTITUDE: (0, 'attitude', 4),
                         TOPIC_BODY_MOMENTUM: (1, 'body_momentum', 3),
                         TOPIC_ANGULAR_VELOCITY: (2, 'angular_velocity', 3)}
#: (name, width) of the columns, in column order.
_STATE_WIDTHS: Final = (('attitude', 4), ('body_momentum', 3), ('angular_velocity', 3))
#: (topic, column index, name) of each of the topics of :func:`encode_states`, by topics.
_STATE_LAYOUTS: dict[tuple[str, ...], tuple[tuple[str, int, str], ...]] = {}


def _state_layout(topics: Sequence[str]) -> tuple[tuple[str, int, str], ...]:
    key = tuple(topics)
    layout = _STATE_LAYOUTS.get(key)
    if layout is None:
        for topic in key:
            if topic not in _STATE_COLUMNS:
                raise ValueError(f'{topic} is not a state topic (one of {STATE_TOPICS})')
        layout = tuple((topic, _STATE_COLUMNS[topic][0], _STATE_COLUMNS[topic][1])
                       for topic in key)
        if len(_STATE_LAYOUTS) < 64:
            _STATE_LAYOUTS[key] = layout
    return layout


def _checked_column(column: NDArray[np.float64], name: str, width: int
                    ) -> NDArray[np.float64]:
    """A column of :func:`encode_states` as an array, checked: (M, width)."""
    if column.ndim != 2 or column.shape[1] != width:
        raise DecodeError(f'{name}: expected an (M, {width}) array, got shape {column.shape}')
    return column


def encode_states(stamps: NDArray[np.int64] | Sequence[int],
                  attitude: NDArray[np.float64] | Sequence[Sequence[float]],
                  body_momentum: NDArray[np.float64] | Sequence[Sequence[float]],
                  angular_velocity: NDArray[np.float64] | Sequence[Sequence[float]],
                  inertial_frame_id: str, body_frame_ids: str | Sequence[str],
                  topics: Sequence[str] = STATE_TOPICS) -> StateMessages:
    """The messages of states on ``topics`` (of :data:`STATE_TOPICS`, by default all three:
    ``/satphase/attitude``, ``/satphase/body_momentum``, ``/satphase/angular_velocity``),
    each message stamped with its state's stamp: the one state encoder.

    ``attitude``: (M, 4) (x, y, z, w), in ``inertial_frame_id``; ``body_momentum``,
    ``angular_velocity``: (M, 3) in ``body_frame_ids``: the telemetry frame, one for all or
    one per state. Arrays, or rows (a few states as lists). Up to :data:`FEW_MESSAGES`
    states are packed one by one (struct), more in bulk (numpy), to the same bytes.
    """
    count = len(stamps)
    if count > FEW_MESSAGES:
        layout = _state_layout(topics)
        columns = [_checked_column(np.asarray(column, dtype=np.float64), name, width)
                   for column, (name, width) in zip((attitude, body_momentum, angular_velocity),
                                                    _STATE_WIDTHS)]
        return StateMessages(topics, tuple(
            encode_stamped_doubles(stamps, inertial_frame_id if index == 0 else body_frame_ids,
                                   columns[index]) for _, index, _ in layout), stamps)
    # A few states: state by state, each message struct-packed (the layout of
    # encode_quaternion_stamped and encode_vector3_stamped), from plain lists, by the plan
    # of their frames and topics (:func:`_few_plan`, cached: the live node's every state).
    rows: tuple[Any, ...] = (attitude, body_momentum, angular_velocity)
    if not (type(attitude) is list and type(body_momentum) is list
            and type(angular_velocity) is list):
        rows = tuple(_checked_column(column, name, width).tolist()
                     if isinstance(column, np.ndarray) else column
                     for column, (name, width) in zip(rows, _STATE_WIDTHS))
    if not len(rows[0]) == len(rows[1]) == len(rows[2]) == count:
        raise DecodeError(f'expected {count} rows of values, got '
                          f'{", ".join(str(len(column)) for column in rows)}')
    if isinstance(stamps, np.ndarray):
        stamps = stamps.tolist()
    if isinstance(body_frame_ids, str):
        frames: Sequence[str] = (body_frame_ids,) * count
    else:
        frames = body_frame_ids
        if len(frames) != count:
            raise DecodeError(f'{len(frames)} frame_ids for {count} messages')
    if not count:
        _state_layout(topics)   # (its ValueError)
    flat: list[tuple[str, int, bytes]] = []
    append = flat.append
    for i, stamp in enumerate(stamps):
        sec, nanosec = divmod(stamp, _NS)
        if not _INT32_MIN <= sec <= _INT32_MAX:
            stamp_to_sec_nanosec(stamp)   # (its DecodeError)
        for topic, index, packer, frame_length, frame, name in _few_plan(
                topics, inertial_frame_id, frames[i]):
            values = rows[index][i]
            try:
                append((topic, stamp, packer.pack(_ENCAP_LE, sec, nanosec, frame_length, frame,
                                                  *values)))
            except struct.error as err:
                raise DecodeError(f'{name}: cannot encode values {tuple(values)!r}: {err}'
                                  ) from err
    return StateMessages(topics, None, (), flat)


#: (topic, column index, Struct, frame length, frame bytes, column name) of each topic of
#: :func:`encode_states`' few states, by (topics, inertial frame_id, body frame_id).
_FEW_PLANS: dict[tuple[tuple[str, ...], str, str],
                 tuple[tuple[str, int, struct.Struct, int, bytes, str], ...]] = {}


def _few_plan(topics: Sequence[str], inertial_frame_id: str, body_frame_id: str
              ) -> tuple[tuple[str, int, struct.Struct, int, bytes, str], ...]:
    """How each message of a state on ``topics`` is packed: :func:`_state_layout` with the
    frames' bytes and Structs (_frame_bytes's checks, once per frames and topics)."""
    key = (topics if type(topics) is tuple else tuple(topics), inertial_frame_id,
           body_frame_id)
    try:
        plan = _FEW_PLANS.get(key)
    except TypeError:   # a frame_id that is no str (nor hashable): _frame_bytes says so
        plan = None
    if plan is None:
        inertial = _frame_bytes(inertial_frame_id)
        body = _frame_bytes(body_frame_id)
        plan = tuple((topic, index, _stamped_struct(4 if index == 0 else 3, len(frame)),
                      len(frame), frame, name)
                     for topic, index, name in _state_layout(key[0])
                     for frame in (inertial if index == 0 else body,))
        if len(_FEW_PLANS) < 256 and type(inertial_frame_id) is str \
                and type(body_frame_id) is str:
            _FEW_PLANS[key] = plan
    return plan


def encode_inertias_stamped(stamps: NDArray[np.int64] | Sequence[int], frame_id: str,
                            mass: float, com: Sequence[float], inertia: NDArray[np.float64]
                            ) -> PackedMessages:
    """:func:`encode_inertia_stamped` of many messages at once, byte for byte: one ``mass``
    (kg) and ``com`` (m) for all, ``inertia`` (M, 6) rows (ixx, ixy, ixz, iyy, iyz, izz)."""
    rows = np.asarray(inertia, dtype=np.float64)
    if len(com) != 3 or rows.ndim != 2 or rows.shape[1] != 6:
        raise DecodeError('InertiaStamped: com needs 3 and inertia 6 components, got '
                          f'{len(com)} and an array of shape {rows.shape}')
    head = np.array([mass, *com], dtype=np.float64)
    return encode_stamped_doubles(stamps, frame_id, np.concatenate(
        [np.broadcast_to(head, (len(rows), 4)), rows], axis=1))


def decode_stamped_doubles(data: bytes | bytearray | memoryview, starts: NDArray[np.int64],
                           ends: NDArray[np.int64], n_doubles: int
                           ) -> tuple[NDArray[np.bool_], NDArray[np.int64], str,
                                      NDArray[np.float64]]:
    """Bulk-decode messages of a header and ``n_doubles`` float64 (InertiaStamped: 10,
    Vector3Stamped: 3) held at ``data[starts[i]:ends[i]]``.

    Returns ``(decoded, stamps, frame_id, values)``: ``decoded[i]`` is True for the messages
    decoded here, every one little-endian with ``frame_id`` (that of the first message of
    this layout) and long enough, exactly what the per-message decoder gives for it;
    ``stamps`` (int64 ns) and ``values`` (N, n_doubles) hold its fields (rows of the others
    are meaningless). The others (another frame, big-endian, truncated, not CDR at all) are
    for the per-message decoder, which decodes or rejects each one.
    """
    count = len(starts)
    stamps = np.zeros(count, dtype=np.int64)
    values = np.zeros((count, n_doubles), dtype=np.float64)
    decoded = np.zeros(count, dtype=np.bool_)
    if count == 0:
        return decoded, stamps, '', values
    buffer = np.frombuffer(data, dtype=np.uint8)
    sizes = ends - starts
    headed = np.flatnonzero(sizes >= 16)
    if not len(headed):
        return decoded, stamps, '', values
    head = np.ascontiguousarray(byte_rows(buffer, starts[headed], 16))
    frame_len = head[:, 12:16].copy().view('<u4').ravel()
    little = (head[:, 0] == 0) & (head[:, 1] == 1)
    need = (((frame_len.astype(np.int64) + 12 + 7) & ~7) + 4) + 8 * n_doubles
    fits = little & (sizes[headed] >= need)
    if not fits.any():
        return decoded, stamps, '', values
    first = int(np.argmax(fits))
    length = int(frame_len[first])
    start = int(starts[headed[first]])
    frame_raw = bytes(buffer[start + 16:start + 15 + length]) if length else b''
    try:
        frame = frame_raw.decode('utf-8')
    except UnicodeDecodeError:
        return decoded, stamps, '', values
    rows = headed[fits & (frame_len == length)]
    head = head[fits & (frame_len == length)]
    nanosec = head[:, 8:12].copy().view('<u4').ravel()
    keep = nanosec < _NS
    if length > 1:
        frames = byte_rows(buffer, starts[rows] + 16, length - 1)
        keep &= (frames == np.frombuffer(frame_raw, dtype=np.uint8)).all(axis=1)
    rows, head, nanosec = rows[keep], head[keep], nanosec[keep]
    sec = head[:, 4:8].copy().view('<i4').ravel()
    stamps[rows] = sec.astype(np.int64) * _NS + nanosec
    values_at = _align8(16 + length)
    raw_values = byte_rows(buffer, starts[rows] + values_at, 8 * n_doubles)
    values[rows] = np.ascontiguousarray(raw_values).view('<f8').reshape(len(rows), n_doubles)
    decoded[rows] = True
    return decoded, stamps, frame, values


# --------------------------------------------------------------------------- Imu
#: linear_acceleration and its covariance: no estimate (element 0 of the covariance -1, as
#: the message's own comment asks).
_NO_ACCELERATION: Final = (0.0, 0.0, 0.0, -1.0) + (0.0,) * 8


class ImuMessage(NamedTuple):
    """A decoded sensor_msgs/msg/Imu: ``orientation`` (x, y, z, w), the covariances as 9
    floats each, row-major."""

    stamp_ns: int
    frame_id: str
    orientation: Quaternion
    orientation_covariance: tuple[float, ...]
    angular_velocity: Vector3
    angular_velocity_covariance: tuple[float, ...]
    linear_acceleration: Vector3
    linear_acceleration_covariance: tuple[float, ...]


def imu_rows(attitude: NDArray[np.float64] | Sequence[Sequence[float]],
             angular_velocity: NDArray[np.float64] | Sequence[Sequence[float]],
             covariance: NDArray[np.float64] | Sequence[Sequence[float]]
             ) -> NDArray[np.float64]:
    """The (M, IMU_DOUBLES) doubles of M Imu messages: ``attitude`` (M, 4) (x, y, z, w, the
    very quaternion of /satphase/attitude), ``angular_velocity`` (M, 3) (omega_B),
    ``covariance`` (M, 18): Cov(d) then Cov(omega_B), each row-major; no linear
    acceleration."""
    q = np.asarray(attitude, dtype=np.float64)
    w = np.asarray(angular_velocity, dtype=np.float64)
    c = np.asarray(covariance, dtype=np.float64)
    count = q.shape[0] if q.ndim == 2 else -1
    if q.shape != (count, 4) or w.shape != (count, 3) or c.shape != (count, 18):
        raise DecodeError(f'Imu: expected (M, 4), (M, 3) and (M, 18) arrays, got shapes '
                          f'{q.shape}, {w.shape} and {c.shape}')
    return np.concatenate([q, c[:, :9], w, c[:, 9:],
                           np.broadcast_to(np.array(_NO_ACCELERATION), (count, 12))], axis=1)


def encode_imus(stamps: NDArray[np.int64] | Sequence[int], frame_ids: str | Sequence[str],
                attitude: NDArray[np.float64] | Sequence[Sequence[float]],
                angular_velocity: NDArray[np.float64] | Sequence[Sequence[float]],
                covariance: NDArray[np.float64] | Sequence[Sequence[float]]
                ) -> PackedMessages:
    """The ``/satphase/imu`` messages (sensor_msgs/msg/Imu) of M states, stamped with the
    states' stamps, in their body ``frame_ids`` (one for all or one each): the Imu encoder
    (:func:`imu_rows` for the fields)."""
    return encode_stamped_doubles(stamps, frame_ids,
                                  imu_rows(attitude, angular_velocity, covariance))


def encode_imu(stamp_ns: int, frame_id: str, orientation: Sequence[float],
               orientation_covariance: Sequence[float], angular_velocity: Sequence[float],
               angular_velocity_covariance: Sequence[float]) -> bytes:
    """One :func:`encode_imus` message (the covariances as 9 floats each, row-major)."""
    return encode_imus([stamp_ns], frame_id, [orientation], [angular_velocity],
                       [[*orientation_covariance, *angular_velocity_covariance]])[0]


def decode_imu(data: bytes | bytearray | memoryview) -> ImuMessage:
    """sensor_msgs/msg/Imu CDR -> :class:`ImuMessage`."""
    stamp, frame, v = _decode_stamped_doubles(data, 'Imu', _LE_D37, _BE_D37)
    return ImuMessage(stamp, frame, (v[0], v[1], v[2], v[3]), tuple(v[4:13]),
                      (v[13], v[14], v[15]), tuple(v[16:25]), (v[25], v[26], v[27]),
                      tuple(v[28:37]))


# --------------------------------------------------------------------------- DiagnosticArray

#: (level, name, message, hardware_id, [(key, value), ...]) of one DiagnosticStatus.
DiagnosticStatusRecord = tuple[int, str, str, str, list[tuple[str, str]]]


class _Writer:
    """Little-endian CDR writer for variable-size messages (alignment relative to byte 4)."""

    __slots__ = ('buf',)

    def __init__(self) -> None:
        self.buf = bytearray(_ENCAP_LE)

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b'\x00' * pad

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += _LE_U32.pack(value)

    def string(self, text: str) -> None:
        if not isinstance(text, str):
            raise DecodeError(f'expected a str, got {text!r}')
        raw = text.encode('utf-8')
        self.u32(len(raw) + 1)
        self.buf += raw
        self.buf += b'\x00'


class _Reader:
    """CDR reader for variable-size messages (either endianness; padding ignored)."""

    __slots__ = ('data', 'pos', 'u32s', 'what')

    def __init__(self, data: bytes | bytearray | memoryview, little: bool, pos: int,
                 what: str) -> None:
        self.data = data
        self.pos = pos
        self.u32s = _LE_U32 if little else _BE_U32
        self.what = what

    def u32(self) -> int:
        self.pos = ((self.pos - 4 + 3) & ~3) + 4
        try:
            (value,) = self.u32s.unpack_from(self.data, self.pos)
        except struct.error as err:
            raise DecodeError(f'{self.what}: truncated at byte {self.pos}') from err
        self.pos += 4
        return int(value)

    def byte(self) -> int:
        if self.pos >= len(self.data):
            raise DecodeError(f'{self.what}: truncated at byte {self.pos}')
        value = self.data[self.pos]
        self.pos += 1
        return value

    def string(self) -> str:
        length = self.u32()
        end = self.pos + length
        if end > len(self.data):
            raise DecodeError(f'{self.what}: string of {length} bytes at byte {self.pos} runs '
                              f'past the end ({len(self.data)} bytes)')
        raw = bytes(self.data[self.pos:end - 1]) if length else b''
        self.pos = end
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError as err:
            raise DecodeError(f'{self.what}: string is not UTF-8') from err

    def count(self, item_min_bytes: int) -> int:
        n = self.u32()
        if n * item_min_bytes > len(self.data) - self.pos:
            raise DecodeError(f'{self.what}: sequence of {n} items cannot fit the remaining '
                              f'{len(self.data) - self.pos} bytes')
        return n


def encode_diagnostic_array(stamp_ns: int, frame_id: str,
                            statuses: Sequence[DiagnosticStatusRecord]) -> bytes:
    """(stamp_ns, frame_id, [(level, name, message, hardware_id, [(key, value)])]) -> CDR."""
    sec, nanosec = stamp_to_sec_nanosec(stamp_ns)
    w = _Writer()
    w.buf += _LE_HEADER.pack(sec, nanosec, 0)[:8]
    w.string(frame_id)
    w.u32(len(statuses))
    for status in statuses:
        try:
            level, name, message, hardware_id, values = status
        except (TypeError, ValueError) as err:
            raise DecodeError(f'DiagnosticArray: bad status record {status!r}') from err
        if isinstance(level, (bytes, bytearray)):
            level = level[0] if level else 0
        if not (isinstance(level, int) and 0 <= level <= 255):
            raise DecodeError(f'DiagnosticArray: level must be a byte 0..255, got {level!r}')
        w.buf.append(level)
        w.string(name)
        w.string(message)
        w.string(hardware_id)
        w.u32(len(values))
        for key, value in values:
            w.string(key)
            w.string(value)
    return bytes(w.buf)


def decode_diagnostic_array(data: bytes | bytearray | memoryview
                            ) -> tuple[int, str, list[DiagnosticStatusRecord]]:
    """diagnostic_msgs/msg/DiagnosticArray CDR -> (stamp_ns, frame_id, statuses)."""
    little = _encapsulation(data)
    stamp, frame, offset = _header(data, little, 'DiagnosticArray')
    r = _Reader(data, little, offset, 'DiagnosticArray')
    statuses: list[DiagnosticStatusRecord] = []
    for _ in range(r.count(20)):
        level = r.byte()
        name = r.string()
        message = r.string()
        hardware_id = r.string()
        values = [(r.string(), r.string()) for _ in range(r.count(8))]
        statuses.append((level, name, message, hardware_id, values))
    return stamp, frame, statuses


def encode_loop_phase(loop: LoopEvent, closure_gap_warn: float) -> bytes:
    """The ``/satphase/loop_phase`` message of a loop: a DiagnosticArray with ONE status.

    The status is :func:`satphase.core.report.loop_status` (WARN above ``closure_gap_warn``
    rad of closure gap; ``hardware_id`` empty); ``header.stamp`` = ``loop.end_ns``.
    """
    level, name, message, values = loop_status(loop, closure_gap_warn)
    return encode_diagnostic_array(loop.end_ns, '', [(level, name, message, '', values)])


def decode_loop_phase(data: bytes | bytearray | memoryview) -> list[LoopEvent]:
    """``/satphase/loop_phase`` bytes -> the loops of its statuses (lossless)."""
    _stamp, _frame, statuses = decode_diagnostic_array(data)
    loops = []
    known = LoopEvent.__dataclass_fields__
    for status in statuses:
        try:
            fields: dict[str, Any] = loop_from_values(dict(status[4]))
            # Fields with defaults (the measured check's) may be absent.
            loops.append(LoopEvent(**{k: v for k, v in fields.items() if k in known}))
        except (KeyError, TypeError, ValueError) as err:
            raise DecodeError(f'loop_phase: not a loop status ({err})') from err
    return loops


_LOOP_CHECK_REQUIRED: Final = ('index', 'start_ns', 'end_ns', 'theta_measured', 'phase_residual')


def encode_loop_check(loop: LoopEvent, phase_residual_warn: float,
                      residual_warn_sigmas: float = 5.0) -> bytes:
    """The ``/satphase/loop_check`` message of a checked loop (``theta_measured`` set): a
    DiagnosticArray with ONE status, :func:`satphase.core.report.loop_check_status` (WARN
    above ``phase_residual_warn`` rad and, with its ``phase_residual_sigma``, above
    ``residual_warn_sigmas`` times it); ``header.stamp`` = ``loop.end_ns``."""
    try:
        level, name, message, values = loop_check_status(loop, phase_residual_warn,
                                                         residual_warn_sigmas)
    except ValueError as err:
        raise DecodeError(f'loop_check: {err}') from err
    return encode_diagnostic_array(loop.end_ns, '', [(level, name, message, '', values)])


def decode_loop_check(data: bytes | bytearray | memoryview) -> list[dict[str, Any]]:
    """``/satphase/loop_check`` bytes -> per status its typed key/values (lossless), plus
    ``level``."""
    _stamp, _frame, statuses = decode_diagnostic_array(data)
    checks = []
    for level, _name, _message, _hardware, values in statuses:
        try:
            fields: dict[str, Any] = loop_from_values(dict(values))
        except (TypeError, ValueError) as err:
            raise DecodeError(f'loop_check: not a loop check status ({err})') from err
        missing = [key for key in _LOOP_CHECK_REQUIRED if fields.get(key) is None]
        if missing:
            raise DecodeError(f'loop_check: not a loop check status (no {", ".join(missing)})')
        fields['level'] = level
        checks.append(fields)
    return checks


def encode_attitude_residual(residual: AttitudeResidual, body_frame_id: str) -> bytes:
    """The ``/satphase/attitude_residual`` message (Vector3Stamped, the measurement's stamp,
    the body frame) of a residual: its rotation vector, rad."""
    return encode_vector3_stamped(residual.stamp_ns, body_frame_id, residual.rotation_vector)


def decode_attitude_residual(data: bytes | bytearray | memoryview
                             ) -> tuple[int, str, Vector3]:
    """``/satphase/attitude_residual`` bytes -> (stamp_ns, body frame_id, rotation vector)."""
    return decode_vector3_stamped(data)


# --------------------------------------------------------------------------- events
# /satphase/events: one DiagnosticStatus per event, named satphase/reset or
# satphase/parameters. Keys: 'event', 'after_inertia_stamp_ns' and
# 'after_internal_momentum_stamp_ns' (integer ns, or 'none'), 'reason', and per changed
# parameter 'parameter.<name>' = its value as JSON (floats in shortest round-trip form).

EVENT_STATUS_NAMES: Final = {'reset': 'satphase/reset', 'parameters': 'satphase/parameters'}
_PARAMETER_KEY = 'parameter.'
_NONE = 'none'


def _stamp_text(stamp: int | None) -> str:
    return _NONE if stamp is None else str(stamp)


def encode_event(stamp_ns: int, event: PipelineEvent, hardware_id: str = '') -> bytes:
    """The ``/satphase/events`` message of a reset or parameter change (``stamp_ns``: when)."""
    values = [('event', event.kind),
              ('after_inertia_stamp_ns', _stamp_text(event.after_inertia_ns)),
              ('after_internal_momentum_stamp_ns',
               _stamp_text(event.after_internal_momentum_ns)),
              ('reason', event.reason)]
    try:
        values += [(_PARAMETER_KEY + name, json.dumps(value, allow_nan=False))
                   for name, value in sorted(event.parameters.items())]
    except (TypeError, ValueError) as err:
        raise DecodeError(f'event parameters cannot be encoded: {err}') from err
    if event.kind == 'reset':
        message = 'estimator reset' + (f' ({event.reason})' if event.reason else '')
    else:
        message = 'parameters set: ' + ', '.join(sorted(event.parameters))
    return encode_diagnostic_array(stamp_ns, '', [(LEVEL_OK, EVENT_STATUS_NAMES[event.kind],
                                                   message, hardware_id, values)])


def _stamp_value(values: dict[str, str], key: str) -> int | None:
    text = values.get(key)
    if text is None:
        raise DecodeError(f'event: key {key!r} missing')
    if text == _NONE:
        return None
    try:
        return int(text)
    except ValueError as err:
        raise DecodeError(f'event: {key} = {text!r} is not an integer') from err


def decode_event(data: bytes | bytearray | memoryview) -> tuple[int, list[PipelineEvent]]:
    """``/satphase/events`` bytes -> (stamp_ns, events); DecodeError if not such a message."""
    from satphase.core.pipeline import PipelineEvent

    stamp, _frame, statuses = decode_diagnostic_array(data)
    events = []
    for _level, _name, _message, _hardware, pairs in statuses:
        values = dict(pairs)
        kind = values.get('event')
        if kind not in EVENT_STATUS_NAMES:
            raise DecodeError(f'event: unknown kind {kind!r}')
        parameters: dict[str, Any] = {}
        for key, text in pairs:
            if key.startswith(_PARAMETER_KEY):
                try:
                    parameters[key[len(_PARAMETER_KEY):]] = json.loads(text)
                except ValueError as err:
                    raise DecodeError(f'event: {key} = {text!r} is not JSON') from err
        events.append(PipelineEvent(
            kind, _stamp_value(values, 'after_inertia_stamp_ns'),  # type: ignore[arg-type]
            _stamp_value(values, 'after_internal_momentum_stamp_ns'), parameters,
            values.get('reason', '')))
    return stamp, events
