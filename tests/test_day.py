"""`odin day`: a small synthetic day (one excitation run, two plan runs, 640x360) through the Dask graph.

The references are independent of the code under test: the stage manifests written by the single-run
library functions (their bytes and mtimes must not change on a no-op day), the outputs of the same day
computed on another Dask cluster (they must be equal byte for byte, wall times aside), and the run folders'
own files (a broken log must fail only its run's chain).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import odin_id
from odin_id.cli.main import main

distributed = pytest.importorskip("distributed")

PLAN = Path(odin_id.__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"
EXCITATION_S = 40.0
"""Long enough for the thruster maps to be fitted (20 or 30 s excitations of seed 1 leave a map flat)."""

try:
    import odin_id.stages.day_report  # noqa: F401

    HAS_DAY_REPORT = True
except ImportError:
    HAS_DAY_REPORT = False
needs_day_report = pytest.mark.skipif(not HAS_DAY_REPORT, reason="odin_id.stages.day_report not merged yet")

POOL = "[pool]\nlength_m = 25.0\nwidth_m = 16.0\ndepth_m = 5.0\n"

TIME_KEYS = {
    "written",
    "date",
    "setup_s",
    "tracking_s",
    "setup_marks_s",
    "seconds",
    "wall_s",
    "solver_wall_s",
    "tracking_fps",
    "overall_fps",
    "since",
}


def _make_day(root):
    from odin_id.stages.synth import SynthConfig, generate_run

    base = dict(size=(640, 360), known_clock=True, progress=False)
    generate_run(root / "exc1", SynthConfig(excite=True, seconds=EXCITATION_S, seed=1, **base))
    for i in (1, 2):
        generate_run(root / f"plan{i}", SynthConfig(plan_path=str(PLAN), seconds=10.0, seed=1 + i, **base))
    return root


@pytest.fixture(scope="module")
def raw_day(tmp_path_factory):
    """The day's run folders, before any stage ran."""
    return _make_day(tmp_path_factory.mktemp("rawday") / "day")


@pytest.fixture(scope="module")
def done_day(raw_day, tmp_path_factory):
    """A copy of the day after `odin day --workers 2` (default LocalCluster), with its exit status."""
    day = tmp_path_factory.mktemp("doneday") / "day"
    shutil.copytree(raw_day, day)
    rc = main(["day", str(day), "--workers", "2", "--quiet"])
    return day, rc


def _manifests(day):
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(day.rglob("*.manifest.json"))}


def _strip(doc):
    """A JSON document without its wall-time fields and absolute paths' folder prefix."""
    if isinstance(doc, dict):
        return {k: _strip(v) for k, v in doc.items() if k not in TIME_KEYS and not k.endswith("_wall_s")}
    if isinstance(doc, list):
        return [_strip(v) for v in doc]
    return doc


def _outputs(day):
    """Every output of the day that must not depend on where it ran: CSVs as bytes, JSON without times."""
    out = {}
    for p in sorted(day.rglob("derived/**/*")):
        if not p.is_file() or "/.previous/" in str(p) or p.suffix not in (".csv", ".json", ".toml"):
            continue
        rel = str(p.relative_to(day))
        text = p.read_text().replace(str(day.resolve()), "DAY").replace(str(day), "DAY")
        if p.suffix == ".json":
            doc = _strip(json.loads(text))
            if p.name.endswith(".manifest.json"):
                doc = {k: v for k, v in doc.items() if k in ("stage", "options")}
                doc["options"] = json.loads(json.dumps(doc.get("options")).replace(str(day.resolve()), "DAY"))
            out[rel] = doc
        else:  # params.toml's [fit] date is a wall time too
            out[rel] = "\n".join(ln for ln in text.splitlines() if not ln.startswith("date = "))
    return out


@pytest.mark.slow
def test_day_default_cluster_completes(done_day):
    """Every stage of every run is written, each with its manifest (the stage outputs' own record)."""
    day, rc = done_day
    assert rc == 0
    for run in ("exc1", "plan1", "plan2"):
        der = day / run / "derived"
        for m in ("track", "fuse", "report"):
            assert (der / f"{m}.manifest.json").is_file(), (run, m)
        assert (der / "report.html").is_file()
    assert (day / "exc1/derived/fit/fit.manifest.json").is_file()
    joint = json.loads((day / "derived/fit/report.json").read_text())
    assert joint["holdout"]["run"] == str((day / "plan1").resolve())
    for run in ("plan1", "plan2"):
        assert (day / run / "derived/replan/replan.manifest.json").is_file()
        assert (day / run / "derived/compare/compare.manifest.json").is_file()
        cmp = json.loads((day / run / "derived/compare/metrics.json").read_text())
        assert cmp["params"]["path"] == str((day / "derived/fit/params.toml").resolve())


@pytest.mark.slow
@needs_day_report
def test_day_writes_the_day_report(done_day):
    day, _ = done_day
    assert (day / "derived/day.html").is_file() and (day / "derived/day.csv").is_file()


@pytest.mark.slow
def test_second_day_runs_no_stage(done_day, capsys):
    """A no-op day: every task reports "current" and no manifest changes (bytes and mtime)."""
    day, _ = done_day
    before = _manifests(day)
    t0 = time.perf_counter()
    capsys.readouterr()
    assert main(["day", str(day), "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "ran" not in out.replace("day report", ""), out
    assert _manifests(day) == before
    assert time.perf_counter() - t0 < 60


@pytest.mark.slow
def test_edit_one_run_reruns_its_chain_only(done_day, tmp_path):
    """Touching plan2's experiment.toml with new content re-runs plan2's chain only (plan2 is not read by
    the joint fit, which holds out plan1): the other runs' manifests stay byte-identical. (In place: the
    fits and comparisons record absolute paths in their options, so a copied day would redo them.)"""
    from odin_id.stages.day import run_day

    day = done_day[0]
    exp = day / "plan2" / "experiment.toml"
    exp.write_text(exp.read_text() + "\n# edited\n")
    before = _manifests(day / "exc1") | _manifests(day / "plan1")
    res = run_day(day, workers=1, progress=False)
    ran = {(t.stage, t.run) for t in res.ran}
    assert {("track", "plan2"), ("fuse", "plan2"), ("replan", "plan2"), ("compare", "plan2")} <= ran
    assert not [r for r in ran if r[1] in ("exc1", "plan1", "(joint)")], ran
    assert _manifests(day / "exc1") | _manifests(day / "plan1") == before


def _scheduler_address(request):
    """ODIN_DASK_SCHEDULER (the CI's `dask scheduler`), else a LocalCluster of this test's own."""
    addr = os.environ.get("ODIN_DASK_SCHEDULER")
    if addr:
        return addr
    if os.environ.get("CI") == "true":
        pytest.fail("CI=true but ODIN_DASK_SCHEDULER is not set: .ci/run starts the Dask cluster")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50
    )
    request.addfinalizer(cluster.close)
    return cluster.scheduler_address


@pytest.mark.slow
def test_scheduler_outputs_equal_the_local_ones(done_day, raw_day, tmp_path, request):
    """The same day on another cluster (--scheduler): equal outputs, wall times aside."""
    addr = _scheduler_address(request)
    day = tmp_path / "day"
    shutil.copytree(raw_day, day)
    assert main(["day", str(day), "--scheduler", addr, "--quiet"]) == 0
    ref, got = _outputs(done_day[0]), _outputs(day)
    assert sorted(ref) == sorted(got)
    for k in ref:
        assert ref[k] == got[k], k


@pytest.mark.slow
def test_killed_worker_day_completes(done_day):
    """The worker tracking exc1 killed once plan1's track is written (`--force track`): Dask runs exc1's
    track again on the other worker (taking over the dead worker's stage lock), the day completes."""
    from odin_id.stages.day import run_day

    day = done_day[0]
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50
    )
    client = distributed.Client(cluster)
    try:
        pids = list(client.run(os.getpid).values())
        killer = subprocess.Popen(
            [
                sys.executable,
                "-c",
                _KILLER,
                str(day / "plan1/derived/track.manifest.json"),
                str(day / "exc1/derived/track.lock"),
                str(pids[0]),
            ]
        )
        res = run_day(day, force=["track"], progress=False, client=client)
        killer.wait(timeout=60)
        assert killer.returncode == 0, "no worker was killed during the day"
    finally:
        client.close()
        cluster.close()
    assert not res.failures, res.failures
    assert {t.run for t in res.tasks if t.stage == "track" and t.status == "ran"} == {
        "exc1",
        "plan1",
        "plan2",
    }


_KILLER = """
import json, os, signal, sys, time
from pathlib import Path
m, lock, pid = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
t0 = m.stat().st_mtime_ns
end = time.time() + 100
while time.time() < end and m.stat().st_mtime_ns == t0:
    time.sleep(0.05)
if m.stat().st_mtime_ns == t0:
    sys.exit(1)
try:  # the worker holding exc1's track lock, if it is still tracking
    pid = json.loads(lock.read_text())["pid"]
except (OSError, ValueError, KeyError):
    pass
os.kill(pid, signal.SIGKILL)
"""


# -- bad input -------------------------------------------------------------------------------------------


def _one_line_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


def test_no_runs(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc, err = _one_line_error(capsys, ["day", str(tmp_path / "empty"), "--quiet"])
    assert rc == 2 and len(err.splitlines()) == 1 and "no run folder" in err


def test_duplicate_run_names(tmp_path, capsys):
    for sub in ("a/run1", "b/run1"):
        (tmp_path / sub).mkdir(parents=True)
        (tmp_path / sub / "experiment.toml").write_text('[run]\nkind = "plan"\n')
    rc, err = _one_line_error(capsys, ["day", str(tmp_path), "--quiet"])
    assert rc == 2 and len(err.splitlines()) == 1 and "two runs named 'run1'" in err


def test_unknown_run_kind(tmp_path):
    from odin_id.stages.day import discover_runs

    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "experiment.toml").write_text('[run]\nkind = "excite"\n')
    runs, broken = discover_runs(tmp_path)
    assert "run.kind" in broken["r"] and "'excitation'" in broken["r"]


def test_unreachable_scheduler(tmp_path, capsys):
    import socket

    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "experiment.toml").write_text("[run]\n")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    rc, err = _one_line_error(
        capsys, ["day", str(tmp_path), "--scheduler", f"tcp://127.0.0.1:{port}", "--quiet"]
    )
    assert rc == 2 and len(err.splitlines()) == 1 and "no Dask scheduler answered" in err, err
    assert time.perf_counter() - t0 < 30


@pytest.mark.slow
def test_failing_run_stops_only_its_chain(done_day, capsys):
    """plan2's depth log broken: plan2 listed with its one-line error, exit 1, the others current, and
    plan2's earlier outputs still in place."""
    day = done_day[0]
    depth = day / "plan2" / "depth.csv"
    good = depth.read_bytes()
    depth.write_text("not,a\nlog\n")
    kept = (day / "plan2/derived/track.csv").read_bytes()
    try:
        rc = main(["day", str(day), "--workers", "2", "--quiet"])
    finally:
        depth.write_bytes(good)
    out, err = capsys.readouterr()
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.strip().startswith("plan2:")]
    assert len(lines) == 1 and "depth.csv" in lines[0], err
    assert "exc1:" not in err and "plan1:" not in err
    assert (day / "plan2/derived/track.csv").read_bytes() == kept


def test_run_kinds(tmp_path):
    """[run] kind wins; without it a run with plan.json is a plan run, else an excitation run."""
    from odin_id.stages.day import discover_runs

    for name, toml, plan in (
        ("a", '[run]\nkind = "excitation"\n', True),
        ("b", "[run]\n", True),
        ("c", "[run]\n", False),
        ("d", '[run]\nkind = "plan"\n', False),
    ):
        (tmp_path / "x" / name).mkdir(parents=True)
        (tmp_path / "x" / name / "experiment.toml").write_text(toml + POOL)
        if plan:
            shutil.copy(PLAN, tmp_path / "x" / name / "plan.json")
    (tmp_path / "x" / "a" / "derived" / "inner").mkdir(parents=True)  # not a run: inside derived/
    (tmp_path / "x" / "a" / "derived" / "inner" / "experiment.toml").write_text("[run]\n")
    runs, broken = discover_runs(tmp_path)
    assert not broken
    assert {r.name: r.kind for r in runs} == {"a": "excitation", "b": "plan", "c": "excitation", "d": "plan"}


@pytest.mark.slow
def test_day_monte_carlo_of_each_replanned_run(done_day):
    """`odin day --monte-carlo N`: each plan run's replanned schedule is simulated on N parameter sets drawn
    from the joint fit, the draws as tasks on the day's cluster. Where the draws can be made, the same seed
    gives the same ellipse as `odin replan`'s own Monte Carlo without a cluster; where the joint fit is
    too uncertain to draw valid parameter sets (this short synthetic excitation run), the run is listed as
    failed with that reason and the rest of the day is unaffected."""
    import json

    from odin_id.stages.day import run_day
    from odin_id.stages.replan import montecarlo_run

    day, _ = done_day
    res = run_day(day, workers=1, monte_carlo=3, seed=4, progress=False)
    mc = {t.run: t for t in res.tasks if t.stage == "montecarlo"}
    assert sorted(mc) == ["plan1", "plan2"]
    assert all(t.ok for t in res.tasks if t.stage != "montecarlo")
    for name, t in mc.items():
        if t.status == "ran":
            path = day / name / "derived" / "replan" / "montecarlo.json"
            on_cluster = json.loads(path.read_text())
            montecarlo_run(day / name, 3, seed=4)  # no client: a plain loop
            assert on_cluster["arrival"]["xy"] == json.loads(path.read_text())["arrival"]["xy"]
        else:
            assert t.status == "failed" and "standard errors are too large to sample" in t.error
            assert res.failures[name].startswith("montecarlo: ")
