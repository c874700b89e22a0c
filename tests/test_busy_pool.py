"""The tracker in a busy pool (issue 16, item 3): swimmers, a tether, sun glitter, a cloud, a board, a
vehicle at rest at the start. The clips are the project's own renders (own generator, video/render.py,
tests/_busypool.py) with the truth known: the true pose of every frame and the share of the sphere's
silhouette that no occluder hides (the renderer's ``visible_fraction``). Errors are pool-frame
distances between the tracked position (the measured outline through the geometry at the true depth)
and the true position."""

import numpy as np
import pytest
from _busypool import CONDITIONS, FPS, encode_clip, figures, render_clip, track_clip

from odin_id.video.render import RenderEffects

SECONDS = 8.0
_CACHE = {}


def _run(name, tmp_dir=None):
    if name not in _CACHE:
        clip = render_clip(CONDITIONS[name.removesuffix("-mp4v")], SECONDS)
        if name.endswith("-mp4v"):
            clip = encode_clip(clip, str(tmp_dir / "clip.mp4"))
        px, err = track_clip(clip)
        _CACHE[name] = clip, px, err, figures(clip, px, err)
    return _CACHE[name]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["swimmer", "tether", "glitter", "cloud", "occlusion", "busy", "busy-mp4v"])
def test_each_condition_and_all_together(name, tmp_path):
    """Of the frames with >= 50 % of the sphere visible >= 85 % are tracked (all conditions together:
    >= 85 % of all frames, the swimmer hiding more than half of the sphere for ~0.7 s of the 8 s);
    RMSE <= 3 cm; no tracked frame over 10 cm off; after each occlusion the lock is back within 0.5 s
    of the first frame with half the sphere visible (a partly hidden frame is either within 10 cm or
    lost).
    "-mp4v": the clip through a compressed file and the toolkit's reader (4:2:0 chroma)."""
    clip, px, err, f = _run(name, tmp_path)
    seen = clip.visible >= 0.5
    assert np.mean(~px.lost[seen]) >= 0.85
    if name.startswith("busy"):
        assert f["tracked"] >= 0.85
    assert f["rmse_cm"] <= 3.0
    assert f["max_cm"] <= 10.0
    assert f["reacquire_s"] <= 0.5


@pytest.mark.slow
def test_vehicle_at_rest_at_the_start_is_found():
    """The vehicle rests for the first 2 s (the truth trajectory): it is tracked from the first frames,
    with a cloud passing (whose dimming defeats the background difference) and without."""
    for name in ("busy", "cloud"):
        clip, px, err, _ = _run(name)
        rest = clip.t < 2.0
        first = int(np.argmax(~px.lost))
        assert first / FPS <= 0.5
        assert np.mean(~px.lost[rest]) >= 0.9
        assert np.nanmax(err[rest]) <= 10.0


@pytest.mark.slow
def test_vehicle_at_rest_for_the_whole_clip():
    """A vehicle that never moves is part of the background median: it is found by its appearance."""
    clip = render_clip(RenderEffects(glitter=200.0), 3.0, rest_s=3.0)
    px, err = track_clip(clip)
    assert np.mean(~px.lost) >= 0.9
    assert np.nanmax(err) <= 10.0


@pytest.mark.slow
def test_no_vehicle_no_track():
    """No vehicle, a swimmer, sun glitter, a cloud and the default effects: nothing is tracked (a
    swimmer's skin is as bright as the hull in the detection channel, glints are sharp)."""
    from types import SimpleNamespace

    from _busypool import camera, truth_poses

    from odin_id.video.render import PoolScene, Renderer

    fx = RenderEffects(swimmers=((0.5, 2.5),), glitter=200.0, clouds=((0.0, 3.0),))
    r = Renderer(camera(), PoolScene(), fx, seed=3, duration_s=3.0)
    t, poses = truth_poses(3.0)
    frames = [r.render(k, None, t_s=t[k])[0] for k in range(len(t))]
    clip = SimpleNamespace(camera=camera(), t=t, poses=poses, frames=frames, visible=np.zeros(len(t)))
    px, _ = track_clip(clip)
    assert px.lost.all()
