"""The parameter table: one source for EstimatorConfig, descriptors, replay names and YAML."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python

from satphase.core.config import ESTIMATOR_NAMES, EstimatorConfig, validate_parameters
from satphase.core.parameters import (NODE_NAME, PREDICTOR_PARAMETERS, SIMULATOR_NODE_NAME,
                                      SIMULATOR_PARAMETERS, check_names, check_node_names,
                                      defaults, names_of, predictor_spec)
from satphase.errors import ParameterError
from satphase.io.parameter_file import load_parameter_file
from satphase.nodes.node_parameters import RECORDED_NAMES, descriptor

ROOT = Path(__file__).resolve().parents[1]


def _yaml(name: str) -> dict[str, Any]:
    return yaml.safe_load((ROOT / 'config' / f'{name}.yaml').read_text())[name]['ros__parameters']


def test_predictor_yaml_holds_exactly_the_table_defaults():
    values = _yaml('attitude_predictor')
    assert set(values) == set(RECORDED_NAMES)
    for name, value in values.items():
        assert value == predictor_spec(name).default, name
    assert validate_parameters(values) == EstimatorConfig()


def test_simulator_yaml_holds_exactly_the_table_defaults():
    values = _yaml('telemetry_simulator')
    specs = {s.name: s for s in SIMULATOR_PARAMETERS}
    assert set(values) == set(specs)
    for name, spec in specs.items():
        assert values[name] == spec.default, name


def test_estimator_config_fields_are_the_estimator_layer():
    fields = [f for f in EstimatorConfig.__dataclass_fields__ if f != 'extra']
    assert fields == list(ESTIMATOR_NAMES)
    for name in fields:
        assert getattr(EstimatorConfig(), name) == predictor_spec(name).check(
            predictor_spec(name).default)


def test_descriptors_come_from_the_table():
    for spec in PREDICTOR_PARAMETERS + SIMULATOR_PARAMETERS:
        d = descriptor(spec)
        assert d.name == spec.name and d.description.startswith(spec.description)
        assert d.read_only == spec.read_only
        if spec.low is not None and spec.high is not None and spec.kind == 'double':
            assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) \
                == (spec.low, spec.high)
        if spec.low is not None and spec.high is not None and spec.kind == 'integer':
            assert (d.integer_range[0].from_value, d.integer_range[0].to_value) \
                == (spec.low, spec.high)
    for name in ('inertial_frame_id', 'qos_depth', 'qos_reliability', 'record_path',
                 'use_internal_momentum', 'max_pending'):
        assert predictor_spec(name).read_only


@pytest.mark.parametrize('name, bad', [
    ('integration_tolerance', 1.0), ('integration_tolerance', 'small'), ('max_substeps', 0),
    ('max_substeps', 2.5), ('integrator', 'euler'), ('qos_reliability', 'sometimes'),
    ('closure_gap_warn', -1.0), ('reset_on_time_jump', 'yes'), ('inertial_frame_id', ''),
    ('initial_attitude', [0.0, 0.0, 1.0]), ('initial_attitude', [0.0, 0.0, 0.0, 2.0]),
    ('interpolation_lookahead', 7), ('pairing_timeout', 0.0), ('rate', -1.0),
])
def test_every_rule_names_its_parameter(name, bad):
    with pytest.raises(ParameterError, match=f"'{name}'"):
        validate_parameters({**defaults('estimator', 'pipeline', 'node'), name: bad})


def test_unknown_names_are_refused_and_layers_accepted():
    with pytest.raises(ParameterError, match='integratr'):
        check_names({'integratr': 'dop853'})
    # Node, simulation and rclpy's own names are accepted (one file serves node and replay).
    check_names({'qos_depth': 5, 'scenario': 'rigid', 'rate': 20.0, 'use_sim_time': False})


def test_node_overrides_are_checked_against_the_table():
    layers = ('estimator', 'pipeline', 'node')
    # Every name of the node's layers and rclpy's own pass.
    check_node_names(names_of(*layers) + ('use_sim_time', 'start_type_description_service'),
                     NODE_NAME, PREDICTOR_PARAMETERS, layers)
    check_node_names(names_of('node', table=SIMULATOR_PARAMETERS) + ('use_sim_time',),
                     SIMULATOR_NODE_NAME, SIMULATOR_PARAMETERS, ('node',))
    with pytest.raises(ParameterError, match="'integration_tolerence': not a parameter of "
                       "attitude_predictor .did you mean 'integration_tolerance'.*also unknown: "
                       "zzz"):
        check_node_names(['qos_depth', 'integration_tolerence', 'zzz'], NODE_NAME,
                         PREDICTOR_PARAMETERS, layers)
    # The other node's names (and the predictor's simulation layer) say whose they are.
    with pytest.raises(ParameterError, match="'scenario'.*a parameter of telemetry_simulator"):
        check_node_names(['scenario'], NODE_NAME, PREDICTOR_PARAMETERS, layers)
    with pytest.raises(ParameterError, match="'max_substeps'.*a parameter of attitude_predictor"):
        check_node_names(['max_substeps'], SIMULATOR_NODE_NAME, SIMULATOR_PARAMETERS, ('node',))


# --------------------------------------------------------------------------- parameter files
_FILES = {
    'node key': 'attitude_predictor:\n  ros__parameters:\n    integrator: dopri5\n',
    'slash node key': '/attitude_predictor:\n  ros__parameters:\n    max_substeps: 7\n',
    'wildcard then node': ('/**:\n  ros__parameters:\n    integrator: dop853\n'
                           '    max_substeps: 3\n'
                           'attitude_predictor:\n  ros__parameters:\n    max_substeps: 9\n'),
    'wildcard only': '/**:\n  ros__parameters:\n    closure_gap_warn: 0.5\n',
    'other node ignored': ('telemetry_simulator:\n  ros__parameters:\n    rate: 5.0\n'
                           '/**:\n  ros__parameters:\n    stale_timeout: 3.0\n'),
    'namespaced': '/ns/attitude_predictor:\n  ros__parameters:\n    integrator: dopri5\n',
    'nested values': ('attitude_predictor:\n  ros__parameters:\n'
                      '    initial_attitude: [0.0, 0.0, 0.0, 1.0]\n    group:\n      a: 1\n'),
}


def _rclpy(path: Path, key: str | None) -> dict[str, Any]:
    params = parameter_dict_from_yaml_file(str(path), use_wildcard=True,
                                           target_nodes=[key] if key else None)
    return {name: parameter_value_to_python(msg.value) for name, msg in params.items()}


@pytest.mark.parametrize('case', sorted(_FILES))
def test_parameter_files_read_as_rclpy_reads_them(tmp_path, case):
    """satphase's reader against rclpy's own parser, per node section rclpy can select.

    rclpy.parameter.parameter_dict_from_yaml_file selects top-level keys by exact name and
    '/**' as the wildcard; satphase resolves the section of one node (name + namespace) as
    rcl's --params-file does. They agree wherever a key names that node.
    """
    path = tmp_path / 'params.yaml'
    path.write_text(_FILES[case])
    tree = yaml.safe_load(_FILES[case])
    keys = [k for k in tree if k.strip('/').split('/')[-1] == 'attitude_predictor']
    for key in keys or [None]:
        namespace = '/' + '/'.join(key.strip('/').split('/')[:-1]) if key else '/'
        ours = load_parameter_file(path, namespace=namespace)
        if key is not None:
            theirs = _rclpy(path, key)
        else:   # no section of this node: the wildcard alone applies
            theirs = _rclpy(path, '/**') if '/**' in tree else {}
        assert ours == theirs, (case, key)


def test_sections_for_other_namespaces_do_not_apply(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/ns/attitude_predictor:\n  ros__parameters:\n    max_substeps: 5\n'
                    '/**:\n  ros__parameters:\n    integrator: dopri5\n')
    # rcl: '/ns/attitude_predictor' is the node in /ns only; the root node gets '/**'.
    assert load_parameter_file(path) == {'integrator': 'dopri5'}
    assert load_parameter_file(path, namespace='/ns') == {'integrator': 'dopri5',
                                                          'max_substeps': 5}
    # Nested namespace form (rcl accepts it; rclpy's helper only reads top-level keys).
    path.write_text('ns:\n  attitude_predictor:\n    ros__parameters:\n      max_substeps: 4\n')
    assert load_parameter_file(path, namespace='/ns') == {'max_substeps': 4}
    with pytest.raises(ParameterError, match='no .ros__parameters. section for node'):
        load_parameter_file(path)
