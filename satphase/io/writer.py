"""Writing ROS 2 MCAP bags: a crash-safe writer, a rotating one, and transactional outputs.

Files follow the rosbag2 MCAP conventions: profile ``ros2``, schema encoding ``ros2msg``
(the definitions rosbag2 writes, see :mod:`satphase.io.definitions`), message encoding
``cdr``, log/publish times in integer nanoseconds, one sequence counter per channel. They
open in ``ros2 bag``, rosbags, mcap-ros2-support and Foxglove.

An offline output (replay, recover, simulate, the replay summary) is written
transactionally (:class:`AtomicFile`): to a hidden temporary name beside it, renamed over the
final name only once complete, so a failure never leaves a partial file under that name and
an existing file is replaced (``overwrite``) only at that rename. :func:`check_output_path`
refuses an output that is one of the input's files.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import errno
import glob
import os
import re
import stat
import struct
import time
from pathlib import Path
from typing import IO, Any, Iterable, Mapping

import numpy as np
from mcap import __version__ as _MCAP_VERSION  # noqa: N812
from numpy.typing import NDArray

from satphase import __version__ as _SATPHASE_VERSION
from satphase.errors import BagError, SatphaseError
from satphase.io._mcap_writer import MESSAGE_HEAD_SIZE, Ints, McapWriter, message_heads
from satphase.io.definitions import DEFINITIONS
from satphase.io.storage import distinct_ids

__all__ = ['LIBRARY', 'MESSAGE_HEAD_SIZE', 'AtomicFile', 'BagWriter', 'RotatingBagWriter',
           'bag_input_paths', 'check_output_path', 'partial_paths', 'same_file']

#: The ``library`` string of the MCAP header of bags satphase writes.
LIBRARY = f'satphase {_SATPHASE_VERSION} (mcap-python {_MCAP_VERSION})'
_COMPRESSION = {'zstd': 'zstd', 'lz4': 'lz4', 'none': '', '': ''}
#: Channel metadata written for every topic (rosbag2 reads ``offered_qos_profiles``).
_DEFAULT_CHANNEL_METADATA = {'offered_qos_profiles': '[]'}
#: write_messages of at most this many messages (a block of one's copy and outputs): without
#: arrays (as satphase.io.messages.FEW_MESSAGES states are encoded one by one).
_FEW_MESSAGES = 16
#: The temporary name of a transactional output, in the output's folder (hidden; the same
#: filesystem, so the final rename is atomic). Host and pid tell whose it is: one left by a
#: killed process of this host is removed by the next write of the same output (never one
#: of another host, which may be a live writer on shared storage).
_PARTIAL_NAME = '.{name}.partial-{host}-{pid}'
_PARTIAL_PID = re.compile(r'^(?P<pid>[0-9]+)(?:\.[0-9]+)?$')
#: Numbered alternatives tried when a temporary name is taken (a stale one, same pid).
_PARTIAL_ATTEMPTS = 100


def _host_name() -> str:
    # uname's node name is gethostname()'s on POSIX (glibc's gethostname reads it), without
    # importing socket (a few ms of every start-up); socket where there is no uname.
    uname = getattr(os, 'uname', None)
    if uname is not None:
        name = uname().nodename
    else:
        import socket
        name = socket.gethostname()
    return re.sub(r'[^A-Za-z0-9_.-]', '_', name) or 'host'


_HOST = _host_name()


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True   # another user's live process, or not a pid: leave it
    return True


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True if ``a`` and ``b`` name one file: the same inode when both exist (hard links and
    symlinks included), else the same absolute path with symlinks resolved."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def bag_input_paths(bag: Path, files: Iterable[Path]) -> list[Path]:
    """Every path of an input bag that an output must not be: the bag (file or folder), its
    storage files (``BagReader.files``) and, for a rosbag2 folder, its ``metadata.yaml``."""
    paths = [bag, *files]
    if bag.is_dir():
        paths.append(bag / 'metadata.yaml')
    return paths


def partial_paths(path: str | os.PathLike[str]) -> list[Path]:
    """The temporaries :class:`AtomicFile` left beside ``path`` (any pid), e.g. after a
    ``kill -9``: for a caller that knows no writer of ``path`` is still running."""
    target = Path(path)
    # Every field but the name is a wildcard (str.format ignores one the pattern lacks).
    pattern = _PARTIAL_NAME.format(name=glob.escape(target.name), host='*', pid='*')
    return sorted(target.parent.glob(pattern))


def check_output_path(output: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]],
                      *, what: str = 'output', error: type[SatphaseError] = BagError) -> None:
    """Refuse (``error``, one line) an ``output`` that is one of ``inputs`` (see
    :func:`same_file`), whatever ``overwrite`` says: writing it would destroy the input."""
    for path in inputs:
        if same_file(output, path):
            if Path(path).is_dir():
                raise error(f'{what} {output} is the input folder {path}; not written')
            raise error(f'{what} {output} is {path}, a file of the input bag; not written')


class AtomicFile:
    """A file written under a temporary name and renamed to ``path`` by :meth:`commit`.

    The temporary (``.<name>.partial-<host>-<pid>``, beside the target) is created at once;
    those of the same target left by dead processes of this host are removed first.
    Refuses (``error``) a ``path`` that exists unless ``overwrite``, and an existing one
    that is not a regular file (a directory, FIFO, device) in any case; without
    ``overwrite`` the commit does not replace a file that appeared meanwhile. A ``path``
    that is a symlink has its target replaced. :meth:`discard` removes the temporary and
    leaves ``path`` as it was.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False,
                 error: type[SatphaseError] = BagError) -> None:
        self.path = Path(path)
        self._overwrite = overwrite
        self._error = error
        self._target = Path(os.path.realpath(self.path)) if self.path.is_symlink() else self.path
        try:
            mode = os.stat(self._target).st_mode
        except FileNotFoundError:
            mode = None
        except OSError as err:
            raise error(f'cannot create {self.path}: {err.strerror or err}') from err
        if mode is not None:
            if stat.S_ISDIR(mode):
                raise error(f'{self.path} is a directory, not a file path')
            if not overwrite:
                raise error(f'{self.path} exists (use --overwrite to replace it)')
            if not stat.S_ISREG(mode):
                raise error(f'{self.path} exists and is not a regular file; not replaced')
        self.temp_path, self.stream = self._create_temp()
        self._done = False

    def _remove_stale_temps(self) -> None:
        """Remove the temporaries of this output left by dead processes of this host."""
        prefix = _PARTIAL_NAME.format(name=self._target.name, host=_HOST, pid='')
        try:
            names = os.listdir(self._target.parent)
        except OSError:
            return
        for name in names:
            match = _PARTIAL_PID.match(name[len(prefix):]) if name.startswith(prefix) else None
            if match is None or _process_alive(int(match['pid'])):
                continue
            try:
                os.unlink(self._target.parent / name)
            except OSError:
                pass   # not ours to remove after all (permissions): harmless, it stays

    def _create_temp(self) -> tuple[Path, IO[bytes]]:
        self._remove_stale_temps()
        base = _PARTIAL_NAME.format(name=self._target.name, host=_HOST, pid=os.getpid())
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, 'O_CLOEXEC', 0)
        for attempt in range(_PARTIAL_ATTEMPTS):
            temp = self._target.parent / (base if attempt == 0 else f'{base}.{attempt}')
            try:
                fd = os.open(temp, flags, 0o666)
            except FileExistsError:
                continue
            except OSError as err:
                raise self._error(f'cannot create {self.path}: {err.strerror or err}') from err
            return temp, os.fdopen(fd, 'wb')
        raise self._error(f'cannot create {self.path}: {_PARTIAL_ATTEMPTS} temporary names '
                          f'{base}* beside it are taken')

    @property
    def done(self) -> bool:
        """True once committed or discarded."""
        return self._done

    def commit(self) -> None:
        """Flush the temporary to disk and rename it to ``path``; on failure it is removed."""
        if self._done:
            return
        self._done = True
        try:
            self.stream.flush()
            os.fsync(self.stream.fileno())
            self.stream.close()
            if self._overwrite:
                os.replace(self.temp_path, self._target)
            else:
                self._link_new()
        except OSError as err:
            self._remove_temp()
            if err.errno == errno.EEXIST:
                raise self._error(f'{self.path} exists (use --overwrite to replace it); '
                                  'not replaced') from err
            raise self._error(f'cannot write {self.path}: {err.strerror or err}') from err
        except BaseException:
            self._remove_temp()
            raise

    def _link_new(self) -> None:
        """Give the temporary the final name only if that name is still free."""
        try:
            os.link(self.temp_path, self._target)
        except OSError as err:
            if err.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
                raise
            # No hard links here (some filesystems): the check and the rename are not one
            # step, but nothing else creates this name in practice.
            if os.path.lexists(self._target):
                raise FileExistsError(errno.EEXIST, 'exists', str(self._target)) from err
            os.replace(self.temp_path, self._target)
            return
        os.unlink(self.temp_path)

    def discard(self) -> None:
        """Close and remove the temporary; ``path`` is untouched. Idempotent."""
        if self._done:
            return
        self._done = True
        self._remove_temp()

    def _remove_temp(self) -> None:
        try:
            self.stream.close()
        except OSError:
            pass
        try:
            os.unlink(self.temp_path)
        except OSError:
            pass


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

    ``atomic``: write an :class:`AtomicFile` (the offline commands): nothing appears under
    ``path`` until :meth:`close` renames the complete bag there, :meth:`discard` (or an
    exception leaving the ``with`` block) leaves ``path`` as it was. Not for a live
    recording, whose flushed part must survive a ``kill -9`` under its own name.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False,
                 compression: str = 'zstd', chunk_size: int = 1024 * 1024,
                 flush_interval_s: float | None = 0.5, library: str = LIBRARY,
                 atomic: bool = False) -> None:
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression {compression!r} (use 'zstd', 'lz4' or 'none')")
        if chunk_size < 1:
            raise BagError(f'chunk_size must be positive, got {chunk_size}')
        if self.path.is_dir():
            raise BagError(f'{self.path} is a directory, not a bag file path')
        self._atomic: AtomicFile | None = None
        if atomic:
            self._atomic = AtomicFile(self.path, overwrite=overwrite)
            self._stream = self._atomic.stream
        else:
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
            if self._atomic is not None:
                self._atomic.discard()
            else:
                self._stream.close()
            raise BagError(f'cannot start writing {self.path}: {err}') from err
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, list[Any]] = {}   # topic -> [channel_id, next_seq, type]
        self._channel_of_id: dict[int, list[Any]] = {}   # channel_id -> the same list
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
        schema_id = self._schemas.get(key)
        try:
            if schema_id is None:
                schema_id = self._writer.register_schema(type_name, schema_encoding, data)
                self._schemas[key] = schema_id
            channel_id = self._writer.register_channel(
                topic, message_encoding, schema_id,
                dict(_DEFAULT_CHANNEL_METADATA if metadata is None else metadata))
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        self._channels[topic] = [channel_id, 0, type_name]
        self._channel_of_id[channel_id] = self._channels[topic]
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
        self._flush_if_due()

    def write_raw(self, channel_id: int, log_time_ns: int, publish_time_ns: int,
                  sequence: int, data: bytes) -> None:
        """Append a message by channel id with its own sequence number (fast copy path)."""
        try:
            self._writer.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        self.messages_written += 1
        self._flush_if_due()

    def write_messages(self, channel_ids: Ints, log_times: Ints, publish_times: Ints,
                       sequences: Ints, data: bytes | bytearray | memoryview, starts: Ints,
                       ends: Ints) -> None:
        """Append many messages at once, as the same :meth:`write` and :meth:`write_raw`
        calls in this order would (the same bytes): message ``i`` on channel
        ``channel_ids[i]`` (of :meth:`add_topic`) is ``data[starts[i]:ends[i]]``. A negative
        ``sequences[i]`` takes the channel's next sequence number (:meth:`write`); any other
        is written as it is (:meth:`write_raw`)."""
        self._check_open()
        if len(channel_ids) <= _FEW_MESSAGES:
            self._write_few(channel_ids, log_times, publish_times, sequences, data, starts, ends)
            return
        channels = np.asarray(channel_ids, dtype=np.int64)
        seqs = np.array(sequences, dtype=np.int64)
        automatic = seqs < 0
        if automatic.any():
            for cid in distinct_ids(channels[automatic])[0].tolist():
                channel = self._channel_of_id.get(cid)
                if channel is None:
                    raise BagError(f'channel {cid} was not added to {self.path}')
                rows = np.flatnonzero(automatic & (channels == cid))
                seqs[rows] = channel[1] + np.arange(len(rows), dtype=np.int64)
                channel[1] += len(rows)
        self._hand_on(channels, np.asarray(log_times), np.asarray(publish_times), seqs, data,
                      starts, ends)

    def record_heads(self, channel_id: int, size: int, times: NDArray[np.int64], skip: int = 0
                     ) -> NDArray[np.uint8]:
        """(N, 31) bytes: the Message record heads :meth:`write_messages` gives the next N
        messages on ``channel_id`` with automatic sequence numbers (after ``skip`` more of
        them), each of ``size`` bytes, logged and published at ``times``: a caller that lays
        them before its payloads has each run of such records copied as one slice
        (:func:`satphase.io._mcap_writer.message_heads`)."""
        first = self._channel_of_id[channel_id][1] + skip
        return message_heads(channel_id, size,
                             first + np.arange(len(times), dtype=np.int64), times)

    def _write_few(self, channel_ids: Any, log_times: Any, publish_times: Any, sequences: Any,
                   data: bytes | bytearray | memoryview, starts: Any, ends: Any) -> None:
        """:meth:`write_messages` of a few messages (a block of one: the live node's, the
        per-message replay's): the sequence numbers taken one by one, the messages handed
        on as plain lists (no arrays' fixed cost), the same bytes."""
        channels = channel_ids.tolist() if isinstance(channel_ids, np.ndarray) \
            else [int(c) for c in channel_ids]
        seqs = sequences.tolist() if isinstance(sequences, np.ndarray) \
            else [int(s) for s in sequences]
        automatic = [k for k, seq in enumerate(seqs) if seq < 0]
        if automatic:
            of_id = self._channel_of_id
            unknown = [channels[k] for k in automatic if channels[k] not in of_id]
            if unknown:
                raise BagError(f'channel {min(unknown)} was not added to {self.path}')
            for k in automatic:
                channel = of_id[channels[k]]
                seqs[k] = channel[1]
                channel[1] += 1
        self._hand_on(channels, log_times, publish_times, seqs, data, starts, ends)

    def _hand_on(self, channels: Any, log_times: Any, publish_times: Any, seqs: Any,
                 data: bytes | bytearray | memoryview, starts: Any, ends: Any) -> None:
        """The numbered messages to the MCAP writer (its errors as BagError), counted."""
        try:
            self._writer.add_messages(channels, log_times, publish_times, seqs, data, starts,
                                      ends)
        except OSError as err:
            raise BagError(f'cannot write {self.path}: {err.strerror or err}') from err
        except ValueError as err:
            raise BagError(f'bad messages for {self.path}: {err}') from err
        self.messages_written += len(channels)
        self._flush_if_due()

    def _flush_if_due(self) -> None:
        """Flush when ``flush_interval`` has passed since the last flush."""
        if self._flush_interval is not None and \
                time.monotonic() - self._last_flush >= self._flush_interval:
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
        """Write the summary (indexes, statistics) and close the file (an atomic bag: then
        rename it to :attr:`path`; if that fails, nothing is left). Idempotent."""
        if self._closed:
            return
        self._closed = True
        atomic = self._atomic
        try:
            self._writer.finish()
        except OSError as err:
            if atomic is not None:
                atomic.discard()
            raise BagError(f'cannot finish {self.path}: {err.strerror or err}') from err
        except BaseException:
            if atomic is not None:
                atomic.discard()
            raise
        finally:
            if atomic is None:
                self._stream.close()
        if atomic is not None:
            atomic.commit()

    def discard(self) -> None:
        """Abandon the bag (a failed replay or recovery must not leave a half-written
        output that looks finished): an atomic bag's temporary is removed and :attr:`path`
        left as it was; otherwise the file is closed quietly and deleted."""
        if self._atomic is not None:
            self._closed = True
            self._atomic.discard()
            return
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

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is not None and self._atomic is not None:
            self.discard()
        else:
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
