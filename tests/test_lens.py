"""`odin lens`: checkerboard lens calibration against lenses known by construction.

Board images are rendered by odin_id.synthesis.board through a KNOWN lens (inverse mapping per
sub-pixel sample, anti-aliased, blurred, noisy); the calibration must recover the lens that made them:
focal length within 0.5 %, principal point within 2 px, and a reprojection error below 0.3 px on views
rendered apart and never fitted. One lens is a division model (its own formula, not OpenCV's), fitted
with OpenCV's standard model: a lens the fit cannot represent exactly.
"""

import subprocess
import sys

import cv2
import numpy as np
import pytest

from odin_id.cli.main import main
from odin_id.lensfile import read_lens
from odin_id.stages.lens import calibrate_lens
from odin_id.synthesis.board import (
    BoardLens,
    board_poses,
    division_distort,
    division_undistort,
    render_board,
    render_board_video,
)
from odin_id.video.lens import (
    MIN_VIEWS,
    Board,
    calibrate,
    coverage_grid,
    detect_corners,
    holdout_rms,
    parse_board,
    select_views,
    view_errors,
)

BOARD = Board(9, 6, 25.0)
SIZE = (640, 480)
_K = np.array([[470.0, 0.0, 322.5], [0.0, 468.0, 236.8], [0.0, 0.0, 1.0]])
LENSES = {
    # strong barrel (action camera in its linear mode), standard model
    "barrel": BoardLens(_K, (-0.30, 0.10, 0.0005, -0.0004, 0.0), size=SIZE),
    # equidistant fisheye, ~130 deg across the diagonal
    "fisheye": BoardLens(
        np.array([[300.0, 0.0, 318.0], [0.0, 300.0, 242.0], [0.0, 0.0, 1.0]]),
        (0.05, -0.02, 0.01, -0.002),
        size=SIZE,
    ),
    # one-parameter division model, fitted with the standard model
    "division": BoardLens(_K, division=-0.25, size=SIZE),
}
N_FIT, N_TEST = 14, 5


def _truth_order(corners, truth):
    """The true corners in the order of the detection (which may start at either end of the board)."""
    return (
        truth
        if np.linalg.norm(corners[0] - truth[0]) < np.linalg.norm(corners[0] - truth[-1])
        else truth[::-1]
    )


_CACHE = {}


def _views(name, n, seed):
    """Rendered board views through LENSES[name]: [(image, detected corners, true corners)]."""
    key = (name, n, seed)
    if key not in _CACHE:
        lens = LENSES[name]
        out = []
        for rvec, tvec in board_poses(lens, BOARD, n, seed=seed):
            img = render_board(lens, BOARD, rvec, tvec, supersample=3, rng=np.random.default_rng(seed))
            c = detect_corners(img, BOARD)
            if c is not None:
                out.append((img, c, _truth_order(c, lens.project(BOARD.object_points(), rvec, tvec))))
        _CACHE[key] = out
    return _CACHE[key]


def test_parse_board():
    assert parse_board("checkerboard:9x6:25") == Board(9, 6, 25.0)
    assert parse_board(" Checkerboard:7x5:30.5 ").square_mm == 30.5
    for bad in ("checkerboard:9x6", "chess:9x6:25", "checkerboard:2x6:25", "checkerboard:9x6:0", "9x6"):
        with pytest.raises(ValueError, match="--board"):
            parse_board(bad)


def test_division_model_inverse_is_the_quadratic_root():
    # analytic: r_u = r_d / (1 + lam r_d^2) and its inverse by the quadratic formula
    rng = np.random.default_rng(0)
    xy_d = rng.uniform(-0.9, 0.9, (200, 2))
    for lam in (-0.3, -0.05, 0.2):
        xy_u = division_undistort(xy_d, lam)
        np.testing.assert_allclose(division_distort(xy_u, lam), xy_d, atol=1e-12)
    r_d = 0.8
    assert division_undistort([[r_d, 0.0]], -0.25)[0, 0] == pytest.approx(r_d / (1 - 0.25 * r_d**2))


@pytest.mark.parametrize("name", list(LENSES))
def test_rendered_corners_are_where_the_lens_projects_them(name):
    # the renderer inverts the lens per pixel; the truth comes from the forward projection
    # (OpenCV's distortion formula for standard/fisheye, the quadratic root for the division model)
    views = _views(name, N_FIT, seed=1)
    assert len(views) >= N_FIT - 3  # a board at 40 deg at the edge of a fisheye may not be found
    err = np.concatenate([c - t for _, c, t in views])
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.12
    assert np.abs(err.mean(axis=0)).max() < 0.02  # no bias from the pixel-centre convention


@pytest.mark.parametrize("name", list(LENSES))
def test_calibration_recovers_the_known_lens(name):
    lens = LENSES[name]
    model = "fisheye" if lens.model == "fisheye" else "standard"
    fit = calibrate([c for _, c, _ in _views(name, N_FIT, seed=1)], BOARD, SIZE, model)
    K = lens.matrix
    assert fit.matrix[0, 0] == pytest.approx(K[0, 0], rel=0.005)
    assert fit.matrix[1, 1] == pytest.approx(K[1, 1], rel=0.005)
    assert np.abs(fit.matrix[:2, 2] - K[:2, 2]).max() < 2.0
    assert fit.rms_px < 0.3
    # views rendered from other poses, never fitted: their board pose is fitted, the lens is fixed
    held_out = [c for _, c, _ in _views(name, N_TEST, seed=2)]
    assert len(held_out) >= N_TEST - 1
    e = view_errors(held_out, BOARD, fit.matrix, fit.distortion)
    unseen = np.sqrt(np.mean(np.sum(e**2, axis=-1)))
    assert unseen < 0.3
    # the k-fold estimate of that error, from the fitted views alone, agrees with it
    kfold = holdout_rms([c for _, c, _ in _views(name, N_FIT, seed=1)], BOARD, SIZE, model)
    assert kfold < 0.3 and 0.5 < kfold / unseen < 2.0
    if name == "barrel":
        np.testing.assert_allclose(fit.distortion[:2], lens.distortion[:2], atol=0.02)


def test_select_views_skips_near_duplicates_and_covers_the_sensor():
    views = [c for _, c, _ in _views("barrel", N_FIT, seed=1)]
    rng = np.random.default_rng(3)
    copies = [views[0] + rng.normal(0, 0.05, views[0].shape) for _ in range(40)]
    pool = copies + views[1:]
    keep = select_views(pool, BOARD, SIZE, max_views=len(views))
    assert sum(k < len(copies) for k in keep) <= 2
    # the greedy choice covers at least as much of the sensor as the views it skipped would
    _, covered = coverage_grid([pool[k] for k in keep], SIZE)
    _, covered_all = coverage_grid(pool, SIZE)
    assert covered == pytest.approx(covered_all, abs=0.03)


def test_coverage_grid_counts_cells():
    # analytic: 12 cells across a 640x480 sensor, 9 down; one corner each in two cells
    counts, covered = coverage_grid([np.array([[1.0, 1.0], [639.0, 479.0]])], SIZE)
    assert counts.shape == (9, 12)
    assert counts[0, 0] == 1 and counts[-1, -1] == 1 and counts.sum() == 2
    assert covered == pytest.approx(2 / 108)


def _write_images(folder, images):
    folder.mkdir(parents=True, exist_ok=True)
    for k, img in enumerate(images):
        cv2.imwrite(str(folder / f"shot{k:02d}.png"), img)
    return folder


def test_cli_on_a_folder_of_images(tmp_path, capsys):
    shots = _write_images(tmp_path / "shots", [img for img, _, _ in _views("barrel", N_FIT, seed=1)])
    out = tmp_path / "day" / "lens.toml"
    rc = main(["lens", str(shots), "--board", "checkerboard:9x6:25", "--out", str(out), "--quiet"])
    assert rc == 0
    lens = read_lens(out)
    assert lens.model == "standard" and lens.image_size == SIZE
    assert lens.matrix[0, 0] == pytest.approx(_K[0, 0], rel=0.005)
    assert lens.rms_px < 0.3 and lens.extra["holdout_rms_px"] < 0.3
    assert lens.views == len(_views("barrel", N_FIT, seed=1)) and lens.board == "checkerboard:9x6:25"
    assert (tmp_path / "day" / "lens.png").stat().st_size > 10_000
    assert "held out" in capsys.readouterr().out


def test_cli_on_a_board_video(tmp_path, capsys):
    # 640x360 FFV1, the board swept over the sensor through a strong barrel lens
    K = np.array([[330.0, 0.0, 322.5], [0.0, 330.0, 176.8], [0.0, 0.0, 1.0]])
    lens = BoardLens(K, (-0.30, 0.10, 0.0005, -0.0004, 0.0), size=(640, 360))
    video = tmp_path / "board.mkv"
    render_board_video(video, lens, BOARD, seconds=2.0, fps=10.0, supersample=2)
    out = tmp_path / "lens.toml"
    rc = main(["lens", str(video), "--board", "checkerboard:9x6:25", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    assert "board" in captured.err  # the progress bar
    got = read_lens(out)
    assert got.image_size == (640, 360)
    assert got.matrix[0, 0] == pytest.approx(330.0, rel=0.005)
    assert np.abs(got.matrix[:2, 2] - K[:2, 2]).max() < 2.0
    assert got.extra["holdout_rms_px"] < 0.3
    assert got.extra["scanned"] == 20 and got.views <= got.extra["detected"] <= 20
    assert '"holdout_rms_px"' in captured.out


def test_refuses_a_board_found_in_too_few_views(tmp_path, capsys):
    views = _views("barrel", N_FIT, seed=1)
    shots = _write_images(tmp_path / "shots", [img for img, _, _ in views[: MIN_VIEWS - 3]])
    cv2.imwrite(str(shots / "blank.png"), np.full(SIZE[::-1], 128, np.uint8))
    with pytest.raises(
        ValueError, match=rf"found in {MIN_VIEWS - 3} of {MIN_VIEWS - 2} .*at least {MIN_VIEWS}"
    ):
        calibrate_lens([shots], "checkerboard:9x6:25", progress=False)
    # a wrong count of inner corners finds nothing; the CLI says so on one line, writes nothing
    out = tmp_path / "lens.toml"
    rc = main(["lens", str(shots), "--board", "checkerboard:10x7:25", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "found in 0 of" in err and "shots" in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_refuses_images_of_different_sizes(tmp_path):
    views = _views("barrel", N_FIT, seed=1)
    shots = _write_images(tmp_path / "shots", [img for img, _, _ in views[:MIN_VIEWS]])
    cv2.imwrite(str(shots / "zz_small.png"), cv2.resize(views[0][0], (320, 240)))
    with pytest.raises(ValueError, match=r"zz_small\.png' is 320x240 but .* is 640x480"):
        calibrate_lens([shots], "checkerboard:9x6:25", progress=False)


def test_refuses_views_of_two_lenses_mixed(tmp_path, capsys):
    # half the views through the barrel lens (f = 470 px), half through the fisheye (f = 300 px):
    # no one lens explains them
    mixed = [img for img, _, _ in _views("barrel", N_FIT, seed=1)[:7] + _views("fisheye", N_FIT, seed=1)[:7]]
    shots = _write_images(tmp_path / "mixed", mixed)
    out = tmp_path / "lens.toml"
    rc = main(["lens", str(shots), "--board", "checkerboard:9x6:25", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "RMS reprojection error" in err and "above 1 px" in err and "mixed" in err
    assert not out.exists() and not out.with_suffix(".png").exists()


def test_help_has_an_example():
    out = subprocess.run(
        [sys.executable, "-m", "odin_id", "lens", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "odin lens day/board.mp4 --board checkerboard:9x6:25" in out and "--fisheye" in out
