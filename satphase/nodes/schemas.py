"""Message definitions (rosbag2 ``ros2msg`` schema text) for the types the nodes record.

Known satphase types come from :mod:`satphase.io.messages` (one source of truth for the
bag format); any other type is assembled from the installed ``.msg`` files under the
ament prefixes (``AMENT_PREFIX_PATH``, and this interpreter's prefix, where the ROS
wheels put ``share/<pkg>/msg``). The text is the top-level definition followed by each
dependency after a line of 80 '=' and ``MSG: pkg/msg/Type``.
"""

from __future__ import annotations

import os
import re
import sys
from functools import lru_cache
from pathlib import Path

_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'))
_DELIMITER = '=' * 80


def share_dirs() -> list[Path]:
    """``share`` directories searched for ``<pkg>/msg/<Type>.msg``."""
    out: list[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            out.append(Path(prefix) / 'share')
    for prefix in (sys.prefix, sys.base_prefix):
        out.append(Path(prefix) / 'share')
    seen, unique = set(), []
    for path in out:
        if path not in seen:
            seen.add(path)
            unique.append(path)
    return unique


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise LookupError(f'not a message type name: {type_name!r}')


def _msg_text(package: str, name: str) -> str:
    for share in share_dirs():
        path = share / package / 'msg' / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    raise LookupError(f'{package}/msg/{name}.msg not found under {[str(p) for p in share_dirs()]}')


def _dependencies(package: str, text: str) -> list[tuple[str, str]]:
    deps = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0]
        base = re.sub(r'\[.*\]$', '', field_type)
        base = re.sub(r'<=\d+$', '', base)
        if base in _PRIMITIVES:
            continue
        if '/' in base:
            deps.append(_split(base))
        else:
            deps.append((package, base))
    return deps


def definition_from_msg_files(type_name: str) -> str:
    """The complete ros2msg definition built from installed .msg files (LookupError if not)."""
    package, name = _split(type_name)
    top = _msg_text(package, name)
    parts = [top.rstrip('\n')]
    seen = {(package, name)}
    queue = _dependencies(package, top)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(*dep)
        parts.append(f'{_DELIMITER}\nMSG: {dep[0]}/msg/{dep[1]}\n{text.rstrip(chr(10))}')
        queue.extend(_dependencies(dep[0], text))
    return '\n'.join(parts) + '\n'


def _from_io(type_name: str) -> str | None:
    try:
        from satphase.io import messages
    except ImportError:
        return None
    for attr in ('definition_for', 'message_definition', 'get_definition', 'schema_text'):
        func = getattr(messages, attr, None)
        if callable(func):
            try:
                text = func(type_name)
            except (KeyError, LookupError, ValueError):
                return None
            if text:
                return text
    for attr in ('DEFINITIONS', 'MESSAGE_DEFINITIONS', 'SCHEMAS'):
        table = getattr(messages, attr, None)
        if isinstance(table, dict) and type_name in table:
            return table[type_name]
    return None


@lru_cache(maxsize=None)
def definition_for(type_name: str) -> str:
    """Schema text of ``type_name``: satphase.io.messages if it knows it, else .msg files.

    Raises LookupError when neither has it.
    """
    text = _from_io(type_name)
    if text:
        return text
    return definition_from_msg_files(type_name)
