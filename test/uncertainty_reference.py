"""Attitude uncertainty (issue 22): the reference linearised error-state propagation.

The derivation is ``docs/uncertainty.md``. In short: the attitude error ``d`` is defined by
``R_true = R_pred exp(hat d)`` (body frame, rad). The estimator derives ``Pi = R^T L`` from
the attitude and the constant spatial momentum ``L``, so its error state is ``(d, q)`` with
``q = R^T dL`` (body frame, kg m^2/s), and ``dPi = Pi x d + q`` at every state. Along the
integrated trajectory

    d' = J (Pi x d + q) - omega x d + g(t),    q' = q x omega,
    g(t) = dJ(t) Pi - dv(t) = -sum_k w_k(t) J_k (dI_k omega_k(t) + dL_k),
    omega_k(t) = J_k Pi(t) - v_k,

with ``J = I^-1``, ``v = I^-1 L_o``, the interpolated rows the estimator itself uses, and
``w_k(t)`` the Lagrange weight of sample ``k`` in the stencil of the interval containing
``t`` (:func:`satphase.core.rules.lagrange_weights`, the estimator's own function).

Telemetry noise (white, independent between samples and entries) makes the state error a
linear function of all samples' noises. A sample still inside a stencil has its own
sensitivity block (the ``d`` rows, 3 x 9: its six inertia entries and three ``L_o``
components; ``q`` is untouched by telemetry noise except through the first sample when the
initial state is a body rate, whose block is 6 x 9). Once the stencils have moved past a
sample its block is folded into one 6 x 6 covariance of ``(d, q)``, propagated by the
substep's transition matrix from then on. The initial-state noise (``d0``, and the body rate
or the spatial momentum) is folded at the first state. The integrator's own per-substep error
estimate is added to the folded covariance as independent noise on ``d``.

The phase of each loop (``theta_m_sigma``, docs/uncertainty.md "The phase"): at every loop
boundary the propagator takes a snapshot ``y`` = (x, the boundary's time shift) and carries
the cross-covariance of the state with it (the folded part by the transition matrix, each
block by its snapshot rows); at the loop's end the phase's first-order error is a linear
function of the state there and of ``y``.

Input: exactly what the estimator already hands back, the committed substeps
(:data:`satphase.core.types.DenseStep`: times, R and Pi at the substep's start, and the
interval context with the stencil nodes and (J, v) values). Each substep is cut in pieces
of at most :data:`MAX_TURN` rad of body turn, each piece at Gauss-Lobatto nodes (exact two
degrees above the Lagrange weights'); classical RK4 between them, restarted from the
estimator's own Pi at every substep, gives the nominal Pi and the transition matrix; the
inputs are the Lobatto sums.

Moving into the kernel rules (what the arithmetic was written for): the work of a substep,
:meth:`UncertaintyPropagator._propagate` and the functions it calls, is scalar: floats,
fixed-size flat lists, ``range`` loops and the estimator's own rules (``lagrange_weights``,
``interpolate_rows``, ``symmetric_apply``). What is not yet in the kernel subset, and changes
on the move: (1) the blocks live in a dict keyed by the sample's stamp; in rules.py they
become a flat record ``U`` (the folded covariance's 36 floats, then one block of 54 floats
per ring slot, ``RING_CAP`` of them), indexed by the ring slot the stencil already knows
(``interval_stencil``'s first slot plus the node), the fold done where ``rules.feed``
releases the ring's oldest slot; (2) the few list comprehensions and lists of stage records
become ``Out`` buffers; (3) the Gauss-Lobatto nodes and weights, computed here with numpy at
import, become generated float literals (as ``tableaus.py`` holds the tableaus). The rule,
``uncertainty_substep(U, x, m, values, t_left, span, t_a, t_b, p, error)``, is called from
``_commit`` in ``interval_steps`` after each committed substep, so the compiled path does not
return to Python per substep, and the step's error estimate is at hand there (no re-step).

numpy is used outside the inner step only (the covariance handed out as an array).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from satphase.core import rules
from satphase.core.types import DenseStep

__all__ = ['MAX_TURN', 'StateCovariance', 'UncertaintyPropagator', 'Y_STATE']

#: Largest body turn (rad, |omega| h) of one RK4 step of the variational equations: RK4's
#: local error is ~(|omega| h)^5 / 120 relative, 3e-9 at 0.05 rad.
MAX_TURN: Final = 0.05
#: The loop snapshot's size: (d, q) at a loop boundary and the shift of its time.
Y_STATE: Final = 7


def _lobatto(n: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Gauss-Lobatto nodes and weights on [-1, 1], ``n`` nodes (exact to degree 2n - 3)."""
    legendre = np.polynomial.legendre.Legendre.basis(n - 1)
    inner = sorted(float(x) for x in legendre.deriv().roots().real)
    nodes = [-1.0] + inner + [1.0]
    weights = [2.0 / (n * (n - 1) * float(legendre(x)) ** 2) for x in nodes]
    return tuple(nodes), tuple(weights)


#: Gauss-Lobatto rules by number of nodes, up to a stencil of rules.MAX_NODES samples.
_LOBATTO: Final = {n: _lobatto(n) for n in range(2, rules.MAX_NODES // 2 + 3)}


def _inputs(jk: Sequence[float], wx: float, wy: float, wz: float, scale: float,
            g: list[float], base: int) -> None:
    """The nine input vectors ``scale * J_k e_c`` into ``g[base:base+27]``: for the six
    inertia entries (xx, xy, xz, yy, yz, zz) ``e = dI omega_k`` per unit entry, then the
    three L_o components ``e = unit vector``."""
    a, b, c, d, e, f = jk[0], jk[1], jk[2], jk[3], jk[4], jk[5]
    # columns of the symmetric J_k
    c0x, c0y, c0z = a * scale, b * scale, c * scale
    c1x, c1y, c1z = b * scale, d * scale, e * scale
    c2x, c2y, c2z = c * scale, e * scale, f * scale
    g[base] = wx * c0x
    g[base + 1] = wx * c0y
    g[base + 2] = wx * c0z
    g[base + 3] = wy * c0x + wx * c1x
    g[base + 4] = wy * c0y + wx * c1y
    g[base + 5] = wy * c0z + wx * c1z
    g[base + 6] = wz * c0x + wx * c2x
    g[base + 7] = wz * c0y + wx * c2y
    g[base + 8] = wz * c0z + wx * c2z
    g[base + 9] = wy * c1x
    g[base + 10] = wy * c1y
    g[base + 11] = wy * c1z
    g[base + 12] = wz * c1x + wy * c2x
    g[base + 13] = wz * c1y + wy * c2y
    g[base + 14] = wz * c1z + wy * c2z
    g[base + 15] = wz * c2x
    g[base + 16] = wz * c2y
    g[base + 17] = wz * c2z
    g[base + 18] = c0x
    g[base + 19] = c0y
    g[base + 20] = c0z
    g[base + 21] = c1x
    g[base + 22] = c1y
    g[base + 23] = c1z
    g[base + 24] = c2x
    g[base + 25] = c2y
    g[base + 26] = c2z


def _derivative(st: Sequence[float], y: Sequence[float], has_q: bool, gx: float, gy: float,
                gz: float) -> tuple[float, float, float, float, float, float]:
    """(d', q') of one column at a stage ``st`` = (J six entries, Pi, omega)."""
    j0, j1, j2, j3, j4, j5 = st[0], st[1], st[2], st[3], st[4], st[5]
    px, py, pz, wx, wy, wz = st[6], st[7], st[8], st[9], st[10], st[11]
    dx, dy, dz = y[0], y[1], y[2]
    # dPi = Pi x d + q
    ex = py * dz - pz * dy
    ey = pz * dx - px * dz
    ez = px * dy - py * dx
    qx = qy = qz = 0.0
    if has_q:
        qx, qy, qz = y[3], y[4], y[5]
        ex += qx
        ey += qy
        ez += qz
    # d' = J dPi - omega x d + g
    ddx = j0 * ex + j1 * ey + j2 * ez - (wy * dz - wz * dy) + gx
    ddy = j1 * ex + j3 * ey + j4 * ez - (wz * dx - wx * dz) + gy
    ddz = j2 * ex + j4 * ey + j5 * ez - (wx * dy - wy * dx) + gz
    if not has_q:
        return ddx, ddy, ddz, 0.0, 0.0, 0.0
    # q' = q x omega
    return ddx, ddy, ddz, qy * wz - qz * wy, qz * wx - qx * wz, qx * wy - qy * wx


def _column_step(stages: Sequence[Sequence[float]], h: float, y: list[float], o: int,
                 has_q: bool, g: Sequence[Sequence[float]] | None, gb: int) -> None:
    """One RK4 step of size ``h`` of the column ``y[o:o+6]`` in place; ``g[i][gb:gb+3]``
    its input at stage i (None: no input)."""
    y0 = y[o:o + 6]
    gx = gy = gz = 0.0
    s1, s2, s3, s4 = stages[0], stages[1], stages[2], stages[3]
    if g is not None:
        gx, gy, gz = g[0][gb], g[0][gb + 1], g[0][gb + 2]
    k1 = _derivative(s1, y0, has_q, gx, gy, gz)
    hh = 0.5 * h
    yt = [y0[i] + hh * k1[i] for i in range(6)]
    if g is not None:
        gx, gy, gz = g[1][gb], g[1][gb + 1], g[1][gb + 2]
    k2 = _derivative(s2, yt, has_q, gx, gy, gz)
    yt = [y0[i] + hh * k2[i] for i in range(6)]
    if g is not None:
        gx, gy, gz = g[2][gb], g[2][gb + 1], g[2][gb + 2]
    k3 = _derivative(s3, yt, has_q, gx, gy, gz)
    yt = [y0[i] + h * k3[i] for i in range(6)]
    if g is not None:
        gx, gy, gz = g[3][gb], g[3][gb + 1], g[3][gb + 2]
    k4 = _derivative(s4, yt, has_q, gx, gy, gz)
    h6 = h / 6.0
    for i in range(6 if has_q else 3):
        y[o + i] = y0[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


class StateCovariance(NamedTuple):
    """The covariances at one state: ``covariance``, Cov(d, dPi) (36 floats, row-major;
    rad, kg m^2/s); ``angular_velocity``, Cov(d omega_B) (9 floats, (rad/s)^2)."""

    stamp_ns: int
    covariance: list[float]
    angular_velocity: list[float]


class _Block:
    """One source's sensitivity: ``cols`` flat, six floats (d, q) per input column."""

    __slots__ = ('fields', 'cols', 'ncols', 'has_q', 'variances', 'index', 'yrows')

    def __init__(self, fields: Sequence[float], ncols: int, has_q: bool,
                 variances: Sequence[float]) -> None:
        self.fields = tuple(fields)      # the sample's (J, v) (9), or () for the initial state
        self.cols = [0.0] * (6 * ncols)
        self.ncols = ncols
        self.has_q = has_q
        self.variances = tuple(variances)
        self.index = -1                  # the sample's index in the run
        #: d y / d(input) of the loop snapshot y (:meth:`UncertaintyPropagator._snapshot`),
        #: Y_STATE floats per input column; None: the source came after the snapshot.
        self.yrows: list[float] | None = None


def _skew_apply(p: Sequence[float], y: Sequence[float]) -> tuple[float, float, float]:
    return (p[1] * y[2] - p[2] * y[1], p[2] * y[0] - p[0] * y[2], p[0] * y[1] - p[1] * y[0])


class UncertaintyPropagator:
    """Covariance of the attitude error ``d`` and of ``dPi`` along one estimator run.

    Parameters (issue 22's five noise levels, 1-sigma): ``inertia_noise`` (kg m^2, each of
    the six entries of each sample), ``internal_momentum_noise`` (kg m^2/s, each L_o
    component), ``initial_attitude_sigma`` (rad per body axis), and the initial state's:
    ``initial_angular_velocity_sigma`` (rad/s per body axis) when ``body_rate_start`` (the
    estimator's ``initial_angular_velocity`` given), else ``angular_momentum_sigma`` (kg m^2/s
    per inertial component of ``angular_momentum``). ``integration_error``: add each
    substep's error estimate (re-stepped from the context) as independent noise on ``d``.
    ``keep_sensitivities``: never fold; every source keeps its own block (tests).
    ``interpolation_order``: the estimator's (when a sample can no longer be used; a smaller
    one is refused when a folded sample comes back, a larger one only folds later).

    Feed :meth:`add` with every accepted feed's ``substeps`` in order. It returns, for each
    interval end reached (a state's stamp), a :class:`StateCovariance`: Cov(d, dPi) and
    Cov(d omega_B).
    """

    def __init__(self, inertia_noise: float = 0.0, internal_momentum_noise: float = 0.0,
                 initial_attitude_sigma: float = 0.0, initial_angular_velocity_sigma: float = 0.0,
                 angular_momentum_sigma: float = 0.0, *, body_rate_start: bool = True,
                 interpolation_order: int = 8,
                 integration_error: bool = True, keep_sensitivities: bool = False) -> None:
        self.inertia_noise = float(inertia_noise)
        self.internal_momentum_noise = float(internal_momentum_noise)
        self.initial_attitude_sigma = float(initial_attitude_sigma)
        self.initial_angular_velocity_sigma = float(initial_angular_velocity_sigma)
        self.angular_momentum_sigma = float(angular_momentum_sigma)
        self.body_rate_start = body_rate_start
        self.integration_error = integration_error
        self.keep_sensitivities = keep_sensitivities
        self.interpolation_order = int(interpolation_order)
        self._sample_variances = (self.inertia_noise ** 2,) * 6 \
            + (self.internal_momentum_noise ** 2,) * 3
        self.reset()

    def reset(self) -> None:
        """Forget the run."""
        self.origin_ns: int | None = None
        self.time = 0.0
        self.momentum = (0.0, 0.0, 0.0)     # nominal Pi at ``time`` (RK4's, between states)
        self._folded = [0.0] * 36           # covariance of (d, q)
        self._active: dict[int, _Block] = {}
        self._kept: dict[int | str, _Block] = {}    # keep_sensitivities: folded sources
        self._fold_horizon = -1             # newest folded sample key (ns since origin)
        self._newest = -1                   # newest sample key seen
        self._count = 0                     # samples seen (the next one's index)
        self._state_key = -1                # the newest state's sample key
        #: Sum of the squared per-substep error estimates added so far (rad^2).
        self.integration_variance = 0.0
        self.substeps = 0
        # The loop snapshot y = (x, z) at the last loop boundary: x = (d, q) there, z the
        # shift of that boundary's time (s; 0 at the run's start and after an open arc):
        # Var(y) (Y_STATE^2, row-major), Cov(folded part of x now, y) (6 x Y_STATE,
        # row-major), and Pi, Pi' and omega there (nominal).
        self._yvar: list[float] | None = None
        self._cross: list[float] | None = None
        self._boundary: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None \
            = None
        #: theta_m_sigma (rad) of the loops ended so far, by end stamp (ns): take them with
        #: :meth:`take_loop_sigmas`.
        self.loop_sigmas: dict[int, float] = {}

    # ------------------------------------------------------------------ the run's start
    def _start(self, step: DenseStep) -> None:
        t_a, _t_b, quat, pi, context = step
        if t_a != 0.0:
            raise ValueError('the first substep of a run must start at its first sample')
        origin_ns, t_left, span, nodes, values = context[0], context[1], context[2], \
            context[3], context[4]
        self.reset()
        self.origin_ns = origin_ns
        self.momentum = (pi[0], pi[1], pi[2])
        key = self._key(t_left, span, 0.0)
        j = list(nodes).index(0.0) if key == 0 else -1
        if key != 0 or j < 0:
            raise ValueError('the first substep has no node at the first sample')
        f0 = [values[9 * j + i] for i in range(9)]
        jm = f0[:6]
        omega0 = rules.symmetric_apply(jm, pi)
        omega0 = (omega0[0] - f0[6], omega0[1] - f0[7], omega0[2] - f0[8])
        s_att = self.initial_attitude_sigma ** 2
        init = _Block((), 6, True, (s_att,) * 3 + (
            (self.initial_angular_velocity_sigma if self.body_rate_start
             else self.angular_momentum_sigma) ** 2,) * 3)
        c = init.cols
        x, y, z, w = quat
        for i in range(3):
            e = [0.0, 0.0, 0.0]
            e[i] = 1.0
            c[6 * i + i] = 1.0      # d0 column: d = e_i
            if self.body_rate_start:
                # q0 = R0^T dL = d0 x Pi0 + I0 domega0 (+ dI0 omega0 + dLo0: sample 0's block)
                qx, qy, qz = _skew_apply(e, pi)
                c[6 * i + 3], c[6 * i + 4], c[6 * i + 5] = qx, qy, qz
                col = rules.symmetric_apply(_inverse(jm), e)
            else:
                # q0 = R0^T dL (the spatial momentum is given)
                col = rules.quat_rotate((-x, -y, -z, w), e)
            c[6 * (3 + i) + 3], c[6 * (3 + i) + 4], c[6 * (3 + i) + 5] = col
        self._retire('initial', init)
        self._context = (nodes, len(nodes), [values[i] for i in range(9 * len(nodes))],
                         t_left, span)
        block = self._new_block(0, f0)
        if self.body_rate_start:
            # Pi0 = I0 omega0 + Lo0 takes sample 0's own noise: q0 += dI0 omega0 + dLo0
            e_cols = _entry_vectors(omega0)
            for k in range(9):
                block.cols[6 * k + 3:6 * k + 6] = e_cols[3 * k:3 * k + 3]
            block.has_q = True
        self._snapshot_at(0.0, None, None)

    def _new_block(self, key: int, fields: Sequence[float]) -> _Block:
        if key <= self._newest:
            raise ValueError(f'sample at {key} ns since the origin is in a stencil after newer '
                             'ones, or back after it was folded (interpolation_order below '
                             "the estimator's?)")
        block = _Block(fields, 9, False, self._sample_variances)
        block.index = self._count
        self._count += 1
        self._newest = key
        self._active[key] = block
        return block

    def _key(self, t_left: float, span: float, x: float) -> int:
        return int(round((t_left + x * span) * 1e9))

    # ------------------------------------------------------------------ folding
    def _retire(self, key: int | str, block: _Block) -> None:
        if self.keep_sensitivities:
            self._kept[key] = block
            return
        _accumulate(self._folded, block)
        if self._cross is not None and block.yrows is not None:
            _add_cross(self._cross, block)

    # ------------------------------------------------------------------ the substeps
    def add(self, substeps: Iterable[DenseStep],
            loop_ends: Sequence[tuple[int, bool]] = ()) -> list[StateCovariance]:
        """Propagate over committed substeps; a :class:`StateCovariance` at each interval end
        (a state's stamp) and at the run's first sample. ``loop_ends``: (end stamp ns, a
        closed loop (else an open arc)) of the events ending inside these substeps, in order:
        each loop's theta_m_sigma goes to :attr:`loop_sigmas`."""
        out: list[StateCovariance] = []
        pending = list(loop_ends)
        for step in substeps:
            origin_ns = step[4][0]
            if origin_ns != self.origin_ns:
                out.append(self.begin(step))
            assert self.origin_ns is not None
            cuts = []
            # (a stamp rounds the end's time to the ns: 1 ns of slack)
            while pending and (pending[0][0] - self.origin_ns) * 1e-9 <= step[1] + 1e-9:
                end_ns, closed = pending.pop(0)
                cuts.append((min(step[1], max(step[0], (end_ns - self.origin_ns) * 1e-9)),
                             end_ns, closed))
            self._substep(step, cuts)
            t_left, span = step[4][1], step[4][2]
            if abs(step[1] - (t_left + span)) <= 1e-9 * span:
                assert self.origin_ns is not None
                self._state_key = self._key(t_left, span, 1.0)
                out.append(self._state(self.origin_ns + self._state_key))
        for end_ns, closed in pending:
            # (not met: an event ends inside its result's substeps) at the time reached
            if self._boundary is not None:
                self._loop_end(self.time, end_ns, closed)
        return out

    def begin(self, step: DenseStep) -> StateCovariance:
        """Start a run at its first substep (without propagating over it): the covariances
        at its first sample. :meth:`add` calls it when a substep's run is new."""
        self._start(step)
        self._state_key = 0
        return self._state(step[4][0])

    def _state(self, stamp_ns: int) -> StateCovariance:
        return StateCovariance(stamp_ns, self.covariance_flat(),
                               self.angular_velocity_covariance_flat())

    def take_loop_sigmas(self) -> dict[int, float]:
        """The theta_m_sigma (rad) of the loops ended since the last call, by end stamp."""
        sigmas, self.loop_sigmas = self.loop_sigmas, {}
        return sigmas

    def _substep(self, step: DenseStep,
                 cuts: Sequence[tuple[float, int, bool]] = ()) -> None:
        t_a, t_b, _quat, pi, context = step
        (_origin, t_left, span, nodes, values, step_function, stage_nodes, _spatial, norm,
         stage_rows) = context
        if abs(t_a - self.time) > 1e-9 * max(1.0, abs(t_a)):
            raise ValueError(f'substeps must be consecutive: {t_a} s after {self.time} s')
        m = len(nodes)
        keys = [self._key(t_left, span, x) for x in nodes]
        for j in range(m):      # new samples: newer than every sample seen (stencils slide)
            if keys[j] not in self._active:
                self._new_block(keys[j], [values[9 * j + i] for i in range(9)])
        # A stencil is the newest interpolation_order samples up to the interval's end (or
        # after it, by the look-ahead; the last ones at the stream's end), less those a gap
        # trims: no later stencil reaches back past index(end) - order + 1. Older samples
        # outside this stencil are folded (a trimmed stencil may leave out samples the next
        # ones use again, so being outside one stencil is not enough).
        right = self._active.get(self._key(t_left, span, 1.0))
        if right is None:
            raise ValueError('the interval end is not a node of its stencil')
        limit = right.index - self.interpolation_order + 1
        inside = set(keys)
        for key in [k for k, b in self._active.items() if b.index < limit and k not in inside]:
            self._retire(key, self._active.pop(key))
            self._fold_horizon = max(self._fold_horizon, key)
        h = t_b - t_a
        if h > 0.0:
            f = [values[9 * j + i] for j in range(m) for i in range(9)]
            self._context = (nodes, m, f, t_left, span)
            index = {k: j for j, k in enumerate(keys)}
            p: tuple[float, float, float] = (pi[0], pi[1], pi[2])
            start = t_a
            for t_cut, end_ns, closed in cuts:
                if t_cut > start:
                    p = self._propagate(start, t_cut, p, index)
                    start = t_cut
                self.momentum = p
                self._loop_end(t_cut, end_ns, closed)
            if t_b > start:
                p = self._propagate(start, t_b, p, index)
            self.momentum = p
        self.time = t_b
        self.substeps += 1
        if self.integration_error and h > 0.0:
            err = _step_error(step)
            var = err * err
            self.integration_variance += var
            for i in range(3):
                self._folded[7 * i] += var

    # ------------------------------------------------------------------ one substep
    def _rows(self, times: Sequence[float]) -> tuple[list[float], list[float]]:
        """(W, rows): the stencil's Lagrange weights (rules.lagrange_weights, the
        estimator's) and the interpolated (J, v) rows at ``times`` (s since the origin)."""
        nodes, m, f, t_left, span = self._context
        n = len(times)
        W = [0.0] * (n * m)
        rows = [0.0] * (9 * n)
        rules.lagrange_weights(nodes, m, [(t - t_left) / span for t in times], n, W)
        rules.interpolate_rows(W, m, n, f, rows)
        return W, rows

    def _propagate(self, ta: float, tb: float, p: tuple[float, float, float],
                   index: dict[int, int]) -> tuple[float, float, float]:
        """Every block, the kept ones and the folded covariance from ta to tb, in pieces that
        turn the body at most MAX_TURN (:meth:`_piece`); returns the nominal Pi at tb."""
        _W, rows = self._rows((ta,))
        wx, wy, wz = rules.symmetric_apply(rows, p)
        rate = math.sqrt((wx - rows[6]) ** 2 + (wy - rows[7]) ** 2 + (wz - rows[8]) ** 2)
        n = max(1, int(math.ceil(rate * (tb - ta) / MAX_TURN)))
        pi = p
        for i in range(n):
            a = ta + (tb - ta) * i / n
            b = ta + (tb - ta) * (i + 1) / n if i + 1 < n else tb
            pi = self._piece(a, b, pi, index)
        return pi

    def _piece(self, ta: float, tb: float, p: tuple[float, float, float],
               index: dict[int, int]) -> tuple[float, float, float]:
        """Every block, the kept ones and the folded covariance from ta to tb; returns the
        nominal Pi at tb.

        The piece is cut at n = (m + 5) // 2 Gauss-Lobatto nodes s_0 = ta < ... <
        s_{n-1} = tb, exact to degree 2n - 3 >= m + 1: the Lagrange weights' degree m - 1
        and two more for the rest of the integrand, which turns with the body (with none
        spare, order 4 at 1 Hz missed by 3e-6). RK4 between the nodes (split further past
        MAX_TURN) gives the nominal Pi and the transition matrix Phi(s_g, ta) of (d, q).
        Then, per sample k of the stencil, S_k(tb) = Phi(tb, ta) [S_k(ta) + sum_g c_g
        Phi_dd(s_g, ta)^-1 g_k(s_g)], with g_k the input per unit of the sample's nine
        values (the q rows have no input; Phi's q-to-d block carries the rest)."""
        h = tb - ta
        m = self._context[1]
        xs, cs = _LOBATTO[(m + 5) // 2]
        n = len(xs)
        knots = [ta + 0.5 * h * (1.0 + x) for x in xs]
        knots[0], knots[n - 1] = ta, tb
        times = [0.0] * (2 * n - 1)
        for g in range(n):
            times[2 * g] = knots[g]
            if g + 1 < n:
                times[2 * g + 1] = 0.5 * (knots[g] + knots[g + 1])
        W, rows = self._rows(times)
        phi = [0.0] * 36
        for c in range(6):
            phi[7 * c] = 1.0
        inverses: list[tuple[float, ...]] = [(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)]
        momenta = [p]
        pi = p
        for g in range(n - 1):
            t0, t1 = knots[g], knots[g + 1]
            r0 = rows[18 * g:18 * g + 9]
            wx, wy, wz = rules.symmetric_apply(r0, pi)
            rate = math.sqrt((wx - r0[6]) ** 2 + (wy - r0[7]) ** 2 + (wz - r0[8]) ** 2)
            split = max(1, int(math.ceil(rate * (t1 - t0) / MAX_TURN)))
            for i in range(split):
                a = t0 + (t1 - t0) * i / split
                b = t0 + (t1 - t0) * (i + 1) / split if i + 1 < split else t1
                if split == 1:
                    stage_rows = rows[18 * g:18 * g + 27]
                else:
                    _w, stage_rows = self._rows((a, 0.5 * (a + b), b))
                stages, pi = _stages(stage_rows, b - a, pi)
                for c in range(6):
                    _column_step(stages, b - a, phi, 6 * c, True, None, 0)
            momenta.append(pi)
            inverses.append(_inverse3(phi))
        _congruence(self._folded, phi)
        if self._cross is not None:
            _left_apply(phi, self._cross)
        for key, block in self._active.items():
            j = index.get(key, -1)
            if j >= 0:
                _add_inputs(block, j, m, W, momenta, inverses, cs, 0.5 * h)
            _apply(phi, block)
        for block in self._kept.values():
            _apply(phi, block)
        return pi

    # ------------------------------------------------------------------ loops
    def _joint(self) -> list[float]:
        """Cov(d, q) now (36 floats, row-major)."""
        pq = list(self._folded)
        for block in self._active.values():
            _accumulate(pq, block)
        for block in self._kept.values():
            _accumulate(pq, block)
        return pq

    def _blocks_with_y(self) -> list[_Block]:
        return [b for b in (*self._active.values(), *self._kept.values())
                if b.yrows is not None]

    def _nominal_at(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...],
                                             tuple[float, ...]]:
        """(Pi, Pi', omega) nominal at ``t`` inside the current substep."""
        _w, rows = self._rows((t,))
        pi = self.momentum
        jx, jy, jz = rules.symmetric_apply(rows, pi)
        omega = (jx - rows[6], jy - rows[7], jz - rows[8])
        return tuple(pi), _skew_apply(pi, omega), omega

    def _loop_end(self, t: float, end_ns: int, closed: bool) -> None:
        """A loop boundary at ``t`` (s since the origin): the ended loop's theta_m_sigma
        (closed loops: ``loop_sigmas``), then the new snapshot. docs/uncertainty.md: with d,
        dPi the perturbations the noise makes (the propagated x), dt the shift of a boundary,
        d theta = n . (d2 - d1) + (omega2 . n) dt2 - (omega1 . n) dt1, n = Pi1 / |Pi1|, and
        dt2 = -(dPi2 - dPi1 - Pi1' dt1) . Pi2' / |Pi2'|^2 (the return of Pi to Pi1)."""
        assert self._boundary is not None and self._yvar is not None
        pi2, v2, w2 = self._nominal_at(t)
        if not closed:     # an open arc ends at a time the noise does not move (to first order)
            self._snapshot_at(t, None, None)
            return
        pi1, v1, w1 = self._boundary
        norm = math.sqrt(pi1[0] ** 2 + pi1[1] ** 2 + pi1[2] ** 2)
        n = np.array(pi1) / norm
        vv = float(np.dot(v2, v2))
        t2 = np.array(_to_momentum(pi2)).reshape(6, 6)[3:]     # dPi = t2 (d, q)
        t1 = np.array(_to_momentum(pi1)).reshape(6, 6)[3:]
        alpha = -(t2.T @ np.array(v2)) / vv                    # dt2 on x2
        beta = np.concatenate([(t1.T @ np.array(v2)) / vv,     # dt2 on y1 = (x1, dt1)
                               [float(np.dot(v2, v1)) / vv]])
        a, b = float(np.dot(w2, n)), float(np.dot(w1, n))
        # (the propagated x is the perturbation: R_noisy = R exp(hat d), the twist gains n.d)
        gx = a * alpha
        gx[:3] += n
        gy = a * beta
        gy[:3] -= n
        gy[6] -= b
        p = np.array(self._joint()).reshape(6, 6)
        c = self._cross_now()
        v = np.array(self._yvar).reshape(Y_STATE, Y_STATE)
        var = float(gx @ p @ gx + 2.0 * gx @ c @ gy + gy @ v @ gy)
        self.loop_sigmas[end_ns] = math.sqrt(max(var, 0.0))
        self._snapshot_at(t, alpha, beta)

    def _cross_now(self) -> npt.NDArray[np.float64]:
        """Cov(x now, y) (6 x Y_STATE)."""
        assert self._cross is not None
        c = list(self._cross)
        for block in self._blocks_with_y():
            _add_cross(c, block)
        return np.array(c).reshape(6, Y_STATE)

    def _snapshot_at(self, t: float, alpha: npt.NDArray[np.float64] | None,
                     beta: npt.NDArray[np.float64] | None) -> None:
        """The snapshot y = (x, z) here, z = alpha . x + beta . y_previous (None: z = 0)."""
        p = np.array(self._joint()).reshape(6, 6)
        pf = np.array(self._folded).reshape(6, 6)
        var = np.zeros((Y_STATE, Y_STATE))
        var[:6, :6] = p
        cross = np.zeros((6, Y_STATE))
        cross[:, :6] = pf
        blocks = [*self._active.values(), *self._kept.values()]
        z_rows: list[npt.NDArray[np.float64]] = []
        if alpha is not None and beta is not None:
            c = self._cross_now()
            v = np.array(self._yvar).reshape(Y_STATE, Y_STATE)
            cz = p @ alpha + c @ beta
            var[:6, 6] = var[6, :6] = cz
            var[6, 6] = alpha @ p @ alpha + 2.0 * alpha @ c @ beta + beta @ v @ beta
            assert self._cross is not None
            cross[:, 6] = pf @ alpha + np.array(self._cross).reshape(6, Y_STATE) @ beta
            for block in blocks:
                s = np.array(block.cols).reshape(block.ncols, 6)
                z = s @ alpha
                if block.yrows is not None:
                    z = z + np.array(block.yrows).reshape(block.ncols, Y_STATE) @ beta
                z_rows.append(z)
        for k, block in enumerate(blocks):
            rows = np.zeros((block.ncols, Y_STATE))
            rows[:, :6] = np.array(block.cols).reshape(block.ncols, 6)
            if z_rows:
                rows[:, 6] = z_rows[k]
            block.yrows = rows.ravel().tolist()
        self._yvar = var.ravel().tolist()
        self._cross = cross.ravel().tolist()
        self._boundary = self._nominal_at(t)

    # ------------------------------------------------------------------ results
    def covariance_flat(self) -> list[float]:
        """Cov(d, dPi) now (36 floats, row-major; rad, kg m^2/s)."""
        return _congruence_out(self._joint(), _to_momentum(self.momentum))

    def angular_velocity_covariance_flat(self) -> list[float]:
        """Cov(d omega) at the newest state (9 floats, row-major, (rad/s)^2): the estimator's
        omega_B = J_n Pi - v_n takes the state's dPi and the newest sample n's own noise,
        correlated with the state through that sample's block:
        d omega = A (d, q) + B n_n, A = J_n [hat(Pi), 1], B = -J_n [dI omega_n | dL_o]."""
        right = self._active.get(self._state_key)
        if right is None:
            raise ValueError('no state yet')
        a = _omega_map(right.fields, self.momentum)
        pq = self._joint()
        out = [0.0] * 9
        for r in range(3):      # A P A^T
            for c in range(r, 3):
                acc = 0.0
                for i in range(6):
                    row = 0.0
                    for k in range(6):
                        row += pq[6 * i + k] * a[6 * c + k]
                    acc += a[6 * r + i] * row
                out[3 * r + c] = acc
        # the sample's own block: + Y Sigma Y^T - (A S) Sigma (A S)^T, Y = A S + B
        y, own = _omega_columns(right, a, self.momentum)
        for col in range(9):
            var = right.variances[col]
            for r in range(3):
                for c in range(r, 3):
                    out[3 * r + c] += var * (y[3 * col + r] * y[3 * col + c]
                                             - own[3 * col + r] * own[3 * col + c])
        for r in range(3):
            for c in range(r):
                out[3 * r + c] = out[3 * c + r]
        return out

    def angular_velocity_sensitivity(self, source: int | str) -> npt.NDArray[np.float64]:
        """d omega / d(input) at the newest state, 3 x K (``source`` as :meth:`sensitivity`)."""
        right = self._active.get(self._state_key)
        if right is None:
            raise ValueError('no state yet')
        a = np.array(_omega_map(right.fields, self.momentum)).reshape(3, 6)
        t = np.array(_to_momentum(self.momentum)).reshape(6, 6)
        # sensitivity() is in (d, dPi): back to (d, q)
        out: npt.NDArray[np.float64] = a @ np.linalg.solve(t, self.sensitivity(source))
        assert self.origin_ns is not None
        if not isinstance(source, str) and source - self.origin_ns == self._state_key:
            y, own = _omega_columns(right, _omega_map(right.fields, self.momentum),
                                    self.momentum)
            out = out + (np.array(y) - np.array(own)).reshape(9, 3).T
        return out

    def covariance(self) -> npt.NDArray[np.float64]:
        """Cov(d, dPi) now, a 6 x 6 array."""
        return np.array(self.covariance_flat()).reshape(6, 6)

    def sensitivity(self, source: int | str) -> npt.NDArray[np.float64]:
        """d(d, dPi)/d(input) now, 6 x K: ``source`` a sample's stamp (ns; K = 9: its six
        inertia entries then L_o) or 'initial' (K = 6: the body-frame initial attitude's
        rotation vector, then the body rate or the spatial momentum). The sensitivities of
        folded sources are kept only with ``keep_sensitivities``; a sample no stencil has
        used yet has none."""
        if isinstance(source, str):
            block = self._kept[source]
        else:
            assert self.origin_ns is not None
            key = source - self.origin_ns
            if key in self._active:
                block = self._active[key]
            elif key in self._kept:
                block = self._kept[key]
            elif key > self._fold_horizon:
                return np.zeros((6, 9))     # in no stencil yet
            else:
                raise KeyError(f'sample at {source} ns: folded (keep_sensitivities is off)')
        cols = np.array(block.cols).reshape(block.ncols, 6).T
        t = np.array(_to_momentum(self.momentum)).reshape(6, 6)
        out: npt.NDArray[np.float64] = t @ cols
        return out


def _add_cross(cross: list[float], block: _Block) -> None:
    """cross (6 x Y_STATE, row-major) += S Sigma Y^T of a block (its columns S, its
    snapshot rows Y)."""
    y = block.yrows
    assert y is not None
    cols = block.cols
    for c in range(block.ncols):
        var = block.variances[c]
        if var == 0.0:
            continue
        for r in range(6):
            sr = var * cols[6 * c + r]
            if sr == 0.0:
                continue
            for j in range(Y_STATE):
                cross[Y_STATE * r + j] += sr * y[Y_STATE * c + j]


def _left_apply(phi: Sequence[float], cross: list[float]) -> None:
    """cross <- Phi cross in place (Phi column-major, cross 6 x Y_STATE row-major)."""
    out = [0.0] * (6 * Y_STATE)
    for r in range(6):
        for j in range(Y_STATE):
            acc = 0.0
            for k in range(6):
                acc += phi[6 * k + r] * cross[Y_STATE * k + j]
            out[Y_STATE * r + j] = acc
    cross[:] = out


def _omega_map(fields: Sequence[float], pi: Sequence[float]) -> list[float]:
    """A (3 x 6, row-major): d omega = J (Pi x d + q) = A (d, q), J the sample's."""
    j = fields
    px, py, pz = pi[0], pi[1], pi[2]
    out = [0.0] * 18
    for r in range(3):
        # row r of J (symmetric: its column r)
        if r == 0:
            jr = (j[0], j[1], j[2])
        elif r == 1:
            jr = (j[1], j[3], j[4])
        else:
            jr = (j[2], j[4], j[5])
        # (J hat(Pi))[r][c] = (J (Pi x e_c))[r]
        out[6 * r] = jr[1] * pz - jr[2] * py
        out[6 * r + 1] = jr[2] * px - jr[0] * pz
        out[6 * r + 2] = jr[0] * py - jr[1] * px
        out[6 * r + 3], out[6 * r + 4], out[6 * r + 5] = jr
    return out


def _omega_columns(block: _Block, a: Sequence[float], pi: Sequence[float]
                   ) -> tuple[list[float], list[float]]:
    """(Y = A S + B, A S) of a sample's block, 9 columns of 3 floats each, flat."""
    fk = block.fields
    wx, wy, wz = rules.symmetric_apply(fk, pi)
    b = [0.0] * 27
    _inputs(fk, wx - fk[6], wy - fk[7], wz - fk[8], -1.0, b, 0)
    own = [0.0] * 27
    for col in range(9):
        y = block.cols[6 * col:6 * col + 6]
        for r in range(3):
            acc = 0.0
            for k in range(6):
                acc += a[6 * r + k] * y[k]
            own[3 * col + r] = acc
    return [own[i] + b[i] for i in range(27)], own


def _stages(rows: Sequence[float], h: float, p: Sequence[float]
            ) -> tuple[list[list[float]], tuple[float, float, float]]:
    """RK4's four stages of size ``h`` of the nominal Pi from ``p``, each as (J six entries,
    Pi, omega), over the (J, v) ``rows`` at the step's start, middle and end; and Pi at its
    end."""
    stages: list[list[float]] = []
    ks: list[tuple[float, float, float]] = []
    for i in range(4):
        point = (0, 1, 1, 2)[i]
        if i == 0:
            pi = (p[0], p[1], p[2])
        else:
            frac = 1.0 if i == 3 else 0.5
            k = ks[i - 1]
            pi = (p[0] + frac * h * k[0], p[1] + frac * h * k[1], p[2] + frac * h * k[2])
        r = rows[9 * point:9 * point + 9]
        jx, jy, jz = rules.symmetric_apply(r, pi)
        wx, wy, wz = jx - r[6], jy - r[7], jz - r[8]
        stages.append([r[0], r[1], r[2], r[3], r[4], r[5], pi[0], pi[1], pi[2], wx, wy, wz])
        ks.append(_skew_apply(pi, (wx, wy, wz)))
    h6 = h / 6.0
    return stages, (p[0] + h6 * (ks[0][0] + 2.0 * ks[1][0] + 2.0 * ks[2][0] + ks[3][0]),
                    p[1] + h6 * (ks[0][1] + 2.0 * ks[1][1] + 2.0 * ks[2][1] + ks[3][1]),
                    p[2] + h6 * (ks[0][2] + 2.0 * ks[1][2] + 2.0 * ks[2][2] + ks[3][2]))


def _inverse3(phi: Sequence[float]) -> tuple[float, ...]:
    """The inverse of Phi's d-to-d block (Phi column-major, six floats a column), row-major
    (nine floats)."""
    a, b, c = phi[0], phi[6], phi[12]
    d, e, f = phi[1], phi[7], phi[13]
    g, h, i = phi[2], phi[8], phi[14]
    c00, c01, c02 = e * i - f * h, c * h - b * i, b * f - c * e
    det = a * c00 + b * (f * g - d * i) + c * (d * h - e * g)
    inv = 1.0 / det
    return (c00 * inv, c01 * inv, c02 * inv,
            (f * g - d * i) * inv, (a * i - c * g) * inv, (c * d - a * f) * inv,
            (d * h - e * g) * inv, (b * g - a * h) * inv, (a * e - b * d) * inv)


def _add_inputs(block: _Block, j: int, m: int, W: Sequence[float],
                momenta: Sequence[Sequence[float]], inverses: Sequence[Sequence[float]],
                cs: Sequence[float], half: float) -> None:
    """block d rows += sum_g c_g Phi_dd(s_g, ta)^-1 g_k(s_g), the sample being node ``j``
    of the stencil (weights W at the knots: every other point)."""
    fk = block.fields
    j0, j1, j2, j3, j4, j5 = fk[0], fk[1], fk[2], fk[3], fk[4], fk[5]
    cols = block.cols
    for g in range(len(cs)):
        w = W[2 * g * m + j]
        if w == 0.0:
            continue
        scale = -half * cs[g] * w
        pi = momenta[g]
        v = inverses[g]
        # omega_k = J_k Pi - v_k at the knot
        ox = j0 * pi[0] + j1 * pi[1] + j2 * pi[2] - fk[6]
        oy = j1 * pi[0] + j3 * pi[1] + j4 * pi[2] - fk[7]
        oz = j2 * pi[0] + j4 * pi[1] + j5 * pi[2] - fk[8]
        # U = scale V J_k (row-major), then its action on the nine unit inputs
        u00 = scale * (v[0] * j0 + v[1] * j1 + v[2] * j2)
        u01 = scale * (v[0] * j1 + v[1] * j3 + v[2] * j4)
        u02 = scale * (v[0] * j2 + v[1] * j4 + v[2] * j5)
        u10 = scale * (v[3] * j0 + v[4] * j1 + v[5] * j2)
        u11 = scale * (v[3] * j1 + v[4] * j3 + v[5] * j4)
        u12 = scale * (v[3] * j2 + v[4] * j4 + v[5] * j5)
        u20 = scale * (v[6] * j0 + v[7] * j1 + v[8] * j2)
        u21 = scale * (v[6] * j1 + v[7] * j3 + v[8] * j4)
        u22 = scale * (v[6] * j2 + v[7] * j4 + v[8] * j5)
        # e of each input (dI omega per unit entry xx, xy, xz, yy, yz, zz; then dL_o)
        cols[0] += u00 * ox
        cols[1] += u10 * ox
        cols[2] += u20 * ox
        cols[6] += u00 * oy + u01 * ox
        cols[7] += u10 * oy + u11 * ox
        cols[8] += u20 * oy + u21 * ox
        cols[12] += u00 * oz + u02 * ox
        cols[13] += u10 * oz + u12 * ox
        cols[14] += u20 * oz + u22 * ox
        cols[18] += u01 * oy
        cols[19] += u11 * oy
        cols[20] += u21 * oy
        cols[24] += u01 * oz + u02 * oy
        cols[25] += u11 * oz + u12 * oy
        cols[26] += u21 * oz + u22 * oy
        cols[30] += u02 * oz
        cols[31] += u12 * oz
        cols[32] += u22 * oz
        cols[36] += u00
        cols[37] += u10
        cols[38] += u20
        cols[42] += u01
        cols[43] += u11
        cols[44] += u21
        cols[48] += u02
        cols[49] += u12
        cols[50] += u22


def _apply(phi: Sequence[float], block: _Block) -> None:
    """block columns <- Phi columns (Phi column-major; q rows only where the block has them)."""
    cols = block.cols
    rows = 6 if block.has_q else 3
    for c in range(block.ncols):
        y = cols[6 * c:6 * c + 6]
        for r in range(6 if block.has_q else 3):
            acc = 0.0
            for k in range(rows):
                acc += phi[6 * k + r] * y[k]
            cols[6 * c + r] = acc


def _inverse(j: Sequence[float]) -> tuple[float, float, float, float, float, float]:
    return rules.symmetric_inverse(j)


def _entry_vectors(omega: Sequence[float]) -> list[float]:
    """The nine vectors dI omega (per unit inertia entry) and dL_o (unit vectors), flat."""
    g = [0.0] * 27
    _inputs((1.0, 0.0, 0.0, 1.0, 0.0, 1.0), omega[0], omega[1], omega[2], 1.0, g, 0)
    return g


def _accumulate(pq: list[float], block: _Block) -> None:
    """pq += S Sigma S^T for a block's columns S and its input variances Sigma."""
    cols = block.cols
    rows = 6 if block.has_q else 3
    for c in range(block.ncols):
        var = block.variances[c]
        if var == 0.0:
            continue
        y = cols[6 * c:6 * c + 6]
        for a in range(rows):
            ya = var * y[a]
            pq[7 * a] += ya * y[a]
            for b in range(a + 1, rows):
                term = ya * y[b]
                pq[6 * a + b] += term
                pq[6 * b + a] += term


def _congruence(p: list[float], phi: Sequence[float]) -> None:
    """p <- Phi p Phi^T in place; ``phi`` column-major (column c at phi[6c:6c+6])."""
    # a = Phi p: a[r][c] = sum_k Phi[r][k] p[k][c]
    a = [0.0] * 36
    for r in range(6):
        for c in range(6):
            acc = 0.0
            for k in range(6):
                acc += phi[6 * k + r] * p[6 * k + c]
            a[6 * r + c] = acc
    for r in range(6):      # symmetric by construction: the upper triangle, mirrored
        for c in range(r, 6):
            acc = 0.0
            for k in range(6):
                acc += a[6 * r + k] * phi[6 * k + c]
            p[6 * r + c] = acc
            p[6 * c + r] = acc


def _to_momentum(pi: Sequence[float]) -> list[float]:
    """T (6 x 6, row-major) with (d, dPi) = T (d, q): dPi = Pi x d + q."""
    px, py, pz = pi
    return [1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
            0.0, -pz, py, 1.0, 0.0, 0.0,
            pz, 0.0, -px, 0.0, 1.0, 0.0,
            -py, px, 0.0, 0.0, 0.0, 1.0]


def _congruence_out(p: Sequence[float], t: Sequence[float]) -> list[float]:
    """T p T^T, all row-major."""
    a = [0.0] * 36
    for r in range(6):
        for c in range(6):
            acc = 0.0
            for k in range(6):
                acc += t[6 * r + k] * p[6 * k + c]
            a[6 * r + c] = acc
    out = [0.0] * 36
    for r in range(6):      # symmetric by construction: the upper triangle, mirrored
        for c in range(r, 6):
            acc = 0.0
            for k in range(6):
                acc += a[6 * r + k] * t[6 * c + k]
            out[6 * r + c] = acc
            out[6 * c + r] = acc
    return out


def _step_error(step: DenseStep) -> float:
    """The committed substep's own embedded error estimate (rad): the step re-taken from its
    start with its interval's stage rows (as satphase.core.measured.predict_in_step does)."""
    t_start, t_end, _attitude, momentum, context = step
    (_origin, t_left, span, nodes, values, step_function, stage_nodes, _spatial, norm,
     stage_rows) = context
    tau = t_end - t_start
    s_a = (t_start - t_left) / span
    n = len(stage_nodes)
    flat = [0.0] * (9 * n)
    stage_rows(nodes, len(nodes), values, s_a, s_a + tau / span, stage_nodes, n, flat)
    rows = [flat[9 * i:9 * i + 9] for i in range(n)]
    px, py, pz = momentum
    size = math.sqrt(px * px + py * py + pz * pz)
    nx, ny, nz = (px / size, py / size, pz / size) if size > 0.0 else (0.0, 0.0, 1.0)
    result = step_function(tau, px, py, pz, rows, norm or 1.0, nx, ny, nz)
    return float(result[5])
