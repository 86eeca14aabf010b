"""Every valid MCAP file reads clean (issue 18): a matrix of mcap's own ``Writer`` options and
record-by-record variants of what it cannot write, each read exactly and without damage.

The files are generated at test time in tmp_path:

* mcap's ``Writer``, every combination of ``use_chunking``, ``use_statistics``,
  ``use_summary_offsets``, ``repeat_schemas``, ``repeat_channels``, ``enable_crcs``,
  ``enable_data_crcs`` and ``index_types`` (each of the 16 sets of its four flags), with
  compression none, zstd and lz4, over each :data:`CONTENTS` (0, 1 and several messages,
  schemas, channels, attachments and metadata records, definitions without messages).
  Pruned, as provably irrelevant: the compression of a file without chunks (the Writer uses it
  only to write a chunk). The CHUNK and MESSAGE index flags are kept without chunks: no index
  is written then, but an empty chunk-index group still gets a Summary Offset record. What
  remains is every combination.
* ``tools/mcap_variants.py``, record by record: padding at the end of every extendable
  record, records of unknown opcodes in the data section and inside chunks, channels without a
  schema (schema id 0), the empty file (header and footer, with or without DataEnd), messages
  out of log-time order inside a chunk, definitions at the top level or inside chunks, each
  summary group present or not. Each variant is also read by mcap's own reader, which must
  give the same messages: the variants are valid by an implementation other than satphase's.

Each file must give, through :func:`satphase.io.reader.open_bag`, the messages the writer was
given (topic, log time, publish time, sequence, bytes; log-time order, ties in file order)
and no damage; ``satphase info`` (in process, :func:`satphase.cli.main`) exits 0 and prints
``damage:   none`` on a sample of every kind.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import itertools
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader
from mcap.stream_reader import CRCValidationError
from mcap.writer import CompressionType, IndexType, Writer

from satphase.cli import main
from satphase.io.reader import MessageBlock, open_bag

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location('mcap_variants',
                                               ROOT / 'tools' / 'mcap_variants.py')
assert _SPEC is not None and _SPEC.loader is not None
variants = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault('mcap_variants', variants)
_SPEC.loader.exec_module(variants)
Content, Layout = variants.Content, variants.Layout

_SCHEMA_A = (1, 'geometry_msgs/msg/Vector3Stamped', 'ros2msg', b'std_msgs/Header header\n')
_SCHEMA_B = (2, 'std_msgs/msg/String', 'ros2msg', b'string data\n')
_SCHEMA_C = (3, 'unused/msg/Type', 'ros2msg', b'int32 x\n')


def _several() -> Content:
    channels = ((1, 1, '/a', 'cdr', {'offered_qos_profiles': ''}), (2, 1, '/b', 'cdr', {}),
                (3, 2, '/c', 'cdr', {'k': 'v'}), (4, 0, '/raw', 'json', {}),
                (5, 3, '/silent', 'cdr', {}))
    messages = []
    for k in range(23):
        cid = (1, 2, 3, 4, 1)[k % 5]
        # Log times out of order inside a chunk and across chunks; a tie kept in file order.
        log_time = 1_000_000 + ((k * 7) % 11) * 1000 + (k // 11)
        messages.append((cid, k * 3 + 1, log_time, log_time - 17, bytes([k]) * (k % 9)))
    messages.append((2, 999, messages[0][2], 5, b'tie'))
    return Content(schemas=(_SCHEMA_A, _SCHEMA_B, _SCHEMA_C), channels=channels,
                   messages=tuple(messages),
                   attachments=((10, 0, 'a.txt', 'text/plain', b'hello'),
                                (20, 5, 'b.bin', 'application/octet-stream', bytes(100))),
                   metadata=(('first', {'a': '1'}), ('second', {'b': '2', 'c': ''})))


#: name -> what is written (0, 1 and several of everything; definitions without messages).
CONTENTS: dict[str, Content] = {
    'empty': Content(),
    'one': Content(schemas=(_SCHEMA_A,), channels=((1, 1, '/a', 'cdr', {}),),
                   messages=((1, 7, 5_000, 4_000, b'\x00\x01\x00\x00payload'),),
                   attachments=((1, 2, 'x', 'text/plain', b'x'),),
                   metadata=(('only', {'key': 'value'}),)),
    'definitions_only': Content(schemas=(_SCHEMA_A, _SCHEMA_B),
                                channels=((1, 1, '/a', 'cdr', {}), (2, 2, '/b', 'cdr', {}),
                                          (3, 0, '/c', 'json', {}))),
    'several': _several(),
}


Row = tuple[str, int, int, int, bytes]


def _read(path: Path) -> tuple[list[Row], str | None, dict[str, str]]:
    """The messages, the damage, and topic -> type as known at open, before any message is
    read (what replay checks)."""
    reader = open_bag(path)
    topics = reader.topics
    got = [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, bytes(m.data))
           for m in reader.messages()]
    return got, reader.damage, topics


#: The topics the bulk read of :func:`_parts` asks for (the replay asks for its own).
_PART_TOPICS = ('/a', '/c', '/json')


def _parts(path: Path) -> tuple[list[Row], str | None]:
    """The messages of :data:`_PART_TOPICS` as the replay reads them (``raw_parts``: a
    chunk's messages as one block, filtered by channel id), and the damage."""
    reader = open_bag(path)
    got: list[Row] = []
    for part in reader.raw_parts(_PART_TOPICS):
        if isinstance(part, MessageBlock):
            got += [(info.topic, log, pub, seq, bytes(data))
                    for info, log, pub, seq, data in part.messages()]
        else:
            info, log, pub, seq, data = part
            got.append((info.topic, log, pub, seq, bytes(data)))
    return got, reader.damage


def _info(path: Path) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(['info', str(path)])
    return code, out.getvalue() + err.getvalue()


def _check(path: Path, content: Content, info: bool, damage_expected: str | None = None,
           topics: dict[str, str] | None = None, parts: bool = True) -> None:
    got, damage, topics_at_open = _read(path)
    assert topics_at_open == (variants.expected_topics(content) if topics is None else topics)
    if damage_expected is None:
        assert damage is None, f'{path.name}: {damage}'
    else:
        assert damage is not None and damage_expected in damage, f'{path.name}: {damage}'
    expected = variants.expected_messages(content)
    assert got == expected, path.name
    if parts:
        assert _parts(path) == ([m for m in expected if m[0] in _PART_TOPICS], damage), \
            path.name
    if info:
        code, text = _info(path)
        assert code == 0, text
        assert ('damage:   none' in text.splitlines()) == (damage_expected is None), text


# ----------------------------------------------------------------------------- mcap's Writer

_INDEX_FLAGS = (IndexType.ATTACHMENT, IndexType.CHUNK, IndexType.MESSAGE, IndexType.METADATA)
_COMPRESSIONS = (CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4)
_FLAGS = ('use_statistics', 'use_summary_offsets', 'repeat_schemas', 'repeat_channels',
          'enable_crcs', 'enable_data_crcs')


def _index_types(bits: tuple[bool, ...]) -> IndexType:
    value = IndexType.NONE
    for flag, on in zip(_INDEX_FLAGS, bits):
        if on:
            value |= flag
    return value


def writer_options() -> list[dict[str, Any]]:
    """Every combination of the Writer's options, less the provably irrelevant ones."""
    options = []
    for chunking in (False, True):
        for flags in itertools.product((False, True), repeat=len(_FLAGS)):
            for bits in itertools.product((False, True), repeat=4):
                for compression in _COMPRESSIONS if chunking else _COMPRESSIONS[:1]:
                    options.append(dict(zip(_FLAGS, flags), use_chunking=chunking,
                                        index_types=_index_types(bits),
                                        compression=compression))
    return options


def write_with_mcap(path: Path, content: Content, options: dict[str, Any]) -> None:
    with open(path, 'wb') as f:
        writer = Writer(f, chunk_size=200, **options)
        writer.start(profile=content.profile, library=content.library)
        ids = {}
        for sid, name, encoding, data in content.schemas:
            ids[sid] = writer.register_schema(name, encoding, data)
        for cid, sid, topic, encoding, metadata in content.channels:
            assert writer.register_channel(topic, encoding, ids.get(sid, 0), metadata) == cid
        half_a = (len(content.attachments) + 1) // 2
        for attachment in content.attachments[:half_a]:
            writer.add_attachment(attachment[1], attachment[0], *attachment[2:])
        for name, values in content.metadata:
            writer.add_metadata(name, values)
        for cid, seq, log_time, pub_time, data in content.messages:
            writer.add_message(cid, log_time, data, pub_time, seq)
        for attachment in content.attachments[half_a:]:
            writer.add_attachment(attachment[1], attachment[0], *attachment[2:])
        writer.finish()


def writer_damage(content: Content, options: dict[str, Any]) -> str | None:
    """The damage of the file mcap 1.6.0's Writer writes for ``content`` with ``options``
    (None: a valid file). It has two bugs, met only by definitions registered after the
    last message (here: ``definitions_only``):

    * without chunking, Schema and Channel records are buffered until the next record is
      flushed, and ``finish`` computes the DataEnd CRC before flushing them: with
      ``enable_data_crcs`` that CRC is wrong (mcap's own reader, ``validate_crcs=True``,
      rejects the file; :func:`test_writer_damage_is_mcaps_own_verdict`);
    * with chunking, they wait in a chunk that is never written (a chunk without messages
      is dropped): a summary repeating the channels but not the schemas then refers to
      schemas the file does not define.
    """
    if not _late_definitions(content):
        return None
    if not options['use_chunking']:
        return 'data section CRC mismatch' if options['enable_data_crcs'] else None
    if options['repeat_channels'] and not options['repeat_schemas'] and any(
            c[1] for c in content.channels):
        return 'which the file does not define'
    return None


def _late_definitions(content: Content) -> bool:
    return bool(content.channels) and not content.messages


def writer_topics(content: Content, options: dict[str, Any]) -> dict[str, str]:
    """The topics of the Writer's file: those of ``content`` less what its chunk bug drops
    (see :func:`writer_damage`)."""
    topics = variants.expected_topics(content)
    if _late_definitions(content) and options['use_chunking']:
        if not options['repeat_channels']:
            return {}
        if not options['repeat_schemas']:
            return {topic: '' for topic in topics}
    return topics


_WRITER_OPTIONS = writer_options()
#: Files of the Writer matrix (asserted, and reported by the lead's run).
WRITER_VARIANTS = len(_WRITER_OPTIONS) * len(CONTENTS)


def test_writer_matrix_size() -> None:
    # 2 * 64 flag sets * 16 index sets; 1 compression without chunks, 3 with.
    assert len(_WRITER_OPTIONS) == 64 * 16 + 64 * 16 * 3 == 4096
    assert WRITER_VARIANTS == 4096 * 4


def test_the_samples_cover_every_option() -> None:
    for every, at in ((13, 5), (5, 1)):   # the info and bulk-read samples below
        sample = [o for k, o in enumerate(_WRITER_OPTIONS) if k % every == at]
        for key in _WRITER_OPTIONS[0]:
            assert {str(o[key]) for o in sample} == {str(o[key]) for o in _WRITER_OPTIONS}

        def triple(o: dict[str, Any]) -> tuple[str, ...]:
            return str(o['use_chunking']), str(o['compression']), str(o['index_types'])

        assert {triple(o) for o in sample} == {triple(o) for o in _WRITER_OPTIONS}


@pytest.mark.parametrize('content_name', sorted(CONTENTS))
@pytest.mark.slow
def test_writer_matrix_reads_clean(tmp_path: Path, content_name: str) -> None:
    content = CONTENTS[content_name]
    for k, options in enumerate(_WRITER_OPTIONS):
        path = tmp_path / f'w{k}.mcap'
        write_with_mcap(path, content, options)
        try:
            # `satphase info` on every 13th file, the replay's bulk read on every 5th: each
            # option value is in both samples (and each index set with each compression).
            _check(path, content, info=k % 13 == 5, parts=k % 5 == 1,
                   damage_expected=writer_damage(content, options),
                   topics=writer_topics(content, options))
        except AssertionError as err:
            raise AssertionError(f'{content_name} {options}: {err}') from err
        path.unlink()


def test_writer_damage_is_mcaps_own_verdict(tmp_path: Path) -> None:
    # The Writer's CRC bug, judged by mcap's own reader: it rejects exactly those files.
    content = CONTENTS['definitions_only']
    for k, options in enumerate(o for o in _WRITER_OPTIONS if not o['use_chunking']):
        path = tmp_path / f'w{k}.mcap'
        write_with_mcap(path, content, options)
        with open(path, 'rb') as f:
            try:
                list(NonSeekingReader(f, validate_crcs=True).iter_messages())
                verdict = None
            except CRCValidationError:
                verdict = 'data section CRC mismatch'
        assert verdict == writer_damage(content, options), options


def test_writer_matrix_counts() -> None:
    damaged = sum(writer_damage(c, o) is not None for c in CONTENTS.values()
                  for o in _WRITER_OPTIONS)
    # All of definitions_only: the unchunked files with enable_data_crcs (16 index sets, the
    # other 5 flags) have a wrong data CRC; the chunked ones repeating the channels but not
    # the schemas (16 index sets, 3 compressions, the other 4 flags) a dangling reference.
    assert damaged == 16 * 2**5 + 16 * 3 * 2**4 == 1280
    assert WRITER_VARIANTS - damaged == 15104


# ----------------------------------------------------------------------------- record by record

#: The layouts built record by record: each legal choice against the defaults, then a
#: product of the choices where they interact (definitions vs. the summary's repeats).
_BASE = Layout()
_HAND_LAYOUTS: dict[str, Any] = {
    'default': _BASE,
    'padding': Layout(padding=13),
    'padding_unchunked': Layout(padding=5, chunk_messages=0),
    'unknown_records': Layout(unknown_records=True),
    'unknown_records_unchunked': Layout(unknown_records=True, chunk_messages=0),
    'padding_unknown_zstd': Layout(padding=3, unknown_records=True, compression='zstd'),
    'no_crcs': Layout(chunk_crc=False, data_crc=False, summary_crc=False),
    'no_data_end': Layout(data_end=False),
    'no_summary': Layout(summary=False),
    'no_summary_no_data_end': Layout(summary=False, data_end=False),
    'one_chunk': Layout(chunk_messages=1000, compression='lz4'),
    'one_message_chunks': Layout(chunk_messages=1),
    'definitions_outside_chunks': Layout(definitions_in_chunks=False),
    'statistics_without_channel_counts': Layout(channel_counts=False),
    'out_of_order': Layout(out_of_order=True),
    'out_of_order_unchunked': Layout(out_of_order=True, chunk_messages=0),
}
for _flags in itertools.product((False, True), repeat=5):
    _name = 'summary_' + ''.join('01'[f] for f in _flags)
    _HAND_LAYOUTS[_name] = Layout(repeat_schemas=_flags[0], repeat_channels=_flags[1],
                                  statistics=_flags[2], chunk_index=_flags[3],
                                  definitions_in_chunks=_flags[4], message_index=not _flags[0],
                                  metadata_index=_flags[1], attachment_index=_flags[2],
                                  summary_offsets=_flags[3], padding=2 * _flags[4])

#: Contents only a hand-built file can hold (the rest are :data:`CONTENTS`).
_HAND_CONTENTS = dict(CONTENTS, schemaless=Content(
    channels=((1, 0, '/json', 'json', {}), (7, 0, '/other', 'json', {})),
    messages=((7, 1, 30, 30, b'{}'), (1, 2, 10, 10, b'[]'), (7, 3, 20, 20, b'1'))))
HAND_VARIANTS = len(_HAND_LAYOUTS) * len(_HAND_CONTENTS)


def _mcap_reads(data: bytes, path: Path) -> list[tuple[str, int, int, int, bytes]]:
    """The messages mcap's own stream reader gives, in satphase's order (log time, ties in
    file order). Its seeking reader is not used: it needs the summary to repeat every channel
    of an indexed file (as the specification's Chunk Index section says it MUST), which
    mcap's own Writer does not do with ``repeat_channels=False``."""
    with open(path, 'rb') as f:
        rows = [(channel.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _schema, channel, m in NonSeekingReader(f, validate_crcs=True).iter_messages(
                    log_time_order=False)]
    return sorted(rows, key=lambda row: row[1])


@pytest.mark.parametrize('layout_name', sorted(_HAND_LAYOUTS))
def test_hand_built_variants_read_clean(tmp_path: Path, layout_name: str) -> None:
    layout = _HAND_LAYOUTS[layout_name]
    for content_name, content in sorted(_HAND_CONTENTS.items()):
        data = variants.build(content, layout)
        path = tmp_path / f'{layout_name}-{content_name}.mcap'
        path.write_bytes(data)
        expected = variants.expected_messages(content)
        # mcap 1.6.0's reader does not skip the padding of a record inside a chunk (its
        # breakup_chunk reads the known fields and goes on from there): those files are
        # valid by the specification ("readers should ignore any unknown fields") alone.
        if not (layout.padding and layout.chunk_messages and layout.definitions_in_chunks):
            assert _mcap_reads(data, path) == expected, (layout_name, content_name)
        _check(path, content, info=content_name in ('several', 'empty'))


@pytest.mark.parametrize('indexed', [True, False])
def test_a_repeated_chunk(tmp_path: Path, indexed: bool) -> None:
    # Listed twice in the chunk index, a repeated chunk is the file's own: its messages are
    # read twice, as mcap's own reader reads them. Without a chunk index a byte-for-byte copy
    # of a chunk is taken for damage (a record duplicated), reported and read once.
    content = CONTENTS['several']
    data = variants.build(content, Layout(repeat_chunks=True, chunk_index=indexed))
    path = tmp_path / 'repeated.mcap'
    path.write_bytes(data)
    got, damage, _topics = _read(path)
    if indexed:
        assert (got, damage) == (_mcap_reads(data, path), None)
        assert len(got) == 2 * len(content.messages)
    else:
        assert got == variants.expected_messages(content)
        assert damage is not None and 'is a copy of the chunk at byte' in damage


def test_the_empty_file_is_header_and_footer(tmp_path: Path) -> None:
    data = variants.build(Content(), Layout(summary=False, data_end=False))
    assert data[:8] == data[-8:] == variants.MAGIC
    assert [data[8], data[8 + 9 + 8 + len('ros2') + len('mcap_variants')]] == [0x01, 0x02]
    path = tmp_path / 'empty.mcap'
    path.write_bytes(data)
    assert _read(path) == ([], None, {})


def test_variant_counts() -> None:
    # The figure of the closing note: every file above reads exactly, without damage.
    assert (WRITER_VARIANTS, HAND_VARIANTS) == (16384, 48 * 5)


# ----------------------------------------------------------------------------- still damage
# The rules that replaced the wrong ones keep finding what a valid file cannot hold.


def _records(data: bytes) -> list[tuple[int, int]]:
    """(offset, opcode) of the top-level records after the magic."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        opcode, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, opcode))
        pos += 9 + length
    return out


def _hide(data: bytes, opcode: int, nth: int = 0) -> bytes:
    """``data`` with its ``nth`` top-level record of ``opcode`` turned into an unknown
    record (same length: no offset moves)."""
    at = [pos for pos, op in _records(data) if op == opcode][nth]
    return data[:at] + bytes([variants.UNKNOWN_OPCODES[2]]) + data[at + 1:]


_NO_CRCS = dict(chunk_crc=False, data_crc=False, summary_crc=False)


def _damage(tmp_path: Path, data: bytes) -> tuple[str, int]:
    path = tmp_path / 'damaged.mcap'
    path.write_bytes(data)
    got, damage, _topics = _read(path)
    assert damage is not None
    return damage, len(got)


def test_a_lost_metadata_record_is_damage(tmp_path: Path) -> None:
    data = variants.build(CONTENTS['several'], Layout(metadata_index=False, **_NO_CRCS))
    damage, _n = _damage(tmp_path, _hide(data, 0x0C, 1))
    assert '1 metadata record(s) read, the summary statistics count 2' in damage


def test_a_lost_channel_record_is_damage(tmp_path: Path) -> None:
    content = CONTENTS['several']
    data = variants.build(content, Layout(chunk_messages=0, summary=False, **_NO_CRCS))
    damage, n = _damage(tmp_path, _hide(data, 0x04, 0))
    assert 'messages on channel(s) 1, which the file does not define' in damage
    assert n == len(content.messages)


def test_a_lost_schema_record_is_damage(tmp_path: Path) -> None:
    data = variants.build(CONTENTS['several'], Layout(
        chunk_messages=0, repeat_schemas=False, **_NO_CRCS))
    damage, _n = _damage(tmp_path, _hide(data, 0x03, 0))
    assert "channel 1 ('/a') refers to schema 1, which the file does not define" in damage


def test_more_channels_than_the_statistics_count_is_damage(tmp_path: Path) -> None:
    data = bytearray(variants.build(CONTENTS['several'], Layout(**_NO_CRCS)))
    at = [pos for pos, op in _records(bytes(data)) if op == 0x0B][0]
    struct.pack_into('<I', data, at + 9 + 8 + 2, 4)   # channel_count 5 -> 4
    damage, _n = _damage(tmp_path, bytes(data))
    assert 'the file defines 5 channels, the summary statistics count 4' in damage


@pytest.mark.parametrize('layout', [Layout(), Layout(repeat_channels=False),
                                    Layout(repeat_schemas=False, metadata_index=False)])
def test_message_counts_come_from_the_statistics(tmp_path: Path, layout: Layout) -> None:
    content = CONTENTS['several']
    path = tmp_path / 'counts.mcap'
    path.write_bytes(variants.build(content, layout))
    expected: dict[str, int] = {}
    for topic, *_rest in variants.expected_messages(content):
        expected[topic] = expected.get(topic, 0) + 1
    reader = open_bag(path)
    assert reader.message_counts == expected
    assert reader.metadata == dict(content.metadata)


def test_no_message_counts_when_the_statistics_have_none(tmp_path: Path) -> None:
    # An empty channel_message_counts is "not available", not "no message on any topic"
    # (replay would take the measured attitude for absent).
    path = tmp_path / 'counts.mcap'
    path.write_bytes(variants.build(CONTENTS['several'], Layout(channel_counts=False)))
    assert open_bag(path).message_counts is None


@pytest.mark.parametrize('name', ['writer_no_repeats', 'hand_padding_unknown'])
def test_info_entry_point_on_a_valid_variant(tmp_path: Path, name: str) -> None:
    # The real entry point, in a new process, on two of the files the wrong rules flagged.
    content = CONTENTS['several']
    path = tmp_path / f'{name}.mcap'
    if name == 'writer_no_repeats':
        write_with_mcap(path, content, dict(use_chunking=True, use_statistics=True,
                                            use_summary_offsets=True, repeat_schemas=False,
                                            repeat_channels=False, enable_crcs=True,
                                            enable_data_crcs=True, index_types=IndexType.ALL,
                                            compression=CompressionType.ZSTD))
    else:
        path.write_bytes(variants.build(content, Layout(padding=9, unknown_records=True,
                                                        repeat_schemas=False)))
    run = subprocess.run([sys.executable, '-m', 'satphase.cli', 'info', str(path)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and 'damage:   none' in run.stdout.splitlines(), (
        run.stdout + run.stderr)
    assert f'messages: {len(content.messages)}' in run.stdout.splitlines()
