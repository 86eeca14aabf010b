"""Offline replay: a telemetry bag in, the same bag plus the estimator's outputs out.

Pipeline (identical to the live node's): the bag's ``/satphase/inertia``
(``geometry_msgs/msg/InertiaStamped``) and ``/satphase/internal_momentum``
(``geometry_msgs/msg/Vector3Stamped``) in log-time order -> :class:`SamplePairer` (pairs by
header stamp) -> :class:`AttitudeEstimator`. Outputs, stamped with the sample stamp and
logged at that stamp:

* ``/satphase/attitude`` (QuaternionStamped, frame ``inertial_frame_id``): R, body
  reference frame -> inertial, (x, y, z, w);
* ``/satphase/body_momentum`` (Vector3Stamped, the telemetry frame): Pi, kg m^2/s;
* ``/satphase/angular_velocity`` (Vector3Stamped, the telemetry frame): omega_B, rad/s;
* ``/satphase/loop_phase`` (DiagnosticArray, one status per loop, logged at the loop end).

Parameters, later overriding earlier: those stored in the bag, a ROS 2 parameter file, then
``name:=value`` overrides (see :func:`resolve_parameters`).

Imports satphase.core and satphase.io only (no rclpy).
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.pairing import DEFAULT_MAX_PENDING, SamplePairer
from satphase.core.report import loop_status
from satphase.core.types import (REASON_MALFORMED, REASON_OUT_OF_ORDER, LoopEvent, StateOutput,
                                 TelemetrySample)
from satphase.errors import BagError, MissingTopicsError, ParameterError
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                                  TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_PHASE,
                                  TOPIC_TYPES, CdrError, decode_inertia_stamped,
                                  decode_vector3_stamped, encode_diagnostic_array,
                                  encode_quaternion_stamped, encode_vector3_stamped)
from satphase.io.metadata import PARAMETERS_METADATA_NAME, bag_parameters, parameters_metadata
from satphase.io.reader import open_bag
from satphase.io.writer import BagWriter
from satphase.parameters import NODE_NAME, TOLERATED_PARAMETER_NAMES

__all__ = [
    'OUTPUT_TOPICS', 'REASON_MALFORMED', 'ReplayOutcome', 'ReplayResult', 'TelemetryPipeline',
    'load_parameter_file', 'merge_parameters', 'parse_override', 'replay_bag',
    'replay_telemetry', 'resolve_parameters', 'validate_parameters',
]

#: Topics the replay writes (an input's own copies of them are not copied).
OUTPUT_TOPICS = (TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY, TOPIC_LOOP_PHASE)
#: Rejection reason of a telemetry message whose CDR bytes do not decode (replay only).
_ESTIMATOR_NAMES = frozenset(f for f in EstimatorConfig.__dataclass_fields__ if f != 'extra')
_PAIRED = ('initial_angular_velocity', 'angular_momentum')

# ============================================================================ parameters


def parse_override(text: str) -> tuple[str, Any]:
    """``name:=value`` -> (name, value); the value is parsed as YAML (``[0,0,1]``, ``1e-9``)."""
    name, sep, raw = text.partition(':=')
    name = name.strip()
    if not sep or not name:
        raise ParameterError(text, "expected name:=value (e.g. -p initial_attitude:=[0,0,0,1])")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ''
    except yaml.YAMLError as err:
        raise ParameterError(name, f'value {raw!r} is not valid YAML: {err}') from err
    return name, value


def _flatten(prefix: str, mapping: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(name + '.', value, out)
        else:
            out[name] = value


def _node_sections(tree: Any, path: tuple[str, ...], found: list[tuple[tuple[str, ...], dict]]
                   ) -> None:
    if not isinstance(tree, dict):
        return
    for key, value in tree.items():
        if key == 'ros__parameters':
            if isinstance(value, dict):
                found.append((path, value))
            continue
        parts = path + tuple(p for p in str(key).split('/') if p)
        _node_sections(value, parts, found)


def load_parameter_file(path: str | os.PathLike[str], node_name: str = NODE_NAME
                        ) -> dict[str, Any]:
    """Flat parameters for ``node_name`` from a ROS 2 parameter file.

    Sections ``/**``, ``node_name``, ``/node_name`` and namespaced ``/ns/node_name`` (or
    nested ``ns: node_name:``) are honoured; wildcard sections first, then the node's own,
    each in file order. Nested parameter mappings become dotted names.
    """
    p = Path(path)
    try:
        tree = yaml.safe_load(p.read_text(encoding='utf-8'))
    except OSError as err:
        raise ParameterError(str(p), f'cannot read parameter file: {err.strerror or err}') \
            from err
    except yaml.YAMLError as err:
        raise ParameterError(str(p), f'not valid YAML: {err}') from err
    sections: list[tuple[tuple[str, ...], dict]] = []
    _node_sections(tree, (), sections)
    wildcard, own = [], []
    for parts, params in sections:
        last = parts[-1] if parts else '**'
        if last == node_name:
            own.append(params)
        elif last in ('*', '**'):
            wildcard.append(params)
    if not sections:
        raise ParameterError(str(p), "no 'ros__parameters' section (expected "
                             f"'{node_name}: ros__parameters: {{...}}' or '/**: ...')")
    if not wildcard and not own:
        raise ParameterError(str(p), f"no 'ros__parameters' section for node '{node_name}' "
                             "or '/**'")
    out: dict[str, Any] = {}
    for params in wildcard + own:
        _flatten('', params, out)
    return out


def merge_parameters(*sources: Mapping[str, Any] | None) -> dict[str, Any]:
    """Merge flat parameter dicts, later overriding earlier.

    Setting one of ``initial_angular_velocity`` / ``angular_momentum`` to a non-empty value
    in a later source, without mentioning the other, clears the other (the two are exclusive).
    """
    out: dict[str, Any] = {}
    for source in sources:
        if not source:
            continue
        for name, value in source.items():
            out[name] = value
        for a, b in (_PAIRED, _PAIRED[::-1]):
            if a in source and source[a] not in (None, [], ()) and b not in source:
                out[b] = []
    return out


def validate_parameters(parameters: Mapping[str, Any]) -> EstimatorConfig:
    """Check every name and value; the EstimatorConfig, or :class:`ParameterError`.

    Names must be estimator parameters or tolerated ones
    (:data:`satphase.parameters.TOLERATED_PARAMETER_NAMES`, e.g. node-only settings).
    """
    for name in parameters:
        if name not in _ESTIMATOR_NAMES and name not in TOLERATED_PARAMETER_NAMES:
            raise ParameterError(name, 'unknown parameter (estimator parameters: '
                                 f"{', '.join(sorted(_ESTIMATOR_NAMES))})")
    frame = parameters.get('inertial_frame_id', 'inertial')
    if not isinstance(frame, str) or not frame:
        raise ParameterError('inertial_frame_id', f'expected a non-empty string, got {frame!r}')
    for name in ('use_internal_momentum', 'reset_on_time_jump'):
        if name in parameters and not isinstance(parameters[name], bool):
            raise ParameterError(name, f'expected true or false, got {parameters[name]!r}')
    pending = parameters.get('max_pending', DEFAULT_MAX_PENDING)
    if isinstance(pending, bool) or not isinstance(pending, int) or pending < 1:
        raise ParameterError('max_pending', f'expected an integer >= 1, got {pending!r}')
    warn = parameters.get('closure_gap_warn', 1e-3)
    if isinstance(warn, bool) or not isinstance(warn, (int, float)) or not warn >= 0:
        raise ParameterError('closure_gap_warn', f'expected a number >= 0, got {warn!r}')
    normal = {k: ([] if v is None and k in _PAIRED else v) for k, v in parameters.items()}
    return EstimatorConfig.from_parameters(normal)


def resolve_parameters(bag_params: Mapping[str, Any] | None = None,
                       params_file: str | os.PathLike[str] | None = None,
                       overrides: Sequence[str] | Mapping[str, Any] | None = None
                       ) -> dict[str, Any]:
    """The merged flat parameters: bag's, then the file's, then ``overrides``.

    ``overrides``: ``['name:=value', ...]`` or an already parsed mapping. Not validated here
    (see :func:`validate_parameters`).
    """
    file_params = load_parameter_file(params_file) if params_file is not None else None
    if overrides is None:
        parsed: dict[str, Any] = {}
    elif isinstance(overrides, Mapping):
        parsed = dict(overrides)
    else:
        parsed = dict(parse_override(text) for text in overrides)
    return merge_parameters(bag_params, file_params, parsed)


# ============================================================================ the pipeline


@dataclass
class TelemetryPipeline:
    """Pairer + estimator + counters: one telemetry half in, outputs out (no I/O).

    Each ``add_*`` / :meth:`finish` returns ``(states, loops)``: ``states`` is a list of
    ``(StateOutput, frame_id)`` (frame of the telemetry that produced it), ``loops`` a list
    of :class:`LoopEvent`, both in stamp order.
    """

    config: EstimatorConfig
    expect_internal_momentum: bool = True
    reset_on_time_jump: bool = False
    max_pending: int = DEFAULT_MAX_PENDING
    samples: int = 0
    resets: int = 0
    pairing_rejections: dict[str, int] = field(default_factory=dict)
    estimator_rejections: dict[str, int] = field(default_factory=dict)
    loops: list[LoopEvent] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.pairer = SamplePairer(self.expect_internal_momentum, self.max_pending)
        self.estimator = AttitudeEstimator(self.config)
        self._frames: deque[tuple[int, str]] = deque()

    @property
    def rejections(self) -> dict[str, int]:
        """Pairing and estimator rejections by reason code, merged."""
        out = dict(self.pairing_rejections)
        for reason, n in self.estimator_rejections.items():
            out[reason] = out.get(reason, 0) + n
        return out

    @property
    def rejected(self) -> int:
        """Total rejections (pairing and estimator)."""
        return sum(self.pairing_rejections.values()) + sum(self.estimator_rejections.values())

    def reject(self, reason: str, count: int = 1) -> None:
        """Count a rejection found outside the pairer/estimator (e.g. malformed bytes)."""
        self.pairing_rejections[reason] = self.pairing_rejections.get(reason, 0) + count

    def add_inertia(self, stamp_ns: int, inertia: Sequence[float], frame_id: str
                    ) -> tuple[list[tuple[StateOutput, str]], list[LoopEvent]]:
        """An inertia half: (ixx, ixy, ixz, iyy, iyz, izz) kg m^2 in ``frame_id``."""
        samples, dropped = self.pairer.add_inertia(stamp_ns, tuple(inertia), frame_id)
        return self._process(samples, dropped, frame_id)

    def add_internal_momentum(self, stamp_ns: int, momentum: Sequence[float], frame_id: str
                              ) -> tuple[list[tuple[StateOutput, str]], list[LoopEvent]]:
        """An internal-momentum half: L_o kg m^2/s in ``frame_id``."""
        samples, dropped = self.pairer.add_internal_momentum(stamp_ns, tuple(momentum),
                                                             frame_id)
        return self._process(samples, dropped, frame_id)

    def finish(self) -> tuple[list[tuple[StateOutput, str]], list[LoopEvent]]:
        """End of stream: flush the estimator's look-ahead, drop pending halves as unpaired."""
        states: list[tuple[StateOutput, str]] = []
        loops: list[LoopEvent] = []
        self._collect(self.estimator.finish(), states, loops)
        for rejection in self.pairer.drop_all():
            self.pairing_rejections[rejection.reason] = \
                self.pairing_rejections.get(rejection.reason, 0) + 1
        return states, loops

    def _process(self, samples: list[TelemetrySample], dropped: list, frame_id: str
                 ) -> tuple[list[tuple[StateOutput, str]], list[LoopEvent]]:
        for rejection in dropped:
            self.pairing_rejections[rejection.reason] = \
                self.pairing_rejections.get(rejection.reason, 0) + 1
        states: list[tuple[StateOutput, str]] = []
        loops: list[LoopEvent] = []
        for sample in samples:
            result = self.estimator.feed(sample)
            if not result.accepted and result.reason == REASON_OUT_OF_ORDER \
                    and self.reset_on_time_jump:
                self._collect(self.estimator.finish(), states, loops)
                self.estimator.reset()
                self._frames.clear()
                self.resets += 1
                result = self.estimator.feed(sample)
            if not result.accepted:
                reason = result.reason or 'rejected'
                self.estimator_rejections[reason] = self.estimator_rejections.get(reason, 0) + 1
                continue
            self.samples += 1
            self._frames.append((sample.stamp_ns, frame_id))
            self._collect(result, states, loops)
        return states, loops

    def _collect(self, result: Any, states: list[tuple[StateOutput, str]],
                 loops: list[LoopEvent]) -> None:
        frames = self._frames
        for state in result.states:
            frame = 'body'
            while frames:
                stamp, f = frames[0]
                if stamp > state.stamp_ns:
                    break
                frames.popleft()
                if stamp == state.stamp_ns:
                    frame = f
                    break
            states.append((state, frame or 'body'))
        if result.loops:
            loops.extend(result.loops)
            self.loops.extend(result.loops)


@dataclass
class ReplayOutcome:
    """Everything :func:`replay_telemetry` produced (no I/O)."""

    states: list[tuple[StateOutput, str]]
    loops: list[LoopEvent]
    samples: int
    rejections: dict[str, int]


def replay_telemetry(halves: Iterable[tuple[str, int, str, Sequence[float]]],
                     parameters: Mapping[str, Any], *, expect_internal_momentum: bool = True
                     ) -> ReplayOutcome:
    """Run the replay pipeline on decoded telemetry halves (the pure core of a replay).

    ``halves``: ``(topic, stamp_ns, frame_id, values)`` in arrival order, ``topic`` being
    ``/satphase/inertia`` (values = inertia6) or ``/satphase/internal_momentum``
    (values = L_o). ``parameters``: flat, validated with :func:`validate_parameters`.
    """
    config = validate_parameters(parameters)
    pipe = TelemetryPipeline(config, expect_internal_momentum,
                             bool(parameters.get('reset_on_time_jump', False)),
                             int(parameters.get('max_pending', DEFAULT_MAX_PENDING)))
    states: list[tuple[StateOutput, str]] = []
    loops: list[LoopEvent] = []
    for topic, stamp, frame, values in halves:
        if topic == TOPIC_INERTIA:
            s, lp = pipe.add_inertia(stamp, values, frame)
        elif topic == TOPIC_INTERNAL_MOMENTUM:
            s, lp = pipe.add_internal_momentum(stamp, values, frame)
        else:
            continue
        states.extend(s)
        loops.extend(lp)
    s, lp = pipe.finish()
    states.extend(s)
    loops.extend(lp)
    return ReplayOutcome(states, loops, pipe.samples, pipe.rejections)


# ============================================================================ the bag replay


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
            'loops': [loop.to_dict() for loop in self.loops],
            'input': self.input,
            'output': self.output,
            'damage': self.damage,
            'messages_read': self.messages_read,
            'messages_written': self.messages_written,
            'resets': self.resets,
            'parameters': self.parameters,
        }


def replay_bag(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
               parameters: Mapping[str, Any] | None = None, overwrite: bool = False, *,
               use_bag_parameters: bool = True, compression: str = 'zstd',
               chunk_size: int = 1024 * 1024) -> ReplayResult:
    """Replay the telemetry of ``in_path`` through the estimator into ``out_path``.

    ``parameters`` (flat) override the parameters stored in the bag (unless
    ``use_bag_parameters`` is False). OUT holds every input topic copied (same channels,
    schemas, log times, sequence numbers) except the replay's own output topics, which are
    written afresh, plus the parameters used (metadata ``satphase.parameters``).

    Raises :class:`MissingTopicsError` (no ``/satphase/inertia``), :class:`ParameterError`,
    :class:`BagError`. A damaged input is replayed as far as readable (``result.damage``).
    """
    src = Path(in_path)
    dst = Path(out_path)
    reader = open_bag(src)
    try:
        if dst.exists() and src.exists() and os.path.samefile(src, dst):
            raise BagError(f'output {dst} is the input bag')
    except OSError as err:
        raise BagError(f'cannot compare {src} and {dst}: {err}') from err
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

    merged = merge_parameters(bag_parameters(reader) if use_bag_parameters else None,
                              parameters)
    config = validate_parameters(merged)
    expect_momentum = momentum_type is not None and bool(merged.get('use_internal_momentum',
                                                                    True))
    inertial_frame = str(merged.get('inertial_frame_id', 'inertial'))
    closure_gap_warn = float(merged.get('closure_gap_warn', 1e-3))
    used = dict(merged)
    used.update(config.to_parameters())
    pipe = TelemetryPipeline(config, expect_momentum,
                             bool(merged.get('reset_on_time_jump', False)),
                             int(merged.get('max_pending', DEFAULT_MAX_PENDING)))

    writer = BagWriter(dst, overwrite=overwrite, compression=compression,
                       chunk_size=chunk_size, flush_interval_s=None)
    ok = False
    try:
        out_ids: dict[str, int] = {}
        replaced = [t for t in OUTPUT_TOPICS if t in channels]
        for topic, info in channels.items():
            if topic in OUTPUT_TOPICS:
                continue
            out_ids[topic] = writer.add_topic(
                topic, info.type_name, info.schema_data, schema_encoding=info.schema_encoding,
                message_encoding=info.message_encoding, metadata=info.metadata)
        for topic in OUTPUT_TOPICS:
            info = channels.get(topic)
            writer.add_topic(topic, TOPIC_TYPES[topic],
                             metadata=None if info is None else info.metadata)
        for name, data in reader.metadata.items():
            if name not in (PARAMETERS_METADATA_NAME, 'rosbag2'):
                writer.add_metadata(name, data)
        writer.add_metadata(PARAMETERS_METADATA_NAME, parameters_metadata(used))

        write_raw = writer.write_raw
        write = writer.write

        def emit(states: list[tuple[StateOutput, str]], loops: list[LoopEvent]) -> None:
            for state, frame in states:
                stamp = state.stamp_ns
                write(TOPIC_ATTITUDE, stamp,
                      encode_quaternion_stamped(stamp, inertial_frame, state.attitude))
                write(TOPIC_BODY_MOMENTUM, stamp,
                      encode_vector3_stamped(stamp, frame, state.body_momentum))
                write(TOPIC_ANGULAR_VELOCITY, stamp,
                      encode_vector3_stamped(stamp, frame, state.angular_velocity))
            for loop in loops:
                level, name, message, values = loop_status(loop, closure_gap_warn)
                write(TOPIC_LOOP_PHASE, loop.end_ns, encode_diagnostic_array(
                    loop.end_ns, '', [(level, name, message, '', values)]))

        add_inertia = pipe.add_inertia
        add_momentum = pipe.add_internal_momentum
        for info, log_time, pub_time, seq, data in reader.raw_messages():
            topic = info.topic
            cid = out_ids.get(topic)
            if cid is not None:
                write_raw(cid, log_time, pub_time, seq, data)
            if topic == TOPIC_INERTIA:
                try:
                    stamp, frame, _mass, _com, inertia = decode_inertia_stamped(data)
                except CdrError:
                    pipe.reject(REASON_MALFORMED)
                    continue
                states, loops = add_inertia(stamp, inertia, frame)
            elif topic == TOPIC_INTERNAL_MOMENTUM:
                if not expect_momentum:
                    continue
                try:
                    stamp, frame, vector = decode_vector3_stamped(data)
                except CdrError:
                    pipe.reject(REASON_MALFORMED)
                    continue
                states, loops = add_momentum(stamp, vector, frame)
            else:
                continue
            if states or loops:
                emit(states, loops)
        emit(*pipe.finish())
        result = ReplayResult(
            input=str(src), output=str(dst), samples=pipe.samples,
            rejections=pipe.rejections, loops=list(pipe.loops), parameters=used,
            damage=reader.damage, messages_read=reader.messages_read,
            messages_written=writer.messages_written, resets=pipe.resets,
            replaced_topics=replaced)
        writer.add_metadata('satphase.replay', {
            'input': str(src), 'samples': str(result.samples),
            'rejected': str(result.rejected), 'loops': str(len(result.loops)),
            'damage': result.damage or ''})
        writer.close()
        ok = True
        return result
    finally:
        if not ok:
            writer.discard()
