"""Text forms of loop events shared by every output path (live topic, bag, terminal).

``/satphase/loop_phase`` is a ``diagnostic_msgs/msg/DiagnosticArray`` holding one
``DiagnosticStatus`` per loop; its key/value pairs are built here once, so the node and the
replay write the very same strings. Floats use ``repr`` (shortest round-trip form), so the
text is lossless: ``float(value)`` gives back the exact double.
"""

from __future__ import annotations

import dataclasses

from satphase.core.types import KIND_OPEN_ARC, LoopEvent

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


def loop_status(loop: LoopEvent, closure_gap_warn: float = 1e-3
                ) -> tuple[int, str, str, list[tuple[str, str]]]:
    """(level, name, message, [(key, value), ...]) of a loop's DiagnosticStatus.

    An open arc's gap is its chord, closed by the geodesic on purpose: it does not warn.
    """
    level = LEVEL_OK
    notes = []
    if abs(loop.formula_residual) > FORMULA_RESIDUAL_WARN:
        level = LEVEL_WARN
        notes.append(f'formula check off by {loop.formula_residual:.3e} rad')
    arc = loop.kind == KIND_OPEN_ARC
    if loop.closure_gap > closure_gap_warn and not arc:
        level = LEVEL_WARN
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
    return level, LOOP_STATUS_NAME, message, values


#: Keys of a ``/satphase/loop_check`` status (the loop's identity, its phases, the check).
_CHECK_KEYS = ('index', 'start_ns', 'end_ns', 'theta_m', 'theta_integrated', 'theta_measured',
               'phase_residual', 'phase_noise_gain')


def loop_check_status(loop: LoopEvent, phase_residual_warn: float = 1e-3
                      ) -> tuple[int, str, str, list[tuple[str, str]]]:
    """(level, name, message, [(key, value), ...]) of a checked loop's DiagnosticStatus:
    WARN when ``|phase_residual|`` exceeds ``phase_residual_warn`` rad."""
    residual = loop.phase_residual
    if residual is None or loop.theta_measured is None:
        raise ValueError(f'loop {loop.index} has no measured phase')
    level = LEVEL_WARN if abs(residual) > phase_residual_warn else LEVEL_OK
    message = (f'loop {loop.index}: theta_measured {loop.theta_measured:+.9f} rad, '
               f'theta_m {loop.theta_m:+.9f}, phase residual {residual:+.3e} rad')
    if level == LEVEL_WARN:
        message += f' above {phase_residual_warn:g}: the deformation model disagrees'
    values = [(key, _text(getattr(loop, key))) for key in _CHECK_KEYS]
    return level, LOOP_CHECK_STATUS_NAME, message, values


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
}


def loop_columns() -> list[tuple[str, str]]:
    """(field, unit) of every :class:`LoopEvent` field, in declaration order.

    Raises KeyError naming a field without an entry in :data:`LOOP_FIELD_UNITS`.
    """
    return [(f.name, LOOP_FIELD_UNITS[f.name]) for f in dataclasses.fields(LoopEvent)]
