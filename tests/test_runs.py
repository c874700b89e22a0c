"""odin_id/runs.py: experiment.toml round trip and validation, log readers (duplicates, gaps), derived/."""

import os
import stat

import numpy as np
import pandas as pd
import pytest

from odin_id.fileio import atomic_write_text
from odin_id.runs import (
    DEPTH_COLUMNS,
    CameraSetup,
    PoolGeometry,
    derived_dir,
    read_depth,
    read_experiment,
    read_imu,
    read_log_csv,
    read_thrusters,
    read_truth,
    write_csv,
    write_experiment,
)

POOL = PoolGeometry(25.0, 16.0, 5.0, 1.333)
CAM = CameraSetup(
    np.array([12.5, 8.0, 10.0]),
    np.array([[10.0, 20], [1200, 25], [1190, 700], [15, 690]]),
    np.array([[0.0, 0], [25, 0], [25, 16], [0, 16]]),
    np.array([[400.0, 0, 640], [0, 400, 360], [0, 0, 1]]),
    np.array([-0.1, 0.02, 0, 0, 0]),
)


def make_run(tmp_path, **kw):
    run = tmp_path / "run"
    run.mkdir(parents=True)
    (run / "video.mkv").write_bytes(b"x")
    t = np.arange(10) / 33.0
    write_csv(pd.DataFrame({"t_s": t, "depth_m": np.linspace(0, 1, 10)}), run / "depth.csv")
    write_csv(pd.DataFrame({"t_s": t, "roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.1}), run / "imu.csv")
    write_csv(
        pd.DataFrame(
            {"t_s": t, **{c: 0.5 for c in ("h1_V", "h2_V", "h3_V", "h4_V", "v1_V", "v2_V", "v3_V", "v4_V")}}
        ),
        run / "thrusters.csv",
    )
    args = dict(name="r1", pool=POOL, camera=CAM, video_file="video.mkv", fps=30.0)
    args.update(kw)
    write_experiment(run, **args)
    return run


def test_round_trip(tmp_path):
    run = make_run(tmp_path, start_s=0.25, extra={"synth": {"seed": 3}})
    exp = read_experiment(run)
    assert exp.name == "r1" and exp.video_path == run / "video.mkv" and exp.video_fps == 30.0
    assert exp.video_start_s == 0.25
    np.testing.assert_array_equal(exp.camera.points_pixel, CAM.points_pixel)
    np.testing.assert_array_equal(exp.camera.points_pool, CAM.points_pool)
    np.testing.assert_array_equal(exp.camera.matrix, CAM.matrix)
    np.testing.assert_array_equal(exp.camera.distortion, CAM.distortion)
    assert exp.pool == POOL and exp.extra == {"synth": {"seed": 3}}
    assert exp.truth_path is None and exp.plan_path is None
    assert read_experiment(make_run(tmp_path / "b")).video_start_s is None  # unknown clock offset
    assert len(read_depth(exp)) == 10 and len(read_imu(run)) == 10 and len(read_thrusters(run)) == 10


def test_duplicate_lines_dropped_conflicting_refused(tmp_path):
    run = make_run(tmp_path)
    df = pd.read_csv(run / "depth.csv")
    dup = pd.concat([df.iloc[:4], df.iloc[3:4], df.iloc[4:]]).reset_index(drop=True)
    write_csv(dup, run / "depth.csv")
    got = read_depth(run)
    assert len(got) == 10 and got.attrs["dropped_duplicates"] == 1
    pd.testing.assert_frame_equal(got, df, check_exact=True)
    bad = dup.copy()
    bad.loc[4, "depth_m"] = 7.0
    write_csv(bad, run / "depth.csv")
    with pytest.raises(ValueError, match="repeats .* different values"):
        read_depth(run)


def test_logs_as_arrays_are_what_pandas_reads(tmp_path):
    """as_frame=False: the columns pandas.read_csv reads, duplicates dropped the same way."""
    run = make_run(tmp_path)
    df = pd.read_csv(run / "depth.csv")
    dup = pd.concat([df.iloc[:4], df.iloc[3:4], df.iloc[4:]]).reset_index(drop=True)
    write_csv(dup, run / "depth.csv")
    for read in (read_depth, read_imu, read_thrusters):
        frame, cols = read(run), read(run, as_frame=False)
        assert list(cols) == list(frame.columns)
        for c in cols:
            assert cols[c].dtype == np.float64
            np.testing.assert_array_equal(cols[c], frame[c].to_numpy(float))
    assert len(read_depth(run, as_frame=False)["t_s"]) == 10
    # a file with an empty field or text is read by pandas, and checked the same way
    (run / "odd.csv").write_text("t_s,depth_m,note\n0,1.0,a\n1,,b\n2,3.0,c\n")
    odd = read_log_csv(run / "odd.csv", DEPTH_COLUMNS, allow_nan=True, as_frame=False)
    assert np.isnan(odd["depth_m"][1]) and list(odd["note"]) == ["a", "b", "c"]


def test_logs_as_arrays_read_without_pandas(tmp_path):
    import subprocess
    import sys

    run = make_run(tmp_path)
    code = (
        "import sys; from odin_id.runs import read_depth, read_experiment; "
        f"d = read_depth(read_experiment({str(run)!r}), as_frame=False); "
        "print(len(d['t_s']), 'pandas' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["10", "False"]


@pytest.mark.parametrize(
    "text,match",
    [
        (None, "not found"),
        ("t_s,d\n0,1\n", "missing column `depth_m`"),
        ("t_s,depth_m\n0,a\n1,2\n", "column `depth_m` must be numeric"),
        ("t_s,depth_m\n0,1\n1,\n2,3\n", "column `depth_m` has a NaN or empty value at data row 2"),
        ("t_s,depth_m\n0,1\n1,nan\n", "column `depth_m` has a NaN or empty value at data row 2"),
        ("t_s,depth_m\n", "no data rows"),
        ("t_s,depth_m\n0,1\n2,1\n1.5,1\n", r"goes backwards or repeats at data row 3 \(1.5 after 2.0\)"),
        ("", "not a readable CSV"),
    ],
)
def test_bad_logs_same_message_either_way(tmp_path, text, match):
    path = tmp_path / "depth.csv"
    if text is not None:
        path.write_text(text)
    for as_frame in (True, False):
        with pytest.raises(ValueError, match=match):
            read_log_csv(path, DEPTH_COLUMNS, as_frame=as_frame)


def test_write_csv_columns_as_pandas_writes_them(tmp_path):
    cols = {
        "t_s": np.array([0.0, 1 / 3, -0.0, np.inf, np.nan, 1e-300, 123456789.123]),
        "frame": np.arange(7),
        "lost": np.array([0, 1, 0, 1, 0, 0, 1]),
        "ok": np.array([True, False] * 3 + [True]),
        "x_m": np.array([1.5, np.nan, -2.25e10, 3, 4, 5, 6.0]),
    }
    write_csv(cols, tmp_path / "a.csv")
    write_csv(pd.DataFrame(cols), tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    with pytest.raises(TypeError, match="not numeric"):
        write_csv({"name": np.array(["a", "b"])}, tmp_path / "c.csv")
    with pytest.raises(ValueError, match="different lengths: a 3, b 2"):
        write_csv({"a": np.arange(3.0), "b": np.arange(2)}, tmp_path / "c.csv")
    with pytest.raises(ValueError, match="1-D"):
        write_csv({"a": np.zeros((3, 2))}, tmp_path / "c.csv")
    assert not (tmp_path / "c.csv").exists()


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda s: s.replace("[pool]", "[poolx]"), r"missing section \[pool\]"),
        (lambda s: s.replace('file = "video.mkv"', 'file = "nope.mkv"'), "video.file.*does not exist"),
        (lambda s: s.replace("length_m = 25.0", "length_m = -25.0"), "pool.length_m.*> 0"),
        (lambda s: s.replace("fps = 30.0", 'fps = "fast"'), "video.fps.*number"),
        (lambda s: s.replace("position_m = [", "position_m = [1.0, "), "camera.position_m.*shape"),
        (lambda s: s.replace("[run]", "[run\n"), "not valid TOML"),
    ],
)
def test_bad_experiment(tmp_path, edit, match):
    run = make_run(tmp_path)
    p = run / "experiment.toml"
    p.write_text(edit(p.read_text()))
    with pytest.raises(ValueError, match=match):
        read_experiment(run)


def test_too_few_points_and_missing_log(tmp_path):
    cam = CameraSetup(CAM.position_m, CAM.points_pixel[:3], CAM.points_pool[:3])
    run = make_run(tmp_path, camera=cam)
    with pytest.raises(ValueError, match="camera.points.*at least 4"):
        read_experiment(run)
    run2 = make_run(tmp_path / "b")
    (run2 / "imu.csv").unlink()
    with pytest.raises(ValueError, match="logs.imu.*does not exist"):
        read_imu(run2)
    with pytest.raises(ValueError, match="no truth.csv"):
        read_truth(run2)
    with pytest.raises(ValueError, match="not found"):
        read_experiment(tmp_path / "missing")


def test_derived_dir(tmp_path):
    run = make_run(tmp_path)
    d = derived_dir(read_experiment(run))
    assert d == run / "derived" and d.is_dir()
    assert DEPTH_COLUMNS == ("t_s", "depth_m")


def test_column_contracts_agree():
    """The derived column tuples are the contracts' subsets: the channels' track columns are track.csv's,
    the fit's twelve model states are truth.csv's (and fusion's pose and velocity columns)."""
    from odin_id.fusion import POSE_COLUMNS, VELOCITY_COLUMNS
    from odin_id.identification.data import MODEL_STATE_COLUMNS
    from odin_id.measurements import TRACK_REQUIRED_COLUMNS
    from odin_id.runs import TRACK_COLUMNS, TRUTH_COLUMNS

    assert set(TRACK_REQUIRED_COLUMNS) <= set(TRACK_COLUMNS) and TRACK_COLUMNS[0] == "t_s"
    assert MODEL_STATE_COLUMNS == TRUTH_COLUMNS[1:] == POSE_COLUMNS + VELOCITY_COLUMNS


def test_outputs_get_the_users_umask(tmp_path):
    for umask, mode in ((0o022, 0o644), (0o077, 0o600), (0o002, 0o664)):
        old = os.umask(umask)
        try:
            atomic_write_text(tmp_path / f"{umask:o}.txt", "x")
        finally:
            os.umask(old)
        assert stat.S_IMODE((tmp_path / f"{umask:o}.txt").stat().st_mode) == mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["2.txt", "22.txt", "77.txt"]  # no temporary left


def test_fast_reader_agrees_with_pandas(tmp_path, rng):
    """odin_id._fastcsv.read_numeric (odin track's pandas-free path) against pandas.read_csv."""
    from odin_id._fastcsv import read_numeric

    n = 500
    cols = {
        "t_s": np.cumsum(rng.uniform(1e-3, 1.0, n)),
        "small": rng.normal(size=n) * 10.0 ** rng.integers(-300, -3, n),
        "large": rng.normal(size=n) * 10.0 ** rng.integers(3, 300, n),
        "unit": rng.uniform(-1, 1, n),
        "count": rng.integers(-1000, 1000, n).astype(float),
    }
    for fmt in ("%.17g", "%.6e", "%.9g", "%+.3f"):
        path = tmp_path / "t.csv"
        lines = [",".join(cols)] + [",".join(fmt % cols[c][k] for c in cols) for k in range(n)]
        path.write_text("\n".join(lines) + "\n")
        fast, ref = read_numeric(path), pd.read_csv(path)
        assert list(fast) == list(ref.columns)
        for c in fast:
            assert fast[c].dtype == np.float64
            np.testing.assert_allclose(fast[c], ref[c].to_numpy(float), rtol=1e-15, atol=0)
    # what it leaves to pandas
    for text in ("t_s,d\n0,1\n1,\n", "t_s,d\n0,a\n", "t_s,t_s\n0,1\n", "t_s,d\n0,1,2\n", "t_s,d\n"):
        path.write_text(text)
        assert read_numeric(path) is None
    assert read_numeric(tmp_path / "missing.csv") is None


def test_fast_writer_agrees_with_pandas(tmp_path, rng):
    """odin_id._fastcsv.csv_text (write_csv of a dict) read back by pandas, against the columns written."""
    n = 300
    cols = {
        "t_s": np.cumsum(rng.uniform(1e-3, 1.0, n)),
        "x_m": rng.normal(size=n) * 10.0 ** rng.integers(-200, 200, n),
        "frame": np.arange(n),
        "lost": rng.integers(0, 2, n).astype(bool),
    }
    cols["x_m"][::7] = np.nan
    for fmt, rtol in (("%.9g", 5e-9), ("%.12g", 5e-12), ("%.17g", 0)):
        write_csv(cols, tmp_path / "fast.csv", float_format=fmt)
        back = pd.read_csv(tmp_path / "fast.csv")
        assert list(back.columns) == list(cols)
        for c in ("t_s", "x_m"):
            np.testing.assert_allclose(back[c].to_numpy(float), cols[c], rtol=rtol, atol=0)
        np.testing.assert_array_equal(back["frame"], cols["frame"])
        np.testing.assert_array_equal(back["lost"], cols["lost"])
        write_csv(pd.DataFrame(cols), tmp_path / "ref.csv", float_format=fmt)
        np.testing.assert_allclose(
            pd.read_csv(tmp_path / "ref.csv")["x_m"].to_numpy(float), back["x_m"].to_numpy(float), rtol=0
        )
