"""Deformation scenarios: the paper's examples as models of I(t) and L_o(t).

Each scenario gives the locked inertia I(t) (kg m^2, body reference frame, about the CM)
and the internal momentum L_o(t) (kg m^2/s) as smooth functions of t (s since the first
sample), the initial state for the estimator, a high-accuracy "truth" of the continuous
model (scipy DOP853, rtol = atol = 2.5e-14: about 2e-11 rad over 600 s) and, where the
paper derives one, the exact
per-loop result. Units are normalised (a body with moments of order 1 kg m^2 spinning at
order 0.5 rad/s) so that loops take tens of seconds.

Names: rigid, vibrational, axisymmetric_expansion, antenna_axis1, antenna_axis3,
moving_mass, rotor, separatrix_crossing. Settings are overridable by name (``-p name:=value``).

:func:`measured_attitudes` makes a star tracker's output from the truth (noise, bias, and the
anomaly of a deformation that stops while the telemetry reports it going on,
:class:`StoppedDeformation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import islice
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, Mapping, Sequence, cast

import numpy as np
from numpy.typing import NDArray

from satphase.core.dop853 import DenseSteps, Dop853
from satphase.core.parts import inertia6, inertia6_rows, parts_telemetry
from satphase.core.rotation import quat_from_rotvec, quat_multiply, quat_normalize, wrap_angle
from satphase.core.types import Inertia6, Quaternion, StateOutput, TelemetrySample, Vector3
from satphase.errors import ScenarioError

if TYPE_CHECKING:
    from satphase.core.rigid_body import RigidBodyOrbit

# scipy (quadratures and root finding for the exact loops) and the closed-form orbit are
# imported where they are used: ``satphase simulate`` needs neither, and scipy's import is
# about 0.4 s of its start-up.

__all__ = [
    'AntennaAxis1Scenario', 'AntennaAxis3Scenario', 'AxisymmetricExpansionScenario',
    'DEFAULT_SCENARIO', 'ExactLoop', 'MovingMassScenario', 'RigidScenario', 'RotorScenario',
    'SAMPLE_BLOCK', 'SCENARIO_NAMES', 'SIMULATION_EPOCH_NS', 'Scenario',
    'SeparatrixCrossingScenario', 'StoppedDeformation', 'TRUTH_PROGRESS_STEPS', 'TruthBlock',
    'VibrationalScenario', 'last_sample_stamp', 'make_scenario', 'measured_attitude_blocks',
    'measured_attitudes', 'sample_count', 'sample_stamp_array', 'sample_stamps',
    'scenario_class', 'scenario_settings', 'unit_quaternions',
]

#: A realistic epoch for simulated stamps (2026-01-01T00:00:00Z), ns.
#: Stamp of the first sample of a simulated run: 2026-01-01T00:00:00Z, integer ns.
SIMULATION_EPOCH_NS = 1_767_225_600 * 10**9
DEFAULT_SCENARIO = 'antenna_axis3'
#: Progress reports of :meth:`Scenario.truth` over its time span.
TRUTH_PROGRESS_STEPS = 100

try:   # numpy's own solver of np.linalg.solve(a, b) for one vector b, without the wrapper
    # (its checks cost five times the solve of a 3x3 system, the truth's inner loop): the
    # same LAPACK call, the same values. A singular matrix gives nan instead of LinAlgError
    # (an inertia never is: Scenario._check).
    from numpy.linalg import _umath_linalg

    def _solve3(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        solved: NDArray[np.float64] = _umath_linalg.solve1(a, b, signature='dd->d')
        return solved
except ImportError:  # pragma: no cover - another numpy
    _solve3 = np.linalg.solve

#: Samples per block of :meth:`Scenario.sample_blocks`.
SAMPLE_BLOCK = 4096

_BASE_MOMENTS = (1.0, 2.0, 2.5)


def sample_count(duration: float, rate: float, what: str = '') -> int:
    """Samples in ``duration`` s at ``rate`` Hz, both ends included (ScenarioError if
    ``rate`` <= 0 or ``duration`` < 0)."""
    if not (rate > 0 and duration >= 0 and math.isfinite(rate) and math.isfinite(duration)):
        raise ScenarioError(f'{what}rate must be > 0 and duration >= 0')
    return int(math.floor(duration * rate + 1e-9)) + 1


def sample_stamp_array(count: int, rate: float, start_ns: int, first: int = 0
                       ) -> NDArray[np.int64]:
    """Stamps ``first`` .. ``count - 1`` of a run at ``rate`` Hz from ``start_ns``: exact
    integer ns, ``start_ns + round(k * 1e9 / rate)`` (rounded half to even, as ``round``)."""
    offsets = np.rint(np.arange(first, count, dtype=np.int64).astype(np.float64) * 1e9 / rate)
    stamps: NDArray[np.int64] = start_ns + offsets.astype(np.int64)
    return stamps


def sample_stamps(count: int, rate: float, start_ns: int, first: int = 0) -> Iterator[int]:
    """:func:`sample_stamp_array`'s stamps one at a time, made :data:`SAMPLE_BLOCK` at a time
    (memory flat in ``count``)."""
    for low in range(first, count, SAMPLE_BLOCK):
        yield from sample_stamp_array(min(count, low + SAMPLE_BLOCK), rate, start_ns,
                                      low).tolist()


def last_sample_stamp(count: int, rate: float, start_ns: int) -> int:
    """The stamp of the last of ``count`` samples (see :func:`sample_stamp_array`)."""
    return int(sample_stamp_array(count, rate, start_ns, count - 1)[0])


def unit_quaternions(quaternions: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows (..., 4) divided by their norm (numpy's ``dot`` and root, as ``np.linalg.norm``
    of each row)."""
    units: NDArray[np.float64] = quaternions / np.sqrt(
        np.vecdot(quaternions, quaternions))[..., None]
    return units


@dataclass(frozen=True)
class TruthBlock:
    """The truth at consecutive stamps (those of one or more integration steps): ``stamps``
    (int64 ns), ``times`` (s since the first stamp) and ``states``, rows of the integrated
    (q, Pi) (q not normalised: :func:`unit_quaternions`)."""

    stamps: NDArray[np.int64]
    times: NDArray[np.float64]
    states: NDArray[np.float64]


def _smoothstep(t: NDArray[np.float64], center: float, width: float) -> NDArray[np.float64]:
    """A C-infinity ramp from 0 to 1 (tanh), centred at ``center`` s, ``width`` s wide."""
    return 0.5 * (1.0 + np.tanh((t - center) / width))


def _smoothstep_rate(t: NDArray[np.float64], center: float, width: float) -> NDArray[np.float64]:
    return 0.5 / width / np.cosh((t - center) / width) ** 2


@dataclass(frozen=True)
class ExactLoop:
    """A loop's exact end time (s since start) and phase theta_M (rad, wrapped)."""

    end_time: float
    theta: float


class Scenario:
    """A deformation model. Subclasses define ``defaults`` and the two model functions.

    ``default_duration``: the span, s, simulated when none is given (``satphase simulate``,
    the simulator node's ``duration: 0``): at least two full loops with the default settings
    (tested), and the deformation's main part.
    """

    name = ''
    description = ''
    defaults: dict[str, Any] = {}
    default_duration: float = 120.0

    def __init__(self, overrides: Mapping[str, Any] | None = None) -> None:
        settings: dict[str, Any] = {'initial_attitude': [0.0, 0.0, 0.0, 1.0],
                                    'initial_angular_velocity': [0.2, 0.0, 0.4]}
        settings.update(self.defaults)
        for key, value in (overrides or {}).items():
            if key not in settings:
                raise ScenarioError(f"scenario '{self.name}' has no setting '{key}' "
                                    f"(settings: {', '.join(sorted(settings))})")
            default = settings[key]
            if isinstance(default, list):
                if not isinstance(value, (list, tuple)) or len(value) != len(default):
                    raise ScenarioError(f"setting '{key}' needs a list of {len(default)} numbers")
                value = [float(v) for v in value]
            elif isinstance(default, float):
                if isinstance(value, bool) or not isinstance(value, (int, float)) \
                        or not math.isfinite(value):
                    raise ScenarioError(f"setting '{key}' needs a finite number, got {value!r}")
                value = float(value)
            settings[key] = value
        self.settings = settings
        self._check()

    def _check(self) -> None:
        probe = np.linspace(0.0, 600.0, 601)
        for inertia in self.inertia(probe):
            moments = np.linalg.eigvalsh(inertia)
            if moments[0] <= 0 or moments[0] + moments[1] < moments[2] * (1 - 1e-12):
                raise ScenarioError(f"scenario '{self.name}' settings give a non-physical "
                                    f'inertia (principal moments {moments})')

    # -- the model -----------------------------------------------------------------
    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """I(t), shape (T, 3, 3), kg m^2."""
        raise NotImplementedError

    def internal_momentum(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """L_o(t), shape (T, 3), kg m^2/s (zero unless overridden)."""
        return np.zeros((np.asarray(t).size, 3))

    def telemetry(self, t: float) -> tuple[Inertia6, Vector3]:
        """(inertia6, L_o) at one time t (s)."""
        times = np.array([float(t)])
        lo = self.internal_momentum(times)[0]
        return inertia6(self.inertia(times)[0]), (float(lo[0]), float(lo[1]), float(lo[2]))

    def run_duration(self, duration: float | None) -> float:
        """``duration``, s, or the scenario's ``default_duration`` for None or 0."""
        return duration if duration else self.default_duration

    def estimator_parameters(self) -> dict[str, Any]:
        """The initial-state parameters the estimator needs for this scenario."""
        return {'initial_attitude': list(self.settings['initial_attitude']),
                'initial_angular_velocity': list(self.settings['initial_angular_velocity']),
                'angular_momentum': []}

    def sample(self, duration: float, rate: float, start_ns: int = SIMULATION_EPOCH_NS
               ) -> list[TelemetrySample]:
        """Telemetry at ``rate`` Hz for ``duration`` s; stamps exact integer ns."""
        return [s for block in self.sample_blocks(duration, rate, start_ns) for s in block]

    def sample_blocks(self, duration: float, rate: float, start_ns: int = SIMULATION_EPOCH_NS,
                      block: int = SAMPLE_BLOCK) -> Iterator[list[TelemetrySample]]:
        """:meth:`sample`'s samples, ``block`` at a time (memory flat in the duration)."""
        for stamps, inertia, internal in self.sample_arrays(duration, rate, start_ns, block):
            # Six and three columns by construction.
            yield [TelemetrySample(stamp, cast(Inertia6, tuple(i6)), cast(Vector3, tuple(lo)))
                   for stamp, i6, lo in zip(stamps.tolist(), inertia.tolist(),
                                            internal.tolist())]

    def sample_arrays(self, duration: float, rate: float, start_ns: int = SIMULATION_EPOCH_NS,
                      block: int = SAMPLE_BLOCK
                      ) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64],
                                          NDArray[np.float64]]]:
        """:meth:`sample_blocks` as arrays: per block its stamps (int64 ns), the inertia6 rows
        (N, 6) and L_o (N, 3)."""
        count = sample_count(duration, rate)
        for first in range(0, count, block):
            stamps = sample_stamp_array(min(count, first + block), rate, start_ns, first)
            times = (stamps - start_ns).astype(np.float64) * 1e-9
            yield stamps, inertia6_rows(self.inertia(times)), self.internal_momentum(times)

    def initial_momentum(self) -> NDArray[np.float64]:
        """Pi(0) = I(0) omega0 + L_o(0), body frame."""
        t0 = np.array([0.0])
        momentum: NDArray[np.float64] = self.inertia(t0)[0] \
            @ np.array(self.settings['initial_angular_velocity']) + self.internal_momentum(t0)[0]
        return momentum

    def truth(self, stamps_ns: Sequence[int], rtol: float = 2.5e-14,
              progress: Callable[[float], None] | None = None) -> list[StateOutput]:
        """The continuous model integrated to high accuracy, at ``stamps_ns`` (first = t0).

        ``progress``: called with the model time reached (s after the first stamp), at most
        :data:`TRUTH_PROGRESS_STEPS` times over the span.
        """
        stamps = list(stamps_ns)
        if not stamps:
            return []
        return [state for block in self.truth_blocks(stamps, stamps[-1], rtol, progress)
                for state in block]

    def truth_blocks(self, stamps_ns: Iterable[int], last_ns: int, rtol: float = 2.5e-14,
                     progress: Callable[[float], None] | None = None
                     ) -> Iterator[list[StateOutput]]:
        """:meth:`truth` a block at a time (the same states; memory flat in the number of
        stamps): :meth:`truth_arrays` as StateOutputs."""
        for block in self.truth_arrays(stamps_ns, last_ns, rtol, progress):
            yield self._states(block)

    def truth_arrays(self, stamps_ns: Iterable[int], last_ns: int, rtol: float = 2.5e-14,
                     progress: Callable[[float], None] | None = None,
                     batch: int = SAMPLE_BLOCK) -> Iterator[TruthBlock]:
        """The truth as arrays, about ``batch`` stamps at a time (memory flat in the number
        of stamps): ``stamps_ns`` ascending, from t0 to ``last_ns``, may be an iterator.
        scipy's DOP853 (:class:`~satphase.core.dop853.Dop853`: the same bits) stepped as
        ``solve_ivp`` steps it with ``t_eval``: each step's stamps from its dense output
        (:class:`~satphase.core.dop853.DenseSteps`: those of many steps in one vectorized
        evaluation, the values of scipy's own)."""
        stamps = iter(stamps_ns)
        first = next(stamps, None)
        if first is None:
            return
        span = (last_ns - first) * 1e-9
        q0 = np.array(self.settings['initial_attitude'], dtype=float)
        q0 /= np.linalg.norm(q0)
        y0 = np.concatenate([q0, self.initial_momentum()])
        pending = np.array([first], dtype=np.int64)   # stamps not yet given, ascending
        pending_times = np.zeros(1)                   # theirs, s after the first
        more = True                                   # stamps may be left in ``stamps``

        def take(upto: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
            """The pending stamps at most ``upto`` s after the first (read on as needed),
            and their times."""
            nonlocal pending, pending_times, more
            while True:
                count = int(pending_times.searchsorted(upto, side='right'))
                if count < len(pending) or not more:
                    break
                block = np.fromiter(islice(stamps, SAMPLE_BLOCK), dtype=np.int64)
                more = len(block) == SAMPLE_BLOCK
                pending = np.concatenate([pending, block])
                pending_times = np.concatenate(
                    [pending_times, (block - first).astype(np.float64) * 1e-9])
            taken = pending[:count], pending_times[:count]
            pending, pending_times = pending[count:], pending_times[count:]
            return taken

        if span <= 0:      # (every stamp at t0)
            at_t0, _ = take(math.inf)
            yield TruthBlock(at_t0, np.zeros(len(at_t0)), np.repeat(y0[None, :], len(at_t0), 0))
            return
        model = _TruthModel(self)
        solver = Dop853(model, 0.0, y0, span, rtol=rtol, atol=rtol)
        dense = DenseSteps(model)
        report_every = span / TRUTH_PROGRESS_STEPS
        next_report = report_every
        block_stamps: list[NDArray[np.int64]] = []   # taken, not yet given
        block_times: list[NDArray[np.float64]] = []
        count = 0
        while solver.status == 'running':
            if not solver.step():
                raise ScenarioError(f'truth integration failed: the step size fell below the '
                                    f'minimum at t = {solver.t} s')
            if progress is not None and solver.t >= next_report:
                progress(solver.t)
                next_report = solver.t + report_every
            step_stamps, times = take(solver.t)
            if len(step_stamps):
                dense.add(solver, times)
                block_stamps.append(step_stamps)
                block_times.append(times)
                count += len(step_stamps)
            if count >= batch or (count and solver.status == 'finished'):
                yield TruthBlock(np.concatenate(block_stamps), np.concatenate(block_times),
                                 dense.evaluate())
                block_stamps, block_times, count = [], [], 0

    def _states(self, step: TruthBlock) -> list[StateOutput]:
        """StateOutputs of a :class:`TruthBlock`: the attitude normalised, omega solved
        (numpy's solver, one matrix at a time)."""
        inertia = self.inertia(step.times)
        internal = self.internal_momentum(step.times)
        attitude = unit_quaternions(step.states[:, :4])
        pi = step.states[:, 4:]
        omega = np.linalg.solve(inertia, (pi - internal)[..., None])[..., 0]
        # The state vector is (q (4), Pi (3)) by construction, so omega has 3 entries.
        return [StateOutput(stamp, cast(Quaternion, tuple(q)), cast(Vector3, tuple(p)),
                            cast(Vector3, tuple(w)))
                for stamp, q, p, w in zip(step.stamps.tolist(), attitude.tolist(),
                                          pi.tolist(), omega.tolist())]

    def exact_loops(self, duration: float) -> list[ExactLoop] | None:
        """The exact loop ends and phases within ``duration`` s, where the paper has them."""
        return None


def _rates(y: Sequence[Any], omega: Sequence[Any]) -> tuple[Any, ...]:
    """d(q, Pi)/dt of the state (q, Pi) = ``y`` (7 values) and the angular velocity
    ``omega`` (3): 0.5 * [quaternion rate] and np.cross(pi, omega), written out. The same
    operations (and roundings) for Python floats and for numpy arrays of many states."""
    x, yq, z, w, p0, p1, p2 = y
    ox, oy, oz = omega
    return (0.5 * (w * ox + yq * oz - z * oy), 0.5 * (w * oy + z * ox - x * oz),
            0.5 * (w * oz + x * oy - yq * ox), 0.5 * (-x * ox - yq * oy - z * oz),
            p1 * oz - p2 * oy, p2 * ox - p0 * oz, p0 * oy - p1 * ox)


class _TruthModel:
    """The truth's right-hand side, d(q, Pi)/dt of a scenario's I(t) and L_o(t)
    (a :class:`~satphase.core.dop853.RightHandSide`).

    The model of a step is made in one vectorized call at the times of its stages
    (:meth:`prepare`); a time not prepared is made when asked, so the values never depend
    on the preparation, only the speed.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._index: dict[float, int] = {}       # time -> its row in the model of the step
        self._inertia = np.empty((0, 3, 3))
        self._internal: list[list[float]] = []
        self._no_internal = True                 # L_o is +0.0 at every prepared time

    def prepare(self, times: NDArray[np.float64]) -> None:
        """I and L_o at ``times`` (a step's stages)."""
        self._inertia = self.scenario.inertia(times)
        internal = self.scenario.internal_momentum(times)
        # Pi - (+0.0) is Pi, bits and signed zeros included, so with L_o all +0.0 (every
        # byte zero) the solve takes Pi as it is (not with -0.0: -0.0 - -0.0 is +0.0).
        self._no_internal = internal.tobytes() == bytes(internal.nbytes)
        self._internal = [] if self._no_internal else internal.tolist()
        self._index = {time: k for k, time in enumerate(times.tolist())}

    def __call__(self, t: float, y: NDArray[np.float64]) -> tuple[float, ...]:
        """d(q, Pi)/dt at ``t`` of the state ``y`` = (q (4), Pi (3))."""
        k = self._index.get(t)
        if k is None:
            self.prepare(np.array([t]))
            k = 0
        # Python floats: the operations of the numpy expressions, in a tenth of the time.
        state = y.tolist()
        if self._no_internal:
            momentum = y[4:]
        else:
            l0, l1, l2 = self._internal[k]
            momentum = np.array([state[4] - l0, state[5] - l1, state[6] - l2])
        return _rates(state, _solve3(self._inertia[k], momentum).tolist())

    def many(self, t: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`__call__` of many (t, y) at once, rows of ``y`` (M, 7): the same values
        (the model made for all of them in one call, numpy's solver one matrix at a time)."""
        inertia = self.scenario.inertia(t)
        internal = self.scenario.internal_momentum(t)
        omega = np.linalg.solve(inertia, (y[:, 4:] - internal)[..., None])[..., 0]
        return np.stack(_rates(list(y.T), list(omega.T)), axis=1)


def _diag(values: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    a, b, c = (np.asarray(v, dtype=float) for v in values)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0], out[..., 1, 1], out[..., 2, 2] = a, b, c
    return out


class RigidScenario(Scenario):
    """Torque-free rigid body: I = diag(1, 2, 2.5) constant, L_o = 0 (docs/physics.md example)."""

    name = 'rigid'
    description = 'rigid body, I = diag(1, 2, 2.5), Pi(0) = (0.2, 0, 1)'
    defaults = {'moments': list(_BASE_MOMENTS)}
    default_duration = 60.0

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=float)
        return _diag([np.full(t.shape, m) for m in self.settings['moments']])

    def orbit(self) -> RigidBodyOrbit:
        """The closed-form orbit (needs distinct moments in ascending order)."""
        from satphase.core.rigid_body import RigidBodyOrbit

        # Three moments (__init__ keeps the list length of the default), three components.
        return RigidBodyOrbit(cast(tuple[float, float, float], tuple(self.settings['moments'])),
                              cast(Vector3, tuple(float(c) for c in self.initial_momentum())))

    def exact_loops(self, duration: float) -> list[ExactLoop]:
        orbit = self.orbit()
        theta = orbit.montgomery_phase()
        count = int(duration // orbit.period)
        return [ExactLoop((n + 1) * orbit.period, theta) for n in range(count)]


class VibrationalScenario(Scenario):
    """I = a(t)^2 I0, a = 1 + amplitude sin(2 pi t / period): a time reparametrisation of
    the rigid body; each loop closes when int a^-2 = T_RB with the rigid-body phase."""

    name = 'vibrational'
    description = 'vibrational deformation I = a(t)^2 diag(1, 2, 2.5)'
    defaults = {'amplitude': 0.1, 'vibration_period': 7.0}
    default_duration = 60.0

    def _a(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        s = self.settings
        phase = 2 * math.pi * np.asarray(t, float) / s['vibration_period']
        a: NDArray[np.float64] = 1.0 + s['amplitude'] * np.sin(phase)
        return a

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        a2 = self._a(t) ** 2
        return _diag([a2 * m for m in _BASE_MOMENTS])

    def exact_loops(self, duration: float) -> list[ExactLoop]:
        from scipy import integrate, optimize

        from satphase.core.rigid_body import RigidBodyOrbit

        # Pi(0) has three components by construction.
        orbit = RigidBodyOrbit(_BASE_MOMENTS,
                               cast(Vector3, tuple(float(c) for c in self.initial_momentum())))
        theta = orbit.montgomery_phase()

        def clock(t: float) -> float:
            elapsed: float = integrate.quad(lambda x: float(self._a(np.array(x)) ** -2), 0.0, t,
                                            epsabs=1e-13, epsrel=1e-13, limit=500)[0]
            return elapsed

        loops = []
        n = 1
        while True:
            target = n * orbit.period
            hi = target / (1 - abs(self.settings['amplitude'])) ** 2 + 1.0
            if clock(min(hi, duration)) < target:
                break
            end = optimize.brentq(lambda t: clock(t) - target, 0.0, min(hi, duration),
                                  xtol=1e-13, rtol=1e-15)
            loops.append(ExactLoop(end, theta))
            n += 1
        return loops


class AxisymmetricExpansionScenario(Scenario):
    """I = diag(I1(t), I2, I2): Pi circles axis 1 at a varying rate; exact phase by quadrature."""

    name = 'axisymmetric_expansion'
    description = 'axially symmetric expansion I = diag(I1(t), 2, 2)'
    defaults = {'i1_start': 1.0, 'i1_end': 1.5, 'i2': 2.0, 'deploy_center': 40.0,
                'deploy_width': 12.0, 'initial_angular_velocity': [0.5, 0.2, 0.1]}

    def _i1(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        s = self.settings
        i1: NDArray[np.float64] = s['i1_start'] + (s['i1_end'] - s['i1_start']) * _smoothstep(
            np.asarray(t, float), s['deploy_center'], s['deploy_width'])
        return i1

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        i2 = self.settings['i2']
        i1 = self._i1(t)
        return _diag([i1, np.full(i1.shape, i2), np.full(i1.shape, i2)])

    def exact_loops(self, duration: float) -> list[ExactLoop]:
        from scipy import integrate, optimize

        pi = self.initial_momentum()
        norm = float(np.linalg.norm(pi))
        i2: float = self.settings['i2']
        p1 = float(pi[0])

        def rate(t: float) -> float:      # angular rate of (Pi2, Pi3) about -e1
            return p1 * (1.0 / float(self._i1(np.array(t))) - 1.0 / i2)

        def swept(a: float, b: float) -> float:
            angle: float = integrate.quad(rate, a, b, epsabs=1e-13, epsrel=1e-13, limit=500)[0]
            return angle

        def two_energy(t: float) -> float:
            return p1 * p1 / float(self._i1(np.array(t))) + (norm * norm - p1 * p1) / i2

        cap = 2.0 * math.pi * (1.0 - p1 / norm)
        loops = []
        start = 0.0
        grid = np.linspace(0.0, duration, int(duration * 4) + 2)
        while True:
            ends = [t for t in grid if t > start and abs(swept(start, t)) >= 2 * math.pi]
            if not ends:
                break
            hi = ends[0]
            end = optimize.brentq(lambda t: abs(swept(start, t)) - 2 * math.pi, start, hi,
                                  xtol=1e-13, rtol=1e-15)
            solid = -math.copysign(cap, rate(start))  # clockwise seen from +e1 if rate > 0
            dynamic = integrate.quad(two_energy, start, end, epsabs=1e-13, epsrel=1e-13,
                                     limit=500)[0] / norm
            loops.append(ExactLoop(end, wrap_angle(-solid + dynamic)))
            start = end
        return loops


class AntennaAxis3Scenario(Scenario):
    """An antenna deploying so that I3 grows (2.5 -> 2.9): energy decreases, the regime
    (about axis 3) is kept and the paper's phase bounds apply."""

    name = 'antenna_axis3'
    description = 'antenna deploying, I3 growing from 2.5 to 2.9 kg m^2 (the default)'
    defaults = {'i3_start': 2.5, 'i3_end': 2.9, 'deploy_center': 60.0, 'deploy_width': 15.0}

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        s = self.settings
        t = np.asarray(t, float)
        i3 = s['i3_start'] + (s['i3_end'] - s['i3_start']) * _smoothstep(
            t, s['deploy_center'], s['deploy_width'])
        return _diag([np.full(t.shape, 1.0), np.full(t.shape, 2.0), i3])


class SeparatrixCrossingScenario(AntennaAxis3Scenario):
    """The paper's case 3: I1 and I2 constant, I3 growing fast (2.5 -> 2.99 kg m^2 within
    about a second at 16 s). Pi starts at (0.45, 0, 0.89) circling axis 1 (E 4 % above the
    separatrix energy |L|^2 / (2 I2)); the deployment drops E below it and Pi then circles
    axis 3, with Pi3 < 0, never again near its start: the loop in progress ends as an open
    arc flagged ``separatrix_crossed``, and every revolution after it is a loop."""

    name = 'separatrix_crossing'
    description = 'I3 growing fast (2.5 -> 2.99 kg m^2 at 16 s): Pi passes from axis 1 to axis 3'
    defaults = {'i3_start': 2.5, 'i3_end': 2.99, 'deploy_center': 16.0, 'deploy_width': 0.5,
                'initial_angular_velocity': [0.45, 0.0, 0.357]}


class AntennaAxis1Scenario(Scenario):
    """An antenna deploying so that I1 grows (1 -> 1.8) while spinning about axis 1: the
    motion may cross the separatrix (no a-priori control, as the paper notes)."""

    name = 'antenna_axis1'
    description = 'antenna deploying, I1 growing from 1.0 to 1.8 kg m^2'
    defaults = {'i1_start': 1.0, 'i1_end': 1.8, 'deploy_center': 60.0, 'deploy_width': 15.0,
                'initial_angular_velocity': [1.0, 0.0, 0.12]}

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        s = self.settings
        t = np.asarray(t, float)
        i1 = s['i1_start'] + (s['i1_end'] - s['i1_start']) * _smoothstep(
            t, s['deploy_center'], s['deploy_width'])
        return _diag([i1, np.full(t.shape, 2.0), np.full(t.shape, 2.5)])


class MovingMassScenario(Scenario):
    """A crew member (point mass) walking a circle inside a rigid base: I(t) and L_o(t)
    about the moving centre of mass, built from point masses (satphase.core.parts)."""

    name = 'moving_mass'
    description = 'a 0.5 kg mass circling at 0.4 m inside a 10 kg base (gyrostat)'
    defaults = {'base_mass': 10.0, 'moving_mass': 0.5, 'path_radius': 0.4, 'path_height': 0.3,
                'walk_rate': 0.3}
    default_duration = 60.0

    def _parts(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = self.settings
        t = np.asarray(t, float)
        angle = s['walk_rate'] * t
        r = s['path_radius']
        pos = np.stack([r * np.cos(angle), r * np.sin(angle), np.full(t.shape, s['path_height'])],
                       axis=-1)[:, None, :]
        vel = np.stack([-r * s['walk_rate'] * np.sin(angle), r * s['walk_rate'] * np.cos(angle),
                        np.zeros(t.shape)], axis=-1)[:, None, :]
        return pos, vel

    def _telemetry(self, t: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        pos, vel = self._parts(np.atleast_1d(t))
        return parts_telemetry([self.settings['moving_mass']], pos, vel,
                               base_mass=self.settings['base_mass'],
                               base_inertia=np.diag(_BASE_MOMENTS))

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._telemetry(t)[0]

    def internal_momentum(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._telemetry(t)[1]


class RotorScenario(Scenario):
    """A rotor along axis 3 spinning up: I constant, L_o = (0, 0, h(t)) (a gyrostat)."""

    name = 'rotor'
    description = 'rotor spinning up to 0.3 kg m^2/s along axis 3 (gyrostat)'
    defaults = {'rotor_momentum': 0.3, 'spinup_center': 40.0, 'spinup_width': 10.0,
                'rotor_axis': [0.0, 0.0, 1.0]}
    default_duration = 90.0

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        t = np.asarray(t, float)
        return _diag([np.full(t.shape, m) for m in _BASE_MOMENTS])

    def internal_momentum(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        s = self.settings
        axis = np.asarray(s['rotor_axis'], float)
        axis = axis / np.linalg.norm(axis)
        h = s['rotor_momentum'] * _smoothstep(np.atleast_1d(np.asarray(t, float)),
                                              s['spinup_center'], s['spinup_width'])
        momentum: NDArray[np.float64] = h[:, None] * axis[None, :]
        return momentum


_SCENARIOS: dict[str, type[Scenario]] = {
    cls.name: cls for cls in (RigidScenario, VibrationalScenario, AxisymmetricExpansionScenario,
                              AntennaAxis1Scenario, AntennaAxis3Scenario, MovingMassScenario,
                              RotorScenario, SeparatrixCrossingScenario)}
SCENARIO_NAMES: tuple[str, ...] = tuple(_SCENARIOS)


def scenario_class(name: str) -> type[Scenario]:
    """The scenario class ``name`` (its ``description``, ``defaults``, ``default_duration``);
    :class:`ScenarioError` if unknown."""
    try:
        return _SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario '{name}' (known: {', '.join(SCENARIO_NAMES)})") \
            from None


def scenario_settings(name: str) -> dict[str, Any]:
    """Every setting of scenario ``name`` with its default (the initial state included)."""
    return dict(make_scenario(name).settings)


def make_scenario(name: str, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """The scenario ``name`` with settings ``overrides``; :class:`ScenarioError` if unknown."""
    return scenario_class(name)(overrides)


class StoppedDeformation(Scenario):
    """``base``'s body, but its deformation stops at ``stop_time`` s: I(t) and L_o(t) keep
    their values from then on (a boom that stops halfway while the telemetry, made from
    ``base``, reports it deploying on). Same initial state as ``base``."""

    def __init__(self, base: Scenario, stop_time: float) -> None:
        # No Scenario.__init__: the settings are base's, already checked.
        self.base = base
        self.stop_time = float(stop_time)
        self.name = base.name
        self.description = f'{base.description}, deformation stopped at {stop_time:g} s'
        self.settings = base.settings

    def _held(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        held: NDArray[np.float64] = np.minimum(np.atleast_1d(np.asarray(t, float)),
                                               self.stop_time)
        return held

    def inertia(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.base.inertia(self._held(t))

    def internal_momentum(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.base.internal_momentum(self._held(t))


def measured_attitudes(scenario: Scenario, start_ns: int, duration: float, rate: float, *,
                       noise: float = 0.0, bias: Sequence[float] = (0.0, 0.0, 0.0),
                       seed: int = 1, anomaly_stop_time: float = -1.0
                       ) -> list[tuple[int, Quaternion]]:
    """A star tracker's (stamp_ns, R_meas) at ``rate`` Hz over ``duration`` s from
    ``start_ns`` (the first telemetry stamp): ``R_meas = R exp(hat b) exp(hat n_k)``, R the
    truth, b = ``bias`` (body-frame rotation vector, rad), n_k drawn per measurement with
    standard deviation ``noise`` rad per axis (numpy's default generator seeded by ``seed``).
    ``anomaly_stop_time`` >= 0: R is the truth of :class:`StoppedDeformation`."""
    return [m for block in measured_attitude_blocks(
        scenario, start_ns, duration, rate, noise=noise, bias=bias, seed=seed,
        anomaly_stop_time=anomaly_stop_time) for m in block]


def measured_attitude_blocks(scenario: Scenario, start_ns: int, duration: float, rate: float,
                             *, noise: float = 0.0, bias: Sequence[float] = (0.0, 0.0, 0.0),
                             seed: int = 1, anomaly_stop_time: float = -1.0
                             ) -> Iterator[list[tuple[int, Quaternion]]]:
    """:func:`measured_attitudes`, a block at a time (the same values; memory flat in the
    duration)."""
    count = sample_count(duration, rate, 'measured attitude: ')
    body = (scenario if anomaly_stop_time < 0
            else StoppedDeformation(scenario, anomaly_stop_time))
    rng = np.random.default_rng(seed)
    offset = quat_from_rotvec((float(bias[0]), float(bias[1]), float(bias[2])))
    for truth in body.truth_blocks(sample_stamps(count, rate, start_ns),
                                   last_sample_stamp(count, rate, start_ns)):
        draws = rng.normal(0.0, 1.0, size=(len(truth), 3)) * float(noise)
        out = []
        for state, draw in zip(truth, draws):
            error = quat_from_rotvec((float(draw[0]), float(draw[1]), float(draw[2])))
            out.append((state.stamp_ns, quat_normalize(
                quat_multiply(quat_multiply(state.attitude, offset), error))))
        yield out
