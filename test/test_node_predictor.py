"""The attitude predictor as a real process on a real DDS graph (its own domain per test)."""

from __future__ import annotations

import json
import math
import time
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_srvs.srv import Trigger

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.kernel import active_kernel
from satphase.core.report import loop_status
from satphase.core.scenarios import make_scenario
from satphase.core.types import TelemetrySample
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                                  TOPIC_DIAGNOSTICS, TOPIC_EVENTS, TOPIC_INERTIA,
                                  TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_PHASE, TYPE_DIAGNOSTIC_ARRAY,
                                  TYPE_QUATERNION_STAMPED, TYPE_VECTOR3_STAMPED,
                                  encode_inertia_stamped, encode_vector3_stamped)

import node_helpers as nh

SCENARIO = 'antenna_axis3'
OVERRIDES = {'initial_angular_velocity': [2.0, 0.0, 4.0]}   # ten times faster: loops in ~2.7 s
RATE = 100.0
START_NS = 1_767_225_600 * 10**9
FRAME = 'body'
ZERO = (0.0, 0.0, 0.0)


def scenario_samples(duration: float) -> tuple[list[TelemetrySample], dict[str, Any]]:
    scenario = make_scenario(SCENARIO, OVERRIDES)
    return scenario.sample(duration, RATE, START_NS), scenario.estimator_parameters()


def offline(samples: list[TelemetrySample], params: dict[str, Any]):
    est = AttitudeEstimator(EstimatorConfig.from_parameters(params))
    states, loops = [], []
    for sample in samples:
        result = est.feed(sample)
        assert result.accepted, result
        states += result.states
        loops += result.loops
    return states, loops


class Live:
    """Test-side endpoints of a running predictor."""

    def __init__(self, graph: nh.Graph) -> None:
        self.graph = graph
        self.attitude = graph.subscribe(TOPIC_ATTITUDE, QuaternionStamped)
        self.momentum = graph.subscribe(TOPIC_BODY_MOMENTUM, Vector3Stamped)
        self.omega = graph.subscribe(TOPIC_ANGULAR_VELOCITY, Vector3Stamped)
        self.loops = graph.subscribe(TOPIC_LOOP_PHASE, DiagnosticArray, nh.reliable(10, True))
        self.diagnostics = graph.subscribe(TOPIC_DIAGNOSTICS, DiagnosticArray, nh.reliable(10))
        self.events = graph.subscribe(TOPIC_EVENTS, DiagnosticArray, nh.reliable(100, True))
        self.pub_i = graph.publisher(TOPIC_INERTIA, InertiaStamped)
        self.pub_m = graph.publisher(TOPIC_INTERNAL_MOMENTUM, Vector3Stamped)

    def ready(self) -> None:
        g = self.graph
        g.wait_for_subscribers(self.pub_i)
        g.wait_for_subscribers(self.pub_m)
        for topic in (TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY,
                      TOPIC_LOOP_PHASE, TOPIC_DIAGNOSTICS, TOPIC_EVENTS):
            g.wait_for_publishers(topic)
        time.sleep(0.3)   # let endpoint matching settle both ways
        self.node_listens()

    def node_listens(self, timeout: float = 30.0) -> None:
        """Wait until the node itself has matched this side's state subscriptions (its
        /diagnostics list them): it publishes a state only on topics it knows a subscriber
        of, so a sample sent before its matched event (late on a loaded machine) would give
        no output here."""
        wanted = {TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY}

        def listens() -> bool:
            if not self.diagnostics:
                return False
            statuses = nh.read_diagnostic_array(self.diagnostics[-1][1])[2]
            published = dict(statuses[0][4]).get('state_topics_published', '')
            return wanted <= set(published.split())
        self.graph.wait_for(listens, timeout, 'the node to match the state subscriptions')

    def send(self, sample: TelemetrySample, inertia: bool = True, momentum: bool = True,
             frame: str = FRAME) -> None:
        if inertia:
            self.pub_i.publish(encode_inertia_stamped(sample.stamp_ns, frame, 0.0, ZERO,
                                                      sample.inertia))
        if momentum:
            self.pub_m.publish(encode_vector3_stamped(sample.stamp_ns, frame,
                                                      sample.internal_momentum))

    def send_all(self, samples: list[TelemetrySample], expect_more: int | None = None,
                 burst: int = 50, timeout: float = 60.0) -> None:
        """Send good samples in bursts, waiting for their attitudes (no queue overrun)."""
        base = len(self.attitude)
        for start in range(0, len(samples), burst):
            for sample in samples[start:start + burst]:
                self.send(sample)
            want = base + min(start + burst, len(samples))
            self.graph.wait_for(lambda: len(self.attitude) >= want, timeout,
                                f'{want} attitudes (have {len(self.attitude)})')
        if expect_more is not None:
            self.graph.wait_for(lambda: len(self.attitude) >= base + expect_more, timeout)

    def last_diagnostics(self, after: float = 0.0, timeout: float = 10.0) -> dict[str, str]:
        self.graph.wait_for(lambda: self.diagnostics and self.diagnostics[-1][0] > after,
                            timeout, '/diagnostics')
        _stamp, _frame, statuses = nh.read_diagnostic_array(self.diagnostics[-1][1])
        level, _name, message, _hardware_id, pairs = statuses[0]
        values = dict(pairs)
        values['_level'] = str(level)
        values['_message'] = message
        return values

    def event_statuses(self) -> list:
        """Every /satphase/events status received so far, in order."""
        return [status for _, msg in self.events
                for status in nh.read_diagnostic_array(msg)[2]]


def assert_states_equal(received_att, received_mom, received_omg, states,
                        frames=frozenset({FRAME})) -> None:
    att = [nh.read_quaternion(m) for _, m in received_att]
    mom = [nh.read_vector3(m) for _, m in received_mom]
    omg = [nh.read_vector3(m) for _, m in received_omg]
    assert [a[0] for a in att] == [s.stamp_ns for s in states]
    assert [m[0] for m in mom] == [s.stamp_ns for s in states]
    assert [w[0] for w in omg] == [s.stamp_ns for s in states]
    assert [a[2] for a in att] == [s.attitude for s in states]          # bit for bit
    assert [m[2] for m in mom] == [s.body_momentum for s in states]
    assert [w[2] for w in omg] == [s.angular_velocity for s in states]
    assert {a[1] for a in att} == {'inertial'}
    assert {m[1] for m in mom} | {w[1] for w in omg} == set(frames)


@pytest.fixture
def domain():
    return nh.new_domain_id()


def start(domain, tmp_path, name, params):
    proc = nh.predictor(domain, tmp_path / f'{name}.log', params)
    graph = nh.Graph(domain)
    return proc, graph


def test_outputs_bad_telemetry_and_diagnostics(domain, tmp_path):
    samples, params = scenario_samples(7.0)
    params = dict(params, diagnostics_period=0.5, closure_gap_warn=1.0)
    proc, graph = start(domain, tmp_path, 'predictor', params)
    try:
        live = Live(graph)
        live.ready()
        first, second = samples[:300], samples[300:]
        live.send_all(first)
        # Bad telemetry, each between two good samples, rejected and counted.
        last = first[-1]
        good_inertia, lo = last.inertia, last.internal_momentum
        bad = [
            TelemetrySample(last.stamp_ns + 1, (math.nan,) + good_inertia[1:], lo),
            TelemetrySample(last.stamp_ns + 2, (-1.0,) + good_inertia[1:], lo),  # not pos. def.
            TelemetrySample(last.stamp_ns + 3, (1.0, 0.0, 0.0, 1.0, 0.0, 3.0), lo),  # 1 + 1 < 3
            TelemetrySample(last.stamp_ns + 4, good_inertia, (math.inf, 0.0, 0.0)),
            TelemetrySample(first[100].stamp_ns, good_inertia, lo),                 # old stamp
        ]
        for sample in bad:
            live.send(sample)
        unpaired = TelemetrySample(last.stamp_ns + 5, good_inertia, last.internal_momentum)
        live.send(unpaired, momentum=False)           # dropped once a newer sample completes
        live.send(TelemetrySample(last.stamp_ns + 6, good_inertia, last.internal_momentum),
                  frame='elsewhere')                  # both halves in another frame: fine ...
        live.send(TelemetrySample(last.stamp_ns + 7, good_inertia, last.internal_momentum),
                  inertia=False)
        live.send(TelemetrySample(last.stamp_ns + 7, good_inertia, last.internal_momentum),
                  momentum=False, frame='other')      # ... halves in different frames: not
        time.sleep(0.5)
        assert len(live.attitude) == len(first) + 1   # only the 'elsewhere' sample was good
        # Drop the accepted 'elsewhere' sample from the comparison by resending it offline.
        extra = TelemetrySample(last.stamp_ns + 6, good_inertia, last.internal_momentum)
        live.send_all(second)
        t_sent = time.monotonic()
        reference, loops = offline(first + [extra] + second, params)
        assert len(loops) >= 2
        graph.wait_for(lambda: len(live.omega) >= len(reference), 10)
        graph.wait_for(lambda: len(live.loops) >= len(loops), 10, 'loops')
        assert_states_equal(live.attitude, live.momentum, live.omega, reference,
                            {FRAME, 'elsewhere'})
        assert live.attitude[len(first)][1].header.frame_id == 'inertial'
        assert live.momentum[len(first)][1].header.frame_id == 'elsewhere'
        # One DiagnosticStatus per loop, stamped at its end, values exactly loop_status'.
        got = [nh.read_diagnostic_array(msg) for _, msg in live.loops]
        assert [stamp for stamp, _, _ in got] == [lp.end_ns for lp in loops]
        for (_stamp, _frame, statuses), loop in zip(got, loops):
            assert len(statuses) == 1
            level, name, message, values = loop_status(loop, 1.0)
            got_level, got_name, got_message, _hardware_id, got_values = statuses[0]
            assert (got_level, got_name, got_message) == (level, name, message)
            assert got_values == values
        # /diagnostics counts every rejection by reason.
        diag = live.last_diagnostics(after=t_sent)
        assert diag['samples_accepted'] == str(len(reference))
        assert diag['rejected_non_finite'] == '2'
        assert diag['rejected_not_positive_definite'] == '1'
        assert diag['rejected_triangle_inequality'] == '1'
        assert diag['rejected_out_of_order'] == '1'
        assert diag['rejected_unpaired'] == '1'
        assert diag['rejected_frame_mismatch'] == '1'
        assert diag['loops_closed'] == str(len(loops))
        assert float(diag['last_theta_m']) == loops[-1].theta_m
        assert diag['last_stamp_ns'] == str(samples[-1].stamp_ns)
        assert diag['kernel'] == active_kernel()
        # A late monitor still gets the last loop (transient local).
        late = graph.subscribe('/satphase/loop_phase', DiagnosticArray, nh.reliable(1, True))
        graph.wait_for(lambda: len(late) >= 1, 10, 'latched loop')
        assert nh.stamp_ns(late[-1][1].header.stamp) == loops[-1].end_ns
        # Quiet now: the node warns that telemetry is stale, and is still running.
        assert proc.returncode is None
        types = dict(graph.node.get_topic_names_and_types())
        assert types[TOPIC_ATTITUDE] == [TYPE_QUATERNION_STAMPED]
        assert types[TOPIC_BODY_MOMENTUM] == [TYPE_VECTOR3_STAMPED]
        assert types[TOPIC_ANGULAR_VELOCITY] == [TYPE_VECTOR3_STAMPED]
        assert types[TOPIC_LOOP_PHASE] == [TYPE_DIAGNOSTIC_ARRAY]
        assert types[TOPIC_DIAGNOSTICS] == [TYPE_DIAGNOSTIC_ARRAY]
        assert types[TOPIC_EVENTS] == [TYPE_DIAGNOSTIC_ARRAY]
        assert live.events == []      # neither a reset nor a parameter change in this run
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()


def _set(graph, **params) -> list:
    request = SetParameters.Request()
    for name, value in params.items():
        if isinstance(value, bool):
            pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        elif isinstance(value, float):
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        elif isinstance(value, str):
            pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        elif isinstance(value, list):
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                double_array_value=[float(v) for v in value])
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
        request.parameters.append(ParameterMsg(name=name, value=pv))
    return graph.call(SetParameters, '/attitude_predictor/set_parameters', request).results


def test_reset_time_jump_parameters_and_staleness(domain, tmp_path):
    samples, params = scenario_samples(1.5)
    params = dict(params, diagnostics_period=0.3, stale_timeout=0.5, pairing_timeout=0.3)
    proc, graph = start(domain, tmp_path, 'predictor', params)
    try:
        live = Live(graph)
        live.ready()
        # No telemetry yet: WARN, in words, once stale_timeout has passed since start-up
        # (the first reports may come earlier, while silence is still short: OK).
        graph.wait_for(lambda: live.last_diagnostics()['_level'] == '1', 5, 'a stale WARN')
        diag = live.last_diagnostics()
        assert diag['_level'] == '1' and 'no telemetry' in diag['_message']
        live.send_all(samples)
        reference, _ = offline(samples, params)
        # ~/reset, then the same stamps again: a fresh start, identical outputs.
        response = graph.call(Trigger, '/attitude_predictor/reset', Trigger.Request())
        assert response.success
        live.send_all(samples)
        n = len(samples)
        assert_states_equal(live.attitude[n:], live.momentum[n:], live.omega[n:], reference)
        # Without reset_on_time_jump a jump back is out_of_order ...
        time.sleep(0.4)   # a diagnostics period without accepted samples
        t0 = time.monotonic()
        for sample in samples[:20]:
            live.send(sample)
        graph.wait_for(lambda: live.last_diagnostics(after=t0)['rejected_out_of_order'] == '20',
                       5, '20 out-of-order rejections')
        periods = [nh.read_diagnostic_array(m)[2][0] for t, m in live.diagnostics if t > t0]
        rejecting = [st for st in periods if dict(st[4])['rejected_last_period'] != '0']
        assert rejecting and all(st[0] == 2 for st in rejecting)   # all rejected: ERROR
        assert 'rejected' in rejecting[0][2]
        assert len(live.attitude) == 2 * n
        # ... with it, the node resets and starts from that sample.
        results = _set(graph, reset_on_time_jump=True)
        assert results[0].successful, results[0].reason
        live.send_all(samples)
        assert_states_equal(live.attitude[2 * n:], live.momentum[2 * n:], live.omega[2 * n:],
                            reference)
        # Invalid or read-only run-time changes are refused with a reason.
        bad = _set(graph, integrator='rk4')
        assert not bad[0].successful and 'integrator' in bad[0].reason
        bad = _set(graph, initial_angular_velocity=[1.0, 2.0])
        assert not bad[0].successful and 'initial_angular_velocity' in bad[0].reason
        bad = _set(graph, qos_depth=5)
        assert not bad[0].successful and 'read-only' in bad[0].reason
        # An estimator change takes effect at the next reset.
        new_omega = [2.0, 0.0, 4.5]
        assert _set(graph, initial_angular_velocity=new_omega)[0].successful
        graph.call(Trigger, '/attitude_predictor/reset', Trigger.Request())
        live.send_all(samples)
        changed, _ = offline(samples, dict(params, initial_angular_velocity=new_omega))
        assert_states_equal(live.attitude[3 * n:], live.momentum[3 * n:], live.omega[3 * n:],
                            changed)
        # Half a sample whose partner never comes: dropped by the wall-clock timeout.
        late = TelemetrySample(samples[-1].stamp_ns + 10**9, samples[-1].inertia)
        t0 = time.monotonic()
        live.send(late, momentum=False)
        graph.wait_for(lambda: live.last_diagnostics(after=t0).get('rejected_unpaired') == '1',
                       5, 'unpaired half counted')
        assert len(live.attitude) == 4 * n
        # Bytes that are no InertiaStamped at all: counted as malformed, nothing else.
        t0 = time.monotonic()
        live.pub_i.publish(b'\x00\x01\x00\x00\x07')
        graph.wait_for(lambda: live.last_diagnostics(after=t0).get('rejected_malformed') == '1',
                       5, 'malformed message counted')
        assert len(live.attitude) == 4 * n
        # Each ~/reset and each accepted parameter change is one /satphase/events status,
        # placed after the last half of each topic received before it; refusals are none.
        last, jumped = samples[-1].stamp_ns, samples[19].stamp_ns
        graph.wait_for(lambda: len(live.event_statuses()) >= 4, 5, '4 events')
        events = live.event_statuses()
        assert [(level, name, hardware_id) for level, name, _, hardware_id, _ in events] == [
            (0, 'satphase/reset', '/attitude_predictor'),
            (0, 'satphase/parameters', '/attitude_predictor'),
            (0, 'satphase/parameters', '/attitude_predictor'),
            (0, 'satphase/reset', '/attitude_predictor')]
        values = [dict(status[4]) for status in events]
        assert [(v['event'], v['reason'], v['after_inertia_stamp_ns'],
                 v['after_internal_momentum_stamp_ns']) for v in values] == [
            ('reset', '~/reset', str(last), str(last)),
            ('parameters', 'set_parameters', str(jumped), str(jumped)),
            ('parameters', 'set_parameters', str(last), str(last)),
            ('reset', '~/reset', str(last), str(last))]
        assert [{k[len('parameter.'):]: json.loads(text) for k, text in v.items()
                 if k.startswith('parameter.')} for v in values] == [
            {}, {'reset_on_time_jump': True}, {'initial_angular_velocity': new_omega}, {}]
        assert proc.returncode is None
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()


@pytest.mark.parametrize('params, name', [
    ({'integrator': 'rk4'}, 'integrator'),
    ({'initial_angular_velocity': [1.0, 2.0, 3.0], 'angular_momentum': [1.0, 0.0, 0.0]},
     'initial_angular_velocity'),
    ({'loop_closure_fraction': 3.0}, 'loop_closure_fraction'),
    ({'qos_reliability': 'sometimes'}, 'qos_reliability'),
    ({'integration_tolerance': 1}, 'integration_tolerance'),
])
def test_invalid_parameters_at_start_up(domain, tmp_path, params, name):
    proc = nh.predictor(domain, tmp_path / 'bad.log', params)
    code, out = proc.exit_and_output(timeout=30)
    assert code == 2, out
    assert f"parameter '{name}'" in out
    assert 'Traceback' not in out


def test_inertia_alone_when_internal_momentum_is_off(domain, tmp_path):
    samples, params = scenario_samples(1.0)
    rigid = [TelemetrySample(s.stamp_ns, s.inertia) for s in samples]   # L_o = 0
    proc, graph = start(domain, tmp_path, 'predictor', dict(params, use_internal_momentum=False))
    try:
        live = Live(graph)
        graph.wait_for_subscribers(live.pub_i)
        # every output we count must be matched before sending (volatile QoS: a sample
        # published before its reader matched is never delivered)
        for topic in (TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY):
            graph.wait_for_publishers(topic)
        time.sleep(0.3)
        live.node_listens()
        assert live.pub_m.get_subscription_count() == 0     # not even subscribed
        for start_index in range(0, len(samples), 50):
            for sample in samples[start_index:start_index + 50]:
                live.send(sample, momentum=False)
            want = min(start_index + 50, len(samples))
            graph.wait_for(lambda: len(live.omega) >= want, 30)
        reference, _ = offline(rigid, params)
        assert_states_equal(live.attitude, live.momentum, live.omega, reference)
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()


def test_state_outputs_follow_their_subscribers(domain, tmp_path):
    """Each state's outputs are encoded only for topics somebody subscribes to: a subscriber
    that joins mid-stream gets every state from its first message on, bit for bit, and the
    topics subscribed all along lose nothing."""
    samples, params = scenario_samples(2.0)
    proc, graph = start(domain, tmp_path, 'predictor', dict(params, diagnostics_period=0.2))
    try:
        attitude = graph.subscribe(TOPIC_ATTITUDE, QuaternionStamped)
        diagnostics = graph.subscribe(TOPIC_DIAGNOSTICS, DiagnosticArray, nh.reliable(10))

        def published_topics() -> str:
            after = time.monotonic()
            graph.wait_for(lambda: diagnostics and diagnostics[-1][0] > after, 10,
                           '/diagnostics')
            pairs = dict(nh.read_diagnostic_array(diagnostics[-1][1])[2][0][4])
            return pairs['state_topics_published']

        pub_i = graph.publisher(TOPIC_INERTIA, InertiaStamped)
        pub_m = graph.publisher(TOPIC_INTERNAL_MOMENTUM, Vector3Stamped)
        graph.wait_for_subscribers(pub_i)
        graph.wait_for_subscribers(pub_m)
        graph.wait_for_publishers(TOPIC_ATTITUDE)
        time.sleep(0.3)
        # The node's own matched event for the attitude subscriber (late on a loaded machine:
        # a sample sent before it gives no attitude).
        graph.wait_for(lambda: TOPIC_ATTITUDE in published_topics().split(), 30,
                       'the node to match the attitude subscription')

        def send(sample: TelemetrySample) -> None:
            pub_i.publish(encode_inertia_stamped(sample.stamp_ns, FRAME, 0.0, ZERO,
                                                 sample.inertia))
            pub_m.publish(encode_vector3_stamped(sample.stamp_ns, FRAME,
                                                 sample.internal_momentum))

        # States the node has emitted after each number of samples (the stencil's lag).
        est = AttitudeEstimator(EstimatorConfig.from_parameters(params))
        emitted_after = [0]
        for sample in samples:
            emitted_after.append(emitted_after[-1] + len(est.feed(sample).states))

        def sent(count: int) -> None:      # until the node has answered ``count`` samples
            graph.wait_for(lambda: len(attitude) >= emitted_after[count], 30,
                           f'{emitted_after[count]} attitudes')

        half = len(samples) // 2
        for sample in samples[:half]:
            send(sample)
        sent(half)
        assert published_topics() == TOPIC_ATTITUDE
        momentum = graph.subscribe(TOPIC_BODY_MOMENTUM, Vector3Stamped)
        omega = graph.subscribe(TOPIC_ANGULAR_VELOCITY, Vector3Stamped)
        graph.wait_for_publishers(TOPIC_BODY_MOMENTUM)
        graph.wait_for_publishers(TOPIC_ANGULAR_VELOCITY)
        # One sample at a time until the node has seen both subscribers (its matched events).
        k = half
        while not (momentum and omega):
            assert k < len(samples) - 20, 'the new subscribers never got a message'
            send(samples[k])
            k += 1
            sent(k)
            time.sleep(0.02)
        for sample in samples[k:]:
            send(sample)
        sent(len(samples))
        graph.wait_for(lambda: len(momentum) >= 20 and len(omega) >= 20, 30)
        assert published_topics() == ' '.join((TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                                               TOPIC_ANGULAR_VELOCITY))
        graph.unsubscribe(TOPIC_ANGULAR_VELOCITY)
        graph.wait_for(lambda: published_topics() == f'{TOPIC_ATTITUDE} {TOPIC_BODY_MOMENTUM}',
                       10, 'the node to see the subscriber go')
        reference, _ = offline(samples, params)
        assert [nh.read_quaternion(m)[2] for _, m in attitude] == \
            [s.attitude for s in reference]                   # all of them, bit for bit
        stamps = [s.stamp_ns for s in reference]
        for store, field in ((momentum, 'body_momentum'), (omega, 'angular_velocity')):
            got = [nh.read_vector3(m) for _, m in store]
            first = stamps.index(got[0][0])
            assert first >= half                              # not published before
            assert [g[0] for g in got] == stamps[first:]      # then every state, in order
            assert [g[2] for g in got] == [getattr(s, field) for s in reference[first:]]
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()


def test_imu_with_its_covariance_published_and_recorded(domain, tmp_path):
    """With a noise level stated the node publishes /satphase/imu (sensor_msgs/Imu) for
    every state and records it: the covariances of the very pipeline the replay runs, fed
    the same samples offline, and the recording holds the same messages."""
    from sensor_msgs.msg import Imu

    from satphase.core.pipeline import Emitted, TelemetryPipeline
    from satphase.io.messages import TOPIC_IMU, decode_imu
    from satphase.io.telemetry import encode_outputs

    samples, params = scenario_samples(1.0)
    noise = {'inertia_noise': 1e-6, 'internal_momentum_noise': 1e-6,
             'initial_attitude_sigma': 1e-5}
    record = tmp_path / 'run.mcap'
    proc, graph = start(domain, tmp_path, 'predictor',
                        dict(params, **noise, record_path=str(record)))
    try:
        live = Live(graph)
        imu = graph.subscribe(TOPIC_IMU, Imu)
        graph.wait_for_publishers(TOPIC_IMU)
        live.ready()
        live.send_all(samples)
        graph.wait_for(lambda: len(imu) >= len(samples), 30, f'{len(samples)} Imu messages')
    finally:
        graph.close()
        code = proc.stop()
    assert code == 0, proc.output()
    pipe = TelemetryPipeline(dict(params, **noise), measured_attitude_available=False)
    out = Emitted()
    for sample in samples:
        out.extend(pipe.add_inertia(sample.stamp_ns, sample.inertia, FRAME))
        out.extend(pipe.add_internal_momentum(sample.stamp_ns, sample.internal_momentum, FRAME))
    expected = [decode_imu(data) for topic, _stamp, data in encode_outputs(out, 'inertial', 1e-3)
                if topic == TOPIC_IMU]
    assert len(expected) == len(samples)
    got = [msg for _, msg in imu]
    assert [nh.stamp_ns(m.header.stamp) for m in got] == [e.stamp_ns for e in expected]
    for m, e in zip(got, expected):
        assert m.header.frame_id == FRAME
        assert (m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w) == \
            e.orientation
        assert tuple(m.orientation_covariance) == e.orientation_covariance
        assert tuple(m.angular_velocity_covariance) == e.angular_velocity_covariance
        assert m.linear_acceleration_covariance[0] == -1.0
    from mcap.reader import make_reader
    with open(record, 'rb') as f:
        recorded = [decode_imu(message.data) for _s, channel, message
                    in make_reader(f).iter_messages(topics=[TOPIC_IMU])]
    assert recorded == expected
