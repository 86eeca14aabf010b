"""MCAP writing/reading, damage tolerance and recovery (satphase.io.writer, .reader, .recover).

Every bag written here is also read back by independent readers (rosbags, mcap-ros2-support,
mcap's own reader), not only by satphase's.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from satphase.errors import BagError
from satphase.io import messages as M
from satphase.io.metadata import bag_parameters, parameters_metadata
from satphase.io.reader import open_bag
from satphase.io.recover import recover_bag
from satphase.io.writer import BagWriter, RotatingBagWriter

T0 = 1_767_225_600 * 10**9
DT = 50_000_000   # 20 Hz


def write_telemetry(path: Path, n: int, *, chunk_size: int = 1024 * 1024,
                    compression: str = 'zstd', params: dict | None = None) -> list[tuple]:
    """A telemetry bag of n samples; returns [(topic, log_time, data)] in write order."""
    written = []
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        w.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        w.add_topic(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED)
        if params is not None:
            w.add_metadata('satphase.parameters', parameters_metadata(params))
        for k in range(n):
            stamp = T0 + k * DT
            a = M.encode_inertia_stamped(stamp, 'body', 10.0, (0, 0, 0),
                                         (1.0 + k * 1e-3, 0, 0, 2.0, 0, 2.5))
            b = M.encode_vector3_stamped(stamp, 'body', (0.0, 0.0, k * 1e-3))
            w.write(M.TOPIC_INERTIA, stamp, a)
            w.write(M.TOPIC_INTERNAL_MOMENTUM, stamp, b)
            written += [(M.TOPIC_INERTIA, stamp, a), (M.TOPIC_INTERNAL_MOMENTUM, stamp, b)]
    return written


def read_rosbags(path: Path) -> list[tuple[str, int, object]]:
    """(topic, log time, deserialized message) with rosbags; types from the bag's schemas."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = []
    with AnyReader([path], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        for conn, stamp, raw in reader.messages():
            out.append((conn.topic, stamp, reader.deserialize(raw, conn.msgtype)))
    return out


def read_mcap_ros2(path: Path) -> list[tuple[str, int, object]]:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    return [(m.channel.topic, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(str(path))]


def check_ros2_profile(path: Path) -> None:
    """Profile ros2, ros2msg schemas, cdr messages, and a summary indexing every chunk."""
    from mcap.reader import make_reader

    with open(path, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert bool(summary.chunk_indexes) == (summary.statistics.message_count > 0)
        assert {s.encoding for s in summary.schemas.values()} <= {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} <= {'cdr'}


# --------------------------------------------------------------------------- writing


def test_roundtrip_and_independent_readers(tmp_path: Path) -> None:
    path = tmp_path / 'tel.mcap'
    written = write_telemetry(path, 300, chunk_size=4096,
                              params={'initial_attitude': [0, 0, 0, 1]})
    check_ros2_profile(path)
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    reader = open_bag(path)
    assert reader.topics == {M.TOPIC_INERTIA: M.TYPE_INERTIA_STAMPED,
                             M.TOPIC_INTERNAL_MOMENTUM: M.TYPE_VECTOR3_STAMPED}
    assert reader.message_counts == {M.TOPIC_INERTIA: 300, M.TOPIC_INTERNAL_MOMENTUM: 300}
    got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    assert got == written
    assert reader.damage is None and reader.messages_read == 600
    assert bag_parameters(reader) == {'initial_attitude': [0, 0, 0, 1]}
    seqs = [m.sequence for m in reader.messages([M.TOPIC_INERTIA])]
    assert seqs == list(range(300))

    for name, msgs in (('rosbags', read_rosbags(path)), ('mcap_ros2', read_mcap_ros2(path))):
        assert len(msgs) == 600, name
        topic, stamp, msg = msgs[2]
        assert topic == M.TOPIC_INERTIA and stamp == T0 + DT, name
        assert msg.header.stamp.sec == T0 // 10**9 and msg.header.stamp.nanosec == DT, name
        assert msg.header.frame_id == 'body' and msg.inertia.ixx == 1.001, name
        assert msg.inertia.m == 10.0, name
        assert msgs[3][2].vector.z == 1e-3, name


def test_all_satphase_types_read_by_independent_readers(tmp_path: Path) -> None:
    path = tmp_path / 'all.mcap'
    with BagWriter(path) as w:
        for topic, type_name in M.TOPIC_TYPES.items():
            w.add_topic(topic, type_name)
        w.write(M.TOPIC_ATTITUDE, 5,
                M.encode_quaternion_stamped(5, 'inertial', (0.0, 0.6, 0.0, 0.8)))
        w.write(M.TOPIC_LOOP_PHASE, 6, M.encode_diagnostic_array(
            6, '', [(1, 'satphase/loop_phase', 'm', '', [('theta_m', '0.5')])]))
        w.write(M.TOPIC_BODY_MOMENTUM, 7, M.encode_vector3_stamped(7, 'body', (1.0, 2.0, 3.0)))
    for msgs in (read_rosbags(path), read_mcap_ros2(path)):
        assert [m[0] for m in msgs] == [M.TOPIC_ATTITUDE, M.TOPIC_LOOP_PHASE,
                                        M.TOPIC_BODY_MOMENTUM]
        q = msgs[0][2].quaternion
        assert (q.x, q.y, q.z, q.w) == (0.0, 0.6, 0.0, 0.8)
        status = msgs[1][2].status[0]
        assert status.values[0].key == 'theta_m' and status.values[0].value == '0.5'
        assert status.level in (1, b'\x01')


def test_refuses_overwrite(tmp_path: Path) -> None:
    path = tmp_path / 'x.mcap'
    path.write_bytes(b'keep me')
    with pytest.raises(BagError, match='exists'):
        BagWriter(path)
    assert path.read_bytes() == b'keep me'
    with BagWriter(path, overwrite=True) as w:
        w.add_topic('/a', M.TYPE_VECTOR3_STAMPED)
    assert open_bag(path).topics == {'/a': M.TYPE_VECTOR3_STAMPED}


def test_writer_errors(tmp_path: Path) -> None:
    with pytest.raises(BagError, match='cannot create'):
        BagWriter(tmp_path / 'missing_dir' / 'x.mcap')
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'y.mcap', compression='bz2')
    with BagWriter(tmp_path / 'z.mcap') as w:
        with pytest.raises(BagError, match='definition'):
            w.add_topic('/u', 'pkg/msg/Unknown')
        w.add_topic('/u', 'pkg/msg/Unknown', 'int32 a\n')
        with pytest.raises(BagError, match='not added'):
            w.write('/nope', 0, b'')
        with pytest.raises(BagError, match='already added'):
            w.add_topic('/u', 'pkg/msg/Other', 'int32 b\n')
    with pytest.raises(BagError, match='closed'):
        w.write('/u', 0, b'\x00\x01\x00\x00\x01\x00\x00\x00')
    assert open_bag(tmp_path / 'z.mcap').topics == {'/u': 'pkg/msg/Unknown'}


def test_log_time_order_across_chunks(tmp_path: Path) -> None:
    """Messages written out of log-time order come back sorted, ties in file order."""
    import random
    rng = random.Random(3)
    path = tmp_path / 'shuffled.mcap'
    records = []
    with BagWriter(path, chunk_size=512, compression='none') as w:
        w.add_topic('/a', M.TYPE_VECTOR3_STAMPED)
        w.add_topic('/b', M.TYPE_VECTOR3_STAMPED)
        for k in range(400):
            t = rng.randrange(100) * 1000
            topic = '/a' if k % 3 else '/b'
            data = M.encode_vector3_stamped(t, 'body', (float(k), 0.0, 0.0))
            w.write(topic, t, data)
            records.append((t, k, topic, data))
    expected = [(topic, t, data) for t, k, topic, data in sorted(records)]
    got = [(m.topic, m.log_time_ns, m.data) for m in open_bag(path).messages()]
    assert got == expected
    only_b = [(m.topic, m.log_time_ns, m.data) for m in open_bag(path).messages(['/b'])]
    assert only_b == [e for e in expected if e[0] == '/b']


def test_rotating_writer(tmp_path: Path) -> None:
    with RotatingBagWriter(tmp_path / 'run.mcap', max_duration_s=1.0) as w:
        w.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
        w.add_metadata('m', {'k': 'v'})
        for k in range(50):
            t = T0 + k * 100_000_000
            w.write('/v', t, M.encode_vector3_stamped(t, 'body', (k, 0, 0)))
    assert [p.name for p in w.paths] == [f'run_{i}.mcap' for i in range(5)]
    total = 0
    for p in w.paths:
        reader = open_bag(p)
        assert reader.metadata == {'m': {'k': 'v'}} and reader.damage is None
        total += len(list(reader.messages()))
        assert len(read_mcap_ros2(p)) == 10
    assert total == 50


# --------------------------------------------------------------------------- rosbag2 folders


def _rosbags_writer_bag(tmp_path: Path, plugin_name: str) -> tuple[Path, list[tuple]]:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    folder = tmp_path / f'bag_{plugin_name}'
    expected = []
    with Writer(folder, version=9, storage_plugin=getattr(StoragePlugin, plugin_name)) as w:
        ci = w.add_connection(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED, typestore=store)
        cv = w.add_connection(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED, typestore=store)
        for k in range(20):
            stamp = T0 + k * DT
            a = M.encode_inertia_stamped(stamp, 'body', 1.0, (0, 0, 0), (1, 0, 0, 2, 0, 3))
            b = M.encode_vector3_stamped(stamp, 'body', (0, 0, k))
            w.write(ci, stamp, a)
            w.write(cv, stamp, b)
            expected += [(M.TOPIC_INERTIA, stamp, a), (M.TOPIC_INTERNAL_MOMENTUM, stamp, b)]
    return folder, expected


@pytest.mark.parametrize('plugin', ['MCAP', 'SQLITE3'])
def test_reads_rosbag2_folders(tmp_path: Path, plugin: str) -> None:
    folder, expected = _rosbags_writer_bag(tmp_path, plugin)
    reader = open_bag(folder)
    assert reader.topics == {M.TOPIC_INERTIA: M.TYPE_INERTIA_STAMPED,
                             M.TOPIC_INTERNAL_MOMENTUM: M.TYPE_VECTOR3_STAMPED}
    got = [(m.topic, m.log_time_ns, bytes(m.data)) for m in reader.messages()]
    assert got == expected
    assert reader.damage is None
    storage = next(folder.glob('*.mcap' if plugin == 'MCAP' else '*.db3'))
    assert [(m.topic, m.log_time_ns) for m in open_bag(storage).messages()] == \
        [(t, s) for t, s, _ in expected]


# --------------------------------------------------------------------------- damage


@pytest.fixture(scope='module')
def chunked_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple]]:
    path = tmp_path_factory.mktemp('damage') / 'chunked.mcap'
    return path, write_telemetry(path, 400, chunk_size=2048)


def test_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / 'text.mcap').write_text('hello, not an mcap file')
    with pytest.raises(BagError, match='not an MCAP'):
        open_bag(tmp_path / 'text.mcap')
    with pytest.raises(BagError, match='does not exist'):
        open_bag(tmp_path / 'nothing.mcap')


@pytest.mark.parametrize('fraction', [0.0, 0.001, 0.01, 0.13, 0.5, 0.77, 0.97, 0.9999])
def test_truncated_bag_reads_prefix_and_recovers(tmp_path: Path, chunked_bag, fraction: float
                                                 ) -> None:
    source, written = chunked_bag
    data = source.read_bytes()
    cut = int(len(data) * fraction)
    damaged = tmp_path / 'damaged.mcap'
    damaged.write_bytes(data[:cut])
    reader = open_bag(damaged)
    got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    assert got == written[:len(got)]
    assert reader.damage is not None and 'truncated' in reader.damage
    assert reader.messages_read == len(got)
    if fraction >= 0.5:
        assert len(got) >= len(written) * fraction - 200   # at most about a chunk lost
    if fraction < 0.01:
        return
    fixed = tmp_path / 'fixed.mcap'
    report = recover_bag(damaged, fixed)
    assert report.messages_saved == len(got) and report.damage == reader.damage
    check_ros2_profile(fixed)
    clean = open_bag(fixed)
    assert [(m.topic, m.log_time_ns, m.data) for m in clean.messages()] == got
    assert clean.damage is None
    assert len(read_rosbags(fixed)) == len(got)
    assert len(read_mcap_ros2(fixed)) == len(got)


@pytest.mark.slow
def test_truncation_sweep(tmp_path: Path, chunked_bag) -> None:
    """Every cut yields a prefix, growing with the cut, and never raises."""
    source, written = chunked_bag
    data = source.read_bytes()
    damaged = tmp_path / 'd.mcap'
    previous = 0
    for cut in range(8, len(data), max(1, len(data) // 97)):
        damaged.write_bytes(data[:cut])
        reader = open_bag(damaged)
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert got == written[:len(got)]
        assert len(got) >= previous
        assert reader.damage
        previous = len(got)
    assert previous > 0.9 * len(written)


def test_crc_mismatch_skips_chunk(tmp_path: Path) -> None:
    path = tmp_path / 'plain.mcap'
    written = write_telemetry(path, 200, chunk_size=2048, compression='none')
    data = bytearray(path.read_bytes())
    # Corrupt the payload of a message in the middle (inside a chunk's records).
    needle = M.encode_vector3_stamped(T0 + 100 * DT, 'body', (0.0, 0.0, 100 * 1e-3))
    at = bytes(data).index(needle)
    data[at + len(needle) - 1] ^= 0x55
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(bytes(data))
    reader = open_bag(bad)
    got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
    assert reader.damage is not None and 'CRC' in reader.damage
    assert 0 < len(got) < len(written)
    assert all(item in written for item in got)
    assert got[0] == written[0] and got[-1] == written[-1]   # chunks after it still read
    report = recover_bag(bad, tmp_path / 'ok.mcap')
    assert report.messages_saved == len(got)
    assert len(read_mcap_ros2(tmp_path / 'ok.mcap')) == len(got)


def test_recover_refuses_overwrite(tmp_path: Path, chunked_bag) -> None:
    source, _ = chunked_bag
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'x')
    with pytest.raises(BagError, match='exists'):
        recover_bag(source, out)
    with pytest.raises(BagError, match='input'):
        recover_bag(source, source, overwrite=True)
    assert recover_bag(source, out, overwrite=True).damage is None


# --------------------------------------------------------------------------- crash safety


@pytest.mark.slow
def test_kill_minus_nine_loses_at_most_about_a_second(tmp_path: Path) -> None:
    path = tmp_path / 'crash.mcap'
    script = textwrap.dedent(f'''
        import sys, time
        from satphase.io import messages as M
        from satphase.io.writer import BagWriter
        w = BagWriter({str(path)!r}, flush_interval_s=0.5)
        w.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
        k = 0
        while True:
            w.write('/v', k, M.encode_vector3_stamped(k, 'body', (k, 0.0, 0.0)))
            k += 1
            if k % 20 == 0:
                print(k, flush=True)
            time.sleep(0.002)
    ''')
    proc = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        written = 0
        assert proc.stdout is not None
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            written = int(line)
            if written >= 1000:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert written >= 1000, 'writer subprocess did not make progress'
    reader = open_bag(path)
    got = list(reader.messages())
    assert reader.damage is not None
    rate = written / 2.5  # messages per second, pessimistic (>= 2 ms per message)
    assert len(got) >= written - rate * 1.0 - 20
    assert [M.decode_vector3_stamped(m.data)[0] for m in got] == list(range(len(got)))
    report = recover_bag(path, tmp_path / 'crash_fixed.mcap')
    assert report.messages_saved == len(got)
