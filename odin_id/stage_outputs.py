"""A stage's outputs as one set: written whole or not at all, with a manifest of what they were made from.

Every stage that writes into a run folder (``odin track``, ``odin fuse``, ``odin fit``, ...) writes its
files into a hidden staging folder, then moves them into place together and writes its manifest
(``FOLDER/STAGE.manifest.json``) last. The manifest lists the set (path, size, mtime, sha256 of each
file), the inputs the stage read (the same record of each), its options and the package version. A
reader trusts a stage's files only through its manifest (:func:`require_stage`): files without one, or
that differ from it, or whose recorded inputs have changed since, are treated as not run, with a
message naming the command to run. docs/outputs.md describes the format.

The standard calls::

    with stage_outputs(run / "derived", "fuse", inputs=[track_csv, imu_csv], config=[exp_toml],
                       options={"rate_hz": 50}) as out:      # the lock is taken here
        write_csv(state, out.path("state.csv"))              # written into the staging folder
        write_json(out.path("fusion.json"), summary)
    # on leaving the block: the old set moved to derived/.previous/fuse/, the new set in place,
    # derived/fuse.manifest.json written last; on an error: nothing changed, staging folder removed

    manifest = require_stage(run, "track")                   # ValueError "run `odin track RUN` first"
    stage_is_current(run, "fuse", inputs, options)           # the pool-day skip test (no re-hashing)

A stage's folder is ``RUN/derived`` (track, fuse) or a folder below it (:data:`STAGE_FOLDERS`); the
lock ``FOLDER/STAGE.lock`` (host and PID inside) keeps two runs of one stage on one folder apart.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import hashlib
import json
import os
import shutil
import signal
import socket
import threading
import time
from pathlib import Path

import odin_id
from odin_id.fileio import DiskFullError, jsonable, make_dir, make_temp_dir, write_json

__all__ = [
    "MANIFEST_FORMAT",
    "STAGE_FOLDERS",
    "StageLock",
    "file_record",
    "manifest_path",
    "previous_dir",
    "read_manifest",
    "record_outputs",
    "require_outputs",
    "require_stage",
    "stage_folder",
    "stage_is_current",
    "stage_outputs",
]

MANIFEST_FORMAT = "odin-stage-manifest/1"

STAGE_FOLDERS = {
    "track": ".",
    "fuse": ".",
    "fit": "fit",
    "compare": "compare",
    "replan": "replan",
    "montecarlo": "replan",
    "report": ".",
    "day": ".",
}
"""Stage -> its output folder relative to RUN/derived (``odin fit --out`` may put a fit elsewhere)."""

_MAIN_FILE = {
    "track": "track.csv",
    "fuse": "state.csv",
    "fit": "params.toml",
    "compare": "metrics.json",
    "replan": "replan.json",
    "montecarlo": "montecarlo.json",
    "report": "report.html",
    "day": "day.html",
}
"""The file named when a stage has left nothing at all."""

_PREVIOUS = ".previous"
_HASH_CHUNK = 1 << 20


# -- records of files ---------------------------------------------------------------------------------


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def file_record(path, base, known=None, role=None):
    """The record of one file: ``{"path", "size", "mtime_ns", "sha256"}`` (and ``"role"`` if given).

    Parameters
    ----------
    path : str or Path
    base : Path
        ``path`` is recorded relative to this folder (the manifest's), so a run folder can be moved.
    known : list of dict, optional
        Earlier records: one with the same path, size and mtime lends its sha256 (the file is not read).
    role : {"data", "config"}, optional
        Of an input: "data" inputs (logs, video, upstream outputs) make the stage stale when they change;
        "config" inputs (experiment.toml, a parameter file) are recorded for :func:`stage_is_current`.
    """
    path = Path(path)
    st = path.stat()
    rel = os.path.relpath(path.resolve(), Path(base).resolve())
    sha = None
    for rec in known or ():
        if rec.get("path") == rel and rec.get("size") == st.st_size and rec.get("mtime_ns") == st.st_mtime_ns:
            sha = rec.get("sha256")
            break
    rec = {"path": rel, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": sha or _sha256(path)}
    if role is not None:
        rec["role"] = role
    return rec


def _differs(rec, base):
    """Why the file of record `rec` (relative to `base`) is no longer the recorded one, or None."""
    path = Path(base) / rec["path"]
    try:
        st = path.stat()
    except FileNotFoundError:
        return "no longer exists"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if st.st_size != rec.get("size"):
        return "has changed (its size differs)"
    if st.st_mtime_ns == rec.get("mtime_ns"):
        return None
    try:
        same = _sha256(path) == rec.get("sha256")
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    return None if same else "has changed (its content differs)"


# -- manifests ----------------------------------------------------------------------------------------


def stage_folder(run_dir, stage):
    """The output folder of `stage` in run folder `run_dir` (RUN/derived or below it)."""
    if stage not in STAGE_FOLDERS:
        raise ValueError(f"unknown stage {stage!r}; one of {', '.join(STAGE_FOLDERS)}")
    return (Path(run_dir) / "derived" / STAGE_FOLDERS[stage]).resolve()


def manifest_path(folder, stage):
    """``FOLDER/STAGE.manifest.json``."""
    return Path(folder) / f"{stage}.manifest.json"


def previous_dir(folder, stage):
    """``FOLDER/.previous/STAGE/``: the set (and manifest) a stage's last run replaced."""
    return Path(folder) / _PREVIOUS / stage


def read_manifest(folder, stage):
    """The manifest of `stage` in `folder` (dict), or None when there is none or it is not readable."""
    try:
        doc = json.loads(manifest_path(folder, stage).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or doc.get("stage") != stage:
        return None
    if not isinstance(doc.get("outputs"), list) or not isinstance(doc.get("inputs", []), list):
        return None
    return doc


def _command(stage, target):
    return f"`odin {stage} {target}`"


def require_outputs(folder, stage, target=None):
    """The manifest of `stage` in `folder`, checked: its files as recorded, its data inputs unchanged.

    Parameters
    ----------
    folder : str or Path
        The stage's output folder (see :func:`stage_folder`).
    stage : str
    target : str, optional
        What the message's command is run on (default: the run folder of `folder`).

    Returns
    -------
    dict: the manifest.

    Raises
    ------
    ValueError
        One line naming what is missing or changed and the stage to (re-)run: no output at all ("run
        `odin STAGE RUN` first"), files without a manifest (interrupted, or made by an older version),
        a file of the set changed after it was written, or a data input changed since the stage ran.
    """
    folder = Path(folder)
    if target is None:
        target = _run_of(folder, stage)
    if folder.exists() and not folder.is_dir():
        raise ValueError(
            f"{folder} is a file, not a folder: move it away, then run {_command(stage, target)}"
        )
    doc = read_manifest(folder, stage)
    mpath = manifest_path(folder, stage)
    if doc is None:
        main = folder / _MAIN_FILE.get(stage, "")
        if mpath.exists():
            why = f"{mpath} is not a valid manifest"
        elif main.is_file():
            why = (
                f"{main} has no manifest ({mpath.name}: the stage was interrupted, or ran with an older "
                "version)"
            )
        else:
            why = f"{main} not found"
        raise ValueError(f"{why}: run {_command(stage, target)} first")
    for rec in doc["outputs"]:
        why = _differs(rec, folder)
        if why is not None:
            raise ValueError(
                f"{folder / rec['path']} {why} since {_command(stage, target)} wrote it "
                f"(see {mpath.name}): run {_command(stage, target)} again"
            )
    for rec in doc.get("inputs", []):
        if rec.get("role", "data") != "data":
            continue
        why = _differs(rec, folder)
        if why is not None:
            path = os.path.normpath(folder / rec["path"])
            raise ValueError(
                f"{path} {why} since {_command(stage, target)} ran: run {_command(stage, target)} again"
            )
    return doc


def _run_of(folder, stage):
    """The run folder a stage folder belongs to (for messages): the folder holding ``derived``."""
    folder = Path(folder).resolve()
    for p in (folder, *folder.parents):
        if p.name == "derived":
            return str(p.parent)
    return str(folder)


def require_stage(run_dir, stage):
    """:func:`require_outputs` of `stage` in run folder `run_dir` (its folder by :data:`STAGE_FOLDERS`)."""
    return require_outputs(stage_folder(run_dir, stage), stage, str(run_dir))


def stage_is_current(run_dir, stage, inputs, options=None, folder=None):
    """Whether `stage`'s outputs in `run_dir` are complete and were made from these inputs and options.

    For skipping work (the pool day): True when the manifest exists, its files are as recorded, it was
    written by this package version with equal `options`, and it recorded exactly the files `inputs`
    (data and config alike), each unchanged. A file whose size and mtime equal the record's is not read
    again; one whose mtime alone changed is compared by its sha256.

    Parameters
    ----------
    run_dir : str or Path
    stage : str
    inputs : iterable of str or Path
        Every input file the stage would read now.
    options : dict, optional
        The options it would run with (compared as JSON).
    folder : str or Path, optional
        The stage's output folder, if not the default (:func:`stage_folder`).
    """
    folder = Path(folder) if folder is not None else stage_folder(run_dir, stage)
    doc = read_manifest(folder, stage)
    if doc is None or doc.get("version") != odin_id.__version__:
        return False
    if doc.get("options") != jsonable(dict(options or {})):
        return False
    recorded = {r["path"]: r for r in doc.get("inputs", [])}
    wanted = set()
    for p in inputs:
        p = Path(p)
        if not p.is_file():
            return False
        wanted.add(os.path.relpath(p.resolve(), folder.resolve()))
    if wanted != set(recorded):
        return False
    return all(_differs(r, folder) is None for r in list(recorded.values()) + doc["outputs"])


# -- the lock -----------------------------------------------------------------------------------------


def _start_time(pid):
    """The start time of process `pid` in clock ticks since boot (Linux /proc), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat[stat.rindex(")") + 2 :].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


class StageLock:
    """The lock of one stage on one folder: ``FOLDER/STAGE.lock``, created with O_EXCL.

    It holds JSON ``{"stage", "host", "pid", "start_ticks", "since"}``. A second run of the stage finds it
    and refuses (ValueError). A lock is stale, and is taken over, when it was taken on this host by a
    process that is gone (no such PID, or a PID reused by a process started later). A lock from another
    host is never judged stale (its process cannot be seen): the message says to delete it by hand.
    """

    def __init__(self, folder, stage):
        self.folder = Path(folder)
        self.stage = stage
        self.path = self.folder / f"{stage}.lock"
        self._mine = None

    def acquire(self):
        """Take the lock, or raise ValueError naming the running process."""
        make_dir(self.folder)
        me = {
            "stage": self.stage,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "start_ticks": _start_time(os.getpid()),
            "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        }
        text = json.dumps(me) + "\n"
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                holder = self._holder()
                if holder is not None and not self._is_stale(holder):
                    raise ValueError(
                        f"`odin {self.stage}` is already running on {self.folder} (host "
                        f"{holder.get('host')}, PID {holder.get('pid')}, since {holder.get('since')}): wait "
                        f"for it to end; if that process is gone, delete {self.path}"
                    ) from None
                self._break(holder)
                continue
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(text)
            except OSError as exc:
                self.path.unlink(missing_ok=True)
                if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                    raise DiskFullError(self.path, "the disk is full") from None
                raise
            self._mine = text
            return self
        raise ValueError(f"cannot take the lock {self.path}: another process keeps taking it")

    def _holder(self):
        """The lock file's content; None when it cannot be parsed (a lock being written, or damaged)."""
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, ValueError):
            return None
        return doc if isinstance(doc, dict) else None

    def _is_stale(self, holder):
        if not holder:  # gone meanwhile
            return True
        if holder.get("host") != socket.gethostname() or not isinstance(holder.get("pid"), int):
            return False
        pid = holder["pid"]
        if not _pid_alive(pid):
            return True
        ticks = holder.get("start_ticks")
        now = _start_time(pid)
        return ticks is not None and now is not None and now != ticks

    def _break(self, holder):
        """Remove a stale lock, once: under ``STAGE.lock.break`` (O_EXCL) the lock is read again and removed
        only if it is still the stale one, so two processes taking over the same stale lock do not remove
        each other's new lock. A lock that cannot be parsed is removed once it is a minute old."""
        breaker = self.path.with_name(self.path.name + ".break")
        try:
            fd = os.open(breaker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            with contextlib.suppress(OSError):
                if time.time() - breaker.stat().st_mtime > 10.0:  # its taker died in these few lines
                    breaker.unlink()
            time.sleep(0.05)
            return
        os.close(fd)
        try:
            again = self._holder()
            if again is None:
                with contextlib.suppress(OSError):
                    if time.time() - self.path.stat().st_mtime > 60.0:
                        self.path.unlink()
                return
            if again == holder or (again and self._is_stale(again)):
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()
        finally:
            with contextlib.suppress(FileNotFoundError):
                breaker.unlink()

    def release(self):
        """Remove the lock if it is still this process's (idempotent)."""
        if self._mine is None:
            return
        with contextlib.suppress(OSError):
            if self.path.read_text(encoding="utf-8") == self._mine:
                self.path.unlink()
        self._mine = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


# -- writing a set ------------------------------------------------------------------------------------


class OutputSet:
    """The files of one run of a stage, being written (made by :func:`stage_outputs`)."""

    def __init__(self, folder, stage, staging, options, replaces):
        self.folder = Path(folder)
        self.stage = stage
        self.staging = Path(staging)
        self.options = dict(options or {})
        self.replaces = list(replaces)
        self.inputs = []
        self._names = []
        self._known = _known_records(self.folder)

    def path(self, name):
        """Where to write the set's file `name` (relative to the stage's folder, e.g. "state.csv")."""
        name = os.path.normpath(str(name))
        if os.path.isabs(name) or name.startswith(".."):
            raise ValueError(f"an output of {self.stage} must be inside {self.folder}, got {name!r}")
        if name not in self._names:
            self._names.append(name)
        p = self.staging / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def add_input(self, path, role="data"):
        """Record input file `path` (read by the stage) with `role` "data" or "config"."""
        rec = file_record(path, self.folder, self._known, role)
        self.inputs = [r for r in self.inputs if r["path"] != rec["path"]] + [rec]

    def _commit(self):
        missing = [n for n in self._names if not (self.staging / n).is_file()]
        if missing:
            raise RuntimeError(f"{self.stage}: outputs not written: {', '.join(missing)}")
        # the new files' records, made before anything moves (the renames keep size and mtime)
        outputs = []
        for n in self._names:
            rec = file_record(self.staging / n, self.staging)
            rec["path"] = n
            outputs.append(rec)
        manifest = {
            "format": MANIFEST_FORMAT,
            "stage": self.stage,
            "version": odin_id.__version__,
            "written": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "options": jsonable(self.options),
            "inputs": self.inputs,
            "outputs": outputs,
        }
        mpath = manifest_path(self.folder, self.stage)
        old = read_manifest(self.folder, self.stage)
        replaced = list(
            dict.fromkeys(([r["path"] for r in old["outputs"]] if old else []) + self._names + self.replaces)
        )
        with _signals_held():
            prev = previous_dir(self.folder, self.stage)
            if mpath.exists() or any((self.folder / n).exists() for n in replaced):
                if prev.exists():
                    shutil.rmtree(prev)
                make_dir(prev)
                # the old manifest goes first: from here until the new one is written the stage reads as
                # not run, never as a mixed set
                if mpath.exists():
                    os.replace(mpath, prev / mpath.name)
                for n in replaced:
                    src = self.folder / n
                    if src.is_file():
                        make_dir((prev / n).parent)
                        os.replace(src, prev / n)
            for n in self._names:
                make_dir((self.folder / n).parent)
                os.replace(self.staging / n, self.folder / n)
            write_json(mpath, manifest)
        return manifest


def _known_records(folder):
    """The file records of the manifests in `folder` and its parent, relative to `folder`: an input whose
    size and mtime match one (e.g. fuse's track.csv, recorded by track's manifest) is not hashed again."""
    folder = Path(folder).resolve()
    out = []
    for base in (folder, folder.parent):
        for m in sorted(base.glob("*.manifest.json")):
            doc = read_manifest(base, m.name[: -len(".manifest.json")])
            for rec in (doc or {}).get("inputs", []) + (doc or {}).get("outputs", []):
                if isinstance(rec, dict) and isinstance(rec.get("path"), str):
                    rel = os.path.relpath(os.path.normpath(base / rec["path"]), folder)
                    out.append(dict(rec, path=rel))
    return out


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM (main thread, POSIX) while a set is moved into place: a signal then acts
    after the few renames, so the folder never holds half of an old and half of a new set."""
    held = {signal.SIGINT, signal.SIGTERM}
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def stage_outputs(folder, stage, inputs=(), config=(), options=None, replaces=(), lock=True):
    """Write a stage's outputs as one set (see the module docstring); yields an :class:`OutputSet`.

    Parameters
    ----------
    folder : str or Path
        The stage's output folder (created).
    stage : str
        The stage's name (its command: ``odin STAGE``).
    inputs, config : iterable of path
        Input files recorded with role "data" (logs, video, upstream outputs: a change makes the outputs
        stale) and "config" (experiment.toml, parameter files). More can be added with
        :meth:`OutputSet.add_input`.
    options : dict, optional
        The stage's options (JSON-able), recorded in the manifest.
    replaces : iterable of str
        Other file names of the stage in `folder` (e.g. plots an earlier run may have written): moved to
        ``.previous`` with the rest of the old set, so no old file stays beside the new set.
    lock : bool, default True
        Take :class:`StageLock` for the block.

    Raises
    ------
    ValueError
        The stage is already running on `folder` (its lock), or the disk is full (naming the file).
    """
    folder = make_dir(Path(folder))
    guard = StageLock(folder, stage) if lock else contextlib.nullcontext()
    with guard:
        staging = make_temp_dir(folder, f".{stage}.")
        try:
            out = OutputSet(folder, stage, staging, options, replaces)
            for p in inputs:
                out.add_input(p, "data")
            for p in config:
                out.add_input(p, "config")
            try:
                yield out
                out._commit()
            except DiskFullError as exc:
                raise exc.named(_final_name(exc.path, staging, folder)) from None
        finally:
            shutil.rmtree(staging, ignore_errors=True)


def _final_name(path, staging, folder):
    try:
        return Path(folder) / Path(path).relative_to(staging)
    except ValueError:
        return path


def record_outputs(folder, stage, names, inputs=(), config=(), options=None):
    """Write the manifest of files already in `folder` (e.g. a track.csv made by another tracker, or by a
    test), so the next stages accept them as `stage`'s set. Returns the manifest."""
    folder = Path(folder)
    with StageLock(folder, stage):
        out = OutputSet(folder, stage, folder, options, ())
        for p in inputs:
            out.add_input(p, "data")
        for p in config:
            out.add_input(p, "config")
        outputs = [file_record(folder / n, folder) for n in names]
        manifest = {
            "format": MANIFEST_FORMAT,
            "stage": stage,
            "version": odin_id.__version__,
            "written": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "options": jsonable(out.options),
            "inputs": out.inputs,
            "outputs": outputs,
        }
        write_json(manifest_path(folder, stage), manifest)
    return manifest
