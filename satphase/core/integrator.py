"""Runge-Kutta-Munthe-Kaas (RKMK) steps on SO(3) for R' = R hat(omega_B).

Since L = R Pi is constant, Pi = R^T L and the system is one ODE on SO(3)
(docs/physics.md): ``R' = R hat(I^-1(t) (R^T L - L_o(t)))``. A step writes
``R = R_n exp(hat u)`` and integrates ``u' = dexp^-1_{-u}(omega_B)`` in the Lie algebra with
an explicit Runge-Kutta tableau; the stage momenta are ``Pi = exp(-hat u) Pi_n``. The update
``R_{n+1} = R_n exp(hat u_{n+1})`` is a rotation to round-off, and ``Pi_{n+1} = R_{n+1}^T L``
then keeps |Pi| = |L| and L = R Pi to round-off *by construction*, not to tolerance.

The closed-form dexp^-1 of so(3) is used, so the method has the full order of its tableau:
Dormand-Prince 8(5,3) (``dop853``, order 8) or 5(4) (``dopri5``). The coefficients are
scipy's public ``DOP853`` / ``RK45`` classes', not retyped: written out from them by
``tools/generate_tableaus.py`` into :mod:`satphase.core.tableaus` (each double as its repr;
tested to be a fresh generation, the classes' bits), so that the estimator's start-up (the
replay, the nodes, ``satphase --version``) imports no scipy (about 0.4 s).

Two scalar quadratures ride along as an augmented system, with the same stages (so with the
same order): the dynamic integral ``int omega_B . Pi dt`` and the solid-angle integral
``int A_n(p) . dp`` with ``p = Pi/|L|`` and the monopole potential
``A_n(p) . p' = n . (p x p') / (1 + n . p)`` (Dirac string at -n).

Step-size control (the rules ``step_accepted`` and ``next_step`` of
:mod:`satphase.core.rules`, applied in its ``interval_steps``; :class:`AdaptiveStepper`
holds the tableau and its exponent): after a step of size h with error estimate err, the
factor ``f = SAFETY (tol / err)^(1 / (q + 1))``, q the order of the error estimate,
sizes the next try: a rejected step (err > tol) is retried with ``h max(SHRINK_MIN, f)``,
an accepted one is followed by ``h min(GROW_MAX, max(SHRINK_MIN, f))``. The first try
of a run is one telemetry interval, or shorter if the body turns more than
``FIRST_STEP_TURN`` in it (the constants: :mod:`satphase.core.constants`).

Pure Python floats throughout: with 3-vectors this is far faster than numpy calls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, cast

from satphase.core import rules
from satphase.core import tableaus as t

__all__ = [
    'AdaptiveStepper', 'COMPILED_STEPS', 'PYTHON_STEPS', 'STEP_SOURCES', 'StepFunction',
    'StepResult', 'TABLEAUS', 'TABLEAU_NAMES', 'Tableau', 'compile_step', 'rkmk_step',
]


@dataclass(frozen=True)
class Tableau:
    """An explicit embedded RK pair, with the extra stage at c = 1 that the error uses."""

    name: str
    order: int
    error_order: int
    a_rows: tuple[tuple[tuple[int, float], ...], ...]  # nonzero (j, a_ij) per stage i
    b: tuple[float, ...]
    c: tuple[float, ...]                 # stage nodes, plus 1.0 for the error stage
    e_main: tuple[float, ...]            # error weights (n_stages + 1)
    e_aux: tuple[float, ...] | None      # DOP853's 3rd-order estimator, else None

    @property
    def stages(self) -> int:
        """Number of stages of the method (the error stage excluded)."""
        return len(self.b)


def _rows(matrix: Any, n_stages: int) -> tuple[tuple[tuple[int, float], ...], ...]:
    rows = []
    for i in range(n_stages):
        rows.append(tuple((j, float(matrix[i][j])) for j in range(min(i, len(matrix[i])))
                          if matrix[i][j] != 0.0))
    return tuple(rows)


def _make_tableaus() -> dict[str, Tableau]:
    n853 = t.DOP853_N_STAGES
    n45 = t.RK45_N_STAGES
    return {
        'dop853': Tableau(
            name='dop853', order=8, error_order=t.DOP853_ERROR_ESTIMATOR_ORDER,
            a_rows=_rows(t.DOP853_A, n853), b=tuple(float(x) for x in t.DOP853_B),
            c=tuple(float(x) for x in t.DOP853_C[:n853]) + (1.0,),
            e_main=tuple(float(x) for x in t.DOP853_E5),
            e_aux=tuple(float(x) for x in t.DOP853_E3)),
        'dopri5': Tableau(
            name='dopri5', order=5, error_order=t.RK45_ERROR_ESTIMATOR_ORDER,
            a_rows=_rows(t.RK45_A, n45), b=tuple(float(x) for x in t.RK45_B),
            c=tuple(float(x) for x in t.RK45_C[:n45]) + (1.0,),
            e_main=tuple(float(x) for x in t.RK45_E), e_aux=None),
    }


TABLEAUS: dict[str, Tableau] = _make_tableaus()


@dataclass
class StepResult:
    """One RKMK step of size h (s) from (R_n, Pi_n).

    ``increment``: u_{n+1}, the body-frame rotation vector with R_{n+1} = R_n exp(hat u).
    ``dynamic``: int omega_B . Pi dt over the step (kg m^2 rad/s^2 * s = J s, i.e. 2 E dt).
    ``solid``: int A_n(p) . dp over the step (sr), for the gauge direction ``n``.
    ``error``: the embedded error estimate (rad), combining u, the dynamic phase and the
    solid angle.
    """

    increment: tuple[float, float, float]
    dynamic: float
    solid: float
    error: float


def rkmk_step(tableau: Tableau, h: float, body_momentum: tuple[float, float, float],
              stage_fields: list[list[float]], momentum_norm: float,
              gauge: tuple[float, float, float]) -> StepResult:
    """Take one step of size ``h`` (s).

    ``stage_fields[i]``: the interpolated (J, v) at stage i's time, with J = I^-1 as
    (Jxx, Jxy, Jxz, Jyy, Jyz, Jzz) in 1/(kg m^2) and v = I^-1 L_o (rad/s); one row per
    stage plus one for the error stage at c = 1. ``body_momentum``: Pi_n, kg m^2/s.
    ``momentum_norm``: |L| (> 0). ``gauge``: unit vector n of the solid-angle potential.
    """
    px0, py0, pz0 = body_momentum
    nx, ny, nz = gauge
    norm2 = momentum_norm * momentum_norm
    inv_norm = 1.0 / momentum_norm
    a_rows = tableau.a_rows
    n_stages = tableau.stages
    b = tableau.b
    kx: list[float] = []
    ky: list[float] = []
    kz: list[float] = []
    dyn: list[float] = []
    geo: list[float] = []
    final_u = (0.0, 0.0, 0.0)
    for i in range(n_stages + 1):
        if i == 0:
            ux = uy = uz = 0.0
            px, py, pz = px0, py0, pz0
        else:
            if i < n_stages:
                ux = uy = uz = 0.0
                for j, a in a_rows[i]:
                    ux += a * kx[j]
                    uy += a * ky[j]
                    uz += a * kz[j]
            else:
                ux = uy = uz = 0.0
                for j in range(n_stages):
                    bj = b[j]
                    ux += bj * kx[j]
                    uy += bj * ky[j]
                    uz += bj * kz[j]
            ux *= h
            uy *= h
            uz *= h
            if i == n_stages:
                final_u = (ux, uy, uz)
            # Pi = exp(-hat u) Pi_n (Rodrigues, inlined: this is the hot loop)
            theta2 = ux * ux + uy * uy + uz * uz
            if theta2 < 1e-8:
                sinc = 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0
                cosc = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0
            else:
                theta = math.sqrt(theta2)
                sinc = math.sin(theta) / theta
                cosc = (1.0 - math.cos(theta)) / theta2
            dot = cosc * (ux * px0 + uy * py0 + uz * pz0)
            keep = 1.0 - cosc * theta2
            px = px0 * keep - sinc * (uy * pz0 - uz * py0) + dot * ux
            py = py0 * keep - sinc * (uz * px0 - ux * pz0) + dot * uy
            pz = pz0 * keep - sinc * (ux * py0 - uy * px0) + dot * uz
        jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = stage_fields[i]
        wx = jxx * px + jxy * py + jxz * pz - vx
        wy = jxy * px + jyy * py + jyz * pz - vy
        wz = jxz * px + jyz * py + jzz * pz - vz
        power = wx * px + wy * py + wz * pz            # omega . Pi = 2E - v . Pi
        n_dot_p = nx * px + ny * py + nz * pz
        n_dot_w = nx * wx + ny * wy + nz * wz
        # n . (p x p') / (1 + n . p) with p' = (Pi x omega)/|L|, expanded with p x (p x w).
        geo.append((n_dot_p * power / norm2 - n_dot_w) / (1.0 + n_dot_p * inv_norm))
        dyn.append(power)
        if i == 0:
            kx.append(wx)
            ky.append(wy)
            kz.append(wz)
            continue
        # dexp^-1_{-u}(w) = w + 1/2 u x w + beta u x (u x w)  (left trivialisation)
        theta2 = ux * ux + uy * uy + uz * uz
        if theta2 < 1e-6:
            beta = 1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
        else:
            theta = math.sqrt(theta2)
            half = 0.5 * theta
            beta = (1.0 - half * math.cos(half) / math.sin(half)) / theta2
        cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        ccx, ccy, ccz = uy * cz - uz * cy, uz * cx - ux * cz, ux * cy - uy * cx
        kx.append(wx + 0.5 * cx + beta * ccx)
        ky.append(wy + 0.5 * cy + beta * ccy)
        kz.append(wz + 0.5 * cz + beta * ccz)
    dynamic = 0.0
    solid = 0.0
    for j in range(n_stages):
        dynamic += b[j] * dyn[j]
        solid += b[j] * geo[j]
    dynamic *= h
    solid *= h
    error = _error(tableau, h, kx, ky, kz, dyn, geo, inv_norm)
    return StepResult(final_u, dynamic, solid, error)


def _error(tableau: Tableau, h: float, kx: list[float], ky: list[float], kz: list[float],
           dyn: list[float], geo: list[float], inv_norm: float) -> float:
    def combo(weights: tuple[float, ...]) -> float:
        ex = ey = ez = ed = eg = 0.0
        for j, e in enumerate(weights):
            if e != 0.0:
                ex += e * kx[j]
                ey += e * ky[j]
                ez += e * kz[j]
                ed += e * dyn[j]
                eg += e * geo[j]
        ed *= inv_norm
        return ex * ex + ey * ey + ez * ez + ed * ed + eg * eg

    main2 = combo(tableau.e_main)
    if tableau.e_aux is None:
        return abs(h) * math.sqrt(main2)
    aux2 = combo(tableau.e_aux)
    if main2 == 0.0 and aux2 == 0.0:
        return 0.0
    # Hairer's DOP853 estimate: |e5|^2 / sqrt(|e5|^2 + 0.01 |e3|^2).
    return abs(h) * main2 / math.sqrt(main2 + 0.01 * aux2)


# --------------------------------------------------------------------------- compiled steps
# The generic loop above is the readable reference. The estimator runs the same arithmetic
# unrolled for its tableau (coefficients as exact float literals, stages as locals): the
# per-sample cost is dominated by interpreter overhead, and unrolling removes most of it.
# A test checks both agree to round-off.

def _combo(prefix: str, weights: list[tuple[int, float]], axis: str) -> str:
    terms = [f'{w!r} * {prefix}{j}{axis}' for j, w in weights]
    return ' + '.join(terms) if terms else '0.0'


def _generate_step_source(tableau: Tableau) -> str:
    n = tableau.stages
    lines = ['def step(h, px0, py0, pz0, F, norm, nx, ny, nz):',
             '    inv_n = 1.0 / norm',
             '    inv_n2 = inv_n * inv_n']
    for i in range(n + 1):
        weights = list(tableau.a_rows[i]) if i < n else [
            (j, b) for j, b in enumerate(tableau.b) if b != 0.0]
        lines.append(f'    jxx, jxy, jxz, jyy, jyz, jzz, vx, vy, vz = F[{i}]')
        if i == 0:
            lines += ['    px, py, pz = px0, py0, pz0']
        else:
            for axis in 'xyz':
                lines.append(f'    u{axis} = h * ({_combo("k", weights, axis)})')
            lines += [
                '    t2 = ux * ux + uy * uy + uz * uz',
                '    if t2 < 1e-4:',
                '        sc = 1.0 - t2 / 6.0 + t2 * t2 / 120.0 - t2 * t2 * t2 / 5040.0',
                '        cc = 0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2 * t2 * t2 / 40320.0',
                '    else:',
                '        th = sqrt(t2)',
                '        sh = sin(0.5 * th)',       # half angles: 1 - cos t = 2 sin^2(t/2)
                '        ch = cos(0.5 * th)',       # has no cancellation for small t
                '        sc = 2.0 * sh * ch / th',
                '        cc = 2.0 * sh * sh / t2',
                '    dt = cc * (ux * px0 + uy * py0 + uz * pz0)',
                '    kp = 1.0 - cc * t2',
                '    px = px0 * kp - sc * (uy * pz0 - uz * py0) + dt * ux',
                '    py = py0 * kp - sc * (uz * px0 - ux * pz0) + dt * uy',
                '    pz = pz0 * kp - sc * (ux * py0 - uy * px0) + dt * uz',
            ]
        lines += [
            '    wx = jxx * px + jxy * py + jxz * pz - vx',
            '    wy = jxy * px + jyy * py + jyz * pz - vy',
            '    wz = jxz * px + jyz * py + jzz * pz - vz',
            f'    d{i} = wx * px + wy * py + wz * pz',
            '    q = nx * px + ny * py + nz * pz',
            f'    g{i} = (q * d{i} * inv_n2 - (nx * wx + ny * wy + nz * wz)) / (1.0 + q * inv_n)',
        ]
        if i == 0:
            lines += ['    k0x, k0y, k0z = wx, wy, wz']
            continue
        lines += [
            '    if t2 < 1e-4:',
            '        beta = (1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0'
            ' + t2 * t2 * t2 / 1209600.0)',
            '    else:',
            '        beta = (1.0 - 0.5 * th * ch / sh) / t2',  # (1 - (t/2) cot(t/2)) / t^2
            '    cx, cy, cz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx',
            f'    k{i}x = wx + 0.5 * cx + beta * (uy * cz - uz * cy)',
            f'    k{i}y = wy + 0.5 * cy + beta * (uz * cx - ux * cz)',
            f'    k{i}z = wz + 0.5 * cz + beta * (ux * cy - uy * cx)',
        ]
    b = [(j, w) for j, w in enumerate(tableau.b) if w != 0.0]
    lines.append(f'    dynamic = h * ({" + ".join(f"{w!r} * d{j}" for j, w in b)})')
    lines.append(f'    solid = h * ({" + ".join(f"{w!r} * g{j}" for j, w in b)})')

    def error_terms(name: str, weights: tuple[float, ...]) -> list[str]:
        nz_weights = [(j, w) for j, w in enumerate(weights) if w != 0.0]
        out = []
        for axis in 'xyz':
            out.append(f'    {name}{axis} = {_combo("k", nz_weights, axis)}')
        out.append(f'    {name}d = ({" + ".join(f"{w!r} * d{j}" for j, w in nz_weights)}) * inv_n')
        out.append(f'    {name}g = {" + ".join(f"{w!r} * g{j}" for j, w in nz_weights)}')
        out.append(f'    {name}2 = {name}x * {name}x + {name}y * {name}y + {name}z * {name}z'
                   f' + {name}d * {name}d + {name}g * {name}g')
        return out

    lines += error_terms('em', tableau.e_main)
    if tableau.e_aux is None:
        lines.append('    error = abs(h) * sqrt(em2)')
    else:
        lines += error_terms('ea', tableau.e_aux)
        lines += ['    if em2 == 0.0 and ea2 == 0.0:',
                  '        error = 0.0',
                  '    else:',
                  '        error = abs(h) * em2 / sqrt(em2 + 0.01 * ea2)']
    lines.append('    return ux, uy, uz, dynamic, solid, error')
    return '\n'.join(lines) + '\n'


#: A compiled step: ``step(h, px0, py0, pz0, F, norm, nx, ny, nz)``
#: -> ``(ux, uy, uz, dynamic, solid, error)``, with ``F`` the stage fields.
StepFunction = Callable[
    [float, float, float, float, Sequence[Sequence[float]], float, float, float, float],
    tuple[float, float, float, float, float, float]]


def compile_step(tableau: Tableau) -> StepFunction:
    """The unrolled step for ``tableau``: ``step(h, px0, py0, pz0, F, norm, nx, ny, nz)``
    -> ``(ux, uy, uz, dynamic, solid, error)`` with the meanings of :func:`rkmk_step`."""
    return _compile_source(tableau.name, _generate_step_source(tableau))


def _compile_source(name: str, source: str) -> StepFunction:
    namespace: dict[str, Any] = {'sqrt': math.sqrt, 'sin': math.sin, 'cos': math.cos}
    exec(compile(source, f'<rkmk-{name}>', 'exec'), namespace)
    return cast(StepFunction, namespace['step'])


#: The generated source of each tableau's step: the Python kernel runs it, and the compiled
#: kernel (:mod:`satphase.core.codegen`, :mod:`satphase.core.kernel`) is translated from it.
STEP_SOURCES: dict[str, str] = {
    name: _generate_step_source(tab) for name, tab in TABLEAUS.items()}
#: The Python kernel: the reference the compiled steps are checked against.
PYTHON_STEPS: dict[str, StepFunction] = {
    name: _compile_source(name, source) for name, source in STEP_SOURCES.items()}
#: Former name of :data:`PYTHON_STEPS` ("compiled" from generated source by ``exec``).
COMPILED_STEPS = PYTHON_STEPS
#: The tableaus by code (the rules' and the C's ``tab``): their sorted names.
TABLEAU_NAMES: Final = tuple(sorted(TABLEAUS))
# The rules' RKMK step (rules.rkmk_step) by tableau code.
rules.STEPS[:] = [PYTHON_STEPS[name] for name in TABLEAU_NAMES]


def _choices(steps: Mapping[str, StepFunction]) -> dict[str, tuple[Tableau, StepFunction, float]]:
    """(tableau, step, exponent 1 / (q + 1) of the step-size control) by name."""
    return {name: (tab, steps[name], 1.0 / (tab.error_order + 1))
            for name, tab in TABLEAUS.items()}


# --------------------------------------------------------------------------- step-size control
class AdaptiveStepper:
    """The tableau, its step and the step-size control of one integration.

    ``integrator``: 'dop853', 'dopri5', or 'auto' (the tableau is chosen per telemetry
    interval by :meth:`begin_interval`). ``tolerance``: bound on a step's error estimate
    (rad). ``steps``: tableau name -> step function, of the kernel that runs (default: the
    Python reference; the estimator passes :func:`satphase.core.kernel.step_functions` of
    the kernel it resolved); both kernels give bit-identical steps. ``tableau`` and ``step``
    are the current choice (the estimator calls ``step`` directly: it is the hot path).
    """

    __slots__ = ('auto', 'tolerance', 'tableau', 'step', '_exponent', '_choices')

    auto: bool
    tolerance: float
    tableau: Tableau
    step: StepFunction
    _exponent: float
    _choices: dict[str, tuple[Tableau, StepFunction, float]]

    def __init__(self, integrator: str, tolerance: float,
                 steps: Mapping[str, StepFunction] = PYTHON_STEPS) -> None:
        self.auto = integrator == 'auto'
        self.tolerance = tolerance
        self._choices = _choices(steps)
        self.tableau, self.step, self._exponent = self._choices[
            'dop853' if self.auto else integrator]

    def begin_interval(self, span: float, speed: float) -> None:
        """Choose the tableau for an interval of ``span`` s (``speed``: |omega_B| at its
        start, rad/s)."""
        if self.auto:   # rules.auto_tableau (codes: the tableaus' sorted names)
            self.tableau, self.step, self._exponent = self._choices[
                TABLEAU_NAMES[rules.auto_tableau(span, speed)]]

    @staticmethod
    def first_step(span: float, speed: float) -> float:
        """Size (s) of the first try of a run: the interval of ``span`` s, or less if the body
        turns fast (``speed``: |omega_B| at its start, rad/s)."""
        return rules.first_step(span, speed)

    @property
    def exponent(self) -> float:
        """The step-size control's exponent, 1 / (error order + 1), of the tableau."""
        return self._exponent
