"""The parameter table: every parameter satphase takes, declared once, ROS-free.

Each :class:`ParameterSpec` gives a parameter's name, kind, default, range or choices, unit,
description, read-only flag and the layer that uses it. Everything else is derived from it:

* :class:`satphase.core.config.EstimatorConfig` checks its fields with :meth:`ParameterSpec.check`
  and takes its defaults from here;
* the nodes' ``ParameterDescriptor`` s (:mod:`satphase.nodes.node_parameters`);
* the names ``satphase replay`` accepts (:func:`check_names`);
* ``config/*.yaml`` is tested to hold exactly these defaults.

Layers:

* ``estimator``: the physics, fields of ``EstimatorConfig`` (run-time changes take effect at
  the next reset);
* ``pipeline``: rules of :mod:`satphase.core.pipeline` and the output encoding, shared by the
  live node and the replay (so the replay honours them too);
* ``node``: the live node only (QoS, wall-clock timing, recording); the replay accepts and
  ignores them, so one parameter file serves both;
* ``simulation``: settings ``satphase simulate`` stores next to the estimator's in a bag;
* ``ros``: declared by rclpy itself on every node.

Standard library only.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal

from satphase.errors import ParameterError, UsageError

__all__ = [
    'KINDS', 'LAYERS', 'MEASURED_SIMULATION_NAMES', 'NODE_NAME', 'PAIRED_INITIAL_STATE',
    'OVERRIDE_LAYERS', 'PREDICTOR_PARAMETERS', 'ROS_NAMES', 'SIMULATOR_NODE_NAME',
    'SIMULATOR_PARAMETERS', 'TOLERATED_NAMES', 'Kind', 'Layer', 'ParameterSpec', 'check_names',
    'check_node_names', 'check_override_names',
    'closest_name', 'defaults', 'names_of', 'predictor_spec', 'UNCERTAINTY_NAMES',
]

Kind = Literal['double', 'integer', 'string', 'bool', 'double_array']
Layer = Literal['estimator', 'pipeline', 'node', 'simulation', 'ros']
KINDS: Final = ('double', 'integer', 'string', 'bool', 'double_array')
LAYERS: Final = ('estimator', 'pipeline', 'node', 'simulation', 'ros')

#: Node whose ``ros__parameters`` section a parameter file is read for.
NODE_NAME: Final = 'attitude_predictor'
SIMULATOR_NODE_NAME: Final = 'telemetry_simulator'
#: The two ways to give the initial state: exactly one is non-empty.
PAIRED_INITIAL_STATE: Final = ('initial_angular_velocity', 'angular_momentum')

_KIND_WORDS: Final[dict[str, str]] = {
    'double': 'a number', 'integer': 'an integer', 'string': 'a string',
    'bool': 'true or false', 'double_array': 'a list of numbers'}


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter.

    Attributes
    ----------
    name, kind, default, unit, description, layer
        What it is. ``default`` is a plain value (a list for ``double_array``; ``[]`` means
        unset).
    low, high
        Inclusive range of a number, or None.
    choices
        Allowed values of a string (empty: any).
    lengths
        Allowed lengths of a ``double_array`` (0 = unset).
    non_empty
        A string that must not be empty.
    read_only
        Fixed at the node's start-up.
    constraints
        Further rules in words (the descriptor's ``additional_constraints``).
    """

    name: str
    kind: Kind
    default: Any
    unit: str
    description: str
    layer: Layer
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    lengths: tuple[int, ...] = ()
    non_empty: bool = False
    read_only: bool = False
    constraints: str = ''

    def check(self, value: Any) -> Any:
        """The value as its kind's plain Python type, or :class:`ParameterError`.

        double -> float, integer -> int, string -> str, bool -> bool, double_array -> a tuple
        of floats (None or ``[]`` -> ``()``: unset, where length 0 is allowed).
        """
        kind = self.kind
        if kind == 'double' or kind == 'integer':
            return self._number(value)
        if kind == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(self.name, f'expected true or false, got {value!r}')
            return value
        if kind == 'string':
            if not isinstance(value, str):
                raise ParameterError(self.name, f'expected a string, got {value!r}')
            if self.non_empty and not value:
                raise ParameterError(self.name, f'expected a non-empty string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ParameterError(self.name, f'must be one of {self.choices}, got {value!r}')
            return value
        return self._array(value)

    def _number(self, value: Any) -> float | int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(self.name, f'expected {_KIND_WORDS[self.kind]}, got {value!r}')
        if self.kind == 'integer' and (not math.isfinite(value) or int(value) != value):
            raise ParameterError(self.name, f'expected an integer, got {value!r}')
        low = -math.inf if self.low is None else self.low
        high = math.inf if self.high is None else self.high
        if not (low <= value <= high) or not math.isfinite(value):
            raise ParameterError(self.name, f'must lie in [{self.low}, {self.high}], '
                                 f'got {value!r}')
        return int(value) if self.kind == 'integer' else float(value)

    def _array(self, value: Any) -> tuple[float, ...]:
        if value is None:
            value = []
        want = ' or '.join(str(n) for n in self.lengths if n) or 'some'
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ParameterError(self.name, f'expected a list of {want} numbers, got {value!r}')
        if len(value) not in self.lengths:
            raise ParameterError(self.name,
                                 f'expected {want} numbers, got {len(value)}: {list(value)!r}')
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise ParameterError(self.name, f'expected numbers, got {item!r}')
            if not math.isfinite(item):
                raise ParameterError(self.name, f'values must be finite, got {item!r}')
            out.append(float(item))
        return tuple(out)


def _spec(name: str, kind: Kind, default: Any, unit: str, layer: Layer, description: str,
          **rules: Any) -> ParameterSpec:
    return ParameterSpec(name, kind, default, unit, description, layer, **rules)


#: The attitude predictor's parameters (node ``attitude_predictor``; ``satphase replay``).
PREDICTOR_PARAMETERS: Final[tuple[ParameterSpec, ...]] = (
    # ------------------------------------------------------------------ estimator
    _spec('initial_attitude', 'double_array', [0.0, 0.0, 0.0, 1.0], '', 'estimator',
          'Attitude at the first sample, unit quaternion [x, y, z, w], body reference frame '
          'to inertial.', lengths=(4,), constraints='4 numbers, unit norm'),
    _spec('initial_angular_velocity', 'double_array', [0.0, 0.0, 1.0], 'rad/s', 'estimator',
          'Body angular velocity at the first sample [wx, wy, wz], rad/s, body frame. Exactly '
          'one of this and angular_momentum; [] = unset.',
          lengths=(0, 3), constraints='3 numbers or [] (unset)'),
    _spec('angular_momentum', 'double_array', [], 'kg m^2/s', 'estimator',
          'Spatial angular momentum L [Lx, Ly, Lz], kg m^2/s, inertial frame. Exactly one of '
          'this and initial_angular_velocity; [] = unset.',
          lengths=(0, 3), constraints='3 numbers or [] (unset)'),
    _spec('integrator', 'string', 'auto', '', 'estimator',
          "Lie-group Runge-Kutta-Munthe-Kaas tableau: 'dop853' (order 8), 'dopri5' (order 5) "
          "or 'auto' (dopri5 on intervals turning the body < 0.02 rad, else dop853).",
          choices=('auto', 'dop853', 'dopri5'), constraints='one of auto, dop853, dopri5'),
    _spec('kernel', 'string', 'auto', '', 'estimator',
          "RKMK step kernel: 'compiled' (the C extension), 'python' (the reference; same "
          "results, slower) or 'auto' (compiled if built, else python with a notice).",
          choices=('auto', 'compiled', 'python'), constraints='one of auto, compiled, python'),
    _spec('integration_tolerance', 'double', 1e-12, 'rad', 'estimator',
          'Local error bound per substep on the attitude increment, rad.', low=1e-15, high=1e-2),
    _spec('max_substeps', 'integer', 5000, '', 'estimator',
          'Most adaptive substeps inside one telemetry interval (a guard).', low=1, high=10**7),
    _spec('interpolation_order', 'integer', 8, '', 'estimator',
          'Samples in the interpolation stencil of I^-1(t), L_o(t): the order of accuracy '
          '(2 = linear).', low=2, high=10),
    _spec('interpolation_lookahead', 'integer', 0, 'samples', 'estimator',
          'Future samples the interpolation may use (0 = causal; outputs are delayed by this '
          'many samples).', low=0, high=8, constraints='at most interpolation_order - 2'),
    _spec('triangle_tolerance', 'double', 1e-9, '', 'estimator',
          'Relative slack allowed in the triangle inequality of the principal moments.',
          low=0.0, high=0.5),
    _spec('loop_closure_fraction', 'double', 0.25, '', 'estimator',
          'A return of Pi closes a loop only if its gap is below this fraction of the largest '
          'distance from the loop start so far.', low=1e-6, high=1.0),
    _spec('open_arc_periods', 'double', 1.5, 'periods', 'estimator',
          'A loop not closed after this many periods (summed over the loop: int dt / T) ends '
          'as an open arc and the next loop starts there. T is the period of the orbit of Pi '
          'with I and L_o frozen at their current values: the rigid body closed form where '
          '|L_o| <= internal_momentum_zero, else the frozen gyrostat orbit integrated to its '
          'first return (re-evaluated once I, L_o or H move by 1e-2). Loops close within '
          '0.59 to 1.02 such periods on every scenario; a count well above one means Pi no '
          'longer comes back near its start.',
          low=1.0, high=1e9),
    _spec('internal_momentum_zero', 'double', 0.0, 'kg m^2/s', 'estimator',
          "|L_o| (kg m^2/s) at or below which L_o counts as zero, so the paper's phase bounds "
          'apply.', low=0.0, high=1e300),
    # the uncertainty (issue 22): stated 1-sigma noise levels; all 0 = no covariance
    _spec('inertia_noise', 'double', 0.0, 'kg m^2', 'estimator',
          'Telemetry noise: 1-sigma of each of the six inertia entries of each sample, white '
          'and independent between samples (0 = none stated). Any of the five noise levels '
          'above 0 publishes /satphase/imu with the covariance they cause.',
          low=0.0, high=1e300),
    _spec('internal_momentum_noise', 'double', 0.0, 'kg m^2/s', 'estimator',
          'Telemetry noise: 1-sigma of each L_o component of each sample, white (0 = none '
          'stated).', low=0.0, high=1e300),
    _spec('initial_attitude_sigma', 'double', 0.0, 'rad', 'estimator',
          '1-sigma per body axis of the error of initial_attitude (the rotation vector d of '
          'R_true = R_given exp(hat d)), rad (0 = none stated).', low=0.0, high=math.pi),
    _spec('initial_angular_velocity_sigma', 'double', 0.0, 'rad/s', 'estimator',
          '1-sigma per body axis of the error of initial_angular_velocity, rad/s (used when '
          'the initial state is that body rate).', low=0.0, high=1e300),
    _spec('angular_momentum_sigma', 'double', 0.0, 'kg m^2/s', 'estimator',
          '1-sigma per inertial component of the error of angular_momentum, kg m^2/s (used '
          'when the initial state is that spatial momentum).', low=0.0, high=1e300),
    # ------------------------------------------------------------------ pipeline (node + replay)
    _spec('inertial_frame_id', 'string', 'inertial', '', 'pipeline',
          'frame_id of /satphase/attitude (the inertial frame).', non_empty=True,
          read_only=True),
    _spec('use_internal_momentum', 'bool', True, '', 'pipeline',
          'Pair /satphase/inertia with /satphase/internal_momentum by stamp; false: L_o = 0 '
          'and each inertia message alone is a sample.', read_only=True),
    _spec('max_pending', 'integer', 1000, 'stamps', 'pipeline',
          'Most stamps (samples) held waiting for the partner half; beyond, the oldest is '
          'dropped as unpaired. Bounds how far one telemetry topic may run ahead of the other '
          '(1000 = 0.2 s at 5 kHz).', low=1, high=1000000, read_only=True),
    _spec('closure_gap_warn', 'double', 1e-3, 'rad', 'pipeline',
          'Loop closure gap, rad, above which a loop and /diagnostics warn.', low=0.0,
          high=10.0),
    _spec('reset_on_time_jump', 'bool', False, '', 'pipeline',
          "A stamp older than the last accepted one: true = reset and restart from that "
          "sample; false = reject it as 'out_of_order'."),
    _spec('attitude_residual_warn', 'double', 1e-3, 'rad', 'pipeline',
          'Angle, rad, of an attitude residual (/satphase/measured_attitude against the '
          'prediction) above which /diagnostics warns (with a noise stated, the floor: it '
          'warns only beyond residual_warn_sigmas too).', low=0.0, high=10.0),
    _spec('phase_residual_warn', 'double', 1e-3, 'rad', 'pipeline',
          '|theta_measured - theta_m|, rad, of a loop above which its /satphase/loop_check '
          'and /diagnostics warn (with a noise stated, the floor: it warns only beyond '
          'residual_warn_sigmas too).', low=0.0, high=10.0),
    _spec('measured_attitude_noise', 'double', 0.0, 'rad', 'pipeline',
          "The star tracker's noise as the check takes it: 1-sigma, rad per body axis, of "
          'the rotation vector of each /satphase/measured_attitude (white, independent '
          'between measurements; 0 = none stated). Any noise stated makes the residuals a '
          'test of significance: each is reported with its combined sigma (prediction plus '
          'measurement) and warns above residual_warn_sigmas times it, and above its '
          'absolute threshold (the floor).', low=0.0, high=1.0),
    _spec('residual_warn_sigmas', 'double', 5.0, 'sigmas', 'pipeline',
          'An attitude residual or phase_residual warns only beyond this many of its combined '
          'sigmas (the attitude residual: outside that multiple of its 1-sigma ellipsoid), '
          'and above its absolute threshold; no effect while no noise is stated.',
          low=0.0, high=1e6),
    _spec('use_measured_attitude', 'bool', True, '', 'pipeline',
          'Check the prediction against /satphase/measured_attitude; false: that topic is '
          'not read, and the estimator keeps no substeps for it (its compiled fast path '
          'runs: about ten times cheaper per sample).', read_only=True),
    _spec('measured_attitude_history', 'double', 5.0, 's', 'pipeline',
          'Prediction kept, s, to evaluate measured attitudes arriving late; an older '
          "measurement is rejected as 'not_covered'.", low=0.01, high=3600.0, read_only=True),
    # ------------------------------------------------------------------ node only
    _spec('qos_depth', 'integer', 5000, 'messages', 'node',
          'History depth (messages) of the telemetry subscriptions and output publishers '
          '(5000 = 1 s of backlog at 5 kHz).', low=1, high=1000000, read_only=True),
    _spec('qos_reliability', 'string', 'reliable', '', 'node',
          "Reliability of telemetry and outputs: 'reliable' or 'best_effort'.",
          choices=('reliable', 'best_effort'), read_only=True,
          constraints="'reliable' or 'best_effort'"),
    _spec('pairing_timeout', 'double', 1.0, 's', 'node',
          'Wall-clock time, s, without any completed pair after which waiting halves are '
          "dropped as 'unpaired' (only counted; never fed to the physics).",
          low=1e-3, high=3600.0),
    _spec('diagnostics_period', 'double', 1.0, 's', 'node', 'Period of /diagnostics, s.',
          low=1e-2, high=3600.0),
    _spec('stale_timeout', 'double', 2.0, 's', 'node',
          'Wall-clock time, s, without telemetry after which /diagnostics warns.',
          low=1e-2, high=86400.0),
    _spec('record_path', 'string', '', '', 'node',
          "MCAP file to record the node's inputs, outputs and events to ('' = off).",
          read_only=True),
    # ------------------------------------------------------------------ stored by simulate
    _spec('scenario', 'string', '', '', 'simulation',
          'Scenario a simulated bag was made from (satphase.core.scenarios).'),
    _spec('rate', 'double', 20.0, 'Hz', 'simulation', 'Telemetry rate of a simulated bag, Hz.',
          low=0.0),
    _spec('duration', 'double', 120.0, 's', 'simulation', 'Span of a simulated bag, s.',
          low=0.0),
    # ------------------------------------------------------------------ declared by rclpy
    _spec('use_sim_time', 'bool', False, '', 'ros', 'rclpy: use the /clock topic.'),
    _spec('start_type_description_service', 'bool', True, '', 'ros',
          'rclpy: offer the ~/get_type_description service.'),
)

#: The telemetry simulator node's parameters (node only).
SIMULATOR_PARAMETERS: Final[tuple[ParameterSpec, ...]] = (
    _spec('scenario', 'string', 'antenna_axis3', '', 'node',
          'Scenario name (satphase.core.scenarios.SCENARIO_NAMES).', read_only=True),
    _spec('scenario_overrides', 'string', '', '', 'node',
          "Scenario settings overriding its defaults, as a YAML mapping ('' = none).",
          read_only=True),
    _spec('rate', 'double', 100.0, 'Hz', 'node', 'Telemetry sample rate, Hz.',
          low=1e-3, high=1e6, read_only=True),
    _spec('duration', 'double', 0.0, 's', 'node',
          "Scenario time span to publish, s (0 = the scenario's default_duration, "
          'satphase.core.scenarios: at least two full loops).',
          low=0.0, high=1e7, read_only=True),
    _spec('speed', 'double', 1.0, '', 'node',
          'Playback speed factor: 1 = real time, N = N x faster, 0 = as fast as possible.',
          low=0.0, high=1e9, read_only=True),
    _spec('start_stamp_ns', 'integer', 0, 'ns', 'node',
          'Stamp of the first sample, integer ns since the epoch (0 = the node clock at '
          'start, rounded down to a whole ms).', low=0, high=2**62, read_only=True),
    _spec('frame_id', 'string', 'body', '', 'node',
          'frame_id of the telemetry (the body reference frame).', read_only=True),
    _spec('inertial_frame_id', 'string', 'inertial', '', 'node',
          'frame_id of the truth attitude.', read_only=True),
    _spec('publish_truth', 'bool', True, '', 'node',
          'Publish /satphase/truth/attitude where the scenario gives truth.', read_only=True),
    _spec('use_internal_momentum', 'bool', True, '', 'node',
          'Publish /satphase/internal_momentum (false: inertia only).', read_only=True),
    _spec('qos_depth', 'integer', 1000, 'messages', 'node',
          'History depth of the publishers, messages.', low=1, high=1000000, read_only=True),
    _spec('qos_reliability', 'string', 'reliable', '', 'node',
          "'reliable' or 'best_effort'.", choices=('reliable', 'best_effort'), read_only=True),
    _spec('wait_for_subscribers', 'double', 10.0, 's', 'node',
          'Wait up to this long, s, for min_subscribers on each telemetry topic before '
          'publishing (0 = do not wait).', low=0.0, high=3600.0, read_only=True),
    _spec('min_subscribers', 'integer', 1, '', 'node',
          'Subscribers each telemetry topic (/satphase/inertia, /satphase/internal_momentum, '
          '/satphase/measured_attitude) must have before publishing starts: 2 for a predictor '
          'and a recorder, so both get the first sample; waits at most wait_for_subscribers.',
          low=0, high=1000, read_only=True),
    _spec('linger', 'double', 1.0, 's', 'node',
          'Time, s, to stay up after the last sample so reliable subscribers get everything.',
          low=0.0, high=3600.0, read_only=True),
    # ------------------------------------------------------------------ measured attitude
    # Also accepted by `satphase simulate -p` (MEASURED_SIMULATION_NAMES).
    _spec('measured_attitude_rate', 'double', 0.0, 'Hz', 'node',
          'Rate, Hz, of /satphase/measured_attitude made from the truth (0 = none).',
          low=0.0, high=1e6, read_only=True),
    _spec('measured_attitude_noise', 'double', 1e-5, 'rad', 'node',
          'Measurement noise: standard deviation, rad per axis, of a body-frame rotation '
          'vector drawn per measurement.', low=0.0, high=1.0, read_only=True),
    _spec('measured_attitude_bias', 'double_array', [0.0, 0.0, 0.0], 'rad', 'node',
          'Constant body-frame rotation vector, rad, applied to every measurement.',
          lengths=(3,), read_only=True, constraints='3 numbers'),
    _spec('measured_attitude_seed', 'integer', 1, '', 'node',
          'Seed of the measurement noise (the same seed gives the same noise).',
          low=0, high=2**31 - 1, read_only=True),
    _spec('anomaly_stop_time', 'double', -1.0, 's', 'node',
          'Anomaly: from this time, s after the first sample, the measured attitude follows a '
          'body whose deformation stopped there while the telemetry reports it going on '
          '(e.g. a boom stopping halfway); negative = no anomaly.',
          low=-1.0, high=1e7, read_only=True),
)

#: The simulator parameters of the measured attitude (``satphase simulate -p`` takes them).
MEASURED_SIMULATION_NAMES: Final = ('measured_attitude_rate', 'measured_attitude_noise',
                                    'measured_attitude_bias', 'measured_attitude_seed',
                                    'anomaly_stop_time')

_PREDICTOR: Final[dict[str, ParameterSpec]] = {s.name: s for s in PREDICTOR_PARAMETERS}

#: The stated noise levels of issue 22 (estimator layer): any of them above 0 makes the
#: pipeline propagate the covariance of every state (satphase.core.uncertainty).
UNCERTAINTY_NAMES: Final = ('inertia_noise', 'internal_momentum_noise', 'initial_attitude_sigma',
                            'initial_angular_velocity_sigma', 'angular_momentum_sigma')


def predictor_spec(name: str) -> ParameterSpec:
    """The predictor parameter ``name`` (KeyError if there is none)."""
    return _PREDICTOR[name]


def names_of(*layers: Layer, table: Sequence[ParameterSpec] = PREDICTOR_PARAMETERS
             ) -> tuple[str, ...]:
    """Names of ``table`` in the given layers, in table order."""
    return tuple(s.name for s in table if s.layer in layers)


def defaults(*layers: Layer, table: Sequence[ParameterSpec] = PREDICTOR_PARAMETERS
             ) -> dict[str, Any]:
    """name -> default of ``table``'s parameters in ``layers`` (copies of lists)."""
    return {s.name: (list(s.default) if isinstance(s.default, list) else s.default)
            for s in table if s.layer in layers}


#: Every name ``satphase replay`` accepts: the predictor's, in any layer.
TOLERATED_NAMES: Final[frozenset[str]] = frozenset(_PREDICTOR)


def closest_name(name: str, names: Sequence[str]) -> str | None:
    """The one of ``names`` closest to a misspelled ``name`` (None if none is close)."""
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    return close[0] if close else None


#: rclpy's own parameters, declared on every node (so any node accepts them).
ROS_NAMES: Final = names_of('ros')


def check_node_names(names: Sequence[str], node: str, table: Sequence[ParameterSpec],
                     layers: Sequence[Layer]) -> None:
    """ParameterError naming the first of ``names`` (a node's parameter overrides) that is
    neither one of ``table``'s parameters of ``layers`` nor one of rclpy's own
    (:data:`ROS_NAMES`), with the closest valid name; the others unknown are listed too."""
    valid = names_of(*layers, table=table) + ROS_NAMES
    unknown = [name for name in names if name not in valid]
    if not unknown:
        return
    name = unknown[0]
    owners = [owner for owner, names_there in (
        (NODE_NAME, names_of('estimator', 'pipeline', 'node')),
        (SIMULATOR_NODE_NAME, names_of('node', table=SIMULATOR_PARAMETERS)))
        if name in names_there and owner != node]
    close = closest_name(name, valid)
    if owners:
        hint = f'it is a parameter of {owners[0]}'
    elif close is not None:
        hint = f"did you mean '{close}'?"
    else:
        hint = f"its parameters: {', '.join(valid)}"
    also = f"; also unknown: {', '.join(unknown[1:])}" if len(unknown) > 1 else ''
    raise ParameterError(name, f'not a parameter of {node} ({hint}){also}')


def check_names(parameters: Mapping[str, Any]) -> None:
    """ParameterError for the first name that is no predictor parameter."""
    for name in parameters:
        if name not in _PREDICTOR:
            known = ', '.join(names_of('estimator', 'pipeline', 'node'))
            raise ParameterError(name, f'unknown parameter (known: {known})')


#: The layers whose parameters ``satphase replay``, ``batch`` and ``report`` take as ``-p``
#: overrides: what decides a replay. (A parameter file may hold node-layer names too, so
#: one file serves the node and the replay.)
OVERRIDE_LAYERS: Final[tuple[Layer, ...]] = ('estimator', 'pipeline')
#: What a name of each other layer is, for the refusal of a ``-p`` override.
_LAYER_WORDS: Final[dict[str, str]] = {
    'node': 'of the live node attitude_predictor only: QoS, wall-clock timing, recording',
    'simulation': 'a setting satphase simulate stores in a bag; give it to satphase simulate',
    'ros': 'declared by rclpy on every node',
}


def check_override_names(names: Sequence[str],
                         layers: Sequence[Layer] = OVERRIDE_LAYERS) -> None:
    """UsageError for the first ``-p`` name outside ``layers``: saying which layer it
    belongs to, or, for an unknown name, the closest valid one."""
    allowed = names_of(*layers)
    for name in names:
        if name in allowed:
            continue
        spec = _PREDICTOR.get(name)
        takes = f"-p takes {' and '.join(layers)} parameters only"
        if spec is not None:
            raise UsageError(f"-p {name}: a {spec.layer}-layer parameter "
                             f"({_LAYER_WORDS.get(spec.layer, spec.layer)}); {takes}")
        close = closest_name(name, allowed)
        hint = f'; did you mean {close}?' if close else f' ({takes})'
        raise UsageError(f'-p {name}: unknown parameter{hint}')
