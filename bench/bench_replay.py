"""Replay speed against the I/O floor, measured in the same run.

The floor: only reading and decoding the input and encoding and writing the outputs, with
rosbags (AnyReader + typestore CDR + rosbag2 MCAP Writer), with the estimator replaced by
nothing (constant outputs). The replay: ``satphase.replay.replay_bag`` on the same input.
Reported: samples/s of each, and replay_time / floor_time (the bar: <= 1.5).
Also the estimator alone (no I/O), per sample.

Then the bar case of issue 9: a 70,001-sample, 50 Hz bag of a slow rigid body
(I = diag(0.375, 0.5, 0.625), omega0 = (0.05, 0, 0.04), 1400 s) written by rosbags, replayed
(in process, and by the ``satphase replay`` command), against the rosbags I/O floor (bar:
replay/floor <= 0.5) and the limit: parsing the input's chunks (every record located, a plain
struct walk) plus zstd-compressing the replay output's uncompressed chunks (the same bytes),
all in the same run. ``--profile`` also profiles the bar replay (cProfile, both kernels, bulk
and the per-message reference) and prints where the time goes (read, decode, pipeline,
encode, write).

Run: ``make bench`` (or ``.venv/bin/python bench/bench_replay.py [--bar-duration S]
[--profile]``; ``--bar-duration 0`` skips the bar case).
"""

from __future__ import annotations

import argparse
import cProfile
import filecmp
import json
import os
import platform
import pstats
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import zstandard
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.pipeline import TelemetryPipeline
from satphase.core.scenarios import DEFAULT_SCENARIO, SIMULATION_EPOCH_NS, make_scenario
from satphase.io.messages import (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, decode_inertia_stamped,
                                  decode_vector3_stamped)
from satphase.io.reader import open_bag
from satphase.replay import replay_bag

sys.path.insert(0, str(Path(__file__).resolve().parent))   # (loaded by path, as a test does)
from bench_common import bytecode_note  # noqa: E402  isort: skip
from rosbags_floor import io_floor  # noqa: E402  isort: skip

RESULTS = Path(__file__).resolve().parent / 'results'
ROOT = Path(__file__).resolve().parent.parent
#: The bar case: a slow rigid body, telemetry at 50 Hz for 1400 s (70,001 samples).
BAR_RATE_HZ = 50.0
BAR_DURATION_S = 1400.0
BAR_MOMENTS = (0.375, 0.5, 0.625)
BAR_OMEGA0 = [0.05, 0.0, 0.04]
#: The replay needs the initial state: the rosbags bag holds no satphase parameters.
BAR_PARAMETERS = {'initial_angular_velocity': BAR_OMEGA0}
_RECORD_HEAD = struct.Struct('<BQ')
_CHUNK_HEAD = struct.Struct('<QQQIi')   # start, end, uncompressed size, crc, compression len
_OP_CHUNK = 6
#: Issue 21: the command against the floor, both whole processes (moonshot 0.15).
PROCESS_BAR = 0.25
PROCESS_MOONSHOT = 0.15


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


def write_rigid_bag(path: Path, rate: float, duration: float) -> int:
    """The bar's input, written by rosbags: InertiaStamped (I = diag(BAR_MOMENTS)) and a
    zero Vector3Stamped per sample, frame 'body'; the sample count."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    inertia_type = types['geometry_msgs/msg/InertiaStamped']
    vector_type = types['geometry_msgs/msg/Vector3Stamped']
    header_type, time_type = types['std_msgs/msg/Header'], types['builtin_interfaces/msg/Time']
    zero = types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
    ixx, iyy, izz = BAR_MOMENTS
    inertia = types['geometry_msgs/msg/Inertia'](
        m=1.0, com=zero, ixx=ixx, ixy=0.0, ixz=0.0, iyy=iyy, iyz=0.0, izz=izz)
    samples = int(round(duration * rate)) + 1
    step = int(round(1e9 / rate))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        inertia_conn = writer.add_connection('/satphase/inertia', inertia_type.__msgtype__,
                                             typestore=store)
        momentum_conn = writer.add_connection('/satphase/internal_momentum',
                                              vector_type.__msgtype__, typestore=store)
        for i in range(samples):
            t = SIMULATION_EPOCH_NS + i * step
            header = header_type(stamp=time_type(sec=t // 10**9, nanosec=t % 10**9),
                                 frame_id='body')
            writer.write(inertia_conn, t, store.serialize_cdr(
                inertia_type(header=header, inertia=inertia), inertia_type.__msgtype__))
            writer.write(momentum_conn, t, store.serialize_cdr(
                vector_type(header=header, vector=zero), vector_type.__msgtype__))
    return samples


def _chunks(path: Path) -> list[bytes]:
    """The decompressed records of every chunk of an MCAP file."""
    data = path.read_bytes()
    out = []
    pos = 8
    decompress = zstandard.ZstdDecompressor().decompress
    while pos + 9 <= len(data):
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        if opcode == _OP_CHUNK:
            body = pos + 9
            size = _CHUNK_HEAD.unpack_from(data, body)[2]
            name_len = _CHUNK_HEAD.unpack_from(data, body)[4]
            at = body + _CHUNK_HEAD.size + name_len
            compression = data[body + _CHUNK_HEAD.size:at].decode()
            records_len = struct.unpack_from('<Q', data, at)[0]
            records = data[at + 8:at + 8 + records_len]
            out.append(decompress(records, max_output_size=size) if compression == 'zstd'
                       else records)
        pos += 9 + length
    return out


def limit_time(in_path: Path, replay_output: Path) -> tuple[float, int]:
    """Seconds to parse IN's chunks (decompress, locate every record) plus to zstd-compress
    the replay output's uncompressed chunks, and that output's uncompressed bytes."""
    files = sorted(in_path.glob('*.mcap')) if in_path.is_dir() else [in_path]
    output = _chunks(replay_output)
    compress = zstandard.ZstdCompressor().compress
    start = time.perf_counter()
    records = 0
    for file in files:
        for chunk in _chunks(file):
            pos, n = 0, len(chunk)
            unpack = _RECORD_HEAD.unpack_from
            while pos < n:
                pos += 9 + unpack(chunk, pos)[1]
                records += 1
    for chunk in output:
        compress(chunk)
    return time.perf_counter() - start, sum(map(len, output))


def pipeline_time(in_path: Path) -> float:
    """Seconds of the pipeline alone on IN's telemetry, decoded beforehand and fed as the
    replay feeds it (:meth:`TelemetryPipeline.feed_block`, no measured attitude): the part
    of the replay that is not I/O (the core's, not this benchmark's)."""
    stamps, inertias, momenta, frames = [], [], [], set()
    for message in open_bag(in_path).messages():
        if message.topic == TOPIC_INERTIA:
            stamp, frame, _mass, _com, inertia = decode_inertia_stamped(message.data)
            stamps.append(stamp)
            inertias.append(inertia)
            frames.add(frame)
        elif message.topic == TOPIC_INTERNAL_MOMENTUM:
            momenta.append(decode_vector3_stamped(message.data)[2])
    start = time.perf_counter()
    pipeline = TelemetryPipeline(BAR_PARAMETERS, measured_attitude_available=False)
    pipeline.feed_block(stamps, inertias, momenta, frames.pop())
    pipeline.finish()
    return time.perf_counter() - start


def cli_replay_time(in_path: Path, out_path: Path, executable: str | None = None) -> float:
    """Wall seconds of ``satphase replay`` (a new process, as a user runs it): this tree's,
    or another install's ``satphase`` (``executable``, e.g. main's, for ``--baseline``)."""
    omega = ','.join(str(x) for x in BAR_OMEGA0)
    command = [executable] if executable else [sys.executable, '-m', 'satphase.cli']
    env = None if executable else {**os.environ, 'PYTHONPATH': str(ROOT)}
    start = time.perf_counter()
    subprocess.run(command + ['replay', str(in_path), '-o', str(out_path), '--overwrite', '-q',
                              '-p', f'initial_angular_velocity:=[{omega}]'],
                   check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - start


def floor_process_time(in_path: Path, out_dir: Path) -> float:
    """Wall seconds of the rosbags I/O floor as a whole process (:func:`io_floor` run by
    ``rosbags_floor.py``, which imports rosbags and nothing of satphase: its start-up
    included), what the command is compared with."""
    shutil.rmtree(out_dir, ignore_errors=True)
    start = time.perf_counter()
    subprocess.run([sys.executable, str(Path(__file__).resolve().parent / 'rosbags_floor.py'),
                    str(in_path), str(out_dir)], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


#: Where a replay's time goes: (category, [(file suffix, function), ...]) of cProfile's
#: cumulative times (the per-message reference and the bulk path's functions alike).
_SPLIT = (
    ('read', [('storage_mcap.py', '_scan')]),
    ('decode', [('messages.py', 'decode_stamped_doubles'),
                ('messages.py', 'decode_inertia_stamped'),
                ('messages.py', 'decode_vector3_stamped')]),
    ('pipeline', [('pipeline.py', 'add_inertia'), ('pipeline.py', 'add_internal_momentum'),
                  ('pipeline.py', 'reject_malformed'), ('pipeline.py', 'finish')]),
    ('encode', [('messages.py', 'encode_states'), ('telemetry.py', 'encode_outputs')]),
    ('write', [('writer.py', 'write'), ('writer.py', 'write_raw'),
               ('writer.py', 'write_messages'), ('writer.py', 'close')]),
)


def profile_split(in_path: Path, out_path: Path, kernel: str, bulk: bool) -> dict[str, float]:
    """Profiled seconds per category of one replay (cProfile's overhead included)."""
    profiler = cProfile.Profile()
    profiler.enable()
    replay_bag(in_path, out_path, {**BAR_PARAMETERS, 'kernel': kernel}, overwrite=True,
               bulk=bulk)
    profiler.disable()
    stats: dict[Any, Any] = getattr(pstats.Stats(profiler), 'stats')

    def cumulative(names: list[tuple[str, str]]) -> float:
        return sum(v[3] for k, v in stats.items()
                   if any(k[0].endswith(f) and k[2] == fn for f, fn in names))

    split = {name: cumulative(names) for name, names in _SPLIT}
    split['total'] = cumulative([('replay.py', 'replay_bag')])
    split['other'] = split['total'] - sum(split[name] for name, _ in _SPLIT)
    return split


def bar_case(work: Path, duration: float, repeat: int, profile: bool,
             baseline: str | None = None) -> dict[str, Any]:
    """The issue's bar case; prints and returns its figures. ``baseline``: another install's
    ``satphase``, timed as the command in the same rounds (its output compared by bytes)."""
    bag = work / 'rigid50'
    samples = write_rigid_bag(bag, BAR_RATE_HZ, duration)
    floors, replays, clis, limits, pipelines = [], [], [], [], []
    floor_processes: list[float] = []
    baselines: list[float] = []
    for run in range(repeat):
        pipelines.append(pipeline_time(bag))
        floors.append(io_floor(bag, work / f'rigid_floor_{run}')[0])
        floor_processes.append(floor_process_time(bag, work / 'rigid_floor_process'))
        out = work / f'rigid_replay_{run}.mcap'
        start = time.perf_counter()
        replay_bag(bag, out, BAR_PARAMETERS, overwrite=True)
        replays.append(time.perf_counter() - start)
        clis.append(cli_replay_time(bag, work / 'rigid_cli.mcap'))
        if baseline:
            baselines.append(cli_replay_time(bag, work / 'rigid_baseline.mcap', baseline))
        limit_s, output_bytes = limit_time(bag, out)
        limits.append(limit_s)
    floor_s, replay_s, cli_s, limit_s = min(floors), min(replays), min(clis), min(limits)
    floor_process_s = min(floor_processes)
    pipeline_s = min(pipelines)
    io_s = replay_s - pipeline_s
    result: dict[str, Any] = {
        'samples': samples, 'rate_hz': BAR_RATE_HZ, 'duration_s': duration,
        'floor_s': floor_s, 'replay_s': replay_s, 'cli_replay_s': cli_s, 'limit_s': limit_s,
        'output_uncompressed_bytes': output_bytes,
        'ratio_replay_to_floor': replay_s / floor_s, 'ratio_cli_to_floor': cli_s / floor_s,
        'ratio_replay_to_limit': replay_s / limit_s, 'pipeline_alone_s': pipeline_s,
        'replay_minus_pipeline_s': io_s, 'ratio_replay_minus_pipeline_to_floor': io_s / floor_s,
        'floor_process_s': floor_process_s,
        'ratio_cli_to_floor_process': cli_s / floor_process_s,
    }
    if baseline:
        result['baseline'] = baseline
        result['baseline_cli_replay_s'] = min(baselines)
        result['ratio_baseline_cli_to_floor_process'] = min(baselines) / floor_process_s
        result['baseline_same_bytes'] = filecmp.cmp(work / 'rigid_cli.mcap',
                                                    work / 'rigid_baseline.mcap', shallow=False)
    print(f'bar case: rigid body, {samples} samples at {BAR_RATE_HZ:g} Hz, written by rosbags '
          f'(best of {repeat})')
    print(f'  I/O floor (rosbags)  {floor_s:8.3f} s')
    print(f'  satphase replay      {replay_s:8.3f} s  (the command: {cli_s:.3f} s)')
    print(f'  limit (chunk parse + zstd of {output_bytes} output bytes) {limit_s:8.3f} s')
    print(f"  ratio replay/floor   {result['ratio_replay_to_floor']:8.2f}   (bar <= 0.5; the "
          f"command: {result['ratio_cli_to_floor']:.2f})")
    print(f"  ratio replay/limit   {result['ratio_replay_to_limit']:8.2f}")
    print(f'  {bytecode_note()}')
    print(f'  whole processes: the command {cli_s:.3f} s, the I/O floor {floor_process_s:.3f} s: '
          f"{result['ratio_cli_to_floor_process']:.2f} (issue 21's bar <= {PROCESS_BAR:g}, "
          f"moonshot {PROCESS_MOONSHOT:g}: "
          f"{'PASS' if result['ratio_cli_to_floor_process'] <= PROCESS_BAR else 'FAIL'})")
    if baseline:
        print(f"  baseline {baseline}: the command {result['baseline_cli_replay_s']:.3f} s, "
              f"{result['ratio_baseline_cli_to_floor_process']:.2f} of the floor process; "
              f"this / baseline {cli_s / result['baseline_cli_replay_s']:.2f}; same bytes: "
              f"{result['baseline_same_bytes']}")
    print(f'  the pipeline alone   {pipeline_s:8.3f} s  (the replay without it: {io_s:.3f} s, '
          f"{result['ratio_replay_minus_pipeline_to_floor']:.2f} of the floor)")
    if profile:
        result['profile_s'] = {}
        for kernel in ('python', 'compiled'):
            for bulk in (False, True):
                key = f'{kernel} {"bulk" if bulk else "per-message"}'
                split = profile_split(bag, work / 'profiled.mcap', kernel, bulk)
                result['profile_s'][key] = split
                print(f'  profile ({key:22s}): ' + '  '.join(
                    f'{name} {split[name]:.2f}' for name in
                    ('read', 'decode', 'pipeline', 'encode', 'write', 'other', 'total')))
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=10.0, help='telemetry rate, Hz')
    parser.add_argument('--duration', type=float, default=1000.0, help='telemetry span, s')
    parser.add_argument('--repeat', type=int, default=3, help='runs; the best is kept')
    parser.add_argument('--bar-duration', type=float, default=BAR_DURATION_S,
                        help='span of the bar case at 50 Hz, s (0: skip it)')
    parser.add_argument('--profile', action='store_true',
                        help='also profile the bar replay (both kernels, bulk and reference)')
    parser.add_argument('--baseline', metavar='EXE',
                        help="another install's satphase (e.g. main's), timed as the command "
                             'in the bar case, in the same rounds')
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
        bar = (bar_case(work, args.bar_duration, args.repeat, args.profile, args.baseline)
               if args.bar_duration > 0 else None)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    floor_s, replay_s = min(floors), min(replays)
    result = {
        'scenario': DEFAULT_SCENARIO, 'rate_hz': args.rate, 'samples': n_replay,
        'floor_s': floor_s, 'replay_s': replay_s, 'ratio_replay_to_floor': replay_s / floor_s,
        'floor_samples_per_s': n_floor / floor_s, 'replay_samples_per_s': n_replay / replay_s,
        'estimator_us_per_sample': core_s / len(samples) * 1e6,
        'bar_case': bar,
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
