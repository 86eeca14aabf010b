"""Estimator configuration: the physics parameters, validated, with ROS parameter names.

The names here are the ROS parameter names (``config/attitude_predictor.yaml``), the ``-p``
names of the CLI and the keys of the parameters stored in a satphase bag.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

from satphase.errors import ParameterError

INTEGRATORS = ('auto', 'dop853', 'dopri5')


def _float_list(name: str, value: Any, length: int, allow_empty: bool) -> tuple[float, ...]:
    if value is None:
        value = []
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ParameterError(name, f'expected a list of {length} numbers, got {value!r}')
    if allow_empty and len(value) == 0:
        return ()
    if len(value) != length:
        raise ParameterError(name, f'expected {length} numbers, got {len(value)}: {list(value)!r}')
    out = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise ParameterError(name, f'expected numbers, got {item!r}')
        if not math.isfinite(item):
            raise ParameterError(name, f'values must be finite, got {item!r}')
        out.append(float(item))
    return tuple(out)


def _number(name: str, value: Any, low: float, high: float, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, f'expected a number, got {value!r}')
    if integer and int(value) != value:
        raise ParameterError(name, f'expected an integer, got {value!r}')
    if not (low <= value <= high) or not math.isfinite(value):
        raise ParameterError(name, f'must lie in [{low}, {high}], got {value!r}')
    return int(value) if integer else float(value)


@dataclass(frozen=True)
class EstimatorConfig:
    """Validated estimator settings (units in the field comments).

    Exactly one of ``initial_angular_velocity`` (body frame, rad/s, at the first sample)
    and ``angular_momentum`` (inertial frame, kg m^2/s) is non-empty.
    """

    initial_attitude: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)  # (x, y, z, w), normalised
    initial_angular_velocity: tuple[float, ...] = ()          # rad/s, body frame
    angular_momentum: tuple[float, ...] = ()                  # kg m^2/s, inertial frame
    integrator: str = 'auto'
    integration_tolerance: float = 1e-12       # rad: local error bound per substep
    max_substeps: int = 5000                   # per telemetry interval (a guard)
    interpolation_order: int = 8               # samples per interpolation stencil (= order)
    interpolation_lookahead: int = 0           # future samples used (0 = causal)
    triangle_tolerance: float = 1e-9           # relative slack in I1 + I2 >= I3
    loop_closure_fraction: float = 0.25        # gap / max excursion that closes a loop
    internal_momentum_zero: float = 0.0        # |L_o| at or below: zero (bounds apply)
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> EstimatorConfig:
        """Build from a flat name -> value mapping; unknown names are kept in ``extra``.

        Raises :class:`ParameterError` naming the offending parameter.
        """
        known = {f for f in cls.__dataclass_fields__ if f != 'extra'}
        values = {k: v for k, v in params.items() if k in known}
        extra = {k: v for k, v in params.items() if k not in known}
        defaults = cls()
        attitude = _float_list('initial_attitude',
                               values.get('initial_attitude', defaults.initial_attitude), 4, False)
        norm = math.sqrt(sum(c * c for c in attitude))
        if not (abs(norm - 1.0) <= 1e-6):
            raise ParameterError('initial_attitude',
                                 f'must be a unit quaternion [x, y, z, w], norm is {norm!r}')
        attitude = tuple(c / norm for c in attitude)
        omega = _float_list('initial_angular_velocity',
                            values.get('initial_angular_velocity'), 3, True)
        momentum = _float_list('angular_momentum', values.get('angular_momentum'), 3, True)
        if bool(omega) == bool(momentum):
            raise ParameterError(
                'initial_angular_velocity',
                'give exactly one of initial_angular_velocity (body, rad/s) and '
                'angular_momentum (inertial, kg m^2/s); the other must be empty []')
        integrator = values.get('integrator', defaults.integrator)
        if integrator not in INTEGRATORS:
            raise ParameterError('integrator', f'must be one of {INTEGRATORS}, got {integrator!r}')
        order = _number('interpolation_order',
                        values.get('interpolation_order', defaults.interpolation_order),
                        2, 10, True)
        lookahead = _number('interpolation_lookahead',
                            values.get('interpolation_lookahead',
                                       defaults.interpolation_lookahead),
                            0, order - 2, True)
        return cls(
            initial_attitude=attitude,
            initial_angular_velocity=omega,
            angular_momentum=momentum,
            integrator=integrator,
            integration_tolerance=_number(
                'integration_tolerance',
                values.get('integration_tolerance', defaults.integration_tolerance), 1e-15, 1e-2),
            max_substeps=_number('max_substeps',
                                 values.get('max_substeps', defaults.max_substeps),
                                 1, 10**7, True),
            interpolation_order=order,
            interpolation_lookahead=lookahead,
            triangle_tolerance=_number(
                'triangle_tolerance',
                values.get('triangle_tolerance', defaults.triangle_tolerance), 0.0, 0.5),
            loop_closure_fraction=_number(
                'loop_closure_fraction',
                values.get('loop_closure_fraction', defaults.loop_closure_fraction), 1e-6, 1.0),
            internal_momentum_zero=_number(
                'internal_momentum_zero',
                values.get('internal_momentum_zero', defaults.internal_momentum_zero), 0.0, 1e300),
            extra=extra,
        )

    def to_parameters(self) -> dict[str, Any]:
        """The settings as a flat, JSON/YAML-ready name -> value mapping (lists, not tuples)."""
        out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()
               if k != 'extra'}
        return out


#: Parameter descriptions (units, meaning), shared by the node's descriptors and the docs.
PARAMETER_DESCRIPTIONS: dict[str, str] = {
    'initial_attitude': 'Attitude at the first sample, unit quaternion [x, y, z, w], '
                        'body reference frame to inertial.',
    'initial_angular_velocity': 'Body angular velocity at the first sample [wx, wy, wz], rad/s, '
                                'body frame. Exactly one of this and angular_momentum; '
                                '[] = unset.',
    'angular_momentum': 'Spatial angular momentum L [Lx, Ly, Lz], kg m^2/s, inertial frame. '
                        'Exactly one of this and initial_angular_velocity; [] = unset.',
    'integrator': "Lie-group Runge-Kutta-Munthe-Kaas tableau: 'dop853' (order 8), 'dopri5' "
                  "(order 5) or 'auto' (dopri5 on intervals turning the body < 0.02 rad, "
                  'else dop853).',
    'integration_tolerance': 'Local error bound per substep on the attitude increment, rad.',
    'max_substeps': 'Most adaptive substeps inside one telemetry interval (a guard).',
    'interpolation_order': 'Samples in the interpolation stencil of I^-1(t), L_o(t): the order '
                           'of accuracy (2 = linear).',
    'interpolation_lookahead': 'Future samples the interpolation may use (0 = causal; '
                               'outputs are delayed by this many samples).',
    'triangle_tolerance': 'Relative slack allowed in the triangle inequality of the principal '
                          'moments.',
    'loop_closure_fraction': 'A return of Pi closes a loop only if its gap is below this fraction '
                             'of the largest distance from the loop start so far.',
    'internal_momentum_zero': '|L_o| (kg m^2/s) at or below which L_o counts as zero, so the '
                              "paper's phase bounds apply.",
}
