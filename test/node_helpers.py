"""Helpers of the node tests: isolated DDS domains, node processes, an in-process echo.

Every test gets its own ``ROS_DOMAIN_ID`` (from the pid and a counter) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; processes run with timeouts and are killed
in ``finally``. :class:`Graph` is the test process's own participant (what
``ros2 topic echo`` / ``ros2 service call`` would be), spun by a background thread.

Telemetry is published as bytes made by the :mod:`satphase.io.messages` encoders (as the
simulator node does); outputs are received as rclpy message objects -- so rclpy's own
deserializer checks the nodes' bytes -- and read by the ``read_*`` helpers below into the
very tuples the ``satphase.io.messages`` decoders return.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

NS = 1_000_000_000
ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

_counter = itertools.count()


def new_domain_id() -> int:
    """A domain id in 1..232 unlikely to collide with other test processes."""
    return (os.getpid() * 31 + next(_counter) * 7) % 232 + 1


def node_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return env


class Proc:
    """A child process with its output in a log file; stop() / kill() are idempotent."""

    def __init__(self, argv: list[str], domain_id: int, log_path: Path,
                 cwd: Path | None = None) -> None:
        self.argv = argv
        self.log_path = log_path
        self._log = open(log_path, 'wb')  # noqa: SIM115
        self.popen = subprocess.Popen(argv, env=node_env(domain_id), stdout=self._log,
                                      stderr=subprocess.STDOUT, cwd=str(cwd or ROOT),
                                      start_new_session=True)

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait, SIGKILL fallback; the exit code (None if it had to be killed)."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
                return None
        self._log.close()
        return self.popen.returncode

    def exit_and_output(self, timeout: float) -> tuple[int, str]:
        """Wait for a process that should end by itself (killed if it does not);
        its exit code and output."""
        try:
            code = self.wait(timeout=timeout)
        finally:
            self.kill()
        return code, self.output()

    def kill(self) -> None:
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(timeout=10)
        self._log.close()

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')


def stamp_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` -> integer ns."""
    return stamp.sec * NS + stamp.nanosec


def read_vector3(msg: Any) -> tuple[int, str, tuple[float, float, float]]:
    """(stamp_ns, frame_id, (x, y, z)) of an rclpy Vector3Stamped."""
    v = msg.vector
    return stamp_ns(msg.header.stamp), msg.header.frame_id, (v.x, v.y, v.z)


def read_quaternion(msg: Any) -> tuple[int, str, tuple[float, float, float, float]]:
    """(stamp_ns, frame_id, (x, y, z, w)) of an rclpy QuaternionStamped."""
    q = msg.quaternion
    return stamp_ns(msg.header.stamp), msg.header.frame_id, (q.x, q.y, q.z, q.w)


def read_inertia(msg: Any) -> tuple[int, str, float, tuple[float, float, float],
                                    tuple[float, float, float, float, float, float]]:
    """(stamp_ns, frame_id, mass, com, (ixx, ixy, ixz, iyy, iyz, izz)) of an InertiaStamped."""
    i = msg.inertia
    return (stamp_ns(msg.header.stamp), msg.header.frame_id, i.m, (i.com.x, i.com.y, i.com.z),
            (i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz))


def read_diagnostic_array(msg: Any
                          ) -> tuple[int, str, list[tuple[int, str, str, str,
                                                          list[tuple[str, str]]]]]:
    """(stamp_ns, frame_id, [(level, name, message, hardware_id, [(key, value)])]) of an
    rclpy DiagnosticArray (``level`` an int, rclpy gives a 1-byte ``bytes``)."""
    return (stamp_ns(msg.header.stamp), msg.header.frame_id,
            [(st.level[0], st.name, st.message, st.hardware_id,
              [(kv.key, kv.value) for kv in st.values]) for st in msg.status])


def predictor(domain_id: int, log_path: Path, params: dict[str, Any] | None = None,
              params_file: Path | None = None) -> Proc:
    """Start the attitude predictor node with ``-p`` overrides."""
    argv = [PYTHON, '-m', 'satphase.nodes.attitude_predictor', '--ros-args']
    if params_file is not None:
        argv += ['--params-file', str(params_file)]
    for name, value in (params or {}).items():
        argv += ['-p', f'{name}:={ros_value(value)}']
    return Proc(argv, domain_id, log_path)


def ros_value(value: Any) -> str:
    """A ``-p name:=value`` value text (YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_value(v) for v in value) + ']'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str) and value == '':
        return "''"
    return str(value)


def reliable(depth: int = 1000, latched: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


class Graph:
    """The test's own participant in ``domain_id``: subscriptions collect, publishers send."""

    def __init__(self, domain_id: int, name: str = 'satphase_test') -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[tuple[float, Any]]] = {}
        self._subscriptions: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutdown races
                if self._stop:
                    return

    def subscribe(self, topic: str, msg_type: Any, qos: QoSProfile | None = None,
                  raw: bool = False) -> list[tuple[float, Any]]:
        store: list[tuple[float, Any]] = self.received.setdefault(topic, [])

        def callback(msg: Any) -> None:
            store.append((time.monotonic(), msg))

        self._subscriptions[topic] = self.node.create_subscription(
            msg_type, topic, callback, qos or reliable(), raw=raw)
        return store

    def unsubscribe(self, topic: str) -> None:
        """Destroy this graph's subscription to ``topic`` (what it received stays)."""
        self.node.destroy_subscription(self._subscriptions.pop(topic))

    def publisher(self, topic: str, msg_type: Any, qos: QoSProfile | None = None):
        return self.node.create_publisher(msg_type, topic, qos or reliable())

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str = '') -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f'timed out after {timeout} s waiting for {what or predicate}')
            time.sleep(0.01)

    def wait_for_subscribers(self, publisher, count: int = 1, timeout: float = 15.0) -> None:
        self.wait_for(lambda: publisher.get_subscription_count() >= count, timeout,
                      f'{count} subscriber(s) on {publisher.topic_name}')

    def wait_for_publishers(self, topic: str, count: int = 1, timeout: float = 15.0) -> None:
        """Until ``count`` publishers are on the graph and, where this graph subscribes to
        ``topic``, matched by that subscription (discovery alone is not delivery)."""
        subscription = self._subscriptions.get(topic)
        self.wait_for(lambda: self.node.count_publishers(topic) >= count and (
            subscription is None or subscription.get_publisher_count() >= count), timeout,
            f'{count} publisher(s) on {topic}')

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f'service {name} not available')
            future = client.call_async(request)
            self.wait_for(future.done, timeout, f'response of {name}')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
        try:
            self.executor.shutdown(timeout_sec=1)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)
