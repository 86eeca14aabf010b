"""Replaying a real bag: telemetry among topics satphase does not use (issue 21 item 2).

The bags are written here by independent writers, mcap's own ``Writer`` (chunked or not,
with or without message indexes, compression none, lz4 or zstd) and rosbags' rosbag2 writer,
from one simulated run read back with mcap's own reader; the foreign topics are
``sensor_msgs/msg/Imu`` at 100 Hz, ``diagnostic_msgs/msg/DiagnosticArray`` at 5 Hz (messages
of varying size) and an ``InertiaStamped`` on another topic, serialized by rosbags'
typestore, interleaved by log time, in bursts a separate recorder flushes late, or around
telemetry whose two halves a separate recorder logs apart.

The reference is independent of the replay's reasoning: the same writer's bag of the same
telemetry without the foreign topics, replayed. The outputs (every message on the replay's
own topics, in log-time order, read by mcap's reader), the loops, samples and rejections
must be the same; a damaged chunk holding only a foreign topic's messages is reported, and
no telemetry is lost.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from satphase.replay import OUTPUT_TOPICS, replay_bag
from satphase.simulate import simulate_bag

TELEMETRY = ('/satphase/inertia', '/satphase/internal_momentum')
TRACKER = '/satphase/measured_attitude'
RATE_HZ = 20.0
#: The replay needs the initial state (the rebuilt bags hold no satphase parameters).
PARAMETERS: dict[str, Any] = {'initial_angular_velocity': [0.2, 0.0, 0.4]}

Message = tuple[str, str, str, int, bytes]   # topic, type, definition, log time, data


@pytest.fixture(scope='module')
def source(tmp_path_factory: pytest.TempPathFactory) -> list[Message]:
    """A simulated run's telemetry and tracker (4 Hz), read back by mcap's reader."""
    from mcap.reader import make_reader
    bag = tmp_path_factory.mktemp('source') / 'source.mcap'
    simulate_bag('antenna_axis3', bag, duration=40.0, rate=RATE_HZ, truth=False,
                 overrides={'measured_attitude_rate': 4.0})
    out = []
    with open(bag, 'rb') as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None
            out.append((channel.topic, schema.name, schema.data.decode(), message.log_time,
                        message.data))
    return out


def _foreign(start_ns: int, end_ns: int) -> list[Message]:
    """The foreign topics over [start, end), serialized by rosbags' typestore."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    rng = random.Random(3)

    def header(t: int, frame: str) -> Any:
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9),
            frame_id=frame)

    def vector(x: float, y: float, z: float) -> Any:
        return T['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)

    out: list[Message] = []
    imu = 'sensor_msgs/msg/Imu'
    for t in range(start_ns + 3_000_000, end_ns, 10_000_000):
        msg = T[imu](header=header(t, 'imu'),
                     orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0),
                     orientation_covariance=np.array([rng.random() for _ in range(9)]),
                     angular_velocity=vector(rng.random(), 0.0, 1.0),
                     angular_velocity_covariance=np.zeros(9),
                     linear_acceleration=vector(0.0, 0.0, 9.81),
                     linear_acceleration_covariance=np.zeros(9))
        out.append(('/imu', imu, store.generate_msgdef(imu)[0], t,
                    bytes(store.serialize_cdr(msg, imu))))
    diagnostics = 'diagnostic_msgs/msg/DiagnosticArray'
    for t in range(start_ns + 11_000_000, end_ns, 200_000_000):
        statuses = [T['diagnostic_msgs/msg/DiagnosticStatus'](
            level=0, name=f'part{k}', message='x' * rng.randint(0, 40), hardware_id='',
            values=[T['diagnostic_msgs/msg/KeyValue'](key='k', value=str(rng.random()))
                    for _ in range(rng.randint(0, 3))]) for k in range(rng.randint(1, 3))]
        out.append(('/diagnostics_other', diagnostics, store.generate_msgdef(diagnostics)[0], t,
                    bytes(store.serialize_cdr(T[diagnostics](header=header(t, ''),
                                                             status=statuses), diagnostics))))
    # A telemetry type on a topic satphase does not read.
    inertia = 'geometry_msgs/msg/InertiaStamped'
    for t in range(start_ns + 17_000_000, end_ns, 50_000_000):
        msg = T[inertia](header=header(t, 'body'), inertia=T['geometry_msgs/msg/Inertia'](
            m=1.0, com=vector(0.0, 0.0, 0.0), ixx=1.0, ixy=0.0, ixz=0.0, iyy=9.0, iyz=0.0,
            izz=0.5))
        out.append(('/other/inertia', inertia, store.generate_msgdef(inertia)[0], t,
                    bytes(store.serialize_cdr(msg, inertia))))
    return out


def _compose(source: list[Message], *, tracker: bool, foreign: bool, layout: str
             ) -> list[Message]:
    """The messages of a bag in write order. ``layout``: ``time`` (log-time order),
    ``bursts`` (each foreign topic written in bursts of 40, after the telemetry of their
    time: log times out of order across the file), ``recorder`` (each internal-momentum
    half logged 1.5 periods after its inertia half)."""
    telemetry = [m for m in source if m[0] in TELEMETRY or (tracker and m[0] == TRACKER)]
    if layout == 'recorder':
        delay = int(1.5e9 / RATE_HZ)
        telemetry = sorted(((t, ty, d, log + delay if t == TELEMETRY[1] else log, data)
                            for t, ty, d, log, data in telemetry), key=lambda m: m[3])
    if not foreign:
        return telemetry
    times = [m[3] for m in source]
    extra = _foreign(min(times), max(times))
    if layout != 'bursts':
        return sorted(telemetry + extra, key=lambda m: m[3])
    out: list[Message] = []
    pending: dict[str, list[Message]] = {}
    for message in sorted(telemetry + extra, key=lambda m: m[3]):
        if message[0] in TELEMETRY or message[0] == TRACKER:
            out.append(message)
            continue
        burst = pending.setdefault(message[0], [])
        burst.append(message)
        if len(burst) == 40:
            out += burst
            burst.clear()
    for burst in pending.values():
        out += burst
    return out


def _write_mcap(path: Path, messages: list[Message], *, chunked: bool = True,
                index: bool = True, compression: str = 'zstd', chunk_size: int = 16384
                ) -> Path:
    from mcap.writer import CompressionType, IndexType, Writer
    with open(path, 'wb') as f:
        writer = Writer(f, chunk_size=chunk_size, use_chunking=chunked,
                        compression={'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                                     'none': CompressionType.NONE}[compression],
                        index_types=IndexType.ALL if index else IndexType.NONE)
        writer.start(profile='ros2', library='test')
        channels: dict[str, int] = {}
        sequence: dict[str, int] = {}
        for topic, type_name, definition, _, _ in messages:
            if topic not in channels:
                schema = writer.register_schema(type_name, 'ros2msg', definition.encode())
                channels[topic] = writer.register_channel(topic, 'cdr', schema)
                sequence[topic] = 0
        for topic, _, _, log_time, data in messages:
            sequence[topic] += 1
            writer.add_message(channels[topic], log_time, data, log_time, sequence[topic])
        writer.finish()
    return path


def _write_rosbags(folder: Path, messages: list[Message], storage: str = 'mcap') -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(folder, version=9, storage_plugin=plugin) as writer:
        connections: dict[str, Any] = {}
        for topic, type_name, _, log_time, data in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, type_name, typestore=store)
            writer.write(connections[topic], log_time, data)
    return folder


def _outputs(bag: Path) -> list[tuple[str, int, bytes]]:
    """The replay's own messages in OUT, in log-time order (ties in file order), by mcap's
    reader."""
    from mcap.reader import make_reader
    with open(bag, 'rb') as f:
        return [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(f).iter_messages(log_time_order=True)
                if channel.topic in OUTPUT_TOPICS]


def _replay(bag: Path, tmp: Path, name: str, parameters: dict[str, Any]
            ) -> tuple[list[tuple[str, int, bytes]], dict[str, Any]]:
    out, summary = tmp / f'{name}.out.mcap', tmp / f'{name}.json'
    replay_bag(bag, out, parameters, summary_path=summary)
    document = json.loads(summary.read_text())
    return _outputs(out), document


def _same_replay(mixed: Path, plain: Path, tmp: Path, parameters: dict[str, Any]
                 ) -> dict[str, Any]:
    outputs, summary = _replay(mixed, tmp, 'mixed', parameters)
    reference, expected = _replay(plain, tmp, 'plain', parameters)
    assert len(outputs) == len(reference) and outputs == reference
    for key in ('samples', 'rejections', 'loops', 'warnings', 'measured_attitude'):
        assert summary[key] == expected[key], key
    assert summary['samples'] > 700 and summary['loops']
    assert not summary['damage'] and not expected['damage']
    return summary


def _settings(tracker: bool) -> dict[str, Any]:
    return dict(PARAMETERS) if tracker else {**PARAMETERS, 'use_measured_attitude': False}


WRITERS = [('mcap', True, True, 'zstd'), ('mcap', True, True, 'lz4'),
           ('mcap', True, True, 'none'), ('mcap', True, False, 'zstd'),
           ('mcap', True, False, 'none'), ('mcap', False, True, 'none'),
           ('mcap', False, False, 'none'), ('rosbags', None, None, None)]


def _bags(tmp: Path, source: list[Message], writer: tuple[Any, ...], tracker: bool,
          layout: str) -> tuple[Path, Path]:
    kind, chunked, index, compression = writer
    bags = []
    for name, foreign in (('mixed', True), ('plain', False)):
        messages = _compose(source, tracker=tracker, foreign=foreign, layout=layout)
        if kind == 'mcap':
            bags.append(_write_mcap(tmp / f'{name}.mcap', messages, chunked=chunked,
                                    index=index, compression=compression))
        else:
            bags.append(_write_rosbags(tmp / name, messages))
    return bags[0], bags[1]


@pytest.mark.parametrize('layout', ['time', pytest.param('bursts', marks=pytest.mark.slow),
                                    'recorder'])
@pytest.mark.parametrize('writer', WRITERS[:1], ids=lambda w: '-'.join(str(x) for x in w))
def test_foreign_topics_change_nothing(tmp_path: Path, source: list[Message],
                                       writer: tuple[Any, ...], layout: str) -> None:
    mixed, plain = _bags(tmp_path, source, writer, False, layout)
    _same_replay(mixed, plain, tmp_path, _settings(False))


@pytest.mark.slow
@pytest.mark.parametrize('tracker', [False, True], ids=['no_tracker', 'tracker'])
@pytest.mark.parametrize('layout', ['time', 'bursts', 'recorder'])
@pytest.mark.parametrize('writer', WRITERS, ids=lambda w: '-'.join(str(x) for x in w))
def test_foreign_topics_every_writer(tmp_path: Path, source: list[Message],
                                     writer: tuple[Any, ...], layout: str,
                                     tracker: bool) -> None:
    mixed, plain = _bags(tmp_path, source, writer, tracker, layout)
    summary = _same_replay(mixed, plain, tmp_path, _settings(tracker))
    if tracker:
        assert summary['measured_attitude']['accepted'] > 100


@pytest.mark.slow
def test_tracker_among_foreign_topics(tmp_path: Path, source: list[Message]) -> None:
    """Default parameters (the tracker checked), the tracker and the foreign topics
    interleaved with telemetry a separate recorder logged apart."""
    mixed, plain = _bags(tmp_path, source, WRITERS[0], True, 'recorder')
    summary = _same_replay(mixed, plain, tmp_path, _settings(True))
    assert summary['measured_attitude']['accepted'] > 100


def test_recorder_interleaving_pairs_as_adjacent_halves(
        tmp_path: Path, source: list[Message]) -> None:
    """Two halves of a sample 1.5 periods apart give the states and loops of adjacent ones
    (each output logged at its sample's stamp)."""
    apart = _write_mcap(tmp_path / 'apart.mcap',
                        _compose(source, tracker=False, foreign=False, layout='recorder'))
    adjacent = _write_mcap(tmp_path / 'adjacent.mcap',
                           _compose(source, tracker=False, foreign=False, layout='time'))
    outputs, summary = _replay(apart, tmp_path, 'apart', _settings(False))
    reference, expected = _replay(adjacent, tmp_path, 'adjacent', _settings(False))
    assert sorted(outputs) == sorted(reference)
    assert summary['loops'] == expected['loops'] and summary['samples'] == expected['samples']
    assert summary['rejections'] == expected['rejections'] == {}


@pytest.mark.slow
def test_sqlite_bag_with_foreign_topics(tmp_path: Path, source: list[Message]) -> None:
    messages = _compose(source, tracker=False, foreign=True, layout='time')
    mixed = _write_rosbags(tmp_path / 'mixed', messages, storage='sqlite3')
    plain = _write_rosbags(tmp_path / 'plain', _compose(source, tracker=False, foreign=False,
                                                        layout='time'), storage='sqlite3')
    _same_replay(mixed, plain, tmp_path, _settings(False))


@pytest.mark.parametrize('compression', [pytest.param('none', marks=pytest.mark.slow), 'zstd'])
def test_damaged_foreign_chunk_is_reported_and_loses_no_telemetry(
        tmp_path: Path, source: list[Message], compression: str) -> None:
    """Every /imu message in a chunk of its own (bursts, small chunks); one such chunk
    damaged: the damage is reported, the telemetry's outputs are all there, unchanged."""
    from mcap.reader import make_reader
    start = source[0][3]
    first = [m for m in source if m[3] < start + 15 * 10**9]   # 15 s: one chunk a message
    messages = _compose(first, tracker=False, foreign=True, layout='bursts')
    bag = _write_mcap(tmp_path / 'mixed.mcap', messages, compression=compression,
                      chunk_size=1)
    plain = _write_mcap(tmp_path / 'plain.mcap',
                        _compose(first, tracker=False, foreign=False, layout='bursts'),
                        compression=compression, chunk_size=1)
    with open(bag, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    imu = next(c.id for c in summary.channels.values() if c.topic == '/imu')
    chunks = [c for c in summary.chunk_indexes if set(c.message_index_offsets) == {imu}]
    assert len(chunks) > 100
    damaged = chunks[len(chunks) // 2]
    data = bytearray(bag.read_bytes())
    at = damaged.chunk_start_offset + damaged.chunk_length - 20   # inside its records
    data[at] ^= 0xFF
    bag.write_bytes(bytes(data))
    outputs, result = _replay(bag, tmp_path, 'damaged', _settings(False))
    reference, expected = _replay(plain, tmp_path, 'plain', _settings(False))
    assert result['damage'] and f'chunk at byte {damaged.chunk_start_offset}' in \
        result['damage']
    assert outputs == reference
    assert not expected['damage'] and result['samples'] == expected['samples'] > 250
    assert result['loops'] == expected['loops']


@pytest.mark.parametrize('layout', [pytest.param('time', marks=pytest.mark.slow), 'recorder'])
def test_a_mixed_bag_stays_in_the_bulk_path(tmp_path: Path, source: list[Message],
                                            layout: str, monkeypatch: pytest.MonkeyPatch
                                            ) -> None:
    """The telemetry goes to the pipeline a block a chunk, not half by half (a few halves
    per chunk at most: those left waiting for a partner in the next chunk) nor split by the
    tracker's measurements, and the chunks' records are located from their message indexes;
    the output is the per-message reference's, byte for byte."""
    from satphase.core.pipeline import TelemetryPipeline
    from satphase.io.storage_mcap import McapStorage
    messages = _compose(source, tracker=True, foreign=True, layout=layout)
    bag = _write_mcap(tmp_path / 'mixed.mcap', messages, chunk_size=64 * 1024)
    calls = {'halves': 0, 'blocks': 0, 'indexed': [], 'chunks': 0}
    add_inertia = TelemetryPipeline.add_inertia
    add_momentum = TelemetryPipeline.add_internal_momentum
    feed_block = TelemetryPipeline.feed_block
    walk_indexed = McapStorage._walk_indexed

    def half(original: Any) -> Any:
        def counted(self: Any, *args: Any) -> Any:
            calls['halves'] += 1
            return original(self, *args)
        return counted

    def block(self: Any, *args: Any) -> Any:
        calls['blocks'] += 1
        return feed_block(self, *args)

    def indexed(self: Any, *args: Any) -> Any:
        found = walk_indexed(self, *args)
        calls['indexed'].append(found)
        return found

    monkeypatch.setattr(TelemetryPipeline, 'add_inertia', half(add_inertia))
    monkeypatch.setattr(TelemetryPipeline, 'add_internal_momentum', half(add_momentum))
    monkeypatch.setattr(TelemetryPipeline, 'feed_block', block)
    monkeypatch.setattr(McapStorage, '_walk_indexed', indexed)
    bulk = tmp_path / 'bulk.mcap'
    result = replay_bag(bag, bulk, _settings(True))
    chunks = len(calls['indexed'])
    assert chunks > 5 and all(calls['indexed'])
    assert calls['halves'] <= 2 * chunks
    # One block a chunk: the tracker's measurements are checked where they came, inside it
    # (feed_block's arrivals), and do not split it.
    assert result.measured['accepted'] > chunks
    assert calls['blocks'] == chunks
    monkeypatch.undo()
    reference = tmp_path / 'reference.mcap'
    replay_bag(bag, reference, _settings(True), bulk=False)
    assert bulk.read_bytes() == reference.read_bytes()
