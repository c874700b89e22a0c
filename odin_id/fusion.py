"""Fusion: Kalman filter + Rauch-Tung-Striebel smoother over video track, depth and IMU.

The standard call::

    res = fuse(track_df, depth_df, imu_df)        # DataFrames in the run-folder columns
    res.state                                      # DataFrame on a uniform time base (STATE_COLUMNS)
    res.summary                                    # dict written to derived/fusion.json

Each of the six earth-frame coordinates (x, y, z, roll, pitch, yaw) is a constant-acceleration
(white-jerk) process with its own spectral density; the measurements are the video x, y (and heading
where the tracker sees the marker), the depth log and the IMU angles, each at its own times and with
its own noise. All measurement and output times are merged into one time grid (variable steps);
missing samples are simply absent (gaps, not zeros); innovations larger than ``gate_sigma`` standard
deviations are rejected and counted; angle innovations are wrapped to (-pi, pi].

The IMU cannot follow heading changes faster than about 6 deg/s: IMU yaw samples taken while its
own (0.5 s averaged) yaw rate is near that limit are not used, and the IMU's yaw bias/drift is
estimated against the video heading (a slowly varying offset) before its yaw is fused.

The body velocities and accelerations come from the smoothed earth-frame quantities through the
kinematics of the shared model (``odin_id.model``, no second copy of the equations):
``b_dot = R nu`` and ``eta_dot = E Omega`` with R = d b_dot / d nu and E = d eta_dot / d Omega
taken from the model's exact Jacobian, so ``nu = R^T b_dot``, ``Omega = E^-1 eta_dot``,
``nu_dot = R^T (b_ddot - (d b_dot / d eta) eta_dot)`` and
``Omega_dot = E^-1 (eta_ddot - (d eta_dot / d eta) eta_dot)``.

The smoother is this module's own (verified against a dense least-squares solution of the same
problem and against filterpy's ``KalmanFilter.rts_smoother``; filterpy 2.0's module-level
``rts_smoother`` pairs the transition matrices with the wrong step when steps vary).

Noise: the documented sensor specs (:class:`FusionNoise`, the ``[fusion]`` table of experiment.toml)
or, with ``estimate_noise=True``, every channel's noise and every axis' jerk estimated from the run
by maximum likelihood over the innovations (:mod:`odin_id.fusion_noise`, docs/fusion.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import pandas as pd

from odin_id.model import wrap_angle  # the one definition; re-exported for callers of fusion

__all__ = [
    "FusionNoise",
    "FusionResult",
    "STATE_COLUMNS",
    "fuse",
    "smooth_axes",
    "noise_from_config",
    "wrap_angle",
    "measurement_channels",
    "imu_yaw_channel",
    "imu_yaw_bias",
    "video_heading_channel",
    "fuse_run",
    "truth_errors",
]

_DEG = np.pi / 180.0
AXES = ("x", "y", "z", "roll", "pitch", "yaw")
_ANGLE_CHANNELS = ("imu_roll", "imu_pitch", "imu_yaw", "video_heading")
_NOT_NUMBERS = ("estimate_noise", "estimate_axes")
_POS_COLS = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")
_BODY_COLS = ("u_mps", "v_mps", "w_mps", "p_radps", "q_radps", "r_radps")
_ACC_COLS = ("du_mps2", "dv_mps2", "dw_mps2", "dp_radps2", "dq_radps2", "dr_radps2")
_RATE_COLS = ("xd_mps", "yd_mps", "zd_mps", "rolld_radps", "pitchd_radps", "yawd_radps")
STATE_COLUMNS = (
    ("t_s",)
    + _POS_COLS
    + _BODY_COLS
    + _ACC_COLS
    + _RATE_COLS
    + tuple(c + "_sd" for c in _POS_COLS + _BODY_COLS + _ACC_COLS)
)
"""Columns of derived/state.csv: time, eta (truth.csv names), nu and Omega, their derivatives,
the earth-frame rates, and a standard deviation ``*_sd`` for eta, nu, Omega and the accelerations."""


@dataclass(frozen=True)
class FusionNoise:
    """Measurement and process noise of the fusion (the ``[fusion]`` table of experiment.toml).

    Attributes
    ----------
    video_xy_m : float, default 0.01
        Standard deviation of the tracker's x, y [m] (the tracker's 1-2 cm).
    video_heading_deg : float, default 3.0
        Standard deviation of the tracker's heading [deg].
    depth_m : float, default 0.004
        Depth sensor noise [m] (3 mm white noise and 2 mm quantisation, with margin).
    imu_angle_deg : float, default 0.15
        IMU roll and pitch white noise [deg] (spec 0.1 deg, with margin).
    imu_yaw_deg : float, default 0.4
        IMU yaw noise after its slowly varying bias is removed [deg].
    imu_yaw_rate_limit_dps : float, default 6.0
        Heading rate the IMU can follow [deg/s]; yaw samples at >= 80 % of it are not used.
    jerk_xy, jerk_z : float, default 0.002, 0.02
        Spectral density of the translational jerk [m^2/s^5] (process noise). Horizontal: 5-7x the
        maximum-likelihood estimate of generator runs (3-4e-4), low enough that the smoother does not
        follow the tracker's slow (refraction, ripple) errors as motion.
    jerk_angle : float, default 2.0
        Spectral density of the angular jerk of roll, pitch and yaw [rad^2/s^5].
    imu_yaw_bias_prior_deg : float, default 2.0
        Prior standard deviation of the IMU yaw bias [deg] (sensor spec); a video heading that
        disagrees with the IMU more than its own scatter explains cannot drag the bias further.
    imu_yaw_drift_prior_dpm : float, default 1.0
        Prior standard deviation of the IMU yaw drift rate [deg/min] (sensor spec).
    gate_sigma : float, default 5.0
        Innovations beyond this many standard deviations are rejected (Mahalanobis gate); after
        ``gate_reopen`` rejections in a row on one axis the filter is taken as lost and the axis
        covariance is inflated to accept the measurement (the gate cannot lock a sensor out).
    gate_reopen : float, default 10
        Consecutive rejections on one axis after which the gate reopens.
    rate_hz : float, default 50.0
        Rate of the output time base [Hz].
    estimate_noise : bool, default False
        Estimate the channel noises and jerk densities from the data (maximum likelihood,
        docs/fusion.md) instead of using the values above (which then only centre the search).
    estimate_axes : str, default "x,y,z,roll,pitch,yaw"
        Comma-separated axes whose channels and jerk are estimated; the others keep the values
        above (e.g. "z,roll,pitch": the logs' white-noise sensors, the video at its documented level).
    """

    video_xy_m: float = 0.01
    video_heading_deg: float = 3.0
    depth_m: float = 0.004
    imu_angle_deg: float = 0.15
    imu_yaw_deg: float = 0.4
    imu_yaw_rate_limit_dps: float = 6.0
    jerk_xy: float = 0.002
    jerk_z: float = 0.02
    jerk_angle: float = 2.0
    imu_yaw_bias_prior_deg: float = 2.0
    imu_yaw_drift_prior_dpm: float = 1.0
    gate_sigma: float = 5.0
    gate_reopen: float = 10
    rate_hz: float = 50.0
    estimate_noise: bool = False
    estimate_axes: str = ",".join(AXES)

    @property
    def estimated_axes(self):
        """The axis names of `estimate_axes`, in its order."""
        return [a.strip() for a in self.estimate_axes.split(",") if a.strip()]

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "estimate_noise":
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"fusion `estimate_noise` must be true or false, got {v!r}")
                continue
            if f.name == "estimate_axes":
                names = self.estimated_axes if isinstance(v, str) else None
                if not names or any(a not in AXES for a in names):
                    raise ValueError(
                        f"fusion `estimate_axes` must be comma-separated axis names from "
                        f"{', '.join(AXES)}, got {v!r}"
                    )
                continue
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"fusion noise `{f.name}` must be a positive number, got {v!r}")

    @property
    def jerk(self):
        """Process noise per axis (x, y, z, roll, pitch, yaw)."""
        return np.array([self.jerk_xy, self.jerk_xy, self.jerk_z] + [self.jerk_angle] * 3)


def noise_from_config(table, where="[fusion]"):
    """FusionNoise from the ``[fusion]`` table of experiment.toml (dict; unknown keys are an error)."""
    table = dict(table or {})
    names = {f.name for f in fields(FusionNoise)}
    bad = [k for k in table if k not in names]
    if bad:
        raise ValueError(f"{where}: unknown key `{bad[0]}` (valid keys: {', '.join(sorted(names))})")
    try:
        return FusionNoise(**{k: (v if k in _NOT_NUMBERS else float(v)) for k, v in table.items()})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class FusionResult:
    """Result of :func:`fuse`.

    Attributes
    ----------
    state : DataFrame
        Smoothed estimates on the uniform time base, columns STATE_COLUMNS.
    filtered : DataFrame
        The forward filter alone (same columns), for comparison.
    summary : dict
        Noise used, sample and gating counts per source, yaw bias, normalised innovation RMS.
    yaw_bias : callable
        IMU yaw bias [rad] as a function of time (0 when it could not be estimated).
    """

    success: bool
    status: int
    message: str
    state: pd.DataFrame
    filtered: pd.DataFrame
    summary: dict
    yaw_bias: object = field(repr=False, default=None)


def _transition(dt):
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]]
    )
    return F, Q


@dataclass(frozen=True)
class _Channel:
    name: str
    axis: int
    t: np.ndarray
    z: np.ndarray
    sigma: np.ndarray
    wrap: bool = False


def smooth_axes(t_grid, channels, jerk, gate_sigma=5.0, x0=None, p0=None, gate_reopen=None, jerk_steps=None):
    """Constant-acceleration Kalman filter and RTS smoother of independent axes on a time grid.

    Parameters
    ----------
    t_grid : ndarray, shape (n,)
        Strictly increasing times [s]; every measurement time must be one of them.
    channels : list of (axis, grid_index (m,), z (m,), sigma (m,), wrap, name)
        Scalar measurements of the position of an axis; `wrap` = angle (innovation wrapped).
        Channels are applied in list order at each time.
    jerk : ndarray, shape (A,)
        Spectral density of the white jerk of each axis.
    gate_sigma : float
        Innovations with |nu| / sqrt(S) above this are rejected.
    x0, p0 : ndarray, shape (A, 3) and (A, 3, 3), optional
        Prior of the first grid point (default: zero with a vague covariance).
    gate_reopen : int, optional
        After this many rejections in a row on one axis (no accepted measurement in between) the
        axis is taken as lost: its position variance is inflated by the innovation squared and the
        measurement is accepted (counted in "reopened"). Default: never (a pure gate).
    jerk_steps : ndarray, shape (n, A), optional
        Jerk density of each axis over the step k-1 -> k (row 0 unused), overriding `jerk`
        (a process whose noise level changes with a regime seen in the data).

    Returns
    -------
    dict with "xs", "Ps" (smoothed), "xf", "Pf" (filtered), "rejected" (per channel name),
    "used" (per channel name), "nis" (normalised innovation sum of squares per channel), "loglik",
    "reopened" (per axis).
    """
    t = np.asarray(t_grid, float)
    n, A = t.size, len(jerk)
    jerk = np.asarray(jerk, float)
    per_step = [[] for _ in range(n)]
    for c, (axis, idx, z, s, wrap, _name) in enumerate(channels):
        for k, zi, si in zip(idx, z, s):
            per_step[k].append((c, axis, zi, si * si, wrap))
    x = np.zeros((A, 3)) if x0 is None else np.array(x0, float)
    P = np.tile(np.diag([1e4, 1e2, 1e2]), (A, 1, 1)) if p0 is None else np.array(p0, float)
    xp = np.empty((n, A, 3))
    Pp = np.empty((n, A, 3, 3))
    xf = np.empty((n, A, 3))
    Pf = np.empty((n, A, 3, 3))
    Fs = np.empty((n, 3, 3))
    names = [ch[5] for ch in channels]
    rejected = dict.fromkeys(names, 0)
    used = dict.fromkeys(names, 0)
    nis = dict.fromkeys(names, 0.0)
    gate2 = gate_sigma**2
    reopen = np.inf if gate_reopen is None else int(gate_reopen)
    run_rej = np.zeros(A, int)
    reopened = np.zeros(A, int)
    loglik = 0.0
    jq = jerk[:, None, None]
    cache = {}
    for k in range(n):
        if k > 0:
            dt = t[k] - t[k - 1]
            key = round(dt, 9)
            if key not in cache:
                cache[key] = _transition(dt)
            F, Q = cache[key]
            x = x @ F.T
            if jerk_steps is not None:
                jq = jerk_steps[k][:, None, None]
            P = F @ P @ F.T + jq * Q
        else:
            F = np.eye(3)
        Fs[k] = F
        xp[k], Pp[k] = x, P
        for c, a, zi, r, wrap in per_step[k]:
            Pa = P[a]
            S = Pa[0, 0] + r
            inn = zi - x[a, 0]
            if wrap:
                inn = (inn + np.pi) % (2 * np.pi) - np.pi
            d2 = inn * inn / S
            name = names[c]
            if d2 > gate2:
                if run_rej[a] + 1 < reopen:
                    run_rej[a] += 1
                    rejected[name] += 1
                    continue
                # the axis is lost (every measurement rejected): inflate its covariance, accept
                P[a] = P[a] + np.diag([inn * inn, P[a][1, 1], P[a][2, 2]])
                Pa = P[a]
                S = Pa[0, 0] + r
                d2 = inn * inn / S
                reopened[a] += 1
            run_rej[a] = 0
            used[name] += 1
            nis[name] += d2
            loglik -= 0.5 * (d2 + np.log(2 * np.pi * S))
            K = Pa[:, 0] / S
            x[a] = x[a] + K * inn
            P[a] = Pa - np.outer(K, Pa[0, :])
        xf[k], Pf[k] = x, P
    xs = np.empty_like(xf)
    Ps = np.empty_like(Pf)
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for k in range(n - 2, -1, -1):
        F = Fs[k + 1]
        # C = Pf F^T Pp^-1  (Pp symmetric): solve Pp C^T = F Pf
        C = np.linalg.solve(Pp[k + 1], F @ Pf[k]).transpose(0, 2, 1)
        xs[k] = xf[k] + np.einsum("aij,aj->ai", C, xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.transpose(0, 2, 1)
    return {
        "xs": xs,
        "Ps": Ps,
        "xf": xf,
        "Pf": Pf,
        "rejected": rejected,
        "used": used,
        "nis": nis,
        "loglik": loglik,
        "reopened": reopened,
    }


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


def _channels_for(grid, sources):
    out = []
    for axis, ts, z, sigma, wrap, name in sources:
        idx = np.searchsorted(grid, ts)
        out.append((axis, idx, z, sigma, wrap, name))
    return out


def fuse(track, depth, imu, noise=None, t_range=None, progress=False, estimate_noise=None):
    """Smooth a run's measurements into states with standard deviations on a uniform time base.

    Parameters
    ----------
    track : DataFrame or None
        Video track (columns t_s, x_m, y_m, heading_rad, lost; vehicle clock). Lost frames, NaN
        positions or headings are gaps. None: no horizontal position (then x, y are not estimated
        and the call fails).
    depth : DataFrame
        Depth log (t_s, depth_m) [s, m].
    imu : DataFrame
        IMU log (t_s, roll_rad, pitch_rad, yaw_rad) [s, rad].
    noise : FusionNoise, optional
        Default: the documented sensor specs (FusionNoise()).
    t_range : (float, float), optional
        Output interval [s]; default: where all three sources overlap.
    progress : bool, default False
        Unused placeholder for API symmetry (the smoother takes seconds).
    estimate_noise : bool, optional
        Estimate every channel's noise and every axis' jerk density from the data (maximum
        likelihood over the innovations, :mod:`odin_id.fusion_noise`) and fuse with them (the
        axes of ``noise.estimate_axes``); the estimates and the defaults they replace go to
        ``summary["noise_estimate"]``. Default: ``noise.estimate_noise``.

    Returns
    -------
    FusionResult

    Raises
    ------
    ValueError
        Missing columns or sources, NaN values in the logs, time going backwards, no overlap.
    """
    noise = noise or FusionNoise()
    base, meta = measurement_channels(track, depth, imu, noise, t_range=t_range)
    t0, t1 = meta["t_range"]
    t_out = np.arange(t0, t1 + 1e-9, 1.0 / noise.rate_hz)
    (
        (_, tx, xm, _, _, _),
        _,
        (_, td, dm, _, _, _),
        (_, ti, roll, _, _, _),
        (_, _, pitch, _, _, _),
        (_, th, hd, _, _, _),
    ) = base
    yaw_raw, limited = meta["imu_yaw_raw"], meta["imu_yaw_rate_limited"]
    grid = np.unique(np.concatenate([t_out, tx, td, ti, th]))
    jerk = noise.jerk
    x0 = np.zeros((6, 3))
    x0[0, 0], x0[1, 0] = xm[0], base[1][2][0]
    x0[2, 0] = dm[0]
    x0[3, 0], x0[4, 0] = roll[0], pitch[0]
    x0[5, 0] = hd[0] if hd.size else yaw_raw[0]
    p0 = np.tile(np.diag([1.0, 1.0, 1.0]), (6, 1, 1))

    # IMU yaw bias against the video heading (robust, with the sensor-spec prior), the video
    # heading's own offset and its real scatter
    yb = imu_yaw_bias(meta, th, hd, noise)
    bias_t, bias_v, bias_ok = yb["t_s"], yb["rad"], yb["estimated"]
    yaw_bias_info = {k: v for k, v in yb.items() if k not in ("t_s", "rad")}

    def yaw_bias(tt):
        return np.interp(tt, bias_t, bias_v)

    base = list(base)
    base[5], n_head_out = video_heading_channel(base[5], yb["heading_offset_rad"], yb["heading_scatter_deg"])
    if bias_ok and not limited[0]:
        x0[5, 0] = wrap_angle(yaw_raw[0] - bias_v[0])
    chans = base + [imu_yaw_channel(meta, noise, bias_t, bias_v, bias_ok)]
    if estimate_noise is None:
        estimate_noise = noise.estimate_noise
    est, jerk_steps = None, None
    if estimate_noise:
        from odin_id.fusion_noise import estimate_noise as _estimate

        # yaw has its own jerk while spinning (the IMU rate limited): a regime seen in the data
        ti_lim = meta["imu_t"], limited.astype(float)

        def spinning(tt):
            return np.interp(tt, *ti_lim) > 0.5

        which = [AXES.index(a) for a in noise.estimated_axes]
        est = _estimate(
            [c for c in chans if c[0] in which],
            jerk,
            noise.gate_sigma,
            noise.gate_reopen,
            t_range=(t0, t1),
            regimes={5: spinning},
        )
        if not est.success:
            raise ValueError(
                f"noise estimation failed: {est.message} (fuse without estimation, or set the "
                "noise in the [fusion] table of experiment.toml)"
            )
        chans = est.apply(chans)
        jerk = est.jerk
        if "yaw" in est.jerk_fast:
            jerk_steps = np.tile(jerk, (grid.size, 1))
            jerk_steps[spinning(grid), 5] = est.jerk_fast["yaw"]
    r = smooth_axes(
        grid,
        _channels_for(grid, chans),
        jerk,
        noise.gate_sigma,
        x0,
        p0,
        noise.gate_reopen,
        jerk_steps=jerk_steps,
    )
    io = np.searchsorted(grid, t_out)
    state = _body_frame(t_out, r["xs"][io], r["Ps"][io])
    filt = _body_frame(t_out, r["xf"][io], r["Pf"][io])
    counts = {
        name: {
            "samples": int(r["used"][name] + r["rejected"][name]),
            "used": int(r["used"][name]),
            "rejected_by_gate": int(r["rejected"][name]),
            "normalised_innovation_rms": float(np.sqrt(r["nis"][name] / max(r["used"][name], 1))),
        }
        for name in r["used"]
    }
    counts["imu_yaw"]["not_used_rate_limited"] = int(limited.sum())
    counts["video_heading"]["outliers_removed"] = n_head_out
    summary = {
        "format": "odin-fusion/1",
        "method": "constant-acceleration Kalman filter + RTS smoother",
        "t_start_s": float(t0),
        "t_end_s": float(t1),
        "rate_hz": noise.rate_hz,
        "n_out": int(t_out.size),
        "noise": {f.name: getattr(noise, f.name) for f in fields(noise) if f.name not in _NOT_NUMBERS},
        "sources": counts,
        "imu_yaw_bias": yaw_bias_info,
        "imu_yaw_bias_knots": {
            "t_s": [float(v) for v in bias_t],
            "rad": [float(v) for v in bias_v],
            "estimated": bool(bias_ok),
        },
        "video_heading": {
            "offset_rad": float(yb["heading_offset_rad"]),
            "scatter_deg": float(yb["heading_scatter_deg"]),
        },
        "rejected_total": int(sum(c["rejected_by_gate"] for c in counts.values())),
        "gate_reopened": {a: int(v) for a, v in zip(AXES, r["reopened"])},
        "track_gaps_s": float(_longest_gap(tx)),
        "log_likelihood": float(r["loglik"]),
    }
    if est is not None:
        summary["noise_estimate"] = est.summary(angle_channels=_ANGLE_CHANNELS)
    return FusionResult(True, 0, "ok", state, filt, summary, yaw_bias)


def measurement_channels(track, depth, imu, noise=None, t_range=None):
    """The scalar measurement channels of a run (shared by the fusion and the output-error fit).

    Parameters
    ----------
    track, depth, imu : DataFrame
        As for :func:`fuse`.
    noise : FusionNoise, optional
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
    noise = noise or FusionNoise()
    if track is None:
        raise ValueError("fusion needs the video track (derived/track.csv): run `odin track RUN_DIR` first")
    for df, cols, what in (
        (track, ("t_s", "x_m", "y_m"), "track"),
        (depth, ("t_s", "depth_m"), "depth log"),
        (imu, ("t_s", "roll_rad", "pitch_rad", "yaw_rad"), "IMU log"),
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


def imu_yaw_bias(meta, th, heading, noise=None, block_s=5.0):
    """IMU yaw bias (offset + drift), the video heading's offset and scatter, robustly.

    The differences IMU yaw - video heading at the heading times where the IMU follows are
    reduced to medians over `block_s` blocks (a wrong heading stretch moves one block, and the
    heading errors are correlated in time, so blocks rather than samples are the independent
    data). The block medians m_j are modelled as ``b0 + b1 (t_j - t_c) - h0 + e_j``: IMU bias b0
    with the spec prior N(0, imu_yaw_bias_prior_deg), drift b1 with prior N(0,
    imu_yaw_drift_prior_dpm), a constant heading offset h0 with a prior as wide as the blocks'
    own robust scatter s (a heading that scatters by s cannot tell a bias below s), and
    e_j ~ N(0, s) with Huber weights. The circular mean removes the wrap at +-pi before the medians.

    Parameters
    ----------
    meta : dict
        From :func:`measurement_channels`.
    th, heading : ndarray
        Video heading times [s] and values [rad].
    noise : FusionNoise, optional

    Returns
    -------
    dict: "t_s", "rad" (bias knots), "estimated", "heading_offset_rad" (h0: subtract it from the
    heading), "heading_scatter_deg" (robust sd of the corrected heading against the corrected IMU,
    per sample, never below the documented noise), "blocks", "mean_deg", "drift_deg".
    """
    noise = noise or FusionNoise()
    ti, yaw, lim = meta["imu_t"], meta["imu_yaw_raw"], meta["imu_yaw_rate_limited"]
    t0, t1 = meta["t_range"]
    out = {
        "t_s": np.array([t0, t1]),
        "rad": np.zeros(2),
        "estimated": False,
        "heading_offset_rad": 0.0,
        "heading_scatter_deg": float(noise.video_heading_deg),
        "blocks": 0,
    }
    th = np.asarray(th, float)
    if th.size < 30 or ti.size < 2:
        return out
    j = np.clip(np.searchsorted(ti, th), 1, ti.size - 1)
    near = (~lim[j]) & (~lim[j - 1]) & (ti[j] - ti[j - 1] < 0.2) & (th >= ti[0]) & (th <= ti[-1])
    if near.sum() < 30:
        return out
    yu = np.unwrap(yaw)
    y_at = np.interp(th[near], ti, yu)
    d = wrap_angle(y_at - np.asarray(heading, float)[near])
    tn = th[near]
    c0 = float(np.arctan2(np.mean(np.sin(d)), np.mean(np.cos(d))))
    dd = wrap_angle(d - c0)
    edges = np.arange(tn[0], tn[-1] + block_s, block_s)
    bt, bm = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (tn >= a) & (tn < b)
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
    r = wrap_angle(np.asarray(heading, float)[near] - h0 - (y_at - (b0 + b1 * (tn - tc))))
    scatter = max(1.4826 * float(np.median(np.abs(r - np.median(r)))) / _DEG, noise.video_heading_deg)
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


def _longest_gap(t):
    return float(np.max(np.diff(t))) if t.size > 1 else float("inf")


def _kinematic_jacobians(eta, nu_om):
    """Model Jacobian A (n, 12, 12) at states with angles `eta` (n, 3) and velocities (n, 6)."""
    from odin_id.model import jacobian_function
    from odin_id.params import load_params

    n = eta.shape[0]
    X = np.zeros((12, n))
    X[3:6] = eta.T
    X[6:12] = nu_om.T
    f = jacobian_function().map(n)
    # the kinematic blocks do not depend on the parameters or control
    A = np.array(f(X, np.zeros((6, n)), load_params().to_vector())[0])
    return A.reshape(12, n, 12).transpose(1, 0, 2)


def _body_frame(t, xs, Ps):
    """Earth-frame axis estimates (n, 6, 3) with covariances -> the state.csv DataFrame."""
    pos = xs[:, :, 0]
    rate = xs[:, :, 1]
    acc = xs[:, :, 2]
    var = np.stack([Ps[:, :, i, i] for i in range(3)], axis=2)  # (n, 6, 3)
    eta = pos[:, 3:6]
    A0 = _kinematic_jacobians(eta, np.zeros((t.size, 6)))
    R = A0[:, 0:3, 6:9]
    E = A0[:, 3:6, 9:12]
    nu = np.einsum("nji,nj->ni", R, rate[:, 0:3])
    om = np.linalg.solve(E, rate[:, 3:6, None])[..., 0]
    A = _kinematic_jacobians(eta, np.concatenate([nu, om], axis=1))
    nud = np.einsum("nji,nj->ni", R, acc[:, 0:3] - np.einsum("nij,nj->ni", A[:, 0:3, 3:6], rate[:, 3:6]))
    omd = np.linalg.solve(
        E, (acc[:, 3:6] - np.einsum("nij,nj->ni", A[:, 3:6, 3:6], rate[:, 3:6]))[..., None]
    )[..., 0]
    Einv = np.linalg.inv(E)
    # nu = R^T b_dot: the rate noise, plus the attitude uncertainty times the speed (a heading
    # error of d psi turns the horizontal velocity by d psi)
    speed2 = np.sum(rate[:, 0:3] ** 2, axis=1)
    sd_nu = np.sqrt(
        np.einsum("nji,nj->ni", R**2, var[:, 0:3, 1])
        + speed2[:, None] * np.sum(var[:, 3:6, 0], axis=1)[:, None]
    )
    sd_om = np.sqrt(np.einsum("nij,nj->ni", Einv**2, var[:, 3:6, 1]))
    sd_nud = np.sqrt(np.einsum("nji,nj->ni", R**2, var[:, 0:3, 2]))
    sd_omd = np.sqrt(np.einsum("nij,nj->ni", Einv**2, var[:, 3:6, 2]))
    cols = {"t_s": t}
    for j, c in enumerate(_POS_COLS):
        cols[c] = pos[:, j]
    for j, c in enumerate(_BODY_COLS):
        cols[c] = (nu if j < 3 else om)[:, j % 3]
    for j, c in enumerate(_ACC_COLS):
        cols[c] = (nud if j < 3 else omd)[:, j % 3]
    for j, c in enumerate(_RATE_COLS):
        cols[c] = rate[:, j]
    for j, c in enumerate(_POS_COLS):
        cols[c + "_sd"] = np.sqrt(var[:, j, 0])
    for j, c in enumerate(_BODY_COLS):
        cols[c + "_sd"] = (sd_nu if j < 3 else sd_om)[:, j % 3]
    for j, c in enumerate(_ACC_COLS):
        cols[c + "_sd"] = (sd_nud if j < 3 else sd_omd)[:, j % 3]
    return pd.DataFrame(cols, columns=list(STATE_COLUMNS))


def fuse_run(run_dir, noise=None, write=True, estimate_noise=None):
    """Fuse a run folder: read its logs and derived/track.csv, write derived/state.csv and fusion.json.

    Parameters
    ----------
    run_dir : str or Path
        Run folder (docs/formats.md) with derived/track.csv from `odin track`.
    noise : FusionNoise, optional
        Default: the ``[fusion]`` table of experiment.toml over the documented sensor specs.
    write : bool, default True
    estimate_noise : bool, optional
        Estimate the noise from the data (see :func:`fuse`); default ``noise.estimate_noise``
        (experiment.toml ``[fusion] estimate_noise``, false unless set).

    Returns
    -------
    FusionResult (its summary gains "truth_rmse" when the run has a truth.csv)

    Raises
    ------
    ValueError
        A missing or invalid experiment.toml, log or track (named); nothing is written then.
    """
    import json
    from pathlib import Path

    from odin_id.fileio import atomic_write_text
    from odin_id.runs import (
        derived_dir,
        read_depth,
        read_experiment,
        read_imu,
        read_log_csv,
        read_truth,
        write_csv,
    )

    exp = read_experiment(run_dir)
    if noise is None:
        noise = noise_from_config(exp.extra.get("fusion"), where=f"{exp.experiment_path} [fusion]")
    imu, depth = read_imu(exp), read_depth(exp)
    track_path = Path(exp.run_dir) / "derived" / "track.csv"
    if not track_path.is_file():
        raise ValueError(f"{track_path} not found: run `odin track {exp.run_dir}` first")
    track = read_log_csv(track_path, ("t_s", "x_m", "y_m"), allow_nan=True)
    res = fuse(track, depth, imu, noise, estimate_noise=estimate_noise)
    tj = Path(exp.run_dir) / "derived" / "track.json"
    if tj.is_file():
        try:
            info = json.loads(tj.read_text())
            res.summary["track_clock"] = {k: v for k, v in info.items() if "clock" in k or "start" in k}
        except json.JSONDecodeError:
            pass
    res.summary["run"] = str(exp.run_dir)
    if exp.truth_path is not None:
        res.summary["truth_rmse"] = {
            "smoother": truth_errors(res.state, read_truth(exp)),
            "filter": truth_errors(res.filtered, read_truth(exp)),
        }
    if write:
        out = derived_dir(exp)
        write_csv(res.state, out / "state.csv")
        atomic_write_text(out / "fusion.json", json.dumps(res.summary, indent=2, default=float))
    return res


def truth_errors(state, truth):
    """RMS errors of a fused state against truth.csv (synthetic runs): position, velocity, attitude.

    Returns
    -------
    dict: horizontal_position_m, depth_m, body_velocity_mps (3), roll_deg, pitch_deg, yaw_deg,
    body_rate_degps (3).
    """
    t = state["t_s"].to_numpy(float)
    tr = {c: np.interp(t, truth["t_s"].to_numpy(float), truth[c].to_numpy(float)) for c in truth.columns}
    yaw_t = np.interp(t, truth["t_s"].to_numpy(float), np.unwrap(truth["yaw_rad"].to_numpy(float)))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))
    return {
        "horizontal_position_m": rms(np.hypot(state["x_m"] - tr["x_m"], state["y_m"] - tr["y_m"])),
        "depth_m": rms(state["z_m"] - tr["z_m"]),
        "body_velocity_mps": [rms(state[c] - tr[c]) for c in ("u_mps", "v_mps", "w_mps")],
        "roll_deg": rms(state["roll_rad"] - tr["roll_rad"]) / _DEG,
        "pitch_deg": rms(state["pitch_rad"] - tr["pitch_rad"]) / _DEG,
        "yaw_deg": rms(wrap_angle(state["yaw_rad"].to_numpy(float) - yaw_t)) / _DEG,
        "body_rate_degps": [rms(state[c] - tr[c]) / _DEG for c in ("p_radps", "q_radps", "r_radps")],
    }
