"""`odin calibrate RUN --points points.csv` on a small synthetic run (640x360, 3 s, mp4v, made once for the
module), and the algorithms behind it.

The truth is the renderer's: the calibration markings' pool positions (odin_id.video.render.PoolScene.markers)
projected through the camera the run was rendered with (truth.json), a camera model with lens distortion,
not the surface homography that is fitted.
"""

import hashlib
import json
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from odin_id.cli.main import main
from odin_id.stages.calibrate import (
    BACKUP_FILE,
    background_image,
    evaluate_points,
    read_calibration_run,
    read_points_csv,
    save_camera_points,
)
from odin_id.stages.track import track_run
from odin_id.video.calibration import CameraModel, project_surface_points
from odin_id.video.markings import marking_candidates, pool_template, snap_to_candidate
from odin_id.video.render import PoolScene

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"

COMMENTED = """\
# run r01: surge along the pool (the user's notes, kept by odin calibrate)
[run]
name = "r01"  # short name
plan = "plan.json"
plan_start_s = {plan_start_s}

[video]
file = "video.mp4"   # GoPro, 30 fps
fps = 30.0

[camera]
# measured with a tape from the corner at x = 0, y = 0
position_m = {position_m}
points = [
  {points}
]
matrix = {matrix}
distortion = {distortion}

[pool]
length_m = 25.0
width_m = 16.0
depth_m = 5.0
refractive_index = 1.333

[logs]
imu = "imu.csv"
depth = "depth.csv"
thrusters = "thrusters.csv"

[notes]
operator = "A. N. Other"  # who drove
"""


@pytest.fixture(scope="module")
def source_run(tmp_path_factory):
    from odin_id.stages.synth import SynthConfig, generate_run

    out = tmp_path_factory.mktemp("calib") / "run"
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=3.0,
        size=(640, 360),
        codec="mp4v",
        seed=7,
        progress=False,
        pre_roll_s=0.5,
    )
    generate_run(out, cfg)
    return out


def _commented(run_dir):
    """Rewrite the generated experiment.toml as a person would keep it: comments, an extra section."""
    d = tomllib.loads((run_dir / "experiment.toml").read_text())
    cam = d["camera"]
    pts = ",\n  ".join(f"{{ pixel = {p['pixel']}, pool = {p['pool']} }}" for p in cam["points"])
    text = COMMENTED.format(
        plan_start_s=d["run"]["plan_start_s"],
        position_m=cam["position_m"],
        points=pts,
        matrix=cam["matrix"],
        distortion=cam["distortion"],
    )
    (run_dir / "experiment.toml").write_text(text)
    return text


@pytest.fixture
def run(source_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(source_run, dst)
    _commented(dst)
    return dst


def _camera(run_dir):
    c = json.loads((run_dir / "truth.json").read_text())["camera"]
    return CameraModel(
        np.array(c["matrix"]),
        np.array(c["distortion"]),
        np.array(c["position_m"]),
        np.array(c["rotation_pool_to_camera"]),
        tuple(c["size"]),
    )


def _true_markings(run_dir):
    pool = PoolScene().markers()
    return project_surface_points(pool, _camera(run_dir)), pool


def _write_points(path, pixels, pool, bom=True, crlf=True):
    nl = "\r\n" if crlf else "\n"
    rows = ["u_px,v_px,x_m,y_m"] + [f"{u:.3f},{v:.3f},{x},{y}" for (u, v), (x, y) in zip(pixels, pool)]
    path.write_bytes((("\ufeff" if bom else "") + nl.join(rows) + nl).encode("utf-8"))
    return path


def _digest(paths):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


def _track_rmse(run_dir, cli=False):
    """RMS distance of the track from truth.csv [m]; `cli`: the track of `odin track`'s track.csv."""
    info = json.loads((run_dir / "truth.json").read_text())
    tr = pd.read_csv(run_dir / "truth.csv")
    if cli:
        argv = ["track", str(run_dir), "--video-start", repr(info["video_start_s"]), "--quiet"]
        assert main(argv) == 0
        df = pd.read_csv(run_dir / "derived" / "track.csv")
    else:
        df = track_run(run_dir, video_start_s=info["video_start_s"], progress=False).frame
    ok = df["lost"].to_numpy() == 0
    ex = np.interp(df["t_s"], tr["t_s"], tr["x_m"])
    ey = np.interp(df["t_s"], tr["t_s"], tr["y_m"])
    e = np.hypot(df["x_m"] - ex, df["y_m"] - ey).to_numpy()[ok]
    assert ok.mean() > 0.95
    return float(np.sqrt(np.mean(e**2)))


def test_points_csv_saves_only_points_and_tracks_as_well(run, tmp_path, capsys):
    """The --points path: the residual table printed, [camera] points replaced and nothing else (comments,
    keys, the extra section), the old file in derived/experiment.toml.bak, the video and logs untouched, and
    the track against truth.csv at least as accurate as with the generator's calibration (clicks with 0.7 px
    of noise)."""
    old_text = (run / "experiment.toml").read_text()
    old = tomllib.loads(old_text)
    rec = [run / n for n in ("video.mp4", "imu.csv", "depth.csv", "thrusters.csv")]
    before = _digest(rec)
    rmse_before = _track_rmse(run)
    px, pool = _true_markings(run)
    csv_path = _write_points(tmp_path / "points.csv", px, pool)

    assert main(["calibrate", str(run), "--points", str(csv_path)]) == 0
    out = capsys.readouterr().out
    assert "loo_cm" in out and f"{len(px)}/{len(px)} inliers" in out
    assert "experiment.toml.bak" in out

    new_text = (run / "experiment.toml").read_text()
    new = tomllib.loads(new_text)
    for line in old_text.splitlines():  # every comment, and every line outside the points, is still there
        if "pixel =" not in line:
            assert line in new_text.splitlines(), line
    got = np.array([[*p["pixel"], *p["pool"]] for p in new["camera"].pop("points")])
    np.testing.assert_allclose(got[:, :2], px, atol=2e-3)
    np.testing.assert_allclose(got[:, 2:], pool, atol=1e-4)
    old["camera"].pop("points")
    assert new == old
    assert (run / "derived" / BACKUP_FILE).read_text() == old_text
    assert _digest(rec) == before

    rmse_after = _track_rmse(run, cli=True)
    assert rmse_after <= rmse_before + 0.002, (rmse_after, rmse_before)
    assert rmse_after < 0.04


@pytest.mark.parametrize(
    "content, expected",
    [
        ("u_px,v_px,x_m\n1,2,3\n", r"missing column\(s\) y_m"),
        (
            "u_px,v_px,x_m,y_m\n1,2,3,4\n5,6,7,8\n9,x,1,2\n3,4,5,6\n",
            r"line 4, column `v_px`: expected a finite number, got 'x'",
        ),
        ("u_px,v_px,x_m,y_m\n1,2,3,4\n5,6,7\n", r"line 3: no value in column `y_m`"),
        ("u_px,v_px,x_m,y_m\n1,2,3,4\n5,6,7,8\n", r"needs at least 4 points, got 2"),
        ("u_px,v_px,x_m,y_m\n1,1,0,0\n2,2,1,1\n3,3,2,2\n4,4,3,3\n5,5,4,4\n", r"collinear"),
        ("", r"is empty"),
    ],
)
def test_bad_points_csv_is_one_line_error(run, tmp_path, capsys, content, expected):
    """A bad points file: exit status 2, one line naming the file and what is wrong; nothing written."""
    before = (run / "experiment.toml").read_bytes()
    p = tmp_path / "bad.csv"
    p.write_text(content)
    assert main(["calibrate", str(run), "--points", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.csv" in err
    assert re.search(expected, err), err
    assert (run / "experiment.toml").read_bytes() == before
    assert not (run / "derived" / BACKUP_FILE).exists()


def test_read_points_csv_tolerates_bom_crlf_comments_and_extra_columns(tmp_path):
    """The file's own numbers come back, whatever the line ends, a BOM, blank/comment lines, column order."""
    p = tmp_path / "p.csv"
    p.write_bytes(
        "\ufeffname,y_m,x_m,v_px,u_px\r\n# corner\r\na,1.5,2.5,3.5,4.5\r\n\r\nb,1,2,3,4\r\n".encode()
    )
    p.write_bytes(p.read_bytes() + b"c,5,6,7,8\r\nd,9,10,11,12\r\n")
    px, pool = read_points_csv(p)
    np.testing.assert_array_equal(px, [[4.5, 3.5], [4, 3], [8, 7], [12, 11]])
    np.testing.assert_array_equal(pool, [[2.5, 1.5], [2, 1], [6, 5], [10, 9]])


def test_run_without_points_gets_a_camera_section(run, tmp_path):
    """A run not yet calibrated (no [camera] at all) can be read and saved: the table is added, the rest kept."""
    text = (run / "experiment.toml").read_text()
    start, end = text.index("[camera]"), text.index("[pool]")
    (run / "experiment.toml").write_text(text[:start] + text[end:])
    r = read_calibration_run(run)
    assert r.points_pixel.shape == (0, 2) and r.matrix is None
    px, pool = _true_markings(run)
    save_camera_points(run, px, pool)
    d = tomllib.loads((run / "experiment.toml").read_text())
    assert len(d["camera"]["points"]) == len(px)
    assert d["notes"]["operator"] == "A. N. Other"


def test_candidates_find_the_markings(source_run):
    """Blob candidates lie on the rendered markings: a click 2 px off snaps to within 0.5 px of the marking's
    projection (the 640x360 discs have a 2.3 px radius; corners on their rims are not offered)."""
    img = background_image(read_calibration_run(source_run).video_path)
    cands = marking_candidates(img)
    assert {"blob", "corner", "line_end"} <= set(cands.kinds)
    px, _ = _true_markings(source_run)
    rng = np.random.default_rng(3)
    err = []
    for p in px:
        a = rng.uniform(0, 2 * np.pi)
        click = p + 2.0 * np.array([np.cos(a), np.sin(a)])
        s = snap_to_candidate(click, cands, 4.0)
        assert s.snapped
        np.testing.assert_allclose(s.pixel - click, s.offset_px)
        err.append(np.hypot(*(s.pixel - p)))
    err = np.array(err)
    assert np.median(err) < 0.3 and np.all(err < 0.5), err
    far = snap_to_candidate((-50.0, -50.0), cands, 4.0)
    assert not far.snapped and np.all(far.offset_px == 0)


def test_template_matches_the_scene():
    """With the renderer's 8 lanes and its markings on the coping (half the coping's width outside the
    water), the template's corners, halfway points and lane-line ends are the scene's markings."""
    scene = PoolScene()
    t = pool_template(scene.length_m, scene.width_m, 8, edge_offset_m=scene.coping_m / 2)
    tp = np.array([[p.x_m, p.y_m] for p in t])
    assert len({p.name for p in t}) == len(t)
    m = scene.markers()
    d = np.min(np.hypot(*(m[:, None, :] - tp[None]).transpose(2, 0, 1)), axis=1)
    # all but the two quarter-length marks are template points
    assert np.sum(d < 1e-9) == len(m) - 2
    assert sum(p.name.startswith("T-mark") for p in t) == 16
    with pytest.raises(ValueError, match="lanes"):
        pool_template(25, 16, 0)


def test_residuals_and_leave_one_out_catch_a_wrong_point(source_run):
    """One pool coordinate typed 1 m wrong: RANSAC drops it, its surface residual and leave-one-out error are
    ~100 cm (the other points fit the truth exactly), the other points' stay small."""
    r = read_calibration_run(source_run)
    px, pool = _true_markings(source_run)
    bad = pool.copy()
    bad[4, 0] += 1.0
    t = evaluate_points(px, bad, r.matrix, r.distortion)
    assert t.fitted and not t.inliers[4] and t.inliers.sum() == len(px) - 1
    assert 90 < t.residual_cm[4] < 110 and 90 < t.loo_cm[4] < 110
    assert np.max(np.delete(t.residual_cm, 4)) < 0.1
    few = evaluate_points(px[:4], pool[:4], r.matrix, r.distortion)
    assert few.fitted and np.all(np.isnan(few.loo_cm))
    none = evaluate_points(px[:3], pool[:3])
    assert not none.fitted and "at least 4" in none.message
    assert json.dumps(none.to_dict(), allow_nan=False)
