"""CDR codecs and ros2msg schemas of satphase.io.messages."""

from __future__ import annotations

import math
import random
import re
import struct
import sys
from pathlib import Path

import pytest

from satphase.errors import BagError
from satphase.io import messages as M

FRAMES = ['', 'b', 'body', 'body_ref', 'inertial', 'a' * 13, 'ünï']
STAMPS = [0, 1, 999_999_999, 10**9, -1, -1_500_000_000, 1_767_225_600 * 10**9 + 123_456_789,
          (2**31 - 1) * 10**9 + 999_999_999, -(2**31) * 10**9]


def _bits(values):
    return [struct.pack('<d', v) for v in values]


@pytest.mark.parametrize('frame', FRAMES)
@pytest.mark.parametrize('stamp', STAMPS)
def test_stamped_roundtrip(frame: str, stamp: int) -> None:
    vec = (0.1, -2.5e-300, math.pi)
    data = M.encode_vector3_stamped(stamp, frame, vec)
    assert data[:4] == b'\x00\x01\x00\x00'
    assert M.decode_vector3_stamped(data) == (stamp, frame, vec)
    q = (0.1, 0.2, 0.3, math.sqrt(1 - 0.14))
    assert M.decode_quaternion_stamped(M.encode_quaternion_stamped(stamp, frame, q)) == \
        (stamp, frame, q)
    inertia = (1.0, 1e-3, -2e-3, 2.0, 3e-3, 2.5)
    got = M.decode_inertia_stamped(M.encode_inertia_stamped(stamp, frame, 7.0, (1, 2, 3),
                                                            inertia))
    assert got == (stamp, frame, 7.0, (1.0, 2.0, 3.0), inertia)
    assert M.decode_header(data) == (stamp, frame)


def test_negative_stamp_floors() -> None:
    assert M.stamp_to_sec_nanosec(-1) == (-1, 999_999_999)
    assert M.stamp_to_sec_nanosec(-1_500_000_000) == (-2, 500_000_000)
    with pytest.raises(M.DecodeError):
        M.stamp_to_sec_nanosec(2**31 * 10**9)


def test_special_floats_bit_exact() -> None:
    values = (float('nan'), float('inf'), -0.0)
    _, _, got = M.decode_vector3_stamped(M.encode_vector3_stamped(5, 'body', values))
    assert _bits(got) == _bits(values)


def _big_endian_vector3(stamp_sec: int, nanosec: int, frame: str, vec) -> bytes:
    raw = frame.encode() + b'\x00'
    body = struct.pack('>iII', stamp_sec, nanosec, len(raw)) + raw
    body += b'\xee' * ((-len(body)) % 8)   # garbage padding, relative to the header end
    return b'\x00\x00\x00\x00' + body + struct.pack('>3d', *vec)


def test_big_endian_and_garbage_padding() -> None:
    data = _big_endian_vector3(-2, 5, 'body', (1.0, 2.0, 3.0))
    assert M.decode_vector3_stamped(data) == (-2 * 10**9 + 5, 'body', (1.0, 2.0, 3.0))
    le = bytearray(M.encode_vector3_stamped(7, 'ab', (1.0, 2.0, 3.0)))
    le[19] = 0xab   # the one padding byte after 'ab\0' (bytes 16..18)
    assert M.decode_vector3_stamped(bytes(le)) == (7, 'ab', (1.0, 2.0, 3.0))


@pytest.mark.parametrize('data', [
    b'', b'\x00\x01', b'\x00\x01\x00\x00', b'\x01\x01\x00\x00' + bytes(40),
    b'\x00\x01\x00\x00' + struct.pack('<iII', 0, 0, 1000) + b'body\x00',
    b'\x00\x01\x00\x00' + struct.pack('<iII', 0, 0, 5) + b'body\x00' + bytes(6),
    b'\x00\x01\x00\x00' + struct.pack('<iII', 0, 2 * 10**9, 1) + bytes(30),
    b'\x00\x01\x00\x00' + struct.pack('<iII', 0, 0, 3) + b'\xff\xfe\x00' + bytes(30),
])
def test_malformed_raises_decode_error(data: bytes) -> None:
    for decode in (M.decode_vector3_stamped, M.decode_inertia_stamped,
                   M.decode_quaternion_stamped, M.decode_diagnostic_array):
        with pytest.raises(M.DecodeError) as info:
            decode(data)
        # A bad wire message is not a bag error (the bag itself may be fine).
        assert not isinstance(info.value, BagError)
        assert str(info.value)


def test_random_truncations_never_struct_error() -> None:
    rng = random.Random(1)
    full = M.encode_diagnostic_array(5, 'x', [(1, 'n', 'msg', 'hw', [('k', 'v'), ('a', 'b')])])
    for cut in range(len(full)):
        with pytest.raises(M.DecodeError):
            M.decode_diagnostic_array(full[:cut])
    for _ in range(200):
        blob = bytes([0, 1, 0, 0]) + bytes(rng.randrange(256) for _ in range(rng.randrange(60)))
        for decode in (M.decode_diagnostic_array, M.decode_inertia_stamped):
            try:
                decode(blob)
            except M.DecodeError:
                pass


def test_diagnostic_array_roundtrip() -> None:
    statuses = [(0, 'a', 'ok', '', []), (2, 'satphase/x', 'ünicode', 'hw1',
                                         [('k1', 'v1'), ('', ''), ('long' * 10, '1e-300')])]
    data = M.encode_diagnostic_array(-3, 'frame', statuses)
    assert M.decode_diagnostic_array(data) == (-3, 'frame', statuses)
    assert M.decode_diagnostic_array(M.encode_diagnostic_array(0, '', [])) == (0, '', [])


# --------------------------------------------------------------------------- schemas

_MSG_DIR = Path(sys.prefix) / 'share'


def _fields(text: str) -> list[str]:
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if line:
            out.append(re.sub(r'\s+', ' ', line))
    return out


@pytest.mark.parametrize('type_name', sorted(M.DEFINITIONS))
def test_definitions_match_installed_msg_files(type_name: str) -> None:
    blocks = M.DEFINITIONS[type_name].split('=' * 80 + '\n')
    pkg, _, name = type_name.split('/')
    own = _MSG_DIR / pkg / 'msg' / f'{name}.msg'
    if not own.exists():
        pytest.skip(f'{own} not installed')
    assert _fields(blocks[0]) == _fields(own.read_text())
    for block in blocks[1:]:
        header, _, body = block.partition('\n')
        assert header.startswith('MSG: ')
        dep_pkg, dep_name = header[5:].split('/')
        ref = _MSG_DIR / dep_pkg / 'msg' / f'{dep_name}.msg'
        assert _fields(body) == _fields(ref.read_text()), header


def test_definitions_dependencies_complete() -> None:
    expected = {
        M.TYPE_INERTIA_STAMPED: {'std_msgs/Header', 'builtin_interfaces/Time',
                                 'geometry_msgs/Inertia', 'geometry_msgs/Vector3'},
        M.TYPE_VECTOR3_STAMPED: {'std_msgs/Header', 'builtin_interfaces/Time',
                                 'geometry_msgs/Vector3'},
        M.TYPE_QUATERNION_STAMPED: {'std_msgs/Header', 'builtin_interfaces/Time',
                                    'geometry_msgs/Quaternion'},
        M.TYPE_DIAGNOSTIC_ARRAY: {'std_msgs/Header', 'builtin_interfaces/Time',
                                  'diagnostic_msgs/DiagnosticStatus',
                                  'diagnostic_msgs/KeyValue'},
    }
    for type_name, deps in expected.items():
        found = set(re.findall(r'^MSG: (\S+)$', M.DEFINITIONS[type_name], re.M))
        assert found == deps
    assert 'float64 w 1' in M.QUATERNION_STAMPED_DEFINITION
    assert 'byte OK=0' in M.DIAGNOSTIC_ARRAY_DEFINITION


def test_rosbags_parses_definitions_and_decodes() -> None:
    """rosbags builds types from our schema text alone and decodes our bytes identically."""
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    store = get_typestore(Stores.EMPTY)
    for type_name, text in M.DEFINITIONS.items():
        blocks = text.split('=' * 80 + '\n')
        types = get_types_from_msg(blocks[0], type_name)
        for block in blocks[1:]:
            header, _, body = block.partition('\n')
            pkg, name = header[5:].split('/')
            types.update(get_types_from_msg(body, f'{pkg}/msg/{name}'))
        store.register(types)
    msg = store.deserialize_cdr(
        M.encode_inertia_stamped(-1, 'body', 2.0, (0.0, 0.5, 0.0), (1, 2, 3, 4, 5, 6)),
        M.TYPE_INERTIA_STAMPED)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (-1, 999_999_999)
    assert msg.inertia.izz == 6.0 and msg.inertia.com.y == 0.5
    diag = M.encode_diagnostic_array(5, '', [(1, 'n', 'm', 'h', [('k', 'v')])])
    out = store.deserialize_cdr(diag, M.TYPE_DIAGNOSTIC_ARRAY)
    assert out.status[0].values[0].value == 'v' and out.status[0].level == 1
    assert store.serialize_cdr(out, M.TYPE_DIAGNOSTIC_ARRAY) == diag


# --------------------------------------------------------------------------- rclpy

def _padding_mask(data: bytes, kind: str) -> list[bool]:
    """True at every byte that is padding in our own encoding (same layout as rclpy's)."""
    mask = [False] * len(data)
    if kind in ('vector3', 'quaternion', 'inertia'):
        length = struct.unpack_from('<I', data, 12)[0]
        end = 16 + length
        while (end - 4) % 8:
            mask[end] = True
            end += 1
    return mask


def test_rclpy_roundtrip_bit_exact() -> None:
    serialization = pytest.importorskip('rclpy.serialization')
    geometry = pytest.importorskip('geometry_msgs.msg')
    diagnostic = pytest.importorskip('diagnostic_msgs.msg')
    rng = random.Random(7)
    for frame in FRAMES:
        for stamp in STAMPS[:7]:
            values = [rng.uniform(-1e3, 1e3) for _ in range(10)]
            cases = [
                ('vector3', M.encode_vector3_stamped(stamp, frame, values[:3]),
                 geometry.Vector3Stamped, M.decode_vector3_stamped),
                ('quaternion', M.encode_quaternion_stamped(stamp, frame, values[:4]),
                 geometry.QuaternionStamped, M.decode_quaternion_stamped),
                ('inertia', M.encode_inertia_stamped(stamp, frame, values[0], values[1:4],
                                                     values[4:]),
                 geometry.InertiaStamped, M.decode_inertia_stamped),
            ]
            for kind, ours, cls, decode in cases:
                msg = serialization.deserialize_message(ours, cls)
                theirs = serialization.serialize_message(msg)
                assert len(theirs) == len(ours)
                mask = _padding_mask(ours, kind)
                assert [b for b, pad in zip(ours, mask) if not pad] == \
                    [b for b, pad in zip(theirs, mask) if not pad]
                assert decode(theirs) == decode(ours)
            q = serialization.deserialize_message(cases[1][1], geometry.QuaternionStamped)
            assert (q.quaternion.x, q.quaternion.y, q.quaternion.z, q.quaternion.w) == \
                tuple(values[:4])
            assert q.header.frame_id == frame
            assert q.header.stamp.sec * 10**9 + q.header.stamp.nanosec == stamp
    arr = diagnostic.DiagnosticArray()
    arr.header.frame_id = 'f'
    arr.header.stamp.sec, arr.header.stamp.nanosec = 12, 34
    arr.status = [diagnostic.DiagnosticStatus(level=b'\x02', name='nm', message='msg ü',
                                              hardware_id='hw', values=[
                                                  diagnostic.KeyValue(key='k', value='vv'),
                                                  diagnostic.KeyValue(key='', value='')]),
                  diagnostic.DiagnosticStatus(level=b'\x00', name='', message='',
                                              hardware_id='', values=[])]
    theirs = serialization.serialize_message(arr)
    decoded = M.decode_diagnostic_array(theirs)
    assert decoded == (12 * 10**9 + 34, 'f',
                       [(2, 'nm', 'msg ü', 'hw', [('k', 'vv'), ('', '')]), (0, '', '', '', [])])
    ours = M.encode_diagnostic_array(*decoded)
    assert len(ours) == len(theirs)
    back = serialization.deserialize_message(ours, diagnostic.DiagnosticArray)
    assert back == arr
    assert M.decode_diagnostic_array(serialization.serialize_message(back)) == decoded


def test_loop_phase_message() -> None:
    from satphase.core.report import loop_from_values
    from satphase.core.types import LoopEvent

    loop = LoopEvent(3, 10, 2 * 10**9 + 5, 0.5, 0.25, 0.25, 0.5, 1e-15, 0.0, 1.0, 0.5, 1.0,
                     1.5, None, None, 'axis_3', 2.0, 'open_arc', 10**9 + 7, 0.25, 1.5, 9.0, None,
                     'undetermined', None, -1, 0, 1.5)
    stamp, frame, statuses = M.decode_diagnostic_array(M.encode_loop_phase(loop, 1e-3))
    assert stamp == loop.end_ns and len(statuses) == 1
    level, name, _message, _hw, values = statuses[0]
    assert name == 'satphase/loop_phase' and level == 0
    parsed = loop_from_values(dict(values))
    assert parsed['theta_m'] == 0.5 and parsed['end_ns'] == loop.end_ns
    assert parsed['theta_bound_low'] is None
    assert M.decode_loop_phase(M.encode_loop_phase(loop, 1e-3)) == [loop]
    assert parsed['kind'] == 'open_arc' and parsed['separatrix_crossing_ns'] == 10**9 + 7
    assert parsed['regime_observed'] is None and parsed['azimuth_rate_sign'] == -1


def test_loop_check_and_attitude_residual_messages() -> None:
    from dataclasses import replace

    from satphase.core.types import AttitudeResidual, LoopEvent

    loop = LoopEvent(3, 10, 2 * 10**9 + 5, 0.5, 0.25, 0.25, 0.5, 1e-15, 0.0, 1.0, 0.5, 1.0,
                     1.5, None, None, 'axis_3', 2.0, 'loop', None, None, 1.5, 9.0, None,
                     'undetermined', None, -1, 0, 1.5)
    with pytest.raises(M.DecodeError):
        M.encode_loop_check(loop, 1e-3)          # no measured phase: nothing to report
    # The loop_phase message has no measured keys and decodes to the unchecked loop.
    assert M.decode_loop_phase(M.encode_loop_phase(loop, 1e-3)) == [loop]
    checked = replace(loop, theta_measured=0.5 + 2e-3, phase_residual=2e-3,
                      phase_noise_gain=1.2071067811865475)
    for warn, level in ((1e-3, 1), (1e-2, 0)):
        data = M.encode_loop_check(checked, warn)
        stamp, _frame, statuses = M.decode_diagnostic_array(data)
        assert stamp == loop.end_ns and statuses[0][1] == 'satphase/loop_check'
        [fields] = M.decode_loop_check(data)
        assert fields['level'] == level
        assert {k: fields[k] for k in ('index', 'start_ns', 'end_ns', 'theta_m',
                                       'theta_measured', 'phase_residual',
                                       'phase_noise_gain')} == {
            'index': 3, 'start_ns': 10, 'end_ns': 2 * 10**9 + 5, 'theta_m': 0.5,
            'theta_measured': 0.502, 'phase_residual': 2e-3,
            'phase_noise_gain': 1.2071067811865475}
    with pytest.raises(M.DecodeError):
        M.decode_loop_check(M.encode_loop_phase(loop, 1e-3))   # a loop_phase is no check
    residual = AttitudeResidual(1_767_225_600 * 10**9 + 7, (1e-5, -2e-5, 3.5e-6), 2.3e-5)
    assert M.decode_attitude_residual(M.encode_attitude_residual(residual, 'bus')) == (
        residual.stamp_ns, 'bus', residual.rotation_vector)
    assert M.TOPIC_TYPES[M.TOPIC_MEASURED_ATTITUDE] == M.TYPE_QUATERNION_STAMPED
    assert M.TOPIC_TYPES[M.TOPIC_ATTITUDE_RESIDUAL] == M.TYPE_VECTOR3_STAMPED
    assert M.TOPIC_TYPES[M.TOPIC_LOOP_CHECK] == M.TYPE_DIAGNOSTIC_ARRAY
