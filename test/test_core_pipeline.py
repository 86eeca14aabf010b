"""The shared pipeline: events recorded live replay at the same place, bit for bit."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from satphase.core.pipeline import (HALF_INERTIA, HALF_INTERNAL_MOMENTUM, Emitted, EventScheduler,
                                    PipelineEvent, TelemetryPipeline)
from satphase.core.scenarios import make_scenario
from satphase.errors import ParameterError
from satphase.io import messages as M
from satphase.io.metadata import parameters_metadata
from satphase.io.reader import open_bag
from satphase.io.telemetry import encode_outputs
from satphase.io.writer import BagWriter
from satphase.replay import replay_bag

T0 = 1_767_225_600 * 10**9
OVERRIDES = {'initial_angular_velocity': [2.0, 0.0, 4.0]}


def _halves(duration: float = 6.0, rate: float = 50.0) -> tuple[list, dict[str, Any]]:
    scenario = make_scenario('antenna_axis3', OVERRIDES)
    halves = []
    for s in scenario.sample(duration, rate, T0):
        halves.append((M.TOPIC_INERTIA, s.stamp_ns, s.inertia))
        halves.append((M.TOPIC_INTERNAL_MOMENTUM, s.stamp_ns, s.internal_momentum))
    return halves, dict(scenario.estimator_parameters())


def _feed(pipe: TelemetryPipeline, half: tuple) -> Emitted:
    topic, stamp, values = half
    if topic == M.TOPIC_INERTIA:
        return pipe.add_inertia(stamp, values, 'body')
    return pipe.add_internal_momentum(stamp, values, 'body')


def _live(halves: list, params: dict[str, Any], actions: dict[int, list]
          ) -> tuple[list, list[PipelineEvent], TelemetryPipeline]:
    """A 'live' run: before half k, the actions[k] (reset / parameter changes) happen."""
    pipe = TelemetryPipeline(params)
    events: list[PipelineEvent] = []
    out = Emitted()
    for k, half in enumerate(halves):
        for action in actions.get(k, []):
            if action == 'reset':
                event, flushed = pipe.reset('~/reset')
                out.extend(flushed)
            else:
                event = pipe.set_parameters(action)
            events.append(event)
        out.extend(_feed(pipe, half))
    out.extend(pipe.finish())
    return list(encode_outputs(out, 'inertial', pipe.closure_gap_warn)), events, pipe


ACTIONS = {
    101: ['reset'],
    # A pipeline change at once, an estimator change at the next reset (made 20 halves on,
    # between the two halves of one stamp).
    200: [{'closure_gap_warn': 1e-9, 'integrator': 'dopri5', 'interpolation_order': 6}],
    221: ['reset'],
    400: [{'initial_angular_velocity': [0.5, 0.1, 1.0]}, 'reset'],
}


def test_events_change_the_run():
    halves, params = _halves()
    plain, _, _ = _live(halves, params, {})
    changed, events, pipe = _live(halves, params, ACTIONS)
    assert [e.kind for e in events] == ['reset', 'parameters', 'reset', 'parameters', 'reset']
    assert pipe.resets == 3 and pipe.config.integrator == 'dopri5'
    assert pipe.config.initial_angular_velocity == (0.5, 0.1, 1.0)
    assert plain != changed     # the events matter, so replaying them is a real check
    # The reset at half 221 (as at 101) comes between the two halves of sample 110: the
    # inertia half waiting then is forgotten; its partner waits alone, dropped as unpaired.
    stamp = halves[220][1]
    assert (events[2].after_inertia_ns, events[2].after_internal_momentum_ns) == \
        (stamp, halves[219][1])
    assert pipe.rejections == {'unpaired': 2}   # so do the resets at 101 and 221


@pytest.mark.parametrize('lag', [0, 1, 7])
def test_scheduler_places_events_where_they_were(lag):
    """Replayed with the internal-momentum topic shifted by ``lag`` messages (as a separate
    recorder may store them), the events still apply between the same halves."""
    halves, params = _halves()
    live, events, _ = _live(halves, params, ACTIONS)
    inertia = [h for h in halves if h[0] == M.TOPIC_INERTIA]
    momentum = [h for h in halves if h[0] == M.TOPIC_INTERNAL_MOMENTUM]
    order = []
    for k in range(len(inertia) + lag):
        if k < len(inertia):
            order.append(inertia[k])
        if 0 <= k - lag < len(momentum):
            order.append(momentum[k - lag])
    pipe = TelemetryPipeline(params)
    scheduler = EventScheduler(events, True)
    out = Emitted()

    def run(routed):
        for kind, item in routed:
            out.extend(pipe.apply(item) if kind == 'event' else _feed(pipe, item))

    for half in order:
        kind = HALF_INERTIA if half[0] == M.TOPIC_INERTIA else HALF_INTERNAL_MOMENTUM
        run(scheduler.route(kind, half[1], half))
    run(scheduler.finish())
    out.extend(pipe.finish())
    assert scheduler.applied == len(events) and scheduler.misplaced == 0
    assert list(encode_outputs(out, 'inertial', pipe.closure_gap_warn)) == live


def test_event_whose_mark_never_comes_is_applied_at_the_end_and_counted():
    halves, params = _halves(2.0)
    event = PipelineEvent('reset', T0 + 10**15, None)
    scheduler = EventScheduler([event], True)
    routed = []
    for half in halves[:4]:
        kind = HALF_INERTIA if half[0] == M.TOPIC_INERTIA else HALF_INTERNAL_MOMENTUM
        routed += list(scheduler.route(kind, half[1], half))
    assert [k for k, _ in routed] == ['half', 'half']      # inertia waits after the None mark
    routed = list(scheduler.finish())
    assert [k for k, _ in routed] == ['event', 'half', 'half'] and scheduler.misplaced == 1


def test_bag_with_events_replays_the_live_outputs(tmp_path: Path):
    """A bag as the node records it (telemetry + /satphase/events) replays bit for bit."""
    halves, params = _halves()
    live, events, _ = _live(halves, params, ACTIONS)
    bag = tmp_path / 'live.mcap'
    with BagWriter(bag) as w:
        for topic in (M.TOPIC_INERTIA, M.TOPIC_INTERNAL_MOMENTUM, M.TOPIC_EVENTS):
            w.add_topic(topic, M.TOPIC_TYPES[topic])
        w.add_metadata('satphase.parameters', parameters_metadata(params))
        log = T0
        pending = list(events)
        for k, (topic, stamp, values) in enumerate(halves):
            for _action in ACTIONS.get(k, []):
                log += 1
                w.write(M.TOPIC_EVENTS, log, M.encode_event(log, pending.pop(0)))
            log += 1
            data = (M.encode_inertia_stamped(stamp, 'body', 0.0, (0, 0, 0), values)
                    if topic == M.TOPIC_INERTIA else
                    M.encode_vector3_stamped(stamp, 'body', values))
            w.write(topic, log, data)
    out = tmp_path / 'replay.mcap'
    result = replay_bag(bag, out)
    assert result.events == len(events) and result.events_misplaced == 0
    with open_bag(out) as reader:
        got = [(m.topic, m.data) for m in reader.messages()
               if m.topic in M.TOPIC_TYPES and m.topic not in
               (M.TOPIC_INERTIA, M.TOPIC_INTERNAL_MOMENTUM, M.TOPIC_EVENTS)]
    want = [(topic, data) for topic, _stamp, data in live]
    assert sorted(got) == sorted(want) and len(got) == len(want)
    assert result.resets == 3


def test_event_codec_round_trip():
    event = PipelineEvent('parameters', 5, None,
                          {'integration_tolerance': 1e-13, 'integrator': 'dopri5',
                           'initial_angular_velocity': [0.1, 0.2, 0.30000000000000004]},
                          'set_parameters')
    stamp, back = M.decode_event(M.encode_event(42, event))
    assert stamp == 42 and back == [event]
    with pytest.raises(M.DecodeError):
        M.decode_event(M.encode_diagnostic_array(1, '', [(0, 'x', '', '', [('event', 'x')])]))


def test_read_only_and_invalid_changes_are_refused_and_leave_the_state():
    halves, params = _halves(1.0)
    pipe = TelemetryPipeline(params)
    for half in halves[:10]:
        _feed(pipe, half)
    before = dict(pipe.parameters)
    with pytest.raises(ParameterError, match='read-only'):
        pipe.set_parameters({'max_pending': 5})
    with pytest.raises(ParameterError, match='integration_tolerance'):
        pipe.set_parameters({'integration_tolerance': 5.0})
    with pytest.raises(ParameterError, match='unknown'):
        pipe.set_parameters({'warp': 1})
    assert pipe.parameters == before
