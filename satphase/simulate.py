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

import itertools
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Final

from satphase.core.parameters import MEASURED_SIMULATION_NAMES, SIMULATOR_PARAMETERS
from satphase.core.progress import ProgressCallback, batched_progress
from satphase.core.scenarios import (SIMULATION_EPOCH_NS, Scenario, make_scenario,
                                     measured_attitude_blocks, sample_count, sample_stamps)
from satphase.core.types import Quaternion, StateOutput
from satphase.errors import SatphaseError
from satphase.io.messages import (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_MEASURED_ATTITUDE,
                                  TOPIC_TRUTH_ATTITUDE, TOPIC_TYPES, encode_inertia_stamped,
                                  encode_quaternion_stamped, encode_vector3_stamped)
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
    samples = (s for block in scenario.sample_blocks(duration, rate, start) for s in block)
    states: Iterator[StateOutput | None] = itertools.repeat(None)
    if truth:
        states = (state for block in scenario.truth_blocks(
            sample_stamps(count, rate, start), start + round((count - 1) * 1e9 / rate))
            for state in block)
    measurements = (m for block in simulated_measurement_blocks(
        scenario, start, duration, measured) for m in block)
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
        for topic in topics:
            w.add_topic(topic, TOPIC_TYPES[topic])
        w.add_metadata(PARAMETERS_METADATA_NAME, parameters_metadata(params))
        settings = getattr(scenario, 'settings', None)
        if isinstance(settings, dict):
            w.add_metadata(SCENARIO_METADATA_NAME, {
                'name': scenario_name, **parameters_metadata(settings),
                **(parameters_metadata(measured) if TOPIC_MEASURED_ATTITUDE in topics
                   else {})})
        zero = (0.0, 0.0, 0.0)
        write = w.write
        measurement = next(measurements, None)
        for sample, state in batched_progress(zip(samples, states), progress, 'write',
                                              total=count, unit='sample'):
            stamp = sample.stamp_ns
            while measurement is not None and measurement[0] <= stamp:
                write(TOPIC_MEASURED_ATTITUDE, measurement[0], encode_quaternion_stamped(
                    measurement[0], 'inertial', measurement[1]))
                measurement = next(measurements, None)
            write(TOPIC_INERTIA, stamp,
                  encode_inertia_stamped(stamp, 'body', mass, zero, sample.inertia))
            write(TOPIC_INTERNAL_MOMENTUM, stamp,
                  encode_vector3_stamped(stamp, 'body', sample.internal_momentum))
            if state is not None:
                write(TOPIC_TRUTH_ATTITUDE, stamp,
                      encode_quaternion_stamped(stamp, 'inertial', state.attitude))
        while measurement is not None:
            write(TOPIC_MEASURED_ATTITUDE, measurement[0], encode_quaternion_stamped(
                measurement[0], 'inertial', measurement[1]))
            measurement = next(measurements, None)
    return SimulationResult(str(out_path), scenario_name, count, rate, duration)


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
