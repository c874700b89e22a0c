"""odin_id/lensfile.py and experiment.toml's `camera.lens`: the lens file round trip and its checks."""

import dataclasses

import numpy as np
import pytest

from odin_id.fileio import atomic_write_text
from odin_id.lensfile import Lens, read_lens, write_lens
from odin_id.runs import read_experiment, write_experiment
from tests.test_runs import CAM, POOL, make_run

K = np.array([[1402.1, 0.0, 961.3], [0.0, 1401.7, 538.9], [0.0, 0.0, 1.0]])


def test_round_trip_both_models(tmp_path):
    for D in ([-0.3, 0.1, 1e-4, -2e-4, -0.016], [0.05, -0.02, 0.004, -0.001]):
        lens = Lens(K, np.array(D), (1920, 1080), 0.18, 24, "checkerboard:9x6:25", {"holdout_rms_px": 0.2})
        p = write_lens(lens, tmp_path / "lens.toml")
        got = read_lens(p)
        np.testing.assert_array_equal(got.matrix, K)
        np.testing.assert_array_equal(got.distortion, D)
        assert (got.image_size, got.rms_px, got.views, got.board) == ((1920, 1080), 0.18, 24, lens.board)
        assert got.model == ("standard" if len(D) == 5 else "fisheye") and got.extra == lens.extra


@pytest.mark.parametrize(
    "edit, match",
    [
        ('model = "barrel"', "lens.model"),
        ("distortion = [0.1, 0.0, 0.0, 0.0, 0.0]", "lens.distortion` must have shape"),
        ("image_size = [1920.5, 1080]", "lens.image_size"),
        ("matrix = [[0.0, 0, 1], [0, 1, 1], [0, 0, 1]]", "lens.matrix"),
        ("rms_px = true", "lens.rms_px"),
    ],
)
def test_bad_lens_file_names_the_key(tmp_path, edit, match):
    text = (
        '[lens]\nmodel = "fisheye"\nimage_size = [640, 360]\n'
        "matrix = [[300.0, 0, 320], [0, 300, 180], [0, 0, 1]]\ndistortion = [0.1, 0.0, 0.0, 0.0]\n"
    )
    key = edit.split(" =")[0]
    lines = [ln for ln in text.splitlines() if not ln.startswith(key + " =")]
    lines.append(edit)
    atomic_write_text(tmp_path / "lens.toml", "\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=match):
        read_lens(tmp_path / "lens.toml")


def test_experiment_reads_a_shared_lens_file(tmp_path):
    lens = Lens(CAM.matrix, np.array([0.05, -0.02, 0.004, -0.001]), (1280, 720))
    write_lens(lens, tmp_path / "lens.toml")
    cam = dataclasses.replace(
        CAM, position_m=None, matrix=None, distortion=None, lens_path=tmp_path / "lens.toml"
    )
    run = make_run(tmp_path, camera=cam)
    assert 'lens = "../lens.toml"' in (run / "experiment.toml").read_text()
    exp = read_experiment(run)
    assert exp.camera.position_m is None and exp.camera.distortion_model == "fisheye"
    assert exp.camera.image_size == (1280, 720) and exp.camera.lens_path == tmp_path / "lens.toml"
    np.testing.assert_array_equal(exp.camera.matrix, CAM.matrix)


def test_position_needed_without_intrinsics_and_lens_excludes_matrix(tmp_path):
    cam = dataclasses.replace(CAM, position_m=None, matrix=None, distortion=None)
    run = make_run(tmp_path, camera=cam)
    with pytest.raises(ValueError, match="camera.position_m` is missing"):
        read_experiment(run)
    write_lens(Lens(CAM.matrix, np.zeros(5), (1280, 720)), tmp_path / "lens.toml")
    text = (
        (run / "experiment.toml")
        .read_text()
        .replace("[camera]", '[camera]\nlens = "../lens.toml"\nmatrix = [[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]')
    )
    atomic_write_text(run / "experiment.toml", text)
    with pytest.raises(ValueError, match="camera.lens` and `camera.matrix` are both given"):
        read_experiment(run)
    write_experiment(run, name="r", pool=POOL, camera=dataclasses.replace(CAM, distortion=np.zeros(4)))
    assert read_experiment(run).camera.distortion_model == "fisheye"
