"""The measured-attitude check: attitude residuals and the measured phase of each loop.

Input: measured attitudes (a star tracker, say: unit quaternions (x, y, z, w), body reference
frame -> inertial, with their own stamps, at any rate). For each accepted measurement:

* **attitude residual**: the rotation vector (body frame) of ``R_pred^T R_meas``. ``R_pred``
  is the prediction at the measurement's own stamp from the integrator's dense output: the
  committed RKMK substep [t_a, t_b] that contains the stamp is re-stepped from its start over
  ``tau = t_meas - t_a`` with the same interpolated telemetry (:func:`predict_in_step`), so the
  prediction has the integrator's accuracy at any stamp, not the nearest sample's.
* **measured phase** of every loop whose two ends lie between evaluated measurements: at each
  end t the residual is interpolated linearly between the two measurements around it,
  ``r(t) = (1 - a) r_k + a r_{k+1}``, and the measured attitude there is
  ``R_meas(t) = R_pred(t) exp(r(t))`` (the prediction carries the motion between two
  measurements, the measurements its error: at 4 Hz a slerp between raw measurements would be
  off by ~1e-3 rad, a hundred times a star tracker's noise). ``theta_measured`` is the same
  monodromy angle as ``theta_integrated``: the angle about ``L/|L|`` of
  ``R_meas(t2) G^-1 R_meas(t1)^T`` with the same closing rotation G (the minimal body rotation
  taking the predicted Pi(t2) to Pi(t1)); ``phase_residual = theta_measured - theta_m``.

Noise level (README, "Measured attitude"): with ``R_meas = R exp(n)``, n isotropic with
standard deviation sigma per axis and independent between measurements, to first order
``phase_residual = p . (r(t2) - r(t1))`` (p = Pi/|L|, a unit vector), so its standard
deviation is ``sigma * sqrt((1-a1)^2 + a1^2 + (1-a2)^2 + a2^2)``: the square root is
``phase_noise_gain`` (between 1 and sqrt(2)). A constant body-frame bias b
(``R_meas = R exp(b) exp(n)``) cancels to first order in the gap: it shows in the attitude
residuals, not in the phase.

Significance (issue 22, docs/measured_attitude.md "A test of significance"): with a noise
stated (``measurement_noise`` s_m, the star tracker's, and/or the prediction's covariance
fed by :meth:`MeasuredAttitudeCheck.add_covariances`), each residual gets its combined
1-sigma: the attitude residual r = d + n has covariance C = Cov(d)(t) + s_m^2 I, Cov(d)(t)
interpolated linearly between the two states around the stamp in the inertial frame
(``R C R^T``: the body frame turns between them), and its ``sigma`` is the radius of
``x^T C^-1 x = 1`` along r (so ``angle / sigma`` is its Mahalanobis distance); a loop's
``phase_residual_sigma = sqrt(turn_sigma^2 + (phase_noise_gain s_m)^2)``: to first order
``phase_residual = p1 . (d2 - d1) + p1 . (m2 - m1)``, d the prediction's error at the
loop's two ends (``turn_sigma``, from the propagator: theta_m_sigma without its ends' time
shifts, which theta_measured shares since it is taken at the prediction's own ends) and m
the measurement noise interpolated there (independent of the telemetry's). A residual warns
above its absolute threshold *and* above ``warn_sigmas`` times its sigma.

Determinism (the node and the replay give the same bytes): every result depends only on the
measurement's stamp and value and on the prediction, never on when the measurement arrived
relative to the telemetry. A measurement ahead of the prediction waits (at most
:data:`MAX_PENDING` of them) until the prediction covers its stamp; the committed substeps of
the last ``history`` seconds of prediction are kept, so a late measurement is evaluated
against the very substep an early one would have been. Only measurements older than that
history (or before the run's first sample, or still ahead at the end of the stream) are
rejected as ``not_covered``; measurements arrive in stamp order (else ``out_of_order``), so
they are evaluated in stamp order. A reset of the estimator (:meth:`MeasuredAttitudeCheck.reset`)
starts the check afresh: measurements still waiting are ``not_covered``, loops still waiting
for a measurement unchecked, and the next measurement may have any stamp.

numpy/scipy only (no ROS, no I/O).
"""

from __future__ import annotations

import math
from array import array
from bisect import bisect_left, bisect_right
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Final

import numpy as np

from satphase.core import rules
from satphase.core.constants import NS
from satphase.core.dense import DenseLog
from satphase.core.report import residual_warns
from satphase.core.rotation import (quat_angle_about, quat_between, quat_conjugate,
                                    quat_from_rotvec, quat_multiply, quat_normalize,
                                    quat_to_matrix, quat_to_rotvec, wrap_angle)
from satphase.core.types import (REASON_FRAME_MISMATCH, REASON_NON_FINITE, REASON_NOT_COVERED,
                                 REASON_NOT_UNIT, REASON_OUT_OF_ORDER, AttitudeResidual, DenseStep,
                                 LoopEvent, Quaternion, Vector3)

__all__ = ['MAX_PENDING', 'UNIT_NORM_TOLERANCE', 'MeasuredAttitudeCheck', 'MeasuredOutput',
           'PredictionHistory', 'predict_in_step']

#: A measured quaternion's norm may differ from 1 by this much (then it is normalised).
UNIT_NORM_TOLERANCE: Final = 1e-6
#: Most measurements waiting for the prediction to reach their stamp.
MAX_PENDING: Final = 10_000
#: Most closed loops waiting for a measurement after their end.
MAX_WAITING_LOOPS: Final = 1_000
# Compact the history lists once this many entries have been dropped from their front.
_COMPACT: Final = 4096
_BEHIND, _COVERED, _AHEAD = -1, 0, 1
#: The prediction covariances kept before the first trim (MeasuredAttitudeCheck.add_covariances).
_COV_TRIM_MIN: Final = 64


def predict_in_step(step: DenseStep, stamp_ns: int) -> tuple[Quaternion, Vector3]:
    """(R, Pi) at ``stamp_ns`` inside the committed substep ``step``: the RKMK step re-taken
    from the substep's start over ``tau = t - t_start``, with the stage fields interpolated
    over the same stencil (the estimator's ``trial(tau)`` when it locates a loop's return)."""
    t_start, _t_end, attitude, momentum, context = step
    (origin_ns, t_left, span, nodes, values, step_function, stage_nodes, spatial, norm,
     stage_rows) = context
    tau = (stamp_ns - origin_ns) * NS - t_start
    if tau <= 0.0:
        return attitude, momentum
    s_a = (t_start - t_left) / span
    s_b = s_a + tau / span
    n = len(stage_nodes)
    flat = [0.0] * (9 * n)
    stage_rows(nodes, len(nodes), values, s_a, s_b, stage_nodes, n, flat)
    rows = [flat[9 * i:9 * i + 9] for i in range(n)]
    px, py, pz = momentum
    size = math.sqrt(px * px + py * py + pz * pz)
    # The gauge only enters the solid-angle quadrature (unused here): n = Pi/|Pi| keeps its
    # 1 + n . p far from 0.
    nx, ny, nz = (px / size, py / size, pz / size) if size > 0.0 else (0.0, 0.0, 1.0)
    ux, uy, uz, _dynamic, _solid, _error = step_function(tau, px, py, pz, rows, norm or 1.0,
                                                         nx, ny, nz)
    x, y, z, w, bx, by, bz = rules.advance(attitude, (ux, uy, uz), spatial)
    return (x, y, z, w), (bx, by, bz)


class PredictionHistory:
    """The committed substeps of the last ``seconds`` s of one run's prediction, in order.

    ``origin_ns``: the run's first sample stamp (None before any substep). Adding a substep of
    another run (a reset) starts afresh. The substeps are kept as the parts they came in (a
    :class:`~satphase.core.dense.DenseLog` builds a substep only when it is located).
    """

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.origin_ns: int | None = None
        self.clear()

    def clear(self) -> None:
        """Forget every substep (and the run)."""
        self.origin_ns = None
        # Parts wholly before the head are released one by one as the head passes them (the
        # slot set to None), and the index arrays compacted now and then by a memmove: no
        # burst of deallocations, and nothing per substep for the cyclic collector to
        # traverse (array.array holds plain values).
        self._parts: list[Sequence[DenseStep] | None] = []
        self._starts = array('q')     # each part's first substep's index in _ends
        self._ends = array('d')
        self._head = 0                # the first kept substep
        self._part_head = 0           # the first kept part

    def add(self, steps: Sequence[DenseStep]) -> DenseStep | None:
        """Append committed substeps; returns the first substep of a new run, if one began."""
        if isinstance(steps, DenseLog):
            origins = steps.origins()
            ends = steps.ends()
        else:
            origins = [step[4][0] for step in steps]
            ends = [step[1] for step in steps]
        first = None
        start = 0
        n = len(origins)
        while start < n:
            origin_ns = origins[start]
            stop = start + 1
            while stop < n and origins[stop] == origin_ns:
                stop += 1
            if origin_ns != self.origin_ns:
                self.clear()
                self.origin_ns = origin_ns
                first = steps[start]
            self._starts.append(len(self._ends))
            whole = isinstance(steps, DenseLog) and not start and stop == n
            self._parts.append(steps if whole else steps[start:stop])
            self._ends.extend(ends[start:stop])
            start = stop
        ends_kept = self._ends
        if ends_kept:
            cutoff = ends_kept[-1] - self.seconds
            head = self._head
            last = len(ends_kept) - 1
            while head < last and ends_kept[head] < cutoff:
                head += 1
            self._head = head
            self._release(head)
        return first

    def _release(self, head: int) -> None:
        """Release the parts wholly before substep ``head``; compact the arrays once half of
        them is released."""
        parts, starts = self._parts, self._starts
        k = self._part_head
        last = len(parts) - 1
        while k < last and starts[k + 1] <= head:
            parts[k] = None
            k += 1
        self._part_head = k
        if k >= _COMPACT and k * 2 > len(parts):
            drop = starts[k]
            del parts[:k]
            del starts[:k]
            del self._ends[:drop]
            shifted = np.frombuffer(starts, dtype=np.int64)
            np.subtract(shifted, drop, out=shifted)
            del shifted     # the array may be resized again only without a view on it
            self._head -= drop
            self._part_head = 0

    def _step(self, i: int) -> DenseStep:
        """The kept substep ``i`` (an index of _ends)."""
        k = bisect_right(self._starts, i, self._part_head) - 1
        part = self._parts[k]
        assert part is not None     # i is at or after the head: its part is kept
        return part[i - self._starts[k]]

    def locate(self, stamp_ns: int) -> tuple[int, DenseStep | None]:
        """(-1, None): older than the history (or before the run); (1, None): not yet
        predicted; (0, substep containing the stamp)."""
        origin_ns = self.origin_ns
        ends = self._ends
        if origin_ns is None or self._head >= len(ends):
            return _AHEAD, None
        t = (stamp_ns - origin_ns) * NS
        if t > ends[-1]:
            return _AHEAD, None
        step = self._step(bisect_left(ends, t, self._head))
        if t < step[0]:
            return _BEHIND, None
        return _COVERED, step

    def predict(self, stamp_ns: int) -> tuple[int, tuple[Quaternion, Vector3] | None]:
        """(:meth:`locate`'s code, (R, Pi) at ``stamp_ns`` where covered)."""
        code, step = self.locate(stamp_ns)
        return code, None if step is None else predict_in_step(step, stamp_ns)


@dataclass
class _Boundary:
    """A loop end: the prediction there, then the residual interpolated there."""

    stamp_ns: int
    attitude: Quaternion
    momentum: Vector3
    spatial: Vector3
    residual: Vector3 | None = None
    gain2: float = 0.0          # sum of the squared interpolation weights
    failed: bool = False        # no measurement before it is left: never completes


@dataclass
class MeasuredOutput:
    """What one call of :class:`MeasuredAttitudeCheck` produced.

    ``residuals`` in stamp order; ``checks``: loops with their measured phase filled in;
    ``rejected``: (reason, stamp_ns or None, detail) of the measurements rejected.
    """

    residuals: list[AttitudeResidual] = field(default_factory=list)
    checks: list[LoopEvent] = field(default_factory=list)
    rejected: list[tuple[str, int | None, str]] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.residuals or self.checks or self.rejected)


class MeasuredAttitudeCheck:
    """Attitude residuals and per-loop measured phases (see the module docstring).

    Feed the prediction with :meth:`add_prediction` (each accepted estimator result's
    substeps and loops, in order) and measurements with :meth:`add_measurement`;
    :meth:`finish` at the end of the stream.

    Attributes
    ----------
    history : PredictionHistory
        The kept substeps.
    attitude_residual_warn, phase_residual_warn : float
        Thresholds (rad) counted in ``residual_warnings`` / ``phase_warnings``.
    accepted : int
        Measurements accepted (finite, unit, in order); each is evaluated or rejected later.
    evaluated : int
        Attitude residuals computed.
    rejections : dict[str, int]
        Rejected measurements by reason code (non-zero only).
    residual_warnings : int
        Residuals whose angle exceeded ``attitude_residual_warn``.
    max_angle : float
        The largest residual angle so far (rad).
    last_residual : AttitudeResidual or None
        The newest residual.
    first_residual_warning_ns : int or None
        Stamp of the first residual above ``attitude_residual_warn``.
    loops_checked : int
        Loops given a measured phase.
    loops_unchecked : int
        Closed loops that could not be (an end not between two evaluated measurements, a
        reset, or the stream's end first).
    phase_warnings : int
        Checked loops with ``|phase_residual|`` above ``phase_residual_warn``.
    last_check : LoopEvent or None
        The newest checked loop.
    first_phase_warning_ns : int or None
        End stamp of the first checked loop above ``phase_residual_warn``.
    """

    def __init__(self, history: float, attitude_residual_warn: float,
                 phase_residual_warn: float, measurement_noise: float = 0.0,
                 warn_sigmas: float = 5.0) -> None:
        self.history = PredictionHistory(history)
        self.attitude_residual_warn = attitude_residual_warn
        self.phase_residual_warn = phase_residual_warn
        self.measurement_noise = measurement_noise
        self.warn_sigmas = warn_sigmas
        #: Whether the prediction has a covariance (the pipeline's noise levels): then
        #: :meth:`add_covariances` feeds Cov(d) at the states.
        self.prediction_covariance = False
        self.max_sigmas = 0.0           # the largest angle / sigma so far
        self.max_phase_sigmas = 0.0     # the largest |phase_residual| / phase_residual_sigma
        # Cov(d) (9 floats, body frame) at the states of the current run, by stamp.
        self._cov_origin: int | None = None
        self._covariances: dict[int, Sequence[float]] = {}
        self._cov_newest = 0            # the newest stamp in _covariances
        self._cov_trim_size = _COV_TRIM_MIN   # their count at which they are trimmed next
        self.accepted = 0
        self.evaluated = 0
        self.rejections: dict[str, int] = {}
        self.residual_warnings = 0
        self.max_angle = 0.0
        self.last_residual: AttitudeResidual | None = None
        self.first_residual_warning_ns: int | None = None
        self.loops_checked = 0
        self.loops_unchecked = 0
        self.phase_warnings = 0
        self.last_check: LoopEvent | None = None
        self.first_phase_warning_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self._pending: deque[tuple[int, Quaternion]] = deque()
        # Residuals of the run, in stamp order, kept for `history` s (loop ends between them).
        self._stamps: list[int] = []
        self._vectors: list[Vector3] = []
        self._boundaries: dict[int, _Boundary] = {}
        self._waiting: deque[LoopEvent] = deque()
        self._deferred: list[int] = []      # loop ends not yet predicted (round-off)

    @property
    def significance(self) -> bool:
        """Whether residuals get a sigma: a noise is stated (the measurement's or the
        prediction's)."""
        return self.measurement_noise > 0.0 or self.prediction_covariance

    def add_covariances(self, origin_ns: int, states: Sequence[tuple[int, Sequence[float]]]
                        ) -> None:
        """Cov(d) (9 floats, row-major, body frame, rad^2) at states (stamp ns) of the run
        starting at ``origin_ns``, before the substeps reaching them are added; a new run
        forgets the old one's. Kept for the history's span."""
        if origin_ns != self._cov_origin:
            self._covariances = {}
            self._cov_origin = origin_ns
            self._cov_newest, self._cov_trim_size = 0, _COV_TRIM_MIN
        kept = self._covariances
        for stamp_ns, flat in states:
            kept[stamp_ns] = flat
            if stamp_ns > self._cov_newest:
                self._cov_newest = stamp_ns
        if len(kept) > self._cov_trim_size:
            # Trimmed once their count has doubled, not at every call (a scan of all of
            # them: a minute of states at 1 kHz each sample otherwise).
            cutoff = self._cov_newest - int(2.0 * self.history.seconds * 1e9)
            for stamp_ns in [k for k in kept if k < cutoff]:
                del kept[stamp_ns]
            self._cov_trim_size = max(_COV_TRIM_MIN, 2 * len(kept))

    def residual_warns(self, residual: AttitudeResidual) -> bool:
        """Whether an attitude residual warns (above attitude_residual_warn and, with its
        sigma, warn_sigmas times it)."""
        return residual_warns(residual.angle, self.attitude_residual_warn, residual.sigma,
                              self.warn_sigmas)

    def loop_warns(self, loop: LoopEvent) -> bool:
        """Whether a checked loop warns (above phase_residual_warn and, with its sigma,
        warn_sigmas times it)."""
        return residual_warns(loop.phase_residual, self.phase_residual_warn,
                              loop.phase_residual_sigma, self.warn_sigmas)

    def _residual_sigma(self, step: DenseStep, stamp_ns: int, predicted: Quaternion,
                        vector: Vector3) -> float | None:
        """The combined 1-sigma of the residual ``vector`` at ``stamp_ns`` (rad, along its
        direction; the module docstring); None without a noise stated or where Cov(d) is not
        known at the two states around the stamp."""
        if not self.significance:
            return None
        noise2 = self.measurement_noise ** 2
        c = np.eye(3) * noise2
        if self.prediction_covariance:
            origin_ns, t_left, span = step[4][0], step[4][1], step[4][2]
            if origin_ns != self._cov_origin:
                return None
            left_ns = origin_ns + int(round(t_left * 1e9))
            right_ns = origin_ns + int(round((t_left + span) * 1e9))
            left = self._covariances.get(left_ns)
            right = self._covariances.get(right_ns)
            if left is None or right is None:
                return None
            a = min(1.0, max(0.0, ((stamp_ns - origin_ns) * NS - t_left) / span))
            here = np.array(quat_to_matrix(predicted))
            inertial = np.zeros((3, 3))
            for weight, flat, end_ns in ((1.0 - a, left, left_ns), (a, right, right_ns)):
                if weight == 0.0:
                    continue
                _code, there = self.history.predict(end_ns)
                # (an end older than the kept prediction: taken in the stamp's own frame)
                turn = here if there is None else np.array(quat_to_matrix(there[0]))
                inertial += weight * (turn @ np.array(flat, dtype=np.float64).reshape(3, 3)
                                      @ turn.T)
            c = c + here.T @ inertial @ here
        angle = math.sqrt(vector[0] ** 2 + vector[1] ** 2 + vector[2] ** 2)
        if angle == 0.0:
            return math.sqrt(max(float(np.trace(c)) / 3.0, 0.0))
        u = np.array(vector) / angle
        values, vectors = np.linalg.eigh(0.5 * (c + c.T))
        top = float(values[-1])
        if top <= 0.0:
            return 0.0
        along = vectors.T @ u
        inverse = 0.0
        for value, component in zip(values.tolist(), along.tolist()):
            if value <= 1e-15 * top:
                if abs(component) > 1e-12:
                    return 0.0      # along a direction the model says cannot err
                continue
            inverse += component * component / value
        return 1.0 / math.sqrt(inverse)

    @property
    def pending_count(self) -> int:
        """Measurements waiting for the prediction."""
        return len(self._pending)

    # ------------------------------------------------------------------ measurements
    def add_measurement(self, stamp_ns: int, quaternion: Sequence[float], frame_id: str,
                        inertial_frame_id: str) -> MeasuredOutput:
        """A measured attitude (x, y, z, w), body reference frame -> ``frame_id``."""
        out = MeasuredOutput()
        problem = _inspect(quaternion, frame_id, inertial_frame_id)
        if problem is None and self._last_stamp_ns is not None \
                and stamp_ns <= self._last_stamp_ns:
            problem = (REASON_OUT_OF_ORDER, f'stamp {stamp_ns} ns is not after the last '
                       f'accepted measurement ({self._last_stamp_ns} ns)')
        if problem is not None:
            self._reject(out, problem[0], stamp_ns, problem[1])
            return out
        self._last_stamp_ns = stamp_ns
        self.accepted += 1
        x, y, z, w = [float(c) for c in quaternion]
        measured = quat_normalize((x, y, z, w))
        if len(self._pending) >= MAX_PENDING:
            self._reject(out, REASON_NOT_COVERED, stamp_ns,
                         f'{MAX_PENDING} measurements already wait for the prediction')
            return out
        self._pending.append((stamp_ns, measured))
        self._drain(out)
        self._complete(out)
        return out

    def reject(self, reason: str, stamp_ns: int | None, detail: str) -> MeasuredOutput:
        """Count a measurement rejected before it got here (e.g. ``malformed``)."""
        out = MeasuredOutput()
        self._reject(out, reason, stamp_ns, detail)
        return out

    def _reject(self, out: MeasuredOutput, reason: str, stamp_ns: int | None,
                detail: str) -> None:
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        out.rejected.append((reason, stamp_ns, detail))

    def _drain(self, out: MeasuredOutput) -> None:
        """Evaluate the waiting measurements the prediction now covers, in stamp order."""
        pending = self._pending
        history = self.history
        while pending:
            stamp_ns, measured = pending[0]
            code, step = history.locate(stamp_ns)
            if code == _AHEAD:
                return
            pending.popleft()
            if step is None:
                self._reject(out, REASON_NOT_COVERED, stamp_ns,
                             'older than the kept prediction (measured_attitude_history) '
                             'or before the first sample')
                continue
            predicted, _momentum = predict_in_step(step, stamp_ns)
            vector = quat_to_rotvec(quat_multiply(quat_conjugate(predicted), measured))
            angle = math.sqrt(vector[0] ** 2 + vector[1] ** 2 + vector[2] ** 2)
            sigma = self._residual_sigma(step, stamp_ns, predicted, vector)
            residual = AttitudeResidual(stamp_ns, vector, angle, sigma)
            self.evaluated += 1
            self.last_residual = residual
            self.max_angle = max(self.max_angle, angle)
            if sigma:       # (a sigma of 0: no finite count of sigmas)
                self.max_sigmas = max(self.max_sigmas, angle / sigma)
            if self.residual_warns(residual):
                self.residual_warnings += 1
                if self.first_residual_warning_ns is None:
                    self.first_residual_warning_ns = stamp_ns
            out.residuals.append(residual)
            self._stamps.append(stamp_ns)
            self._vectors.append(vector)
        self._trim_residuals()

    def _trim_residuals(self) -> None:
        stamps = self._stamps
        if not stamps:
            return
        cutoff = stamps[-1] - int(self.history.seconds * 1e9)
        drop = bisect_left(stamps, cutoff)
        if drop >= 64 or (drop and drop * 2 > len(stamps)):
            del stamps[:drop]
            del self._vectors[:drop]

    # ------------------------------------------------------------------ prediction
    def add_prediction(self, substeps: Sequence[DenseStep], loops: Sequence[LoopEvent]
                       ) -> MeasuredOutput:
        """The substeps and loops of one accepted estimator result."""
        out = MeasuredOutput()
        if substeps:
            first = self.history.add(substeps)
            if first is not None:
                self._new_run(first)
        for stamp_ns in self._deferred[:]:
            self._register(stamp_ns)
        for loop in loops:
            self._register(loop.end_ns)
            if loop.start_ns not in self._boundaries:
                self._register(loop.start_ns)
            self._waiting.append(loop)
            if len(self._waiting) > MAX_WAITING_LOOPS:
                self._waiting.popleft()
                self.loops_unchecked += 1
        if substeps:
            self._drain(out)
        self._complete(out)
        return out

    def add_prediction_block(self, substeps: DenseLog | Sequence[DenseStep],
                             loops: dict[int, list[LoopEvent]],
                             arrivals: Sequence[tuple[int, Callable[[], MeasuredOutput], int]]
                             = ()) -> list[tuple[int, MeasuredOutput]]:
        """A block's accepted results at once: ``substeps`` (a DenseLog: each substep's
        sample in ``samples()``), ``loops`` by sample. Exactly :meth:`add_prediction` of each
        sample's substeps and loops in sample order; returns (sample, output) of the samples
        whose output is not empty. The samples that cannot make any (no loop, no new run,
        short of the next waiting measurement or loop end) are only added to the history.

        ``arrivals``: measurements that came among the samples, (cut, check, tag) in order:
        ``check()`` (an :meth:`add_measurement` or :meth:`reject`, bound) runs after the
        samples before ``cut`` and before the others, as it would have between them; its
        output, if any, is returned as (tag, output)."""
        results: list[tuple[int, MeasuredOutput]] = []
        waiting = list(arrivals)
        waiting.reverse()

        def arrive(before: float) -> None:
            """The arrivals whose cut is at most ``before``."""
            while waiting and waiting[-1][0] <= before:
                _cut, check, tag = waiting.pop()
                came = check()
                if came:
                    results.append((tag, came))

        if isinstance(substeps, DenseLog) and len(substeps):
            steps = substeps
        else:
            for index in sorted(loops):
                arrive(index)
                out = self.add_prediction((), loops[index])
                if out:
                    results.append((index, out))
            arrive(math.inf)
            return results
        sample_of = steps.samples()
        if bool((sample_of[1:] >= sample_of[:-1]).all()):
            # In sample order (as the log is): each sample's first substep where it changes
            # (np.unique's, without its sort).
            starts = np.flatnonzero(np.concatenate(([True], sample_of[1:] != sample_of[:-1])))
            samples = sample_of[starts]
        else:
            samples, starts = np.unique(sample_of, return_index=True)
        stops = np.append(starts[1:], len(steps))
        last_ends = steps.steps[stops - 1, rules.D_END_TIME].tolist()
        origins = np.array(steps.origins(), dtype=np.int64)[starts]
        # Where the run's origin changes (the groups from there on are another run's).
        changes = (np.flatnonzero(origins[1:] != origins[:-1]) + 1).tolist()
        origin_of = origins.tolist()
        indices = samples.tolist()
        first_of, stop_of = starts.tolist(), stops.tolist()
        loop_indices = sorted(loops)
        history = self.history
        g, groups, li = 0, len(indices), 0
        while g < groups or li < len(loop_indices):
            next_loop = loop_indices[li] if li < len(loop_indices) else None
            if waiting:
                # The arrivals before the next sample or loop come first.
                arrive(min(indices[g] if g < groups else math.inf,
                           math.inf if next_loop is None else next_loop))
            quiet = g
            if history.origin_ns is not None:
                # Samples of this run before the next loop's (and the next arrival), short of
                # the next stamp to reach.
                # (bisections of lists: a block of a few samples between two measurements
                # is walked in a few microseconds)
                limit = groups if next_loop is None else bisect_left(indices, next_loop)
                if waiting:
                    limit = min(limit, bisect_left(indices, waiting[-1][0]))
                if g < limit:
                    # The first group of another run's origin, if one comes before the limit.
                    if origin_of[g] != history.origin_ns:
                        limit = g
                    else:
                        k = bisect_right(changes, g)
                        if k < len(changes):
                            limit = min(limit, changes[k])
                reach = self._next_stamp()
                if reach is not None and limit > g:
                    t = (reach - history.origin_ns) * NS
                    limit = bisect_left(last_ends, t, g, limit)
                quiet = max(g, limit)
            if quiet > g:
                history.add(steps[first_of[g]:stop_of[quiet - 1]])
                g = quiet
                if waiting:
                    continue    # (an arrival may come before the next sample)
            if g < groups and (next_loop is None or indices[g] <= next_loop):
                index = indices[g]
                events = loops.get(index, [])
                if index == next_loop:
                    li += 1
                out = self.add_prediction(steps[first_of[g]:stop_of[g]], events)
                g += 1
            elif next_loop is not None:
                index = next_loop
                li += 1
                out = self.add_prediction((), loops[index])
            else:
                break
            if out:
                results.append((index, out))
        arrive(math.inf)
        return results

    def _next_stamp(self) -> int | None:
        """The earliest stamp the prediction is waited for at (a measurement, a loop end)."""
        stamps = [self._pending[0][0]] if self._pending else []
        if self._deferred:
            stamps.append(min(self._deferred))
        return min(stamps) if stamps else None

    def _new_run(self, first: DenseStep) -> None:
        """A new run: forget the old run's residuals and loops; its first state is the first
        loop's start."""
        self.loops_unchecked += len(self._waiting)
        self._waiting.clear()
        self._boundaries.clear()
        self._deferred.clear()
        self._stamps.clear()
        self._vectors.clear()
        origin_ns = first[4][0]
        if first[0] == 0.0:
            self._boundaries[origin_ns] = _Boundary(origin_ns, first[2], first[3], first[4][7])

    def _register(self, stamp_ns: int) -> None:
        """Note the prediction at a loop end (``stamp_ns``)."""
        if stamp_ns in self._boundaries:
            return
        code, step = self.history.locate(stamp_ns)
        if code == _AHEAD:      # the loop's end rounded past the newest substep
            if stamp_ns not in self._deferred:
                self._deferred.append(stamp_ns)
            return
        if stamp_ns in self._deferred:
            self._deferred.remove(stamp_ns)
        if step is None:
            # Older than the history: the loops at this end go unchecked.
            self._boundaries[stamp_ns] = _Boundary(stamp_ns, (0.0, 0.0, 0.0, 1.0),
                                                   (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                                   failed=True)
            return
        attitude, momentum = predict_in_step(step, stamp_ns)
        self._boundaries[stamp_ns] = _Boundary(stamp_ns, attitude, momentum, step[4][7])

    def _complete(self, out: MeasuredOutput) -> None:
        """Interpolate the residual at the loop ends now between two measurements; check the
        loops whose two ends are done."""
        if not self._boundaries and not self._waiting:
            return      # (no loop end noted: nothing to do)
        stamps = self._stamps
        window = int(self.history.seconds * 1e9)
        for boundary in self._boundaries.values():
            if boundary.residual is not None or boundary.failed:
                continue
            i = bisect_left(stamps, boundary.stamp_ns)
            if i == len(stamps):
                continue                        # no measurement after it yet
            if stamps[i] == boundary.stamp_ns:
                boundary.residual, boundary.gain2 = self._vectors[i], 1.0
                continue
            if i == 0 or stamps[i] - stamps[i - 1] > window:
                boundary.failed = True          # nothing (kept) before it: never completes
                continue
            a = (boundary.stamp_ns - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
            before, after = self._vectors[i - 1], self._vectors[i]
            boundary.residual = (before[0] + a * (after[0] - before[0]),
                                 before[1] + a * (after[1] - before[1]),
                                 before[2] + a * (after[2] - before[2]))
            boundary.gain2 = (1.0 - a) ** 2 + a * a
        waiting = self._waiting
        while waiting:
            loop = waiting[0]
            start = self._boundaries.get(loop.start_ns)
            end = self._boundaries.get(loop.end_ns)
            if start is None or start.failed or (end is not None and end.failed):
                waiting.popleft()
                self.loops_unchecked += 1
                continue
            if end is None or start.residual is None or end.residual is None:
                break       # in order: a later loop's end comes after this one's
            waiting.popleft()
            checked = self._with_sigma(self._check(loop, start, end))
            self.loops_checked += 1
            self.last_check = checked
            assert checked.phase_residual is not None
            if self.loop_warns(checked):
                self.phase_warnings += 1
                if self.first_phase_warning_ns is None:
                    self.first_phase_warning_ns = loop.end_ns
            out.checks.append(checked)
        # Keep the ends a waiting loop (or the loop in progress: the newest end) still needs.
        if self._boundaries:
            keep = min([loop.start_ns for loop in waiting] + [max(self._boundaries)])
            for stamp_ns in [s for s in self._boundaries if s < keep]:
                del self._boundaries[stamp_ns]

    def _with_sigma(self, loop: LoopEvent) -> LoopEvent:
        """The checked ``loop`` with its ``phase_residual_sigma`` (with a noise stated; not
        for a loop whose turn_sigma the prediction's covariance does not give)."""
        if not self.significance or loop.phase_noise_gain is None:
            return loop
        prediction = loop.turn_sigma
        if prediction is None:
            if self.prediction_covariance:
                return loop     # (an open arc: its theta_m has no sigma)
            prediction = 0.0
        sigma = math.hypot(prediction, loop.phase_noise_gain * self.measurement_noise)
        assert loop.phase_residual is not None
        if sigma:
            self.max_phase_sigmas = max(self.max_phase_sigmas,
                                        abs(loop.phase_residual) / sigma)
        return replace(loop, phase_residual_sigma=sigma)

    @staticmethod
    def _check(loop: LoopEvent, start: _Boundary, end: _Boundary) -> LoopEvent:
        assert start.residual is not None and end.residual is not None
        measured_start = quat_multiply(start.attitude, quat_from_rotvec(start.residual))
        measured_end = quat_multiply(end.attitude, quat_from_rotvec(end.residual))
        # The closing rotation of theta_integrated (satphase.core.loops), from the prediction.
        closing = quat_between(end.momentum, start.momentum)
        monodromy = quat_multiply(quat_multiply(measured_end, quat_conjugate(closing)),
                                  quat_conjugate(measured_start))
        lx, ly, lz = start.spatial
        norm = math.sqrt(lx * lx + ly * ly + lz * lz)
        theta = quat_angle_about(monodromy, (lx / norm, ly / norm, lz / norm))
        return replace(loop, theta_measured=theta,
                       phase_residual=wrap_angle(theta - loop.theta_m),
                       phase_noise_gain=math.sqrt(start.gain2 + end.gain2))

    def summary(self) -> dict[str, Any]:
        """The counters as a JSON-ready dict (the replay summary's ``measured_attitude``)."""
        return {
            'accepted': self.accepted,
            'rejected': sum(self.rejections.values()),
            'rejections': dict(sorted(self.rejections.items())),
            'residuals': self.evaluated,
            'max_residual': self.max_angle,
            'residuals_above_warn': self.residual_warnings,
            'first_residual_warning_ns': self.first_residual_warning_ns,
            'loops_checked': self.loops_checked,
            'loops_unchecked': self.loops_unchecked,
            'phase_warnings': self.phase_warnings,
            'first_phase_warning_ns': self.first_phase_warning_ns,
            # (with a noise stated only: without, the summary is as before)
            **({'measured_attitude_noise': self.measurement_noise,
                'residual_warn_sigmas': self.warn_sigmas,
                'max_residual_sigmas': self.max_sigmas,
                'max_phase_residual_sigmas': self.max_phase_sigmas}
               if self.significance else {}),
        }

    # ------------------------------------------------------------------ end
    def finish(self) -> MeasuredOutput:
        """End of stream: measurements still ahead of the prediction are ``not_covered``;
        loops still waiting are unchecked."""
        out = MeasuredOutput()
        while self._pending:
            stamp_ns, _ = self._pending.popleft()
            self._reject(out, REASON_NOT_COVERED, stamp_ns,
                         'the prediction never reached its stamp')
        self.loops_unchecked += len(self._waiting)
        self._waiting.clear()
        return out

    def reset(self) -> MeasuredOutput:
        """The estimator was reset: end the stream as :meth:`finish` does and start afresh
        (the next measurement may have any stamp; the counters are kept)."""
        out = self.finish()
        self.history.clear()
        self._last_stamp_ns = None
        self._boundaries.clear()
        self._deferred.clear()
        self._stamps.clear()
        self._vectors.clear()
        self._covariances = {}
        self._cov_origin = None
        self._cov_newest, self._cov_trim_size = 0, _COV_TRIM_MIN
        return out


def _inspect(quaternion: Sequence[float], frame_id: str, inertial_frame_id: str
             ) -> tuple[str, str] | None:
    """(reason, detail) if the measurement is unusable, else None."""
    try:
        values = [float(c) for c in quaternion]
    except (TypeError, ValueError):
        return REASON_NON_FINITE, 'quaternion values must be numbers'
    if len(values) != 4:
        return REASON_NON_FINITE, f'quaternion {tuple(values)!r} is not 4 finite numbers'
    x, y, z, w = values
    isfinite = math.isfinite
    if not (isfinite(x) and isfinite(y) and isfinite(z) and isfinite(w)):
        return REASON_NON_FINITE, f'quaternion {tuple(values)!r} is not 4 finite numbers'
    # (sum() of the four squares, as a tuple: the same compensated sum as of a generator)
    norm = math.sqrt(sum((x * x, y * y, z * z, w * w)))
    if not abs(norm - 1.0) <= UNIT_NORM_TOLERANCE:
        return REASON_NOT_UNIT, (f'quaternion norm {norm!r} differs from 1 by more than '
                                 f'{UNIT_NORM_TOLERANCE:g}')
    if frame_id and frame_id != inertial_frame_id:
        return REASON_FRAME_MISMATCH, (f'measured attitude in frame {frame_id!r}, expected '
                                       f'{inertial_frame_id!r} (inertial_frame_id)')
    return None
