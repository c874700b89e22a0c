"""The measurement channels of a run, as the fusion and the output-error fit see them.

The standard call::

    chans, meta = measurement_channels(track, depth, imu, noise)   # noise: odin_id.fusion.FusionNoise
    yb = imu_yaw_bias(meta, th, heading, noise)                     # IMU yaw bias against the heading
    chans[5], n_out = video_heading_channel(chans[5], yb["heading_offset_rad"], yb["heading_scatter_deg"])
    chans.append(imu_yaw_channel(meta, noise, yb["t_s"], yb["rad"], yb["estimated"]))

A channel is a tuple ``(axis, t (m,), z (m,), sigma (m,), is_angle, name)``: scalar measurements of
one earth-frame coordinate (axis 0..5 = x, y, z, roll, pitch, yaw, ``AXES``) at their own times with
their own noise sd; gaps are absent samples. The fusion smooths them into states; the fit compares
its simulated outputs with them.

The IMU cannot follow heading changes faster than about 6 deg/s: IMU yaw samples taken while its own
(0.5 s averaged) yaw rate is near that limit are not used, and the IMU's yaw bias/drift is estimated
against the video heading (a slowly varying offset) before its yaw is used.

`noise` is a :class:`odin_id.fusion.FusionNoise` (its sensor sd, the IMU rate limit and the bias
priors are read here).
"""

from __future__ import annotations

import numpy as np

from odin_id.model import wrap_angle
from odin_id.runs import DEPTH_COLUMNS, IMU_COLUMNS

__all__ = [
    "AXES",
    "ANGLE_CHANNELS",
    "TRACK_REQUIRED_COLUMNS",
    "measurement_channels",
    "imu_yaw_channel",
    "imu_yaw_bias",
    "video_heading_channel",
    "video_heading_gate",
    "heading_gate_deg",
    "rate_limited",
    "HEADING_AGREE_MIN",
    "HEADING_GATE_SIGMA",
    "HEADING_GATE_MIN_DEG",
]

_DEG = np.pi / 180.0
AXES = ("x", "y", "z", "roll", "pitch", "yaw")
"""Earth-frame axes of the channels, in the order of their axis index."""
ANGLE_CHANNELS = ("imu_roll", "imu_pitch", "imu_yaw", "video_heading")
"""Names of the channels that measure an angle [rad] (wrapped innovations)."""
TRACK_REQUIRED_COLUMNS = ("t_s", "x_m", "y_m")
"""The columns of derived/track.csv (runs.TRACK_COLUMNS) the channels need (heading_rad,
heading_confidence, lost: optional)."""


HEADING_AGREE_MIN = 0.5
"""Fraction of the video headings (where the IMU can be compared) that must agree with the IMU within
the heading gate for the heading to be used at all (and to tell the IMU's bias)."""
HEADING_GATE_SIGMA = 3.0
"""The heading gate: |heading - IMU yaw| above this many combined sd ..."""
HEADING_GATE_MIN_DEG = 10.0
"""... or above this [deg], whichever is larger, is a wrong heading."""


def measurement_channels(track, depth, imu, noise, t_range=None):
    """The scalar measurement channels of a run (shared by the fusion and the output-error fit).

    Parameters
    ----------
    track, depth, imu : DataFrame
        As for :func:`odin_id.fusion.fuse`.
    noise : FusionNoise
    t_range : (float, float), optional
        Keep samples in this interval [s]; default: where the three sources overlap.

    Returns
    -------
    channels : list of (axis, t (m,), z (m,), sigma (m,), is_angle, name)
        video_x, video_y, depth, imu_roll, imu_pitch, video_heading (axis 0..5 = x, y, z, roll,
        pitch, yaw), raw values; gaps are absent samples. The heading noise is the documented one
        divided by the tracker's ``heading_confidence`` (clipped to [0.1, 1]).
    meta : dict
        "t_range", "imu_t", "imu_yaw_raw", "imu_yaw_rate_limited" (bool mask).

    Raises
    ------
    ValueError
        Missing columns, NaN values in the logs, time going backwards, too few track frames,
        logs that do not overlap.
    """
    if track is None:
        raise ValueError("fusion needs the video track (derived/track.csv): run `odin track RUN_DIR` first")
    for df, cols, what in (
        (track, TRACK_REQUIRED_COLUMNS, "track"),
        (depth, DEPTH_COLUMNS, "depth log"),
        (imu, IMU_COLUMNS, "IMU log"),
    ):
        missing = [c for c in cols if c not in df.columns]
        if missing:
            raise ValueError(f"{what}: missing column `{missing[0]}` (expected {', '.join(cols)})")
        if df["t_s"].isna().any() or not np.all(np.isfinite(df["t_s"].to_numpy(float))):
            raise ValueError(f"{what}: column `t_s` has NaN or infinite values")
    for df, cols, what in (
        (depth, ("depth_m",), "depth log"),
        (imu, ("roll_rad", "pitch_rad", "yaw_rad"), "IMU log"),
    ):
        for c in cols:
            if df[c].isna().any():
                row = int(np.flatnonzero(df[c].isna().to_numpy())[0])
                raise ValueError(f"{what}: column `{c}` has a NaN value at data row {row + 1}")
    track = _sorted_unique(track, "track")
    depth = _sorted_unique(depth, "depth log")
    imu = _sorted_unique(imu, "IMU log")
    tr = track
    if "lost" in tr.columns:
        tr = tr[tr["lost"].fillna(1).to_numpy() == 0]
    tr_xy = tr[np.isfinite(tr["x_m"].to_numpy(float)) & np.isfinite(tr["y_m"].to_numpy(float))]
    if len(tr_xy) < 10:
        raise ValueError(f"track: only {len(tr_xy)} frames with a position (need at least 10)")
    tr_h = tr[np.isfinite(tr["heading_rad"].to_numpy(float))] if "heading_rad" in tr.columns else tr.iloc[:0]
    if t_range is None:
        t0 = max(tr_xy["t_s"].iloc[0], depth["t_s"].iloc[0], imu["t_s"].iloc[0])
        t1 = min(tr_xy["t_s"].iloc[-1], depth["t_s"].iloc[-1], imu["t_s"].iloc[-1])
    else:
        t0, t1 = map(float, t_range)
    if not t1 - t0 > 1.0:
        raise ValueError(
            f"the track, depth and IMU logs overlap for {max(t1 - t0, 0):.3g} s only "
            "(check the clocks: all t_s must be on the vehicle clock)"
        )

    def win(df):
        tt = df["t_s"].to_numpy(float)
        return df[(tt >= t0) & (tt <= t1)]

    tr_xy, tr_h, dep, im = win(tr_xy), win(tr_h), win(depth), win(imu)
    ti = im["t_s"].to_numpy(float)
    yaw_raw = im["yaw_rad"].to_numpy(float)
    rate = np.abs(_rate_over(ti, np.unwrap(yaw_raw), 0.25)) / _DEG
    limited = rate >= 0.8 * noise.imu_yaw_rate_limit_dps
    if limited.any():  # widen by 0.3 s on both sides
        lim_t = ti[limited]
        j = np.searchsorted(lim_t, ti)
        d1 = np.abs(ti - lim_t[np.clip(j - 1, 0, lim_t.size - 1)])
        d2 = np.abs(ti - lim_t[np.clip(j, 0, lim_t.size - 1)])
        limited = np.minimum(d1, d2) <= 0.3
    tx, td, th = (df["t_s"].to_numpy(float) for df in (tr_xy, dep, tr_h))
    # the tracker's heading confidence (0..1) scales the heading noise: sd / max(conf, 0.1)
    hconf = (
        np.clip(np.nan_to_num(tr_h["heading_confidence"].to_numpy(float), nan=1.0), 0.1, 1.0)
        if "heading_confidence" in tr_h.columns
        else np.ones(th.size)
    )
    s_ang = noise.imu_angle_deg * _DEG
    chans = [
        (0, tx, tr_xy["x_m"].to_numpy(float), np.full(tx.size, noise.video_xy_m), False, "video_x"),
        (1, tx, tr_xy["y_m"].to_numpy(float), np.full(tx.size, noise.video_xy_m), False, "video_y"),
        (2, td, dep["depth_m"].to_numpy(float), np.full(td.size, noise.depth_m), False, "depth"),
        (3, ti, im["roll_rad"].to_numpy(float), np.full(ti.size, s_ang), True, "imu_roll"),
        (4, ti, im["pitch_rad"].to_numpy(float), np.full(ti.size, s_ang), True, "imu_pitch"),
        (
            5,
            th,
            tr_h["heading_rad"].to_numpy(float) if th.size else np.zeros(0),
            noise.video_heading_deg * _DEG / hconf,
            True,
            "video_heading",
        ),
    ]
    meta = {
        "t_range": (float(t0), float(t1)),
        "imu_t": ti,
        "imu_yaw_raw": yaw_raw,
        "imu_yaw_rate_limited": limited,
    }
    return chans, meta


def imu_yaw_channel(meta, noise, bias_t, bias_v, bias_estimated=True):
    """The IMU yaw channel: bias-corrected samples where the IMU follows the heading.

    Parameters
    ----------
    meta : dict
        From :func:`measurement_channels`.
    bias_t, bias_v : array_like
        Knots of the IMU yaw bias [s], [rad] (``summary["imu_yaw_bias_knots"]`` of a fusion).
    bias_estimated : bool
        False: the bias is unknown, the yaw noise is taken as at least 3 deg.
    """
    ti, ok = meta["imu_t"], ~meta["imu_yaw_rate_limited"]
    corr = wrap_angle(meta["imu_yaw_raw"] - np.interp(ti, bias_t, bias_v))
    sy = noise.imu_yaw_deg * _DEG if bias_estimated else max(noise.imu_yaw_deg, 3.0) * _DEG
    return (5, ti[ok], corr[ok], np.full(int(ok.sum()), sy), True, "imu_yaw")


def imu_yaw_bias(meta, th, heading, noise, block_s=5.0):
    """IMU yaw bias (offset + drift), the video heading's offset and scatter, robust to wrong headings.

    The differences d = IMU yaw - video heading at the heading times where the IMU follows are
    first located by their circular mode (a tracker that reads a bright patch as its marker gives
    errors in several clusters, e.g. near 0, 90 and 180 deg, plus uniform ones: a mean or a median
    of all of them lies between the clusters). The headings that agree with the IMU within the
    heading gate of :func:`heading_gate_deg` around that mode are the candidates. If fewer than
    ``HEADING_AGREE_MIN`` of the headings agree, the heading cannot tell the IMU's bias: nothing is
    estimated from it, the IMU is trusted at its spec (bias 0, its prior mean) and the heading is
    marked unusable (``heading_usable`` False: :func:`video_heading_gate` then rejects it all).

    Otherwise the agreeing differences are reduced to medians over `block_s` blocks (the heading
    errors are correlated in time, so blocks rather than samples are the independent data). The
    block medians m_j are modelled as ``b0 + b1 (t_j - t_c) - h0 + e_j``: IMU bias b0 with the spec
    prior N(0, imu_yaw_bias_prior_deg), drift b1 with prior N(0, imu_yaw_drift_prior_dpm), a constant
    heading offset h0 with a prior as wide as the blocks' own robust scatter s (a heading that
    scatters by s cannot tell a bias below s), and e_j ~ N(0, s) with Huber weights. A b0 beyond
    4 prior sd is taken as the heading's offset, not the IMU's. The agreement is checked again
    against the fitted bias and offset.

    Parameters
    ----------
    meta : dict
        From :func:`measurement_channels`.
    th, heading : ndarray
        Video heading times [s] and values [rad].
    noise : FusionNoise

    Returns
    -------
    dict: "t_s", "rad" (bias knots), "estimated" (the bias was fitted to the heading),
    "heading_usable" (False: the heading disagrees with the IMU, reject it), "heading_agreement"
    (fraction of the compared headings within the gate; None when not compared),
    "heading_offset_rad" (h0: subtract it from the heading), "heading_scatter_deg" (robust sd of
    the corrected heading against the corrected IMU over the agreeing headings, all of them when the
    heading is unusable; never below the documented noise), "blocks", "mean_deg", "drift_deg".
    """
    ti, yaw = meta["imu_t"], meta["imu_yaw_raw"]
    t0, t1 = meta["t_range"]
    out = {
        "t_s": np.array([t0, t1]),
        "rad": np.zeros(2),
        "estimated": False,
        "heading_usable": True,
        "heading_agreement": None,
        "heading_offset_rad": 0.0,
        "heading_scatter_deg": float(noise.video_heading_deg),
        "blocks": 0,
    }
    th = np.asarray(th, float)
    if th.size < 30 or ti.size < 2:
        return out
    near = _imu_comparable(meta, th)
    if near.sum() < 30:
        return out
    yu = np.unwrap(yaw)
    y_at = np.interp(th[near], ti, yu)
    hn = np.asarray(heading, float)[near]
    d = wrap_angle(y_at - hn)
    tn = th[near]
    tol = heading_gate_deg(noise.video_heading_deg, noise.imu_yaw_deg) * _DEG
    c0 = _circular_mode(d, max(noise.video_heading_deg, 2.0) * _DEG)
    agree = np.abs(wrap_angle(d - c0)) <= tol
    out["heading_agreement"] = float(agree.mean())
    if agree.mean() < HEADING_AGREE_MIN:
        return _heading_unusable(out, d, noise)
    dd = wrap_angle(d - c0)
    edges = np.arange(tn[0], tn[-1] + block_s, block_s)
    bt, bm = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (tn >= a) & (tn < b) & agree
        if m.sum() >= 5:
            bt.append(float(np.mean(tn[m])))
            bm.append(float(np.median(dd[m])))
    if len(bt) < 3:
        return out
    bt, bm = np.array(bt), c0 + np.array(bm)
    bm = wrap_angle(bm)  # the absolute IMU - heading offset per block
    tc = 0.5 * (t0 + t1)
    sp = noise.imu_yaw_bias_prior_deg * _DEG
    sd = noise.imu_yaw_drift_prior_dpm * _DEG / 60.0
    floor = 0.2 * _DEG
    w = np.ones(bt.size)
    s = max(1.4826 * np.median(np.abs(bm - np.median(bm))), floor)
    for _ in range(6):
        sh = max(s, floor)
        # unknowns (b0, b1, h0): rows of the blocks and of the three priors
        A = np.vstack(
            [
                np.column_stack([np.ones(bt.size), bt - tc, -np.ones(bt.size)]) * (np.sqrt(w) / sh)[:, None],
                np.diag([1 / sp, 1 / sd, 1 / sh]),
            ]
        )
        y = np.concatenate([bm * np.sqrt(w) / sh, np.zeros(3)])
        b0, b1, h0 = np.linalg.lstsq(A, y, rcond=None)[0]
        e = bm - (b0 + b1 * (bt - tc) - h0)
        s = max(1.4826 * np.median(np.abs(e)), floor)
        u = np.abs(e) / (1.5 * s)
        w = np.where(u <= 1, 1.0, 1.0 / np.maximum(u, 1e-12))
    if abs(b0) > 4 * sp:  # against the spec: the heading is off, not the IMU
        b0, b1 = 0.0, 0.0
        h0 = -float(np.median(bm))
    bias_t = np.array([t0, t1])
    bias_v = b0 + b1 * (bias_t - tc)
    r = wrap_angle(hn - h0 - (y_at - (b0 + b1 * (tn - tc))))
    ok = np.abs(r) <= tol
    out["heading_agreement"] = float(ok.mean())
    if ok.mean() < HEADING_AGREE_MIN:
        return _heading_unusable(out, d, noise)
    rk = r[ok]
    scatter = max(1.4826 * float(np.median(np.abs(rk - np.median(rk)))) / _DEG, noise.video_heading_deg)
    out.update(
        t_s=bias_t,
        rad=bias_v,
        estimated=True,
        heading_offset_rad=float(wrap_angle(h0)),
        heading_scatter_deg=float(scatter),
        blocks=int(bt.size),
        mean_deg=float(np.mean(bias_v) / _DEG),
        drift_deg=float((bias_v[1] - bias_v[0]) / _DEG),
    )
    return out


def heading_gate_deg(heading_sd_deg, imu_sd_deg):
    """Threshold [deg] of the heading gate: max(HEADING_GATE_SIGMA sqrt(sh^2 + si^2), HEADING_GATE_MIN_DEG).

    Parameters
    ----------
    heading_sd_deg : float or ndarray
        The heading's sd [deg] (per sample).
    imu_sd_deg : float
        The sd of the bias-corrected IMU yaw [deg] (with the bias prior when the bias is unknown).
    """
    comb = np.sqrt(np.square(heading_sd_deg) + imu_sd_deg**2)
    return np.maximum(HEADING_GATE_SIGMA * comb, HEADING_GATE_MIN_DEG)


def video_heading_gate(channel, meta, noise, bias_t, bias_v, bias_estimated=True, usable=True):
    """The video heading gated against the bias-corrected IMU yaw: wrong headings removed.

    At the heading times where the IMU follows (not rate limited, no log gap), a heading whose
    difference to the IMU yaw (bias removed: `bias_t`, `bias_v`) exceeds :func:`heading_gate_deg`
    of its own sd and the IMU's (``imu_yaw_deg``, with ``imu_yaw_bias_prior_deg`` added in
    quadrature when the bias is not estimated) is rejected: a tracker that reads the wrong marking
    cannot pull a good IMU off. Where the IMU cannot be compared the heading is kept (the Kalman
    gate and the outlier screen of :func:`video_heading_channel` still apply). ``usable`` False
    (:func:`imu_yaw_bias` found that most headings disagree with the IMU): every sample is rejected.

    Parameters
    ----------
    channel : tuple
        The video heading channel, its offset already removed (:func:`video_heading_channel`).
    meta : dict
        From :func:`measurement_channels`.
    noise : FusionNoise
    bias_t, bias_v : array_like
        Knots of the IMU yaw bias [s], [rad].

    Returns
    -------
    (channel, n_rejected, n_not_compared)
    """
    axis, t, z, sigma, wrap, name = channel
    if t.size == 0:
        return channel, 0, 0
    if not usable:
        return (axis, t[:0], z[:0], sigma[:0], wrap, name), int(t.size), 0
    comp = _imu_comparable(meta, t)
    imu = np.interp(t, meta["imu_t"], np.unwrap(meta["imu_yaw_raw"])) - np.interp(t, bias_t, bias_v)
    s_imu = (
        noise.imu_yaw_deg
        if bias_estimated
        else float(np.hypot(noise.imu_yaw_deg, noise.imu_yaw_bias_prior_deg))
    )
    thr = heading_gate_deg(np.asarray(sigma, float) / _DEG, s_imu) * _DEG
    bad = comp & (np.abs(wrap_angle(np.asarray(z, float) - imu)) > thr)
    keep = ~bad
    return (axis, t[keep], z[keep], sigma[keep], wrap, name), int(bad.sum()), int((~comp).sum())


def _imu_comparable(meta, t):
    """Mask of the times `t` at which the IMU yaw follows the heading (not rate limited, no log gap)."""
    ti, lim = meta["imu_t"], meta["imu_yaw_rate_limited"]
    if ti.size < 2:
        return np.zeros(np.size(t), bool)
    j = np.clip(np.searchsorted(ti, t), 1, ti.size - 1)
    return (~lim[j]) & (~lim[j - 1]) & (ti[j] - ti[j - 1] < 0.2) & (t >= ti[0]) & (t <= ti[-1])


def _circular_mode(a, bandwidth):
    """Circular mode of angles `a` [rad]: the maximum of a von Mises-like kernel density, refined
    by the circular mean of the angles within 2 `bandwidth` of it."""
    grid = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    hist = np.bincount(
        ((wrap_angle(a) + np.pi) / (2 * np.pi) * grid.size).astype(int) % grid.size, minlength=grid.size
    )
    off = wrap_angle(grid - grid[0])
    kern = np.exp(-0.5 * (off / bandwidth) ** 2)
    dens = np.real(np.fft.ifft(np.fft.fft(hist) * np.fft.fft(kern)))
    m = grid[int(np.argmax(dens))] + np.pi / grid.size
    near = np.abs(wrap_angle(a - m)) <= 2 * bandwidth
    e = wrap_angle(a[near] - m)
    return float(wrap_angle(m + np.arctan2(np.mean(np.sin(e)), np.mean(np.cos(e)))))


def _heading_unusable(out, d, noise):
    """`out` for a heading that disagrees with the IMU: no bias from it, its offset and scatter
    reported (circular median and robust sd of IMU - heading) for diagnosis only."""
    c = np.arctan2(np.mean(np.sin(d)), np.mean(np.cos(d)))
    med = float(wrap_angle(c + np.median(wrap_angle(d - c))))
    r = wrap_angle(-d + med)
    scatter = max(1.4826 * float(np.median(np.abs(r - np.median(r)))) / _DEG, noise.video_heading_deg)
    out.update(
        heading_usable=False,
        heading_offset_rad=float(wrap_angle(-med)),
        heading_scatter_deg=float(scatter),
        mean_deg=0.0,
        drift_deg=0.0,
    )
    return out


def video_heading_channel(channel, offset_rad=0.0, scatter_deg=None, window_s=0.4, min_outlier_deg=30.0):
    """The video heading channel cleaned for fusion and fitting.

    The offset of :func:`imu_yaw_bias` is removed; the noise is raised to the measured scatter
    (the per-sample confidence weighting is kept); samples that disagree with the circular median
    of their neighbours within +-`window_s` by more than max(5 scatter, `min_outlier_deg`) are
    dropped (a marker read as the wrong end: one such sample accepted in a heading gap can throw
    the yaw rate into an aliased spin).

    Returns
    -------
    (channel, n_outliers)
    """
    axis, t, z, sigma, wrap, name = channel
    if t.size == 0:
        return channel, 0
    if scatter_deg is not None:
        sigma = sigma * max(scatter_deg * _DEG / np.min(sigma), 1.0)
    z = wrap_angle(np.asarray(z, float) - offset_rad)
    lim = max(5 * (scatter_deg if scatter_deg is not None else np.min(sigma) / _DEG), min_outlier_deg) * _DEG
    lo = np.searchsorted(t, t - window_s)
    hi = np.searchsorted(t, t + window_s, side="right")
    bad = np.zeros(t.size, bool)
    for i in range(t.size):
        nb = np.concatenate([z[lo[i] : i], z[i + 1 : hi[i]]])
        if nb.size < 3:
            continue
        c = np.arctan2(np.mean(np.sin(nb)), np.mean(np.cos(nb)))
        med = c + np.median(wrap_angle(nb - c))
        bad[i] = abs(wrap_angle(z[i] - med)) > lim
    keep = ~bad
    return (axis, t[keep], z[keep], sigma[keep], wrap, name), int(bad.sum())


def _sorted_unique(df, what):
    """Refuse time going backwards; drop repeated time stamps (duplicated log lines), keeping the first."""
    t = df["t_s"].to_numpy(float)
    if np.any(np.diff(t) < 0):
        k = int(np.argmax(np.diff(t) < 0))
        raise ValueError(f"{what}: time `t_s` goes backwards at data row {k + 2} ({t[k + 1]} after {t[k]})")
    keep = np.concatenate([[True], np.diff(t) > 0])
    return df[keep]


def _rate_over(t, y, half_s):
    """Rate of y(t) [unit/s] over a window of +-half_s (least-squares slope of the unwrapped signal)."""
    tl = np.interp(t - half_s, t, t)
    th = np.interp(t + half_s, t, t)
    yl = np.interp(tl, t, y)
    yh = np.interp(th, t, y)
    span = np.maximum(th - tl, 1e-9)
    return (yh - yl) / span


def rate_limited(t, a, max_rate):
    """Follow the samples `a` at times `t` no faster than `max_rate` [units/s], starting on a[0]: what an
    IMU whose heading filter is rate-limited logs (the truth's IMU and the excitation design's both)."""
    t = np.asarray(t, dtype=float)
    a = np.asarray(a, dtype=float)
    out = np.empty_like(a)
    out[0] = a[0]
    steps = np.diff(t) * max_rate
    for k in range(1, a.size):
        out[k] = out[k - 1] + np.clip(a[k] - out[k - 1], -steps[k - 1], steps[k - 1])
    return out
