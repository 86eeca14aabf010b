"""Live outputs equal the offline replay of the recorded bag, bit for bit."""

from __future__ import annotations

import time

from satphase.io.compare import compare_bags, read_outputs
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                                  TOPIC_EVENTS, TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                  TOPIC_TYPES)
from satphase.io.metadata import bag_parameters
from satphase.io.reader import open_bag
from satphase.replay import replay_bag

import node_helpers as nh
from test_node_predictor import Live, assert_states_equal, offline, scenario_samples


def test_node_recording_replays_bit_for_bit(tmp_path):
    domain = nh.new_domain_id()
    samples, params = scenario_samples(6.0)
    record = tmp_path / 'live.mcap'
    proc = nh.predictor(domain, tmp_path / 'predictor.log',
                        dict(params, record_path=str(record), closure_gap_warn=0.5))
    graph = nh.Graph(domain)
    try:
        live = Live(graph)
        live.ready()
        live.send_all(samples)
        graph.wait_for(lambda: len(live.omega) >= len(samples), 10)
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()
    reference, loops = offline(samples, params)
    assert loops
    assert_states_equal(live.attitude, live.momentum, live.omega, reference)
    with open_bag(record) as reader:
        assert reader.damage is None
        assert reader.topics[TOPIC_EVENTS] == TOPIC_TYPES[TOPIC_EVENTS]
        assert not any(m.topic == TOPIC_EVENTS for m in reader.messages())   # none happened
        stored = bag_parameters(reader)
    assert stored['initial_angular_velocity'] == params['initial_angular_velocity']
    assert stored['closure_gap_warn'] == 0.5 or 'closure_gap_warn' not in stored
    # The replay takes its parameters from the bag alone.
    result = replay_bag(record, tmp_path / 'replay.mcap')
    assert result.samples == len(samples) and len(result.loops) == len(loops)
    comparison = compare_bags(record, tmp_path / 'replay.mcap')
    assert comparison.identical, comparison.describe()
    # And what the test process received live equals the replay too.
    replayed = read_outputs(tmp_path / 'replay.mcap')
    got = {stamp: (frame, q) for stamp, frame, q in
           (nh.read_quaternion(m) for _, m in live.attitude)}
    assert got == replayed.states[TOPIC_ATTITUDE]


def test_recorder_bag_replays_bit_for_bit_with_stored_parameters(tmp_path):
    """`satphase record` next to the predictor: the bag alone reproduces the live outputs."""
    domain = nh.new_domain_id()
    samples, params = scenario_samples(4.0)
    bag = tmp_path / 'recorded.mcap'
    rec = nh.Proc([nh.PYTHON, '-m', 'satphase.nodes.recorder', '-o', str(bag), '--poll', '0.2'],
                  domain, tmp_path / 'recorder.log')
    proc = nh.predictor(domain, tmp_path / 'predictor.log', params)
    graph = nh.Graph(domain)
    try:
        live = Live(graph)
        live.ready()
        # The recorder follows the predictor's outputs and the test's telemetry publishers.
        graph.wait_for(lambda: live.pub_i.get_subscription_count() >= 2
                       and live.pub_m.get_subscription_count() >= 2
                       and graph.node.count_subscribers('/satphase/attitude') >= 2, 15,
                       'the recorder')
        graph.wait_for(lambda: 'stored the parameters' in rec.output(), 40, 'parameters stored')
        # Graph discovery is not endpoint matching: wait until the recorder has subscribed
        # every topic, then let its readers match the writers (volatile QoS drops earlier data).
        wanted = (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_ATTITUDE,
                  TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY)
        graph.wait_for(lambda: all(f'recording {t} ' in rec.output() for t in wanted), 15,
                       'the recorder subscribing every topic')
        time.sleep(0.5)
        live.send_all(samples)
    finally:
        graph.close()
        code = proc.stop()
        rec_code = rec.stop()
    assert code == 0 and rec_code == 0, proc.output() + rec.output()
    with open_bag(bag) as reader:
        stored = bag_parameters(reader)
    assert stored['initial_angular_velocity'] == params['initial_angular_velocity']
    result = replay_bag(bag, tmp_path / 'replay.mcap')          # parameters from the bag only
    assert result.samples == len(samples)
    comparison = compare_bags(bag, tmp_path / 'replay.mcap')
    assert comparison.identical, comparison.describe()
    assert comparison.counts_live['/satphase/attitude'] == len(samples)
