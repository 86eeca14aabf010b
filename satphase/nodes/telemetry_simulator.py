"""The telemetry simulator node: publishes a scenario's telemetry, then exits.

``/satphase/inertia`` (InertiaStamped) and ``/satphase/internal_momentum`` (Vector3Stamped)
per sample, stamps = start epoch + k / rate exactly in integer ns (the scenario's own
sampling), and ``/satphase/truth/attitude`` (QuaternionStamped) where the scenario gives
truth. ``speed`` 1 = real time, N = N times faster, 0 = as fast as the subscribers
acknowledge. After the last sample it lingers so reliable subscribers get everything.

Run: ``telemetry_simulator --ros-args --params-file config/telemetry_simulator.yaml``.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import rclpy
import yaml
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from satphase.errors import ParameterError, SatphaseError
from satphase.nodes import conversions as cv
from satphase.nodes.node_parameters import _B, _D, _I, _S, ParamSpec

NODE_NAME = 'telemetry_simulator'
EXIT_BAD_PARAMETERS = 2
_AS_FAST_AS_POSSIBLE = 1e6   # speed at or above this (or 0) = no pacing

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('scenario', _S, 'antenna_axis3',
              'Scenario name (satphase.core.scenarios.SCENARIO_NAMES).', read_only=True),
    ParamSpec('scenario_overrides', _S, '',
              "Scenario settings overriding its defaults, as a YAML mapping ('' = none).",
              read_only=True),
    ParamSpec('rate', _D, 100.0, 'Telemetry sample rate, Hz.', 1e-3, 1e6, read_only=True),
    ParamSpec('duration', _D, 10.0, 'Scenario time span to publish, s.', 0.0, 1e7,
              read_only=True),
    ParamSpec('speed', _D, 1.0,
              'Playback speed factor: 1 = real time, N = N x faster, 0 = as fast as possible.',
              0.0, 1e9, read_only=True),
    ParamSpec('start_stamp_ns', _I, 0,
              'Stamp of the first sample, integer ns since the epoch (0 = the node clock at '
              'start, rounded down to a whole ms).', 0, 2**62, read_only=True),
    ParamSpec('frame_id', _S, 'body', 'frame_id of the telemetry (the body reference frame).',
              read_only=True),
    ParamSpec('inertial_frame_id', _S, 'inertial', 'frame_id of the truth attitude.',
              read_only=True),
    ParamSpec('publish_truth', _B, True,
              'Publish /satphase/truth/attitude where the scenario gives truth.', read_only=True),
    ParamSpec('use_internal_momentum', _B, True,
              'Publish /satphase/internal_momentum (false: inertia only).', read_only=True),
    ParamSpec('qos_depth', _I, 1000, 'History depth of the publishers, messages.', 1, 1000000,
              read_only=True),
    ParamSpec('qos_reliability', _S, 'reliable', "'reliable' or 'best_effort'.",
              read_only=True),
    ParamSpec('wait_for_subscribers', _D, 10.0,
              'Wait up to this long, s, for a subscriber on /satphase/inertia before '
              'publishing (0 = do not wait).', 0.0, 3600.0, read_only=True),
    ParamSpec('min_subscribers', _I, 1,
              'Subscribers each telemetry topic must have before publishing starts (e.g. 2 '
              'for a predictor and a recorder); waits at most wait_for_subscribers.',
              0, 1000, read_only=True),
    ParamSpec('linger', _D, 1.0,
              'Time, s, to stay up after the last sample so reliable subscribers get '
              'everything.', 0.0, 3600.0, read_only=True),
)


class TelemetrySimulator(Node):
    """Holds the parameters, publishers and the precomputed samples."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.startup_error: str | None = None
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
        self.pub_inertia = self.create_publisher(InertiaStamped, cv.TOPIC_INERTIA, qos)
        self.pub_momentum = None
        if self.values['use_internal_momentum']:
            self.pub_momentum = self.create_publisher(Vector3Stamped,
                                                      cv.TOPIC_INTERNAL_MOMENTUM, qos)
        self.pub_truth = None
        if self.truth:
            self.pub_truth = self.create_publisher(QuaternionStamped, cv.TOPIC_TRUTH_ATTITUDE,
                                                   qos)

    def _declare(self) -> dict[str, Any]:
        values = {}
        for spec in SPECS:
            try:
                param = self.declare_parameter(spec.name, spec.default, spec.descriptor())
            except Exception as err:  # noqa: BLE001 - rclpy's parameter exceptions
                raise ParameterError(spec.name, str(err)) from None
            values[spec.name] = param.value
        if values['qos_reliability'] not in ('reliable', 'best_effort'):
            raise ParameterError('qos_reliability',
                                 f"must be 'reliable' or 'best_effort', got "
                                 f"{values['qos_reliability']!r}")
        return values

    def _prepare(self) -> None:
        from satphase.core.scenarios import make_scenario

        v = self.values
        overrides = None
        if v['scenario_overrides'].strip():
            try:
                overrides = yaml.safe_load(v['scenario_overrides'])
            except yaml.YAMLError as err:
                raise ParameterError('scenario_overrides', f'not valid YAML: {err}') from None
            if not isinstance(overrides, dict):
                raise ParameterError('scenario_overrides',
                                     f'expected a YAML mapping, got {overrides!r}')
        self.scenario = make_scenario(v['scenario'], overrides)
        start_ns = int(v['start_stamp_ns'])
        if start_ns <= 0:
            start_ns = self.get_clock().now().nanoseconds // 1_000_000 * 1_000_000
        self.start_ns = start_ns
        self.samples = self.scenario.sample(float(v['duration']), float(v['rate']), start_ns)
        self.truth = []
        if v['publish_truth'] and self.samples:
            try:
                self.truth = list(self.scenario.truth([s.stamp_ns for s in self.samples]))
            except (NotImplementedError, SatphaseError) as err:
                self.get_logger().info(f'no truth for scenario {v["scenario"]!r}: {err}')
                self.truth = []

    def wait_for_subscribers(self) -> bool:
        """Wait (bounded) for min_subscribers on each telemetry topic; False on timeout."""
        deadline = time.monotonic() + float(self.values['wait_for_subscribers'])
        need = int(self.values['min_subscribers'])
        pubs = [p for p in (self.pub_inertia, self.pub_momentum) if p is not None]
        while any(p.get_subscription_count() < need for p in pubs):
            if time.monotonic() >= deadline or not rclpy.ok(context=self.context):
                return False
            time.sleep(0.02)
        time.sleep(0.1)   # let the new matches settle on both sides
        return True

    def run(self) -> int:
        """Publish every sample, paced by ``speed``; returns the number published."""
        v = self.values
        speed = float(v['speed'])
        paced = 0.0 < speed < _AS_FAST_AS_POSSIBLE
        frame, inertial = v['frame_id'], v['inertial_frame_id']
        inertia_msg, momentum_msg = InertiaStamped(), Vector3Stamped()
        truth_msg = QuaternionStamped()
        pub_i, pub_m, pub_t = self.pub_inertia, self.pub_momentum, self.pub_truth
        truth = self.truth
        t0 = time.monotonic()
        start_ns = self.start_ns
        sent = 0
        for k, sample in enumerate(self.samples):
            if not rclpy.ok(context=self.context):
                break
            if paced:
                due = t0 + (sample.stamp_ns - start_ns) * 1e-9 / speed
                delay = due - time.monotonic()
                if delay > 0.0005:
                    time.sleep(delay)
            pub_i.publish(cv.inertia_to_msg(sample.stamp_ns, sample.inertia, frame, inertia_msg))
            if pub_m is not None:
                pub_m.publish(cv.vector_to_msg(sample.stamp_ns, sample.internal_momentum, frame,
                                               momentum_msg))
            if pub_t is not None and k < len(truth):
                pub_t.publish(cv.quaternion_to_msg(truth[k].stamp_ns, truth[k].attitude,
                                                   inertial, truth_msg))
            sent += 1
        linger = float(v['linger'])
        if self.reliable and linger > 0:
            # Returns as soon as every subscriber acknowledged everything (or after linger).
            self._wait_acked(timeout=linger)
        elif linger > 0:
            time.sleep(linger)
        return sent

    def _wait_acked(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        for pub in (self.pub_inertia, self.pub_momentum, self.pub_truth):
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
            if float(v['wait_for_subscribers']) > 0 and not node.wait_for_subscribers():
                log.warning(f"fewer than {v['min_subscribers']} subscriber(s) on the telemetry "
                            f"topics after {v['wait_for_subscribers']} s; publishing anyway")
            log.info(f"scenario {v['scenario']!r}: {len(node.samples)} samples at "
                     f"{v['rate']} Hz from stamp {node.start_ns} ns, speed {v['speed']}"
                     + (', with truth' if node.truth else ''))
            sent = node.run()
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
