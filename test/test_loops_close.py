"""A loop's close (rules.loop_close, run by LoopRecord.close in the estimator's rule form) is
the arithmetic it replaced, bit for bit: CPython's sum() of three floats and
rotation.wrap_angle as the rules write them, and every numeric field of real events against
the formulas written with satphase.core.rotation, as LoopRecord.close had them."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from satphase.core import kernel, rules
from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.rigid_body import rigid_body_period
from satphase.core.rotation import (quat_angle_about, quat_between, quat_conjugate, quat_multiply,
                                    triangle_solid_angle, wrap_angle)
from satphase.core.scenarios import make_scenario
from satphase.core.types import KIND_OPEN_ARC

HOSTILE = (0.0, -0.0, 5e-324, -5e-324, 1e-310, 1e300, -1e300, 1.7976931348623157e308,
           math.inf, -math.inf, math.nan)
floats = st.one_of(st.floats(), st.floats(-2.0, 2.0), st.sampled_from(HOSTILE))


def _same(a: float, b: float) -> bool:
    return struct.pack('<d', a) == struct.pack('<d', b) or (math.isnan(a) and math.isnan(b))


def test_python_sum_is_pythons_sum_on_every_hostile_triple() -> None:
    """The fast tier's share of the campaign below: every triple of the hostile values, of
    which the first one, two or three summed."""
    values = HOSTILE + (1.0, -1.0, 1e-16, 0.1)
    for a in values:
        for b in values:
            for c in values:
                for n in (1, 2, 3):
                    assert _same(rules.python_sum(n, a, b, c), sum((a, b, c)[:n])), (n, a, b, c)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None, database=None)
@given(st.sampled_from((1, 2, 3)), floats, floats, floats)
def test_python_sum_is_pythons_sum(n: int, a: float, b: float, c: float) -> None:
    assert _same(rules.python_sum(n, a, b, c), sum((a, b, c)[:n]))


def test_wrap_angle_is_rotations_on_the_hostile_values_and_multiples_of_pi() -> None:
    """The fast tier's share of the campaign below."""
    for angle in HOSTILE + tuple(k * math.pi / 2 for k in range(-9, 10)) + (1e-300, 7.5):
        try:
            expected = wrap_angle(angle)
        except ValueError:
            with pytest.raises(ValueError):
                rules.wrap_angle(angle)
            continue
        assert _same(rules.wrap_angle(angle), expected), angle


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, database=None)
@given(st.one_of(floats, st.floats(-20.0, 20.0),
                 st.sampled_from((math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi))))
def test_wrap_angle_is_rotations(angle: float) -> None:
    try:
        expected = wrap_angle(angle)
    except ValueError:
        with pytest.raises(ValueError):
            rules.wrap_angle(angle)
        return
    assert _same(rules.wrap_angle(angle), expected)


def _reference(loop: Any, attitude: Any, momentum: Any, spatial: Any, time: float,
               zero: float, energy: float, sample: Any) -> dict[str, float | None]:
    """The numeric fields as LoopRecord.close computed them before rules.loop_close."""
    inv = loop.inverse_norm
    direction = (momentum[0] * inv, momentum[1] * inv, momentum[2] * inv)
    solid = loop.solid + triangle_solid_angle(loop.gauge, direction, loop.start_direction)
    solid = math.remainder(solid, 4.0 * math.pi)
    dynamic = loop.dynamic * inv
    unwrapped = -solid + dynamic
    closing = quat_between(momentum, loop.start_momentum)
    monodromy = quat_multiply(quat_multiply(attitude, quat_conjugate(closing)),
                              quat_conjugate(loop.start_attitude))
    axis = (spatial[0] * inv, spatial[1] * inv, spatial[2] * inv)
    theta_integrated = quat_angle_about(monodromy, axis)
    theta_m = wrap_angle(unwrapped)
    start = loop.start_direction
    cross = (direction[1] * start[2] - direction[2] * start[1],
             direction[2] * start[0] - direction[0] * start[2],
             direction[0] * start[1] - direction[1] * start[0])
    gap = math.atan2(math.sqrt(sum(c * c for c in cross)),
                     sum(a * b for a, b in zip(direction, start)))
    duration = time - loop.start_time
    rigid = loop.internal_max <= zero
    low = -solid + 2.0 * loop.energy_min * duration * inv if rigid else None
    high = -solid + 2.0 * loop.energy_max * duration * inv if rigid else None
    norm = loop.norm
    tail = time - loop.sample_time
    if sample.internal_norm <= loop.internal_momentum_zero:
        period = rigid_body_period(sample.moments, norm * norm, energy)
    else:
        period = loop.frozen.period
    rate = (norm + sample.internal_norm) / sample.moments[0]
    return {'theta_m': theta_m, 'theta_geometric': wrap_angle(-solid),
            'theta_dynamic': wrap_angle(dynamic), 'theta_integrated': theta_integrated,
            'formula_residual': wrap_angle(theta_m - theta_integrated), 'closure_gap': gap,
            'solid_angle': solid, 'theta_m_unwrapped': unwrapped, 'theta_bound_low': low,
            'theta_bound_high': high,
            'rigid_body_periods': loop.periods + (time - loop.period_time) / period,
            'arc_length_bound': norm * (loop.bound_integral + tail * max(loop.bound_rate, rate))}


#: (scenario, spin: its initial omega scaled, duration s, events at least); the default
#: separatrix_crossing has an open arc.
RUNS = [('rigid', 4.0, 300.0, 20), ('antenna_axis3', 4.0, 300.0, 20), ('rotor', 4.0, 300.0, 20),
        pytest.param('moving_mass', 4.0, 300.0, 20, marks=pytest.mark.slow),
        ('separatrix_crossing', 1.0, 120.0, 3)]


@pytest.mark.parametrize('name, spin, duration, events', RUNS)
@pytest.mark.parametrize('kernel_name', ['python', 'compiled'])
def test_close_is_the_old_arithmetic(name: str, spin: float, duration: float, events: int,
                                     kernel_name: str) -> None:
    if kernel_name == 'compiled' and kernel.compiled_unavailable() is not None:
        pytest.skip('compiled kernel not built')
    omega = make_scenario(name).settings['initial_angular_velocity']
    scenario = make_scenario(name, {'initial_angular_velocity': [spin * w for w in omega]})
    samples = scenario.sample(duration, 10.0)
    config = EstimatorConfig.from_parameters({**scenario.estimator_parameters(),
                                              'kernel': kernel_name})
    estimator = AttitudeEstimator(config)
    close_loop = estimator._close_loop
    checked: list[str] = []

    def checking(loop: Any, n: Any, e: Any, entry: Any, kind: str) -> Any:
        before = loop.copy()
        st_ = [float(v) for v in e[:rules.E_N]]
        event, following = close_loop(loop, n, e, entry, kind)
        expected = _reference(
            before, tuple(st_[rules.S_ATTITUDE:rules.S_ATTITUDE + 4]),
            tuple(st_[rules.S_MOMENTUM:rules.S_MOMENTUM + 3]),
            tuple(st_[rules.E_SPATIAL:rules.E_SPATIAL + 3]), st_[rules.S_TIME],
            config.internal_momentum_zero, st_[rules.S_ENERGY], entry)
        for field, value in expected.items():
            got = getattr(event, field)
            assert (got is None and value is None) or (
                got is not None and value is not None and _same(got, value)), (field, got, value)
        checked.append(kind)
        return event, following
    estimator._close_loop = checking   # type: ignore[method-assign]
    for sample in samples:
        estimator.feed(sample)
    estimator.finish()
    assert len(checked) >= events
    if name == 'separatrix_crossing':
        assert KIND_OPEN_ARC in checked
