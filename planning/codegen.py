"""CasADi functions compiled to C once per machine, for the planners' inner loops.

The standard call::

    fast = compiled(fun, "nlp")      # casadi.Function: the cached shared library, or `fun` itself

Used by the direct method (per-stage derivatives, ``planning.nlp``) and STPP (per-segment RK4 and its
Jacobian, ``planning.stpp``). The library is cached in ``odin_id.fileio.cache_dir(kind)`` by the SHA-256
of its source (and the CasADi version), so it is rebuilt only when the function changes. Without a working
C compiler `fun` is returned: the same numbers through CasADi's virtual machine, several times slower.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path

import casadi as ca

from odin_id.fileio import atomic_path, cache_dir

__all__ = ["compiled", "ccs_sparsity"]

_CFLAGS = ("-O1", "-fPIC", "-shared", "-std=c99")
"""Flags of the generated code: -O1 runs as fast as -O2 on these straight-line functions (measured for the
STPP segment Jacobian: 1.20 vs 1.19 ms per 25 segments) and compiles several times faster."""


def _compile(source, output):
    """Compile one C file into a shared library with $CC (or gcc/cc); False if there is none or it fails."""
    from odin_id.fmu.export import FmuBuildError, compile_binary  # the one compiler invocation

    try:
        compile_binary(Path(source).parent, [Path(source).name], output, cflags=_CFLAGS, timeout_s=900)
    except FmuBuildError:
        return False
    return True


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
    ident = (fun.serialize() if key is None else key) + ca.__version__ + " ".join(_CFLAGS)
    digest = hashlib.sha256(ident.encode()).hexdigest()[:16]
    lib = cache_dir(kind) / f"{fun.name()}_{digest}.so"
    if not lib.is_file():
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{fun.name()}.c")
            cg.add(fun)
            cg.generate(tmp + os.sep)
            # export the generated entry points whatever the compiler's default visibility
            src = (
                '#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))\n'
                + Path(tmp, f"{fun.name()}.c").read_text()
            )
            Path(tmp, f"{fun.name()}.c").write_text(src)
            try:
                lib.parent.mkdir(parents=True, exist_ok=True)
                part = Path(tmp, lib.name)
                if not _compile(Path(tmp, f"{fun.name()}.c"), part):
                    return fun
                if lib.parent.stat().st_dev == part.stat().st_dev:
                    os.replace(part, lib)
                else:  # another file system: copy, then rename
                    with atomic_path(lib) as tmp_lib:
                        Path(tmp_lib).write_bytes(part.read_bytes())
            except OSError:
                return fun
    try:
        return ca.external(fun.name(), str(lib))
    except RuntimeError:
        return fun


def ccs_sparsity(nrow, ncol, rows, cols):
    """Sparsity of the triplets (rows, cols) (no duplicates) and the permutation putting their values in CCS order.

    Returns
    -------
    (casadi.Sparsity, ndarray of int): ``casadi.MX(sp, values[order])`` is the matrix of the triplets.
    """
    import numpy as np

    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    order = np.lexsort((rows, cols))
    colind = np.searchsorted(cols[order], np.arange(ncol + 1))
    return ca.Sparsity(nrow, ncol, colind.tolist(), rows[order].tolist()), order
