"""satphase batch: bit identity with satphase replay, fleet tables, failures, up-to-date
checks, a real TCP Dask cluster, a worker killed mid-run, Ctrl-C, progress on a terminal.

Bags are short simulated ones (a few hundred samples, a few thousand where a replay must
last long enough to be caught mid-run), so the whole file runs in a couple of minutes.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import os
import pty
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from satphase import cli
from satphase.batch import (LOOP_FIELDS, STATUS_FAILED, STATUS_OK, STATUS_SKIPPED, discover_inputs,
                            plan_jobs, run_batch, run_sequential)
from satphase.core.report import LOOP_FIELD_UNITS
from satphase.core.types import REJECTION_REASONS, LoopEvent
from satphase.errors import UsageError
from satphase.io import messages as M
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.writer import BagWriter
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, 'PYTHONPATH': str(ROOT)}

#: 12 bags of different scenarios, rates and initial states: (name, scenario, duration s,
#: rate Hz, scenario overrides), each closing loops.
FLEET = [
    ('rigid', 'rigid', 80, 4, None),
    ('vibrational', 'vibrational', 80, 4, None),
    ('axisymmetric', 'axisymmetric_expansion', 120, 3, None),
    ('antenna1', 'antenna_axis1', 80, 4, None),
    ('antenna3', 'antenna_axis3', 80, 4, None),
    ('moving_mass', 'moving_mass', 30, 4, None),
    ('rotor', 'rotor', 80, 4, None),
    ('rigid_fast', 'rigid', 40, 8, {'initial_angular_velocity': [0.2, 0.4, 1.5]}),
    ('antenna3_slow', 'antenna_axis3', 150, 2, None),
    ('rotor_tilted', 'rotor', 80, 4, {'initial_attitude': [0.0, 0.6, 0.0, 0.8]}),
    ('vibrational_6hz', 'vibrational', 60, 6, None),
    ('antenna1_3hz', 'antenna_axis1', 100, 3, None),
]


def satphase(*args: object, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'satphase.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


def outputs_of(outdir: Path, name: str) -> list[Path]:
    return [outdir / f'{name}.mcap', outdir / f'{name}.summary.json']


def reference_outputs(bags: list[Path], outdir: Path) -> dict[Path, bytes]:
    """What `satphase replay BAG -o OUTDIR/NAME.mcap --summary OUTDIR/NAME.summary.json`
    writes for each bag alone (the CLI's own code path, in this process), then removed so
    that the batch writes the very same paths."""
    reference = {}
    for bag in bags:
        name = bag.name.removesuffix('.mcap')
        mcap, summary = outputs_of(outdir, name)
        with contextlib.redirect_stdout(io.StringIO()):
            status = cli.main(['replay', str(bag), '-o', str(mcap), '--summary', str(summary)])
        assert status == 0
        for path in (mcap, summary):
            reference[path] = path.read_bytes()
            path.unlink()
    return reference


def assert_identical(reference: dict[Path, bytes]) -> None:
    for path, data in reference.items():
        assert path.read_bytes() == data, f'{path} differs from satphase replay'


def no_partials(outdir: Path) -> list[str]:
    return [p.name for p in outdir.iterdir() if '.partial-' in p.name]


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline='') as stream:
        return list(csv.DictReader(stream))


@pytest.fixture(scope='module')
def fleet(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    base = tmp_path_factory.mktemp('fleet')
    bags = []
    for name, scenario, duration, rate, overrides in FLEET:
        path = base / f'{name}.mcap'
        simulate_bag(scenario, path, duration=duration, rate=rate, overrides=overrides)
        bags.append(path)
    return bags


@pytest.fixture(scope='module')
def long_bags(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Four bags of 6001 samples (copies of one: a replay long enough to be caught, with
    the compiled kernel too)."""
    base = tmp_path_factory.mktemp('long')
    first = base / 'long0.mcap'
    simulate_bag('rigid', first, duration=300, rate=20)
    bags = [first]
    for i in range(1, 4):
        bags.append(base / f'long{i}.mcap')
        shutil.copyfile(first, bags[-1])
    return bags


LOOP_FIELD_TYPES = {f.name: str(f.type) for f in dataclasses.fields(LoopEvent)}


def check_tables(outdir: Path, names: list[str]) -> None:
    """loops.csv holds exactly the summaries' loops (every field, in order); bags.csv one
    row per bag agreeing with its summary."""
    loops = read_csv(outdir / 'loops.csv')
    header = list(loops[0]) if loops else []
    assert header == ['bag'] + [f'{f} [{LOOP_FIELD_UNITS[f]}]' if LOOP_FIELD_UNITS[f] else f
                                for f in LOOP_FIELDS]
    assert 'theta_m [rad]' in header and 'momentum_norm [kg m^2/s]' in header
    expected = []
    for name in names:
        summary = json.loads((outdir / f'{name}.summary.json').read_text())
        for loop in summary['loops']:
            expected.append((name, [loop[f] for f in LOOP_FIELDS]))
    got = []
    for row in loops:
        values = list(row.values())[1:]
        parsed = []
        for field_name, cell, in zip(LOOP_FIELDS, values):
            kind = LOOP_FIELD_TYPES[field_name]   # the LoopEvent annotation
            if cell == '':
                parsed.append(None)
            elif kind.startswith('str'):
                parsed.append(cell)
            elif kind.startswith('int'):
                parsed.append(int(cell))
            else:
                parsed.append(float(cell))
        got.append((row['bag'], parsed))
    assert got == expected and len(got) > 2 * len(names)
    bags = [row for row in read_csv(outdir / 'bags.csv') if row['status'] != STATUS_FAILED]
    assert [row['bag'] for row in bags] == names
    assert 'wall_time [s]' in bags[0]
    for row in bags:
        summary = json.loads((outdir / f"{row['bag']}.summary.json").read_text())
        assert int(row['samples']) == summary['samples'] > 0
        assert int(row['loops']) == len(summary['loops'])
        assert int(row['rejected']) == summary['rejected']
        for reason in REJECTION_REASONS:
            assert int(row[f'rejected_{reason}']) == summary['rejections'].get(reason, 0)


# --------------------------------------------------------------------------- bit identity


@pytest.mark.slow
def test_batch_outputs_identical_to_single_replays(fleet: list[Path], tmp_path: Path) -> None:
    outdir = tmp_path / 'out'
    outdir.mkdir()
    reference = reference_outputs(fleet, outdir)
    r = satphase('batch', *fleet, '-o', outdir, '--workers', 2)
    assert r.returncode == 0, r.stderr
    assert '12 bags: 12 replayed, 0 up to date, 0 failed' in r.stdout
    assert r.stderr == ''                # no progress line when stderr is no terminal, no log
    assert_identical(reference)
    names = [name for name, *_ in FLEET]
    check_tables(outdir, names)
    assert {row['status'] for row in read_csv(outdir / 'bags.csv')} == {STATUS_OK}
    assert not no_partials(outdir)

    # A re-run finds everything up to date and touches no output.
    stamps = {p: p.stat().st_mtime_ns for p in reference}
    r = satphase('batch', fleet[0].parent, '-o', outdir)
    assert r.returncode == 0, r.stderr
    assert '12 bags: 0 replayed, 12 up to date, 0 failed' in r.stdout
    assert {p: p.stat().st_mtime_ns for p in reference} == stamps
    assert_identical(reference)
    check_tables(outdir, sorted(names))     # a directory's bags in name order
    assert {row['status'] for row in read_csv(outdir / 'bags.csv')} == {STATUS_SKIPPED}


# --------------------------------------------------------------------------- up to date


def _batch(inputs: list[Path], outdir: Path, parameters: dict | None = None,
           force: bool = False, limits: ReadLimits = DEFAULT_LIMITS):
    jobs = plan_jobs(discover_inputs([str(p) for p in inputs], str(outdir)), str(outdir),
                     parameters or {}, force=force, limits=limits)
    return run_batch(jobs, str(outdir), run_sequential)


def _statuses(outcome) -> dict[str, str]:
    return {r.name: r.status for r in outcome.records}


def test_rerun_skips_up_to_date_outputs_only(fleet: list[Path], tmp_path: Path) -> None:
    bags = fleet[:3]
    names = [b.name.removesuffix('.mcap') for b in bags]
    outdir = tmp_path / 'out'
    assert set(_statuses(_batch(bags, outdir)).values()) == {STATUS_OK}
    assert set(_statuses(_batch(bags, outdir)).values()) == {STATUS_SKIPPED}
    # Other parameters: every bag again; the same ones again: skipped.
    changed = {'integration_tolerance': 1e-9}
    assert set(_statuses(_batch(bags, outdir, changed)).values()) == {STATUS_OK}
    assert set(_statuses(_batch(bags, outdir, changed)).values()) == {STATUS_SKIPPED}
    summary = json.loads((outdir / f'{names[0]}.summary.json').read_text())
    assert summary['parameters']['integration_tolerance'] == 1e-9
    # An input newer than its outputs, and an output damaged after the fact: those two.
    later = time.time() + 5
    os.utime(bags[1], (later, later))
    mcap = outdir / f'{names[2]}.mcap'
    mcap.write_bytes(mcap.read_bytes()[:-10])
    assert _statuses(_batch(bags, outdir, changed)) == {
        names[0]: STATUS_SKIPPED, names[1]: STATUS_OK, names[2]: STATUS_OK}
    assert set(_statuses(_batch(bags, outdir, changed, force=True)).values()) == {STATUS_OK}


def test_read_limits_reach_every_bag_and_decide_up_to_date(fleet: list[Path],
                                                           tmp_path: Path) -> None:
    bags = []   # copies: another test moves a fleet bag's time into the future
    for bag in fleet[:2]:
        bags.append(tmp_path / bag.name)
        shutil.copyfile(bag, bags[-1])
    outdir = tmp_path / 'out'
    assert set(_statuses(_batch(bags, outdir)).values()) == {STATUS_OK}
    # A limit below the bags' chunks: every bag is replayed again (its outputs were made
    # under other limits) and reads as damaged, exactly as replay would with that limit.
    low = ReadLimits(max_chunk_size=1024)
    outcome = _batch(bags, outdir, limits=low)
    assert set(_statuses(outcome).values()) == {STATUS_OK}
    assert all('(--max-chunk-size)' in r.damage for r in outcome.records)
    single = replay_bag(bags[0], tmp_path / 'single.mcap', limits=low)
    assert single.damage == outcome.records[0].damage
    assert set(_statuses(_batch(bags, outdir, limits=low)).values()) == {STATUS_SKIPPED}
    assert set(_statuses(_batch(bags, outdir)).values()) == {STATUS_OK}


def test_outputs_no_batch_made_need_force(fleet: list[Path], tmp_path: Path) -> None:
    outdir = tmp_path / 'out'
    outdir.mkdir()
    mine = outdir / 'rigid.mcap'
    mine.write_bytes(b'a file of the user')
    outcome = _batch(fleet[:2], outdir)
    assert _statuses(outcome) == {'rigid': STATUS_FAILED, 'vibrational': STATUS_OK}
    assert '--force' in outcome.records[0].error
    assert mine.read_bytes() == b'a file of the user'
    assert _statuses(_batch(fleet[:2], outdir, force=True))['rigid'] == STATUS_OK


def test_inputs_names_and_usage_errors(fleet: list[Path], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    tree = tmp_path / 'tree'
    (tree / 'a').mkdir(parents=True)
    (tree / 'b').mkdir()
    shutil.copyfile(fleet[0], tree / 'a' / 'pass.mcap')
    shutil.copyfile(fleet[1], tree / 'b' / 'pass.mcap')
    shutil.copyfile(fleet[2], tree / 'a' / '.hidden.mcap')
    (tree / 'a' / 'notes.txt').write_text('not a bag')
    found = discover_inputs([str(tree / 'a'), str(tree / 'a' / 'pass.mcap')])
    assert found == [str(tree / 'a' / 'pass.mcap')]      # named twice, counted once
    with pytest.raises(UsageError, match='would both write'):
        plan_jobs(discover_inputs([str(tree)]), str(tmp_path / 'out'), {})
    outdir = tmp_path / 'out'
    outdir.mkdir()
    (tmp_path / 'empty').mkdir()
    for args in ([tree, '-o', outdir],                          # two bags named pass
                 [tmp_path / 'missing.mcap', '-o', outdir],
                 [tree / 'a' / 'notes.txt', '-o', outdir],
                 [tmp_path / 'empty', '-o', outdir],
                 [fleet[0], '-o', tree / 'a' / 'notes.txt'],      # OUTDIR not a directory
                 [fleet[0], '-o', outdir, '--workers', 0],
                 [fleet[0], '-o', outdir, '--scheduler', 'tcp://127.0.0.1:1', '--workers', 2],
                 [fleet[0]]):                                    # no -o: argparse
        try:
            status = cli.main(['batch', *map(str, args)])
        except SystemExit as exit_:          # argparse
            status = exit_.code
        err = capsys.readouterr().err
        assert status == 2, (args, err)
        assert 'error: ' in err.strip().splitlines()[-1]
        if 'usage:' not in err:
            assert len(err.strip().splitlines()) == 1, err
    assert not any(outdir.iterdir())


# --------------------------------------------------------------------------- failures


@pytest.mark.slow
def test_damaged_and_telemetry_less_bags_fail_alone(fleet: list[Path], tmp_path: Path) -> None:
    inputs = tmp_path / 'in'
    inputs.mkdir()
    for i in range(10):
        shutil.copyfile(fleet[i % 4], inputs / f'good{i:02d}.mcap')
    damaged = inputs / 'damaged.mcap'
    data = bytearray(fleet[0].read_bytes())
    data[:64] = bytes(64)                       # magic and header gone
    damaged.write_bytes(bytes(data))
    with BagWriter(inputs / 'no_telemetry.mcap') as writer:
        writer.add_topic(M.TOPIC_TRUTH_ATTITUDE, M.TYPE_QUATERNION_STAMPED)
        writer.write(M.TOPIC_TRUTH_ATTITUDE, 1,
                     M.encode_quaternion_stamped(1, 'inertial', (0.0, 0.0, 0.0, 1.0)))
    outdir = tmp_path / 'out'
    r = satphase('batch', inputs, '-o', outdir, '--workers', 2)
    assert r.returncode == 1, r.stderr
    assert '12 bags: 10 replayed, 0 up to date, 2 failed' in r.stdout
    rows = {row['bag']: row for row in read_csv(outdir / 'bags.csv')}
    assert len(rows) == 12
    assert [n for n, row in rows.items() if row['status'] == STATUS_OK] == \
        [f'good{i:02d}' for i in range(10)]
    assert rows['damaged']['status'] == rows['no_telemetry']['status'] == STATUS_FAILED
    assert 'damaged.mcap' in rows['damaged']['error']
    assert '/satphase/inertia' in rows['no_telemetry']['error']
    assert 'has no' in rows['no_telemetry']['error']
    for name in ('damaged', 'no_telemetry'):
        assert f'failed: {name} (' in r.stderr
        assert not any(p.exists() for p in outputs_of(outdir, name))
    check_tables(outdir, [f'good{i:02d}' for i in range(10)])
    assert not no_partials(outdir)


# --------------------------------------------------------------------------- clusters


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


class Cluster:
    """`dask scheduler` and two `dask worker` processes on localhost (no nanny: a worker
    is one process, whose pid is in the name of the temporary it writes). Shared by the
    tests of this module; the kill test, last, leaves one worker."""

    def __init__(self) -> None:
        port = _free_port()
        self.address = f'tcp://127.0.0.1:{port}'
        self.processes: list[subprocess.Popen] = []
        self.scheduler = self._start('scheduler', '--host', '127.0.0.1', '--port', str(port),
                                     '--no-dashboard')
        self.workers = [self._start('worker', self.address, '--nthreads', '1', '--no-nanny',
                                    '--no-dashboard', '--host', '127.0.0.1')
                        for _ in range(2)]
        from distributed import Client
        with Client(self.address, timeout=60) as client:
            client.wait_for_workers(2, timeout=90)

    def _start(self, *args: str) -> subprocess.Popen:
        process = subprocess.Popen([sys.executable, '-m', 'dask', *args], env=ENV,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.processes.append(process)
        return process

    def close(self) -> None:
        for process in reversed(self.processes):
            if process.poll() is None:
                process.terminate()
        for process in self.processes:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@pytest.fixture(scope='module')
def cluster():
    started = Cluster()
    try:
        yield started
    finally:
        started.close()


@pytest.mark.slow
def test_tcp_cluster_runs_the_batch(cluster: Cluster, fleet: list[Path],
                                    tmp_path: Path) -> None:
    outdir = tmp_path / 'out'
    outdir.mkdir()
    bags = fleet[:6]
    reference = reference_outputs(bags, outdir)
    r = satphase('batch', *bags, '-o', outdir, '--scheduler', cluster.address)
    assert r.returncode == 0, r.stderr
    assert '6 bags: 6 replayed' in r.stdout
    assert_identical(reference)
    check_tables(outdir, [b.name.removesuffix('.mcap') for b in bags])


def _wait_for_partial(outdir: Path, pids: set[int], timeout: float = 120) -> int:
    """The pid of the first of ``pids`` seen writing a temporary in ``outdir``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for path in outdir.glob('.*.mcap.partial-*'):
            pid = int(path.name.rsplit('-', 1)[1].split('.')[0])
            if pid in pids:
                return pid
        time.sleep(0.02)
    raise AssertionError('no worker started writing a bag')


@pytest.mark.slow
def test_killed_worker_bag_is_retried_elsewhere(cluster: Cluster, long_bags: list[Path],
                                                tmp_path: Path) -> None:
    outdir = tmp_path / 'out'
    outdir.mkdir()
    reference = reference_outputs(long_bags, outdir)
    batch = subprocess.Popen([sys.executable, '-m', 'satphase.cli', 'batch', *map(str, long_bags),
                              '-o', str(outdir), '--scheduler', cluster.address],
                             env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        victim = _wait_for_partial(outdir, {w.pid for w in cluster.workers})
        os.kill(victim, signal.SIGKILL)
        out, err = batch.communicate(timeout=300)
    finally:
        if batch.poll() is None:
            batch.kill()
    assert [w.poll() for w in cluster.workers if w.pid == victim] == [-signal.SIGKILL]
    assert batch.returncode == 0, err
    assert '4 bags: 4 replayed, 0 up to date, 0 failed' in out
    assert_identical(reference)
    assert not no_partials(outdir)
    check_tables(outdir, [b.name.removesuffix('.mcap') for b in long_bags])


# --------------------------------------------------------------------------- Ctrl-C, terminal


def _session_processes(sid: int) -> list[int]:
    pids = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f'/proc/{entry}/stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != 'Z':      # session id, not a zombie
            pids.append(int(entry))
    return pids


@pytest.mark.slow
def test_ctrl_c_stops_cleanly(long_bags: list[Path], tmp_path: Path) -> None:
    outdir = tmp_path / 'out'
    outdir.mkdir()
    # SIGINT as a terminal's shell leaves it: a CI job run in the background inherits it
    # ignored (and an ignored signal survives exec), which made the batch run to the end.
    batch = subprocess.Popen([sys.executable, '-m', 'satphase.cli', 'batch', *map(str, long_bags),
                              '-o', str(outdir), '--workers', '2'], env=ENV,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        # A bag being written (not the fleet tables, written last: a Ctrl-C then may come
        # after the batch has finished, as a CI run once showed).
        while not list(outdir.glob('.*.mcap.partial-*')) and time.monotonic() < deadline:
            time.sleep(0.02)
        os.killpg(batch.pid, signal.SIGINT)          # what a terminal's Ctrl-C sends
        _out, err = batch.communicate(timeout=60)
    finally:
        if batch.poll() is None:
            os.killpg(batch.pid, signal.SIGKILL)
    assert batch.returncode == 130, err
    assert err.strip() == 'interrupted', err     # no worker traceback, no log noise
    deadline = time.monotonic() + 20
    while _session_processes(batch.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _session_processes(batch.pid) == []
    assert not no_partials(outdir)
    # Whatever is under a final name is whole: the very bytes of a single replay.
    produced = {p: p.read_bytes() for p in outdir.iterdir()
                if p.name.endswith(('.mcap', '.summary.json'))}
    started = [bag for bag in long_bags
               if any(p.name.startswith(bag.name.removesuffix('.mcap') + '.') for p in produced)]
    for path in produced:
        path.unlink()
    reference = reference_outputs(started, outdir)
    assert {p: reference[p] for p in produced} == produced


@pytest.mark.slow
def test_progress_on_a_terminal(fleet: list[Path], tmp_path: Path) -> None:
    leader, follower = pty.openpty()
    try:
        run = subprocess.run([sys.executable, '-m', 'satphase.cli', 'batch', *map(str, fleet[:3]),
                              '-o', str(tmp_path / 'out'), '--workers', '1'], env=ENV,
                             stdout=subprocess.PIPE, stderr=follower, timeout=300)
        os.close(follower)
        follower = -1
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(leader)
        if follower >= 0:
            os.close(follower)
    assert run.returncode == 0
    screen = b''.join(chunks).decode()
    assert '0/3 bags' in screen and '3/3 bags' in screen and '0 failed' in screen
    assert 'samples/s' in screen


def test_replay_and_cli_do_not_import_dask() -> None:
    code = ('import sys, satphase.cli, satphase.replay, satphase.batch\n'
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed'}))")
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=ENV,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == '[]', r.stderr


def test_largest_bags_are_handed_out_first(tmp_path: Path) -> None:
    """The executor gets the bags largest first (rosbag2 folders by their files), and the
    tables keep the input order."""
    sizes = {'small': 1_000, 'large': 30_000, 'medium': 9_000}
    inputs = []
    for name, size in sizes.items():
        path = tmp_path / f'{name}.mcap'
        path.write_bytes(b'\0' * size)
        inputs.append(path)
    folder = tmp_path / 'folder_bag'
    folder.mkdir()
    (folder / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    (folder / 'folder_bag_0.mcap').write_bytes(b'\0' * 20_000)
    inputs.append(folder)
    outdir = tmp_path / 'out'
    jobs = plan_jobs(discover_inputs([str(p) for p in inputs], str(outdir)), str(outdir), {})
    handed: list[str] = []

    def executor(pending, on_record) -> None:
        handed.extend(job.name for job in pending)
        run_sequential(pending, on_record)     # each fails alone: not real bags

    outcome = run_batch(jobs, str(outdir), executor)
    assert handed == ['large', 'folder_bag', 'medium', 'small']
    assert [r.name for r in outcome.records] == [job.name for job in jobs]
    assert {r.status for r in outcome.records} == {STATUS_FAILED}
