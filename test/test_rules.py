"""The translation of the rules (core/rules.py -> C), checked independently of the translator.

Every translated function of :mod:`satphase.core.rules` runs interpreted and compiled (the
extension's ``rule_<name>``, strict: a failing translation raises ArithmeticError) on many
inputs, ordinary (physical inertia, unit quaternions, momenta about 1, loop records and the
calls of interval_steps and its helpers captured from real runs, perturbed) and hostile
(zeros of both signs, subnormals, +-1e300, infinities, NaNs): where Python raises, the C
must fail; where Python succeeds, the C must give the same result and the same written
records, bit for bit (floats compared by their bytes, so -0.0 counts), or fail in
one of the documented conservative cases (``int()`` of a float beyond +-9.2e18: ``sp_int``;
``math.ceil`` of one whose ceiling is: ``sp_ceil``, interval_steps' substeps left, the
uncertainty rules' pieces and sample keys).
The one freedom: a NaN's sign (which of two NaNs an operation returns is the compiler's
operand order), counted as 'nan-sign'; the rules never branch on it (brentq rejects NaNs
before its sign tests) and the estimator rejects non-finite telemetry.

Also: the translator refuses source outside the kernel subset (naming the line), and
rules.py imports nothing of satphase but its constants.
"""

from __future__ import annotations

import ast
import copy
import importlib.util
import inspect
import math
import struct
import sys
from array import array
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from satphase.core import ctranslate, kernel, rules
from satphase.core.config import EstimatorConfig
from satphase.core.constants import AUTO_DOPRI5_TURN, ROOT_MAXITER, ROOT_RTOL, ROOT_XTOL
from satphase.core.estimator import AttitudeEstimator
from satphase.core.integrator import TABLEAUS
from satphase.core.scenarios import make_scenario

NOT_BUILT = kernel.compiled_unavailable()
needs_compiled = pytest.mark.skipif(
    NOT_BUILT is not None, reason=f'compiled kernel not available here: {NOT_BUILT}')
RULES_FILE = Path(rules.__file__)

INF = math.inf
NAN = math.nan
NEG_NAN = struct.unpack('<d', struct.pack('<Q', 0xFFF8000000000000))[0]
#: The hostile values: zeros of both signs, subnormals, the smallest normal, huge values,
#: infinities and NaNs of both signs.
HOSTILE = (0.0, -0.0, 5e-324, -5e-324, 1e-310, 2.2250738585072014e-308, 1e-160, 1e154,
           1e300, -1e300, 1.7976931348623157e308, INF, -INF, NAN, NEG_NAN)
#: int() of a float fails in the C beyond this (sp_int in ctranslate.RULES_PRELUDE).
INT_LIMIT = 9.2e18
#: The exceptions an interpreted rule may raise on the inputs here: Python's arithmetic
#: errors and math domain errors; TypeError where ``**`` of a negative base to a fractional
#: power makes a complex (which min/max then refuse); IndexError where an out-of-range
#: axis (int() of a huge float) indexes a vector.
PYTHON_ERRORS = (ArithmeticError, ValueError, TypeError, IndexError)

#: (rule, outcome) -> examples, over the session: 'same' (both succeeded alike, bit for bit),
#: 'nan-sign' (alike but for the sign of a NaN), 'raise' (Python raised, the C failed),
#: 'conservative' (a documented conservative C failure).
OUTCOMES: Counter[tuple[str, str]] = Counter()
#: rule -> (arguments, Python's result, the C's) of its first NaN-sign difference ('nan-sign').
NAN_SIGN_EXAMPLES: dict[str, tuple[Any, Any, Any]] = {}


def translated_rules() -> set[str]:
    """Every function of rules.py (public and private) but the external ones."""
    return {name for name, f in inspect.getmembers(rules, inspect.isfunction)
            if f.__module__ == rules.__name__} - set(rules.EXTERNAL)


@pytest.fixture(scope='module')
def compiled() -> Iterator[Any]:
    """The extension, its failing translations raising (strict) for the module's tests."""
    module = kernel.fast_path_module('compiled')
    module.rules_strict(True)
    try:
        yield module
    finally:
        module.rules_strict(False)


# ------------------------------------------------------------------ comparison
def bits(x: Any, nan_sign: bool = True) -> Any:
    """A value's exact identity: floats by their bytes (with ``nan_sign`` False, every NaN
    alike), sequences element by element."""
    if type(x) is float:
        return ('float', b'nan' if not nan_sign and math.isnan(x) else struct.pack('<d', x))
    if isinstance(x, (tuple, list)):
        if x and set(map(type, x)) == {float}:
            # A float vector (the records: tens of thousands of entries) by its bytes whole:
            # the same identity as entry by entry (with ``nan_sign`` False, every NaN one).
            v = x if nan_sign else [NAN if f != f else f for f in x]
            return (type(x).__name__, 'floats', struct.pack(f'<{len(v)}d', *v))
        return (type(x).__name__, tuple(bits(v, nan_sign) for v in x))
    return (type(x).__name__, x)


def copy_args(args: Sequence[Any]) -> list[Any]:
    return [list(a) if isinstance(a, list) else a for a in args]


#: The immutable types of the rules' arguments' entries (copied by reference, as deepcopy).
_ATOMS = frozenset({int, float, bool, str, type(None)})


def deep_copy(x: Any, memo: dict[int, Any] | None = None) -> Any:
    """``copy.deepcopy(x)``, the same value and sharing, fast for the rules' arguments (lists
    and tuples of tens of thousands of floats: deepcopy memoizes every float; here a list of
    numbers is copied whole). Anything else goes to deepcopy."""
    memo = {} if memo is None else memo
    kind = type(x)
    if kind in _ATOMS:
        return x
    if kind is not list and kind is not tuple:
        return copy.deepcopy(x, memo)
    done = memo.get(id(x))
    if done is not None:
        return done
    if set(map(type, x)) <= _ATOMS:
        out = list(x) if kind is list else x
    elif kind is list:
        out = memo[id(x)] = []
        out.extend(deep_copy(v, memo) for v in x)
    else:
        out = tuple(deep_copy(v, memo) for v in x)
    memo[id(x)] = out
    return out


@contextmanager
def no_reference(name: str) -> Iterator[None]:
    """rules.<name> replaced by a stub that fails the test: the compiled wrapper runs the
    interpreted rule only if it did not take the C path (arguments it does not take)."""
    original = getattr(rules, name)

    def stub(*args: Any) -> Any:
        raise AssertionError(f'rule_{name} ran the interpreted rule')

    setattr(rules, name, stub)
    try:
        yield
    finally:
        setattr(rules, name, original)


class _CeilRecorder:
    """rules.py's ``math`` for a re-run: math, its ceil recording each argument."""

    def __init__(self) -> None:
        self.arguments: list[float] = []

    def ceil(self, x: float) -> int:
        self.arguments.append(x)
        return math.ceil(x)

    def __getattr__(self, name: str) -> Any:
        return getattr(math, name)


class _IntRecorder:
    """rules.py's ``int`` for a re-run: the builtin, noting each float it converts."""

    def __init__(self) -> None:
        self.floats: list[float] = []

    def __call__(self, x: Any) -> int:
        if type(x) is float:
            self.floats.append(x)
        return int(x)


def conversions(name: str, args: Sequence[Any]) -> tuple[list[float], list[float]]:
    """(the arguments of every math.ceil, the floats of every int()) of the interpreted
    ``name`` on ``args`` (re-run; raises as the rule does)."""
    ceil, to_int = _CeilRecorder(), _IntRecorder()
    setattr(rules, 'math', ceil)
    setattr(rules, 'int', to_int)
    try:
        getattr(rules, name)(*copy_args(args))
    finally:
        setattr(rules, 'math', math)
        delattr(rules, 'int')
    return ceil.arguments, to_int.floats


def conservative(name: str, args: Sequence[Any]) -> bool:
    """Whether the C may fail where Python succeeds, by the documented conservative cases
    (test_the_float_to_int_conversions_are_the_listed_ones): int() of a float beyond
    +-9.2e18 (sp_int), such as add_sample's int() of the loop record's axes or a record's
    count; math.ceil of a float whose ceiling is beyond +-9.2e18 (sp_ceil), in
    interval_steps' count of the substeps left (remaining * span / step_guess: a tiny
    step_guess, a huge span), in the uncertainty rules' pieces of a substep (a hostile
    turn rate or span) and sample keys (a hostile time). (int / int beyond 2**53,
    sp_int_div, interval_run's nodes, takes stamps no ROS message holds: never met here.)"""
    ceils, floats = conversions(name, args)
    return any(not -INT_LIMIT < math.ceil(x) < INT_LIMIT for x in ceils) or \
        any(not -INT_LIMIT < x < INT_LIMIT for x in floats)


def check(compiled: Any, name: str, args: Sequence[Any]) -> str:
    """Run ``name`` interpreted and compiled on ``args``; assert they agree; the outcome."""
    py_args, c_args = copy_args(args), copy_args(args)
    py_error: Exception | None = None
    try:
        expected = getattr(rules, name)(*py_args)
    except PYTHON_ERRORS as err:
        py_error = err
    c_error: ArithmeticError | None = None
    with no_reference(name):
        try:
            got = getattr(compiled, f'rule_{name}')(*c_args)
        except ArithmeticError as err:
            c_error = err

    def where() -> str:   # (only formatted for a failure: the records are long)
        return f'rules.{name}{tuple(args)!r}'

    if c_error is not None:
        assert str(c_error) == f'rules.{name}: the translation failed', where()
        # An Out is written back only on success.
        assert bits(c_args) == bits(copy_args(args)), where()
    if py_error is not None:
        assert c_error is not None, f'{where()}: Python raised {py_error!r}, the C gave {got!r}'
        outcome = 'raise'
    elif c_error is not None:
        assert conservative(name, args), f'{where()}: the C failed, Python gave {expected!r}'
        outcome = 'conservative'
    elif bits(got) == bits(expected) and bits(c_args) == bits(py_args):
        outcome = 'same'
    else:
        # NaNs may differ in sign (payload): which NaN an operation on two NaNs returns is
        # the operand order the compiler chose (x86 returns the first), and CPython's
        # math.atan2 returns its own +nan for any NaN argument (glibc's the argument's).
        assert bits(got, nan_sign=False) == bits(expected, nan_sign=False) and bits(
            c_args, nan_sign=False) == bits(py_args, nan_sign=False), \
            f'{where()}: Python {expected!r} (written {py_args!r}), C {got!r} ' \
            f'(written {c_args!r})'
        NAN_SIGN_EXAMPLES.setdefault(name, (args, expected, got))
        outcome = 'nan-sign'
    OUTCOMES[name, outcome] += 1
    return outcome


# ------------------------------------------------------------------ ordinary values
def unit(v: Sequence[float]) -> list[float]:
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


def rotation_matrix(q: Sequence[float]) -> list[list[float]]:
    x, y, z, w = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def six(q: Sequence[float], diagonal: Sequence[float]) -> list[float]:
    """The six entries (xx, xy, xz, yy, yz, zz) of R diag(d) R^T."""
    r = rotation_matrix(q)
    m = [[sum(r[i][k] * diagonal[k] * r[j][k] for k in range(3)) for j in range(3)]
         for i in range(3)]
    return [m[0][0], m[0][1], m[0][2], m[1][1], m[1][2], m[2][2]]


def matvec(s: Sequence[float], v: Sequence[float]) -> list[float]:
    return [s[0] * v[0] + s[1] * v[1] + s[2] * v[2], s[1] * v[0] + s[3] * v[1] + s[4] * v[2],
            s[2] * v[0] + s[4] * v[1] + s[5] * v[2]]


any_float = st.floats()
hostile = st.one_of(st.sampled_from(HOSTILE), any_float)
moment = st.floats(-3.0, 3.0).map(lambda e: 10.0 ** e)            # 1e-3 .. 1e3
component = st.floats(-2.0, 2.0)
momentum = st.lists(component, min_size=3, max_size=3).filter(
    lambda v: sum(x * x for x in v) > 1e-6)
quaternion = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda v: sum(x * x for x in v) > 1e-3).map(unit)
direction = momentum.map(unit)


@st.composite
def corrupted(draw: st.DrawFn, base: st.SearchStrategy[list[float]]) -> list[float]:
    """An ordinary vector with (often) none, else one to three entries made hostile."""
    v = list(draw(base))
    if not v:
        return v
    for _ in range(draw(st.sampled_from((0, 0, 0, 1, 1, 2, 3)))):
        v[draw(st.integers(0, len(v) - 1))] = draw(hostile)
    return v


def scalar(ordinary: st.SearchStrategy[float]) -> st.SearchStrategy[float]:
    """Mostly ``ordinary``, else hostile."""
    return st.one_of(ordinary, ordinary, ordinary, hostile)


@st.composite
def inertia(draw: st.DrawFn) -> list[float]:
    """Six entries of a physical inertia (moments 1e-3..1e3, any axes; often diagonal, with
    ties)."""
    kind = draw(st.sampled_from(('rotated', 'diagonal', 'ties')))
    if kind == 'ties':
        d = draw(st.lists(st.sampled_from((1.0, 2.0, 2.5, 1e-3)), min_size=3, max_size=3))
        return [d[0], 0.0, 0.0, d[1], 0.0, d[2]]
    d = draw(st.lists(moment, min_size=3, max_size=3))
    if kind == 'diagonal':
        return [d[0], 0.0, 0.0, d[1], 0.0, d[2]]
    return six(draw(quaternion), d)


@st.composite
def body_fields(draw: st.DrawFn) -> list[float]:
    """(J = I^-1 six entries, v = J L_o) of a physical body (L_o often zero)."""
    q = draw(quaternion)
    d = draw(st.lists(moment, min_size=3, max_size=3))
    j = six(q, [1.0 / x for x in d]) if draw(st.booleans()) else \
        [1.0 / d[0], 0.0, 0.0, 1.0 / d[1], 0.0, 1.0 / d[2]]
    internal = draw(st.one_of(st.just([0.0, 0.0, 0.0]),
                              st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3)))
    return j + matvec(j, internal)


fields = corrupted(body_fields())
vec3 = corrupted(momentum)


# ------------------------------------------------------------------ loop records
def _real_records() -> list[list[float]]:
    """Loop records of real runs: a few scenarios, cut at a few samples."""
    out = []
    for name, cuts in (('rigid', (5, 37, 300)), ('rotor', (12, 307)),
                       ('separatrix_crossing', (150, 450)), ('antenna_axis1', (40,))):
        scenario = make_scenario(name)
        samples = scenario.sample(60.0, 10.0)
        estimator = AttitudeEstimator(EstimatorConfig.from_parameters(
            scenario.estimator_parameters()))
        fed = 0
        for cut in cuts:
            for sample in samples[fed:cut]:
                estimator.feed(sample)
            fed = cut
            loop = estimator.loop
            assert loop is not None and len(loop.values) == rules.L_N
            out.append(list(loop.values))
    return out


REAL_RECORDS = _real_records()
PERMUTATIONS = ((0.0, 1.0, 2.0), (0.0, 2.0, 1.0), (1.0, 0.0, 2.0), (1.0, 2.0, 0.0),
                (2.0, 0.0, 1.0), (2.0, 1.0, 0.0), (-1.0, -1.0, -1.0))
#: Hostile axes: those the brief's hostile values give (int() 0, a failure, or beyond the
#: long long range; others would index outside the vectors, a broken contract).
HOSTILE_AXES = (0.0, -0.0, 5e-324, -5e-324, 1e-310, 1e300, -1e300, INF, -INF, NAN, NEG_NAN)


@st.composite
def loop_record(draw: st.DrawFn) -> list[float]:
    """A real loop record, its fields sometimes replaced (by ordinary or hostile values),
    its axes a permutation of (0, 1, 2), none (-1), or hostile."""
    record = list(draw(st.sampled_from(REAL_RECORDS)))
    axes_fields = range(rules.L_AXES, rules.L_AXES + 3)
    for _ in range(draw(st.sampled_from((0, 0, 1, 2, 4)))):
        k = draw(st.integers(0, rules.L_N - 1).filter(lambda k: k not in axes_fields))
        record[k] = draw(st.one_of(hostile, st.floats(-2.0, 2.0),
                                   st.sampled_from((0.0, 1.0, -1.0))))
    axes = list(draw(st.sampled_from(PERMUTATIONS)))
    for _ in range(draw(st.sampled_from((0, 0, 0, 0, 1, 2)))):
        axes[draw(st.integers(0, 2))] = draw(st.sampled_from(HOSTILE_AXES))
    record[rules.L_AXES:rules.L_AXES + 3] = axes
    return record


# ------------------------------------------------------------------ brentq records
def _brent_records() -> list[list[float]]:
    """brentq records met on the way to real roots (interpreted)."""
    out = []
    for k, c in ((1.0, 0.3), (3.0, -0.5), (5.0, 0.99), (0.5, 0.0)):
        def f(x: float, k: float = k, c: float = c) -> float:
            return math.tanh(k * (x - c)) + 0.1 * x ** 3
        record = [0.0] * rules.B_N
        done = rules.brent_begin(record, -1.0, 2.0, f(-1.0), f(2.0), 1e-14, 8.9e-16, 200)
        out.append(list(record))
        while not done:
            done = rules.brent_next(record, f(record[rules.B_XCUR]))
            out.append(list(record))
    return out


BRENT_RECORDS = _brent_records()


@st.composite
def brent_record(draw: st.DrawFn) -> list[float]:
    record = list(draw(st.sampled_from(BRENT_RECORDS)))
    for _ in range(draw(st.sampled_from((0, 0, 1, 2)))):
        record[draw(st.integers(0, rules.B_N - 1))] = draw(
            st.one_of(hostile, st.floats(-2.0, 2.0)))
    return record


# ------------------------------------------------------------------ calls of real runs
#: The rules whose arguments are captured from real runs (interpreted: kernel 'python').
CAPTURED = ('interval_steps', '_commit', 'interval_speed', 'auto_tableau', 'first_step',
            'open_arc_due', 'sample_problem', 'sample_fields', 'feed', 'finish_feed',
            'interval_run', 'interval_stencil', 'find_set', 'add_node_set', 'same_nodes',
            'state_finite', 'ring_write', '_output', '_begin', '_commit_work', 'log_substep',
            'log_context')
#: Of these, one call in so many is kept (their arguments hold the record and the node sets:
#: tens of thousands of floats each).
SPARSE = {'feed': 7, 'interval_run': 5, 'interval_stencil': 5, 'find_set': 5,
          'same_nodes': 5, '_output': 3, '_begin': 3, '_commit_work': 3, 'ring_write': 7,
          'log_substep': 3, 'log_context': 3}


def _captured_calls() -> tuple[dict[str, list[tuple[Any, ...]]], list[tuple[Any, ...]]]:
    """(rule -> arguments, returning): the arguments (deep-copied before the call: it
    writes its records) of the CAPTURED rules as real runs call them (a few scenarios, the
    tableaus dop853, dopri5 and 'auto'); of interval_steps' those that return (the loop's
    return located: INTERVAL_RETURNED) and the calls after them (which resume inside)."""
    calls: dict[str, list[tuple[Any, ...]]] = {name: [] for name in CAPTURED}
    originals = {name: getattr(rules, name) for name in CAPTURED}
    answers: list[int] = []   # interval_steps'

    seen: Counter[str] = Counter()

    def spy(name: str) -> Any:
        def call(*args: Any) -> Any:
            seen[name] += 1
            if seen[name] % SPARSE.get(name, 1) == 1 % SPARSE.get(name, 1):
                # (The estimator's block progress is an array.array: captured as a list.)
                calls[name].append(tuple(a.tolist() if isinstance(a, array) else a
                                         for a in deep_copy(args)))
            answer = originals[name](*args)
            if name == 'interval_steps':
                answers.append(answer)
            return answer
        return call

    for name in CAPTURED:
        setattr(rules, name, spy(name))
    try:
        for scenario_name, integrator, count in (
                ('rigid', 'auto', 601), ('rotor', 'dopri5', 120),
                ('separatrix_crossing', 'dop853', 120), ('moving_mass', 'auto', 60)):
            scenario = make_scenario(scenario_name)
            parameters = dict(scenario.estimator_parameters(), kernel='python',
                              integrator=integrator)
            estimator = AttitudeEstimator(EstimatorConfig.from_parameters(parameters))
            for sample in scenario.sample(60.0, 10.0)[:count]:
                estimator.feed(sample)
            estimator.finish()
    finally:
        for name, original in originals.items():
            setattr(rules, name, original)
    # Of the intervals: every return and the call after it (which resumes inside the
    # interval), a spread of the rest (a few with s = 1: nothing left to do).
    intervals = calls['interval_steps']
    returns = {k for k, answer in enumerate(answers) if answer == rules.INTERVAL_RETURNED}
    calls['interval_steps'] = [a for k, a in enumerate(intervals)
                               if k in returns or k - 1 in returns or k % 23 == 0]
    returning = [a for k, a in enumerate(intervals) if k in returns or k - 1 in returns]
    for name in CAPTURED:   # (spread over the runs)
        if len(calls[name]) > 400:
            calls[name] = calls[name][::len(calls[name]) // 200]
    return calls, returning


CAPTURED_CALLS, RETURNING = _captured_calls()

#: The uncertainty propagation's rules (satphase.core.uncertainty's façade calls them on its
#: record U): captured from the interpreted propagator over a real run's committed substeps.
UNCERTAINTY_RULES = ('lobatto', 'lobatto_count', 'u_inputs', 'u_derivative', 'u_column_step',
                     'u_stages', 'u_rows', 'u_inverse3', 'u_congruence', 'u_left_apply',
                     'u_apply', 'u_add_inputs', 'u_piece', 'uncertainty_propagate',
                     'uncertainty_step_error', 'u_accumulate', 'u_add_cross',
                     'uncertainty_fold', 'uncertainty_joint', 'u_to_momentum',
                     'uncertainty_covariance', 'uncertainty_state', 'uncertainty_record_size',
                     'u_momentum_covariance',
                     'u_key', 'u_find', 'u_take_slot', 'u_retire', 'u_new_sample',
                     'uncertainty_enter', 'uncertainty_live', 'u_row_propagate',
                     'uncertainty_rows')


def _captured_uncertainty_calls() -> dict[str, list[tuple[Any, ...]]]:
    """rule -> arguments of the UNCERTAINTY_RULES as the interpreted propagator calls them
    (folding, and keeping every block), over 6 s of a deforming body's substeps (a body-rate
    start, and one from the spatial momentum), at most 60 calls each, spread."""
    from satphase.core.uncertainty import UncertaintyPropagator
    calls: dict[str, list[tuple[Any, ...]]] = {name: [] for name in UNCERTAINTY_RULES}
    originals = {name: getattr(rules, name) for name in UNCERTAINTY_RULES}

    def spy(name: str) -> Any:
        def call(*args: Any) -> Any:
            if len(calls[name]) < 2000:   # (tuples as lists: the campaigns perturb them)
                calls[name].append(tuple(list(a) if isinstance(a, tuple) else a
                                         for a in deep_copy(args)))
            return originals[name](*args)
        return call

    scenario = make_scenario('antenna_axis3')
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(dict(
        scenario.estimator_parameters(), kernel='python')))
    substeps = []
    for sample in scenario.sample(6.0, 10.0):
        substeps.extend(estimator.feed(sample, need_substeps=True).substeps)
    substeps.extend(estimator.finish().substeps)
    for name in UNCERTAINTY_RULES:
        setattr(rules, name, spy(name))
    try:
        for body_rate, keep in ((True, False), (False, True)):
            propagator = UncertaintyPropagator(1e-6, 1e-6, 1e-5, 1e-6, 1e-5,
                                               body_rate_start=body_rate,
                                               keep_sensitivities=keep, kernel='python')
            propagator.add(substeps)
            propagator.covariance_flat()
    finally:
        for name, original in originals.items():
            setattr(rules, name, original)
    for name in UNCERTAINTY_RULES:
        if len(calls[name]) > 60:
            calls[name] = calls[name][::len(calls[name]) // 60][:60]
    return calls


CAPTURED_CALLS.update(_captured_uncertainty_calls())

# ------------------------------------------------------------------ the rules' inputs
long_long = st.integers(-2 ** 63, 2 ** 63 - 1)
small_int = st.one_of(st.integers(-3, 300), st.sampled_from((0, -1, 2 ** 62, -2 ** 63)))
rotvec = corrupted(st.tuples(direction, st.floats(-10.0, 1.0)).map(
    lambda t: [x * 10.0 ** t[1] for x in t[0]]))


@st.composite
def step_inputs(draw: st.DrawFn) -> tuple[float, float, float]:
    h = draw(scalar(st.floats(-12.0, 1.0).map(lambda e: 10.0 ** e)))
    error = draw(scalar(st.floats(-20.0, 0.0).map(lambda e: 10.0 ** e)))
    tolerance = draw(scalar(st.sampled_from((1e-12, 1e-9, 1e-6))))
    return h, error, tolerance


@st.composite
def nodes(draw: st.DrawFn, m: int) -> list[float]:
    """m stencil nodes: consecutive sample offsets, random (duplicates possible), or hostile."""
    kind = draw(st.sampled_from(('stencil', 'stencil', 'random', 'hostile')))
    if kind == 'stencil':
        first = draw(st.integers(-m, 0))
        return [float(first + i) for i in range(m)]
    if kind == 'random':
        return draw(st.lists(st.floats(-3.0, 3.0), min_size=m, max_size=m))
    return draw(corrupted(st.lists(st.floats(-3.0, 3.0), min_size=m, max_size=m)))


@st.composite
def node_values(draw: st.DrawFn, m: int) -> list[float]:
    """9 (J, v) values per node: one body's fields drifting slowly, sometimes hostile."""
    base = draw(body_fields())
    drift = draw(st.lists(st.floats(-1e-3, 1e-3), min_size=9, max_size=9))
    values = [b * (1.0 + i * d) for i in range(m) for b, d in zip(base, drift)]
    for _ in range(draw(st.sampled_from((0, 0, 0, 1, 2)))):
        values[draw(st.integers(0, len(values) - 1))] = draw(hostile)
    return values


def padded(draw: st.DrawFn, v: list[float]) -> list[float]:
    """v, sometimes with extra entries (that the rule must not read)."""
    return v + draw(st.lists(any_float, max_size=3))


@st.composite
def lagrange_args(draw: st.DrawFn) -> tuple[Any, ...]:
    m = draw(st.integers(0, rules.MAX_NODES))
    n = draw(st.integers(0, rules.MAX_ROWS))
    x = padded(draw, draw(nodes(m)))
    s = padded(draw, draw(corrupted(st.lists(st.floats(-3.0, 3.0), min_size=n + 1,
                                             max_size=n + 1)))[:n])
    W = padded(draw, draw(st.lists(any_float, min_size=n * m, max_size=n * m)))
    return tuple(x), m, tuple(s), n, W


@st.composite
def interpolate_args(draw: st.DrawFn) -> tuple[Any, ...]:
    m = draw(st.integers(1, rules.MAX_NODES))
    n = draw(st.integers(0, rules.MAX_ROWS))
    x = draw(nodes(m))
    s = draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))
    W = [0.0] * (n * m)
    try:
        rules.lagrange_weights(x, m, s, n, W)
    except ZeroDivisionError:
        pass
    W = draw(corrupted(st.just(W + [1.0])))[:n * m]
    values = padded(draw, draw(node_values(m)))
    rows = padded(draw, draw(st.lists(any_float, min_size=9 * n, max_size=9 * n)))
    return tuple(W), m, n, tuple(values), rows


@st.composite
def stage_args(draw: st.DrawFn) -> tuple[Any, ...]:
    m = draw(st.integers(1, rules.MAX_NODES))
    tableau = TABLEAUS[draw(st.sampled_from(sorted(TABLEAUS)))]
    c = list(tableau.c) if draw(st.booleans()) else draw(corrupted(st.just(list(tableau.c))))
    n = draw(st.integers(0, len(c)))
    x = draw(nodes(m))
    values = draw(node_values(m))
    s_a = draw(scalar(st.floats(0.0, 1.0)))
    s_b = draw(scalar(st.floats(0.0, 1.0)))
    rows = padded(draw, draw(st.lists(any_float, min_size=9 * n, max_size=9 * n)))
    return tuple(x), m, tuple(values), s_a, s_b, tuple(c), n, rows


@st.composite
def return_args(draw: st.DrawFn, root: bool) -> tuple[Any, ...]:
    """return_g's or return_root's arguments: a step of a real stencil from a real state,
    the loop record's start just ahead on the orbit (so that g crosses zero in the step),
    or a real record (g of one sign, mostly)."""
    tab = draw(st.integers(0, 1))
    c = TABLEAUS[sorted(TABLEAUS)[tab]].c
    n = len(c)
    m = draw(st.integers(1, 6))
    x = draw(nodes(m))
    values = draw(node_values(m))
    s_a = draw(scalar(st.floats(0.0, 1.0)))
    span = draw(scalar(st.sampled_from((0.1, 0.05, 1.0))))
    h = draw(scalar(st.floats(1e-4, 0.2)))
    attitude = draw(corrupted(quaternion))
    p = draw(momentum)
    norm = math.sqrt(sum(v * v for v in p))
    spatial = list(rules.quat_rotate(attitude, p)) if all(map(math.isfinite, attitude)) \
        else [0.0, 0.0, norm]
    record = draw(loop_record())
    if draw(st.booleans()):
        # Pi' = Pi x omega (omega = J Pi - v at the step's start): the start half a step on.
        f = values[:9]
        w = [a - b for a, b in zip(matvec(f[:6], p), f[6:9])]
        rate = [p[1] * w[2] - p[2] * w[1], p[2] * w[0] - p[0] * w[2],
                p[0] * w[1] - p[1] * w[0]]
        record[rules.L_START_MOMENTUM:rules.L_START_MOMENTUM + 3] = [
            a + 0.5 * h * r for a, r in zip(p, rate)]
        record[rules.L_INVERSE_NORM] = 1.0 / norm
        record[rules.L_LAST_G] = -0.5 * h * sum(r * r for r in rate)
    p = draw(corrupted(st.just(p)))
    norm = draw(st.one_of(st.just(norm), st.just(norm), hostile))
    head = (tab, tuple(x), m, tuple(values), tuple(c), n, s_a, span)
    tail = (tuple(attitude), tuple(p), tuple(spatial), norm, tuple(record))
    if not root:
        tau = draw(st.one_of(st.floats(0.0, 1.0).map(lambda t: t * h), hostile,
                             st.sampled_from((-1e-3, 0.0))))
        return (*head, tau, *tail)
    xtol = draw(st.one_of(st.just(ROOT_XTOL), st.just(ROOT_XTOL), hostile))
    rtol = draw(st.one_of(st.just(ROOT_RTOL), st.just(ROOT_RTOL), hostile))
    maxiter = draw(st.one_of(st.just(ROOT_MAXITER), st.just(ROOT_MAXITER),
                             st.sampled_from((0, -1, 1, 2, 5))))
    return (*head, h, *tail, xtol, rtol, maxiter)


@st.composite
def frozen_stale_args(draw: st.DrawFn) -> tuple[Any, ...]:
    f = draw(body_fields())
    scale = draw(st.floats(-3.0, 1.0).map(lambda e: 10.0 ** e))
    relative = draw(st.sampled_from((0.0, 1e-6, 1e-3, 3e-2)))
    reference = [v * (1.0 + relative * d) for v, d in
                 zip(f, draw(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9)))]
    p = draw(momentum)
    invariant = rules.frozen_invariant(reference, p) + draw(st.floats(-1e-3, 1e-3))
    norm = math.sqrt(sum(v * v for v in p))
    return (tuple(draw(corrupted(st.just(reference)))), draw(scalar(st.just(scale))),
            draw(scalar(st.just(invariant))), tuple(draw(corrupted(st.just(f)))),
            tuple(draw(corrupted(st.just(p)))), draw(scalar(st.just(norm))))


@st.composite
def period_args(draw: st.DrawFn) -> tuple[Any, ...]:
    """(moments ascending, |L|^2, E) of a rigid body (sometimes an axisymmetric one)."""
    d = sorted(draw(st.lists(moment, min_size=3, max_size=3)))
    if draw(st.integers(0, 4)) == 0:
        d[draw(st.integers(0, 1)) + 1] = d[0]
    p = draw(momentum)
    norm2 = sum(v * v for v in p)
    energy = 0.5 * sum(v * v / i for v, i in zip(p, d))
    return (tuple(draw(corrupted(st.just(d)))), draw(scalar(st.just(norm2))),
            draw(scalar(st.just(energy))))


@st.composite
def sample_args(draw: st.DrawFn, add: bool) -> tuple[Any, ...]:
    """sample_period's or add_sample's arguments: a real record, a sample a little later."""
    record = draw(loop_record())
    f = draw(fields)
    p = draw(vec3)
    time = draw(scalar(st.floats(0.0, 1.0).map(lambda dt: record[rules.L_SAMPLE_TIME] + dt)))
    energy = draw(scalar(st.just(0.5 * sum(a * b for a, b in zip(p, matvec(f[:6], p))))))
    moments = tuple(draw(corrupted(st.lists(moment, min_size=3, max_size=3).map(sorted))))
    internal_norm = draw(scalar(st.sampled_from((0.0, 1e-13, 0.04))))
    internal_zero = draw(scalar(st.just(1e-12)))
    if not add:
        return record, time, tuple(p), energy, tuple(f), moments, internal_norm, internal_zero
    separatrix_inverse = draw(scalar(st.just(1.0 / moments[1]) if moments[1] != 0.0
                                     else st.just(0.5)))
    period = draw(scalar(st.sampled_from((rules.NOT_DUE, 24.6, INF, 3.0))))
    return (record, time, tuple(p), energy, tuple(f), moments, separatrix_inverse,
            internal_norm, internal_zero, period)


# ------------------------------------------------------------------ a sample, an interval
@st.composite
def sample_inputs(draw: st.DrawFn) -> tuple[list[float], list[float]]:
    """(inertia, internal momentum) of a sample: real, physical, or one of each rejection
    (non-finite, out of range, not positive definite, below the minimum, no triangle)."""
    kind = draw(st.sampled_from(('real', 'real', 'physical', 'physical', 'range',
                                 'indefinite', 'tiny', 'triangle')))
    if kind == 'real':
        entries, lo, _ = draw(st.sampled_from(CAPTURED_CALLS['sample_problem']))
        entries = [v * (1.0 + d) for v, d in zip(entries, draw(st.lists(
            st.floats(-1e-3, 1e-3), min_size=6, max_size=6)))]
        lo = list(lo)
    else:
        entries = draw(inertia())
        lo = draw(st.one_of(st.just([0.0, 0.0, 0.0]),
                            st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3)))
    if kind == 'range':
        entries[draw(st.integers(0, 5))] = draw(st.sampled_from((1e51, -1e51, 1e50, 1e300)))
        lo[draw(st.integers(0, 2))] = draw(st.sampled_from((0.0, 1e50, -1e51, 1e300)))
    elif kind == 'indefinite':
        entries = [v * draw(st.sampled_from((-1.0, 1.0))) for v in entries]
    elif kind == 'tiny':
        entries = [v * draw(st.sampled_from((1e-49, 1e-51, 1e-55, 1e-200))) for v in entries]
    elif kind == 'triangle':
        entries[draw(st.sampled_from((0, 3, 5)))] *= draw(st.sampled_from((2.0, 10.0, 1e6)))
    return draw(corrupted(st.just(entries))), draw(corrupted(st.just(lo)))


@st.composite
def sample_problem_args(draw: st.DrawFn) -> tuple[Any, ...]:
    inertia, internal = draw(sample_inputs())
    tolerance = draw(scalar(st.sampled_from((1e-9, 0.0, 0.1))))
    return tuple(inertia), tuple(internal), tolerance


@st.composite
def sample_fields_args(draw: st.DrawFn) -> tuple[Any, ...]:
    inertia, internal = draw(sample_inputs())
    try:
        mid = rules.symmetric_eigenvalues(inertia)[1]
    except PYTHON_ERRORS:
        mid = 1.0
    mid = draw(scalar(st.just(mid)))
    f = padded(draw, draw(st.lists(any_float, min_size=9, max_size=9)))
    return tuple(inertia), tuple(internal), mid, f


@st.composite
def commit_args(draw: st.DrawFn) -> tuple[Any, ...]:
    """_commit's arguments: a real commit, its records and values perturbed or hostile."""
    args = list(draw(st.sampled_from(CAPTURED_CALLS['_commit'])))
    args[0] = draw(corrupted(st.just(args[0])))
    L = draw(loop_record()) if draw(st.integers(0, 3)) == 0 else list(args[1])
    args[1] = draw(corrupted(st.just(L)))
    args[1][rules.L_AXES:rules.L_AXES + 3] = L[rules.L_AXES:rules.L_AXES + 3]
    args[2] = draw(st.sampled_from((args[2], args[2], False)))
    for k in range(3, 10):
        args[k] = draw(scalar(st.just(args[k] * (1.0 + draw(st.floats(-1e-3, 1e-3))))))
    args[10] = tuple(draw(corrupted(st.just(list(args[10])))))
    for k in range(11, 14):
        args[k] = draw(scalar(st.just(args[k])))
    return tuple(args)


@st.composite
def span_speed(draw: st.DrawFn) -> tuple[float, float]:
    """(span, speed) of an interval: real ones, perturbed, or about the dopri5 turn."""
    if draw(st.booleans()):
        span, speed = draw(st.sampled_from(CAPTURED_CALLS['auto_tableau']))
        speed = speed * 10.0 ** draw(st.floats(-2.0, 2.0))
    else:
        span = draw(st.sampled_from((0.1, 0.02, 1.0, 60.0)))
        speed = AUTO_DOPRI5_TURN / span * draw(st.sampled_from(
            (1.0, 1.0 + 2.0 ** -52, 1.0 - 2.0 ** -53, 0.5, 2.0, 1e-300)))
    return draw(scalar(st.just(span))), draw(scalar(st.just(speed)))


@st.composite
def open_arc_args(draw: st.DrawFn) -> tuple[Any, ...]:
    record = draw(loop_record())
    periods = draw(scalar(st.sampled_from((1.5, 1.0, 0.0))))
    if draw(st.booleans()):   # just at the watchdog's count
        record[rules.L_PERIODS] = draw(st.sampled_from(
            (periods, math.nextafter(periods, INF), math.nextafter(periods, -INF))))
    return tuple(record), periods


#: interval_steps' tries: ordinary counts, or so many that the first try is one too many
#: (never NaN or below -2^53: tries that never count up would let it loop forever).
TRIES = (0.0, 0.0, 0.0, 1.0, 3.0, 4999.0, 1e300, INF, 0.5, -0.0, -3.0)


@st.composite
def interval_args(draw: st.DrawFn) -> tuple[Any, ...]:
    """interval_steps' arguments: a real interval's (often one that returns), perturbed
    (the tableau, where in the interval it starts, the next try's size, the tolerance, the
    counters, report, has_loop, max_substeps), sometimes hostile (then at most 20 tries)."""
    source = CAPTURED_CALLS['interval_steps']
    args = list(deep_copy(draw(st.sampled_from(RETURNING) if draw(st.booleans())
                               else st.sampled_from(source))))
    state, record = args[0], args[1]
    x, m, span = args[3], args[4], args[11]
    if draw(st.integers(0, 3)) == 0:   # the other tableau
        name = sorted(TABLEAUS)[1 - args[9]]
        c = TABLEAUS[name].c
        w_full = [0.0] * (len(c) * m)
        rules.lagrange_weights(x, m, c, len(c), w_full)
        args[6:11] = tuple(w_full), c, len(c), 1 - args[9], \
            1.0 / (TABLEAUS[name].error_order + 1)
    if draw(st.integers(0, 3)) == 0:
        state[rules.S_S] = draw(st.sampled_from((0.0, 0.5, 0.999, 1.0, -0.25))) \
            if draw(st.booleans()) else draw(st.floats(0.0, 1.0))
    if draw(st.booleans()):
        state[rules.S_STEP_GUESS] = span * 10.0 ** draw(st.floats(-1.7, 0.5))
    if draw(st.integers(0, 7)) == 0:   # so many substeps left that C's ceil fails
        state[rules.S_STEP_GUESS] = draw(st.sampled_from((1e-20, 1e-160, 1e-300, 5e-324)))
    if draw(st.integers(0, 7)) == 0:   # the return's brentq meets an infinity: a NaN
        record[rules.L_LAST_G] = draw(st.sampled_from((-INF, -1e300, -1e-300)))
    if draw(st.integers(0, 3)) == 0:
        args[14] = draw(st.sampled_from((1e-9, 1e-6, 1e-14, 1e-16)))
    if draw(st.integers(0, 3)) == 0:
        for k in range(rules.S_ATTITUDE, rules.S_MOMENTUM + 3):
            state[k] *= 1.0 + draw(st.floats(-1e-3, 1e-3))
    state[rules.S_TRIES] = draw(st.sampled_from(TRIES))
    args[19] = draw(st.booleans())
    if draw(st.integers(0, 5)) == 0:
        args[2] = False
    args[16] = draw(st.sampled_from((args[16], args[16], 0, 1, 2, 3, 10, -1)))
    if draw(st.integers(0, 2)) == 0:   # hostile
        tries = state[rules.S_TRIES]
        state[:] = draw(corrupted(st.just(state)))
        state[rules.S_TRIES] = tries
        axes = record[rules.L_AXES:rules.L_AXES + 3]
        record[:] = draw(corrupted(st.just(record)))
        record[rules.L_AXES:rules.L_AXES + 3] = axes
        for k in (3, 5, 6, 18):
            if draw(st.integers(0, 3)) == 0:
                args[k] = tuple(draw(corrupted(st.just(list(args[k])))))
        for k in (10, 11, 12, 13, 14, 15, 17):
            args[k] = draw(scalar(st.just(args[k])))
        args[16] = min(args[16], 20)
    return tuple(args)


def vecs(*strategies: st.SearchStrategy[Any]) -> st.SearchStrategy[tuple[Any, ...]]:
    """The arguments as a tuple, the vectors as tuples (a Vec: read only)."""
    return st.tuples(*strategies).map(
        lambda args: tuple(tuple(a) if isinstance(a, list) else a for a in args))


#: rule -> (its arguments, examples).
#: Parameters of the record rules whose entries are counts and indices (a contract: the C
#: indexes by them), never perturbed: the settings, the tableaus, the node sets, the kept
#: indices, the uncertainty rules' dense log (its rows' context offsets, its contexts' node
#: counts).
CONTRACT_PARAMETERS = frozenset({'C', 'T', 'sets', 'kept', 'log', 'contexts'})


def _perturbable(name: str, args: Sequence[Any]) -> list[int]:
    """The positions of ``name``'s float arguments and float sequences that may be
    perturbed (not the contract's, not int sequences)."""
    params = list(inspect.signature(getattr(rules, name)).parameters)
    return [k for k, a in enumerate(args) if params[k] not in CONTRACT_PARAMETERS and (
        type(a) is float or isinstance(a, (list, tuple)) and a and type(a[0]) is float)]


@st.composite
def captured(draw: st.DrawFn, name: str) -> tuple[Any, ...]:
    """A real call of ``name`` (CAPTURED_CALLS), often with one float of it (a float
    argument, or an entry of a float sequence: the state, the ring's samples, the loop
    record but its axes, the outputs) replaced by a nearby or a hostile value."""
    args = list(deep_copy(draw(st.sampled_from(CAPTURED_CALLS[name]))))
    spots = _perturbable(name, args)
    if spots and draw(st.integers(0, 2)) > 0:
        k = draw(st.sampled_from(spots))
        value = draw(st.one_of(st.sampled_from(HOSTILE), st.floats(-2.0, 2.0)))
        if type(args[k]) is float:
            args[k] = value
        else:
            # (a Vec the run passed as a tuple: perturbed as a list, which a Vec may be too)
            args[k] = list(args[k])
            entries = [i for i in range(len(args[k])) if len(args[k]) != rules.L_N or
                       not rules.L_AXES <= i < rules.L_AXES + 3]
            args[k][draw(st.sampled_from(entries))] = value
    return tuple(args)


@st.composite
def loop_close_args(draw: st.DrawFn) -> tuple[Any, ...]:
    """loop_close's arguments: a real record, a state a little after its last sample (Pi
    near the loop's start, or anywhere)."""
    record = draw(loop_record())
    start = record[rules.L_START_MOMENTUM:rules.L_START_MOMENTUM + 3]
    p = draw(st.one_of(st.lists(st.floats(-1e-3, 1e-3), min_size=3, max_size=3).map(
        lambda d: [a + b for a, b in zip(start, d)]), momentum))
    time = draw(scalar(st.floats(0.0, 1.0).map(lambda dt: record[rules.L_SAMPLE_TIME] + dt)))
    return (tuple(record), tuple(draw(corrupted(quaternion))), tuple(draw(corrupted(st.just(p)))),
            tuple(draw(vec3)), tuple(draw(corrupted(quaternion))), time,
            draw(scalar(st.floats(0.0, 60.0))),
            draw(scalar(st.sampled_from((24.6, 3.0, INF, 0.0)))),
            draw(scalar(st.sampled_from((0.0, 1e-13, 0.04)))), draw(scalar(moment)),
            draw(st.booleans()))


@st.composite
def secular_inputs(draw: st.DrawFn) -> tuple[tuple[float, ...], tuple[float, ...], float, float]:
    """(d, u, l2, norm) of the frozen gyrostat's secular equation: d ascending (repeated
    sometimes: equal moments), u with zeros (L_o along a principal axis) or hostile
    entries."""
    d = sorted(draw(st.lists(st.one_of(st.floats(-1.0, 1.0), st.just(0.25)), min_size=3,
                             max_size=3)))
    u = draw(corrupted(st.lists(st.one_of(st.just(0.0), st.floats(-1.0, 1.0)), min_size=3,
                                max_size=3)))
    norm = draw(scalar(st.floats(0.05, 3.0)))
    return tuple(d), tuple(u), norm * norm, norm


def secular_lambda(inputs: tuple[Any, ...]) -> st.SearchStrategy[float]:
    """A lambda near the poles (on one, sometimes) or anywhere."""
    return scalar(st.one_of(st.sampled_from(inputs[0]), st.floats(-3.0, 3.0),
                            st.sampled_from(inputs[0]).flatmap(
                                lambda pole: st.floats(-1e-6, 1e-6).map(lambda e: pole + e))))


#: Out of secular_roots and secular_between (SECULAR_ROOTS_MAX floats).
_NO_ROOTS = [0.0] * rules.SECULAR_ROOTS_MAX
secular_phi_args = secular_inputs().flatmap(
    lambda i: secular_lambda(i).map(lambda lam: (i[0], i[1], i[2], lam)))
secular_below_args = st.tuples(st.sampled_from((0, 1, 2)), secular_phi_args).map(
    lambda t: (t[0], *t[1]))
secular_inside_args = secular_inputs().flatmap(lambda i: st.tuples(
    secular_lambda(i), secular_lambda(i), st.sampled_from((0, 1, 2))).map(
        lambda t: (min(t[0], t[1]), max(t[0], t[1]), t[2], i[0], i[1], i[2])))
secular_between_args = secular_inputs().flatmap(lambda i: st.tuples(
    st.sampled_from(((i[0][0], i[0][1]), (i[0][1], i[0][2]))), st.sampled_from((2, 4))).map(
        lambda t: (t[0][0], t[0][1], i[0], i[1], i[2], list(_NO_ROOTS), t[1])))
secular_roots_args = secular_inputs().map(lambda i: (*i, list(_NO_ROOTS)))


#: The record rules (the estimator's state, feed and finish_feed): from captured calls.
RECORD_RULES = ('feed', 'finish_feed', 'interval_run', 'interval_stencil', 'find_set',
                'add_node_set', 'same_nodes', 'state_finite', 'ring_write', '_output', '_begin',
                '_commit_work', 'log_substep', 'log_context')

CASES: dict[str, tuple[st.SearchStrategy[tuple[Any, ...]], int]] = {
    'symmetric_eigenvalues': (vecs(corrupted(inertia())), 300),
    'quat_multiply': (vecs(corrupted(quaternion), corrupted(quaternion)), 150),
    'quat_normalize': (vecs(corrupted(st.tuples(quaternion, st.floats(-200.0, 200.0)).map(
        lambda t: [x * 10.0 ** t[1] for x in t[0]]))), 150),
    'advance': (vecs(corrupted(quaternion), rotvec, vec3), 200),
    'quat_rotate': (vecs(corrupted(quaternion), vec3), 150),
    'quat_from_rotvec': (vecs(rotvec), 200),
    'triangle_solid_angle': (vecs(corrupted(direction), corrupted(direction),
                                  corrupted(direction)), 200),
    'omega_energy': (vecs(fields, vec3), 150),
    'complete_elliptic_k': (vecs(st.one_of(
        st.floats(0.0, 1.0, exclude_max=True), st.floats(1.0, 17.0).map(lambda e: 1.0 - 10 ** -e),
        st.floats(-1e6, 0.0), hostile)), 200),
    'rigid_body_period': (period_args(), 250),
    'frozen_invariant': (vecs(fields, vec3), 150),
    'frozen_stale': (frozen_stale_args(), 200),
    'step_accepted': (step_inputs(), 150),
    'next_step': (st.tuples(step_inputs(), scalar(st.sampled_from((1.0 / 8.0, 1.0 / 5.0))),
                            st.booleans()).map(lambda t: (*t[0], t[1], t[2])), 200),
    'return_terms': (vecs(vec3, scalar(st.floats(0.1, 10.0)), fields, vec3), 150),
    'step_return': (vecs(loop_record(), fields, vec3, scalar(st.sampled_from((0.1, 0.5)))), 200),
    'add_step': (st.tuples(loop_record(), scalar(st.floats(-1.0, 1.0)),
                           scalar(st.floats(-0.1, 0.1)), scalar(st.floats(0.0, 10.0)), fields,
                           vec3, scalar(st.floats(0.0, 0.2))).map(
        lambda t: (t[0], t[1], t[2], t[3], tuple(t[4]), tuple(t[5]), t[6])), 250),
    'sample_period': (sample_args(add=False), 250),
    'add_sample': (sample_args(add=True), 400),
    'wrap_angle': (vecs(scalar(st.one_of(st.floats(-20.0, 20.0), st.floats(-1e17, 1e17),
                                         st.sampled_from((math.pi, -math.pi, 2 * math.pi))))),
                   200),
    'loop_close': (loop_close_args(), 300),
    'python_sum': (st.tuples(st.sampled_from((1, 2, 3)), *[scalar(st.one_of(
        st.floats(-2.0, 2.0), st.floats(-1e300, 1e300), st.floats(-1e-300, 1e-300)))] * 3), 300),
    'frozen_field': (vecs(*[scalar(st.floats(-3.0, 3.0))] * 12), 150),
    'frozen_period': (vecs(fields, vec3), 60),
    'secular_phi': (secular_phi_args, 200),
    'secular_below': (secular_below_args, 200),
    'secular_inside': (secular_inside_args, 150),
    'secular_between': (secular_between_args, 100),
    'secular_roots': (secular_roots_args, 100),
    '_diagonal': (st.tuples(st.one_of(st.integers(-3, 5), long_long)), 100),
    'lagrange_weights': (lagrange_args(), 150),
    'interpolate_rows': (interpolate_args(), 150),
    'stage_rows': (stage_args(), 150),
    'return_g': (return_args(root=False), 100),
    'return_root': (return_args(root=True), 100),
    'brent_begin': (st.tuples(st.lists(any_float, min_size=rules.B_N, max_size=rules.B_N),
                              scalar(st.floats(-2.0, 0.0)), scalar(st.floats(0.0, 2.0)),
                              scalar(st.floats(-1.0, 1.0)), scalar(st.floats(-1.0, 1.0)),
                              scalar(st.just(1e-14)), scalar(st.just(8.9e-16)), small_int), 200),
    'brent_next': (st.tuples(brent_record(), scalar(st.floats(-1.0, 1.0))), 200),
    '_brent_advance': (st.tuples(brent_record()), 200),
    '_brent_store': (st.tuples(brent_record(), *[scalar(st.floats(-2.0, 2.0))] * 8), 100),
    'symmetric_inverse': (vecs(corrupted(inertia())), 150),
    'symmetric_apply': (vecs(corrupted(inertia()), vec3), 100),
    'sample_problem': (sample_problem_args(), 250),
    'sample_fields': (sample_fields_args(), 150),
    'interval_speed': (st.one_of(st.sampled_from(CAPTURED_CALLS['interval_speed']).flatmap(
        lambda a: vecs(corrupted(st.just(list(a[0]))), corrupted(st.just(list(a[1]))))),
        vecs(fields, vec3)), 150),
    'auto_tableau': (span_speed(), 150),
    'first_step': (span_speed(), 150),
    'open_arc_due': (open_arc_args(), 100),
    'interval_steps': (interval_args(), 250),
    '_commit': (commit_args(), 200),
    **{name: (captured(name), 60 if name in ('feed', 'interval_run') else 40)
       for name in RECORD_RULES},
    **{name: (captured(name), 40) for name in UNCERTAINTY_RULES},
    'uncertainty_record_size': (st.tuples(st.integers(0, 10 ** 6)), 40),
}


def test_the_cases_cover_every_translated_rule():
    assert set(CASES) == translated_rules()
    assert set(rules.EXTERNAL) == {'rkmk_step', 'copy_floats', 'copy_ints'}


@needs_compiled
def test_the_extension_compiles_every_translated_rule(compiled):
    names = {name[5:] for name in dir(compiled) if name.startswith('rule_')}
    bound = {f'{name}_{form}' for name in rules.BOUND for form in ('bind', 'bound')}
    assert names == translated_rules() | bound


def test_bound_arguments_give_the_unbound_answers_and_only_buffers_bind(compiled):
    """rule_feed_bound on a capsule of the record's buffers (rules.BOUND) advances two copies
    of one record exactly as rule_feed does, answer and every buffer; a list (which the
    unbound call copies in and back) does not bind, and a foreign capsule is refused."""
    scenario = make_scenario('rotor')
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(dict(
        scenario.estimator_parameters(), kernel='compiled')))
    samples = scenario.sample(30.0, 10.0)
    for sample in samples[:40]:
        estimator.feed(sample)
    full = (estimator._n, estimator._e, estimator._l, estimator._wn, estimator._we,
            estimator._wl, estimator._tn, estimator._te, estimator._tl, estimator._rs,
            estimator._rf, estimator._rx, estimator._sets, estimator._c, estimator._t,
            *estimator._dense)

    def copies() -> list[Any]:
        sizes = [len(full[15]) // rules.D_N, len(full[16])]
        return [array(a.typecode, a) for a in full] + sizes

    one, two = copies(), copies()
    rest = [array('q', [s.stamp_ns for s in samples[40:60]]),
            array('d', [v for s in samples[40:60] for v in s.inertia]),
            array('d', [v for s in samples[40:60] for v in s.internal_momentum]), 20]
    outputs = [[array('q', [0] * rules.P_N), array('q', bytes(8 * 64)),
                array('d', bytes(8 * 64 * rules.O_N)), array('q', bytes(8 * 64)), 64]
               for _ in range(2)]
    answers = []
    for args, (p, *rows, n) in zip((one, two), outputs):
        p[rules.P_CTX_KEY] = -1
        answers.append(compiled.rule_feed(*args, *rest, p, *rows, n) if args is one else
                       compiled.rule_feed_bound(compiled.rule_feed_bind(*args), *rest, p,
                                                *rows, n))
    assert answers[0] == answers[1]
    assert one == two and outputs[0] == outputs[1]
    assert outputs[0][0][rules.P_NEXT] > 0
    with pytest.raises(TypeError):
        compiled.rule_feed_bind(*([list(one[0])] + one[1:]))
    with pytest.raises((TypeError, ValueError)):
        compiled.rule_feed_bound(compiled.rule_finish_feed_bind(
            *(one[:6] + one[9:])), *rest, *outputs[0])


def test_the_float_to_int_conversions_are_the_listed_ones():
    """The conservative cases of the C (int() / math.ceil / math.floor of a float, where
    the C fails beyond +-9.2e18, and int / int, where it fails beyond 2**53) are these
    calls, each of a count, an index, a code or a tableau's rows held as a float, but
    add_sample's int() of the loop record's axes and interval_steps' math.ceil of its
    substeps left (what ``conservative`` allows)."""
    tree = ast.parse(RULES_FILE.read_text(encoding='utf-8'))
    converting = Counter()
    for function in tree.body:
        if not isinstance(function, ast.FunctionDef):
            continue
        for node in ast.walk(function):
            if isinstance(node, ast.Call) and (
                    isinstance(node.func, ast.Name) and node.func.id == 'int' or
                    isinstance(node.func, ast.Attribute) and node.func.attr in ('ceil', 'floor')):
                converting[function.name, ast.unparse(node)] += 1
    assert converting == Counter({
        ('add_sample', 'int(L[L_AXES + 1])'): 1, ('add_sample', 'int(L[L_AXES + 2])'): 1,
        ('add_sample', 'int(L[L_AXES])'): 1,
        ('interval_steps', 'math.ceil(remaining * span / st[S_STEP_GUESS] - 1e-09)'): 1,
        ('interval_steps', 'int(float(max_substeps))'): 0,
        ('find_set', 'int(sets[SETS_COUNT])'): 1, ('find_set', 'int(sets[SETS_LAST])'): 1,
        ('add_node_set', 'int(sets[SETS_COUNT])'): 1, ('add_node_set', 'int(sets[SETS_NEXT])'): 1,
        ('add_node_set', 'int(kept[j])'): 1, ('add_node_set', 'int(T[tab * T_N + T_ROWS])'): 1,
        ('interval_stencil', 'int(C[C_ORDER])'): 1,
        ('interval_stencil', 'int(sets[base + SET_KM])'): 1,
        ('interval_stencil', 'int(sets[base + SET_IDX + j])'): 1,
        ('interval_run', 'int(C[C_ORDER])'): 1,
        ('interval_run', 'int(C[C_INTEGRATOR])'): 1, ('interval_run', 'int(kept)'): 1,
        ('interval_run', 'int(T[t + T_ROWS])'): 1, ('interval_run', 'int(C[C_MAX_SUBSTEPS])'): 1,
        ('interval_run', 'int(E[S_ACCEPTED])'): 1, ('interval_run', 'int(E[S_REJECTED])'): 1,
        ('interval_run', 'int(E[S_GAUGE_CHANGES])'): 1, ('feed', 'int(C[C_ORDER])'): 1,
        ('feed', 'int(C[C_CAP])'): 1,
        ('feed', 'int(C[C_LOOKAHEAD])'): 1,
        # the uncertainty record's column counts, the Gauss-Lobatto count, the pieces
        ('u_apply', 'int(U[base + UB_NCOLS])'): 1, ('u_accumulate', 'int(U[base + UB_NCOLS])'): 1,
        ('u_add_cross', 'int(U[base + UB_NCOLS])'): 1, ('lobatto_count', 'int((m + 5) * 0.5)'): 1,
        ('u_piece', 'int(math.ceil(rate * (t1 - t0) / U_MAX_TURN))'): 1,
        ('u_piece', 'math.ceil(rate * (t1 - t0) / U_MAX_TURN)'): 1,
        ('uncertainty_propagate', 'int(math.ceil(rate * (tb - ta) / U_MAX_TURN))'): 1,
        ('uncertainty_propagate', 'math.ceil(rate * (tb - ta) / U_MAX_TURN)'): 1,
        ('u_key', 'math.ceil((t_left + x * span) * 1000000000.0 - 0.5)'): 1,
        ('u_row_propagate', 'int(contexts[ctx + DC_KM])'): 1,
        ('uncertainty_rows', 'int(log[d + D_CONTEXT])'): 1,
        ('uncertainty_rows', 'int(contexts[ctx + DC_KM])'): 1,
        ('uncertainty_rows', 'int(contexts[ctx + DC_TABLEAU])'): 1}) - Counter()
    # int / int (sp_int_div): interval_run's nodes only (stamps differences over the span).
    translation = ctranslate.translate_module(rules)
    assert translation.count('sp_int_div(') == 1
    assert 'sp_int_div(' in translation.split('/* interval_run ')[1].split('/* ')[0]


#: The rules whose campaigns take a second or more (hundreds of examples of composite
#: inputs: real loop records, stencils, captured calls, perturbed): the full suite's only.
SLOW_CASES = frozenset({'add_sample', 'sample_period', 'frozen_stale', 'interpolate_rows',
                        'add_step', 'return_g', 'return_root', '_commit', 'stage_rows',
                        'step_return', 'interval_steps', 'sample_fields', 'loop_close',
                        'triangle_solid_angle', 'brent_begin', 'frozen_period',
                        'secular_inside', 'secular_between', 'secular_roots'})


@needs_compiled
@pytest.mark.parametrize('name', [pytest.param(name, marks=pytest.mark.slow)
                                  if name in SLOW_CASES else name for name in sorted(CASES)])
def test_compiled_rule_is_the_interpreted_one(compiled, name):
    strategy, examples = CASES[name]
    before = Counter({k: v for k, v in OUTCOMES.items() if k[0] == name})

    @settings(derandomize=True, deadline=None, max_examples=examples, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(strategy)
    def run(args: tuple[Any, ...]) -> None:
        check(compiled, name, args)

    run()
    seen = Counter({k: v for k, v in OUTCOMES.items() if k[0] == name})
    seen.subtract(before)
    # The strategies reach the ordinary cases, not only failures.
    assert seen[name, 'same'] + seen[name, 'nan-sign'] >= examples // 4, dict(seen)


@needs_compiled
def test_atan2_of_a_nan_is_pythons_nan(compiled):
    """CPython's math.atan2 returns its own NaN (+nan) for a NaN argument, glibc's atan2
    the argument's (here the x86 default NaN of 0 * inf, -nan): the C's sp_atan2 is
    CPython's m_atan2."""
    a = (0.19611613513818404, 0.0, 0.9805806756909201)
    c = (-INF, 0.0, 0.9805806756909201)   # triple: 0 * (-inf) -> -nan; denominator -inf
    expected = rules.triangle_solid_angle(a, a, c)
    got = compiled.rule_triangle_solid_angle(a, a, c)
    assert math.isnan(expected) and math.isnan(got)
    assert struct.pack('<d', got) == struct.pack('<d', expected)   # +nan: C gives -nan


# ------------------------------------------------------------------ fixed hostile cases
@needs_compiled
def test_hostile_values_everywhere(compiled):
    """Each rule with every argument float (and every vector entry) one hostile value."""
    for name in sorted(CASES):
        args = _ordinary_example(name)
        assert check(compiled, name, args) == 'same', name
        for value in HOSTILE:
            check(compiled, name, _replace_floats(name, args, value))


def _ordinary_example(name: str) -> tuple[Any, ...]:
    record = REAL_RECORDS[2]
    f = (1.0, 0.0, 0.0, 0.5, 0.0, 0.4, 0.0, 0.0, 0.0156)
    p = (0.2, 0.1, 1.0)
    q = (0.0, 0.0, 0.6, 0.8)
    c = TABLEAUS['dopri5'].c
    x = (-2.0, -1.0, 0.0, 1.0)
    values = f * 4
    examples: dict[str, tuple[Any, ...]] = {
        'symmetric_eigenvalues': ((1.0, 0.1, 0.0, 2.0, 0.2, 2.5),),
        'quat_multiply': (q, (0.6, 0.0, 0.0, 0.8)), 'quat_normalize': (q,),
        'advance': (q, (1e-3, 2e-3, 0.0), p), 'quat_rotate': (q, p),
        'quat_from_rotvec': ((0.1, 0.2, 0.3),),
        'triangle_solid_angle': ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        'omega_energy': (f, p), 'complete_elliptic_k': (0.5,),
        'rigid_body_period': ((1.0, 2.0, 2.5), 1.05, 0.23), 'frozen_invariant': (f, p),
        'frozen_stale': (f, 0.05, -0.12, f, p, 1.02), 'step_accepted': (0.01, 1e-13, 1e-12),
        'next_step': (0.01, 1e-13, 1e-12, 0.125, True),
        'return_terms': (p, 0.98, f, p), 'step_return': (record, f, p, 0.5),
        'add_step': (record, 0.01, 0.001, 0.22, f, p, 0.01),
        'sample_period': (record, 31.0, p, 0.22, f, (1.0, 2.0, 2.5), 0.04, 1e-12),
        'add_sample': (record, 31.0, p, 0.22, f, (1.0, 2.0, 2.5), 0.5, 0.0, 1e-12, 24.6),
        'wrap_angle': (4.0,),
        'python_sum': (2, 0.1, 0.2, 0.3), 'frozen_field': (*f[:6], 0.0, 0.0, 0.1, *p),
        'frozen_period': (f, p),
        'secular_phi': ((-0.2, 0.05, 0.15), (0.01, 0.0, 0.02), 1.04, 0.3),
        'secular_below': (2, (-0.2, 0.05, 0.15), (0.01, 0.0, 0.02), 1.04, 0.0),
        'secular_inside': (-0.2, 0.15, 2, (-0.2, 0.05, 0.15), (0.01, 0.0, 0.02), 1.04),
        'secular_between': (-0.2, 0.15, (-0.2, 0.05, 0.15), (0.01, 0.0, 0.02), 1.04,
                            [0.0] * rules.SECULAR_ROOTS_MAX, 2),
        'secular_roots': ((-0.2, 0.05, 0.15), (0.01, 0.0, 0.02), 1.04, 1.02,
                          [0.0] * rules.SECULAR_ROOTS_MAX),
        'loop_close': (record, q, p, p, q, 31.0, 3.0, 24.6, 0.0, 1.0, True),
        '_diagonal': (1,),
        'lagrange_weights': (x, 4, (0.2, 0.5), 2, [0.0] * 8),
        'interpolate_rows': ((0.1, 0.2, 0.3, 0.4), 4, 1, values, [0.0] * 9),
        'stage_rows': (x, 4, values, 0.2, 0.6, c, 7, [0.0] * 63),
        'return_g': (1, x, 4, values, c, 7, 0.2, 0.1, 0.02, q, p, p, 1.02, record),
        'return_root': (1, x, 4, values, c, 7, 0.2, 0.1, 0.05, q, p, p, 1.02, record,
                        ROOT_XTOL, ROOT_RTOL, 20),
        'brent_begin': ([0.0] * rules.B_N, 0.0, 1.0, -0.5, 0.5, 1e-14, 8.9e-16, 200),
        'brent_next': (BRENT_RECORDS[1], 0.1), '_brent_advance': (BRENT_RECORDS[2],),
        '_brent_store': (BRENT_RECORDS[1], *[0.5] * 8),
        'symmetric_inverse': ((1.0, 0.1, 0.0, 2.0, 0.2, 2.5),),
        'symmetric_apply': ((1.0, 0.1, 0.0, 2.0, 0.2, 2.5), p),
        'sample_problem': ((1.0, 0.1, 0.0, 2.0, 0.2, 2.5), (0.0, 0.0, 0.04), 1e-9),
        'sample_fields': ((1.0, 0.1, 0.0, 2.0, 0.2, 2.5), (0.0, 0.0, 0.04), 1.9, [0.0] * 9),
        'interval_speed': (f, p), 'auto_tableau': (0.1, 0.4), 'first_step': (0.1, 2.0),
        'open_arc_due': (record, 1.5),
        # A real interval whose loop returns (the return located by brentq).
        'interval_steps': deep_copy(RETURNING[0]),
        '_commit': deep_copy(CAPTURED_CALLS['_commit'][3]),
        **{name: deep_copy(CAPTURED_CALLS[name][0]) for name in RECORD_RULES},
        # The uncertainty rules: a real call each (a late one: blocks, a cross term).
        **{name: deep_copy(CAPTURED_CALLS[name][-1]) for name in UNCERTAINTY_RULES},
    }
    return examples[name]


def _replace_floats(name: str, args: tuple[Any, ...], value: float) -> tuple[Any, ...]:
    """Every float of ``args`` (vector entries too) ``value``, the loop record's axes
    and the record rules' contract parameters kept (so that the contract holds)."""
    out: list[Any] = []
    spots = set(_perturbable(name, args))
    for k, a in enumerate(args):
        if k not in spots:
            out.append(a)
        elif type(a) is float:
            out.append(value)
        elif isinstance(a, (list, tuple)):
            v = [value] * len(a)
            if len(a) == rules.L_N:
                v[rules.L_AXES:rules.L_AXES + 3] = a[rules.L_AXES:rules.L_AXES + 3]
            out.append(v if isinstance(a, list) else tuple(v))
        else:
            out.append(a)
    return tuple(out)


# ------------------------------------------------------------------ the translator refuses
_HEADER = 'from __future__ import annotations\n\nimport math\n\nVec = list\nOut = list\n\n\n'
#: (what, a good function, the same with one line outside the subset, marked '# bad').
REFUSED = [
    ('a list comprehension', 'def f(v: Vec) -> float:\n    w = 1.0\n    return w\n',
     'def f(v: Vec) -> float:\n    w = [x for x in range(3)]  # bad\n    return 1.0\n'),
    ('a string', 'def f(x: float) -> float:\n    y = 2.0\n    return x\n',
     "def f(x: float) -> float:\n    y = 'two'  # bad\n    return x\n"),
    ('an unannotated parameter', 'def f(x: float) -> float:\n    return x\n',
     'def f(x) -> float:  # bad\n    return x\n'),
    ('a float assigned to an int variable',
     'def f(n: int) -> int:\n    k = n\n    k = 3\n    return k\n',
     'def f(n: int) -> int:\n    k = n\n    k = 3.5  # bad\n    return k\n'),
    ('a write to a Vec', 'def f(v: Out) -> None:\n    v[0] = 1.0\n',
     'def f(v: Vec) -> None:\n    v[0] = 1.0  # bad\n'),
    ('a call of an unknown function', 'def f(x: float) -> float:\n    return math.sqrt(x)\n',
     'def f(x: float) -> float:\n    return frobnicate(x)  # bad\n'),
    ('a math function outside the subset',
     'def f(x: float) -> float:\n    return math.sqrt(x)\n',
     'def f(x: float) -> float:\n    return math.exp(x)  # bad\n'),
    ('a negative constant index', 'def f(v: Vec) -> float:\n    return v[2]\n',
     'def f(v: Vec) -> float:\n    return v[-1]  # bad\n'),
    ('** on ints', 'def f(n: int) -> float:\n    return float(n) ** 2.0\n',
     'def f(n: int) -> int:\n    return n ** 2  # bad\n'),
]


def _module(tmp_path: Path, name: str, source: str) -> Any:
    path = tmp_path / f'{name}.py'
    path.write_text(_HEADER + source, encoding='utf-8')
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[name]
    return module


@pytest.mark.parametrize('what, good, bad', REFUSED, ids=[case[0] for case in REFUSED])
def test_the_translator_refuses_what_is_outside_the_subset(tmp_path, what, good, bad):
    tag = f'subset_case_{REFUSED.index((what, good, bad))}'
    # The same function without the bad line translates.
    assert ' sr_f(' in ctranslate.translate_module(_module(tmp_path, f'{tag}_good', good))
    module = _module(tmp_path, f'{tag}_bad', bad)
    line = next(i for i, text in enumerate((_HEADER + bad).splitlines(), 1) if '# bad' in text)
    with pytest.raises(ctranslate.TranslationError) as raised:
        ctranslate.translate_module(module)
    assert str(raised.value).startswith(f'line {line}:'), (what, str(raised.value))


# ------------------------------------------------------------------ rules.py's imports
def test_rules_imports_nothing_of_satphase_but_its_constants():
    tree = ast.parse(RULES_FILE.read_text(encoding='utf-8'))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0
            imported.add(node.module or '')
    ours = {name for name in imported if name.split('.')[0] == 'satphase'}
    assert ours == {'satphase.core.constants'}
    assert imported - ours <= {'__future__', 'math', 'collections.abc', 'typing'}
