"""The telemetry simulator node: publishes a scenario's telemetry, then exits.

``/satphase/inertia`` (InertiaStamped) and ``/satphase/internal_momentum`` (Vector3Stamped)
per sample, stamps = start epoch + k / rate exactly in integer ns (the scenario's own
sampling), and ``/satphase/truth/attitude`` (QuaternionStamped) where the scenario gives
truth, and with ``measured_attitude_rate`` > 0 ``/satphase/measured_attitude``
(QuaternionStamped, frame ``inertial_frame_id``) made from the truth with noise, bias and the
optional anomaly (:func:`satphase.simulate.simulated_measurements`), each published after the
last telemetry sample not later than its stamp. ``speed`` 1 = real time, N = N times
faster, 0 = as fast as the subscribers acknowledge. ``duration`` 0 (the default) is the
scenario's own (``default_duration``: two full loops or more). Publishing starts once each
telemetry topic has ``min_subscribers`` (2 for a predictor and a ``satphase record``, so both
get the first sample; at most ``wait_for_subscribers`` s). After the last sample it lingers
so reliable subscribers get everything. SIGINT / SIGTERM stop it quietly (exit 0).

Run: ``telemetry_simulator --ros-args --params-file config/telemetry_simulator.yaml``.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import rclpy
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from satphase.core.parameters import SIMULATOR_NODE_NAME, SIMULATOR_PARAMETERS
from satphase.errors import ParameterError, SatphaseError
from satphase.io.messages import (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_MEASURED_ATTITUDE,
                                  TOPIC_TRUTH_ATTITUDE, encode_inertia_stamped,
                                  encode_quaternion_stamped, encode_vector3_stamped)
from satphase.io.yaml_text import YamlTextError, load_yaml
from satphase.nodes.node_parameters import declare_parameters

NODE_NAME = SIMULATOR_NODE_NAME
EXIT_BAD_PARAMETERS = 2
_AS_FAST_AS_POSSIBLE = 1e6   # speed at or above this (or 0) = no pacing


class TelemetrySimulator(Node):
    """Holds the parameters, publishers and the precomputed samples."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.startup_error: str | None = None
        self.stopped = False     # by a signal, before the last sample
        self.sent = 0
        try:
            self.values = self._declare()
            self._prepare()
        except (ParameterError, SatphaseError) as err:
            self.startup_error = str(err)
            return
        depth = int(self.values['qos_depth'])
        reliable = self.values['qos_reliability'] == 'reliable'
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=(ReliabilityPolicy.RELIABLE if reliable
                                      else ReliabilityPolicy.BEST_EFFORT),
                         durability=DurabilityPolicy.VOLATILE)
        self.reliable = reliable
        self.depth = depth
        self.pub_inertia = self.create_publisher(InertiaStamped, TOPIC_INERTIA, qos)
        self.pub_momentum = None
        if self.values['use_internal_momentum']:
            self.pub_momentum = self.create_publisher(Vector3Stamped,
                                                      TOPIC_INTERNAL_MOMENTUM, qos)
        self.pub_truth = None
        if self.truth:
            self.pub_truth = self.create_publisher(QuaternionStamped, TOPIC_TRUTH_ATTITUDE,
                                                   qos)
        self.pub_measured = None
        if self.measurements:
            self.pub_measured = self.create_publisher(QuaternionStamped,
                                                      TOPIC_MEASURED_ATTITUDE, qos)

    def _declare(self) -> dict[str, Any]:
        values = declare_parameters(self, SIMULATOR_PARAMETERS, ('node',))
        for spec in SIMULATOR_PARAMETERS:
            spec.check(values[spec.name])
        return values

    def _prepare(self) -> None:
        from satphase.core.scenarios import make_scenario
        from satphase.simulate import simulated_measurements

        v = self.values
        overrides = None
        if v['scenario_overrides'].strip():
            try:
                overrides = load_yaml(v['scenario_overrides'], 'scenario_overrides')
            except YamlTextError as err:
                raise ParameterError('scenario_overrides', err.reason) from None
            if not isinstance(overrides, dict):
                raise ParameterError('scenario_overrides',
                                     f'expected a YAML mapping, got {overrides!r}')
        self.scenario = make_scenario(v['scenario'], overrides)
        self.duration = self.scenario.run_duration(float(v['duration']))   # 0: the scenario's
        start_ns = int(v['start_stamp_ns'])
        if start_ns <= 0:
            start_ns = self.get_clock().now().nanoseconds // 1_000_000 * 1_000_000
        self.start_ns = start_ns
        self.samples = self.scenario.sample(self.duration, float(v['rate']), start_ns)
        self.truth = []
        if v['publish_truth'] and self.samples:
            try:
                self.truth = list(self.scenario.truth([s.stamp_ns for s in self.samples]))
            except (NotImplementedError, SatphaseError) as err:
                self.get_logger().info(f'no truth for scenario {v["scenario"]!r}: {err}')
                self.truth = []
        self.measurements = simulated_measurements(self.scenario, start_ns, self.duration, v)

    def _telemetry_publishers(self) -> list[Any]:
        return [p for p in (self.pub_inertia, self.pub_momentum, self.pub_measured)
                if p is not None]

    @property
    def telemetry_topics(self) -> list[str]:
        """The topics :meth:`wait_for_subscribers` counts the subscribers of."""
        return [p.topic_name for p in self._telemetry_publishers()]

    def wait_for_subscribers(self) -> bool:
        """Wait (bounded) for min_subscribers on each telemetry topic; False on timeout."""
        deadline = time.monotonic() + float(self.values['wait_for_subscribers'])
        need = int(self.values['min_subscribers'])
        pubs = self._telemetry_publishers()
        while any(p.get_subscription_count() < need for p in pubs):
            if time.monotonic() >= deadline or not rclpy.ok(context=self.context):
                return False
            time.sleep(0.02)
        time.sleep(0.1)   # let the new matches settle on both sides
        return True

    def run(self) -> int:
        """Publish every sample, paced by ``speed``; returns the number published.

        A SIGINT or SIGTERM (rclpy's handlers shut the context down, at any point, even
        between the check and a publish) ends it early with :attr:`stopped` set.
        """
        try:
            return self._publish_all()
        except Exception:   # noqa: BLE001 - a publish on the context a signal shut down
            if rclpy.ok(context=self.context):
                raise
            self.stopped = True
            return self.sent

    def _publish_all(self) -> int:
        v = self.values
        speed = float(v['speed'])
        paced = 0.0 < speed < _AS_FAST_AS_POSSIBLE
        frame, inertial = v['frame_id'], v['inertial_frame_id']
        zero = (0.0, 0.0, 0.0)
        pub_i, pub_m, pub_t = self.pub_inertia, self.pub_momentum, self.pub_truth
        truth = self.truth
        measurements, pub_a = self.measurements, self.pub_measured
        next_measurement = 0
        t0 = time.monotonic()
        start_ns = self.start_ns
        self.sent = 0
        for k, sample in enumerate(self.samples):
            if not rclpy.ok(context=self.context):
                self.stopped = True
                return self.sent
            if paced:
                due = t0 + (sample.stamp_ns - start_ns) * 1e-9 / speed
                delay = due - time.monotonic()
                if delay > 0.0005:
                    time.sleep(delay)
            # Serialized by satphase.io (publish(bytes)): the bytes a bag of the run holds.
            pub_i.publish(encode_inertia_stamped(sample.stamp_ns, frame, 0.0, zero,
                                                 sample.inertia))
            if pub_m is not None:
                pub_m.publish(encode_vector3_stamped(sample.stamp_ns, frame,
                                                     sample.internal_momentum))
            if pub_t is not None and k < len(truth):
                pub_t.publish(encode_quaternion_stamped(truth[k].stamp_ns, inertial,
                                                        truth[k].attitude))
            while pub_a is not None and next_measurement < len(measurements) \
                    and measurements[next_measurement][0] <= sample.stamp_ns:
                stamp, quaternion = measurements[next_measurement]
                pub_a.publish(encode_quaternion_stamped(stamp, inertial, quaternion))
                next_measurement += 1
            self.sent += 1
        if pub_a is not None:
            for stamp, quaternion in measurements[next_measurement:]:
                pub_a.publish(encode_quaternion_stamped(stamp, inertial, quaternion))
        linger = float(v['linger'])
        if self.reliable and linger > 0:
            # Returns as soon as every subscriber acknowledged everything (or after linger).
            self._wait_acked(timeout=linger)
        elif linger > 0:
            time.sleep(linger)
        return self.sent

    def _wait_acked(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for pub in (self.pub_inertia, self.pub_momentum, self.pub_truth, self.pub_measured):
            if pub is not None:
                left = max(0.0, deadline - time.monotonic())
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = TelemetrySimulator()
        if node.startup_error is not None:
            node.get_logger().error(f'invalid parameters, not starting: {node.startup_error}')
            code = EXIT_BAD_PARAMETERS
        else:
            log = node.get_logger()
            v = node.values
            wait = float(v['wait_for_subscribers'])
            if wait > 0 and int(v['min_subscribers']) > 0:
                log.info(f"waiting up to {wait:g} s for {v['min_subscribers']} subscriber(s) "
                         f"on {', '.join(node.telemetry_topics)} (min_subscribers)")
                if not node.wait_for_subscribers() and rclpy.ok(context=node.context):
                    log.warning(f"fewer than {v['min_subscribers']} subscriber(s) on the "
                                f'telemetry topics after {wait:g} s; publishing anyway')
            if rclpy.ok(context=node.context):
                log.info(f"scenario {v['scenario']!r}: {node.duration:g} s, "
                         f"{len(node.samples)} samples at {v['rate']} Hz from stamp "
                         f"{node.start_ns} ns, speed {v['speed']}"
                         + (', with truth' if node.truth else ''))
                sent = node.run()
                if not node.stopped:   # (stopped: the context is down, rosout with it)
                    log.info(f'done: {sent} samples published')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
