"""C source of the compiled kernel, translated from the generated Python steps.

:func:`satphase.core.integrator._generate_step_source` writes one unrolled Python function
per tableau; this module translates *that source text* (through :mod:`ast`) into C, so the
compiled kernel cannot drift from the Python reference: there is one generator, and the C
is a statement-by-statement, operation-by-operation copy of its output.

Bit identity with the Python step rests on:

* the same operations in the same order: every binary operation is written fully
  parenthesised as Python's (left-associative) syntax tree has it, and nothing is
  reassociated (no fast-math, ``-ffp-contract=off``: no fused multiply-add);
* the same library functions: ``sqrt``, ``sin`` and ``cos`` are the C library's, which is
  what :mod:`math` calls (built-in ``sin``/``cos`` are switched off, so that the compiler
  does not fuse them into one ``sincos`` call);
* the same errors: where Python would raise (a float division by zero, a math domain
  error, an argument that is not exactly a float, a row that is not 9 floats) the kernel
  computes nothing further and calls the Python step instead, which then raises exactly
  what the reference raises.

The module also records, per tableau, the SHA-256 of the Python source it was translated
from (``FINGERPRINTS``): :mod:`satphase.core.kernel` refuses an extension built from other
source (a stale build).

Standard library only (it runs in ``tools/generate_kernel.py`` and in a test).
"""

from __future__ import annotations

import ast
from collections.abc import Mapping

from satphase.core import rules
from satphase.core.ctranslate import RULES_PRELUDE, python_wrappers, translate_module
from satphase.core.fingerprints import (EXTENSION_NAME, constants_fingerprint, rules_fingerprint,
                                        source_fingerprint)

__all__ = ['EXTENSION_NAME', 'KERNEL_SOURCE', 'c_module_source', 'constants_fingerprint',
           'rules_fingerprint', 'source_fingerprint']

# EXTENSION_NAME (the import name of the extension built by setup.py from KERNEL_SOURCE) and
# the fingerprints: satphase.core.fingerprints (what the kernel's loading needs), re-exported.
#: Path of the generated C source, relative to the repository root.
KERNEL_SOURCE = 'satphase/core/_rkmk.c'
#: Fields per stage row: (Jxx, Jxy, Jxz, Jyy, Jyz, Jzz, vx, vy, vz).
_ROW = 9

_BINARY = {ast.Add: '+', ast.Sub: '-', ast.Mult: '*'}
_COMPARE = {ast.Lt: '<', ast.LtE: '<=', ast.Gt: '>', ast.GtE: '>=', ast.Eq: '==',
            ast.NotEq: '!='}
#: Python callable -> C helper (the checked helpers set ``fail`` where Python raises).
_CALLS = {'sqrt': 'sp_sqrt', 'sin': 'sp_sin', 'cos': 'sp_cos', 'abs': 'fabs'}


class _Translator:
    """Translates one generated ``def step(...)`` into the body of a C function."""

    def __init__(self, function: ast.FunctionDef) -> None:
        self.params = [a.arg for a in function.args.args]
        self.locals: list[str] = []
        self.rows = 0
        self.outputs = 0

    def name(self, node: ast.expr) -> str:
        if not isinstance(node, ast.Name):
            raise NotImplementedError(f'cannot translate target {ast.dump(node)}')
        if node.id not in self.params and node.id not in self.locals:
            self.locals.append(node.id)
        return node.id

    def expr(self, node: ast.expr) -> str:
        if isinstance(node, ast.Constant) and type(node.value) is float:
            text = repr(node.value)
            if 'inf' in text or 'nan' in text:
                raise NotImplementedError(f'non-finite constant {text}')
            return text  # the shortest repr round-trips: C parses it to the same double
        if isinstance(node, ast.Name):
            return node.id
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return f'(-{self.expr(node.operand)})'
        if isinstance(node, ast.BinOp):
            left, right = self.expr(node.left), self.expr(node.right)
            if isinstance(node.op, ast.Div):
                return f'sp_div({left}, {right}, &fail)'
            op = _BINARY.get(type(node.op))
            if op is not None:
                return f'({left} {op} {right})'
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                node.func.id in _CALLS and len(node.args) == 1 and not node.keywords:
            helper = _CALLS[node.func.id]
            extra = '' if helper == 'fabs' else ', &fail'
            return f'{helper}({self.expr(node.args[0])}{extra})'
        if isinstance(node, ast.Compare) and len(node.ops) == 1:
            op = _COMPARE.get(type(node.ops[0]))
            if op is not None:
                return f'({self.expr(node.left)} {op} {self.expr(node.comparators[0])})'
        if isinstance(node, ast.BoolOp) and isinstance(node.op, ast.And):
            return '(' + ' && '.join(self.expr(v) for v in node.values) + ')'
        raise NotImplementedError(f'cannot translate expression {ast.unparse(node)}')

    def statements(self, body: list[ast.stmt], indent: str) -> list[str]:
        out: list[str] = []
        for stmt in body:
            if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
                out += self.assign(stmt.targets[0], stmt.value, indent)
            elif isinstance(stmt, ast.If):
                out.append(f'{indent}if {self.expr(stmt.test)} {{')
                out += self.statements(stmt.body, indent + '    ')
                if stmt.orelse:
                    out.append(f'{indent}}} else {{')
                    out += self.statements(stmt.orelse, indent + '    ')
                out.append(f'{indent}}}')
            elif isinstance(stmt, ast.Return) and isinstance(stmt.value, ast.Tuple) and \
                    all(isinstance(e, ast.Name) for e in stmt.value.elts):
                out.append(f'{indent}if (fail) return 1;')
                out += [f'{indent}out[{k}] = {self.expr(e)};'
                        for k, e in enumerate(stmt.value.elts)]
                out.append(f'{indent}return 0;')
                self.outputs = len(stmt.value.elts)
            else:
                raise NotImplementedError(f'cannot translate statement {ast.unparse(stmt)}')
        return out

    def assign(self, target: ast.expr, value: ast.expr, indent: str) -> list[str]:
        if isinstance(target, ast.Tuple) and isinstance(value, ast.Subscript):
            # jxx, ..., vz = F[i]: one stage row, exactly 9 floats (else Python's path).
            index = value.slice
            if not (isinstance(value.value, ast.Name) and isinstance(index, ast.Constant)
                    and type(index.value) is int and len(target.elts) == _ROW):
                raise NotImplementedError(f'cannot translate {ast.unparse(value)}')
            self.rows = max(self.rows, index.value + 1)
            names = [self.name(t) for t in target.elts]
            base = index.value * _ROW
            return [f'{indent}{n} = {value.value.id}[{base + k}];' for k, n in enumerate(names)]
        if isinstance(target, ast.Tuple) and isinstance(value, ast.Tuple) and \
                len(target.elts) == len(value.elts):
            names = [self.name(t) for t in target.elts]
            read = {n.id for v in value.elts for n in ast.walk(v) if isinstance(n, ast.Name)}
            if read & set(names):   # Python evaluates the whole right side first
                raise NotImplementedError('a tuple assignment that reads its own targets')
            return [f'{indent}{n} = {self.expr(v)};' for n, v in zip(names, value.elts)]
        return [f'{indent}{self.name(target)} = {self.expr(value)};']


def _declarations(items: list[str]) -> list[str]:
    lines, line = [], ''
    for item in items:
        if line and len(line) + len(item) > 90:
            lines.append(f'    double {line};')
            line = ''
        line = f'{line}, {item}' if line else item
    return lines + [f'    double {line};'] if line else lines


def _c_function(name: str, python_source: str) -> str:
    """Two C functions: ``core_<name>``, the step on plain doubles (0, or 1 where Python
    would raise; the compiled estimator calls it), and ``step_<name>``, the Python-callable
    step that parses its arguments, calls the core and falls back to the Python step."""
    module = ast.parse(python_source)
    if len(module.body) != 1 or not isinstance(module.body[0], ast.FunctionDef):
        raise NotImplementedError('expected one function definition')
    function = module.body[0]
    tr = _Translator(function)
    body = tr.statements(function.body, '    ')
    params = tr.params
    floats = [p for p in params if p != 'F']
    signature = ', '.join('const double *F' if p == 'F' else f'double {p}' for p in params)
    lines = [f'/* {name}: translated from the generated Python step (integrator.py). */',
             f'#define ROWS_{name} {tr.rows}',
             f'static int core_{name}({signature}, double *out)', '{']
    lines += _declarations([v + ' = 0.0' for v in tr.locals])
    lines += ['    int fail = 0;']
    lines += body
    lines += ['}', '',
              f'static PyObject *ref_{name} = NULL;', '',
              f'static PyObject *step_{name}(PyObject *self, PyObject *const *args, '
              'Py_ssize_t nargs)', '{']
    lines += _declarations(floats)
    lines += [f'    double rows[{tr.rows * _ROW}], out[{tr.outputs}];', '    Py_ssize_t i;',
              '    (void)self;',
              f'    if (nargs != {len(params)}) goto reference;']
    call = []
    for k, p in enumerate(params):
        if p == 'F':
            lines += [f'    for (i = 0; i < {tr.rows}; i++) {{',
                      f'        if (!sp_row(args[{k}], i, rows + {_ROW} * i)) goto reference;',
                      '    }']
            call.append('rows')
        else:
            lines.append(f'    if (!sp_float(args[{k}], &{p})) goto reference;')
            call.append(p)
    lines += [f'    if (core_{name}({", ".join(call)}, out)) goto reference;',
              f'    return sp_tuple({tr.outputs}, '
              + ', '.join(f'out[{k}]' for k in range(tr.outputs)) + ');',
              'reference:',
              '    /* Where Python would raise (or on input it handles differently), the',
              '     * Python step runs instead: same result, same exception. */',
              f'    if (ref_{name} == NULL) {{',
              '        PyErr_SetString(PyExc_RuntimeError, "satphase kernel: no reference '
              'step bound");',
              '        return NULL;',
              '    }',
              f'    return PyObject_Vectorcall(ref_{name}, args, (size_t)nargs, NULL);',
              '}']
    return '\n'.join(lines) + '\n'


_PRELUDE = r'''/* GENERATED by tools/generate_kernel.py from satphase/core/integrator.py
 * (satphase.core.codegen): do not edit. Regenerate with
 *   python tools/generate_kernel.py
 * A test checks that this file equals a fresh generation.
 *
 * Build (setup.py): -O2 -ffp-contract=off -fno-fast-math -fno-builtin-sin -fno-builtin-cos.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

/* Stage values whose weights are all zero are computed (their divisions and math
 * functions are checked, as Python evaluates them) but not used. */
#if defined(__GNUC__)
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"
#endif

/* Python's float division raises ZeroDivisionError on a zero divisor. */
static inline double sp_div(double a, double b, int *fail)
{
    if (b == 0.0) {
        *fail = 1;
        return 0.0;
    }
    return a / b;
}

/* math.sqrt/sin/cos (CPython's math_1): a NaN from a non-NaN argument is a domain
 * error, an infinity from a finite one an error too. */
static inline double sp_checked(double x, double r, int *fail)
{
    if ((isnan(r) && !isnan(x)) || (isinf(r) && isfinite(x)))
        *fail = 1;
    return r;
}

static inline double sp_sqrt(double x, int *fail) { return sp_checked(x, sqrt(x), fail); }
static inline double sp_sin(double x, int *fail) { return sp_checked(x, sin(x), fail); }
static inline double sp_cos(double x, int *fail) { return sp_checked(x, cos(x), fail); }

/* Only exact floats take the compiled path (Python's arithmetic on other numbers, numpy
 * scalars say, is not the same). */
static inline int sp_float(PyObject *o, double *out)
{
    if (!PyFloat_CheckExact(o))
        return 0;
    *out = PyFloat_AS_DOUBLE(o);
    return 1;
}

/* Row i of the stage fields: a list or tuple of exactly 9 exact floats. */
static int sp_row(PyObject *fields, Py_ssize_t i, double *row)
{
    PyObject *item, **values;
    Py_ssize_t k;
    if (PyList_CheckExact(fields)) {
        if (i >= PyList_GET_SIZE(fields))
            return 0;
        item = PyList_GET_ITEM(fields, i);
    } else if (PyTuple_CheckExact(fields)) {
        if (i >= PyTuple_GET_SIZE(fields))
            return 0;
        item = PyTuple_GET_ITEM(fields, i);
    } else {
        return 0;
    }
    if (PyList_CheckExact(item)) {
        if (PyList_GET_SIZE(item) != 9)
            return 0;
        values = ((PyListObject *)item)->ob_item;
    } else if (PyTuple_CheckExact(item)) {
        if (PyTuple_GET_SIZE(item) != 9)
            return 0;
        values = ((PyTupleObject *)item)->ob_item;
    } else {
        return 0;
    }
    for (k = 0; k < 9; k++) {
        if (!sp_float(values[k], &row[k]))
            return 0;
    }
    return 1;
}

static PyObject *sp_tuple(int n, ...)
{
    va_list ap;
    int k;
    PyObject *out = PyTuple_New(n);
    if (out == NULL)
        return NULL;
    va_start(ap, n);
    for (k = 0; k < n; k++) {
        PyObject *value = PyFloat_FromDouble(va_arg(ap, double));
        if (value == NULL) {
            va_end(ap);
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, k, value);
    }
    va_end(ap);
    return out;
}
'''


def _external_step(names: list[str]) -> str:
    """sp_rkmk_step, the C of rules.rkmk_step: the generated core step of tableau code
    ``tab`` (the tableaus' sorted names: 0 dop853, 1 dopri5)."""
    calls = ' : '.join(f'tab == {k} ? core_{n}(h, p[0], p[1], p[2], rows, norm, gauge[0], '
                       'gauge[1], gauge[2], out)' for k, n in enumerate(names[:-1]))
    last = f'core_{names[-1]}(h, p[0], p[1], p[2], rows, norm, gauge[0], gauge[1], gauge[2], out)'
    return ('\n/* rules.rkmk_step: the generated steps. */\n'
            'static void sp_rkmk_step(long long tab, double h, const double *p, '
            'const double *rows, long long n, double norm, const double *gauge, double *out, '
            'int *fail)\n{\n    (void)n;\n'
            f'    if ({calls + " : " if calls else ""}{last})\n        *fail = 1;\n}}\n')


def _fingerprint_c(key: str, value: str) -> str:
    """C that sets FINGERPRINTS[key] = value (in sp_exec, whose dict is ``prints``)."""
    return (f'    value = PyUnicode_FromString("{value}");\n'
            f'    if (value == NULL || PyDict_SetItemString(prints, "{key}", value) < 0) {{\n'
            '        Py_XDECREF(value);\n        Py_DECREF(prints);\n        return -1;\n'
            '    }\n    Py_DECREF(value);\n')


def c_module_source(python_sources: Mapping[str, str],
                    constants: Mapping[str, float | tuple[float, ...]] | None = None) -> str:
    """The C extension module for the generated Python steps (tableau name -> source).

    The module has one fast-call function per tableau, ``bind(references)`` (tableau name
    -> the Python step the compiled one falls back to) and ``FINGERPRINTS`` (tableau name ->
    :func:`source_fingerprint` of the source it was translated from).

    With ``constants`` (name -> value, see :func:`satphase.core.kernel.fast_path_constants`)
    it also has the estimator's rules translated (:mod:`satphase.core.ctranslate`), each
    callable as ``rule_<name>``, and ``FINGERPRINTS['constants']`` and ``['rules']`` (so
    that an extension built before a change of either is refused). No C is written by hand:
    everything here is generated.
    """
    names = sorted(python_sources)
    parts = [_PRELUDE]
    for name in names:
        parts.append(_c_function(name, python_sources[name]))
    fast_methods = ''
    fast_exec = ''
    if constants is not None:
        parts.append('#include <string.h>\n')
        parts.append(RULES_PRELUDE)
        parts.append(_external_step(names))
        parts.append('\n/* The estimator\'s rules, translated from satphase/core/rules.py '
                     '(satphase.core.ctranslate). */\n')
        parts.append(translate_module(rules))
        wrappers, rule_methods = python_wrappers(rules)
        parts.append('\n/* Python-callable rules (satphase.core.kernel.rule_set). */\n')
        parts.append(wrappers)
        fast_methods = ''.join(m + '\n' for m in rule_methods)
        fast_exec = ''.join(
            _fingerprint_c(key, value) for key, value in (
                ('constants', constants_fingerprint(constants)),
                ('rules', rules_fingerprint())))
    methods = ''.join(
        f'    {{"{n}", (PyCFunction)(void (*)(void))step_{n}, METH_FASTCALL, '
        f'"The compiled {n} RKMK step (see satphase.core.integrator)."}},\n' for n in names)
    binds = ''.join(
        f'    if ((ref = PyDict_GetItemString(references, "{n}")) == NULL || '
        '!PyCallable_Check(ref)) {\n'
        f'        PyErr_SetString(PyExc_ValueError, "bind: no callable for {n}");\n'
        '        return NULL;\n'
        '    }\n'
        f'    Py_INCREF(ref);\n    Py_XSETREF(ref_{n}, ref);\n' for n in names)
    prints = ''.join(_fingerprint_c(n, source_fingerprint(python_sources[n])) for n in names)
    parts.append(f'''
/* bind({{name: python_step}}): the Python steps the compiled ones fall back to. */
static PyObject *sp_bind(PyObject *self, PyObject *references)
{{
    PyObject *ref;
    (void)self;
    if (!PyDict_Check(references)) {{
        PyErr_SetString(PyExc_TypeError, "bind: expected a dict");
        return NULL;
    }}
{binds}    Py_RETURN_NONE;
}}

static PyMethodDef sp_methods[] = {{
{methods}{fast_methods}    {{"bind", sp_bind, METH_O,
     "Bind the Python reference steps (name -> callable)."}},
    {{NULL, NULL, 0, NULL}}
}};

static int sp_exec(PyObject *module)
{{
    PyObject *value, *prints = PyDict_New();
    if (prints == NULL)
        return -1;
{prints}{fast_exec}    if (PyModule_AddObject(module, "FINGERPRINTS", prints) < 0) {{
        Py_DECREF(prints);
        return -1;
    }}
    return 0;
}}

static PyModuleDef_Slot sp_slots[] = {{
    {{Py_mod_exec, sp_exec}},
    {{0, NULL}}
}};

static struct PyModuleDef sp_module = {{
    PyModuleDef_HEAD_INIT, "_rkmk",
    "Compiled RKMK steps, generated from satphase.core.integrator.", 0,
    sp_methods, sp_slots, NULL, NULL, NULL
}};

PyMODINIT_FUNC PyInit__rkmk(void)
{{
    return PyModuleDef_Init(&sp_module);
}}
''')
    return ''.join(parts)
