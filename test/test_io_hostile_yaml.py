"""Hostile and damaged input, YAML and sqlite: alias bombs, oversized and non-UTF-8 YAML,
YAML 1.2 floats, and wrongly typed .db3 rows. Each gives a one-line error (or a damage
report) quickly, leaves the input unchanged and writes no output."""

from __future__ import annotations

import shutil
import sqlite3
import time
from pathlib import Path

import pytest
import yaml

from satphase.cli import main
from satphase.core.config import validate_parameters
from satphase.errors import BagError, ParameterError
from satphase.io import messages as M
from satphase.io.limits import ReadLimits
from satphase.io.metadata import bag_parameters, parameters_metadata
from satphase.io.parameter_file import load_parameter_file, parse_override
from satphase.io.reader import open_bag
from satphase.io.storage import parse_bag_info
from satphase.io.writer import BagWriter
from satphase.io.yaml_text import (YAML_MAX_ALIASES, YAML_MAX_BYTES, YAML_MAX_DEPTH, YamlTextError,
                                   dump_yaml, load_yaml)

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / 'bags' / 'antenna_axis3_60s.mcap'
T0 = 1_767_225_600 * 10**9
DT = 50_000_000
#: Seconds any refusal may take (the unbounded loader took minutes and GiB).
QUICK = 5.0


def _bomb(levels: int = 9, width: int = 9) -> str:
    """A 'billion laughs' document: width**levels leaves from ~levels*width aliases."""
    lines = ['a0: &a0 [' + ', '.join(['lol'] * width) + ']']
    for k in range(1, levels):
        lines.append(f'a{k}: &a{k} [' + ', '.join([f'*a{k - 1}'] * width) + ']')
    return '\n'.join(lines) + '\n'


def _params_bomb() -> str:
    """A ROS parameter file whose one parameter is the alias bomb."""
    body = _bomb().replace('\n', '\n    ')
    return f'/**:\n  ros__parameters:\n    {body}\n'


def _run_cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str]:
    start = time.monotonic()
    code = main([str(a) for a in args])
    assert time.monotonic() - start < QUICK
    err = capsys.readouterr().err
    return code, err


def _one_line_error(err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('error: '), err[:2000]
    assert len(lines[0]) < 600, len(lines[0])
    assert 'Traceback' not in err
    for needle in needles:
        assert needle in lines[0], lines[0]


def _write_rosbags_telemetry(folder: Path, sqlite: bool) -> None:
    """20 telemetry samples in a rosbag2 folder written by rosbags (mcap or sqlite3)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.SQLITE3 if sqlite else StoragePlugin.MCAP
    with Writer(folder, version=9, storage_plugin=plugin) as w:
        ci = w.add_connection(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED, typestore=store)
        cv = w.add_connection(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED, typestore=store)
        for k in range(20):
            stamp = T0 + k * DT
            w.write(ci, stamp, M.encode_inertia_stamped(stamp, 'body', 1.0, (0, 0, 0),
                                                        (1, 0, 0, 2, 0, 2.5)))
            w.write(cv, stamp, M.encode_vector3_stamped(stamp, 'body', (0, 0, 0.01)))


def _rosbag2_folder(folder: Path) -> Path:
    """A small rosbag2 folder (mcap storage, written by rosbags); returns metadata.yaml."""
    _write_rosbags_telemetry(folder, sqlite=False)
    return folder / 'metadata.yaml'


# ---------------------------------------------------------------- load_yaml itself
def test_alias_bomb_is_refused_quickly() -> None:
    start = time.monotonic()
    with pytest.raises(YamlTextError, match='aliases expand to more than') as info:
        load_yaml(_bomb(), 'bomb.yaml')
    assert time.monotonic() - start < QUICK
    assert str(info.value).startswith('bomb.yaml: ') and len(str(info.value)) < 200


def test_alias_limits() -> None:
    shared = 'v: &v [1, 2, 3]\n'
    assert load_yaml(shared + 'w: [*v, *v]\n', 'x') == {'v': [1, 2, 3],
                                                        'w': [[1, 2, 3], [1, 2, 3]]}
    many = shared + 'w: [' + ', '.join(['*v'] * (YAML_MAX_ALIASES + 1)) + ']\n'
    with pytest.raises(YamlTextError, match=f'more than {YAML_MAX_ALIASES} aliases'):
        load_yaml(many, 'x')
    with pytest.raises(YamlTextError, match='recursive alias'):
        load_yaml('&a [*a]', 'x')


def test_deep_nesting_is_refused() -> None:
    assert load_yaml('[' * YAML_MAX_DEPTH + ']' * YAML_MAX_DEPTH, 'x') is not None
    for text in ('[' * (YAML_MAX_DEPTH + 1) + ']' * (YAML_MAX_DEPTH + 1),
                 '- ' * (YAML_MAX_DEPTH + 1) + 'x', '[' * 100_000):
        with pytest.raises(YamlTextError) as info:
            load_yaml(text, 'x')
        assert '\n' not in str(info.value)


def test_size_limit_and_its_option() -> None:
    text = 'k: v\n' * (YAML_MAX_BYTES // 5 + 1)
    start = time.monotonic()
    with pytest.raises(YamlTextError, match=f'more than the maximum {YAML_MAX_BYTES}'):
        load_yaml(text.encode(), 'big.yaml')
    with pytest.raises(YamlTextError, match='more than the maximum'):
        load_yaml(text, 'big.yaml')
    assert time.monotonic() - start < QUICK
    assert load_yaml('a: 1\n', 'x', max_bytes=5) == {'a': 1}
    with pytest.raises(YamlTextError, match='6 bytes of YAML, more than the maximum 5'):
        load_yaml('a: 12\n', 'x', max_bytes=5)


def test_not_utf8_names_the_offset() -> None:
    with pytest.raises(YamlTextError) as info:
        load_yaml(b'a: 1\nb: caf\xe9\n', 'p.yaml')
    assert str(info.value) == 'p.yaml: not UTF-8 text: byte 0xe9 at offset 11'


def test_yaml_errors_are_one_line_with_line_and_column() -> None:
    long_token = 'x' * 100_000
    with pytest.raises(YamlTextError) as info:
        load_yaml(f'a: [1, 2\nb: {long_token}\n', 'p.yaml')
    message = str(info.value)
    assert message.startswith('p.yaml: not valid YAML at line 2, column ')
    assert '\n' not in message and len(message) < 400 and long_token not in message
    with pytest.raises(YamlTextError, match='not valid YAML at line 1, column 2'):
        load_yaml('{[1]: 2}', 'x')   # an unhashable key, found by the constructor


def test_yaml12_floats() -> None:
    got = load_yaml('[1e-9, 1E5, .5, -.5e3, +2e3, 1.0e-10, 3., 1, 0x10, 1_000, "1e-9", '
                    "'.5', 1e, e5, .inf, yes]", 'x')
    assert got == [1e-9, 1e5, 0.5, -500.0, 2000.0, 1e-10, 3.0, 1, 16, 1000, '1e-9', '.5',
                   '1e', 'e5', float('inf'), True]
    assert [type(v) for v in got[:7]] == [float] * 7 and type(got[7]) is int


def test_what_satphase_writes_reads_back_identically() -> None:
    params = {'integration_tolerance': 1e-9, 'initial_attitude': (0.0, 0.0, 0.0, 1.0),
              'inertial_frame_id': '1e-9', 'body_frame_id': '.5', 'big': 1.5e300,
              'tiny': 5e-324, 'negative_zero': -0.0, 'max_substeps': 10000,
              'flag': True, 'empty': '', 'none': None, 'yes_text': 'yes', 'list': []}
    text = parameters_metadata(params)['yaml']
    expected = {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}
    assert load_yaml(text, 'stored') == expected
    # Unchanged text for values that never needed quoting (bags written before stay equal).
    plain = {'a': [0.0, 1.0e-10], 'b': 'dopri5', 'c': 3, 'd': True}
    assert dump_yaml(plain) == yaml.safe_dump(plain, sort_keys=True, default_flow_style=None)


# ---------------------------------------------------------------- where YAML is read
def test_override_accepts_yaml12_floats() -> None:
    assert parse_override('integration_tolerance:=1e-9') == ('integration_tolerance', 1e-9)
    assert parse_override('integration_tolerance:=1E-9') == ('integration_tolerance', 1e-9)
    assert parse_override('loop_closure_fraction:=.5') == ('loop_closure_fraction', 0.5)
    assert validate_parameters(dict([parse_override('integration_tolerance:=1e-9')])
                               ).integration_tolerance == 1e-9
    with pytest.raises(ParameterError) as info:
        parse_override('initial_attitude:=[0, 0')
    assert str(info.value).startswith("parameter 'initial_attitude': not valid YAML at line ")
    assert '\n' not in str(info.value)


def test_cli_override_1e_minus_9(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'out.mcap'
    code = main(['replay', str(SAMPLE), '-o', str(out), '-p', 'integration_tolerance:=1e-9'])
    assert code == 0, capsys.readouterr().err
    assert bag_parameters(open_bag(out))['integration_tolerance'] == 1e-9


def test_parameter_file_floats_and_limits(tmp_path: Path) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    integration_tolerance: 1e-9\n')
    assert load_parameter_file(path) == {'integration_tolerance': 1e-9}
    path.write_text(_params_bomb())
    with pytest.raises(ParameterError, match='refused'):
        load_parameter_file(path)
    path.write_bytes(b'/**:\n  ros__parameters:\n    body_frame_id: \xff\n')
    with pytest.raises(ParameterError) as info:
        load_parameter_file(path)
    assert str(info.value) == (f'parameter file {path}: not UTF-8 text: byte 0xff at offset 43')
    path.write_text('/**:\n  ros__parameters:\n    body_frame_id: ' + 'b' * 100 + '\n')
    with pytest.raises(ParameterError, match='more than the maximum 100'):
        load_parameter_file(path, limits=ReadLimits(max_yaml_size=100))
    assert load_parameter_file(path, limits=ReadLimits(max_yaml_size=200)) == \
        {'body_frame_id': 'b' * 100}


def test_override_bomb(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bomb = _bomb().replace('\n', ', ').rstrip(', ')
    out = tmp_path / 'out.mcap'
    code, err = _run_cli(capsys, 'replay', SAMPLE, '-o', out,
                         '-p', f'initial_attitude:={{{bomb}}}')
    assert code == 1
    _one_line_error(err, "parameter 'initial_attitude': refused")
    assert not out.exists()


@pytest.mark.parametrize('content', ['bomb', 'latin1', 'invalid'])
def test_replay_with_a_hostile_params_file(tmp_path: Path, content: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / 'p.yaml'
    data = {'bomb': _params_bomb().encode(),
            'latin1': b'/**:\n  ros__parameters:\n    body_frame_id: k\xf6rper\n',
            'invalid': b'/**:\n  ros__parameters:\n    a: [1,\n  b: }\n'}[content]
    params.write_bytes(data)
    out = tmp_path / 'out.mcap'
    code, err = _run_cli(capsys, 'replay', SAMPLE, '-o', out, '--params', params)
    assert code == 1
    _one_line_error(err, str(params), {'bomb': 'refused', 'latin1': 'offset 44',
                                       'invalid': 'line '}[content])
    assert params.read_bytes() == data and not out.exists()
    assert list(tmp_path.iterdir()) == [params]


@pytest.mark.parametrize('content', ['bomb', 'latin1', 'huge'])
def test_hostile_metadata_yaml(tmp_path: Path, content: str,
                               capsys: pytest.CaptureFixture[str]) -> None:
    meta = _rosbag2_folder(tmp_path / 'bag')
    good = meta.read_bytes()
    if content == 'bomb':
        data = good + b'\n' + _bomb().encode()
    elif content == 'latin1':
        data = good.replace(b'rosbag2_bagfile_information:',
                            b'# Aufzeichnung f\xfcr den Test\nrosbag2_bagfile_information:', 1)
    else:   # 50 MB: took over a minute
        data = good + b'\n# padding\n' + (b'x' * 99 + b'\n') * 500_000
    meta.write_bytes(data)
    start = time.monotonic()
    with pytest.raises(BagError) as info:
        open_bag(tmp_path / 'bag')
    assert time.monotonic() - start < QUICK
    message = str(info.value)
    assert message.startswith(f'{meta} is not a rosbag2 metadata file: ')
    assert '\n' not in message and len(message) < 400
    assert {'bomb': 'refused', 'latin1': 'not UTF-8 text: byte 0xfc at offset',
            'huge': 'more than the maximum'}[content] in message
    out = tmp_path / 'out.mcap'
    code, err = _run_cli(capsys, 'replay', tmp_path / 'bag', '-o', out)
    assert code == 1
    _one_line_error(err, str(meta))
    assert meta.read_bytes() == data and not out.exists()


def _bag_with_stored_parameters(path: Path, text: str) -> None:
    with BagWriter(path) as w:
        w.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        w.add_topic(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED)
        w.add_metadata('satphase.parameters', {'yaml': text})
        for k in range(20):
            stamp = T0 + k * DT
            w.write(M.TOPIC_INERTIA, stamp, M.encode_inertia_stamped(
                stamp, 'body', 1.0, (0, 0, 0), (1, 0, 0, 2, 0, 2.5)))
            w.write(M.TOPIC_INTERNAL_MOMENTUM, stamp,
                    M.encode_vector3_stamped(stamp, 'body', (0, 0, 0.01)))


def test_stored_parameters_bomb(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'in.mcap'
    _bag_with_stored_parameters(bag, _bomb())
    data = bag.read_bytes()
    with pytest.raises(BagError, match=f'{bag}: stored parameters: refused'):
        bag_parameters(open_bag(bag))
    out = tmp_path / 'out.mcap'
    code, err = _run_cli(capsys, 'replay', bag, '-o', out)
    assert code == 1
    _one_line_error(err, f'{bag}: stored parameters: refused')
    code, err = _run_cli(capsys, 'info', bag)
    assert code == 1
    _one_line_error(err, 'stored parameters')
    assert bag.read_bytes() == data and not out.exists()
    # --no-bag-parameters is the way round it.
    code, err = _run_cli(capsys, 'replay', bag, '-o', out, '--no-bag-parameters')
    assert code == 0, err


def test_stored_parameters_yaml12_float(tmp_path: Path) -> None:
    bag = tmp_path / 'in.mcap'
    _bag_with_stored_parameters(bag, 'integration_tolerance: 1e-9\n')
    assert bag_parameters(open_bag(bag)) == {'integration_tolerance': 1e-9}


def test_bag_info_parser_is_bounded() -> None:
    assert parse_bag_info(_bomb()) is None
    assert parse_bag_info('rosbag2_bagfile_information: {version: 9}') == {'version': 9}
    assert parse_bag_info('rosbag2_bagfile_information: [1') is None


# ---------------------------------------------------------------- sqlite (.db3) rows
def _db3(tmp_path: Path, sql: str) -> Path:
    """A rosbag2 .db3 (written by rosbags, then its tables stripped of their constraints, as a
    hostile file may be) with ``sql`` applied."""
    folder = tmp_path / 'bag'
    _write_rosbags_telemetry(folder, sqlite=True)
    db3 = tmp_path / 'in.db3'
    shutil.move(next(folder.glob('*.db3')), db3)
    shutil.rmtree(folder)
    con = sqlite3.connect(db3)
    for table in ('messages', 'topics'):
        con.execute(f'CREATE TABLE stripped AS SELECT * FROM {table}')
        con.execute(f'DROP TABLE {table}')
        con.execute(f'ALTER TABLE stripped RENAME TO {table}')
    con.execute(sql)
    con.commit()
    con.close()
    return db3


# Row 3 is an inertia message, row 4 an internal momentum one (written alternately).
@pytest.mark.parametrize('sql,damage', [
    ("UPDATE messages SET data = 'abc' WHERE id = 3", 'messages row id 3: data is TEXT'),
    ('UPDATE messages SET data = NULL WHERE id = 3', 'messages row id 3: data is NULL'),
    ('UPDATE messages SET data = 1000000000 WHERE id = 3',
     'messages row id 3: data is INTEGER'),
    ('UPDATE messages SET timestamp = NULL WHERE id = 4',
     'messages row id 4: timestamp is NULL, not an INTEGER'),
    ("UPDATE messages SET timestamp = 'soon' WHERE id = 4",
     'messages row id 4: timestamp is TEXT, not an INTEGER'),
    ('UPDATE messages SET timestamp = 2.5 WHERE id = 4',
     'messages row id 4: timestamp is REAL, not an INTEGER'),
    ('UPDATE messages SET timestamp = -5 WHERE id = 4',
     'messages row id 4: timestamp -5 is negative'),
])
def test_bad_message_row_is_damage_and_skipped(tmp_path: Path, sql: str, damage: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    db3 = _db3(tmp_path, sql)
    data = db3.read_bytes()
    reader = open_bag(db3)
    messages = list(reader.messages())
    assert len(messages) == 39
    assert reader.damage == f'in.db3: {damage}; skipped' or damage in (reader.damage or '')
    assert all(isinstance(m.data, bytes) and m.log_time_ns >= T0 for m in messages)
    out = tmp_path / 'out.mcap'
    summary = tmp_path / 'summary.json'
    code, err = _run_cli(capsys, 'replay', db3, '-o', out, '--summary', summary)
    assert code == 0 and 'Traceback' not in err, err
    assert damage in summary.read_text()
    assert db3.read_bytes() == data


def test_oversized_message_row_is_never_loaded(tmp_path: Path) -> None:
    db3 = _db3(tmp_path, 'UPDATE messages SET data = zeroblob(5000) WHERE id = 3')
    reader = open_bag(db3, limits=ReadLimits(max_message_size=4096))
    assert len(list(reader.messages())) == 39
    assert reader.damage == 'in.db3: messages row id 3: data is 5000 bytes, more than 4096 ' \
        '(--max-message-size); skipped'
    assert len(list(open_bag(db3, limits=ReadLimits(max_message_size=5000)).messages())) == 40


def test_many_bad_rows_are_summarised(tmp_path: Path) -> None:
    db3 = _db3(tmp_path, 'UPDATE messages SET data = NULL WHERE id > 2')
    reader = open_bag(db3)
    assert len(list(reader.messages())) == 2
    list(reader.messages())   # a second pass reports nothing twice
    damage = reader.damage or ''
    assert damage.count('messages row id') == 10 and '28 more bad messages rows' in damage


@pytest.mark.parametrize('sql,damage', [
    ('UPDATE topics SET name = NULL WHERE id = 1', 'topics row id 1: name is NULL'),
    ("UPDATE topics SET id = 'one' WHERE id = 1", "topics row id 'one': id is TEXT"),
    ("UPDATE topics SET type = x'07' WHERE id = 1", 'topics row id 1: type is BLOB'),
])
def test_bad_topics_row_is_damage(tmp_path: Path, sql: str, damage: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    db3 = _db3(tmp_path, sql)
    data = db3.read_bytes()
    reader = open_bag(db3)
    assert M.TOPIC_INERTIA not in reader.topics
    messages = list(reader.messages())
    assert {m.topic for m in messages} == {M.TOPIC_INTERNAL_MOMENTUM} and len(messages) == 20
    assert damage in (reader.damage or '')
    assert '20 messages of topic id' in (reader.damage or '')
    out = tmp_path / 'out.mcap'
    code, err = _run_cli(capsys, 'replay', db3, '-o', out)
    assert code == 1   # the replay needs the inertia topic: a one-line error naming it
    _one_line_error(err, M.TOPIC_INERTIA, damage)
    assert db3.read_bytes() == data and not out.exists()
