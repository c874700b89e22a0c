"""odin_id.video.clock's fast sums against direct evaluations: the speed correlation on the frame-interval
grid (1-D correlations) and the path fit at many offsets (frames near the window only) against loops over the
offsets written here, on random data with gaps."""

import numpy as np
import pytest

from odin_id.video.clock import _fit_residual, _fit_residuals, _lattice_sums, _speed_ncc


def _ncc_direct(taus, t_video, s_track, valid, tm, sm, min_overlap):
    """The speed correlation one offset at a time: frames valid and inside the model's span, both centred."""
    out = np.full(len(taus), np.nan)
    for i, tau in enumerate(taus):
        x = tau + t_video
        m = valid & (x >= tm[0]) & (x <= tm[-1])
        if m.sum() < min_overlap:
            continue
        a = s_track[m] - s_track[m].mean()
        b = np.interp(x[m], tm, sm)
        b = b - b.mean()
        if (a @ a) * (b @ b) > 0:
            out[i] = (a @ b) / np.sqrt((a @ a) * (b @ b))
    return out


def _case(rng, fps, n, log_start, log_s, gaps=True):
    """Frames k / fps with gaps, a track speed, and a model speed sampled at 50 Hz from `log_start`."""
    t_video = np.arange(n) / fps
    valid = rng.random(n) > 0.1
    if gaps:
        valid[n // 3 : n // 3 + n // 10] = False  # a lost stretch
    s_track = np.abs(np.cumsum(rng.normal(0.0, 0.05, n))) + rng.random(n) * 0.1
    tm = log_start + np.arange(int(log_s * 50)) / 50.0
    sm = np.abs(np.sin(tm / 3.0)) + 0.2 * rng.random(tm.size)
    return t_video, s_track, valid, tm, sm


@pytest.mark.parametrize(
    "fps, n, log_start, log_s",
    [
        (30.0, 400, 0.0, 20.0),  # frames land on the log's start
        (15.0, 250, 0.37, 12.0),  # and off it
        (30.0, 300, -2.0, 6.0),
    ],
)  # a log shorter than the video
def test_speed_correlation_on_the_frame_grid_matches_direct_sums(rng, fps, n, log_start, log_s):
    t_video, s_track, valid, tm, sm = _case(rng, fps, n, log_start, log_s)
    dt = float(np.median(np.diff(t_video)))
    span = t_video[-1] - t_video[0]
    grid = np.arange(tm[0] - span, tm[-1] + dt, dt)  # speed_offset's coarse grid
    a = np.where(valid, s_track, 0.0)
    assert _lattice_sums(grid, t_video, a, valid, tm, sm) is not None  # the correlation path is taken
    min_overlap = max(10, int(0.5 * valid.sum()))
    ref = _ncc_direct(grid, t_video, s_track, valid, tm, sm, min_overlap)
    got = _speed_ncc(grid, t_video, s_track, valid, tm, sm, min_overlap)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    assert np.isfinite(ref).sum() > 0.3 * len(grid)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    # every overlap, not only the long ones; and a window of the grid (later passes), shifted start frame
    ref = _ncc_direct(grid, t_video, s_track, valid, tm, sm, 3)
    np.testing.assert_allclose(
        _speed_ncc(grid, t_video, s_track, valid, tm, sm, 3), ref, rtol=1e-9, atol=1e-12
    )
    part = slice(len(grid) // 3, len(grid) // 3 + 40)
    np.testing.assert_allclose(
        _speed_ncc(grid[:8], t_video, s_track, valid, tm, sm, 2),  # a few frames
        _ncc_direct(grid[:8], t_video, s_track, valid, tm, sm, 2),
        rtol=1e-9,
        atol=1e-12,
    )
    away = grid[:50] - 100.0  # no frame inside
    assert not _lattice_sums(away, t_video, a, valid, tm, sm).any()
    assert np.isnan(_speed_ncc(away, t_video, s_track, valid, tm, sm, 1)).all()
    late = t_video + 0.5
    np.testing.assert_allclose(
        _speed_ncc(grid[part], late, s_track, valid, tm, sm, 10),
        _ncc_direct(grid[part], late, s_track, valid, tm, sm, 10),
        rtol=1e-9,
        atol=1e-12,
    )


def test_speed_correlation_edge_frames_counted_as_the_direct_sums_count_them(rng):
    # on speed_offset's grid a frame falls on the log's first sample (up to rounding) at many offsets:
    # the number of frames taking part must be the direct count, whichever way rounding took each
    t_video, s_track, valid, tm, sm = _case(rng, 30.0, 400, 0.0, 20.0, gaps=False)
    valid[:] = True
    dt = float(np.median(np.diff(t_video)))
    grid = np.arange(tm[0] - (t_video[-1] - t_video[0]), tm[-1] + dt, dt)
    x = grid[:, None] + t_video[None, :]
    on_edge = np.abs(x - tm[0]) < 1e-9
    assert on_edge.any(axis=1).sum() > 100
    count = ((x >= tm[0]) & (x <= tm[-1])).sum(axis=1)
    n = _lattice_sums(grid, t_video, s_track, valid, tm, sm)[0]
    np.testing.assert_array_equal(n, count)


def test_speed_correlation_on_other_grids(rng):
    t_video, s_track, valid, tm, sm = _case(rng, 30.0, 300, 0.0, 15.0)
    fine = np.arange(-0.1, 0.1 + 1e-9, 0.002) + 1.3  # the refinement's grid
    assert _lattice_sums(fine, t_video, np.where(valid, s_track, 0), valid, tm, sm) is None
    np.testing.assert_allclose(
        _speed_ncc(fine, t_video, s_track, valid, tm, sm, 10),
        _ncc_direct(fine, t_video, s_track, valid, tm, sm, 10),
        rtol=1e-9,
        atol=1e-12,
    )
    uneven = t_video + rng.uniform(0, 0.004, t_video.size)  # frames not evenly spaced
    grid = np.arange(-5.0, 5.0, 1 / 30)
    assert _lattice_sums(grid, uneven, s_track, valid, tm, sm) is None
    np.testing.assert_allclose(
        _speed_ncc(grid, uneven, s_track, valid, tm, sm, 10),
        _ncc_direct(grid, uneven, s_track, valid, tm, sm, 10),
        rtol=1e-9,
        atol=1e-12,
    )


def test_path_fit_at_many_offsets_matches_one_at_a_time(rng):
    # frames with gaps (the tracked ones), a model path at 100 Hz, a window of 5 s; offsets from where
    # the window is not covered (inf) to well inside
    t_video = np.arange(600) / 30.0
    keep = rng.random(600) > 0.15
    tz = t_video[keep]
    tm = 3.0 + np.arange(1500) / 100.0
    zm = np.cumsum(rng.normal(0, 0.01, tm.size)) + 1j * np.cumsum(rng.normal(0, 0.01, tm.size))
    z = (
        0.9 * np.exp(0.3j) * np.interp(tz + 1.2, tm, zm)
        + (2 + 3j)
        + rng.normal(0, 0.005, tz.size)
        + 1j * rng.normal(0, 0.005, tz.size)
    )
    lo, hi = 6.0, 11.0
    taus = np.arange(-16.0, 14.0, 1 / 30)
    got = _fit_residuals(taus, tz, z, tm, zm, lo, hi, block=64)
    ref = np.array([_fit_residual(tau, tz, z, tm, zm, lo, hi)[0] for tau in taus])
    np.testing.assert_array_equal(np.isinf(got), np.isinf(ref))
    assert 50 < np.isfinite(ref).sum() < len(taus)
    np.testing.assert_allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-7, atol=1e-12)
    assert abs(taus[np.argmin(got)] - 1.2) < 0.02
