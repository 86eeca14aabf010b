"""What the benchmarks share: the machine's description and where results are written."""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / 'results'


def machine() -> str:
    """The machine and Python a figure was measured on."""
    return (f'{platform.machine()} {platform.processor() or ""} '
            f'python {platform.python_version()}').strip()


def save_result(name: str, result: dict[str, Any]) -> Path:
    """Write ``result`` (with the machine) to ``bench/results/NAME.json``; its path."""
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f'{name}.json'
    path.write_text(json.dumps({**result, 'machine': machine()}, indent=2) + '\n')
    return path


def bytecode_note(package: Path | None = None) -> str:
    """Whether the modules of ``package`` (default: this tree's satphase) have current
    bytecode, as a line: with PYTHONDONTWRITEBYTECODE set (or a read-only tree) an editable
    install never gets any, and then every process compiles every module it imports (about
    0.2 s of a replay's start-up); ``make setup`` compiles them, as pip does for an
    install."""
    import importlib.util
    import os
    import struct

    root = package or Path(__file__).resolve().parent.parent / 'satphase'
    sources = sorted(root.rglob('*.py'))
    current = 0
    for source in sources:
        try:
            with open(importlib.util.cache_from_source(str(source)), 'rb') as f:
                head = f.read(16)
        except OSError:
            continue
        stat = source.stat()
        expected = (0, int(stat.st_mtime) & 0xFFFFFFFF, stat.st_size & 0xFFFFFFFF)
        if len(head) == 16 and head[:4] == importlib.util.MAGIC_NUMBER and \
                struct.unpack('<4xIII', head) == expected:
            current += 1
    flag = ' (PYTHONDONTWRITEBYTECODE set)' if os.environ.get('PYTHONDONTWRITEBYTECODE') else ''
    return f'bytecode: {current} of {len(sources)} modules of {root} current{flag}'
