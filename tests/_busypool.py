"""Busy-pool clips for the tracker tests: the project's own renders (video/render.py) of a vehicle that
rests, then moves, with the truth known (pose per frame, the renderer's visible fraction)."""

from types import SimpleNamespace

import numpy as np

from odin_id.runs import PoolGeometry
from odin_id.video.calibration import fit_surface_homography, overhead_camera, project_surface_points
from odin_id.video.geometry import image_to_pool
from odin_id.video.render import PoolScene, RenderEffects, Renderer
from odin_id.video.track import TrackerSettings, setup_background, track_pixels

FPS = 30.0
SIZE = (640, 360)
DIST = (-0.10, 0.02, 0.0005, -0.0003, 0.0)


def camera():
    """640x360 from 10 m with a 384 px focal length: about 17 x 9 m of the pool, the sphere ~11 px."""
    return overhead_camera((12.5, 8.0, 10.0), size=SIZE, focal_px=384.0, tilt_deg=(3.0, 0.5), distortion=DIST)


def truth_poses(seconds, rest_s=2.0, start=(11.0, 7.0, 1.2), speed=0.3):
    """At rest for `rest_s`, then a smooth start to `speed` m/s along a gentle curve, yawing, heaving a bit."""
    t = np.arange(int(round(seconds * FPS))) / FPS
    tm = np.clip(t - rest_s, 0, None)
    ramp = np.where(tm < 1.0, 0.5 * tm**2, tm - 0.5)  # distance / speed: accelerates over 1 s
    s = speed * ramp
    x = start[0] + s * np.cos(0.15 * s)
    y = start[1] + s * np.sin(0.15 * s) * 0.8
    z = start[2] + 0.15 * np.sin(0.5 * tm) * (tm > 0)
    yaw = 0.3 + 0.25 * s
    return t, np.column_stack([x, y, z, np.zeros_like(t), np.zeros_like(t), yaw])


def render_clip(effects, seconds, seed=1, **kw):
    """Frames (BGR), truth poses and the renderer's per-frame info for `effects` (RenderEffects)."""
    cam = camera()
    t, poses = truth_poses(seconds, **kw)
    r = Renderer(cam, PoolScene(), effects, seed=seed, duration_s=seconds)
    frames, info = [], []
    for k in range(len(t)):
        f, i = r.render(k, poses[k], t_s=t[k])
        frames.append(f)
        info.append(i)
    visible = np.array([i["visible_fraction"] for i in info])
    return SimpleNamespace(camera=cam, t=t, poses=poses, frames=frames, visible=visible)


def encode_clip(clip, path, codec="mp4v"):
    """The clip through a video file (mp4v: compressed, 4:2:0 chroma) and back through the toolkit's reader."""
    from odin_id.video.frames import read_frames, video_writer
    from odin_id.video.render import CODECS

    wr = video_writer(path, FPS, SIZE, CODECS[codec][0])
    try:
        for f in clip.frames:
            wr.write(f)
    finally:
        wr.release()
    return SimpleNamespace(**{**vars(clip), "frames": list(read_frames(path))})


def track_clip(clip, settings=None):
    """The tracker as `odin track` runs it (background set-up, then pixel tracking), and the pool error.

    Returns the PixelTrack and the horizontal error of every frame [cm] (NaN where lost), the pool
    position taken from the measured outline at the true depth through a homography fitted to the true
    surface projection.
    """
    cam = clip.camera
    st = settings or TrackerSettings(snap_markings=False)
    grid = np.array([[x, y] for x in np.linspace(4, 21, 6) for y in np.linspace(3, 13, 5)])
    hom = fit_surface_homography(project_surface_points(grid, cam), grid, cam.matrix, cam.distortion)
    setup = SimpleNamespace(position_m=cam.position_m, matrix=cam.matrix, distortion=cam.distortion)
    pool = PoolGeometry(25.0, 16.0, 5.0)
    n = len(clip.frames)
    idx = np.linspace(0, n - 1, st.background_samples).round().astype(int)
    depth = float(np.median(clip.poses[:, 2]))
    bg, _, hints, mask, hom, radius_at = setup_background(
        [clip.frames[i] for i in idx], idx, setup, hom, pool, SIZE, depth, settings=st
    )
    px = track_pixels(iter(clip.frames), n, bg, radius_at, fps=FPS, settings=st, mask=mask, hints=hints)
    xy = image_to_pool(np.column_stack([px.u_px, px.v_px]), clip.poses[:, 2], hom, setup)
    err = 100 * np.hypot(*(xy - clip.poses[:, :2]).T)
    return px, err


def figures(clip, px, err):
    """tracked fraction, RMSE and max [cm] of the tracked frames, and the re-acquisition delay [s]: the
    longest time from a frame with >= 50 % of the sphere visible (after one with less, or the start) to
    the next tracked frame."""
    ok = ~px.lost
    e = err[ok]
    worst = 0.0
    n = len(clip.t)
    k = 0
    while k < n:
        if clip.visible[k] >= 0.5 and (k == 0 or clip.visible[k - 1] < 0.5):
            j = k
            while j < n and px.lost[j]:
                j += 1
            worst = max(worst, (j - k) / FPS)
        k += 1
    return dict(
        tracked=float(ok.mean()),
        rmse_cm=float(np.sqrt(np.mean(e**2))) if e.size else np.nan,
        max_cm=float(e.max()) if e.size else np.nan,
        reacquire_s=worst,
    )


CONDITIONS = {
    "plain": RenderEffects(),
    "swimmer": RenderEffects(swimmers=((3.0, 2.5),)),
    "tether": RenderEffects(tether=True),
    "glitter": RenderEffects(glitter=200.0),
    "cloud": RenderEffects(clouds=((2.5, 3.0),)),
    "occlusion": RenderEffects(occlusions=((3.5, 1.0),)),
    "busy": RenderEffects(swimmers=((3.0, 2.5),), tether=True, glitter=200.0, clouds=((2.5, 3.0),)),
}


if __name__ == "__main__":
    import sys
    import time

    args = sys.argv[1:]
    mp4 = "--mp4v" in args
    names = [a for a in args if not a.startswith("--")] or list(CONDITIONS)
    for name in names:
        clip = render_clip(CONDITIONS[name], 8.0)
        if mp4:
            import tempfile

            clip = encode_clip(clip, tempfile.mkdtemp() + "/clip.mp4")
        t0 = time.perf_counter()
        px, err = track_clip(clip)
        dt = time.perf_counter() - t0
        f = figures(clip, px, err)
        first = int(np.argmax(~px.lost)) if (~px.lost).any() else -1
        print(
            f"{name:10s} tracked {100 * f['tracked']:5.1f} %  RMSE {f['rmse_cm']:5.2f} cm  max {f['max_cm']:5.2f} cm"
            f"  re-acquisition {f['reacquire_s']:.2f} s  first tracked frame {first}  track {dt:.1f} s"
        )
