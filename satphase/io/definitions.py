"""Message definitions (``ros2msg`` schema text) exactly as rosbag2 writes them.

rosbag2 (Jazzy) stores with every topic the text that ``rosbag2_cpp``'s
``LocalMessageDefinitionSource::get_full_text`` assembles from the installed interface files,
and :func:`build_definition` does the same, step for step:

* the type's own ``.msg`` file, verbatim (comments, blank lines, constants, default values
  and the file's own final newline all kept);
* its dependencies: the field types found at the start of a line by rosbag2's regular
  expression ``(?:^|\\n)\\s*([a-zA-Z0-9_/]+)(?:\\[[^\\]]*\\])?\\s+``, less its
  primitive types (which do not include ``wstring``), a bare name qualified with the package
  of the file it appears in (``Inertia`` in geometry_msgs -> ``geometry_msgs/Inertia``), as a
  sorted set (``std::set``);
* for each dependency in that order, unless it already appeared anywhere in the definition:
  ``'\\n'``, a line of 80 ``=``, a line ``MSG: pkg/Type`` (the name as written in the field,
  no ``/msg/``), then its own text and dependencies, depth first (at most 50 levels);
* if any ``.msg`` file is missing, the whole definition is built again from ``.idl`` files
  (encoding ``ros2idl``: every block, the type's own first, after ``IDL: pkg/msg/Type``;
  dependencies from the ``#include`` lines).

The ``.msg`` texts of satphase's own types are embedded below (the Jazzy files), so
:data:`DEFINITIONS` is the same with or without a ROS install; any other type is assembled
from the installed files under the ament prefixes (``AMENT_PREFIX_PATH``, then this
interpreter's prefixes, where the ROS wheels put ``share/<pkg>/msg``).

No rclpy here: this module works without a ROS install.
"""

from __future__ import annotations

import os
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Callable, NamedTuple

__all__ = [
    'DEFINITIONS', 'DELIMITER', 'DIAGNOSTIC_ARRAY_DEFINITION', 'EMBEDDED_MSG_FILES',
    'IMU_DEFINITION', 'INERTIA_STAMPED_DEFINITION', 'QUATERNION_STAMPED_DEFINITION',
    'VECTOR3_STAMPED_DEFINITION', 'MessageDefinition', 'build_definition', 'definition_for',
    'definition_from_msg_files', 'installed_interface_file', 'message_definition',
    'share_dirs',
]

#: The line rosbag2 puts before each dependency block (then ``MSG: pkg/Type``).
DELIMITER = '=' * 80 + '\n'
#: rosbag2's ``MSG_FIELD_TYPE_REGEX`` and ``IDL_FIELD_TYPE_REGEX`` (no multiline flag: ``^``
#: is the start of the text only).
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
#: rosbag2's ``PRIMITIVE_TYPES`` (``wstring`` is not among them).
_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))
_MAX_DEPTH = 50   # ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH
_NAME = re.compile(r'[a-zA-Z][a-zA-Z0-9_]*')

#: The Jazzy ``.msg`` files of satphase's types and their dependencies, byte for byte
#: (``pkg/msg/Type`` -> file text). ``test_io_definitions`` checks them against the
#: installed files.
EMBEDDED_MSG_FILES: dict[str, str] = {
    'builtin_interfaces/msg/Time': (
        '# This message communicates ROS Time defined here:\n'
        '# https://design.ros2.org/articles/clock_and_time.html\n'
        '\n'
        '# The seconds component, valid over all int32 values.\n'
        'int32 sec\n'
        '\n'
        '# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds'
        ' component. \n'
        '# e.g.\n'
        '# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
        '# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
        'uint32 nanosec\n'),
    'std_msgs/msg/Header': (
        '# Standard metadata for higher-level stamped data types.\n'
        '# This is generally used to communicate timestamped data\n'
        '# in a particular coordinate frame.\n'
        '\n'
        '# Two-integer timestamp that is expressed as seconds and nanoseconds.\n'
        'builtin_interfaces/Time stamp\n'
        '\n'
        '# Transform frame with which this data is associated.\n'
        'string frame_id\n'),
    'geometry_msgs/msg/Vector3': (
        '# This represents a vector in free space.\n'
        '\n'
        '# This is semantically different than a point.\n'
        '# A vector is always anchored at the origin.\n'
        '# When a transform is applied to a vector, only the rotational component is applied.\n'
        '\n'
        'float64 x\n'
        'float64 y\n'
        'float64 z\n'),
    'geometry_msgs/msg/Quaternion': (
        '# This represents an orientation in free space in quaternion form.\n'
        '\n'
        'float64 x 0\n'
        'float64 y 0\n'
        'float64 z 0\n'
        'float64 w 1\n'),
    'geometry_msgs/msg/Inertia': (
        '# Mass [kg]\n'
        'float64 m\n'
        '\n'
        '# Center of mass [m]\n'
        'geometry_msgs/Vector3 com\n'
        '\n'
        '# Inertia Tensor [kg-m^2]\n'
        '#     | ixx ixy ixz |\n'
        '# I = | ixy iyy iyz |\n'
        '#     | ixz iyz izz |\n'
        'float64 ixx\n'
        'float64 ixy\n'
        'float64 ixz\n'
        'float64 iyy\n'
        'float64 iyz\n'
        'float64 izz\n'),
    'geometry_msgs/msg/InertiaStamped': (
        '# An Inertia with a time stamp and reference frame.\n'
        '\n'
        'std_msgs/Header header\n'
        'Inertia inertia\n'),
    'geometry_msgs/msg/Vector3Stamped': (
        '# This represents a Vector3 with reference coordinate frame and timestamp\n'
        '\n'
        '# Note that this follows vector semantics with it always anchored at the origin,\n'
        '# so the rotational elements of a transform are the only parts applied when tran'
        'sforming.\n'
        '\n'
        'std_msgs/Header header\n'
        'Vector3 vector\n'),
    'geometry_msgs/msg/QuaternionStamped': (
        '# This represents an orientation with reference coordinate frame and timestamp.\n'
        '\n'
        'std_msgs/Header header\n'
        'Quaternion quaternion\n'),
    'diagnostic_msgs/msg/KeyValue': (
        '# What to label this value when viewing.\n'
        'string key\n'
        '# A value to track over time.\n'
        'string value\n'),
    'diagnostic_msgs/msg/DiagnosticStatus': (
        '# This message holds the status of an individual component of the robot.\n'
        '\n'
        '# Possible levels of operations.\n'
        'byte OK=0\n'
        'byte WARN=1\n'
        'byte ERROR=2\n'
        'byte STALE=3\n'
        '\n'
        '# Level of operation enumerated above.\n'
        'byte level\n'
        '# A description of the test/component reporting.\n'
        'string name\n'
        '# A description of the status.\n'
        'string message\n'
        '# A hardware unique string.\n'
        'string hardware_id\n'
        '# An array of values associated with the status.\n'
        'KeyValue[] values\n'
        '\n'),
    'diagnostic_msgs/msg/DiagnosticArray': (
        '# This message is used to send diagnostic information about the state of the robot.\n'
        'std_msgs/Header header # for timestamp\n'
        'DiagnosticStatus[] status # an array of components being reported on\n'),
    'sensor_msgs/msg/Imu': (
        '# This is a message to hold data from an IMU (Inertial Measurement Unit)\n'
        '#\n'
        "# Accelerations should be in m/s^2 (not in g's), and rotational velocity should "
        'be in rad/sec\n'
        '#\n'
        '# If the covariance of the measurement is known, it should be filled in (if all '
        'you know is the\n'
        '# variance of each measurement, e.g. from the datasheet, just put those along th'
        'e diagonal)\n'
        '# A covariance matrix of all zeros will be interpreted as "covariance unknown", '
        'and to use the\n'
        '# data a covariance will have to be assumed or gotten from some other source\n'
        '#\n'
        "# If you have no estimate for one of the data elements (e.g. your IMU doesn't pr"
        'oduce an\n'
        '# orientation estimate), please set element 0 of the associated covariance matri'
        'x to -1\n'
        '# If you are interpreting this message, please check for a value of -1 in the fi'
        'rst element of each\n'
        '# covariance matrix, and disregard the associated estimate.\n'
        '\n'
        'std_msgs/Header header\n'
        '\n'
        'geometry_msgs/Quaternion orientation\n'
        'float64[9] orientation_covariance # Row major about x, y, z axes\n'
        '\n'
        'geometry_msgs/Vector3 angular_velocity\n'
        'float64[9] angular_velocity_covariance # Row major about x, y, z axes\n'
        '\n'
        'geometry_msgs/Vector3 linear_acceleration\n'
        'float64[9] linear_acceleration_covariance # Row major x, y z\n'),
}


class MessageDefinition(NamedTuple):
    """A schema as rosbag2 stores it: ``encoding`` 'ros2msg' or 'ros2idl', and the text."""

    encoding: str
    text: str


#: Finds one interface file: (package, namespace, type, extension) -> its text, or None.
Loader = Callable[[str, str, str, str], 'str | None']


def share_dirs() -> list[Path]:
    """``share`` directories searched for ``<pkg>/msg/<Type>.msg``, in order."""
    out: list[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            out.append(Path(prefix) / 'share')
    for prefix in (sys.prefix, sys.base_prefix):
        out.append(Path(prefix) / 'share')
    seen: set[Path] = set()
    unique: list[Path] = []
    for path in out:
        if path not in seen:
            seen.add(path)
            unique.append(path)
    return unique


def _split_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/ns/Type`` -> (pkg, ns, Type); ns defaults to 'msg'."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if len(parts) != 3 or not all(_NAME.fullmatch(p) for p in parts):
        raise LookupError(f'not a message type name: {type_name!r}')
    return parts[0], parts[1], parts[2]


def installed_interface_file(package: str, namespace: str, name: str, ext: str) -> str | None:
    """The text of an installed ``share/<package>/<namespace>/<name><ext>``, read as bytes
    (no newline translation), or None. Also finds files in subfolders listed by the ament
    index (``rosidl_interfaces`` resource), as rosbag2 does."""
    file_name = name + ext
    for share in share_dirs():
        candidate = share / package / namespace / file_name
        if not candidate.is_file():
            index = share / 'ament_index' / 'resource_index' / 'rosidl_interfaces' / package
            candidate = Path()
            try:
                listed = index.read_text(encoding='utf-8').splitlines()
            except OSError:
                listed = []
            for line in listed:
                if line and Path(line).name == file_name:
                    candidate = share / package / line
                    break
            if not candidate.is_file():
                continue
        try:
            return candidate.read_bytes().decode('utf-8')
        except (OSError, UnicodeDecodeError):
            return None
    return None


def _embedded_file(package: str, namespace: str, name: str, ext: str) -> str | None:
    if ext != '.msg':
        return None
    return EMBEDDED_MSG_FILES.get(f'{package}/{namespace}/{name}')


def _installed_then_embedded(package: str, namespace: str, name: str, ext: str) -> str | None:
    text = installed_interface_file(package, namespace, name, ext)
    return text if text is not None else _embedded_file(package, namespace, name, ext)


def _dependencies(fmt: str, text: str, package: str) -> list[str]:
    found: set[str] = set()
    if fmt == 'MSG':
        for match in _MSG_FIELD_TYPE.finditer(text):
            field_type = match.group(1)
            if field_type in _PRIMITIVES:
                continue
            found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    else:
        found.update(match.group(1) for match in _IDL_INCLUDE.finditer(text))
    return sorted(found)   # std::set<std::string>: byte order (the names are ASCII)


class _NotFound(LookupError):
    pass


def _build(type_name: str, fmt: str, load: Loader) -> str:
    ext = '.msg' if fmt == 'MSG' else '.idl'
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f'reached the maximum depth resolving the definition of '
                              f'{type_name}')
        package, namespace, short = _split_name(name)
        text = load(package, namespace, short, ext)
        if text is None:
            raise _NotFound(f'{package}/{namespace}/{short}{ext}')
        parts = [text]
        for dep in _dependencies(fmt, text, package):
            if dep not in seen:
                seen.add(dep)
                parts.append(f'\n{DELIMITER}{fmt}: {dep}\n')
                parts.append(append(dep, depth - 1))
        return ''.join(parts)

    if fmt == 'MSG':
        return append(type_name, _MAX_DEPTH)
    return f'{DELIMITER}IDL: {type_name}\n' + append(type_name, _MAX_DEPTH)


def build_definition(type_name: str, load: Loader = _installed_then_embedded
                     ) -> MessageDefinition:
    """The definition rosbag2 would store for ``type_name``, from the files ``load`` finds
    (default: installed, else embedded). Raises LookupError if there is neither a complete
    set of ``.msg`` files nor of ``.idl`` files, or the name is not a type name."""
    try:
        return MessageDefinition('ros2msg', _build(type_name, 'MSG', load))
    except _NotFound as missing:
        try:
            return MessageDefinition('ros2idl', _build(type_name, 'IDL', load))
        except _NotFound:
            raise LookupError(f'no message definition for {type_name}: {missing} not found '
                              f'under {[str(p) for p in share_dirs()]}') from None


def _embedded_only(type_name: str) -> str:
    definition = build_definition(type_name, _embedded_file)
    assert definition.encoding == 'ros2msg'
    return definition.text


INERTIA_STAMPED_DEFINITION = _embedded_only('geometry_msgs/msg/InertiaStamped')
VECTOR3_STAMPED_DEFINITION = _embedded_only('geometry_msgs/msg/Vector3Stamped')
QUATERNION_STAMPED_DEFINITION = _embedded_only('geometry_msgs/msg/QuaternionStamped')
DIAGNOSTIC_ARRAY_DEFINITION = _embedded_only('diagnostic_msgs/msg/DiagnosticArray')
IMU_DEFINITION = _embedded_only('sensor_msgs/msg/Imu')

#: type name -> full ``ros2msg`` schema text of satphase's types (from the embedded files).
DEFINITIONS: dict[str, str] = {
    'geometry_msgs/msg/InertiaStamped': INERTIA_STAMPED_DEFINITION,
    'geometry_msgs/msg/Vector3Stamped': VECTOR3_STAMPED_DEFINITION,
    'geometry_msgs/msg/QuaternionStamped': QUATERNION_STAMPED_DEFINITION,
    'diagnostic_msgs/msg/DiagnosticArray': DIAGNOSTIC_ARRAY_DEFINITION,
    'sensor_msgs/msg/Imu': IMU_DEFINITION,
}


@lru_cache(maxsize=None)
def _cached(type_name: str, dirs: tuple[Path, ...]) -> MessageDefinition:
    return build_definition(type_name)


def message_definition(type_name: str) -> MessageDefinition:
    """Encoding and text of ``type_name``'s schema: :data:`DEFINITIONS` for satphase's types,
    else built from the installed interface files. Raises LookupError if there are none."""
    text = DEFINITIONS.get(type_name)
    if text is not None:
        return MessageDefinition('ros2msg', text)
    return _cached(type_name, tuple(share_dirs()))


def definition_for(type_name: str) -> str:
    """The ``ros2msg`` text of ``type_name`` (see :func:`message_definition`); LookupError if
    there is none (no type, or only ``.idl`` files)."""
    definition = message_definition(type_name)
    if definition.encoding != 'ros2msg':
        raise LookupError(f'{type_name} has no .msg definition (only {definition.encoding})')
    return definition.text


def definition_from_msg_files(type_name: str) -> str:
    """The ``ros2msg`` text built from the installed ``.msg`` files alone (LookupError if
    one is missing)."""
    try:
        return _build(type_name, 'MSG', installed_interface_file)
    except _NotFound as missing:
        raise LookupError(f'{missing} not found under {[str(p) for p in share_dirs()]}'
                          ) from None
