"""The style and type gates, one list for ``make lint`` and test/test_style.py.

``python tools/lint.py`` runs every check (or the ones named) from the repository root and
exits 1 if any fails; each check is flake8 with the ROS 2 line length (ament_flake8 uses 99),
isort against setup.cfg, or mypy (strict on core and io, default on the rest).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREES = ('satphase', 'test', 'bench', 'tools')
_MYPY = ('-m', 'mypy', '--config-file', 'setup.cfg', '--cache-dir', str(ROOT / '.mypy_cache'))

#: name -> (the module it needs, its arguments after the interpreter).
CHECKS: dict[str, tuple[str, tuple[str, ...]]] = {
    'flake8': ('flake8', ('-m', 'flake8', '--max-line-length', '99', *TREES)),
    'isort': ('isort', ('-m', 'isort', '--check-only', '--diff', '--settings-path', 'setup.cfg',
                        *TREES)),
    'mypy-strict': ('mypy', (*_MYPY, '--strict', 'satphase/core', 'satphase/io',
                             'satphase/errors.py')),
    'mypy': ('mypy', (*_MYPY, 'satphase', 'bench')),
}


def run(name: str) -> subprocess.CompletedProcess[str]:
    """Run one check from the repository root, its output captured."""
    return subprocess.run([sys.executable, *CHECKS[name][1]], cwd=ROOT, capture_output=True,
                          text=True)


def main(argv: list[str]) -> int:
    names = argv or list(CHECKS)
    unknown = [name for name in names if name not in CHECKS]
    if unknown:
        print(f"error: no check {', '.join(unknown)} (checks: {', '.join(CHECKS)})",
              file=sys.stderr)
        return 2
    failed = []
    for name in names:
        result = run(name)
        status = 'ok' if result.returncode == 0 else 'FAILED'
        print(f'{name}: {status}', flush=True)
        if result.returncode != 0:
            failed.append(name)
            sys.stdout.write(result.stdout + result.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
