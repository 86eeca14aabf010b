"""Serialized telemetry in, serialized outputs out: the wire side of the pipeline.

The live node and the replay both hand each telemetry message's CDR bytes to
:func:`feed_message` and write what :func:`encode_outputs` gives, so they decode, reject
and encode by the very same code (and so give the same bytes).
"""

from __future__ import annotations

from satphase.core.pipeline import Emitted, TelemetryPipeline
from satphase.errors import DecodeError
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_ATTITUDE_RESIDUAL,
                                  TOPIC_BODY_MOMENTUM, TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                  TOPIC_LOOP_CHECK, TOPIC_LOOP_PHASE, TOPIC_MEASURED_ATTITUDE,
                                  decode_header, decode_inertia_stamped, decode_quaternion_stamped,
                                  decode_vector3_stamped, encode_attitude_residual,
                                  encode_loop_check, encode_loop_phase, encode_state)

__all__ = ['Output', 'encode_outputs', 'feed_message', 'telemetry_stamp']

#: (topic, header stamp ns, CDR bytes) of one output message.
Output = tuple[str, int, bytes]


def feed_message(pipeline: TelemetryPipeline, topic: str, data: bytes | memoryview
                 ) -> Emitted:
    """Decode one telemetry message and hand it to ``pipeline``.

    Bytes that do not decode are rejected as ``malformed``; an internal-momentum message
    when the pipeline pairs none (``use_internal_momentum`` false) is ignored. A measured
    attitude (``/satphase/measured_attitude``) goes to the pipeline's measured-attitude check.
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
                   phase_residual_warn: float = 1e-3) -> list[Output]:
    """Every output message of ``emitted``: per state (in stamp order) its attitude, body
    momentum and angular velocity, then the loops (stamped at their end), then the attitude
    residuals (at their measurement's stamp) and the loop checks (at the loop's end)."""
    out: list[Output] = []
    append = out.append
    for state, frame in emitted.states:
        attitude, momentum, omega = encode_state(state, inertial_frame_id, frame)
        stamp = state.stamp_ns
        append((TOPIC_ATTITUDE, stamp, attitude))
        append((TOPIC_BODY_MOMENTUM, stamp, momentum))
        append((TOPIC_ANGULAR_VELOCITY, stamp, omega))
    for loop in emitted.loops:
        append((TOPIC_LOOP_PHASE, loop.end_ns, encode_loop_phase(loop, closure_gap_warn)))
    for residual, frame in emitted.residuals:
        append((TOPIC_ATTITUDE_RESIDUAL, residual.stamp_ns,
                encode_attitude_residual(residual, frame)))
    for loop in emitted.loop_checks:
        append((TOPIC_LOOP_CHECK, loop.end_ns, encode_loop_check(loop, phase_residual_warn)))
    return out
