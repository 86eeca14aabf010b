"""rosbag2 sqlite3 storage backend (``.db3`` files), read with the standard library.

Implements :class:`satphase.io.storage.StorageReader`. A topic whose type has no stored
definition (older rosbag2 versions have no ``message_definitions`` table) gets the built-in
one of satphase's types, if it is one of them.

Rows are checked before use (a hostile or damaged file may hold any SQLite value in any
column): a ``topics`` row needs an integer id and text name and type; a ``messages`` row an
integer ``timestamp`` >= 0 and a BLOB ``data`` of at most :data:`SQLITE_MAX_MESSAGE_BYTES`
(checked in SQL, so that an oversized value is never loaded). A bad row is damage
(:attr:`SqliteStorage.damage`, naming the table and row id) and is skipped, as are the
messages of a topic id that no good ``topics`` row names.

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any, Iterator, Mapping

from satphase.errors import BagError
from satphase.io.definitions import DEFINITIONS
from satphase.io.limits import SQLITE_MAX_MESSAGE_BYTES
from satphase.io.storage import ChannelInfo, RawMessage, parse_bag_info

__all__ = ['SQLITE_MAX_MESSAGE_BYTES', 'SqliteStorage']

#: Bad rows described one by one per table and pass; the rest are counted in one entry.
_MAX_ROW_REPORTS = 10

_MESSAGES_QUERY = (
    'SELECT id, timestamp, topic_id, '
    "CASE WHEN typeof(data) = 'blob' AND length(data) <= ? THEN data END, "
    'typeof(data), length(data) FROM messages ORDER BY timestamp, id')


def _sql_type(value: Any) -> str:
    """The SQLite storage class of a value as sqlite3 returns it."""
    return {type(None): 'NULL', int: 'INTEGER', float: 'REAL', str: 'TEXT',
            bytes: 'BLOB'}.get(type(value), type(value).__name__)


def _topic_problem(row: tuple[Any, ...]) -> str | None:
    tid, topic, type_name, fmt = row
    if type(tid) is not int:
        return f'id is {_sql_type(tid)}, not an integer'
    if not isinstance(topic, str) or not topic:
        return f'name is {_sql_type(topic) if topic != "" else "empty"}, not a topic name'
    if not isinstance(type_name, str) or not type_name:
        return f'type is {_sql_type(type_name) if type_name != "" else "empty"}, not a type ' \
            'name'
    if fmt is not None and not isinstance(fmt, str):
        return f'serialization_format is {_sql_type(fmt)}, not TEXT'
    return None


def _message_problem(stamp: Any, data: Any, data_type: Any, data_length: Any, limit: int
                     ) -> str | None:
    if type(stamp) is not int:
        return f'timestamp is {_sql_type(stamp)}, not an INTEGER'
    if stamp < 0:
        return f'timestamp {stamp} is negative'
    if data_type != 'blob':
        return f'data is {str(data_type).upper()}, not a BLOB'
    if data is None:
        return f'data is {data_length} bytes, more than {limit} (--max-message-size)'
    return None


class SqliteStorage:
    """A rosbag2 sqlite3 file opened for reading (:class:`BagError` if it is not one)."""

    channels_complete = True

    def __init__(self, path: Path, *, max_message_size: int = SQLITE_MAX_MESSAGE_BYTES
                 ) -> None:
        self.path = path
        self.max_message_size = max_message_size
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.damage: list[str] = []
        self.profile = 'ros2'
        self.library = 'rosbag2 sqlite3'
        self._bag_info_text: str | None = None
        try:
            con = sqlite3.connect(f'file:{path}?mode=ro', uri=True)
            con.text_factory = self._text
            try:
                rows = con.execute('SELECT id, name, type, serialization_format FROM topics'
                                   ).fetchall()
                definitions: dict[str, tuple[str, bytes]] = {}
                try:
                    for type_name, encoding, text in con.execute(
                            'SELECT topic_type, encoding, encoded_message_definition '
                            'FROM message_definitions'):
                        if isinstance(type_name, str) and isinstance(encoding, (str, type(None))) \
                                and isinstance(text, (str, type(None))):
                            definitions[type_name] = (encoding or '', (text or '').encode(
                                'utf-8', 'surrogatepass'))
                        # else: a definition that cannot be one; the built-in one (if any)
                        # is used, and a wrong schema shows when the messages are decoded.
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
        except (sqlite3.Error, UnicodeDecodeError) as err:
            # A damaged schema can make sqlite's own text undecodable: the same refusal.
            raise BagError(f'{path} is not a readable rosbag2 sqlite3 file: {err}') from err
        self.message_counts: dict[str, int] = {}
        bad_topics = 0
        for row in rows:
            problem = _topic_problem(row)
            if problem is not None:
                bad_topics += 1
                if bad_topics <= _MAX_ROW_REPORTS:
                    self.damage.append(f'{path.name}: topics row id {row[0]!r}: {problem}; '
                                       'skipped (with its messages)')
                continue
            tid, topic, type_name, fmt = row
            encoding, data = definitions.get(type_name, ('', b''))
            if not data and type_name in DEFINITIONS:
                encoding, data = 'ros2msg', DEFINITIONS[type_name].encode('utf-8')
            self.channels[tid] = ChannelInfo(topic, type_name, fmt or 'cdr',
                                             encoding or 'ros2msg', data, {})
            self.message_counts[topic] = self.message_counts.get(topic, 0) + counts.get(tid, 0)
        if bad_topics > _MAX_ROW_REPORTS:
            self.damage.append(f'{path.name}: {bad_topics - _MAX_ROW_REPORTS} more bad topics '
                               'rows skipped')

    @property
    def bag_info(self) -> Mapping[str, Any] | None:
        """The rosbag2 bag information of the ``metadata`` table, or None."""
        return parse_bag_info(self._bag_info_text)

    def _report(self, text: str) -> None:
        # raw() runs once per pass over the bag: a damage is reported once.
        if text not in self.damage:
            self.damage.append(text)

    def _text(self, raw: bytes) -> str:
        """A TEXT value as str; bytes that are not UTF-8 are damage, shown escaped."""
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError as err:
            text = raw.decode('utf-8', 'backslashreplace')
            self._report(f'{self.path.name}: text {text[:60]!r} is not UTF-8 (byte '
                         f'{raw[err.start]:#04x} at offset {err.start})')
            return text

    def raw(self, wanted: set[Any] | None) -> Iterator[RawMessage]:
        """The messages in timestamp order, ties by row id (publish time = log time)."""
        try:
            con = sqlite3.connect(f'file:{self.path}?mode=ro', uri=True)
        except sqlite3.Error as err:
            raise BagError(f'cannot open {self.path}: {err}') from err
        con.text_factory = self._text
        channels = self.channels
        name = self.path.name
        bad_rows = 0
        orphans: dict[Any, int] = {}
        try:
            cursor = con.execute(_MESSAGES_QUERY, (self.max_message_size,))
            for row_id, stamp, tid, data, data_type, data_length in cursor:
                if wanted is not None and tid not in wanted:
                    continue
                if type(stamp) is not int or stamp < 0 or data is None:
                    bad_rows += 1
                    if bad_rows <= _MAX_ROW_REPORTS:
                        problem = _message_problem(stamp, data, data_type, data_length,
                                                   self.max_message_size)
                        self._report(f'{name}: messages row id {row_id!r}: {problem}; skipped')
                    continue
                if tid not in channels:
                    orphans[tid] = orphans.get(tid, 0) + 1
                    continue
                yield (stamp, stamp, 0, tid, data)
        except (sqlite3.Error, UnicodeDecodeError) as err:
            self._report(f'{name}: sqlite read failed ({err}); stopped')
        finally:
            con.close()
            if bad_rows > _MAX_ROW_REPORTS:
                self._report(f'{name}: {bad_rows - _MAX_ROW_REPORTS} more bad messages rows '
                             'skipped')
            for tid, count in orphans.items():
                self._report(f'{name}: {count} messages of topic id {tid!r}, which no '
                             'readable topics row names, skipped')
