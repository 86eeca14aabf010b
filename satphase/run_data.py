"""One run of the estimator as arrays, for the report: read from a bag's outputs, or replayed.

A bag that holds the estimator's outputs (``/satphase/attitude``, ``/satphase/body_momentum``
and ``/satphase/loop_phase``: a replay's output, a live recording) is read as it is. A bag
of telemetry only (or any bag when parameters are given, or ``replay=True``) is first
replayed by :func:`satphase.replay.replay_bag` into a temporary bag that is deleted
afterwards: the report then shows the very outputs ``satphase replay`` would write.

Imports satphase.core, satphase.io and satphase.replay only (no rclpy, no matplotlib).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from satphase.core.parameters import UNCERTAINTY_NAMES, predictor_spec
from satphase.core.progress import PROGRESS_EVERY, ProgressCallback, batched_progress
from satphase.core.report import (LEVEL_WARN, WARN_ATTITUDE_RESIDUAL, WARN_CLOSURE_GAP,
                                  WARN_DAMAGE, WARN_FORMULA_RESIDUAL, WARN_PHASE_RESIDUAL,
                                  WARNING_KINDS, loop_warning_kinds, warn_thresholds,
                                  warning_counts)
from satphase.core.types import LoopEvent
from satphase.errors import DecodeError, MissingTopicsError
from satphase.io.limits import DEFAULT_LIMITS, ReadLimits
from satphase.io.messages import (TOPIC_ATTITUDE, TOPIC_ATTITUDE_RESIDUAL, TOPIC_BODY_MOMENTUM,
                                  TOPIC_IMU, TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                  TOPIC_LOOP_CHECK, TOPIC_LOOP_PHASE, TOPIC_TRUTH_ATTITUDE,
                                  TOPIC_TYPES, decode_imu, decode_inertia_stamped,
                                  decode_loop_check, decode_loop_phase, decode_quaternion_stamped,
                                  decode_vector3_stamped)
from satphase.io.metadata import bag_parameters
from satphase.io.reader import open_bag
from satphase.io.yaml_text import YamlTextError, load_yaml
from satphase.replay import replay_bag

__all__ = ['OUTPUT_TOPICS_NEEDED', 'RunData', 'load_run']

#: The outputs a bag must hold to be reported without a replay.
OUTPUT_TOPICS_NEEDED = (TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_LOOP_PHASE)
#: Metadata record a replay writes (see :func:`satphase.replay.replay_bag`).
_REPLAY_METADATA = 'satphase.replay'
#: Metadata record ``satphase simulate`` writes (the measured-attitude settings among them).
_SCENARIO_METADATA = 'satphase.scenario'
_READ_TOPICS = (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM, TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                TOPIC_LOOP_PHASE, TOPIC_TRUTH_ATTITUDE, TOPIC_LOOP_CHECK,
                TOPIC_ATTITUDE_RESIDUAL, TOPIC_IMU)


def _empty(columns: int) -> NDArray[np.float64]:
    return np.zeros((0, columns))


@dataclass
class RunData:
    """The telemetry and outputs of one run, as arrays (stamps in integer ns).

    Attributes
    ----------
    bag : str
        The bag given.
    replayed : bool
        True when the outputs come from a replay made for the report (else read from it).
    kernel, integrator : str
        The kernel that ran (``'not recorded'`` for a live recording) and the integrator
        parameter in effect.
    parameters : dict
        The estimator parameters used (stored in the bag or given to the replay).
    rejections : dict or None
        Reason code -> count; None when the bag does not record them (a live recording).
    inertia_stamps, inertia6 : arrays (N,), (N, 6)
        The inertia telemetry (kg m^2), log order.
    momentum_stamps, internal_momentum : arrays (M,), (M, 3)
        The internal-momentum telemetry L_o (kg m^2/s).
    state_stamps, attitude, body_momentum : arrays (K,), (K, 4), (K, 3)
        The estimator's states: R as (x, y, z, w), Pi in the body frame.
    loops : list of LoopEvent
    truth_stamps, truth_attitude : arrays, or empty when the bag has no truth
    rejected_stamps : array
        Telemetry stamps that made no state (rejected samples and unpaired halves).
    undecodable : int
        Messages of the read topics that did not decode (skipped; the replay counts them
        as ``malformed``).
    damage : str or None
        The bag's damage report.
    residual_stamps, residual_angles : arrays (R,)
        The attitude residuals (``/satphase/attitude_residual``): stamp and angle, rad.
    imu_stamps, attitude_covariance : arrays (C,), (C, 9)
        ``/satphase/imu``'s stamps and Cov(d) (row-major, body frame, rad^2); empty without a
        noise stated.
    checks : int
        Loops with a measured-attitude check (``theta_measured`` set).
    warnings : dict
        The WARNs by kind (:data:`satphase.core.report.WARNING_KINDS`, all present): as the
        replay counted them, or, for a live recording, recounted from the bag (loop fields
        and the stored thresholds, the loop checks' recorded levels, residual angles).
    thresholds : dict
        ``closure_gap_warn``, ``phase_residual_warn``, ``attitude_residual_warn`` (rad).
    measurement_noise : float or None
        The measured attitude's noise (rad per axis) as simulated, None if not recorded.
    """

    bag: str
    replayed: bool
    kernel: str
    integrator: str
    parameters: dict[str, Any]
    rejections: dict[str, int] | None
    inertia_stamps: NDArray[np.int64]
    inertia6: NDArray[np.float64]
    momentum_stamps: NDArray[np.int64]
    internal_momentum: NDArray[np.float64]
    state_stamps: NDArray[np.int64]
    attitude: NDArray[np.float64]
    body_momentum: NDArray[np.float64]
    loops: list[LoopEvent]
    truth_stamps: NDArray[np.int64]
    truth_attitude: NDArray[np.float64]
    rejected_stamps: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64))
    undecodable: int = 0
    damage: str | None = None
    residual_stamps: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64))
    residual_angles: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    imu_stamps: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    attitude_covariance: NDArray[np.float64] = field(default_factory=lambda: _empty(9))
    warnings: dict[str, int] = field(default_factory=lambda: warning_counts({}))
    thresholds: dict[str, float] = field(default_factory=lambda: warn_thresholds({}))
    measurement_noise: float | None = None

    @property
    def significance(self) -> bool:
        """Whether the residuals were tested for significance (a noise stated: the tracker's
        ``measured_attitude_noise`` or one of the estimator's noise levels)."""
        return any(float(self.parameters.get(name, 0.0) or 0.0) > 0.0
                   for name in ('measured_attitude_noise', *UNCERTAINTY_NAMES))

    @property
    def warn_sigmas(self) -> float:
        """``residual_warn_sigmas`` of the run."""
        return float(self.parameters.get('residual_warn_sigmas',
                                         predictor_spec('residual_warn_sigmas').default))

    @property
    def checks(self) -> int:
        """Loops with a measured-attitude check."""
        return sum(1 for loop in self.loops if loop.theta_measured is not None)

    @property
    def warned(self) -> int:
        """Total WARNs."""
        return sum(self.warnings.values())

    def loop_warnings(self, loop: LoopEvent) -> tuple[str, ...]:
        """The WARN kinds of one loop (:func:`satphase.core.report.loop_warning_kinds`)."""
        return loop_warning_kinds(loop, self.thresholds)

    @property
    def samples(self) -> int:
        """Samples accepted (the states output)."""
        return int(self.state_stamps.size)

    @property
    def span_ns(self) -> tuple[int, int] | None:
        """First and last telemetry stamp, None without telemetry."""
        stamps = [a for a in (self.inertia_stamps, self.momentum_stamps) if a.size]
        if not stamps:
            return None
        return (int(min(a.min() for a in stamps)), int(max(a.max() for a in stamps)))

    @property
    def has_truth(self) -> bool:
        """Whether the bag holds ``/satphase/truth/attitude``."""
        return bool(self.truth_stamps.size)


_DECODERS: dict[str, Callable[[bytes], tuple[Any, ...]]] = {
    TOPIC_INERTIA: decode_inertia_stamped, TOPIC_INTERNAL_MOMENTUM: decode_vector3_stamped,
    TOPIC_BODY_MOMENTUM: decode_vector3_stamped, TOPIC_ATTITUDE: decode_quaternion_stamped,
    TOPIC_TRUTH_ATTITUDE: decode_quaternion_stamped,
    TOPIC_ATTITUDE_RESIDUAL: decode_vector3_stamped,
    # (stamp, ..., Cov(d)): the orientation covariance last, as _decode_all takes it
    TOPIC_IMU: lambda data: _imu_covariance(decode_imu(data)),
}


def _imu_covariance(message: Any) -> tuple[int, tuple[float, ...]]:
    return message.stamp_ns, tuple(message.orientation_covariance)


def _decode_all(topic: str, payloads: list[bytes]) -> tuple[list[Any], int]:
    """(stamp, values) per payload of ``topic`` (loops for the loop topic), and how many did
    not decode. One topic at a time: the decoder is looked up once, not per message."""
    bad = 0
    out: list[Any] = []
    if topic in (TOPIC_LOOP_PHASE, TOPIC_LOOP_CHECK):
        decode_status = decode_loop_phase if topic == TOPIC_LOOP_PHASE else decode_loop_check
        for data in payloads:
            try:
                out.extend(decode_status(data))
            except DecodeError:
                bad += 1
        return out, bad
    decode = _DECODERS[topic]
    append = out.append
    for data in payloads:
        try:
            decoded = decode(data)
        except DecodeError:
            bad += 1
            continue
        append((decoded[0], decoded[-1]))   # (stamp, the vector, quaternion or inertia)
    return out, bad


def _read_bag(path: Path, progress: ProgressCallback | None, stage: str,
              limits: ReadLimits = DEFAULT_LIMITS) -> tuple[dict[str, list[Any]], int, Any]:
    """Decoded messages per topic, messages that did not decode, the reader."""
    reader = open_bag(path, limits=limits)
    channels = reader.channels
    topics = [t for t in _READ_TOPICS
              if t in channels and channels[t].type_name == TOPIC_TYPES[t]]
    counts = reader.message_counts
    total = sum(counts.get(t, 0) for t in topics) if counts else None
    payloads: dict[str, list[bytes]] = {t: [] for t in _READ_TOPICS}
    decoded: dict[str, list[Any]] = {t: [] for t in _READ_TOPICS}
    bad = 0

    def decode_pending() -> None:
        nonlocal bad
        for topic, items in payloads.items():
            values, failed = _decode_all(topic, items)
            decoded[topic].extend(values)
            bad += failed
            items.clear()

    pending = 0
    for info, _log, _pub, _seq, data in batched_progress(reader.raw_messages(topics), progress,
                                                         stage, total=total):
        payloads[info.topic].append(data)
        pending += 1
        if pending == PROGRESS_EVERY:     # the raw bytes of one batch at a time, not the bag's
            decode_pending()
            pending = 0
    decode_pending()
    return decoded, bad, reader


def _columns(rows: list[tuple[int, tuple[float, ...]]], width: int
             ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    if not rows:
        return np.zeros(0, dtype=np.int64), _empty(width)
    stamps = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
    values = np.array([r[1] for r in rows], dtype=float).reshape(len(rows), width)
    return stamps, values


def _recorded_counts(metadata: Mapping[str, Mapping[str, str]], key: str,
                     kinds: Collection[str] | None = None) -> dict[str, int] | None:
    """Counts by kind (``key``: 'rejections' or 'warnings', ``kinds``: the allowed kinds, or
    any) as a replay recorded them, None if not recorded (or unreadable)."""
    text = metadata.get(_REPLAY_METADATA, {}).get(key)
    if text is None:
        return None
    try:
        value = json.loads(text)
    except ValueError:
        return None
    if not (isinstance(value, dict)
            and all(isinstance(k, str) and (kinds is None or k in kinds) and type(v) is int
                    for k, v in value.items())):
        return None
    return value


def _simulated_noise(metadata: Mapping[str, Mapping[str, str]], limits: ReadLimits
                     ) -> float | None:
    """``measured_attitude_noise`` (rad) as ``satphase simulate`` recorded it, else None."""
    text = metadata.get(_SCENARIO_METADATA, {}).get('yaml')
    if text is None:
        return None
    try:
        value = load_yaml(text, 'scenario settings', max_bytes=limits.max_yaml_size,
                          max_aliases=limits.max_yaml_aliases)
    except YamlTextError:
        return None
    noise = value.get('measured_attitude_noise') if isinstance(value, dict) else None
    if isinstance(noise, bool) or not isinstance(noise, (int, float)):
        return None
    return float(noise)


def _with_checks(loops: list[LoopEvent], checks: list[dict[str, Any]]) -> list[LoopEvent]:
    """``loops`` with the measured phase of their ``/satphase/loop_check`` filled in
    (matched by index, start and end, as :func:`satphase.replay.merge_loop_checks`)."""
    by_key = {(c['index'], c['start_ns'], c['end_ns']): c for c in checks}
    out = []
    for loop in loops:
        check = by_key.get((loop.index, loop.start_ns, loop.end_ns))
        out.append(loop if check is None else replace(
            loop, theta_measured=check.get('theta_measured'),
            phase_residual=check.get('phase_residual'),
            phase_noise_gain=check.get('phase_noise_gain'),
            turn_sigma=check.get('turn_sigma', loop.turn_sigma),
            phase_residual_sigma=check.get('phase_residual_sigma')))
    return out


def _recount_warnings(loops: list[LoopEvent], checks: list[dict[str, Any]],
                      angles: NDArray[np.float64], thresholds: Mapping[str, float],
                      damage: str | None) -> dict[str, int]:
    """The WARNs of a bag no replay made (a live recording), counted from what it holds:
    the loops' fields with the stored thresholds, the loop checks' levels as recorded,
    the residual angles."""
    counts = {WARN_CLOSURE_GAP: 0, WARN_FORMULA_RESIDUAL: 0}
    for loop in loops:
        for kind in loop_warning_kinds(loop, {**thresholds, 'phase_residual_warn': math.inf}):
            counts[kind] += 1
    counts[WARN_PHASE_RESIDUAL] = sum(1 for check in checks if check['level'] == LEVEL_WARN)
    counts[WARN_ATTITUDE_RESIDUAL] = int(np.count_nonzero(
        angles > thresholds['attitude_residual_warn']))
    counts[WARN_DAMAGE] = 1 if damage else 0
    return counts


def load_run(in_path: str | os.PathLike[str], parameters: Mapping[str, Any] | None = None, *,
             replay: bool = False, use_bag_parameters: bool = True,
             progress: ProgressCallback | None = None,
             limits: ReadLimits = DEFAULT_LIMITS) -> RunData:
    """The run of ``in_path``: its recorded outputs, or (no outputs, ``parameters`` given,
    or ``replay``) a replay of its telemetry made now, in a temporary bag.

    ``progress``: stages ``'replay'`` (when replaying) and ``'read'``. ``limits``: the
    resource limits of reading ``in_path``. Raises
    :class:`MissingTopicsError` for a bag with neither outputs nor telemetry, and what
    :func:`satphase.replay.replay_bag` raises.
    """
    src = Path(in_path)
    with open_bag(src, limits=limits) as probe:
        channels = probe.channels
        has_outputs = all(t in channels for t in OUTPUT_TOPICS_NEEDED)
    if has_outputs and not replay and not parameters:
        decoded, bad, reader = _read_bag(src, progress, 'read', limits)
        with reader:
            replay_info = reader.metadata.get(_REPLAY_METADATA, {})
            used = bag_parameters(reader, limits=limits) or {}
            rejections = _recorded_counts(reader.metadata, 'rejections')
            recorded_warnings = _recorded_counts(reader.metadata, 'warnings', WARNING_KINDS)
            kernel = replay_info.get('kernel') or 'not recorded'
            damage = reader.damage
            noise = _simulated_noise(reader.metadata, limits)
        replayed = False
    else:
        if not has_outputs and TOPIC_INERTIA not in channels:
            raise MissingTopicsError(
                f'{src} has neither the estimator outputs ({", ".join(OUTPUT_TOPICS_NEEDED)}) '
                f'nor {TOPIC_INERTIA} telemetry to replay: nothing to report')
        with tempfile.TemporaryDirectory(prefix='satphase-report-') as tmp:
            out = Path(tmp) / 'replay.mcap'
            result = replay_bag(src, out, parameters, use_bag_parameters=use_bag_parameters,
                                compression='none', progress=progress, limits=limits)
            decoded, bad, reader = _read_bag(out, progress, 'read')
            noise = _simulated_noise(reader.metadata, limits)
            reader.close()
        used, rejections, kernel = result.parameters, dict(result.rejections), result.kernel
        damage = result.damage
        recorded_warnings = dict(result.warnings)
        replayed = True
    inertia_stamps, inertia6 = _columns(decoded[TOPIC_INERTIA], 6)
    momentum_stamps, internal = _columns(decoded[TOPIC_INTERNAL_MOMENTUM], 3)
    state_stamps, attitude = _columns(decoded[TOPIC_ATTITUDE], 4)
    pi_stamps, body_momentum = _columns(decoded[TOPIC_BODY_MOMENTUM], 3)
    if not np.array_equal(pi_stamps, state_stamps):
        # Pair each attitude with the momentum of its stamp (a recording may lose one).
        common, a_idx, p_idx = np.intersect1d(state_stamps, pi_stamps, return_indices=True)
        state_stamps, attitude, body_momentum = common, attitude[a_idx], body_momentum[p_idx]
    truth_stamps, truth = _columns(decoded[TOPIC_TRUTH_ATTITUDE], 4)
    telemetry = np.union1d(inertia_stamps, momentum_stamps)
    rejected = np.setdiff1d(telemetry, state_stamps)
    checks = decoded[TOPIC_LOOP_CHECK]
    loops = _with_checks(sorted(decoded[TOPIC_LOOP_PHASE],
                                key=lambda loop: (loop.end_ns, loop.index)), checks)
    residual_stamps, vectors = _columns(decoded[TOPIC_ATTITUDE_RESIDUAL], 3)
    imu_stamps, covariance = _columns(decoded[TOPIC_IMU], 9)
    angles = np.linalg.norm(vectors, axis=1)
    thresholds = warn_thresholds(used)
    warnings = recorded_warnings if recorded_warnings is not None else _recount_warnings(
        loops, checks, angles, thresholds, damage)
    return RunData(
        bag=str(src), replayed=replayed, kernel=kernel,
        integrator=str(used.get('integrator', predictor_spec('integrator').default)),
        parameters=dict(used),
        rejections=rejections, inertia_stamps=inertia_stamps, inertia6=inertia6,
        momentum_stamps=momentum_stamps, internal_momentum=internal,
        state_stamps=state_stamps, attitude=attitude, body_momentum=body_momentum,
        loops=loops, truth_stamps=truth_stamps, truth_attitude=truth,
        rejected_stamps=rejected, undecodable=bad, damage=damage,
        residual_stamps=residual_stamps, residual_angles=angles,
        imu_stamps=imu_stamps, attitude_covariance=covariance,
        warnings=warning_counts(warnings), thresholds=thresholds, measurement_noise=noise)
