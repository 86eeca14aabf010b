"""Text forms of loop events shared by every output path (live topic, bag, terminal).

``/satphase/loop_phase`` is a ``diagnostic_msgs/msg/DiagnosticArray`` holding one
``DiagnosticStatus`` per loop; its key/value pairs are built here once, so the node and the
replay write the very same strings. Floats use ``repr`` (shortest round-trip form), so the
text is lossless: ``float(value)`` gives back the exact double.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from datetime import datetime, timezone
from typing import Any

from satphase.core.parameters import predictor_spec
from satphase.core.types import KIND_OPEN_ARC, LoopEvent

__all__ = [
    'FORMULA_RESIDUAL_WARN', 'LOOP_CHECK_STATUS_NAME', 'LOOP_FIELD_UNITS', 'LOOP_STATUS_NAME',
    'WARNING_KINDS', 'WARNING_TEXT', 'WARN_ATTITUDE_RESIDUAL', 'WARN_CLOSURE_GAP',
    'WARN_DAMAGE', 'WARN_EVENTS_MISPLACED', 'WARN_FORMULA_RESIDUAL', 'WARN_PHASE_RESIDUAL',
    'WARN_THRESHOLDS', 'loop_check_status', 'loop_columns', 'loop_from_values', 'loop_status',
    'loop_table_header', 'loop_table_row', 'loop_warning_kinds', 'loop_warnings',
    'phase_residual_warns', 'residual_warns', 'utc_text', 'warn_thresholds', 'warning_counts',
    'warnings_line',
]

LOOP_STATUS_NAME = 'satphase/loop_phase'
LOOP_CHECK_STATUS_NAME = 'satphase/loop_check'
#: DiagnosticStatus levels (diagnostic_msgs/msg/DiagnosticStatus constants).
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR, LEVEL_STALE = 0, 1, 2, 3
#: |theta_m - theta_integrated| above this (rad) flags the loop WARN: the formula check failed.
FORMULA_RESIDUAL_WARN = 1e-6

_KEYS = ('index', 'start_ns', 'end_ns', 'theta_m', 'theta_geometric', 'theta_dynamic',
         'theta_integrated', 'formula_residual', 'closure_gap', 'solid_angle',
         'theta_m_unwrapped', 'energy_min', 'energy_max', 'theta_bound_low',
         'theta_bound_high', 'regime', 'momentum_norm',
         # open arcs, crossings and the paper's bounds and conditions
         'kind', 'separatrix_crossing_ns', 'separatrix_energy', 'arc_length',
         'arc_length_bound', 'return_time_bound', 'regime_predicted', 'regime_observed',
         'azimuth_rate_sign', 'azimuth_reversals', 'rigid_body_periods')
_INTEGER_KEYS = frozenset(('index', 'start_ns', 'end_ns', 'separatrix_crossing_ns',
                           'azimuth_rate_sign', 'azimuth_reversals'))
_TEXT_KEYS = frozenset(('regime', 'kind', 'regime_predicted', 'regime_observed'))


def _text(value: object) -> str:
    if value is None:
        return 'n/a'
    if isinstance(value, float):
        return repr(value)
    return str(value)


# ----------------------------------------------------------------------------- warnings
#: The kinds of WARN the pipeline raises, in the order they are shown (terminal summary,
#: ``--summary`` JSON ``warnings``, the report's warnings box, ``bags.csv``).
WARN_CLOSURE_GAP = 'closure_gap'                 # a loop's closure gap > closure_gap_warn
WARN_FORMULA_RESIDUAL = 'formula_residual'       # |theta_m - theta_integrated| > 1e-6 rad
WARN_PHASE_RESIDUAL = 'phase_residual'           # a loop check > phase_residual_warn
WARN_ATTITUDE_RESIDUAL = 'attitude_residual'     # a measured attitude > attitude_residual_warn
WARN_EVENTS_MISPLACED = 'events_misplaced'       # recorded events not placed as live
WARN_DAMAGE = 'damage'                           # the input bag is damaged
WARNING_KINDS: tuple[str, ...] = (WARN_CLOSURE_GAP, WARN_FORMULA_RESIDUAL, WARN_PHASE_RESIDUAL,
                                  WARN_ATTITUDE_RESIDUAL, WARN_EVENTS_MISPLACED, WARN_DAMAGE)
#: What each kind counts, in words (the report's warnings box, the terminal summary).
WARNING_TEXT: dict[str, str] = {
    WARN_CLOSURE_GAP: 'loop(s) with a closure gap above closure_gap_warn',
    WARN_FORMULA_RESIDUAL: f'loop(s) whose formula check is off by more than '
                           f'{FORMULA_RESIDUAL_WARN:g} rad',
    WARN_PHASE_RESIDUAL: 'loop check(s) with |phase_residual| above phase_residual_warn',
    WARN_ATTITUDE_RESIDUAL: 'measured attitude(s) with a residual above attitude_residual_warn',
    WARN_EVENTS_MISPLACED: 'recorded event(s) (reset, parameter change) not placed where '
                           'the node made them',
    WARN_DAMAGE: 'damaged input (read as far as readable)',
}


def loop_warnings(loop: LoopEvent, closure_gap_warn: float = 1e-3) -> tuple[str, ...]:
    """The WARN kinds of a loop's ``/satphase/loop_phase`` status: ``formula_residual``,
    ``closure_gap`` (never for an open arc: its gap is the chord, closed on purpose)."""
    kinds = []
    if abs(loop.formula_residual) > FORMULA_RESIDUAL_WARN:
        kinds.append(WARN_FORMULA_RESIDUAL)
    if loop.closure_gap > closure_gap_warn and loop.kind != KIND_OPEN_ARC:
        kinds.append(WARN_CLOSURE_GAP)
    return tuple(kinds)


def residual_warns(residual: float | None, floor: float, sigma: float | None = None,
                   sigmas: float = 5.0) -> bool:
    """Whether a residual (an attitude residual's angle, a ``phase_residual``) warns: its
    magnitude above the absolute threshold ``floor`` (rad) and, when its combined ``sigma``
    is known (a noise stated), above ``sigmas`` times it too (docs/measured_attitude.md:
    the threshold is the larger of the two)."""
    if residual is None:
        return False
    size = abs(residual)
    return size > floor and (sigma is None or size > sigmas * sigma)


def phase_residual_warns(residual: float | None, phase_residual_warn: float,
                         sigma: float | None = None, sigmas: float = 5.0) -> bool:
    """Whether a loop check warns: ``|phase_residual|`` above ``phase_residual_warn`` rad
    and, with its ``phase_residual_sigma`` known, above ``sigmas`` times it
    (:func:`residual_warns`)."""
    return residual_warns(residual, phase_residual_warn, sigma, sigmas)


#: The pipeline parameters that are warn thresholds (rad).
WARN_THRESHOLDS: tuple[str, ...] = ('closure_gap_warn', 'phase_residual_warn',
                                    'attitude_residual_warn')


def warn_thresholds(parameters: Mapping[str, Any]) -> dict[str, float]:
    """The warn thresholds of flat parameters (the table's defaults where absent)."""
    return {name: float(parameters.get(name, predictor_spec(name).default))
            for name in WARN_THRESHOLDS}


def loop_warning_kinds(loop: LoopEvent, thresholds: Mapping[str, float]) -> tuple[str, ...]:
    """Every WARN kind of one loop: its status's (:func:`loop_warnings`) and its check's
    (``phase_residual``); ``thresholds`` as :func:`warn_thresholds` gives them."""
    kinds = loop_warnings(loop, thresholds['closure_gap_warn'])
    if phase_residual_warns(loop.phase_residual, thresholds['phase_residual_warn'],
                            loop.phase_residual_sigma,
                            thresholds.get('residual_warn_sigmas', 5.0)):
        kinds += (WARN_PHASE_RESIDUAL,)
    return kinds


def warning_counts(counts: dict[str, int]) -> dict[str, int]:
    """``counts`` (kind -> count, any subset) with every kind of :data:`WARNING_KINDS`, in
    order (0 where absent)."""
    return {kind: int(counts.get(kind, 0)) for kind in WARNING_KINDS}


def warnings_line(counts: dict[str, int]) -> str:
    """One line of the non-zero warning counts (``'none'`` when all are 0)."""
    shown = [f'{kind}: {n}' for kind, n in warning_counts(counts).items() if n]
    return ', '.join(shown) if shown else 'none'


def utc_text(stamp_ns: int) -> str:
    """An integer ns stamp since the epoch as UTC ISO 8601 with all nine digits
    (``2026-01-01T00:00:00.000000000Z``): the form of times in ``info`` and the report."""
    moment = datetime.fromtimestamp(stamp_ns // 10**9, tz=timezone.utc)
    return moment.strftime('%Y-%m-%dT%H:%M:%S') + f'.{stamp_ns % 10**9:09d}Z'


def loop_status(loop: LoopEvent, closure_gap_warn: float = 1e-3
                ) -> tuple[int, str, str, list[tuple[str, str]]]:
    """(level, name, message, [(key, value), ...]) of a loop's DiagnosticStatus.

    An open arc's gap is its chord, closed by the geodesic on purpose: it does not warn.
    """
    kinds = loop_warnings(loop, closure_gap_warn)
    level = LEVEL_WARN if kinds else LEVEL_OK
    notes = []
    if WARN_FORMULA_RESIDUAL in kinds:
        notes.append(f'formula check off by {loop.formula_residual:.3e} rad')
    arc = loop.kind == KIND_OPEN_ARC
    if WARN_CLOSURE_GAP in kinds:
        notes.append(f'closure gap {loop.closure_gap:.3e} rad')
    if loop.separatrix_crossing_ns is not None and loop.separatrix_energy is not None:
        notes.append(f'separatrix energy {loop.separatrix_energy:.9g} J crossed at '
                     f'{loop.separatrix_crossing_ns} ns')
    message = (f"{'open arc' if arc else 'loop'} {loop.index}: theta_m {loop.theta_m:+.9f} rad "
               f'(geometric {loop.theta_geometric:+.9f}, dynamic {loop.theta_dynamic:+.9f}), '
               f'integrated {loop.theta_integrated:+.9f}')
    if notes:
        message += '; ' + '; '.join(notes)
    values = [(key, _text(getattr(loop, key))) for key in _KEYS]
    if loop.theta_m_sigma is not None:     # (only with a noise level stated)
        values.append(('theta_m_sigma', _text(loop.theta_m_sigma)))
    return level, LOOP_STATUS_NAME, message, values


#: Keys of a ``/satphase/loop_check`` status (the loop's identity, its phases, the check).
_CHECK_KEYS = ('index', 'start_ns', 'end_ns', 'theta_m', 'theta_integrated', 'theta_measured',
               'phase_residual', 'phase_noise_gain')


def loop_check_status(loop: LoopEvent, phase_residual_warn: float = 1e-3,
                      residual_warn_sigmas: float = 5.0
                      ) -> tuple[int, str, str, list[tuple[str, str]]]:
    """(level, name, message, [(key, value), ...]) of a checked loop's DiagnosticStatus:
    WARN when ``|phase_residual|`` exceeds ``phase_residual_warn`` rad and, with its
    ``phase_residual_sigma`` known, ``residual_warn_sigmas`` times that (then the key
    ``phase_residual_sigma`` is added; without a noise stated the status is as before)."""
    residual = loop.phase_residual
    if residual is None or loop.theta_measured is None:
        raise ValueError(f'loop {loop.index} has no measured phase')
    sigma = loop.phase_residual_sigma
    warns = phase_residual_warns(residual, phase_residual_warn, sigma, residual_warn_sigmas)
    level = LEVEL_WARN if warns else LEVEL_OK
    message = (f'loop {loop.index}: theta_measured {loop.theta_measured:+.9f} rad, '
               f'theta_m {loop.theta_m:+.9f}, phase residual {residual:+.3e} rad')
    if sigma is not None:
        message += f' ({_sigmas_text(residual, sigma)} sigma)'
    if level == LEVEL_WARN:
        message += f' above {phase_residual_warn:g}'
        if sigma is not None:
            message += f' and {residual_warn_sigmas:g} sigma'
        message += ': the deformation model disagrees'
    values = [(key, _text(getattr(loop, key))) for key in _CHECK_KEYS]
    if sigma is not None:
        if loop.turn_sigma is not None:     # (its prediction part, with a covariance)
            values.append(('turn_sigma', _text(loop.turn_sigma)))
        values.append(('phase_residual_sigma', _text(sigma)))
    return level, LOOP_CHECK_STATUS_NAME, message, values


def _sigmas_text(residual: float, sigma: float) -> str:
    """|residual| / sigma to three figures ('inf' for a sigma of 0)."""
    return f'{abs(residual) / sigma:.3g}' if sigma > 0.0 else 'inf'


def loop_from_values(values: dict[str, str]) -> dict[str, object]:
    """Parse the key/value strings of a loop status back into typed fields (for readers)."""
    out: dict[str, object] = {}
    for key, text in values.items():
        if text == 'n/a' and key != 'regime':
            out[key] = None
        elif key in _INTEGER_KEYS:
            out[key] = int(text)
        elif key in _TEXT_KEYS:
            out[key] = text
        else:
            out[key] = float(text)
    return out


def loop_table_header() -> str:
    """Header line of the terminal loop table (the demo prints one row per loop)."""
    return (f"{'loop':>4} {'end [s]':>10} {'geometric':>13} {'dynamic':>13} {'theta_m':>13} "
            f"{'integrated':>13} {'residual':>10} {'gap':>10}  {'kind':<8} regime")


def loop_table_row(loop: LoopEvent, origin_ns: int = 0) -> str:
    """One row of the terminal loop table; times relative to ``origin_ns``."""
    return (f'{loop.index:>4} {(loop.end_ns - origin_ns) * 1e-9:>10.4f} '
            f'{loop.theta_geometric:>+13.9f} {loop.theta_dynamic:>+13.9f} {loop.theta_m:>+13.9f} '
            f'{loop.theta_integrated:>+13.9f} {loop.formula_residual:>10.2e} '
            f'{loop.closure_gap:>10.2e}  {loop.kind:<8} {loop.regime}')


#: The unit of every :class:`LoopEvent` field ('' for a count, an index or a name): the one
#: table the report's loop columns come from (a test checks that no field lacks one).
LOOP_FIELD_UNITS: dict[str, str] = {
    'index': '', 'start_ns': 'ns', 'end_ns': 'ns', 'theta_m': 'rad', 'theta_geometric': 'rad',
    'theta_dynamic': 'rad', 'theta_integrated': 'rad', 'formula_residual': 'rad',
    'closure_gap': 'rad', 'solid_angle': 'sr', 'theta_m_unwrapped': 'rad',
    'energy_min': 'J', 'energy_max': 'J', 'theta_bound_low': 'rad',
    'theta_bound_high': 'rad', 'regime': '', 'momentum_norm': 'kg m^2/s',
    # Open arcs, crossings and the paper's Section 4 (issue 8).
    'kind': '', 'separatrix_crossing_ns': 'ns', 'separatrix_energy': 'J',
    'arc_length': 'kg m^2/s', 'arc_length_bound': 'kg m^2/s', 'return_time_bound': 's',
    'regime_predicted': '', 'regime_observed': '', 'azimuth_rate_sign': '',
    'azimuth_reversals': '', 'rigid_body_periods': '1',
    # The measured-attitude check (None on a loop no measurement covers).
    'theta_measured': 'rad', 'phase_residual': 'rad',
    'phase_noise_gain': '1',   # dimensionless: multiplies the measurement noise
    'theta_m_sigma': 'rad', 'turn_sigma': 'rad', 'phase_residual_sigma': 'rad',
}


def loop_columns() -> list[tuple[str, str]]:
    """(field, unit) of every :class:`LoopEvent` field, in declaration order.

    Raises KeyError naming a field without an entry in :data:`LOOP_FIELD_UNITS`.
    """
    return [(f.name, LOOP_FIELD_UNITS[f.name]) for f in dataclasses.fields(LoopEvent)]
