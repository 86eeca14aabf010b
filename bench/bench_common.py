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
