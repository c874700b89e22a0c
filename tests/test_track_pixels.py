"""odin_id.video.track.track_pixels on drawn sequences (see test_detect.Scene): accuracy, a 1 s occlusion that
is re-acquired, glare-only frames that produce no track."""

import numpy as np
import pytest
from test_detect import Scene, moving_glare

from odin_id.video.background import background_model
from odin_id.video.detect import vehicle_channel
from odin_id.video.track import TrackerSettings, track_pixels

FPS = 30.0
N = 90


def path(k):
    t = k / FPS
    return 60 + 40 * t + 3 * np.sin(1.3 * t), 70 + 20 * t + 10 * np.sin(0.8 * t)


OCC = (30, 60)  # frames covered by a board: 1 s at 30 fps


@pytest.fixture(scope="module")
def scene():
    return Scene(1)


def _frame(scene, k, vehicle=True, occluded=False):
    t = k / FPS
    occ = None
    if occluded:
        u, v = path(k)
        occ = (int(u) - 20, int(v) - 20, int(u) + 20, int(v) + 20)  # a board over the vehicle
    return scene.frame(
        t, centre=path(k) if vehicle else None, heading=0.5 * t, glare=moving_glare(t), occluder=occ
    )


@pytest.fixture(scope="module")
def clips(scene):
    """Frames with the vehicle, the same with the board over it in OCC, and glare only (no vehicle)."""
    plain = [_frame(scene, k) for k in range(N)]
    occluded = plain[: OCC[0]] + [_frame(scene, k, occluded=True) for k in range(*OCC)] + plain[OCC[1] :]
    empty = [_frame(scene, k, vehicle=False) for k in range(N)]
    return plain, occluded, empty


def background(frames):
    return background_model([vehicle_channel(f) for f in frames[::6]])


@pytest.mark.slow
def test_tracks_every_frame_subpixel(clips):
    plain = clips[0]
    px = track_pixels(iter(plain), N, background(plain), 9.0, fps=FPS)
    assert px.n_frames == N
    assert px.tracked_fraction == 1.0
    assert px.acquisitions == 1
    truth = np.array([path(k) for k in range(N)])
    err = np.hypot(px.u_px - truth[:, 0], px.v_px - truth[:, 1])
    assert np.sqrt(np.mean(err**2)) < 0.2
    assert err.max() < 0.6
    assert np.all(px.confidence > 0.2)


@pytest.mark.slow
def test_occlusion_is_flagged_then_reacquired(clips):
    plain, occluded, _ = clips
    occ = OCC
    px = track_pixels(
        iter(occluded), N, background(plain), 9.0, fps=FPS, settings=TrackerSettings(coast_s=0.5)
    )
    assert np.all(px.lost[occ[0] : occ[1]]), "occluded frames must be flagged lost, not guessed"
    assert np.all(np.isnan(px.u_px[occ[0] : occ[1]])) and np.all(px.confidence[occ[0] : occ[1]] == 0)
    assert not px.lost[: occ[0]].any()
    after = px.lost[occ[1] :]
    assert not after[3:].any(), "re-acquired within a few frames of the end of the occlusion"
    assert px.acquisitions >= 2
    truth = np.array([path(k) for k in range(N)])
    ok = ~px.lost
    err = np.hypot(px.u_px[ok] - truth[ok, 0], px.v_px[ok] - truth[ok, 1])
    assert err.max() < 0.6


def test_glare_only_frames_give_no_track(clips):
    empty = clips[2]
    px = track_pixels(iter(empty), N, background(empty), 9.0, fps=FPS)
    assert px.lost.all()
    assert px.tracked_fraction == 0.0
    assert np.all(px.confidence == 0)


def test_marker_responses_only_when_asked(clips):
    """Without the marker responses (a run without an IMU log) the track and the marker are the same."""
    plain = clips[0]
    bg = background(plain)
    kept = track_pixels(iter(plain), N, bg, 9.0, fps=FPS)
    light = track_pixels(iter(plain), N, bg, 9.0, fps=FPS, marker_responses=False)
    assert light.marker_response is None
    assert len(kept.marker_response) == N and all(r is not None for r in kept.marker_response)
    for name in ("u_px", "v_px", "radius_px", "marker_u_px", "marker_v_px", "marker_confidence"):
        np.testing.assert_array_equal(getattr(light, name), getattr(kept, name))
