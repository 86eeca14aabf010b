"""ROS 2 MCAP bags: a crash-safe writer and a damage-tolerant, log-time-ordered reader.

Files follow the rosbag2 MCAP conventions: profile ``ros2``, schema encoding ``ros2msg``
(full rosbag2-style definitions, see :mod:`satphase.io.messages`), message encoding
``cdr``, log/publish times in integer nanoseconds, one sequence counter per channel. They
open in ``ros2 bag``, rosbags, mcap-ros2-support and Foxglove.

Reading accepts a ``.mcap`` file (from rosbag2, rosbags or satphase), a rosbag2 folder
(``metadata.yaml``; mcap or sqlite3 storage) or a ``.db3`` file. A damaged MCAP (no
footer/summary, a truncated record, a chunk failing its CRC) is read record by record with
mcap's :class:`~mcap.stream_reader.StreamReader` as far as it is readable; the damage is
described in :attr:`BagReader.damage` instead of raising mid-iteration.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import heapq
import io
import os
import sqlite3
import struct
import time
import zlib
from bisect import bisect_right
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple

import yaml
from mcap import __version__ as _MCAP_VERSION  # noqa: N812
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from satphase import __version__ as _SATPHASE_VERSION
from satphase.errors import BagError, SatphaseError
from satphase.io._mcap_writer import McapWriter
from satphase.io.messages import DEFINITIONS
from satphase.io.metadata import PARAMETERS_METADATA_NAME

__all__ = [
    'BagMessage', 'BagReader', 'BagWriter', 'ChannelInfo', 'RotatingBagWriter',
    'bag_parameters', 'open_bag', 'parameters_metadata', 'LIBRARY',
]

#: The ``library`` string of the MCAP header of bags satphase writes.
LIBRARY = f'satphase {_SATPHASE_VERSION} (mcap-python {_MCAP_VERSION})'
_MAGIC = b'\x89MCAP0\r\n'
_COMPRESSION = {'zstd': 'zstd', 'lz4': 'lz4', 'none': '', '': ''}
#: Channel metadata written for every topic (rosbag2 reads ``offered_qos_profiles``).
_DEFAULT_CHANNEL_METADATA = {'offered_qos_profiles': '[]'}

# Inner chunk records, parsed directly (mcap's per-field reads are slow per message).
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_HEAD = struct.Struct('<HIQQ')   # channel_id, sequence, log_time, publish_time


@dataclass(frozen=True)
class ChannelInfo:
    """A topic as stored in a bag: its type, schema and channel metadata."""

    topic: str
    type_name: str
    message_encoding: str = 'cdr'
    schema_encoding: str = 'ros2msg'
    schema_data: bytes = b''
    metadata: Mapping[str, str] = field(default_factory=dict)


class BagMessage(NamedTuple):
    """One stored message. Times are integer ns; ``data`` is the serialized (CDR) payload."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int = 0
    sequence: int = 0


# ============================================================================ writing


class BagWriter:
    """Writes a ROS 2 MCAP bag, crash-safe to within about ``flush_interval_s``.

    ``compression``: 'zstd' (default), 'lz4' or 'none'. ``chunk_size``: bytes of
    uncompressed messages per chunk. ``flush_interval_s``: once that much wall-clock time has
    passed since the last flush, the next :meth:`write` finalizes the open chunk and flushes
    the file, so a ``kill -9`` loses at most about one interval of
    messages (``None`` disables time-based flushing). Refuses to replace an existing file
    unless ``overwrite``. Usable as a context manager; :meth:`close` writes the summary.
    The records are written by :class:`satphase.io._mcap_writer.McapWriter` (mcap's record
    classes; a fast path for Message records).
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False,
                 compression: str = 'zstd', chunk_size: int = 1024 * 1024,
                 flush_interval_s: float | None = 0.5, library: str = LIBRARY) -> None:
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression {compression!r} (use 'zstd', 'lz4' or 'none')")
        if chunk_size < 1:
            raise BagError(f'chunk_size must be positive, got {chunk_size}')
        if self.path.is_dir():
            raise BagError(f'{self.path} is a directory, not a bag file path')
        try:
            self._stream = open(self.path, 'wb' if overwrite else 'xb')  # noqa: SIM115
        except FileExistsError as err:
            raise BagError(f"{self.path} exists (use --overwrite to replace it)") from err
        except OSError as err:
            raise BagError(f'cannot create {self.path}: {err.strerror or err}') from err
        try:
            self._writer = McapWriter(self._stream, chunk_size=chunk_size,
                                      compression=_COMPRESSION[compression])
            self._writer.start(profile='ros2', library=library)
        except (ImportError, ValueError, OSError) as err:  # compressor missing; I/O
            self._stream.close()
            raise BagError(f'cannot start writing {self.path}: {err}') from err
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[str, list[Any]] = {}   # topic -> [channel_id, next_seq, type]
        self._flush_interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._closed = False
        self.messages_written = 0

    # ---------------------------------------------------------------- topics & metadata

    def add_topic(self, topic: str, type_name: str, definition: str | bytes | None = None, *,
                  schema_encoding: str = 'ros2msg', message_encoding: str = 'cdr',
                  metadata: Mapping[str, str] | None = None) -> int:
        """Declare a topic; returns its channel id. Adding the same topic twice is a no-op.

        ``definition`` defaults to the built-in one for satphase's types; other types need
        one (a ``ros2msg`` text). ``metadata``: channel metadata (default
        ``offered_qos_profiles: '[]'``).
        """
        self._check_open()
        existing = self._channels.get(topic)
        if existing is not None:
            if existing[2] != type_name:
                raise BagError(f'topic {topic!r} already added with type {existing[2]!r}, '
                               f'not {type_name!r}')
            return int(existing[0])
        if definition is None:
            definition = DEFINITIONS.get(type_name)
            if definition is None:
                raise BagError(f'type {type_name!r} of topic {topic!r} is not built in: '
                               'pass its message definition')
        data = definition.encode('utf-8') if isinstance(definition, str) else bytes(definition)
        key = (type_name, schema_encoding, data)
        schema_id = self._schemas.get(key)  # type: ignore[arg-type]
        try:
            if schema_id is None:
                schema_id = self._writer.register_schema(type_name, schema_encoding, data)
                self._schemas[key] = schema_id  # type: ignore[index]
            channel_id = self._writer.register_channel(
                topic, message_encoding, schema_id,
                dict(_DEFAULT_CHANNEL_METADATA if metadata is None else metadata))
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        self._channels[topic] = [channel_id, 0, type_name]
        return channel_id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Store a named metadata record (string keys and values)."""
        self._check_open()
        for key, value in data.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise BagError(f'metadata {name!r}: keys and values must be str, got '
                               f'{key!r}: {type(value).__name__}')
        try:
            self._writer.add_metadata(name, dict(data))
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err

    # ---------------------------------------------------------------- messages

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Append one serialized message on a declared topic (times in integer ns)."""
        channel = self._channels.get(topic)
        if channel is None:
            raise BagError(f'topic {topic!r} was not added to {self.path}')
        if self._closed:
            raise BagError(f'{self.path} is closed')
        seq = channel[1]
        channel[1] = seq + 1
        try:
            self._writer.add_message(
                channel[0], log_time_ns, data,
                log_time_ns if publish_time_ns is None else publish_time_ns, seq)
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        except (struct.error, TypeError) as err:
            raise BagError(f'bad message on {topic!r} (log time {log_time_ns!r}): {err}') from err
        self.messages_written += 1
        if self._flush_interval is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval:
                self.flush()

    def write_raw(self, channel_id: int, log_time_ns: int, publish_time_ns: int,
                  sequence: int, data: bytes) -> None:
        """Append a message by channel id with its own sequence number (fast copy path)."""
        try:
            self._writer.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        self.messages_written += 1
        if self._flush_interval is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval:
                self.flush()

    def flush(self) -> None:
        """Finalize the open chunk and flush the file (what survives a crash)."""
        self._check_open()
        try:
            self._writer.flush()
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        self._last_flush = time.monotonic()

    @property
    def topics(self) -> dict[str, str]:
        """topic -> type name of the declared topics."""
        return {topic: ch[2] for topic, ch in self._channels.items()}

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        except OSError as err:
            raise BagError(f'cannot finish {self.path}: {err.strerror or err}') from err
        finally:
            self._stream.close()

    def discard(self) -> None:
        """Abandon the bag: close it quietly and delete the file (a failed replay or
        recovery must not leave a half-written output that looks finished)."""
        try:
            self.close()
        except SatphaseError:
            pass
        try:
            self.path.unlink()
        except OSError:
            pass

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.path} is closed')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RotatingBagWriter:
    """A :class:`BagWriter` that splits into ``stem_0.mcap``, ``stem_1.mcap``, ...

    A new file starts before a message once the current one holds about ``max_bytes``
    bytes (messages' payload sizes) or spans ``max_duration_s`` of log time. Every file gets
    every declared topic and metadata record, so each one is a complete bag by itself.
    ``path`` names the stem: ``out/run.mcap`` gives ``out/run_0.mcap``, ...
    """

    def __init__(self, path: str | os.PathLike[str], *, max_bytes: int | None = None,
                 max_duration_s: float | None = None, **writer_options: Any) -> None:
        if max_bytes is None and max_duration_s is None:
            raise BagError('RotatingBagWriter needs max_bytes and/or max_duration_s')
        if (max_bytes is not None and max_bytes <= 0) or (
                max_duration_s is not None and max_duration_s <= 0):
            raise BagError('max_bytes and max_duration_s must be positive')
        base = Path(path)
        self._stem = base.with_suffix('') if base.suffix == '.mcap' else base
        self._max_bytes = max_bytes
        self._max_duration_ns = None if max_duration_s is None else int(max_duration_s * 1e9)
        self._options = writer_options
        self._topics: list[tuple[tuple[Any, ...], dict[str, Any]]] = []
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self.paths: list[Path] = []
        self._writer: BagWriter | None = None
        self._bytes = 0
        self._first_ns: int | None = None
        self._open_next()

    def _open_next(self) -> None:
        if self._writer is not None:
            self._writer.close()
        path = self._stem.parent / f'{self._stem.name}_{len(self.paths)}.mcap'
        self._writer = BagWriter(path, **self._options)
        self.paths.append(path)
        for args, kwargs in self._topics:
            self._writer.add_topic(*args, **kwargs)
        for name, data in self._metadata:
            self._writer.add_metadata(name, data)
        self._bytes = 0
        self._first_ns = None

    @property
    def current(self) -> BagWriter:
        """The file being written."""
        assert self._writer is not None
        return self._writer

    def add_topic(self, topic: str, type_name: str, definition: str | bytes | None = None,
                  **kwargs: Any) -> None:
        """Declare a topic in this and every later file (see :meth:`BagWriter.add_topic`)."""
        self.current.add_topic(topic, type_name, definition, **kwargs)
        self._topics.append(((topic, type_name, definition), kwargs))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Store a metadata record in this and every later file."""
        self.current.add_metadata(name, data)
        self._metadata.append((name, dict(data)))

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Append a message, starting the next file first if a limit is reached."""
        if self._first_ns is not None and (
                (self._max_bytes is not None and self._bytes >= self._max_bytes)
                or (self._max_duration_ns is not None
                    and log_time_ns - self._first_ns >= self._max_duration_ns)):
            self._open_next()
        if self._first_ns is None:
            self._first_ns = log_time_ns
        self.current.write(topic, log_time_ns, data, publish_time_ns)
        self._bytes += len(data) + 31

    def flush(self) -> None:
        """Flush the current file."""
        self.current.flush()

    def close(self) -> None:
        """Close the current file."""
        self.current.close()

    def __enter__(self) -> RotatingBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parameters_metadata(parameters: Mapping[str, Any]) -> dict[str, str]:
    """The ``satphase.parameters`` metadata record of a flat parameter dict."""
    plain = {k: (list(v) if isinstance(v, tuple) else v) for k, v in parameters.items()}
    try:
        text = yaml.safe_dump(plain, sort_keys=True, default_flow_style=None)
    except yaml.YAMLError as err:
        raise BagError(f'parameters cannot be stored as YAML: {err}') from err
    return {'yaml': text}


def bag_parameters(reader: BagReader) -> dict[str, Any] | None:
    """The flat parameter dict stored in a bag (``satphase.parameters``), or None."""
    record = reader.metadata.get(PARAMETERS_METADATA_NAME)
    if record is None or 'yaml' not in record:
        return None
    try:
        value = yaml.safe_load(record['yaml'])
    except yaml.YAMLError as err:
        raise BagError(f'{reader.path}: stored parameters are not valid YAML: {err}') from err
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise BagError(f'{reader.path}: stored parameters are not a mapping')
    return value


# ============================================================================ reading

# A raw message inside the reader: (log_time, publish_time, sequence, channel key, data).
_Raw = tuple[int, int, int, Any, bytes]
_LOG_TIME = itemgetter(0)


class _Source:
    """One storage file of a bag."""

    path: Path
    channels: dict[Any, ChannelInfo]
    metadata: dict[str, dict[str, str]]
    counts: dict[str, int] | None
    damage: list[str]
    profile: str
    library: str

    def raw(self, wanted: set[Any] | None) -> Iterator[_Raw]:
        raise NotImplementedError


class _McapSource(_Source):
    """An MCAP file: indexed reading when the summary is intact, else a full stream scan."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.channels = {}
        self.metadata = {}
        self.counts = None
        self.damage = []
        self.profile = ''
        self.library = ''
        self._schemas: dict[int, Schema] = {}
        self._watermarks: dict[int, int] | None = None  # chunk end offset -> watermark
        self._buffer: list[_Raw] | None = None
        try:
            with open(path, 'rb') as f:
                head = f.read(8)
                size = os.fstat(f.fileno()).st_size
        except OSError as err:
            raise BagError(f'cannot open {path}: {err.strerror or err}') from err
        if head != _MAGIC[:len(head)] or (len(head) < 8 and size > len(head)):
            raise BagError(f'{path} is not an MCAP file (bad magic bytes {head[:8].hex(" ")})')
        if len(head) < 8:
            self.damage.append(f'{path.name}: only {size} bytes, truncated inside the magic')
            self._buffer = []
            return
        if not self._load_summary():
            self._buffer = list(self._scan(None))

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
            self.counts = counts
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

    def raw(self, wanted: set[Any] | None) -> Iterator[_Raw]:
        if self._buffer is not None:
            if wanted is None:
                return iter(self._buffer)
            return (m for m in self._buffer if m[3] in wanted)
        return self._scan(wanted)

    def _chunk_messages(self, chunk: Chunk, offset: int, wanted: set[Any] | None
                        ) -> list[_Raw]:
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
        out: list[_Raw] = []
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

    def _scan(self, wanted: set[Any] | None) -> Iterator[_Raw]:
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
        pending: list[_Raw] = []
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


class _SqliteSource(_Source):
    """A rosbag2 sqlite3 (.db3) file, read with the standard library."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.channels = {}
        self.metadata = {}
        self.damage = []
        self.profile = 'ros2'
        self.library = 'rosbag2 sqlite3'
        try:
            con = sqlite3.connect(f'file:{path}?mode=ro', uri=True)
            try:
                rows = con.execute('SELECT id, name, type, serialization_format FROM topics'
                                   ).fetchall()
                definitions: dict[str, tuple[str, bytes]] = {}
                try:
                    for type_name, encoding, text in con.execute(
                            'SELECT topic_type, encoding, encoded_message_definition '
                            'FROM message_definitions'):
                        definitions[type_name] = (encoding, (text or '').encode('utf-8'))
                except sqlite3.Error:
                    pass
                counts = dict(con.execute(
                    'SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id').fetchall())
            finally:
                con.close()
        except sqlite3.Error as err:
            raise BagError(f'{path} is not a readable rosbag2 sqlite3 file: {err}') from err
        self.counts = {}
        for tid, topic, type_name, fmt in rows:
            encoding, data = definitions.get(type_name, ('', b''))
            if not data and type_name in DEFINITIONS:
                encoding, data = 'ros2msg', DEFINITIONS[type_name].encode('utf-8')
            self.channels[tid] = ChannelInfo(topic, type_name, fmt or 'cdr',
                                             encoding or 'ros2msg', data, {})
            self.counts[topic] = counts.get(tid, 0)

    def raw(self, wanted: set[Any] | None) -> Iterator[_Raw]:
        try:
            con = sqlite3.connect(f'file:{self.path}?mode=ro', uri=True)
        except sqlite3.Error as err:
            raise BagError(f'cannot open {self.path}: {err}') from err
        try:
            cursor = con.execute(
                'SELECT timestamp, topic_id, data FROM messages ORDER BY timestamp, id')
            for stamp, tid, data in cursor:
                if wanted is None or tid in wanted:
                    yield (stamp, stamp, 0, tid, bytes(data))
        except sqlite3.Error as err:
            self.damage.append(f'{self.path.name}: sqlite read failed ({err}); stopped')
        finally:
            con.close()


class BagReader:
    """A bag opened for reading (see :func:`open_bag`).

    ``topics``: topic -> type name. ``metadata``: name -> {key: value}. ``messages()``
    yields :class:`BagMessage` in log-time order (ties keep file order). After iterating,
    ``damage`` describes what was unreadable (None if the bag is clean) and
    ``messages_read`` counts the messages yielded.
    """

    def __init__(self, path: Path, sources: list[_Source]) -> None:
        self.path = path
        self._sources = sources
        self.messages_read = 0
        self._channels: dict[str, ChannelInfo] = {}
        for source in sources:
            for info in source.channels.values():
                self._channels.setdefault(info.topic, info)

    @property
    def files(self) -> list[Path]:
        """The storage files, in reading order."""
        return [s.path for s in self._sources]

    @property
    def channels(self) -> dict[str, ChannelInfo]:
        """topic -> :class:`ChannelInfo` (type, schema, channel metadata)."""
        self._refresh_channels()
        return dict(self._channels)

    @property
    def topics(self) -> dict[str, str]:
        """topic -> type name (e.g. 'geometry_msgs/msg/InertiaStamped')."""
        self._refresh_channels()
        return {t: c.type_name for t, c in self._channels.items()}

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records: name -> {key: value} (later files override earlier)."""
        out: dict[str, dict[str, str]] = {}
        for source in self._sources:
            out.update(source.metadata)
        return out

    @property
    def message_counts(self) -> dict[str, int] | None:
        """topic -> message count from the index, or None if some file has no index."""
        out: dict[str, int] = {}
        for source in self._sources:
            if source.counts is None:
                return None
            for topic, n in source.counts.items():
                out[topic] = out.get(topic, 0) + n
        return out

    @property
    def profile(self) -> str:
        """The MCAP header profile of the first file ('ros2' for rosbag2 bags)."""
        return self._sources[0].profile if self._sources else ''

    @property
    def library(self) -> str:
        """The MCAP header library string of the first file."""
        return self._sources[0].library if self._sources else ''

    @property
    def damage(self) -> str | None:
        """Human-readable description of unreadable parts, or None if clean (so far)."""
        notes = [note for s in self._sources for note in s.damage]
        return '; '.join(notes) if notes else None

    def _refresh_channels(self) -> None:
        for source in self._sources:
            for info in source.channels.values():
                self._channels.setdefault(info.topic, info)

    def raw_messages(self, topics: Iterable[str] | None = None
                     ) -> Iterator[tuple[ChannelInfo, int, int, int, bytes]]:
        """(channel, log_time_ns, publish_time_ns, sequence, data), log-time order.

        The fast path under :meth:`messages` (no per-message object beyond a tuple).
        """
        wanted_topics = None if topics is None else set(topics)
        streams = []
        for source in self._sources:
            streams.append(self._source_stream(source, wanted_topics))
        stream: Iterable[tuple[Any, ...]]
        if len(streams) == 1:
            stream = streams[0]
        else:
            stream = heapq.merge(*streams, key=itemgetter(1))
        count = 0
        try:
            for item in stream:
                count += 1
                yield item
        finally:
            self.messages_read += count

    def _source_stream(self, source: _Source, wanted_topics: set[str] | None
                       ) -> Iterator[tuple[ChannelInfo, int, int, int, bytes]]:
        channels = source.channels
        wanted = None
        if wanted_topics is not None:
            wanted = {cid for cid, info in channels.items() if info.topic in wanted_topics}
            if isinstance(source, _McapSource) and source._watermarks is None \
                    and source._buffer is None:
                wanted = None  # channels are only known while scanning
        unknown = ChannelInfo('', '')
        for log_time, pub_time, seq, cid, data in source.raw(wanted):
            info = channels.get(cid, unknown)
            if wanted_topics is not None and info.topic not in wanted_topics:
                continue
            yield info, log_time, pub_time, seq, data

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The messages (all, or of ``topics``) in log-time order, stable by file order."""
        for info, log_time, pub_time, seq, data in self.raw_messages(topics):
            yield BagMessage(info.topic, info.type_name, log_time, data, pub_time, seq)

    def close(self) -> None:
        """Nothing to release (files are opened per iteration); for symmetry."""

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _rosbag2_folder(path: Path) -> list[Path]:
    meta = path / 'metadata.yaml'
    if not meta.is_file():
        files = sorted(path.glob('*.mcap')) or sorted(path.glob('*.db3'))
        if not files:
            raise BagError(f'{path} is a folder without metadata.yaml or bag files')
        return files
    try:
        info = yaml.safe_load(meta.read_text(encoding='utf-8'))
        info = info['rosbag2_bagfile_information']
        relative = info.get('relative_file_paths') or []
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as err:
        raise BagError(f'{meta} is not a rosbag2 metadata file: {err}') from err
    files = []
    for name in relative:
        candidate = path / str(name)
        if not candidate.exists():
            # rosbag2 may list compressed names (.zstd) or bare names; try siblings.
            alternatives = [path / Path(str(name)).name]
            candidate = next((a for a in alternatives if a.exists()), candidate)
        if not candidate.exists():
            raise BagError(f'{path}: storage file {name} listed in metadata.yaml is missing')
        files.append(candidate)
    if not files:
        raise BagError(f'{meta} lists no storage files')
    return files


def open_bag(path: str | os.PathLike[str]) -> BagReader:
    """Open a bag: an ``.mcap`` file, a ``.db3`` file or a rosbag2 folder.

    Raises :class:`BagError` if it does not exist or is not a bag at all; damage is not an
    error (see :attr:`BagReader.damage`).
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p} does not exist')
    files = _rosbag2_folder(p) if p.is_dir() else [p]
    sources: list[_Source] = []
    for file in files:
        if file.suffix == '.db3':
            sources.append(_SqliteSource(file))
        else:
            sources.append(_McapSource(file))
    return BagReader(p, sources)
