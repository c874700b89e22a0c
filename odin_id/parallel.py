"""Parts of a job run in forked processes, or in this one: the one fork policy of the package.

The standard calls::

    ctx = fork_context()                          # None: run every part in this process
    part = ForkedPart(ctx, run, prepare, (path,))  # forked now: prepare(path) starts at once
    part.send(inputs)                              # run(prepared, progress, inputs) in the child
    out = part.result()                            # its return value (or its error, raised here)
    part.stop()

The tracker's parts after the first (``odin_id.video.parts``: a video cut into consecutive parts) run
this way. STPP's multi-start (``odin_id.planning.stpp``) takes only the policy: it solves its starts in a
``fork_context()`` pool (``ctx.Pool``), or in this process when that is None. A part's functions are plain
module-level functions of their inputs (picklable), so that the same part can later run as a task of
another scheduler.

A forked part never outlives its parent: on Linux the child asks the kernel for SIGKILL when the parent
dies (``prctl(PR_SET_PDEATHSIG)``), and takes SIGTERM's default action (it does not inherit the parent's
handler); the parent stops every live part on its way out (:func:`stop_all`, called by the CLI on an
interrupt, and at exit).
"""

from __future__ import annotations

import atexit
import ctypes
import multiprocessing
import os
import signal
import sys
import weakref

__all__ = ["ForkedPart", "fork_context", "stop_all"]

_PR_SET_PDEATHSIG = 1
_LIVE = weakref.WeakSet()
"""The parts of this process not yet stopped."""


def fork_context():
    """multiprocessing's fork context, or None where the parts are to run in this process.

    One policy for every forked part: Linux, with the fork start method, and not inside a daemonic process.
    Forking is what makes the parts cheap (a child shares the parent's imported modules, compiled functions
    and arrays instead of re-importing and re-building them as a spawned process would); macOS's system
    frameworks are not fork-safe, Windows cannot fork, and a daemonic process (a multiprocessing or Dask
    worker) may not have children.
    """
    if not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods():
        return None
    if multiprocessing.current_process().daemon:
        return None
    return multiprocessing.get_context("fork")


class _SharedCount:
    """A progress counter in shared memory (``update(n)``, like a tqdm bar): the parent reads ``value``."""

    def __init__(self, value):
        self.value = value

    def update(self, n=1):
        self.value.value += n


class ForkedPart:
    """One part of a job in a forked process, in two steps.

    At the fork the child calls ``prepare(*prepare_args)`` (work that can start before the inputs are
    ready, e.g. decoding a video); when the parent sends the inputs (:meth:`send`) it calls
    ``run(prepared, progress, *args, **kwargs)``, ``progress`` an object with ``update(n)`` whose total the
    parent reads as :attr:`count`. ``prepared`` is closed at the end when it has a ``close`` method.

    Parameters
    ----------
    ctx : multiprocessing context
        :func:`fork_context` (not None).
    run : callable
        Module-level function.
    prepare : callable, optional
        Module-level function (default: none, ``prepared`` is None).
    prepare_args : tuple
    what : str, default "a forked part"
        The part in the error raised when its process ends without a result.

    Make parts from a thread that lives as long as they do (the main thread): the kernel's parent-death
    signal follows the thread that forked.
    """

    def __init__(self, ctx, run, prepare=None, prepare_args=(), what="a forked part"):
        self._what = what
        self._conn, child = ctx.Pipe()
        self._count = ctx.Value("q", 0, lock=False)
        self.proc = ctx.Process(
            target=_part_process,
            daemon=True,
            args=(child, self._count, run, prepare, prepare_args, os.getpid()),
        )
        self.proc.start()
        child.close()
        self._sent = False
        _LIVE.add(self)

    @property
    def count(self):
        """The part's progress so far (the sum of its ``progress.update(n)`` calls)."""
        return self._count.value

    def send(self, *args, **kwargs):
        """Start the part's run with these inputs (pickled to the child)."""
        self._conn.send((args, kwargs))
        self._sent = True

    def result(self):
        """The part's return value; its ValueError raised as ValueError, any other error as RuntimeError."""
        try:
            msg = self._conn.recv()
        except EOFError:
            raise RuntimeError(
                f"{self._what} ended without a result (exit code {self.proc.exitcode})"
            ) from None
        if msg[0] == "error":
            kind = ValueError if msg[1] == "ValueError" else RuntimeError
            raise kind(msg[2])
        return msg[1]

    def stop(self, wait_s=2.0):
        """End the process (idempotent): ask it to end (a part not yet sent its inputs), wait up to
        `wait_s`, then terminate it; the process is always joined (no zombie is left)."""
        _LIVE.discard(self)
        if self.proc.is_alive() and not self._sent:
            try:
                self._conn.send(None)
            except OSError:
                pass
        self.proc.join(wait_s)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(1.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self._conn.close()


def stop_all():
    """Terminate and join every forked part of this process still running (an interrupted job's)."""
    for part in list(_LIVE):
        part.stop(wait_s=0.0)


atexit.register(stop_all)


def _die_with_parent(parent_pid):
    """In a forked child: SIGTERM's default action (not the parent's handler), and SIGKILL from the kernel
    when the parent dies (Linux); exit now if the parent is already gone."""
    _LIVE.clear()  # the parent's parts, copied by the fork: not this process's to stop
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        os._exit(1)


def _part_process(conn, count, run, prepare, prepare_args, parent_pid):
    """The forked process of a ForkedPart."""
    _die_with_parent(parent_pid)
    prepared = None
    try:
        if prepare is not None:
            prepared = prepare(*prepare_args)
        msg = conn.recv()
        if msg is None:
            return
        args, kwargs = msg
        conn.send(("ok", run(prepared, _SharedCount(count), *args, **kwargs)))
    except BaseException as exc:  # handed to the parent, which raises it
        conn.send(("error", type(exc).__name__, str(exc)))
    finally:
        if prepared is not None and hasattr(prepared, "close"):
            prepared.close()
        conn.close()
