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
deviations are rejected and counted; angle innovations are wrapped to (-pi, pi]. Before that, the video
heading is gated against the bias-corrected IMU yaw (:func:`odin_id.measurements.video_heading_gate`),
and not used at all when most headings disagree with the IMU (a wrong marking read as the marker
cannot pull a good IMU off); those rejections are counted with the gate's.

The channels, the IMU's rate limit and its yaw bias against the video heading are those of
:mod:`odin_id.measurements`; the filter and smoother are :mod:`odin_id.fusion.smoother`.

The body velocities and accelerations come from the smoothed earth-frame quantities through the
kinematics of the shared model (``odin_id.model``, no second copy of the equations):
``b_dot = R nu`` and ``eta_dot = E Omega`` with R = d b_dot / d nu and E = d eta_dot / d Omega
taken from the model's exact Jacobian, so ``nu = R^T b_dot``, ``Omega = E^-1 eta_dot``,
``nu_dot = R^T (b_ddot - (d b_dot / d eta) eta_dot)`` and
``Omega_dot = E^-1 (eta_ddot - (d eta_dot / d eta) eta_dot)``.

Noise: the documented sensor specs (:class:`FusionNoise`, the ``[fusion]`` table of experiment.toml)
or, with ``estimate_noise=True``, every channel's noise and every axis' jerk estimated from the run
by maximum likelihood over the innovations (:mod:`odin_id.fusion.noise`, docs/fusion.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import pandas as pd

from odin_id.fusion.noise import estimate_noise as _estimate_noise
from odin_id.fusion.smoother import smooth_axes
from odin_id.measurements import (
    ANGLE_CHANNELS,
    AXES,
    imu_yaw_bias,
    imu_yaw_channel,
    measurement_channels,
    video_heading_channel,
    video_heading_gate,
)
from odin_id.model import jacobian_function, wrap_angle
from odin_id.params import load_params

__all__ = [
    "FusionNoise",
    "FusionResult",
    "STATE_COLUMNS",
    "POSE_COLUMNS",
    "VELOCITY_COLUMNS",
    "ACCELERATION_COLUMNS",
    "EARTH_RATE_COLUMNS",
    "fuse",
    "noise_from_config",
]

_NOT_NUMBERS = ("estimate_noise", "estimate_axes")
POSE_COLUMNS = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")
"""eta in derived/state.csv (truth.csv names)."""
VELOCITY_COLUMNS = ("u_mps", "v_mps", "w_mps", "p_radps", "q_radps", "r_radps")
"""nu and Omega (body frame) in derived/state.csv."""
ACCELERATION_COLUMNS = ("du_mps2", "dv_mps2", "dw_mps2", "dp_radps2", "dq_radps2", "dr_radps2")
"""Their time derivatives in derived/state.csv."""
EARTH_RATE_COLUMNS = ("xd_mps", "yd_mps", "zd_mps", "rolld_radps", "pitchd_radps", "yawd_radps")
"""The earth-frame rates (eta dot) in derived/state.csv."""
STATE_COLUMNS = (
    ("t_s",)
    + POSE_COLUMNS
    + VELOCITY_COLUMNS
    + ACCELERATION_COLUMNS
    + EARTH_RATE_COLUMNS
    + tuple(c + "_sd" for c in POSE_COLUMNS + VELOCITY_COLUMNS + ACCELERATION_COLUMNS)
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
        likelihood over the innovations, :mod:`odin_id.fusion.noise`) and fuse with them (the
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
    # t0 + k dt, not np.arange(t0, ...): arange's step is (t0 + dt) - t0, off by t0's rounding (1e-6 of a
    # 20 ms step at a Unix-epoch t0 ~ 1.7e9 s, 10 us after 10 s)
    dt = 1.0 / noise.rate_hz
    t_out = t0 + dt * np.arange(int(np.floor((t1 - t0) / dt + 1e-9)) + 1)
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
    # wrong headings (another marking read as the marker) gated against the bias-corrected IMU;
    # a heading that mostly disagrees with the IMU is not used at all and the IMU is trusted
    usable = yb["heading_usable"]
    base[5], n_head_gate, n_head_nc = video_heading_gate(
        base[5], meta, noise, bias_t, bias_v, bias_ok, usable
    )
    imu_known = bias_ok or not usable
    if imu_known and not limited[0]:
        x0[5, 0] = wrap_angle(yaw_raw[0] - bias_v[0])
    elif base[5][2].size:
        x0[5, 0] = base[5][2][0]
    chans = base + [imu_yaw_channel(meta, noise, bias_t, bias_v, imu_known)]
    if estimate_noise is None:
        estimate_noise = noise.estimate_noise
    est, jerk_steps = None, None
    if estimate_noise:
        # yaw has its own jerk while spinning (the IMU rate limited): a regime seen in the data
        ti_lim = meta["imu_t"], limited.astype(float)

        def spinning(tt):
            return np.interp(tt, *ti_lim) > 0.5

        which = [AXES.index(a) for a in noise.estimated_axes]
        est = _estimate_noise(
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
    # every heading sample not used counts as rejected (the warning reads these counts): the
    # Kalman gate's, the IMU gate's and the outlier screen's (wrong-end reads)
    vh = counts["video_heading"]
    vh["rejected_against_imu"] = n_head_gate
    vh["not_compared_with_imu"] = n_head_nc
    vh["samples"] += n_head_gate + n_head_out
    vh["rejected_by_gate"] += n_head_gate + n_head_out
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
            "estimated": bool(imu_known),
        },
        "video_heading": {
            "offset_rad": float(yb["heading_offset_rad"]),
            "scatter_deg": float(yb["heading_scatter_deg"]),
            "usable": bool(usable),
            "agreement_with_imu": yb["heading_agreement"],
        },
        "rejected_total": int(sum(c["rejected_by_gate"] for c in counts.values())),
        "gate_reopened": {a: int(v) for a, v in zip(AXES, r["reopened"])},
        "track_gaps_s": float(_longest_gap(tx)),
        "log_likelihood": float(r["loglik"]),
    }
    if est is not None:
        summary["noise_estimate"] = est.summary(angle_channels=ANGLE_CHANNELS)
    return FusionResult(True, 0, "ok", state, filt, summary, yaw_bias)


def _longest_gap(t):
    return float(np.max(np.diff(t))) if t.size > 1 else float("inf")


def _kinematic_jacobians(eta, nu_om):
    """Model Jacobian A (n, 12, 12) at states with angles `eta` (n, 3) and velocities (n, 6)."""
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
    for j, c in enumerate(POSE_COLUMNS):
        cols[c] = pos[:, j]
    for j, c in enumerate(VELOCITY_COLUMNS):
        cols[c] = (nu if j < 3 else om)[:, j % 3]
    for j, c in enumerate(ACCELERATION_COLUMNS):
        cols[c] = (nud if j < 3 else omd)[:, j % 3]
    for j, c in enumerate(EARTH_RATE_COLUMNS):
        cols[c] = rate[:, j]
    for j, c in enumerate(POSE_COLUMNS):
        cols[c + "_sd"] = np.sqrt(var[:, j, 0])
    for j, c in enumerate(VELOCITY_COLUMNS):
        cols[c + "_sd"] = (sd_nu if j < 3 else sd_om)[:, j % 3]
    for j, c in enumerate(ACCELERATION_COLUMNS):
        cols[c + "_sd"] = (sd_nud if j < 3 else sd_omd)[:, j % 3]
    return pd.DataFrame(cols, columns=list(STATE_COLUMNS))
