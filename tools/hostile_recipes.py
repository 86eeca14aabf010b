"""Re-run every recipe of issue 7 ("hostile and damaged input") and check its bar.

    python tools/hostile_recipes.py [--out DIR] [--only NAME ...]

Each recipe builds a hostile input from the fuzzer's clean corpus (:func:`fuzz.build_corpus`)
and runs the real ``satphase`` entry point on it in a subprocess (:func:`fuzz.run_subprocess`:
a 30 s limit, 2 GiB address space, the peak RSS from ``wait4``). The bar, per recipe: the
expected outcome (a one-line ``error: ...`` with exit 1, damage reported with exit 0, or a
clean exit 0 where the recipe was a refusal that should not happen), within 30 s and under
1 GiB of RSS, every input byte-identical afterwards, and no output (nor a temporary) left
after a failure. Prints one line per recipe and exits 1 if any misses its bar.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sqlite3
import struct
import sys
import time
from pathlib import Path
from typing import Callable

import fuzz

ROOT = fuzz.ROOT
RSS_BAR_KIB = 1024 * 1024
TIME_BAR_S = 30.0
#: Uncompressed size the zstd bomb expands to (the fuzz campaign's recipe: 3 GiB).
ZSTD_BOMB_BYTES = 3 * 2**30
#: The lz4 bomb (an lz4 frame of zeros: lz4 compresses at most ~255:1, so 1 GiB is 4 MB).
LZ4_BOMB_BYTES = 2**30
#: The declared size of the "2 GiB chunk of zeros".
ZERO_CHUNK_BYTES = 2 * 2**30
#: A chunk of zeros stored uncompressed in the file, inside the default chunk limit.
PLAIN_ZERO_CHUNK_BYTES = 200 * 2**20
#: The large metadata.yaml of the recipe.
BIG_METADATA_BYTES = 50 * 10**6

#: The MCAP recipes' clean bag: a 60 s rotor simulation at 20 Hz (3603 messages) re-chunked
#: small (4 KiB chunks) by a replay, so that chunks can be deleted and duplicated.
CHUNKED = 'chunked.mcap'

_OP_CHUNK, _OP_CHANNEL, _OP_STATISTICS = 0x06, 0x04, 0x0B
_FOOTER = struct.Struct('<BQQQI')


@dataclasses.dataclass
class Recipe:
    """A built recipe: the command line (``IN``/``OUT``/``WHERE`` substituted), the inputs
    it must leave unchanged, the outputs that must not appear on failure, and the expected
    outcome: 'error' (one-line error, exit 1), 'damage' (exit 0, damage reported), 'ok'
    (exit 0), 'rejected' (exit 0, telemetry rejections counted in the summary)."""

    argv: list[str]
    inputs: list[Path]
    outputs: list[Path]
    expect: str
    forbid_in_stderr: str = ''


# ----------------------------------------------------------------------------- file surgery


def _records(data: bytes, start: int = 8) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the data section's records (up to DataEnd)."""
    out, pos = [], start
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, opcode, length))
        pos += 9 + length
        if opcode == 0x0F:
            break
    return out


def _footer(data: bytes) -> tuple[int, int]:
    _op, _len, start, offsets, _crc = _FOOTER.unpack_from(data, len(data) - 8 - _FOOTER.size)
    return start, offsets


def _splice(data: bytes, at: int, remove: int, insert: bytes = b'') -> bytes:
    """Edit the data section; the footer's summary offsets follow the edit."""
    start, offsets = _footer(data)
    delta = len(insert) - remove
    out = bytearray(data[:at] + insert + data[at + remove:])
    struct.pack_into('<QQ', out, len(out) - 8 - _FOOTER.size + 9, start + delta,
                     offsets + delta if offsets else 0)
    return bytes(out)


def _chunks(data: bytes) -> list[tuple[int, int]]:
    return [(pos, 9 + n) for pos, op, n in _records(data) if op == _OP_CHUNK]


def _chunk_record(compression: str, payload: bytes, declared: int) -> bytes:
    body = (struct.pack('<QQQI', 0, 0, declared, 0) + struct.pack('<I', len(compression))
            + compression.encode() + struct.pack('<Q', len(payload)) + payload)
    return struct.pack('<BQ', _OP_CHUNK, len(body)) + body


def _replace_first_chunk(data: bytes, record: bytes) -> bytes:
    offset, size = _chunks(data)[0]
    return _splice(data, offset, size, record)


def _strip_crcs(data: bytes) -> bytes:
    out = bytearray(data)
    for pos, opcode, _length in _records(data):
        if opcode == _OP_CHUNK:
            out[pos + 9 + 24:pos + 9 + 28] = bytes(4)
        elif opcode == 0x0F:
            out[pos + 9:pos + 13] = bytes(4)
    out[len(out) - 12:len(out) - 8] = bytes(4)
    return bytes(out)


def _zstd_zeros(size: int) -> bytes:
    import zstandard

    compressor = zstandard.ZstdCompressor(level=1).compressobj(size=size)
    block = bytes(64 * 2**20)
    parts = [compressor.compress(block) for _ in range(size // len(block))]
    parts.append(compressor.flush())
    return b''.join(parts)


# ----------------------------------------------------------------------------- recipes

Builder = Callable[[Path, Path], Recipe]
RECIPES: dict[str, Builder] = {}


def recipe(name: str) -> Callable[[Builder], Builder]:
    def register(build: Builder) -> Builder:
        RECIPES[name] = build
        return build
    return register


def _write(where: Path, name: str, data: bytes) -> Path:
    path = where / name
    path.write_bytes(data)
    return path


def _copy_folder(corpus: Path, base: str, where: Path) -> Path:
    import shutil

    folder = where / base
    shutil.copytree(corpus / base, folder)
    return folder


def _replay(path: Path, where: Path, *extra: str) -> list[str]:
    return ['replay', str(path), '-o', str(where / 'out.mcap'), '--summary',
            str(where / 'summary.json'), *extra]


def _bag_recipe(path: Path, where: Path, expect: str = 'damage', command: str = 'replay'
                ) -> Recipe:
    if command == 'replay':
        argv = _replay(path, where)
    elif command == 'info':
        argv = ['info', str(path)]
    else:
        argv = ['recover', str(path), '-o', str(where / 'out.mcap')]
    return Recipe(argv, [path], [where / 'out.mcap', where / 'summary.json'], expect)


@recipe('summary_is_the_input')
def _summary_is_input(corpus: Path, where: Path) -> Recipe:
    path = _write(where, 'in.mcap', (corpus / CHUNKED).read_bytes())
    return Recipe(['replay', str(path), '-o', str(where / 'out.mcap'), '--summary', str(path)],
                  [path], [where / 'out.mcap'], 'error')


@recipe('out_is_a_storage_file_of_the_input_folder')
def _out_is_storage(corpus: Path, where: Path) -> Recipe:
    folder = _copy_folder(corpus, 'r2_mcap', where)
    storage = next(p for p in folder.iterdir() if p.suffix == '.mcap')
    return Recipe(['replay', str(folder), '-o', str(storage), '--overwrite'], [folder], [],
                  'error')


@recipe('recover_out_is_a_storage_file_of_the_input_folder')
def _recover_out_is_storage(corpus: Path, where: Path) -> Recipe:
    folder = _copy_folder(corpus, 'r2_mcap', where)
    storage = next(p for p in folder.iterdir() if p.suffix == '.mcap')
    return Recipe(['recover', str(folder), '-o', str(storage), '--overwrite'], [folder], [],
                  'error')


@recipe('summary_topic_byte_flipped')
def _summary_topic_flip(corpus: Path, where: Path) -> Recipe:
    data = bytearray((corpus / CHUNKED).read_bytes())
    at = bytes(data).rindex(b'/satphase/internal_momentum')
    data[at + len('/satphase/internal_m') - 1] = ord('n')
    return _bag_recipe(_write(where, 'topic.mcap', bytes(data)), where)


@recipe('statistics_byte_flipped')
def _statistics_flip(corpus: Path, where: Path) -> Recipe:
    data = bytearray((corpus / CHUNKED).read_bytes())
    start, offsets = _footer(bytes(data))
    stats = [pos for pos, op, _n in _records(bytes(data), start) if op == _OP_STATISTICS][0]
    data[stats + 9 + 5] ^= 0xA5
    return _bag_recipe(_write(where, 'stats.mcap', bytes(data)), where, command='info')


@recipe('chunk_deleted')
def _chunk_deleted(corpus: Path, where: Path) -> Recipe:
    data = (corpus / CHUNKED).read_bytes()
    offset, size = _chunks(data)[len(_chunks(data)) // 2]
    return _bag_recipe(_write(where, 'deleted.mcap', _splice(data, offset, size)), where)


@recipe('chunk_duplicated')
def _chunk_duplicated(corpus: Path, where: Path) -> Recipe:
    data = (corpus / CHUNKED).read_bytes()
    offset, size = _chunks(data)[0]
    copy = data[offset:offset + size]
    return _bag_recipe(_write(where, 'dup.mcap', _splice(data, offset + size, 0, copy)), where)


@recipe('channel_id_redefined')
def _channel_redefined(corpus: Path, where: Path) -> Recipe:
    data = _strip_crcs((corpus / CHUNKED).read_bytes())
    pos, length = [(p, n) for p, op, n in _records(data) if op == _OP_CHANNEL][0]
    body = bytearray(data[pos + 9:pos + 9 + length])
    topic = bytes(body).index(b'/satphase/')
    body[topic + 1:topic + 2] = b'X'
    record = data[pos:pos + 9] + bytes(body)
    path = _write(where, 'redef.mcap', _splice(data, pos + 9 + length, 0, record))
    return _bag_recipe(path, where)


@recipe('zstd_chunk_expanding_to_3_GiB')
def _zstd_bomb(corpus: Path, where: Path) -> Recipe:
    bomb = _zstd_zeros(ZSTD_BOMB_BYTES)
    data = _replace_first_chunk((corpus / CHUNKED).read_bytes(),
                                _chunk_record('zstd', bomb, 4096))
    return _bag_recipe(_write(where, 'zbomb.mcap', data), where)


@recipe('lz4_chunk_expanding_to_1_GiB')
def _lz4_bomb(corpus: Path, where: Path) -> Recipe:
    import lz4.frame

    bomb = lz4.frame.compress(bytes(LZ4_BOMB_BYTES))
    data = _replace_first_chunk((corpus / CHUNKED).read_bytes(),
                                _chunk_record('lz4', bomb, 4096))
    return _bag_recipe(_write(where, 'lz4bomb.mcap', data), where)


@recipe('chunk_of_2_GiB_zeros_declared')
def _zero_chunk(corpus: Path, where: Path) -> Recipe:
    record = _chunk_record('zstd', _zstd_zeros(ZERO_CHUNK_BYTES), ZERO_CHUNK_BYTES)
    data = _replace_first_chunk((corpus / CHUNKED).read_bytes(), record)
    return _bag_recipe(_write(where, 'zeros.mcap', data), where)


@recipe('chunk_of_200_MiB_zeros_stored')
def _plain_zero_chunk(corpus: Path, where: Path) -> Recipe:
    record = _chunk_record('', bytes(PLAIN_ZERO_CHUNK_BYTES), PLAIN_ZERO_CHUNK_BYTES)
    data = _replace_first_chunk((corpus / CHUNKED).read_bytes(), record)
    return _bag_recipe(_write(where, 'plain_zeros.mcap', data), where)


@recipe('record_length_2_pow_63')
def _huge_length(corpus: Path, where: Path) -> Recipe:
    data = bytearray((corpus / CHUNKED).read_bytes())
    offset, _size = _chunks(bytes(data))[1]
    struct.pack_into('<Q', data, offset + 1, 2**63)
    return _bag_recipe(_write(where, 'length.mcap', bytes(data)), where)


_BOMB = ('a: &a ["x","x","x","x","x","x","x","x","x"]\n'
         + ''.join(f'{chr(98 + i)}: &{chr(98 + i)} [{",".join(["*" + chr(97 + i)] * 9)}]\n'
                   for i in range(9)))


def _metadata_recipe(corpus: Path, where: Path, text: bytes, expect: str = 'error') -> Recipe:
    folder = _copy_folder(corpus, 'r2_mcap', where)
    (folder / 'metadata.yaml').write_bytes(text)
    return Recipe(_replay(folder, where), [folder], [where / 'out.mcap', where / 'summary.json'],
                  expect)


@recipe('alias_bomb_in_metadata_yaml')
def _metadata_bomb(corpus: Path, where: Path) -> Recipe:
    original = (corpus / 'r2_mcap' / 'metadata.yaml').read_bytes()
    return _metadata_recipe(corpus, where, original + _BOMB.encode())


@recipe('alias_bomb_in_params_file')
def _params_bomb(corpus: Path, where: Path) -> Recipe:
    params = _write(where, 'bomb.yaml', ('/**:\n  ros__parameters:\n    x: 1\n' + _BOMB)
                    .encode())
    path = corpus / 'clean.mcap'
    return Recipe(_replay(path, where, '--params', str(params)), [path, params],
                  [where / 'out.mcap', where / 'summary.json'], 'error')


@recipe('alias_bomb_in_bag_parameters')
def _stored_bomb(corpus: Path, where: Path) -> Recipe:
    from satphase.io.reader import open_bag
    from satphase.io.writer import BagWriter

    path = where / 'stored.mcap'
    with open_bag(corpus / 'clean.mcap') as reader, BagWriter(path) as writer:
        for topic, type_name in reader.topics.items():
            writer.add_topic(topic, type_name)
        for message in reader.messages():
            writer.write(message.topic, message.log_time_ns, message.data)
        writer.add_metadata('satphase.parameters', {'yaml': _BOMB})
    return _bag_recipe(path, where, expect='error')


@recipe('metadata_yaml_of_50_MB')
def _big_metadata(corpus: Path, where: Path) -> Recipe:
    original = (corpus / 'r2_mcap' / 'metadata.yaml').read_bytes()
    padding = b'# ' + b'x' * 78 + b'\n'
    text = original + padding * (BIG_METADATA_BYTES // len(padding))
    return _metadata_recipe(corpus, where, text)


@recipe('non_utf8_metadata_yaml')
def _non_utf8_metadata(corpus: Path, where: Path) -> Recipe:
    original = (corpus / 'r2_mcap' / 'metadata.yaml').read_bytes()
    return _metadata_recipe(corpus, where, original + b'# \xff\xfe\n')


@recipe('non_utf8_params_file')
def _non_utf8_params(corpus: Path, where: Path) -> Recipe:
    params = _write(where, 'bad.yaml', b'/**:\n  ros__parameters:\n    inertial_frame_id: \xff\n')
    path = corpus / 'clean.mcap'
    return Recipe(_replay(path, where, '--params', str(params)), [path, params],
                  [where / 'out.mcap', where / 'summary.json'], 'error')


def _listing(corpus: Path, where: Path, listed: str) -> Recipe:
    original = (corpus / 'r2_mcap' / 'metadata.yaml').read_text()
    storage = fuzz._storage_file(corpus, 'r2_mcap')
    return _metadata_recipe(corpus, where, original.replace(storage, listed).encode())


@recipe('metadata_lists_a_path_leading_out')
def _path_out(corpus: Path, where: Path) -> Recipe:
    built = _listing(corpus, where, '../../../../../../etc/passwd')
    built.forbid_in_stderr = 'root:'
    return built


@recipe('metadata_lists_an_absolute_path')
def _path_absolute(corpus: Path, where: Path) -> Recipe:
    built = _listing(corpus, where, '/etc/passwd')
    built.forbid_in_stderr = 'root:'
    return built


@recipe('relative_file_paths_is_a_string')
def _paths_string(corpus: Path, where: Path) -> Recipe:
    storage = fuzz._storage_file(corpus, 'r2_mcap')
    original = (corpus / 'r2_mcap' / 'metadata.yaml').read_text()
    text = original.replace(f'relative_file_paths:\n  - {storage}',
                            f'relative_file_paths: {storage}')
    if text == original:
        raise RuntimeError('the metadata.yaml layout changed: fix this recipe')
    return _metadata_recipe(corpus, where, text.encode())


@recipe('storage_file_is_a_fifo')
def _fifo(corpus: Path, where: Path) -> Recipe:
    folder = _copy_folder(corpus, 'r2_mcap', where)
    storage = next(p for p in folder.iterdir() if p.suffix == '.mcap')
    storage.unlink()
    os.mkfifo(storage)
    return Recipe(_replay(folder, where), [folder / 'metadata.yaml'],
                  [where / 'out.mcap', where / 'summary.json'], 'error')


_SQL_RECIPES = {
    'db3_data_text': "UPDATE messages SET data = 'text' WHERE id = 3",
    'db3_data_null': 'UPDATE messages SET data = NULL WHERE id = 3',
    'db3_data_integer': 'UPDATE messages SET data = 12345 WHERE id = 3',
    'db3_timestamp_null': 'UPDATE messages SET timestamp = NULL WHERE id = 3',
    'db3_timestamp_text': "UPDATE messages SET timestamp = 'soon' WHERE id = 3",
    'db3_timestamp_negative': 'UPDATE messages SET timestamp = -1 WHERE id = 3',
}
#: Topic 1 is the inertia: without its name there is no telemetry to replay (an error,
#: naming the damage), where the other rows' damage leaves the rest to replay.
_SQL_ERROR_RECIPES = {'db3_topic_name_null': 'UPDATE topics SET name = NULL WHERE id = 1'}


def _sql_recipe(statement: str, expect: str = 'damage') -> Builder:
    def build(corpus: Path, where: Path) -> Recipe:
        path = _write(where, 'bad.db3', (corpus / 'alone.db3').read_bytes())
        connection = sqlite3.connect(path)
        # Without rosbag2's NOT NULL constraints, as a hand-made or foreign .db3 may be.
        for table in ('messages', 'topics'):
            connection.executescript(f'CREATE TABLE loose AS SELECT * FROM {table}; '
                                     f'DROP TABLE {table}; ALTER TABLE loose RENAME TO {table};')
        connection.execute(statement)
        connection.commit()
        connection.close()
        return _bag_recipe(path, where, expect)
    return build


for _name, _statement in _SQL_RECIPES.items():
    RECIPES[_name] = _sql_recipe(_statement)
for _name, _statement in _SQL_ERROR_RECIPES.items():
    RECIPES[_name] = _sql_recipe(_statement, 'error')


def _telemetry_recipe(where: Path, inertia_scale: float, internal: tuple[float, float, float],
                      at: int) -> Recipe:
    from satphase.core.scenarios import make_scenario
    from satphase.io import messages as M
    from satphase.io.writer import BagWriter

    samples = make_scenario('moving_mass').sample(20.0, 10.0)
    good = samples[at]
    samples.insert(at + 1, dataclasses.replace(
        good, stamp_ns=good.stamp_ns + 50_000_000,
        inertia=tuple(v * inertia_scale for v in good.inertia), internal_momentum=internal))
    path = where / 'extreme.mcap'
    with BagWriter(path) as writer:
        writer.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        writer.add_topic(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED)
        for s in samples:
            writer.write(M.TOPIC_INERTIA, s.stamp_ns, M.encode_inertia_stamped(
                s.stamp_ns, 'body', 1.0, (0.0, 0.0, 0.0), s.inertia))
            writer.write(M.TOPIC_INTERNAL_MOMENTUM, s.stamp_ns,
                         M.encode_vector3_stamped(s.stamp_ns, 'body', s.internal_momentum))
    return Recipe(_replay(path, where), [path], [], 'rejected')


@recipe('telemetry_internal_momentum_1e20')
def _lo_1e20(_corpus: Path, where: Path) -> Recipe:
    return _telemetry_recipe(where, 1.0, (1e20, 0.0, 0.0), 50)


@recipe('telemetry_internal_momentum_1e20_in_the_warm_up')
def _lo_1e20_warm_up(_corpus: Path, where: Path) -> Recipe:
    return _telemetry_recipe(where, 1.0, (1e20, 0.0, 0.0), 2)


@recipe('telemetry_internal_momentum_1e300')
def _lo_1e300(_corpus: Path, where: Path) -> Recipe:
    return _telemetry_recipe(where, 1.0, (1e300, 0.0, 0.0), 50)


@recipe('telemetry_inertia_1e-150')
def _inertia_tiny(_corpus: Path, where: Path) -> Recipe:
    return _telemetry_recipe(where, 1e-150, (0.0, 0.0, 0.0), 50)


@recipe('param_float_1e-9')
def _float_1e9(corpus: Path, where: Path) -> Recipe:
    path = corpus / 'clean.mcap'
    return Recipe(_replay(path, where, '-p', 'integration_tolerance:=1e-9'), [path], [], 'ok')


@recipe('params_file_yaml_syntax_error')
def _yaml_error(corpus: Path, where: Path) -> Recipe:
    params = _write(where, 'broken.yaml', b'/**:\n  ros__parameters:\n    a: [1, 2\n    b: {\n')
    path = corpus / 'clean.mcap'
    return Recipe(_replay(path, where, '--params', str(params)), [path, params],
                  [where / 'out.mcap', where / 'summary.json'], 'error')


# ----------------------------------------------------------------------------- checking


def _digests(paths: list[Path]) -> dict[str, dict[str, str]]:
    out = {}
    for p in paths:
        if p.is_fifo():
            out[str(p)] = {'fifo': ''}
        else:
            out[str(p)] = fuzz._digests(p)
    return out


def _verdict(built: Recipe, run: fuzz.Run, where: Path) -> list[str]:
    missed = []
    one_line_error = run.exit_code == 1 and run.stderr.startswith('error: ') \
        and run.stderr.count('\n') == 1
    if built.expect == 'error' and not one_line_error:
        missed.append(f'expected a one-line error, got exit {run.exit_code}: '
                      f'{run.stderr[:200]!r}')
    if built.expect in ('damage', 'ok', 'rejected') and run.exit_code != 0:
        missed.append(f'expected exit 0, got {run.exit_code}: {run.stderr[:200]!r}')
    if built.expect == 'damage' and run.exit_code == 0:
        summary = where / 'summary.json'
        if summary.exists():
            reported = json.loads(summary.read_text()).get('damage')
        else:
            reported = next((line for line in run.stdout.splitlines()
                             if line.startswith('damage:') and 'none' not in line), None)
        if not reported:
            missed.append('exit 0 but no damage reported')
    if built.expect == 'rejected' and run.exit_code == 0:
        rejections = json.loads((where / 'summary.json').read_text()).get('rejections', {})
        if sum(rejections.values()) != 1:
            missed.append(f'expected exactly the bad sample rejected, got {rejections}')
    if built.forbid_in_stderr and built.forbid_in_stderr in run.stderr:
        missed.append('the error quotes the file it must not open')
    if run.exit_code != 0:
        left = [p for p in built.outputs if p.exists()]
        left += [p for p in where.rglob('*') if '.partial-' in p.name]
        if left:
            missed.append(f'left behind: {[str(p) for p in left]}')
    return missed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path('recipes-out'))
    parser.add_argument('--only', nargs='*', default=None, help='recipe names')
    args = parser.parse_args(argv)
    corpus = args.out / 'corpus'
    fuzz.build_corpus(corpus)
    from satphase.replay import replay_bag
    from satphase.simulate import simulate_bag

    simulate_bag('rotor', corpus / 'rotor.mcap', duration=60.0, rate=20.0)
    replay_bag(corpus / 'rotor.mcap', corpus / CHUNKED, chunk_size=4096)
    names = args.only or list(RECIPES)
    failed = 0
    print(f"{'recipe':<50} {'exit':>4} {'time s':>7} {'RSS MB':>7}  verdict")
    for name in names:
        where = args.out / name
        if where.exists():
            import shutil
            shutil.rmtree(where)
        where.mkdir(parents=True)
        built = RECIPES[name](corpus, where)
        before = _digests(built.inputs)
        started = time.monotonic()
        run = fuzz.run_subprocess(built.argv, where)
        elapsed = time.monotonic() - started
        missed = _verdict(built, run, where)
        if _digests(built.inputs) != before:
            missed.append('an input changed')
        if elapsed > TIME_BAR_S or run.timed_out:
            missed.append(f'took {elapsed:.1f} s')
        if run.rss_kib > RSS_BAR_KIB:
            missed.append(f'peak RSS {run.rss_kib / 1024:.0f} MB')
        failed += bool(missed)
        first = (run.stderr.strip() or next((line for line in run.stdout.splitlines()
                                             if line.startswith(('damage', '  input damage'))),
                                            '')).replace(str(where), 'WHERE')
        verdict = 'ok' if not missed else 'MISSED: ' + '; '.join(missed)
        print(f'{name:<50} {run.exit_code!s:>4} {elapsed:>7.2f} {run.rss_kib / 1024:>7.0f}  '
              f'{verdict} | {first[:110]}')
        for p in where.iterdir():   # keep the disk small: the big inputs go at once
            if p.is_file() and p.stat().st_size > 10 * 2**20:
                p.unlink()
    print(f'{len(names) - failed} of {len(names)} recipes meet the bar')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
