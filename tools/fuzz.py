"""Seeded fuzzer of satphase's readers: MCAP bags, rosbag2 folders, .db3 files, parameter
files and CDR payloads.

    python tools/fuzz.py --cases 2000 --seed 1 --out /tmp/fuzz

Each case takes one clean input (built once into ``OUT/corpus``), mutates a copy of it (bit
flips, interesting bytes and lengths, truncation, whole MCAP records deleted, duplicated or
swapped, YAML and sqlite row mutations) and runs one CLI command over it (``info``,
``replay --summary``, ``recover``, ``replay --params``) or, for CDR payloads, every decoder of
:mod:`satphase.io.messages`. A case is a pure function of (seed, case index): ``--case K``
re-runs one case and prints it in full.

Most cases call :func:`satphase.cli.main` in a pool worker (the CLI start-up, importing
numpy and scipy, costs ~0.5 s a call); ``--subprocess-share`` of them run the real entry
point, ``python -m satphase.cli``, in a subprocess. Every case runs under a time limit and an
address-space limit. The outcome of a case is the first failed check in :data:`FAILURES`
order, else one of :data:`OK_OUTCOMES`; the run prints the counts and writes
``OUT/report.json`` with the failing cases (spec, command, stderr head).

The base ``legal.mcap`` is the clean bag's content (read with mcap's own reader) rewritten by
``tools/mcap_variants.py``; each of its cases first rewrites it in a random legal layout (op
``legal``: padding, unknown records, CRCs 0, each summary group or not, chunks or none, out of
log-time order), a valid file by construction, then mutates it or not. A case of legal ops
alone must read clean: damage or an error there is ``false_damage``, and its output must be
the base's (else ``silent_wrong_result``). The oracle is the construction, not the reader.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import hashlib
import io
import json
import multiprocessing
import os
import random
import re
import resource
import shutil
import signal
import sqlite3
import struct
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))
if str(ROOT / 'tools') not in sys.path:  # its sibling mcap_variants, however it is loaded
    sys.path.insert(0, str(ROOT / 'tools'))

import mcap_variants  # noqa: E402

# ----------------------------------------------------------------------------- constants

#: Outcomes of a case that passed every check.
OK_OUTCOMES = ('ok_clean', 'ok_damage_reported', 'error_one_line')
#: Failed checks, worst first: a case's outcome is the first one that applies.
FAILURES = ('silent_wrong_result', 'traceback', 'timeout', 'rss_over', 'false_damage',
            'input_changed', 'partial_output', 'multi_line_error', 'bad_exit_code')
#: Wall-clock limit of one case, s (in-process: SIGALRM; subprocess: killed).
CASE_TIMEOUT_S = 30
#: Address-space limit of a worker or subprocess (RLIMIT_AS), bytes.
ADDRESS_SPACE_LIMIT = 2 * 1024 ** 3
#: A case whose process's peak RSS exceeds this fails with ``rss_over``, KiB.
RSS_LIMIT_KIB = 1024 * 1024
#: Cases a pool worker runs before it is replaced (bounds leaks and the peak-RSS baseline).
CASES_PER_WORKER = 200
#: Share of the bag and parameter-file cases run through the real entry point.
DEFAULT_SUBPROCESS_SHARE = 0.02
#: Characters of stderr kept in the report per failing case (half head, half tail).
STDERR_HEAD_CHARS = 1500
#: Failing cases kept in the report per outcome.
REPORT_CASES_PER_OUTCOME = 50
#: Simulated clean bag: scenario, duration (s), rate (Hz).
CLEAN_BAG = ('rigid', 3.0, 10.0)
#: Rows of the messages table of its .db3 (31 samples x 3 topics): the rows mutated.
DB3_ROWS = 93

#: Values written over bytes: the edges of signed and unsigned bytes.
INTERESTING_BYTES = (0x00, 0xff, 0x7f, 0x80, 0x01, 0xfe)
#: Values written as little-endian u32 / u64: lengths that overflow or point past the end.
INTERESTING_U32 = (0, 1, 0x7f, 0x80, 0xff, 0x7fff_ffff, 0x8000_0000, 0xffff_ffff, 0xffff_fffe)
INTERESTING_U64 = INTERESTING_U32 + (1 << 31, 1 << 32, (1 << 63) - 1, 1 << 63,
                                     (1 << 64) - 1, (1 << 64) - 2)

#: Lengths of the strings put into YAML files, characters. PyYAML's pure-Python loader
#: takes ~1 s a MB: a 20 MB string makes a case time out (no size cap on the files read).
HUGE_STRING_SIZES = (100_000, 1_000_000)

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_CHUNK, _OP_DATA_END = 0x01, 0x02, 0x06, 0x0F
_OP_CHUNK_INDEX, _OP_STATISTICS = 0x08, 0x0B
_RECORD_HEAD = struct.Struct('<BQ')
_FOOTER_BODY = struct.Struct('<QQI')

#: Base inputs: name -> (kind, relative path in the corpus). Kinds: 'mcap' (a single file),
#: 'folder' (a rosbag2 folder), 'db3' (a single sqlite file), 'params' (a parameter file),
#: 'cdr' (payload seeds).
BASES = {
    'clean.mcap': 'mcap', 'unindexed.mcap': 'mcap', 'legal.mcap': 'mcap', 'r2_mcap': 'folder',
    'r2_db3': 'folder', 'alone.db3': 'db3', 'params.yaml': 'params', 'cdr': 'cdr',
}
#: Relative frequency of each base in a campaign.
BASE_WEIGHTS = {'clean.mcap': 30, 'unindexed.mcap': 14, 'legal.mcap': 20, 'r2_mcap': 12,
                'r2_db3': 12, 'alone.db3': 10, 'params.yaml': 10, 'cdr': 12}
#: Share of the ``legal.mcap`` cases that are only rewritten in a legal layout (the rest are
#: mutated after it).
LEGAL_ONLY_SHARE = 0.4
#: Commands run over a bag: name -> relative frequency.
BAG_COMMANDS = {'info': 3, 'replay': 5, 'recover': 3}


class CaseTimeout(BaseException):
    """Raised by SIGALRM in a worker: a BaseException so that no ``except Exception`` of the
    code under test swallows it."""


# ----------------------------------------------------------------------------- MCAP layout


@dataclasses.dataclass(frozen=True)
class Record:
    """One top-level MCAP record: ``start`` (of the opcode) .. ``end`` (past the body)."""

    opcode: int
    start: int
    end: int


def mcap_records(data: bytes) -> list[Record]:
    """The top-level records after the leading magic, up to the first that does not fit."""
    records = []
    pos = len(_MCAP_MAGIC) if data.startswith(_MCAP_MAGIC) else 0
    while pos + _RECORD_HEAD.size <= len(data):
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        end = pos + _RECORD_HEAD.size + length
        if end > len(data):
            break
        records.append(Record(opcode, pos, end))
        pos = end
        if opcode == _OP_FOOTER:
            break
    return records


@dataclasses.dataclass(frozen=True)
class Protection:
    """What a correct reader can check in an MCAP file. ``crc``: byte ranges under a CRC (the
    body of a chunk with a non-zero ``uncompressed_crc``; the summary section and footer head
    when the footer's ``summary_crc`` is non-zero). ``indexed``: the file has a summary with a
    chunk index and statistics, whose offsets and counts (chunk and metadata indexes, the
    footer's ``summary_start``, the messages and metadata records counted) stop matching when
    whole records move or a chunk's head (opcode, length) changes. A summary without them (a
    legal layout) pins nothing: the file is read as a stream."""

    crc: list[tuple[int, int]]
    chunk_heads: list[tuple[int, int]]
    indexed: bool
    data_end: int  # where the summary (or the footer) starts: records before it can move


def protection(data: bytes) -> Protection:
    records = mcap_records(data)
    crc, heads = [], []
    for r in records:
        if r.opcode == _OP_CHUNK and r.end - r.start >= 37:
            heads.append((r.start, r.start + _RECORD_HEAD.size))
            if struct.unpack_from('<I', data, r.start + _RECORD_HEAD.size + 24)[0]:
                crc.append((r.start + _RECORD_HEAD.size, r.end))
    indexed, data_end = False, len(data)
    footers = [r for r in records if r.opcode == _OP_FOOTER]
    if footers:
        footer = footers[-1]
        summary_start, _offsets, summary_crc = _FOOTER_BODY.unpack_from(
            data, footer.start + _RECORD_HEAD.size)
        has_summary = 0 < summary_start <= footer.start
        in_summary = {r.opcode for r in records if summary_start <= r.start < footer.start}
        indexed = has_summary and {_OP_CHUNK_INDEX, _OP_STATISTICS} <= in_summary
        data_end = summary_start if indexed else footer.start
        if has_summary and summary_crc:
            crc.append((summary_start, footer.end))
    return Protection(crc, heads, indexed, data_end)


def _inside(ranges: list[tuple[int, int]], start: int, end: int) -> bool:
    return any(lo <= start and end <= hi for lo, hi in ranges)


# ----------------------------------------------------------------------------- mutations
# A mutation is a JSON list: [op, args...]. Byte ops act on a file's bytes; 'sql' on a
# sqlite file; 'yaml' ops on a text file's bytes. Generated from the case's rng, applied
# by apply_op; the spec in the report is enough to rebuild the input.


def _rand_offset(rng: random.Random, size: int, records: list[Record]) -> int:
    """An offset, biased to record heads (opcode and length fields) where lengths live."""
    if records and rng.random() < 0.4:
        record = rng.choice(records)
        return min(size - 1, record.start + rng.choice((0, 1, 1, 1, 9, 9, 13, 17, 21)))
    return rng.randrange(size)


def byte_mutation(rng: random.Random, data: bytes, mcap: bool) -> list[Any]:
    """One byte-level mutation of ``data`` (record ops only if ``mcap``)."""
    size = len(data)
    if size == 0:
        return ['truncate', 0]
    records = mcap_records(data) if mcap else []
    kinds = ['flip', 'byte', 'u32', 'u64', 'truncate']
    if len(records) >= 2:
        kinds += ['rec_delete', 'rec_dup', 'rec_swap', 'rec_len']
    kind = rng.choice(kinds)
    if kind == 'flip':
        return ['flip', rng.randrange(size), rng.randrange(8)]
    if kind == 'byte':
        return ['byte', _rand_offset(rng, size, records), rng.choice(INTERESTING_BYTES)]
    if kind in ('u32', 'u64'):
        width = 4 if kind == 'u32' else 8
        values = INTERESTING_U32 if width == 4 else INTERESTING_U64
        offset = min(_rand_offset(rng, size, records), max(0, size - width))
        return [kind, offset, rng.choice(values)]
    if kind == 'truncate':
        cut = rng.choice((rng.randrange(size), size - rng.randrange(1, min(64, size) + 1),
                          rng.choice(records).end if records else size // 2))
        return ['truncate', max(0, cut)]
    index = rng.randrange(len(records))
    if kind == 'rec_swap':
        return ['rec_swap', index, rng.randrange(len(records))]
    if kind == 'rec_len':
        return ['rec_len', index, rng.choice(INTERESTING_U64)]
    return [kind, index]


def apply_byte_op(data: bytes, op: Sequence[Any]) -> bytes:
    kind = op[0]
    buf = bytearray(data)
    if kind == 'flip':
        if op[1] < len(buf):
            buf[op[1]] ^= 1 << op[2]
    elif kind == 'byte':
        if op[1] < len(buf):
            buf[op[1]] = op[2]
    elif kind in ('u32', 'u64'):
        packed = struct.pack('<I' if kind == 'u32' else '<Q', op[2])
        buf[op[1]:op[1] + len(packed)] = packed
    elif kind == 'truncate':
        del buf[op[1]:]
    elif kind.startswith('rec_'):
        records = mcap_records(data)
        if op[1] >= len(records):
            return data
        rec = records[op[1]]
        body = data[rec.start:rec.end]
        if kind == 'rec_delete':
            del buf[rec.start:rec.end]
        elif kind == 'rec_dup':
            buf[rec.end:rec.end] = body
        elif kind == 'rec_len':
            buf[rec.start + 1:rec.start + 9] = struct.pack('<Q', op[2])
        elif kind == 'rec_swap' and op[2] < len(records) and op[2] != op[1]:
            a, b = sorted((rec, records[op[2]]), key=lambda r: r.start)
            buf = bytearray(data[:a.start] + data[b.start:b.end] + data[a.end:b.start]
                            + data[a.start:a.end] + data[b.end:])
    else:
        raise ValueError(f'unknown byte op {op!r}')
    return bytes(buf)


def legal_edits(data: bytes) -> tuple[set[int], list[tuple[int, int]]]:
    """Where a byte op leaves a valid MCAP file valid: the offsets of the CRC fields that may
    be set to 0 ("not written": DataEnd's and the footer's; a chunk's when no data section
    CRC covers it), and the bodies of records of unknown opcodes (skipped by readers) that no
    CRC covers. By the specification alone, independent of any reader."""
    records = mcap_records(data)
    data_ends = [r for r in records if r.opcode == _OP_DATA_END and r.end - r.start >= 13]
    data_crc = bool(data_ends) and struct.unpack_from('<I', data, data_ends[0].start + 9)[0]
    zeroable = {r.start + 9 for r in data_ends}
    zeroable |= {r.start + 9 + 16 for r in records if r.opcode == _OP_FOOTER}
    if not data_crc:
        zeroable |= {r.start + 9 + 24 for r in records
                     if r.opcode == _OP_CHUNK and r.end - r.start >= 37}
    unknown = [(r.start + 9, r.end) for r in records
               if r.opcode >= 0x10 and not data_crc and r.end <= (
                   data_ends[0].start if data_ends else len(data))]
    return zeroable, unknown


def is_legal_edit(data: bytes, op: Sequence[Any]) -> bool:
    """True if ``op`` turns the valid MCAP file ``data`` into another valid one with the same
    content (:func:`legal_edits`, or bytes left as they were)."""
    if op[0] not in ('flip', 'byte', 'u32', 'u64'):
        return False
    after = apply_byte_op(data, op)
    if after == data:
        return True
    if len(after) != len(data):
        return False
    zeroable, unknown = legal_edits(data)
    if op[0] == 'u32' and op[2] == 0 and op[1] in zeroable:
        return True
    end = op[1] + {'flip': 1, 'byte': 1, 'u32': 4, 'u64': 8}[op[0]]
    return _inside(unknown, op[1], end)


def op_protection(data: bytes, op: Sequence[Any]) -> str:
    """How a correct reader can detect ``op`` on the MCAP bytes ``data``: 'crc' (every
    changed byte is CRC-protected), 'index' (whole records moved or cut off, or a chunk's
    head changed, in an indexed bag: the summary's offsets or the footer no longer match),
    'valid' (a legal edit of a valid file, :func:`is_legal_edit`: nothing to detect) or ''
    (it cannot)."""
    if is_legal_edit(data, op):
        return 'valid'
    guard = protection(data)
    kind = op[0]
    if kind in ('flip', 'byte', 'u32', 'u64'):
        end = op[1] + {'flip': 1, 'byte': 1, 'u32': 4, 'u64': 8}[kind]
        if _inside(guard.crc, op[1], end):
            return 'crc'
        return 'index' if guard.indexed and _inside(guard.chunk_heads, op[1], end) else ''
    if kind == 'truncate':
        return 'index' if guard.indexed and op[1] < len(data) else ''
    if kind.startswith('rec_'):
        records = mcap_records(data)
        moved = guard.indexed and op[1] < len(records) and records[op[1]].end <= guard.data_end
        return 'index' if moved else ''
    return ''


_YAML_ODD_VALUES: tuple[Any, ...] = (
    None, True, -1, 0, 2 ** 64, -2 ** 63, 1e308, float('nan'), float('inf'), '', 'x' * 5000,
    [], [None], [[1, 2], [3]], {}, {'a': 1}, '1.0', [0, 0, 0, 0], [1e300] * 4, '\u0000',
    b'\xff\xfe'.decode('latin-1'))


def yaml_mutation(rng: random.Random, text: bytes) -> list[Any]:
    kind = rng.choice(('alias_bomb', 'huge_string', 'non_utf8', 'odd_value', 'deep_nesting',
                       'tab_indent', 'duplicate_key', 'empty', 'not_a_mapping', 'line_drop',
                       'bytes'))
    lines = text.split(b'\n')
    if kind == 'odd_value':
        candidates = [i for i, line in enumerate(lines) if b':' in line]
        return ['yaml', kind, rng.choice(candidates) if candidates else 0,
                rng.randrange(len(_YAML_ODD_VALUES))]
    if kind == 'huge_string':
        return ['yaml', kind, rng.choice(HUGE_STRING_SIZES)]
    if kind in ('line_drop', 'duplicate_key', 'tab_indent', 'non_utf8'):
        return ['yaml', kind, rng.randrange(max(1, len(lines)))]
    if kind == 'bytes':
        return ['yaml', kind, byte_mutation(rng, text, mcap=False)]
    return ['yaml', kind]


def _yaml_scalar(value: Any) -> bytes:
    return json.dumps(value).replace('NaN', '.nan').replace('Infinity', '.inf').encode()


def apply_yaml_op(text: bytes, op: Sequence[Any]) -> bytes:
    kind = op[1]
    lines = text.split(b'\n')
    if kind == 'alias_bomb':  # a billion laughs: 9 levels of 9 aliases
        bomb = [b'a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
        for level in range(1, 10):
            refs = ', '.join([f'*a{level - 1}'] * 9)
            bomb.append(f'a{level}: &a{level} [{refs}]'.encode())
        return b'\n'.join(bomb) + b'\n' + text
    if kind == 'huge_string':
        huge = b'"' + b'x' * op[2] + b'"'
        if b'ros__parameters:' in text:
            return text.replace(b'ros__parameters:', b'ros__parameters:\n    frame: ' + huge, 1)
        return b'huge: ' + huge + b'\n' + text
    if kind == 'deep_nesting':
        return b'[' * 100_000 + b']' * 100_000 + b'\n'
    if kind == 'empty':
        return b''
    if kind == 'not_a_mapping':
        return b'- 1\n- 2\n'
    if kind == 'bytes':
        return apply_byte_op(text, op[2])
    index = op[2] % max(1, len(lines))
    if kind == 'non_utf8':
        lines[index] = lines[index] + b' \xff\xfe\xc3\x28'
    elif kind == 'line_drop':
        del lines[index]
    elif kind == 'duplicate_key':
        lines.insert(index, lines[index])
    elif kind == 'tab_indent':
        lines[index] = b'\t' + lines[index].lstrip(b' ')
    elif kind == 'odd_value':
        key, _sep, _rest = lines[index].partition(b':')
        lines[index] = key + b': ' + _yaml_scalar(_YAML_ODD_VALUES[op[3]])
    return b'\n'.join(lines)


#: sqlite row mutations of a rosbag2 .db3 (tables topics, messages, metadata, schema).
SQL_MUTATIONS = (
    "UPDATE messages SET timestamp = -1 WHERE id = {row}",
    "UPDATE messages SET timestamp = -9223372036854775808 WHERE id = {row}",
    "UPDATE messages SET timestamp = 9223372036854775807 WHERE id = {row}",
    "UPDATE messages SET timestamp = NULL WHERE id = {row}",
    "UPDATE messages SET timestamp = 'soon' WHERE id = {row}",
    "UPDATE messages SET timestamp = 1.5 WHERE id = {row}",
    "UPDATE messages SET data = NULL WHERE id = {row}",
    "UPDATE messages SET data = 'text' WHERE id = {row}",
    "UPDATE messages SET data = 12345 WHERE id = {row}",
    "UPDATE messages SET data = X'' WHERE id = {row}",
    "UPDATE messages SET data = substr(data, 1, 7) WHERE id = {row}",
    "UPDATE messages SET topic_id = 999 WHERE id = {row}",
    "UPDATE messages SET topic_id = NULL WHERE id = {row}",
    "UPDATE messages SET topic_id = 'one' WHERE id = {row}",
    "DELETE FROM messages WHERE id = {row}",
    "INSERT INTO messages (topic_id, timestamp, data) SELECT topic_id, timestamp, data "
    "FROM messages WHERE id = {row}",
    "DELETE FROM messages",
    "UPDATE topics SET name = NULL WHERE id = 1",
    "UPDATE topics SET name = 42 WHERE id = 1",
    "UPDATE topics SET type = 'no_such/msg/Type' WHERE id = 1",
    "UPDATE topics SET type = NULL WHERE id = 1",
    "UPDATE topics SET serialization_format = 'json' WHERE id = 1",
    "UPDATE topics SET serialization_format = NULL WHERE id = 1",
    "UPDATE topics SET offered_qos_profiles = X'FFFE00' WHERE id = 1",
    "UPDATE topics SET id = 7 WHERE id = 1",
    "INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles) "
    "SELECT 50, name, type, serialization_format, offered_qos_profiles FROM topics WHERE id = 1",
    "DELETE FROM topics",
    "DROP TABLE topics",
    "DROP TABLE messages",
    "UPDATE metadata SET metadata = 'x: [' ",
    "UPDATE metadata SET metadata = NULL",
    "UPDATE metadata SET metadata_version = 'nine'",
    "DROP TABLE metadata",
    "UPDATE schema SET schema_version = -1",
    "UPDATE schema SET schema_version = NULL",
    "DROP TABLE schema",
    "ALTER TABLE messages RENAME COLUMN data TO payload",
)


def sql_mutation(rng: random.Random, rows: int) -> list[Any]:
    return ['sql', rng.randrange(len(SQL_MUTATIONS)), rng.randrange(1, rows + 1)]


def apply_sql_op(path: Path, op: Sequence[Any]) -> None:
    statement = SQL_MUTATIONS[op[1]].format(row=op[2])
    connection = sqlite3.connect(path)
    try:
        connection.execute(statement)
        connection.commit()
    except (sqlite3.Error, UnicodeDecodeError):
        # A table this bag does not have, or a file an earlier byte op already broke (its
        # schema no longer decodes): the op is a no-op.
        pass
    finally:
        connection.close()


# ----------------------------------------------------------------------------- corpus


def _loop_event_seed() -> Any:
    from satphase.core.types import LoopEvent

    values: dict[str, Any] = {}
    for field in dataclasses.fields(LoopEvent):
        kind = str(field.type)
        values[field.name] = (None if 'None' in kind else 'axis_1' if 'str' in kind
                              else 3 if 'int' in kind else 0.25)
    return LoopEvent(**values)


def cdr_seeds() -> dict[str, list[bytes]]:
    """Valid payloads per decoder name (the mutations start from them)."""
    from satphase.core.pipeline import PipelineEvent
    from satphase.io import messages as M

    stamp = 1_767_225_600 * 10 ** 9
    event = PipelineEvent('parameters', stamp, stamp + 1, {'triangle_tolerance': 1e-9},
                          'operator')
    reset = PipelineEvent('reset', None, stamp, {}, '')
    return {
        'decode_inertia_stamped': [M.encode_inertia_stamped(stamp, 'body', 10.0, (0, 0, 0),
                                                            (1, 0, 0, 2, 0, 3))],
        'decode_vector3_stamped': [M.encode_vector3_stamped(stamp, 'body', (0.1, 0.2, 0.3))],
        'decode_quaternion_stamped': [M.encode_quaternion_stamped(stamp, 'inertial',
                                                                  (0, 0, 0, 1))],
        'decode_diagnostic_array': [M.encode_diagnostic_array(
            stamp, 'f', [(1, 'name', 'message', 'hw', [('k', 'v'), ('a', 'b')])])],
        'decode_event': [M.encode_event(stamp, event), M.encode_event(stamp, reset)],
        'decode_loop_phase': [M.encode_loop_phase(_loop_event_seed(), 1e-3)],
    }


def _rosbags_folder(folder: Path, plugin: str, messages: list[Any]) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(folder, version=9, storage_plugin=getattr(StoragePlugin, plugin)) as writer:
        connections: dict[str, Any] = {}
        for message in messages:
            if message.topic not in connections:
                connections[message.topic] = writer.add_connection(
                    message.topic, message.type_name, typestore=store)
            writer.write(connections[message.topic], message.log_time_ns, message.data)


_LEGAL_CONTENT: dict[str, mcap_variants.Content] = {}


def legal_content(corpus: Path) -> mcap_variants.Content:
    """What ``clean.mcap`` holds, as mcap's own stream reader reads it (not satphase's): the
    content every legal variant rewrites. Computed once per process."""
    key = str(corpus)
    if key not in _LEGAL_CONTENT:
        from mcap import records as R
        from mcap.stream_reader import StreamReader

        schemas: dict[int, Any] = {}
        channels: dict[int, Any] = {}
        messages, metadata, header = [], [], ('', '')
        with open(corpus / 'clean.mcap', 'rb') as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, R.DataEnd):
                    break
                if isinstance(record, R.Header):
                    header = (record.profile, record.library)
                elif isinstance(record, R.Schema):
                    schemas.setdefault(record.id, (record.id, record.name, record.encoding,
                                                   bytes(record.data)))
                elif isinstance(record, R.Channel):
                    channels.setdefault(record.id, (record.id, record.schema_id, record.topic,
                                                    record.message_encoding,
                                                    dict(record.metadata)))
                elif isinstance(record, R.Message):
                    messages.append((record.channel_id, record.sequence, record.log_time,
                                     record.publish_time, bytes(record.data)))
                elif isinstance(record, R.Metadata):
                    metadata.append((record.name, dict(record.metadata)))
        _LEGAL_CONTENT[key] = mcap_variants.Content(
            tuple(schemas.values()), tuple(channels.values()), tuple(messages), (),
            tuple(metadata), *header)
    return _LEGAL_CONTENT[key]


def legal_variant(corpus: Path, op: Sequence[Any]) -> bytes:
    """The file of a ``['legal', layout fields]`` op: the clean content in that layout."""
    return mcap_variants.build(legal_content(corpus), mcap_variants.layout_from_json(op[1]))


def build_corpus(corpus: Path) -> None:
    """The clean inputs: a simulated bag, it without its summary, it rewritten record by
    record (``legal.mcap``, the default layout of ``tools/mcap_variants.py``), rosbag2 folders
    (mcap and sqlite3 storage, written by rosbags), a lone .db3 and the predictor's parameter
    file."""
    from satphase.io.reader import open_bag
    from satphase.simulate import simulate_bag

    if corpus.exists():
        shutil.rmtree(corpus)
    corpus.mkdir(parents=True)
    scenario, duration, rate = CLEAN_BAG
    clean = corpus / 'clean.mcap'
    simulate_bag(scenario, clean, duration=duration, rate=rate)
    data = clean.read_bytes()
    footer = [r for r in mcap_records(data) if r.opcode == _OP_FOOTER][-1]
    summary_start = _FOOTER_BODY.unpack_from(data, footer.start + _RECORD_HEAD.size)[0]
    (corpus / 'unindexed.mcap').write_bytes(data[:summary_start or footer.start])
    _LEGAL_CONTENT.pop(str(corpus), None)
    (corpus / 'legal.mcap').write_bytes(legal_variant(corpus, ['legal', {}]))
    reader = open_bag(clean)
    messages = list(reader.messages())
    reader.close()
    _rosbags_folder(corpus / 'r2_mcap', 'MCAP', messages)
    _rosbags_folder(corpus / 'r2_db3', 'SQLITE3', messages)
    shutil.copy(next((corpus / 'r2_db3').glob('*.db3')), corpus / 'alone.db3')
    shutil.copy(ROOT / 'config' / 'attitude_predictor.yaml', corpus / 'params.yaml')


# ----------------------------------------------------------------------------- cases


def _weighted(rng: random.Random, weights: dict[str, int]) -> str:
    names = sorted(weights)
    return rng.choices(names, [weights[n] for n in names])[0]


def _case_rng(seed: int, index: int) -> random.Random:
    return random.Random(f'satphase-fuzz:{seed}:{index}')


def _storage_file(corpus: Path, base: str) -> str:
    """The storage file of a rosbag2 folder base, relative to the folder."""
    return next(p.name for p in sorted((corpus / base).iterdir()) if p.name != 'metadata.yaml')


def make_case(corpus: Path, seed: int, index: int, subprocess_share: float) -> dict[str, Any]:
    """The spec of case ``index``: base, target file, mutation ops, command, mode."""
    rng = _case_rng(seed, index)
    base = _weighted(rng, BASE_WEIGHTS)
    kind = BASES[base]
    spec: dict[str, Any] = {'index': index, 'seed': seed, 'base': base, 'target': '',
                            'ops': [], 'command': '', 'mode': 'inproc'}
    n_ops = rng.choice((1, 1, 1, 1, 2, 3))
    if kind == 'cdr':
        seeds = cdr_seeds()
        decoder = rng.choice(sorted(seeds))
        payload_index = rng.randrange(len(seeds[decoder]))
        spec.update(command=decoder, target=str(payload_index))
        if rng.random() < 0.15:
            spec['ops'] = [['random', rng.randrange(0, 200), rng.randrange(2 ** 32)]]
        else:
            data = seeds[decoder][payload_index]
            for _ in range(n_ops):
                op = byte_mutation(rng, data, mcap=False)
                spec['ops'].append(op)
                data = apply_byte_op(data, op)
        return spec
    if rng.random() < subprocess_share:
        spec['mode'] = 'subprocess'
    if kind == 'params':
        spec['command'] = 'replay_params'
        data = (corpus / base).read_bytes()
        for _ in range(n_ops):
            op = yaml_mutation(rng, data)
            spec['ops'].append(op)
            data = apply_yaml_op(data, op)
        return spec
    spec['command'] = _weighted(rng, BAG_COMMANDS)
    if kind == 'folder':
        spec['target'] = ('metadata.yaml' if rng.random() < 0.35
                          else _storage_file(corpus, base))
    target = corpus / base / spec['target'] if spec['target'] else corpus / base
    if target.suffix == '.yaml':
        data = target.read_bytes()
        for _ in range(n_ops):
            op = yaml_mutation(rng, data)
            spec['ops'].append(op)
            data = apply_yaml_op(data, op)
    elif target.suffix == '.db3':
        for _ in range(n_ops):
            if rng.random() < 0.7:
                spec['ops'].append(sql_mutation(rng, rows=DB3_ROWS))
            else:
                spec['ops'].append(byte_mutation(rng, target.read_bytes(), mcap=False))
    else:
        data = target.read_bytes()
        if base == 'legal.mcap':
            layout = mcap_variants.random_layout(rng)
            spec['ops'].append(['legal', dataclasses.asdict(layout)])
            data = legal_variant(corpus, spec['ops'][-1])
            n_ops = 0 if rng.random() < LEGAL_ONLY_SHARE else n_ops
        for _ in range(n_ops):
            op = byte_mutation(rng, data, mcap=True)
            spec['ops'].append(op)
            data = apply_byte_op(data, op)
    return spec


def materialise(corpus: Path, spec: dict[str, Any], where: Path) -> tuple[Path, str]:
    """Write the mutated input of ``spec`` under ``where``; returns its path and how a
    correct reader can detect the mutation (:func:`op_protection` of every op; MCAP only;
    '' if any op is undetectable; 'valid' if every op is a legal rewrite: a valid file)."""
    base = spec['base']
    source = corpus / base
    path = where / ('in' + source.suffix if source.is_file() else 'in')
    if source.is_dir():
        shutil.copytree(source, path)
    else:
        shutil.copy(source, path)
    target = path / spec['target'] if spec['target'] else path
    levels = set() if target.suffix == '.mcap' and spec['ops'] else {''}
    for op in spec['ops']:
        if op[0] == 'sql':
            apply_sql_op(target, op)
            continue
        data = target.read_bytes()
        if op[0] == 'yaml':
            data = apply_yaml_op(data, op)
        elif op[0] == 'legal':
            levels.add('valid')
            data = legal_variant(corpus, op)
        else:
            levels.add(op_protection(data, op))
            data = apply_byte_op(data, op)
        target.write_bytes(data)
    if len(levels) > 1:
        levels.discard('valid')   # mutated after the rewrite: as any mutation
    protection = ('' if '' in levels else 'valid' if levels == {'valid'} else
                  'index' if 'index' in levels else 'crc')
    return path, protection


def command_argv(spec: dict[str, Any], path: Path, corpus: Path, where: Path) -> list[str]:
    out = str(where / 'out.mcap')
    command = spec['command']
    if command == 'info':
        return ['info', str(path)]
    if command == 'replay':
        return ['replay', str(path), '-o', out, '--summary', str(where / 'summary.json')]
    if command == 'recover':
        return ['recover', str(path), '-o', out]
    if command == 'replay_params':
        return ['replay', str(corpus / 'clean.mcap'), '-o', out, '--params', str(path),
                '--summary', str(where / 'summary.json')]
    raise ValueError(f'unknown command {command!r}')


# ----------------------------------------------------------------------------- running


@dataclasses.dataclass
class Run:
    """What one command did."""

    exit_code: int | None  # None: it escaped (traceback) or timed out
    stdout: str
    stderr: str
    escaped: str = ''       # the exception that escaped main(), formatted
    timed_out: bool = False
    rss_kib: int = 0
    memory_error: bool = False


def _set_limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT, ADDRESS_SPACE_LIMIT))


def _alarm(_signum: int, _frame: Any) -> None:
    raise CaseTimeout()


def run_inproc(argv: list[str], timeout: int = CASE_TIMEOUT_S) -> Run:
    """``satphase.cli.main(argv)`` with stdout/stderr captured, under SIGALRM."""
    from satphase.cli import main

    out, err = io.StringIO(), io.StringIO()
    run = Run(None, '', '')
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(timeout)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            run.exit_code = int(main(argv))
    except CaseTimeout:
        run.timed_out = True
    except SystemExit as exc:
        run.exit_code = exc.code if isinstance(exc.code, int) else 1
    except MemoryError:
        run.memory_error = True
        run.escaped = traceback.format_exc()
    except Exception:
        run.escaped = traceback.format_exc()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    run.stdout, run.stderr = out.getvalue(), err.getvalue()
    if run.escaped:
        run.stderr += run.escaped
    # The peak RSS of a long-lived worker only says something about this case if it rose.
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    run.rss_kib = rss_after if rss_after > rss_before else 0
    return run


def run_subprocess(argv: list[str], where: Path, timeout: int = CASE_TIMEOUT_S) -> Run:
    """``python -m satphase.cli argv`` with a time and address-space limit; its peak RSS
    from os.wait4."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS='1',
               OMP_NUM_THREADS='1')
    with open(where / 'stdout.txt', 'wb') as out, open(where / 'stderr.txt', 'wb') as err:
        process = subprocess.Popen([sys.executable, '-m', 'satphase.cli', *argv],
                                   stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env,
                                   preexec_fn=_set_limits, cwd=str(where))
        killed = threading.Event()

        def kill() -> None:
            killed.set()
            process.kill()

        timer = threading.Timer(timeout, kill)
        timer.start()
        try:
            _pid, status, usage = os.wait4(process.pid, 0)
        finally:
            timer.cancel()
        process.returncode = os.waitstatus_to_exitcode(status)
    run = Run(process.returncode, (where / 'stdout.txt').read_text(errors='replace'),
              (where / 'stderr.txt').read_text(errors='replace'),
              timed_out=killed.is_set(), rss_kib=usage.ru_maxrss)
    if 'MemoryError' in run.stderr:
        run.memory_error = True
    (where / 'stdout.txt').unlink()
    (where / 'stderr.txt').unlink()
    return run


def _digests(path: Path) -> dict[str, str]:
    files = sorted(p for p in path.rglob('*') if p.is_file()) if path.is_dir() else [path]
    return {str(p.relative_to(path) if path.is_dir() else p.name):
            hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def bag_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """(log time, payload) per topic of a bag, as satphase reads it."""
    from satphase.io.reader import open_bag

    reader = open_bag(path)
    try:
        per_topic: dict[str, list[tuple[int, bytes]]] = {}
        for message in reader.messages():
            per_topic.setdefault(message.topic, []).append(
                (message.log_time_ns, bytes(message.data)))
        return per_topic
    finally:
        reader.close()


def damage_text(spec: dict[str, Any], run: Run, where: Path, path: Path) -> str | None:
    """The damage a successful run reported (None: none), with the input's path as IN."""
    text: Any = None
    if spec['command'] in ('replay', 'replay_params'):
        try:
            text = json.loads((where / 'summary.json').read_text()).get('damage')
        except (OSError, ValueError, AttributeError):
            text = 'summary.json unreadable'
    else:
        prefix = 'damage: ' if spec['command'] == 'recover' else 'damage:   '
        none = 'none found' if spec['command'] == 'recover' else 'none'
        lines = [line for line in run.stdout.splitlines() if line.startswith(prefix)]
        text = lines[-1][len(prefix):] if lines else 'no damage line printed'
        text = None if text == none else text
    return None if text is None else str(text).replace(str(path), 'IN')


def _normalise(text: str, path: Path, integrity: bool = True) -> str:
    """``info`` output without the path and the time line (printed only when the counts
    come from reading every message rather than the summary: the same bag either way), and
    without the ``checked:`` line unless ``integrity`` (a legal rewrite changes which CRCs
    and summary checks a file has, not its content)."""
    drop = ('time:',) if integrity else ('time:', 'checked:')
    return '\n'.join(line for line in text.replace(str(path), 'IN').splitlines()
                     if not line.startswith(drop))


def classify(spec: dict[str, Any], run: Run, checks: dict[str, Any]) -> list[str]:
    """The failed checks of a bag command's run (``checks``: what was measured around it)."""
    failed = []
    if checks.get('wrong'):
        failed.append('silent_wrong_result')
    if not run.memory_error and (run.escaped or (
            spec['mode'] == 'subprocess' and 'Traceback' in run.stderr)):
        failed.append('traceback')
    if run.timed_out:
        failed.append('timeout')
    if run.memory_error or run.rss_kib > RSS_LIMIT_KIB:
        failed.append('rss_over')
    if checks.get('false_damage'):
        failed.append('false_damage')
    if checks.get('input_changed'):
        failed.append('input_changed')
    if checks.get('partial_output'):
        failed.append('partial_output')
    if run.exit_code == 1 and 'traceback' not in failed:
        lines = run.stderr.strip().splitlines()
        if len(lines) != 1 or not lines[0].startswith('error: '):
            failed.append('multi_line_error')
    elif run.exit_code not in (0, 1, None):
        failed.append('bad_exit_code')
    return failed


class Worker:
    """Per-process state: the corpus, the clean references, a scratch folder."""

    def __init__(self, corpus: Path, scratch: Path) -> None:
        self.corpus = corpus
        self.scratch = scratch
        self.references: dict[tuple[str, str], Any] = {}
        self.seeds = cdr_seeds()

    def reference(self, spec: dict[str, Any]) -> Any:
        """What the command gives on the unmutated base (computed once per worker)."""
        key = (spec['base'], spec['command'])
        if key not in self.references:
            clean = dict(spec, ops=[], mode='inproc')
            where = self._fresh('ref')
            path, _ = materialise(self.corpus, clean, where)
            run = run_inproc(command_argv(clean, path, self.corpus, where))
            if run.exit_code != 0:
                raise RuntimeError(f'the clean run of {key} failed: {run.stderr}')
            output = where / 'out.mcap'
            self.references[key] = {
                'output': (bag_messages(output) if output.exists()
                           else _normalise(run.stdout, path)),
                'damage': damage_text(clean, run, where, path)}
            shutil.rmtree(where)
        return self.references[key]

    def _fresh(self, name: str) -> Path:
        where = self.scratch / f'{os.getpid()}-{name}'
        if where.exists():
            shutil.rmtree(where)
        where.mkdir(parents=True)
        return where

    def run_cdr(self, spec: dict[str, Any]) -> dict[str, Any]:
        from satphase.errors import DecodeError
        from satphase.io import messages as M

        data = self.seeds[spec['command']][int(spec['target'])]
        for op in spec['ops']:
            if op[0] == 'random':
                data = random.Random(op[2]).randbytes(op[1])
            else:
                data = apply_byte_op(data, op)
        failed, stderr = [], ''
        signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(CASE_TIMEOUT_S)
        decoders: list[tuple[str, Callable[[bytes], Any]]] = [
            (name, getattr(M, name)) for name in sorted(self.seeds)]
        try:
            for name, decoder in decoders:
                try:
                    decoder(data)
                except DecodeError:
                    pass
                except MemoryError:
                    failed.append('rss_over')
                    stderr += f'{name}: MemoryError\n'
                except Exception:
                    failed.append('traceback')
                    stderr += f'{name}: {traceback.format_exc()}'
        except CaseTimeout:
            failed.append('timeout')
        finally:
            signal.alarm(0)
        spec = dict(spec, payload_hex=data[:400].hex())
        return _result(spec, failed, 'ok_clean', None, stderr)

    def run(self, spec: dict[str, Any]) -> dict[str, Any]:
        if BASES[spec['base']] == 'cdr':
            return self.run_cdr(spec)
        where = self._fresh('case')
        try:
            path, protected = materialise(self.corpus, spec, where)
            argv = command_argv(spec, path, self.corpus, where)
            before = _digests(path)
            run = (run_subprocess(argv, where) if spec['mode'] == 'subprocess'
                   else run_inproc(argv))
            checks: dict[str, Any] = {'input_changed': _digests(path) != before}
            outputs = [p for p in (where / 'out.mcap', where / 'summary.json') if p.exists()]
            if run.exit_code != 0 and outputs:
                checks['partial_output'] = True
            damage = damage_text(spec, run, where, path) if run.exit_code == 0 else None
            if protected == 'valid' and (run.exit_code != 0 or
                                         damage != self.reference(spec)['damage']):
                # A valid file (legal rewrites and edits only) must read as the base does.
                checks['false_damage'] = (damage if run.exit_code == 0 else
                                          f'exit {run.exit_code}: {run.stderr.strip()[:300]}')
            # The silent-wrong check: a success that reports no damage beyond the clean
            # base's own (the unindexed bag's missing summary) must give the clean output.
            elif run.exit_code == 0 and protected and (
                    damage is None or damage == self.reference(spec)['damage']):
                # A legal rewrite or edit changes which CRCs a file has, not its content.
                integrity = protected != 'valid' and spec['base'] != 'legal.mcap'
                checks['wrong'] = self._differs(spec, run, path, where, integrity)
            failed = classify(spec, run, checks)
            ok = ('error_one_line' if run.exit_code == 1 else
                  'ok_damage_reported' if damage is not None else 'ok_clean')
            result = _result(spec, failed, ok, run.exit_code, run.stderr,
                             argv=['satphase', *argv], rss_kib=run.rss_kib)
            if isinstance(checks.get('wrong'), str):
                result['wrong'] = checks['wrong']
                result['protection'] = protected
            if checks.get('false_damage'):
                result['false_damage'] = str(checks['false_damage'])
            result['valid_input'] = protected == 'valid'
            return result
        finally:
            shutil.rmtree(where, ignore_errors=True)

    def _differs(self, spec: dict[str, Any], run: Run, path: Path, where: Path,
                 integrity: bool = True) -> str | bool:
        """A description of how the run's output differs from the clean run's, or False
        (``integrity``: the ``info`` line of the CRCs and summary checks compared too)."""
        reference = self.reference(spec)['output']
        if spec['command'] == 'info':
            if not integrity:
                reference = _normalise(reference, path, integrity=False)
            got = _normalise(run.stdout, path, integrity)
            return False if got == reference else f'info output differs:\n{got}'
        try:
            got_messages = bag_messages(where / 'out.mcap')
        except Exception as err:  # the run said it succeeded: its output must be readable
            return f'output unreadable: {err!r}'
        if got_messages == reference:
            return False
        counts = {t: (len(got_messages.get(t, [])), len(reference.get(t, [])))
                  for t in sorted(set(got_messages) | set(reference))}
        return f'messages per topic (got, clean): {counts}'


def _result(spec: dict[str, Any], failed: list[str], ok: str, exit_code: int | None,
            stderr: str, **extra: Any) -> dict[str, Any]:
    order = [f for f in FAILURES if f in failed]
    half = STDERR_HEAD_CHARS // 2
    if len(stderr) > STDERR_HEAD_CHARS:  # the head names the error, the tail the exception
        stderr = stderr[:half] + '\n[...]\n' + stderr[-half:]
    return {'spec': spec, 'outcome': order[0] if order else ok, 'failed': order,
            'exit_code': exit_code, 'stderr_head': stderr, **extra}


_WORKER: Worker | None = None


def _init_worker(corpus: str, scratch: str) -> None:
    global _WORKER
    _set_limits()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER = Worker(Path(corpus), Path(scratch))


def _run_in_worker(spec: dict[str, Any]) -> dict[str, Any]:
    assert _WORKER is not None
    started = time.monotonic()
    try:
        result = _WORKER.run(spec)
    except CaseTimeout:  # in the fuzzer's own code (materialising, comparing)
        result = _result(spec, ['timeout'], '', None, 'timed out outside the command')
    result['seconds'] = round(time.monotonic() - started, 3)
    return result


# ----------------------------------------------------------------------------- campaign


def run_campaign(cases: int, seed: int, out: Path, workers: int = 2,
                 subprocess_share: float = DEFAULT_SUBPROCESS_SHARE, first: int = 0,
                 progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run cases ``first`` .. ``first + cases - 1``; returns the report (also written to
    ``out/report.json``)."""
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    out.mkdir(parents=True, exist_ok=True)
    corpus, scratch = out / 'corpus', out / 'scratch'
    started = time.monotonic()
    build_corpus(corpus)
    scratch.mkdir(exist_ok=True)
    specs = [make_case(corpus, seed, i, subprocess_share) for i in range(first, first + cases)]
    results: list[dict[str, Any]] = []
    context = multiprocessing.get_context('fork')
    pending = list(specs)
    while pending:  # a pool is rebuilt if a worker hangs where SIGALRM cannot reach it
        done: set[int] = set()
        with context.Pool(workers, _init_worker, (str(corpus), str(scratch)),
                          maxtasksperchild=CASES_PER_WORKER) as pool:
            iterator = pool.imap_unordered(_run_in_worker, pending)
            try:
                for result in _next_results(iterator):
                    results.append(result)
                    done.add(result['spec']['index'])
                    if progress:
                        progress(len(results), cases)
            except multiprocessing.TimeoutError:
                pool.terminate()
        hung = [s for s in pending if s['index'] not in done]
        if len(hung) == len(pending) and hung:
            results.append(_result(hung[0], ['timeout'], '', None, 'worker hung'))
            hung = hung[1:]
        pending = hung
    shutil.rmtree(scratch, ignore_errors=True)
    elapsed = time.monotonic() - started
    return write_report(results, out, seed, elapsed)


def _next_results(iterator: Any) -> Iterator[dict[str, Any]]:
    while True:
        try:
            yield iterator.next(timeout=CASE_TIMEOUT_S * 3)
        except StopIteration:
            return


def signature(result: dict[str, Any]) -> str:
    """A short name of how a failing case failed, to count alike failures together:
    the input kind and command, and the exception (traceback, rss_over), the protection and
    first op (silent_wrong_result) or the first line of the error."""
    spec = result['spec']
    target = spec['target'] if spec['target'] and BASES[spec['base']] == 'folder' else ''
    where = f"{BASES[spec['base']]}{'/' + Path(target).suffix if target else ''} " \
            f"{spec['command']}"
    lines = [line for line in result['stderr_head'].strip().splitlines() if line.strip()]
    if result['outcome'] in ('traceback', 'rss_over'):
        last = lines[-1] if lines else ''
        return f"{where}: {last.split(':')[0].strip()[:60]}"
    if result['outcome'] == 'silent_wrong_result':
        return f"{where}: {result.get('protection')} {spec['ops'][0][0]}"
    if result['outcome'] == 'false_damage':
        text = re.sub(r'\d+', 'N', str(result.get('false_damage', '')))
        return f"{where}: {text[:80]}"
    first = re.sub(r'\S*/\d+-case/', '', lines[0]) if lines else ''
    return f"{where}: {first[:60]}"


def write_report(results: list[dict[str, Any]], out: Path, seed: int, elapsed: float
                 ) -> dict[str, Any]:
    results.sort(key=lambda r: r['spec']['index'])
    counts = {name: 0 for name in OK_OUTCOMES + FAILURES}
    checks = {name: 0 for name in FAILURES}
    for result in results:
        counts[result['outcome']] += 1
        for name in result['failed']:
            checks[name] += 1
    signatures: dict[str, dict[str, int]] = {}
    for result in results:
        if result['failed']:
            by_outcome = signatures.setdefault(result['outcome'], {})
            name = signature(result)
            by_outcome[name] = by_outcome.get(name, 0) + 1
    signatures = {outcome: dict(sorted(names.items(), key=lambda item: -item[1]))
                  for outcome, names in signatures.items()}
    failing: dict[str, list[dict[str, Any]]] = {}
    for result in results:
        if result['failed'] and len(failing.get(result['outcome'], [])) < \
                REPORT_CASES_PER_OUTCOME:
            failing.setdefault(result['outcome'], []).append(result)
    report = {'seed': seed, 'cases': len(results), 'seconds': round(elapsed, 1),
              'cases_per_second': round(len(results) / elapsed, 2) if elapsed else None,
              'counts': counts, 'failed_checks': checks,
              'valid_inputs': sum(1 for r in results if r.get('valid_input')),
              'silent_wrong_by_protection': {
                  level: sum(1 for r in results if r.get('protection') == level)
                  for level in ('crc', 'index', 'valid')},
              'failing_indices': {name: [r['spec']['index'] for r in results
                                         if name in r['failed']] for name in FAILURES},
              'signatures': signatures, 'failing_cases': failing}
    (out / 'report.json').write_text(json.dumps(report, indent=1, default=str) + '\n')
    return report


def format_counts(report: dict[str, Any]) -> str:
    lines = [f"{report['cases']} cases (seed {report['seed']}) in {report['seconds']} s: "
             f"{report['cases_per_second']} cases/s; {report['valid_inputs']} valid inputs "
             '(legal rewrites and edits: any damage reported is false_damage)',
             f"{'outcome':<22} {'cases':>7} {'failed check':>13}"]
    for name, count in report['counts'].items():
        check = report['failed_checks'].get(name, '')
        lines.append(f'{name:<22} {count:>7} {check:>13}')
    return '\n'.join(lines)


def replay_one(seed: int, index: int, out: Path, mode: str | None) -> dict[str, Any]:
    """Run one case in this process (``mode``: force 'inproc' or 'subprocess')."""
    corpus = out / 'corpus'
    if not corpus.exists():
        build_corpus(corpus)
    spec = make_case(corpus, seed, index, DEFAULT_SUBPROCESS_SHARE)
    if mode:
        spec['mode'] = mode
    worker = Worker(corpus, out / 'scratch')
    return worker.run(copy.deepcopy(spec))


def minimise(worker: Worker, result: dict[str, Any]) -> list[Any]:
    """The shortest sub-list of the case's ops found that still fails the same way (each op
    alone, then dropping one op at a time): the recipe to report."""
    spec, outcome = result['spec'], result['outcome']

    def fails_alike(ops: list[Any]) -> bool:
        trial = {k: v for k, v in spec.items() if k != 'payload_hex'}
        return worker.run(dict(copy.deepcopy(trial), ops=ops))['outcome'] == outcome

    ops = list(spec['ops'])
    for op in ops if len(ops) > 1 else []:
        if fails_alike([op]):
            return [op]
    shrunk = True
    while shrunk and len(ops) > 1:
        shrunk = False
        for i in range(len(ops)):
            if fails_alike(ops[:i] + ops[i + 1:]):
                ops, shrunk = ops[:i] + ops[i + 1:], True
                break
    return ops


def minimise_report(report: dict[str, Any], out: Path, per_outcome: int) -> None:
    """Add ``minimal_ops`` to the first ``per_outcome`` failing cases of each outcome."""
    _set_limits()  # this process now runs hostile cases itself
    worker = Worker(out / 'corpus', out / 'scratch')
    for cases in report['failing_cases'].values():
        for result in cases[:per_outcome]:
            result['minimal_ops'] = minimise(worker, result)
    (out / 'report.json').write_text(json.dumps(report, indent=1, default=str) + '\n')


def format_recipes(report: dict[str, Any]) -> str:
    lines = []
    for outcome, cases in report['failing_cases'].items():
        lines.append(f'{outcome}:')
        for result in cases:
            if 'minimal_ops' in result:
                spec = result['spec']
                where = spec['base'] + (f"/{spec['target']}" if spec['target'] else '')
                stderr = result['stderr_head'].strip().splitlines()
                lines.append(f"  case {spec['index']}: {spec['command']} {where} "
                             f"{json.dumps(result['minimal_ops'])} -> "
                             f"{result.get('wrong', stderr[-1] if stderr else '')!s:.160}")
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--out', type=Path, default=Path('fuzz-out'))
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--first', type=int, default=0, help='index of the first case')
    parser.add_argument('--subprocess-share', type=float, default=DEFAULT_SUBPROCESS_SHARE)
    parser.add_argument('--case', type=int, help='re-run this one case and print it')
    parser.add_argument('--mode', choices=('inproc', 'subprocess'),
                        help='with --case: how to run it')
    parser.add_argument('--minimise', type=int, default=0, metavar='N',
                        help='shrink the ops of the first N failing cases of each outcome')
    args = parser.parse_args(argv)
    if args.case is not None:
        os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
        result = replay_one(args.seed, args.case, args.out, args.mode)
        print(json.dumps(result, indent=1, default=str))
        return 0 if not result['failed'] else 1

    def progress(done: int, total: int) -> None:
        if done % 500 == 0 or done == total:
            print(f'  {done}/{total}', file=sys.stderr, flush=True)

    report = run_campaign(args.cases, args.seed, args.out, args.workers,
                          args.subprocess_share, args.first, progress)
    print(format_counts(report))
    if args.minimise:
        (args.out / 'scratch').mkdir(exist_ok=True)
        minimise_report(report, args.out, args.minimise)
        shutil.rmtree(args.out / 'scratch', ignore_errors=True)
        print(format_recipes(report))
    print(f"report: {args.out / 'report.json'}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
