"""MCAP storage backend: indexed reading when the summary is intact, else a full stream scan.

Reads MCAP files from rosbag2, rosbags and satphase. A damaged file (no footer/summary, a
truncated record, a chunk failing its CRC) is read record by record with mcap's
:class:`~mcap.stream_reader.StreamReader` as far as it is readable; the damage is described
in :attr:`McapStorage.damage` instead of raising mid-iteration. Implements
:class:`satphase.io.storage.StorageReader`.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
import zlib
from bisect import bisect_right
from pathlib import Path
from typing import Any, Iterator, Mapping

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from satphase.errors import BagError
from satphase.io.storage import ChannelInfo, RawMessage, log_time_key, parse_bag_info

__all__ = ['MCAP_MAGIC', 'ROSBAG2_METADATA_NAME', 'McapStorage']

#: The 8 bytes an MCAP file starts (and ends) with.
MCAP_MAGIC = b'\x89MCAP0\r\n'
#: The metadata record in which rosbag2's MCAP plugin stores its bag information
#: (key ``serialized_metadata``: the YAML of ``metadata.yaml``'s bagfile information).
ROSBAG2_METADATA_NAME = 'rosbag2'

_LOG_TIME = log_time_key
# Inner chunk records, parsed directly (mcap's per-field reads are slow per message).
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_HEAD = struct.Struct('<HIQQ')   # channel_id, sequence, log_time, publish_time


class McapStorage:
    """An MCAP file opened for reading (raises :class:`BagError` if it is not MCAP at all)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.message_counts: dict[str, int] | None = None
        self.damage: list[str] = []
        self.profile = ''
        self.library = ''
        self._schemas: dict[int, Schema] = {}
        self._watermarks: dict[int, int] | None = None  # chunk end offset -> watermark
        self._buffer: list[RawMessage] | None = None
        try:
            with open(path, 'rb') as f:
                head = f.read(8)
                size = os.fstat(f.fileno()).st_size
        except OSError as err:
            raise BagError(f'cannot open {path}: {err.strerror or err}') from err
        if head != MCAP_MAGIC[:len(head)] or (len(head) < 8 and size > len(head)):
            if head[:4] == b'\x28\xb5\x2f\xfd':
                raise BagError(f'{path} is zstd-compressed (rosbag2 file compression): open '
                               'the rosbag2 folder holding it and its metadata.yaml')
            raise BagError(f'{path} is not an MCAP file (bad magic bytes {head[:8].hex(" ")})')
        if len(head) < 8:
            self.damage.append(f'{path.name}: only {size} bytes, truncated inside the magic')
            self._buffer = []
            return
        if not self._load_summary():
            self._buffer = list(self._scan(None))

    @property
    def channels_complete(self) -> bool:
        """Always True once opened: indexed files declare every channel in the summary, and
        unindexed ones were scanned whole at open."""
        return self._watermarks is not None or self._buffer is not None

    @property
    def bag_info(self) -> Mapping[str, Any] | None:
        """The rosbag2 bag information of the ``rosbag2`` metadata record, or None."""
        record = self.metadata.get(ROSBAG2_METADATA_NAME)
        return parse_bag_info(None if record is None else record.get('serialized_metadata'))

    # ------------------------------------------------------------------ summary

    def _load_summary(self) -> bool:
        """Read the summary section; False if there is none usable (scan the stream)."""
        try:
            with open(self.path, 'rb') as f:
                reader = SeekingReader(f)
                summary = reader.get_summary()
                if summary is None or not summary.chunk_indexes:
                    return False
                header = reader.get_header()
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, struct.error, ValueError, OSError, UnicodeDecodeError,
                StopIteration, KeyError):
            return False
        self.profile, self.library = header.profile, header.library
        self.metadata = metadata
        self._schemas = dict(summary.schemas)
        for channel in summary.channels.values():
            self._add_channel(channel)
        if summary.statistics is not None:
            counts: dict[str, int] = {}
            for cid, n in summary.statistics.channel_message_counts.items():
                info = self.channels.get(cid)
                if info is not None:
                    counts[info.topic] = counts.get(info.topic, 0) + n
            self.message_counts = counts
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        watermarks: dict[int, int] = {}
        following = None
        for chunk in reversed(chunks):
            end = chunk.chunk_start_offset + chunk.chunk_length
            watermarks[end] = following if following is not None else 2**64
            start = chunk.message_start_time
            following = start if following is None else min(following, start)
        self._watermarks = watermarks
        return True

    def _add_channel(self, channel: Channel) -> None:
        schema = self._schemas.get(channel.schema_id)
        self.channels[channel.id] = ChannelInfo(
            topic=channel.topic,
            type_name=schema.name if schema is not None else '',
            message_encoding=channel.message_encoding,
            schema_encoding=schema.encoding if schema is not None else '',
            schema_data=bytes(schema.data) if schema is not None else b'',
            metadata=dict(channel.metadata))

    # ------------------------------------------------------------------ streaming

    def raw(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        """The messages in log-time order (see :meth:`StorageReader.raw`)."""
        if self._buffer is not None:
            if wanted is None:
                return iter(self._buffer)
            return (m for m in self._buffer if m[3] in wanted)
        return self._scan(wanted)

    def _chunk_messages(self, chunk: Chunk, offset: int, wanted: set[Any] | None
                        ) -> list[RawMessage]:
        """Messages of one chunk (sorted by log time, stable); damage noted, never raised."""
        name = self.path.name
        try:
            if chunk.compression == 'zstd':
                import zstandard
                data = zstandard.ZstdDecompressor().decompress(
                    chunk.data, max_output_size=chunk.uncompressed_size)
            elif chunk.compression == 'lz4':
                import lz4.frame
                data = lz4.frame.decompress(chunk.data)
            elif chunk.compression == '':
                data = chunk.data
            else:
                self.damage.append(f'{name}: chunk at byte {offset} uses unsupported '
                                   f'compression {chunk.compression!r}; skipped')
                return []
        except Exception as err:  # zstd/lz4 errors have no common base class
            self.damage.append(f'{name}: chunk at byte {offset} does not decompress '
                               f'({err}); skipped')
            return []
        if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
            self.damage.append(f'{name}: chunk at byte {offset} fails its CRC check; skipped')
            return []
        out: list[RawMessage] = []
        n = len(data)
        pos = 0
        unpack_head = _RECORD_HEAD.unpack_from
        unpack_msg = _MESSAGE_HEAD.unpack_from
        try:
            while pos < n:
                opcode, length = unpack_head(data, pos)
                body = pos + 9
                end = body + length
                if end > n:
                    raise ValueError(f'record of {length} bytes runs past the chunk end')
                if opcode == _OP_MESSAGE:
                    cid, seq, log_time, pub_time = unpack_msg(data, body)
                    if wanted is None or cid in wanted:
                        out.append((log_time, pub_time, seq, cid, data[body + 22:end]))
                elif opcode == _OP_SCHEMA or opcode == _OP_CHANNEL:
                    stream = ReadDataStream(io.BytesIO(data[body:end]))
                    if opcode == _OP_SCHEMA:
                        schema = Schema.read(stream)
                        self._schemas[schema.id] = schema
                    else:
                        channel = Channel.read(stream)
                        if channel.id not in self.channels:
                            self._add_channel(channel)
                pos = end
        except (struct.error, ValueError, McapError, UnicodeDecodeError) as err:
            self.damage.append(f'{name}: chunk at byte {offset} is corrupt inside '
                               f'({err}); kept the {len(out)} messages before it')
        out.sort(key=_LOG_TIME)
        return out

    def _scan(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        """Stream the file record by record; yields in log-time order.

        Indexed: a chunk's messages are released once no later chunk can hold an earlier
        one (the watermark from the chunk index). Unindexed: everything is held and sorted
        at the end of the file (stable, so ties keep file order).
        """
        watermarks = self._watermarks
        indexed = watermarks is not None
        if indexed:
            self.damage.clear()  # found afresh on every pass
        name = self.path.name
        pending: list[RawMessage] = []
        try:
            f = open(self.path, 'rb')  # noqa: SIM115
        except OSError as err:
            raise BagError(f'cannot open {self.path}: {err.strerror or err}') from err
        last_good = 8
        size = os.fstat(f.fileno()).st_size
        saw_footer = False
        with f:
            records = StreamReader(f, emit_chunks=True).records
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except (EndOfFile, InvalidMagic, RecordLengthLimitExceeded, McapError,
                        struct.error, ValueError, UnicodeDecodeError, MemoryError) as err:
                    if isinstance(err, EndOfFile) or f.tell() >= size:
                        self.damage.append(
                            f'{name}: truncated: {size} bytes, the last complete record ends '
                            f'at byte {last_good} (footer and summary missing)')
                    else:
                        self.damage.append(f'{name}: corrupt record after byte {last_good} '
                                           f'({err}); stopped reading there')
                    break
                offset = last_good
                last_good = f.tell()
                if isinstance(record, Chunk):
                    msgs = self._chunk_messages(record, offset, wanted)
                    if not indexed:
                        pending.extend(msgs)
                        continue
                    assert watermarks is not None
                    mark = watermarks.get(last_good, -1)
                    if not pending:
                        if msgs and msgs[-1][0] <= mark:
                            yield from msgs
                            continue
                        pending = msgs
                    elif msgs:
                        pending = list(heapq.merge(pending, msgs, key=_LOG_TIME))
                    cut = bisect_right(pending, mark, key=_LOG_TIME)
                    if cut:
                        yield from pending[:cut]
                        del pending[:cut]
                elif isinstance(record, Message):
                    if wanted is None or record.channel_id in wanted:
                        item = (record.log_time, record.publish_time, record.sequence,
                                record.channel_id, record.data)
                        if pending and pending[-1][0] > item[0]:
                            pending.insert(bisect_right(pending, item[0], key=_LOG_TIME), item)
                        else:
                            pending.append(item)
                elif isinstance(record, Schema):
                    self._schemas[record.id] = record
                elif isinstance(record, Channel):
                    if record.id not in self.channels:
                        self._add_channel(record)
                elif isinstance(record, Metadata):
                    if not indexed:
                        self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Header):
                    self.profile, self.library = record.profile, record.library
                elif isinstance(record, DataEnd):
                    pass
                elif isinstance(record, Footer):
                    saw_footer = True
        if not indexed:
            pending.sort(key=_LOG_TIME)
        if not saw_footer and not self.damage:
            self.damage.append(f'{name}: ends after byte {last_good} without a footer')
        yield from pending
