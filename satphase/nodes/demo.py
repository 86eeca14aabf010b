"""``satphase demo``: the live pipeline end to end, on its own DDS domain.

Starts the telemetry simulator, the attitude predictor and the recorder as separate
processes (``ROS_DOMAIN_ID`` picked at random in 100..200 unless ``--domain-id``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), runs a scenario faster than real time, prints
each loop's phase as it closes, stops everything (SIGINT, wait, SIGKILL fallback), replays
the recorded bag offline with :mod:`satphase.replay` and reports whether the replay matches
the live outputs bit for bit. Exit code 0 when it does.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from satphase.core.scenarios import SIMULATION_EPOCH_NS
from satphase.errors import SatphaseError

#: Stamp of the first simulated sample: 2026-01-01T00:00:00Z (as ``satphase simulate``).
DEMO_START_NS = SIMULATION_EPOCH_NS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``satphase demo``."""
    from satphase.core.scenarios import DEFAULT_SCENARIO, SCENARIO_NAMES

    parser.add_argument('-o', '--output', default=None,
                        help='bag to record (default out/demo_<timestamp>.mcap)')
    parser.add_argument('--scenario', default=None, metavar='NAME',
                        help=f'scenario, one of {", ".join(SCENARIO_NAMES)} '
                             f'(default {DEFAULT_SCENARIO})')
    parser.add_argument('--duration', type=float, default=150.0,
                        help='scenario seconds to simulate (default 150)')
    parser.add_argument('--rate', type=float, default=50.0, help='telemetry rate, Hz (default 50)')
    parser.add_argument('--speed', type=float, default=10.0,
                        help='times faster than real time (default 10)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: random in 100..200)')
    parser.add_argument('--timeout', type=float, default=120.0,
                        help='give up after this many wall-clock seconds (default 120)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')


class _Child:
    def __init__(self, name: str, argv: list[str], env: dict[str, str], log) -> None:
        self.name = name
        self.popen = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait, SIGKILL fallback; the exit code (None if it had to be killed)."""
        p = self.popen
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=10)
                return None
        return p.returncode


def _predictor_parameters(estimator_params: dict[str, Any]) -> dict[str, Any]:
    from satphase.core.config import merge_parameters
    from satphase.core.parameters import defaults

    params = merge_parameters(defaults('estimator', 'pipeline', 'node'), estimator_params)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}


def _write_params(path: Path, node: str, params: dict[str, Any]) -> None:
    with open(path, 'w', encoding='utf-8') as f:
        yaml.safe_dump({node: {'ros__parameters': params}}, f, default_flow_style=None)


def _replay(bag: Path, out: Path, params: dict[str, Any], timeout: float) -> dict[str, Any]:
    """``satphase replay`` of the recorded bag in a child process, bounded by ``timeout``."""
    summary_path = out.with_suffix('.json')
    argv = [sys.executable, '-m', 'satphase.cli', 'replay', str(bag), '-o', str(out),
            '--overwrite', '--summary', str(summary_path)]
    for name, value in params.items():
        argv += ['-p', f'{name}:={json.dumps(value)}']
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise SatphaseError(f'the offline replay of {bag} did not finish within {timeout:g} s') \
            from None
    if done.returncode != 0:
        raise SatphaseError(f'the offline replay of {bag} failed: '
                            f'{(done.stderr or done.stdout).strip()}')
    return json.loads(summary_path.read_text())


def run(args: argparse.Namespace) -> int:
    """``satphase demo``; returns the exit code."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import QuaternionStamped
    from rclpy.executors import ExternalShutdownException

    from satphase.core.report import loop_table_header, loop_table_row
    from satphase.core.scenarios import DEFAULT_SCENARIO, make_scenario
    from satphase.io.compare import compare_bags
    from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_INERTIA,
                                      TOPIC_LOOP_PHASE, decode_loop_phase)

    scenario_name = args.scenario or DEFAULT_SCENARIO
    if not (args.speed > 0 and args.rate > 0 and args.duration > 0):
        raise SatphaseError('--speed, --rate and --duration must be > 0')
    scenario = make_scenario(scenario_name)
    n_samples = len(scenario.sample(args.duration, args.rate, DEMO_START_NS))
    estimator_params = dict(scenario.estimator_parameters())
    predictor_params = _predictor_parameters(estimator_params)

    stamp = datetime.now().strftime('%Y%m%d_%H%M%S')
    bag = Path(args.output) if args.output else Path('out') / f'demo_{stamp}.mcap'
    bag.parent.mkdir(parents=True, exist_ok=True)
    if bag.exists():
        if not args.overwrite:
            raise SatphaseError(f'{bag} exists (pass --overwrite to replace it)')
        bag.unlink()
    replay_path = bag.with_name(bag.stem + '_replay.mcap')
    # The predictor also records what it received and sent, in the order it processed it:
    # the reference when the recorder (another process) saw the halves in another order.
    own = bag.with_name(bag.stem + '_predictor.mcap')
    own_replay = bag.with_name(bag.stem + '_predictor_replay.mcap')
    if own.exists():
        if not args.overwrite:
            raise SatphaseError(f'{own} exists (pass --overwrite to replace it)')
        own.unlink()
    predictor_params['record_path'] = str(own.resolve())
    log_path = bag.with_suffix('.log')
    domain = args.domain_id if args.domain_id is not None else random.randint(100, 200)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')

    print(f"satphase demo: scenario '{scenario_name}' ({getattr(scenario, 'description', '')})")
    print(f'  {args.duration:g} s of telemetry at {args.rate:g} Hz ({n_samples} samples), '
          f'{args.speed:g}x real time, ROS_DOMAIN_ID={domain}')
    tmp = Path(tempfile.mkdtemp(prefix='satphase_demo_'))
    _write_params(tmp / 'predictor.yaml', 'attitude_predictor', predictor_params)
    _write_params(tmp / 'simulator.yaml', 'telemetry_simulator', {
        'scenario': scenario_name, 'rate': float(args.rate), 'duration': float(args.duration),
        'speed': float(args.speed), 'start_stamp_ns': DEMO_START_NS, 'min_subscribers': 2,
        'wait_for_subscribers': 20.0, 'linger': 1.0})

    py = sys.executable
    log = open(log_path, 'wb')  # noqa: SIM115
    children: list[_Child] = []
    context = None
    interrupted = False
    attitudes = [0]
    deadline = time.monotonic() + args.timeout
    try:
        rclpy.init(args=None, domain_id=domain)   # the demo's own participant: watch loops
        context = rclpy.get_default_context()
        node = rclpy.create_node('satphase_demo')
        loops: list[Any] = []
        node.create_subscription(
            DiagnosticArray, TOPIC_LOOP_PHASE, loops.append,
            rclpy.qos.QoSProfile(depth=100, reliability=rclpy.qos.ReliabilityPolicy.RELIABLE,
                                 durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL),
            raw=True)
        node.create_subscription(QuaternionStamped, TOPIC_ATTITUDE,
                                 lambda _msg: attitudes.__setitem__(0, attitudes[0] + 1), 1000)

        children.append(_Child('recorder', [py, '-m', 'satphase.nodes.recorder', '-o', str(bag)],
                               env, log))
        children.append(_Child('predictor', [py, '-m', 'satphase.nodes.attitude_predictor',
                                             '--ros-args', '--params-file',
                                             str(tmp / 'predictor.yaml')], env, log))

        def spin_until(predicate, what: str, limit: float) -> None:
            end = min(deadline, time.monotonic() + limit)
            while not predicate():
                for child in children:
                    code = child.popen.poll()
                    if code is not None and child.name != 'simulator':
                        raise SatphaseError(f'the {child.name} exited early (code {code}); '
                                            f'see {log_path}')
                if time.monotonic() > end:
                    raise SatphaseError(f'timed out waiting for {what}; see {log_path}')
                rclpy.spin_once(node, timeout_sec=0.05)

        # Predictor and recorder up: the recorder subscribed to the predictor's outputs.
        spin_until(lambda: node.count_subscribers(TOPIC_INERTIA) >= 1
                   and node.count_subscribers(TOPIC_ATTITUDE) >= 2
                   and node.count_subscribers(TOPIC_ANGULAR_VELOCITY) >= 1
                   and node.count_subscribers(TOPIC_LOOP_PHASE) >= 2,
                   'the predictor and the recorder', 30)
        children.append(_Child('simulator', [py, '-m', 'satphase.nodes.telemetry_simulator',
                                             '--ros-args', '--params-file',
                                             str(tmp / 'simulator.yaml')], env, log))
        print()
        print(loop_table_header())
        shown = 0
        t_start = time.monotonic()

        def show_loops() -> None:
            nonlocal shown
            while shown < len(loops):
                for loop in decode_loop_phase(loops[shown]):
                    print(loop_table_row(loop, DEMO_START_NS),
                          flush=True)
                shown += 1

        simulator = children[-1]
        simulator_exit: list[float | None] = [None]

        def finished() -> bool:
            # Done when every sample's attitude came back, or 3 s after the simulator ended.
            show_loops()
            if simulator.popen.poll() is not None and simulator_exit[0] is None:
                simulator_exit[0] = time.monotonic()
            return attitudes[0] >= n_samples or (
                simulator_exit[0] is not None and time.monotonic() - simulator_exit[0] > 3.0)

        spin_until(finished, 'the run to finish', args.timeout)
        # Let the recorder take the last messages, then stop the loop watcher too.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        show_loops()
        wall = time.monotonic() - t_start
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    finally:
        codes = {}
        for child in reversed(children):
            codes[child.name] = child.stop()
        log.close()
        if context is not None:
            rclpy.try_shutdown()
    if interrupted:
        print(f'interrupted; partial bag: {bag}', file=sys.stderr)
        return 130
    print()
    print(f'live: {attitudes[0]} of {n_samples} attitudes, {shown} loop(s) in {wall:.1f} s '
          f'wall clock')
    bad = {name: code for name, code in codes.items() if code not in (0,)}
    if bad:
        print(f'warning: exit codes {bad} (see {log_path})')

    replay_params = dict(estimator_params, inertial_frame_id=predictor_params['inertial_frame_id'])
    timeout = max(60.0, args.timeout)
    summary = _replay(bag, replay_path, replay_params, timeout)
    comparison = compare_bags(bag, replay_path)
    print(f"replay: {summary['samples']} samples, {len(summary['loops'])} loop(s) -> "
          f'{replay_path}')
    print(f'replay of the recorded bag vs live: {comparison.describe()}')
    if not comparison.identical:
        lag = _pairing_lag(bag)
        if lag > predictor_params['max_pending']:
            print(f'  note: in the recorder\'s bag one telemetry topic ran up to {lag} '
                  f"samples ahead of the other (max_pending {predictor_params['max_pending']}):"
                  ' the recorder was starved on a loaded machine, so its order differs from '
                  "what the predictor saw; the predictor's own recording is the reference")
    _replay(own, own_replay, replay_params, timeout)
    own_comparison = compare_bags(own, own_replay)
    print(f"replay of the predictor's own recording vs live: {own_comparison.describe()}")
    captured = compare_bags(bag, own)
    if not captured.identical:
        print(f'  note: the recorder did not capture the live outputs exactly: '
              f'{captured.describe()}')
    print(f'bag written: {bag}  (node logs: {log_path}; predictor recording: {own})')
    ok = comparison.identical and own_comparison.identical and attitudes[0] >= n_samples
    return 0 if ok else 1


def _pairing_lag(path: Path) -> int:
    """Most telemetry stamps of a bag waiting for their second half, in log-time order."""
    from satphase.io.messages import TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, decode_header
    from satphase.io.reader import open_bag

    waiting: set[int] = set()
    most = 0
    with open_bag(path) as reader:
        for msg in reader.messages([TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM]):
            stamp = decode_header(msg.data)[0]
            if stamp in waiting:
                waiting.discard(stamp)
            else:
                waiting.add(stamp)
                most = max(most, len(waiting))
    return most
