"""The system C compiler: one invocation for the FMU packager and the planners' generated code.

The standard calls::

    command = compile_shared(folder, ["model.c", "fmi2.c"], "odin.so", cflags=FLAGS)   # CompileError
    lib = cached_library("stpp_jac", c_source, key, "stpp", cflags=("-O1", ...))      # Path or None

The compiler is the `cc` argument, else the ``CC`` environment variable, else ``gcc`` (or ``cc``).
:func:`cached_library` keeps shared libraries in ``odin_id.fileio.cache_dir(kind)``, named by the
SHA-256 of a key and the flags, so a library is built once per machine and rebuilt when its key changes.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
from pathlib import Path

from odin_id.fileio import atomic_path, cache_dir

__all__ = ["CompileError", "compile_shared", "cached_library", "DEFAULT_CFLAGS"]

DEFAULT_CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")


class CompileError(RuntimeError):
    """The C compiler is missing or failed; ``compiler_output`` holds its messages.

    A caller's subclass, passed to :func:`compile_shared` as `error`, is what it raises; the subclass's
    ``not_written`` says in the failure message what was not written (e.g. "no FMU was written").
    """

    not_written = "no file was written"

    def __init__(self, message, compiler_output=""):
        super().__init__(message)
        self.compiler_output = compiler_output


def _compiler(cc, error):
    if cc:
        return shlex.split(cc)
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    for name in ("gcc", "cc"):
        if shutil.which(name):
            return [name]
    raise error("no C compiler found: install gcc, or name one with --cc or the CC environment variable")


def compile_shared(
    folder,
    sources,
    output,
    *,
    cc=None,
    cflags=DEFAULT_CFLAGS,
    timeout_s=300,
    error=CompileError,
):
    """Compile `sources` (file names in `folder`) into the shared library `output`; return the command line.

    Parameters
    ----------
    folder : str or Path
        Folder of the sources; also the include path (``-I``).
    sources : sequence of str
    output : str or Path
    cc : str, optional
        Compiler command (default: $CC, else gcc, else cc).
    cflags : sequence of str
    timeout_s : float
        Longest compile [s].
    error : type, default CompileError
        The CompileError subclass to raise; its ``not_written`` completes the failure message.

    Raises
    ------
    CompileError
        (`error`) If the compiler is missing, times out or fails (``compiler_output`` has its messages).
    """
    cmd = [
        *_compiler(cc, error),
        *cflags,
        "-I",
        str(folder),
        "-o",
        str(output),
        *[str(Path(folder) / s) for s in sources],
        "-lm",
    ]
    text = shlex.join(cmd)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except FileNotFoundError:
        raise error(
            f"C compiler {cmd[0]!r} not found: install gcc, or name one with --cc or the CC "
            "environment variable"
        ) from None
    except subprocess.TimeoutExpired:
        raise error(f"C compiler {cmd[0]!r} did not finish within {timeout_s:g} s") from None
    out = (proc.stderr + proc.stdout).strip()
    if proc.returncode != 0 or not Path(output).is_file():
        raise error(
            f"C compiler {cmd[0]!r} failed (exit status {proc.returncode}); {error.not_written}. "
            f"Compiler output: {out or '(none)'}",
            compiler_output=out,
        )
    return text


def cached_library(name, source, key, kind, *, cflags=DEFAULT_CFLAGS, timeout_s=900):
    """The shared library of C `source`, from the cache or compiled into it; None if that fails.

    Parameters
    ----------
    name : str
        Stem of the library's file name (``{name}_{digest}.so``).
    source : str or callable
        The C code, or a function of no arguments returning it (called only when the library has to be
        built: generating the code can cost more than loading the library).
    key : str
        What identifies the code (e.g. the serialisation of the function it was generated from, which
        is cheaper to produce than the code); with the flags, its SHA-256 names the library, so `source`
        is compiled only when no library of that name exists.
    kind : str
        Cache folder, ``odin_id.fileio.cache_dir(kind)``.
    cflags : sequence of str
    timeout_s : float

    Returns
    -------
    Path or None
        None when there is no working compiler or the cache cannot be written (the caller falls back).
    """
    digest = hashlib.sha256((key + " ".join(cflags)).encode()).hexdigest()[:16]
    lib = cache_dir(kind) / f"{name}_{digest}.so"
    if lib.is_file():
        return lib
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, f"{name}.c")
        try:
            src.write_text(source() if callable(source) else source)
            # built in the cache folder itself, then renamed onto `lib` (no process loads a half-written
            # library); a failed build leaves nothing
            with atomic_path(lib, suffix=".so") as part:
                part.unlink()  # compile_shared checks that the compiler wrote its output
                compile_shared(tmp, [src.name], part, cflags=cflags, timeout_s=timeout_s)
        except (CompileError, OSError):
            return None
    return lib
