"""Reading videos: the one reader of the toolkit (PyAV), handing over frames as their YUV planes.

The standard calls::

    info = probe_video("RUN/video.mp4")             # VideoInfo: width, height, fps, frame_count
    ft = frame_times("RUN/video.mp4")               # FrameTimes: times_s[k] of frame k [s], from the PTS
    ft.summary()                                    # dropped / duplicated frames, vfr (track.json)
    for frame in read_frames("RUN/video.mp4"):      # YUVFrame (planar YUV) or an ndarray (other formats)
        grey = frame.gray()                         # [grey level], (H, W) uint8
        crop = frame[100:180, 200:280]              # a YUVFrame window: no pixel is converted
        opp = crop.channel("opponent")              # 128 + (R - B) / 2 of the window only
    frames, idx = sample_frames(path, n_frames, 15) # background samples: one seek and ~one decode each

Why PyAV and not ``cv2.VideoCapture``
--------------------------------------
OpenCV converts every decoded frame to BGR (swscale over the whole 1280x720 frame); the tracker reads a
window of ~45x45 pixels around the vehicle once it is locked, so reading the decoder's planes as they are
costs about half the CPU per frame of cv2's read (benchmarks/RESULTS.md). A :class:`YUVFrame` keeps the decoder's planes (zero-copy views) and converts only what is asked:
the grey level of a window is OpenCV's BGR conversion's grey of that window alone (4:2:0 BT.601 video;
else Y scaled to full range), the colour-opponent channel 128 + (R - B) / 2 a linear function of the
chroma planes only (R - B does not depend on Y, :data:`COLOUR_MATRICES`), computed at the chroma's own
resolution and repeated over each chroma sample's pixels (what swscale's YUV -> BGR conversion does for
4:2:0, so the values are OpenCV's within rounding, except where OpenCV clipped R or B at 0 or 255).

Frame times
-----------
Frame k is the k-th frame the decoder outputs; its time is its presentation timestamp, video time 0 the
first frame's (:func:`frame_times`: one demux pass over the packets, no decoding). The frame rate is not
assumed constant anywhere: phones and action cameras record a variable frame rate and drop frames. Only
raw elementary streams (.h264, .hevc: :data:`RAW_FORMATS`), which store no timestamps, get k / fps, and
are flagged "nominal-fps" (:data:`FRAME_TIME_SOURCES`, :func:`frame_time_warnings`).

Seeking is keyframe-based and by timestamp: frame k is sought at its own timestamp (the k-th of the
video's sorted packet timestamps) and the frames decoded after the seek are numbered by their timestamps'
places in that table. :func:`sample_frames` takes, for each evenly spaced target, the keyframe at or
before it when that is within a quarter of the spacing (mp4v: a keyframe every 12 frames), else decodes
forward to the target. :class:`VideoFrames` starting at a frame seeks to the keyframe before it and
decodes forward. A video without timestamps is decoded from its start instead.

Frames in another pixel format (packed RGB, 4:1:0, ...) are handed over as BGR ndarrays (grey formats as
(H, W) arrays); every consumer accepts both (:func:`odin_id.video.detect.to_gray`,
:func:`odin_id.video.detect.vehicle_channel`). Any FFmpeg error (corrupt, truncated, unknown format) becomes
one ValueError naming the file.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import queue
import threading
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from odin_id.stage_warnings import stage_warning

__all__ = [
    "VideoInfo",
    "FrameTimes",
    "FRAME_TIME_SOURCES",
    "RAW_FORMATS",
    "frame_times",
    "frame_time_warnings",
    "YUVFrame",
    "VideoFrames",
    "COLOUR_MATRICES",
    "probe_video",
    "read_frames",
    "sample_frames",
    "sample_indices",
    "frame_digest",
    "CHANNELS",
    "video_writer",
]

CHANNELS = {
    "opponent": "128 + (R - B) / 2: a yellow or orange hull against blue water; white glare and the "
    "brightness of caustics hardly change it",
    "luma": "grey level: for monochrome cameras or a hull the colour of the pool",
}
"""The images the vehicle is detected in (:meth:`YUVFrame.channel`;
:func:`odin_id.video.detect.vehicle_channel` for BGR and grey frames)."""

COLOUR_MATRICES = {
    "bt601": (0.299, 0.114),
    "bt709": (0.2126, 0.0722),
}
"""Luma weights (Kr, Kb) of the YCbCr matrices: R = Y' + 2 (1 - Kr) Cr', B = Y' + 2 (1 - Kb) Cb', so
R - B = 2 (1 - Kr) Cr' - 2 (1 - Kb) Cb' whatever Y'. BT.601 unless the stream says BT.709 (FFmpeg's and
OpenCV's default for untagged video)."""

_AV_BT709 = 1  # AVColorSpace AVCOL_SPC_BT709
_AV_JPEG_RANGE = 2  # AVColorRange AVCOL_RANGE_JPEG (full range)
_PLANAR_YUV = {
    "yuv420p",
    "yuvj420p",
    "yuv422p",
    "yuvj422p",
    "yuv444p",
    "yuvj444p",
    "yuv440p",
    "yuvj440p",
    "yuv411p",
    "yuv410p",
}
_GREY = {"gray", "gray8"}


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video: size (W, H) [px], fps [frames/s], frame count (-1 unknown)."""

    path: Path
    width: int
    height: int
    fps: float
    frame_count: int


@dataclass(frozen=True)
class _Colour:
    """Conversion constants of one stream: grey LUT (Y -> full-range grey level), the opponent weights, and
    whether OpenCV's YUV -> BGR conversion (BT.601, limited range) is the stream's."""

    lut: np.ndarray
    w_cr: float
    w_cb: float
    bias: float
    opencv_bgr: bool


def _colour(colorspace, full_range):
    kr, kb = COLOUR_MATRICES["bt709" if colorspace == _AV_BT709 else "bt601"]
    y = np.arange(256, dtype=np.float64)
    if full_range:
        lut, c = y, 1.0
    else:  # limited ("TV") range: Y 16..235, Cb/Cr 16..240 around 128
        lut, c = (y - 16.0) * 255.0 / 219.0, 255.0 / 224.0
    # 128 + (R - B) / 2 = 128 + (1 - Kr) c (Cr - 128) - (1 - Kb) c (Cb - 128)
    w_cr, w_cb = (1.0 - kr) * c, -(1.0 - kb) * c
    return _Colour(
        np.clip(np.rint(lut), 0, 255).astype(np.uint8),
        w_cr,
        w_cb,
        128.0 - 128.0 * (w_cr + w_cb),
        colorspace != _AV_BT709 and not full_range,
    )


class YUVFrame:
    """A decoded planar-YUV frame, or a rectangular window of one; converts only what is asked.

    Behaves like an (H, W, 3) image for the tracker: ``shape``, ``ndim`` (3) and slicing with two slices
    (``frame[y0:y1, x0:x1]``, clipped to the frame like an ndarray's) give another window of the same
    planes. Nothing is converted until :meth:`gray` or :meth:`channel` is called.

    Parameters
    ----------
    y, u, v : ndarray (uint8)
        The whole frame's planes: Y (H, W) and the chroma planes (H / sy, W / sx).
    colour : _Colour
        The stream's conversion constants.
    window : (x0, y0, w, h), optional
        The part of the frame this object stands for [px] (default: all of it).
    """

    __slots__ = ("_y", "_u", "_v", "_colour", "_x0", "_y0", "_w", "_h", "_sx", "_sy")
    ndim = 3

    def __init__(self, y, u, v, colour, window=None):
        self._y, self._u, self._v, self._colour = y, u, v, colour
        H, W = y.shape
        self._sx = max(1, W // u.shape[1]) if u.shape[1] else 1
        self._sy = max(1, H // u.shape[0]) if u.shape[0] else 1
        self._x0, self._y0, self._w, self._h = window if window is not None else (0, 0, W, H)

    @property
    def shape(self):
        return self._h, self._w, 3

    @property
    def origin(self):
        """Full-frame pixel (x, y) of this window's first pixel."""
        return self._x0, self._y0

    def __getitem__(self, key):
        if not (isinstance(key, tuple) and len(key) == 2 and all(isinstance(k, slice) for k in key)):
            raise TypeError("a YUVFrame is cut with two slices: frame[y0:y1, x0:x1]")
        ys, xs = key
        if (ys.step or 1) != 1 or (xs.step or 1) != 1:
            raise TypeError("a YUVFrame window cannot have a step")
        r0, r1, _ = ys.indices(self._h)
        c0, c1, _ = xs.indices(self._w)
        return YUVFrame(
            self._y,
            self._u,
            self._v,
            self._colour,
            (self._x0 + c0, self._y0 + r0, max(c1 - c0, 0), max(r1 - r0, 0)),
        )

    def luma(self):
        """The Y plane of the window as decoded (a view, uint8 (h, w))."""
        return self._y[self._y0 : self._y0 + self._h, self._x0 : self._x0 + self._w]

    def gray(self):
        """Grey level [0..255] of the window, uint8 (h, w): the grey (``COLOR_BGR2GRAY``) of the window's BGR.

        4:2:0 BT.601 limited-range video (mp4v, most cameras' H.264): the window, widened to even bounds,
        is converted by OpenCV (``COLOR_YUV2BGR_I420``), so the colours are clipped to 0..255 before the
        grey is taken, as in the frames cv2.VideoCapture gave (a saturated yellow hull's blue is 0: its grey
        is above its luma; on the example plan run this kept 0.5 % more frames' headings than the luma).
        Other video: Y scaled to full range.
        """
        c = self._colour
        if not (c.opencv_bgr and self._sx == 2 and self._sy == 2) or self._w == 0 or self._h == 0:
            return cv2.LUT(self.luma(), c.lut)
        x0, y0 = self._x0 & ~1, self._y0 & ~1
        x1, y1 = self._x0 + self._w, self._y0 + self._h
        x1, y1 = min(x1 + (x1 & 1), self._y.shape[1]), min(y1 + (y1 & 1), self._y.shape[0])
        w, h = x1 - x0, y1 - y0
        if (w | h) & 1:  # an odd frame size: its last row or column has no chroma pair
            return cv2.LUT(self.luma(), c.lut)
        buf = np.empty((h * 3 // 2, w), np.uint8)
        buf[:h] = self._y[y0:y1, x0:x1]
        q = h * w // 4
        flat = buf[h:].reshape(-1)
        flat[:q] = self._u[y0 // 2 : y1 // 2, x0 // 2 : x1 // 2].reshape(-1)
        flat[q:] = self._v[y0 // 2 : y1 // 2, x0 // 2 : x1 // 2].reshape(-1)
        g = cv2.cvtColor(cv2.cvtColor(buf, cv2.COLOR_YUV2BGR_I420), cv2.COLOR_BGR2GRAY)
        return g[self._y0 - y0 : self._y0 - y0 + self._h, self._x0 - x0 : self._x0 - x0 + self._w]

    def _chroma(self):
        """The chroma planes' samples covering the window, and the window's offset inside their pixels."""
        sx, sy = self._sx, self._sy
        cx0, cy0 = self._x0 // sx, self._y0 // sy
        cx1, cy1 = -(-(self._x0 + self._w) // sx), -(-(self._y0 + self._h) // sy)
        return (
            self._u[cy0:cy1, cx0:cx1],
            self._v[cy0:cy1, cx0:cx1],
            self._x0 - cx0 * sx,
            self._y0 - cy0 * sy,
        )

    def _full(self, half, dx, dy):
        """A chroma-resolution image repeated over each sample's pixels and cut to the window."""
        sx, sy = self._sx, self._sy
        if sx > 1 or sy > 1:
            half = cv2.resize(half, (half.shape[1] * sx, half.shape[0] * sy), interpolation=cv2.INTER_NEAREST)
        return half[dy : dy + self._h, dx : dx + self._w]

    def channel(self, name="opponent"):
        """The detection channel of the window (:data:`CHANNELS`), uint8 (h, w).

        "opponent": 128 + (R - B) / 2 from the chroma planes alone (:data:`COLOUR_MATRICES`), saturated to
        0..255; "luma": :meth:`gray`.
        """
        if name == "luma":
            return self.gray()
        if name != "opponent":
            raise ValueError(f"unknown detection channel {name!r}; valid: {', '.join(CHANNELS)}")
        u, v, dx, dy = self._chroma()
        c = self._colour
        return self._full(cv2.addWeighted(v, c.w_cr, u, c.w_cb, c.bias), dx, dy)

    def planes(self):
        """(Y, U, V) of the window (views; the chroma planes at their own resolution)."""
        u, v, _, _ = self._chroma()
        return self.luma(), u, v


def frame_digest(frame):
    """A digest (bytes) of a decoded frame's pixels (YUVFrame planes or ndarray): equal digests, equal frames."""
    h = hashlib.blake2b(digest_size=16)
    parts = frame.planes() if isinstance(frame, YUVFrame) else (frame,)
    for p in parts:
        h.update(repr(p.shape).encode())
        h.update(np.ascontiguousarray(p).data)
    return h.digest()


# -- opening and decoding --------------------------------------------------------------------------------


def _av():
    import av  # deferred: `odin --help` and the commands that read no video do not load FFmpeg

    return av


def _open(path, threads=None):
    """(container, video stream) of `path`; `threads`: FFmpeg's decoding threads (None or 0: FFmpeg's choice
    for the machine; 1: none). Raises ValueError for a file FFmpeg cannot open or without video."""
    av = _av()
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as exc:
        raise ValueError(
            f"video file {str(path)!r} cannot be opened (corrupt, truncated or an unknown format: "
            f"{_short(exc)})"
        ) from None
    if not container.streams.video:
        container.close()
        raise ValueError(f"video file {str(path)!r} has no video stream")
    stream = container.streams.video[0]
    if threads != 1:
        stream.thread_type = "AUTO"
        stream.thread_count = int(threads or 0)
    return container, stream


def _short(exc):
    return " ".join(str(exc).split())[:200]


def _stream_fps(stream):
    for rate in (stream.average_rate, stream.guessed_rate, stream.base_rate):
        if rate:
            f = float(rate)
            if f > 0 and math.isfinite(f):
                return f
    return 0.0


class _Table:
    """Frame index <-> timestamp of a video, from its packets' presentation timestamps (demux only).

    Attributes
    ----------
    pts : ndarray of int64 or None
        The timestamps [time_base ticks] of the frames in presentation order (the video packets' PTS,
        sorted), None when they are invented or missing (:data:`RAW_FORMATS`, or a packet without PTS).
    frames : int
        Video packets that hold a frame (the decoder outputs one frame per packet).
    time_base : Fraction
    stream_fps : float
        The stream's frame rate (0.0: none).
    format_name : str
        FFmpeg's container format.
    """

    __slots__ = ("pts", "frames", "time_base", "stream_fps", "format_name")

    def __init__(self, pts, frames, time_base, stream_fps, format_name):
        self.pts, self.frames, self.time_base = pts, frames, time_base
        self.stream_fps, self.format_name = stream_fps, format_name

    def index(self, pts):
        """The index of the first frame with timestamp `pts`, or None (no table, or not a frame's)."""
        if self.pts is None or pts is None:
            return None
        i = int(np.searchsorted(self.pts, pts))
        return i if i < self.pts.size and self.pts[i] == pts else None


def _table(path):
    """The :class:`_Table` of a video file (cached while the file is unchanged)."""
    try:
        st = os.stat(path)
    except OSError:
        raise ValueError(f"video file {str(path)!r} not found") from None
    return _read_table(str(path), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=8)
def _read_table(path, size, mtime_ns):
    av = _av()
    container, stream = _open(path, threads=1)
    try:
        tb = stream.time_base
        pts, missing = [], 0
        try:
            for packet in container.demux(stream):
                if packet.size == 0 or packet.is_discard:  # the demuxer's end marker; edit-list cuts
                    continue
                if packet.pts is None:
                    missing += 1
                else:
                    pts.append(packet.pts)
        except av.FFmpegError:
            pass  # a damaged tail: the frames before it (the decoder stops there too)
        fmt = container.format.name
        fps = _stream_fps(stream)
    finally:
        container.close()
    n = len(pts) + missing
    table = None
    if fmt not in RAW_FORMATS and not missing and tb and pts:
        table = np.sort(np.array(pts, dtype=np.int64))
        table.flags.writeable = False
    return _Table(table, n, Fraction(tb) if tb else Fraction(1, 1), fps, fmt)


def _frame_index(frame, table):
    """The frame index of a decoded frame from its timestamp (None: no timestamp, or not in the table)."""
    return table.index(frame.pts)


def _convert(frame, colour_cache, bgr=False):
    """A decoded av.VideoFrame as a YUVFrame (planar YUV) or an ndarray (BGR; grey formats (H, W))."""
    name = frame.format.name
    if bgr or (name not in _PLANAR_YUV and name not in _GREY):
        return frame.to_ndarray(format="bgr24")
    planes = [
        np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, : p.width] for p in frame.planes[:3]
    ]
    if name in _GREY:
        return planes[0]
    key = (frame.colorspace, frame.color_range == _AV_JPEG_RANGE or name.startswith("yuvj"))
    if key not in colour_cache:
        colour_cache[key] = _colour(*key)
    return YUVFrame(planes[0], planes[1], planes[2], colour_cache[key])


def probe_video(path, fps_fallback=None):
    """Open a video and read its size, frame rate and frame count.

    The frame count is the container's (or its duration times the frame rate when it gives none, as
    OpenCV reports it); -1 when neither is known.

    Raises
    ------
    ValueError
        The file is missing or FFmpeg cannot decode its first frame.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"video file {str(path)!r} not found")
    av = _av()
    container, stream = _open(path, threads=1)
    try:
        try:
            first = next(container.decode(stream), None)
        except av.FFmpegError as exc:
            raise ValueError(
                f"video file {str(path)!r}: no frame can be decoded (corrupt or empty: {_short(exc)})"
            ) from None
        if first is None:
            raise ValueError(f"video file {str(path)!r}: no frame can be decoded (corrupt or empty)")
        fps = _stream_fps(stream)
        n = int(stream.frames or 0)
        if n <= 0 and fps > 0:
            dur = (
                float(stream.duration * stream.time_base)
                if stream.duration and stream.time_base
                else (container.duration or 0) / 1e6
            )
            n = int(round(dur * fps)) if dur > 0 else -1
        width, height = first.width, first.height
    finally:
        container.close()
    if not (fps > 0 and math.isfinite(fps)):
        if fps_fallback is None:
            raise ValueError(
                f"video file {str(path)!r} has no frame rate; give `video.fps` in experiment.toml"
            )
        fps = float(fps_fallback)
    return VideoInfo(path, width, height, fps, n if n > 0 else -1)


RAW_FORMATS = {"h264": "H.264", "hevc": "HEVC"}
"""FFmpeg's demuxers of raw elementary streams (.h264, .264, .hevc, .265): no timestamps are stored, FFmpeg
numbers the frames at a nominal rate (its own default 25 fps unless told)."""

FRAME_TIME_SOURCES = {
    "container": "each frame's presentation timestamp in the container",
    "nominal-fps": "k / fps: the video has no timestamps (a raw stream, or packets without one)",
}
"""Where :func:`frame_times` takes the frame times from (track.json's ``frame_times``)."""


@dataclass(frozen=True)
class FrameTimes:
    """The time of every frame of a video, in the order the decoder outputs them (presentation order).

    Video time 0 is the first frame's presentation timestamp: frame k was taken ``times_s[k]`` after
    frame 0, whatever the frame rate did in between (phones and action cameras record a variable frame
    rate and drop frames).

    Attributes
    ----------
    path : Path
    times_s : ndarray (n,)
        Video time of each frame [s]: (PTS_k - PTS_0) * time_base; k / fps when ``source`` is
        "nominal-fps".
    source : str
        A key of :data:`FRAME_TIME_SOURCES`.
    fps : float
        The nominal frame rate [frames/s]: 1 / the median frame interval of the timestamps, or the rate the
        times were made with.
    pts : ndarray of int64 (n,) or None
        The frames' timestamps [time_base ticks], sorted; None for invented times.
    time_base : Fraction
        [s] per timestamp tick.
    """

    path: Path
    times_s: np.ndarray
    source: str
    fps: float
    pts: np.ndarray | None
    time_base: Fraction

    @property
    def n_frames(self):
        return int(self.times_s.size)

    def of_frames(self, n):
        """The times [s] of the first `n` decoded frames.

        Raises
        ------
        ValueError
            More frames were decoded than the video's packets hold.
        """
        if n > self.n_frames:
            raise ValueError(
                f"video file {str(self.path)!r}: {n} frames decoded but its packets hold {self.n_frames}; "
                "the frame times cannot be matched to the frames"
            )
        return self.times_s[:n]

    def summary(self):
        """Dropped and duplicated frames, from the timestamps (track.json's video timing).

        The nominal frame interval is the median of the positive timestamp differences; a difference over
        1.5 intervals is a gap of round(difference / interval) - 1 dropped frames; a difference of zero (two
        frames with one timestamp) a duplicated frame. ``vfr``: some interval differs from the nominal one
        by more than 1 % (and more than a tick): a change of rate, a drop or a duplicate. For invented times
        (``frame_times`` "nominal-fps") nothing can be told: dropped, duplicated and vfr are None.

        Returns
        -------
        dict: frames, dropped, duplicated, median_interval_s, max_gap_s, vfr, frame_times (the source).
        """
        n = self.n_frames
        out = {
            "frames": n,
            "dropped": None,
            "duplicated": None,
            "median_interval_s": 1.0 / self.fps if self.fps > 0 else None,
            "max_gap_s": 1.0 / self.fps if self.fps > 0 and n > 1 else None,
            "vfr": None,
            "frame_times": self.source,
        }
        if self.pts is None:
            return out
        d = np.diff(self.pts)
        step = d[d > 0]
        out.update(dropped=0, duplicated=int(np.sum(d <= 0)), vfr=bool(np.any(d <= 0)))
        if step.size == 0:
            out.update(median_interval_s=None, max_gap_s=None)
            return out
        tb = float(self.time_base)
        med = float(np.median(step))
        gaps = step[step > 1.5 * med]
        off = np.abs(step - med) > max(1.0, 0.01 * med)
        out.update(
            dropped=int(np.sum(np.rint(gaps / med) - 1)),
            median_interval_s=med * tb,
            max_gap_s=float(step.max()) * tb,
            vfr=bool(out["vfr"] or np.any(off)),
        )
        return out


def frame_times(path, fps=None):
    """The time of every frame of a video (:class:`FrameTimes`), from one demux pass (no decoding).

    The video packets' presentation timestamps, sorted, are the frames' in the order the decoder outputs
    them (B-frames are stored out of order, decoded frames come out in presentation order); packets the
    demuxer marks as discarded (cut by an MP4 edit list) hold no frame that is output and are left out.
    Raw elementary streams (:data:`RAW_FORMATS`) and videos with a packet without timestamp get the times
    k / fps instead, and say so (``source`` "nominal-fps").

    Parameters
    ----------
    path : str or Path
    fps : float, optional
        The frame rate of a video without timestamps (experiment.toml ``video.fps``); default: the
        stream's (for a raw stream FFmpeg's guess, 25 unless the stream says otherwise).

    Raises
    ------
    ValueError
        The file is missing or cannot be opened, has no frame, or has no timestamps and no frame rate.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"video file {str(path)!r} not found")
    table = _table(path)
    if table.frames == 0:
        raise ValueError(f"video file {str(path)!r}: no video packet (corrupt or empty)")
    if table.pts is not None:
        times = (table.pts - table.pts[0]).astype(np.float64) * float(table.time_base)
        step = np.diff(table.pts)
        step = step[step > 0]
        rate = 1.0 / (float(np.median(step)) * float(table.time_base)) if step.size else table.stream_fps
        return FrameTimes(path, _frozen(times), "container", rate, table.pts, table.time_base)
    rate = float(fps) if fps else table.stream_fps
    if not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"video file {str(path)!r} has no timestamps and no frame rate; give `video.fps`")
    times = np.arange(table.frames) / rate
    return FrameTimes(path, _frozen(times), "nominal-fps", rate, None, table.time_base)


def _frozen(a):
    a.flags.writeable = False
    return a


def frame_time_warnings(summary, path):
    """The track stage's warnings about a video's frame times (:meth:`FrameTimes.summary`).

    ``frame-times-invented``: no timestamps, the times are k / fps; ``frames-dropped``: the timestamps
    show dropped or duplicated frames.
    """
    name = Path(path).name
    out = []
    if summary["frame_times"] == "nominal-fps":
        fps = 1.0 / summary["median_interval_s"] if summary["median_interval_s"] else float("nan")
        out.append(
            stage_warning(
                "frame-times-invented",
                f"video file {name!r} has no timestamps (a raw stream): frame k is taken at k / {fps:g} s, "
                "so a dropped frame shifts every later one; record into a container (MP4, MOV, MKV), or "
                "check `video.fps` in experiment.toml",
            )
        )
    dropped, dup = summary["dropped"] or 0, summary["duplicated"] or 0
    if dropped or dup:
        parts = []
        if dropped:
            parts.append(f"{dropped} frames dropped (gaps up to {1e3 * summary['max_gap_s']:.0f} ms)")
        if dup:
            parts.append(f"{dup} frames with a repeated timestamp")
        med = summary["median_interval_s"]
        interval = f" of nominal interval {1e3 * med:.1f} ms" if med else ""
        out.append(
            stage_warning(
                "frames-dropped",
                f"video file {name!r}: {' and '.join(parts)} in {summary['frames']} frames{interval}; "
                "the track keeps the frames' own times, but the vehicle is not seen in the gaps (set the "
                "camera to a fixed frame rate)",
            )
        )
    return out


class VideoFrames:
    """The frames of a video, decoded in a background thread; iterate over it.

    Frames are :class:`YUVFrame` (planar YUV video, zero-copy views of the decoder's planes) or ndarrays
    (BGR; grey videos (H, W)); ``bgr=True`` gives BGR ndarrays always (FFmpeg's conversion, the pixels
    ``cv2.VideoCapture`` gives). FFmpeg releases the GIL while it decodes, so decoding runs in parallel
    with the consumer. Call :meth:`start` to begin decoding before the iteration; :meth:`close` stops
    the thread. A decoding error ends the iteration with one ValueError naming the file.

    Parameters
    ----------
    path : str or Path
    queue_size : int, default 8
        Frames decoded ahead.
    start_frame : int, default 0
        First frame to deliver.
    count : int, optional
        Deliver at most this many frames.
    seek : bool, default True
        Reach `start_frame` by seeking to the keyframe before its timestamp and decoding forward (frames
        numbered by their timestamps' places among the video's, :func:`frame_times`: right at any frame
        rate); False: by decoding every frame before it. A video without timestamps (a raw stream) is
        decoded from the start, and so is one whose seek cannot be numbered (landing after the target).
    threads : int, optional
        FFmpeg's decoding threads (None or 0: FFmpeg's choice; 1: none).
    bgr : bool, default False
        Hand over BGR ndarrays.
    nice : int, default 0
        Run the decoding thread (and FFmpeg's threads it starts) this much nicer than the caller (Linux:
        per thread; elsewhere ignored), so that the consumer, when it is the slower stage, wins the cores it
        shares with the decoder.
    """

    def __init__(
        self, path, queue_size=8, start_frame=0, count=None, seek=True, threads=None, bgr=False, nice=0
    ):
        self.path = path
        self.threads = threads
        self.queue_size = max(1, int(queue_size))
        self.start_frame = max(0, int(start_frame))
        self.count = None if count is None else int(count)
        self.seek = bool(seek)
        self.bgr = bool(bgr)
        self.nice = int(nice)
        self.frames_read = 0
        self._last_time = None  # presentation time [s] of the last frame decoded (for the error message)
        self._thread = None
        self._closed = False

    def start(self):
        """Start decoding into the queue in a thread (idempotent); returns self."""
        if self._thread is not None:
            return self
        self._q = queue.Queue(maxsize=self.queue_size)
        self._stop = threading.Event()
        self._error = []
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()
        return self

    def _put(self, item):
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.05)
                return True
            except queue.Full:
                pass
        return False

    def _work(self):
        av = _av()
        container = None
        if self.nice > 0:
            _be_nicer(self.nice)
        try:
            container, stream = _open(self.path, self.threads)
            frames = container.decode(stream)
            start = self.start_frame
            table = _table(self.path) if start > 0 and self.seek else None
            if table is not None and table.pts is not None and start < table.pts.size:
                container.seek(int(table.pts[start]), stream=stream, backward=True)
                first = _decode_to(frames, table, start)
                if first is None or first[0] != start:  # cannot tell where the seek landed: decode from 0
                    container.close()
                    container, stream = _open(self.path, self.threads)
                    frames = container.decode(stream)
                else:
                    frames, start = _chain(first[1], frames), 0
            self._deliver(frames, start)
        except (av.FFmpegError, ValueError, OSError) as exc:
            self._error.append(exc)
        finally:
            if container is not None:
                container.close()
            self._put_end()

    def _deliver(self, frames, skip):
        """Queue the frames after the first `skip`, at most `count`."""
        left = -1 if self.count is None else self.count
        colour = {}
        for k, frame in enumerate(frames):
            if left == 0 or self._stop.is_set():
                break
            self._last_time = frame.time
            if k < skip:
                continue
            if not self._put(_convert(frame, colour, self.bgr)):
                break
            left -= 1

    def _put_end(self):
        try:
            self._q.put(None, timeout=1.0) if not self._stop.is_set() else self._q.put_nowait(None)
        except queue.Full:
            pass

    def ready(self):
        """True when a decoded frame (or the end) is waiting in the queue."""
        return self._thread is not None and not self._q.empty()

    def close(self):
        """Stop the decoding thread (the video is closed by it)."""
        th = self._thread
        if th is None or self._closed:
            return
        self._closed = True
        self._stop.set()
        while th.is_alive():
            try:
                self._q.get_nowait()
            except queue.Empty:
                th.join(0.01)
        try:  # wake a consumer still waiting in another thread
            self._q.put_nowait(None)
        except queue.Full:
            pass

    def _decoding_error(self, exc):
        """One ValueError for an error of the decoding thread: ours as they are; FFmpeg's (PyAV's
        InvalidDataError is a ValueError too) naming the file, where decoding stopped and that the rest
        was not read."""
        if isinstance(exc, ValueError) and not isinstance(exc, _av().FFmpegError):
            return exc
        n = self.start_frame + self.frames_read
        if n == 0:
            where = "before its first frame"
        else:
            t = self._last_time
            at = f", at {t:.3f} s of the video" if t is not None else ""
            where = f"after frame {n - 1}{at}"
        return ValueError(
            f"video file {str(self.path)!r}: a corrupt or unreadable packet {where}; decoding stopped and "
            f"the rest of the video was not read ({_short(exc)})"
        )

    def __iter__(self):
        self.start()
        q = self._q
        try:
            while True:
                fr = q.get()
                if fr is None:
                    if self._error:
                        raise self._decoding_error(self._error[0])
                    break
                self.frames_read += 1
                yield fr
        finally:
            self.close()


def _be_nicer(n):
    """Lower the calling thread's priority by `n` nice levels (Linux; silently nothing elsewhere)."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + n))
    except (AttributeError, OSError):
        pass


def read_frames(path, queue_size=8, bgr=False):
    """The frames of a video, decoded in a background thread: ``for frame in read_frames(path)``
    (:class:`VideoFrames`; ``bgr=True``: BGR ndarrays)."""
    return VideoFrames(path, queue_size, bgr=bgr)


def sample_indices(n_frames, k):
    """Indices of `k` frames spread evenly over `n_frames` (the background samples' targets)."""
    return np.unique(np.linspace(0, max(n_frames - 1, 0), k).round().astype(int))


def sample_frames(path, n_frames, k):
    """About `k` frames spread evenly over a video, with their indices.

    For each target of :func:`sample_indices` the video is sought to the keyframe at or before it; that
    keyframe is the sample when it lies within a quarter of the targets' spacing, else the frames after it
    are decoded up to the target (long keyframe intervals). Samples landing on the same frame count once.
    A video whose frames cannot be numbered by their timestamps is read in one pass instead.

    Parameters
    ----------
    path : str or Path
    n_frames : int
        Frames in the video; at most the frames its packets hold (:func:`frame_times`). Without timestamps,
        targets beyond the end give the last frames reached.
    k : int

    Returns
    -------
    frames : list of YUVFrame or ndarray
    indices : ndarray of int
    """
    table = _table(path)
    idx = sample_indices(min(n_frames, table.frames) if table.frames else n_frames, k)
    slack = int(np.median(np.diff(idx))) // 4 if idx.size > 1 else 0
    container, stream = _open(path, threads=1)
    try:
        out = _sample_by_seeking(container, stream, idx, slack, table)
        if out is None:
            container.close()
            container, stream = _open(path, threads=1)
            out = _sample_in_order(container, stream, idx)
    finally:
        container.close()
    got = sorted(out)
    return [out[i] for i in got], np.array(got, int)


def _sample_by_seeking(container, stream, idx, slack, table):
    """{index: frame} by one seek per target (see :func:`sample_frames`), or None when the frames cannot be
    numbered (no timestamps) or a seek fails."""
    av = _av()
    if table.pts is None:
        return None
    out, colour = {}, {}
    try:
        for target in idx.tolist():
            at = min(target, table.pts.size - 1)
            container.seek(int(table.pts[at]), stream=stream, backward=True)
            got = _decode_to(container.decode(stream), table, target - slack)
            if got is None:
                return None
            out.setdefault(got[0], _convert(got[1], colour))
    except av.FFmpegError:
        return None
    return out


def _sample_in_order(container, stream, idx):
    """{index: frame} of the targets, decoding every frame up to the last (as far as the video decodes)."""
    av = _av()
    out, colour, want = {}, {}, set(idx.tolist())
    try:
        for i, frame in enumerate(container.decode(stream)):
            if i in want:
                out[i] = _convert(frame, colour)
            if i >= idx[-1]:
                break
    except av.FFmpegError:
        pass  # fewer samples: the caller says the video is unreadable
    return out


def _chain(first, rest):
    yield first
    yield from rest


def _decode_to(frames, table, first):
    """(index, frame) of the first decoded frame with index >= `first`, or None (no timestamps, or the end).

    A frame is numbered by its timestamp's place in the video's frame table (:func:`_frame_index`), so
    the numbers hold at any frame rate; a frame with the timestamp of the one before it (a duplicated
    timestamp) is the next frame."""
    i, last = None, None
    for frame in frames:
        if i is not None and frame.pts is not None and frame.pts == last:
            i += 1
        else:
            i = _frame_index(frame, table)
        if i is None:
            return None
        last = frame.pts
        if i >= first:
            return i, frame
    return None


def video_writer(path, fps, size, fourcc="mp4v", name=None, what="video"):
    """An OpenCV VideoWriter of BGR frames of `size` (width, height) to `path` (``write``, ``release``).

    Raises ValueError naming `name` (default: `path`) as the `what` when it cannot be opened."""
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, tuple(size))
    if not vw.isOpened():
        raise ValueError(f"cannot write the {what} {str(name if name is not None else path)!r} ({fourcc})")
    return vw
