"""odin_id/stage_outputs.py and the output side of odin_id/fileio.py: a stage's files committed as one set
with a manifest, .previous, the lock, stale sets refused, the user's umask, a full disk, a UTF-8 BOM.

The references are independent of the module: file hashes by hashlib, file modes by os.stat against the
umask set by the test, a lock held by a real second process, and the files' bytes as written by the test.
"""

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import odin_id
from odin_id import stage_outputs as so
from odin_id.fileio import DiskFullError, atomic_path, read_toml, save_figure, write_json
from odin_id.runs import write_csv


def _run(tmp_path):
    """A run folder with raw logs (the stages' inputs) and an empty derived/."""
    run = tmp_path / "run"
    (run / "derived").mkdir(parents=True)
    (run / "imu.csv").write_text("t_s,roll_rad\n0,0\n")
    (run / "experiment.toml").write_text('[run]\nname = "r"\n')
    return run


def _commit_track(run, text):
    with so.stage_outputs(run / "derived", "track", [run / "imu.csv"], [run / "experiment.toml"]) as out:
        out.path("track.csv").write_text(text)
        write_json(out.path("track.json"), {"n": len(text)})


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _hidden(folder):
    """Hidden leftovers (temporary files, staging folders), .previous aside."""
    return sorted(str(p) for p in Path(folder).rglob(".*") if ".previous" not in p.parts)


def test_set_is_committed_with_a_manifest_of_its_files_and_inputs(tmp_path):
    run = _run(tmp_path)
    _commit_track(run, "t_s\n1\n")
    der = run / "derived"
    m = json.loads((der / "track.manifest.json").read_text())
    assert m["format"] == so.MANIFEST_FORMAT and m["stage"] == "track" and m["version"] == odin_id.__version__
    assert {r["path"]: r["sha256"] for r in m["outputs"]} == {
        "track.csv": _sha(der / "track.csv"),
        "track.json": _sha(der / "track.json"),
    }
    inputs = {r["path"]: r for r in m["inputs"]}
    assert inputs["../imu.csv"]["sha256"] == _sha(run / "imu.csv") and inputs["../imu.csv"]["role"] == "data"
    assert inputs["../experiment.toml"]["role"] == "config"
    assert inputs["../imu.csv"]["size"] == (run / "imu.csv").stat().st_size
    assert so.require_stage(run, "track") == m
    assert not _hidden(der) and not (der / "track.lock").exists()


def test_an_error_inside_the_block_leaves_the_old_set_as_it_was(tmp_path):
    run = _run(tmp_path)
    _commit_track(run, "old\n")
    der = run / "derived"
    before = {p.name: p.read_bytes() for p in der.iterdir() if p.is_file()}
    with pytest.raises(RuntimeError, match="boom"):
        with so.stage_outputs(der, "track", [run / "imu.csv"]) as out:
            out.path("track.csv").write_text("new\n")
            raise RuntimeError("boom")
    assert {p.name: p.read_bytes() for p in der.iterdir() if p.is_file()} == before
    assert not _hidden(der) and not (der / ".previous").exists()


def test_rerun_keeps_the_previous_set_once_and_copying_it_back_restores_it(tmp_path):
    """.previous holds the set just replaced (with its manifest); copied back (plain copies, new mtimes),
    the reader accepts it by its sha256 and returns the old manifest."""
    run = _run(tmp_path)
    der = run / "derived"
    _commit_track(run, "first\n")
    first = json.loads((der / "track.manifest.json").read_text())
    _commit_track(run, "second\n")
    _commit_track(run, "third\n")
    prev = der / ".previous" / "track"
    assert sorted(p.name for p in prev.iterdir()) == ["track.csv", "track.json", "track.manifest.json"]
    assert (prev / "track.csv").read_text() == "second\n"  # one generation only
    for p in prev.iterdir():
        shutil.copy(p, der / p.name)
    m = so.require_stage(run, "track")
    assert (der / "track.csv").read_text() == "second\n" and m["outputs"] != first["outputs"]


def test_files_of_an_earlier_run_outside_the_new_set_are_moved_away(tmp_path):
    """A refit without a hold-out writes no holdout.png: the earlier fit's is not left beside the new set."""
    run = _run(tmp_path)
    fit = run / "derived" / "fit"
    with so.stage_outputs(fit, "fit", replaces=("holdout.png",)) as out:
        out.path("params.toml").write_text("a = 1\n")
        out.path("holdout.png").write_bytes(b"png")
    with so.stage_outputs(fit, "fit", replaces=("holdout.png",)) as out:
        out.path("params.toml").write_text("a = 2\n")
    assert not (fit / "holdout.png").exists() and (fit / ".previous" / "fit" / "holdout.png").exists()
    assert [r["path"] for r in so.require_stage(run, "fit")["outputs"]] == ["params.toml"]


def test_reader_refuses_a_set_without_manifest_or_changed_since(tmp_path):
    run = _run(tmp_path)
    der = run / "derived"
    with pytest.raises(ValueError, match=r"track.csv not found: run `odin track .*` first"):
        so.require_stage(run, "track")
    (der / "track.csv").write_text("t_s\n1\n")  # e.g. left by an interrupted or older odin track
    with pytest.raises(ValueError, match=r"track.csv has no manifest .*run `odin track .*` first"):
        so.require_stage(run, "track")
    _commit_track(run, "t_s\n1\n")
    (der / "track.csv").write_text("t_s\n2\n")  # same size, other content, later mtime
    with pytest.raises(
        ValueError, match=r"track.csv has changed \(its content differs\).*`odin track .*` again"
    ):
        so.require_stage(run, "track")
    (der / "track.manifest.json").write_text("{")
    with pytest.raises(ValueError, match="not a valid manifest"):
        so.require_stage(run, "track")


def test_derived_being_a_file_is_named(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "derived").write_text("")
    with pytest.raises(ValueError, match=r"derived is a file, not a folder"):
        so.require_stage(run, "track")


def test_downstream_refuses_when_its_upstream_was_rerun(tmp_path):
    """fuse recorded track.csv; a re-run of track replaces it: fuse's set is stale (re-run fuse), while an
    edit of a config input (experiment.toml) only makes stage_is_current false."""
    run = _run(tmp_path)
    der = run / "derived"
    _commit_track(run, "t_s\n1\n")
    so.require_stage(run, "track")
    with so.stage_outputs(der, "fuse", [der / "track.csv"], [run / "experiment.toml"]) as out:
        out.path("state.csv").write_text("t_s\n1\n")
    so.require_stage(run, "fuse")
    (run / "experiment.toml").write_text('[run]\nname = "other"\n')
    so.require_stage(run, "fuse")
    assert not so.stage_is_current(run, "fuse", [der / "track.csv", run / "experiment.toml"])
    _commit_track(run, "t_s\n1\n2\n")
    so.require_stage(run, "track")
    with pytest.raises(
        ValueError, match=r"derived/track.csv has changed .* since `odin fuse .*` ran: run `odin fuse"
    ):
        so.require_stage(run, "fuse")


def test_stage_is_current_hashes_only_files_whose_mtime_changed(tmp_path, monkeypatch):
    run = _run(tmp_path)
    der = run / "derived"
    inputs = [run / "imu.csv", run / "experiment.toml"]
    with so.stage_outputs(der, "fuse", inputs[:1], inputs[1:], {"rate_hz": 50.0}) as out:
        out.path("state.csv").write_text("x\n")
    calls = []
    real = so._sha256
    monkeypatch.setattr(so, "_sha256", lambda p: calls.append(Path(p).name) or real(p))
    assert so.stage_is_current(run, "fuse", inputs, {"rate_hz": 50.0}) and calls == []
    st = (run / "imu.csv").stat()
    os.utime(run / "imu.csv", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched, same content
    assert so.stage_is_current(run, "fuse", inputs, {"rate_hz": 50.0}) and calls == ["imu.csv"]
    assert not so.stage_is_current(run, "fuse", inputs, {"rate_hz": 25.0})
    assert not so.stage_is_current(run, "fuse", inputs[:1], {"rate_hz": 50.0})
    (run / "imu.csv").write_text("t_s,roll_rad\n0,1\n")
    assert not so.stage_is_current(run, "fuse", inputs, {"rate_hz": 50.0})
    monkeypatch.setattr(odin_id, "__version__", "0.0.0-other")
    (run / "imu.csv").write_text("t_s,roll_rad\n0,0\n")
    assert not so.stage_is_current(run, "fuse", inputs, {"rate_hz": 50.0})


def test_a_new_manifest_reuses_recorded_hashes(tmp_path, monkeypatch):
    """fuse's track.csv input takes its sha256 from track's manifest: the file is not read again."""
    run = _run(tmp_path)
    der = run / "derived"
    _commit_track(run, "t_s\n1\n")
    hashed = []
    real = so._sha256
    monkeypatch.setattr(so, "_sha256", lambda p: hashed.append(Path(p).name) or real(p))
    with so.stage_outputs(der, "fuse", [der / "track.csv"]) as out:
        out.path("state.csv").write_text("x\n")
    assert "track.csv" not in hashed and "state.csv" in hashed


_HOLDER = textwrap.dedent(
    """
    import sys, time
    from odin_id.stage_outputs import StageLock
    StageLock(sys.argv[1], "fuse").acquire()
    print("locked", flush=True)
    time.sleep(60)
    """
)


def test_second_run_is_refused_and_a_dead_holders_lock_is_taken_over(tmp_path):
    """A real second process holds the lock: refused with its host and PID; killed (SIGKILL, so it cannot
    release the lock), its lock is stale and is taken over."""
    der = tmp_path / "derived"
    der.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(der)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(ValueError, match=rf"`odin fuse` is already running .*PID {holder.pid}\b"):
            with so.stage_outputs(der, "fuse"):
                pass
    finally:
        holder.kill()
        holder.wait()
    assert json.loads((der / "fuse.lock").read_text())["pid"] == holder.pid  # left behind by the kill
    with so.stage_outputs(der, "fuse") as out:
        assert json.loads((der / "fuse.lock").read_text())["pid"] == os.getpid()
        out.path("state.csv").write_text("x\n")
    assert not (der / "fuse.lock").exists() and not (der / "fuse.lock.break").exists()


def test_a_lock_from_another_host_is_not_taken_over(tmp_path):
    (tmp_path / "fuse.lock").write_text(json.dumps({"host": "elsewhere.invalid", "pid": 1, "since": "x"}))
    with pytest.raises(ValueError, match="host elsewhere.invalid.*delete .*fuse.lock"):
        so.StageLock(tmp_path, "fuse").acquire()


def test_a_reused_pid_is_stale(tmp_path):
    """The lock's PID is alive but started later than the process that took the lock (its start time
    differs): the lock is stale."""
    me = so._start_time(os.getpid())
    if me is None:
        pytest.skip("no /proc: process start times are not available")
    doc = {"host": so.socket.gethostname(), "pid": os.getpid(), "start_ticks": me - 1, "since": "x"}
    (tmp_path / "fit.lock").write_text(json.dumps(doc))
    with so.StageLock(tmp_path, "fit"):
        assert json.loads((tmp_path / "fit.lock").read_text())["start_ticks"] == me


def test_outputs_get_the_users_umask(tmp_path):
    """Every writer kind (CSV by pandas and by the fast writer, JSON, a matplotlib PNG, an OpenCV video,
    a stage set with its manifest, .previous and lock) makes files 0666 & ~umask and folders
    0777 & ~umask; here umask 027."""
    import cv2
    import pandas as pd
    from matplotlib.figure import Figure

    from odin_id.video.frames import video_writer

    old = os.umask(0o027)
    try:
        run = _run(tmp_path)
        der = run / "derived" / "x"
        for k in range(2):
            with so.stage_outputs(der, "track") as out:
                write_csv(pd.DataFrame({"a": [1.0, 2.0]}), out.path("a.csv"))
                write_csv({"a": np.arange(3.0)}, out.path("b.csv"))
                write_json(out.path("c.json"), {"k": k})
                fig = Figure()
                fig.subplots().plot([0, 1])
                save_figure(fig, out.path("d.png"))
                assert os.stat(der / "track.lock").st_mode & 0o777 == 0o640
        with atomic_path(der / "e.mp4", suffix=".mp4") as tmp:
            vw = video_writer(tmp, 10.0, (64, 48))
            for _ in range(3):
                vw.write(np.zeros((48, 64, 3), np.uint8))
            vw.release()
        assert cv2.VideoCapture(str(der / "e.mp4")).isOpened()
    finally:
        os.umask(old)
    files = [p for p in der.rglob("*") if p.is_file()]
    assert len(files) == 11  # 4 files + manifest, the same in .previous, the video
    assert {p.name: oct(p.stat().st_mode & 0o777) for p in files} == {p.name: oct(0o640) for p in files}
    dirs = [der, der / ".previous", der / ".previous" / "track"]
    assert [oct(d.stat().st_mode & 0o777) for d in dirs] == [oct(0o750)] * 3


def test_a_full_disk_names_the_file_and_keeps_the_old_set(tmp_path, monkeypatch):
    run = _run(tmp_path)
    der = run / "derived"
    _commit_track(run, "old\n")
    before = (der / "track.manifest.json").read_bytes()

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(DiskFullError) as err:
        with so.stage_outputs(der, "track") as out:
            write_json(out.path("track.json"), {"a": 1})
    msg = str(err.value)
    assert (
        msg
        == f"cannot write {der / 'track.json'}: the disk is full (free some space and run the command again)"
    )
    monkeypatch.undo()
    assert (der / "track.manifest.json").read_bytes() == before and (der / "track.csv").read_text() == "old\n"
    assert not _hidden(der)


def test_a_full_disk_is_one_line_from_the_cli(tmp_path, monkeypatch, capsys):
    """`odin fuse` on a run whose disk fills while state.csv is written: exit 2, one line naming it."""
    import _idsim

    from odin_id.cli.main import main

    d = _idsim.write_run(_idsim.make_run(20.0, 1), tmp_path / "r")

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    import pandas as pd

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    assert main(["fuse", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"odin fuse: error: cannot write {d / 'derived' / 'state.csv'}: the disk is full (free some space and "
        "run the command again)"
    ]
    assert not (d / "derived" / "state.csv").exists() and not _hidden(d / "derived")


def test_read_toml_accepts_a_utf8_bom(tmp_path):
    text = '[run]\nname = "bom"\n[video]\nstart_s = 1.5\n'
    (tmp_path / "a.toml").write_bytes(b"\xef\xbb\xbf" + text.encode())
    (tmp_path / "b.toml").write_text(text)
    assert read_toml(tmp_path / "a.toml", "a") == read_toml(tmp_path / "b.toml", "b")
    (tmp_path / "c.toml").write_bytes(b'name = "\xff"\n')
    with pytest.raises(ValueError, match="c is not UTF-8 text"):
        read_toml(tmp_path / "c.toml", "c")


def test_experiment_toml_with_a_bom_is_read(tmp_path):
    import _idsim

    from odin_id.runs import read_experiment

    d = _idsim.write_run(_idsim.make_run(5.0, 2), tmp_path / "r", with_track=False)
    plain = read_experiment(d)
    (d / "experiment.toml").write_bytes(b"\xef\xbb\xbf" + (d / "experiment.toml").read_bytes())
    assert read_experiment(d) == plain


def test_lock_break_is_serialised(tmp_path):
    """A stale lock seen by a process after another took it over is not removed: the second taker finds
    the new, live lock and refuses."""
    a, b = so.StageLock(tmp_path, "fuse"), so.StageLock(tmp_path, "fuse")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = {"host": so.socket.gethostname(), "pid": dead.pid, "start_ticks": None, "since": "x"}
    (tmp_path / "fuse.lock").write_text(json.dumps(stale))
    seen_by_b = b._holder()
    a.acquire()
    b._break(seen_by_b)  # b judged the old lock stale before a replaced it
    assert json.loads((tmp_path / "fuse.lock").read_text())["pid"] == os.getpid()
    assert (tmp_path / "fuse.lock").read_text() == a._mine
    a.release()
