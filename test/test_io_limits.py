"""The read limits: each has a documented default and a command-line option that raises it
(``info``, ``replay`` and ``recover``); a limit met is damage or a one-line refusal."""

from __future__ import annotations

from pathlib import Path

import pytest

from satphase.cli import main
from satphase.io.limits import (DEFAULT_LIMITS, LIMIT_OPTIONS, MAX_CHUNK_SIZE, MAX_RECORD_LENGTH,
                                REORDER_WINDOW, SQLITE_MAX_MESSAGE_BYTES, ReadLimits, parse_size)
from satphase.io.yaml_text import YAML_MAX_ALIASES, YAML_MAX_BYTES
from satphase.simulate import simulate_bag


@pytest.fixture(scope='module')
def telemetry(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('limits') / 'sim.mcap'
    simulate_bag('rotor', path, duration=10.0, rate=10.0)
    return path


def test_every_limit_has_an_option_and_its_documented_default() -> None:
    assert set(LIMIT_OPTIONS) == set(ReadLimits.__dataclass_fields__)
    assert DEFAULT_LIMITS == ReadLimits(MAX_CHUNK_SIZE, MAX_RECORD_LENGTH, REORDER_WINDOW,
                                        SQLITE_MAX_MESSAGE_BYTES, YAML_MAX_BYTES,
                                        YAML_MAX_ALIASES)


@pytest.mark.parametrize('text,value', [('4096', 4096), ('4K', 4096), ('3m', 3 * 2**20),
                                        ('1G', 2**30), ('2MiB', 2 * 2**20), (' 7 ', 7)])
def test_sizes_take_binary_suffixes(text: str, value: int) -> None:
    assert parse_size(text) == value


@pytest.mark.parametrize('text', ['', '1.5M', '-1', '1T', 'M'])
def test_a_bad_size_is_a_usage_error(text: str, telemetry: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(['info', str(telemetry), '--max-chunk-size', text])
    assert info.value.code == 2
    assert 'not a size' in capsys.readouterr().err


def test_a_limit_below_one_is_a_one_line_error(telemetry: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['info', str(telemetry), '--reorder-window', '0']) == 1
    err = capsys.readouterr().err
    assert err == 'error: reorder_window must be a positive integer, not 0\n'


def test_chunk_size_option_lowers_and_raises_the_limit(telemetry: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    assert main(['info', str(telemetry), '--max-chunk-size', '1K']) == 0
    out = capsys.readouterr().out
    assert 'above the limit of 1024 (--max-chunk-size); skipped' in out
    assert main(['info', str(telemetry), '--max-chunk-size', '64M']) == 0
    assert 'damage:   none' in capsys.readouterr().out


def test_record_length_option_reaches_the_reader(telemetry: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'out.mcap'
    assert main(['recover', str(telemetry), '-o', str(out), '--max-record-length', '512']) == 0
    printed = capsys.readouterr().out
    assert '(--max-record-length)' in printed and 'damage: none found' not in printed
    assert main(['recover', str(telemetry), '-o', str(out), '--overwrite']) == 0
    assert 'damage: none found' in capsys.readouterr().out


def _params(tmp_path: Path, body: str) -> Path:
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n' + body)
    return path


def test_yaml_size_option_bounds_the_parameter_file(telemetry: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    params = _params(tmp_path, '    inertial_frame_id: ' + 'b' * 200 + '\n')
    out = tmp_path / 'out.mcap'
    args = ['replay', str(telemetry), '-o', str(out), '--params', str(params)]
    assert main(args + ['--max-yaml-size', '100']) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'more than the maximum 100 (--max-yaml-size)' in err
    assert not out.exists()
    assert main(args + ['--max-yaml-size', '1K']) == 0


def test_yaml_aliases_option(telemetry: Path, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    params = _params(tmp_path, '    initial_attitude: &q [0.0, 0.0, 0.0, 1.0]\n'
                               '    x: {a: *q, b: *q}\n')
    out = tmp_path / 'out.mcap'
    args = ['replay', str(telemetry), '-o', str(out), '--params', str(params)]
    assert main(args + ['--max-yaml-aliases', '1']) == 1
    assert 'more than 1 aliases (--max-yaml-aliases)' in capsys.readouterr().err
    assert not out.exists()
    # With the aliases allowed, the file is read: the unknown 'x' is then what is refused.
    assert main(args + ['--max-yaml-aliases', '2']) == 1
    err = capsys.readouterr().err
    assert 'more than' not in err and "parameter 'x.a': unknown parameter" in err
