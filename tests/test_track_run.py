"""`odin track` on a synthetic run from the generator (odin_id.stages.synth): accuracy against truth.csv, a 1 s
occlusion, the refraction correction, the CLI and bad input. One small run (640x360, 5 s, mp4v) is made
once for the module; the default water effects are on, plus a floating board over the vehicle for 1 s."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from odin_id.runs import read_experiment
from odin_id.stages.track import track_run, write_track
from odin_id.video.geometry import image_to_pool

OCCLUSION = (2.5, 1.0)  # video-clock start [s] and duration [s]
PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from odin_id.stages.synth import SynthConfig, generate_run
    from odin_id.video.render import RenderEffects

    out = tmp_path_factory.mktemp("synth") / "run"
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=5.0,
        size=(640, 360),
        codec="mp4v",
        seed=5,
        progress=False,
        pre_roll_s=0.5,
        effects=RenderEffects(occlusions=(OCCLUSION,)),
    )
    generate_run(out, cfg)
    return out


@pytest.fixture(scope="module")
def truth(run):
    info = json.loads((run / "truth.json").read_text())
    return info, pd.read_csv(run / "truth.csv"), pd.read_csv(run / "truth_pixels.csv")


@pytest.fixture(scope="module")
def tracked(run, truth):
    info, _, _ = truth
    return track_run(run, video_start_s=info["video_start_s"], progress=False)


def _errors(df, tr):
    ok = df["lost"].to_numpy() == 0
    ex = np.interp(df["t_s"], tr["t_s"], tr["x_m"])
    ey = np.interp(df["t_s"], tr["t_s"], tr["y_m"])
    return np.hypot(df["x_m"] - ex, df["y_m"] - ey).to_numpy()[ok]


@pytest.mark.slow
def test_accuracy_against_truth(tracked, truth):
    info, tr, tp = truth
    df = tracked.frame
    assert len(df) == info["video_frames"]
    t_video = df["frame"].to_numpy() / info["fps"]
    o0, od = OCCLUSION
    free = (t_video < o0) | (t_video >= o0 + od + 0.2)
    assert np.mean(df["lost"].to_numpy()[free] == 0) >= 0.99
    e = _errors(df, tr)
    assert np.sqrt(np.mean(e**2)) <= 0.02
    assert e.max() <= 0.06
    ok = df["lost"].to_numpy() == 0
    pe = np.hypot(df["u_px"] - tp["u_px"], df["v_px"] - tp["v_px"]).to_numpy()[ok]
    assert np.sqrt(np.mean(pe**2)) < 0.6
    assert tracked.info["calibration"]["rmse_px"] < 3.0
    assert np.all(df["confidence"][ok] > 0) and np.all(df["confidence"][~ok] == 0)


@pytest.mark.slow
def test_occlusion_flagged_and_reacquired(tracked, truth):
    info, _, _ = truth
    df = tracked.frame
    t_video = df["frame"].to_numpy() / info["fps"]
    o0, od = OCCLUSION
    inside = (t_video >= o0 + 0.05) & (t_video < o0 + od - 0.05)
    lost = df["lost"].to_numpy() == 1
    assert lost[inside].all(), "the covered vehicle must be flagged lost, not guessed"
    assert df["x_m"][inside].isna().all()
    after = t_video >= o0 + od + 0.2
    assert not lost[after].any(), "re-acquired within 0.2 s after the board has gone"
    assert tracked.pixels.acquisitions >= 2
    # more than 1 % lost: a frames-lost warning naming the longest gap, which is the occlusion
    found = [w for w in tracked.info["warnings"] if w["code"] == "frames-lost"]
    assert bool(found) == (tracked.info["summary"]["tracked_fraction"] < 0.99)
    if found:
        t0, t1 = (float(x) for x in found[0]["message"].split("video time ")[1].split(" s")[0].split(".."))
        assert t0 < o0 + od and t1 > o0


def test_refraction_correction_removes_error(tracked, truth, run):
    _, tr, _ = truth
    exp = read_experiment(run)
    from odin_id.video.calibration import fit_surface_homography

    cam = exp.camera
    hom = fit_surface_homography(cam.points_pixel, cam.points_pool, cam.matrix, cam.distortion)
    df = tracked.frame
    uv = df[["u_px", "v_px"]].to_numpy()
    errs = {}
    for model in ("snell", "straight", "surface"):
        xy = image_to_pool(uv, df["depth_m"].to_numpy(), hom, cam, refraction=model, n_water=1.333)
        d = df.assign(x_m=xy[:, 0], y_m=xy[:, 1])
        e = _errors(d, tr)
        errs[model] = float(np.sqrt(np.mean(e**2)))
    # the vehicle is ~3 m off nadir at ~0.6 m depth: ignoring Snell costs centimetres
    assert errs["snell"] < 0.02
    assert errs["straight"] > 0.03 and errs["straight"] > 2.5 * errs["snell"]
    assert errs["surface"] > errs["straight"]


def test_write_track_and_cli(tracked, run, truth, capsys):
    from odin_id.cli.main import main

    csv_path, json_path = write_track(tracked, run)
    df = pd.read_csv(csv_path)
    assert list(df.columns[:9]) == [
        "t_s",
        "frame",
        "u_px",
        "v_px",
        "x_m",
        "y_m",
        "heading_rad",
        "confidence",
        "lost",
    ]
    assert df.loc[df["lost"] == 1, "x_m"].isna().all()
    meta = json.loads(json_path.read_text())
    assert meta["clock"]["method"] == "given"
    assert set(meta["summary"]) >= {"frames", "tracked_fraction", "tracking_fps"}
    # heading from the marker: where seen, within 15 degrees of the truth for most frames
    _, tr, _ = truth
    yaw = np.interp(df["t_s"], tr["t_s"], np.unwrap(tr["yaw_rad"]))
    h = df["heading_rad"].to_numpy()
    seen = np.isfinite(h)
    assert seen.mean() > 0.6
    err = np.degrees(np.abs(np.angle(np.exp(1j * (h[seen] - yaw[seen])))))
    assert np.median(err) < 8 and np.mean(err < 15) > 0.9
    # the command line: one JSON object, exit 0
    csv_path.unlink()
    start = truth[0]["video_start_s"]
    code = main(["track", str(run), "--video-start", str(start), "--quiet", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["summary"]["frames"] == len(df) and csv_path.exists()


@pytest.mark.slow
def test_track_command_does_not_import_pandas(run, tmp_path):
    """`odin track` reads its logs and writes track.csv without pandas (~0.3 s to import), the same file as
    the DataFrame path (write_csv of TrackResult.frame) writes."""
    import subprocess
    import sys

    r = _copy_run(run, tmp_path)
    code = (
        "import sys; from odin_id.cli.main import main; "
        f"rc = main(['track', {str(r)!r}, '--quiet']); print(rc, 'pandas' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["0", "False"]
    from odin_id.runs import write_csv

    res = track_run(r, progress=False)
    cols = list(pd.read_csv(r / "derived" / "track.csv").columns)
    write_csv(res.frame[cols], tmp_path / "via_pandas.csv")
    assert (r / "derived" / "track.csv").read_bytes() == (tmp_path / "via_pandas.csv").read_bytes()


def _copy_run(run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns("derived"))
    return dst


def _no_partial_output(run):
    assert not (run / "derived" / "track.csv").exists()
    assert not list((run / "derived").glob(".track.csv*")) if (run / "derived").exists() else True


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_damaged_video_is_refused(run, tmp_path, damage):
    from odin_id.cli.main import main

    r = _copy_run(run, tmp_path)
    video = r / "video.mp4"
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\x00garbage" * 5000)
    with pytest.raises(ValueError, match="video"):
        track_run(r, video_start_s=0.0, progress=False)
    assert main(["track", str(r), "--video-start", "0", "--quiet"]) == 2
    _no_partial_output(r)


def _edit_points(r, points):
    import tomllib

    import tomli_w

    path = r / "experiment.toml"
    d = tomllib.loads(path.read_text())
    d["camera"]["points"] = points(d["camera"]["points"])
    path.write_text(tomli_w.dumps(d))


def test_too_few_points_is_refused(run, tmp_path):
    r = _copy_run(run, tmp_path)
    _edit_points(r, lambda p: p[:3])
    with pytest.raises(ValueError, match="at least 4"):
        track_run(r, video_start_s=0.0, progress=False)
    _no_partial_output(r)


def test_degenerate_points_are_refused(run, tmp_path):
    r = _copy_run(run, tmp_path)

    def collinear(pts):
        return [{"pixel": [100.0 + 50 * i, 80.0 + 10 * i], "pool": [2.0 * i, 0.5 * i]} for i in range(5)]

    _edit_points(r, collinear)
    with pytest.raises(ValueError, match="degenerate"):
        track_run(r, video_start_s=0.0, progress=False)
    _no_partial_output(r)


def test_glare_only_video_gives_no_track(run, truth, tmp_path):
    """The run's own frames with the vehicle painted out (caustics, glare, ripples, bubbles and the deck
    passer still move): no false track, and a clear 'not found' error with nothing written."""
    _, _, tp = truth
    r = _copy_run(run, tmp_path)
    from odin_id.video.frames import probe_video, read_frames

    info = probe_video(run / "video.mp4")
    w, h = info.width, info.height
    out = cv2.VideoWriter(str(r / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    for k, fr in enumerate(read_frames(run / "video.mp4", bgr=True)):
        if k >= 60:
            break
        mask = np.zeros((h, w), np.uint8)
        cv2.circle(mask, (int(round(tp["u_px"][k])), int(round(tp["v_px"][k]))), 14, 255, -1)
        out.write(cv2.inpaint(fr, mask, 5, cv2.INPAINT_TELEA))
    out.release()
    with pytest.raises(RuntimeError, match="not found"):
        track_run(r, video_start_s=0.0, progress=False)
    _no_partial_output(r)


def test_overlay_video(tracked, run, tmp_path):
    from odin_id.stages.track import write_overlay
    from odin_id.video.frames import VideoFrames, probe_video

    out = write_overlay(tracked, run, tmp_path / "overlay.mp4", progress=False)
    assert probe_video(out).frame_count == tracked.pixels.n_frames
    k = int(np.flatnonzero(~tracked.pixels.lost)[10])
    fr = next(iter(VideoFrames(out, start_frame=k, count=1, bgr=True)))
    u, v, r = (tracked.pixels.u_px[k], tracked.pixels.v_px[k], tracked.pixels.radius_px[k])
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = fr[np.round(v + r * np.sin(a)).astype(int), np.round(u + r * np.cos(a)).astype(int)].astype(int)
    green = (ring[:, 1] > ring[:, 0] + 40) & (ring[:, 1] > ring[:, 2] + 40)
    assert green.mean() > 0.5, "the fitted outline is drawn in green"
    # the calibration layer: the pool outline (magenta) through the homography the track used
    from odin_id.runs import read_experiment
    from odin_id.video.overlay import surface_to_pixels

    exp = read_experiment(run)
    cam = exp.camera
    L, W = exp.pool.length_m, exp.pool.width_m
    edge = np.array([[L / 2, 0.0], [L, W / 3], [0.75 * L, W], [0.0, W / 2]])  # clear of the captions
    uv = np.round(surface_to_pixels(edge, tracked.homography, cam.matrix, cam.distortion)).astype(int)
    src = next(iter(VideoFrames(exp.video_path, start_frame=k, count=1, bgr=True))).astype(int)
    near = [fr[v - 1 : v + 2, u - 1 : u + 2].astype(int) for u, v in uv]
    magenta = [((p[..., 0] > p[..., 1] + 40) & (p[..., 2] > p[..., 1] + 40)).any() for p in near]
    assert all(magenta), "the pool outline is drawn through the track's homography"
    assert not any(((src[v, u, 0] > src[v, u, 1] + 40) & (src[v, u, 2] > src[v, u, 1] + 40)) for u, v in uv)


@pytest.mark.slow
def test_parallel_segments_agree_with_one_pass(tracked, run, truth, monkeypatch):
    """Two parts decoded and tracked in parallel give the one-pass track: identical before the junction,
    within hundredths of a pixel after the second part's own acquisition; a seek that lands on the
    wrong frame is caught at the junction and that part is decoded sequentially instead."""
    import odin_id.video.parts as vparts
    from odin_id.video.track import TrackerSettings

    start = truth[0]["video_start_s"]
    st = TrackerSettings(segments=2, segment_min_s=1.0)
    one = tracked.pixels
    two = track_run(run, video_start_s=start, progress=False, settings=st).pixels
    n = one.n_frames
    assert two.n_frames == n
    b = vparts.segment_bounds(n, truth[0]["fps"], 2, 1.0)[1][0]
    assert 0 < b < n
    np.testing.assert_array_equal(two.u_px[:b], one.u_px[:b])
    np.testing.assert_array_equal(two.lost[:b], one.lost[:b])
    assert two.acquisitions == one.acquisitions + 1
    both = ~one.lost & ~two.lost
    late = np.arange(n) >= b + 10
    assert np.mean(~two.lost[late]) >= np.mean(~one.lost[late]) - 0.01
    assert np.max(np.abs(two.u_px - one.u_px)[both & late]) < 0.05
    assert np.max(np.abs(two.v_px - one.v_px)[both & late]) < 0.05

    import odin_id.video.frames as vf

    real_index = vf._frame_index

    def one_late(frame, clock):  # frames numbered one too low: seeks land one frame late
        i = real_index(frame, clock)
        return None if i is None else i - 1

    monkeypatch.setattr(vf, "_frame_index", one_late)
    again = track_run(run, video_start_s=start, progress=False, settings=st).pixels
    assert again.n_frames == n
    # (the background samples are one frame late too: a slightly different background)
    np.testing.assert_array_equal(again.lost, two.lost)
    ok = both & late & ~again.lost
    step = np.nanmedian(np.abs(np.diff(one.u_px))[ok[1:]])
    assert step > 0.1, "the vehicle moves: a frame's shift would show"
    assert np.median(np.abs(again.u_px - two.u_px)[ok]) < 0.02


def test_video_start_outside_the_logs_is_refused(run, capsys):
    """A given video start that puts no frame inside the logs is refused before any decoding."""
    from odin_id.cli.main import main

    assert main(["track", str(run), "--video-start", "1000", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--video-start = 1000 s" in err and "outside the depth log" in err and err.count("\n") == 1
    assert not (run / "derived" / "track.csv.tmp").exists()


def test_cli_parallel_must_be_positive(run, capsys):
    from odin_id.cli.main import main

    with pytest.raises(SystemExit) as exc:  # refused when the command line is parsed
        main(["track", str(run), "--parallel", "0", "--quiet"])
    assert exc.value.code == 2
    assert "argument --parallel: must be a whole number in [1, 64], got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_part_tracked_in_another_process_fails_cleanly(run, tmp_path, monkeypatch):
    """With the video in two parts, the second tracked in a forked process: a decoding error there is the
    same one clear ValueError, and a process that dies gives a RuntimeError; nothing is written."""
    import os

    import odin_id.video.frames as vf
    import odin_id.video.parts as vparts
    from odin_id.parallel import fork_context
    from odin_id.video.track import TrackerSettings

    if fork_context() is None:
        pytest.skip("no fork on this platform")
    st = TrackerSettings(segments=2, segment_min_s=1.0)
    r = _copy_run(run, tmp_path)
    real = vf.VideoFrames._deliver

    def broken_after_seek(self, frames, skip):
        if self.start_frame > 0:
            raise ValueError(f"video file {str(self.path)!r}: decoding failed (test)")
        return real(self, frames, skip)

    monkeypatch.setattr(vf.VideoFrames, "_deliver", broken_after_seek)
    with pytest.raises(ValueError, match="video file .*decoding failed"):
        track_run(r, video_start_s=0.0, progress=False, settings=st)
    monkeypatch.setattr(vf.VideoFrames, "_deliver", real)
    monkeypatch.setattr(vparts, "track_pixels", lambda *a, **k: os._exit(3))  # only the forked part calls it
    with pytest.raises(RuntimeError, match="tracking process ended"):
        track_run(r, video_start_s=0.0, progress=False, settings=st)
    _no_partial_output(r)


def test_blas_on_one_thread_while_tracking(monkeypatch):
    """track_run keeps BLAS on one thread while it runs (idle BLAS threads spin on the tracking's cores) and
    gives the caller's setting back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    import odin_id.stages.track as stage

    seen = []
    monkeypatch.setattr(
        stage,
        "_track_run",
        lambda *a: seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"),
    )
    with threadpool_limits(limits=2, user_api="blas"):
        stage.track_run("unused")
        after = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert seen and set(seen) == {1}
    assert set(after) == {2}


def test_camera_geometry_is_checked_before_decoding(run, tmp_path, capsys, monkeypatch):
    """Pixel and pool columns swapped in [camera] points: refused in one line before any frame is decoded
    (the decoder is not even started)."""
    import shutil

    import tomlkit

    import odin_id.stages.track as stage
    from odin_id.cli.main import main

    dst = tmp_path / "run"
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns("derived"))
    doc = tomlkit.parse((dst / "experiment.toml").read_text())
    for p in doc["camera"]["points"]:
        p["pixel"], p["pool"] = list(p["pool"]), list(p["pixel"])
    (dst / "experiment.toml").write_text(tomlkit.dumps(doc))

    def no_decoding(*a, **k):
        raise AssertionError("decoding started")

    monkeypatch.setattr(stage, "start_parts", no_decoding)
    assert main(["track", str(dst), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "[camera] points" in err and "swapped" in err
