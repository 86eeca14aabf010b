"""The report's figures, drawn with matplotlib's Agg canvas (no display, no pyplot).

Each figure is a :class:`ReportFigure`: a name (its id in the HTML, its PNG file name), a
title, a caption, the matplotlib ``Figure`` and notes on what was thinned out. Long runs
stay readable and fast: a time series of more than :data:`MAX_LINE_POINTS` points is drawn
as the min/max of consecutive bins (exact at the screen's resolution: every extreme is
kept), the sphere shows at most :data:`MAX_SPHERE_POINTS` states, and the figure says so.

This module imports matplotlib, so it is imported only by the report (``satphase report``):
neither the node nor the other commands pay for matplotlib at start-up.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from numpy.typing import NDArray

from satphase.core.report import phase_residual_warns
from satphase.run_data import RunData

__all__ = ['FIGURE_DPI', 'MAX_LINE_POINTS', 'MAX_SPHERE_POINTS', 'ReportFigure', 'build_figures',
           'attitude_error_band', 'attitude_errors', 'figure_names', 'minmax_decimate',
           'principal_moments']

#: Resolution of the PNG figures, dots per inch (10 x 4.5 in -> 1000 x 450 px).
FIGURE_DPI = 100
#: Points per plotted time series beyond which it is drawn as bin min/max pairs (two per
#: pixel column of a 1000 px wide figure: exact at the resolution of the PNG).
MAX_LINE_POINTS = 2000
#: States shown on the momentum sphere at most (every k-th beyond it).
MAX_SPHERE_POINTS = 6000
#: A loop table legend lists loops one by one up to this many; beyond, a colour bar.
MAX_LEGEND_LOOPS = 10
#: Where a log axis draws values of zero when no value is positive (noted on the figure).
LOG_FLOOR = 1e-18
_WIDTH, _HEIGHT = 10.0, 4.5
_REJECTED_COLOUR = 'tab:red'
_TIME_LABEL = 'time [s since the first sample]'
_LOOP_TIME_LABEL = 'loop end time [s since the first sample]'


@dataclass
class ReportFigure:
    """One figure of the report; ``notes``: what was decimated or left out, in words."""

    name: str
    title: str
    caption: str
    figure: Figure
    notes: list[str] = field(default_factory=list)

    def png(self) -> bytes:
        """The figure as PNG bytes."""
        buffer = io.BytesIO()
        FigureCanvasAgg(self.figure).print_png(buffer)
        return buffer.getvalue()


def _new_figure(rows: int = 1, cols: int = 1, height: float = _HEIGHT, **kwargs: Any
                ) -> tuple[Figure, Any]:
    figure = Figure(figsize=(_WIDTH, height), dpi=FIGURE_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, cols, squeeze=False, **kwargs)
    return figure, axes


def minmax_decimate(x: NDArray[np.float64], y: NDArray[np.float64],
                    max_points: int = MAX_LINE_POINTS
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """(x, y, bin size): ``y`` unchanged (bin 1) when short, else per bin of consecutive
    samples its min and its max (in their order), at the bin's own x values, so the line
    drawn has every extreme of the original."""
    n = int(y.size)
    if n <= max_points:
        return x, y, 1
    size = math.ceil(n / (max_points // 2))
    bins = math.ceil(n / size)
    pad = bins * size - n
    ys = np.concatenate([y, np.full(pad, np.nan)]).reshape(bins, size)
    xs = np.concatenate([x, np.full(pad, np.nan)]).reshape(bins, size)
    low = np.nanargmin(ys, axis=1)
    high = np.nanargmax(ys, axis=1)
    first = np.minimum(low, high)
    second = np.maximum(low, high)
    rows = np.arange(bins)
    out_x = np.column_stack([xs[rows, first], xs[rows, second]]).ravel()
    out_y = np.column_stack([ys[rows, first], ys[rows, second]]).ravel()
    return out_x, out_y, size


def principal_moments(inertia6: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) principal moments I1 <= I2 <= I3 of (N, 6) inertia entries."""
    matrices = _matrices(inertia6)
    moments: NDArray[np.float64] = np.linalg.eigvalsh(matrices)
    return moments


def _matrices(inertia6: NDArray[np.float64]) -> NDArray[np.float64]:
    ixx, ixy, ixz, iyy, iyz, izz = (inertia6[:, k] for k in range(6))
    return np.stack([np.stack([ixx, ixy, ixz], -1), np.stack([ixy, iyy, iyz], -1),
                     np.stack([ixz, iyz, izz], -1)], -2)


def _times(run: RunData, stamps: NDArray[np.int64]) -> NDArray[np.float64]:
    """Seconds since the first telemetry stamp."""
    span = run.span_ns
    origin = span[0] if span is not None else (int(stamps[0]) if stamps.size else 0)
    result: NDArray[np.float64] = (stamps - origin).astype(float) * 1e-9
    return result


def _plot_series(ax: Any, x: NDArray[np.float64], y: NDArray[np.float64], notes: list[str],
                 what: str, **kwargs: Any) -> Line2D:
    xs, ys, size = minmax_decimate(x, y)
    if size > 1:
        notes.append(f'{what}: {y.size} samples drawn as min/max of bins of {size} '
                     f'({xs.size} points)')
    line: Line2D = ax.plot(xs, ys, **kwargs)[0]
    return line


def _mark_rejected(ax: Any, run: RunData, label: bool = True) -> None:
    """Rejected samples as red ticks along the bottom of a time axis."""
    if not run.rejected_stamps.size:
        return
    t = _times(run, run.rejected_stamps)
    if t.size > MAX_LINE_POINTS:   # one tick per pixel column is all the eye can see
        t = np.unique(np.round(t / (t.max() - t.min() + 1e-30) * MAX_LINE_POINTS)) \
            * (t.max() - t.min()) / MAX_LINE_POINTS + t.min()
    ax.plot(t, np.zeros_like(t), linestyle='none', marker='|', markersize=12,
            color=_REJECTED_COLOUR, transform=ax.get_xaxis_transform(), clip_on=False,
            label=f'rejected sample ({run.rejected_stamps.size})' if label else None,
            gid='rejected')


def _decorate(ax: Any, xlabel: str | None, ylabel: str, title: str | None, *,
              legend_size: int = 8, title_size: int | None = None) -> None:
    """Axis labels (with units), title, grid, and a legend of whatever is labelled."""
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title, fontsize=title_size)
    ax.grid(alpha=0.3, which='both')
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc='best', fontsize=legend_size)


def _note(figure: Figure, notes: Sequence[str]) -> None:
    if notes:
        figure.supxlabel('; '.join(notes), fontsize=7, color='0.35')


def _loop_times(run: RunData) -> NDArray[np.float64]:
    return _times(run, np.array([loop.end_ns for loop in run.loops], dtype=np.int64))


_WARN_COLOUR = 'tab:red'


def _mark_warned(ax: Any, run: RunData) -> None:
    """The loops with a WARN as red triangles along the top of a time axis (seconds since
    the first sample), at each loop's end, where its marker is on the per-loop figures."""
    ends = [loop.end_ns for loop in run.loops if run.loop_warnings(loop)]
    if not ends:
        return
    t = _times(run, np.array(ends, dtype=np.int64))
    ax.plot(t, np.ones_like(t), linestyle='none', marker='v', markersize=9,
            color=_WARN_COLOUR, transform=ax.get_xaxis_transform(), clip_on=False,
            label=f'loop with a WARN ({len(ends)})', gid='warned_loops')


# ----------------------------------------------------------------------------- figures


def _phases(run: RunData) -> ReportFigure:
    figure, axes = _new_figure()
    ax = axes[0, 0]
    t = _loop_times(run)
    series = (('theta_m', 'o', 7, 'tab:blue'), ('theta_geometric', 's', 4, 'tab:green'),
              ('theta_dynamic', '^', 4, 'tab:orange'), ('theta_integrated', 'x', 6, 'k'))
    for name, marker, size, colour in series:
        values = np.array([getattr(loop, name) for loop in run.loops], dtype=float)
        ax.plot(t, values, linestyle='none', marker=marker, markersize=size, color=colour,
                markerfacecolor='none' if marker == 'o' else colour, label=name, gid=name)
    sigma = _theta_m_sigmas(run)
    if np.isfinite(sigma).any():
        known = np.isfinite(sigma)
        theta = np.array([loop.theta_m for loop in run.loops], dtype=float)
        ax.errorbar(t[known], theta[known], yerr=3.0 * sigma[known], fmt='none',
                    ecolor='tab:blue', elinewidth=1.5, capsize=6, capthick=1.5,
                    label=f'theta_m +- 3 theta_m_sigma (largest 3 sigma '
                    f'{3.0 * float(np.nanmax(sigma)):.2g} rad)', gid='theta_m_sigma')
    _mark_rejected(ax, run)
    _mark_warned(ax, run)
    _decorate(ax, _LOOP_TIME_LABEL, 'phase [rad], wrapped to (-pi, pi]',
              f'Montgomery phase per loop ({len(run.loops)} loops): theta_m = geometric '
              '+ dynamic, vs theta_integrated')
    return ReportFigure('phases', 'Phase per loop',
                        'theta_m, its geometric and dynamic parts and theta_integrated, one '
                        'marker each per loop, at the loop end.', figure)


def _theta_m_sigmas(run: RunData) -> NDArray[np.float64]:
    """Per loop its theta_m_sigma (rad; nan where none: no noise stated, an open arc)."""
    return np.array([np.nan if loop.theta_m_sigma is None else loop.theta_m_sigma
                     for loop in run.loops], dtype=float)


def _positive(values: NDArray[np.float64], notes: list[str], what: str
              ) -> NDArray[np.float64]:
    """|values| for a log axis, zeros raised to half the smallest positive one (else
    :data:`LOG_FLOOR`), with a note."""
    out = np.abs(values)
    positive = out[out > 0]
    floor = float(positive.min()) / 2 if positive.size else LOG_FLOOR
    zeros = int(np.count_nonzero(out < floor))
    if zeros:
        notes.append(f'{what}: {zeros} value(s) of 0 drawn at {floor:.3g}')
    result: NDArray[np.float64] = np.maximum(out, floor)
    return result


def _residuals(run: RunData) -> ReportFigure:
    figure, axes = _new_figure()
    ax = axes[0, 0]
    notes: list[str] = []
    t = _loop_times(run)
    residual = np.array([loop.formula_residual for loop in run.loops], dtype=float)
    gap = np.array([loop.closure_gap for loop in run.loops], dtype=float)
    ax.semilogy(t, _positive(residual, notes, 'formula residual'), linestyle='none',
                marker='o', markersize=5, label='|formula_residual| [rad]',
                gid='formula_residual')
    ax.semilogy(t, _positive(gap, notes, 'closure gap'), linestyle='none', marker='s',
                markersize=4, label='closure_gap [rad]', gid='closure_gap')
    ax.axhline(run.thresholds['closure_gap_warn'], color=_WARN_COLOUR, linestyle='--',
               linewidth=1.0, label=f"closure_gap_warn = {run.thresholds['closure_gap_warn']:g}",
               gid='closure_gap_warn')
    _mark_rejected(ax, run)
    _mark_warned(ax, run)
    _decorate(ax, _LOOP_TIME_LABEL, '[rad], log scale',
              'Formula residual (theta_m - theta_integrated) and loop closure gap')
    _note(figure, notes)
    return ReportFigure('residuals', 'Formula residual and closure gap',
                        'The check of the formula per loop and the gap the closure arc '
                        'bridged, both on a log scale.', figure, notes)


def _loop_index_of_states(run: RunData) -> NDArray[np.int64]:
    """Per state, the position in ``run.loops`` of its loop (-1: after the last loop)."""
    ends = np.array([loop.end_ns for loop in run.loops], dtype=np.int64)
    index: NDArray[np.int64] = np.searchsorted(ends, run.state_stamps, side='left')
    index[index >= len(run.loops)] = -1
    return index


def _separatrix(moments: NDArray[np.float64], radius: float
                ) -> list[NDArray[np.float64]] | None:
    """The two great circles of energy |L|^2 / (2 I2) in principal coordinates, or None
    when two moments are equal (no hyperbolic axis)."""
    i1, i2, i3 = (float(m) for m in moments)
    a, b = 1.0 / i1 - 1.0 / i2, 1.0 / i2 - 1.0 / i3
    if not (a > 1e-12 * (1.0 / i1) and b > 1e-12 * (1.0 / i1)):
        return None
    k = math.sqrt(a / b)
    s = np.linspace(0.0, 2.0 * math.pi, 721)
    circles = []
    for sign in (1.0, -1.0):
        n = np.array([1.0, 0.0, sign * k]) / math.sqrt(1.0 + k * k)
        e2 = np.array([0.0, 1.0, 0.0])
        circles.append(radius * (np.outer(np.cos(s), e2) + np.outer(np.sin(s), n)))
    return circles


def _sphere(run: RunData) -> ReportFigure:
    figure, axes = _new_figure(1, 3, height=3.5)
    notes: list[str] = []
    if not run.state_stamps.size or not run.inertia_stamps.size:
        notes.append('no states to draw')
        _note(figure, notes)
        return ReportFigure('momentum_sphere', 'Pi on its sphere', 'No states.', figure, notes)
    first = int(np.searchsorted(run.inertia_stamps, run.state_stamps[0]))
    first = min(first, run.inertia_stamps.size - 1)
    moments, vectors = np.linalg.eigh(_matrices(run.inertia6[first:first + 1])[0])
    principal = run.body_momentum @ vectors      # Pi in the initial principal axes
    radius = float(np.median(np.linalg.norm(run.body_momentum, axis=1)))
    loop_of = _loop_index_of_states(run)
    stride = max(1, math.ceil(principal.shape[0] / MAX_SPHERE_POINTS))
    if stride > 1:
        notes.append(f'1 state in {stride} shown ({shown_count(principal.shape[0], stride)} '
                     f'of {principal.shape[0]})')
    shown = np.arange(0, principal.shape[0], stride)
    n_loops = len(run.loops)
    many = n_loops > MAX_LEGEND_LOOPS
    colour_map = _loop_colours(n_loops)
    starts = np.searchsorted(run.state_stamps,
                             np.array([loop.start_ns for loop in run.loops], dtype=np.int64))
    starts = np.minimum(starts, principal.shape[0] - 1)
    circles = _separatrix(moments, radius)
    views = ((0, 2, 1, 'along axis 2 (Pi1 right, Pi3 up)'),
             (0, 1, 2, 'along axis 3 (Pi1 right, Pi2 up)'),
             (1, 2, 0, 'along axis 1 (Pi2 right, Pi3 up)'))
    for ax, (h, v, depth, title) in zip(axes[0], views):
        ax.add_patch(_circle_patch(radius))
        if circles is not None:
            if depth == 1:
                _shade_regions(ax, moments, radius)
            else:
                _shade_projection(ax, circles[0][:, [h, v]], radius, depth)
        if circles is not None:
            for circle in circles:
                front = circle[:, depth] >= 0
                ax.plot(np.where(front, circle[:, h], np.nan), np.where(front, circle[:, v],
                                                                        np.nan),
                        color='k', linewidth=1.2)
                ax.plot(np.where(~front, circle[:, h], np.nan),
                        np.where(~front, circle[:, v], np.nan), color='k', linewidth=0.8,
                        linestyle='--')
        p = principal[shown]
        colours = colour_map(loop_of[shown])
        front = p[:, depth] >= 0
        ax.scatter(p[front, h], p[front, v], s=2, c=colours[front], linewidths=0)
        ax.scatter(p[~front, h], p[~front, v], s=2, c=colours[~front], linewidths=0,
                   alpha=0.25)
        if n_loops:
            q = principal[starts]
            ax.scatter(q[:, h], q[:, v], s=30, marker='*', c=colour_map(np.arange(n_loops)),
                       edgecolors='k', linewidths=0.5, zorder=3)
        ax.set_aspect('equal')
        lim = 1.12 * radius
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel(f'Pi{h + 1} [kg m^2/s]')
        ax.set_ylabel(f'Pi{v + 1} [kg m^2/s]')
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.2)
    handles: list[Any] = [
        Line2D([], [], color='k', linewidth=1.2, label='separatrix of I(t0) (front)'),
        Line2D([], [], color='k', linewidth=0.8, linestyle='--', label='separatrix (back)'),
        Line2D([], [], linestyle='none', marker='*', markersize=8, markerfacecolor='w',
               markeredgecolor='k', label='loop start'),
        Patch(facecolor='tab:blue', alpha=0.12, label='about axis 1 (E > E_sep)'),
        Patch(facecolor='tab:orange', alpha=0.12, label='about axis 3 (E < E_sep)'),
    ]
    if not many:
        handles += [Line2D([], [], linestyle='none', marker='o', markersize=5,
                           color=colour_map(np.array([i]))[0], label=f'loop {loop.index}')
                    for i, loop in enumerate(run.loops)]
        if (loop_of < 0).any():
            handles.append(Line2D([], [], linestyle='none', marker='o', markersize=5,
                                  color=colour_map(np.array([-1]))[0], label='open arc'))
    else:
        notes.append(f'{n_loops} loops coloured by index (viridis, first dark, last yellow); '
                     'grey: after the last loop')
    axes[0, 2].legend(handles=handles, loc='upper left', bbox_to_anchor=(1.02, 1.0),
                      fontsize=7, borderaxespad=0.0)
    figure.suptitle(f'Body angular momentum Pi on its sphere |Pi| = |L| = {radius:.6g} kg '
                    'm^2/s, in the principal axes of the initial inertia (front solid, back '
                    'faint)', fontsize=10)
    if circles is None:
        notes.append('two initial principal moments are equal: no separatrix')
    _note(figure, notes)
    return ReportFigure('momentum_sphere', 'Pi on its sphere',
                        'Orthographic views of Pi (axes 1, 2, 3: principal axes of the '
                        'initial inertia, I1 <= I2 <= I3), each loop in its colour, loop '
                        'starts as stars; the separatrix of I(t0) bounds the regions about '
                        'axes 1 and 3.', figure, notes)


def shown_count(total: int, stride: int) -> int:
    """How many of ``total`` items every ``stride``-th keeps."""
    return -(-total // stride)


def _loop_colours(n_loops: int) -> Callable[[NDArray[np.int64]], NDArray[np.float64]]:
    """Loop position -> RGBA (position -1: the open arc after the last loop, grey)."""
    from matplotlib import colormaps

    if n_loops <= MAX_LEGEND_LOOPS:
        table = colormaps['tab10'](np.arange(max(n_loops, 1)) % 10)
    else:
        table = colormaps['viridis'](np.linspace(0.0, 1.0, n_loops))
    grey = np.array([[0.6, 0.6, 0.6, 1.0]])
    table = np.vstack([table, grey])

    def colours(index: NDArray[np.int64]) -> NDArray[np.float64]:
        result: NDArray[np.float64] = table[np.where(index < 0, table.shape[0] - 1, index)]
        return result
    return colours


def _shade_projection(ax: Any, outline: NDArray[np.float64], radius: float, depth: int
                      ) -> None:
    """In the view along axis 3 (``depth`` 2) or 1 (``depth`` 0), the separatrix projects to
    an ellipse about the viewing axis: inside it the region about that axis, outside it
    the other one."""
    inner, outer = ('tab:orange', 'tab:blue') if depth == 2 else ('tab:blue', 'tab:orange')
    s = np.linspace(0.0, 2.0 * math.pi, 241)
    disk = radius * np.column_stack([np.cos(s), np.sin(s)])
    ax.add_patch(Polygon(disk, closed=True, facecolor=outer, alpha=0.12, edgecolor='none'))
    ax.add_patch(Polygon(outline, closed=True, facecolor='w', edgecolor='none'))
    ax.add_patch(Polygon(outline, closed=True, facecolor=inner, alpha=0.12, edgecolor='none'))
    label = 'axis 3' if depth == 2 else 'axis 1'
    ax.text(0.0, -0.2 * radius, label, fontsize=7, ha='center', va='center')


def _circle_patch(radius: float) -> Any:
    from matplotlib.patches import Circle

    return Circle((0.0, 0.0), radius, fill=False, edgecolor='0.5', linewidth=0.8)


def _shade_regions(ax: Any, moments: NDArray[np.float64], radius: float) -> None:
    """In the view along axis 2, the wedges about axis 1 (|Pi3| < k |Pi1|) and axis 3."""
    i1, i2, i3 = (float(m) for m in moments)
    half_angle = math.atan(math.sqrt((1.0 / i1 - 1.0 / i2) / (1.0 / i2 - 1.0 / i3)))
    for centre, colour in ((0.0, 'tab:blue'), (math.pi, 'tab:blue'),
                           (math.pi / 2, 'tab:orange'), (-math.pi / 2, 'tab:orange')):
        half = half_angle if colour == 'tab:blue' else math.pi / 2 - half_angle
        s = np.linspace(centre - half, centre + half, 60)
        points = np.vstack([[0.0, 0.0], np.column_stack([radius * np.cos(s),
                                                         radius * np.sin(s)])])
        ax.add_patch(Polygon(points, closed=True, facecolor=colour, alpha=0.12,
                             edgecolor='none'))
    ax.text(0.62 * radius, 0.0, 'axis 1', fontsize=7, ha='center', va='center')
    ax.text(0.0, 0.62 * radius, 'axis 3', fontsize=7, ha='center', va='center')


def _state_inertia(run: RunData) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The inertia (N, 6) of each state's sample and which states have one."""
    index = np.searchsorted(run.inertia_stamps, run.state_stamps)
    index = np.minimum(index, max(run.inertia_stamps.size - 1, 0))
    found = (run.inertia_stamps.size > 0) & (run.inertia_stamps[index] == run.state_stamps) \
        if run.inertia_stamps.size else np.zeros(run.state_stamps.size, dtype=bool)
    return run.inertia6[index] if run.inertia_stamps.size else np.zeros((0, 6)), found


def _energy(run: RunData) -> ReportFigure:
    figure, axes = _new_figure(2, 1, height=6.5, sharex=True)
    top, bottom = axes[0, 0], axes[1, 0]
    notes: list[str] = []
    inertia, found = _state_inertia(run)
    if found.any():
        matrices = _matrices(inertia[found])
        pi = run.body_momentum[found]
        omega_pi = np.linalg.solve(matrices, pi[:, :, None])[:, :, 0]
        energy = 0.5 * np.einsum('ij,ij->i', pi, omega_pi)
        separatrix = np.einsum('ij,ij->i', pi, pi) / (2.0 * np.linalg.eigvalsh(matrices)[:, 1])
        t = _times(run, run.state_stamps[found])
        _plot_series(top, t, energy, notes, 'E(t)', color='tab:blue', linewidth=1.0,
                     label='E(t) = Pi . I^-1 Pi / 2', gid='energy')
        _plot_series(top, t, separatrix, notes, 'E_sep(t)', color='k', linestyle='--',
                     linewidth=1.0, label='separatrix |L|^2 / (2 I2(t))', gid='separatrix')
    if run.loops:
        start = _times(run, np.array([loop.start_ns for loop in run.loops], dtype=np.int64))
        end = _loop_times(run)
        low = np.array([loop.energy_min for loop in run.loops])
        high = np.array([loop.energy_max for loop in run.loops])
        top.add_collection(LineCollection(
            [((a, b), (c, b)) for a, b, c in zip(start, low, end)], colors='tab:green',
            linewidths=2.0, label='loop energy min', gid='energy_min'))
        top.add_collection(LineCollection(
            [((a, b), (c, b)) for a, b, c in zip(start, high, end)], colors='tab:red',
            linewidths=2.0, label='loop energy max', gid='energy_max'))
        unwrapped = np.array([loop.theta_m_unwrapped for loop in run.loops])
        bottom.plot(end, unwrapped, linestyle='none', marker='o', markersize=4,
                    color='tab:blue', label='theta_m_unwrapped', gid='theta_m_unwrapped')
        bounded = [(t_end, loop.theta_bound_low, loop.theta_bound_high)
                   for t_end, loop in zip(end, run.loops)
                   if loop.theta_bound_low is not None and loop.theta_bound_high is not None]
        if bounded:
            tb, lo, hi = (np.array(c, dtype=float) for c in zip(*bounded))
            bottom.vlines(tb, lo, hi, colors='0.3', linewidth=3, alpha=0.5,
                          label="paper's bounds on theta_m (L_o = 0 on the loop)",
                          gid='theta_bounds')
        else:
            notes.append("no loop with L_o = 0: the paper's phase bounds do not apply")
    _mark_rejected(top, run)
    top.autoscale_view()
    _decorate(top, None, 'energy [J]', "Energy, separatrix energy and each loop's energy range",
              legend_size=7)
    _decorate(bottom, _TIME_LABEL, 'theta_m unwrapped [rad]',
              "Unwrapped phase per loop with the paper's bounds where they apply",
              legend_size=7, title_size=9)
    _note(figure, notes)
    return ReportFigure('energy', 'Energy and phase bounds',
                        'E(t) against the separatrix energy of the current inertia, the '
                        "energy range of each loop, and the paper's bounds on the phase.",
                        figure, notes)


def _telemetry(run: RunData) -> ReportFigure:
    figure, axes = _new_figure(2, 1, height=6.0, sharex=True)
    top, bottom = axes[0, 0], axes[1, 0]
    notes: list[str] = []
    if run.inertia_stamps.size:
        # A rejected sample's values (NaN, 1e50, not positive definite) are not drawn: they
        # would set the scale; the red ticks show where they were.
        kept = ~np.isin(run.inertia_stamps, run.rejected_stamps)
        kept &= np.all(np.isfinite(run.inertia6), axis=1)
        if not kept.all():
            notes.append(f'{int((~kept).sum())} rejected inertia sample(s) not drawn')
        moments = principal_moments(run.inertia6[kept])
        t = _times(run, run.inertia_stamps[kept])
        for k, colour in enumerate(('tab:blue', 'tab:green', 'tab:orange')):
            _plot_series(top, t, moments[:, k], notes if k == 0 else [], f'I{k + 1}',
                         color=colour, linewidth=1.0, label=f'I{k + 1}', gid=f'I{k + 1}')
    if run.momentum_stamps.size:
        kept = ~np.isin(run.momentum_stamps, run.rejected_stamps)
        norm = np.linalg.norm(run.internal_momentum[kept], axis=1)
        _plot_series(bottom, _times(run, run.momentum_stamps[kept]), norm, notes, '|L_o|',
                     color='tab:purple', linewidth=1.0, label='|L_o|', gid='internal_momentum')
    else:
        notes.append('no internal-momentum topic: L_o = 0')
    _mark_rejected(top, run)
    _mark_rejected(bottom, run, label=False)
    _decorate(top, None, 'principal moment [kg m^2]',
              'Telemetry: principal moments I1 <= I2 <= I3 and |L_o|')
    _decorate(bottom, _TIME_LABEL, '|L_o| [kg m^2/s]', None)
    _note(figure, notes)
    return ReportFigure('telemetry', 'Telemetry',
                        'The principal moments of the locked inertia and the magnitude of '
                        'the internal momentum; rejected samples as red ticks.', figure, notes)


def _quat_multiply(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.column_stack([aw * bx + ax * bw + ay * bz - az * by,
                            aw * by - ax * bz + ay * bw + az * bx,
                            aw * bz + ax * by - ay * bx + az * bw,
                            aw * bw - ax * bx - ay * by - az * bz])


def attitude_errors(estimate: NDArray[np.float64], truth: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
    """Rotation angle (rad, in [0, pi]) of truth^-1 * estimate, quaternions (x, y, z, w)."""
    conjugate = truth * np.array([-1.0, -1.0, -1.0, 1.0])
    delta = _quat_multiply(conjugate, estimate)
    angle: NDArray[np.float64] = 2.0 * np.arctan2(np.linalg.norm(delta[:, :3], axis=1),
                                                  np.abs(delta[:, 3]))
    return angle


def _attitude_error(run: RunData) -> ReportFigure:
    figure, axes = _new_figure()
    ax = axes[0, 0]
    notes: list[str] = []
    common, est_idx, truth_idx = np.intersect1d(run.state_stamps, run.truth_stamps,
                                                return_indices=True)
    errors = attitude_errors(run.attitude[est_idx], run.truth_attitude[truth_idx])
    _plot_series(ax, _times(run, common), _positive(errors, notes, 'attitude error'), notes,
                 'attitude error', color='tab:blue', linewidth=1.0,
                 label='angle of R_truth^T R [rad]', gid='attitude_error')
    ax.set_yscale('log')
    _mark_rejected(ax, run)
    _decorate(ax, _TIME_LABEL, 'attitude error [rad], log scale',
              f'Attitude error against /satphase/truth/attitude ({common.size} stamps)')
    _note(figure, notes)
    return ReportFigure('attitude_error', 'Attitude error against the truth',
                        'The rotation angle between the estimated and the true attitude at '
                        'each stamp both have.', figure, notes)


def _rotation_vectors(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vectors (rad) of unit quaternions (x, y, z, w), rows."""
    q = q * np.where(q[:, 3:4] < 0.0, -1.0, 1.0)
    norm = np.linalg.norm(q[:, :3], axis=1)
    angle = 2.0 * np.arctan2(norm, q[:, 3])
    scale = np.where(norm > 1e-300, angle / np.maximum(norm, 1e-300), 2.0)
    out: NDArray[np.float64] = q[:, :3] * scale[:, None]
    return out


def _rotation_matrices(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (N, 3, 3) of unit quaternions (x, y, z, w): body to inertial."""
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)],
        axis=1)


def attitude_error_band(run: RunData) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                               NDArray[np.float64]]:
    """(stamps, e, s) at the stamps with an estimate, a truth and a covariance: e (N, 3)
    the error in the inertial frame, R d with d = log(R^T R_truth) (the convention of
    Cov(d), R_true = R exp(hat d)), and s (N, 3) the 1-sigma of each component,
    sqrt(diag(R Cov(d) R^T))."""
    common, est_idx, truth_idx = np.intersect1d(run.state_stamps, run.truth_stamps,
                                                return_indices=True)
    stamps, in_common, cov_idx = np.intersect1d(common, run.imu_stamps, return_indices=True)
    estimate = run.attitude[est_idx[in_common]]
    truth = run.truth_attitude[truth_idx[in_common]]
    conjugate = estimate * np.array([-1.0, -1.0, -1.0, 1.0])
    d = _rotation_vectors(_quat_multiply(conjugate, truth))
    r = _rotation_matrices(estimate)
    error = np.einsum('nij,nj->ni', r, d)
    c = run.attitude_covariance[cov_idx].reshape(-1, 3, 3)
    inertial = np.einsum('nij,njk,nlk->nil', r, c, r)
    sigma = np.sqrt(np.maximum(np.einsum('nii->ni', inertial), 0.0))
    return stamps, error, sigma


def _attitude_error_band(run: RunData) -> ReportFigure:
    figure, axes = _new_figure(3, 1, height=7.5, sharex=True)
    notes: list[str] = []
    stamps, error, sigma = attitude_error_band(run)
    t = _times(run, stamps)
    outside = np.abs(error) > 3.0 * sigma
    for k, axis in enumerate('xyz'):
        ax = axes[k, 0]
        xs, low, _size = minmax_decimate(t, -3.0 * sigma[:, k])
        _xs, high, _size = minmax_decimate(t, 3.0 * sigma[:, k])
        ax.fill_between(xs, low, high, color='tab:blue', alpha=0.2, linewidth=0,
                        label='+-3 sigma (Cov(d), /satphase/imu)', gid=f'band_{axis}')
        _plot_series(ax, t, error[:, k], notes if k == 0 else [], f'error {axis}',
                     color='k', linewidth=0.8, label=f'error, inertial {axis} [rad]',
                     gid=f'attitude_error_{axis}')
        _mark_rejected(ax, run, label=k == 0)
        _decorate(ax, _TIME_LABEL if k == 2 else None, f'{axis} [rad]',
                  'Attitude error against /satphase/truth/attitude with its +-3 sigma band '
                  f'({stamps.size} stamps; {int(outside.any(axis=1).sum())} with a component '
                  'outside)' if k == 0 else None)
    _note(figure, notes)
    return ReportFigure('attitude_error_band', 'Attitude error and its 3-sigma band',
                        'The estimate\'s error against the truth, R d with d = '
                        'log(R^T R_truth), per inertial axis, inside +-3 sigma of the '
                        'covariance the stated noise levels give (/satphase/imu): a stated '
                        'noise that is right keeps about 99.7 % of it inside.', figure, notes)


def _phase_residual(run: RunData) -> ReportFigure:
    figure, axes = _new_figure()
    ax = axes[0, 0]
    notes: list[str] = []
    checked = [loop for loop in run.loops if loop.phase_residual is not None]
    t = _times(run, np.array([loop.end_ns for loop in checked], dtype=np.int64))
    residual = np.abs(np.array([loop.phase_residual for loop in checked], dtype=float))
    warn = run.thresholds['phase_residual_warn']
    sigmas = run.warn_sigmas
    combined = np.array([np.nan if loop.phase_residual_sigma is None
                         else loop.phase_residual_sigma for loop in checked], dtype=float)
    # (the check's own rule: above the floor and, with a sigma, above sigmas x it)
    above = np.array([phase_residual_warns(loop.phase_residual, warn,
                                           loop.phase_residual_sigma, sigmas)
                      for loop in checked], dtype=bool)
    shown = _positive(residual, notes, '|phase_residual|')
    ax.semilogy(t[~above], shown[~above], linestyle='none', marker='o', markersize=6,
                color='tab:blue', label='|phase_residual|', gid='phase_residual')
    ax.semilogy(t[above], shown[above], linestyle='none', marker='o', markersize=7,
                color=_WARN_COLOUR, label=f'|phase_residual| above the threshold '
                f'({int(above.sum())})', gid='phase_residual_above')
    ax.axhline(warn, color=_WARN_COLOUR, linestyle='--', linewidth=1.0,
               label=f'phase_residual_warn = {warn:g} rad', gid='phase_residual_warn')
    gains = np.array([np.nan if loop.phase_noise_gain is None else loop.phase_noise_gain
                      for loop in checked], dtype=float)
    if np.isfinite(combined).any():
        known = np.isfinite(combined)
        ax.semilogy(t[known], np.maximum(combined[known], LOG_FLOOR), linestyle='none',
                    marker='_', markersize=14, markeredgewidth=2, color='0.3',
                    label='phase_residual_sigma (prediction + measurement)',
                    gid='phase_residual_sigma')
        ax.semilogy(t[known], np.maximum(sigmas * combined[known], LOG_FLOOR),
                    linestyle='none', marker='_', markersize=14, markeredgewidth=2,
                    color=_WARN_COLOUR, label=f'residual_warn_sigmas x it ({sigmas:g})',
                    gid='phase_residual_sigmas')
        prediction = np.array([np.nan if loop.turn_sigma is None else loop.turn_sigma
                               for loop in checked], dtype=float)
        if np.isfinite(prediction).any():
            ax.semilogy(t, np.maximum(prediction, LOG_FLOOR), linestyle='none', marker='x',
                        markersize=6, color='tab:green',
                        label="turn_sigma (the prediction's part)",
                        gid='phase_prediction_sigma')
        notes.append('a check warns above phase_residual_warn and residual_warn_sigmas x '
                     'phase_residual_sigma both')
    elif run.measurement_noise is not None and np.isfinite(gains).any():
        sigma = gains * run.measurement_noise
        ax.semilogy(t, np.maximum(sigma, LOG_FLOOR), linestyle='-', marker='_',
                    markersize=10, color='0.4', label='noise level: phase_noise_gain x '
                    f'measured_attitude_noise ({run.measurement_noise:g} rad)',
                    gid='phase_noise')
        ax.semilogy(t, np.maximum(3 * sigma, LOG_FLOOR), linestyle=':', color='0.4',
                    label='3 x noise level', gid='phase_noise_3')
    else:
        notes.append('measurement noise neither stated nor recorded: noise level not drawn '
                     '(phase_noise_gain is in the loop table)')
    _mark_rejected(ax, run)
    _mark_warned(ax, run)
    _decorate(ax, _LOOP_TIME_LABEL, '|theta_measured - theta_m| [rad], log scale',
              f'Loop check against the measured attitude ({len(checked)} of '
              f'{len(run.loops)} loops checked, {int(above.sum())} above the threshold)')
    _note(figure, notes)
    return ReportFigure('phase_residual', 'Phase residual of the loop checks',
                        'Per checked loop, |phase_residual| (the measured phase minus '
                        'theta_m) against phase_residual_warn and the residual the '
                        'measurement noise alone would give; above the threshold, the '
                        'deformation model disagrees with the measured attitude.',
                        figure, notes)


def _attitude_residual(run: RunData) -> ReportFigure:
    figure, axes = _new_figure()
    ax = axes[0, 0]
    notes: list[str] = []
    t = _times(run, run.residual_stamps)
    warn = run.thresholds['attitude_residual_warn']
    _plot_series(ax, t, _positive(run.residual_angles, notes, 'attitude residual'), notes,
                 'attitude residual', color='tab:blue', linewidth=1.0, marker='.',
                 markersize=3, label='angle of R_pred^T R_meas [rad]',
                 gid='attitude_residual')
    ax.set_yscale('log')
    above = int(np.count_nonzero(run.residual_angles > warn))
    # (with a noise stated a residual warns only beyond residual_warn_sigmas x its sigma too,
    # which /satphase/attitude_residual does not carry: the warnings box has the count)
    ax.axhline(warn, color=_WARN_COLOUR, linestyle='--', linewidth=1.0,
               label=f'attitude_residual_warn = {warn:g} rad (' + (
                   f'the floor: {above} above it; warned: also beyond {run.warn_sigmas:g} '
                   'sigma, see the warnings' if run.significance else f'{above} above') + ')',
               gid='attitude_residual_warn')
    if run.measurement_noise is not None:
        ax.axhline(math.sqrt(3.0) * run.measurement_noise, color='0.4', linestyle=':',
                   linewidth=1.0, label='noise level: sqrt(3) x measured_attitude_noise',
                   gid='attitude_noise')
    _mark_rejected(ax, run)
    _mark_warned(ax, run)
    _decorate(ax, _TIME_LABEL, 'attitude residual [rad], log scale',
              f'Attitude residuals over time ({run.residual_angles.size} measured attitudes)')
    _note(figure, notes)
    return ReportFigure('attitude_residual', 'Attitude residuals over time',
                        'The rotation angle between each measured attitude and the '
                        'prediction at its stamp, against attitude_residual_warn.',
                        figure, notes)


def figure_names(run: RunData) -> list[str]:
    """The names of the figures :func:`build_figures` makes for ``run``, in order."""
    names = ['phases', 'residuals']
    if run.checks:
        names.append('phase_residual')
    if run.residual_angles.size:
        names.append('attitude_residual')
    names += ['momentum_sphere', 'energy', 'telemetry']
    if run.has_truth:
        names.append('attitude_error')
        if run.imu_stamps.size and np.intersect1d(run.truth_stamps, run.imu_stamps).size:
            names.append('attitude_error_band')
    return names


_BUILDERS: dict[str, Callable[[RunData], ReportFigure]] = {
    'phases': _phases, 'residuals': _residuals, 'momentum_sphere': _sphere,
    'energy': _energy, 'telemetry': _telemetry, 'attitude_error': _attitude_error,
    'phase_residual': _phase_residual, 'attitude_residual': _attitude_residual,
    'attitude_error_band': _attitude_error_band,
}


def build_figures(run: RunData, done: Callable[[int, int], None] | None = None
                  ) -> list[ReportFigure]:
    """Every figure of the report for ``run``; ``done(k, n)`` after each."""
    names = figure_names(run)
    figures = []
    for k, name in enumerate(names):
        figures.append(_BUILDERS[name](run))
        if done is not None:
            done(k + 1, len(names))
    return figures
