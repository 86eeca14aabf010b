"""Hostile paths and outputs (issue 7): an output is never an input file, outputs are written
transactionally, and a bag folder cannot make satphase read outside it or block on a FIFO.

Every recipe checks the exit code or exception, a one-line error naming the file, the input
bytes unchanged, nothing under the final output name and no temporary left behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import stat
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

import satphase.io.writer as writer_module
import satphase.replay as replay_module
from satphase.cli import main
from satphase.errors import BagError, SatphaseError
from satphase.io import messages as M
from satphase.io.reader import open_bag, rosbag2_folder
from satphase.io.recover import recover_bag
from satphase.io.writer import AtomicFile, BagWriter
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

ROOT = Path(__file__).resolve().parent.parent
SECRET = 'TOPSECRET-root:x:0:0'
#: A command that should fail fast is given this long before it counts as hanging.
HANG_TIMEOUT_S = 60


# --------------------------------------------------------------------------- helpers


def tree(root: Path) -> dict[str, str]:
    """relative path -> sha256 (regular files) or the file kind, for every entry under
    ``root`` (hidden ones included): equal before and after = nothing changed, nothing left."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            mode = os.lstat(path).st_mode
            key = str(path.relative_to(root))
            if stat.S_ISREG(mode):
                out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
            else:
                out[key] = f'kind {stat.S_IFMT(mode):o}'
    return out


def run_cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str]:
    """``satphase ARGS`` in process: (exit code, stderr)."""
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def assert_one_line_error(err: str, *names: object) -> str:
    assert err.startswith('error: '), err
    assert err.count('\n') == 1 and err.endswith('\n'), err
    assert 'Traceback' not in err
    for name in names:
        assert str(name) in err, (name, err)
    return err


def no_partials(root: Path) -> None:
    left = [p for p in root.rglob('*') if '.partial-' in p.name]
    assert not left, left


@pytest.fixture(scope='module')
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('src') / 'small.mcap'
    simulate_bag('rigid', path, duration=2, rate=10)
    return path


def make_folder(folder: Path, bag: Path, relative: Any = None, **extra: Any) -> Path:
    """A rosbag2 folder holding a copy of ``bag`` as ``bag_0.mcap`` and a metadata.yaml
    listing ``relative`` (default: that file)."""
    folder.mkdir(parents=True)
    shutil.copy(bag, folder / 'bag_0.mcap')
    info = {'version': 9, 'storage_identifier': 'mcap',
            'relative_file_paths': ['bag_0.mcap'] if relative is None else relative, **extra}
    (folder / 'metadata.yaml').write_text(
        yaml.safe_dump({'rosbag2_bagfile_information': info}))
    return folder


# --------------------------------------------------------------------------- --summary


def test_summary_refuses_an_existing_file_without_overwrite(
        tmp_path: Path, small_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    keep = tmp_path / 'keep.json'
    keep.write_text('precious\n')
    before = tree(tmp_path)
    code, err = run_cli(capsys, 'replay', bag, '-o', tmp_path / 'out.mcap', '--summary', keep)
    assert code == 1
    assert_one_line_error(err, keep, '--overwrite')
    assert tree(tmp_path) == before            # no out.mcap, no temporaries, keep.json kept


@pytest.mark.parametrize('overwrite', [False, True])
def test_summary_is_never_the_input(tmp_path: Path, small_bag: Path, overwrite: bool,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """The recipe: ``replay in.mcap -o out.mcap --summary in.mcap`` turned in.mcap into
    JSON. Also through a hard link (same inode, other name)."""
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    os.link(bag, tmp_path / 'alias.json')
    before = tree(tmp_path)
    flags = ['--overwrite'] if overwrite else []
    for summary in (bag, tmp_path / 'alias.json'):
        code, err = run_cli(capsys, 'replay', bag, '-o', tmp_path / 'out.mcap',
                            '--summary', summary, *flags)
        assert code == 1
        assert_one_line_error(err, summary, 'input')
        assert tree(tmp_path) == before


def test_summary_is_never_a_file_of_an_input_folder(
        tmp_path: Path, small_bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = make_folder(tmp_path / 'bag', small_bag)
    before = tree(tmp_path)
    for summary in (folder / 'bag_0.mcap', folder / 'metadata.yaml'):
        code, err = run_cli(capsys, 'replay', folder, '-o', tmp_path / 'out.mcap',
                            '--summary', summary, '--overwrite')
        assert code == 1
        assert_one_line_error(err, summary)
        assert tree(tmp_path) == before


def test_summary_is_not_the_output(tmp_path: Path, small_bag: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    out = tmp_path / 'out.mcap'
    before = tree(tmp_path)
    code, err = run_cli(capsys, 'replay', bag, '-o', out, '--summary', out)
    assert code == 1
    assert_one_line_error(err, out, 'output')
    assert tree(tmp_path) == before
    # An existing OUT, replaced with --overwrite, is not the summary either.
    out.write_bytes(b'old output')
    before = tree(tmp_path)
    code, err = run_cli(capsys, 'replay', bag, '-o', out, '--summary',
                        tmp_path / '.' / 'out.mcap', '--overwrite')
    assert code == 1
    assert_one_line_error(err, 'output')
    assert tree(tmp_path) == before


def test_summary_replaced_only_with_overwrite(tmp_path: Path, small_bag: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    digest = hashlib.sha256(bag.read_bytes()).hexdigest()
    summary = tmp_path / 'summary.json'
    summary.write_text('old\n')
    code, err = run_cli(capsys, 'replay', bag, '-o', tmp_path / 'out.mcap',
                        '--summary', summary, '--overwrite')
    assert code == 0, err
    doc = json.loads(summary.read_text())
    assert doc['samples'] == 21 and doc['output'] == str(tmp_path / 'out.mcap')
    assert hashlib.sha256(bag.read_bytes()).hexdigest() == digest
    assert open_bag(tmp_path / 'out.mcap').message_counts[M.TOPIC_ATTITUDE] == 21
    no_partials(tmp_path)


def test_summary_recipe_as_a_subprocess(tmp_path: Path, small_bag: Path) -> None:
    """The issue's command line, exactly as a user runs it."""
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    before = tree(tmp_path)
    r = subprocess.run([sys.executable, '-m', 'satphase.cli', 'replay', str(bag), '-o',
                        str(tmp_path / 'out.mcap'), '--summary', str(bag)],
                       capture_output=True, text=True, timeout=HANG_TIMEOUT_S,
                       env={**os.environ, 'PYTHONPATH': str(ROOT)})
    assert r.returncode == 1 and r.stdout == ''
    assert_one_line_error(r.stderr, bag)
    assert tree(tmp_path) == before


# --------------------------------------------------------------------------- OUT = an input


@pytest.mark.parametrize('command', ['replay', 'recover'])
@pytest.mark.parametrize('target', ['storage', 'metadata', 'folder', 'hardlink', 'symlink'])
def test_output_is_never_a_file_of_the_input_folder(
        tmp_path: Path, small_bag: Path, command: str, target: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The recipe: a rosbag2 folder as IN, OUT one of its own storage files, --overwrite."""
    folder = make_folder(tmp_path / 'bag', small_bag)
    os.link(folder / 'bag_0.mcap', tmp_path / 'hard.mcap')
    os.symlink(folder / 'bag_0.mcap', tmp_path / 'soft.mcap')
    out = {'storage': folder / 'bag_0.mcap', 'metadata': folder / 'metadata.yaml',
           'folder': folder, 'hardlink': tmp_path / 'hard.mcap',
           'symlink': tmp_path / 'soft.mcap'}[target]
    before = tree(tmp_path)
    code, err = run_cli(capsys, command, folder, '-o', out, '--overwrite')
    assert code == 1
    assert_one_line_error(err, out)
    assert tree(tmp_path) == before


@pytest.mark.parametrize('function', [replay_bag, recover_bag])
def test_output_is_never_the_input_file(tmp_path: Path, small_bag: Path,
                                        function: Any) -> None:
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    os.link(bag, tmp_path / 'same.mcap')
    before = tree(tmp_path)
    for out in (bag, tmp_path / 'same.mcap', tmp_path / '.' / 'in.mcap'):
        with pytest.raises(BagError, match='input') as info:
            function(bag, out, overwrite=True)
        assert '\n' not in str(info.value)
        assert tree(tmp_path) == before


# --------------------------------------------------------------------------- transactional


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, '-c', 'pass'])
    child.wait()
    return child.pid


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path: Path) -> None:
    host = writer_module._HOST
    stale = tmp_path / f'.out.mcap.partial-{host}-{_dead_pid()}'
    stale_numbered = tmp_path / f'.out.mcap.partial-{host}-{_dead_pid()}.3'
    alive = tmp_path / f'.out.mcap.partial-{host}-{os.getppid()}'       # a live writer
    other_host = tmp_path / f'.out.mcap.partial-elsewhere-{_dead_pid()}'  # shared storage
    other_output = tmp_path / f'.other.mcap.partial-{host}-{_dead_pid()}'
    for path in (stale, stale_numbered, alive, other_host, other_output):
        path.write_bytes(b'half a bag')
    with BagWriter(tmp_path / 'out.mcap', atomic=True) as writer:
        writer.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
    assert not stale.exists() and not stale_numbered.exists()
    assert alive.exists() and other_host.exists() and other_output.exists()
    assert open_bag(tmp_path / 'out.mcap').topics == {'/v': M.TYPE_VECTOR3_STAMPED}


def test_atomic_bag_appears_only_on_close(tmp_path: Path) -> None:
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'old output')
    writer = BagWriter(out, overwrite=True, atomic=True)
    writer.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
    writer.write('/v', 1, M.encode_vector3_stamped(1, 'body', (1.0, 2.0, 3.0)))
    writer.flush()
    [partial] = tmp_path.glob('.out.mcap.partial-*')
    assert partial.name.endswith(f'-{os.getpid()}') and partial.stat().st_size > 0
    assert out.read_bytes() == b'old output'   # replaced only at the rename
    writer.close()
    assert not partial.exists()
    assert open_bag(out).message_counts == {'/v': 1}


def test_atomic_bag_discard_keeps_the_old_file(tmp_path: Path) -> None:
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'old output')
    with pytest.raises(RuntimeError):
        with BagWriter(out, overwrite=True, atomic=True) as writer:
            writer.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
            raise RuntimeError('boom')
    assert out.read_bytes() == b'old output'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out.mcap']


def test_atomic_commit_does_not_replace_a_file_that_appeared(tmp_path: Path) -> None:
    out = tmp_path / 'out.json'
    pending = AtomicFile(out)
    pending.stream.write(b'new')
    out.write_bytes(b'written meanwhile by someone else')
    with pytest.raises(BagError, match='exists') as info:
        pending.commit()
    assert str(out) in str(info.value) and '\n' not in str(info.value)
    assert out.read_bytes() == b'written meanwhile by someone else'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out.json']


def test_atomic_output_refuses_to_replace_a_non_regular_file(tmp_path: Path) -> None:
    fifo = tmp_path / 'out.mcap'
    os.mkfifo(fifo)
    with pytest.raises(BagError, match='not a regular file') as info:
        BagWriter(fifo, overwrite=True, atomic=True)
    assert str(fifo) in str(info.value)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out.mcap']


def test_atomic_output_through_a_symlink_replaces_its_target(tmp_path: Path) -> None:
    target = tmp_path / 'real.mcap'
    target.write_bytes(b'old')
    link = tmp_path / 'link.mcap'
    link.symlink_to(target)
    with BagWriter(link, overwrite=True, atomic=True) as writer:
        writer.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
    assert link.is_symlink() and open_bag(target).topics == {'/v': M.TYPE_VECTOR3_STAMPED}
    no_partials(tmp_path)


def test_live_writer_writes_the_final_name_directly(tmp_path: Path) -> None:
    """The recorders' default: flushed data is under the final name at once (kill -9)."""
    out = tmp_path / 'live.mcap'
    writer = BagWriter(out)
    writer.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
    writer.write('/v', 1, M.encode_vector3_stamped(1, 'body', (1.0, 2.0, 3.0)))
    writer.flush()
    assert [m.log_time_ns for m in open_bag(out).messages()] == [1]
    writer.close()
    no_partials(tmp_path)


class _Interrupted(BagError):
    pass


@pytest.mark.parametrize('error', [_Interrupted, KeyboardInterrupt])
def test_replay_failing_midway_leaves_no_output(tmp_path: Path, small_bag: Path,
                                                monkeypatch: pytest.MonkeyPatch,
                                                error: type[BaseException]) -> None:
    """A replay that fails after writing part of OUT: no partial file under the final name,
    an existing OUT (--overwrite) kept as it was, the temporary removed."""
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'old output')
    summary = tmp_path / 'summary.json'
    summary.write_text('old summary\n')
    # The pipeline fails once 30 halves have come: the bulk replay hands them in blocks
    # (feed_block, two halves a sample) or one by one, the per-message replay one by one.
    pipeline_class = replay_module.TelemetryPipeline
    fed = []

    def failing(real: Any, halves: Callable[..., int]) -> Any:
        def add(pipe: Any, *args: Any) -> Any:
            fed.append(halves(*args))
            if sum(fed) >= 30:
                assert [p.name for p in tmp_path.glob('.out.mcap.partial-*')] == \
                    [f'.out.mcap.partial-{writer_module._HOST}-{os.getpid()}']
                assert out.read_bytes() == b'old output'
                raise error('bad input midway')
            return real(pipe, *args)
        return add

    for name in ('add_inertia', 'add_internal_momentum'):
        monkeypatch.setattr(pipeline_class, name,
                            failing(getattr(pipeline_class, name), lambda *_: 1))
    monkeypatch.setattr(pipeline_class, 'feed_block', failing(
        pipeline_class.feed_block, lambda stamps, *_: 2 * len(stamps)))
    before = tree(tmp_path)
    with pytest.raises(error):
        replay_bag(bag, out, overwrite=True, summary_path=summary)
    assert sum(fed) >= 30 > sum(fed[:-1])     # it failed once, where it was meant to
    assert tree(tmp_path) == before


def test_recover_failing_midway_leaves_no_output(tmp_path: Path, small_bag: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    bag = Path(shutil.copy(small_bag, tmp_path / 'in.mcap'))
    out = tmp_path / 'out.mcap'
    written = []
    real_write_raw = BagWriter.write_raw

    def failing_write_raw(self: BagWriter, *args: Any) -> None:
        written.append(args)
        if len(written) == 10:
            raise BagError(f'cannot write {self.path}: disk full')
        real_write_raw(self, *args)

    monkeypatch.setattr(BagWriter, 'write_raw', failing_write_raw)
    before = tree(tmp_path)
    with pytest.raises(BagError, match='disk full'):
        recover_bag(bag, out)
    assert tree(tmp_path) == before


def test_simulate_failing_midway_leaves_no_output(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import satphase.simulate as simulate_module

    calls = []
    real_encode = simulate_module.encode_stamped_doubles

    def failing_encode(*args: Any) -> Any:
        calls.append(args)
        if len(calls) == 5:    # in the second block of samples: the first one is written
            raise SatphaseError('simulated failure')
        return real_encode(*args)

    monkeypatch.setattr(simulate_module, 'encode_stamped_doubles', failing_encode)
    with pytest.raises(SatphaseError, match='simulated failure'):
        simulate_bag('rigid', tmp_path / 'sim.mcap', duration=500, rate=10)
    assert len(calls) == 5
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- paths in metadata


@pytest.mark.parametrize('listed', ['../../secret.txt', 'ABSOLUTE', 'link.mcap'])
def test_storage_file_outside_the_folder_is_refused(
        tmp_path: Path, small_bag: Path, listed: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The recipe: metadata.yaml lists ``../../etc/passwd`` (or an absolute path, or a
    symlink leading out); satphase opened it and quoted its first bytes."""
    secret = tmp_path / 'secret.txt'
    secret.write_text(SECRET + '\n')
    folder = tmp_path / 'a' / 'bag'
    if listed == 'ABSOLUTE':
        listed = str(secret)
    make_folder(folder, small_bag, relative=[listed])
    (folder / 'link.mcap').symlink_to(secret)
    before = tree(tmp_path)
    for command in ('info', 'replay', 'recover'):
        args = [command, folder] + ([] if command == 'info' else ['-o', tmp_path / 'out.mcap'])
        code, err = run_cli(capsys, *args)
        assert code == 1
        assert_one_line_error(err, folder)
        assert 'outside the bag folder' in err or 'absolute path' in err
        assert SECRET[:8] not in err and SECRET[:8].encode().hex(' ') not in err
        assert tree(tmp_path) == before
    # An outside storage file is refused by the checked folder reading itself.
    with pytest.raises(BagError):
        rosbag2_folder(folder)


def test_metadata_yaml_leading_outside_is_refused(tmp_path: Path, small_bag: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    secret = tmp_path / 'secret.yaml'
    secret.write_text(f'{SECRET}: [\n')
    folder = make_folder(tmp_path / 'bag', small_bag)
    (folder / 'metadata.yaml').unlink()
    (folder / 'metadata.yaml').symlink_to(secret)
    before = tree(tmp_path)
    code, err = run_cli(capsys, 'info', folder)
    assert code == 1
    assert_one_line_error(err, folder, 'metadata.yaml', 'outside the bag folder')
    assert SECRET[:8] not in err
    assert tree(tmp_path) == before


def test_symlink_inside_the_folder_is_followed(tmp_path: Path, small_bag: Path) -> None:
    folder = make_folder(tmp_path / 'bag', small_bag, relative=['alias.mcap'])
    (folder / 'alias.mcap').symlink_to('bag_0.mcap')
    assert open_bag(folder).message_counts == open_bag(small_bag).message_counts


@pytest.mark.parametrize('relative, match', [
    ('bag_0.mcap', 'not a list'),
    ({'bag_0.mcap': 1}, 'not a list'),
    ([7], 'not a file name'),
    ([['bag_0.mcap']], 'not a file name'),
    ([''], 'not a file name'),
    (['bag_0.mcap', './bag_0.mcap'], 'listed twice'),
    (['.'], 'directory'),
    (['missing\nfile.mcap'], 'missing'),
])
def test_malformed_relative_file_paths_are_refused(
        tmp_path: Path, small_bag: Path, relative: Any, match: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """``relative_file_paths`` as a string was iterated letter by letter."""
    folder = make_folder(tmp_path / 'bag', small_bag, relative=relative)
    before = tree(tmp_path)
    with pytest.raises(BagError, match=match):
        open_bag(folder)
    code, err = run_cli(capsys, 'replay', folder, '-o', tmp_path / 'out.mcap')
    assert code == 1
    assert_one_line_error(err, folder, match)
    assert tree(tmp_path) == before


def test_same_name_in_two_subfolders_file_compressed(tmp_path: Path) -> None:
    """Two file-compressed storage files with one name (in two subfolders) decompress to two
    copies: the second must not overwrite the first (which read it twice)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    parts = []
    for k in range(2):
        part = tmp_path / f'p{k}' / 'bag'
        part.parent.mkdir()
        writer = Writer(part, version=9)
        writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
        with writer as w:
            cid = w.add_connection(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED,
                                   typestore=store)
            for j in range(5):
                stamp = 10 * j + k
                w.write(cid, stamp, M.encode_vector3_stamped(stamp, 'body', (k, j, 0.0)))
        parts.append(part)
    names = [next(p.glob('*.zstd')).name for p in parts]
    assert names[0] == names[1]
    folder = tmp_path / 'both'
    folder.mkdir()
    for k, part in enumerate(parts):
        (folder / f's{k}').mkdir()
        shutil.copy(part / names[k], folder / f's{k}' / names[k])
    info = yaml.safe_load((parts[0] / 'metadata.yaml').read_text())
    info['rosbag2_bagfile_information']['relative_file_paths'] = [f's{k}/{names[k]}'
                                                                  for k in range(2)]
    (folder / 'metadata.yaml').write_text(yaml.safe_dump(info))
    with open_bag(folder) as reader:
        assert [m.log_time_ns for m in reader.messages()] == sorted(
            10 * j + k for j in range(5) for k in range(2))


# --------------------------------------------------------------------------- non-regular files


def _run_with_timeout(*args: object) -> subprocess.CompletedProcess[str]:
    """``satphase ARGS`` as a subprocess, so that a hang fails the test instead of the run."""
    return subprocess.run([sys.executable, '-m', 'satphase.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=HANG_TIMEOUT_S,
                          env={**os.environ, 'PYTHONPATH': str(ROOT)})


@pytest.mark.parametrize('kind', ['fifo', 'directory', 'socket'])
@pytest.mark.slow
def test_non_regular_storage_file_is_refused(tmp_path: Path, small_bag: Path,
                                             kind: str) -> None:
    """The recipe: a storage file that is a FIFO hung the reader."""
    folder = make_folder(tmp_path / 'bag', small_bag, relative=['bag_0.mcap', 'bag_1.mcap'])
    odd = folder / 'bag_1.mcap'
    if kind == 'fifo':
        os.mkfifo(odd)
    elif kind == 'directory':
        odd.mkdir()
    else:
        if len(str(odd)) > 100:
            pytest.skip('path too long for a unix socket')
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(odd))
        sock.close()
    before = tree(tmp_path)
    for args in (['info', folder], ['replay', folder, '-o', tmp_path / 'out.mcap'],
                 ['recover', folder, '-o', tmp_path / 'out.mcap']):
        r = _run_with_timeout(*args)
        assert r.returncode == 1
        assert_one_line_error(r.stderr, odd, 'not a regular file')
        assert tree(tmp_path) == before


@pytest.mark.parametrize('name', ['x.mcap', 'x.db3'])
@pytest.mark.slow
def test_non_regular_plain_input_is_refused(tmp_path: Path, name: str) -> None:
    fifo = tmp_path / name
    os.mkfifo(fifo)
    before = tree(tmp_path)
    for args in (['info', fifo], ['replay', fifo, '-o', tmp_path / 'out.mcap'],
                 ['recover', fifo, '-o', tmp_path / 'out.mcap']):
        r = _run_with_timeout(*args)
        assert r.returncode == 1
        assert_one_line_error(r.stderr, fifo, 'FIFO')
        assert tree(tmp_path) == before


def test_character_device_input_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = run_cli(capsys, 'info', '/dev/zero')
    assert code == 1
    assert_one_line_error(err, '/dev/zero', 'character device')


def test_folder_without_metadata_refuses_a_fifo(tmp_path: Path, small_bag: Path) -> None:
    folder = tmp_path / 'bag'
    folder.mkdir()
    os.mkfifo(folder / 'b.mcap')
    r = _run_with_timeout('info', folder)
    assert r.returncode == 1
    assert_one_line_error(r.stderr, folder / 'b.mcap', 'FIFO')
    # Beside a bag, it makes a folder of two bags: refused (exit 2) before either is opened.
    shutil.copy(small_bag, folder / 'a.mcap')
    r = _run_with_timeout('info', folder)
    assert r.returncode == 2
    assert_one_line_error(r.stderr, folder, 'satphase batch')
