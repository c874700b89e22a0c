"""odin_id.video.frames' frame times (frame_times, FrameTimes.summary, frame_time_warnings) and seeks at a
variable frame rate: against the timestamps the test writes itself with PyAV (libx264, libx265), and
frames identified by the frame number they carry as a block pattern, read back from the pixels (not from
the reader's numbering)."""

from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest

import odin_id.video.frames as vf
from odin_id.video.frames import FrameTimes, VideoFrames, frame_time_warnings, frame_times, sample_frames
from odin_id.video.parts import _part_reader, segment_bounds

W, H = 128, 64
BITS = 16  # frame numbers drawn as 8 x 2 blocks of 16 x 32 px, black or white
TB = Fraction(1, 90000)


def _image(k):
    """Frame number `k` as a block pattern (RGB)."""
    bits = (k >> np.arange(BITS)) & 1
    blocks = (bits.reshape(2, 8) * 235 + 10).astype(np.uint8)
    grey = np.kron(blocks, np.ones((32, 16), np.uint8))
    return np.repeat(grey[:, :, None], 3, axis=2)


def _number(frame):
    """The frame number a decoded frame (YUVFrame or BGR ndarray) carries."""
    grey = np.asarray(frame.gray() if hasattr(frame, "gray") else frame, np.float64)
    grey = grey.mean(axis=2) if grey.ndim == 3 else grey
    means = grey.reshape(2, 32, 8, 16).mean(axis=(1, 3)).reshape(-1)
    return int(np.sum((means > 128).astype(int) << np.arange(BITS)))


def _numbers(frames):
    return [_number(f) for f in frames]


def _write(path, pts, codec="libx264", fmt=None, options=None, mux_pts=None):
    """Encode frames 0..len(pts)-1 with the given presentation timestamps [1/90000 s]; `mux_pts` maps an
    encoded timestamp to the one the packet is stored with (a repeated timestamp)."""
    if codec not in av.codecs_available:
        pytest.skip(f"PyAV's FFmpeg has no {codec}")
    out = av.open(str(path), "w", format=fmt)
    s = out.add_stream(codec, rate=30)
    s.width, s.height, s.pix_fmt = W, H, "yuv420p"
    s.time_base = TB
    s.codec_context.time_base = TB
    s.options = options or {}

    def mux(packets):
        for p in packets:
            if mux_pts and p.pts in mux_pts:
                p.pts = p.dts = mux_pts[p.pts]
            out.mux(p)

    for k, t in enumerate(pts):
        f = av.VideoFrame.from_ndarray(_image(k), format="rgb24")
        f.pts, f.time_base = int(t), TB
        mux(s.encode(f))
    mux(s.encode())
    out.close()
    return path


def _vfr_pts():
    """Nominal 30 fps (3000 ticks) with 1, 2 and 1 frames missing, a stretch at 24 fps, a non-zero start."""
    steps = [3000] * 5 + [6000] + [3000] * 3 + [9000] + [3000] * 2  # frames 1..12
    steps += [3750] * 23  # frames 13..35 at 24 fps
    steps += [3000] * 10 + [6000] + [3000] * 13  # frames 36..59
    return 9000 + np.concatenate([[0], np.cumsum(steps)])


X264 = {"x264-params": "keyint=12:min-keyint=12:scenecut=0:bframes=2:log-level=none", "qp": "10"}


@pytest.fixture(scope="module")
def vfr(tmp_path_factory):
    """An MP4 (libx264, B-frames, a keyframe every 12) at a variable frame rate with dropped frames."""
    pts = _vfr_pts()
    return _write(tmp_path_factory.mktemp("vfr") / "vfr.mp4", pts, options=X264), pts


def test_times_are_the_written_timestamps(vfr):
    path, pts = vfr
    ft = frame_times(path)
    truth = (pts - pts[0]) * float(TB)
    assert ft.source == "container" and ft.n_frames == pts.size
    np.testing.assert_allclose(ft.times_s, truth, rtol=0, atol=1e-6)
    assert ft.fps == pytest.approx(30.0)
    # decoded in presentation order: decoded frame k is written frame k, at the k-th sorted packet time
    assert _numbers(vf.read_frames(path, bgr=True)) == list(range(pts.size))
    c = av.open(str(path))
    try:
        stored = [p.pts for p in c.demux(video=0) if p.size]
        c.seek(0)
        decoded_pts = [f.pts for f in c.decode(video=0)]
    finally:
        c.close()
    assert stored != sorted(stored), "B-frames: the packets are stored out of presentation order"
    assert decoded_pts == ft.pts.tolist()  # the packets' sorted PTS are the decoder's


def test_summary_counts_the_missing_frames(vfr):
    path, _ = vfr
    s = frame_times(path).summary()
    assert s["frames"] == 60 and s["dropped"] == 4 and s["duplicated"] == 0
    assert s["median_interval_s"] == pytest.approx(1 / 30, abs=1e-9)
    assert s["max_gap_s"] == pytest.approx(3 / 30, abs=1e-9)
    assert s["vfr"] is True and s["frame_times"] == "container"
    w = frame_time_warnings(s, path)
    assert [x["code"] for x in w] == ["frames-dropped"]
    assert "4 frames dropped" in w[0]["message"] and "vfr.mp4" in w[0]["message"]


@pytest.fixture
def opens(monkeypatch):
    """How often the video is opened (a seek that falls back to decoding from the start opens it twice)."""
    calls = []
    real = vf._open

    def counted(*a, **k):
        calls.append(a[0])
        return real(*a, **k)

    monkeypatch.setattr(vf, "_open", counted)
    return calls


def test_seeks_land_on_the_frame_at_any_rate(vfr, opens):
    """Every start frame (after gaps, in the 24 fps stretch) is reached by one seek, and is that frame."""
    path, pts = vfr
    frame_times(path)  # the table, read once
    for start in range(1, pts.size):
        opens.clear()
        got = _numbers(VideoFrames(path, start_frame=start, count=3, bgr=True))
        assert got == list(range(start, min(start + 3, pts.size)))
        assert len(opens) == 1, f"start {start}: the seek was not used"


def test_parts_reader_seeks_to_its_part(vfr):
    """The parts of :func:`segment_bounds`, read as :mod:`odin_id.video.parts` reads them: the second part
    starts inside the 24 fps stretch, by a seek; the frames and their times are the written ones."""
    path, pts = vfr
    ft = frame_times(path)
    bounds = segment_bounds(pts.size, ft.fps, 2, min_s=0.5)
    assert len(bounds) == 2
    (a0, a1), (b0, _) = bounds
    assert a1 == b0 and 13 <= b0 <= 35
    first = _numbers(_part_reader(path, a0, a1, 4))
    second = _numbers(_part_reader(path, b0, None, 4))
    assert first == list(range(a0, a1 + 1))  # and the next part's first frame
    assert second == list(range(b0, pts.size))
    np.testing.assert_allclose(ft.times_s[second], (pts[second] - pts[0]) * float(TB), rtol=0, atol=1e-6)


def test_samples_are_the_frames_they_say(vfr):
    path, pts = vfr
    for announced in (pts.size, 10**6):  # a frame count from the container, or none
        frames, idx = sample_frames(path, announced, 6)
        assert len(idx) >= 5 and idx[0] == 0 and idx[-1] >= pts.size - 12
        assert _numbers(frames) == idx.tolist()


def test_repeated_timestamp(tmp_path, opens):
    """An MKV (1 ms ticks) with one timestamp stored twice and one frame missing: one duplicated and one
    dropped frame; seeks to either of the two frames land on it."""
    pts = np.arange(20) * 3000  # encoded: strictly increasing
    stored = pts.copy()
    stored[10:] -= 3000  # frame 10 is stored at frame 9's time, and the frames after it follow on
    stored[15:] += 3000  # frame 15 follows a gap of two intervals
    x264 = X264["x264-params"].replace("keyint=12:min-keyint=12", "keyint=6:min-keyint=6")
    mux = dict(zip(pts.tolist(), stored.tolist()))
    path = _write(
        tmp_path / "dup.mkv",
        pts,
        options={**X264, "x264-params": x264.replace("bframes=2", "bframes=0")},
        mux_pts=mux,
    )
    truth = stored * float(TB)
    ft = frame_times(path)
    np.testing.assert_allclose(ft.times_s, truth - truth[0], rtol=0, atol=float(ft.time_base) + 1e-9)
    s = ft.summary()
    assert (s["frames"], s["dropped"], s["duplicated"], s["vfr"]) == (20, 1, 1, True)
    assert _numbers(vf.read_frames(path, bgr=True)) == list(range(20))
    for start in (8, 9, 10, 11, 15):
        opens.clear()
        assert _numbers(VideoFrames(path, start_frame=start, count=2, bgr=True)) == [start, start + 1]
        assert len(opens) == 1
    codes = [w["code"] for w in frame_time_warnings(s, path)]
    assert codes == ["frames-dropped"]


@pytest.mark.parametrize("codec,fmt", [("libx264", "h264"), ("libx265", "hevc")])
def test_raw_stream_gets_nominal_times(tmp_path, codec, fmt):
    """A raw elementary stream stores no timestamps (the gap written here is lost): the times are k / fps
    with the given rate, flagged, and the frames are still the right ones after a start frame."""
    pts = np.arange(16) * 3000
    pts[8:] += 3000
    opts = (
        {"x264-params": "keyint=5:log-level=none"}
        if codec == "libx264"
        else {"x265-params": "log-level=none"}
    )
    path = _write(tmp_path / f"clip.{fmt}", pts, codec=codec, fmt=fmt, options=opts)
    ft = frame_times(path, fps=30.0)
    assert ft.source == "nominal-fps" and ft.pts is None
    np.testing.assert_array_equal(ft.times_s, np.arange(16) / 30.0)
    assert frame_times(path).fps == pytest.approx(vf.probe_video(path).fps)  # no rate given: the stream's
    s = ft.summary()
    assert s["frame_times"] == "nominal-fps" and s["dropped"] is None and s["vfr"] is None
    assert [w["code"] for w in frame_time_warnings(s, path)] == ["frame-times-invented"]
    assert _numbers(vf.read_frames(path, bgr=True)) == list(range(16))
    assert _numbers(VideoFrames(path, start_frame=9, count=3, bgr=True)) == [9, 10, 11]


def _times(pts, tb):
    pts = np.asarray(pts, np.int64)
    return FrameTimes(Path("x.mp4"), (pts - pts[0]) * float(tb), "container", 30.0, pts, tb)


def test_summary_of_hand_made_timestamps():
    """Hand-counted: 1 ms ticks, gaps of 67 and 100 ms at a 33 ms interval, one repeat."""
    s = _times([0, 33, 67, 100, 167, 200, 200, 233, 333], Fraction(1, 1000)).summary()
    assert (s["dropped"], s["duplicated"], s["vfr"]) == (3, 1, True)
    assert s["median_interval_s"] == pytest.approx(0.033) and s["max_gap_s"] == pytest.approx(0.1)
    # 30 fps rounded to whole milliseconds (33, 34, 33, ...): constant rate, nothing dropped
    even = _times(np.round(np.arange(300) * 1000 / 30), Fraction(1, 1000)).summary()
    assert (even["dropped"], even["duplicated"], even["vfr"]) == (0, 0, False)
    assert frame_time_warnings(even, "x.mp4") == []
