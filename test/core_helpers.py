"""Shared helpers for the core tests (no ROS)."""
from __future__ import annotations

import math
from typing import Any, Sequence

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.rotation import quat_conjugate, quat_multiply
from satphase.core.scenarios import Scenario
from satphase.core.types import LoopEvent, StateOutput


def attitude_error(a: Sequence[float], b: Sequence[float]) -> float:
    """Rotation angle (rad) between two unit quaternions (x, y, z, w)."""
    delta = quat_multiply(quat_conjugate(tuple(a)), tuple(b))  # type: ignore[arg-type]
    vector = math.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2)
    return 2.0 * math.atan2(vector, abs(delta[3]))


def feed_all(estimator: AttitudeEstimator, samples: Sequence[Any]
             ) -> tuple[list[StateOutput], list[LoopEvent], list[str | None]]:
    """Feed every sample, then finish; (states, loops, each feed's rejection reason)."""
    states: list[StateOutput] = []
    loops: list[LoopEvent] = []
    verdicts: list[str | None] = []
    for sample in samples:
        out = estimator.feed(sample)
        verdicts.append(out.reason)
        states.extend(out.states)
        loops.extend(out.loops)
    out = estimator.finish()
    return states + out.states, loops + out.loops, verdicts


def run_scenario(scenario: Scenario, duration: float, rate: float, **params: Any
                 ) -> tuple[list, list[StateOutput], list[LoopEvent], AttitudeEstimator]:
    """Sample a scenario and run the estimator over it; returns (samples, states, loops, est)."""
    settings = scenario.estimator_parameters()
    settings.update(params)
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(settings))
    samples = scenario.sample(duration, rate)
    states, loops = estimator.run(samples)
    return samples, states, loops, estimator
