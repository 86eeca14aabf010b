"""MCAP storage backend: the file read as a stream, checked against its summary and CRCs.

Reads MCAP files from rosbag2, rosbags and satphase. Every pass streams the data section
record by record (parsed here, strictly: a length that runs past its record or the file is
damage, never a partial read), verifying the CRCs the writer computed (a zero CRC means "not
computed": that part is read as it is):

* each chunk's ``uncompressed_crc`` (zlib CRC-32 of the decompressed records);
* the data section CRC of the DataEnd record (every byte from the magic up to DataEnd);
* the summary CRC of the Footer (the summary and summary offset sections and the footer's
  fields before the CRC), checked at open: a summary failing it is not trusted at all.

A trusted summary is cross-checked against what a pass reads: its chunk index against the
chunks found (a missing, inserted or duplicated chunk), its statistics (messages in total and
per channel, metadata records, the schemas and channels defined) against the file: the data
section and the summary together, as the summary need not repeat any definition (the data
section is then scanned at open for them). A schema or channel id defined twice with
different content is damage (the first definition is kept), and so is a reference to a
schema or channel the file does not define. Every finding goes to
:attr:`McapStorage.damage`, naming what the file claimed and what was found; nothing raises
mid-iteration. Which checks are made, and why (by the MCAP specification), is in
``docs/bag_io.md``.

Resource limits (keyword arguments of :class:`McapStorage`, defaults below): a chunk
declaring more than :data:`MAX_CHUNK_SIZE` uncompressed bytes is skipped as damage, and a
chunk is decompressed into at most its declared size (a zstd or lz4 frame claiming more is
damage); a record longer than :data:`MAX_RECORD_LENGTH` stops the read there (damage); a file
without a usable summary is streamed with at most :data:`REORDER_WINDOW` messages held for
log-time ordering (messages later than that are yielded late and counted as damage).

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import heapq
import os
import struct
import zlib
from bisect import bisect_right
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
from numpy.typing import NDArray

from satphase.errors import BagError
from satphase.io.limits import MAX_CHUNK_SIZE, MAX_RECORD_LENGTH, REORDER_WINDOW
from satphase.io.storage import (ChannelInfo, RawBlock, RawMessage, byte_rows, distinct_ids,
                                 log_time_key, parse_bag_info, sorted_distinct)

__all__ = ['MAX_CHUNK_SIZE', 'MAX_RECORD_LENGTH', 'MCAP_MAGIC', 'REORDER_WINDOW',
           'ROSBAG2_METADATA_NAME', 'McapStorage']

#: The 8 bytes an MCAP file starts (and ends) with.
MCAP_MAGIC = b'\x89MCAP0\r\n'
#: The metadata record in which rosbag2's MCAP plugin stores its bag information
#: (key ``serialized_metadata``: the YAML of ``metadata.yaml``'s bagfile information).
ROSBAG2_METADATA_NAME = 'rosbag2'

_LOG_TIME = log_time_key
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_CHUNK_INDEX, _OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX = 8, 0x0B, 0x0C, 0x0D
_OP_DATA_END = 0x0F
#: Opcodes below this one are the spec's (0 is invalid); higher ones are skipped as unknown.
_FIRST_UNKNOWN_OPCODE = 0x10
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_HEAD = struct.Struct('<HIQQ')   # channel_id, sequence, log_time, publish_time
_MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.size
_CHUNK_HEAD = struct.Struct('<QQQI')     # start, end, uncompressed_size, uncompressed_crc
_FOOTER = struct.Struct('<BQQQI')        # opcode, length, summary_start, offsets_start, crc
_FOOTER_CRC_SPAN = _FOOTER.size - 4      # the footer bytes the summary CRC covers
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')


#: The longest repeating pattern of record sizes looked for inside a chunk.
_PERIOD_MAX = 8
#: Cycles of a pattern checked at first (then twice as many each time all fit).
_FIRST_WINDOW = 64
#: A Message record's fields after its opcode and length (as ``_MESSAGE_HEAD``).
_MESSAGE_FIELDS = np.dtype([('channel', '<u2'), ('sequence', '<u4'), ('log_time', '<u8'),
                            ('publish_time', '<u8')])


def _period(sizes: list[int]) -> int:
    """The shortest period (at most :data:`_PERIOD_MAX`) with which ``sizes`` repeats at
    least twice, 0 if none."""
    for period in range(1, min(_PERIOD_MAX, len(sizes) // 2) + 1):
        if sizes[period:] == sizes[:-period]:
            return period
    return 0


def _verify_run(buffer: NDArray[np.uint8], pos: int, pattern: list[int],
                runs: list[NDArray[np.int64]]) -> int:
    """Append to ``runs`` the Message records from ``pos`` on whose sizes follow
    ``pattern`` (repeated), each checked (its opcode, its length); the offset after them.
    The first record of the run is known to fit. Checked in windows that double, so that a
    run breaking early costs about as much as it holds (never the rest of the chunk)."""
    cycle = sum(pattern)
    fitting = (len(buffer) - pos) // cycle   # cycles inside the chunk
    offsets = np.concatenate(([0], np.cumsum(pattern[:-1], dtype=np.int64)))
    lengths_expected = np.asarray(pattern, dtype=np.uint64) - 9
    done, window = 0, _FIRST_WINDOW
    while done < fitting:
        cycles = min(window, fitting - done)
        first = pos + cycle * done
        at = (first + cycle * np.arange(cycles, dtype=np.int64)[:, None] + offsets).ravel()
        expected = np.tile(lengths_expected, cycles)
        lengths = np.ascontiguousarray(byte_rows(buffer, at + 1, 8)).view('<u8').ravel()
        fits = (buffer[at] == _OP_MESSAGE) & (lengths == expected)
        if not fits.all():
            count = int(np.argmin(fits))
            if count:
                runs.append(at[:count])
                return int(at[count - 1]) + 9 + int(expected[count - 1])
            return first
        runs.append(at)
        done += cycles
        window *= 2
    return pos + cycle * done


_OP_MESSAGE_INDEX = 7
_MESSAGE_INDEX_HEAD = struct.Struct('<HI')   # channel_id, records length


def _message_indexes(f: Any, pos: int, crc: int, size: int, limit: int
                     ) -> tuple[list[NDArray[np.uint64]], int, int]:
    """The MessageIndex records at ``pos`` in ``f`` (those after a chunk): the message
    offsets each lists, the offset after them and the data CRC with them. Stops before any
    other record, or one that does not fit (the caller's loop reads that one, by its rules);
    a record whose entries do not fit it gives no offsets."""
    offsets: list[NDArray[np.uint64]] = []
    while True:
        head = f.read(9)
        if len(head) < 9:
            f.seek(-len(head), 1)
            break
        opcode, length = _RECORD_HEAD.unpack(head)
        if opcode != _OP_MESSAGE_INDEX or length > limit or length > size - pos - 9:
            f.seek(-9, 1)
            break
        body = f.read(length)
        if len(body) < length:
            f.seek(-9 - len(body), 1)
            break
        crc = zlib.crc32(body, zlib.crc32(head, crc))
        pos += 9 + length
        if length >= _MESSAGE_INDEX_HEAD.size:
            _channel_id, entries = _MESSAGE_INDEX_HEAD.unpack_from(body)
            if entries % 16 == 0 and _MESSAGE_INDEX_HEAD.size + entries <= length:
                offsets.append(np.frombuffer(body, dtype='<u8', count=entries // 8,
                                             offset=_MESSAGE_INDEX_HEAD.size)[1::2])
    return offsets, pos, crc


class _Corrupt(ValueError):
    """A record whose fields do not fit it."""


class _Fields:
    """Strict little-endian field reader over one record body."""

    __slots__ = ('data', 'pos', 'end')

    def __init__(self, data: bytes, pos: int = 0, end: int | None = None) -> None:
        self.data, self.pos = data, pos
        self.end = len(data) if end is None else end

    def take(self, n: int) -> bytes:
        if n > self.end - self.pos:
            raise _Corrupt(f'a field of {n} bytes runs past the record end')
        start = self.pos
        self.pos += n
        return self.data[start:self.pos]

    def u16(self) -> int:
        value: int = _U16.unpack(self.take(2))[0]
        return value

    def u32(self) -> int:
        value: int = _U32.unpack(self.take(4))[0]
        return value

    def u64(self) -> int:
        value: int = _U64.unpack(self.take(8))[0]
        return value

    def string(self) -> str:
        return self.take(self.u32()).decode('utf-8')

    def string_map(self) -> dict[str, str]:
        length = self.u32()
        inner = _Fields(self.data, self.pos, self.pos + length)
        if inner.end > self.end:
            raise _Corrupt('a map runs past the record end')
        out: dict[str, str] = {}
        while inner.pos < inner.end:
            key = inner.string()
            out[key] = inner.string()
        self.pos = inner.end
        return out

    def count_map(self) -> dict[int, int]:
        length = self.u32()
        inner = _Fields(self.data, self.pos, self.pos + length)
        if inner.end > self.end:
            raise _Corrupt('a map runs past the record end')
        out: dict[int, int] = {}
        while inner.pos < inner.end:
            key = inner.u16()
            out[key] = inner.u64()
        self.pos = inner.end
        return out


@dataclass(frozen=True)
class _Statistics:
    message_count: int
    schema_count: int
    channel_count: int
    metadata_count: int
    chunk_count: int
    channel_message_counts: dict[int, int]


@dataclass
class _Index:
    """The trusted summary: chunk start offset -> (record length, watermark), statistics,
    and whether it defines everything the file does (else the file is scanned at open)."""

    chunks: dict[int, tuple[int, int]]
    statistics: _Statistics | None
    complete: bool = True
    statistics_used: bool = True


def _offsets(offsets: list[int]) -> str:
    """The first few of ``offsets``, for a damage note."""
    return ', '.join(map(str, offsets[:3])) + (', ...' if len(offsets) > 3 else '')


def _schema(body: bytes) -> tuple[int, str, str, bytes]:
    f = _Fields(body)
    return f.u16(), f.string(), f.string(), f.take(f.u32())


def _channel(body: bytes) -> tuple[int, int, str, str, dict[str, str]]:
    f = _Fields(body)
    return f.u16(), f.u16(), f.string(), f.string(), f.string_map()


class McapStorage:
    """An MCAP file opened for reading (raises :class:`BagError` if it is not MCAP at all).

    ``max_chunk_size``, ``max_record_length``, ``reorder_window``: the resource limits (see
    :data:`MAX_CHUNK_SIZE`, :data:`MAX_RECORD_LENGTH`, :data:`REORDER_WINDOW`).
    """

    def __init__(self, path: Path, *, max_chunk_size: int = MAX_CHUNK_SIZE,
                 max_record_length: int = MAX_RECORD_LENGTH,
                 reorder_window: int = REORDER_WINDOW) -> None:
        self.path = path
        self.max_chunk_size = max_chunk_size
        self.max_record_length = max_record_length
        self.reorder_window = max(2, reorder_window)
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.message_counts: dict[str, int] | None = None
        self.profile = ''
        self.library = ''
        self._schema_defs: dict[int, tuple[int, str, str, bytes]] = {}
        self._channel_defs: dict[int, tuple[int, int, str, str, dict[str, str]]] = {}
        self._open_damage: list[str] = []
        self._stream_damage: list[str] | None = None   # of the last complete pass
        self._notes = self._open_damage                # where definitions' conflicts go
        self._index: _Index | None = None
        # 'absent' (no summary), 'none' (0), 'ok', 'bad', 'no index' (a summary without one)
        self._summary_crc = 'absent'
        self._chunk_crcs = (0, 0)       # (with a CRC, chunks) of the last complete pass
        self._data_crc = 'not reached'  # 'none' (0), 'ok', 'bad', 'not reached'
        try:
            with open(path, 'rb') as f:
                head = f.read(8)
                size = os.fstat(f.fileno()).st_size
                self._size = size
                if len(head) == 8 and head == MCAP_MAGIC:
                    self._load_summary(f, size)
        except OSError as err:
            raise BagError(f'cannot open {path}: {err.strerror or err}') from err
        if head != MCAP_MAGIC[:len(head)] or (len(head) < 8 and size > len(head)):
            if head[:4] == b'\x28\xb5\x2f\xfd':
                raise BagError(f'{path} is zstd-compressed (rosbag2 file compression): open '
                               'the rosbag2 folder holding it and its metadata.yaml')
            raise BagError(f'{path} is not an MCAP file (bad magic bytes {head[:8].hex(" ")})')
        if len(head) < 8:
            self._open_damage.append(
                f'{path.name}: only {size} bytes, truncated inside the magic')
            self._stream_damage = []
            return
        index = self._index
        if index is None or not index.complete:
            # No trusted summary, or one that does not repeat every definition: one pass now
            # finds the schemas and channels (they may be inside chunks), the metadata and
            # damage; messages are streamed by each raw() pass.
            for _ in self._scan(set(), collect=True):
                pass
        if index is not None and index.statistics is not None and index.statistics_used:
            self.message_counts = self._message_counts(index.statistics)

    @property
    def channels_complete(self) -> bool:
        """Always True once opened: a trusted summary declares every channel, and a file
        without one was scanned for its channels at open."""
        return True

    @property
    def damage(self) -> list[str]:
        """Damage found at open (the summary) and by the last complete pass (or the one
        running, before any completed)."""
        return self._open_damage + (self._stream_damage or [])

    @property
    def integrity(self) -> str:
        """Which CRCs the file has and what they and the summary checks found (one line)."""
        with_crc, chunks = self._chunk_crcs
        parts, absent = [], []
        if with_crc:
            parts.append(f'chunks ({with_crc} of {chunks})')
        elif chunks:
            absent.append('chunks')
        if self._data_crc in ('ok', 'bad'):
            parts.append('data section' + (' (MISMATCH)' if self._data_crc == 'bad' else ''))
        elif self._data_crc == 'none':
            absent.append('data section')
        if self._summary_crc in ('ok', 'bad'):
            parts.append('summary' + (' (MISMATCH)' if self._summary_crc == 'bad' else ''))
        elif self._summary_crc == 'none':
            absent.append('summary')
        text = 'CRCs: ' + (', '.join(parts) + ' checked' if parts else 'none')
        if absent:
            text += f' ({", ".join(absent)}: no CRC written, read as they are)'
        if self._index is not None:
            text += '; summary index and statistics checked against the data read'
        elif self._summary_crc == 'absent':
            text += '; no summary to check against'
        elif self._summary_crc == 'no index':
            text += '; the summary has no chunk index to check against'
        else:
            text += '; summary not trusted'
        return text

    @property
    def bag_info(self) -> Mapping[str, Any] | None:
        """The rosbag2 bag information of the ``rosbag2`` metadata record, or None."""
        record = self.metadata.get(ROSBAG2_METADATA_NAME)
        return parse_bag_info(None if record is None else record.get('serialized_metadata'))

    # ------------------------------------------------------------------ definitions

    def _define_schema(self, schema: tuple[int, str, str, bytes], where: str) -> None:
        sid = schema[0]
        if sid == 0:
            return   # the spec: a schema id of 0 is invalid, and ignored by readers
        known = self._schema_defs.get(sid)
        if known is None:
            self._schema_defs[sid] = schema
            # A channel may be known before its schema: a summary repeating channels but not
            # schemas (the schema is in the data section), read first.
            for channel in self._channel_defs.values():
                if channel[1] == sid:
                    self.channels[channel[0]] = self._channel_info(channel)
        elif known != schema:
            self._notes.append(
                f'{self.path.name}: schema {sid} is defined twice with different '
                f'content ({known[1]!r}, then {schema[1]!r} {where}); kept the first')

    def _channel_info(self, channel: tuple[int, int, str, str, dict[str, str]]) -> ChannelInfo:
        schema = self._schema_defs.get(channel[1])
        return ChannelInfo(
            topic=channel[2], type_name=schema[1] if schema is not None else '',
            message_encoding=channel[3],
            schema_encoding=schema[2] if schema is not None else '',
            schema_data=schema[3] if schema is not None else b'', metadata=channel[4])

    def _define_channel(self, channel: tuple[int, int, str, str, dict[str, str]], where: str
                        ) -> None:
        cid, topic = channel[0], channel[2]
        known = self._channel_defs.get(cid)
        if known is not None:
            if known != channel:
                self._notes.append(
                    f'{self.path.name}: channel {cid} is defined twice with different content '
                    f'(topic {known[2]!r}, then {topic!r} {where}); kept the first: all its '
                    f'messages are read as {known[2]!r}')
            return
        self._channel_defs[cid] = channel
        self.channels[cid] = self._channel_info(channel)

    def _undefined_references(self, message_channels: set[int]) -> list[str]:
        """What the file refers to but does not define anywhere (data section and summary):
        a channel's schema (other than 0, "no schema"), a message's channel. The spec puts
        each definition before its first use; where in the file is not checked, as the
        summary (read first) may repeat a definition of the data section."""
        name = self.path.name
        notes = [f'{name}: channel {cid} ({topic!r}) refers to schema {sid}, which the file '
                 'does not define' for cid, sid, topic, _e, _m in self._channel_defs.values()
                 if sid and sid not in self._schema_defs]
        missing = sorted(message_channels - self._channel_defs.keys())
        if missing:
            notes.append(f'{name}: messages on channel(s) {_offsets(missing)}, which the file '
                         'does not define; read without a topic')
        return notes

    # ------------------------------------------------------------------ summary

    def _read_record(self, f: Any, offset: int, opcode: int) -> bytes:
        """The body of the record of ``opcode`` at ``offset`` (_Corrupt if it is not one)."""
        if not 0 <= offset <= self._size - 9:
            raise _Corrupt(f'no record at byte {offset} (the file has {self._size} bytes)')
        f.seek(offset)
        head = f.read(9)
        if len(head) < 9:
            raise _Corrupt(f'no record at byte {offset}')
        op, length = _RECORD_HEAD.unpack(head)
        if op != opcode or length > min(self.max_record_length, self._size - offset - 9):
            raise _Corrupt(f'no record of opcode {opcode:#04x} at byte {offset}')
        body: bytes = f.read(length)
        return body

    def _load_summary(self, f: Any, size: int) -> None:
        """Read and check the footer and summary; sets :attr:`_index` if it is trusted."""
        name = self.path.name
        tail_at = size - 8 - _FOOTER.size
        if tail_at < 8:
            return
        f.seek(tail_at)
        tail = f.read(_FOOTER.size + 8)
        if tail[-8:] != MCAP_MAGIC:
            return   # truncated or damaged at the end: the stream scan says how
        opcode, length, summary_start, offsets_start, summary_crc = _FOOTER.unpack_from(tail)
        if opcode != _OP_FOOTER:
            return
        if length != _FOOTER.size - 9:
            # A footer is exactly 20 bytes: a changed length is damage, not 'no summary'.
            self._open_damage.append(
                f'{name}: the footer (at byte {tail_at}) declares {length} bytes, not '
                f'{_FOOTER.size - 9}; summary not trusted, the file is read record by record')
            return
        if summary_start == 0:
            return   # written without a summary
        self._summary_crc = 'none' if summary_crc == 0 else 'ok'
        if not 8 <= summary_start <= tail_at or not (
                offsets_start == 0 or summary_start <= offsets_start <= tail_at):
            self._summary_crc = 'bad' if summary_crc else self._summary_crc
            self._open_damage.append(
                f'{name}: the footer points to a summary at byte {summary_start}, not between '
                f'the header and the footer (at byte {tail_at}); summary not trusted, the file '
                'was scanned instead')
            return
        if tail_at - summary_start > self.max_record_length:
            self._open_damage.append(
                f'{name}: summary section of {tail_at - summary_start} bytes exceeds the '
                f'limit of {self.max_record_length} (--max-record-length); not read, the file '
                'was scanned instead')
            return
        f.seek(summary_start)
        summary = f.read(tail_at - summary_start)
        if summary_crc != 0:
            crc = zlib.crc32(tail[:_FOOTER_CRC_SPAN], zlib.crc32(summary))
            if crc != summary_crc:
                self._summary_crc = 'bad'
                self._open_damage.append(
                    f'{name}: summary CRC mismatch (footer says {summary_crc:#010x}, the summary '
                    f'holds {crc:#010x}): its channels, statistics and index are not trusted; '
                    'the file was scanned instead')
                return
        try:
            self._parse_summary(f, summary, summary_start, offsets_start)
        except (_Corrupt, struct.error, UnicodeDecodeError, OverflowError) as err:
            self._open_damage.append(f'{name}: the summary does not parse ({err}); not '
                                     'trusted, the file was scanned instead')
            self._index = None
            self.channels, self._channel_defs, self._schema_defs = {}, {}, {}
            self.metadata, self.message_counts = {}, None

    def _parse_summary(self, f: Any, summary: bytes, summary_start: int, offsets_start: int
                       ) -> None:
        name = self.path.name
        end = len(summary) if offsets_start == 0 else offsets_start - summary_start
        chunk_rows: list[tuple[int, int, int]] = []   # (start offset, length, start time)
        indexed_channels: set[int] = set()   # the channels of the chunks' message indexes
        metadata_rows: list[tuple[int, str]] = []
        statistics: _Statistics | None = None
        pos = 0
        while pos < end:
            if end - pos < 9:
                raise _Corrupt(f'a record head runs past the summary end at byte {pos}')
            opcode, length = _RECORD_HEAD.unpack_from(summary, pos)
            if length > end - pos - 9:
                raise _Corrupt(f'a record of {length} bytes runs past the summary end')
            body = summary[pos + 9:pos + 9 + length]
            where = f'in the summary at byte {summary_start + pos}'
            pos += 9 + length
            if opcode == _OP_SCHEMA:
                self._define_schema(_schema(body), where)
            elif opcode == _OP_CHANNEL:
                self._define_channel(_channel(body), where)
            elif opcode == _OP_CHUNK_INDEX:
                fields = _Fields(body)
                start_time = fields.u64()
                fields.u64()   # end time
                chunk_rows.append((fields.u64(), fields.u64(), start_time))
                indexed_channels.update(fields.count_map())   # message_index_offsets
            elif opcode == _OP_STATISTICS:
                fields = _Fields(body)
                message_count, schema_count = fields.u64(), fields.u16()
                channel_count = fields.u32()
                fields.u32()   # attachment count
                metadata_count, chunk_count = fields.u32(), fields.u32()
                fields.u64(), fields.u64()
                statistics = _Statistics(message_count, schema_count, channel_count,
                                         metadata_count, chunk_count, fields.count_map())
            elif opcode == _OP_METADATA_INDEX:
                fields = _Fields(body)
                offset = fields.u64()
                fields.u64()   # length
                metadata_rows.append((offset, fields.string()))
            elif opcode == 0:
                raise _Corrupt(f'invalid record opcode 0x00 {where}')
        if not chunk_rows:
            # Messages outside chunks (no index to order them by): stream the file. The
            # summary's definitions are the file's (a pass adds those of the data section).
            self._summary_crc = 'no index'
            return
        header = _Fields(self._read_record(f, 8, _OP_HEADER))
        self.profile, self.library = header.string(), header.string()
        for offset, record_name in metadata_rows:
            try:
                fields = _Fields(self._read_record(f, offset, _OP_METADATA))
                key = fields.string()
                self.metadata[key] = fields.string_map()
            except (_Corrupt, struct.error, UnicodeDecodeError) as err:
                self._open_damage.append(f'{name}: metadata record {record_name!r} listed at '
                                         f'byte {offset} does not read ({err}); skipped')
        chunk_rows.sort()
        chunks: dict[int, tuple[int, int]] = {}
        following = 2**64
        for offset, length, start_time in reversed(chunk_rows):
            chunks[offset] = (length, following)
            following = min(following, start_time)
        self._index = _Index(chunks, statistics)
        referenced = indexed_channels | set(statistics.channel_message_counts
                                            if statistics is not None else ())
        # The summary may repeat the schemas and the channels, each or not; it need not hold
        # a metadata index. The data section is scanned at open unless the summary is known
        # to define every one (the statistics count them, and the chunk indexes name the
        # channels): the file's definitions are needed before the first message.
        self._index.complete = (
            referenced <= self._channel_defs.keys()
            and all(c[1] == 0 or c[1] in self._schema_defs for c in self._channel_defs.values())
            and (statistics.channel_count <= len(self._channel_defs)
                 and statistics.schema_count <= len(self._schema_defs)
                 and statistics.metadata_count <= len(metadata_rows)
                 if statistics is not None else bool(self._channel_defs and metadata_rows)))
        if statistics is None:
            return
        problems = []
        per_channel = statistics.channel_message_counts
        if per_channel and sum(per_channel.values()) != statistics.message_count:
            problems.append(f'message_count {statistics.message_count}, but the channels\' '
                            f'counts sum to {sum(per_channel.values())}')
        if statistics.chunk_count != len(chunk_rows):
            # The spec: a Chunk Index record exists for every chunk in the file.
            problems.append(f'chunk_count {statistics.chunk_count}, but the chunk index lists '
                            f'{len(chunk_rows)}')
        if problems:
            self._open_damage.append(f'{name}: summary statistics are inconsistent ('
                                     + '; '.join(problems) + '): their counts are not used')
            self._index.statistics_used = False

    def _message_counts(self, statistics: _Statistics) -> dict[str, int] | None:
        """topic -> messages, by the statistics; None unless they count every message on a
        channel the file defines (an empty map: "not available")."""
        per_channel = statistics.channel_message_counts
        if not per_channel and statistics.message_count:
            return None
        counts: dict[str, int] = {}
        for cid, n in per_channel.items():
            info = self.channels.get(cid)
            if info is None:
                return None
            counts[info.topic] = counts.get(info.topic, 0) + n
        return counts

    # ------------------------------------------------------------------ streaming

    def raw(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        """The messages in log-time order (see :meth:`StorageReader.raw`)."""
        for part in self._scan(wanted):
            if type(part) is RawBlock:
                yield from part.messages()
            else:
                yield part   # type: ignore[misc]

    def raw_parts(self, wanted: set[Any] | None) -> Iterator[RawMessage | RawBlock]:
        """The messages of :meth:`raw`, in the same order, a chunk released whole as one
        :class:`RawBlock` (the usual case), any other message as a :data:`RawMessage`."""
        return self._scan(wanted)

    def _decompress(self, compression: str, data: bytes, size: int, where: str,
                    notes: list[str]) -> bytes | None:
        """The chunk's records, at most ``size`` bytes (its declared size); None if not."""
        try:
            if compression == 'zstd':
                import zstandard

                # Bounded by the declared size whatever the frame header claims.
                reader = zstandard.ZstdDecompressor().stream_reader(
                    data, read_across_frames=True)
                out: bytes = reader.read(size + 1)
                while len(out) <= size:
                    more = reader.read(size + 1 - len(out))
                    if not more:
                        break
                    out += more
            elif compression == 'lz4':
                import lz4.frame
                decompressor = lz4.frame.LZ4FrameDecompressor()
                out = decompressor.decompress(data, max_length=size + 1)
                if len(out) <= size and not decompressor.eof:
                    raise ValueError('lz4 frame incomplete')
            elif compression == '':
                out = data
            else:
                notes.append(f'{where} uses unsupported compression {compression!r}; skipped')
                return None
        except Exception as err:  # zstd/lz4 errors have no common base class
            notes.append(f'{where} does not decompress ({err}); skipped')
            return None
        if len(out) != size:
            got = f'more than {size}' if len(out) > size else f'only {len(out)}'
            notes.append(f'{where} decompresses to {got} bytes, not the {size} it declares; '
                         'skipped')
            return None
        return out

    def _chunk_block(self, body: bytes, offset: int, wanted: set[Any] | None,
                     notes: list[str], tally: list[int], counts: Counter[int] | None,
                     seen: set[int], indexed: list[NDArray[np.uint64]] | None = None
                     ) -> RawBlock | None:
        """Messages of one chunk record body as a :class:`RawBlock` (sorted by log time,
        stable), None when there are none; damage noted in ``notes``, never raised.
        ``tally``: [messages, chunks with a CRC, ...] added to; ``counts``: messages per
        channel id, added to (None: not counted); ``seen``: their channel ids, added to;
        ``indexed``: the offsets its MessageIndex records give (:meth:`_walk_chunk`)."""
        where = f'{self.path.name}: chunk at byte {offset}'
        try:
            start_time, end_time, size, crc = _CHUNK_HEAD.unpack_from(body)
            fields = _Fields(body, _CHUNK_HEAD.size)
            compression = fields.string()
            data = fields.take(fields.u64())
        except (_Corrupt, struct.error, UnicodeDecodeError) as err:
            notes.append(f'{where} is corrupt ({err}); skipped')
            return None
        if size > self.max_chunk_size:
            notes.append(f'{where} declares {size} bytes uncompressed, above the limit of '
                         f'{self.max_chunk_size} (--max-chunk-size); skipped')
            return None
        records = self._decompress(compression, data, size, where, notes)
        if records is None:
            return None
        data = records
        if crc != 0:
            tally[1] += 1
            if zlib.crc32(data) != crc:
                notes.append(f'{where} fails its CRC check; skipped')
                return None
        runs: list[NDArray[np.int64]] = []
        try:
            self._walk_chunk(data, offset, runs, indexed)
        except (struct.error, _Corrupt, UnicodeDecodeError) as err:
            kept = sum(map(len, runs))
            notes.append(f'{where} is corrupt inside ({err}); kept the {kept} '
                         'messages before it')
        if not runs:
            return None
        at = np.concatenate(runs) if len(runs) > 1 else runs[0]
        buffer = np.frombuffer(data, dtype=np.uint8)
        heads = np.ascontiguousarray(byte_rows(buffer, at + 9, _MESSAGE_HEAD_SIZE)).view(
            _MESSAGE_FIELDS).ravel()
        lengths = np.ascontiguousarray(byte_rows(buffer, at + 1, 8)).view('<u8').ravel()
        tally[0] += len(at)
        cids = heads['channel']
        ids, n = distinct_ids(cids)
        seen.update(ids.tolist())
        if counts is not None:
            counts.update(dict(zip(ids.tolist(), n.tolist())))
        if wanted is not None:
            keep = np.isin(cids, np.fromiter(wanted, dtype=np.int64, count=len(wanted)))
            at, heads, lengths, cids = at[keep], heads[keep], lengths[keep], cids[keep]
            if not len(at):
                return None
        logs = heads['log_time']
        if len(logs) > 1 and (logs[1:] < logs[:-1]).any():
            order = np.argsort(logs, kind='stable')
            at, heads, lengths = at[order], heads[order], lengths[order]
        return RawBlock(data, heads['log_time'].copy(), heads['publish_time'].copy(),
                        heads['sequence'].copy(), heads['channel'].copy(),
                        at + 9 + _MESSAGE_HEAD_SIZE, at + 9 + lengths.astype(np.int64))

    def _walk_chunk(self, data: bytes, offset: int, runs: list[NDArray[np.int64]],
                    indexed: list[NDArray[np.uint64]] | None = None) -> None:
        """Append to ``runs`` the start offsets of the chunk's Message records, in file order;
        define the schemas and channels it holds; raise _Corrupt (struct.error) at the first
        record that does not fit, those before it kept in ``runs``.

        ``indexed``: the offsets of the chunk's MessageIndex records (per channel, the file's
        own index of its messages). When they locate Message records that fit (each its
        opcode and a length inside the chunk, none overlapping), those are taken as they are,
        whatever their topic (numpy, no Python per record), and only the bytes between them
        (the schemas and channels, messages of a channel the index leaves out) are walked;
        else, or if a walk between them does not end where the next indexed record starts,
        the whole chunk is walked as if there were no index (the same records, the same
        damage).
        """
        if indexed:
            found: list[NDArray[np.int64]] = []
            try:
                if self._walk_indexed(data, offset, found, indexed):
                    runs.extend(found)
                    return
            except (struct.error, _Corrupt, UnicodeDecodeError):
                pass
        self._walk_records(data, offset, runs, 0, len(data))

    def _walk_indexed(self, data: bytes, offset: int, runs: list[NDArray[np.int64]],
                      indexed: list[NDArray[np.uint64]]) -> bool:
        """:meth:`_walk_chunk` by the message index; False if it does not fit the chunk."""
        n = len(data)
        listed = sorted_distinct(np.concatenate(indexed))
        if not len(listed) or int(listed[-1]) > n - 9:
            return False
        at: NDArray[np.int64] = listed.astype(np.int64)
        buffer = np.frombuffer(data, dtype=np.uint8)
        lengths = np.ascontiguousarray(byte_rows(buffer, at + 1, 8)).view('<u8').ravel()
        if not ((buffer[at] == _OP_MESSAGE) & (lengths >= _MESSAGE_HEAD_SIZE)
                & (lengths <= (n - 9 - at).astype(np.uint64))).all():
            return False
        ends = at + 9 + lengths.astype(np.int64)
        if not (ends[:-1] <= at[1:]).all():
            return False
        # Groups of indexed records back to back, and the bytes between them walked.
        breaks = (np.flatnonzero(ends[:-1] != at[1:]) + 1).tolist()
        pos = 0
        for first, last in zip([0] + breaks, breaks + [len(at)]):
            start = int(at[first])
            if pos < start and self._walk_records(data, offset, runs, pos, start) != start:
                return False
            runs.append(at[first:last])
            pos = int(ends[last - 1])
        return pos == n or self._walk_records(data, offset, runs, pos, n) == n

    def _walk_records(self, data: bytes, offset: int, runs: list[NDArray[np.int64]],
                      pos: int, n: int) -> int:
        """The records of ``data[pos:n]`` (:meth:`_walk_chunk`'s walk), up to the first that
        does not fit them; the offset where it stopped.

        Runs of records whose sizes repeat (the usual interleaving of a few fixed-layout
        topics) are found and checked with numpy, each record's opcode and length against the
        guess, so that a chunk costs a few Python steps; a record the guess does not fit is
        read on its own, by the rules of the per-record reading (the same records, the same
        damage).
        """
        buffer = np.frombuffer(data, dtype=np.uint8)[:n]
        unpack_head = _RECORD_HEAD.unpack_from
        while pos < n:
            sizes: list[int] = []
            ahead = pos
            while len(sizes) < 2 * _PERIOD_MAX and n - ahead >= 9:
                opcode, length = unpack_head(data, ahead)
                if opcode != _OP_MESSAGE or length < _MESSAGE_HEAD_SIZE or length > n - ahead - 9:
                    break
                sizes.append(9 + length)
                ahead += 9 + length
            if sizes:
                period = _period(sizes)
                if period:
                    pos = _verify_run(buffer, pos, sizes[:period], runs)
                else:
                    offsets = np.cumsum(sizes[:-1], dtype=np.int64)
                    runs.append(pos + np.concatenate(([0], offsets)))
                    pos = ahead
                continue
            if n - pos < 9:
                # (a record head cut by the end of the range: by the chunk's end, the
                # struct.error of the whole walk)
                if n < len(data):
                    return pos
            opcode, length = unpack_head(data, pos)
            body_at = pos + 9
            end = body_at + length
            if end > n:
                if n < len(data):
                    return pos
                raise _Corrupt(f'record of {length} bytes runs past the chunk end')
            if opcode == _OP_CHANNEL:
                self._define_channel(_channel(data[body_at:end]), f'in the chunk at {offset}')
            elif opcode == _OP_SCHEMA:
                self._define_schema(_schema(data[body_at:end]), f'in the chunk at {offset}')
            elif opcode < _FIRST_UNKNOWN_OPCODE:
                raise _Corrupt(f'invalid record (opcode {opcode:#04x}, {length} bytes) '
                               f'at chunk byte {pos}')
            pos = end
        return pos

    def _scan(self, wanted: set[Any] | None, collect: bool = False
              ) -> Iterator[RawMessage | RawBlock]:
        """Stream the data section record by record; yields in log-time order. ``collect``:
        keep the metadata records read (the pass at open, when the summary does not list them).

        With a trusted summary a chunk's messages are released once no later chunk can hold
        an earlier one (the watermark from the chunk index); without one, or for a chunk the
        index does not list, at most :attr:`reorder_window` messages are held. Damage of the
        pass, and the summary's cross-checks, go to :attr:`damage` when it completes.
        """
        notes: list[str] = []
        if self._stream_damage is None:
            self._stream_damage = notes   # the first pass reports as it goes
        self._notes = notes
        name = self.path.name
        index = self._index
        chunk_index = index.chunks if index is not None else {}
        window = self.reorder_window
        size = self._size
        limit = self.max_record_length
        try:
            f = open(self.path, 'rb')  # noqa: SIM115
        except OSError as err:
            raise BagError(f'cannot open {self.path}: {err.strerror or err}') from err
        pending: list[RawMessage] = []
        released = -1          # the latest log time yielded
        late = 0               # messages arriving behind it
        tally = [0, 0, 0]      # messages read, chunks with a CRC, metadata records
        counts: Counter[int] | None = Counter() if wanted is None else None  # per channel
        seen: set[int] = set()   # the channel ids of the messages read
        chunks_found: list[tuple[int, int]] = []
        seen_chunks: dict[int, int] = {}   # hash of a chunk record's body -> its offset
        data_crc = 'not reached'
        complete = False
        pos = 8
        with f:
            crc = zlib.crc32(f.read(8))
            read = f.read
            while True:
                head = read(9)
                if len(head) < 9:
                    notes.append(f'{name}: truncated: {size} bytes, the last complete record '
                                 f'ends at byte {pos} (footer and summary missing)')
                    break
                opcode, length = _RECORD_HEAD.unpack(head)
                if opcode == 0 or length > limit:
                    what = ('invalid record opcode 0x00' if opcode == 0 else
                            f'record of {length} bytes, above the limit of {limit} '
                            '(--max-record-length)')
                    notes.append(f'{name}: {what} at byte {pos}; stopped reading there')
                    break
                if length > size - pos - 9:
                    notes.append(f'{name}: truncated: {size} bytes, the last complete record '
                                 f'ends at byte {pos} (footer and summary missing)')
                    break
                body = read(length)
                offset = pos
                pos += 9 + length
                if opcode == _OP_DATA_END:
                    try:
                        expected = _U32.unpack_from(body)[0]
                    except struct.error:
                        # DataEnd holds a u32 CRC: a shorter record is damage, not 'no CRC'.
                        notes.append(f'{name}: the DataEnd record at byte {offset} has '
                                     f'{length} bytes, too short for its CRC')
                        expected = 0
                    if expected == 0:
                        data_crc = 'none'
                    elif expected == crc:
                        data_crc = 'ok'
                    else:
                        data_crc = 'bad'
                        notes.append(f'{name}: data section CRC mismatch (DataEnd says '
                                     f'{expected:#010x}, the data holds {crc:#010x})')
                    complete = True
                    break
                crc = zlib.crc32(body, zlib.crc32(head, crc))
                if opcode == _OP_CHUNK:
                    chunks_found.append((offset, 9 + length))
                    original = seen_chunks.setdefault(hash(body), offset)
                    # A copy the chunk index lists is the file's own: read it again.
                    if original != offset and offset not in chunk_index and \
                            body == self._record_at(f, original, length):
                        notes.append(f'{name}: chunk at byte {offset} is a copy of the chunk at '
                                     f'byte {original}; skipped (its messages were read once)')
                        continue
                    # Its MessageIndex records, which follow it: read here (the same
                    # records and CRC the loop would read, which skips them).
                    indexed, pos, crc = _message_indexes(f, pos, crc, size, limit)
                    block = self._chunk_block(body, offset, wanted, notes, tally, counts,
                                              seen, indexed)
                    known = chunk_index.get(offset)
                    mark = known[1] if known is not None and known[0] == 9 + length else -1
                    msgs: list[RawMessage] = []
                    if block is not None:
                        logs = block.log_times
                        if int(logs[0]) < released:
                            late += int(np.searchsorted(logs, released, side='left'))
                        last = int(logs[-1])
                        if not pending and last <= mark:
                            # The usual case: the whole chunk is released at once, as
                            # arrays (the same messages the tuples below would give).
                            released = max(released, last)
                            yield block
                            continue
                        msgs = block.messages()
                    if msgs:
                        if not pending:
                            pending = msgs
                        elif msgs[0][0] < pending[-1][0]:
                            pending = list(heapq.merge(pending, msgs, key=_LOG_TIME))
                        else:
                            pending += msgs
                    cut = bisect_right(pending, mark, key=_LOG_TIME) if pending else 0
                    if len(pending) - cut > window:
                        cut = len(pending) - window // 2
                    if cut:
                        if pending[cut - 1][0] > released:
                            released = pending[cut - 1][0]
                        if cut == len(pending):
                            yield from pending
                            pending = []
                        else:
                            yield from pending[:cut]
                            del pending[:cut]
                    continue
                try:
                    if opcode == _OP_MESSAGE:
                        cid, seq, log_time, pub_time = _MESSAGE_HEAD.unpack_from(body)
                        tally[0] += 1
                        seen.add(cid)
                        if counts is not None:
                            counts[cid] += 1
                        if wanted is None or cid in wanted:
                            item = (log_time, pub_time, seq, cid, body[_MESSAGE_HEAD_SIZE:])
                            if log_time < released:
                                late += 1
                            if pending and pending[-1][0] > log_time:
                                pending.insert(bisect_right(pending, log_time, key=_LOG_TIME),
                                               item)
                            else:
                                pending.append(item)
                            if len(pending) > window:
                                cut = len(pending) - window // 2
                                released = max(released, pending[cut - 1][0])
                                yield from pending[:cut]
                                del pending[:cut]
                    elif opcode == _OP_SCHEMA:
                        self._define_schema(_schema(body), f'at byte {offset}')
                    elif opcode == _OP_CHANNEL:
                        self._define_channel(_channel(body), f'at byte {offset}')
                    elif opcode == _OP_METADATA:
                        tally[2] += 1
                        if collect:
                            fields = _Fields(body)
                            key = fields.string()
                            self.metadata[key] = fields.string_map()
                    elif opcode == _OP_HEADER:
                        if index is None:
                            fields = _Fields(body)
                            self.profile, self.library = fields.string(), fields.string()
                    elif opcode == _OP_FOOTER:
                        complete = True   # no DataEnd (an old writer): the data ends here
                        break
                except (_Corrupt, struct.error, UnicodeDecodeError) as err:
                    notes.append(f'{name}: record (opcode {opcode:#04x}) at byte {offset} is '
                                 f'corrupt ({err}); skipped')
        if complete and index is None and self._summary_crc == 'absent' and \
                self._footer_missing():
            notes.append(f'{name}: truncated or damaged after the data section (which ends at '
                         f'byte {pos}): the summary and footer are unreadable')
        if late:
            notes.append(f'{name}: messages out of log-time order beyond the reorder window '
                         f'({window} messages, --reorder-window): {late}, yielded late')
        notes += self._undefined_references(seen)
        if index is not None:
            self._cross_check(index, chunks_found, tally[0], tally[2], counts, notes)
        self._chunk_crcs = (tally[1], len(chunks_found))
        self._data_crc = data_crc
        self._stream_damage = notes
        self._notes = self._open_damage
        yield from pending

    @staticmethod
    def _record_at(f: Any, offset: int, length: int) -> bytes:
        """The ``length`` bytes of the record body at ``offset`` (the stream's position is
        kept)."""
        here = f.tell()
        f.seek(offset + 9)
        body: bytes = f.read(length)
        f.seek(here)
        return body

    def _topic(self, cid: int) -> str:
        info = self.channels.get(cid)
        return repr(info.topic) if info is not None else 'undefined'

    def _footer_missing(self) -> bool:
        """True if the file does not end with a footer and the magic."""
        try:
            with open(self.path, 'rb') as f:
                if self._size < 8 + _FOOTER.size + 8:
                    return True
                f.seek(self._size - 8 - _FOOTER.size)
                tail = f.read()
        except OSError:
            return True
        return tail[-8:] != MCAP_MAGIC or tail[0] != _OP_FOOTER

    def _cross_check(self, index: _Index, chunks_found: list[tuple[int, int]], read: int,
                     metadata_read: int, counts: Counter[int] | None, notes: list[str]) -> None:
        """Compare the trusted summary with what the pass found (and the file defines: the
        data section and the summary together)."""
        name = self.path.name
        listed = {offset: length for offset, (length, _mark) in index.chunks.items()}
        found = dict(chunks_found)
        problems = []
        missing = sorted(o for o, n in listed.items() if found.get(o) != n)
        extra = sorted(o for o, n in found.items() if listed.get(o) != n)
        duplicates = len(chunks_found) - len(found)
        if missing:
            problems.append(f'{len(missing)} chunk(s) of the summary\'s chunk index missing '
                            f'(at byte {_offsets(missing)})')
        if extra:
            problems.append(f'{len(extra)} chunk(s) not in the chunk index (at byte '
                            f'{_offsets(extra)})')
        if duplicates:
            problems.append(f'{duplicates} chunk(s) found twice at one offset')
        statistics = index.statistics
        if statistics is not None:
            # The statistics count the file's records, which the summary need not repeat.
            # A file defining fewer schemas or channels than counted is not damage by
            # itself: mcap's Writer counts registrations, and drops the definitions of a
            # chunk without messages; a definition lost with a use is found as an undefined
            # reference. One defining more, or other metadata records, is.
            for what, said_n, found_n in (
                    ('schemas', statistics.schema_count, len(self._schema_defs)),
                    ('channels', statistics.channel_count, len(self._channel_defs))):
                if found_n > said_n:
                    problems.append(f'the file defines {found_n} {what}, the summary '
                                    f'statistics count {said_n}')
            if statistics.metadata_count != metadata_read:
                problems.append(f'{metadata_read} metadata record(s) read, the summary '
                                f'statistics count {statistics.metadata_count}')
        said = statistics.message_count if statistics is not None else None
        if said is not None and said != read:
            head = f'summary statistics say {said} messages, {read} read'
            notes.append(f'{name}: {head}' + (': ' + '; '.join(problems) if problems else ''))
            return
        if statistics is not None and statistics.channel_message_counts and counts is not None:
            differ = [f'channel {cid} ({self._topic(cid)}): {said_n} said, {counts.get(cid, 0)} '
                      'read' for cid, said_n in sorted(statistics.channel_message_counts.items())
                      if counts.get(cid, 0) != said_n]
            differ += [f'channel {cid} ({self._topic(cid)}): not in the statistics, {n} read'
                       for cid, n in sorted(counts.items())
                       if cid not in statistics.channel_message_counts]
            if differ:
                problems.append('per-channel message counts differ from the summary '
                                'statistics: ' + ', '.join(differ[:4])
                                + (', ...' if len(differ) > 4 else ''))
        if problems:
            notes.append(f'{name}: the data does not match the summary: ' + '; '.join(problems))
