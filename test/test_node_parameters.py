"""The node's declared parameters: defaults equal config/*.yaml and EstimatorConfig."""

from __future__ import annotations

from pathlib import Path

import yaml

from satphase.core.config import PARAMETER_DESCRIPTIONS, EstimatorConfig
from satphase.nodes import node_parameters as npar
from satphase.nodes import telemetry_simulator as sim

ROOT = Path(__file__).resolve().parents[1]


def _yaml(name: str) -> dict:
    return yaml.safe_load((ROOT / 'config' / f'{name}.yaml').read_text())[name]['ros__parameters']


def test_predictor_yaml_matches_declared_defaults():
    values = _yaml('attitude_predictor')
    assert set(values) == set(npar.ALL_SPECS)
    for name, spec in npar.ALL_SPECS.items():
        assert npar.normalise(name, values[name]) == npar.normalise(name, spec.default), name
    # The yaml is a valid configuration, and equals EstimatorConfig's defaults but the state.
    config = npar.validate(values)
    defaults = EstimatorConfig()
    for name in EstimatorConfig.__dataclass_fields__:
        if name not in ('extra', 'initial_angular_velocity'):
            assert getattr(config, name) == getattr(defaults, name), name


def test_every_estimator_field_is_declared_with_its_description():
    fields = {f for f in EstimatorConfig.__dataclass_fields__ if f != 'extra'}
    assert fields == set(npar.ESTIMATOR_NAMES)
    for name in fields:
        d = npar.ALL_SPECS[name].descriptor()
        assert d.description == PARAMETER_DESCRIPTIONS[name]
    for spec in npar.ALL_SPECS.values():
        d = spec.descriptor()
        assert d.description
        if spec.low is not None:
            assert d.floating_point_range or d.integer_range, spec.name
    for name in ('inertial_frame_id', 'qos_depth', 'qos_reliability', 'record_path',
                 'use_internal_momentum'):
        assert npar.ALL_SPECS[name].read_only


def test_simulator_yaml_matches_declared_defaults():
    values = _yaml('telemetry_simulator')
    specs = {s.name: s for s in sim.SPECS}
    assert set(values) == set(specs)
    for name, spec in specs.items():
        assert values[name] == spec.default, name
