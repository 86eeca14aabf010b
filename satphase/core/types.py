"""Plain records exchanged between the estimator, the replay and the node.

All vectors are tuples of Python floats; all stamps are integer nanoseconds (the ROS
``header.stamp`` as ``sec * 10**9 + nanosec``). Quaternions are (x, y, z, w), the ROS
message order, everywhere outside :mod:`satphase.core.rotation`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = [
    'AttitudeResidual', 'DenseInterval', 'DenseStep', 'FeedResult', 'Inertia6', 'KIND_LOOP',
    'KIND_OPEN_ARC', 'LoopEvent', 'MEASUREMENT_REJECTION_REASONS', 'Quaternion',
    'REASON_FRAME_MISMATCH', 'REASON_INTEGRATION_FAILED', 'REASON_MALFORMED',
    'REASON_NON_FINITE', 'REASON_NOT_COVERED', 'REASON_NOT_POSITIVE_DEFINITE',
    'REASON_NOT_UNIT', 'REASON_OUT_OF_ORDER', 'REASON_OUT_OF_RANGE',
    'REASON_TRIANGLE_INEQUALITY', 'REASON_UNPAIRED', 'REJECTION_REASONS', 'StateOutput',
    'TelemetrySample', 'Vector3',
]

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]
#: Inertia tensor as its six independent entries (ixx, ixy, ixz, iyy, iyz, izz), kg m^2.
Inertia6 = tuple[float, float, float, float, float, float]
#: What re-stepping the integrator inside one telemetry interval needs (its dense output):
#: (origin_ns: stamp of the run's first sample, t_left: interval start s since origin,
#: span s, stencil nodes, stencil values (the nodes' (J, v), 9 floats each, flat), the RKMK
#: step, its stage nodes c (plus 1.0), L (inertial, kg m^2/s), |L|, and the estimator's
#: rules.stage_rows (interpreted or compiled)). Plain tuples: made per interval and per
#: substep on the hot path.
DenseInterval = tuple[int, float, float, tuple[float, ...], Any, Any, tuple[float, ...],
                      Vector3, float, Any]
#: One committed substep: (t_start, t_end) in s since origin, R and Pi at t_start, and its
#: interval's context.
DenseStep = tuple[float, float, Quaternion, Vector3, DenseInterval]

# Rejection reason codes (stable: they appear on /diagnostics and in --summary JSON).
REASON_NON_FINITE = 'non_finite'
REASON_NOT_POSITIVE_DEFINITE = 'not_positive_definite'
REASON_TRIANGLE_INEQUALITY = 'triangle_inequality'
REASON_OUT_OF_ORDER = 'out_of_order'
REASON_UNPAIRED = 'unpaired'            # the live node: half a sample, its partner never came
REASON_FRAME_MISMATCH = 'frame_mismatch'  # the two halves name different frames
REASON_MALFORMED = 'malformed'            # a message that does not decode (bag or wire)
# The integration of the interval failed: more than max_substeps substeps, or its arithmetic
# did not stay finite (the state is rolled back).
REASON_INTEGRATION_FAILED = 'integration_failed'
# Finite, but of a magnitude the arithmetic cannot carry: a principal moment of inertia
# outside [1e-50, 1e50] kg m^2, an inertia entry or L_o component above 1e50 (see
# satphase.core.constants INERTIA_MIN / INERTIA_MAX / INTERNAL_MOMENTUM_MAX).
REASON_OUT_OF_RANGE = 'out_of_range'
REJECTION_REASONS = (
    REASON_NON_FINITE, REASON_NOT_POSITIVE_DEFINITE, REASON_TRIANGLE_INEQUALITY,
    REASON_OUT_OF_ORDER, REASON_UNPAIRED, REASON_FRAME_MISMATCH, REASON_MALFORMED,
    REASON_INTEGRATION_FAILED, REASON_OUT_OF_RANGE,
)
# Measured attitude (/satphase/measured_attitude) is rejected for non_finite, out_of_order
# (stamp not after the last accepted measurement), frame_mismatch (a frame_id other than
# inertial_frame_id), malformed, and:
REASON_NOT_UNIT = 'not_unit'            # a quaternion whose norm differs from 1 by > 1e-6
# The prediction cannot reach its stamp: before the run's first sample, older than the kept
# history (measured_attitude_history), or still ahead of the prediction at the stream's end.
REASON_NOT_COVERED = 'not_covered'
MEASUREMENT_REJECTION_REASONS = (
    REASON_NON_FINITE, REASON_NOT_UNIT, REASON_OUT_OF_ORDER, REASON_FRAME_MISMATCH,
    REASON_MALFORMED, REASON_NOT_COVERED,
)

#: LoopEvent.kind: Pi returned to its start (a closed loop), or it did not within
#: ``open_arc_periods`` rigid-body periods (an open arc, closed by the geodesic).
KIND_LOOP = 'loop'
KIND_OPEN_ARC = 'open_arc'


@dataclass(frozen=True)
class TelemetrySample:
    """One telemetry sample: the pair of messages sharing ``stamp_ns``.

    ``inertia``: locked inertia tensor about the centre of mass in the body reference
    frame, as (ixx, ixy, ixz, iyy, iyz, izz), kg m^2 (``geometry_msgs/Inertia`` fields).
    ``internal_momentum``: L_o in the body reference frame, kg m^2/s.
    """

    stamp_ns: int
    inertia: Inertia6
    internal_momentum: Vector3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class StateOutput:
    """The estimated state at an accepted sample's stamp.

    ``attitude``: unit quaternion (x, y, z, w) of R, body reference frame -> inertial.
    ``body_momentum``: Pi in the body reference frame, kg m^2/s.
    ``angular_velocity``: omega_B = I^-1 (Pi - L_o) in the body reference frame, rad/s.
    """

    stamp_ns: int
    attitude: Quaternion
    body_momentum: Vector3
    angular_velocity: Vector3


@dataclass(frozen=True)
class LoopEvent:
    """One event of Pi, from ``start_ns`` to ``end_ns`` (integer ns): a closed loop, or an
    open arc (``kind``). Events tile time: each starts where the previous one ended.

    Angles in rad, wrapped to (-pi, pi]. ``theta_m`` = ``theta_geometric`` +
    ``theta_dynamic`` (mod 2 pi) is the generalized Montgomery formula; ``theta_integrated``
    is the angle of R(t2) R(t1)^T about L/|L| taken from the attitude alone (after the
    geodesic closure of a gap, see ``closure_gap``); ``formula_residual`` is
    ``theta_m - theta_integrated`` wrapped. Energies in J (E = 1/2 Pi . I^-1 Pi).
    ``theta_bound_low``/``theta_bound_high`` are the paper's bounds on the unwrapped
    ``theta_m_unwrapped`` (None where they do not apply: L_o not zero on the loop).
    ``regime``: 'axis_1', 'axis_3' or 'separatrix_crossed' (the side of the separatrix
    energy at every sample); a gyrostat's (|L_o| above ``internal_momentum_zero``) is that
    of its frozen orbit (satphase.core.gyrostat: H against its saddle values), and may also
    be 'axis_2' or 'between_separatrices'. ``rigid_body_periods``: the open-arc watchdog's
    count of periods (the rigid body's closed form, or the frozen gyrostat orbit's).

    Open arcs and the paper's Section 4 (None, 'n/a' in text, where a quantity does not
    apply): ``kind`` is 'loop' (Pi returned) or 'open_arc' (no return within
    ``open_arc_periods``; its phase is the parallel transport closed by the geodesic, as
    for a loop's gap). ``separatrix_crossing_ns``: first stamp where E crossed
    ``separatrix_energy`` = |L|^2 / (2 I2) (J), interpolated between samples; for a
    gyrostat, the sample where its frozen orbit's regime changed, and H at the saddle
    nearest it.
    ``arc_length``: length of the Pi curve (kg m^2/s); ``arc_length_bound``: the paper's
    l int a^-1 (l + |L_o|) dt, a the smallest principal moment. Under the paper's
    conditions (I diagonal with I1 < I2 < I3 in fixed body axes, L_o zero):
    ``regime_predicted`` 'axis_1' (E_min > l^2/(2 I2,min)), 'axis_3'
    (E_max < l^2/(2 I2,max)) or 'undetermined' (for a gyrostat, whatever I: the start's
    regime where H stayed clear of every saddle value met); ``return_time_bound`` (s, loops in a
    predicted regime) 2 pi |Pi(t1) x e_k| / (l^2 max a^-1); ``azimuth_rate_sign``, the sign of
    d phi/dt (eq. ``angulos``) about the regime's axis, and ``azimuth_reversals``, the
    sample intervals that turned the other way (0 if the paper holds). ``regime_observed``
    (I diagonal in fixed axes): 'axis_1' if Pi's component along the axis of the smallest
    moment kept its sign at every sample and the largest's did not, 'axis_3' the converse,
    'separatrix_crossed' if both changed sign, 'undetermined' if neither did.
    ``rigid_body_periods``: int dt / T_RB over the event (the open-arc watchdog's count).

    The measured-attitude check:
    ``theta_measured``: the same monodromy angle as ``theta_integrated`` from the measured
    attitudes interpolated at the loop's ends; ``phase_residual`` = ``theta_measured -
    theta_m`` (wrapped); ``phase_noise_gain``: the standard deviation of ``phase_residual``
    per unit of (isotropic, per-axis) measurement noise.

    ``theta_m_sigma`` (rad): the 1-sigma of ``theta_m`` the stated noise levels cause
    (satphase.core.uncertainty; None without them, and for an open arc).
    """

    index: int
    start_ns: int
    end_ns: int
    theta_m: float
    theta_geometric: float
    theta_dynamic: float
    theta_integrated: float
    formula_residual: float
    closure_gap: float
    solid_angle: float
    theta_m_unwrapped: float
    energy_min: float
    energy_max: float
    theta_bound_low: float | None
    theta_bound_high: float | None
    regime: str
    momentum_norm: float
    # open arcs, crossings and the paper's bounds and conditions (issue 8)
    kind: str
    separatrix_crossing_ns: int | None
    separatrix_energy: float | None
    arc_length: float
    arc_length_bound: float
    return_time_bound: float | None
    regime_predicted: str | None
    regime_observed: str | None
    azimuth_rate_sign: int | None
    azimuth_reversals: int | None
    rigid_body_periods: float
    # --- the measured-attitude check (satphase.core.measured); None until measurements
    # cover both ends of the loop (they come on /satphase/loop_check, not loop_phase).
    theta_measured: float | None = None
    phase_residual: float | None = None
    phase_noise_gain: float | None = None
    # --- the uncertainty (issue 22), with a noise level stated
    theta_m_sigma: float | None = None
    #: The 1-sigma (rad) of n . (d2 - d1), the prediction's attitude error turning about L
    #: between the loop's two ends, the ends held: theta_m_sigma without its ends' time
    #: shifts; the prediction's part of ``phase_residual`` (None as theta_m_sigma).
    turn_sigma: float | None = None
    #: The combined 1-sigma of ``phase_residual`` (rad): sqrt(turn_sigma^2 +
    #: (phase_noise_gain * measured_attitude_noise)^2); None without a noise stated.
    phase_residual_sigma: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The loop as a JSON-ready dict (the ``--summary`` loop entry)."""
        return asdict(self)


@dataclass(slots=True)
class FeedResult:
    """What one :meth:`AttitudeEstimator.feed` call produced.

    ``accepted`` is False when the sample was rejected (then ``reason`` and ``detail`` say
    why and the estimator state is untouched). ``states`` and ``loops`` may be empty (a
    look-ahead delays outputs) or hold several entries (a loop closing inside the interval,
    or outputs released by a look-ahead), in stamp order. The state at a run's first sample
    comes with the second sample's result (or from ``finish``), once the interval between
    them has been vetted.
    """

    accepted: bool
    reason: str | None = None
    detail: str = ''
    states: list[StateOutput] = field(default_factory=list)
    loops: list[LoopEvent] = field(default_factory=list)
    #: (stamp_ns, detail) of an earlier accepted sample now rejected as
    #: ``integration_failed``: the run's first sample, when no interval from it can be
    #: integrated; it produced no output, and the run restarted at this sample.
    withdrawn: tuple[int, str] | None = None
    #: The integration substeps committed (dense output for satphase.core.measured).
    substeps: Sequence[DenseStep] = field(default_factory=list)


@dataclass(frozen=True)
class AttitudeResidual:
    """The residual of one measured attitude at its stamp ``stamp_ns``.

    ``rotation_vector``: the rotation vector (rad, body frame) of R_pred^T R_meas, R_pred the
    prediction interpolated to the stamp from the integrator's dense output; ``angle`` its
    norm (rad).
    """

    stamp_ns: int
    rotation_vector: Vector3
    angle: float
    #: With a noise stated (``measured_attitude_noise``, the estimator's noise levels): the
    #: combined 1-sigma (rad) along the residual's own direction, the radius there of the
    #: ellipsoid ``x^T C^-1 x = 1``, C = Cov(d) at the stamp + the measurement's; so
    #: ``angle / sigma`` is the Mahalanobis distance. None without (or where Cov(d) is not known).
    sigma: float | None = None
