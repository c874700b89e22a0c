"""The picking page of `odin calibrate` in a real browser (Playwright driving Debian's chromium) on a small
synthetic run (640x360, 3 s): click the markings at their true pixels, give their pool coordinates (from the
template and typed), save, then track.

The truth is the renderer's: the markings' pool positions (odin_id.video.render.PoolScene.markers) projected
through the camera the run was rendered with (truth.json), and truth.csv for the track. Under CI=true a
missing browser or Playwright fails the browser test instead of skipping it.
"""

import json
import shutil
import threading
import tomllib
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from odin_id.stages.calibrate import BACKUP_FILE, evaluate_points
from odin_id.stages.calibrate_page import CalibrationPage, make_server
from odin_id.stages.track import track_run
from odin_id.video.calibration import CameraModel, project_surface_points
from odin_id.video.markings import pool_template
from odin_id.video.render import PoolScene
from tests._browser import CHROMIUM, need_browser
from tests._browser import IN_CI as CI

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"

NOTE = "# the user's note about this run\n"


@pytest.fixture(scope="module")
def source_run(tmp_path_factory):
    from odin_id.stages.synth import SynthConfig, generate_run

    out = tmp_path_factory.mktemp("page") / "run"
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=3.0,
        size=(640, 360),
        codec="mp4v",
        seed=11,
        progress=False,
        pre_roll_s=0.5,
    )
    generate_run(out, cfg)
    return out


@pytest.fixture
def served(source_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(source_run, run)
    exp = run / "experiment.toml"
    exp.write_text(NOTE + exp.read_text())
    page = CalibrationPage(run, lanes=8)
    server = make_server(page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield run, page, server
    server.shutdown()
    server.server_close()
    thread.join(5)


def _true_markings(run_dir):
    c = json.loads((run_dir / "truth.json").read_text())["camera"]
    cam = CameraModel(
        np.array(c["matrix"]),
        np.array(c["distortion"]),
        np.array(c["position_m"]),
        np.array(c["rotation_pool_to_camera"]),
        tuple(c["size"]),
    )
    pool = PoolScene().markers()
    return project_surface_points(pool, cam), pool


def _track_rmse(run_dir):
    info = json.loads((run_dir / "truth.json").read_text())
    tr = pd.read_csv(run_dir / "truth.csv")
    df = track_run(run_dir, video_start_s=info["video_start_s"], progress=False).frame
    ok = df["lost"].to_numpy() == 0
    e = np.hypot(
        df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
        df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]),
    ).to_numpy()[ok]
    assert ok.mean() > 0.95
    return float(np.sqrt(np.mean(e**2)))


def _status(url, data=None):
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_requests_without_the_token_are_refused(served):
    """Only requests with the URL's token are answered (403 otherwise, GET and POST); nothing is saved."""
    run, page, server = served
    base = server.url.split("?")[0]
    assert server.server_address[0] == "127.0.0.1"
    before = (run / "experiment.toml").read_bytes()
    body = json.dumps({"points": [{"u": 1, "v": 2, "x": 3, "y": 4}] * 4}).encode()
    for path in ("", "background.png", "api/state"):
        assert _status(base + path)[0] == 403
        assert _status(base + path + "?token=wrong" + page.token[:4])[0] == 403
    assert _status(base + "api/save", body)[0] == 403
    assert _status(base + "api/save?token=", body)[0] == 403
    assert (run / "experiment.toml").read_bytes() == before
    code, png = _status(base + "background.png?token=" + page.token)
    assert code == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
    code, state = _status(base + "api/state?token=" + page.token)
    assert code == 200 and json.loads(state)["width"] == 640
    code, err = _status(base + "api/evaluate?token=" + page.token, b'{"points": [{"u": 1}]}')
    assert code == 400 and "point 1" in json.loads(err)["error"]


def _chromium():
    """Playwright and the system's chromium, or skip (fail under CI=true)."""
    need_browser()
    from playwright.sync_api import sync_playwright

    exe = CHROMIUM
    pw = sync_playwright().start()
    try:
        return pw, pw.chromium.launch(executable_path=exe, args=["--no-sandbox"])
    except Exception as exc:
        pw.stop()
        if CI:
            pytest.fail(f"the browser test must run under CI: chromium does not start: {exc}")
        pytest.skip(f"chromium does not start: {exc}")


@pytest.mark.slow
def test_pick_points_in_the_browser_then_track(served):
    """Clicking the true pixels of the markings (a click snaps to the blob there, its offset shown), their
    pool coordinates from the template (markings half the coping outside the water's edge) or typed, Save:
    experiment.toml gets those points and keeps the rest, and the track is at least as accurate as with the
    generator's calibration (clicks with 0.7 px of noise)."""
    run, page, server = served
    old_text = (run / "experiment.toml").read_text()
    rmse_before = _track_rmse(run)
    px, pool = _true_markings(run)
    offset = PoolScene().coping_m / 2
    names = {(round(t.x_m, 6), round(t.y_m, 6)): t.name for t in pool_template(25.0, 16.0, 8, offset)}

    pw, browser = _chromium()
    try:
        tab = browser.new_page(viewport={"width": 3300, "height": 1600})
        tab.goto(server.url)
        tab.wait_for_selector("body[data-ready='1']", timeout=20000)
        assert tab.locator("#points tbody tr").count() == len(page.run.points_pixel)
        tab.click("#clear")
        tab.select_option("#zoom", "4")
        tab.fill("#offset", str(offset))
        tab.press("#offset", "Tab")
        box = tab.locator("#img").bounding_box()
        W, H = 640, 360
        rows = tab.locator("#points tbody tr")
        typed = 0
        for i, ((u, v), (x, y)) in enumerate(zip(px, pool)):
            # the image pixel (u, v) has its centre at canvas (u + 0.5, v + 0.5)
            tab.mouse.click(box["x"] + (u + 0.5) * box["width"] / W, box["y"] + (v + 0.5) * box["height"] / H)
            tab.wait_for_function(f"document.querySelectorAll('#points tbody tr').length === {i + 1}")
            row = rows.nth(i)
            assert "blob" in row.locator("td").nth(3).inner_text()
            name = names.get((round(x, 6), round(y, 6)))
            if name is not None:
                row.locator("select.tpl").select_option(label=name)
            else:
                row.locator("input.x").fill(repr(float(x)))
                row.locator("input.x").press("Tab")
                row.locator("input.y").fill(repr(float(y)))
                row.locator("input.y").press("Tab")
                typed += 1
        assert typed == 2  # the two quarter-length markings are not in the template
        tab.wait_for_function(
            f"document.getElementById('summary').textContent.startsWith('{len(px)}/{len(px)} inliers')"
        )
        shown = [
            [float(rows.nth(i).locator(f"td.{c}").inner_text()) for c in ("rpx", "rcm", "loo")]
            for i in range(len(px))
        ]
        tab.click("#save")
        tab.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
    finally:
        browser.close()
        pw.stop()

    d = tomllib.loads((run / "experiment.toml").read_text())
    got = np.array([[*p["pixel"], *p["pool"]] for p in d["camera"]["points"]])
    assert np.max(np.hypot(*(got[:, :2] - px).T)) < 0.5
    np.testing.assert_allclose(got[:, 2:], pool, atol=1e-4)
    # the page shows the residual table of what it saved (to its rounding)
    t = evaluate_points(got[:, :2], got[:, 2:], page.run.matrix, page.run.distortion)
    np.testing.assert_allclose(shown, np.column_stack([t.residual_px, t.residual_cm, t.loo_cm]), atol=0.051)
    assert (run / "experiment.toml").read_text().startswith(NOTE)
    assert (run / "derived" / BACKUP_FILE).read_text() == old_text
    old = tomllib.loads(old_text)
    for k in ("position_m", "matrix", "distortion"):
        assert d["camera"][k] == old["camera"][k]
    rmse_after = _track_rmse(run)
    assert rmse_after <= rmse_before + 0.002, (rmse_after, rmse_before)
    assert rmse_after < 0.04
