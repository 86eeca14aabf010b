"""Reading bags: a damage-tolerant, log-time-ordered reader over the storage backends.

:func:`open_bag` accepts a ``.mcap`` file (from rosbag2, rosbags or satphase), a ``.db3``
file or a rosbag2 folder (``metadata.yaml``; mcap or sqlite3 storage). Each storage file is
read by a backend behind :class:`satphase.io.storage.StorageReader`
(:mod:`satphase.io.storage_mcap`, :mod:`satphase.io.storage_sqlite`); :class:`BagReader`
merges their streams. Damage is not an error: it is described in :attr:`BagReader.damage`.

rosbag2 folders are checked before anything is read: the ``metadata.yaml`` ``version``
(at most :data:`ROSBAG2_MAX_VERSION`), the ``storage_identifier`` (one of
:data:`ROSBAG2_STORAGE_IDENTIFIERS`) and the compression (``compression_mode`` file or
message, ``compression_format`` zstd). A file-compressed bag (each storage file one zstd
stream) is decompressed into a temporary folder, released by :meth:`BagReader.close`; in a
message-compressed bag every payload is decompressed as it is read. Anything else is refused
with a :class:`~satphase.errors.BagError`, never read as if it were plain. A single storage
file is checked the same way against the bag information rosbag2 stores inside it.

A folder's storage files and ``metadata.yaml`` must be regular files inside it once symlinks
are resolved (a listed ``../../etc/passwd`` or absolute path is refused, never opened), and a
bag file given directly must be a regular file: a FIFO or device is refused before it is
opened, as reading it would block.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import heapq
import os
import stat
import tempfile
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, NamedTuple, Sequence

import numpy as np
from numpy.typing import NDArray

from satphase.errors import BagError, UsageError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.storage import ChannelInfo, RawBlock, RawMessage, StorageReader, distinct_ids
from satphase.io.storage_mcap import McapStorage
from satphase.io.yaml_text import YamlTextError, read_yaml_file

__all__ = [
    'ROSBAG2_MAX_VERSION', 'ROSBAG2_STORAGE_IDENTIFIERS', 'BagMessage', 'BagReader',
    'BAG_FILE_SUFFIXES', 'ChannelInfo', 'MessageBlock', 'Rosbag2Folder', 'bags_in_folder',
    'folder_notice', 'open_bag', 'rosbag2_folder',
]

#: The newest rosbag2 ``metadata.yaml`` version read (9: Jazzy).
ROSBAG2_MAX_VERSION = 9
#: The rosbag2 storage identifiers read (``storage_identifier``; the backends:
#: :class:`~satphase.io.storage_mcap.McapStorage`, and
#: :class:`~satphase.io.storage_sqlite.SqliteStorage`, imported when a .db3 is opened).
ROSBAG2_STORAGE_IDENTIFIERS = ('mcap', 'sqlite3')
_COMPRESSION_MODES = {'': '', 'none': '', 'file': 'file', 'message': 'message'}
_ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'


class BagMessage(NamedTuple):
    """One stored message. Times are integer ns; ``data`` is the serialized (CDR) payload."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int = 0
    sequence: int = 0


#: The channel of a message whose channel id its file does not define.
_NO_CHANNEL = ChannelInfo('', '')
#: MessageBlock.topic_codes of at most this many messages: without numpy's per-topic passes.
_FEW_MESSAGES = 16


@dataclass(frozen=True, eq=False)
class MessageBlock:
    """Messages of one MCAP chunk as arrays (:class:`~satphase.io.storage.RawBlock`), in
    log-time order; ``channels``: channel id -> :class:`ChannelInfo` of their file."""

    block: RawBlock
    channels: Mapping[int, ChannelInfo]

    def __len__(self) -> int:
        return len(self.block)

    def topic_codes(self, codes: Mapping[str, int], default: int = 0) -> NDArray[np.int64]:
        """Per message, the code ``codes`` gives its topic (``default`` for the others)."""
        channel_ids = self.block.channel_ids
        if len(channel_ids) <= _FEW_MESSAGES:
            # A few messages (a block of one): topic by topic, one array made.
            channels = self.channels
            found = [codes.get(channels.get(cid, _NO_CHANNEL).topic)
                     for cid in channel_ids.tolist()]
            return np.array([default if code is None else code for code in found],
                            dtype=np.int64)
        out = np.full(len(channel_ids), default, dtype=np.int64)
        for cid in distinct_ids(channel_ids)[0].tolist():
            code = codes.get(self.channels.get(cid, _NO_CHANNEL).topic)
            if code is not None:
                out[channel_ids == cid] = code
        return out

    def messages(self) -> list[tuple[ChannelInfo, int, int, int, bytes]]:
        """The messages as :meth:`BagReader.raw_messages` yields them."""
        channels = self.channels
        return [(channels.get(cid, _NO_CHANNEL), log, pub, seq, data)
                for log, pub, seq, cid, data in self.block.messages()]


#: What :meth:`BagReader.raw_parts` yields: one message, or a chunk's messages as arrays.
RawPart = tuple[ChannelInfo, int, int, int, bytes] | MessageBlock

# ============================================================================ rosbag2 folders


@dataclass(frozen=True)
class Rosbag2Folder:
    """A rosbag2 folder as its ``metadata.yaml`` describes it (checked by
    :func:`rosbag2_folder`). ``compression_mode``: '' (none), 'file' or 'message';
    ``compression_format``: 'zstd' when compressed, else ''. Without a ``metadata.yaml``
    the storage files are found by suffix and ``version`` is None."""

    path: Path
    files: tuple[Path, ...]
    storage_identifier: str
    version: int | None = None
    compression_mode: str = ''
    compression_format: str = ''


def _check_compression(where: str, mode: Any, fmt: Any) -> tuple[str, str]:
    """Normalised (mode, format) of a bag's compression; BagError if not readable."""
    mode_text = '' if mode is None else str(mode).strip().lower()
    if mode_text not in _COMPRESSION_MODES:
        raise BagError(f"{where}: compression_mode {mode!r} is not one rosbag2 writes "
                       "('', 'none', 'file' or 'message'); not read")
    mode_text = _COMPRESSION_MODES[mode_text]
    if not mode_text:
        return '', ''
    fmt_text = '' if fmt is None else str(fmt).strip().lower()
    if fmt_text != 'zstd':
        raise BagError(f'{where}: {mode_text} compression with format {fmt!r} cannot be read '
                       "(only 'zstd' is supported); not read")
    return mode_text, fmt_text


def _file_kind(mode: int) -> str:
    """What a non-regular file is, for an error message."""
    for test, kind in ((stat.S_ISDIR, 'a directory'), (stat.S_ISFIFO, 'a FIFO'),
                       (stat.S_ISSOCK, 'a socket'), (stat.S_ISCHR, 'a character device'),
                       (stat.S_ISBLK, 'a block device')):
        if test(mode):
            return kind
    return 'not a regular file'


def _check_regular(path: Path, what: str) -> None:
    """BagError unless ``path`` is a regular file (checked before opening it: a FIFO or a
    device would block or never end)."""
    try:
        mode = os.stat(path).st_mode
    except OSError as err:
        raise BagError(f'cannot open {what} {path}: {err.strerror or err}') from err
    if not stat.S_ISREG(mode):
        raise BagError(f'{what} {path} is {_file_kind(mode)}, not a regular file; not read')


def _check_storage_file(folder: Path, file: Path, name: str, what: str = 'storage file'
                        ) -> None:
    """BagError unless ``file`` (listed as ``name``) is a regular file inside ``folder``
    once symlinks are resolved: a bag folder must not make satphase read (and quote in an
    error) a file elsewhere, nor open a FIFO."""
    try:
        real_folder = folder.resolve(strict=True)
        real = file.resolve(strict=True)
    except (OSError, RuntimeError) as err:  # RuntimeError: a symlink loop
        raise BagError(f'{folder}: cannot resolve {what} {name!r}: '
                       f'{getattr(err, "strerror", None) or err}') from err
    if not real.is_relative_to(real_folder):
        raise BagError(f'{folder}: {what} {name!r} is outside the bag folder; not read')
    _check_regular(file, what)


#: Suffixes of a bag given as one file.
BAG_FILE_SUFFIXES = ('.mcap', '.db3')


def bags_in_folder(folder: str | os.PathLike[str]) -> list[str]:
    """The names of the bags directly in a folder that is no rosbag2 bag (no
    ``metadata.yaml``): bag files (``.mcap``, ``.db3``) and rosbag2 folders, hidden entries
    and other files ignored. :class:`UsageError` if there are several: a folder of separate
    bags is not one run (``satphase batch`` replays each)."""
    base = Path(folder)
    try:
        entries = sorted(os.listdir(base))
    except OSError as err:
        raise BagError(f'cannot list {base}: {err.strerror or err}') from err
    found = []
    for name in entries:
        if name.startswith('.'):
            continue
        entry = base / name
        if name.endswith(BAG_FILE_SUFFIXES) and not entry.is_dir():
            found.append(name)
        elif entry.is_dir() and os.path.lexists(entry / 'metadata.yaml'):
            found.append(name)
    if len(found) > 1:
        shown = ', '.join(found[:3]) + (', ...' if len(found) > 3 else '')
        raise UsageError(f'{base} is not a bag (no metadata.yaml) but a folder of {len(found)} '
                         f'bags ({shown}); use satphase batch {base} -o OUTDIR to replay '
                         'each, or name one bag')
    return found


def folder_notice(path: str | os.PathLike[str]) -> str | None:
    """The notice for a folder without ``metadata.yaml`` holding exactly one bag (read as
    that bag), None for anything else; :class:`UsageError` for a folder of several bags."""
    p = Path(path)
    if not p.is_dir() or os.path.lexists(p / 'metadata.yaml'):
        return None
    found = bags_in_folder(p)
    if len(found) != 1:
        return None
    return (f'note: {p} is not a rosbag2 bag (no metadata.yaml); read as the one bag in it, '
            f'{p / found[0]}')


def rosbag2_folder(path: str | os.PathLike[str], *, limits: ReadLimits = DEFAULT_LIMITS
                   ) -> Rosbag2Folder:
    """Read and check the ``metadata.yaml`` of a rosbag2 folder.

    Raises :class:`BagError` for a missing or malformed metadata file, a ``version`` newer
    than :data:`ROSBAG2_MAX_VERSION`, a ``storage_identifier`` other than 'mcap' or
    'sqlite3', a compression other than zstd file/message compression, a
    ``relative_file_paths`` that is not a list of file names each listed once, or a storage
    file that is missing, outside the folder (symlinks resolved) or not a regular file.
    """
    folder = Path(path)
    meta = folder / 'metadata.yaml'
    if not os.path.lexists(meta):
        files = [folder / name for name in bags_in_folder(folder)]
        if not files:
            raise BagError(f'{folder} is a folder without metadata.yaml or bag files')
        _check_storage_file(folder, files[0], files[0].name)
        return Rosbag2Folder(folder, (files[0],),
                             'sqlite3' if files[0].suffix == '.db3' else 'mcap')
    _check_storage_file(folder, meta, meta.name, what='metadata file')
    try:
        info = read_yaml_file(meta, max_bytes=limits.max_yaml_size,
                              max_aliases=limits.max_yaml_aliases)
        info = info['rosbag2_bagfile_information']
        relative = info.get('relative_file_paths') or []
        version = info.get('version')
        storage = info.get('storage_identifier')
        mode, fmt = info.get('compression_mode'), info.get('compression_format')
    except YamlTextError as err:
        raise BagError(f'{meta} is not a rosbag2 metadata file: {err.reason}') from err
    except (OSError, KeyError, TypeError, AttributeError) as err:
        raise BagError(f'{meta} is not a rosbag2 metadata file: {err}') from err
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise BagError(f'{meta}: version {version!r} is not a rosbag2 bag version')
    if version > ROSBAG2_MAX_VERSION:
        raise BagError(f'{meta}: rosbag2 bag version {version} is newer than this reader '
                       f'supports (up to {ROSBAG2_MAX_VERSION}); not read')
    if not isinstance(storage, str) or storage not in ROSBAG2_STORAGE_IDENTIFIERS:
        raise BagError(f'{meta}: storage_identifier {storage!r} is not supported (readable: '
                       f'{", ".join(repr(s) for s in ROSBAG2_STORAGE_IDENTIFIERS)}); not read')
    mode, fmt = _check_compression(str(meta), mode, fmt)
    if not isinstance(relative, list):
        raise BagError(f'{meta}: relative_file_paths is not a list')
    files = []
    for name in relative:
        if not isinstance(name, str) or not name:
            raise BagError(f'{meta}: relative_file_paths entry {name!r} is not a file name')
        if Path(name).is_absolute():
            raise BagError(f'{meta}: storage file {name!r} is an absolute path; storage '
                           'files must be inside the bag folder; not read')
        candidate = folder / name
        if not os.path.lexists(candidate):
            # Older rosbag2 versions list paths relative to the folder's parent.
            candidate = folder / Path(name).name
        if not os.path.lexists(candidate):
            raise BagError(f'{folder}: storage file {name!r} listed in metadata.yaml is '
                           'missing')
        _check_storage_file(folder, candidate, name)
        for earlier in files:
            if os.path.samefile(earlier, candidate):
                raise BagError(f'{meta}: storage file {name!r} is listed twice; not read')
        files.append(candidate)
    if not files:
        raise BagError(f'{meta} lists no storage files')
    return Rosbag2Folder(folder, tuple(files), str(storage), version, mode, fmt)


def _decompress_file(src: Path, into: Path, notes: list[str]) -> Path:
    """Decompress a zstd-compressed storage file (one or more frames) into the folder
    ``into``. A stream cut short keeps what decompressed, noted in ``notes``."""
    import zstandard

    name = src.name[:-len('.zstd')] if src.name.endswith('.zstd') else src.name
    dst = into / name
    copies = 0
    while dst.exists():   # same name in two subfolders: each needs its own copy
        copies += 1
        dst = into / f'{copies}_{name}'
    dctx = zstandard.ZstdDecompressor()
    written = 0
    try:
        with open(src, 'rb') as fin, open(dst, 'xb') as fout:
            if fin.read(4) != _ZSTD_MAGIC:
                raise BagError(f'{src}: metadata.yaml says file compression (zstd), but the '
                               'file is not zstd-compressed; not read')
            fin.seek(0)
            frame = dctx.decompressobj()
            in_frame = False   # input fed to ``frame`` that has not completed it yet
            while block := fin.read(1 << 20):
                while block:
                    out = frame.decompress(block)
                    fout.write(out)
                    written += len(out)
                    in_frame = True
                    if not frame.eof:
                        break
                    block = frame.unused_data   # the next frame starts here
                    frame, in_frame = dctx.decompressobj(), False
            if in_frame:
                notes.append(f'{src.name}: zstd stream truncated ({written} bytes '
                             'decompressed); read that part')
    except zstandard.ZstdError as err:
        if not written:
            raise BagError(f'{src} does not decompress (zstd: {err})') from err
        notes.append(f'{src.name}: zstd stream corrupt after {written} decompressed bytes '
                     f'({err}); read that part')
    except OSError as err:
        raise BagError(f'cannot decompress {src}: {err.strerror or err}') from err
    return dst


class _MessageDecompression:
    """A storage whose message payloads are each one zstd frame (rosbag2 message
    compression): a :class:`StorageReader` yielding them decompressed. A payload that does
    not decompress is skipped and counted in :attr:`damage`, never passed on as is."""

    def __init__(self, inner: StorageReader) -> None:
        self._inner = inner
        self._bad = 0

    @property
    def path(self) -> Path:
        return self._inner.path

    @property
    def channels(self) -> Mapping[Any, ChannelInfo]:
        return self._inner.channels

    @property
    def channels_complete(self) -> bool:
        return self._inner.channels_complete

    @property
    def metadata(self) -> Mapping[str, Mapping[str, str]]:
        return self._inner.metadata

    @property
    def message_counts(self) -> Mapping[str, int] | None:
        return self._inner.message_counts

    @property
    def profile(self) -> str:
        return self._inner.profile

    @property
    def library(self) -> str:
        return self._inner.library

    @property
    def bag_info(self) -> Mapping[str, Any] | None:
        return self._inner.bag_info

    @property
    def integrity(self) -> str | None:
        return getattr(self._inner, 'integrity', None)

    @property
    def damage(self) -> list[str]:
        notes = list(self._inner.damage)
        if self._bad:
            notes.append(f'{self._inner.path.name}: {self._bad} message(s) do not decompress '
                         '(rosbag2 message compression, zstd); skipped')
        return notes

    def raw(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        import zstandard

        decompress = zstandard.ZstdDecompressor().decompress
        self._bad = 0
        for log_time, pub_time, seq, key, data in self._inner.raw(wanted):
            try:
                plain = decompress(data)
            except zstandard.ZstdError:
                self._bad += 1
                continue
            yield log_time, pub_time, seq, key, plain


def _open_storage(file: Path, identifier: str | None, limits: ReadLimits) -> StorageReader:
    if identifier is None:
        identifier = 'sqlite3' if file.suffix == '.db3' else 'mcap'
    if identifier == 'mcap':
        return McapStorage(file, max_chunk_size=limits.max_chunk_size,
                           max_record_length=limits.max_record_length,
                           reorder_window=limits.reorder_window)
    from satphase.io.storage_sqlite import SqliteStorage

    return SqliteStorage(file, max_message_size=limits.max_message_size)


def _embedded_compression(storage: StorageReader) -> str:
    """The compression a lone storage file's own rosbag2 bag information declares."""
    info = storage.bag_info
    if not info:
        return ''
    mode, _fmt = _check_compression(f'{storage.path} (its rosbag2 metadata)',
                                    info.get('compression_mode'),
                                    info.get('compression_format'))
    # 'file': this file is readable, so it is already the decompressed copy.
    return 'message' if mode == 'message' else ''


# ============================================================================ the reader


class BagReader:
    """A bag opened for reading (see :func:`open_bag`).

    ``topics``: topic -> type name. ``metadata``: name -> {key: value}. ``messages()``
    yields :class:`BagMessage` in log-time order (ties keep file order). After iterating,
    ``damage`` describes what was unreadable (None if the bag is clean) and
    ``messages_read`` counts the messages yielded. ``compression_mode``: the rosbag2
    compression undone while reading ('' none, 'file' or 'message'). ``limits``: the
    resource limits it reads within.
    """

    def __init__(self, path: Path, sources: Sequence[StorageReader], *,
                 files: Sequence[Path] | None = None, compression_mode: str = '',
                 notes: Sequence[str] = (), cleanup: Callable[[], None] | None = None,
                 limits: ReadLimits = DEFAULT_LIMITS) -> None:
        self.path = path
        self.limits = limits
        self._sources = list(sources)
        self._files = [s.path for s in self._sources] if files is None else list(files)
        self.compression_mode = compression_mode
        self._notes = list(notes)
        self._cleanup = cleanup
        self._closed = False
        self.messages_read = 0
        self._channels: dict[str, ChannelInfo] = {}
        self._conflicts: dict[str, str] = {}   # topic -> damage note
        self._refresh_channels()

    @property
    def files(self) -> list[Path]:
        """The storage files, in reading order (as listed, before any decompression)."""
        return list(self._files)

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
            out.update({name: dict(record) for name, record in source.metadata.items()})
        return out

    @property
    def message_counts(self) -> dict[str, int] | None:
        """topic -> message count from the index, or None if some file has no index."""
        out: dict[str, int] = {}
        for source in self._sources:
            counts = source.message_counts
            if counts is None:
                return None
            for topic, n in counts.items():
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
        self._refresh_channels()
        notes = self._notes + [note for s in self._sources for note in s.damage]
        notes += self._conflicts.values()
        return '; '.join(notes) if notes else None

    @property
    def integrity(self) -> list[tuple[Path, str]]:
        """(file, what its CRCs and summary checks covered) for each storage file that
        says (MCAP); complete after a full pass over the messages."""
        out = []
        for source in self._sources:
            text = getattr(source, 'integrity', None)
            if isinstance(text, str):
                out.append((source.path, text))
        return out

    def _refresh_channels(self) -> None:
        for source in self._sources:
            for info in source.channels.values():
                kept = self._channels.setdefault(info.topic, info)
                if kept is not info and info.topic not in self._conflicts and (
                        kept.type_name != info.type_name
                        or kept.message_encoding != info.message_encoding):
                    # One topic, two types (two files, or two channels of one file).
                    self._conflicts[info.topic] = (
                        f'{source.path.name}: topic {info.topic!r} has type '
                        f'{info.type_name!r} ({info.message_encoding}) here but '
                        f'{kept.type_name!r} ({kept.message_encoding}) elsewhere; its topic '
                        'list shows the first')

    def raw_messages(self, topics: Iterable[str] | None = None
                     ) -> Iterator[tuple[ChannelInfo, int, int, int, bytes]]:
        """(channel, log_time_ns, publish_time_ns, sequence, data), log-time order.

        The fast path under :meth:`messages` (no per-message object beyond a tuple).
        """
        if self._closed:
            raise BagError(f'{self.path} is closed (its decompressed copy was released)')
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

    def raw_parts(self, topics: Iterable[str] | None = None) -> Iterator[RawPart]:
        """The messages of :meth:`raw_messages`, in the same order, each chunk that is
        released whole as one :class:`MessageBlock` (arrays, no object per message), any
        other message as :meth:`raw_messages` yields it. Blocks come from a bag of one MCAP
        file (neither message-compressed nor merged from several files); any other bag is
        yielded message by message."""
        source = self._sources[0] if len(self._sources) == 1 else None
        parts = getattr(source, 'raw_parts', None)
        if source is None or parts is None:
            yield from self.raw_messages(topics)
            return
        if self._closed:
            raise BagError(f'{self.path} is closed (its decompressed copy was released)')
        channels = source.channels
        wanted_topics = None if topics is None else set(topics)
        wanted = None if wanted_topics is None else {
            cid for cid, info in channels.items() if info.topic in wanted_topics}
        count = 0
        try:
            for part in parts(wanted):
                if type(part) is RawBlock:
                    count += len(part)
                    yield MessageBlock(part, channels)
                else:
                    count += 1
                    log_time, pub_time, seq, cid, data = part
                    yield channels.get(cid, _NO_CHANNEL), log_time, pub_time, seq, data
        finally:
            self.messages_read += count

    def _source_stream(self, source: StorageReader, wanted_topics: set[str] | None
                       ) -> Iterator[tuple[ChannelInfo, int, int, int, bytes]]:
        channels = source.channels
        wanted = None
        if wanted_topics is not None:
            wanted = {cid for cid, info in channels.items() if info.topic in wanted_topics}
            if not source.channels_complete:
                wanted = None  # channels are only known while scanning
        for log_time, pub_time, seq, cid, data in source.raw(wanted):
            info = channels.get(cid, _NO_CHANNEL)
            if wanted_topics is not None and info.topic not in wanted_topics:
                continue
            yield info, log_time, pub_time, seq, data

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The messages (all, or of ``topics``) in log-time order, stable by file order."""
        for info, log_time, pub_time, seq, data in self.raw_messages(topics):
            yield BagMessage(info.topic, info.type_name, log_time, data, pub_time, seq)

    def close(self) -> None:
        """Release the decompressed copy of a file-compressed bag (a later iteration then
        raises BagError). Other bags hold nothing open (files are opened per iteration)."""
        cleanup, self._cleanup = self._cleanup, None
        if cleanup is not None:
            self._closed = True
            cleanup()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_bag(path: str | os.PathLike[str], *, limits: ReadLimits = DEFAULT_LIMITS
             ) -> BagReader:
    """Open a bag: an ``.mcap`` file, a ``.db3`` file or a rosbag2 folder.

    Raises :class:`BagError` if it does not exist, is not a bag at all, or is a rosbag2 bag
    this reader cannot read correctly (see the module's docstring); damage is not an error
    (see :attr:`BagReader.damage`). ``limits``: the resource limits of the read (kept as
    :attr:`BagReader.limits`, for the YAML texts read later).
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p} does not exist')
    if not p.is_dir():
        _check_regular(p, 'bag')
        storage = _open_storage(p, None, limits)
        if _embedded_compression(storage) == 'message':
            return BagReader(p, [_MessageDecompression(storage)], compression_mode='message',
                             limits=limits)
        return BagReader(p, [storage], limits=limits)
    if not os.path.lexists(p / 'metadata.yaml'):
        found = bags_in_folder(p)      # UsageError for a folder of several bags
        if len(found) == 1 and (p / found[0]).is_dir():
            return open_bag(p / found[0], limits=limits)
    folder = rosbag2_folder(p, limits=limits)
    notes: list[str] = []
    if folder.compression_mode != 'file':
        sources = [_open_storage(f, folder.storage_identifier, limits)
                   for f in folder.files]
        if folder.compression_mode == 'message':
            sources = [_MessageDecompression(s) for s in sources]
        return BagReader(p, sources, files=folder.files,
                         compression_mode=folder.compression_mode, limits=limits)
    temp = tempfile.TemporaryDirectory(prefix='satphase-bag-')
    try:
        sources = [_open_storage(_decompress_file(f, Path(temp.name), notes),
                                 folder.storage_identifier, limits)
                   for f in folder.files]
    except BaseException:
        temp.cleanup()
        raise
    return BagReader(p, sources, files=folder.files, compression_mode='file', notes=notes,
                     cleanup=temp.cleanup, limits=limits)
