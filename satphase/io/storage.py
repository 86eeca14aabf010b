"""What the bag reader needs from a storage file: the :class:`StorageReader` protocol.

One storage file of a bag (an MCAP file, a rosbag2 sqlite3 ``.db3``) is opened by a backend
(:mod:`satphase.io.storage_mcap`, :mod:`satphase.io.storage_sqlite`); the reader
(:mod:`satphase.io.reader`) merges the backends' message streams and knows nothing else about
them. A backend never raises mid-iteration for damage: it stops, and says what it lost in
:attr:`StorageReader.damage`.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, Iterator, Mapping, Protocol

import numpy as np
import yaml
from numpy.typing import NDArray

from satphase.io.yaml_text import YamlTextError, load_yaml

__all__ = ['YAML_LOADER', 'ChannelInfo', 'RawBlock', 'RawMessage', 'StorageReader',
           'byte_rows', 'distinct_ids', 'log_time_key', 'parse_bag_info', 'sorted_distinct']

#: The C loader when PyYAML has it (a large metadata.yaml in a fraction of the time).
YAML_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def parse_bag_info(text: str | None) -> Mapping[str, Any] | None:
    """The rosbag2 bag information in ``text`` (a serialized ``metadata.yaml``), or None
    when there is none or it does not parse (or is refused by
    :func:`satphase.io.yaml_text.load_yaml`'s limits)."""
    if not text:
        return None
    try:
        info = load_yaml(text, 'bag information')
    except YamlTextError:
        return None
    if isinstance(info, dict) and isinstance(info.get('rosbag2_bagfile_information'), dict):
        info = info['rosbag2_bagfile_information']
    return info if isinstance(info, dict) else None


@dataclass(frozen=True)
class ChannelInfo:
    """A topic as stored in a bag: its type, schema and channel metadata."""

    topic: str
    type_name: str
    message_encoding: str = 'cdr'
    schema_encoding: str = 'ros2msg'
    schema_data: bytes = b''
    metadata: Mapping[str, str] = field(default_factory=dict)


#: A message as a backend yields it: (log_time_ns, publish_time_ns, sequence, channel key,
#: data). The channel key is the backend's own (an MCAP channel id, a sqlite topic id): look it
#: up in :attr:`StorageReader.channels`.
RawMessage = tuple[int, int, int, Any, bytes]

#: Sort key of a :data:`RawMessage`: its log time.
log_time_key = itemgetter(0)


def byte_rows(buffer: NDArray[np.uint8], at: NDArray[np.int64], width: int
              ) -> NDArray[np.uint8]:
    """(N, width): the ``width`` bytes of ``buffer`` from each offset of ``at``."""
    rows: NDArray[np.uint8] = buffer[at[:, None] + np.arange(width, dtype=np.int64)]
    return rows


#: Ids below this are counted (:func:`distinct_ids`): an MCAP channel id is a u16.
_COUNTED_IDS = 1 << 16


def distinct_ids(ids: NDArray[Any]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(values, counts): the distinct values of the integer array ``ids``, ascending, and how
    many times each comes: ``np.unique(ids, return_counts=True)``'s. Channel ids (small and
    non-negative) are counted (``np.bincount``: one pass; numpy's unique hashes or sorts, a
    millisecond per chunk); any other values go to ``np.unique``."""
    if ids.size and ids.dtype.kind in 'iu' and int(ids.min()) >= 0 \
            and int(ids.max()) < _COUNTED_IDS:
        counts = np.bincount(ids)
        values = np.flatnonzero(counts)
        return values, counts[values]
    values, counts = np.unique(ids, return_counts=True)
    return values.astype(np.int64), counts.astype(np.int64)


def sorted_distinct(values: NDArray[Any]) -> NDArray[Any]:
    """``np.unique(values)`` of a 1-d integer array (its distinct values, ascending, its
    dtype), by a sort and a comparison of neighbours: numpy 2's unique hashes integers,
    some 20 times slower than sorting them (a chunk's message offsets, a block's stamps)."""
    out = np.sort(values)
    if len(out) > 1:
        repeated = out[1:] == out[:-1]
        if repeated.any():
            out = out[np.concatenate(([True], ~repeated))]
    return out


@dataclass(frozen=True, eq=False)
class RawBlock:
    """Many messages as arrays over one buffer (an MCAP chunk's decompressed records), in
    log-time order, ties in file order: message ``i`` is on channel ``channel_ids[i]`` with
    payload ``data[starts[i]:ends[i]]``. :meth:`messages` gives them as :data:`RawMessage`
    tuples, exactly those the per-message stream holds."""

    data: bytes
    log_times: NDArray[np.uint64]
    publish_times: NDArray[np.uint64]
    sequences: NDArray[np.uint32]
    channel_ids: NDArray[np.uint16]
    starts: NDArray[np.int64]
    ends: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.starts)

    def messages(self) -> list[RawMessage]:
        """The messages as (log_time, publish_time, sequence, channel id, data) tuples."""
        data = self.data
        return [(log, pub, seq, cid, data[start:end]) for log, pub, seq, cid, start, end in zip(
            self.log_times.tolist(), self.publish_times.tolist(), self.sequences.tolist(),
            self.channel_ids.tolist(), self.starts.tolist(), self.ends.tolist())]


class StorageReader(Protocol):
    """One storage file opened for reading."""

    @property
    def path(self) -> Path:
        """The file read."""

    @property
    def channels(self) -> Mapping[Any, ChannelInfo]:
        """channel key -> :class:`ChannelInfo`. May grow while :meth:`raw` runs (a channel
        found in the data of an unindexed file) unless :attr:`channels_complete`."""

    @property
    def channels_complete(self) -> bool:
        """True if :attr:`channels` is already complete, so :meth:`raw` may filter by key."""

    @property
    def metadata(self) -> Mapping[str, Mapping[str, str]]:
        """Metadata records: name -> {key: value}."""

    @property
    def message_counts(self) -> Mapping[str, int] | None:
        """topic -> message count from the file's index, or None without one."""

    @property
    def profile(self) -> str:
        """The MCAP header profile ('ros2' for rosbag2 storage)."""

    @property
    def library(self) -> str:
        """The writing library, as the file says."""

    @property
    def damage(self) -> list[str]:
        """Descriptions of the unreadable parts found so far (empty if clean)."""

    @property
    def bag_info(self) -> Mapping[str, Any] | None:
        """The rosbag2 bag information stored inside the file (what ``metadata.yaml`` says
        under ``rosbag2_bagfile_information``: rosbag2's MCAP plugin keeps it in the metadata
        record ``rosbag2``, its sqlite3 plugin in the ``metadata`` table), or None."""

    def raw(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        """The messages (all, or those of the channel keys ``wanted``) in log-time order,
        ties in file order. Opens the file afresh on every call."""
