"""CasADi functions compiled to C once per machine, for the planners' inner loops.

The standard call::

    fast = compiled(fun, "nlp")      # casadi.Function: the cached shared library, or `fun` itself

Used by the direct method (per-stage derivatives, ``odin_id.planning.nlp``) and STPP (per-segment RK4 and its
Jacobian, ``odin_id.planning.stpp``). The library is cached in ``odin_id.fileio.cache_dir(kind)`` by the
SHA-256 of its source (and the CasADi version), so it is rebuilt only when the function changes. Without a
working C compiler `fun` is returned: the same numbers through CasADi's virtual machine, several times slower.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from odin_id._cc import cached_library

__all__ = ["compiled", "ccs_sparsity"]

_CFLAGS = ("-O1", "-fPIC", "-shared", "-std=c99")
"""Flags of the generated code: -O1 runs as fast as -O2 on these straight-line functions and compiles
several times faster (benchmarks/RESULTS.md)."""

# export the generated entry points whatever the compiler's default visibility
_EXPORT = '#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))\n'


@functools.cache
def compiled(fun, kind, key=None):
    """`fun` compiled to C (CasADi code generation, the system C compiler), or `fun` itself.

    Parameters
    ----------
    fun : casadi.Function
        An SX function (its name names the library).
    kind : str
        Cache folder, ``odin_id.fileio.cache_dir(kind)`` (e.g. "nlp", "stpp").
    key : str, optional
        What identifies `fun` (e.g. the serialisation of the function it was derived from, which is
        cheaper to produce). Default: ``fun.serialize()``. The library is found by the SHA-256 of the key,
        the CasADi version and the compiler flags, so C code is generated only when it has to be built.

    Returns
    -------
    casadi.Function
        ``casadi.external`` of the cached shared library, or `fun` if compiling or loading failed.
    """
    ident = (fun.serialize() if key is None else key) + ca.__version__
    lib = cached_library(fun.name(), lambda: _c_code(fun), ident, kind, cflags=_CFLAGS)
    if lib is None:
        return fun
    try:
        return ca.external(fun.name(), str(lib))
    except RuntimeError:
        return fun


def _c_code(fun):
    """The C code of `fun` (CasADi's code generator), its entry points exported."""
    cg = ca.CodeGenerator(f"{fun.name()}.c")
    cg.add(fun)
    return _EXPORT + cg.dump()


def ccs_sparsity(nrow, ncol, rows, cols):
    """Sparsity of the triplets (rows, cols) (no duplicates) and the permutation putting their values in CCS order.

    Returns
    -------
    (casadi.Sparsity, ndarray of int): ``casadi.MX(sp, values[order])`` is the matrix of the triplets.
    """
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    order = np.lexsort((rows, cols))
    colind = np.searchsorted(cols[order], np.arange(ncol + 1))
    return ca.Sparsity(nrow, ncol, colind.tolist(), rows[order].tolist()), order
