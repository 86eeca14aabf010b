"""Estimator configuration: the physics parameters, validated.

Names, kinds, defaults, ranges and descriptions come from the parameter table
(:mod:`satphase.core.parameters`); this module adds the rules that tie fields together
(exactly one initial state, a unit initial attitude, the look-ahead within the stencil).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Final

from satphase.core.parameters import (PAIRED_INITIAL_STATE, UNCERTAINTY_NAMES, check_names,
                                      names_of, predictor_spec)
from satphase.errors import ParameterError

__all__ = ['ESTIMATOR_NAMES', 'INTEGRATORS', 'EstimatorConfig', 'merge_parameters',
           'validate_parameters']

#: The estimator's parameter names (the fields of EstimatorConfig), in table order.
ESTIMATOR_NAMES: Final = names_of('estimator')
INTEGRATORS: Final = predictor_spec('integrator').choices
#: |q| may differ from 1 by this much (then it is normalised): a typed-in quaternion.
_UNIT_NORM_SLACK: Final = 1e-6


def _default(name: str) -> Any:
    value = predictor_spec(name).check(predictor_spec(name).default)
    return field(default=value)


@dataclass(frozen=True)
class EstimatorConfig:
    """Validated estimator settings (units: see the parameter table).

    Exactly one of ``initial_angular_velocity`` (body frame, rad/s, at the first sample)
    and ``angular_momentum`` (inertial frame, kg m^2/s) is non-empty.
    """

    initial_attitude: tuple[float, ...] = _default('initial_attitude')
    initial_angular_velocity: tuple[float, ...] = _default('initial_angular_velocity')
    angular_momentum: tuple[float, ...] = _default('angular_momentum')
    integrator: str = _default('integrator')
    kernel: str = _default('kernel')
    integration_tolerance: float = _default('integration_tolerance')
    max_substeps: int = _default('max_substeps')
    interpolation_order: int = _default('interpolation_order')
    interpolation_lookahead: int = _default('interpolation_lookahead')
    triangle_tolerance: float = _default('triangle_tolerance')
    loop_closure_fraction: float = _default('loop_closure_fraction')
    open_arc_periods: float = _default('open_arc_periods')
    internal_momentum_zero: float = _default('internal_momentum_zero')
    inertia_noise: float = _default('inertia_noise')
    internal_momentum_noise: float = _default('internal_momentum_noise')
    initial_attitude_sigma: float = _default('initial_attitude_sigma')
    initial_angular_velocity_sigma: float = _default('initial_angular_velocity_sigma')
    angular_momentum_sigma: float = _default('angular_momentum_sigma')
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> EstimatorConfig:
        """Build from a flat name -> value mapping; other names are kept in ``extra``.

        A missing name takes the table's default, except that giving one of
        ``initial_angular_velocity`` / ``angular_momentum`` alone unsets the other.
        Raises :class:`ParameterError` naming the offending parameter.
        """
        values: dict[str, Any] = {}
        for name in ESTIMATOR_NAMES:
            spec = predictor_spec(name)
            values[name] = spec.check(params[name] if name in params else spec.default)
        given = [name for name in PAIRED_INITIAL_STATE if name in params]
        if len(given) == 1:
            other = PAIRED_INITIAL_STATE[1 - PAIRED_INITIAL_STATE.index(given[0])]
            values[other] = ()
        attitude = values['initial_attitude']
        norm = math.sqrt(sum(c * c for c in attitude))
        if not (abs(norm - 1.0) <= _UNIT_NORM_SLACK):
            raise ParameterError('initial_attitude',
                                 f'must be a unit quaternion [x, y, z, w], norm is {norm!r}')
        values['initial_attitude'] = tuple(c / norm for c in attitude)
        if bool(values['initial_angular_velocity']) == bool(values['angular_momentum']):
            raise ParameterError(
                'initial_angular_velocity',
                'give exactly one of initial_angular_velocity (body, rad/s) and '
                'angular_momentum (inertial, kg m^2/s); the other must be empty []')
        order = values['interpolation_order']
        if values['interpolation_lookahead'] > order - 2:
            raise ParameterError('interpolation_lookahead',
                                 f'must lie in [0, {order - 2}] (interpolation_order - 2), '
                                 f"got {values['interpolation_lookahead']!r}")
        extra = {k: v for k, v in params.items() if k not in values}
        return cls(**values, extra=extra)

    @property
    def uncertainty(self) -> bool:
        """Whether any noise level (:data:`UNCERTAINTY_NAMES`) is stated (above 0): then every
        state gets its covariance."""
        return any(getattr(self, name) > 0.0 for name in UNCERTAINTY_NAMES)

    def to_parameters(self) -> dict[str, Any]:
        """The settings as a flat, JSON/YAML-ready name -> value mapping (lists, not tuples)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()
                if k != 'extra'}


def merge_parameters(*sources: Mapping[str, Any] | None) -> dict[str, Any]:
    """Merge flat parameter dicts, later overriding earlier.

    Setting one of ``initial_angular_velocity`` / ``angular_momentum`` to a non-empty value
    in a later source, without mentioning the other, clears the other (the two are exclusive).
    """
    out: dict[str, Any] = {}
    for source in sources:
        if not source:
            continue
        out.update(source)
        for name in PAIRED_INITIAL_STATE:
            other = PAIRED_INITIAL_STATE[1 - PAIRED_INITIAL_STATE.index(name)]
            if name in source and source[name] not in (None, [], ()) and other not in source:
                out[other] = []
    return out


def validate_parameters(parameters: Mapping[str, Any]) -> EstimatorConfig:
    """Check every name and value of a flat predictor parameter mapping (any layer).

    Returns the EstimatorConfig, or raises :class:`ParameterError` naming the parameter.
    """
    check_names(parameters)
    for name, value in parameters.items():
        spec = predictor_spec(name)
        if spec.layer != 'estimator':
            spec.check(value)
    return EstimatorConfig.from_parameters(parameters)
