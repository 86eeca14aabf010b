"""The command line of the tools that write a committed, generated file.

    python tools/TOOL.py           # (re)write the file
    python tools/TOOL.py --check   # exit 1 if the committed file is stale
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(relative_path: str, fresh: Callable[[], str], command: str, description: str) -> int:
    """Write ``fresh()`` to ``ROOT/relative_path``, or with ``--check`` only compare."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument('--check', action='store_true',
                        help='only check that the committed file is up to date')
    args = parser.parse_args()
    path = ROOT / relative_path
    text = fresh()
    if args.check:
        current = path.read_text(encoding='utf-8') if path.exists() else ''
        if current != text:
            print(f'{relative_path} is stale: run {command}', file=sys.stderr)
            return 1
        print(f'{relative_path} is up to date')
        return 0
    path.write_text(text, encoding='utf-8')
    print(f'wrote {relative_path} ({len(text)} bytes)')
    return 0
