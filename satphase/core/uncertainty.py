"""Attitude uncertainty (issue 22): the linearised error-state propagation.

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
interval context with the stencil nodes and (J, v) values).

The arithmetic is the kernel's (issue 22 item 5): the rules ``uncertainty_propagate`` (a
substep's pieces of at most :data:`MAX_TURN` rad of body turn, each at Gauss-Lobatto nodes,
RK4 of the variational equations between them, the blocks' inputs and transition),
``uncertainty_step_error``, ``uncertainty_fold`` and ``uncertainty_state``
(:mod:`satphase.core.rules`), run interpreted or compiled as the ``kernel`` parameter says,
on one flat record ``U`` (the rules' ``U_*`` layout: the folded covariance and its cross term,
one block of floats per source slot): a list for the interpreted form, a float64 array (used
in place) for the compiled one. This class is the bookkeeping around them: which samples are
in which stencil (a block per sample while a stencil may use it, keyed by its stamp), when a
block is folded, the run's start, and the loop boundaries (a few per run, numpy).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, Final, NamedTuple

import numpy as np
import numpy.typing as npt

from satphase.core import rules
from satphase.core.integrator import TABLEAU_NAMES, TABLEAUS
from satphase.core.kernel import active_kernel, rule_set
from satphase.core.types import DenseStep

__all__ = ['MAX_TURN', 'StateCovariance', 'UncertaintyPropagator', 'Y_STATE']

#: Largest body turn (rad, |omega| h) of one RK4 step of the variational equations: RK4's
#: local error is ~(|omega| h)^5 / 120 relative, 3e-9 at 0.05 rad.
MAX_TURN: Final = rules.U_MAX_TURN
#: The loop snapshot's size: (d, q) at a loop boundary and the shift of its time.
Y_STATE: Final = rules.U_Y

#: A tableau's code (rules.STEPS, the dense log's DC_TABLEAU) by its stage nodes (what a
#: DenseStep's context carries of it).
_TABLEAU_CODE: Final = {TABLEAUS[name].c: code for code, name in enumerate(TABLEAU_NAMES)}
_B = rules.U_BLOCK


class StateCovariance(NamedTuple):
    """The covariances at one state: ``covariance``, Cov(d, dPi) (36 floats, row-major;
    rad, kg m^2/s); ``angular_velocity``, Cov(d omega_B) (9 floats, (rad/s)^2)."""

    stamp_ns: int
    covariance: list[float]
    angular_velocity: list[float]


class _Block:
    """One source's sensitivity, in the record's slot ``slot`` (its columns, six floats
    (d, q) per input column, and its snapshot rows live there)."""

    __slots__ = ('fields', 'ncols', 'has_q', 'index', 'slot', 'has_y')

    def __init__(self, fields: Sequence[float], ncols: int, has_q: bool, slot: int) -> None:
        self.fields = tuple(fields)      # the sample's (J, v) (9), or () for the initial state
        self.ncols = ncols
        self.has_q = has_q
        self.index = -1                  # the sample's index in the run
        self.slot = slot
        #: whether the slot holds d y / d(input) of the loop snapshot y
        #: (:meth:`UncertaintyPropagator._snapshot_at`), Y_STATE floats per input column
        #: (False: the source came after the snapshot).
        self.has_y = False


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
    ``kernel``: the estimator's ``kernel`` parameter (which form of the rules runs).

    Feed :meth:`add` with every accepted feed's ``substeps`` in order. It returns, for each
    interval end reached (a state's stamp), a :class:`StateCovariance`: Cov(d, dPi) and
    Cov(d omega_B).
    """

    def __init__(self, inertia_noise: float = 0.0, internal_momentum_noise: float = 0.0,
                 initial_attitude_sigma: float = 0.0, initial_angular_velocity_sigma: float = 0.0,
                 angular_momentum_sigma: float = 0.0, *, body_rate_start: bool = True,
                 interpolation_order: int = 8,
                 integration_error: bool = True, keep_sensitivities: bool = False,
                 kernel: str = 'auto') -> None:
        self.inertia_noise = float(inertia_noise)
        self.internal_momentum_noise = float(internal_momentum_noise)
        self.initial_attitude_sigma = float(initial_attitude_sigma)
        self.initial_angular_velocity_sigma = float(initial_angular_velocity_sigma)
        self.angular_momentum_sigma = float(angular_momentum_sigma)
        self.body_rate_start = body_rate_start
        self.integration_error = integration_error
        self.keep_sensitivities = keep_sensitivities
        self.interpolation_order = int(interpolation_order)
        self.kernel = active_kernel(kernel)
        self._rules: Any = rule_set(self.kernel)
        self._sample_variances = (self.inertia_noise ** 2,) * 6 \
            + (self.internal_momentum_noise ** 2,) * 3
        self.reset()

    def reset(self) -> None:
        """Forget the run."""
        self.origin_ns: int | None = None
        self.time = 0.0
        self.momentum = (0.0, 0.0, 0.0)     # nominal Pi at ``time`` (RK4's, between states)
        self._record(rules.RING_CAP + 2)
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
        # Var(y) (Y_STATE^2, row-major); Cov(folded part of x now, y) is the record's cross
        # term; Pi, Pi' and omega there (nominal).
        self._yvar: list[float] | None = None
        self._boundary: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] | None \
            = None
        #: theta_m_sigma (rad) of the loops ended so far, by end stamp (ns): take them with
        #: :meth:`take_loop_sigmas`.
        self.loop_sigmas: dict[int, float] = {}

    # ------------------------------------------------------------------ the record
    def _record(self, slots: int) -> None:
        """A fresh record U of ``slots`` block slots, all free."""
        size = rules.U_BLOCKS + _B * slots
        self._u: Any = np.zeros(size) if self.kernel == 'compiled' else [0.0] * size
        self._free = list(range(slots - 1, -1, -1))

    def _slot(self) -> int:
        """A free slot (the record grown when none is: keep_sensitivities)."""
        if not self._free:
            old = self._u
            slots = (len(old) - rules.U_BLOCKS) // _B
            if isinstance(old, np.ndarray):
                self._u = np.concatenate([old, np.zeros(_B * slots)])
            else:
                old.extend([0.0] * (_B * slots))
            self._free = list(range(2 * slots - 1, slots - 1, -1))
        return self._free.pop()

    def _read(self, start: int, n: int) -> list[float]:
        part = self._u[start:start + n]
        return part.tolist() if isinstance(part, np.ndarray) else list(part)

    def _write(self, start: int, values: Sequence[float]) -> None:
        self._u[start:start + len(values)] = values if isinstance(self._u, np.ndarray) \
            else list(values)

    def _cols(self, block: _Block) -> list[float]:
        return self._read(rules.U_BLOCKS + _B * block.slot + rules.UB_COLS, 6 * block.ncols)

    def _make_block(self, fields: Sequence[float], ncols: int, has_q: bool,
                    variances: Sequence[float]) -> _Block:
        block = _Block(fields, ncols, has_q, self._slot())
        base = rules.U_BLOCKS + _B * block.slot
        self._write(base, [0.0] * _B)
        self._write(base + rules.UB_FIELDS, list(fields) + [0.0] * (9 - len(fields)))
        self._write(base + rules.UB_VARIANCES, list(variances) + [0.0] * (9 - len(variances)))
        self._u[base + rules.UB_NCOLS] = float(ncols)
        self._u[base + rules.UB_HAS_Q] = 1.0 if has_q else 0.0
        return block

    def _set_has_q(self, block: _Block) -> None:
        block.has_q = True
        self._u[rules.U_BLOCKS + _B * block.slot + rules.UB_HAS_Q] = 1.0

    def _live(self) -> list[_Block]:
        """The blocks not folded, in the order the rules take them (the active then the
        kept, each in the order they came)."""
        return [*self._active.values(), *self._kept.values()]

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
        init = self._make_block((), 6, True, (s_att,) * 3 + (
            (self.initial_angular_velocity_sigma if self.body_rate_start
             else self.angular_momentum_sigma) ** 2,) * 3)
        c = [0.0] * 36
        x, y, z, w = quat
        for i in range(3):
            e = [0.0, 0.0, 0.0]
            e[i] = 1.0
            c[6 * i + i] = 1.0      # d0 column: d = e_i
            if self.body_rate_start:
                # q0 = R0^T dL = d0 x Pi0 + I0 domega0 (+ dI0 omega0 + dLo0: sample 0's block)
                qx, qy, qz = _skew_apply(e, pi)
                c[6 * i + 3], c[6 * i + 4], c[6 * i + 5] = qx, qy, qz
                col = rules.symmetric_apply(rules.symmetric_inverse(jm), e)
            else:
                # q0 = R0^T dL (the spatial momentum is given)
                col = rules.quat_rotate((-x, -y, -z, w), e)
            c[6 * (3 + i) + 3], c[6 * (3 + i) + 4], c[6 * (3 + i) + 5] = col
        self._write(rules.U_BLOCKS + _B * init.slot + rules.UB_COLS, c)
        self._retire('initial', init)
        self._context = (nodes, len(nodes), [values[i] for i in range(9 * len(nodes))],
                         t_left, span)
        block = self._new_block(0, f0)
        if self.body_rate_start:
            # Pi0 = I0 omega0 + Lo0 takes sample 0's own noise: q0 += dI0 omega0 + dLo0
            e_cols = [0.0] * 27
            rules.u_inputs((1.0, 0.0, 0.0, 1.0, 0.0, 1.0), 0, omega0[0], omega0[1], omega0[2],
                           1.0, e_cols, 0)
            base = rules.U_BLOCKS + _B * block.slot + rules.UB_COLS
            for k in range(9):
                self._write(base + 6 * k + 3, e_cols[3 * k:3 * k + 3])
            self._set_has_q(block)
        self._snapshot_at(0.0, None, None)

    def _new_block(self, key: int, fields: Sequence[float]) -> _Block:
        if key <= self._newest:
            raise ValueError(f'sample at {key} ns since the origin is in a stencil after newer '
                             'ones, or back after it was folded (interpolation_order below '
                             "the estimator's?)")
        block = self._make_block(fields, 9, False, self._sample_variances)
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
        self._rules.uncertainty_fold(self._u, block.slot)
        self._free.append(block.slot)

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
        right = self._active.get(self._state_key)
        if right is None:
            raise ValueError('no state yet')
        live = self._live()
        out = [0.0] * rules.U_STATE_N
        px, py, pz = self.momentum
        self._rules.uncertainty_state(self._u, [b.slot for b in live], len(live), right.slot,
                                      px, py, pz, out)
        return StateCovariance(stamp_ns, out[:36], out[36:])

    def take_loop_sigmas(self) -> dict[int, float]:
        """The theta_m_sigma (rad) of the loops ended since the last call, by end stamp."""
        sigmas, self.loop_sigmas = self.loop_sigmas, {}
        return sigmas

    def _substep(self, step: DenseStep,
                 cuts: Sequence[tuple[float, int, bool]] = ()) -> None:
        t_a, t_b, _quat, pi, context = step
        (_origin, t_left, span, nodes, values, _step_function, stage_nodes, _spatial, norm,
         _stage_rows) = context
        if abs(t_a - self.time) > 1e-9 * max(1.0, abs(t_a)):
            raise ValueError(f'substeps must be consecutive: {t_a} s after {self.time} s')
        m = len(nodes)
        keys = [self._key(t_left, span, x) for x in nodes]
        active = self._active
        for j in range(m):      # new samples: newer than every sample seen (stencils slide)
            if keys[j] not in active:
                self._new_block(keys[j], [values[9 * j + i] for i in range(9)])
        # A stencil is the newest interpolation_order samples up to the interval's end (or
        # after it, by the look-ahead; the last ones at the stream's end), less those a gap
        # trims: no later stencil reaches back past index(end) - order + 1. Older samples
        # outside this stencil are folded (a trimmed stencil may leave out samples the next
        # ones use again, so being outside one stencil is not enough).
        right = active.get(self._key(t_left, span, 1.0))
        if right is None:
            raise ValueError('the interval end is not a node of its stencil')
        limit = right.index - self.interpolation_order + 1
        inside = set(keys)
        for key in [k for k, b in active.items() if b.index < limit and k not in inside]:
            self._retire(key, active.pop(key))
            self._fold_horizon = max(self._fold_horizon, key)
        h = t_b - t_a
        if h > 0.0:
            f = values if isinstance(values, list) else list(values)
            self._context = (nodes, m, f, t_left, span)
            index = {k: j for j, k in enumerate(keys)}
            live = self._live()
            order = [b.slot for b in live]
            node = [index.get(k, -1) for k in active] + [-1] * len(self._kept)
            propagate = self._rules.uncertainty_propagate
            u = self._u
            px, py, pz = pi[0], pi[1], pi[2]
            start = t_a
            for t_cut, end_ns, closed in cuts:
                if t_cut > start:
                    px, py, pz = propagate(u, order, node, len(order), nodes, m, f, t_left,
                                           span, start, t_cut, px, py, pz)
                    start = t_cut
                self.momentum = (px, py, pz)
                self._loop_end(t_cut, end_ns, closed)
                u = self._u
            if t_b > start:
                px, py, pz = propagate(u, order, node, len(order), nodes, m, f, t_left, span,
                                       start, t_b, px, py, pz)
            self.momentum = (px, py, pz)
            if self.integration_error:
                err = self._rules.uncertainty_step_error(
                    _TABLEAU_CODE[stage_nodes], nodes, m, f, stage_nodes, len(stage_nodes),
                    t_left, span, t_a, t_b, pi[0], pi[1], pi[2], norm)
                var = err * err
                self.integration_variance += var
                for i in range(3):
                    self._u[rules.U_FOLDED + 7 * i] += var
        self.time = t_b
        self.substeps += 1

    # ------------------------------------------------------------------ loops
    def _joint(self) -> list[float]:
        """Cov(d, q) now (36 floats, row-major)."""
        live = self._live()
        pq = [0.0] * 36
        self._rules.uncertainty_joint(self._u, [b.slot for b in live], len(live), pq)
        return pq

    def _rows(self, times: Sequence[float]) -> list[float]:
        """The interpolated (J, v) rows at ``times`` (s since the origin) of the current
        substep's stencil."""
        nodes, m, f, t_left, span = self._context
        n = len(times)
        W = [0.0] * (n * m)
        rows = [0.0] * (9 * n)
        self._rules.u_rows(nodes, m, f, t_left, span, list(times), n, W, rows)
        return rows

    def _nominal_at(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...],
                                             tuple[float, ...]]:
        """(Pi, Pi', omega) nominal at ``t`` inside the current substep."""
        rows = self._rows((t,))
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
        t2 = _to_momentum(pi2)[3:]      # dPi = t2 (d, q)
        t1 = _to_momentum(pi1)[3:]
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

    def _folded_cross(self) -> npt.NDArray[np.float64]:
        """The folded part of Cov(x now, y) (6 x Y_STATE)."""
        return np.array(self._read(rules.U_CROSS, 6 * Y_STATE)).reshape(6, Y_STATE)

    def _cross_now(self) -> npt.NDArray[np.float64]:
        """Cov(x now, y) (6 x Y_STATE)."""
        c = self._read(rules.U_CROSS, 6 * Y_STATE)
        for block in self._live():
            if block.has_y:
                self._rules.u_add_cross(c, 0, self._u, rules.U_BLOCKS + _B * block.slot)
        return np.array(c).reshape(6, Y_STATE)

    def _snapshot_at(self, t: float, alpha: npt.NDArray[np.float64] | None,
                     beta: npt.NDArray[np.float64] | None) -> None:
        """The snapshot y = (x, z) here, z = alpha . x + beta . y_previous (None: z = 0)."""
        p = np.array(self._joint()).reshape(6, 6)
        pf = np.array(self._read(rules.U_FOLDED, 36)).reshape(6, 6)
        var = np.zeros((Y_STATE, Y_STATE))
        var[:6, :6] = p
        cross = np.zeros((6, Y_STATE))
        cross[:, :6] = pf
        blocks = self._live()
        z_rows: list[npt.NDArray[np.float64]] = []
        if alpha is not None and beta is not None:
            c = self._cross_now()
            v = np.array(self._yvar).reshape(Y_STATE, Y_STATE)
            cz = p @ alpha + c @ beta
            var[:6, 6] = var[6, :6] = cz
            var[6, 6] = alpha @ p @ alpha + 2.0 * alpha @ c @ beta + beta @ v @ beta
            cross[:, 6] = pf @ alpha + self._folded_cross() @ beta
            for block in blocks:
                s = np.array(self._cols(block)).reshape(block.ncols, 6)
                z = s @ alpha
                if block.has_y:
                    z = z + np.array(self._read(rules.U_BLOCKS + _B * block.slot
                                                + rules.UB_YROWS, Y_STATE * block.ncols)
                                     ).reshape(block.ncols, Y_STATE) @ beta
                z_rows.append(z)
        for k, block in enumerate(blocks):
            rows = np.zeros((block.ncols, Y_STATE))
            rows[:, :6] = np.array(self._cols(block)).reshape(block.ncols, 6)
            if z_rows:
                rows[:, 6] = z_rows[k]
            base = rules.U_BLOCKS + _B * block.slot
            self._write(base + rules.UB_YROWS, rows.ravel().tolist())
            self._u[base + rules.UB_HAS_Y] = 1.0
            block.has_y = True
        self._yvar = var.ravel().tolist()
        self._write(rules.U_CROSS, cross.ravel().tolist())
        self._u[rules.U_HAS_CROSS] = 1.0
        self._boundary = self._nominal_at(t)

    # ------------------------------------------------------------------ results
    def covariance_flat(self) -> list[float]:
        """Cov(d, dPi) now (36 floats, row-major; rad, kg m^2/s): ``uncertainty_covariance``'s."""
        live = self._live()
        out = [0.0] * 36
        px, py, pz = self.momentum
        self._rules.uncertainty_covariance(self._u, [b.slot for b in live], len(live), px, py,
                                           pz, out)
        return out

    def angular_velocity_covariance_flat(self) -> list[float]:
        """Cov(d omega) at the newest state (9 floats, row-major, (rad/s)^2):
        ``uncertainty_state``'s."""
        return self._state(0).angular_velocity

    def _omega(self, right: _Block) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(A, B) of d omega = A (d, q) + B n_n at the newest state (A 3 x 6, B 3 x 9)."""
        j = right.fields
        jm = np.array([[j[0], j[1], j[2]], [j[1], j[3], j[4]], [j[2], j[4], j[5]]])
        pi = np.array(self.momentum)
        hat = np.array([[0.0, -pi[2], pi[1]], [pi[2], 0.0, -pi[0]], [-pi[1], pi[0], 0.0]])
        a = np.hstack([jm @ hat, jm])
        wx, wy, wz = rules.symmetric_apply(j, self.momentum)
        b = [0.0] * 27
        rules.u_inputs(j, 0, wx - j[6], wy - j[7], wz - j[8], -1.0, b, 0)
        return a, np.array(b).reshape(9, 3).T

    def angular_velocity_sensitivity(self, source: int | str) -> npt.NDArray[np.float64]:
        """d omega / d(input) at the newest state, 3 x K (``source`` as :meth:`sensitivity`)."""
        right = self._active.get(self._state_key)
        if right is None:
            raise ValueError('no state yet')
        a, b = self._omega(right)
        t = _to_momentum(self.momentum)
        # sensitivity() is in (d, dPi): back to (d, q)
        out: npt.NDArray[np.float64] = a @ np.linalg.solve(t, self.sensitivity(source))
        assert self.origin_ns is not None
        if not isinstance(source, str) and source - self.origin_ns == self._state_key:
            out = out + b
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
        cols = np.array(self._cols(block)).reshape(block.ncols, 6).T
        out: npt.NDArray[np.float64] = _to_momentum(self.momentum) @ cols
        return out


def _to_momentum(pi: Sequence[float]) -> npt.NDArray[np.float64]:
    """T (6 x 6) with (d, dPi) = T (d, q): dPi = Pi x d + q (rules.u_to_momentum's)."""
    t = [0.0] * 36
    rules.u_to_momentum(pi[0], pi[1], pi[2], t)
    return np.array(t).reshape(6, 6)
