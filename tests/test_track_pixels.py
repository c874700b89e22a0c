"""video.track.track_pixels on drawn sequences (see test_detect.Scene): accuracy, a 1 s occlusion that is
re-acquired, glare-only frames that produce no track."""
import numpy as np
import pytest

from test_detect import Scene, moving_glare
from video.detect import background_model, vehicle_channel
from video.track import TrackerSettings, track_pixels

FPS = 30.0
N = 90


def path(k):
    t = k / FPS
    return 60 + 40 * t + 3 * np.sin(1.3 * t), 70 + 20 * t + 10 * np.sin(0.8 * t)


@pytest.fixture(scope="module")
def scene():
    return Scene(1)


def frames(scene, occlude=None, vehicle=True):
    for k in range(N):
        t = k / FPS
        occ = None
        if occlude is not None and occlude[0] <= k < occlude[1]:
            u, v = path(k)
            occ = (int(u) - 20, int(v) - 20, int(u) + 20, int(v) + 20)    # a board over the vehicle
        yield scene.frame(t, centre=path(k) if vehicle else None, heading=0.5 * t, glare=moving_glare(t),
                          occluder=occ)


def background(scene, vehicle=True):
    fr = list(frames(scene, vehicle=vehicle))
    return background_model([vehicle_channel(f) for f in fr[::6]])


def test_tracks_every_frame_subpixel(scene):
    bg = background(scene)
    px = track_pixels(frames(scene), N, bg, 9.0, fps=FPS)
    assert px.n_frames == N
    assert px.tracked_fraction == 1.0
    assert px.acquisitions == 1
    truth = np.array([path(k) for k in range(N)])
    err = np.hypot(px.u_px - truth[:, 0], px.v_px - truth[:, 1])
    assert np.sqrt(np.mean(err ** 2)) < 0.2
    assert err.max() < 0.6
    assert np.all(px.confidence > 0.2)


def test_occlusion_is_flagged_then_reacquired(scene):
    bg = background(scene)
    occ = (30, 60)                                          # 1 s at 30 fps
    px = track_pixels(frames(scene, occlude=occ), N, bg, 9.0, fps=FPS, settings=TrackerSettings(coast_s=0.5))
    assert np.all(px.lost[occ[0]:occ[1]]), "occluded frames must be flagged lost, not guessed"
    assert np.all(np.isnan(px.u_px[occ[0]:occ[1]])) and np.all(px.confidence[occ[0]:occ[1]] == 0)
    assert not px.lost[:occ[0]].any()
    after = px.lost[occ[1]:]
    assert not after[3:].any(), "re-acquired within a few frames of the end of the occlusion"
    assert px.acquisitions >= 2
    truth = np.array([path(k) for k in range(N)])
    ok = ~px.lost
    err = np.hypot(px.u_px[ok] - truth[ok, 0], px.v_px[ok] - truth[ok, 1])
    assert err.max() < 0.6


def test_glare_only_frames_give_no_track(scene):
    bg = background(scene, vehicle=False)
    px = track_pixels(frames(scene, vehicle=False), N, bg, 9.0, fps=FPS)
    assert px.lost.all()
    assert px.tracked_fraction == 0.0
    assert np.all(px.confidence == 0)
