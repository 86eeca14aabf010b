"""Live equals replay bit for bit through resets and run-time parameter changes.

Real processes: the predictor records itself (``record_path``) and ``satphase record`` runs
beside it; the test sends telemetry, calls ``~/reset`` and sets parameters in the middle.
Both bags, replayed offline from what they hold alone, give exactly the live outputs.
"""

from __future__ import annotations

import time

import pytest
from std_srvs.srv import Trigger

from satphase.core.config import EstimatorConfig
from satphase.io.compare import compare_bags, read_outputs
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                                  TOPIC_EVENTS, TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                  decode_event)
from satphase.io.reader import open_bag
from satphase.replay import replay_bag

import node_helpers as nh
from test_node_predictor import Live, _set, scenario_samples


def _events(path) -> list:
    with open_bag(path) as reader:
        return [e for m in reader.messages([TOPIC_EVENTS]) for e in decode_event(m.data)[1]]


@pytest.mark.parametrize('run', ['reset', 'change_then_reset'])
def test_live_equals_replay_through_events(tmp_path, run):
    domain = nh.new_domain_id()
    samples, params = scenario_samples(6.0)
    own = tmp_path / 'own.mcap'
    recorded = tmp_path / 'recorded.mcap'
    rec = nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.recorder', '-o', str(recorded),
                   '--poll', '0.2'], domain, tmp_path / 'recorder.log')
    proc = nh.predictor(domain, tmp_path / 'predictor.log', dict(params, record_path=str(own)))
    graph = nh.Graph(domain)
    third = len(samples) // 3
    try:
        live = Live(graph)
        live.ready()
        graph.wait_for(lambda: live.pub_i.get_subscription_count() >= 2
                       and live.pub_m.get_subscription_count() >= 2, 15, 'the recorder')
        wanted = (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_ATTITUDE,
                  TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY, TOPIC_EVENTS)
        graph.wait_for(lambda: all(f'recording {t} ' in rec.output() for t in wanted), 20,
                       'the recorder subscribing every topic')
        graph.wait_for(lambda: 'stored the parameters' in rec.output(), 40, 'parameters stored')
        time.sleep(0.5)
        live.send_all(samples[:third])
        if run == 'change_then_reset':
            results = _set(graph, integrator='dopri5', closure_gap_warn=1e-12,
                           initial_angular_velocity=[1.0, 0.2, 3.0])
            assert all(r.successful for r in results), results
            live.send_all(samples[third:2 * third])
        response = graph.call(Trigger, '/attitude_predictor/reset', Trigger.Request())
        assert response.success, response.message
        rest = samples[2 * third:] if run == 'change_then_reset' else samples[third:]
        live.send_all(rest)
        graph.wait_for(lambda: len(live.omega) >= len(samples), 10)
        time.sleep(0.5)     # the recorder takes the last outputs
    finally:
        graph.close()
        code = proc.stop()
        rec_code = rec.stop()
    assert code == 0 and rec_code == 0, proc.output() + rec.output()
    # SetParameters (not atomic) applies, and so records, each parameter on its own.
    kinds = ['parameters'] * 3 + ['reset'] if run == 'change_then_reset' else ['reset']
    for bag in (own, recorded):
        assert [e.kind for e in _events(bag)] == kinds, bag
    for bag in (own, recorded):
        out = tmp_path / f'replay_{bag.stem}.mcap'
        result = replay_bag(bag, out)                 # the bag alone: parameters + events
        assert result.events == len(kinds) and result.events_misplaced == 0
        assert result.resets == 1 and result.samples == len(samples)
        comparison = compare_bags(bag, out)
        assert comparison.identical, (bag, comparison.describe())
        assert comparison.counts_live[TOPIC_ATTITUDE] == len(samples)
    # What the test received live is the replay, too; and the events changed the run.
    replayed = read_outputs(tmp_path / 'replay_own.mcap')
    got = {stamp: (frame, q) for stamp, frame, q in
           (nh.read_quaternion(m) for _, m in live.attitude)}
    assert got == replayed.states[TOPIC_ATTITUDE]
    # The reset really happened before the first sample sent after it: that sample's
    # attitude is the initial attitude again.
    first_after = (samples[2 * third] if run == 'change_then_reset' else samples[third])
    assert got[first_after.stamp_ns][1] == EstimatorConfig.from_parameters(
        params).initial_attitude
    assert got[first_after.stamp_ns - 10_000_000][1] != got[first_after.stamp_ns][1]
