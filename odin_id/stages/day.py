"""`odin day`: every run of a pool day through every stage, as one Dask task graph, incremental like make.

A day folder holds run folders (any folder below it with an experiment.toml, see :func:`discover_runs`).
The graph (docs/day.md):

- each run: ``track`` -> ``fuse``;
- each excitation run: its own ``fit`` (RUN/derived/fit);
- the joint fit of the excitation runs (DAY/derived/fit), holding out the first plan run;
- each plan run: ``replan`` and ``compare`` with the joint fit;
- each run: ``report`` (RUN/derived/report.html);
- the day report (DAY/derived/day.html, day.csv).

Every task calls the library function of the single-run command (:func:`odin_id.stages.track.track_run`,
:func:`odin_id.stages.fuse.fuse_run`, ...), after asking :func:`odin_id.stage_outputs.stage_is_current`
whether the stage's manifest already records the inputs and options it would run with: a task whose
outputs are current does nothing. Inside Dask's worker processes nothing forks (they are daemonic): a
run's video is tracked in the parts ``odin track`` cuts it into, the parts after the first as Dask tasks
of their own (:class:`TrackPartTask`) joined by the track task, and the planner's starts run in one
process.

A task never raises: it returns a :class:`TaskResult` with its status ("ran", "current", "failed",
"skipped" when an upstream task failed), so a failing run stops only its own chain.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from odin_id.runs import EXPERIMENT_FILE, read_experiment

__all__ = [
    "DAY_STAGES",
    "DayRun",
    "DayResult",
    "TaskResult",
    "discover_runs",
    "run_day",
]

DAY_STAGES = ("track", "fuse", "fit", "replan", "compare", "report", "day-report")
"""The stages of a day, in graph order (``--force`` takes one; "fit" is both the runs' and the joint fit)."""

SCHEDULER_TIMEOUT_S = 5.0
"""How long `odin day --scheduler` waits for the scheduler before giving up."""

LOCAL_CLUSTER_CONFIG = {"distributed.scheduler.worker-saturation": 1.0}
"""The LocalCluster's scheduler sends a worker a task without inputs (a run's track) only when it has
none to do: one queued there in advance would start before a task that a finished one just made ready
(a run's fuse after its track), whatever their priorities."""

TASK_DURATIONS = {
    "odin-track": "10s",
    "odin-trackpart": "8s",
    "odin-fuse": "1s",
    "odin-fit": "30s",
    "odin-replan": "2s",
    "odin-compare": "2s",
    "odin-report": "2s",
}
"""The scheduler's first estimates of the tasks' durations (a short run's, on one core), until it has
timed some: a task waiting on a busy worker (Dask places a task where its inputs are) is stolen by an
idle one only when the scheduler expects it to take long, and a fit takes ~30 s, not Dask's default
0.5 s of an unknown task."""


@dataclass(frozen=True)
class DayRun:
    """One run of a day: its folder name (unique in the day), folder and kind ("excitation" or "plan")."""

    name: str
    path: Path
    kind: str


@dataclass
class TaskResult:
    """What one task did: ``status`` one of "ran", "current" (skipped, outputs up to date), "failed",
    "skipped" (an upstream task failed); ``error`` the one-line reason of a failure."""

    stage: str
    run: str
    status: str
    error: str = None
    seconds: float = 0.0

    @property
    def ok(self):
        return self.status in ("ran", "current")


@dataclass
class DayResult:
    """The outcome of :func:`run_day`."""

    runs: list
    tasks: list = field(default_factory=list)
    failures: dict = field(default_factory=dict)
    day_report: tuple = None
    dashboard: str = None

    @property
    def ran(self):
        return [t for t in self.tasks if t.status == "ran"]


# -- the runs of a day ---------------------------------------------------------------------------------


def discover_runs(day_dir):
    """The runs below `day_dir`: every folder with an experiment.toml (not inside a ``derived`` or hidden
    folder, nor inside another run), sorted by name.

    A run's kind is ``[run] kind`` of its experiment.toml; without it a run with a plan (``[run] plan`` or
    RUN/plan.json) is a plan run, else an excitation run.

    Returns
    -------
    (list of DayRun, dict name -> one-line error of the runs whose experiment.toml cannot be read)

    Raises
    ------
    ValueError
        `day_dir` is not a folder, holds no run, or two runs have the same folder name.
    """
    day = Path(day_dir)
    if not day.is_dir():
        raise ValueError(f"day folder {str(day)!r} not found")
    found = []
    for toml in sorted(day.rglob(EXPERIMENT_FILE)):
        rel = toml.parent.relative_to(day).parts
        if any(p == "derived" or p.startswith(".") for p in rel):
            continue
        if any(toml.parent.is_relative_to(f) for f in found):
            continue
        found.append(toml.parent)
    if not found:
        raise ValueError(f"{day}: no run folder (a folder with an {EXPERIMENT_FILE}) below it")
    by_name = {}
    for f in found:
        if f.name in by_name:
            raise ValueError(
                f"{day}: two runs named {f.name!r} ({by_name[f.name]} and {f}): rename one, run names must "
                "be unique in a day"
            )
        by_name[f.name] = f
    runs, errors = [], {}
    for name in sorted(by_name):
        path = by_name[name].resolve()
        try:
            exp = read_experiment(path)
        except ValueError as exc:
            errors[name] = _one_line(exc)
            runs.append(DayRun(name, path, "excitation"))
            continue
        kind = exp.kind
        if kind is None:
            kind = "plan" if Path(exp.plan_path or path / "plan.json").exists() else "excitation"
        runs.append(DayRun(name, path, kind))
    return runs, errors


def _one_line(exc):
    text = str(exc).strip().splitlines()
    text = text[0] if text else ""
    return f"{type(exc).__name__}: {text}" if not isinstance(exc, ValueError) or not text else text


# -- what each stage would read (for the incremental test) -----------------------------------------------


def _track_record(run):
    exp = read_experiment(run)
    data = [exp.video_path] + [p for p in exp.log_paths.values() if p is not None]
    config = [exp.experiment_path] + [
        p for p in (exp.camera.lens_path if exp.camera else None, exp.params_path) if p is not None
    ]
    inputs = [p for p in data if p is not None and Path(p).is_file()] + config
    # as write_track records them: the default refraction and silhouette correction, the clock when given
    options = {"refraction": "snell", "silhouette_correction": True, "video_start_s": exp.video_start_s}
    return inputs, options


def _fuse_record(run):
    import dataclasses

    from odin_id.fusion import noise_from_config

    exp = read_experiment(run)
    der = Path(exp.run_dir) / "derived"
    noise = noise_from_config(exp.extra.get("fusion"), where=f"{exp.experiment_path} [fusion]")
    tj = der / "track.json"
    data = [der / "track.csv"] + ([tj] if tj.is_file() else []) + [exp.log_paths[k] for k in ("imu", "depth")]
    if exp.truth_path is not None:
        data.append(exp.truth_path)
    return data + [exp.experiment_path], {"noise": dataclasses.asdict(noise), "estimate_noise": None}


def _fit_record(run_dirs, holdout, params):
    from odin_id.identification import DEFAULT_WINDOW_S, HOLDOUT_HORIZON_S
    from odin_id.stages.fit import _fit_inputs

    data, config = _fit_inputs(list(run_dirs) + ([holdout] if holdout is not None else []))
    options = {
        "start_params_sha256": params.sha256,
        "free": None,
        "fix": [],
        "window_s": DEFAULT_WINDOW_S,
        "holdout": None if holdout is None else str(holdout),
        "holdout_horizon_s": HOLDOUT_HORIZON_S if holdout is not None else None,
    }
    return data + config, options


def _plan_file(exp):
    return Path(exp.plan_path or exp.run_dir / "plan.json")


def _replan_record(run, params_path, starts, seed):
    from odin_id.planning import read_plan
    from odin_id.planning.methods import METHODS

    exp = read_experiment(run)
    plan_file = _plan_file(exp)
    original = read_plan(plan_file)
    method = original.method if original.method in METHODS else "stpp"
    switches = original.switches if original.switches is not None else 2
    options = {
        "method": method,
        "switches": switches,
        "ramp_s": original.ramp_s,
        "starts": starts,
        "seed": seed,
    }
    return [plan_file, exp.experiment_path, Path(params_path)], options


def _compare_record(run, params_path):
    exp = read_experiment(run)
    state = Path(exp.run_dir) / "derived" / "state.csv"
    inputs = [state, _plan_file(exp), exp.log_paths["thrusters"], exp.experiment_path, Path(params_path)]
    options = {"measured": "fused", "plan_start_s": exp.plan_start_s, "params": str(params_path)}
    return inputs, options


def _report_inputs(run, fit_dir):
    """The manifests the run report shows (a stage's re-run rewrites its manifest)."""
    der = Path(run) / "derived"
    cands = [
        der / "track.manifest.json",
        der / "fuse.manifest.json",
        Path(fit_dir) / "fit.manifest.json",
        der / "compare" / "compare.manifest.json",
        der / "replan" / "replan.manifest.json",
    ]
    return [p for p in cands if p.is_file()]


# -- the tasks (module-level functions: Dask pickles them by reference) ----------------------------------


def _task(stage, run_name, upstream, body):
    """Run `body()` unless an upstream task failed; catch every error into a one-line TaskResult."""
    bad = [u for u in upstream if u is not None and not u.ok]
    if bad:
        first = bad[0]
        why = first.error if first.status == "skipped" else f"{first.stage} failed: {first.error}"
        return TaskResult(stage, run_name, "skipped", why)
    t0 = time.perf_counter()
    try:
        ran = body()
    except Exception as exc:  # a stage's failure is reported, never raised: the other runs go on
        err = _one_line(exc)
        if not isinstance(exc, ValueError):
            err += f" (at {traceback.extract_tb(exc.__traceback__)[-1].name})"
        return TaskResult(stage, run_name, "failed", err, time.perf_counter() - t0)
    return TaskResult(stage, run_name, "ran" if ran else "current", None, time.perf_counter() - t0)


def _current(force, stage, run_dir, inputs, options, folder=None):
    from odin_id.stage_outputs import stage_is_current

    if stage in force:
        return False
    return stage_is_current(run_dir, stage, inputs, options, folder=folder)


def track_task(run, force, priority=0, *after):
    """Track one run as ``odin track RUN`` does (its video in the default parts), unless its track outputs
    are current. The parts after the first are Dask tasks of their own (:class:`TrackPartTask`, at
    `priority` + :data:`PART_PRIORITY`), tracked while this task tracks the first; their tracks are joined
    by the same code as the forked parts' (:func:`odin_id.video.parts.track_segments`). `after`: tasks it
    only waits for (their results are not read)."""

    def body():
        inputs, options = _track_record(run.path)
        if _current(force, "track", run.path, inputs, options):
            return False
        from odin_id.stages.track import track_run, write_track

        runner = _part_runner(run.name, priority + PART_PRIORITY)
        res = track_run(run.path, progress=False, part_runner=runner)
        write_track(res, run.path)
        return True

    return _task("track", run.name, [], body)


PART_PRIORITY = 10
"""Added to a run's track priority for its parts: a part is waited for by a running track task, so it
goes before every task not yet started."""


def _executing(future):
    """Whether `future`'s task is executing on a worker now (not waiting in a worker's queue)."""
    from dask.distributed import get_client

    client = get_client()
    where = client.run_on_scheduler(_processing_on, future.key)
    if where is None:
        return False
    try:
        return client.run(_worker_task_state, future.key, workers=[where]).get(where) == "executing"
    except (OSError, TimeoutError, KeyError):  # the worker is gone
        return False


def _processing_on(key, dask_scheduler=None):
    ts = dask_scheduler.tasks.get(key)
    return None if ts is None or ts.processing_on is None else ts.processing_on.address


def _worker_task_state(key, dask_worker=None):
    ts = dask_worker.state.tasks.get(key)
    return None if ts is None else ts.state


def _part_runner(run_name, priority):
    """track_run's `part_runner` inside a Dask worker (:class:`TrackPartTask`), else None (the parts then
    run in forked processes, or in turn in this process)."""
    try:
        from dask.distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return None
    seceded = []

    def runner(path, bounds, q_size, threads):
        return TrackPartTask(run_name, priority, seceded, path, bounds, q_size, threads)

    return runner


class TrackPartTask:
    """One part of a run's tracking as a Dask task (:func:`odin_id.stages.track.track_video_part`), with
    the interface of :class:`odin_id.parallel.ForkedPart` that :func:`odin_id.video.parts.track_segments`
    uses (``send``, ``result``, ``count``, ``stop``).

    The task is submitted from the running track task (``send``: when the background is ready),
    preferably to another worker than the track task's own. Waiting for it (``result``) while it is not
    executing, the track task secedes from its worker's thread pool, once: its slot may then run this
    part, or another task, so that no two track tasks can wait for parts no worker is free to run. It keeps its slot while the part is executing on another worker: the slot is then not
    given to another task that the track's next stage would have to wait for."""

    count = 0  # no progress is read from a task

    def __init__(self, run_name, priority, seceded, path, bounds, q_size, threads):
        self._what = (run_name, tuple(bounds))
        self._args = (path, tuple(bounds), q_size, threads)
        self._priority = priority
        self._seceded = seceded
        self._future = None

    def send(self, bounds, fps, settings, bg, radius_at, clock_logs=None, track_kw=None):
        from dask.distributed import get_client, get_worker

        from odin_id.stages.track import track_video_part

        client = get_client()
        # another worker's if there is one (this one is busy with the first part until it waits)
        here = get_worker().address
        others = [w for w in client.scheduler_info().get("workers", {}) if w != here]
        where = {"workers": others, "allow_other_workers": True} if others else {}
        self._future = client.submit(
            track_video_part,
            *self._args,
            fps,
            settings,
            bg,
            radius_at,
            clock_logs,
            track_kw,
            key=f"odin-trackpart-{uuid.uuid4().hex}",
            pure=False,
            priority=self._priority,
            **where,
        )

    def result(self):
        if self._future is None:
            raise RuntimeError(f"tracking part {self._what} was never sent")
        while True:
            if not self._seceded and not self._future.done() and not _executing(self._future):
                from dask.distributed import secede

                secede()
                self._seceded.append(True)
            try:
                return self._future.result(timeout=None if self._seceded else 0.5)
            except TimeoutError:  # still executing elsewhere, or its worker died and it waits again
                continue

    def stop(self):
        if self._future is not None and not self._future.done():
            self._future.cancel()


def fuse_task(run, force, track):
    """Fuse one run (``odin fuse RUN``)."""

    def body():
        inputs, options = _fuse_record(run.path)
        if _current(force, "fuse", run.path, inputs, options):
            return False
        from odin_id.stages.fuse import fuse_run

        fuse_run(run.path)
        return True

    return _task("fuse", run.name, [track], body)


def _fit(force, run_dirs, holdout, out_dir, record_dir):
    from odin_id.params import load_params
    from odin_id.stages.fit import fit_runs, write_fit_outputs

    params = load_params()
    inputs, options = _fit_record(run_dirs, holdout, params)
    if _current(force, "fit", record_dir, inputs, options, folder=out_dir):
        return False
    res, report = fit_runs(run_dirs, params, holdout=holdout)
    write_fit_outputs(res, report, out_dir)
    return True


def run_fit_task(run, force, fuse, *after):
    """The fit of one excitation run alone (``odin fit RUN`` -> RUN/derived/fit); `after`: tasks it only
    waits for (their results are not read)."""

    def body():
        return _fit(force, [run.path], None, run.path / "derived" / "fit", run.path)

    return _task("fit", run.name, [fuse], body)


def joint_fit_task(day_dir, excitation, plans, force, *fuses):
    """The joint fit of the excitation runs whose fuse succeeded, holding out the first fused plan run
    (``odin fit EXC... --holdout PLAN --out DAY/derived/fit``)."""
    n = len(excitation)
    ok_exc = [r for r, f in zip(excitation, fuses[:n]) if f.ok]
    ok_plan = [r for r, f in zip(plans, fuses[n:]) if f.ok]

    def body():
        if not ok_exc:
            raise ValueError("no excitation run of the day was fused: nothing to fit")
        out = Path(day_dir) / "derived" / "fit"
        holdout = ok_plan[0].path if ok_plan else None
        return _fit(force, [r.path for r in ok_exc], holdout, out, day_dir)

    return _task("fit", "(joint)", [], body)


def replan_task(run, day_dir, force, starts, seed, fuse, joint):
    """Replan one plan run with the joint fit (``odin replan RUN --params DAY/derived/fit/params.toml``)."""

    def body():
        params_path = Path(day_dir) / "derived" / "fit" / "params.toml"
        inputs, options = _replan_record(run.path, params_path, starts, seed)
        if _current(force, "replan", run.path, inputs, options):
            return False
        from odin_id.stages.replan import replan_run

        res = replan_run(run.path, params_path=params_path, starts=starts, seed=seed, workers=1)
        if not res.success:
            raise ValueError(res.message)
        return True

    return _task("replan", run.name, [fuse, joint], body)


def compare_task(run, day_dir, force, fuse, joint):
    """Compare one plan run with its prediction by the joint fit (``odin compare RUN --params ...``)."""

    def body():
        params_path = Path(day_dir) / "derived" / "fit" / "params.toml"
        inputs, options = _compare_record(run.path, params_path)
        if _current(force, "compare", run.path, inputs, options):
            return False
        from odin_id.stages.compare import compare_run_folder

        compare_run_folder(run.path, params_path=params_path)
        return True

    return _task("compare", run.name, [fuse, joint], body)


def report_task(run, fit_dir, force, *upstream):
    """The run report (``odin report RUN --fit FIT_DIR``), written as a stage with its manifest."""

    def body():
        from odin_id.stage_outputs import stage_outputs

        inputs = _report_inputs(run.path, fit_dir)
        options = {"fit_dir": os.path.relpath(Path(fit_dir).resolve(), run.path)}
        if _current(force, "report", run.path, inputs, options):
            return False
        from odin_id.stages.report import build_run_report

        page = build_run_report(run.path, fit_dir=fit_dir)
        with stage_outputs(run.path / "derived", "report", inputs, (), options) as out:
            page.write(out.path("report.html"))
        return True

    return _task("report", run.name, list(upstream), body)


def _day_report_module():
    try:
        return importlib.import_module("odin_id.stages.day_report")
    except ModuleNotFoundError as exc:
        if exc.name != "odin_id.stages.day_report":
            raise
        return None


# -- the graph -------------------------------------------------------------------------------------------


def _client(scheduler, workers):
    """(Client, cluster or None): the scheduler at `scheduler`, else a new LocalCluster of `workers`
    processes with one thread each."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ValueError(
                f"--scheduler {scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S:g} s "
                f"({_one_line(exc)}); start one (`dask scheduler`) or leave --scheduler out"
            ) from None
    n = int(workers) if workers else (os.cpu_count() or 1)
    try:
        import bokeh  # noqa: F401  (the dashboard needs it)

        dash = ":0"
    except ImportError:
        dash = None
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=dash, silence_logs=50
        )
    return Client(cluster), cluster


def _set_task_durations(durations):
    """On the scheduler: `durations` (:data:`TASK_DURATIONS`) among its default task durations."""
    import dask

    known = dask.config.get("distributed.scheduler.default-task-durations", {})
    dask.config.set({"distributed.scheduler.default-task-durations": {**durations, **known}})


def _dashboard(client):
    try:
        link = client.dashboard_link
    except Exception:
        return None
    info = client.scheduler_info().get("services", {})
    return link if "dashboard" in info else None


def run_day(
    day_dir,
    scheduler=None,
    workers=None,
    force=(),
    only=None,
    monte_carlo=None,
    replan_starts=8,
    seed=0,
    progress=True,
    client=None,
):
    """Run every stage of a day's runs on Dask (see the module docstring); returns a :class:`DayResult`.

    Parameters
    ----------
    day_dir : str or Path
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:8786``); default a LocalCluster. Its workers
        must see the day folder at the same path.
    workers : int, optional
        Worker processes of the LocalCluster (default ``os.cpu_count()``).
    force : iterable of str
        Stages (:data:`DAY_STAGES`) to run even when their outputs are current.
    only : iterable of str, optional
        Run names: only these runs' chains (the joint fit and day report still use every run).
    monte_carlo : int, optional
        Parameter draws of the replanned schedules' Monte Carlo (when the replan stage offers it).
    replan_starts, seed : int
        The planner's multi-starts and seed (``odin replan --starts --seed``).
    progress : bool
        One progress bar per stage on stderr.
    client : dask.distributed.Client, optional
        Use this client (tests); `scheduler` and `workers` are then ignored.

    Raises
    ------
    ValueError
        No runs, duplicate run names, an unknown stage or run name, an unreachable scheduler.
    """
    force = set(force or ())
    unknown = force - set(DAY_STAGES)
    if unknown:
        raise ValueError(
            f"--force {sorted(unknown)[0]}: not a stage of a day; one of {', '.join(DAY_STAGES)}"
        )
    if workers is not None and int(workers) < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    if monte_carlo is not None and int(monte_carlo) < 1:
        raise ValueError(f"--monte-carlo must be at least 1 draw, got {monte_carlo}")
    day = Path(day_dir).resolve()
    runs, broken = discover_runs(day)
    names = {r.name for r in runs}
    if only:
        missing = [n for n in only if n not in names]
        if missing:
            raise ValueError(
                f"--only {missing[0]}: no run of that name in {day} ({', '.join(sorted(names))})"
            )
    selected = set(only) if only else names
    own = client is None
    cluster = None
    if own:
        client, cluster = _client(scheduler, workers)
    try:
        result = DayResult(runs)
        result.dashboard = _dashboard(client)
        if progress and result.dashboard:
            print(f"odin day: Dask dashboard at {result.dashboard}", file=sys.stderr)
        client.run_on_scheduler(_set_task_durations, TASK_DURATIONS)
        futures = _submit(client, day, runs, broken, selected, force, replan_starts, seed)
        result.tasks = _gather(futures, progress)
        if monte_carlo:
            result.tasks += _monte_carlo(client, runs, selected, result.tasks, int(monte_carlo), seed)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    result.failures = dict(broken)
    for t in result.tasks:
        if t.status == "failed" and t.run not in result.failures:
            result.failures[t.run] = f"{t.stage}: {t.error}"
    result.day_report = _write_day_report(day, runs, result, force)
    return result


def _monte_carlo(client, runs, selected, tasks, n, seed):
    """The Monte Carlo of each replanned plan run (:func:`odin_id.stages.replan.montecarlo_run`, its draws
    as tasks on `client`), after the graph: it is submitted from the client, not from a worker."""
    from odin_id.stages.replan import montecarlo_run

    replanned = {t.run for t in tasks if t.stage == "replan" and t.ok}
    out = []
    for r in runs:
        if r.kind != "plan" or r.name not in selected or r.name not in replanned:
            continue
        t0 = time.perf_counter()
        try:
            montecarlo_run(r.path, n, seed=seed, client=client)
            out.append(TaskResult("montecarlo", r.name, "ran", seconds=time.perf_counter() - t0))
        except (ValueError, RuntimeError, OSError) as exc:
            out.append(TaskResult("montecarlo", r.name, "failed", " ".join(str(exc).split())))
    return out


def _submit(client, day, runs, broken, selected, force, starts, seed):
    """Submit the day's tasks; returns [(stage, run name, future or TaskResult)] in graph order."""
    tasks = []

    def submit(fn, stage, name, *args, priority=0):
        f = client.submit(fn, *args, key=f"odin-{stage}-{uuid.uuid4().hex}", pure=False, priority=priority)
        tasks.append((stage, name, f))
        return f

    fuses, plan_tracks = {}, []
    chosen = [r for r in runs if r.name in selected]
    exc = [r for r in runs if r.kind == "excitation"]
    plans = [r for r in runs if r.kind == "plan"]
    # the chains the joint fit reads lead to the day's longest path: they go first, and the other runs'
    # tracks wait for them (order only), so that no worker is busy with one when the next task of that
    # path becomes ready (a running task is not pre-empted, whatever the priorities)
    critical = [r for r in chosen if r in exc or r in plans[:1]]
    gate = []
    for r in critical + [r for r in chosen if r not in critical]:
        if r.name in broken:
            fuses[r.name] = TaskResult("track", r.name, "failed", broken[r.name])
            tasks.append(("track", r.name, fuses[r.name]))
            continue
        first = 1 if r in critical else 0
        tr = submit(track_task, "track", r.name, r, force, first, *([] if first else gate), priority=first)
        if r.kind == "plan":
            plan_tracks.append(tr)
        fuses[r.name] = submit(fuse_task, "fuse", r.name, r, force, tr, priority=first)
        if first:
            gate.append(fuses[r.name])
    joint = None
    # with --only, the joint fit is redone only when every run it reads is selected
    if exc and all(r.name in fuses for r in exc + plans[:1]):
        used = exc + plans[:1]
        joint = submit(
            joint_fit_task,
            "fit",
            "(joint)",
            day,
            exc,
            plans[:1],
            force,
            *[fuses[r.name] for r in used],
            priority=2,
        )
    joint_dir = day / "derived" / "fit"
    for r in chosen:
        if r.name in broken:
            continue
        fu = fuses[r.name]
        if r.kind == "excitation":
            # after the plan runs' tracks (order only): the joint fit, on the day's longest path, then
            # finds the worker its last input freed, not one a run's own fit took first
            own_fit = submit(run_fit_task, "fit", r.name, r, force, fu, *plan_tracks)
            submit(report_task, "report", r.name, r, r.path / "derived" / "fit", force, fu, own_fit)
        else:
            rp = submit(replan_task, "replan", r.name, r, day, force, starts, seed, fu, joint)
            cp = submit(compare_task, "compare", r.name, r, day, force, fu, joint)
            submit(report_task, "report", r.name, r, joint_dir, force, fu, rp, cp)
    return tasks


def _gather(tasks, progress):
    """Wait for every task; one tqdm bar per stage on stderr. A task lost for good (its workers died too
    often) becomes a failed TaskResult."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    live = {
        f.key: (i, stage, name) for i, (stage, name, f) in enumerate(tasks) if not isinstance(f, TaskResult)
    }
    results = [f if isinstance(f, TaskResult) else None for _, _, f in tasks]
    stages = [s for s in DAY_STAGES if any(st == s for _, st, _ in live.values())]
    bars = {
        s: tqdm(
            total=sum(st == s for _, st, _ in live.values()),
            desc=f"{s:8s}",
            unit="task",
            file=sys.stderr,
            disable=not progress,
            position=i,
            leave=True,
        )
        for i, s in enumerate(stages)
    }
    try:
        for f in as_completed([f for _, _, f in tasks if not isinstance(f, TaskResult)]):
            i, stage, name = live[f.key]
            try:
                res = f.result()
            except Exception as exc:
                res = TaskResult(stage, name, "failed", _one_line(exc))
            results[i] = res
            bars[stage].update(1)
    finally:
        for b in bars.values():
            b.close()
    return results


def _write_day_report(day, runs, result, force):
    """The day report (DAY/derived/day.html, day.csv) when any task ran or failed, or it is missing or
    forced; None when the day-report module is not there."""
    mod = _day_report_module()
    if mod is None:
        return None
    html = day / "derived" / "day.html"
    if html.is_file() and not result.ran and not result.failures and "day-report" not in force:
        return (html, day / "derived" / "day.csv")
    t0 = time.perf_counter()
    try:
        paths = mod.write_day_report(
            day,
            [{"name": r.name, "path": r.path, "kind": r.kind} for r in runs],
            day / "derived" / "fit",
            dict(result.failures),
        )
    except Exception as exc:
        result.tasks.append(TaskResult("day-report", "(day)", "failed", _one_line(exc)))
        result.failures["(day report)"] = _one_line(exc)
        return None
    result.tasks.append(TaskResult("day-report", "(day)", "ran", None, time.perf_counter() - t0))
    return paths
