"""Simulated telemetry bags: a deformation scenario written as the node's input topics.

``/satphase/inertia``, ``/satphase/internal_momentum`` (frame ``body``) and the scenario's
high-accuracy truth ``/satphase/truth/attitude`` (frame ``inertial``), one message each per
sample, logged at the sample stamp; with ``measured_attitude_rate`` > 0 (``-p``, the
simulator parameters of :data:`~satphase.core.parameters.MEASURED_SIMULATION_NAMES`) also
``/satphase/measured_attitude`` (frame ``inertial``) made from the truth with noise, bias and
optionally the anomaly (:func:`satphase.core.scenarios.measured_attitudes`); the estimator
parameters the scenario needs (its initial state) are stored as metadata
``satphase.parameters``, so the bag replays by itself.
Deterministic: stamps start at :data:`SIMULATION_EPOCH_NS` and no wall clock is involved,
so the same command gives the same bytes.

Imports satphase.core and satphase.io only (no rclpy).
"""

from __future__ import annotations

import bisect
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from satphase.core.parameters import MEASURED_SIMULATION_NAMES, SIMULATOR_PARAMETERS
from satphase.core.progress import ProgressCallback, ProgressTicker
from satphase.core.scenarios import (SIMULATION_EPOCH_NS, Scenario, last_sample_stamp,
                                     make_scenario, measured_attitude_blocks, sample_count,
                                     sample_stamps, unit_quaternions)
from satphase.core.types import Quaternion
from satphase.errors import SatphaseError
from satphase.io.messages import (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_MEASURED_ATTITUDE,
                                  TOPIC_TRUTH_ATTITUDE, TOPIC_TYPES, PackedMessages,
                                  encode_inertias_stamped, encode_stamped_doubles)
from satphase.io.metadata import PARAMETERS_METADATA_NAME, parameters_metadata
from satphase.io.writer import BagWriter

__all__ = ['SIMULATION_EPOCH_NS', 'SimulationResult', 'measured_settings', 'simulate_bag',
           'simulated_measurement_blocks', 'simulated_measurements']

#: Metadata record of the scenario's settings.
SCENARIO_METADATA_NAME: Final = 'satphase.scenario'


@dataclass(frozen=True)
class SimulationResult:
    """What :func:`simulate_bag` wrote."""

    output: str
    scenario: str
    samples: int
    rate: float
    duration: float


def simulate_bag(scenario_name: str, out_path: str | os.PathLike[str], *,
                 duration: float | None = None, rate: float = 20.0,
                 overrides: Mapping[str, Any] | None = None, compression: str = 'zstd',
                 overwrite: bool = False, progress: ProgressCallback | None = None,
                 truth: bool = True) -> SimulationResult:
    """Write ``duration`` s (None: the scenario's ``default_duration``) of ``scenario_name``
    at ``rate`` Hz to ``out_path``.

    Streamed: samples, truth and measurements are made a block at a time as they are written
    (memory flat in the duration). ``overrides``: scenario settings, and the measured-attitude
    simulator parameters (:data:`~satphase.core.parameters.MEASURED_SIMULATION_NAMES`).
    ``progress``: called in stage ``'write'`` (samples made and written, once per batch).
    ``truth`` False: no ``/satphase/truth/attitude`` (its integration takes most of the time).
    Raises :class:`SatphaseError` subclasses.
    """
    if duration is not None and not (math.isfinite(duration) and duration >= 0):
        raise SatphaseError(f'--duration must be a finite number >= 0, got {duration}')
    if not (math.isfinite(rate) and rate > 0):
        raise SatphaseError(f'--rate must be a finite number > 0, got {rate}')
    settings_in = dict(overrides or {})
    measured = measured_settings(settings_in)
    scenario = make_scenario(scenario_name, settings_in)
    duration = scenario.run_duration(duration)
    count = sample_count(duration, rate)
    start = SIMULATION_EPOCH_NS
    attitudes: _Rows | None = None
    if truth:
        attitudes = _Rows(unit_quaternions(block.states[:, :4])
                          for block in scenario.truth_arrays(sample_stamps(count, rate, start),
                                                             last_sample_stamp(count, rate,
                                                                               start)))
    measurements = _Measurements(simulated_measurement_blocks(scenario, start, duration,
                                                              measured))
    params: dict[str, Any] = dict(scenario.estimator_parameters())
    params.update(scenario=scenario_name, rate=rate, duration=duration)
    mass = float(getattr(scenario, 'mass', 1.0))
    # Offline: no time-based flushing, so the same command always gives the same bytes.
    with BagWriter(out_path, overwrite=overwrite, compression=compression,
                   flush_interval_s=None, atomic=True) as w:
        topics = [TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM] + ([TOPIC_TRUTH_ATTITUDE] if truth
                                                             else [])
        if float(measured['measured_attitude_rate']) > 0.0:
            topics.append(TOPIC_MEASURED_ATTITUDE)
        channels = {topic: w.add_topic(topic, TOPIC_TYPES[topic]) for topic in topics}
        # The messages in the order of each sample's: the measured attitudes up to its
        # stamp, then its inertia, internal momentum and truth.
        in_order = topics[-1:] + topics[:-1] if TOPIC_MEASURED_ATTITUDE in topics else topics
        w.add_metadata(PARAMETERS_METADATA_NAME, parameters_metadata(params))
        settings = getattr(scenario, 'settings', None)
        if isinstance(settings, dict):
            w.add_metadata(SCENARIO_METADATA_NAME, {
                'name': scenario_name, **parameters_metadata(settings),
                **(parameters_metadata(measured) if TOPIC_MEASURED_ATTITUDE in topics
                   else {})})
        ticker = ProgressTicker(progress, 'write', count, 'sample')
        final = last_sample_stamp(count, rate, start)
        for stamps, inertia, internal in scenario.sample_arrays(duration, rate, start):
            last = int(stamps[-1])
            packed = {TOPIC_MEASURED_ATTITUDE: measurements.upto(None if last == final
                                                                 else last),
                      TOPIC_INERTIA: (stamps, encode_inertias_stamped(
                          stamps, 'body', mass, (0.0, 0.0, 0.0), inertia)),
                      TOPIC_INTERNAL_MOMENTUM: (stamps, encode_stamped_doubles(
                          stamps, 'body', internal))}
            if attitudes is not None:
                packed[TOPIC_TRUTH_ATTITUDE] = (stamps, encode_stamped_doubles(
                    stamps, 'inertial', attitudes.take(len(stamps))))
            _write_in_order(w, [(channels[topic], *packed[topic]) for topic in in_order])
            ticker.add(len(stamps))
        ticker.finish()
    return SimulationResult(str(out_path), scenario_name, count, rate, duration)


class _Rows:
    """Rows of the arrays of ``blocks``, taken in any number at a time."""

    def __init__(self, blocks: Iterator[NDArray[np.float64]]) -> None:
        self._blocks = blocks
        self._left: list[NDArray[np.float64]] = []
        self._count = 0

    def take(self, count: int) -> NDArray[np.float64]:
        """The next ``count`` rows (fewer if the blocks end)."""
        while self._count < count:
            block = next(self._blocks, None)
            if block is None:
                break
            self._left.append(block)
            self._count += len(block)
        rows = np.concatenate(self._left) if len(self._left) != 1 else self._left[0]
        self._left = [rows[count:]] if len(rows) > count else []
        self._count = max(0, len(rows) - count)
        return rows[:count]


class _Measurements:
    """The measured attitudes of :func:`simulated_measurement_blocks`, encoded up to a
    stamp at a time."""

    def __init__(self, blocks: Iterator[list[tuple[int, Quaternion]]]) -> None:
        self._blocks = blocks
        self._stamps: list[int] = []
        self._values: list[Quaternion] = []
        self._ended = False

    def upto(self, last_ns: int | None) -> tuple[NDArray[np.int64], PackedMessages]:
        """Those not yet given stamped ``last_ns`` or before (None: all), encoded."""
        while not self._ended and (last_ns is None or not self._stamps
                                   or self._stamps[-1] <= last_ns):
            block = next(self._blocks, None)
            if block is None:
                self._ended = True
                break
            self._stamps += [m[0] for m in block]
            self._values += [m[1] for m in block]
        count = len(self._stamps) if last_ns is None else bisect.bisect_right(self._stamps,
                                                                              last_ns)
        stamps = np.array(self._stamps[:count], dtype=np.int64)
        values = np.array(self._values[:count], dtype=np.float64).reshape(count, 4)
        del self._stamps[:count], self._values[:count]
        return stamps, encode_stamped_doubles(stamps, 'inertial', values)


def _write_in_order(writer: BagWriter,
                    parts: list[tuple[int, NDArray[np.int64], PackedMessages]]) -> None:
    """Write the messages of ``parts`` (channel id, stamps, messages), ordered by stamp and,
    at one stamp, by their part's place in ``parts``, logged at their stamps."""
    stamps = np.concatenate([part[1] for part in parts])
    kinds = np.concatenate([np.full(len(part[1]), k) for k, part in enumerate(parts)])
    channels = np.concatenate([np.full(len(part[1]), part[0]) for part in parts])
    at = np.cumsum([0] + [len(part[2].data) for part in parts])
    starts = np.concatenate([part[2].starts + at[k] for k, part in enumerate(parts)])
    ends = np.concatenate([part[2].ends + at[k] for k, part in enumerate(parts)])
    order = np.lexsort((kinds, stamps))
    writer.write_messages(channels[order], stamps[order], stamps[order],
                          np.full(len(order), -1), b''.join(part[2].data for part in parts),
                          starts[order], ends[order])


def measured_settings(overrides: dict[str, Any]) -> dict[str, Any]:
    """Pop the measured-attitude simulator parameters out of ``overrides`` (the rest are
    scenario settings); checked, with the table's defaults for those not given."""
    specs = {spec.name: spec for spec in SIMULATOR_PARAMETERS
             if spec.name in MEASURED_SIMULATION_NAMES}
    out = {}
    for name, spec in specs.items():
        value = spec.check(overrides.pop(name) if name in overrides else spec.default)
        out[name] = list(value) if isinstance(value, tuple) else value
    return out


def simulated_measurements(scenario: Scenario, start_ns: int, duration: float,
                           settings: Mapping[str, Any]) -> list[tuple[int, Quaternion]]:
    """The measured attitudes ``settings`` (see :func:`measured_settings`) ask for (none at
    rate 0)."""
    return [m for block in simulated_measurement_blocks(scenario, start_ns, duration, settings)
            for m in block]


def simulated_measurement_blocks(scenario: Scenario, start_ns: int, duration: float,
                                 settings: Mapping[str, Any]
                                 ) -> Iterator[list[tuple[int, Quaternion]]]:
    """:func:`simulated_measurements` a block at a time (memory flat in the duration)."""
    rate = float(settings['measured_attitude_rate'])
    if rate <= 0.0:
        return iter(())
    return measured_attitude_blocks(scenario, start_ns, duration, rate,
                                    noise=float(settings['measured_attitude_noise']),
                                    bias=tuple(settings['measured_attitude_bias']),
                                    seed=int(settings['measured_attitude_seed']),
                                    anomaly_stop_time=float(settings['anomaly_stop_time']))
