"""Style gate: flake8 (ROS 2 line length), isort and mypy, as ``make lint`` runs them.

The commands live in tools/lint.py, which both this file and ``make lint`` use.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location('satphase_lint', ROOT / 'tools' / 'lint.py')
assert _SPEC is not None and _SPEC.loader is not None
lint = importlib.util.module_from_spec(_SPEC)
sys.modules['satphase_lint'] = lint
_SPEC.loader.exec_module(lint)


def _check(name: str, keep: int | None = None) -> None:
    """Run one check of tools/lint.py; on failure, show the last ``keep`` characters."""
    pytest.importorskip(lint.CHECKS[name][0])
    run = lint.run(name)
    assert run.returncode == 0, (run.stdout[-keep:] if keep else run.stdout) + run.stderr


def test_flake8_clean():
    _check('flake8')


def test_imports_sorted():
    _check('isort', 4000)


def test_mypy_strict_on_core_and_io():
    _check('mypy-strict', 6000)


def test_mypy_clean_on_the_rest():
    _check('mypy', 6000)
