"""A chunked, indexed MCAP writer with a fast per-message path.

Same file layout as mcap-python's :class:`mcap.writer.Writer` (magic, Header, chunks each
followed by their MessageIndex records, Metadata, DataEnd, a summary with schemas,
channels, statistics, chunk and metadata indexes and summary offsets, the Footer with the
summary CRC, magic). Every record except Message is serialized by mcap's own record classes
(:mod:`mcap.records`); Message records are packed here with one precompiled ``struct``,
because mcap-python spends several microseconds building each one and the replay writes
tens of thousands per second.

Schema and Channel records go to the data section at once (not into the open chunk), so a
file cut short by a crash still declares every channel before its first chunk.
"""

from __future__ import annotations

import operator
import struct
import zlib
from collections.abc import Sequence
from typing import IO, Any, Mapping

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

from satphase.io.storage import distinct_ids

__all__ = ['MAGIC', 'MESSAGE_HEAD_SIZE', 'McapWriter', 'message_heads']

MAGIC = b'\x89MCAP0\r\n'
_MESSAGE = struct.Struct('<BQHIQQ')   # opcode, record length, channel, sequence, log, publish
_FOOTER_HEAD = struct.Struct('<BQQQ')
#: A Message record's head (as ``_MESSAGE``) as a numpy record, for many messages at once.
_MESSAGE_HEAD = np.dtype([('opcode', 'u1'), ('length', '<u8'), ('channel', '<u2'),
                          ('sequence', '<u4'), ('log_time', '<u8'), ('publish_time', '<u8')])
_MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.itemsize
#: Bytes of a Message record before its payload (31).
MESSAGE_HEAD_SIZE = _MESSAGE_HEAD_SIZE
_MESSAGE_INDEX_HEAD = struct.Struct('<BQHI')   # opcode, record length, channel, records length
_INDEX_ENTRY = np.dtype([('log_time', '<u8'), ('offset', '<u8')])
_U64_LIMIT = 2**64
#: add_messages of at most this many messages: add_message of each (the same bytes; a block
#: of one's copy and outputs: satphase.io.writer's few).
_FEW_MESSAGES = 16
_U32_LIMIT = 2**32
#: A column of add_messages: an integer array, or (a few messages) a sequence of ints.
Ints = np.ndarray[Any, Any] | Sequence[int]


def message_heads(channel_id: int, size: int, sequences: np.ndarray[Any, Any],
                  times: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """(N, 31) bytes: the heads of the Message records :meth:`McapWriter.add_messages` writes
    for N messages of ``size`` bytes on ``channel_id`` with these ``sequences``, logged and
    published at ``times``. Laid right before the payloads in the data given to it, such
    records are copied as one slice, not a head and a payload each (a wrong guess costs only
    that: the heads in the data are compared with the records', byte for byte)."""
    heads = _heads(len(times), channel_id, size, sequences, times, times)
    rows: np.ndarray[Any, Any] = heads.view(np.uint8).reshape(len(times), _MESSAGE_HEAD_SIZE)
    return rows


def _heads(count: int, channels: Any, sizes: Any, sequences: Any, log_times: Any,
           publish_times: Any) -> np.ndarray[Any, Any]:
    """``count`` Message record heads (``_MESSAGE_HEAD``), each field one value for all or
    one per record."""
    heads = np.empty(count, dtype=_MESSAGE_HEAD)
    heads['opcode'] = 5
    heads['length'] = 22 + sizes
    heads['channel'] = channels
    heads['sequence'] = sequences
    heads['log_time'] = log_times
    heads['publish_time'] = publish_times
    return heads


def _message_index(channel_id: int, records: list[Any]) -> bytes:
    """A MessageIndex record (as mcap's ``MessageIndex.write``) of ``records``: (log time,
    chunk offset) tuples of :meth:`McapWriter.add_message` and arrays of
    :meth:`McapWriter.add_messages`, in order."""
    pieces = [np.array(records, dtype=_INDEX_ENTRY)] if all(
        type(entry) is tuple for entry in records) else [
        entry if type(entry) is not tuple else np.array([entry], dtype=_INDEX_ENTRY)
        for entry in records]
    entries = np.concatenate(pieces) if len(pieces) > 1 else pieces[0]
    return _MESSAGE_INDEX_HEAD.pack(7, 6 + 16 * len(entries), channel_id,
                                    16 * len(entries)) + entries.tobytes()


class McapWriter:
    """Writes MCAP to a binary stream. ``compression``: 'zstd', 'lz4' or ''."""

    def __init__(self, stream: IO[bytes], chunk_size: int = 1024 * 1024,
                 compression: str = 'zstd') -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        if compression == 'zstd':
            import zstandard
            self._compress: Any = zstandard.ZstdCompressor().compress
        elif compression == 'lz4':
            import lz4.frame
            self._compress = lz4.frame.compress
        elif compression == '':
            self._compress = None
        else:
            raise ValueError(f'unsupported compression {compression!r}')
        self._compression = compression
        self._pos = 0
        self._data_crc = 0   # CRC-32 of every byte written (the data section's, at DataEnd)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._metadata_count = 0
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[Any]] = {}
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_messages = 0

    # ------------------------------------------------------------------ low level

    def _write(self, data: bytes | bytearray) -> None:
        self._stream.write(data)
        self._pos += len(data)
        self._data_crc = zlib.crc32(data, self._data_crc)

    def _record(self, record: Any) -> tuple[int, int]:
        """Write one mcap record object; (offset, length)."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()  # type: ignore[no-untyped-call]
        offset = self._pos
        self._write(data)
        return offset, len(data)

    # ------------------------------------------------------------------ API

    def start(self, profile: str, library: str) -> None:
        """Magic and the Header record."""
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A new schema id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        """A new channel id (1, 2, ...)."""
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata))
        self._channels[channel.id] = channel
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int) -> None:
        """Append a Message record to the open chunk (finalized past ``chunk_size``)."""
        chunk = self._chunk
        if self._chunk_messages:
            if log_time < self._chunk_start:
                self._chunk_start = log_time
            elif log_time > self._chunk_end:
                self._chunk_end = log_time
        else:
            self._chunk_start = self._chunk_end = log_time
        index = self._chunk_index.get(channel_id)
        if index is None:
            if channel_id not in self._channels:
                raise ValueError(f'unknown channel id {channel_id}')
            index = self._chunk_index[channel_id] = []
        index.append((log_time, len(chunk)))
        chunk += _MESSAGE.pack(5, 22 + len(data), channel_id, sequence, log_time, publish_time)
        chunk += data
        self._chunk_messages += 1
        self._counts[channel_id] += 1
        if len(chunk) >= self._chunk_size:
            self._finalize_chunk()

    def add_messages(self, channel_ids: Ints, log_times: Ints, publish_times: Ints,
                     sequences: Ints, data: bytes | bytearray | memoryview, starts: Ints,
                     ends: Ints) -> None:
        """Append many Message records at once: message ``i`` on ``channel_ids[i]`` with
        ``data[starts[i]:ends[i]]``. The file is byte for byte what as many
        :meth:`add_message` calls in this order write (the same chunks, indexes and
        statistics); no Python object is made per message.

        Raises ValueError for an unknown channel or a time, sequence or size out of its
        field's range (before anything is appended).
        """
        count = len(channel_ids)
        if count == 0:
            return
        if count <= _FEW_MESSAGES and self._add_few(channel_ids, log_times, publish_times,
                                                    sequences, data, starts, ends):
            return
        channels = np.asarray(channel_ids, dtype=np.int64)
        logs = np.asarray(log_times)
        publishes = np.asarray(publish_times)
        seqs = np.asarray(sequences)
        first_at = np.asarray(starts, dtype=np.int64)
        sizes = np.asarray(ends, dtype=np.int64) - first_at
        for name, values, limit in (('log time', logs, _U64_LIMIT),
                                    ('publish time', publishes, _U64_LIMIT),
                                    ('sequence', seqs, _U32_LIMIT)):
            if values.dtype.kind not in 'iu' or (len(values) and (
                    (values.dtype.kind == 'i' and values.min() < 0)
                    or int(values.max()) >= limit)):
                raise ValueError(f'a {name} out of range in {name}s {values!r}')
        if (sizes < 0).any() or (len(first_at) and (
                first_at.min() < 0 or int((first_at + sizes).max()) > len(data))):
            raise ValueError('a message runs outside the data given')
        unknown = set(distinct_ids(channels)[0].tolist()) - set(self._channels)
        if unknown:
            raise ValueError(f'unknown channel id {min(unknown)}')
        heads = _heads(count, channels, sizes, seqs, logs, publishes)
        record_sizes = _MESSAGE_HEAD_SIZE + sizes
        # Each record: its head (a slice of the heads' bytes), then its payload (a memoryview
        # slice of ``data``), joined (no per-byte index). Records whose bytes already lie in
        # ``data`` one after the other (copies of an input chunk's records: the same head
        # right before each payload) are one slice of it.
        head_bytes = heads.tobytes()
        payloads = memoryview(data).cast('B') if isinstance(data, memoryview) \
            else memoryview(data)
        payload_ends = first_at + sizes
        follows = np.zeros(count, dtype=np.bool_)   # record i continues record i - 1 in data
        if count > 1:
            after = payload_ends[:-1]
            candidates = np.flatnonzero((first_at[1:] == after + _MESSAGE_HEAD_SIZE)
                                        & (after >= 0)) + 1
            if len(candidates):
                windows = np.lib.stride_tricks.sliding_window_view(
                    np.frombuffer(payloads, dtype=np.uint8), _MESSAGE_HEAD_SIZE)
                rows = heads.view(np.uint8).reshape(count, _MESSAGE_HEAD_SIZE)
                same = (windows[payload_ends[candidates - 1]] == rows[candidates]).all(axis=1)
                follows[candidates[same]] = True
        run_starts = np.flatnonzero(~follows)
        done = 0
        while done < count:
            # The records up to the one that fills the open chunk (add_message's rule).
            filled = len(self._chunk) + np.cumsum(record_sizes[done:])
            over = int(np.searchsorted(filled, self._chunk_size, side='left'))
            stop = min(count, done + over + 1)
            part = slice(done, stop)
            chunk_at = len(self._chunk) + np.concatenate(
                ([0], np.cumsum(record_sizes[part])[:-1]))
            self._index_messages(channels[part], logs[part], chunk_at)
            # The runs of records in this part: from each start to the next (or the part's end).
            firsts = run_starts[(run_starts > done) & (run_starts < stop)].tolist()
            pieces: list[bytes | memoryview] = []
            add = pieces.append
            runs = [done] + firsts
            for first, start, end in zip(runs, first_at[runs].tolist(),
                                         payload_ends[np.array(firsts + [stop]) - 1].tolist()):
                add(head_bytes[first * _MESSAGE_HEAD_SIZE:(first + 1) * _MESSAGE_HEAD_SIZE])
                add(payloads[start:end])
            self._chunk += b''.join(pieces)
            if len(self._chunk) >= self._chunk_size:
                self._finalize_chunk()
            done = stop

    def _add_few(self, channel_ids: Any, log_times: Any, publish_times: Any, sequences: Any,
                 data: bytes | bytearray | memoryview, starts: Any, ends: Any) -> bool:
        """add_messages of a few messages (a block of one, live or the per-message
        replay): add_message of each, the same bytes, without the arrays' set-up. False
        (nothing appended) where a value is not a plain in-range int or a message runs
        outside ``data``: add_messages then judges them (and raises)."""
        try:
            rows = [(operator.index(channel_ids[i]), operator.index(log_times[i]),
                     operator.index(publish_times[i]), operator.index(sequences[i]),
                     operator.index(starts[i]), operator.index(ends[i]))
                    for i in range(len(channel_ids))]
        except TypeError:
            return False
        size = len(memoryview(data).cast('B')) if isinstance(data, memoryview) else len(data)
        channels = self._channels
        for channel, log, publish, sequence, start, end in rows:
            if not (0 <= log < _U64_LIMIT and 0 <= publish < _U64_LIMIT and
                    0 <= sequence < _U32_LIMIT and 0 <= start <= end <= size and
                    channel in channels):
                return False
        payloads = memoryview(data).cast('B') if isinstance(data, memoryview) \
            else memoryview(data)
        for channel, log, publish, sequence, start, end in rows:
            self.add_message(channel, log, bytes(payloads[start:end]), publish, sequence)
        return True

    def _index_messages(self, channels: np.ndarray[Any, Any], logs: np.ndarray[Any, Any],
                        chunk_at: np.ndarray[Any, Any]) -> None:
        """The chunk's times, message index and counts for messages appended in bulk."""
        low, high = int(logs.min()), int(logs.max())
        if self._chunk_messages:
            self._chunk_start = min(self._chunk_start, low)
            self._chunk_end = max(self._chunk_end, high)
        else:
            self._chunk_start, self._chunk_end = low, high
        ids, counts = distinct_ids(channels)
        masks = [channels == cid for cid in ids.tolist()]
        # Each channel in the order of its first message here.
        firsts = [int(mask.argmax()) for mask in masks]
        for k in sorted(range(len(masks)), key=firsts.__getitem__):
            cid, n, mask = int(ids[k]), int(counts[k]), masks[k]
            entries = np.empty(n, dtype=_INDEX_ENTRY)
            entries['log_time'] = logs[mask]
            entries['offset'] = chunk_at[mask]
            self._chunk_index.setdefault(cid, []).append(entries)
            self._counts[cid] += n
        self._chunk_messages += len(channels)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A Metadata record (data section), indexed in the summary."""
        offset, length = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._metadata_count += 1

    def flush(self) -> None:
        """Finalize the open chunk and flush the stream."""
        self._finalize_chunk()
        self._stream.flush()

    def _finalize_chunk(self) -> None:
        n = self._chunk_messages
        if not n:
            return
        raw = bytes(self._chunk)
        data = self._compress(raw) if self._compress is not None else raw
        if self._message_count == 0:
            self._start_time, self._end_time = self._chunk_start, self._chunk_end
        else:
            self._start_time = min(self._start_time, self._chunk_start)
            self._end_time = max(self._end_time, self._chunk_end)
        self._message_count += n
        chunk = Chunk(compression=self._compression, data=data,
                      message_start_time=self._chunk_start, message_end_time=self._chunk_end,
                      uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw))
        chunk_offset, chunk_length = self._record(chunk)
        index_start = self._pos
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        at = 0
        for channel_id, records in self._chunk_index.items():
            offsets[channel_id] = index_start + at
            part = _message_index(channel_id, records)
            parts.append(part)
            at += len(part)
        indexes = b''.join(parts)
        self._write(indexes)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length,
            message_index_offsets=offsets, message_index_length=len(indexes),
            compression=self._compression, compressed_size=len(data),
            uncompressed_size=len(raw)))
        self._chunk = bytearray()
        self._chunk_index = {}
        self._chunk_messages = 0

    def finish(self) -> None:
        """Close the data section, write the summary, footer and magic (stream left open)."""
        self._finalize_chunk()
        self._record(DataEnd(data_section_crc=self._data_crc))
        summary_start = self._pos
        builder = RecordBuilder()
        groups: list[SummaryOffset] = []

        def group(opcode: int, records: list[Any]) -> None:
            start = builder.count
            for record in records:
                record.write(builder)
            groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                        group_length=builder.count - start))

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=0, channel_count=len(self._channels),
            channel_message_counts=dict(self._counts), chunk_count=len(self._chunk_indexes),
            message_count=self._message_count, message_end_time=self._end_time,
            message_start_time=self._start_time, metadata_count=self._metadata_count,
            schema_count=len(self._schemas))])
        group(Opcode.CHUNK_INDEX, list(self._chunk_indexes))
        group(Opcode.METADATA_INDEX, list(self._metadata_indexes))
        offsets_start = summary_start + builder.count
        for offset in groups:
            offset.write(builder)
        summary = builder.end()  # type: ignore[no-untyped-call]
        crc = zlib.crc32(summary)
        crc = zlib.crc32(_FOOTER_HEAD.pack(Opcode.FOOTER, 20, summary_start, offsets_start), crc)
        self._write(summary)
        self._record(Footer(summary_start=summary_start, summary_offset_start=offsets_start,
                            summary_crc=crc))
        self._write(MAGIC)
        self._stream.flush()
