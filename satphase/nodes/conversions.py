"""Conversions between ROS messages and satphase records (the only place the nodes do it).

Two forms: rclpy message objects (tests, the simulator, diagnostics), and serialized CDR
bytes for the predictor's hot path (raw subscriptions and ``publish(bytes)``), which go
through :mod:`satphase.io.messages` -- the codecs the offline replay writes with, so live
and replayed outputs are the same bytes. Quaternions stay (x, y, z, w) as in
``geometry_msgs/Quaternion``: no reordering anywhere. Stamps are integer nanoseconds
``sec * 10**9 + nanosec`` on the satphase side.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped

from satphase.core.report import loop_from_values, loop_status
from satphase.io import messages as _cdr
# Topic and type names are defined once, in satphase.io.messages; re-exported for the nodes.
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE,  # noqa: F401
                                  TOPIC_BODY_MOMENTUM, TOPIC_DIAGNOSTICS, TOPIC_INERTIA,
                                  TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_PHASE,
                                  TOPIC_TRUTH_ATTITUDE, TYPE_DIAGNOSTIC_ARRAY,
                                  TYPE_INERTIA_STAMPED, TYPE_QUATERNION_STAMPED,
                                  TYPE_VECTOR3_STAMPED)
from satphase.core.types import (Inertia6, LoopEvent, Quaternion, StateOutput,
                                 TelemetrySample, Vector3)

_NS = 1_000_000_000


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer ns."""
    return stamp.sec * _NS + stamp.nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer ns -> ``builtin_interfaces/Time`` (exact)."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return Time(sec=sec, nanosec=nanosec)


def set_stamp(header, stamp_ns: int) -> None:
    """Write integer ns into ``header.stamp`` in place (exact)."""
    sec, nanosec = divmod(stamp_ns, _NS)
    stamp = header.stamp
    stamp.sec = sec
    stamp.nanosec = nanosec


def inertia_from_msg(msg: InertiaStamped) -> tuple[int, Inertia6, str]:
    """(stamp_ns, (ixx, ixy, ixz, iyy, iyz, izz), frame_id) of an InertiaStamped."""
    header = msg.header
    stamp = header.stamp
    i = msg.inertia
    return (stamp.sec * _NS + stamp.nanosec, (i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz),
            header.frame_id)


def vector_from_msg(msg: Vector3Stamped) -> tuple[int, Vector3, str]:
    """(stamp_ns, (x, y, z), frame_id) of a Vector3Stamped."""
    header = msg.header
    stamp = header.stamp
    v = msg.vector
    return stamp.sec * _NS + stamp.nanosec, (v.x, v.y, v.z), header.frame_id


def quaternion_from_msg(msg: QuaternionStamped) -> tuple[int, Quaternion, str]:
    """(stamp_ns, (x, y, z, w), frame_id) of a QuaternionStamped."""
    header = msg.header
    stamp = header.stamp
    q = msg.quaternion
    return stamp.sec * _NS + stamp.nanosec, (q.x, q.y, q.z, q.w), header.frame_id


def inertia_to_msg(stamp_ns: int, inertia: Inertia6, frame_id: str,
                   msg: InertiaStamped | None = None) -> InertiaStamped:
    """An InertiaStamped (mass and centre of mass left 0: only the tensor is telemetry)."""
    msg = InertiaStamped() if msg is None else msg
    msg.header.frame_id = frame_id
    set_stamp(msg.header, stamp_ns)
    i = msg.inertia
    i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz = (float(c) for c in inertia)
    return msg


def vector_to_msg(stamp_ns: int, vector: Vector3, frame_id: str,
                  msg: Vector3Stamped | None = None) -> Vector3Stamped:
    """A Vector3Stamped."""
    msg = Vector3Stamped() if msg is None else msg
    msg.header.frame_id = frame_id
    set_stamp(msg.header, stamp_ns)
    v = msg.vector
    v.x, v.y, v.z = float(vector[0]), float(vector[1]), float(vector[2])
    return msg


def quaternion_to_msg(stamp_ns: int, quaternion: Quaternion, frame_id: str,
                      msg: QuaternionStamped | None = None) -> QuaternionStamped:
    """A QuaternionStamped; ``quaternion`` is (x, y, z, w), written in that order."""
    msg = QuaternionStamped() if msg is None else msg
    msg.header.frame_id = frame_id
    set_stamp(msg.header, stamp_ns)
    q = msg.quaternion
    q.x, q.y, q.z, q.w = (float(quaternion[0]), float(quaternion[1]), float(quaternion[2]),
                          float(quaternion[3]))
    return msg


def sample_to_msgs(sample: TelemetrySample, frame_id: str
                   ) -> tuple[InertiaStamped, Vector3Stamped]:
    """The two telemetry halves of a sample."""
    return (inertia_to_msg(sample.stamp_ns, sample.inertia, frame_id),
            vector_to_msg(sample.stamp_ns, sample.internal_momentum, frame_id))


def state_to_msgs(state: StateOutput, inertial_frame_id: str, body_frame_id: str
                  ) -> tuple[QuaternionStamped, Vector3Stamped, Vector3Stamped]:
    """(attitude, body_momentum, angular_velocity) messages of a state, same stamp."""
    return (quaternion_to_msg(state.stamp_ns, state.attitude, inertial_frame_id),
            vector_to_msg(state.stamp_ns, state.body_momentum, body_frame_id),
            vector_to_msg(state.stamp_ns, state.angular_velocity, body_frame_id))


def loop_to_msg(loop: LoopEvent, closure_gap_warn: float = 1e-3,
                hardware_id: str = '') -> DiagnosticArray:
    """The ``/satphase/loop_phase`` DiagnosticArray of a loop: header.stamp = loop end."""
    level, name, message, values = loop_status(loop, closure_gap_warn)
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_stamp(loop.end_ns)
    msg.status = [DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=k, value=v) for k, v in values])]
    return msg


def loop_values_from_msg(msg: DiagnosticArray) -> list[dict[str, str]]:
    """The key/value strings of each loop status in a ``/satphase/loop_phase`` message."""
    return [{kv.key: kv.value for kv in status.values} for status in msg.status]


def loop_event_from_values(values: dict[str, str]) -> LoopEvent:
    """Rebuild a LoopEvent from the key/value strings of its status (lossless)."""
    fields = loop_from_values(values)
    return LoopEvent(**{k: fields[k] for k in LoopEvent.__dataclass_fields__})


def diagnostic_status(level: int, name: str, message: str, hardware_id: str,
                      values: list[tuple[str, str]]) -> DiagnosticStatus:
    """A DiagnosticStatus from plain values (level: report.LEVEL_*)."""
    return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in values])


# ----------------------------------------------------------------------------- CDR bytes
#: Raised by the CDR decoders on malformed bytes (a BagError subclass).
CdrError = _cdr.CdrError


def inertia_from_cdr(data: bytes) -> tuple[int, Inertia6, str]:
    """(stamp_ns, inertia6, frame_id) of serialized InertiaStamped bytes."""
    stamp, frame, _mass, _com, inertia = _cdr.decode_inertia_stamped(data)
    return stamp, inertia, frame


def vector_from_cdr(data: bytes) -> tuple[int, Vector3, str]:
    """(stamp_ns, (x, y, z), frame_id) of serialized Vector3Stamped bytes."""
    stamp, frame, vector = _cdr.decode_vector3_stamped(data)
    return stamp, vector, frame


def state_to_cdr(state: StateOutput, inertial_frame_id: str, body_frame_id: str
                 ) -> tuple[bytes, bytes, bytes]:
    """Serialized (attitude, body_momentum, angular_velocity) messages of a state."""
    stamp = state.stamp_ns
    return (_cdr.encode_quaternion_stamped(stamp, inertial_frame_id, state.attitude),
            _cdr.encode_vector3_stamped(stamp, body_frame_id, state.body_momentum),
            _cdr.encode_vector3_stamped(stamp, body_frame_id, state.angular_velocity))


def loop_to_cdr(loop: LoopEvent, closure_gap_warn: float = 1e-3) -> bytes:
    """Serialized ``/satphase/loop_phase`` DiagnosticArray of a loop (as the replay writes)."""
    level, name, message, values = loop_status(loop, closure_gap_warn)
    return _cdr.encode_diagnostic_array(loop.end_ns, '', [(level, name, message, '', values)])
