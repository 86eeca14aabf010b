"""Valid MCAP files built record by record, in every layout the specification allows.

    from mcap_variants import Content, Layout, build

:func:`build` writes a :class:`Content` (schemas, channels, messages in file order,
attachments, metadata records) in a :class:`Layout`: with or without chunks (none, zstd or lz4
compression, messages out of log-time order inside a chunk), each CRC written or 0 ("not
written"), a summary or none, and in it each optional group (repeated schemas, repeated
channels, statistics, chunk, message, attachment and metadata indexes, summary offsets) or
not, padding at the end of every record that may be extended, records of unknown opcodes in
the data section and inside chunks, the data section closed by a DataEnd record or not (the
"empty file" of the specification's diagrams is a header and a footer).

It is independent of satphase's reader: the layout rules are the specification's
(https://mcap.dev/spec), and the test suite checks every variant with mcap's own reader. The
fuzzer (tools/fuzz.py) mutates its variants and expects them to read clean.
"""

from __future__ import annotations

import dataclasses
import random
import struct
import zlib
from typing import Any, Iterable, Mapping

__all__ = ['MAGIC', 'UNKNOWN_OPCODES', 'Content', 'Layout', 'build', 'expected_messages',
           'expected_topics', 'layout_from_json', 'random_layout']

MAGIC = b'\x89MCAP0\r\n'
_OP = {'header': 0x01, 'footer': 0x02, 'schema': 0x03, 'channel': 0x04, 'message': 0x05,
       'chunk': 0x06, 'message_index': 0x07, 'chunk_index': 0x08, 'attachment': 0x09,
       'attachment_index': 0x0A, 'statistics': 0x0B, 'metadata': 0x0C,
       'metadata_index': 0x0D, 'summary_offset': 0x0E, 'data_end': 0x0F}
#: Opcodes the specification does not define: 0x10-0x7F are reserved for it, 0x80-0xFF for
#: applications; a reader skips both.
UNKNOWN_OPCODES = (0x10, 0x42, 0x80, 0xFF)

Schema = tuple[int, str, str, bytes]                     # id, name, encoding, data
Channel = tuple[int, int, str, str, dict[str, str]]      # id, schema id, topic, encoding, meta
Message = tuple[int, int, int, int, bytes]               # channel, sequence, log, publish, data
Attachment = tuple[int, int, str, str, bytes]            # log, create, name, media type, data


@dataclasses.dataclass(frozen=True)
class Content:
    """What a file holds; ``messages`` in file order (log times in any order)."""

    schemas: tuple[Schema, ...] = ()
    channels: tuple[Channel, ...] = ()
    messages: tuple[Message, ...] = ()
    attachments: tuple[Attachment, ...] = ()
    metadata: tuple[tuple[str, dict[str, str]], ...] = ()
    profile: str = 'ros2'
    library: str = 'mcap_variants'


@dataclasses.dataclass(frozen=True)
class Layout:
    """How :func:`build` writes a :class:`Content`; every choice is legal."""

    chunk_messages: int = 4        # messages per chunk; 0: no chunks
    compression: str = ''          # '', 'zstd', 'lz4'
    chunk_crc: bool = True         # uncompressed_crc of chunks (and the attachments' CRC)
    data_crc: bool = True          # DataEnd's data_section_crc
    summary_crc: bool = True       # the footer's summary_crc
    summary: bool = True           # a summary section at all
    repeat_schemas: bool = True
    repeat_channels: bool = True
    statistics: bool = True
    channel_counts: bool = True    # the statistics' per-channel counts (else "not available")
    chunk_index: bool = True
    message_index: bool = True
    attachment_index: bool = True
    metadata_index: bool = True
    summary_offsets: bool = True
    definitions_in_chunks: bool = True   # schemas and channels inside the chunk using them
    padding: int = 0               # bytes appended to every record that may be extended
    unknown_records: bool = False  # records of unknown opcodes in the data and in chunks
    data_end: bool = True          # False: the data section ends at the footer
    out_of_order: bool = False     # each chunk's (or the file's) log times written last first
    repeat_chunks: bool = False    # each chunk written twice, both in the chunk index (its
    #                                messages are then in the file twice: not a rewrite)


def layout_from_json(fields: Mapping[str, Any]) -> Layout:
    return Layout(**dict(fields))


def random_layout(rng: random.Random) -> Layout:
    """A random legal layout of the same messages (each choice independent; chunks are not
    repeated)."""
    flags = {f.name: rng.random() < 0.5 for f in dataclasses.fields(Layout)
             if f.type in ('bool', bool) and f.name != 'repeat_chunks'}
    return Layout(**flags, chunk_messages=rng.choice((0, 1, 3, 7, 1000)),
                  compression=rng.choice(('', 'zstd', 'lz4')),
                  padding=rng.choice((0, 0, 1, 7, 32)))


def expected_topics(content: Content) -> dict[str, str]:
    """topic -> type name (its schema's name, '' without a schema)."""
    names = {s[0]: s[1] for s in content.schemas}
    return {c[2]: names.get(c[1], '') for c in content.channels}


def expected_messages(content: Content) -> list[tuple[str, int, int, int, bytes]]:
    """(topic, log time, publish time, sequence, data) of every message in log-time order,
    ties in file order: what a reader must give."""
    topics = {c[0]: c[2] for c in content.channels}
    rows = [(topics[m[0]], m[2], m[3], m[1], m[4]) for m in content.messages]
    return sorted(rows, key=lambda row: row[1])


# ----------------------------------------------------------------------------- serialising


def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack('<I', len(raw)) + raw


def _string_map(values: Mapping[str, str]) -> bytes:
    body = b''.join(_string(k) + _string(v) for k, v in values.items())
    return struct.pack('<I', len(body)) + body


def _record(opcode: int, body: bytes, padding: int = 0) -> bytes:
    body += b'\x00' * padding
    return struct.pack('<BQ', opcode, len(body)) + body


def _schema(schema: Schema) -> bytes:
    sid, name, encoding, data = schema
    return (struct.pack('<H', sid) + _string(name) + _string(encoding)
            + struct.pack('<I', len(data)) + data)


def _channel(channel: Channel) -> bytes:
    cid, sid, topic, encoding, metadata = channel
    return struct.pack('<HH', cid, sid) + _string(topic) + _string(encoding) + _string_map(
        metadata)


def _compress(compression: str, data: bytes) -> bytes:
    if compression == 'zstd':
        import zstandard
        return zstandard.ZstdCompressor().compress(data)
    if compression == 'lz4':
        import lz4.frame
        return bytes(lz4.frame.compress(data))
    return data


def _unknown(index: int, padding: int) -> bytes:
    opcode = UNKNOWN_OPCODES[index % len(UNKNOWN_OPCODES)]
    return _record(opcode, bytes(range(index % 5 + 3)), padding)


def _groups(messages: tuple[Message, ...], size: int) -> Iterable[tuple[Message, ...]]:
    for start in range(0, len(messages), size):
        yield messages[start:start + size]


def _last_first(messages: tuple[Message, ...]) -> tuple[Message, ...]:
    """``messages`` latest log time first, ties in their order (the same messages in
    log-time order, ties in file order, as a reader gives them)."""
    return tuple(sorted(messages, key=lambda m: -m[2]))


def build(content: Content, layout: Layout) -> bytes:
    """The MCAP file of ``content`` written in ``layout``."""
    pad = layout.padding
    out = bytearray(MAGIC)
    out += _record(_OP['header'], _string(content.profile) + _string(content.library), pad)
    schemas = {s[0]: s for s in content.schemas}
    channels = {c[0]: c for c in content.channels}
    written: set[tuple[str, int]] = set()
    unknown = 0
    metadata_rows: list[tuple[int, int, str]] = []
    attachment_rows: list[bytes] = []
    chunk_rows: list[bytes] = []

    def definitions(cid: int) -> bytes:
        """The schema and channel records message ``cid`` needs that are not written yet."""
        out_defs = b''
        sid = channels[cid][1]
        if sid and ('schema', sid) not in written:
            written.add(('schema', sid))
            out_defs += _record(_OP['schema'], _schema(schemas[sid]), pad)
        if ('channel', cid) not in written:
            written.add(('channel', cid))
            out_defs += _record(_OP['channel'], _channel(channels[cid]), pad)
        return out_defs

    def extras() -> None:
        nonlocal unknown
        if layout.unknown_records:
            out.extend(_unknown(unknown, pad))
            unknown += 1

    def write_metadata(items: Iterable[tuple[str, dict[str, str]]]) -> None:
        for name, values in items:
            offset = len(out)
            out.extend(_record(_OP['metadata'], _string(name) + _string_map(values), pad))
            metadata_rows.append((offset, len(out) - offset, name))
            extras()

    def write_attachments(items: Iterable[Attachment]) -> None:
        for log_time, create_time, name, media_type, data in items:
            offset = len(out)
            fields = (struct.pack('<QQ', log_time, create_time) + _string(name)
                      + _string(media_type) + struct.pack('<Q', len(data)) + data)
            crc = zlib.crc32(fields) if layout.chunk_crc else 0
            # The CRC covers the fields before it: padding goes after it.
            out.extend(_record(_OP['attachment'], fields + struct.pack('<I', crc), pad))
            attachment_rows.append(struct.pack('<QQQQQ', offset, len(out) - offset, log_time,
                                               create_time, len(data))
                                   + _string(name) + _string(media_type))
            extras()

    half_m, half_a = (len(content.metadata) + 1) // 2, (len(content.attachments) + 1) // 2
    write_metadata(content.metadata[:half_m])
    # Channels no message uses, and every definition of an unchunked file, come first.
    used = {m[0] for m in content.messages}
    chunked = layout.chunk_messages > 0
    copies = 2 if layout.repeat_chunks and chunked else 1
    for cid in channels:
        if cid not in used or not chunked or not layout.definitions_in_chunks:
            out.extend(definitions(cid))
    extras()
    write_attachments(content.attachments[:half_a])
    if chunked:
        for group in _groups(content.messages, layout.chunk_messages):
            if layout.out_of_order:
                group = _last_first(group)
            records = bytearray()
            index: dict[int, list[tuple[int, int]]] = {}
            for cid, seq, log_time, pub_time, data in group:
                records += definitions(cid)
                if layout.unknown_records:
                    records += _unknown(unknown, pad)
                    unknown += 1
                index.setdefault(cid, []).append((log_time, len(records)))
                records += _record(_OP['message'], struct.pack('<HIQQ', cid, seq, log_time,
                                                               pub_time) + data)
            logs = [m[2] for m in group]
            compressed = _compress(layout.compression, bytes(records))
            start, end = min(logs), max(logs)
            crc = zlib.crc32(records) if layout.chunk_crc else 0
            for _copy in range(copies):   # a repeated chunk, indexed each time
                chunk_at = len(out)
                head = struct.pack('<QQQI', start, end, len(records), crc)
                out.extend(_record(_OP['chunk'], head + _string(layout.compression)
                                   + struct.pack('<Q', len(compressed)) + compressed, pad))
                chunk_length = len(out) - chunk_at
                offsets: dict[int, int] = {}
                index_at = len(out)
                if layout.message_index:
                    for cid, entries in index.items():
                        offsets[cid] = len(out)
                        body = b''.join(struct.pack('<QQ', t, o) for t, o in entries)
                        out.extend(_record(_OP['message_index'],
                                           struct.pack('<HI', cid, len(body)) + body, pad))
                offsets_map = b''.join(struct.pack('<HQ', c, o) for c, o in offsets.items())
                chunk_rows.append(struct.pack('<QQQQ', start, end, chunk_at, chunk_length)
                                  + struct.pack('<I', len(offsets_map)) + offsets_map
                                  + struct.pack('<Q', len(out) - index_at)
                                  + _string(layout.compression)
                                  + struct.pack('<QQ', len(compressed), len(records)))
            extras()
    else:
        messages = _last_first(content.messages) if layout.out_of_order else content.messages
        for cid, seq, log_time, pub_time, data in messages:
            out.extend(_record(_OP['message'], struct.pack('<HIQQ', cid, seq, log_time,
                                                           pub_time) + data))
            extras()
    write_attachments(content.attachments[half_a:])
    write_metadata(content.metadata[half_m:])
    if layout.data_end:
        crc = zlib.crc32(out) if layout.data_crc else 0
        out.extend(_record(_OP['data_end'], struct.pack('<I', crc), pad))
    summary_start = len(out)
    groups: list[tuple[int, int, int]] = []

    def group(opcode: int, bodies: Iterable[bytes]) -> None:
        at = len(out)
        for body in bodies:
            out.extend(_record(opcode, body, pad))
        if len(out) > at:
            groups.append((opcode, at, len(out) - at))

    if layout.summary:
        if layout.repeat_schemas:
            group(_OP['schema'], (_schema(s) for s in content.schemas))
        if layout.repeat_channels:
            group(_OP['channel'], (_channel(c) for c in content.channels))
        if layout.statistics:
            counts: dict[int, int] = {}
            for m in content.messages:
                counts[m[0]] = counts.get(m[0], 0) + copies
            logs = [m[2] for m in content.messages]
            counts_map = b''.join(struct.pack('<HQ', c, n) for c, n in counts.items()
                                  if layout.channel_counts)
            n_chunks = len(chunk_rows) if chunked else 0
            group(_OP['statistics'], [struct.pack(
                '<QHIIIIQQ', len(content.messages) * copies, len(schemas), len(channels),
                len(content.attachments), len(content.metadata), n_chunks,
                min(logs, default=0), max(logs, default=0))
                + struct.pack('<I', len(counts_map)) + counts_map])
        if layout.chunk_index:
            group(_OP['chunk_index'], chunk_rows)
        if layout.attachment_index:
            group(_OP['attachment_index'], attachment_rows)
        if layout.metadata_index:
            group(_OP['metadata_index'], (struct.pack('<QQ', o, n) + _string(name)
                                          for o, n, name in metadata_rows))
    offsets_start = len(out)
    if layout.summary and layout.summary_offsets:
        for opcode, at, length in list(groups):
            out.extend(_record(_OP['summary_offset'], struct.pack('<BQQ', opcode, at, length),
                               pad))
    has_summary = len(out) > summary_start
    footer_fields = struct.pack('<BQQQ', _OP['footer'], 20, summary_start if has_summary else 0,
                                offsets_start if len(out) > offsets_start else 0)
    crc = (zlib.crc32(footer_fields, zlib.crc32(out[summary_start:]))
           if has_summary and layout.summary_crc else 0)
    out.extend(footer_fields + struct.pack('<I', crc))
    out.extend(MAGIC)
    return bytes(out)
