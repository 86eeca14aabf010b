"""Progress of long work: the per-batch hook, and the bar on a terminal (a pseudo-terminal)."""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from satphase.core.kernel import active_kernel
from satphase.core.progress import PROGRESS_EVERY, Progress, batched_progress
from satphase.replay import replay_bag

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / 'bags' / 'antenna_axis3_60s.mcap'


# ----------------------------------------------------------------------------- the hook


def test_batched_progress_calls_once_per_batch():
    calls: list[Progress] = []
    items = list(range(10_000))
    seen = list(batched_progress(iter(items), calls.append, 'work', total=10_000, every=4096))
    assert seen == items
    assert [c.done for c in calls] == [0, 4096, 8192, 10_000]
    assert all(c.total == 10_000 and c.stage == 'work' and c.unit == 'msg' for c in calls)


def test_batched_progress_scales_and_ends_honestly():
    calls: list[Progress] = []
    # The bag said 9 messages but held 6 (damage): the last call says 6 of 6.
    list(batched_progress(range(6), calls.append, 'replay', total=9, unit='sample',
                          scale=1 / 3, every=4))
    assert [(c.done, c.total) for c in calls] == [(0, 3), (4 / 3, 3), (2, 3), (2, 2)]
    assert all(c.unit == 'sample' for c in calls)


def test_no_callback_is_no_wrapper():
    items = iter(range(5))
    assert batched_progress(items, None, 'x', total=5) is items


def test_replay_calls_the_hook_per_batch_not_per_message(tmp_path):
    calls: list[Progress] = []
    result = replay_bag(SAMPLE, tmp_path / 'out.mcap', progress=calls.append)
    messages = result.messages_read
    assert messages > PROGRESS_EVERY // 2
    assert len(calls) <= messages // PROGRESS_EVERY + 2
    assert calls[0].done == 0 and calls[-1].done == pytest.approx(calls[-1].total)
    # In samples: the sample bag holds one inertia message per sample.
    assert calls[-1].unit == 'sample' and calls[-1].total == pytest.approx(result.samples)


# ----------------------------------------------------------------------------- the bar


def _run_on_pty(argv: list[str], timeout: float = 240.0) -> tuple[int, str, str]:
    """Run ``argv`` with stderr on a pseudo-terminal; (exit code, stdout, terminal text)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave, cwd=ROOT,
                            env={**os.environ, 'PYTHONPATH': str(ROOT)})
    os.close(slave)
    seen = bytearray()
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:     # the child closed its end
                    break
                if not data:
                    break
                seen += data
            elif proc.poll() is not None:
                break
        out = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))[0]
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, out.decode(), seen.decode('utf-8', 'replace')


def _cli(*args: str) -> list[str]:
    return [sys.executable, '-m', 'satphase.cli', *args]


@pytest.mark.slow
def test_replay_shows_a_bar_on_a_terminal(tmp_path):
    code, out, terminal = _run_on_pty(_cli('replay', str(SAMPLE), '-o', str(tmp_path / 'o.mcap')))
    assert code == 0, terminal
    assert 'replay: 100%' in terminal and 'sample/s' in terminal
    assert '1.20k/1.20k' in terminal       # the sample bag's 1201 samples
    assert 'samples accepted: 1201' in out and f'kernel: {active_kernel()}' in out


@pytest.mark.slow
def test_quiet_and_no_terminal_show_no_bar(tmp_path):
    code, out, terminal = _run_on_pty(_cli('replay', str(SAMPLE), '-o', str(tmp_path / 'q.mcap'),
                                           '--quiet'))
    assert code == 0 and '%|' not in terminal and 'sample/s' not in terminal
    run = subprocess.run(_cli('replay', str(SAMPLE), '-o', str(tmp_path / 'p.mcap')),
                         capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert run.returncode == 0 and run.stderr == ''
    assert 'samples accepted: 1201' in run.stdout


@pytest.mark.slow
def test_simulate_recover_report_show_bars(tmp_path):
    bag = tmp_path / 'sim.mcap'
    code, _out, terminal = _run_on_pty(_cli('simulate', 'antenna_axis3', '-o', str(bag),
                                            '--duration', '10'))
    assert code == 0, terminal
    assert 'simulate write: 100%' in terminal    # (the truth is made as it is written)
    assert 'sample/s' in terminal
    code, _out, terminal = _run_on_pty(_cli('recover', str(bag), '-o', str(tmp_path / 'r.mcap')))
    assert code == 0, terminal
    assert 'recover: 100%' in terminal and 'msg/s' in terminal
    code, out, terminal = _run_on_pty(_cli('report', str(bag), '-o', str(tmp_path / 'r.html')))
    assert code == 0, terminal
    for stage in ('report replay: 100%', 'report read: 100%', 'report figures: 100%'):
        assert stage in terminal, terminal
    assert (tmp_path / 'r.html').exists() and 'figures' in out


def test_replay_summary_names_the_kernel(tmp_path):
    summary = tmp_path / 's.json'
    replay_bag(SAMPLE, tmp_path / 'o.mcap', summary_path=summary)
    assert json.loads(summary.read_text())['kernel'] == active_kernel()


@pytest.mark.slow
def test_no_matplotlib_or_tqdm_at_start_up():
    """The node and the commands import matplotlib and tqdm only when they draw."""
    code = ('import sys, satphase.cli, satphase.replay, satphase.html_report, '
            'satphase.run_data, satphase.progress\n'
            'try:\n    import satphase.nodes.attitude_predictor\nexcept ImportError:\n    pass\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('matplotlib', 'tqdm')))")
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120, env={**os.environ, 'PYTHONPATH': str(ROOT)})
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == '[]'
