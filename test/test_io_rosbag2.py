"""rosbag2 folders: version, storage identifier and compression are checked; a compressed bag
is read correctly or refused with a clear BagError, never read as if it were plain."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from satphase.errors import BagError
from satphase.io import messages as M
from satphase.io.reader import ROSBAG2_MAX_VERSION, open_bag, rosbag2_folder
from satphase.io.recover import recover_bag
from satphase.io.storage_mcap import ROSBAG2_METADATA_NAME
from satphase.io.writer import BagWriter

T0 = 1_767_225_600 * 10**9
DT = 50_000_000


def _rosbags_bag(folder: Path, plugin: str, mode: str | None, n: int = 30
                 ) -> list[tuple[str, int, bytes]]:
    """A rosbag2 folder written by rosbags (mode: None, 'FILE' or 'MESSAGE', zstd)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(folder, version=9, storage_plugin=getattr(StoragePlugin, plugin))
    if mode is not None:
        writer.set_compression(getattr(CompressionMode, mode), CompressionFormat.ZSTD)
    expected = []
    with writer as w:
        ci = w.add_connection(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED, typestore=store)
        cv = w.add_connection(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED, typestore=store)
        for k in range(n):
            stamp = T0 + k * DT
            a = M.encode_inertia_stamped(stamp, 'body', 1.0, (0, 0, 0), (1, 0, 0, 2, 0, 3 + k))
            b = M.encode_vector3_stamped(stamp, 'body', (0, 0, k))
            w.write(ci, stamp, a)
            w.write(cv, stamp, b)
            expected += [(M.TOPIC_INERTIA, stamp, a), (M.TOPIC_INTERNAL_MOMENTUM, stamp, b)]
    return expected


def _got(reader) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, bytes(m.data)) for m in reader.messages()]


def _edit_metadata(folder: Path, **changes: object) -> None:
    meta = folder / 'metadata.yaml'
    info = yaml.safe_load(meta.read_text())
    for key, value in changes.items():
        if value is None:
            info['rosbag2_bagfile_information'].pop(key, None)
        else:
            info['rosbag2_bagfile_information'][key] = value
    meta.write_text(yaml.safe_dump(info))


# --------------------------------------------------------------------------- compression


@pytest.mark.parametrize('plugin', ['MCAP', 'SQLITE3'])
def test_file_compressed_bag_is_read_correctly(tmp_path: Path, plugin: str) -> None:
    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, plugin, 'FILE')
    listed = [p.name for p in folder.iterdir() if p.name != 'metadata.yaml']
    assert len(listed) == 1 and listed[0].endswith('.zstd')
    reader = open_bag(folder)
    assert reader.compression_mode == 'file'
    assert reader.files == [folder / listed[0]]
    assert reader.topics == {M.TOPIC_INERTIA: M.TYPE_INERTIA_STAMPED,
                             M.TOPIC_INTERNAL_MOMENTUM: M.TYPE_VECTOR3_STAMPED}
    assert reader.message_counts == {M.TOPIC_INERTIA: 30, M.TOPIC_INTERNAL_MOMENTUM: 30}
    assert _got(reader) == expected and reader.damage is None
    assert [m.data for m in reader.messages([M.TOPIC_INTERNAL_MOMENTUM])] == \
        [d for t, _, d in expected if t == M.TOPIC_INTERNAL_MOMENTUM]
    reader.close()
    with pytest.raises(BagError, match='closed'):
        list(reader.messages())
    with pytest.raises(BagError, match='zstd-compressed'):
        open_bag(folder / listed[0])   # the compressed storage file alone: refused


@pytest.mark.parametrize('plugin', ['MCAP', 'SQLITE3'])
def test_message_compressed_bag_is_read_correctly(tmp_path: Path, plugin: str) -> None:
    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, plugin, 'MESSAGE')
    reader = open_bag(folder)
    assert reader.compression_mode == 'message'
    assert _got(reader) == expected and reader.damage is None
    assert reader.messages_read == len(expected)
    # The storage file alone: rosbag2 (and rosbags) store the bag information inside it (the
    # MCAP metadata record 'rosbag2', the sqlite3 'metadata' table); it says 'message'.
    storage = next(p for p in folder.iterdir() if p.suffix in ('.mcap', '.db3'))
    alone = open_bag(storage)
    assert alone.compression_mode == 'message'
    assert _got(alone) == expected


def test_uncompressed_and_uppercase_modes(tmp_path: Path) -> None:
    folder = tmp_path / 'plain'
    expected = _rosbags_bag(folder, 'MCAP', None)
    assert open_bag(folder).compression_mode == ''
    _edit_metadata(folder, compression_mode='NONE', compression_format='')
    assert _got(open_bag(folder)) == expected
    folder2 = tmp_path / 'upper'
    expected2 = _rosbags_bag(folder2, 'MCAP', 'MESSAGE')
    _edit_metadata(folder2, compression_mode='MESSAGE', compression_format='zstd')  # rosbag2
    assert _got(open_bag(folder2)) == expected2


@pytest.mark.parametrize('mode, fmt, match', [
    ('file', 'lz4', "only 'zstd'"),
    ('message', 'bz2', "only 'zstd'"),
    ('message', '', "only 'zstd'"),
    ('file', None, "only 'zstd'"),
    ('storage', 'zstd', 'compression_mode'),
    ('sometimes', 'zstd', 'compression_mode'),
])
def test_unreadable_compression_is_refused(tmp_path: Path, mode: str, fmt: str | None,
                                           match: str) -> None:
    folder = tmp_path / 'bag'
    _rosbags_bag(folder, 'MCAP', 'MESSAGE')
    _edit_metadata(folder, compression_mode=mode, compression_format=fmt)
    with pytest.raises(BagError, match=match):
        open_bag(folder)


def test_file_mode_but_not_compressed_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / 'bag'
    _rosbags_bag(folder, 'MCAP', None)
    _edit_metadata(folder, compression_mode='file', compression_format='zstd')
    with pytest.raises(BagError, match='not zstd-compressed'):
        open_bag(folder)


def test_message_mode_payload_that_does_not_decompress(tmp_path: Path) -> None:
    """A payload that is no zstd frame is skipped and reported, never yielded as is."""
    path = tmp_path / 'lone.mcap'
    import zstandard

    good = M.encode_vector3_stamped(1, 'body', (1.0, 2.0, 3.0))
    with BagWriter(path) as w:
        w.add_topic('/v', M.TYPE_VECTOR3_STAMPED)
        w.add_metadata(ROSBAG2_METADATA_NAME, {'serialized_metadata': yaml.safe_dump(
            {'version': 9, 'compression_mode': 'message', 'compression_format': 'zstd'})})
        w.write('/v', 1, zstandard.ZstdCompressor().compress(good))
        w.write('/v', 2, good)                      # plain CDR: not a zstd frame
        w.write('/v', 3, zstandard.ZstdCompressor().compress(good)[:-3])   # truncated
    reader = open_bag(path)
    assert [(m.log_time_ns, m.data) for m in reader.messages()] == [(1, good)]
    assert '2 message(s) do not decompress' in (reader.damage or '')


def test_truncated_file_compressed_storage(tmp_path: Path) -> None:
    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, 'MCAP', 'FILE', n=4000)
    storage = next(folder.glob('*.zstd'))
    data = storage.read_bytes()
    storage.write_bytes(data[:len(data) * 3 // 4])
    reader = open_bag(folder)
    got = _got(reader)
    assert got == expected[:len(got)]
    assert 'zstd stream truncated' in (reader.damage or '')


def test_file_compressed_in_several_frames(tmp_path: Path) -> None:
    import zstandard

    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, 'MCAP', None, n=200)
    plain = next(folder.glob('*.mcap'))
    data = plain.read_bytes()
    cut = len(data) // 3
    (folder / f'{plain.name}.zstd').write_bytes(
        zstandard.ZstdCompressor().compress(data[:cut])
        + zstandard.ZstdCompressor(write_content_size=False).compress(data[cut:]))
    plain.unlink()
    _edit_metadata(folder, compression_mode='file', compression_format='zstd',
                   relative_file_paths=[f'{plain.name}.zstd'])
    reader = open_bag(folder)
    assert _got(reader) == expected and reader.damage is None


def test_recover_writes_a_message_compressed_bag_decompressed(tmp_path: Path) -> None:
    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, 'MCAP', 'MESSAGE')
    out = tmp_path / 'plain.mcap'
    report = recover_bag(folder, out)
    assert report.messages_saved == len(expected) and report.damage is None
    reader = open_bag(out)
    assert ROSBAG2_METADATA_NAME not in reader.metadata and reader.compression_mode == ''
    assert _got(reader) == expected


# --------------------------------------------------------------------------- version, storage


def test_version_is_checked(tmp_path: Path) -> None:
    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, 'SQLITE3', None)
    for version in range(1, ROSBAG2_MAX_VERSION + 1):
        _edit_metadata(folder, version=version)
        assert rosbag2_folder(folder).version == version
        assert _got(open_bag(folder)) == expected
    _edit_metadata(folder, version=ROSBAG2_MAX_VERSION + 1)
    with pytest.raises(BagError, match=f'version {ROSBAG2_MAX_VERSION + 1} is newer'):
        open_bag(folder)
    for bad in ('9', 0, True, None):
        _edit_metadata(folder, version=bad)   # None: no version at all
        with pytest.raises(BagError, match='not a rosbag2 bag version'):
            open_bag(folder)


@pytest.mark.parametrize('identifier', ['leveldb', 'MCAP', '', None, 'rosbag_v2'])
def test_unknown_storage_identifier_is_refused(tmp_path: Path, identifier: str | None) -> None:
    folder = tmp_path / 'bag'
    _rosbags_bag(folder, 'MCAP', None)
    _edit_metadata(folder, storage_identifier=identifier)
    with pytest.raises(BagError, match='storage_identifier .* is not supported'):
        open_bag(folder)


def test_storage_identifier_chooses_the_backend(tmp_path: Path) -> None:
    """The identifier, not the file name, decides how a storage file is read."""
    folder = tmp_path / 'bag'
    expected = _rosbags_bag(folder, 'SQLITE3', None)
    db3 = next(folder.glob('*.db3'))
    renamed = db3.with_name('storage_0.bin')
    shutil.move(db3, renamed)
    _edit_metadata(folder, relative_file_paths=[renamed.name])
    assert _got(open_bag(folder)) == expected
    _edit_metadata(folder, storage_identifier='mcap')
    with pytest.raises(BagError, match='not an MCAP file'):
        open_bag(folder)


def test_malformed_metadata_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / 'bag'
    _rosbags_bag(folder, 'MCAP', None)
    meta = folder / 'metadata.yaml'
    meta.write_text('rosbag2_bagfile_information: [1, 2')
    with pytest.raises(BagError, match='not a rosbag2 metadata file'):
        open_bag(folder)
    meta.write_text('something_else: {}\n')
    with pytest.raises(BagError, match='not a rosbag2 metadata file'):
        open_bag(folder)
