"""A video tracked in consecutive parts at once, each decoded by its own reader, and the parts' tracks joined.

The standard calls::

    bounds = segment_bounds(n_frames, fps, 2)                  # [(0, 150), (150, None)]
    readers, workers = start_parts(path, bounds, q_size, threads, fps, settings, fork_context())
    px = track_segments(readers, bounds, path, q_size, bg, radius_at, kw, workers)

The parts after the first run in forked processes (:class:`odin_id.parallel.ForkedPart` running
:func:`track_part`, a plain function of its inputs), so that the tracker's Python work, not only the
decoding, runs on every core; without fork the parts' trackers are stepped in turn by this thread. Each part
acquires the vehicle afresh; a part reached by seeking is checked at its first frame against the frame the
previous part's reader decodes there.

Parts are cut by frame index. A part's reader seeks to the timestamp of the part's first frame (the video's
frame table, :func:`odin_id.video.frames.frame_times`, read once before the fork) and numbers the frames
it decodes by their timestamps, so a part starts at its frame at any frame rate; a raw stream without
timestamps is decoded from its start.
"""

from __future__ import annotations

import numpy as np

from odin_id.parallel import ForkedPart
from odin_id.video.clock import model_paths, remember_paths
from odin_id.video.frames import VideoFrames, frame_digest, frame_times
from odin_id.video.track import PixelTrack, track_pixels, track_steps

__all__ = ["segment_bounds", "start_parts", "track_part", "track_segments"]


def segment_bounds(n_expected, fps, segments, min_s=5.0):
    """Frame ranges [(start, end), ..., (start, None)] tracked in parallel: `segments` equal parts of videos
    with a known frame count of at least `min_s` per part (and 30 frames), else the whole video."""
    k = max(1, int(segments))
    if n_expected is None or k == 1 or n_expected < k * max(min_s * fps, 30):
        return [(0, None)]
    edges = [int(round(i * n_expected / k)) for i in range(k)]
    return [(edges[i], edges[i + 1] if i + 1 < k else None) for i in range(k)]


def _take(frames, n, tail):
    """The first `n` frames of an iterable; the one after them (if any) goes to `tail`."""
    for k, fr in enumerate(frames):
        if k < n:
            yield fr
        else:
            tail.append(fr)
            return


def _peek_first(frames, store):
    """All frames of an iterable; the first is also put in `store`."""
    for k, fr in enumerate(frames):
        if k == 0:
            store.append(fr)
        yield fr


def _part_reader(path, b0, b1, q_size, threads=None, nice=0, seek=True, extra=1):
    """The reader (not started) of the video's part [b0, b1) (b1 None: to the end), and of `extra` frames
    after it: the first frame of the next part, decoded by both parts' readers for the junction check."""
    return VideoFrames(
        path,
        queue_size=q_size,
        start_frame=b0,
        count=None if b1 is None else b1 - b0 + extra,
        seek=seek,
        threads=threads,
        nice=nice,
    )


def start_parts(path, bounds, q_size, threads, fps, settings, ctx=None):
    """The parts' readers, started: the parts after the first in forked processes (``ctx``, see
    :func:`odin_id.parallel.fork_context`; None: every part in this process), where each reader starts
    decoding at the fork. Returns (readers of the parts in this process, forked parts); call it before any
    thread of the caller starts."""
    if len(bounds) > 1:
        frame_times(path, fps)  # the frame table the parts' readers seek by: one demux pass, before the fork
    workers = []
    if ctx is not None:
        workers = [
            ForkedPart(
                ctx,
                track_part,
                _start_part_reader,
                (path, b0, b1, q_size, threads, settings.decoder_nice),
                what="a tracking process",
            )
            for b0, b1 in bounds[1:]
        ]
    readers = [
        _part_reader(path, b0, b1, q_size, threads, settings.decoder_nice)
        for b0, b1 in bounds[: len(bounds) - len(workers)]
    ]
    for r in readers:
        r.start()
    return readers, workers


def _start_part_reader(path, b0, b1, q_size, threads, nice):
    return _part_reader(path, b0, b1, q_size, threads, nice).start()


def track_part(reader, progress, bounds, fps, settings, bg, radius_at, clock_logs=None, track_kw=None):
    """Track one part of a video from its reader (a plain function of its inputs: a forked part runs it).

    Parameters
    ----------
    reader : iterable of frames
        The part's reader (:func:`_part_reader`: the part's frames and the first of the next part).
    progress : object with ``update(n)`` or False
    bounds : (int, int or None)
        The part's frames [b0, b1) (b1 None: to the end).
    fps, settings, bg, radius_at
        As for :func:`track_pixels`.
    clock_logs : (thrusters, params, depth), optional
        After the part, make the clock's model paths for these logs (:func:`odin_id.video.clock.model_paths`).
    track_kw : dict
        track_pixels' `mask`, `hints` and `marker_responses`.

    Returns
    -------
    (PixelTrack, digest of its first frame, digest of the extra last frame (or None), model paths ({}))
    """
    b0, b1 = bounds
    tail, head = [], []
    frames = reader if b1 is None else _take(reader, b1 - b0, tail)
    px = track_pixels(
        _peek_first(frames, head),
        0,
        bg,
        radius_at,
        fps=fps,
        settings=settings,
        progress=progress,
        **(track_kw or {}),
    )
    paths = {}
    if clock_logs is not None:  # after the part: the forked part usually ends first
        try:
            paths = model_paths(*clock_logs)
        except Exception:  # (the estimate makes them itself and reports any error)
            paths = {}
    return (
        px,
        frame_digest(head[0]) if head else None,
        frame_digest(tail[0]) if tail else None,
        paths,
    )


def track_segments(readers, bounds, path, q_size, bg, radius_at, kw, workers=(), clock_logs=None):
    """Track each segment with its own reader, and join the tracks.

    Segments with a worker (:class:`odin_id.parallel.ForkedPart` running :func:`track_part`, one per segment
    after the first; :func:`start_parts`) are tracked in their forked processes; the others (all, without workers) by generators stepped in turn by this thread,
    preferring one whose decoder has a frame ready (two Python threads would convoy on the GIL).
    A segment reached by seeking is checked at its first frame: the previous segment's reader decodes that
    frame too and the two must be identical. Where they are not (a seek that lands on another frame), the
    segment is tracked again from a reader that decodes its way there.
    """
    if len(bounds) == 1:
        return track_pixels(readers[0], 0, bg, radius_at, **kw)
    workers = list(workers)
    light = bg.without_samples() if workers else None  # what the forked parts are sent
    track_kw = {key: kw[key] for key in ("mask", "hints", "marker_responses")}
    for j, w in enumerate(workers):
        b0, b1 = bounds[len(bounds) - len(workers) + j]
        w.send(
            (b0, b1),
            kw["fps"],
            kw["settings"],
            light,
            radius_at,
            clock_logs=clock_logs if j == len(workers) - 1 else None,
            track_kw=track_kw,
        )
    local = list(range(len(bounds) - len(workers)))
    results = [None] * len(bounds)
    tails, heads = [[] for _ in bounds], [[] for _ in bounds]
    steps = {}
    for i in local:
        b0, b1 = bounds[i]
        frames = readers[i] if b1 is None else _take(readers[i], b1 - b0, tails[i])
        steps[i] = track_steps(_peek_first(frames, heads[i]), 0, bg, radius_at, **kw)
    bar = kw.get("progress")
    bar = bar if hasattr(bar, "update") else None
    seen = [0] * len(workers)
    active = list(local)
    while active:
        ready = [i for i in active if readers[i].ready()] or active[:1]
        for i in ready:
            try:
                k = next(steps[i])
            except StopIteration as done:
                results[i] = done.value
                readers[i].close()
                active.remove(i)
                continue
            if bar is not None and workers and k % 16 == 0:
                for j, w in enumerate(workers):
                    c = w.count
                    bar.update(c - seen[j])
                    seen[j] = c
    heads = [frame_digest(h[0]) if h else None for h in heads]
    tails = [frame_digest(t[0]) if t else None for t in tails]
    for j, w in enumerate(workers):
        i = len(local) + j
        results[i], heads[i], tails[i], paths = w.result()
        if paths:
            remember_paths(paths)
        if bar is not None:
            bar.update(w.count - seen[j])
    for i in range(1, len(bounds)):
        ok = tails[i - 1] is not None and tails[i - 1] == heads[i]
        if not ok and results[i - 1].n_frames == bounds[i][0] - bounds[i - 1][0]:
            b0, b1 = bounds[i]
            again = _part_reader(path, b0, b1, q_size, seek=False, extra=0)
            results[i] = track_pixels(again, 0, bg, radius_at, **{**kw, "progress": False})
        elif not ok:  # the previous segment ended early (a truncated video)
            results = results[:i]
            break
    return _join_tracks(results)


def _join_tracks(parts):
    """One PixelTrack from consecutive segments."""
    if len(parts) == 1:
        return parts[0]
    names = (
        "u_px",
        "v_px",
        "radius_px",
        "confidence",
        "lost",
        "marker_angle_rad",
        "marker_confidence",
        "pred_u_px",
        "pred_v_px",
        "gate_px",
    )
    arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in names}
    return PixelTrack(
        **arrays,
        acquisitions=sum(p.acquisitions for p in parts),
        marker_u_px=np.concatenate([p.marker_u_px for p in parts]),
        marker_v_px=np.concatenate([p.marker_v_px for p in parts]),
        marker_response=None
        if all(p.marker_response is None for p in parts)
        else [r for p in parts for r in (p.marker_response or [None] * p.n_frames)],
    )
