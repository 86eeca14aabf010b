"""Replay speed against the I/O floor, measured in the same run.

The floor: only reading and decoding the input and encoding and writing the outputs, with
rosbags (AnyReader + typestore CDR + rosbag2 MCAP Writer), with the estimator replaced by
nothing (constant outputs). The replay: ``satphase.replay.replay_bag`` on the same input.
Reported: samples/s of each, and replay_time / floor_time (the bar: <= 1.5).
Also the estimator alone (no I/O), per sample.

Run: ``make bench`` (or ``.venv/bin/python bench/bench_replay.py [--samples N]``).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.scenarios import DEFAULT_SCENARIO, make_scenario
from satphase.replay import replay_bag

RESULTS = Path(__file__).resolve().parent / 'results'


def io_floor(in_path: Path, out_dir: Path) -> tuple[float, int]:
    """Seconds to read+decode IN and encode+write the same outputs with rosbags."""
    store = get_typestore(Stores.ROS2_JAZZY)
    Quat = store.types['geometry_msgs/msg/QuaternionStamped']
    QuatBody = store.types['geometry_msgs/msg/Quaternion']
    Vec = store.types['geometry_msgs/msg/Vector3Stamped']
    VecBody = store.types['geometry_msgs/msg/Vector3']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    start = time.perf_counter()
    samples = 0
    with AnyReader([in_path], default_typestore=store) as reader, \
            Writer(out_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        out_channels = {}
        for conn in reader.connections:
            out_channels[conn.topic] = writer.add_connection(conn.topic, conn.msgtype,
                                                             typestore=store)
        att = writer.add_connection('/satphase/attitude', Quat.__msgtype__, typestore=store)
        mom = writer.add_connection('/satphase/body_momentum', Vec.__msgtype__, typestore=store)
        vel = writer.add_connection('/satphase/angular_velocity', Vec.__msgtype__,
                                    typestore=store)
        for conn, log_time, raw in reader.messages():
            msg: Any = store.deserialize_cdr(raw, conn.msgtype)
            writer.write(out_channels[conn.topic], log_time,
                         store.serialize_cdr(msg, conn.msgtype))
            if conn.topic != '/satphase/inertia':
                continue
            samples += 1
            stamp = msg.header.stamp
            header = Header(stamp=Time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id='inertial')
            writer.write(att, log_time, store.serialize_cdr(
                Quat(header=header, quaternion=QuatBody(x=0.0, y=0.0, z=0.0, w=1.0)),
                Quat.__msgtype__))
            body = Header(stamp=Time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id='body')
            for conn_out in (mom, vel):
                writer.write(conn_out, log_time, store.serialize_cdr(
                    Vec(header=body, vector=VecBody(x=0.1, y=0.2, z=0.3)), Vec.__msgtype__))
    return time.perf_counter() - start, samples


def replay_time(in_path: Path, out_path: Path) -> tuple[float, int]:
    """Seconds for satphase's replay (read, pair, estimate, write) of IN."""
    start = time.perf_counter()
    result = replay_bag(in_path, out_path, overwrite=True)
    return time.perf_counter() - start, result.samples


def estimator_time(samples, parameters) -> float:
    """Seconds for the estimator alone over the samples."""
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(parameters))
    start = time.perf_counter()
    estimator.run(samples)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=10.0, help='telemetry rate, Hz')
    parser.add_argument('--duration', type=float, default=1000.0, help='telemetry span, s')
    parser.add_argument('--repeat', type=int, default=3, help='runs; the best is kept')
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix='satphase-bench-'))
    try:
        bag = work / 'in.mcap'
        subprocess.run([sys.executable, '-m', 'satphase.cli', 'simulate', DEFAULT_SCENARIO,
                        '-o', str(bag), '--duration', str(args.duration), '--rate',
                        str(args.rate)], check=True, stdout=subprocess.DEVNULL)
        floors, replays = [], []
        for run in range(args.repeat):
            floor_s, n_floor = io_floor(bag, work / f'floor_{run}')
            replay_s, n_replay = replay_time(bag, work / f'replay_{run}.mcap')
            floors.append(floor_s)
            replays.append(replay_s)
        scenario = make_scenario(DEFAULT_SCENARIO)
        samples = scenario.sample(args.duration, args.rate)
        core_s = min(estimator_time(samples, scenario.estimator_parameters())
                     for _ in range(args.repeat))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    floor_s, replay_s = min(floors), min(replays)
    result = {
        'scenario': DEFAULT_SCENARIO, 'rate_hz': args.rate, 'samples': n_replay,
        'floor_s': floor_s, 'replay_s': replay_s, 'ratio_replay_to_floor': replay_s / floor_s,
        'floor_samples_per_s': n_floor / floor_s, 'replay_samples_per_s': n_replay / replay_s,
        'estimator_us_per_sample': core_s / len(samples) * 1e6,
        'machine': f'{platform.machine()} {platform.processor() or ""} '
                   f'python {platform.python_version()}'.strip(),
    }
    print(f"replay benchmark: {DEFAULT_SCENARIO}, {n_replay} samples at {args.rate:g} Hz "
          f"(best of {args.repeat})")
    print(f"  I/O floor (rosbags)  {floor_s:8.3f} s  "
          f"{result['floor_samples_per_s']:10.0f} samples/s")
    print(f"  satphase replay      {replay_s:8.3f} s  "
          f"{result['replay_samples_per_s']:10.0f} samples/s")
    print(f"  ratio replay/floor   {result['ratio_replay_to_floor']:8.2f}   (bar <= 1.5)")
    print(f"  estimator alone      {result['estimator_us_per_sample']:8.1f} us/sample")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / 'replay.json').write_text(json.dumps(result, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
