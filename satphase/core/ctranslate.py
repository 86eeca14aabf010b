"""The kernel subset of Python, and its translation to C.

The estimator's rules (:mod:`satphase.core.rules`) are written once, in a small subset of
Python that runs as it is (the reference) and that this module translates, function by
function and operation by operation, into C (the compiled kernel, included by the
generated ``core/_rkmk.c``). The subset is what C can say with the same meaning:

* types, from the annotations: ``float`` (C ``double``), ``int`` (``long long``), ``bool``
  (``int``), ``Vec`` (a sequence of floats that the function reads: ``const double *``),
  ``Out`` (one it writes: ``double *``); a function returns one of the scalars, ``None``, or
  ``tuple[float, ...]`` (a struct of doubles, which the caller unpacks);
* statements: assignment to a name, to ``out[i]`` or to a tuple of names (from a tuple, a
  ``Vec`` or a call that returns a tuple), ``+=``/``-=``/``*=``, ``if``/``elif``/``else``,
  ``while``, ``for i in range(...)``, ``break``, ``continue``, ``return``, a call as a
  statement, and a local array ``name = [0.0] * N`` (``N`` a constant);
* expressions: float, int and bool constants, names (locals, parameters, the module's
  constants), ``+ - * / **`` (Python's meaning: ``/`` is checked, ``**`` is CPython's
  ``float_pow``), unary ``-`` and ``not``, ``and``/``or`` of bools, comparisons, ``x if c
  else y``, ``v[i]``, calls of the module's functions (a tuple literal may be passed for a
  ``Vec``) and of ``math.sqrt/sin/cos/acos/atan2/fabs/isnan/isinf/isfinite/ceil/fmod/remainder``,
  ``abs``, ``min``/``max`` of two, ``float`` and ``int``.

Bit identity with the interpreted form rests on what :mod:`satphase.core.codegen` says of
the generated steps: every operation fully parenthesised as Python's syntax tree has it,
no reassociation (``-ffp-contract=off``, no fast-math), the C library's functions (which
:mod:`math` calls), and Python's ``min``/``max`` (the first unless the second is strictly
less/more). Where Python raises (a zero divisor, a math domain error, an overflow of
``**``, ``int`` of a non-finite float) the C sets ``*fail`` and returns at once, and so do
its callers: the caller of the kernel then runs the interpreted form, which raises.

Standard library only.
"""

from __future__ import annotations

import ast
import inspect
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType

__all__ = ['RULES_PRELUDE', 'TranslationError', 'python_wrappers', 'translate_module']

_C_TYPES = {'float': 'double', 'int': 'long long', 'bool': 'int', 'Vec': 'const double *',
            'Out': 'double *', 'IVec': 'const long long *', 'IOut': 'long long *',
            'None': 'void'}
#: The sequence types: (element type, the sequence types an argument of this type may be).
_SEQUENCES = {'Vec': ('float', ('Vec', 'Out')), 'Out': ('float', ('Out',)),
              'IVec': ('int', ('IVec', 'IOut')), 'IOut': ('int', ('IOut',))}
_BINARY = {ast.Add: '+', ast.Sub: '-', ast.Mult: '*'}
_COMPARE = {ast.Lt: '<', ast.LtE: '<=', ast.Gt: '>', ast.GtE: '>=', ast.Eq: '==',
            ast.NotEq: '!='}
#: math.<name> -> (C expression with {0}, {1}, result type, checked like CPython's math_1).
_MATH = {'sqrt': ('sp_sqrt({0}, fail)', 'float'), 'sin': ('sp_sin({0}, fail)', 'float'),
         'cos': ('sp_cos({0}, fail)', 'float'), 'acos': ('sp_acos({0}, fail)', 'float'),
         'atan2': ('sp_atan2({0}, {1})', 'float'), 'fabs': ('fabs({0})', 'float'),
         'isnan': ('(isnan({0}) != 0)', 'bool'), 'isinf': ('(isinf({0}) != 0)', 'bool'),
         'isfinite': ('(isfinite({0}) != 0)', 'bool'), 'ceil': ('sp_ceil({0}, fail)', 'int'),
         'copysign': ('copysign({0}, {1})', 'float'),
         'fmod': ('sp_fmod({0}, {1}, fail)', 'float'),
         'remainder': ('sp_remainder({0}, {1}, fail)', 'float')}
#: Calls that may set *fail (so the statement holding one is followed by a check).
_FALLIBLE = re.compile(
    r'\b(sp_(div|sqrt|sin|cos|acos|pow|int|int_div|imod|ceil|fmod|remainder)|sr_\w+)\(')


#: C helpers the translations call (after codegen's sp_div, sp_checked, sp_sqrt/sin/cos).
RULES_PRELUDE = r'''
/* math.acos: a domain error where CPython's math_1 raises. */
static inline double sp_acos(double x, int *fail) { return sp_checked(x, acos(x), fail); }

/* math.atan2 as CPython's m_atan2: its own NaN (not an argument's), its infinities. */
static double sp_atan2(double y, double x)
{
    if (isnan(x) || isnan(y))
        return NAN;
    if (isinf(y)) {
        if (isinf(x))
            return copysign(copysign(1.0, x) == 1.0 ? 0.25 * 3.141592653589793
                                                    : 0.75 * 3.141592653589793, y);
        return copysign(0.5 * 3.141592653589793, y);
    }
    if (isinf(x) || y == 0.0)
        return copysign(copysign(1.0, x) == 1.0 ? 0.0 : 3.141592653589793, y);
    return atan2(y, x);
}

/* math.fmod as CPython's math_fmod: x for a finite x and an infinite y; a domain error
 * (ValueError) where fmod gives a NaN of arguments that are not. */
static double sp_fmod(double x, double y, int *fail)
{
    double r;
    if (isinf(y) && isfinite(x))
        return x;
    r = fmod(x, y);
    if (isnan(r) && !isnan(x) && !isnan(y))
        *fail = 1;
    return r;
}

/* math.remainder as CPython's m_remainder (through math_2: a domain error where it gives a
 * NaN of arguments that are not): IEEE 754 remainder, halfway cases to the even multiple. */
static double sp_remainder(double x, double y, int *fail)
{
    if (isfinite(x) && isfinite(y)) {
        double absx, absy, c, m, r;
        if (y == 0.0) {
            *fail = 1;
            return NAN;
        }
        absx = fabs(x);
        absy = fabs(y);
        m = fmod(absx, absy);
        c = absy - m;
        if (m < c)
            r = m;
        else if (m > c)
            r = -c;
        else
            r = m - 2.0 * fmod(0.5 * (absx - m), absy);
        return copysign(1.0, x) * r;
    }
    if (isnan(x))
        return x;
    if (isnan(y))
        return y;
    if (isinf(x)) {
        *fail = 1;
        return NAN;
    }
    return x;
}

/* rules.copy_floats, rules.copy_ints: a slice assigned (the same length). */
static inline void sp_copy_floats(double *dst, long long d, const double *src, long long s,
                                  long long n, int *fail)
{
    (void)fail;
    memmove(dst + d, src + s, (size_t)n * sizeof(double));
}

static inline void sp_copy_ints(long long *dst, long long d, const long long *src,
                                long long s, long long n, int *fail)
{
    (void)fail;
    memmove(dst + d, src + s, (size_t)n * sizeof(long long));
}

/* Python's min(a, b) / max(a, b): the first unless the second is strictly less / more. */
static inline double sp_min(double a, double b) { return b < a ? b : a; }
static inline double sp_max(double a, double b) { return b > a ? b : a; }
static inline long long sp_imin(long long a, long long b) { return b < a ? b : a; }
static inline long long sp_imax(long long a, long long b) { return b > a ? b : a; }

/* libm's pow through a pointer, so that the compiler cannot turn pow(x, 2.0) into x * x
 * (not always the same last bit). */
static double (*volatile sp_libm_pow)(double, double) = pow;

static inline int sp_odd_integer(double y) { return fmod(fabs(y), 2.0) == 1.0; }

/* CPython's float_pow: its special cases, and its errors (a zero to a negative power, a
 * negative base to a fractional power (a complex), an overflow). */
static double sp_pow(double x, double y, int *fail)
{
    double r;
    int negate = 0;
    if (y == 0.0)
        return 1.0;
    if (isnan(x))
        return x;
    if (isnan(y))
        return x == 1.0 ? 1.0 : y;
    if (isinf(y)) {
        x = fabs(x);
        if (x == 1.0)
            return 1.0;
        return (y > 0.0) == (x > 1.0) ? fabs(y) : 0.0;
    }
    if (isinf(x)) {
        if (y > 0.0)
            return sp_odd_integer(y) ? x : fabs(x);
        return sp_odd_integer(y) ? copysign(0.0, x) : 0.0;
    }
    if (x == 0.0) {
        if (y < 0.0) {
            *fail = 1;
            return 0.0;
        }
        return sp_odd_integer(y) ? x : 0.0;
    }
    if (x < 0.0) {
        if (y != floor(y)) {
            *fail = 1;
            return 0.0;
        }
        x = -x;
        negate = sp_odd_integer(y);
    }
    if (x == 1.0)
        return negate ? -1.0 : 1.0;
    r = sp_libm_pow(x, y);
    if (negate)
        r = -r;
    if (isinf(r)) {
        *fail = 1;
        return 0.0;
    }
    return r;
}

/* int(x) of a float (towards zero; an error for a non-finite x), within long long. */
static inline long long sp_int(double x, int *fail)
{
    if (!(x > -9.2e18 && x < 9.2e18)) {
        *fail = 1;
        return 0;
    }
    return (long long)x;
}

/* math.ceil (an int in Python; an error for a non-finite x). */
static inline long long sp_ceil(double x, int *fail) { return sp_int(ceil(x), fail); }

/* int / int: Python's correctly rounded quotient is the doubles' below 2^53. */
static inline double sp_int_div(long long a, long long b, int *fail)
{
    const long long big = 1LL << 53;
    if (b == 0 || a >= big || a <= -big || b >= big || b <= -big) {
        *fail = 1;
        return 0.0;
    }
    return (double)a / (double)b;
}

/* Python's int % int (the sign of the divisor). */
static inline long long sp_imod(long long a, long long b, int *fail)
{
    long long r;
    if (b == 0) {
        *fail = 1;
        return 0;
    }
    r = a % b;
    return (r != 0 && ((r < 0) != (b < 0))) ? r + b : r;
}
'''


#: C helpers of the Python-callable wrappers (python_wrappers).
WRAPPER_PRELUDE = r'''
static inline int sp_long(PyObject *o, long long *out)
{
    int overflow = 0;
    if (!PyLong_CheckExact(o))
        return 0;
    *out = PyLong_AsLongLongAndOverflow(o, &overflow);
    return !overflow && !(*out == -1 && PyErr_Occurred());
}

static inline int sp_bool(PyObject *o, int *out)
{
    if (o != Py_True && o != Py_False)
        return 0;
    *out = o == Py_True;
    return 1;
}

/* A sequence argument: a list or tuple of exact floats (of ints: IVec, IOut) copied in (an
 * Out's list written back only after the rule succeeded), or a C-contiguous float64 (int64)
 * buffer used in place (so big arrays cost nothing; a rule that fails may have written to
 * one). */
typedef struct {
    void *data;
    Py_ssize_t n;
    int has_view;
    Py_buffer view;
    double small[64];
} sp_vec;

static int sp_vec_get(PyObject *o, sp_vec *v, int ints, int writable)
{
    Py_ssize_t i;
    v->data = v->small;
    v->n = 0;
    if (PyList_CheckExact(o) || (PyTuple_CheckExact(o) && !writable)) {
        PyObject **items = PySequence_Fast_ITEMS(o);
        v->n = PySequence_Fast_GET_SIZE(o);
        if (v->n > 64 && (v->data = PyMem_Malloc(8 * (size_t)v->n)) == NULL)
            return 0;
        for (i = 0; i < v->n; i++) {
            if (!(ints ? sp_long(items[i], (long long *)v->data + i)
                       : sp_float(items[i], (double *)v->data + i)))
                return 0;
        }
        return 1;
    }
    if (PyObject_CheckBuffer(o)) {
        if (PyObject_GetBuffer(o, &v->view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT |
                               (writable ? PyBUF_WRITABLE : 0)) < 0) {
            PyErr_Clear();
            return 0;
        }
        v->has_view = 1;
        if (v->view.itemsize != 8 || v->view.format == NULL || v->view.format[0] == 0 ||
                v->view.format[1] != 0 || strchr(ints ? "lq" : "d", v->view.format[0]) == NULL)
            return 0;
        v->data = v->view.buf;
        v->n = v->view.len / 8;
        return 1;
    }
    return 0;
}

/* Write a list's copy back into it (a buffer was used in place); 0 on failure. */
static int sp_vec_put(PyObject *o, const sp_vec *v, int ints)
{
    Py_ssize_t i;
    if (v->has_view)
        return 1;
    for (i = 0; i < v->n; i++) {
        PyObject *x = ints ? PyLong_FromLongLong(((long long *)v->data)[i])
                           : PyFloat_FromDouble(((double *)v->data)[i]);
        if (x == NULL)
            return 0;
        PyList_SetItem(o, i, x);
    }
    return 1;
}

static void sp_vec_free(sp_vec *v)
{
    if (v->has_view)
        PyBuffer_Release(&v->view);
    else if (v->data != v->small)
        PyMem_Free(v->data);
    v->has_view = 0;
    v->data = v->small;
}

/* rules_strict(True): a failing translation raises ArithmeticError instead of running the
 * interpreted rule (the tests' view of where the C fails). */
static int sp_strict = 0;

static PyObject *rules_strict(PyObject *self, PyObject *flag)
{
    (void)self;
    sp_strict = PyObject_IsTrue(flag) == 1;
    Py_RETURN_NONE;
}

/* The interpreted rule (satphase.core.rules.<name>): what runs where the C would not. */
static PyObject *sp_interpreted(const char *name, PyObject *const *args, Py_ssize_t nargs)
{
    PyObject *module = PyImport_ImportModule("satphase.core.rules"), *rule, *out;
    if (module == NULL)
        return NULL;
    rule = PyObject_GetAttrString(module, name);
    Py_DECREF(module);
    if (rule == NULL)
        return NULL;
    out = PyObject_Vectorcall(rule, args, (size_t)nargs, NULL);
    Py_DECREF(rule);
    return out;
}
'''


class TranslationError(Exception):
    """Source outside the kernel subset (the message names the line)."""


@dataclass
class _Function:
    name: str
    params: list[tuple[str, str]]
    returns: str                      # 'float', 'int', 'bool', 'None' or 'tuple<n>'
    node: ast.FunctionDef


@dataclass
class _Scope:
    function: _Function
    types: dict[str, str] = field(default_factory=dict)
    arrays: dict[str, tuple[str, int]] = field(default_factory=dict)
    temps: int = 0


def _returns(node: ast.expr | None) -> str:
    if node is None or (isinstance(node, ast.Constant) and node.value is None):
        return 'None'
    if isinstance(node, ast.Name) and node.id in ('float', 'int', 'bool'):
        return node.id
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and \
            node.value.id == 'tuple' and isinstance(node.slice, ast.Tuple) and \
            all(isinstance(e, ast.Name) and e.id == 'float' for e in node.slice.elts):
        return f'tuple{len(node.slice.elts)}'
    raise TranslationError(f'line {node.lineno}: return type {ast.unparse(node)}')


def _struct(kind: str) -> str:
    return f'sp_t{kind[5:]}'


class _Translator:
    def __init__(self, module: ModuleType, prefix: str) -> None:
        self.module = module
        self.prefix = prefix
        self.tree = ast.parse(inspect.getsource(module))
        self.functions: dict[str, _Function] = {}
        self.constants: dict[str, float | int] = {}
        self.tuples: set[int] = set()
        self.external: dict[str, str] = dict(getattr(module, 'EXTERNAL', {}))
        for stmt in self.tree.body:
            if isinstance(stmt, ast.FunctionDef):
                params = []
                for a in stmt.args.args:
                    if not (isinstance(a.annotation, ast.Name) and a.annotation.id in _C_TYPES):
                        raise TranslationError(f'line {stmt.lineno}: parameter {a.arg} of '
                                               f'{stmt.name} needs a subset type')
                    params.append((a.arg, a.annotation.id))
                returns = _returns(stmt.returns)
                if returns.startswith('tuple'):
                    self.tuples.add(int(returns[5:]))
                self.functions[stmt.name] = _Function(stmt.name, params, returns, stmt)
        for name in dir(module):
            value = getattr(module, name)
            if name.isupper() and type(value) in (float, int):
                self.constants[name] = value

    # ------------------------------------------------------------------ expressions
    def fail(self, node: ast.AST, what: str) -> TranslationError:
        return TranslationError(f'line {getattr(node, "lineno", "?")}: {what}: '
                                f'{ast.unparse(node) if isinstance(node, ast.AST) else node}')

    def expr(self, node: ast.expr, scope: _Scope) -> tuple[str, str]:
        """(C text, type) of an expression."""
        if isinstance(node, ast.Constant):
            if type(node.value) is bool:
                return ('1' if node.value else '0'), 'bool'
            if type(node.value) is float:
                text = repr(node.value)
                if 'inf' in text or 'nan' in text:
                    raise self.fail(node, 'a non-finite constant')
                return text, 'float'
            if type(node.value) is int:
                return f'{node.value}LL', 'int'
            raise self.fail(node, 'a constant')
        if isinstance(node, ast.Name):
            if node.id in scope.types:
                return node.id, scope.types[node.id]
            if node.id in self.constants:
                value = self.constants[node.id]
                return (repr(value), 'float') if type(value) is float else \
                    (f'{value}LL', 'int')
            raise self.fail(node, 'an unknown name')
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
                node.value.id == 'math' and node.attr in ('pi', 'inf', 'nan'):
            return {'pi': '3.141592653589793', 'inf': 'INFINITY', 'nan': 'NAN'}[node.attr], \
                'float'
        if isinstance(node, ast.UnaryOp):
            text, kind = self.expr(node.operand, scope)
            if isinstance(node.op, ast.USub) and kind in ('float', 'int'):
                return f'(-{text})', kind
            if isinstance(node.op, ast.Not) and kind == 'bool':
                return f'(!{text})', 'bool'
            raise self.fail(node, 'a unary operation')
        if isinstance(node, ast.BinOp):
            return self.binary(node, scope)
        if isinstance(node, ast.BoolOp):
            parts = [self.expr(v, scope) for v in node.values]
            if any(k != 'bool' for _, k in parts):
                raise self.fail(node, '"and"/"or" of non-bools')
            op = ' && ' if isinstance(node.op, ast.And) else ' || '
            return '(' + op.join(t for t, _ in parts) + ')', 'bool'
        if isinstance(node, ast.Compare):
            terms, left = [], node.left
            for cmp, right in zip(node.ops, node.comparators):
                c_op = _COMPARE.get(type(cmp))
                if c_op is None:
                    raise self.fail(node, 'a comparison')
                (a, ka), (b, kb) = self.expr(left, scope), self.expr(right, scope)
                if 'float' not in (ka, kb) and ka != kb:
                    raise self.fail(node, 'a comparison of different types')
                terms.append(f'({a} {c_op} {b})')
                left = right
            return ('(' + ' && '.join(terms) + ')' if len(terms) > 1 else terms[0]), 'bool'
        if isinstance(node, ast.IfExp):
            test, kt = self.expr(node.test, scope)
            (a, ka), (b, kb) = self.expr(node.body, scope), self.expr(node.orelse, scope)
            if kt != 'bool' or ka != kb:
                raise self.fail(node, 'a conditional expression (bool test, same types)')
            return f'({test} ? {a} : {b})', ka
        if isinstance(node, ast.Subscript):
            base, kind = self.expr(node.value, scope)
            index, ki = self.expr(node.slice, scope)
            if kind not in _SEQUENCES or ki != 'int':
                raise self.fail(node, 'an index (of a sequence, by an int)')
            if isinstance(node.slice, ast.UnaryOp):
                raise self.fail(node, 'a negative index')
            return f'{base}[{index}]', _SEQUENCES[kind][0]
        if isinstance(node, ast.Call):
            return self.call(node, scope)
        raise self.fail(node, 'an expression outside the kernel subset')

    def binary(self, node: ast.BinOp, scope: _Scope) -> tuple[str, str]:
        (a, ka), (b, kb) = self.expr(node.left, scope), self.expr(node.right, scope)
        if ka not in ('float', 'int') or kb not in ('float', 'int'):
            raise self.fail(node, 'arithmetic on non-numbers')
        kind = 'int' if ka == kb == 'int' else 'float'
        op = _BINARY.get(type(node.op))
        if op is not None:
            return f'({a} {op} {b})', kind
        if isinstance(node.op, ast.Div):
            if kind == 'int':
                return f'sp_int_div({a}, {b}, fail)', 'float'
            return f'sp_div({self.as_float(a, ka)}, {self.as_float(b, kb)}, fail)', 'float'
        if isinstance(node.op, ast.Mod) and kind == 'int':
            return f'sp_imod({a}, {b}, fail)', 'int'
        if isinstance(node.op, ast.Pow) and kind == 'float':
            return f'sp_pow({self.as_float(a, ka)}, {self.as_float(b, kb)}, fail)', 'float'
        raise self.fail(node, 'an arithmetic operation')

    @staticmethod
    def as_float(text: str, kind: str) -> str:
        return text if kind == 'float' else f'((double){text})'

    def call(self, node: ast.Call, scope: _Scope) -> tuple[str, str]:
        if node.keywords:
            raise self.fail(node, 'keyword arguments')
        func = node.func
        if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and \
                func.value.id == 'math' and func.attr in _MATH:
            template, kind = _MATH[func.attr]
            values = [self.expr(a, scope) for a in node.args]
            if any(k != 'float' for _, k in values):
                raise self.fail(node, f'math.{func.attr} of a non-float')
            return template.format(*(t for t, _ in values)), kind
        if not isinstance(func, ast.Name):
            raise self.fail(node, 'a call')
        name = func.id
        if name in ('min', 'max') and len(node.args) == 2:
            (a, ka), (b, kb) = (self.expr(x, scope) for x in node.args)
            if ka != kb or ka not in ('float', 'int'):
                raise self.fail(node, f'{name} of two numbers of one type')
            helper = f'sp_{name}' if ka == 'float' else f'sp_i{name}'
            return f'{helper}({a}, {b})', ka
        if name == 'abs' and len(node.args) == 1:
            text, kind = self.expr(node.args[0], scope)
            if kind == 'float':
                return f'fabs({text})', 'float'
            if kind == 'int':
                return f'llabs({text})', 'int'
        if name == 'float' and len(node.args) == 1:
            text, kind = self.expr(node.args[0], scope)
            if kind in ('float', 'int'):
                return self.as_float(text, kind), 'float'
        if name == 'int' and len(node.args) == 1:
            text, kind = self.expr(node.args[0], scope)
            if kind == 'float':
                return f'sp_int({text}, fail)', 'int'
            if kind == 'int':
                return text, 'int'
        target = self.functions.get(name)
        if target is None:
            raise self.fail(node, 'a call of a function outside the module')
        if len(node.args) != len(target.params):
            raise self.fail(node, 'the wrong number of arguments')
        args: list[str] = []
        for arg, (pname, ptype) in zip(node.args, target.params):
            if ptype in ('Vec', 'IVec') and isinstance(arg, ast.Subscript) and \
                    isinstance(arg.slice, ast.Slice) and arg.slice.step is None and \
                    arg.slice.lower is not None:
                # v[a:b] passed for a Vec: the elements from a (Python: a copy of a:b).
                base, kind = self.expr(arg.value, scope)
                lower, kl = self.expr(arg.slice.lower, scope)
                if kind not in _SEQUENCES[ptype][1] or kl != 'int':
                    raise self.fail(arg, f'a slice (of a {ptype}, from an int)')
                args.append(f'({base} + {lower})')
                continue
            if ptype == 'Vec' and isinstance(arg, ast.Tuple):
                items = [self.expr(e, scope) for e in arg.elts]
                if any(k not in ('float', 'int') for _, k in items):
                    raise self.fail(arg, 'a tuple of non-numbers')
                args.append('(const double[]){' + ', '.join(self.as_float(t, k)
                                                            for t, k in items) + '}')
                continue
            text, kind = self.expr(arg, scope)
            if ptype in _SEQUENCES and kind in _SEQUENCES[ptype][1] or ptype == kind:
                args.append(text)
            elif ptype == 'float' and kind == 'int':
                args.append(self.as_float(text, kind))
            else:
                raise self.fail(arg, f'a {kind} passed for {pname}: {ptype}')
        args.append('fail')
        c_name = self.external.get(name, f'{self.prefix}{name}')
        return f'{c_name}({", ".join(args)})', target.returns

    # ------------------------------------------------------------------ statements
    def declare(self, name: str, kind: str, scope: _Scope, node: ast.AST) -> None:
        known = scope.types.get(name)
        if known is None:
            scope.types[name] = kind
        elif known != kind:
            raise self.fail(node, f'{name} was {known}, now {kind}')

    def checked(self, lines: list[str], text: str, indent: str, scope: _Scope) -> None:
        """``lines`` += the statement ``text``, and a return if it set *fail."""
        lines.append(f'{indent}{text}')
        if _FALLIBLE.search(text):
            lines.append(f'{indent}if (*fail) return{self.zero(scope)};')

    def zero(self, scope: _Scope) -> str:
        kind = scope.function.returns
        if kind == 'None':
            return ''
        if kind.startswith('tuple'):
            return f' ({_struct(kind)}){{{{0}}}}'
        return ' 0'

    def assign_value(self, name: str, value: ast.expr, scope: _Scope, indent: str,
                     lines: list[str], node: ast.AST) -> None:
        if isinstance(value, ast.BinOp) and isinstance(value.op, ast.Mult) and \
                isinstance(value.left, ast.List) and len(value.left.elts) == 1:
            size, ks = self.expr(value.right, scope)
            zero = value.left.elts[0]
            if not (isinstance(zero, ast.Constant) and zero.value == 0.0 and
                    type(zero.value) is float) or ks != 'int' or name in scope.types:
                raise self.fail(node, 'a local array (name = [0.0] * N, N constant)')
            scope.types[name] = 'Out'
            scope.arrays[name] = ('double', 0)
            lines.append(f'{indent}double {name}[{size}] = {{0}};')
            return
        text, kind = self.expr(value, scope)
        if kind.startswith('tuple') or kind in _SEQUENCES or kind == 'None':
            raise self.fail(node, f'a {kind} assigned to a name')
        self.declare(name, kind, scope, node)
        self.checked(lines, f'{name} = {text};', indent, scope)

    def unpack(self, targets: list[ast.expr], value: ast.expr, scope: _Scope, indent: str,
               lines: list[str], node: ast.AST) -> None:
        names = []
        for t in targets:
            if not isinstance(t, ast.Name):
                raise self.fail(node, 'unpacking into a non-name')
            names.append(t.id)
        if isinstance(value, ast.Tuple):
            if len(value.elts) != len(names):
                raise self.fail(node, 'unpacking the wrong number of values')
            # Python evaluates the whole right side first: through temporaries.
            items = [self.expr(e, scope) for e in value.elts]
            temps = []
            for text, kind in items:
                scope.temps += 1
                temp = f'tv_{scope.temps}'
                temps.append(temp)
                self.checked(lines, f'{_C_TYPES[kind]} {temp} = {text};', indent, scope)
            for n, temp, (_, kind) in zip(names, temps, items):
                self.declare(n, kind, scope, node)
                lines.append(f'{indent}{n} = {temp};')
            return
        text, kind = self.expr(value, scope)
        if kind in ('Vec', 'Out'):
            for k, n in enumerate(names):
                self.declare(n, 'float', scope, node)
                lines.append(f'{indent}{n} = {text}[{k}];')
            return
        if kind.startswith('tuple') and int(kind[5:]) == len(names):
            scope.temps += 1
            temp = f'tr_{scope.temps}'
            self.checked(lines, f'{_struct(kind)} {temp} = {text};', indent, scope)
            for k, n in enumerate(names):
                self.declare(n, 'float', scope, node)
                lines.append(f'{indent}{n} = {temp}.v[{k}];')
            return
        raise self.fail(node, 'unpacking (a tuple, a Vec or a call returning a tuple)')

    def test(self, node: ast.expr, scope: _Scope, indent: str, lines: list[str]) -> str:
        """The C condition of ``node``; a fallible one is evaluated (and checked) first."""
        text, kind = self.expr(node, scope)
        if kind != 'bool':
            raise self.fail(node, 'a condition that is not a bool')
        if not _FALLIBLE.search(text):
            return text
        scope.temps += 1
        temp = f'tc_{scope.temps}'
        self.checked(lines, f'int {temp} = {text};', indent, scope)
        return temp

    def statements(self, body: list[ast.stmt], scope: _Scope, indent: str) -> list[str]:
        lines: list[str] = []
        for stmt in body:
            if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and \
                    isinstance(stmt.value.value, str):
                continue   # a docstring
            if isinstance(stmt, ast.Pass):
                continue
            if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and \
                    stmt.value is not None:
                self.assign_value(stmt.target.id, stmt.value, scope, indent, lines, stmt)
            elif isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
                target = stmt.targets[0]
                if isinstance(target, ast.Name):
                    self.assign_value(target.id, stmt.value, scope, indent, lines, stmt)
                elif isinstance(target, ast.Tuple):
                    self.unpack(target.elts, stmt.value, scope, indent, lines, stmt)
                elif isinstance(target, ast.Subscript):
                    place, kind = self.expr(target, scope)
                    sequence = self.expr(target.value, scope)[1]
                    if sequence not in ('Out', 'IOut'):
                        raise self.fail(stmt, 'a write to a Vec (declare it Out)')
                    text, kv = self.expr(stmt.value, scope)
                    if kv not in ('float', 'int') or sequence == 'IOut' and kv != 'int':
                        raise self.fail(stmt, 'a non-number stored (an IOut: a non-int)')
                    element = 'long long' if sequence == 'IOut' else 'double'
                    if sequence == 'Out':
                        text, kv = self.as_float(text, kv), 'float'
                    if _FALLIBLE.search(text):
                        # Python raises before it stores: so does the C.
                        scope.temps += 1
                        temp = f'tv_{scope.temps}'
                        self.checked(lines, f'{element} {temp} = {text};', indent, scope)
                        text = temp
                    lines.append(f'{indent}{place} = {text};')
                else:
                    raise self.fail(stmt, 'an assignment target')
            elif isinstance(stmt, ast.AugAssign) and type(stmt.op) in _BINARY:
                value = ast.BinOp(left=stmt.target, op=stmt.op, right=stmt.value)
                ast.copy_location(value, stmt)
                copy = ast.Assign(targets=[stmt.target], value=value)
                ast.copy_location(copy, stmt)
                lines += self.statements([copy], scope, indent)
            elif isinstance(stmt, ast.If):
                cond = self.test(stmt.test, scope, indent, lines)
                lines.append(f'{indent}if ({cond}) {{')
                lines += self.statements(stmt.body, scope, indent + '    ')
                if stmt.orelse:
                    lines.append(f'{indent}}} else {{')
                    lines += self.statements(stmt.orelse, scope, indent + '    ')
                lines.append(f'{indent}}}')
            elif isinstance(stmt, ast.While) and not stmt.orelse:
                inner: list[str] = []
                cond = self.test(stmt.test, scope, indent + '    ', inner)
                lines.append(f'{indent}while (1) {{')
                lines += inner
                lines.append(f'{indent}    if (!({cond})) break;')
                lines += self.statements(stmt.body, scope, indent + '    ')
                lines.append(f'{indent}}}')
            elif isinstance(stmt, ast.For) and isinstance(stmt.target, ast.Name) and \
                    isinstance(stmt.iter, ast.Call) and isinstance(stmt.iter.func, ast.Name) \
                    and stmt.iter.func.id == 'range' and 1 <= len(stmt.iter.args) <= 2 \
                    and not stmt.orelse:
                bounds = [self.expr(a, scope) for a in stmt.iter.args]
                if any(k != 'int' for _, k in bounds) or \
                        any(_FALLIBLE.search(t) for t, _ in bounds):
                    raise self.fail(stmt, 'range() of plain ints')
                start, stop = ('0LL', bounds[0][0]) if len(bounds) == 1 else \
                    (bounds[0][0], bounds[1][0])
                var = stmt.target.id
                self.declare(var, 'int', scope, stmt)
                scope.temps += 1
                end = f'te_{scope.temps}'
                lines.append(f'{indent}{{ long long {end} = {stop};')
                lines.append(f'{indent}for ({var} = {start}; {var} < {end}; {var}++) {{')
                lines += self.statements(stmt.body, scope, indent + '    ')
                lines.append(f'{indent}}} }}')
            elif isinstance(stmt, ast.Break):
                lines.append(f'{indent}break;')
            elif isinstance(stmt, ast.Continue):
                lines.append(f'{indent}continue;')
            elif isinstance(stmt, ast.Return):
                lines += self.ret(stmt, scope, indent)
            elif isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Call):
                text, _ = self.expr(stmt.value, scope)
                self.checked(lines, f'(void){text};', indent, scope)
            else:
                raise self.fail(stmt, 'a statement outside the kernel subset')
        return lines

    def ret(self, stmt: ast.Return, scope: _Scope, indent: str) -> list[str]:
        kind = scope.function.returns
        lines: list[str] = []
        if stmt.value is None:
            if kind != 'None':
                raise self.fail(stmt, 'a bare return')
            return [f'{indent}return;']
        if kind.startswith('tuple'):
            if isinstance(stmt.value, ast.Tuple) and len(stmt.value.elts) == int(kind[5:]):
                items = [self.expr(e, scope) for e in stmt.value.elts]
                if any(k not in ('float', 'int') for _, k in items):
                    raise self.fail(stmt, 'a tuple of non-numbers')
                scope.temps += 1
                temp = f'tr_{scope.temps}'
                body = ', '.join(self.as_float(t, k) for t, k in items)
                self.checked(lines, f'{_struct(kind)} {temp} = {{{{{body}}}}};', indent, scope)
                return lines + [f'{indent}return {temp};']
            text, got = self.expr(stmt.value, scope)
            if got != kind:
                raise self.fail(stmt, f'returning {got} from a {kind} function')
            return [f'{indent}return {text};']
        text, got = self.expr(stmt.value, scope)
        if got != kind and not (kind == 'float' and got == 'int'):
            raise self.fail(stmt, f'returning {got} from a {kind} function')
        if kind == 'float':
            text = self.as_float(text, got)
        return [f'{indent}return {text};']

    # ------------------------------------------------------------------ functions
    def signature(self, f: _Function) -> str:
        result = _struct(f.returns) if f.returns.startswith('tuple') else _C_TYPES[f.returns]
        params = [f'{_C_TYPES[t]}{"" if t in _SEQUENCES else " "}{n}' for n, t in f.params]
        return f'static {result} {self.prefix}{f.name}({", ".join(params + ["int *fail"])})'

    def function(self, f: _Function) -> str:
        scope = _Scope(f, {n: t for n, t in f.params})
        body = self.statements(f.node.body, scope, '    ')
        declared = [(n, t) for n, t in scope.types.items()
                    if n not in dict(f.params) and n not in scope.arrays]
        lines = [f'/* {f.name} (satphase/core/{self.module.__name__.rsplit(".", 1)[-1]}.py, '
                 f'line {f.node.lineno}) */', self.signature(f), '{']
        lines += [f'    {_C_TYPES[t]} {n} = 0;' for n, t in declared]
        lines += body
        if f.returns != 'None' and not (body and body[-1].lstrip().startswith('return')):
            lines.append(f'    return{self.zero(scope)};   /* not reached */')
        lines.append('}')
        return '\n'.join(lines) + '\n'


def translate_module(module: ModuleType, prefix: str = 'sr_',
                     constants: Mapping[str, float | int] | None = None) -> str:
    """C for every function of ``module`` (``static``, named ``prefix`` + the Python name,
    each with a last parameter ``int *fail``), with the structs of their tuple results and
    forward declarations first."""
    tr = _Translator(module, prefix)
    if constants:
        tr.constants.update(constants)
    parts = [f'typedef struct {{ double v[{n}]; }} sp_t{n};' for n in sorted(tr.tuples)]
    own = [f for f in tr.functions.values() if f.name not in tr.external]
    parts += [tr.signature(f) + ';' for f in own]
    text = '\n'.join(parts) + '\n\n'
    return text + '\n'.join(tr.function(f) for f in own)


def python_wrappers(module: ModuleType, prefix: str = 'sr_') -> tuple[str, list[str]]:
    """(C, method table entries): for each translated function of ``module`` a
    Python-callable ``rule_<name>`` with the same arguments and result, which runs the
    translation and, where it fails or its arguments are not exactly the types it takes
    (exact floats, ints, bools; lists, tuples or float64 buffers), runs the interpreted
    function instead (so it raises what Python raises)."""
    tr = _Translator(module, prefix)
    fail_status: dict[str, int] = dict(getattr(module, 'FAIL_STATUS', {}))
    bound: dict[str, int] = dict(getattr(module, 'BOUND', {}))
    if not set(bound) <= set(fail_status):
        raise TranslationError('BOUND: only drivers that answer a FAIL_STATUS')
    parts = [WRAPPER_PRELUDE]
    methods = []
    for f in tr.functions.values():
        if f.name in tr.external:
            continue
        decl, get, call, put, free = [], [], [], [], []
        for k, (name, kind) in enumerate(f.params):
            var = f'a_{name}'
            if kind in _SEQUENCES:
                ints = int(kind.startswith('I'))
                decl.append(f'    sp_vec {var};')
                get.append(f'    {var}.data = {var}.small;\n    {var}.has_view = 0;')
                call.append(f'({_C_TYPES[kind]}){var}.data')
                free.append(f'    sp_vec_free(&{var});')
                if kind.endswith('Out'):
                    put.append(f'    if (!sp_vec_put(args[{k}], &{var}, {ints})) goto error;')
            else:
                decl.append(f'    {_C_TYPES[kind]} {var} = 0;')
                call.append(var)
        for k, (name, kind) in enumerate(f.params):
            var = f'a_{name}'
            if kind in _SEQUENCES:
                get.append(f'    if (!sp_vec_get(args[{k}], &{var}, {int(kind[0] == "I")}, '
                           f'{int(kind.endswith("Out"))})) goto reference;')
                continue
            getter = {'float': 'sp_float', 'int': 'sp_long', 'bool': 'sp_bool'}[kind]
            get.append(f'    if (!{getter}(args[{k}], &{var})) goto reference;')
        kind = f.returns
        if kind == 'None':
            result, build = '', 'Py_NewRef(Py_None)'
        elif kind.startswith('tuple'):
            n = int(kind[5:])
            result = f'{_struct(kind)} r = '
            build = f'sp_tuple({n}, ' + ', '.join(f'r.v[{i}]' for i in range(n)) + ')'
        else:
            result = f'{_C_TYPES[kind]} r = '
            build = {'float': 'PyFloat_FromDouble(r)', 'int': 'PyLong_FromLongLong(r)',
                     'bool': 'PyBool_FromLong(r)'}[kind]
        n_params = len(f.params)
        lines = [f'static PyObject *rule_{f.name}(PyObject *self, PyObject *const *args, '
                 'Py_ssize_t nargs)', '{']
        lines += decl + ['    PyObject *out = NULL;', '    int fail = 0;', '    (void)self;']
        lines += get[:len(free)] + [f'    if (nargs != {n_params}) goto reference;']
        lines += get[len(free):]
        lines += ['    {', f'        {result}{prefix}{f.name}({", ".join(call + ["&fail"])});',
                  '        if (fail) goto failed;']
        lines += ['    ' + p for p in put]
        lines += [f'        out = {build};', '    }', '    goto done;', 'failed:',
                  '    if (sp_strict) {',
                  f'        PyErr_SetString(PyExc_ArithmeticError, "rules.{f.name}: the '
                  'translation failed");', '        goto done;', '    }']
        if f.name in fail_status:
            # A driver over records in place: its caller handles the failure (the
            # interpreted rule is not to run on buffers: numpy's arithmetic is not Python's).
            lines += [f'    out = PyLong_FromLongLong({fail_status[f.name]}LL);',
                      '    goto done;', 'reference:',
                      f'    PyErr_SetString(PyExc_TypeError, "rules.{f.name}: arguments not '
                      'of its types");', '    goto done;']
        else:
            lines += ['reference:', f'    out = sp_interpreted("{f.name}", args, nargs);',
                      '    goto done;']
        lines += ['error:', '    out = NULL;', 'done:']
        lines += free + ['    return out;', '}']
        if not put:
            lines.remove('error:')
            lines.remove('    out = NULL;')
        parts.append('\n'.join(lines) + '\n')
        methods.append(f'    {{"rule_{f.name}", (PyCFunction)(void (*)(void))rule_{f.name}, '
                       f'METH_FASTCALL, "The compiled rules.{f.name}."}},')
        if f.name in bound:
            text, entries = _bound_wrappers(f, bound[f.name], fail_status[f.name], prefix)
            parts.append(text)
            methods += entries
    methods.append('    {"rules_strict", rules_strict, METH_O, "Make failing compiled rules '
                   'raise ArithmeticError (tests)."},')
    return '\n'.join(parts), methods


def _bound_wrappers(f: _Function, k: int, fail_status: int, prefix: str
                    ) -> tuple[str, list[str]]:
    """A driver's first ``k`` arguments bound once (module.BOUND: the record, whose buffers
    stay the same from call to call): ``rule_<name>_bind(*first)`` holds their buffers' views
    in a capsule (a TypeError unless each sequence is a buffer used in place), and
    ``rule_<name>_bound(capsule, *rest)`` runs the translation on them and the rest, as
    ``rule_<name>`` does, without acquiring the k views each call."""
    name, first, rest = f.name, f.params[:k], f.params[k:]
    struct, tag = f'sp_bound_{name}', f'satphase.bound.{name}'
    fields = [f'    sp_vec a_{p};' if kind in _SEQUENCES else f'    {_C_TYPES[kind]} a_{p};'
              for p, kind in first]
    vecs = [p for p, kind in first if kind in _SEQUENCES]
    free = ''.join(f'    sp_vec_free(&b->a_{p});\n' for p in vecs)
    bind_get = []
    for j, (p, kind) in enumerate(first):
        if kind in _SEQUENCES:
            bind_get.append(f'    if (!sp_vec_get(args[{j}], &b->a_{p}, {int(kind[0] == "I")}, '
                            f'{int(kind.endswith("Out"))}) || !b->a_{p}.has_view) goto fail;')
        else:
            getter = {'float': 'sp_float', 'int': 'sp_long', 'bool': 'sp_bool'}[kind]
            bind_get.append(f'    if (!{getter}(args[{j}], &b->a_{p})) goto fail;')
    text = ['typedef struct {', *fields, f'}} {struct};', '',
            f'static void {struct}_free({struct} *b)', '{', free.rstrip('\n'),
            '    PyMem_Free(b);', '}', '',
            f'static void {struct}_release(PyObject *capsule)', '{',
            f'    {struct} *b = PyCapsule_GetPointer(capsule, "{tag}");',
            '    if (b != NULL)', f'        {struct}_free(b);', '}', '',
            f'static PyObject *rule_{name}_bind(PyObject *self, PyObject *const *args, '
            'Py_ssize_t nargs)', '{', f'    {struct} *b;', '    PyObject *capsule;',
            '    (void)self;', f'    if (nargs != {k}) goto wrong;',
            '    if ((b = PyMem_Calloc(1, sizeof *b)) == NULL)',
            '        return PyErr_NoMemory();']
    text += [f'    b->a_{p}.data = b->a_{p}.small;' for p in vecs]
    text += bind_get
    text += [f'    if ((capsule = PyCapsule_New(b, "{tag}", {struct}_release)) == NULL) {{',
             f'        {struct}_free(b);', '        return NULL;', '    }', '    return capsule;',
             'fail:', f'    {struct}_free(b);', 'wrong:',
             f'    PyErr_SetString(PyExc_TypeError, "rules.{name}: bound arguments must be '
             'buffers used in place");', '    return NULL;', '}', '']
    decl: list[str] = []
    get: list[str] = []
    call: list[str] = []
    put: list[str] = []
    free_rest: list[str] = []
    for p, kind in first:
        call.append(f'({_C_TYPES[kind]})b->a_{p}.data' if kind in _SEQUENCES else f'b->a_{p}')
    for j, (p, kind) in enumerate(rest, start=1):
        var = f'a_{p}'
        if kind in _SEQUENCES:
            decl.append(f'    sp_vec {var};')
            get.insert(0, f'    {var}.data = {var}.small;\n    {var}.has_view = 0;')
            get.append(f'    if (!sp_vec_get(args[{j}], &{var}, {int(kind[0] == "I")}, '
                       f'{int(kind.endswith("Out"))})) goto reference;')
            call.append(f'({_C_TYPES[kind]}){var}.data')
            free_rest.append(f'    sp_vec_free(&{var});')
            if kind.endswith('Out'):
                put.append(f'        if (!sp_vec_put(args[{j}], &{var}, {int(kind[0] == "I")})) '
                           'goto error;')
        else:
            decl.append(f'    {_C_TYPES[kind]} {var} = 0;')
            getter = {'float': 'sp_float', 'int': 'sp_long', 'bool': 'sp_bool'}[kind]
            get.append(f'    if (!{getter}(args[{j}], &{var})) goto reference;')
            call.append(var)
    inits = [g for g in get if '.small;' in g]
    checks = [g for g in get if '.small;' not in g]
    text += [f'static PyObject *rule_{name}_bound(PyObject *self, PyObject *const *args, '
             'Py_ssize_t nargs)', '{', f'    {struct} *b;', *decl, '    PyObject *out = NULL;',
             '    int fail = 0;', '    (void)self;', *inits,
             f'    if (nargs != {len(rest) + 1}) goto reference;',
             f'    if ((b = PyCapsule_GetPointer(args[0], "{tag}")) == NULL) goto done;',
             *checks, '    {',
             f'        {_C_TYPES[f.returns]} r = {prefix}{name}({", ".join(call + ["&fail"])});',
             '        if (fail) goto failed;', *put,
             f'        out = {"PyLong_FromLongLong(r)" if f.returns == "int" else "NULL"};',
             '    }', '    goto done;', 'failed:', '    if (sp_strict) {',
             f'        PyErr_SetString(PyExc_ArithmeticError, "rules.{name}: the translation '
             'failed");', '        goto done;', '    }',
             f'    out = PyLong_FromLongLong({fail_status}LL);', '    goto done;', 'reference:',
             f'    PyErr_SetString(PyExc_TypeError, "rules.{name}: arguments not of its types");',
             '    goto done;']
    if put:
        text += ['error:', '    out = NULL;']
    text += ['done:', *free_rest, '    return out;', '}', '']
    methods = [f'    {{"rule_{name}_bind", (PyCFunction)(void (*)(void))rule_{name}_bind, '
               f'METH_FASTCALL, "rules.{name}\'s first {k} arguments, bound."}},',
               f'    {{"rule_{name}_bound", (PyCFunction)(void (*)(void))rule_{name}_bound, '
               f'METH_FASTCALL, "The compiled rules.{name} on bound arguments."}},']
    return '\n'.join(text) + '\n', methods
