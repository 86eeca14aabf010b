"""Style gate: flake8 with the ROS 2 line length (ament_flake8 uses 99)."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_flake8_clean():
    pytest.importorskip('flake8')
    run = subprocess.run([sys.executable, '-m', 'flake8', '--max-line-length', '99',
                          'satphase', 'test', 'bench', 'tools'],
                         cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
