"""The bulk replay (chunks as arrays) against the per-message replay, its reference.

``replay_bag(..., bulk=False)`` is the replay message by message (read, decode, feed,
encode and write one message at a time); the default reads, decodes, encodes and writes each
chunk as arrays. Both must write the same MCAP bytes and the same summary, on every scenario,
with rejections, look-ahead, a gap, damage, measured attitudes and a bag rosbags wrote.
No stored golden bytes: each bag is replayed both ways in the same test.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from satphase.core.pipeline import PipelineEvent
from satphase.core.scenarios import SCENARIO_NAMES
from satphase.io import messages as M
from satphase.io.reader import MessageBlock, open_bag
from satphase.io.writer import BagWriter
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / 'bags' / 'antenna_axis3_60s.mcap'
BENCH_REPLAY = ROOT / 'bench' / 'bench_replay.py'


def _both_ways(bag: Path, tmp: Path, parameters: dict[str, Any] | None = None,
               **options: Any) -> tuple[bytes, dict[str, Any]]:
    """Replay ``bag`` in bulk and message by message; assert the same bytes and summary."""
    outputs = []
    for name, bulk in (('bulk', True), ('reference', False)):
        folder = tmp / name
        folder.mkdir(exist_ok=True)
        out, summary = folder / 'out.mcap', folder / 'out.json'
        result = replay_bag(bag, out, parameters, overwrite=True, bulk=bulk,
                            summary_path=summary, **options)
        text = summary.read_text().replace(str(folder), 'OUT')
        outputs.append((out.read_bytes(), text, result))
    (bulk_bytes, bulk_summary, bulk_result), (ref_bytes, ref_summary, _) = outputs
    assert bulk_bytes == ref_bytes
    assert bulk_summary == ref_summary
    return bulk_bytes, json.loads(bulk_summary) | {'_result': bulk_result}


def test_sample_bag(tmp_path: Path) -> None:
    _, summary = _both_ways(SAMPLE, tmp_path)
    assert summary['samples'] > 500 and summary['loops']
    # The bulk path was taken: the sample bag's chunks come as blocks.
    assert any(isinstance(p, MessageBlock) for p in open_bag(SAMPLE).raw_parts())


@pytest.mark.parametrize('scenario', SCENARIO_NAMES)
def test_every_scenario(tmp_path: Path, scenario: str) -> None:
    bag = tmp_path / 'in.mcap'
    simulate_bag(scenario, bag, duration=30.0, rate=10.0)
    _, summary = _both_ways(bag, tmp_path)
    assert summary['samples'] == 301
    # Small output chunks: many chunk boundaries inside one input chunk's outputs.
    _both_ways(bag, tmp_path, chunk_size=3000, compression='lz4')


def test_look_ahead_and_100_hz(tmp_path: Path) -> None:
    bag = tmp_path / 'in.mcap'
    simulate_bag('antenna_axis3', bag, duration=20.0, rate=100.0)
    _both_ways(bag, tmp_path, {'interpolation_lookahead': 3})


def test_measured_attitude(tmp_path: Path) -> None:
    bag = tmp_path / 'in.mcap'
    simulate_bag('antenna_axis3', bag, duration=30.0, rate=10.0,
                 overrides={'measured_attitude_rate': 2.0})
    assert M.TOPIC_MEASURED_ATTITUDE in open_bag(bag).topics
    _, summary = _both_ways(bag, tmp_path)
    assert summary['measured_attitude']


def test_a_parameter_change_inside_a_chunk_warns_as_live(tmp_path: Path) -> None:
    """A recorded closure_gap_warn change half-way through one input chunk: the loops
    before it are encoded with the threshold they were made under (as the node published
    them), in bulk as message by message."""
    src, bag = tmp_path / 'src.mcap', tmp_path / 'in.mcap'
    simulate_bag('antenna_axis3', src, duration=150.0, rate=10.0, truth=False)
    reader = open_bag(src)
    t0 = next(iter(reader.messages([M.TOPIC_INERTIA]))).log_time_ns
    mark = t0 + 110 * 10**9
    event = PipelineEvent('parameters', mark, mark, {'closure_gap_warn': 0.5}, 'test')
    with BagWriter(bag) as writer:
        for topic, info in reader.channels.items():
            writer.add_topic(topic, info.type_name, metadata=info.metadata)
        for name, record in reader.metadata.items():
            writer.add_metadata(name, record)
        writer.add_topic(M.TOPIC_EVENTS, M.TOPIC_TYPES[M.TOPIC_EVENTS])
        writer.write(M.TOPIC_EVENTS, t0, M.encode_event(t0, event))
        for message in reader.messages():
            writer.write(message.topic, message.log_time_ns, message.data)
    assert sum(1 for p in open_bag(bag).raw_parts() if isinstance(p, MessageBlock)) == 1
    _, summary = _both_ways(bag, tmp_path)
    gaps = [(loop['end_ns'], loop['closure_gap']) for loop in summary['loops']]
    assert any(end <= mark and 1e-3 < gap < 0.5 for end, gap in gaps)
    warned = [m.log_time_ns for m in open_bag(tmp_path / 'bulk' / 'out.mcap').messages(
        [M.TOPIC_LOOP_PHASE]) if b'closure gap' in m.data]
    assert warned == [end for end, gap in gaps if gap > (1e-3 if end <= mark else 0.5)]


def _rewrite(src: Path, dst: Path, rows: list[tuple[str, int, bytes]], chunk_size: int) -> None:
    reader = open_bag(src)
    with BagWriter(dst, chunk_size=chunk_size) as writer:
        for topic, info in reader.channels.items():
            writer.add_topic(topic, info.type_name)
        for name, data in reader.metadata.items():
            writer.add_metadata(name, data)
        for topic, log_time, data in rows:
            writer.write(topic, log_time, data)


def test_rejections_gaps_and_odd_messages(tmp_path: Path) -> None:
    """Frames that differ, another frame length, big-endian and garbled messages, a
    duplicate out of order, a missing half and a 30 s gap, in chunks of irregular layout."""
    bag = tmp_path / 'in.mcap'
    simulate_bag('antenna_axis3', bag, duration=40.0, rate=10.0)
    rows = [(m.topic, m.log_time_ns, m.data) for m in open_bag(bag).messages()]
    edited: list[tuple[str, int, bytes]] = []
    for i, (topic, log_time, data) in enumerate(rows):
        if 300 <= i < 500:
            log_time += 30 * 10**9        # a gap
        if i == 41:
            stamp, _, values = M.decode_vector3_stamped(data)
            data = M.encode_vector3_stamped(stamp, 'other', values)
        elif i == 60:
            stamp, frame, mass, com, inertia = M.decode_inertia_stamped(data)
            data = M.encode_inertia_stamped(stamp, frame + '_longer', mass, com, inertia)
        elif i == 80:
            data = b'\x00\x01\x00\x00garbage'
        elif i == 101:
            continue                       # a half missing
        elif i == 121:
            data = data[:-3]               # truncated
        elif i == 140:
            edited.append((topic, log_time, data))   # a duplicate
        elif i == 160:
            data = b'\x00\x00' + data[2:]   # says big-endian: its fields are then wrong
        edited.append((topic, log_time, data))
    odd = tmp_path / 'odd.mcap'
    _rewrite(bag, odd, edited, chunk_size=2500)
    _, summary = _both_ways(odd, tmp_path)
    assert summary['rejected'] >= 5 and 'malformed' in summary['rejections']


def test_damaged_input(tmp_path: Path) -> None:
    bag = tmp_path / 'in.mcap'
    simulate_bag('antenna_axis3', bag, duration=30.0, rate=20.0)
    small = tmp_path / 'small.mcap'
    _rewrite(bag, small, [(m.topic, m.log_time_ns, m.data) for m in open_bag(bag).messages()],
             chunk_size=4096)
    data = small.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) * 2 // 3])
    _, summary = _both_ways(cut, tmp_path)
    assert 'truncated' in summary['damage']


def test_a_bag_rosbags_wrote(tmp_path: Path) -> None:
    """The benchmark's bar bag (rosbags' writer, 50 Hz rigid body), 60 s of it."""
    pytest.importorskip('rosbags')
    spec = importlib.util.spec_from_file_location('bench_replay', BENCH_REPLAY)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    folder = tmp_path / 'rosbags'
    assert bench.write_rigid_bag(folder, 50.0, 60.0) == 3001
    _, summary = _both_ways(folder, tmp_path, bench.BAR_PARAMETERS)
    assert summary['samples'] == 3001 and summary['rejected'] == 0
    assert any(isinstance(p, MessageBlock) for p in open_bag(folder).raw_parts())


def test_raw_parts_hold_what_raw_messages_hold(tmp_path: Path) -> None:
    """Chunks of irregular layout (three topics, random interleaving and sizes, channels
    declared inside the chunks by mcap-python's writer): the blocks, flattened, are the
    per-message stream, which is what mcap-python's own reader reads."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    rng = np.random.default_rng(3)
    path = tmp_path / 'mixed.mcap'
    with open(path, 'wb') as stream:
        writer = Writer(stream, chunk_size=5000)
        writer.start('ros2', 'test')
        schema = writer.register_schema('x/msg/X', 'ros2msg', b'')
        ids = [writer.register_channel(f'/t{k}', 'cdr', schema) for k in range(3)]
        t = 0
        for i in range(3000):
            k = int(rng.integers(0, 3)) if i > 1000 else i % 3
            size = 40 if i < 1000 else int(rng.integers(0, 3)) * 8 + 24
            t += int(rng.integers(0, 3)) * 1000
            writer.add_message(ids[k], t, bytes(rng.integers(0, 256, size, dtype=np.uint8)),
                               t, i)
        writer.finish()
    reader = open_bag(path)
    parts = list(reader.raw_parts())
    assert sum(isinstance(p, MessageBlock) for p in parts) >= 5
    flat = [m for p in parts for m in (p.messages() if isinstance(p, MessageBlock) else [p])]
    assert flat == list(reader.raw_messages())
    with open(path, 'rb') as stream:
        theirs = [(c.topic, m.log_time, m.sequence, m.data)
                  for _, c, m in make_reader(stream).iter_messages(log_time_order=True)]
    assert [(i.topic, log, seq, data) for i, log, _, seq, data in flat] == theirs
    assert reader.damage is None


def _runs_by_hand(kinds, stamps, decoded) -> list[int]:
    from satphase.io.telemetry import HALF_CODE_INERTIA, HALF_CODE_INTERNAL_MOMENTUM
    n = len(kinds)

    def pair(q: int) -> bool:
        return q + 1 < n and kinds[q] == HALF_CODE_INERTIA and \
            kinds[q + 1] == HALF_CODE_INTERNAL_MOMENTUM and stamps[q] == stamps[q + 1] and \
            decoded[q] and decoded[q + 1]

    out = []
    for q in range(n):
        run = 0
        while pair(q + 2 * run) and (run == 0 or stamps[q + 2 * run] > stamps[q + 2 * run - 2]):
            run += 1
        out.append(run)
    return out


def test_sample_runs_match_a_walk_by_hand() -> None:
    """The runs fed in bulk: whole samples (inertia then its internal momentum, same stamp,
    both decoded), stamps increasing, from every position (random chunks, every length)."""
    from satphase.io.telemetry import _sample_runs
    rng = np.random.default_rng(7)
    for n in list(range(0, 12)) + [40, 101]:
        for _ in range(60):
            kinds = rng.choice(np.array([1, 2], dtype=np.int8), size=n, p=[0.5, 0.5])
            stamps = np.repeat(np.cumsum(rng.integers(-1, 3, size=(n + 1) // 2)), 2)[:n]
            decoded = rng.random(n) > 0.05
            if rng.random() < 0.5:      # mostly well-formed chunks too
                kinds = np.resize(np.array([1, 2], dtype=np.int8), n)
            assert _sample_runs(kinds, stamps.astype(np.int64), decoded).tolist() == \
                _runs_by_hand(kinds.tolist(), stamps.tolist(), decoded.tolist())
