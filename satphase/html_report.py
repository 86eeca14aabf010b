"""``satphase report``: one self-contained HTML file of a run (header, warnings box, figures,
loop table; the loops with a WARN highlighted in the table and marked on the figures).

The file references nothing outside itself: the figures are PNG ``data:`` URIs, the style
is inline, there is no script. ``png_dir`` also writes each figure to ``NAME.png`` there.
Every file is written under a temporary name and renamed when complete
(:class:`satphase.io.writer.AtomicFile`); an existing one is replaced only with
``overwrite``, and never when it is a file of the input bag.

Imports matplotlib (through :mod:`satphase.figures`) only inside :func:`write_report`.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from satphase.core.parameters import LAYERS, PREDICTOR_PARAMETERS, predictor_spec
from satphase.core.progress import Progress, ProgressCallback
from satphase.core.report import (WARN_ATTITUDE_RESIDUAL, WARN_CLOSURE_GAP, WARN_PHASE_RESIDUAL,
                                  WARNING_TEXT, loop_columns, utc_text)
from satphase.errors import SatphaseError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.reader import open_bag
from satphase.io.writer import AtomicFile, bag_input_paths, check_output_path, same_file
from satphase.run_data import RunData, load_run

if TYPE_CHECKING:
    from satphase.figures import ReportFigure

__all__ = ['ReportResult', 'render_html', 'write_report']

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1100px; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.8em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; white-space: nowrap; }
th { background: #f0f0f0; } td.text, th.text { text-align: left; }
table.header td { text-align: left; } figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #444; } .note { color: #666; font-size: 0.8em; }
div.loops { overflow-x: auto; }
div.warnings { border: 2px solid #c62828; background: #fdecea; padding: 0.5em 1em;
  margin: 1em 0; } div.warnings h2 { margin-top: 0.2em; color: #b71c1c; }
div.warnings.none { border-color: #2e7d32; background: #edf7ee; }
div.warnings.none h2 { color: #1b5e20; }
tr.warn td { background: #fdecea; } td.warn { color: #b71c1c; font-weight: bold; }
"""


@dataclass(frozen=True)
class ReportResult:
    """What :func:`write_report` wrote: the HTML file, the PNG files, the figure names."""

    output: str
    pngs: list[str]
    figures: list[str]
    loops: int
    replayed: bool
    #: The WARNs of the run by kind (:data:`satphase.core.report.WARNING_KINDS`).
    warnings: dict[str, int] = field(default_factory=dict)


#: Loop fields that are stamps (ns since the epoch): shown as UTC, raw in ``data-value``.
_STAMP_FIELDS = frozenset(('start_ns', 'end_ns', 'separatrix_crossing_ns'))


def _cell(value: object, stamp: bool = False) -> str:
    """A loop table cell: the value shown to 10 significant digits (a stamp as UTC ISO
    8601), exact in ``data-value``."""
    if stamp and isinstance(value, int):
        return f'<td data-value="{value}">{utc_text(value)}</td>'
    if value is None:
        return '<td class="text">n/a</td>'
    if isinstance(value, float):
        shown = f'{value:.10g}' if math.isfinite(value) else str(value)
        return f'<td data-value="{value!r}">{shown}</td>'
    if isinstance(value, int):
        return f'<td data-value="{value}">{value}</td>'
    return f'<td class="text">{html.escape(str(value))}</td>'


def _loop_table(run: RunData) -> str:
    """The loop table: a ``warnings`` column first (the loop's WARN kinds; the row marked
    ``warn``), then every loop field (stamps as UTC, ``[UTC]`` in the header)."""
    columns = loop_columns()
    head = '<th class="text">warnings</th>' + ''.join(
        f'<th class="text">{html.escape(name)}</th>' if not unit else
        f'<th>{html.escape(name)} [{"UTC" if name in _STAMP_FIELDS else html.escape(unit)}]'
        '</th>' for name, unit in columns)
    rows = []
    for loop in run.loops:
        kinds = run.loop_warnings(loop)
        cells = ''.join(_cell(getattr(loop, name), name in _STAMP_FIELDS)
                        for name, _unit in columns)
        mark = (f'<td class="text warn">{html.escape(", ".join(kinds))}</td>' if kinds else
                '<td class="text"></td>')
        rows.append(f'<tr class="warn" data-loop="{loop.index}">{mark}{cells}</tr>' if kinds
                    else f'<tr data-loop="{loop.index}">{mark}{cells}</tr>')
    body = '\n'.join(rows)
    return (f'<div class="loops"><table class="loops" id="loop-table"><thead><tr>{head}</tr>'
            f'</thead><tbody>\n{body}\n</tbody></table></div>')


def _header_rows(run: RunData) -> list[tuple[str, str]]:
    rows = [('bag', run.bag),
            ('outputs', 'replayed for this report (satphase replay, in a temporary bag)'
             if run.replayed else 'read from the bag (as recorded)')]
    span = run.span_ns
    if span is not None:
        rows.append(('time span', f'{utc_text(span[0])} .. {utc_text(span[1])} '
                                  f'({(span[1] - span[0]) * 1e-9:.3f} s)'))
    rows.append(('samples accepted', str(run.samples)))
    if run.rejections is None:
        reasons = 'by reason: not recorded in this bag (replay it with --replay to count them)'
    elif run.rejections:
        reasons = ', '.join(f'{k}: {v}' for k, v in sorted(run.rejections.items()))
    else:
        reasons = 'none'
    rows.append(('rejections', f'{sum((run.rejections or {}).values())} ({reasons}); '
                               f'{run.rejected_stamps.size} telemetry stamp(s) made no state'))
    if run.undecodable:
        rows.append(('undecodable messages', f'{run.undecodable} (skipped)'))
    rows.append(('loops', str(len(run.loops))))
    rows.append(('loop checks', f'{run.checks} of {len(run.loops)} loop(s) checked against '
                                '/satphase/measured_attitude' if run.checks else
                 'none (no measured attitude covers a loop)'))
    if run.residual_angles.size:
        rows.append(('attitude residuals',
                     f'{run.residual_angles.size}, largest {run.residual_angles.max():.3e} rad'))
    rows.append(('kernel', run.kernel))
    rows.append(('integrator', f"{run.integrator}: {predictor_spec('integrator').description}"))
    rows.append(('truth', '/satphase/truth/attitude present' if run.has_truth else 'none'))
    rows.append(('damage', run.damage or 'none'))
    return rows


def _warnings_box(run: RunData) -> str:
    """The warnings box: the WARN counts by kind with their thresholds and the loops
    concerned (or a box saying there is none)."""
    if not run.warned:
        return ('<div class="warnings none" id="warnings"><h2>Warnings: none</h2>'
                '<div>No WARN was raised (closure gap, formula check, phase residual, '
                'attitude residual, events, damage).</div></div>')
    items = []
    for kind, count in run.warnings.items():
        if not count:
            continue
        loops = [str(loop.index) for loop in run.loops if kind in run.loop_warnings(loop)]
        threshold = _WARN_THRESHOLD_OF.get(kind)
        text = f'{count} {WARNING_TEXT[kind]}'
        if threshold is not None:
            text += f' ({threshold} = {run.thresholds[threshold]:g} rad'
            if run.significance and kind != WARN_CLOSURE_GAP:
                text += f', and residual_warn_sigmas = {run.warn_sigmas:g} x its sigma'
            text += ')'
        if loops:
            text += '; loops ' + ', '.join(loops[:_BOX_LOOPS]) + (
                f', ... ({len(loops)} in all)' if len(loops) > _BOX_LOOPS else '')
        items.append(f'<li data-kind="{kind}"><b>{html.escape(kind)}</b>: '
                     f'{html.escape(text)}</li>')
    return (f'<div class="warnings" id="warnings"><h2>Warnings: {run.warned}</h2><ul>'
            + ''.join(items) + '</ul><div class="note">Loops concerned are highlighted in '
            'the loop table and marked on the figures.</div></div>')


#: Loops named per kind in the warnings box at most (all are marked in the table).
_BOX_LOOPS = 30
_WARN_THRESHOLD_OF = {WARN_CLOSURE_GAP: 'closure_gap_warn',
                      WARN_PHASE_RESIDUAL: 'phase_residual_warn',
                      WARN_ATTITUDE_RESIDUAL: 'attitude_residual_warn'}


def _parameter_table(parameters: Mapping[str, Any]) -> str:
    """The parameters used, by layer (estimator, pipeline, then what the replay does not
    use: the simulation's settings, the node's), each with its unit."""
    specs = {spec.name: spec for spec in PREDICTOR_PARAMETERS}
    order = {layer: k for k, layer in enumerate(LAYERS)}

    def key(name: str) -> tuple[int, str]:
        spec = specs.get(name)
        return (order[spec.layer] if spec is not None else len(order), name)

    rows = []
    for name in sorted(parameters, key=key):
        spec = specs.get(name)
        layer: str = spec.layer if spec is not None else 'unknown'
        if layer not in ('estimator', 'pipeline'):
            layer += ' (not used by the estimator)'
        rows.append(f'<tr><td class="text">{html.escape(name)}</td>'
                    f'<td class="text">{html.escape(repr(parameters[name]))}</td>'
                    f'<td class="text">{html.escape(spec.unit if spec else "")}</td>'
                    f'<td class="text">{html.escape(layer)}</td></tr>')
    return ('<table class="header" id="parameters"><thead><tr><th class="text">parameter</th>'
            '<th class="text">value</th><th class="text">unit</th><th class="text">layer</th>'
            '</tr></thead><tbody>' + ''.join(rows) + '</tbody></table>')


def render_html(run: RunData, figures: list[tuple[ReportFigure, bytes]]) -> str:
    """The report page for ``run`` with its figures' PNG bytes embedded."""
    header = ''.join(f'<tr><th class="text">{html.escape(k)}</th><td>{html.escape(v)}</td>'
                     f'</tr>' for k, v in _header_rows(run))
    parts = [
        '<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
        f'<title>satphase report: {html.escape(Path(run.bag).name)}</title>',
        f'<style>{_STYLE}</style></head><body>',
        f'<h1>satphase report: {html.escape(Path(run.bag).name)}</h1>',
        f'<table class="header" id="header">{header}</table>',
        _warnings_box(run),
        '<h2>Parameters used</h2>', _parameter_table(run.parameters),
        '<h2>Figures</h2>',
    ]
    for figure, png in figures:
        data = base64.b64encode(png).decode('ascii')
        notes = ''.join(f'<div class="note">{html.escape(n)}</div>' for n in figure.notes)
        parts.append(f'<figure id="fig-{figure.name}"><img alt="{html.escape(figure.title)}" '
                     f'src="data:image/png;base64,{data}"><figcaption><b>'
                     f'{html.escape(figure.title)}.</b> {html.escape(figure.caption)}'
                     f'{notes}</figcaption></figure>')
    parts += [f'<h2>Loops ({len(run.loops)})</h2>', _loop_table(run),
              '</body></html>', '']
    return '\n'.join(parts)


def _write_file(path: Path, data: bytes, overwrite: bool) -> AtomicFile:
    """``data`` in ``path``'s temporary (committed by the caller once all are written)."""
    target = AtomicFile(path, overwrite=overwrite, error=SatphaseError)
    try:
        target.stream.write(data)
    except OSError as err:
        target.discard()
        raise SatphaseError(f'cannot write {path}: {err.strerror or err}') from err
    return target


def write_report(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                 parameters: Mapping[str, Any] | None = None, *, replay: bool = False,
                 use_bag_parameters: bool = True,
                 png_dir: str | os.PathLike[str] | None = None, overwrite: bool = False,
                 progress: ProgressCallback | None = None,
                 limits: ReadLimits = DEFAULT_LIMITS) -> ReportResult:
    """Write the HTML report of ``in_path`` to ``out_path`` (and ``png_dir/NAME.png``).

    The run comes from :func:`satphase.run_data.load_run` (``parameters``, ``replay``,
    ``use_bag_parameters`` as there). ``progress``: stages ``'replay'`` (when replaying),
    ``'read'`` and ``'figures'``; ``limits``: of reading ``in_path``. Nothing is written
    unless everything is.
    """
    from satphase.figures import build_figures, figure_names

    src, dst = Path(in_path), Path(out_path)
    with open_bag(src, limits=limits) as reader:
        inputs = bag_input_paths(reader.path, reader.files)
    check_output_path(dst, inputs, what='report', error=SatphaseError)
    png_paths: list[Path] = []
    folder = None if png_dir is None else Path(png_dir)
    if folder is not None and folder.exists() and not folder.is_dir():
        raise SatphaseError(f'--png {folder} exists and is not a folder')
    run = load_run(src, parameters, replay=replay, use_bag_parameters=use_bag_parameters,
                   progress=progress, limits=limits)

    def figure_done(k: int, n: int) -> None:
        if progress is not None:
            progress(Progress('figures', k, n, 'fig'))

    figure_done(0, len(figure_names(run)))
    figures = build_figures(run, figure_done if progress is not None else None)
    rendered = [(figure, figure.png()) for figure in figures]
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        png_paths = [folder / f'{figure.name}.png' for figure in figures]
        for path in png_paths:
            check_output_path(path, inputs, what='figure', error=SatphaseError)
            if same_file(path, dst):
                raise SatphaseError(f'figure {path} is the report {dst}; not written')
    pending: list[AtomicFile] = []
    try:
        pending.append(_write_file(dst, render_html(run, rendered).encode('utf-8'), overwrite))
        for path, (_figure, png) in zip(png_paths, rendered):
            pending.append(_write_file(path, png, overwrite))
        for target in pending:
            target.commit()
    finally:
        for target in pending:
            if not target.done:
                target.discard()
    return ReportResult(str(dst), [str(p) for p in png_paths], [f.name for f in figures],
                        len(run.loops), run.replayed, dict(run.warnings))
