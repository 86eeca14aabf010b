"""rosbag2 sqlite3 storage backend (``.db3`` files), read with the standard library.

Implements :class:`satphase.io.storage.StorageReader`. A topic whose type has no stored
definition (older rosbag2 versions have no ``message_definitions`` table) gets the built-in
one of satphase's types, if it is one of them.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any, Iterator, Mapping

from satphase.errors import BagError
from satphase.io.definitions import DEFINITIONS
from satphase.io.storage import ChannelInfo, RawMessage, parse_bag_info

__all__ = ['SqliteStorage']


class SqliteStorage:
    """A rosbag2 sqlite3 file opened for reading (:class:`BagError` if it is not one)."""

    channels_complete = True

    def __init__(self, path: Path) -> None:
        self.path = path
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.damage: list[str] = []
        self.profile = 'ros2'
        self.library = 'rosbag2 sqlite3'
        self._bag_info_text: str | None = None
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
                try:
                    row = con.execute('SELECT metadata FROM metadata ORDER BY id DESC LIMIT 1'
                                      ).fetchone()
                    if row is not None and isinstance(row[0], str):
                        self._bag_info_text = row[0]
                except sqlite3.Error:
                    pass   # no metadata table before rosbag2 schema version 3
                counts = dict(con.execute(
                    'SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id').fetchall())
            finally:
                con.close()
        except sqlite3.Error as err:
            raise BagError(f'{path} is not a readable rosbag2 sqlite3 file: {err}') from err
        self.message_counts: dict[str, int] = {}
        for tid, topic, type_name, fmt in rows:
            encoding, data = definitions.get(type_name, ('', b''))
            if not data and type_name in DEFINITIONS:
                encoding, data = 'ros2msg', DEFINITIONS[type_name].encode('utf-8')
            self.channels[tid] = ChannelInfo(topic, type_name, fmt or 'cdr',
                                             encoding or 'ros2msg', data, {})
            self.message_counts[topic] = counts.get(tid, 0)

    @property
    def bag_info(self) -> Mapping[str, Any] | None:
        """The rosbag2 bag information of the ``metadata`` table, or None."""
        return parse_bag_info(self._bag_info_text)

    def raw(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        """The messages in timestamp order, ties by row id (publish time = log time)."""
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
