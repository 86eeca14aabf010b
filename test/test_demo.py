"""``satphase demo`` end to end (short run): loop table, replay matches live bit for bit."""

from __future__ import annotations

import subprocess
import threading
import time

import node_helpers as nh


def _run_timed(argv: list[str], cwd, timeout: float) -> tuple[int, list[tuple[float, str]]]:
    """Run ``argv``; (exit code, [(seconds after start the line was read, line), ...])."""
    start = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=cwd, bufsize=1)
    lines: list[tuple[float, str]] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append((time.monotonic() - start, line.rstrip('\n')))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    return code, lines


def test_demo_short_run(tmp_path):
    bag = tmp_path / 'demo.mcap'
    argv = [str(nh.ROOT / '.venv' / 'bin' / 'satphase'), 'demo', '-o', str(bag),
            '--duration', '60', '--rate', '20', '--speed', '20',
            '--domain-id', str(nh.new_domain_id()), '--timeout', '90']
    if not (nh.ROOT / '.venv' / 'bin' / 'satphase').exists():
        argv = [nh.PYTHON, '-m', 'satphase.cli'] + argv[1:]
    code, timed = _run_timed(argv, tmp_path, 150)
    out = '\n'.join(line for _t, line in timed)
    assert code == 0, out
    assert 'theta_m' in out and 'integrated' in out          # the table header
    assert out.count('bit-for-bit identical') == 2          # recorder's bag and the node's own
    assert str(bag) in out and bag.exists()
    assert (tmp_path / 'demo_replay.mcap').exists()
    rows = [(t, line) for t, line in timed if line.strip().endswith(('axis_3', 'axis_1'))]
    # 60 s at 20x: loops close ~26 s of scenario time (1.3 s of wall clock) apart.
    assert len(rows) >= 2
    # Each loop is printed as it closes, while the run goes on, not all with the summary:
    # the rows arrive that far apart (printed together, they would come within ms).
    assert rows[-1][0] - rows[0][0] > 0.5, rows
    live = [t for t, line in timed if line.startswith('live:')]
    assert live and all(t <= live[0] for t, _line in rows)
