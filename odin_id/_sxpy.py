"""Translate a CasADi SX Function into plain Python source (scalar) or NumPy source (vectorised).

Calling a CasADi Function from Python costs about 60 us, mostly argument conversion; the ODIN
right-hand side itself is a few hundred floating-point operations. The translation walks the
Function's instruction list (the one symbolic definition) and emits straight-line code, so the
numeric path cannot drift from the symbolic model. Tests compare both against the CasADi call.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

__all__ = ["compile_scalar", "compile_vector"]

_BINARY = {
    ca.OP_ADD: "({a} + {b})",
    ca.OP_SUB: "({a} - {b})",
    ca.OP_MUL: "({a} * {b})",
    ca.OP_DIV: "({a} / {b})",
    ca.OP_POW: "({a} ** {b})",
    ca.OP_CONSTPOW: "({a} ** {b})",
    ca.OP_LT: "({a} < {b})",
    ca.OP_LE: "({a} <= {b})",
    ca.OP_EQ: "({a} == {b})",
    ca.OP_NE: "({a} != {b})",
    ca.OP_IF_ELSE_ZERO: "({a} * {b})",
}
_UNARY = {
    ca.OP_NEG: "(-{a})",
    ca.OP_SQ: "({a} * {a})",
    ca.OP_TWICE: "(2.0 * {a})",
    ca.OP_INV: "(1.0 / {a})",
    ca.OP_ASSIGN: "{a}",
}
_FUNCS = {
    ca.OP_SIN: "sin",
    ca.OP_COS: "cos",
    ca.OP_TAN: "tan",
    ca.OP_SQRT: "sqrt",
    ca.OP_EXP: "exp",
    ca.OP_LOG: "log",
    ca.OP_FABS: "fabs",
    ca.OP_ATAN: "atan",
    ca.OP_ATAN2: "atan2",
    ca.OP_FMIN: "fmin",
    ca.OP_FMAX: "fmax",
    ca.OP_TANH: "tanh",
}
_SCALAR_LIB = {
    "sin": "math.sin",
    "cos": "math.cos",
    "tan": "math.tan",
    "sqrt": "math.sqrt",
    "exp": "math.exp",
    "log": "math.log",
    "fabs": "abs",
    "atan": "math.atan",
    "atan2": "math.atan2",
    "fmin": "min",
    "fmax": "max",
    "tanh": "math.tanh",
}
_VECTOR_LIB = {
    "sin": "np.sin",
    "cos": "np.cos",
    "tan": "np.tan",
    "sqrt": "np.sqrt",
    "exp": "np.exp",
    "log": "np.log",
    "fabs": "np.abs",
    "atan": "np.arctan",
    "atan2": "np.arctan2",
    "fmin": "np.minimum",
    "fmax": "np.maximum",
    "tanh": "np.tanh",
}


def _source(f, lib, vector):
    if not f.is_a("SXFunction"):
        raise TypeError("only SX Functions can be translated")
    args = [f"a{i}" for i in range(f.n_in())]
    lines = [f"def {f.name()}({', '.join(args)}):"]
    if not vector:
        lines += [f"    a{i} = list(map(float, a{i}))" for i in range(f.n_in())]
    outs = []
    for i in range(f.n_out()):
        sp = f.sparsity_out(i)
        zero = "np.zeros(np.shape(a0)[1:])" if vector else "0.0"
        outs.append((sp.row(), sp.numel()))
        lines.append(f"    o{i} = [{zero}] * {sp.numel()}")
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        ins = f.instruction_input(k)
        res = f.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"    w{res[0]} = a{ins[0]}[{f.sparsity_in(ins[0]).row()[ins[1]]}]")
        elif op == ca.OP_OUTPUT:
            rows, _ = outs[res[0]]
            lines.append(f"    o{res[0]}[{rows[res[1]]}] = w{ins[0]}")
        elif op == ca.OP_CONST:
            lines.append(f"    w{res[0]} = {float(f.instruction_constant(k))!r}")
        elif op in _BINARY:
            lines.append(f"    w{res[0]} = " + _BINARY[op].format(a=f"w{ins[0]}", b=f"w{ins[1]}"))
        elif op in _UNARY:
            lines.append(f"    w{res[0]} = " + _UNARY[op].format(a=f"w{ins[0]}"))
        elif op in _FUNCS:
            call = lib[_FUNCS[op]]
            lines.append(f"    w{res[0]} = {call}({', '.join(f'w{j}' for j in ins if j >= 0)})")
        else:
            raise NotImplementedError(f"CasADi operation {op} is not supported by the translator")
    lines.append(f"    return {', '.join(f'o{i}' for i in range(f.n_out()))}")
    return "\n".join(lines) + "\n"


def _compile(f, lib, vector):
    src = _source(f, lib, vector)
    ns = {"math": math, "np": np}
    exec(compile(src, f"<sxpy {f.name()}>", "exec"), ns)
    return ns[f.name()]


def compile_scalar(f):
    """Plain-Python version of SX Function `f`: inputs are sequences, outputs lists of floats."""
    return _compile(f, _SCALAR_LIB, vector=False)


def compile_vector(f):
    """NumPy version of SX Function `f`: input i is an array whose first axis indexes its entries
    (shape (n_i, ...)); outputs are lists of arrays broadcast over the trailing axes."""
    return _compile(f, _VECTOR_LIB, vector=True)
