"""Make the README's figure: the momentum-sphere figure of the default demo's report.

    .venv/bin/python tools/readme_figure.py [--out docs/report_demo_sphere.png] [--figure NAME]

Simulates the demo's default scenario with the demo's default duration and rate (read from
``satphase demo``'s own options, so they cannot drift apart), writes its report with
``satphase report`` in a temporary folder, and copies one figure (default
``momentum_sphere``) to ``--out``. The demo checks that its live outputs equal this replay
bit for bit, so the figure is the default demo's. Refuses a PNG of 200 kB or more (the
README's budget for committed images).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from satphase.core.scenarios import DEFAULT_SCENARIO
from satphase.html_report import write_report
from satphase.nodes.demo import add_arguments
from satphase.simulate import simulate_bag

ROOT = Path(__file__).resolve().parent.parent
#: Largest committed README image, bytes.
MAX_BYTES = 200 * 1024


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=ROOT / 'docs' / 'report_demo_sphere.png')
    parser.add_argument('--figure', default='momentum_sphere', help='figure name')
    args = parser.parse_args()
    demo_options = argparse.ArgumentParser()
    add_arguments(demo_options)
    demo = demo_options.parse_args([])
    scenario = demo.scenario or DEFAULT_SCENARIO
    with tempfile.TemporaryDirectory(prefix='satphase-readme-') as tmp:
        bag = Path(tmp) / 'demo.mcap'
        simulate_bag(scenario, bag, duration=demo.duration, rate=demo.rate)
        result = write_report(bag, Path(tmp) / 'report.html', png_dir=Path(tmp) / 'png')
        if args.figure not in result.figures:
            print(f'error: no figure {args.figure!r}; the report has {result.figures}',
                  file=sys.stderr)
            return 1
        png = Path(tmp) / 'png' / f'{args.figure}.png'
        size = png.stat().st_size
        if size >= MAX_BYTES:
            print(f'error: {png.name} is {size} bytes (budget {MAX_BYTES})', file=sys.stderr)
            return 1
        args.out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, args.out)
    print(f'{args.out}: {args.figure} of the {scenario} demo ({demo.duration:g} s at '
          f'{demo.rate:g} Hz, {result.loops} loops), {size} bytes')
    return 0


if __name__ == '__main__':
    sys.exit(main())
