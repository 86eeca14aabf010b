"""The resource limits of reading, in one record: every reader takes a :class:`ReadLimits`.

Each limit has a documented default (the constants of the modules that enforce it) and a
command-line option that raises it (``--max-chunk-size`` for ``max_chunk_size``, and so on:
the field name with dashes; sizes accept a K, M or G suffix, binary). A limit that is met is
damage (the rest of the bag is read) or a one-line refusal, never a blow-up. The MCAP,
sqlite3 and YAML defaults are defined here (their storage modules and
:mod:`satphase.io.yaml_text` re-export them), so that the command line's parser, which shows
them, imports neither yaml nor a storage module.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields

from satphase.errors import SatphaseError

__all__ = ['DEFAULT_LIMITS', 'LIMIT_OPTIONS', 'MAX_CHUNK_SIZE', 'MAX_RECORD_LENGTH',
           'REORDER_WINDOW', 'SQLITE_MAX_MESSAGE_BYTES', 'YAML_MAX_ALIASES', 'YAML_MAX_BYTES',
           'ReadLimits', 'parse_size']

#: Default largest declared uncompressed chunk size read (bytes); a larger chunk is damage.
#: Writers use 1-4 MiB (satphase 1 MiB, rosbag2 768 KiB by default).
MAX_CHUNK_SIZE = 256 * 2**20
#: Default largest record length read (bytes; every record, chunks included, and the summary
#: section as a whole); a longer declared length is damage and the read stops there.
MAX_RECORD_LENGTH = 256 * 2**20
#: Default number of messages a stream without a usable summary holds to put them in log-time
#: order (about 250 bytes each plus payload). When more are held, the oldest are released
#: down to half of it; a message arriving after a later one was released is yielded late and
#: counted as damage.
REORDER_WINDOW = 100_000
#: Largest message read from a ``messages`` row, bytes (256 MiB: far above any ROS message
#: a bag holds in practice, a point cloud or an image included); a larger one is damage.
SQLITE_MAX_MESSAGE_BYTES = 256 * 1024 * 1024
#: Largest YAML text read, bytes (4 MiB): a rosbag2 metadata.yaml of a bag with thousands
#: of files and topics is a few hundred kB; parameter files are a few kB.
YAML_MAX_BYTES = 4 * 1024 * 1024
#: Most alias references (``*name``) in one text. ROS parameter files and rosbag2 metadata
#: never need them; a few are allowed for hand-written files sharing a vector.
YAML_MAX_ALIASES = 100

_SIZE = re.compile(r'^\s*([0-9]+)\s*([kKmMgG]?)(?:i?[bB])?\s*$')
_SCALE = {'': 1, 'k': 2**10, 'm': 2**20, 'g': 2**30}


@dataclass(frozen=True)
class ReadLimits:
    """Resource limits of reading a bag and its YAML texts.

    Attributes
    ----------
    max_chunk_size : int
        Largest declared uncompressed MCAP chunk, bytes (decompression is bounded to it).
    max_record_length : int
        Largest MCAP record (and summary section), bytes.
    reorder_window : int
        Messages held to restore log-time order when an MCAP file is streamed (no usable
        summary); an overflow is reported as damage.
    max_message_size : int
        Largest message of a rosbag2 sqlite3 row, bytes.
    max_yaml_size : int
        Largest YAML text: ``metadata.yaml``, a ``--params`` file, parameters stored in a bag.
    max_yaml_aliases : int
        Most alias references in one YAML text.
    """

    max_chunk_size: int = MAX_CHUNK_SIZE
    max_record_length: int = MAX_RECORD_LENGTH
    reorder_window: int = REORDER_WINDOW
    max_message_size: int = SQLITE_MAX_MESSAGE_BYTES
    max_yaml_size: int = YAML_MAX_BYTES
    max_yaml_aliases: int = YAML_MAX_ALIASES

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if type(value) is not int or value < (0 if f.name == 'max_yaml_aliases' else 1):
                raise SatphaseError(f'{f.name} must be a positive integer, not {value!r}')


DEFAULT_LIMITS = ReadLimits()

#: What each limit bounds, for the command-line help, and whether it is a size in bytes
#: (the option then takes a K, M or G suffix).
LIMIT_OPTIONS: dict[str, tuple[str, bool]] = {
    'max_chunk_size': ('largest uncompressed MCAP chunk, bytes', True),
    'max_record_length': ('largest MCAP record, bytes', True),
    'reorder_window': ('messages held to reorder an MCAP file without a usable summary',
                       False),
    'max_message_size': ('largest message of a .db3 row, bytes', True),
    'max_yaml_size': ('largest metadata.yaml, parameter file or stored parameters, bytes',
                      True),
    'max_yaml_aliases': ('most YAML alias references in one text', False),
}


def parse_size(text: str) -> int:
    """``'256M'`` -> 268435456; a plain integer, or with a K, M or G suffix (binary)."""
    match = _SIZE.match(text)
    if match is None:
        raise ValueError(f'not a size: {text!r} (an integer, optionally with K, M or G)')
    return int(match.group(1)) * _SCALE[match.group(2).lower()]
