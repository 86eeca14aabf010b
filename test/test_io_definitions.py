"""satphase.io.definitions: the ros2msg text rosbag2 writes, for satphase's types and others."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pytest

from satphase.io import definitions as D
from satphase.io import messages as M
from satphase.io.reader import open_bag
from satphase.io.writer import BagWriter

SHARE = Path(sys.prefix) / 'share'
SEP = '=' * 80 + '\n'
SATPHASE_TYPES = [M.TYPE_INERTIA_STAMPED, M.TYPE_QUATERNION_STAMPED, M.TYPE_VECTOR3_STAMPED,
                  M.TYPE_DIAGNOSTIC_ARRAY]


def _installed(name: str) -> str:
    """An installed .msg file of the ROS wheels in this venv, byte for byte."""
    path = SHARE / f'{name}.msg'
    if not path.is_file():
        pytest.skip(f'{path} not installed')
    return path.read_bytes().decode('utf-8')


def _block(name: str) -> str:
    """A dependency block as rosbag2 appends it: newline, delimiter, MSG line, file text."""
    pkg, _, short = name.split('/')
    return f'\n{SEP}MSG: {pkg}/{short}\n' + _installed(name)


# rosbag2's order by hand: dependencies sorted (std::set), depth first, each once.
EXPECTED_ORDER = {
    M.TYPE_INERTIA_STAMPED: ['geometry_msgs/msg/InertiaStamped', 'geometry_msgs/msg/Inertia',
                             'geometry_msgs/msg/Vector3', 'std_msgs/msg/Header',
                             'builtin_interfaces/msg/Time'],
    M.TYPE_QUATERNION_STAMPED: ['geometry_msgs/msg/QuaternionStamped',
                                'geometry_msgs/msg/Quaternion', 'std_msgs/msg/Header',
                                'builtin_interfaces/msg/Time'],
    M.TYPE_VECTOR3_STAMPED: ['geometry_msgs/msg/Vector3Stamped', 'geometry_msgs/msg/Vector3',
                             'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'],
    M.TYPE_DIAGNOSTIC_ARRAY: ['diagnostic_msgs/msg/DiagnosticArray',
                              'diagnostic_msgs/msg/DiagnosticStatus',
                              'diagnostic_msgs/msg/KeyValue', 'std_msgs/msg/Header',
                              'builtin_interfaces/msg/Time'],
}


@pytest.mark.parametrize('name', sorted(D.EMBEDDED_MSG_FILES))
def test_embedded_files_are_the_installed_files(name: str) -> None:
    assert D.EMBEDDED_MSG_FILES[name] == _installed(name)


@pytest.mark.parametrize('type_name', SATPHASE_TYPES)
def test_builtin_definitions_equal_the_text_built_from_installed_files(type_name: str) -> None:
    first, *deps = EXPECTED_ORDER[type_name]
    expected = _installed(first) + ''.join(_block(dep) for dep in deps)
    assert D.DEFINITIONS[type_name] == expected
    assert D.definition_from_msg_files(type_name) == expected
    assert D.definition_for(type_name) == expected
    assert D.message_definition(type_name) == ('ros2msg', expected)
    assert M.DEFINITIONS[type_name] == expected   # the codecs' module re-exports them


def test_other_types_from_installed_files() -> None:
    _installed('geometry_msgs/msg/PoseStamped')
    definition = D.message_definition('geometry_msgs/msg/PoseStamped')
    assert definition.encoding == 'ros2msg'
    assert definition.text == D.definition_from_msg_files('geometry_msgs/msg/PoseStamped')
    headers = [line for line in definition.text.splitlines() if line.startswith('MSG: ')]
    assert headers == ['MSG: geometry_msgs/Pose', 'MSG: geometry_msgs/Point',
                       'MSG: geometry_msgs/Quaternion', 'MSG: std_msgs/Header',
                       'MSG: builtin_interfaces/Time']


def _package(root: Path, files: dict[str, str]) -> Path:
    """A fake install prefix: share/<pkg>/msg/<Type>.msg (or .idl) from {relpath: text}."""
    for rel, text in files.items():
        path = root / 'share' / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(text.encode('utf-8'))
    return root


def test_rosbag2s_own_test_case(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # rosbag2_cpp test_local_message_definition_source.cpp, can_find_msg_deps.
    prefix = _package(tmp_path, {'rosbag2_test_msgdefs/msg/BasicMsg.msg': 'float32 c\n',
                                 'rosbag2_test_msgdefs/msg/ComplexMsg.msg':
                                     'rosbag2_test_msgdefs/BasicMsg b\n'})
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert D.message_definition('rosbag2_test_msgdefs/ComplexMsg') == (
        'ros2msg',
        'rosbag2_test_msgdefs/BasicMsg b\n'
        '\n'
        '================================================================================\n'
        'MSG: rosbag2_test_msgdefs/BasicMsg\n'
        'float32 c\n')
    assert D.definition_for('rosbag2_test_msgdefs/msg/BasicMsg') == 'float32 c\n'


def test_order_dedup_comments_constants(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    files = {
        # comments (even ones that look like fields), constants, defaults, bounded arrays,
        # a trailing comment, CRLF line ends and no final newline: all kept verbatim.
        'pa/msg/Top.msg': ('# Zed z is a comment, not a field\r\n'
                           'pb/Zed z   # the last package sorts last\r\n'
                           'Mid[<=3] mids\r\n'
                           'uint8 K=1\r\n'
                           'string<=5 s "x"\r\n'
                           'Alpha a'),
        'pa/msg/Mid.msg': 'pb/Zed again\nAlpha[] alphas\n',
        'pa/msg/Alpha.msg': '# leaf\nfloat64 v 1.5\n',
        'pb/msg/Zed.msg': 'pa/Alpha a\nbuiltin_interfaces/Time t\n',
    }
    prefix = _package(tmp_path, files)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    text = D.definition_for('pa/msg/Top')

    def block(name: str, rel: str) -> str:
        return f'\n{SEP}MSG: {name}\n' + files[rel]

    # Top's set: {pa/Alpha, pa/Mid, pb/Zed}; Mid's {pa/Alpha (seen), pb/Zed}; Zed's
    # {builtin_interfaces/Time, pa/Alpha (seen)}. Time comes from the embedded copy.
    assert text == (files['pa/msg/Top.msg'] + block('pa/Alpha', 'pa/msg/Alpha.msg')
                    + block('pa/Mid', 'pa/msg/Mid.msg') + block('pb/Zed', 'pb/msg/Zed.msg')
                    + f'\n{SEP}MSG: builtin_interfaces/Time\n'
                    + D.EMBEDDED_MSG_FILES['builtin_interfaces/msg/Time'])


def test_idl_fallback_and_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    prefix = _package(tmp_path, {
        'pi/msg/Only.idl': '#include "pi/msg/Leaf.idl"\n\nmodule pi { };\n',
        'pi/msg/Leaf.idl': 'module pi { module msg { struct Leaf { double x; }; }; };\n',
        # rosbag2 does not count wstring as primitive: the .msg lookup fails, IDL is used.
        'pi/msg/Wide.msg': 'wstring w\n',
        'pi/msg/Wide.idl': 'module pi { };\n',
    })
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert D.message_definition('pi/msg/Only') == (
        'ros2idl', f'{SEP}IDL: pi/msg/Only\n#include "pi/msg/Leaf.idl"\n\nmodule pi {{ }};\n'
        f'\n{SEP}IDL: pi/msg/Leaf\nmodule pi {{ module msg {{ struct Leaf {{ double x; }}; '
        '}; };\n')
    assert D.message_definition('pi/msg/Wide').encoding == 'ros2idl'
    with pytest.raises(LookupError, match='only ros2idl'):
        D.definition_for('pi/msg/Only')
    with pytest.raises(LookupError, match='no message definition'):
        D.message_definition('pi/msg/Nothing')
    with pytest.raises(LookupError, match='not a message type name'):
        D.message_definition('not a type')


def test_builtin_definitions_ignore_installed_files(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """satphase's own schemas (and so its bags' bytes) do not depend on the install; other
    types follow the installed files, as rosbag2's would."""
    prefix = _package(tmp_path, {'std_msgs/msg/Header.msg': 'uint32 seq\n',
                                 'pz/msg/Stamped.msg': 'std_msgs/Header header\n'})
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    assert D.definition_for(M.TYPE_VECTOR3_STAMPED) == D.DEFINITIONS[M.TYPE_VECTOR3_STAMPED]
    assert 'builtin_interfaces/Time stamp' in D.definition_for(M.TYPE_VECTOR3_STAMPED)
    assert D.definition_for('pz/Stamped') == (
        f'std_msgs/Header header\n\n{SEP}MSG: std_msgs/Header\nuint32 seq\n')


def _rosbags_types(type_name: str, text: str) -> dict:
    from rosbags.typesys.msg import get_types_from_msg

    blocks = text.split(SEP)
    types = get_types_from_msg(blocks[0], type_name)
    for block in blocks[1:]:
        header, _, body = block.partition('\n')
        assert header.startswith('MSG: ')
        pkg, name = header[5:].split('/')
        types.update(get_types_from_msg(body, f'{pkg}/msg/{name}'))
    return types


def test_rosbags_and_mcap_ros2_parse_the_definitions(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        from mcap_ros2._dynamic import generate_dynamic
        from mcap_ros2.reader import read_ros2_messages

    store = get_typestore(Stores.EMPTY)
    for type_name in SATPHASE_TYPES:
        store.register(_rosbags_types(type_name, D.DEFINITIONS[type_name]))
        decoders = generate_dynamic(type_name, D.DEFINITIONS[type_name])
        deps = {line[5:] for line in D.DEFINITIONS[type_name].splitlines()
                if line.startswith('MSG: ')}
        assert {type_name} | deps <= set(decoders)
    inertia = M.encode_inertia_stamped(-1, 'body', 2.0, (0.0, 0.5, 0.0), (1, 2, 3, 4, 5, 6))
    msg = store.deserialize_cdr(inertia, M.TYPE_INERTIA_STAMPED)
    assert (msg.header.stamp.sec, msg.inertia.com.y, msg.inertia.izz) == (-1, 0.5, 6.0)
    diag = M.encode_diagnostic_array(5, '', [(1, 'n', 'm', 'h', [('k', 'v')])])
    assert store.serialize_cdr(store.deserialize_cdr(diag, M.TYPE_DIAGNOSTIC_ARRAY),
                               M.TYPE_DIAGNOSTIC_ARRAY) == diag

    # A bag with the four schemas, read by both independent readers from its schemas alone.
    path = tmp_path / 'defs.mcap'
    payloads = {
        M.TOPIC_INERTIA: (M.TYPE_INERTIA_STAMPED, inertia),
        M.TOPIC_ATTITUDE: (M.TYPE_QUATERNION_STAMPED,
                           M.encode_quaternion_stamped(7, 'inertial', (0.0, 0.0, 0.6, 0.8))),
        M.TOPIC_BODY_MOMENTUM: (M.TYPE_VECTOR3_STAMPED,
                                M.encode_vector3_stamped(7, 'body', (1.0, 2.0, 3.0))),
        M.TOPIC_LOOP_PHASE: (M.TYPE_DIAGNOSTIC_ARRAY, diag),
    }
    with BagWriter(path) as w:
        for stamp, (topic, (type_name, data)) in enumerate(payloads.items()):
            w.add_topic(topic, type_name)
            w.write(topic, stamp, data)
    assert {c.schema_data.decode() for c in open_bag(path).channels.values()} == \
        {D.DEFINITIONS[t] for t in SATPHASE_TYPES}
    by_topic = {m.channel.topic: m.ros_msg for m in read_ros2_messages(str(path))}
    assert by_topic[M.TOPIC_ATTITUDE].quaternion.w == 0.8
    assert by_topic[M.TOPIC_LOOP_PHASE].status[0].values[0].value == 'v'
    assert by_topic[M.TOPIC_INERTIA].inertia.izz == 6.0
    with AnyReader([path], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        got = {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}
    assert got[M.TOPIC_BODY_MOMENTUM].vector.z == 3.0
    assert got[M.TOPIC_INERTIA].header.frame_id == 'body'
