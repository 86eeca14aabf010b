"""Hostile and damaged MCAP input (issue 7): CRCs, summary cross-checks, resource limits.

Each test builds the hostile file in tmp_path from a clean satphase bag by the fuzz
campaign's recipe and checks the damage report (reader, replay, ``satphase info``), that the
input is unchanged, and that no partial output is left where it applies.
"""

from __future__ import annotations

import struct
import time
import tracemalloc
import zlib
from pathlib import Path

import pytest

from satphase.cli import main
from satphase.io import messages as M
from satphase.io.limits import ReadLimits
from satphase.io.reader import open_bag
from satphase.io.storage_mcap import McapStorage
from satphase.io.writer import BagWriter
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

_FOOTER = struct.Struct('<BQQQI')
_OP_CHANNEL, _OP_CHUNK, _OP_STATISTICS, _OP_DATA_END = 0x04, 0x06, 0x0B, 0x0F


# --------------------------------------------------------------------------- file surgery


def records(data: bytes, start: int = 8, end: int | None = None) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the records from ``start`` (the data section: up to and
    including DataEnd)."""
    out = []
    pos = start
    end = len(data) if end is None else end
    while pos + 9 <= end:
        opcode, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, opcode, length))
        pos += 9 + length
        if opcode == _OP_DATA_END:
            break
    return out


def footer(data: bytes) -> tuple[int, int, int]:
    """(summary_start, summary_offset_start, summary_crc)."""
    _op, _len, start, offsets, crc = _FOOTER.unpack_from(data, len(data) - 8 - _FOOTER.size)
    return start, offsets, crc


def summary_records(data: bytes) -> list[tuple[int, int, int]]:
    start, offsets, _crc = footer(data)
    return records(data, start, offsets or len(data) - 8 - _FOOTER.size)


def chunks(data: bytes) -> list[tuple[int, int]]:
    """(offset, record size) of the data section's chunks."""
    return [(pos, 9 + length) for pos, op, length in records(data) if op == _OP_CHUNK]


def splice(data: bytes, at: int, remove: int, insert: bytes = b'') -> bytes:
    """Edit the data section; the footer's summary offsets follow the edit (the CRCs and the
    summary's own offsets are left as they were)."""
    start, offsets, _crc = footer(data)
    delta = len(insert) - remove
    out = bytearray(data[:at] + insert + data[at + remove:])
    struct.pack_into('<QQ', out, len(out) - 8 - _FOOTER.size + 9, start + delta,
                     offsets + delta if offsets else 0)
    return bytes(out)


def strip_crcs(data: bytes) -> bytes:
    """The file as a writer computing no CRC would have written it (every CRC 0)."""
    out = bytearray(data)
    for pos, opcode, _length in records(data):
        if opcode == _OP_CHUNK:
            out[pos + 9 + 24:pos + 9 + 28] = bytes(4)
        elif opcode == _OP_DATA_END:
            out[pos + 9:pos + 13] = bytes(4)
    out[len(out) - 12:len(out) - 8] = bytes(4)
    return bytes(out)


def unindexed(data: bytes) -> bytes:
    """The data section with a footer declaring no summary (a valid unindexed file)."""
    data_end = [(pos, length) for pos, op, length in records(data) if op == _OP_DATA_END][0]
    cut = data_end[0] + 9 + data_end[1]
    return data[:cut] + _FOOTER.pack(0x02, 20, 0, 0, 0) + data[:8]


def chunk_record(compression: str, payload: bytes, declared: int, crc: int = 0) -> bytes:
    body = (struct.pack('<QQQI', 0, 0, declared, crc)
            + struct.pack('<I', len(compression)) + compression.encode()
            + struct.pack('<Q', len(payload)) + payload)
    return struct.pack('<BQ', _OP_CHUNK, len(body)) + body


def info_output(path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(['info', str(path)]) == 0
    return capsys.readouterr().out


# --------------------------------------------------------------------------- bags


@pytest.fixture(scope='module')
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A rotor simulation (3603 messages) re-chunked small by a replay (4 KiB chunks)."""
    folder = tmp_path_factory.mktemp('hostile')
    simulate_bag('rotor', folder / 'sim1.mcap', duration=60.0, rate=20.0)
    replay_bag(folder / 'sim1.mcap', folder / 'sim.mcap', chunk_size=4096)
    return folder / 'sim.mcap'


def small_bag(path: Path, stamps: list[int], chunk_size: int = 512) -> list[int]:
    with BagWriter(path, chunk_size=chunk_size) as w:
        w.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
        for k, stamp in enumerate(stamps):
            w.write('/v', stamp, M.encode_vector3_stamped(stamp, 'body', (k, 0.0, 0.0)))
    return stamps


def read_all(reader) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]


def hostile(tmp_path: Path, name: str, data: bytes) -> tuple[Path, bytes]:
    path = tmp_path / name
    path.write_bytes(data)
    return path, data


# --------------------------------------------------------------------------- clean


def test_clean_bag_all_crcs_checked(sim_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reader = open_bag(sim_bag)
    n = len(read_all(reader))
    assert reader.damage is None and n == sum(reader.message_counts.values())
    out = info_output(sim_bag, capsys)
    assert 'CRCs: chunks (' in out and 'data section, summary checked' in out
    assert 'damage:   none' in out


def test_crcs_absent_is_read_and_said(tmp_path: Path, sim_bag: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = hostile(tmp_path, 'nocrc.mcap', strip_crcs(sim_bag.read_bytes()))
    reader = open_bag(path)
    assert read_all(reader) == read_all(open_bag(sim_bag)) and reader.damage is None
    out = info_output(path, capsys)
    assert 'CRCs: none' in out and 'damage:   none' in out


# --------------------------------------------------------------------------- silent wrong results


def _flip_summary_topic(data: bytes) -> bytes:
    at = data.rindex(M.TOPIC_INTERNAL_MOMENTUM.encode())   # the summary's copy (the last one)
    assert at > footer(data)[0]
    out = bytearray(data)
    out[at + len('/satphase/internal_m') - 1] = ord('n')
    return bytes(out)


def test_summary_topic_flip_fails_the_summary_crc(
        tmp_path: Path, sim_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, data = hostile(tmp_path, 'topic.mcap', _flip_summary_topic(sim_bag.read_bytes()))
    reader = open_bag(path)
    assert 'summary CRC mismatch' in (reader.damage or '')
    # The summary is not trusted: the channels come from the data section, right.
    assert M.TOPIC_INTERNAL_MOMENTUM in reader.topics
    assert '/satphase/internal_nomentum' not in reader.topics
    assert read_all(reader) == read_all(open_bag(sim_bag))
    result = replay_bag(path, tmp_path / 'out.mcap')
    assert result.damage and 'summary CRC mismatch' in result.damage
    assert 'summary CRC mismatch' in info_output(path, capsys)
    assert path.read_bytes() == data


def test_summary_topic_flip_without_crcs_is_a_redefinition(
        tmp_path: Path, sim_bag: Path) -> None:
    data = _flip_summary_topic(strip_crcs(sim_bag.read_bytes()))
    path, _ = hostile(tmp_path, 'topic0.mcap', data)
    reader = open_bag(path)
    read_all(reader)
    assert 'defined twice' in (reader.damage or '')
    assert "'/satphase/internal_nomentum', then '/satphase/internal_momentum'" in reader.damage
    result = replay_bag(path, tmp_path / 'out.mcap')
    assert result.damage and 'defined twice' in result.damage


def _statistics_at(data: bytes) -> int:
    return [pos for pos, op, _n in summary_records(data) if op == _OP_STATISTICS][0]


@pytest.mark.parametrize('crcs', [True, False])
def test_statistics_flip_is_damage(tmp_path: Path, sim_bag: Path, crcs: bool,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    data = bytearray(sim_bag.read_bytes() if crcs else strip_crcs(sim_bag.read_bytes()))
    data[_statistics_at(bytes(data)) + 9 + 5] ^= 0xA5   # message_count, byte 5
    path, _ = hostile(tmp_path, 'stats.mcap', bytes(data))
    reader = open_bag(path)
    if crcs:
        assert 'summary CRC mismatch' in (reader.damage or '')
    else:
        assert 'summary statistics are inconsistent' in (reader.damage or '')
    assert reader.message_counts is None
    n = len(read_all(reader))
    assert n == len(read_all(open_bag(sim_bag)))
    out = info_output(path, capsys)
    assert f'messages: {n}\n' in out and 'damage:   none' not in out
    if not crcs:
        assert 'summary statistics say' in out and f'{n} read' in out


@pytest.mark.parametrize('crcs', [True, False])
def test_deleted_chunk_is_damage(tmp_path: Path, sim_bag: Path, crcs: bool) -> None:
    clean = sim_bag.read_bytes() if crcs else strip_crcs(sim_bag.read_bytes())
    offset, size = chunks(clean)[3]
    path, data = hostile(tmp_path, 'deleted.mcap', splice(clean, offset, size))
    total = len(read_all(open_bag(sim_bag)))
    reader = open_bag(path)
    got = read_all(reader)
    assert 0 < len(got) < total
    damage = reader.damage or ''
    if crcs:
        assert 'summary CRC mismatch' in damage and 'data section CRC mismatch' in damage
    else:
        assert f'summary statistics say {total} messages, {len(got)} read' in damage
        assert 'missing' in damage
    result = replay_bag(path, tmp_path / 'out.mcap')
    assert result.damage == damage
    assert path.read_bytes() == data


@pytest.mark.parametrize('crcs', [True, False])
def test_duplicated_chunk_is_damage(tmp_path: Path, sim_bag: Path, crcs: bool,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    clean = sim_bag.read_bytes() if crcs else strip_crcs(sim_bag.read_bytes())
    offset, size = chunks(clean)[2]
    copy = clean[offset:offset + size]
    path, _ = hostile(tmp_path, 'dup.mcap', splice(clean, offset + size, 0, copy))
    reader = open_bag(path)
    got = read_all(reader)
    assert got == read_all(open_bag(sim_bag))   # the copy is not read twice
    damage = reader.damage or ''
    assert f'chunk at byte {offset + size} is a copy of the chunk at byte {offset}' in damage
    if crcs:
        assert 'data section CRC mismatch' in damage
    else:
        assert 'not in the chunk index' in damage
    assert 'damage:   none' not in info_output(path, capsys)
    # Without a summary to check against (an unindexed file), the copy is still found.
    path.write_bytes(unindexed(clean[:offset + size] + copy + clean[offset + size:]))
    reader = open_bag(path)
    assert read_all(reader) == got
    assert f'chunk at byte {offset + size} is a copy of the chunk at byte {offset}' in \
        (reader.damage or '')


def test_channel_redefined_is_damage(tmp_path: Path, sim_bag: Path) -> None:
    clean = strip_crcs(sim_bag.read_bytes())
    first = [(pos, n) for pos, op, n in records(clean) if op == _OP_CHANNEL][0]
    body = bytearray(clean[first[0] + 9:first[0] + 9 + first[1]])
    topic = bytes(body).index(b'/satphase/')
    body[topic + 1:topic + 2] = b'X'   # same id, another topic
    record = clean[first[0]:first[0] + 9] + bytes(body)
    at = first[0] + 9 + first[1]
    path, _ = hostile(tmp_path, 'redef.mcap', splice(clean, at, 0, record))
    reader = open_bag(path)
    n = len(read_all(reader))
    assert n == len(read_all(open_bag(sim_bag)))
    assert 'defined twice' in (reader.damage or '') and 'kept the first' in reader.damage
    assert not any(t.startswith('/Xatphase') for t in reader.topics)


# --------------------------------------------------------------------------- limits


def _replace_first_chunk(data: bytes, record: bytes) -> bytes:
    offset, size = chunks(data)[0]
    return splice(data, offset, size, record)


def test_zstd_bomb_is_bounded_by_the_declared_size(tmp_path: Path, sim_bag: Path) -> None:
    import zstandard

    bomb = zstandard.ZstdCompressor().compress(bytes(64 * 2**20))   # the frame says 64 MiB
    data = _replace_first_chunk(sim_bag.read_bytes(), chunk_record('zstd', bomb, 4096))
    path, _ = hostile(tmp_path, 'zbomb.mcap', data)
    tracemalloc.start()
    try:
        reader = open_bag(path)
        got = read_all(reader)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20
    assert 'decompresses to more than 4096 bytes' in (reader.damage or '')
    assert got


def test_lz4_bomb_is_bounded_by_the_declared_size(tmp_path: Path, sim_bag: Path) -> None:
    import lz4.frame

    bomb = lz4.frame.compress(bytes(64 * 2**20))
    data = _replace_first_chunk(sim_bag.read_bytes(), chunk_record('lz4', bomb, 4096))
    path, _ = hostile(tmp_path, 'lbomb.mcap', data)
    tracemalloc.start()
    try:
        reader = open_bag(path)
        read_all(reader)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20
    assert 'decompresses to more than 4096 bytes' in (reader.damage or '')


def test_chunk_above_the_size_limit_is_skipped(tmp_path: Path, sim_bag: Path) -> None:
    import zstandard

    zeros = zstandard.ZstdCompressor().compress(bytes(2 * 2**20))
    data = _replace_first_chunk(sim_bag.read_bytes(), chunk_record('zstd', zeros, 2 * 2**20))
    path, _ = hostile(tmp_path, 'big.mcap', data)
    reader = open_bag(path, limits=ReadLimits(max_chunk_size=2**20))
    got = read_all(reader)
    assert got and 'above the limit of 1048576 (--max-chunk-size)' in (reader.damage or '')
    # Raising the limit reads it (and finds it to be zeros: an invalid record, at once).
    raised = open_bag(path, limits=ReadLimits(max_chunk_size=4 * 2**20))
    read_all(raised)
    assert 'invalid record (opcode 0x00' in (raised.damage or '')


@pytest.mark.slow
def test_chunk_of_zeros_stops_at_the_first_record(tmp_path: Path, sim_bag: Path) -> None:
    import zstandard

    size = 200 * 2**20
    zeros = zstandard.ZstdCompressor().compress(bytes(size))
    data = _replace_first_chunk(sim_bag.read_bytes(), chunk_record('zstd', zeros, size))
    path, _ = hostile(tmp_path, 'zeros.mcap', data)
    began = time.process_time()
    reader = open_bag(path)
    got = read_all(reader)
    assert time.process_time() - began < 5.0
    assert got and 'invalid record (opcode 0x00, 0 bytes) at chunk byte 0' in reader.damage


@pytest.mark.parametrize('length', [2**63, 2**64 - 1, 2**31])
def test_huge_record_length_stops_the_read(tmp_path: Path, sim_bag: Path, length: int) -> None:
    data = bytearray(sim_bag.read_bytes())
    offset, _size = chunks(bytes(data))[5]
    struct.pack_into('<Q', data, offset + 1, length)
    path, _ = hostile(tmp_path, 'long.mcap', bytes(data))
    reader = open_bag(path, limits=ReadLimits(max_record_length=2**30))
    got = read_all(reader)
    assert got
    assert f'record of {length} bytes, above the limit of {2**30} (--max-record-length) at ' \
        f'byte {offset}; stopped reading there' in (reader.damage or '')
    assert 'summary statistics say' in reader.damage   # and what the summary expected
    out = tmp_path / 'out.mcap'
    assert f'record of {length} bytes' in (replay_bag(path, out).damage or '')


def test_huge_field_length_inside_a_chunk(tmp_path: Path, sim_bag: Path) -> None:
    data = bytearray(sim_bag.read_bytes())
    offset, _size = chunks(bytes(data))[1]
    at = offset + 9 + 28   # the compression string's length
    struct.pack_into('<I', data, at, 2**32 - 1)
    path, _ = hostile(tmp_path, 'field.mcap', bytes(data))
    reader = open_bag(path)
    assert read_all(reader) and 'is corrupt (a field of' in (reader.damage or '')
    data = bytearray(sim_bag.read_bytes())
    records_length_at = offset + 9 + 28 + 4 + len('zstd')
    struct.pack_into('<Q', data, records_length_at, 2**63)
    path.write_bytes(bytes(data))
    reader = open_bag(path)
    assert read_all(reader) and 'is corrupt (a field of' in (reader.damage or '')


# --------------------------------------------------------------------------- unindexed streaming


def test_unindexed_bag_streams_in_order(tmp_path: Path) -> None:
    stamps = list(range(0, 3000, 10))
    small_bag(tmp_path / 'src.mcap', stamps[:150] + [5, 7] + stamps[150:])
    path, _ = hostile(tmp_path, 'unindexed.mcap', unindexed((tmp_path / 'src.mcap').read_bytes()))
    reader = open_bag(path)
    assert reader.topics == {'/v': M.TYPE_VECTOR3_STAMPED} and reader.message_counts is None
    times = [t for _topic, t, _data in read_all(reader)]
    assert times == sorted(stamps + [5, 7]) and reader.damage is None


def test_unindexed_reorder_window_overflow_is_reported(tmp_path: Path) -> None:
    stamps = list(range(0, 3000, 10))
    small_bag(tmp_path / 'src.mcap', stamps[:150] + [5, 7] + stamps[150:])
    path, _ = hostile(tmp_path, 'unindexed.mcap', unindexed((tmp_path / 'src.mcap').read_bytes()))
    storage = McapStorage(path, reorder_window=20)
    times = [m[0] for m in storage.raw(None)]
    assert sorted(times) == sorted(stamps + [5, 7])
    assert times != sorted(times)
    assert any('beyond the reorder window (20 messages, --reorder-window): 2' in note
               for note in storage.damage)
    # A late message within the window is put in place.
    small_bag(tmp_path / 'src2.mcap', stamps[:150] + [1495] + stamps[150:])
    path.write_bytes(unindexed((tmp_path / 'src2.mcap').read_bytes()))
    storage = McapStorage(path, reorder_window=20)
    times = [m[0] for m in storage.raw(None)]
    assert times == sorted(times) and storage.damage == []


def test_unindexed_bag_has_no_summary_to_check(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    small_bag(tmp_path / 'src.mcap', list(range(100)))
    path, _ = hostile(tmp_path, 'u.mcap', unindexed((tmp_path / 'src.mcap').read_bytes()))
    out = info_output(path, capsys)
    assert 'no summary to check against' in out and 'damage:   none' in out
    assert 'messages: 100\n' in out


def test_summary_crc_covers_the_footer_fields(tmp_path: Path, sim_bag: Path) -> None:
    data = sim_bag.read_bytes()
    start, offsets, crc = footer(data)
    tail = len(data) - 8 - _FOOTER.size
    assert zlib.crc32(data[start:tail + _FOOTER.size - 4]) == crc
