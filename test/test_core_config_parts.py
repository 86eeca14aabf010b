"""Parameter validation and the part-trajectory telemetry helper."""
import numpy as np
import pytest

from satphase.core.config import EstimatorConfig
from satphase.core.parts import parts_telemetry, samples_from_parts
from satphase.errors import ParameterError


@pytest.mark.parametrize('params,name', [
    ({'initial_angular_velocity': [], 'angular_momentum': []}, 'initial_angular_velocity'),
    ({'initial_angular_velocity': []}, 'initial_angular_velocity'),
    ({'initial_angular_velocity': [0, 0, 1], 'angular_momentum': [0, 0, 1]},
     'initial_angular_velocity'),
    ({'initial_angular_velocity': [0, 1]}, 'initial_angular_velocity'),
    ({'angular_momentum': [0, 'x', 1]}, 'angular_momentum'),
    ({'angular_momentum': [0, 0, 1], 'initial_attitude': [0, 0, 0, 2]}, 'initial_attitude'),
    ({'angular_momentum': [0, 0, 1], 'integration_tolerance': 0.0}, 'integration_tolerance'),
    ({'angular_momentum': [0, 0, 1], 'interpolation_order': 11}, 'interpolation_order'),
    ({'angular_momentum': [0, 0, 1], 'interpolation_order': 4, 'interpolation_lookahead': 3},
     'interpolation_lookahead'),
    ({'angular_momentum': [0, 0, 1], 'integrator': 'euler'}, 'integrator'),
])
def test_invalid_parameters_name_the_parameter(params, name):
    with pytest.raises(ParameterError) as info:
        EstimatorConfig.from_parameters(params)
    assert info.value.name == name and name in str(info.value)


def test_parameters_round_trip():
    config = EstimatorConfig.from_parameters({'angular_momentum': [0.0, 0.5, 1.0],
                                              'interpolation_order': 6})
    again = EstimatorConfig.from_parameters(config.to_parameters())
    assert again == config


def test_single_mass_on_circle_matches_hand_calculation():
    # one 2 kg mass at radius 0.5 m in the xy plane, angular rate 0.4 rad/s, no base:
    # about its own CM a point mass has zero inertia and zero internal momentum; with a
    # 6 kg base at the origin the CM sits at r m/(m+M) from the origin.
    m, big, r, w = 2.0, 6.0, 0.5, 0.4
    t = np.linspace(0.0, 10.0, 11)
    pos = np.stack([r * np.cos(w * t), r * np.sin(w * t), 0 * t], -1)[:, None, :]
    vel = np.stack([-r * w * np.sin(w * t), r * w * np.cos(w * t), 0 * t], -1)[:, None, :]
    inertia, internal = parts_telemetry([m], pos, vel, base_mass=big)
    reduced = m * big / (m + big)            # two-body reduced mass
    np.testing.assert_allclose(inertia[:, 2, 2], reduced * r * r, rtol=1e-14)
    np.testing.assert_allclose(internal[:, 2], reduced * r * r * w, rtol=1e-14)
    np.testing.assert_allclose(internal[:, :2], 0.0, atol=1e-15)


def test_samples_from_measured_positions_estimate_velocities():
    m, r, w = 0.5, 0.4, 0.3
    stamps = [k * 10_000_000 for k in range(200)]
    t = np.array(stamps) * 1e-9
    pos = np.stack([r * np.cos(w * t), r * np.sin(w * t), 0.3 + 0 * t], -1)[:, None, :]
    samples = samples_from_parts(stamps, [m], pos, base_mass=10.0,
                                 base_inertia=np.diag([1.0, 2.0, 2.5]))
    vel = np.stack([-r * w * np.sin(w * t), r * w * np.cos(w * t), 0 * t], -1)[:, None, :]
    _, exact = parts_telemetry([m], pos, vel, base_mass=10.0,
                               base_inertia=np.diag([1.0, 2.0, 2.5]))
    estimated = np.array([s.internal_momentum for s in samples])
    assert np.abs(estimated[2:-2] - exact[2:-2]).max() < 1e-10   # 4th-order differences
    assert np.abs(estimated - exact).max() < 1e-6                 # 2nd-order edges
