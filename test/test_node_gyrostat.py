"""Gyrostat loops in the live node, bit for bit with the offline estimator (issue 17).

A constant gyrostat (every loop closes at the frozen orbit's period, no open arc) and a rotor
spinning up (its re-evaluations of the frozen orbit run in the node as in the replay).
"""

from __future__ import annotations

import math

import pytest

from satphase.core.report import loop_status
from satphase.core.scenarios import make_scenario
from satphase.core.types import KIND_LOOP, TelemetrySample

import node_helpers as nh
from test_node_predictor import Live, assert_states_equal, offline

START_NS = 1_767_225_600 * 10**9
#: The issue's case, ten times faster (I / 10): a loop every 5.26 s at 100 Hz.
INERTIA = (0.2, 0.0, 0.0, 0.1, 0.0, 0.15)


def _constant(duration: float, rate: float = 100.0):
    count = int(round(duration * rate)) + 1
    samples = [TelemetrySample(START_NS + round(k * 1e9 / rate), INERTIA, (0.0, 0.1, 0.0))
               for k in range(count)]
    params = {'initial_attitude': [0.0, 0.0, 0.0, 1.0], 'initial_angular_velocity': [],
              'angular_momentum': [math.cos(1.1), 0.0, math.sin(1.1)]}
    return samples, params


def _rotor(duration: float, rate: float = 50.0):
    scenario = make_scenario('rotor', {'spinup_center': 8.0, 'spinup_width': 2.0,
                                       'initial_angular_velocity': [1.0, 0.0, 2.0],
                                       'rotor_momentum': 1.5})
    return scenario.sample(duration, rate, START_NS), scenario.estimator_parameters()


def _live_equals_offline(tmp_path, samples, params, node_params=None):
    domain = nh.new_domain_id()
    proc = nh.predictor(domain, tmp_path / 'predictor.log',
                        dict(params, closure_gap_warn=1.0, **(node_params or {})))
    graph = nh.Graph(domain)
    try:
        live = Live(graph)
        live.ready()
        live.send_all(samples)
        reference, loops = offline(samples, params)
        graph.wait_for(lambda: len(live.omega) >= len(reference), 10)
        graph.wait_for(lambda: len(live.loops) >= len(loops), 10, 'loops')
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()
    assert_states_equal(live.attitude, live.momentum, live.omega, reference, {'body'})
    got = [nh.read_diagnostic_array(msg) for _, msg in live.loops]
    assert [stamp for stamp, _, _ in got] == [lp.end_ns for lp in loops]
    for (_stamp, _frame, statuses), loop in zip(got, loops):
        level, name, message, values = loop_status(loop, 1.0)
        assert statuses[0][:3] == (level, name, message)
        assert statuses[0][4] == values                     # every field, as text
    return loops


def test_constant_gyrostat_live_loops_are_the_offline_loops(tmp_path):
    samples, params = _constant(12.0)
    loops = _live_equals_offline(tmp_path, samples, params)
    assert len(loops) == 2 and all(lp.kind == KIND_LOOP for lp in loops)


@pytest.mark.parametrize('measured', [True, False])
def test_rotor_spin_up_live_loops_are_the_offline_loops(tmp_path, measured):
    # Without the measured-attitude check the node takes the compiled path, whose frozen
    # orbit re-evaluations go to the reference (the offline run here).
    samples, params = _rotor(24.0)
    loops = _live_equals_offline(tmp_path, samples, params,
                                 {'use_measured_attitude': measured})
    assert len(loops) >= 3
