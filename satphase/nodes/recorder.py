"""``satphase record``: record live topics to a ROS 2 MCAP bag (serialized bytes as is).

Topics and types are discovered from the graph and re-polled every ``--poll`` s, so late
publishers are picked up. Subscriptions are ``raw`` (the CDR bytes go straight into the
bag, log time = receive time of the node clock, ns); the schema text is what rosbag2
writes (:mod:`satphase.io.definitions`): built in for satphase's types, else from the
installed ``.msg`` (or ``.idl``) files (topics of a type with neither are skipped with a
warning). QoS follows the publishers:
reliable if all of them are, transient-local if all of them are (late-joining latched
topics such as ``/satphase/loop_phase`` still get their last message).

Crash safety: the bag writer finalizes and flushes a chunk at least every
``--flush-interval`` s (and a timer flushes when traffic stops), so ``kill -9`` loses at
most about that much; SIGINT / SIGTERM close the file properly (summary and index).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from satphase.core.parameters import PAIRED_INITIAL_STATE
from satphase.errors import SatphaseError
from satphase.io.definitions import message_definition

NODE_NAME = 'satphase_recorder'
DEFAULT_PREFIXES = ('/satphase/',)
DEFAULT_TOPICS = ('/diagnostics',)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``satphase record``."""
    parser.add_argument('topics', nargs='*',
                        help='topics to record (default: every /satphase/* topic and '
                             '/diagnostics)')
    parser.add_argument('-o', '--output', required=True, help='output .mcap file')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='stop by itself after S seconds')
    parser.add_argument('--max-bytes', type=int, default=None, metavar='N',
                        help='start a new file (OUT_0.mcap, OUT_1.mcap, ...) every ~N bytes')
    parser.add_argument('--max-duration', type=float, default=None, metavar='S',
                        help='start a new file every S seconds of log time')
    parser.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd')
    parser.add_argument('--flush-interval', type=float, default=0.5, metavar='S',
                        help='flush to disk at least every S seconds (crash safety, '
                             'default 0.5)')
    parser.add_argument('--poll', type=float, default=0.5, metavar='S',
                        help='re-discover topics every S seconds (default 0.5)')
    parser.add_argument('--qos-depth', type=int, default=1000,
                        help='subscription history depth (default 1000)')
    parser.add_argument('--parameters-from', default='/attitude_predictor', metavar='NODE',
                        help="store this node's estimator parameters in the bag (metadata "
                             "satphase.parameters, what 'satphase replay' reads) once it "
                             "appears; '' = don't (default /attitude_predictor)")
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')


def _message_class(type_name: str) -> Any:
    parts = type_name.split('/')
    if len(parts) != 3:
        raise LookupError(f'not a message type name: {type_name!r}')
    package, kind, name = parts
    module = importlib.import_module(f'{package}.{kind}')
    return getattr(module, name)


#: Parameters of the predictor that may be unset (exactly one of the two is).
_OPTIONAL_PARAMETERS = frozenset(PAIRED_INITIAL_STATE)


class Recorder(Node):
    """Discovers topics, subscribes raw, writes every message to the bag writer."""

    def __init__(self, writer: Any, topics: list[str], *, poll: float = 0.5,
                 qos_depth: int = 1000, flush_interval: float = 0.5,
                 parameters_from: str = '') -> None:
        super().__init__(NODE_NAME)
        self.writer = writer
        self.explicit = list(topics)
        self.qos_depth = qos_depth
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self._subs: dict[str, Any] = {}
        self._written_since_flush = False
        self.errors = 0
        self.parameters_from = parameters_from.rstrip('/')
        if self.parameters_from and not self.parameters_from.startswith('/'):
            self.parameters_from = '/' + self.parameters_from
        self.parameters_stored = False
        self._param_client = None
        self._param_future: tuple[float, dict[tuple[str, ...], Any]] | None = None
        if self.parameters_from:
            # Created before spinning starts (not from a timer callback later).
            from rcl_interfaces.srv import GetParameters
            self._param_client = self.create_client(
                GetParameters, f'{self.parameters_from}/get_parameters')
        self._discover()
        self.create_timer(poll, self._discover)
        if flush_interval and flush_interval > 0:
            self.create_timer(flush_interval, self._flush)

    def _wanted(self, topic: str) -> bool:
        if self.explicit:
            return topic in self.explicit
        return topic.startswith(DEFAULT_PREFIXES) or topic in DEFAULT_TOPICS

    def _qos(self, topic: str) -> QoSProfile:
        infos = self.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.qos_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _discover(self) -> None:
        try:
            for topic, types in self.get_topic_names_and_types():
                if topic in self._subs or topic in self.skipped or not self._wanted(topic):
                    continue
                if not self.get_publishers_info_by_topic(topic):
                    continue   # only subscribers so far: wait for a publisher (its QoS)
                self._subscribe(topic, types)
            if self.parameters_from and not self.parameters_stored:
                self._fetch_parameters()
        except Exception as err:  # noqa: BLE001 - a timer never raises
            self.errors += 1
            self.get_logger().error(f'topic discovery failed: {err}', throttle_duration_sec=5.0)

    def _subscribe(self, topic: str, types: list[str]) -> None:
        type_name = types[0]
        if len(types) > 1:
            self.get_logger().warning(f'{topic} has several types {types}: recording {type_name}')
        try:
            definition = message_definition(type_name)
            msg_class = _message_class(type_name)
        except (LookupError, ImportError, AttributeError, OSError) as err:
            self.skipped[topic] = str(err)
            self.get_logger().warning(f'skipping {topic} ({type_name}): no message definition '
                                      f'available ({err})')
            return
        self.writer.add_topic(topic, type_name, definition.text,
                              schema_encoding=definition.encoding)
        self.counts[topic] = 0
        write = self.writer.write
        clock = self.get_clock()
        counts = self.counts

        def callback(data: bytes, topic: str = topic) -> None:
            try:
                write(topic, clock.now().nanoseconds, data)
                counts[topic] += 1
                self._written_since_flush = True
            except Exception as err:  # noqa: BLE001 - a callback never raises
                self.errors += 1
                self.get_logger().error(f'writing {topic} failed: {err}',
                                        throttle_duration_sec=1.0)

        self._subs[topic] = self.create_subscription(msg_class, topic, callback,
                                                     self._qos(topic), raw=True)
        self.get_logger().info(f'recording {topic} ({type_name})')

    def _fetch_parameters(self) -> None:
        """Ask the predictor for its parameters (once its service is up), store them.

        Called from the discovery timer, which also collects the answers (no future
        callbacks needed). The service answers nothing at all when any requested parameter
        is unset (as one of initial_angular_velocity / angular_momentum always is), so those
        two are asked alone and the rest in one request: three requests, not one per name
        (dozens at once can overflow the service's request queue, depth 10; a recorder that
        asked per name once never got its answers on a loaded machine).
        """
        from rcl_interfaces.srv import GetParameters

        from satphase.nodes.node_parameters import RECORDED_NAMES

        names = list(RECORDED_NAMES)
        pending = self._param_future
        if pending is not None:
            asked_at, futures = pending
            if all(f.done() for f in futures.values()):
                self._param_future = None
                self._store_parameters(names, futures)
            elif time.monotonic() - asked_at > 5.0:
                self._param_future = None          # no answer: ask again
            return
        if self._param_client is None:
            self._param_client = self.create_client(
                GetParameters, f'{self.parameters_from}/get_parameters')
        if not self._param_client.service_is_ready():
            return
        groups = [[n for n in names if n not in _OPTIONAL_PARAMETERS]] + [
            [n] for n in names if n in _OPTIONAL_PARAMETERS]
        futures = {tuple(group): self._param_client.call_async(GetParameters.Request(names=group))
                   for group in groups}
        self._param_future = (time.monotonic(), futures)

    def _store_parameters(self, names: list[str], futures: dict[tuple[str, ...], Any]) -> None:
        from rclpy.parameter import parameter_value_to_python

        from satphase.io.metadata import PARAMETERS_METADATA_NAME
        from satphase.nodes.node_parameters import recorded_parameters

        values: dict[str, Any] = {name: None for name in names}
        for group, future in futures.items():
            got = future.result().values
            if len(got) == len(group):
                values.update(zip(group, (parameter_value_to_python(v) for v in got)))
        if any(values[n] is None for n in names if n not in _OPTIONAL_PARAMETERS):
            return                                 # still starting up: ask again
        self.writer.add_metadata(PARAMETERS_METADATA_NAME, recorded_parameters(values))
        self.parameters_stored = True
        self.get_logger().info(f'stored the parameters of {self.parameters_from}')

    def _flush(self) -> None:
        if not self._written_since_flush:
            return
        try:
            self.writer.flush()
            self._written_since_flush = False
        except Exception as err:  # noqa: BLE001
            self.errors += 1
            self.get_logger().error(f'flush failed: {err}', throttle_duration_sec=5.0)


def open_writer(args: argparse.Namespace) -> Any:
    from satphase.io.writer import BagWriter, RotatingBagWriter

    options = dict(overwrite=args.overwrite, compression=args.compression,
                   flush_interval_s=args.flush_interval if args.flush_interval > 0 else None)
    if args.max_bytes is not None or args.max_duration is not None:
        return RotatingBagWriter(args.output, max_bytes=args.max_bytes,
                                 max_duration_s=args.max_duration, **options)
    return BagWriter(args.output, **options)


def run(args: argparse.Namespace) -> int:
    """``satphase record``: returns the exit code (0 when stopped by signal or --duration)."""
    if args.duration is not None and not args.duration > 0:
        raise SatphaseError(f'--duration must be > 0, got {args.duration}')
    if args.poll <= 0:
        raise SatphaseError(f'--poll must be > 0, got {args.poll}')
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    writer = open_writer(args)
    rclpy.init(args=None)
    node = None
    try:
        node = Recorder(writer, args.topics, poll=args.poll, qos_depth=args.qos_depth,
                        flush_interval=args.flush_interval,
                        parameters_from=args.parameters_from)
        node.get_logger().info(f'recording to {args.output}')
        deadline = None if args.duration is None else time.monotonic() + args.duration
        from satphase.nodes.spin import spin_node
        spin_node(node, until=(None if deadline is None
                               else (lambda: time.monotonic() >= deadline)))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        counts = dict(node.counts) if node is not None else {}
        stored = node is not None and node.parameters_stored
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        writer.close()
    paths = getattr(writer, 'paths', [Path(args.output)])
    total = sum(counts.values())
    print(f"recorded {total} messages on {len(counts)} topics to "
          f"{', '.join(str(p) for p in paths)}", file=sys.stderr)
    for topic, n in sorted(counts.items()):
        print(f'  {topic}: {n}', file=sys.stderr)
    if args.parameters_from:
        print(f"  parameters of {args.parameters_from}: {'stored' if stored else 'not found'}",
              file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m satphase.nodes.recorder -o OUT.mcap``)."""
    parser = argparse.ArgumentParser(prog='satphase record', description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except SatphaseError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
