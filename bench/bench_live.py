"""Live graph benchmark: the attitude predictor against a bare relay node, same run.

Latency at 1 kHz: a sample (InertiaStamped + Vector3Stamped, same stamp) is published by
this process, goes through the node under test in another process, and its
``/satphase/attitude`` comes back here; latency = receive time - time just before the first
half was published (both clocks ``time.perf_counter_ns`` of this process). The same for a
bare relay node (subscribes InertiaStamped, publishes a constant QuaternionStamped with the
input's stamp, same executor and QoS), in alternating rounds whose latencies are pooled.
Reported: p50/p99 of each and the ratio (bar: p99 ratio <= 1.25). ``--baseline PYTHON``:
also another tree's predictor (``PYTHON -m satphase.nodes.attitude_predictor`` run in the
folder holding that ``.venv``, e.g. ``--baseline /work/main/.venv/bin/python``) in the same
alternation (relay, predictor, baseline), and the predictor's p99 against it.

Sustained 5 kHz: samples sent at 5 kHz for a few seconds vs attitudes received, in
``--throughput-runs`` fresh runs (bar: none lost in 5 of 5).

Start-up: a fresh node, telemetry at 10 Hz; the time from sending the sample that completes
the first full interpolation stencil (``interpolation_order`` samples) to receiving that
sample's attitude (bar: within 1 s), in ``--startup-runs`` fresh starts; also the time
from starting the node's process to its first attitude.

Run: ``.venv/bin/python bench/bench_live.py`` (or ``make bench``); JSON in
``bench/results/live.json``. Not a timed test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / 'results'
sys.path.insert(0, str(ROOT))

SCENARIO_OVERRIDES = {'initial_angular_velocity': [2.0, 0.0, 4.0]}
#: Bars of the compiled-hot-path issue: p99 latency ratio to the bare relay at 1 kHz, and
#: seconds from the first full stencil to its attitude on a fresh node.
P99_RATIO_BAR = 1.25
STARTUP_BAR_S = 1.0
#: Telemetry rate of the start-up runs (a ground link's), Hz.
STARTUP_RATE_HZ = 10.0


def relay_main() -> int:
    """The bare relay node (run in its own process by the benchmark)."""
    import rclpy
    from geometry_msgs.msg import InertiaStamped, QuaternionStamped
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from satphase.nodes.spin import spin_node

    class Relay(Node):
        def __init__(self) -> None:
            super().__init__('bare_relay')
            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
            self.pub = self.create_publisher(QuaternionStamped, '/satphase/attitude', qos)
            self.out = QuaternionStamped()
            self.out.header.frame_id = 'inertial'
            self.out.quaternion.w = 1.0
            self.create_subscription(InertiaStamped, '/satphase/inertia', self.on_inertia, qos)

        def on_inertia(self, msg: InertiaStamped) -> None:
            self.out.header.stamp = msg.header.stamp
            self.pub.publish(self.out)

    rclpy.init()
    node = Relay()
    try:
        spin_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class Bench:
    """This process's side: publishers, the attitude subscriber, a spinner thread."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped
        from rclpy.context import Context
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('bench_live', context=self.context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_i = self.node.create_publisher(InertiaStamped, '/satphase/inertia', qos)
        self.pub_m = self.node.create_publisher(Vector3Stamped, '/satphase/internal_momentum', qos)
        self.received: dict[int, int] = {}
        clock = time.perf_counter_ns
        received = self.received

        from satphase.io.messages import decode_header

        def on_attitude(data: bytes) -> None:
            # Raw: only the stamp is read, so the load generator takes as little of the
            # machine as it can from the node under test.
            t = clock()
            received[decode_header(data)[0]] = t

        self.node.create_subscription(QuaternionStamped, '/satphase/attitude', on_attitude, qos,
                                      raw=True)
        from rclpy.experimental import EventsExecutor
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def wait_ready(self, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while (self.pub_i.get_subscription_count() < 1
               or self.node.count_publishers('/satphase/attitude') < 1):
            if time.monotonic() > end:
                raise TimeoutError('node under test not discovered')
            time.sleep(0.02)
        time.sleep(0.5)

    def run(self, samples, rate: float, warmup: int = 0) -> dict[int, int]:
        """Publish ``samples`` at ``rate`` Hz; returns stamp -> send time (ns)."""
        from satphase.io.messages import encode_inertia_stamped, encode_vector3_stamped

        self.received.clear()
        sent: dict[int, int] = {}
        clock = time.perf_counter_ns
        zero = (0.0, 0.0, 0.0)
        # Serialized by satphase.io, as the simulator node publishes them; all before the
        # timed loop, so that the load generator's own work stays off the node's cores.
        encoded = [(sample.stamp_ns,
                    encode_inertia_stamped(sample.stamp_ns, 'body', 0.0, zero, sample.inertia),
                    encode_vector3_stamped(sample.stamp_ns, 'body', sample.internal_momentum))
                   for sample in samples]
        publish_i = self.pub_i.publish
        publish_m = self.pub_m.publish
        period_ns = int(1e9 / rate)
        t0 = clock()
        for k, (stamp, mi, mm) in enumerate(encoded):
            due = t0 + k * period_ns
            now = clock()
            if now < due:
                # Sleep, never spin: a spinning thread would hold the GIL from the receiver.
                time.sleep((due - now) * 1e-9)
            sent[stamp] = clock()
            publish_i(mi)
            publish_m(mm)
        self.elapsed_s = (clock() - t0) * 1e-9
        end = time.monotonic() + 10.0
        last = -1
        while time.monotonic() < end:
            n = len(self.received)
            if n >= len(sent):
                break
            if n == last:
                time.sleep(0.5)
                if len(self.received) == n:
                    break
            last = n
            time.sleep(0.1)
        return sent

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _start(argv: list[str], domain: int, log: Path, cwd: Path = ROOT) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.Popen(argv, env=env, stdout=open(log, 'wb'), stderr=subprocess.STDOUT,
                            start_new_session=True, cwd=cwd)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def _latency_stats(sent: dict[int, int], received: dict[int, int], skip: int) -> dict:
    stamps = sorted(sent)[skip:]
    lat = sorted((received[s] - sent[s]) * 1e-3 for s in stamps if s in received)
    if not lat:
        return {'n': 0}
    q = statistics.quantiles(lat, n=100, method='inclusive')
    return {'n': len(lat), 'lost': len(stamps) - len(lat), 'p50_us': q[49], 'p90_us': q[89],
            'p99_us': q[98], 'max_us': lat[-1], 'mean_us': statistics.fmean(lat)}


def _print_ratios(results: dict, lat: dict) -> None:
    """The p99 (and p50) ratios to the relay and, if measured, to the baseline tree."""
    for other in ('relay', 'baseline'):
        if other not in lat:
            continue
        p99 = lat['predictor']['p99_us'] / lat[other]['p99_us']
        p50 = lat['predictor']['p50_us'] / lat[other]['p50_us']
        rounds = statistics.median(lat['predictor']['p99_us_per_round']) / \
            statistics.median(lat[other]['p99_us_per_round'])
        results[f'ratio_{other}_p99'] = p99
        results[f'ratio_{other}_median_round_p99'] = rounds
        print(f"predictor / {other}: p50 {p50:.2f}, p99 {p99:.2f} (pooled), median of the "
              f"rounds' p99 {rounds:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--latency-seconds', type=float, default=5.0,
                        help='seconds per latency round (default 5)')
    parser.add_argument('--rounds', type=int, default=4,
                        help='latency rounds, relay and predictor alternately (default 4)')
    parser.add_argument('--throughput-seconds', type=float, default=4.0)
    parser.add_argument('--throughput-runs', type=int, default=5,
                        help='fresh 5 kHz runs of the predictor (bar: all lossless)')
    parser.add_argument('--startup-runs', type=int, default=3,
                        help='fresh starts of the predictor for the start-up figure')
    parser.add_argument('--extra-rates', default='3000,4000',
                        help='also measure the predictor sustained at these rates, Hz '
                             "(comma-separated; '' = none), to locate the lossless limit")
    parser.add_argument('--measured-attitude', action=argparse.BooleanOptionalAction,
                        default=True,
                        help='the predictor with use_measured_attitude true (the default '
                             'configuration: substeps logged for a star tracker) or, with '
                             '--no-measured-attitude, false')
    parser.add_argument('--baseline', metavar='PYTHON',
                        help="another tree's interpreter (its .venv/bin/python): its predictor "
                             'joins the latency rounds, and the p99 ratio to it is reported')
    parser.add_argument('--latency-only', action='store_true',
                        help='only the 1 kHz latency rounds (no 5 kHz, start-up or extra rates)')
    parser.add_argument('--relay', action='store_true', help=argparse.SUPPRESS)
    args, _unknown = parser.parse_known_args(argv)
    if args.relay:
        return relay_main()
    sys.setswitchinterval(0.0002)   # the receiver thread gets the GIL promptly

    from satphase.core.scenarios import make_scenario
    from satphase.nodes.demo import DEMO_START_NS

    scenario = make_scenario('antenna_axis3', SCENARIO_OVERRIDES)
    est = scenario.estimator_parameters()
    logs = RESULTS / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    predictor_argv = [py, '-m', 'satphase.nodes.attitude_predictor', '--ros-args',
                      '-p', f"initial_angular_velocity:={est['initial_angular_velocity']}",
                      '-p', f"initial_attitude:={est['initial_attitude']}",
                      '-p', 'diagnostics_period:=5.0',
                      # The default configuration (the check on: substeps logged) unless
                      # --no-measured-attitude.
                      '-p', f'use_measured_attitude:={str(args.measured_attitude).lower()}']
    relay_argv = [py, str(Path(__file__).resolve()), '--relay']
    nodes = [('relay', relay_argv, ROOT), ('predictor', predictor_argv, ROOT)]
    if args.baseline:
        # Run where that tree is, so that ``-m`` imports its satphase, not this one.
        baseline_root = Path(args.baseline).absolute().parents[2]
        nodes.append(('baseline', [args.baseline, *predictor_argv[1:]], baseline_root))
    results: dict = {'use_measured_attitude': args.measured_attitude,
                     'machine': {'python': platform.python_version(), 'cpus': os.cpu_count(),
                                 'platform': platform.platform(),
                                 'load_average_at_start': os.getloadavg()}}

    def run_once(name: str, node_argv: list[str], rate: float, seconds: float,
                 cwd: Path = ROOT):
        domain = random.randint(100, 200)
        proc = _start(node_argv, domain, logs / f'{name}.log', cwd)
        bench = Bench(domain)
        try:
            bench.wait_ready()
            samples = scenario.sample(seconds, rate, DEMO_START_NS)
            sent = bench.run(samples, rate)
            return sent, dict(bench.received), bench.elapsed_s
        finally:
            bench.close()
            _stop(proc)

    def measure(name: str, node_argv: list[str], rate: float, seconds: float) -> dict:
        sent, received, elapsed = run_once(name, node_argv, rate, seconds)
        stats = _latency_stats(sent, received, skip=int(rate * 0.5))
        stats.update(rate_hz=rate, sent=len(sent), received=len(received),
                     send_seconds=round(elapsed, 3),
                     achieved_send_rate_hz=round(len(sent) / elapsed, 1))
        return stats

    # Latency: relay and predictor alternately, several rounds, latencies pooled (the
    # machine's noise hits both alike).
    pooled: dict[str, list[tuple[dict, dict]]] = {name: [] for name, _, _ in nodes}
    per_round: dict[str, list[float]] = {name: [] for name, _, _ in nodes}
    for r in range(args.rounds):
        for name, argv_, cwd in nodes:
            sent, received, _ = run_once(f'{name}_1khz_{r}', argv_, 1000.0,
                                         args.latency_seconds, cwd)
            pooled[name].append((sent, received))
            p99 = _latency_stats(sent, received, skip=500).get('p99_us')
            if p99 is not None:
                per_round[name].append(p99)
    results['latency_1khz'] = {}
    for name, runs in pooled.items():
        sent_all: dict[int, int] = {}
        received_all: dict[int, int] = {}
        for i, (sent, received) in enumerate(runs):
            keep = sorted(sent)[500:]                 # skip each round's first 0.5 s
            sent_all.update({(i, k): sent[k] for k in keep})
            received_all.update({(i, k): received[k] for k in keep if k in received})
        stats = _latency_stats(sent_all, received_all, skip=0)
        stats.update(rounds=args.rounds, p99_us_per_round=per_round[name], rate_hz=1000.0,
                     sent=len(sent_all), received=len(received_all))
        results['latency_1khz'][name] = stats
    if args.latency_only:
        lat = results['latency_1khz']
        print(f"{'1 kHz latency [us]':<24}{'p50':>10}{'p90':>10}{'p99':>10}{'max':>10}{'lost':>7}")
        for name, _, _ in nodes:
            s = lat[name]
            print(f"{name:<24}{s['p50_us']:>10.1f}{s['p90_us']:>10.1f}{s['p99_us']:>10.1f}"
                  f"{s['max_us']:>10.1f}{s['lost']:>7}   p99 per round "
                  f"{[round(x) for x in s['p99_us_per_round']]}")
        _print_ratios(results, lat)
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / 'live.json').write_text(json.dumps(results, indent=2) + '\n')
        return 0
    results['throughput_5khz'] = {
        'relay': measure('relay_5khz', relay_argv, 5000.0, args.throughput_seconds),
        'predictor_runs': [measure(f'predictor_5khz_{r}', predictor_argv, 5000.0,
                                   args.throughput_seconds)
                           for r in range(args.throughput_runs)],
    }
    order = int(est.get('interpolation_order', 8))
    startup = []
    for r in range(args.startup_runs):
        spawned = time.perf_counter_ns()
        sent, received, _ = run_once(f'predictor_startup_{r}', predictor_argv,
                                     STARTUP_RATE_HZ, (order + 5) / STARTUP_RATE_HZ)
        stamps = sorted(sent)
        full = stamps[order - 1]       # the sample that completes the first full stencil
        first = min(received.values()) if received else None
        startup.append({
            'stencil_to_attitude_s': (received[full] - sent[full]) * 1e-9
            if full in received else None,
            'process_start_to_first_attitude_s': None if first is None
            else (first - spawned) * 1e-9})
    results['startup'] = {'rate_hz': STARTUP_RATE_HZ, 'interpolation_order': order,
                          'runs': startup}
    extra = [float(r) for r in args.extra_rates.split(',') if r.strip()]
    results['predictor_sustained'] = {
        str(int(rate)): measure(f'predictor_{int(rate)}hz', predictor_argv, rate,
                                args.throughput_seconds)
        for rate in extra}
    lat = results['latency_1khz']
    ratio_p99 = lat['predictor']['p99_us'] / lat['relay']['p99_us']
    ratio_p50 = lat['predictor']['p50_us'] / lat['relay']['p50_us']
    results['ratio_p99'] = ratio_p99
    results['ratio_p50'] = ratio_p50
    runs5 = results['throughput_5khz']['predictor_runs']
    lossless = sum(1 for t in runs5 if t['received'] == t['sent'])
    results['throughput_lossless_runs'] = lossless
    results['throughput_lossless'] = lossless == len(runs5)
    delays = [r['stencil_to_attitude_s'] for r in startup]
    measured = [d for d in delays if d is not None]
    results['startup_worst_s'] = max(measured) if measured and len(measured) == len(delays) \
        else None

    print(f"{'1 kHz latency [us]':<24}{'p50':>10}{'p90':>10}{'p99':>10}{'max':>10}{'lost':>7}")
    for name in ('relay', 'predictor'):
        s = lat[name]
        print(f"{name:<24}{s['p50_us']:>10.1f}{s['p90_us']:>10.1f}{s['p99_us']:>10.1f}"
              f"{s['max_us']:>10.1f}{s['lost']:>7}")
    print(f"{'ratio predictor/relay':<24}{ratio_p50:>10.2f}{'':>10}{ratio_p99:>10.2f}"
          f"   (bar: p99 ratio <= {P99_RATIO_BAR}: "
          f"{'PASS' if ratio_p99 <= P99_RATIO_BAR else 'FAIL'})")
    print(f"  {args.rounds} rounds pooled; p99 per round: relay "
          f"{[round(x) for x in lat['relay']['p99_us_per_round']]}, predictor "
          f"{[round(x) for x in lat['predictor']['p99_us_per_round']]}")
    if 'baseline' in lat:
        _print_ratios(results, lat)
    print()
    print(f"{'5 kHz sustained':<24}{'sent':>10}{'received':>10}{'send Hz':>10}{'p99 us':>10}")
    rows = [('relay', results['throughput_5khz']['relay'])]
    rows += [(f'predictor run {r + 1}', t) for r, t in enumerate(runs5)]
    for name, s in rows:
        print(f"{name:<24}{s['sent']:>10}{s['received']:>10}{s['achieved_send_rate_hz']:>10.0f}"
              f"{s.get('p99_us', float('nan')):>10.0f}")
    for rate, st in results['predictor_sustained'].items():
        print(f"{'predictor @ ' + rate + ' Hz':<24}{st['sent']:>10}{st['received']:>10}"
              f"{st['achieved_send_rate_hz']:>10.0f}{st.get('p99_us', float('nan')):>10.0f}")
    print(f"predictor lossless at 5 kHz in {lossless} of {len(runs5)} runs: "
          f"{'PASS' if results['throughput_lossless'] else 'FAIL'}")
    print()
    worst = results['startup_worst_s']
    print(f'start-up at {STARTUP_RATE_HZ:g} Hz, {len(startup)} fresh nodes: first full stencil '
          f'(sample {order}) to its attitude '
          + ', '.join('lost' if d is None else f'{d * 1e3:.1f} ms' for d in delays)
          + "; process start to first attitude "
          + ', '.join('n/a' if r['process_start_to_first_attitude_s'] is None
                      else f"{r['process_start_to_first_attitude_s']:.2f} s" for r in startup)
          + f"   (bar: <= {STARTUP_BAR_S:g} s: "
          f"{'PASS' if worst is not None and worst <= STARTUP_BAR_S else 'FAIL'})")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / 'live.json').write_text(json.dumps(results, indent=2) + '\n')
    print(f"wrote {RESULTS / 'live.json'}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
