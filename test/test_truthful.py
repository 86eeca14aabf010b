"""Issue 19, the user's side: warnings reach the user (replay, summary, report, bags.csv),
misuse is refused in one line before any work (a folder of bags, -p names of other layers,
a batch typo), and the replay's output fits a terminal. Each bar fails on the code before
the change."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from satphase.batch import (BAGS_TABLE, LOOPS_TABLE, discover_inputs, failed_record, plan_jobs,
                            run_batch, run_sequential)
from satphase.core.pipeline import PipelineEvent
from satphase.core.report import WARNING_KINDS, utc_text
from satphase.io import messages as M
from satphase.io.metadata import parameters_metadata
from satphase.io.reader import open_bag
from satphase.io.writer import BagWriter
from satphase.replay import replay_bag
from satphase.run_data import load_run

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / 'bags' / 'antenna_axis3_60s.mcap'
T0 = 1_767_225_600 * 10**9
#: The anomaly of the issue: a boom stopping at 60 s while the telemetry says it goes on.
ANOMALY = ('antenna_axis3', '--duration', '200', '-p', 'measured_attitude_rate:=4',
           '-p', 'anomaly_stop_time:=60')
#: What that run warns (the replay's own count: 3 closure gaps over 1e-3 rad, 7 loop checks
#: over phase_residual_warn, 556 of 801 measured attitudes over attitude_residual_warn).
ANOMALY_WARNINGS = {'closure_gap': 3, 'formula_residual': 0, 'phase_residual': 7,
                    'attitude_residual': 556, 'events_misplaced': 0, 'damage': 0}


def satphase(*args: object, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'satphase.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd,
                          env={**os.environ, 'PYTHONPATH': str(ROOT)})


def one_line_error(r: subprocess.CompletedProcess, code: int, *words: str) -> str:
    assert r.returncode == code, (r.returncode, r.stderr)
    assert r.stderr.startswith('error: ') and r.stderr.count('\n') == 1, r.stderr
    assert 'Traceback' not in r.stderr
    for word in words:
        assert word in r.stderr, (word, r.stderr)
    return r.stderr


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob('*'))
            if p.is_file()}


@pytest.fixture(scope='module')
def anomaly(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The issue's anomaly bag (simulated) and its replay, ``boom.mcap`` and ``out.mcap``."""
    folder = tmp_path_factory.mktemp('anomaly')
    r = satphase('simulate', *ANOMALY, '-o', folder / 'boom.mcap')
    assert r.returncode == 0, r.stderr
    r = satphase('replay', folder / 'boom.mcap', '-o', folder / 'out.mcap',
                 '--summary', folder / 'summary.json')
    assert r.returncode == 0, r.stderr
    (folder / 'replay.txt').write_text(r.stdout)
    return folder


# ----------------------------------------------------------------------------- warnings


class _Report(HTMLParser):
    """The warnings box's items, the loop table's rows (class, cells' text and data-value)."""

    def __init__(self) -> None:
        super().__init__()
        self.box: dict[str, str] = {}
        self.box_class = ''
        self.rows: list[tuple[str, list[str], list[str | None]]] = []
        self.header: list[str] = []
        self._kind: str | None = None
        self._table = self._head = self._cell = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == 'div' and a.get('id') == 'warnings':
            self.box_class = a.get('class') or ''
        if tag == 'li' and a.get('data-kind'):
            self._kind = a['data-kind']
            self.box[self._kind] = ''
        if tag == 'table' and a.get('id') == 'loop-table':
            self._table = True
        if self._table and tag == 'thead':
            self._head = True
        if self._table and not self._head and tag == 'tr':
            self.rows.append((a.get('class') or '', [], []))
        if self._table and not self._head and tag == 'td':
            self._cell = True
            self.rows[-1][1].append('')
            self.rows[-1][2].append(a.get('data-value'))

    def handle_endtag(self, tag):
        if tag == 'li':
            self._kind = None
        if tag == 'table':
            self._table = False
        if tag == 'thead':
            self._head = False
        if tag == 'td':
            self._cell = False

    def handle_data(self, data):
        if self._kind is not None:
            self.box[self._kind] += data
        if self._head and data.strip():
            self.header.append(data.strip())
        if self._cell:
            self.rows[-1][1][-1] += data


def _report(path: Path) -> _Report:
    page = _Report()
    page.feed(path.read_text(encoding='utf-8'))
    return page


def _check_anomaly_report(path: Path) -> None:
    page = _report(path)
    column = {name.split(' [')[0]: k for k, name in enumerate(page.header)}
    assert len(page.rows) == 9
    for _class, text, _value in page.rows:       # the loop checks, in every row
        for name in ('theta_measured', 'phase_residual', 'phase_noise_gain'):
            assert text[column[name]] != 'n/a', (name, text)
    # The warnings box, by kind, with the loops concerned; those rows marked.
    assert 'none' not in page.box_class
    assert set(page.box) == {'closure_gap', 'phase_residual', 'attitude_residual'}
    assert page.box['phase_residual'].startswith('phase_residual: 7 ')
    assert 'loops 2, 3, 4, 5, 6, 7, 8' in page.box['phase_residual']
    assert page.box['closure_gap'].startswith('closure_gap: 3 ')
    assert page.box['attitude_residual'].startswith('attitude_residual: 556 ')
    warned = [text[column['index']] for cls, text, _v in page.rows if cls == 'warn']
    assert warned == [str(k) for k in range(1, 9)]
    for _cls, text, _v in page.rows[2:]:
        assert 'phase_residual' in text[column['warnings']]
    # Times as UTC, the raw ns kept.
    start = page.rows[0][2][column['start_ns']]
    assert page.rows[0][1][column['start_ns']] == utc_text(int(start))
    text = path.read_text()
    assert 'id="fig-phase_residual"' in text and 'id="fig-attitude_residual"' in text


@pytest.mark.slow
def test_anomaly_report_shows_the_checks_and_the_warnings(anomaly: Path) -> None:
    # From the replay's output bag (recorded outputs) and from the telemetry bag (replayed).
    for source in ('out.mcap', 'boom.mcap'):
        report = anomaly / f'{source}.html'
        r = satphase('report', anomaly / source, '-o', report)
        assert r.returncode == 0, r.stderr
        assert 'phase_residual' in r.stdout and 'attitude_residual' in r.stdout
        _check_anomaly_report(report)


def test_warnings_are_counted_in_the_summary_and_on_the_terminal(anomaly: Path) -> None:
    summary = json.loads((anomaly / 'summary.json').read_text())
    assert summary['warnings'] == ANOMALY_WARNINGS
    assert list(summary['warnings']) == list(WARNING_KINDS)
    assert summary['warn_thresholds'] == {'closure_gap_warn': 1e-3, 'phase_residual_warn': 1e-3,
                                          'attitude_residual_warn': 1e-3}
    # Every loop, with its check, in the summary.
    assert all(loop['phase_residual'] is not None for loop in summary['loops'])
    text = (anomaly / 'replay.txt').read_text()
    assert 'warnings: 566 (closure_gap: 3, phase_residual: 7, attitude_residual: 556)' in text
    assert re.search(r'WARN closure_gap: 3 .*; loops 1, 2, 3$', text, re.M)
    assert re.search(r'WARN phase_residual: 7 .*; loops 2, 3, 4, 5, 6, 7, 8$', text, re.M)


def _without_replay_record(src: Path, dst: Path) -> None:
    """``src`` copied without the ``satphase.replay`` metadata: a bag as a live node records
    it (the WARNs are not written down; the report recounts them)."""
    reader = open_bag(src)
    with BagWriter(dst) as writer:
        ids = {topic: writer.add_topic(topic, info.type_name, info.schema_data,
                                       schema_encoding=info.schema_encoding,
                                       message_encoding=info.message_encoding)
               for topic, info in reader.channels.items()}
        for name, record in reader.metadata.items():
            if name not in ('satphase.replay', 'rosbag2'):
                writer.add_metadata(name, record)
        for info, log_time, pub_time, seq, data in reader.raw_messages():
            writer.write_raw(ids[info.topic], log_time, pub_time, seq, data)


def test_report_recounts_the_warnings_of_a_recording(anomaly: Path, tmp_path: Path) -> None:
    recording = tmp_path / 'recording.mcap'
    _without_replay_record(anomaly / 'out.mcap', recording)
    run = load_run(recording)
    assert not run.replayed
    assert run.warnings == ANOMALY_WARNINGS
    assert run.checks == 9 and run.residual_angles.size == 801
    assert run.measurement_noise == 1e-5


@pytest.mark.slow
def test_a_run_without_warnings_says_so(tmp_path: Path) -> None:
    bag = tmp_path / 'spin.mcap'
    _fast_rigid_bag(bag, loops=5)       # a rigid body: its loops close exactly
    report = tmp_path / 'r.html'
    r = satphase('report', bag, '-o', report)
    assert r.returncode == 0, r.stderr
    page = _report(report)
    assert 'none' in page.box_class and not page.box
    assert len(page.rows) == 5 and all(cls != 'warn' for cls, _t, _v in page.rows)
    # The sample bag's second loop does not close within closure_gap_warn: it warns.
    r = satphase('report', SAMPLE, '-o', tmp_path / 's.html')
    assert r.returncode == 0, r.stderr
    page = _report(tmp_path / 's.html')
    assert page.box['closure_gap'].startswith('closure_gap: 1 ')
    assert [cls for cls, _t, _v in page.rows] == ['', 'warn']


def test_bags_csv_counts_the_warnings(anomaly: Path, tmp_path: Path) -> None:
    fleet = tmp_path / 'fleet'
    fleet.mkdir()
    shutil.copy(anomaly / 'boom.mcap', fleet / 'boom.mcap')
    _fast_rigid_bag(fleet / 'calm.mcap', loops=5)
    out = tmp_path / 'out'
    jobs = plan_jobs(discover_inputs([str(fleet)], str(out)), str(out), {})
    outcome = run_batch(jobs, str(out), run_sequential)
    assert not outcome.failed and outcome.tables_written
    with open(out / BAGS_TABLE, newline='') as stream:
        rows = {row['bag']: row for row in csv.DictReader(stream)}
    assert rows['boom']['warnings'] == '566'
    for kind, count in ANOMALY_WARNINGS.items():
        assert rows['boom'][f'warn_{kind}'] == str(count)
        assert rows['calm'][f'warn_{kind}'] == '0'
    # A re-run finds everything up to date: outputs, records and loops.csv as they were
    # (bags.csv says 'skipped').
    before = tree(out)
    again = run_batch(plan_jobs(discover_inputs([str(fleet)], str(out)), str(out), {}),
                      str(out), run_sequential)
    assert again.count('skipped') == 2
    after = tree(out)
    assert after.pop(BAGS_TABLE) != before.pop(BAGS_TABLE)
    assert after == before


# ----------------------------------------------------------------------------- misuse


@pytest.mark.slow
def test_a_folder_of_bags_is_refused(tmp_path: Path) -> None:
    fleet = tmp_path / 'fleet'
    fleet.mkdir()
    for name in ('a.mcap', 'b.mcap'):
        shutil.copy(SAMPLE, fleet / name)
    before = tree(tmp_path)
    for args in (('info', fleet), ('replay', fleet, '-o', tmp_path / 'o.mcap'),
                 ('report', fleet, '-o', tmp_path / 'r.html')):
        one_line_error(satphase(*args), 2, str(fleet), 'folder of 2 bags', 'satphase batch')
    assert tree(tmp_path) == before


def test_a_folder_of_one_bag_is_read_as_it_and_says_so(tmp_path: Path) -> None:
    folder = tmp_path / 'one'
    folder.mkdir()
    shutil.copy(SAMPLE, folder / 'run.mcap')
    # Unrelated files beside it are no bags.
    (folder / 'notes.txt').write_text('the boom stopped at 60 s\n')
    (folder / 'run.summary.json').write_text('{}\n')
    (folder / '.run.mcap.partial').write_bytes(b'half')
    r = satphase('info', folder)
    assert r.returncode == 0, r.stderr
    assert 'read as the one bag in it' in r.stderr and str(folder / 'run.mcap') in r.stderr
    assert 'messages: ' in r.stdout
    r = satphase('replay', folder, '-o', tmp_path / 'o.mcap')
    assert r.returncode == 0, r.stderr
    assert 'read as the one bag in it' in r.stderr


@pytest.mark.parametrize('name, layer', [('scenario', 'simulation'), ('rate', 'simulation'),
                                         ('qos_depth', 'node'), ('record_path', 'node'),
                                         ('use_sim_time', 'ros')])
def test_replay_refuses_names_of_other_layers(tmp_path: Path, name: str, layer: str) -> None:
    r = satphase('replay', SAMPLE, '-o', tmp_path / 'o.mcap', '-p', f'{name}:=x')
    one_line_error(r, 2, f'-p {name}:', f'{layer}-layer', 'estimator and pipeline')
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_misspelled_names_get_the_closest_one(tmp_path: Path) -> None:
    for command in (('replay', SAMPLE, '-o', tmp_path / 'o.mcap'),
                    ('report', SAMPLE, '-o', tmp_path / 'r.html'),
                    ('batch', SAMPLE, '-o', tmp_path / 'out')):
        r = satphase(*command, '-p', 'integration_tolerence:=1e-9')
        one_line_error(r, 2, 'integration_tolerence', 'did you mean integration_tolerance?')
    assert not list(tmp_path.iterdir())
    # A parameter file serves the node and the replay: node-layer names in it are taken.
    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n    qos_depth: 10\n    integrator: dopri5\n')
    r = satphase('replay', SAMPLE, '-o', tmp_path / 'o.mcap', '--params', params, '-q')
    assert r.returncode == 0, r.stderr
    r = satphase('replay', SAMPLE, '-o', tmp_path / 'o2.mcap', '--params', 'nope.yaml')
    one_line_error(r, 1, 'parameter file nope.yaml: no such file')


@pytest.mark.slow
def test_batch_typo_exits_2_and_loses_nothing(tmp_path: Path) -> None:
    fleet = tmp_path / 'fleet'
    fleet.mkdir()
    for name in ('a.mcap', 'b.mcap'):
        shutil.copy(SAMPLE, fleet / name)
    out = tmp_path / 'out'
    jobs = plan_jobs(discover_inputs([str(fleet)], str(out)), str(out), {})
    assert not run_batch(jobs, str(out), run_sequential).failed
    loops = (out / LOOPS_TABLE).read_bytes()
    assert loops.count(b'\n') > 2
    before = tree(out)
    r = satphase('batch', fleet, '-o', out, '--workers', '2', '-p',
                 'integration_tolerence:=1e-9')
    one_line_error(r, 2, 'did you mean integration_tolerance?')
    assert (out / LOOPS_TABLE).read_bytes() == loops
    assert tree(out) == before
    # A bad value, too, is refused once, before any bag.
    r = satphase('batch', fleet, '-o', out, '-p', 'integration_tolerance:=-1')
    one_line_error(r, 1, 'integration_tolerance')
    assert tree(out) == before
    # A run whose every bag fails keeps the tables and the bags' records as they were.
    changed = plan_jobs(discover_inputs([str(fleet)], str(out)), str(out),
                        {'integrator': 'dopri5'})

    def fail_all(pending, on_record):
        for job in pending:
            on_record(failed_record(job, 'the cluster went away'))

    outcome = run_batch(changed, str(out), fail_all)
    assert len(outcome.failed) == 2 and not outcome.tables_written
    assert tree(out) == before


# ----------------------------------------------------------------------------- terminal


def _fast_rigid_bag(path: Path, loops: int = 380, events: tuple = ()) -> None:
    """Telemetry of a rigid body spinning ten times faster than the ``rigid`` scenario
    (period 2.71 s), 54 samples a loop: ``loops`` loops in a few seconds of replay."""
    moments = (1.0, 2.0, 2.5)
    omega = [10 * 0.2 / moments[0], 0.0, 10 * 1.0 / moments[2]]
    rate = 20.0
    samples = int((loops + 0.5) * 2.7102 * rate)
    params = {'initial_angular_velocity': omega, 'use_internal_momentum': False}
    inertia = (moments[0], 0.0, 0.0, moments[1], 0.0, moments[2])
    with BagWriter(path) as writer:
        writer.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        writer.add_metadata('satphase.parameters', parameters_metadata(params))
        if events:
            writer.add_topic(M.TOPIC_EVENTS, M.TOPIC_TYPES[M.TOPIC_EVENTS])
            for event in events:
                writer.write(M.TOPIC_EVENTS, T0, M.encode_event(T0, event))
        for k in range(samples):
            stamp = T0 + round(k * 1e9 / rate)
            writer.write(M.TOPIC_INERTIA, stamp,
                         M.encode_inertia_stamped(stamp, 'body', 1.0, (0, 0, 0), inertia))


@pytest.mark.slow
def test_a_380_loop_replay_fits_a_terminal(tmp_path: Path) -> None:
    bag = tmp_path / 'spin.mcap'
    _fast_rigid_bag(bag)
    summary = tmp_path / 's.json'
    r = satphase('replay', bag, '-o', tmp_path / 'o.mcap', '--summary', summary)
    assert r.returncode == 0, r.stderr
    loops = json.loads(summary.read_text())['loops']
    assert len(loops) >= 380            # the summary has every loop
    lines = r.stdout.splitlines()
    assert len(lines) <= 60, r.stdout
    assert f'... {len(loops) - 10} loops left out (--loops' in r.stdout
    rows = [line for line in lines if re.match(r'\s+\d+\s+\d+\.\d{3} ', line)]
    assert [int(row.split()[0]) for row in rows] == [0, 1, 2, 3, 4] + list(
        range(len(loops) - 5, len(loops)))
    # --loops: every one.
    r = satphase('replay', bag, '-o', tmp_path / 'o2.mcap', '--loops')
    assert r.returncode == 0, r.stderr
    rows = [line for line in r.stdout.splitlines() if re.match(r'\s+\d+\s+\d+\.\d{3} ', line)]
    assert len(rows) == len(loops) and 'left out' not in r.stdout
    # -q: nothing but errors.
    r = satphase('replay', bag, '-o', tmp_path / 'o3.mcap', '-q')
    assert r.returncode == 0 and r.stdout == '' and r.stderr == ''


@pytest.mark.slow
def test_report_quiet_prints_nothing_but_errors(tmp_path) -> None:
    r = satphase('report', SAMPLE, '-o', tmp_path / 'r.html', '-q')
    assert r.returncode == 0 and r.stdout == '' and r.stderr == '', (r.stdout, r.stderr)
    assert (tmp_path / 'r.html').stat().st_size > 0
    r = satphase('report', SAMPLE, '-o', tmp_path / 'r.html', '-q')   # exists: an error
    assert r.returncode != 0 and r.stdout == '' and r.stderr.startswith('error: ')


# ----------------------------------------------------------------------------- help, times


@pytest.mark.slow
def test_every_subcommand_has_a_description() -> None:
    for command in ('simulate', 'replay', 'batch', 'recover', 'report', 'info'):
        r = satphase(command, '--help')
        assert r.returncode == 0, r.stderr
        # argparse prints the description between the usage and the options.
        between = r.stdout.split('\n\n')[1]
        assert not between.startswith(('positional', 'options')), (command, r.stdout)


def test_demo_help_shows_the_real_default() -> None:
    r = satphase('demo', '--help')
    if r.returncode != 0:
        pytest.skip(f'the ROS 2 nodes do not load here: {r.stderr.strip()}')
    assert 'DEFAULT_SCENARIO' not in r.stdout and 'satphase.core' not in r.stdout
    assert '(default antenna_axis3)' in ' '.join(r.stdout.split())


def test_info_times_are_utc_with_the_raw_ns() -> None:
    r = satphase('info', SAMPLE)
    assert r.returncode == 0, r.stderr
    line = next(line for line in r.stdout.splitlines() if line.startswith('time:'))
    assert line.startswith('time:     2026-01-01T00:00:00.000000000Z .. 2026-01-01T00:01:00')
    assert f'log times {T0} .. ' in line


@pytest.mark.slow
def test_damage_is_a_warning(tmp_path: Path) -> None:
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(SAMPLE.read_bytes()[:-3000])
    summary = tmp_path / 's.json'
    r = satphase('replay', cut, '-o', tmp_path / 'o.mcap', '--summary', summary)
    assert r.returncode == 0, r.stderr
    doc = json.loads(summary.read_text())
    assert doc['damage'] and doc['warnings']['damage'] == 1
    assert 'WARN damage: 1 damaged input' in r.stdout
    r = satphase('report', tmp_path / 'o.mcap', '-o', tmp_path / 'r.html')
    assert r.returncode == 0, r.stderr
    assert 'damage: 1' in r.stdout and 'data-kind="damage"' in (tmp_path / 'r.html').read_text()


def test_a_misplaced_event_is_a_warning(tmp_path: Path) -> None:
    """A reset recorded after a stamp the telemetry never reaches is applied at the end:
    not where the node made it, and the replay says so."""
    bag = tmp_path / 'events.mcap'
    _fast_rigid_bag(bag, loops=3, events=(PipelineEvent('reset', T0 + 10**15, None),))
    result = replay_bag(bag, tmp_path / 'o.mcap')
    assert result.events_misplaced == 1 and result.warnings['events_misplaced'] == 1
