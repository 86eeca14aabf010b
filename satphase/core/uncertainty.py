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

The work is the kernel's (issue 22 item 5): one rule, ``uncertainty_rows``
(:mod:`satphase.core.rules`), takes a feed's dense log as the estimator wrote it (the rows
of D and their contexts in DC) and does every substep of it: the bookkeeping of the blocks
(a block per sample while a stencil may use it, in a slot of the record; folded when no
later stencil reaches it), the propagation (pieces of at most :data:`MAX_TURN` rad of body
turn, each at Gauss-Lobatto nodes, RK4 of the variational equations between them, the
blocks' inputs and transition), the substep's error estimate, and at each interval's end
the state's covariances. It runs interpreted or compiled as the ``kernel`` parameter says,
on one record: ``U`` (floats: the folded covariance and its cross term, the nominal Pi and
time, one block of floats per slot) and ``UN`` (ints: the counts, the active, kept and free
slots, each slot's sample), lists for the interpreted form, arrays used in place for the
compiled one. It stops where Python has work: a new run (:meth:`UncertaintyPropagator.begin`:
the initial state's blocks), a loop's end inside a substep (the snapshot of the loop's
phase, a few per run, numpy), a full record (grown) or full outputs. Other DenseSteps than
a DenseLog's are written as dense rows first.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Sequence
from typing import Any, Final, NamedTuple

import numpy as np
import numpy.typing as npt

from satphase.core import rules
from satphase.core.dense import DenseLog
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


def _skew_apply(p: Sequence[float], y: Sequence[float]) -> tuple[float, float, float]:
    return (p[1] * y[2] - p[2] * y[1], p[2] * y[0] - p[0] * y[2], p[0] * y[1] - p[1] * y[0])


#: The record's first block slots (grown when keep_sensitivities needs more).
_SLOTS: Final = rules.RING_CAP + 2
#: States taken from one uncertainty_rows call at most.
_OUT_ROWS: Final = 64
#: uncertainty_rows' answers that are errors, and their messages.
_ERRORS: Final = {
    rules.U_STALE: 'a sample is in a stencil after newer ones, or back after it was folded '
                   "(interpolation_order below the estimator's?)",
    rules.U_NO_END: 'the interval end is not a node of its stencil',
    rules.U_NOT_CONSECUTIVE: 'substeps must be consecutive',
    rules.U_NO_STATE: 'no state yet'}


def _origin_floats(origin_ns: int) -> tuple[float, float]:
    """A run's origin as the dense log's contexts hold it (rules.log_context)."""
    low = origin_ns % rules.ORIGIN_SPLIT
    return float(origin_ns - low) * rules.ORIGIN_SCALE, float(low)


def _log_of(steps: Sequence[DenseStep]) -> tuple[list[float], list[float]]:
    """DenseSteps as dense-log rows and contexts (rules' D and DC), one context a step."""
    d: list[float] = []
    dc: list[float] = []
    for t_a, t_b, quat, pi, context in steps:
        (origin, t_left, span, nodes, values, _f, stage_nodes, spatial, norm, _r) = context
        km = len(nodes)
        d += [t_a, t_b, *quat, *pi, float(len(dc)), 0.0]
        dc += [*_origin_floats(origin), t_left, span, float(_TABLEAU_CODE[tuple(stage_nodes)]),
               norm, *spatial, float(km), *nodes, *values[:9 * km]]
    return d, dc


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
        self._compiled = self.kernel == 'compiled'
        self._sample_variances = (self.inertia_noise ** 2,) * 6 \
            + (self.internal_momentum_noise ** 2,) * 3
        self._stage_nodes = tuple(TABLEAUS[name].c for name in TABLEAU_NAMES)
        self._out_key: Any = array('q', bytes(8 * _OUT_ROWS)) if self._compiled \
            else [0] * _OUT_ROWS
        self._out_cov: Any = array('d', bytes(8 * rules.U_STATE_N * _OUT_ROWS)) \
            if self._compiled else [0.0] * (rules.U_STATE_N * _OUT_ROWS)
        self._p: Any = array('q', [0, 0]) if self._compiled else [0, 0]
        self.reset()

    def reset(self) -> None:
        """Forget the run."""
        self.origin_ns: int | None = None
        self._record(_SLOTS)
        #: The substeps and the row of the substep last reached (its stencil: _context).
        self._last: tuple[Sequence[DenseStep], int] = ((), 0)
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
        #: The 1-sigma (rad) of n . (d2 - d1), the attitude error's turn about L between
        #: each loop's two ends, the ends held (the prediction's part of the measured
        #: check's phase_residual): :meth:`take_turn_sigmas`.
        self.turn_sigmas: dict[int, float] = {}

    # ------------------------------------------------------------------ the record
    def _record(self, slots: int, old: tuple[Any, Any] | None = None) -> None:
        """A record of ``slots`` block slots: fresh (all free), or ``old``'s grown."""
        size = rules.U_BLOCKS + _B * slots
        u = [0.0] * size
        un = [0] * rules.uncertainty_record_size(slots)
        if old is None:
            u[rules.U_NOISE:rules.U_NOISE + 9] = self._sample_variances
            un[rules.UN_NEWEST] = un[rules.UN_FOLD_HORIZON] = un[rules.UN_STATE_KEY] = -1
            un[rules.UN_ORDER] = self.interpolation_order
            un[rules.UN_KEEP] = int(self.keep_sensitivities)
            un[rules.UN_FREE] = slots
            un[rules.UN_HEAD + 2 * slots:rules.UN_HEAD + 3 * slots] = range(slots - 1, -1, -1)
        else:
            old_u, old_un = list(old[0]), list(old[1])
            before = old_un[rules.UN_SLOTS]
            u[:len(old_u)] = old_u
            un[:rules.UN_HEAD] = old_un[:rules.UN_HEAD]
            h = rules.UN_HEAD
            for part in range(5):   # the lists and the slots' keys and indices
                un[h + part * slots:h + part * slots + before] = \
                    old_un[h + part * before:h + (part + 1) * before]
            free = old_un[rules.UN_FREE]
            new = list(range(slots - 1, before - 1, -1))
            un[h + 2 * slots:h + 2 * slots + len(new) + free] = \
                new + old_un[h + 2 * before:h + 2 * before + free]
            un[rules.UN_FREE] = free + len(new)
        un[rules.UN_SLOTS] = slots
        self._u: Any = np.array(u) if self._compiled else u
        self._un: Any = np.array(un, np.int64) if self._compiled else un

    def _grow(self) -> None:
        self._record(2 * int(self._un[rules.UN_SLOTS]), (self._u, self._un))

    def _read(self, start: int, n: int) -> list[float]:
        part = self._u[start:start + n]
        return part.tolist() if isinstance(part, np.ndarray) else list(part)

    def _base(self, slot: int) -> int:
        return rules.U_BLOCKS + _B * slot

    def _ncols(self, slot: int) -> int:
        return int(self._u[self._base(slot) + rules.UB_NCOLS])

    def _cols(self, slot: int) -> list[float]:
        return self._read(self._base(slot) + rules.UB_COLS, 6 * self._ncols(slot))

    def _ints(self, start: int, n: int) -> list[int]:
        return [int(v) for v in self._un[start:start + n]]

    def _live(self) -> list[int]:
        """The slots of the blocks not folded, in the order the rules take them (the active
        then the kept, each in the order they came)."""
        s = int(self._un[rules.UN_SLOTS])
        return self._ints(rules.UN_HEAD, int(self._un[rules.UN_ACTIVE])) + \
            self._ints(rules.UN_HEAD + s, int(self._un[rules.UN_KEPT]))

    def _slot_of(self, key: int, kept: bool) -> int:
        """The slot of the active (or kept) block of sample ``key``; -1 if none."""
        s = int(self._un[rules.UN_SLOTS])
        if kept:
            slots = self._ints(rules.UN_HEAD + s, int(self._un[rules.UN_KEPT]))
        else:
            slots = self._ints(rules.UN_HEAD, int(self._un[rules.UN_ACTIVE]))
        for slot in slots:
            if int(self._un[rules.UN_HEAD + 3 * s + slot]) == key:
                return slot
        return -1

    @property
    def momentum(self) -> tuple[float, float, float]:
        """The nominal Pi now (RK4's, between states)."""
        px, py, pz = self._read(rules.U_MOMENTUM, 3)
        return px, py, pz

    @property
    def time(self) -> float:
        """The end of the last substep (s since the run's origin)."""
        return float(self._u[rules.U_TIME])

    @property
    def substeps(self) -> int:
        """Substeps propagated over."""
        return int(self._un[rules.UN_SUBSTEPS])

    @property
    def integration_variance(self) -> float:
        """Sum of the squared per-substep error estimates added so far (rad^2)."""
        return float(self._u[rules.U_VARIANCE])

    # ------------------------------------------------------------------ the run's start
    def _start(self, step: DenseStep) -> None:
        t_a, _t_b, quat, pi, context = step
        if t_a != 0.0:
            raise ValueError('the first substep of a run must start at its first sample')
        origin_ns, t_left, span, nodes, values = context[0], context[1], context[2], \
            context[3], context[4]
        self.reset()
        self.origin_ns = origin_ns
        u = self._u
        u[rules.U_ORIGIN_HIGH], u[rules.U_ORIGIN_LOW] = _origin_floats(origin_ns)
        u[rules.U_MOMENTUM:rules.U_MOMENTUM + 3] = [pi[0], pi[1], pi[2]]
        key = rules.u_key(t_left, span, 0.0)
        j = list(nodes).index(0.0) if key == 0 else -1
        if key != 0 or j < 0:
            raise ValueError('the first substep has no node at the first sample')
        f0 = [values[9 * j + i] for i in range(9)]
        jm = f0[:6]
        omega0 = rules.symmetric_apply(jm, pi)
        omega0 = (omega0[0] - f0[6], omega0[1] - f0[7], omega0[2] - f0[8])
        s_att = self.initial_attitude_sigma ** 2
        variances = (s_att,) * 3 + ((self.initial_angular_velocity_sigma if self.body_rate_start
                                     else self.angular_momentum_sigma) ** 2,) * 3
        init = self._rules.u_take_slot(u, self._un, (), 0, 0, 6, True, variances, 0)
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
        base = self._base(init) + rules.UB_COLS
        u[base:base + 36] = c
        self._rules.u_retire(u, self._un, init, -1)
        self._last = ([step], 0)
        status = self._rules.u_new_sample(u, self._un, 0, f0, 0)
        if status != rules.U_OK:
            raise ValueError(_ERRORS.get(status, f'uncertainty record: {status}'))
        if self.body_rate_start:
            # Pi0 = I0 omega0 + Lo0 takes sample 0's own noise: q0 += dI0 omega0 + dLo0
            e_cols = [0.0] * 27
            rules.u_inputs((1.0, 0.0, 0.0, 1.0, 0.0, 1.0), 0, omega0[0], omega0[1], omega0[2],
                           1.0, e_cols, 0)
            base = self._base(self._slot_of(0, False))
            for k in range(9):
                u[base + rules.UB_COLS + 6 * k + 3:base + rules.UB_COLS + 6 * k + 6] = \
                    e_cols[3 * k:3 * k + 3]
            u[base + rules.UB_HAS_Q] = 1.0
        self._snapshot_at(0.0, None, None)

    # ------------------------------------------------------------------ the substeps
    def add(self, substeps: Iterable[DenseStep],
            loop_ends: Sequence[tuple[int, bool]] = ()) -> list[StateCovariance]:
        """Propagate over committed substeps (a DenseLog as it is, other DenseSteps as dense
        rows); a :class:`StateCovariance` at each interval end (a state's stamp) and at the
        run's first sample. ``loop_ends``: (end stamp ns, a closed loop (else an open arc))
        of the events ending inside these substeps, in order: each loop's theta_m_sigma goes
        to :attr:`loop_sigmas`."""
        steps: Sequence[DenseStep]
        if isinstance(substeps, DenseLog):
            steps = substeps
            if self._compiled:
                d: Any = np.ascontiguousarray(substeps.steps).reshape(-1)
                dc: Any = substeps.contexts
            else:
                d, dc = substeps.steps.reshape(-1).tolist(), substeps.contexts.tolist()
        else:
            steps = list(substeps)
            d, dc = _log_of(steps)
        out: list[StateCovariance] = []
        pending = list(loop_ends)
        run = self._rules.uncertainty_rows
        c0, c1 = self._stage_nodes
        keys, covs, p = self._out_key, self._out_cov, self._p
        row, stop = 0, len(steps)
        while True:
            cut = math.inf
            if pending and self.origin_ns is not None:
                cut = (pending[0][0] - self.origin_ns) * 1e-9
            status = run(self._u, self._un, d, row, stop, dc, c0, len(c0), c1, len(c1),
                         self.integration_error, cut, keys, covs, _OUT_ROWS, p)
            row = int(p[0])
            origin = self.origin_ns or 0    # (no state before a run's start)
            for k in range(int(p[1])):
                flat = covs[rules.U_STATE_N * k:rules.U_STATE_N * (k + 1)]
                flat = flat.tolist() if isinstance(flat, array) else flat
                out.append(StateCovariance(origin + int(keys[k]), flat[:36], flat[36:]))
            if status == rules.U_OK:
                break
            if status == rules.U_NEW_RUN:
                out.append(self.begin(steps[row]))
            elif status == rules.U_CUT:
                end_ns, closed = pending.pop(0)
                self._last = (steps, row)
                self._loop_end(float(self._u[rules.U_ROW_TIME]), end_ns, closed)
            elif status == rules.U_CUT_SKIPPED:
                pending.pop(0)
            elif status == rules.U_FULL:
                self._grow()
            elif status != rules.U_OUT_FULL:
                raise ValueError(_ERRORS.get(status, f'uncertainty record: {status}'))
        if stop:
            self._last = (steps, stop - 1)
        for end_ns, closed in pending:
            # (not met: an event ends inside its result's substeps) at the time reached
            if self._boundary is not None:
                self._loop_end(self.time, end_ns, closed)
        return out

    @property
    def _context(self) -> tuple[Sequence[float], int, list[float], float, float]:
        """The stencil of the substep last reached: (nodes, their count, their (J, v) values,
        the interval's left end and span)."""
        steps, row = self._last
        context = steps[row][4]
        nodes, values = context[3], context[4]
        return nodes, len(nodes), list(values[:9 * len(nodes)]), context[1], context[2]

    def begin(self, step: DenseStep) -> StateCovariance:
        """Start a run at its first substep (without propagating over it): the covariances
        at its first sample. :meth:`add` calls it when a substep's run is new."""
        self._start(step)
        self._un[rules.UN_STATE_KEY] = 0
        return self._state(step[4][0])

    def _state(self, stamp_ns: int) -> StateCovariance:
        right = self._slot_of(int(self._un[rules.UN_STATE_KEY]), False)
        if right < 0:
            raise ValueError('no state yet')
        live = self._live()
        out = [0.0] * rules.U_STATE_N
        px, py, pz = self.momentum
        self._rules.uncertainty_state(self._u, live, len(live), right, px, py, pz, out, 0)
        return StateCovariance(stamp_ns, out[:36], out[36:])

    def take_loop_sigmas(self) -> dict[int, float]:
        """The theta_m_sigma (rad) of the loops ended since the last call, by end stamp."""
        sigmas, self.loop_sigmas = self.loop_sigmas, {}
        return sigmas

    def take_turn_sigmas(self) -> dict[int, float]:
        """The 1-sigma (rad) of n . (d2 - d1) of the loops ended since the last call, by end
        stamp: theta_m_sigma without the terms of the ends' time shifts."""
        sigmas, self.turn_sigmas = self.turn_sigmas, {}
        return sigmas

    # ------------------------------------------------------------------ loops
    def _joint(self) -> list[float]:
        """Cov(d, q) now (36 floats, row-major)."""
        live = self._live()
        pq = [0.0] * 36
        self._rules.uncertainty_joint(self._u, live, len(live), pq)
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
        # The ends held (the measured check compares at the prediction's own ends, where the
        # time shifts' terms are the same in theta_measured and theta_m: they cancel).
        hx = np.zeros(6)
        hx[:3] = n
        hy = np.zeros(Y_STATE)
        hy[:3] = -n
        turn = float(hx @ p @ hx + 2.0 * hx @ c @ hy + hy @ v @ hy)
        self.turn_sigmas[end_ns] = math.sqrt(max(turn, 0.0))
        self._snapshot_at(t, alpha, beta)

    def _folded_cross(self) -> npt.NDArray[np.float64]:
        """The folded part of Cov(x now, y) (6 x Y_STATE)."""
        return np.array(self._read(rules.U_CROSS, 6 * Y_STATE)).reshape(6, Y_STATE)

    def _cross_now(self) -> npt.NDArray[np.float64]:
        """Cov(x now, y) (6 x Y_STATE)."""
        c = self._read(rules.U_CROSS, 6 * Y_STATE)
        for slot in self._live():
            if self._u[self._base(slot) + rules.UB_HAS_Y] != 0.0:
                self._rules.u_add_cross(c, 0, self._u, self._base(slot))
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
        u = self._u
        z_rows: list[npt.NDArray[np.float64]] = []
        if alpha is not None and beta is not None:
            c = self._cross_now()
            v = np.array(self._yvar).reshape(Y_STATE, Y_STATE)
            cz = p @ alpha + c @ beta
            var[:6, 6] = var[6, :6] = cz
            var[6, 6] = alpha @ p @ alpha + 2.0 * alpha @ c @ beta + beta @ v @ beta
            cross[:, 6] = pf @ alpha + self._folded_cross() @ beta
            for slot in blocks:
                ncols = self._ncols(slot)
                s = np.array(self._cols(slot)).reshape(ncols, 6)
                z = s @ alpha
                if u[self._base(slot) + rules.UB_HAS_Y] != 0.0:
                    z = z + np.array(self._read(self._base(slot) + rules.UB_YROWS,
                                                Y_STATE * ncols)).reshape(ncols, Y_STATE) @ beta
                z_rows.append(z)
        for k, slot in enumerate(blocks):
            ncols = self._ncols(slot)
            rows = np.zeros((ncols, Y_STATE))
            rows[:, :6] = np.array(self._cols(slot)).reshape(ncols, 6)
            if z_rows:
                rows[:, 6] = z_rows[k]
            base = self._base(slot) + rules.UB_YROWS
            u[base:base + rows.size] = rows.ravel().tolist()
            u[self._base(slot) + rules.UB_HAS_Y] = 1.0
        self._yvar = var.ravel().tolist()
        u[rules.U_CROSS:rules.U_CROSS + 6 * Y_STATE] = cross.ravel().tolist()
        self._u[rules.U_HAS_CROSS] = 1.0
        self._boundary = self._nominal_at(t)

    # ------------------------------------------------------------------ results
    def covariance_flat(self) -> list[float]:
        """Cov(d, dPi) now (36 floats, row-major; rad, kg m^2/s): ``uncertainty_covariance``'s."""
        live = self._live()
        out = [0.0] * 36
        px, py, pz = self.momentum
        self._rules.uncertainty_covariance(self._u, live, len(live), px, py, pz, out, 0)
        return out

    def angular_velocity_covariance_flat(self) -> list[float]:
        """Cov(d omega) at the newest state (9 floats, row-major, (rad/s)^2):
        ``uncertainty_state``'s."""
        return self._state(0).angular_velocity

    def _omega(self, right: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(A, B) of d omega = A (d, q) + B n_n at the newest state (A 3 x 6, B 3 x 9), the
        state's sample's block in slot ``right``."""
        j = self._read(self._base(right) + rules.UB_FIELDS, 9)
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
        state_key = int(self._un[rules.UN_STATE_KEY])
        right = self._slot_of(state_key, False)
        if right < 0:
            raise ValueError('no state yet')
        a, b = self._omega(right)
        t = _to_momentum(self.momentum)
        # sensitivity() is in (d, dPi): back to (d, q)
        out: npt.NDArray[np.float64] = a @ np.linalg.solve(t, self.sensitivity(source))
        assert self.origin_ns is not None
        if not isinstance(source, str) and source - self.origin_ns == state_key:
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
            if source != 'initial' or self._slot_of(-1, True) < 0:
                raise KeyError(source)
            slot = self._slot_of(-1, True)
        else:
            assert self.origin_ns is not None
            key = source - self.origin_ns
            slot = self._slot_of(key, False)
            if slot < 0:
                slot = self._slot_of(key, True)
            if slot < 0:
                if key > int(self._un[rules.UN_FOLD_HORIZON]):
                    return np.zeros((6, 9))     # in no stencil yet
                raise KeyError(f'sample at {source} ns: folded (keep_sensitivities is off)')
        cols = np.array(self._cols(slot)).reshape(self._ncols(slot), 6).T
        out: npt.NDArray[np.float64] = _to_momentum(self.momentum) @ cols
        return out


def _to_momentum(pi: Sequence[float]) -> npt.NDArray[np.float64]:
    """T (6 x 6) with (d, dPi) = T (d, q): dPi = Pi x d + q (rules.u_to_momentum's)."""
    t = [0.0] * 36
    rules.u_to_momentum(pi[0], pi[1], pi[2], t)
    return np.array(t).reshape(6, 6)
