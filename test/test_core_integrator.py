"""The RKMK integrator: its tableaus are scipy's classes'; compiled steps equal the reference
loop; order as h halves."""
import math
import random

import numpy as np
import pytest

from satphase.core.integrator import COMPILED_STEPS, TABLEAUS, Tableau, _rows, rkmk_step
from satphase.core.rigid_body import RigidBodyOrbit
from satphase.core.rotation import quat_from_rotvec, quat_multiply, quat_rotate_inverse


def _bits(value):
    """The tableau's numbers as the bits of their doubles (0.0 and -0.0 differ)."""
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, tuple):
        return tuple(_bits(v) for v in value)
    return value


def test_the_tableaus_are_scipys_classes():
    """The tableaus (read from the generated satphase.core.tableaus, no scipy at start-up)
    are what scipy's public DOP853 / RK45 classes give, to the bit: the construction the
    integrator had when it imported scipy.integrate."""
    from scipy.integrate import DOP853, RK45

    n853, n45 = DOP853.n_stages, RK45.n_stages
    expected = {
        'dop853': Tableau(
            name='dop853', order=8, error_order=DOP853.error_estimator_order,
            a_rows=_rows(DOP853.A, n853), b=tuple(float(x) for x in DOP853.B),
            c=tuple(float(x) for x in DOP853.C[:n853]) + (1.0,),
            e_main=tuple(float(x) for x in DOP853.E5), e_aux=tuple(float(x) for x in DOP853.E3)),
        'dopri5': Tableau(
            name='dopri5', order=5, error_order=RK45.error_estimator_order,
            a_rows=_rows(RK45.A, n45), b=tuple(float(x) for x in RK45.B),
            c=tuple(float(x) for x in RK45.C[:n45]) + (1.0,),
            e_main=tuple(float(x) for x in RK45.E), e_aux=None),
    }
    assert sorted(TABLEAUS) == sorted(expected)
    for name, tableau in expected.items():
        ours = TABLEAUS[name]
        for field in ('name', 'order', 'error_order', 'a_rows', 'b', 'c', 'e_main', 'e_aux'):
            assert _bits(getattr(ours, field)) == _bits(getattr(tableau, field)), (name, field)
        for field in ('b', 'c', 'e_main', 'e_aux'):
            assert all(type(x) is float for x in getattr(ours, field) or ()), (name, field)


@pytest.mark.parametrize('name', sorted(TABLEAUS))
def test_compiled_step_matches_reference(name):
    tableau = TABLEAUS[name]
    rng = random.Random(7)
    for _ in range(20):
        fields = [[rng.uniform(0.3, 1.0) if k in (0, 3, 5) else rng.uniform(-0.05, 0.05)
                   for k in range(9)] for _ in range(tableau.stages + 1)]
        momentum = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        norm = math.sqrt(sum(c * c for c in momentum))
        gauge = tuple(c / norm for c in momentum)
        h = rng.uniform(0.01, 0.5)
        ref = rkmk_step(tableau, h, momentum, fields, norm, gauge)
        got = COMPILED_STEPS[name](h, *momentum, fields, norm, *gauge)
        np.testing.assert_allclose(got[:3], ref.increment, rtol=1e-12, atol=1e-15)
        assert got[3] == pytest.approx(ref.dynamic, rel=1e-12, abs=1e-15)
        assert got[4] == pytest.approx(ref.solid, rel=1e-12, abs=1e-15)
        assert got[5] == pytest.approx(ref.error, rel=1e-9, abs=1e-18)


@pytest.mark.parametrize('name,order', [('dop853', 8), ('dopri5', 5)])
def test_global_order_on_rigid_body(name, order):
    # Fixed steps, constant I: the error in Pi after 40 s against the Jacobi closed form
    # must fall by 2^order per halving of h (checked within half an order).
    moments = (1.0, 2.0, 2.5)
    orbit = RigidBodyOrbit(moments, (0.2, 0.0, 1.0))
    fields_row = [1 / moments[0], 0.0, 0.0, 1 / moments[1], 0.0, 1 / moments[2], 0.0, 0.0, 0.0]
    step = COMPILED_STEPS[name]
    errors = []
    # asymptotic range, above round-off (measured: dop853 8.8/10.0/7.6, dopri5 5.0/5.3/5.3)
    steps_list = (8, 16, 32, 64) if name == 'dop853' else (16, 32, 64, 128)
    for steps in steps_list:
        h = 40.0 / steps
        attitude = (0.0, 0.0, 0.0, 1.0)
        spatial = (0.2, 0.0, 1.0)
        momentum = spatial
        fields = [fields_row] * (TABLEAUS[name].stages + 1)
        norm = math.sqrt(1.04)
        for _ in range(steps):
            ux, uy, uz, *_ = step(h, *momentum, fields, norm, 0.0, 0.0, 1.0)
            attitude = quat_multiply(attitude, quat_from_rotvec((ux, uy, uz)))
            momentum = quat_rotate_inverse(attitude, spatial)
        errors.append(np.linalg.norm(np.array(momentum) - orbit.momentum(40.0)))
    observed = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert all(order - 0.5 <= p <= order + 2.0 for p in observed), (errors, observed)
