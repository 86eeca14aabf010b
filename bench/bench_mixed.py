"""A real bag's mix against plain telemetry: replay of a bag with a star tracker and foreign
topics, against the same telemetry alone, against main (``--baseline``) and against the
rosbags I/O floor, all as whole processes in the same run.

The bags (issue 21 item 2), built here by independent writers from one simulated run
(``satphase simulate SCENARIO --rate 20 --no-truth -p measured_attitude_rate:=4``, read back
with mcap's own reader):

* ``plain``: the telemetry alone (inertia and internal momentum at 20 Hz);
* ``mixed``: the telemetry, the 4 Hz tracker (``/satphase/measured_attitude``) and two
  foreign topics, ``/imu`` (sensor_msgs/msg/Imu, 100 Hz) and ``/diagnostics_foreign``
  (diagnostic_msgs/msg/DiagnosticArray, 5 Hz, messages of varying size), serialized by
  rosbags' typestore, interleaved by log time;
* ``recorder``: ``mixed`` with each internal-momentum half logged 1.5 periods after its
  inertia half (a separate recorder: the two halves of a sample never adjacent).

Each is written by mcap's ``Writer`` (``--writer mcap``, the default: zstd chunks of 1 MiB,
message indexes) or by rosbags' rosbag2 MCAP writer (``--writer rosbags``).

Timed per round, alternating: ``satphase replay IN -o OUT -q`` of this tree and of
``--baseline`` (another install's ``satphase``, e.g. ``/work/main/.venv/bin/satphase``),
with default parameters and with ``-p use_measured_attitude:=false`` (the tracker's check
off: the I/O effect alone, without the Python reference the check's substeps need), and the
rosbags I/O floor of each bag (a process that reads and deserializes every message with
rosbags, and writes each message's copy and three outputs per sample with rosbags' writer).
The best of ``--rounds`` is kept. Reported: seconds, mixed / plain (the bar: <= 1.3 with
default parameters), this tree / baseline, replay / floor; and whether this tree's outputs
equal the baseline's byte for byte (``cmp``) and the loops are the same.

Run: ``.venv/bin/python bench/bench_mixed.py [--duration 600] [--rounds 3]
[--baseline /work/main/.venv/bin/satphase] [--writer mcap|rosbags]``.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import math
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

BAR = 1.3           # mixed / plain, default parameters, whole process
RATE_HZ = 20.0
TRACKER_HZ = 4.0
IMU_HZ = 100.0
DIAGNOSTICS_HZ = 5.0
TELEMETRY = ('/satphase/inertia', '/satphase/internal_momentum')
TRACKER = '/satphase/measured_attitude'


def _foreign_messages(start_ns: int, end_ns: int, seed: int = 7
                      ) -> list[tuple[str, str, str, int, bytes]]:
    """(topic, type, definition, log time, CDR) of the two foreign topics over the run."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    rng = random.Random(seed)
    out: list[tuple[str, str, str, int, bytes]] = []
    imu_type, diag_type = 'sensor_msgs/msg/Imu', 'diagnostic_msgs/msg/DiagnosticArray'
    imu_def = store.generate_msgdef(imu_type)[0]
    diag_def = store.generate_msgdef(diag_type)[0]

    def header(t: int, frame: str) -> Any:
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9),
            frame_id=frame)

    import numpy as np
    step = int(1e9 / IMU_HZ)
    for t in range(start_ns + step // 3, end_ns, step):
        msg = T[imu_type](
            header=header(t, 'imu_link'),
            orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.array([rng.random() for _ in range(9)]),
            angular_velocity=T['geometry_msgs/msg/Vector3'](x=rng.random(), y=rng.random(),
                                                            z=rng.random()),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9))
        out.append(('/imu', imu_type, imu_def, t, bytes(store.serialize_cdr(msg, imu_type))))
    step = int(1e9 / DIAGNOSTICS_HZ)
    for t in range(start_ns + step // 7, end_ns, step):
        statuses = [T['diagnostic_msgs/msg/DiagnosticStatus'](
            level=0, name=f'component_{k}', message='ok' * rng.randint(0, 20),
            hardware_id='hw', values=[T['diagnostic_msgs/msg/KeyValue'](
                key=f'k{j}', value=str(rng.random())) for j in range(rng.randint(0, 4))])
            for k in range(rng.randint(1, 3))]
        msg = T[diag_type](header=header(t, ''), status=statuses)
        out.append(('/diagnostics_foreign', diag_type, diag_def, t,
                    bytes(store.serialize_cdr(msg, diag_type))))
    return out


def read_source(path: Path) -> list[tuple[str, str, str, int, bytes]]:
    """(topic, type, definition, log time, data) of a bag's messages, by mcap's reader."""
    from mcap.reader import make_reader
    out = []
    with open(path, 'rb') as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert schema is not None
            out.append((channel.topic, schema.name, schema.data.decode(), message.log_time,
                        message.data))
    return out


def compose(source: list[tuple[str, str, str, int, bytes]], kind: str, rate_hz: float
            ) -> list[tuple[str, str, str, int, bytes]]:
    """The messages of bag ``kind`` (plain, mixed, recorder), in log-time order (stable)."""
    telemetry = [m for m in source if m[0] in TELEMETRY]
    if kind == 'plain':
        return telemetry
    tracker = [m for m in source if m[0] == TRACKER]
    times = [m[3] for m in telemetry]
    messages = telemetry + tracker + _foreign_messages(min(times), max(times))
    if kind == 'recorder':
        delay = int(1.5e9 / rate_hz)
        messages = [(t, ty, d, log + delay if t == TELEMETRY[1] else log, data)
                    for t, ty, d, log, data in messages]
    return sorted(messages, key=lambda m: m[3])


def write_mcap(path: Path, messages: list[tuple[str, str, str, int, bytes]], *,
               chunk_size: int = 1024 * 1024, compression: str = 'zstd',
               index: bool = True, chunked: bool = True) -> None:
    """``messages`` by mcap's own Writer (ros2 profile, ros2msg schemas, cdr)."""
    from mcap.writer import CompressionType, IndexType, Writer
    with open(path, 'wb') as f:
        writer = Writer(f, chunk_size=chunk_size,
                        compression={'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                                     'none': CompressionType.NONE}[compression],
                        index_types=IndexType.ALL if index else IndexType.NONE,
                        use_chunking=chunked)
        writer.start(profile='ros2', library='bench_mixed')
        channels: dict[str, int] = {}
        sequence: dict[str, int] = {}
        for topic, type_name, definition, log_time, data in messages:
            if topic not in channels:
                schema = writer.register_schema(type_name, 'ros2msg', definition.encode())
                channels[topic] = writer.register_channel(topic, 'cdr', schema)
                sequence[topic] = 0
            sequence[topic] += 1
            writer.add_message(channels[topic], log_time, data, log_time, sequence[topic])
        writer.finish()


def write_rosbags(folder: Path, messages: list[tuple[str, str, str, int, bytes]]) -> Path:
    """``messages`` by rosbags' rosbag2 writer (MCAP storage); the bag folder."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections: dict[str, Any] = {}
        for topic, type_name, _definition, log_time, data in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, type_name, typestore=store)
            writer.write(connections[topic], log_time, data)
    return folder


def floor_main(in_path: str, out_dir: str) -> int:
    """The rosbags I/O floor of one bag (run as its own process): every message read and
    deserialized, its copy and, per inertia half, three constant outputs written."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    quat_t, vec_t = 'geometry_msgs/msg/QuaternionStamped', 'geometry_msgs/msg/Vector3Stamped'
    with AnyReader([Path(in_path)], default_typestore=store) as reader, \
            Writer(Path(out_dir), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        copies = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=store)
                  for c in reader.connections}
        att = writer.add_connection('/satphase/attitude', quat_t, typestore=store)
        mom = writer.add_connection('/satphase/body_momentum', vec_t, typestore=store)
        vel = writer.add_connection('/satphase/angular_velocity', vec_t, typestore=store)
        for conn, log_time, raw in reader.messages():
            msg: Any = store.deserialize_cdr(raw, conn.msgtype)
            writer.write(copies[conn.topic], log_time, store.serialize_cdr(msg, conn.msgtype))
            if conn.topic != TELEMETRY[0]:
                continue
            stamp = msg.header.stamp
            head = T['std_msgs/msg/Header'](stamp=stamp, frame_id='inertial')
            writer.write(att, log_time, store.serialize_cdr(T[quat_t](
                header=head, quaternion=T['geometry_msgs/msg/Quaternion'](
                    x=0.0, y=0.0, z=0.0, w=1.0)), quat_t))
            body = T['std_msgs/msg/Header'](stamp=stamp, frame_id='body')
            for connection in (mom, vel):
                writer.write(connection, log_time, store.serialize_cdr(T[vec_t](
                    header=body, vector=T['geometry_msgs/msg/Vector3'](x=0.1, y=0.2, z=0.3)),
                    vec_t))
    return 0


#: The CPU seconds (user + system, threads included) of each best's process, by key.
CPU: dict[str, float] = {}


def _timed(command: list[str], key: str) -> float:
    """Wall seconds of ``command``; its CPU seconds kept (the least) in :data:`CPU`
    (on a shared machine the CPU time moves less with the others' load than wall time)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    CPU[key] = min(CPU.get(key, math.inf), cpu)
    return wall


def _loops(summary: Path) -> list[Any]:
    return json.loads(summary.read_text())['loops']


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=600.0)
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--scenario', default='antenna_axis3')
    parser.add_argument('--writer', choices=('mcap', 'rosbags'), default='mcap')
    parser.add_argument('--baseline', help="another install's satphase executable")
    parser.add_argument('--floor', nargs=2, metavar=('IN', 'OUT_DIR'), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.floor:
        return floor_main(*args.floor)
    here = [sys.executable, '-m', 'satphase.cli']
    settings = {'default': [], 'tracker_off': ['-p', 'use_measured_attitude:=false']}
    kinds = ('plain', 'mixed', 'recorder')
    best: dict[str, float] = {}
    same: dict[str, bool] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        source = folder / 'source.mcap'
        subprocess.run(here + ['simulate', args.scenario, '-o', str(source), '--duration',
                               f'{args.duration:g}', '--rate', f'{RATE_HZ:g}', '--no-truth',
                               '-p', f'measured_attitude_rate:={TRACKER_HZ:g}', '-q'],
                       check=True, cwd=ROOT)
        messages = read_source(source)
        bags: dict[str, Path] = {}
        for kind in kinds:
            composed = compose(messages, kind, RATE_HZ)
            if args.writer == 'mcap':
                bags[kind] = folder / f'{kind}.mcap'
                write_mcap(bags[kind], composed)
            else:
                bags[kind] = write_rosbags(folder / kind, composed)
        # The replay needs the initial state: the rebuilt bags hold no satphase parameters.
        from satphase.io.metadata import bag_parameters
        from satphase.io.reader import open_bag
        stored = bag_parameters(open_bag(source))
        assert stored is not None
        initial = ['-p', 'initial_angular_velocity:=' + json.dumps(
            stored['initial_angular_velocity']), '-p',
            'initial_attitude:=' + json.dumps(stored['initial_attitude'])]
        trees = [('this', here)] + ([('baseline', [args.baseline])] if args.baseline else [])
        for _ in range(args.rounds):
            for kind in kinds:
                for setting, extra in settings.items():
                    for tree, command in trees:
                        out = folder / f'{tree}-{kind}-{setting}.mcap'
                        summary = folder / f'{tree}-{kind}-{setting}.json'
                        key = f'{tree}/{kind}/{setting}'
                        best[key] = min(best.get(key, math.inf), _timed(
                            command + ['replay', str(bags[kind]), '-o', str(out), '-q',
                                       '--overwrite', '--summary', str(summary), *initial,
                                       *extra], key))
                floor_dir = folder / f'floor-{kind}'
                subprocess.run(['rm', '-rf', str(floor_dir)], check=True)
                key = f'floor/{kind}'
                best[key] = min(best.get(key, math.inf), _timed(
                    [sys.executable, str(Path(__file__).resolve()), '--floor', str(bags[kind]),
                     str(floor_dir)], key))
        if args.baseline:
            for kind in kinds:
                for setting in settings:
                    a = folder / f'this-{kind}-{setting}'
                    b = folder / f'baseline-{kind}-{setting}'
                    same[f'{kind}/{setting}'] = filecmp.cmp(
                        a.with_suffix('.mcap'), b.with_suffix('.mcap'), shallow=False) \
                        and _loops(a.with_suffix('.json')) == _loops(b.with_suffix('.json'))
        plain_loops = _loops(folder / 'this-plain-tracker_off.json')
        mixed_loops = _loops(folder / 'this-mixed-tracker_off.json')
    print(f'{args.scenario}, {args.duration:g} s of telemetry at {RATE_HZ:g} Hz, tracker '
          f'{TRACKER_HZ:g} Hz, /imu {IMU_HZ:g} Hz, /diagnostics_foreign {DIAGNOSTICS_HZ:g} Hz; '
          f'written by {args.writer}; best of {args.rounds}, whole processes')
    print(f"{'bag':<10}{'setting':<13}{'this s':>8}{'base s':>8}{'this/base':>10}"
          f"{'/plain':>8}{'floor s':>8}{'/floor':>8}  same bytes+loops as baseline")
    for kind in kinds:
        for setting in settings:
            this = best[f'this/{kind}/{setting}']
            base = best.get(f'baseline/{kind}/{setting}', math.nan)
            floor = best[f'floor/{kind}']
            print(f"{kind:<10}{setting:<13}{this:>8.2f}{base:>8.2f}{this / base:>10.2f}"
                  f"{this / best[f'this/plain/{setting}']:>8.2f}{floor:>8.2f}"
                  f"{this / floor:>8.2f}  {same.get(f'{kind}/{setting}', 'n/a')}")
    print(f"CPU seconds (user + system, least of the rounds): {'bag':<10}{'setting':<13}"
          f"{'this':>7}{'base':>7}{'/plain':>8}")
    for kind in kinds:
        for setting in settings:
            print(f"{'':49}{kind:<10}{setting:<13}{CPU[f'this/{kind}/{setting}']:>7.2f}"
                  f"{CPU.get(f'baseline/{kind}/{setting}', math.nan):>7.2f}"
                  f"{CPU[f'this/{kind}/{setting}'] / CPU[f'this/plain/{setting}']:>8.2f}")
    ratio = best['this/mixed/default'] / best['this/plain/default']
    print(f'mixed / plain, default parameters: {ratio:.2f} (bar <= {BAR:g}: '
          f"{'PASS' if ratio <= BAR else 'FAIL'}); with the tracker off: "
          f"{best['this/mixed/tracker_off'] / best['this/plain/tracker_off']:.2f}; by CPU "
          f"time: {CPU['this/mixed/default'] / CPU['this/plain/default']:.2f}; "
          f'plain and mixed loops equal (tracker off): {plain_loops == mixed_loops}')
    from bench_common import bytecode_note, save_result
    print(f'  this tree: {bytecode_note()}')
    saved = save_result('mixed', {'duration_s': args.duration, 'writer': args.writer,
                                  'rounds': args.rounds, 'seconds': best, 'cpu_seconds': CPU,
                                  'same_as_baseline': same, 'mixed_over_plain_default': ratio})
    print(f'  written to {saved}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
