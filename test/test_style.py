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


def test_imports_sorted():
    pytest.importorskip('isort')
    run = subprocess.run([sys.executable, '-m', 'isort', '--check-only', '--diff',
                          '--settings-path', 'setup.cfg', 'satphase', 'test', 'bench', 'tools'],
                         cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr


def _mypy(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'mypy', '--config-file', 'setup.cfg',
                           '--cache-dir', str(ROOT / '.mypy_cache'), *args],
                          cwd=ROOT, capture_output=True, text=True)


def test_mypy_strict_on_core_and_io():
    pytest.importorskip('mypy')
    run = _mypy('--strict', 'satphase/core', 'satphase/io', 'satphase/errors.py')
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr


def test_mypy_clean_on_the_rest():
    pytest.importorskip('mypy')
    run = _mypy('satphase', 'bench')
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr
