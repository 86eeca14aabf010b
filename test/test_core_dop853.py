"""satphase.core.dop853 is scipy's DOP853 bit for bit: every step of every scenario's truth
(the times, states, derivatives, stages, step sizes) and the dense outputs, against scipy's
``DOP853`` class stepping the same right-hand side; its tableau and constants are scipy's;
the simulation imports no scipy."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate
from scipy.integrate._ivp import rk

from satphase.core import dop853, tableaus
from satphase.core.scenarios import SCENARIO_NAMES, _TruthModel, make_scenario
from satphase.errors import ScenarioError

ROOT = Path(__file__).resolve().parents[1]


def test_the_constants_are_scipys():
    assert (dop853.SAFETY, dop853.MIN_FACTOR, dop853.MAX_FACTOR) \
        == (rk.SAFETY, rk.MIN_FACTOR, rk.MAX_FACTOR)


def test_the_tableaus_are_a_fresh_generation_with_scipys_bits(monkeypatch):
    """satphase/core/tableaus.py is what tools/generate_tableaus.py writes now, and its
    arrays (tuples of floats) are scipy's DOP853 and RK45 classes', shape and bits; so are
    the numpy arrays the truth's integrator makes of DOP853's."""
    monkeypatch.syspath_prepend(str(ROOT / 'tools'))     # as when run as a script
    spec = importlib.util.spec_from_file_location('generate_tableaus',
                                                  ROOT / 'tools' / 'generate_tableaus.py')
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert (ROOT / tool.TABLEAUS).read_text(encoding='utf-8') == tool.render(), \
        f'{tool.TABLEAUS} is stale: run {tool.COMMAND}'
    assert sorted(tableaus.__all__) == sorted(tool.names())
    for prefix, cls in (('DOP853', integrate.DOP853), ('RK45', integrate.RK45)):
        assert (getattr(tableaus, f'{prefix}_N_STAGES'),
                getattr(tableaus, f'{prefix}_ERROR_ESTIMATOR_ORDER')) \
            == (cls.n_stages, cls.error_estimator_order)
        for name in tool.CLASSES[prefix][1]:
            ours = np.array(getattr(tableaus, f'{prefix}_{name}'))
            theirs = np.asarray(getattr(cls, name))
            assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, (prefix, name)
            assert ours.tobytes() == theirs.tobytes(), (prefix, name)
    for name in tool.CLASSES['DOP853'][1]:
        ours = getattr(dop853, '_' + name)
        theirs = np.asarray(getattr(integrate.DOP853, name))
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, name
        assert ours.tobytes() == theirs.tobytes(), name


def test_simulate_imports_no_scipy():
    """The simulation's start-up: satphase.simulate (the truth's integrator included) loads
    no scipy module."""
    code = 'import sys, satphase.simulate; print(sorted(m for m in sys.modules if m == "scipy" ' \
        'or m.startswith("scipy.")))'
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True, cwd=ROOT).stdout
    assert out.strip() == '[]'


class _Plain:
    """A right-hand side told nothing in advance: ``fun(t, y)`` per call."""

    def __init__(self, fun):
        self.fun = fun

    def prepare(self, times):
        pass

    def __call__(self, t, y):
        return self.fun(t, y)

    def many(self, t, y):
        return np.array([self.fun(ti, yi) for ti, yi in zip(t, y)])


def _y0(scenario):
    q0 = np.array(scenario.settings['initial_attitude'], dtype=float)
    return np.concatenate([q0 / np.linalg.norm(q0), scenario.initial_momentum()])


@pytest.mark.parametrize('name', [pytest.param(name, marks=pytest.mark.slow)
                                  if name == 'moving_mass' else name for name in SCENARIO_NAMES])
def test_every_step_is_scipys(name):
    """The truth's own right-hand side (prepared per step) in :class:`Dop853`, and the same
    right-hand side unprepared in scipy's class: the same steps, to the bit, over 120 s;
    the dense outputs of all of them evaluated together are each step's
    ``dense_output()``."""
    scenario = make_scenario(name)
    y0, span = _y0(scenario), 120.0
    ours = dop853.Dop853(_TruthModel(scenario), 0.0, y0, span, rtol=2.5e-14, atol=2.5e-14)
    reference_model = _TruthModel(scenario)
    theirs = integrate.DOP853(lambda t, y: reference_model(t, y), 0.0, y0, span,
                              rtol=2.5e-14, atol=2.5e-14)
    assert ours.h_abs == theirs.h_abs and ours.f.tolist() == theirs.f.tolist()
    dense = dop853.DenseSteps(_TruthModel(scenario))
    expected = []
    steps = 0
    while theirs.status == 'running':
        assert theirs.step() is None and ours.step()
        steps += 1
        assert (ours.t, ours.t_old, ours.h_previous, ours.h_abs, ours.status) \
            == (theirs.t, theirs.t_old, theirs.h_previous, theirs.h_abs, theirs.status)
        assert ours.y.tolist() == theirs.y.tolist() and ours.f.tolist() == theirs.f.tolist()
        assert ours.K.tolist() == theirs.K.tolist()
        times = np.linspace(theirs.t_old, theirs.t, 4)[1:]
        dense.add(ours, times)
        expected += theirs.dense_output()(times).T.tolist()
    assert ours.status == 'finished' and steps > 100
    assert dense.evaluate().tolist() == expected


def test_a_plain_right_hand_side_and_a_rejected_step():
    """A system told nothing in advance (every call made when asked), with steps rejected
    (a first step far too long for a stiffening oscillator): still scipy's steps."""
    def fun(t, y):
        return [y[1], -(1.0 + t * t) * y[0]]

    y0 = np.array([1.0, 0.0])
    ours = dop853.Dop853(_Plain(fun), 0.0, y0, 30.0, rtol=1e-10, atol=1e-12)
    theirs = integrate.DOP853(fun, 0.0, y0, 30.0, rtol=1e-10, atol=1e-12)
    ours.h_abs = theirs.h_abs = 5.0        # too long: rejected, then shrunk
    while theirs.status == 'running':
        theirs.step()
        assert ours.step()
        assert (ours.t, ours.h_abs, ours.y.tolist()) == (theirs.t, theirs.h_abs,
                                                         theirs.y.tolist())
    assert ours.status == 'finished'


def test_bad_input_is_refused():
    with pytest.raises(ScenarioError):
        dop853.Dop853(_Plain(lambda t, y: y), 0.0, np.array([np.nan]), 1.0, 1e-8, 1e-8)
    with pytest.raises(ScenarioError):
        dop853.Dop853(_Plain(lambda t, y: y), 1.0, np.array([1.0]), 1.0, 1e-8, 1e-8)
