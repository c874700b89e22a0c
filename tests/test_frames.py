"""odin_id.video.frames: the PyAV reader and its YUV frames, against FFmpeg's own BGR conversion (the pixels
cv2.VideoCapture gives) of the same decoded frames, on a small mp4v video written by the test."""

import cv2
import numpy as np
import pytest

from odin_id.video.detect import to_gray, vehicle_channel
from odin_id.video.frames import (
    VideoFrames,
    YUVFrame,
    frame_digest,
    frame_time_warnings,
    frame_times,
    probe_video,
    read_frames,
    sample_frames,
)

N = 40
W, H = 160, 96


def _same(a, b):
    return frame_digest(a) == frame_digest(b)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A moving yellow disc on a blue, textured floor with a white glare blob (mp4v: a keyframe every 12)."""
    path = tmp_path_factory.mktemp("frames") / "clip.mp4"
    rng = np.random.default_rng(3)
    floor = np.clip(
        np.stack(
            [
                150 + 30 * rng.standard_normal((H, W)),
                110 + 20 * rng.standard_normal((H, W)),
                40 + 10 * rng.standard_normal((H, W)),
            ],
            axis=2,
        ),
        0,
        255,
    ).astype(np.uint8)
    floor = cv2.GaussianBlur(floor, (0, 0), 2.0)
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    for k in range(N):
        f = floor.copy()
        cv2.circle(f, (30 + 2 * k, 40 + k // 2), 14, (40, 210, 240), -1, cv2.LINE_AA)
        cv2.circle(f, (120, 30 + k), 8, (255, 255, 255), -1, cv2.LINE_AA)
        wr.write(f)
    wr.release()
    return path


@pytest.fixture(scope="module")
def decoded(video):
    """Every frame twice: as YUVFrame and as FFmpeg's BGR conversion."""
    yuv = list(read_frames(video, queue_size=N + 1))
    bgr = list(read_frames(video, queue_size=N + 1, bgr=True))
    return yuv, bgr


def test_probe(video):
    info = probe_video(video)
    assert (info.width, info.height, info.frame_count) == (W, H, N)
    assert info.fps == pytest.approx(30.0)


def test_constant_rate_times(video):
    """OpenCV's mp4v writer at 30 fps: the timestamps are k / 30, nothing dropped, no warning."""
    ft = frame_times(video)
    assert ft.source == "container" and ft.n_frames == N
    np.testing.assert_allclose(ft.times_s, np.arange(N) / 30.0, rtol=0, atol=1e-6)
    s = ft.summary()
    assert (s["dropped"], s["duplicated"], s["vfr"]) == (0, 0, False)
    assert s["median_interval_s"] == pytest.approx(1 / 30) and s["max_gap_s"] == pytest.approx(1 / 30)
    assert frame_time_warnings(s, video) == []


def test_frames_are_yuv_windows(decoded):
    yuv, bgr = decoded
    assert len(yuv) == len(bgr) == N
    f = yuv[0]
    assert isinstance(f, YUVFrame) and f.shape == (H, W, 3) and f.ndim == 3
    c = f[11:50, 7:90]  # odd bounds: the chroma samples are cut around them
    assert c.shape == (39, 83, 3) and c.origin == (7, 11)
    assert f[90:200, 150:400].shape == (6, 10, 3)  # clipped to the frame like an ndarray
    assert c[3:10, 5:20].origin == (12, 14)


@pytest.mark.parametrize(
    "window", [(slice(None), slice(None)), (slice(11, 50), slice(7, 90)), (slice(20, 61), slice(30, 75))]
)
def test_channels_match_ffmpeg_bgr(decoded, window):
    """The opponent channel from the chroma planes and the grey from Y agree with the same channels
    computed from FFmpeg's BGR conversion of the frame (rounding, and clipping of R or B, differ)."""
    yuv, bgr = decoded
    for k in (0, 13, 39):
        f, b = yuv[k][window], bgr[k][window]
        o1, o2 = vehicle_channel(f).astype(int), vehicle_channel(b).astype(int)
        assert o1.shape == o2.shape == b.shape[:2]
        d = np.abs(o1 - o2)
        assert d.mean() < 0.6 and np.percentile(d, 99) <= 3
        g1, g2 = to_gray(f).astype(int), to_gray(b).astype(int)
        dg = g1 - g2
        assert abs(dg.mean()) < 2.5 and np.percentile(np.abs(dg), 99) <= 4
        assert np.array_equal(vehicle_channel(f, "luma"), to_gray(f))
    # the disc is bright in the opponent channel, the glare is not
    o = vehicle_channel(yuv[0])
    assert o[40, 30] > o[60, 100] + 40 and abs(int(o[30, 120]) - 128) < 20


def test_unknown_channel(decoded):
    with pytest.raises(ValueError, match="opponent"):
        decoded[0][0].channel("infrared")


def test_seek_start_equals_sequential(video, decoded):
    yuv, _ = decoded
    for start in (5, 12, 30):
        a = list(VideoFrames(video, start_frame=start, count=4))
        b = list(VideoFrames(video, start_frame=start, count=4, seek=False))
        assert len(a) == len(b) == 4
        assert all(_same(x, y) for x, y in zip(a, b))
        assert all(_same(x, yuv[start + i]) for i, x in enumerate(a))
    assert not _same(yuv[5], yuv[6])


def test_samples_spread_over_the_video(video, decoded):
    yuv, _ = decoded
    frames, idx = sample_frames(video, N, 8)
    assert len(frames) == len(idx) >= 6
    assert idx[0] == 0 and idx[-1] >= N - 6
    target = np.linspace(0, N - 1, 8)
    assert np.all(np.min(np.abs(idx[:, None] - target[None, :]), axis=0) <= (N - 1) / 7 / 4 + 0.5)
    assert all(_same(f, yuv[i]) for f, i in zip(frames, idx))


@pytest.mark.parametrize("damage", ["truncated", "garbage", "missing"])
def test_bad_files_give_one_clear_error(video, tmp_path, damage):
    bad = tmp_path / "bad.mp4"
    if damage == "truncated":
        bad.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    elif damage == "garbage":
        bad.write_bytes(b"\x00garbage" * 3000)
    with pytest.raises(ValueError, match="bad.mp4"):
        probe_video(bad)
    with pytest.raises(ValueError, match="bad.mp4"):
        frame_times(bad)
    if damage != "missing":
        with pytest.raises(ValueError, match="bad.mp4"):
            list(read_frames(bad))
