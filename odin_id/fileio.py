"""Atomic file output (every file the toolkit writes appears whole or not at all) and TOML input.

Write to a temporary file in the destination folder, then rename over the target
(``os.replace`` is atomic on POSIX). On any exception the temporary file is removed and the
target is left as it was. Outputs get the permissions of any new file (0666 less the umask: 0644
under the usual 022), not ``tempfile.mkstemp``'s private 0600.

:func:`read_toml` is the one TOML reader of the format modules (params.toml, experiment.toml): its
errors are ``ValueError`` naming the file; a UTF-8 byte-order mark is skipped, as the CSV readers do.
A full disk (ENOSPC, or EDQUOT) while writing is :class:`DiskFullError`, a ValueError naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import secrets
import tomllib
from pathlib import Path

import numpy as np

__all__ = [
    "read_toml",
    "atomic_path",
    "atomic_write_text",
    "atomic_write_bytes",
    "jsonable",
    "write_json",
    "save_figure",
    "ensure_writable_dir",
    "cache_dir",
    "make_dir",
    "make_temp_dir",
    "DiskFullError",
]

_FULL = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded"}


class DiskFullError(ValueError):
    """Writing `path` failed because its disk is full (ENOSPC) or the user's quota is used up (EDQUOT).

    A ValueError, so the CLI prints its one line (naming the file) and exits 2."""

    def __init__(self, path, why="the disk is full"):
        self.path, self.why = Path(path), why
        super().__init__(f"cannot write {self.path}: {why} (free some space and run the command again)")

    def named(self, path):
        """The same error naming `path` (e.g. the final name of a file written under a temporary one)."""
        return DiskFullError(path, self.why)


@contextlib.contextmanager
def atomic_path(target, suffix=None):
    """Yield a temporary path next to `target`; rename it onto `target` on success.

    Parameters
    ----------
    target : str or Path
        Final file name.
    suffix : str, optional
        Suffix of the temporary file (some writers, e.g. OpenCV, pick the format by it);
        default: the target's suffix.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = _new_file(target.parent, f".{target.name}.", suffix or target.suffix + ".tmp")
    except OSError as exc:
        if exc.errno in _FULL:
            raise DiskFullError(target, _FULL[exc.errno]) from None
        raise
    try:
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        if exc.errno in _FULL:
            raise DiskFullError(target, _FULL[exc.errno]) from None
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


def _new_file(folder, prefix, suffix):
    """Create an empty file with a fresh name in `folder`; mode 0666 less the umask (as open() would)."""
    while True:
        path = Path(folder) / f"{prefix}{secrets.token_hex(4)}{suffix}"
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return path


def make_dir(path, exist_ok=True):
    """Create folder `path` (and its parents) with mode 0777 less the umask, as mkdir(1) does; unlike
    ``tempfile.mkdtemp``, whose folders are private (0700). Returns `path`."""
    path = Path(path)
    try:
        path.mkdir(mode=0o777, parents=True, exist_ok=exist_ok)
    except OSError as exc:
        if exc.errno in _FULL:
            raise DiskFullError(path, _FULL[exc.errno]) from None
        raise
    return path


def make_temp_dir(parent, prefix):
    """A new empty folder ``PARENT/PREFIX<hex>.tmp`` with the user's umask (what ``tempfile.mkdtemp``
    does, but not private: it becomes an output, e.g. a run folder, by a rename)."""
    while True:
        try:
            return make_dir(Path(parent) / f"{prefix}{secrets.token_hex(4)}.tmp", exist_ok=False)
        except FileExistsError:
            continue


def atomic_write_text(target, text):
    """Write `text` (UTF-8) to `target` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def atomic_write_bytes(target, data):
    """Write `data` to `target` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def jsonable(value):
    """`value` with NumPy scalars and arrays as Python numbers and lists, and non-finite floats as None
    (JSON has no NaN: a missing number is ``null``)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def write_json(target, document):
    """Write `document` as indented JSON (UTF-8, strict: no NaN, see :func:`jsonable`) atomically."""
    atomic_write_text(target, json.dumps(jsonable(document), indent=2, allow_nan=False) + "\n")


def save_figure(fig, target, **savefig_options):
    """Save matplotlib figure `fig` at `target` atomically (format by the suffix, e.g. .png)."""
    target = Path(target)
    with atomic_path(target, suffix=target.suffix) as tmp:
        fig.savefig(tmp, **savefig_options)


def ensure_writable_dir(path):
    """Create folder `path` if needed and check that it can be written; raise ValueError if not."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create output folder {str(path)!r}: {exc.strerror}") from None
    if not os.access(path, os.W_OK):
        raise ValueError(f"output folder {str(path)!r} is not writable")
    return path


def cache_dir(kind):
    """The toolkit's cache folder for `kind` (e.g. "examples", "nlp"): $ODIN_CACHE_DIR/kind, else
    ~/.cache/odin/kind. Caches hold only what can be rebuilt (generated runs, compiled functions)."""
    return Path(os.environ.get("ODIN_CACHE_DIR") or Path.home() / ".cache" / "odin") / kind


def read_toml(path, what, missing_hint=""):
    """The TOML file `path` as a dict.

    Parameters
    ----------
    path : str or Path
    what : str
        How the messages name the file, e.g. ``"parameter file 'P.toml'"``.
    missing_hint : str
        Appended to the "not found" message (e.g. what the file is for).

    Raises
    ------
    ValueError
        ``"{what} not found{missing_hint}"`` or ``"{what} is not valid TOML: {reason}"``.
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise ValueError(f"{what} not found{missing_hint}") from None
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark (some Windows editors write one)
        data = data[3:]
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} is not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} is not valid TOML: {exc}") from None
