"""Atomic file output: every file the toolkit writes appears whole or not at all.

Write to a temporary file in the destination folder, then rename over the target
(``os.replace`` is atomic on POSIX). On any exception the temporary file is removed and the
target is left as it was.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_bytes", "ensure_writable_dir", "cache_dir"]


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
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=suffix or target.suffix + ".tmp", dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(target, text):
    """Write `text` (UTF-8) to `target` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def atomic_write_bytes(target, data):
    """Write `data` to `target` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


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
