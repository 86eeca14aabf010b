"""Bulk I/O (satphase.io): array codecs, bulk MCAP writing, chunk-wise reading.

Every bulk path is checked against the per-message path it replaces, byte for byte or value
for value (never against stored golden bytes): the state encoder against the message types'
encoders (``encode_quaternion_stamped``, ``encode_vector3_stamped``),
the bulk decoder against the per-message decoders, bulk-written bags against bags written
one message at a time, and the chunk blocks of the reader against its per-message stream.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from satphase.core.types import StateOutput
from satphase.errors import DecodeError
from satphase.io import messages as m
from satphase.io.reader import MessageBlock, open_bag
from satphase.io.writer import BagWriter

# Values that a careless encoder would change: signed zeros, subnormals, the largest
# finite, infinities and NaNs with payloads (bit patterns, not values, are compared).
_EDGE_BITS = [0x8000000000000000, 0x0000000000000001, 0x800FFFFFFFFFFFFF, 0x7FEFFFFFFFFFFFFF,
              0x7FF0000000000000, 0xFFF0000000000000, 0x7FF8000000000001, 0x7FF4000000000000]


def _random_doubles(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Doubles of random bit patterns (every exponent, NaNs included) and the edge values."""
    bits = rng.integers(0, 2**64, size=shape, dtype=np.uint64)
    flat = bits.reshape(-1)
    flat[:len(_EDGE_BITS)] = _EDGE_BITS
    return bits.view(np.float64)


def _frames(count: int) -> list[str]:
    """Frame ids of many lengths (0 to 17 bytes, every 8-byte alignment case) and UTF-8."""
    names = ['', 'b', 'body', 'body_frame', 'inertial_frame_x', 'é', 'frame_ü_17_bytes']
    return [names[i % len(names)] + 'x' * (i % 3) for i in range(count)]


def _encode_state_oracle(state: StateOutput, inertial: str, body: str) -> tuple[bytes, ...]:
    """A state's three messages, one by one (the test's oracle)."""
    return (m.encode_quaternion_stamped(state.stamp_ns, inertial, state.attitude),
            m.encode_vector3_stamped(state.stamp_ns, body, state.body_momentum),
            m.encode_vector3_stamped(state.stamp_ns, body, state.angular_velocity))


@pytest.mark.parametrize('count', [300, 16, 5, 1])   # in bulk, and packed one by one
def test_encode_states_matches_the_message_encoders_byte_for_byte(count: int) -> None:
    rng = np.random.default_rng(20261213 + count)
    stamps = rng.integers(-2**31 * 10**9, 2**31 * 10**9 - 1, size=count)
    edges = [-2**31 * 10**9, 2**31 * 10**9 - 1, 0, -1]   # the int32 sec limits, 0, -1 ns
    stamps[:min(4, count)] = edges[:count]
    values = _random_doubles(rng, (max(count, 8), 10))[:count]
    attitude, momentum, omega = values[:, :4], values[:, 4:7], values[:, 7:]
    frames = _frames(count)
    for body_frames in (frames, 'body'):
        packed = m.encode_states(stamps, attitude, momentum, omega, 'inertial', body_frames)
        for i in range(count):
            state = StateOutput(int(stamps[i]), tuple(attitude[i].tolist()),
                                tuple(momentum[i].tolist()), tuple(omega[i].tolist()))
            frame = body_frames if isinstance(body_frames, str) else body_frames[i]
            expected = _encode_state_oracle(state, 'inertial', frame)
            assert (packed[0][i], packed[1][i], packed[2][i]) == expected, i
        some = m.encode_states(stamps, attitude, momentum, omega, 'inertial', body_frames,
                               (m.TOPIC_ANGULAR_VELOCITY,))
        assert [some[0][i] for i in range(count)] == [packed[2][i] for i in range(count)]


def test_encode_states_refuses_what_the_message_encoders_refuse() -> None:
    for count in (2, 40):
        with pytest.raises(DecodeError, match='int32 sec'):
            m.encode_states([0] * (count - 1) + [2**31 * 10**9], np.zeros((count, 4)),
                            np.zeros((count, 3)), np.zeros((count, 3)), 'inertial', 'body')
    with pytest.raises(ValueError, match='not a state topic'):
        m.encode_states([0], np.zeros((1, 4)), np.zeros((1, 3)), np.zeros((1, 3)), 'i', 'b',
                        ('/chatter',))
    with pytest.raises(DecodeError, match=r'\(M, 4\)'):
        m.encode_states([0], np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), 'i', 'b')
    with pytest.raises(DecodeError, match='frame_id must be a str'):
        m.encode_states([0], np.zeros((1, 4)), np.zeros((1, 3)), np.zeros((1, 3)), 'i',
                        [7])  # type: ignore[list-item]
    empty = m.encode_states([], np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)), 'i', [])
    assert [len(p) for p in empty] == [0, 0, 0]


def test_encode_inertias_stamped_matches_encode_inertia_stamped_byte_for_byte() -> None:
    rng = np.random.default_rng(20261218)
    count = 200
    stamps = rng.integers(-2**31 * 10**9, 2**31 * 10**9 - 1, size=count)
    inertia = _random_doubles(rng, (count, 6))
    for frame, mass, com in (('body', 1.0, (0.0, -0.0, 0.5)), ('', 12.5, (1e-300, 2.0, 3.0)),
                             ('frame_ü_17_bytes', -0.0, (np.inf, np.nan, 0.0))):
        packed = m.encode_inertias_stamped(stamps, frame, mass, com, inertia)
        assert len(packed) == count
        for i in range(count):
            assert packed[i] == m.encode_inertia_stamped(int(stamps[i]), frame, mass, com,
                                                         tuple(inertia[i].tolist())), i
    with pytest.raises(DecodeError, match='inertia 6'):
        m.encode_inertias_stamped([0], 'b', 1.0, (0.0, 0.0, 0.0), np.zeros((1, 5)))
    assert len(m.encode_inertias_stamped([], 'b', 1.0, (0.0, 0.0, 0.0), np.zeros((0, 6)))) == 0


def _pack(messages: list[bytes]) -> tuple[bytes, np.ndarray, np.ndarray]:
    sizes = np.array([len(x) for x in messages], dtype=np.int64)
    ends = np.cumsum(sizes)
    return b''.join(messages), ends - sizes, ends


def _variants(rng: np.random.Generator, count: int) -> list[bytes]:
    """InertiaStamped messages, most of one layout, the others what the bulk path must leave
    to the per-message decoder: other frames and frame lengths, big-endian, truncated, extra
    trailing bytes, nanosec out of range, a frame_id that is not UTF-8, not CDR at all."""
    out = []
    values = _random_doubles(rng, (count, 10))
    for i in range(count):
        stamp = int(rng.integers(-2**40, 2**40))
        v = values[i].tolist()
        data = m.encode_inertia_stamped(stamp, 'body', v[0], v[1:4], v[4:])
        kind = i % 13
        if kind == 1:
            data = m.encode_inertia_stamped(stamp, 'bodz', v[0], v[1:4], v[4:])
        elif kind == 2:
            data = m.encode_inertia_stamped(stamp, 'body_long_frame', v[0], v[1:4], v[4:])
        elif kind == 3:   # big-endian, same fields
            sec, nsec = divmod(stamp, 10**9)
            data = struct.pack('>4siII5s3x10d', b'\x00\x00\x00\x00', sec, nsec, 5, b'body\x00',
                               *v)
        elif kind == 4:
            data = data[:-1]
        elif kind == 5:
            data = data + b'\x07' * 5
        elif kind == 6:
            data = data[:8] + struct.pack('<I', 10**9) + data[12:]
        elif kind == 7:
            data = data[:16] + b'\xff\xfe\x00\x00\x00' + data[21:]
        elif kind == 8:
            data = b'\x01\x02' + data[2:]
        elif kind == 9:
            data = data[:10]
        elif kind == 10:
            data = data[:16] + b'bo\x00y\x00' + data[21:]   # a NUL inside: another frame
        out.append(data)
    return out


def test_decode_stamped_doubles_takes_only_what_it_decodes_exactly() -> None:
    rng = np.random.default_rng(7)
    messages = _variants(rng, 400)
    data, starts, ends = _pack(messages)
    decoded, stamps, frame, values = m.decode_stamped_doubles(data, starts, ends, 10)
    assert frame == 'body'
    assert 0 < decoded.sum() < len(messages)
    for i, message in enumerate(messages):
        if not decoded[i]:
            continue
        stamp, frame_i, mass, com, inertia = m.decode_inertia_stamped(message)
        assert (stamp, frame_i) == (int(stamps[i]), frame)
        expected = np.array([mass, *com, *inertia], dtype=np.float64)
        assert expected.view(np.uint64).tolist() == values[i].view(np.uint64).tolist()
    # Every kind of damage above is left to the per-message decoder, never taken here.
    kinds = {i % 13 for i in np.flatnonzero(decoded)}
    assert kinds == {0, 5, 11, 12}


def test_decode_stamped_doubles_vector3_and_empty() -> None:
    messages = [m.encode_vector3_stamped(i * 10**7, 'body', (i, -0.0, 1e-310))
                for i in range(50)]
    data, starts, ends = _pack(messages)
    decoded, stamps, frame, values = m.decode_stamped_doubles(data, starts, ends, 3)
    assert decoded.all() and frame == 'body'
    assert stamps.tolist() == [i * 10**7 for i in range(50)]
    assert [tuple(row) for row in values.tolist()] == [
        m.decode_vector3_stamped(x)[2] for x in messages]
    none = m.decode_stamped_doubles(b'', np.zeros(0, np.int64), np.zeros(0, np.int64), 3)
    assert not none[0].size


def _write_both(path_a: Path, path_b: Path, messages: list[tuple[int, int, int, int, bytes]],
                chunk_size: int, compression: str) -> None:
    """The same messages (topic index, log time, publish time, sequence or -1, data) written
    one at a time and in bulk (in a few blocks)."""
    topics = [('/a', 'geometry_msgs/msg/Vector3Stamped'),
              ('/b', 'geometry_msgs/msg/QuaternionStamped'),
              ('/c', 'geometry_msgs/msg/InertiaStamped')]
    with BagWriter(path_a, chunk_size=chunk_size, compression=compression,
                   flush_interval_s=None) as one:
        ids = [one.add_topic(t, ty) for t, ty in topics]
        for topic, log, pub, seq, data in messages:
            if seq < 0:
                one.write(topics[topic][0], log, data, pub)
            else:
                one.write_raw(ids[topic], log, pub, seq, data)
    with BagWriter(path_b, chunk_size=chunk_size, compression=compression,
                   flush_interval_s=None) as bulk:
        ids = [bulk.add_topic(t, ty) for t, ty in topics]
        # (parts of 1, 3 and 4 messages: add_messages of a few, each by add_message)
        cuts = [0, 1, 3, 6, 10, len(messages) // 2, len(messages) - 5, len(messages)]
        for lo, hi in zip(cuts, cuts[1:]):
            part = messages[lo:hi]
            if hi - lo == 2:   # the per-message calls and the bulk one may be mixed
                for topic, log, pub, seq, data in part:
                    if seq < 0:
                        bulk.write(topics[topic][0], log, data, pub)
                    else:
                        bulk.write_raw(ids[topic], log, pub, seq, data)
                continue
            data = b''.join(p[4] for p in part)
            sizes = np.array([len(p[4]) for p in part], dtype=np.int64)
            ends = np.cumsum(sizes)
            bulk.write_messages(np.array([ids[p[0]] for p in part]),
                                np.array([p[1] for p in part], dtype=np.uint64),
                                np.array([p[2] for p in part], dtype=np.uint64),
                                np.array([p[3] for p in part], dtype=np.int64),
                                data, ends - sizes, ends)


@pytest.mark.parametrize('chunk_size,compression', [(1, 'none'), (700, 'zstd'),
                                                    (4096, 'lz4'), (1 << 20, 'zstd')])
def test_bulk_writer_gives_the_same_bytes(tmp_path: Path, chunk_size: int,
                                          compression: str) -> None:
    rng = np.random.default_rng(chunk_size)
    messages = []
    for i in range(600):
        topic = int(rng.integers(0, 3))
        log = int(rng.integers(0, 2**63)) if i % 50 == 7 else 10**18 + i * 10**7
        seq = int(rng.integers(0, 2**32)) if i % 2 else -1
        data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8))
        messages.append((topic, log, log - int(rng.integers(0, 1000)), seq, data))
    a, b = tmp_path / 'one.mcap', tmp_path / 'bulk.mcap'
    _write_both(a, b, messages, chunk_size, compression)
    assert a.read_bytes() == b.read_bytes()
    read = [(msg.topic, msg.log_time_ns, msg.data) for msg in open_bag(b).messages()]
    assert sorted(read, key=lambda x: x[1]) == read and len(read) == len(messages)


@pytest.mark.parametrize('chunk_size', [1, 500, 1 << 20])
def test_bulk_writer_records_already_in_the_data(tmp_path: Path, chunk_size: int) -> None:
    """Payloads laid out as Message records (each right after a head, the copies of an input
    chunk), some heads matching the record written and some not (another channel, sequence,
    time or length byte): the bytes of one add_message call per message."""
    from mcap.writer import CompressionType, Writer
    rng = np.random.default_rng(5)
    source = tmp_path / 'source.mcap'
    with open(source, 'wb') as f:
        writer = Writer(f, chunk_size=1 << 22, compression=CompressionType.NONE)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema('geometry_msgs/msg/Vector3Stamped', 'ros2msg', b'')
        channels = [writer.register_channel(t, 'cdr', schema) for t in ('/a', '/b', '/c')]
        for i in range(400):
            writer.add_message(channels[i % 3], 10**18 + i, bytes(rng.integers(
                0, 256, size=int(rng.integers(0, 90)), dtype=np.uint8)), 10**18 + i, i)
        writer.finish()
    block = next(p for p in open_bag(source).raw_parts() if isinstance(p, MessageBlock)).block
    rows = np.arange(len(block))
    changed = rng.random(len(rows)) < 0.3     # written with a head unlike the input's
    channel_ids = block.channel_ids.astype(np.int64).copy()
    sequences = block.sequences.astype(np.int64).copy()
    logs = block.log_times.copy()
    channel_ids[changed & (rows % 3 == 0)] = 3 - channel_ids[changed & (rows % 3 == 0)] % 3
    sequences[changed & (rows % 3 == 1)] += 1
    logs[changed & (rows % 3 == 2)] += 1
    keep = rows[rng.random(len(rows)) < 0.9]   # some records left out: runs broken
    messages = [(int(channel_ids[k]) - 1, int(logs[k]), int(block.publish_times[k]),
                 int(sequences[k]), bytes(block.data[block.starts[k]:block.ends[k]]))
                for k in keep]
    a, b = tmp_path / 'one.mcap', tmp_path / 'bulk.mcap'
    _write_both(a, b, messages, chunk_size, 'none')
    with BagWriter(tmp_path / 'direct.mcap', chunk_size=chunk_size, compression='none',
                   flush_interval_s=None) as bulk:
        for t, ty in (('/a', 'geometry_msgs/msg/Vector3Stamped'),
                      ('/b', 'geometry_msgs/msg/QuaternionStamped'),
                      ('/c', 'geometry_msgs/msg/InertiaStamped')):   # as _write_both's
            bulk.add_topic(t, ty)
        bulk.write_messages(channel_ids[keep], logs[keep], block.publish_times[keep],
                            sequences[keep], block.data, block.starts[keep], block.ends[keep])
    assert a.read_bytes() == b.read_bytes() == (tmp_path / 'direct.mcap').read_bytes()


def test_bulk_writer_refuses_bad_messages_with_one_error(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'x.mcap', flush_interval_s=None) as writer:
        cid = writer.add_topic('/a', 'geometry_msgs/msg/Vector3Stamped')
        with pytest.raises(Exception, match='log time out of range') as info:
            writer.write_messages(np.array([cid]), np.array([-1]), np.array([0]),
                                  np.array([0]), b'x', np.array([0]), np.array([1]))
        assert type(info.value).__name__ == 'BagError'
        with pytest.raises(Exception, match='outside the data'):
            writer.write_messages(np.array([cid]), np.array([1]), np.array([0]),
                                  np.array([0]), b'x', np.array([0]), np.array([2]))
        with pytest.raises(Exception, match='not added'):
            writer.write_messages(np.array([99]), np.array([1]), np.array([0]),
                                  np.array([-1]), b'x', np.array([0]), np.array([1]))
        assert writer.messages_written == 0


# --------------------------------------------------------------------------- the chunk walk

_HEAD = struct.Struct('<BQ')


def _record(opcode: int, body: bytes) -> bytes:
    return _HEAD.pack(opcode, len(body)) + body


def _message(cid: int, seq: int, log: int, data: bytes) -> bytes:
    return _record(5, struct.pack('<HIQQ', cid, seq, log, log + 1) + data)


def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack('<I', len(raw)) + raw


def _mcap_with_chunk(records: bytes) -> bytes:
    """A minimal unindexed MCAP file: header, schema, channels 1 and 2, one uncompressed
    chunk of ``records`` (no CRCs), DataEnd, a footer without summary."""
    out = b'\x89MCAP0\r\n' + _record(1, _string('ros2') + _string('test'))
    out += _record(3, struct.pack('<H', 1) + _string('x/msg/X') + _string('ros2msg')
                   + struct.pack('<I', 0))
    for cid in (1, 2):
        out += _record(4, struct.pack('<HH', cid, 1) + _string(f'/t{cid}') + _string('cdr')
                       + struct.pack('<I', 0))
    chunk = struct.pack('<QQQI', 0, 0, len(records), 0) + _string('') + \
        struct.pack('<Q', len(records)) + records
    out += _record(6, chunk) + _record(0x0F, struct.pack('<I', 0))
    return out + _record(2, struct.pack('<QQI', 0, 0, 0)) + b'\x89MCAP0\r\n'


def _reference_walk(records: bytes) -> tuple[list[tuple[int, int, int, int, bytes]], bool]:
    """The spec's per-record reading of a chunk: its messages and whether it ended clean."""
    out, pos = [], 0
    while pos < len(records):
        if len(records) - pos < 9:
            return out, False
        opcode, length = _HEAD.unpack_from(records, pos)
        end = pos + 9 + length
        if end > len(records) or (opcode < 0x10 and opcode not in (3, 4, 5)) or (
                opcode == 5 and length < 22):
            return out, False
        if opcode == 5:
            cid, seq, log, pub = struct.unpack_from('<HIQQ', records, pos + 9)
            out.append((log, pub, seq, cid, records[pos + 31:end]))
        pos = end
    return out, True


def _regular(count: int, start: int = 0) -> list[bytes]:
    """Records of two channels alternating, of two sizes: a run the walk guesses."""
    return [_message(1 + i % 2, i, 1000 + i, bytes([i % 256]) * (40 if i % 2 else 64))
            for i in range(start, start + count)]


@pytest.mark.parametrize('case', ['clean', 'odd_size', 'window_edge', 'unknown_opcode',
                                  'channel_inside', 'past_end', 'opcode_zero', 'short_message',
                                  'tail_bytes'])
def test_chunk_walk_matches_the_per_record_reading(tmp_path: Path, case: str) -> None:
    parts = _regular(300)
    if case == 'odd_size':          # a message of another size breaks the run: read on
        parts[150] = _message(1, 150, 1150, b'z' * 7)
    elif case == 'window_edge':     # the first record of the second window checked
        parts[128] = _message(1, 128, 1128, b'z' * 9)
    elif case == 'unknown_opcode':  # skipped, as the spec says
        parts.insert(151, _record(0x80, b'vendor data'))
    elif case == 'channel_inside':
        parts.insert(10, _record(4, struct.pack('<HH', 2, 1) + _string('/t2') + _string('cdr')
                                 + struct.pack('<I', 0)))
    elif case == 'past_end':        # a length running past the chunk: corrupt, keep before
        parts[200] = parts[200][:1] + struct.pack('<Q', 10**6) + parts[200][9:]
    elif case == 'opcode_zero':
        parts[123] = b'\x00' + parts[123][1:]
    elif case == 'short_message':
        parts[77] = _record(5, b'\x01' * 10)
    elif case == 'tail_bytes':
        parts.append(b'\x05\x01')
    records = b''.join(parts)
    path = tmp_path / f'{case}.mcap'
    path.write_bytes(_mcap_with_chunk(records))
    expected, clean = _reference_walk(records)
    reader = open_bag(path)
    got = [(log, pub, seq, ['', '/t1', '/t2'].index(info.topic), data)
           for info, log, pub, seq, data in reader.raw_messages()]
    assert got == sorted(expected, key=lambda m: m[0])
    damage = reader.damage or ''
    if clean:
        assert 'corrupt' not in damage
    else:
        assert 'is corrupt inside' in damage and f'kept the {len(expected)} messages' in damage


def test_message_index_records_are_mcap_pythons() -> None:
    """The MessageIndex records the writer packs with numpy (per-message entries, bulk
    entries, both mixed) are the bytes of mcap-python's own ``MessageIndex.write``."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import MessageIndex

    from satphase.io._mcap_writer import _INDEX_ENTRY, _message_index

    rng = np.random.default_rng(11)
    entries = [(int(t), int(o)) for t, o in rng.integers(0, 2**63, size=(40, 2))]
    entries[0] = (2**64 - 1, 0)
    bulk = np.array(entries[10:30], dtype=_INDEX_ENTRY)
    for records, packed in ((entries, entries), ([], []),
                            (entries[:10] + [bulk] + entries[30:], entries)):
        builder = RecordBuilder()
        MessageIndex(channel_id=7, records=packed).write(builder)
        assert _message_index(7, records) == builder.end()


def test_record_heads_are_those_written(tmp_path: Path) -> None:
    """BagWriter.record_heads: the Message record heads write_messages then writes for the
    next messages of a channel (automatic sequence numbers, after ``skip`` of them), byte
    for byte (the replay lays them before its state payloads: one slice a state)."""
    path = tmp_path / 'heads.mcap'
    payloads = [bytes([k]) * 7 for k in range(7)]
    times = np.array([10**18 + 10**6 * k for k in range(7)], dtype=np.int64)
    with BagWriter(path, compression='none', flush_interval_s=None) as writer:
        cid = writer.add_topic('/a', 'geometry_msgs/msg/Vector3Stamped')
        writer.write('/a', 5, b'first')          # (sequence 0)
        heads = writer.record_heads(cid, 7, times[2:], skip=2)
        ends = np.cumsum([len(p) for p in payloads])
        writer.write_messages(np.full(7, cid), times, times, np.full(7, -1), b''.join(payloads),
                              ends - 7, ends)
    written = path.read_bytes()
    assert heads.shape == (5, 31)
    for k in range(5):
        assert heads[k].tobytes() + payloads[k + 2] in written
    assert struct.unpack('<BQHIQQ', heads[0].tobytes()) == (5, 29, cid, 3, times[2], times[2])
