"""TelemetryPipeline.feed_block: exactly the per-half path (add_inertia then
add_internal_momentum of each sample), in bulk where it can be, by that path where not.

Compared with ``==`` on everything the pipeline emits (states with their frames, loops,
rejections in order, measured-attitude outputs) and on its counters afterwards, for both
kernels, with and without measured attitudes, causal and with a look-ahead, over blocks that
hold rejected samples (non-finite, out of order: the per-half fallback), a gap, a frame
change and an explicit reset between blocks.
"""
from __future__ import annotations

import math
from functools import partial
from typing import Any

import numpy as np
import pytest

from satphase.core import kernel
from satphase.core.pipeline import Emitted, TelemetryPipeline
from satphase.core.scenarios import make_scenario
from satphase.core.types import TelemetrySample
from satphase.errors import SatphaseError

T0 = 1_767_225_600 * 10**9
NOT_BUILT = kernel.compiled_unavailable()


def _samples(rate: float = 20.0, duration: float = 40.0) -> tuple[list[TelemetrySample],
                                                                  dict[str, Any]]:
    scenario = make_scenario('antenna_axis3', {'initial_angular_velocity': [0.8, 0.0, 1.6]})
    samples = scenario.sample(duration, rate, T0)
    n = len(samples)
    bad = samples[n // 4]
    samples.insert(n // 4 + 1, TelemetrySample(bad.stamp_ns + 1, (math.nan,) * 6,
                                               bad.internal_momentum))
    samples = samples[: n // 2] + samples[n // 2 + 6:]          # a gap
    return samples, dict(scenario.estimator_parameters())


def _blocks(samples: list[TelemetrySample]) -> list[tuple[list[TelemetrySample], str]]:
    """Blocks of varied sizes; one holds an out-of-order sample, one another frame."""
    cuts = [0, 3, 40, 41, 200, 420, len(samples)]
    blocks = [(samples[a:b], 'body' if k != 4 else 'deployed') for k, (a, b) in
              enumerate(zip(cuts, cuts[1:]))]
    late = blocks[3][0]
    blocks[3] = (late[:5] + [late[2]] + late[5:], 'body')   # a repeated stamp: out of order
    return blocks


def _state(pipe: TelemetryPipeline) -> tuple[Any, ...]:
    est = pipe.estimator
    return (pipe.samples, pipe.rejections, pipe.loops_closed, pipe.last_loop,
            pipe.last_stamp_ns, pipe.body_frame, list(pipe._frames), pipe.last_inertia_ns,
            pipe.last_internal_momentum_ns, est.accepted, est.rejections, est.substeps,
            est.last_stamp_ns)


def _run(parameters: dict[str, Any], measured: bool, bulk: bool) -> tuple[Any, ...]:
    pipe = TelemetryPipeline(parameters, measured_attitude_available=measured)
    samples, _ = _samples()
    out = Emitted()
    for k, (block, frame) in enumerate(_blocks(samples)):
        if k == 5:
            out.extend(pipe.reset('test')[1])
        if bulk:
            result = pipe.feed_block([s.stamp_ns for s in block], [s.inertia for s in block],
                                     [s.internal_momentum for s in block], frame)
            out.extend(result)
        else:
            for s in block:
                out.extend(pipe.add_inertia(s.stamp_ns, s.inertia, frame))
                out.extend(pipe.add_internal_momentum(s.stamp_ns, s.internal_momentum, frame))
    out.extend(pipe.finish())
    for result in out.loops:
        assert result.kind
    return (out.states, out.loops, out.rejections, out.time_jumps, out.residuals,
            out.loop_checks, _state(pipe))


KERNELS = ['python'] + (['compiled'] if NOT_BUILT is None else [])


@pytest.mark.parametrize('kernel_name', KERNELS)
@pytest.mark.parametrize('measured', [False, True], ids=['no-measured', 'measured'])
@pytest.mark.parametrize('lookahead', [0, 2])
def test_feed_block_is_the_per_half_path(kernel_name, measured, lookahead):
    _, initial = _samples()
    parameters = {**initial, 'kernel': kernel_name, 'interpolation_lookahead': lookahead}
    per_half = _run(parameters, measured, bulk=False)
    assert per_half[1], 'no loop closed: the loops compared are empty'
    reasons = {r.reason for r in per_half[2]}
    assert {'non_finite', 'out_of_order'} <= reasons
    assert {frame for _, frame in per_half[0]} == {'body', 'deployed'}
    assert _run(parameters, measured, bulk=True) == per_half


@pytest.mark.skipif(NOT_BUILT is not None, reason=f'no compiled kernel: {NOT_BUILT}')
def test_feed_block_runs_in_bulk_with_the_compiled_kernel(monkeypatch):
    samples, initial = _samples()
    pipe = TelemetryPipeline({**initial, 'kernel': 'compiled'},
                             measured_attitude_available=False)
    calls = []
    original = pipe.estimator._feed_python
    monkeypatch.setattr(pipe.estimator, '_feed_python',
                        lambda s: calls.append(s) or original(s))
    result = pipe.feed_block([s.stamp_ns for s in samples[:300]],
                             [s.inertia for s in samples[:300]],
                             [s.internal_momentum for s in samples[:300]], 'body')
    assert isinstance(result, Emitted) and len(result.state_arrays()) >= 290
    # Python takes the run's first sample (its initial state) and the samples it rejects.
    assert calls[0].stamp_ns == samples[0].stamp_ns
    assert all(not all(map(math.isfinite, s.inertia + s.internal_momentum)) for s in calls[1:])
    assert set(result.state_arrays().frames) == {'body'}


def test_feed_block_refuses_mismatched_arrays():
    pipe = TelemetryPipeline({})
    with pytest.raises(SatphaseError, match='feed_block'):
        pipe.feed_block(np.arange(3), np.ones((2, 6)), np.zeros((3, 3)), 'body')


def _measurements(samples: list[TelemetrySample]) -> list[tuple[int, int, tuple[float, ...]]]:
    """(after how many samples it comes, stamp, quaternion) of a star tracker among
    ``samples``: at a sample's stamp, between two, behind the prediction (late), ahead of it
    (early), a non-unit one, one out of order and two at the very start and end."""
    q = (0.0, 0.0, math.sin(0.1), math.cos(0.1))
    out = [(0, samples[0].stamp_ns - 10**6, q)]
    for k in range(6, len(samples) - 8, 7):
        stamp = samples[k].stamp_ns
        kind = (k // 7) % 5
        if kind == 0:
            out.append((k + 1, stamp, q))                            # at its sample
        elif kind == 1:
            out.append((k + 1, stamp + 20_000_000, q))               # between two
        elif kind == 2:
            out.append((k + 6, stamp, q))                            # late
        elif kind == 3:
            out.append((k - 3, stamp, q))                            # early: waits
        else:
            out.append((k + 1, stamp, (2.0, 0.0, 0.0, 0.0)))        # not unit
    out.append((out[-1][0], out[-1][1], q))                          # out of order
    out.append((len(samples), samples[-1].stamp_ns + 10**6, q))
    out.sort(key=lambda m: m[0])
    return out


def _by_source(items: list[Any], sources: list[int]) -> list[tuple[int, Any]]:
    return sorted(zip(sources, items), key=lambda pair: pair[0])


@pytest.mark.parametrize('kernel_name', KERNELS)
@pytest.mark.parametrize('lookahead', [0, 2])
def test_measured_attitudes_among_a_block_are_its_arrivals(kernel_name, lookahead):
    """feed_block with the tracker's measurements as arrivals (checked where they came,
    the block whole) is the per-half feed with add_measured_attitude between the halves:
    the same outputs from the same sources, the same state and counters."""
    samples, initial = _samples()
    samples = [s for s in samples if all(map(math.isfinite, s.inertia))]
    measurements = _measurements(samples)
    parameters = {**initial, 'kernel': kernel_name, 'interpolation_lookahead': lookahead,
                  'measured_attitude_history': 3.0}
    runs = []
    for bulk in (False, True):
        pipe = TelemetryPipeline(parameters, measured_attitude_available=True)
        frame = pipe.inertial_frame_id
        out = Emitted()
        # Sources: a sample's index, a measurement's len(samples) + its index.
        n = len(samples)
        if bulk:
            for a, b in ((0, 150), (150, n)):
                arrivals = [(cut - a, partial(pipe.check_measurement, stamp, q, frame))
                            for cut, stamp, q in measurements
                            if a <= cut < b or (b == n and cut == n)]
                mine = [n + j for j, (cut, _, _) in enumerate(measurements)
                        if a <= cut < b or (b == n and cut == n)]
                block = samples[a:b]
                out.extend(pipe.feed_block([s.stamp_ns for s in block],
                                           [s.inertia for s in block],
                                           [s.internal_momentum for s in block], 'body',
                                           arrivals),
                           np.array(list(range(a, b)) + mine, dtype=np.int64))
        else:
            j = 0
            for k in range(n + 1):
                while j < len(measurements) and measurements[j][0] <= k:
                    _, stamp, q = measurements[j]
                    out.extend(pipe.add_measured_attitude(stamp, q, frame), n + j)
                    j += 1
                if k < n:
                    s = samples[k]
                    out.extend(pipe.add_inertia(s.stamp_ns, s.inertia, 'body'), k)
                    out.extend(pipe.add_internal_momentum(s.stamp_ns, s.internal_momentum,
                                                          'body'), k)
        out.extend(pipe.finish(), 2 * n)
        runs.append((out.states, _by_source(out.loops, out.loop_sources),
                     _by_source(out.residuals, out.residual_sources),
                     _by_source(out.loop_checks, out.check_sources),
                     sorted((r.reason, r.stamp_ns or 0, r.detail) for r in out.rejections),
                     _state(pipe), pipe.measured.summary()))
    per_half, bulk = runs
    summary = per_half[-1]
    assert summary['residuals'] > 20 and summary['loops_checked'] > 0
    assert {'not_unit', 'out_of_order', 'not_covered'} <= set(summary['rejections'])
    assert bulk == per_half
