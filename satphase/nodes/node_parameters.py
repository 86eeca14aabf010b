"""Parameter declarations of the attitude predictor: descriptors, defaults, validation.

The estimator parameters come from :mod:`satphase.core.config` (names, descriptions,
validation); the node-only ones are declared here. Defaults equal
``config/attitude_predictor.yaml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)

from satphase.core.config import INTEGRATORS, PARAMETER_DESCRIPTIONS, EstimatorConfig
from satphase.core.pairing import DEFAULT_MAX_PENDING
from satphase.errors import ParameterError

_D = ParameterType.PARAMETER_DOUBLE
_I = ParameterType.PARAMETER_INTEGER
_S = ParameterType.PARAMETER_STRING
_B = ParameterType.PARAMETER_BOOL
_DA = ParameterType.PARAMETER_DOUBLE_ARRAY


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: name, ROS type, default, range, read-only, description."""

    name: str
    type: int
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    constraints: str = ''

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, type=self.type, description=self.description,
                                read_only=self.read_only,
                                additional_constraints=self.constraints)
        if self.low is not None and self.type == _D:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.low), to_value=float(self.high), step=0.0)]
        elif self.low is not None and self.type == _I:
            d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high),
                                            step=1)]
        return d


#: Default initial state of the node (a slow spin about body z); scenarios override it.
DEFAULT_INITIAL_ANGULAR_VELOCITY = [0.0, 0.0, 1.0]

_DEFAULTS = EstimatorConfig()
#: The estimator's own range checks (satphase.core.config) give the declared ranges.
_RANGES = {'integration_tolerance': (1e-15, 1e-2), 'max_substeps': (1, 10**7),
           'interpolation_order': (2, 10), 'interpolation_lookahead': (0, 8),
           'triangle_tolerance': (0.0, 0.5), 'loop_closure_fraction': (1e-6, 1.0),
           'internal_momentum_zero': (0.0, 1e300)}
_CONSTRAINTS = {'initial_attitude': '4 numbers, unit norm',
                'initial_angular_velocity': '3 numbers or [] (unset)',
                'angular_momentum': '3 numbers or [] (unset)',
                'integrator': 'one of ' + ', '.join(INTEGRATORS),
                'interpolation_lookahead': 'at most interpolation_order - 2'}


def _estimator_spec(name: str) -> ParamSpec:
    default = getattr(_DEFAULTS, name)
    if name == 'initial_angular_velocity':
        default = DEFAULT_INITIAL_ANGULAR_VELOCITY
    if isinstance(default, (tuple, list)):
        # An empty tuple is 'unset': rcl cannot type an empty list, so declare it unset.
        ros_type, default = _DA, ([float(v) for v in default] or None)
    elif isinstance(default, str):
        ros_type = _S
    elif isinstance(default, int):
        ros_type = _I
    else:
        ros_type = _D
    low, high = _RANGES.get(name, (None, None))
    return ParamSpec(name, ros_type, default, PARAMETER_DESCRIPTIONS[name], low, high,
                     constraints=_CONSTRAINTS.get(name, ''))


#: Every EstimatorConfig field, defaults from EstimatorConfig() (except the initial state).
ESTIMATOR_SPECS: tuple[ParamSpec, ...] = tuple(
    _estimator_spec(name) for name in EstimatorConfig.__dataclass_fields__ if name != 'extra')

NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('inertial_frame_id', _S, 'inertial',
              'frame_id of /satphase/attitude (the inertial frame).', read_only=True),
    ParamSpec('qos_depth', _I, 5000,
              'History depth (messages) of the telemetry subscriptions and output publishers '
              '(5000 = 1 s of backlog at 5 kHz).',
              1, 1000000, read_only=True),
    ParamSpec('qos_reliability', _S, 'reliable',
              "Reliability of telemetry and outputs: 'reliable' or 'best_effort'.",
              read_only=True, constraints="'reliable' or 'best_effort'"),
    ParamSpec('use_internal_momentum', _B, True,
              'Pair /satphase/inertia with /satphase/internal_momentum by stamp; false: '
              'L_o = 0 and each inertia message alone is a sample.', read_only=True),
    ParamSpec('max_pending', _I, DEFAULT_MAX_PENDING,
              'Most stamps (samples) held waiting for the partner half; beyond, the oldest '
              'is dropped as unpaired. Bounds how far one telemetry topic may run ahead of '
              'the other (1000 = 0.2 s at 5 kHz).', 1, 1000000, read_only=True),
    ParamSpec('pairing_timeout', _D, 1.0,
              'Wall-clock time, s, without any completed pair after which waiting halves are '
              "dropped as 'unpaired' (only counted; never fed to the physics).", 1e-3, 3600.0),
    ParamSpec('diagnostics_period', _D, 1.0, 'Period of /diagnostics, s.', 1e-2, 3600.0),
    ParamSpec('stale_timeout', _D, 2.0,
              'Wall-clock time, s, without telemetry after which /diagnostics warns.',
              1e-2, 86400.0),
    ParamSpec('closure_gap_warn', _D, 1e-3,
              'Loop closure gap, rad, above which a loop and /diagnostics warn.', 0.0, 10.0),
    ParamSpec('reset_on_time_jump', _B, False,
              "A stamp older than the last accepted one: true = reset and restart from that "
              "sample; false = reject it as 'out_of_order'."),
    ParamSpec('record_path', _S, '',
              "MCAP file to record the node's inputs and outputs to ('' = off).", read_only=True),
)

ALL_SPECS: dict[str, ParamSpec] = {s.name: s for s in ESTIMATOR_SPECS + NODE_SPECS}
ESTIMATOR_NAMES = tuple(s.name for s in ESTIMATOR_SPECS)
NODE_NAMES = tuple(s.name for s in NODE_SPECS)
QOS_RELIABILITIES = ('reliable', 'best_effort')


def normalise(name: str, value: Any) -> Any:
    """Plain Python value of a parameter (None/unset vectors -> [], arrays -> lists)."""
    spec = ALL_SPECS.get(name)
    if spec is not None and spec.type == _DA:
        return [] if value is None else [float(v) for v in value]
    return value


def estimator_config(values: Mapping[str, Any]) -> EstimatorConfig:
    """Validated EstimatorConfig of the estimator parameters in ``values``."""
    return EstimatorConfig.from_parameters(
        {k: normalise(k, values[k]) for k in ESTIMATOR_NAMES if k in values})


def check_node_parameter(name: str, value: Any) -> None:
    """Validate a node-only parameter beyond its declared range; raises ParameterError."""
    spec = ALL_SPECS[name]
    if name == 'qos_reliability' and value not in QOS_RELIABILITIES:
        raise ParameterError(name, f"must be 'reliable' or 'best_effort', got {value!r}")
    if spec.low is not None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(name, f'expected a number, got {value!r}')
        if not (math.isfinite(value) and spec.low <= value <= spec.high):
            raise ParameterError(name, f'must lie in [{spec.low}, {spec.high}], got {value!r}')


def validate(values: Mapping[str, Any]) -> EstimatorConfig:
    """Validate every parameter in ``values``; the EstimatorConfig, or ParameterError."""
    for name in NODE_NAMES:
        if name in values:
            check_node_parameter(name, values[name])
    return estimator_config(values)
