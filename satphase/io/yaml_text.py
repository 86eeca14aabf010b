"""Safe, bounded YAML loading: every YAML text satphase reads goes through :func:`load_yaml`.

Parameter files, ``-p`` overrides, the parameters a bag stores, rosbag2 ``metadata.yaml``
and the bag information inside a storage file are all user (or attacker) supplied. A plain
``yaml.safe_load`` of them can be made to take gigabytes (an alias bomb: each alias is
cheap to parse but expands to the whole anchored node wherever the result is walked or
printed), minutes (tens of MB), a ``UnicodeDecodeError`` or a ``RecursionError``, and its
errors quote the input over several lines. :func:`load_yaml` bounds all of that:

* at most ``max_bytes`` (default :data:`YAML_MAX_BYTES`) of input, refused above;
* bytes are decoded as UTF-8, a bad byte named by its offset;
* at most ``max_aliases`` (default :data:`YAML_MAX_ALIASES`) alias references, at most
  :data:`YAML_MAX_NODES` nodes once aliases are expanded, at most :data:`YAML_MAX_DEPTH`
  levels of nesting, no recursive anchor (checked on the composed node graph, before
  anything is constructed);
* floats as YAML 1.2 and ROS 2 read them: ``1e-9``, ``1E5``, ``.5`` are floats (YAML 1.1,
  PyYAML's default, reads the first two as strings; rcl's parameter parser reads any
  unquoted scalar that ``strtod`` accepts as a double). Integers, booleans and everything
  else resolve as before, so what :func:`yaml.safe_dump` writes reads back identically;
* one-line errors (:class:`YamlTextError`) with the line and column, never the input.

The C parser (libyaml) is used when PyYAML has it: a metadata.yaml of a few MB loads in
well under a second.
"""

from __future__ import annotations

import os
import re
from typing import Any

import yaml

from satphase.errors import SatphaseError
from satphase.io.limits import YAML_MAX_ALIASES, YAML_MAX_BYTES

__all__ = ['YAML_MAX_ALIASES', 'YAML_MAX_BYTES', 'YAML_MAX_DEPTH', 'YAML_MAX_NODES',
           'YamlTextError', 'dump_yaml', 'load_yaml', 'read_yaml_file']

# YAML_MAX_BYTES, YAML_MAX_ALIASES: defined in satphase.io.limits (the defaults of the read
# limits; re-exported here), which the command line's parser imports without yaml.
#: Most nodes of the document with every alias expanded: what any walk of the result (the
#: parameter flattening, an error message's repr) costs at worst.
YAML_MAX_NODES = 1_000_000
#: Deepest nesting of collections (the construction and every walk recurse per level).
YAML_MAX_DEPTH = 100
#: Longest error message, characters (a YAML problem text may quote a long token).
_MAX_MESSAGE = 300

_BASE_LOADER: Any = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

# YAML 1.2 core schema floats that YAML 1.1 reads as strings (no dot, or no digit before
# it): 1e-9, 1E5, +2e3, .5, .5e-3. Registered after the YAML 1.1 resolvers, which therefore
# still claim everything they match (ints stay ints, 1.0e-10 stays as it was).
_YAML12_FLOAT = re.compile(r'''^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$''')


class _Loader(_BASE_LOADER):  # type: ignore[misc]
    """The safe loader with YAML 1.2 floats."""


_Loader.add_implicit_resolver('tag:yaml.org,2002:float', _YAML12_FLOAT,
                              list('-+.0123456789'))


class _Dumper(yaml.SafeDumper):
    """The safe dumper that quotes the strings :class:`_Loader` would read as floats."""


_Dumper.add_implicit_resolver('tag:yaml.org,2002:float', _YAML12_FLOAT,
                              list('-+.0123456789'))


class YamlTextError(SatphaseError):
    """A YAML text that is refused: not UTF-8, too large, too many aliases, or invalid.

    ``what`` names the text (a file, a parameter); ``reason`` is the one-line why.
    """

    def __init__(self, what: str, reason: str) -> None:
        super().__init__(f'{what}: {reason}')
        self.what = what
        self.reason = reason


def _one_line(text: str) -> str:
    text = ' '.join(text.split())
    return text if len(text) <= _MAX_MESSAGE else text[:_MAX_MESSAGE - 3] + '...'


def _yaml_reason(err: yaml.YAMLError) -> str:
    """A YAML error as one line: the problem and where (no dump of the input)."""
    if isinstance(err, yaml.MarkedYAMLError):
        mark = err.problem_mark or err.context_mark
        problem = err.problem or err.context or 'invalid YAML'
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        return _one_line(f'not valid YAML{where}: {problem}')
    return _one_line(f'not valid YAML: {type(err).__name__}')


def _check_graph(root: yaml.Node, what: str, max_aliases: int) -> None:
    """Refuse a node graph whose aliases or nesting would make it costly to use.

    Iterative (a deep document must not overflow the stack here). Expanded sizes are
    computed once per distinct node, so this is linear in the text.
    """
    sizes: dict[int, int] = {}        # expanded size of each finished node
    seen: set[int] = set()            # every node reached (a second reach is an alias)
    on_path: set[int] = set()         # the nodes being expanded: the current ancestors
    aliases = 0
    # (node, depth, children pushed?)
    stack: list[tuple[yaml.Node, int, bool]] = [(root, 1, False)]
    seen.add(id(root))
    while stack:
        node, depth, entered = stack.pop()
        key = id(node)
        if key in sizes:
            continue
        if isinstance(node, yaml.ScalarNode):
            sizes[key] = 1
            continue
        children = ([c for pair in node.value for c in pair]
                    if isinstance(node, yaml.MappingNode) else list(node.value))
        if entered:
            on_path.discard(key)
            total = 1 + sum(sizes[id(c)] for c in children)
            if total > YAML_MAX_NODES:
                raise YamlTextError(what, f'refused: its aliases expand to more than '
                                    f'{YAML_MAX_NODES} nodes')
            sizes[key] = total
            continue
        if depth > YAML_MAX_DEPTH:
            raise YamlTextError(what, f'refused: nested deeper than {YAML_MAX_DEPTH} levels')
        on_path.add(key)
        stack.append((node, depth, True))
        for child in children:
            child_key = id(child)
            if child_key in on_path:
                raise YamlTextError(what, 'refused: a recursive alias')
            if child_key in seen:
                aliases += 1
                if aliases > max_aliases:
                    raise YamlTextError(what, f'refused: more than {max_aliases} aliases '
                                        '(--max-yaml-aliases)')
            seen.add(child_key)
            # Pushed again even if already pending lower on the stack: this parent needs
            # its size first (the pending entry is then skipped).
            stack.append((child, depth + 1, False))


def load_yaml(data: bytes | str, what: str, *, max_bytes: int = YAML_MAX_BYTES,
              max_aliases: int = YAML_MAX_ALIASES) -> Any:
    """The value of the YAML text ``data`` (bytes are UTF-8), within the module's limits.

    ``what`` names the text in errors (a file path, a parameter). ``max_bytes``: the
    largest text accepted (UTF-8 bytes); ``max_aliases``: the most alias references.
    Raises :class:`YamlTextError`, a one-line message. An empty text (or one of only
    comments) is None.
    """
    if isinstance(data, str):
        size = len(data) if len(data) * 4 <= max_bytes else len(data.encode('utf-8', 'replace'))
        text = data
    else:
        size = len(data)
    if size > max_bytes:
        raise YamlTextError(what, f'refused: {size} bytes of YAML, more than the maximum '
                            f'{max_bytes} (--max-yaml-size)')
    if not isinstance(data, str):
        try:
            text = data.decode('utf-8')
        except UnicodeDecodeError as err:
            raise YamlTextError(what, f'not UTF-8 text: byte 0x{data[err.start]:02x} at '
                                f'offset {err.start}') from None
    loader = _Loader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            return None
        _check_graph(root, what, max_aliases)
        return loader.construct_document(root)
    except yaml.YAMLError as err:
        raise YamlTextError(what, _yaml_reason(err)) from None
    except RecursionError:
        # The pure-Python parser (no libyaml) recurses per nesting level while composing.
        raise YamlTextError(what, f'refused: nested deeper than {YAML_MAX_DEPTH} levels'
                            ) from None
    except (ValueError, OverflowError, TypeError) as err:
        # SafeConstructor's own conversions (a timestamp out of range, an unhashable key).
        raise YamlTextError(what, _one_line(f'not valid YAML: {err}')) from None
    finally:
        loader.dispose()


def dump_yaml(value: Any) -> str:
    """``value`` as YAML text that :func:`load_yaml` reads back equal (block style for
    mappings, flow style for lists of scalars, keys sorted: :func:`yaml.safe_dump`'s text,
    except that a string such as ``'1e-9'`` is quoted so that it stays a string)."""
    text: str = yaml.dump(value, Dumper=_Dumper, sort_keys=True, default_flow_style=None)
    return text


def read_yaml_file(path: str | os.PathLike[str], *, max_bytes: int = YAML_MAX_BYTES,
                   max_aliases: int = YAML_MAX_ALIASES) -> Any:
    """:func:`load_yaml` of a file (read no further than ``max_bytes`` + 1 bytes).

    Raises :class:`YamlTextError` naming the file, or OSError if it cannot be read.
    """
    with open(path, 'rb') as f:
        data = f.read(max_bytes + 1)
    return load_yaml(data, os.fspath(path), max_bytes=max_bytes, max_aliases=max_aliases)
