"""``satphase demo`` end to end (short run): loop table, replay matches live bit for bit."""

from __future__ import annotations

import subprocess

import node_helpers as nh


def test_demo_short_run(tmp_path):
    bag = tmp_path / 'demo.mcap'
    argv = [str(nh.ROOT / '.venv' / 'bin' / 'satphase'), 'demo', '-o', str(bag),
            '--duration', '60', '--rate', '20', '--speed', '20',
            '--domain-id', str(nh.new_domain_id()), '--timeout', '90']
    if not (nh.ROOT / '.venv' / 'bin' / 'satphase').exists():
        argv = [nh.PYTHON, '-m', 'satphase.cli'] + argv[1:]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=150, cwd=tmp_path)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out
    assert 'theta_m' in out and 'integrated' in out          # the table header
    assert out.count('bit-for-bit identical') == 2          # recorder's bag and the node's own
    assert str(bag) in out and bag.exists()
    assert (tmp_path / 'demo_replay.mcap').exists()
    rows = [line for line in out.splitlines() if line.strip().endswith(('axis_3', 'axis_1'))]
    assert len(rows) >= 1
