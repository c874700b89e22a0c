"""The video clock: when frame 0 was taken on the vehicle's clock, estimated from the logs.

The standard call::

    est = estimate_video_start(t_video, xy, ok, thrusters, depth, params)   # from a pool-frame track
    est.video_start_s, est.method, est.score

Method ("path", the default)
----------------------------
The commanded thruster voltages (thrusters.csv, vehicle clock) drive the ODIN model (odin_id.simulation,
the run's parameters or Table 2) from rest, which predicts the horizontal path the vehicle should
follow. The tracked path (pool frame, video clock) must be that path shifted in time by the unknown
offset, up to a similarity (the unknown start position and start yaw, and a scale that absorbs the
model's thrust error): for every trial offset tau the complex least-squares fit

    z_track(t) ~ c * z_model(tau + t) + b        (z = x + i y, c = scale * exp(i yaw), b = start)

is solved in closed form, over the frames from `lead_s` before the first horizontal command to a few
seconds after it (before the model's drag error has accumulated). The offset with the smallest RMS
residual wins (grid at one frame, then refined to 1 ms); this is repeated for three window lengths and
the median is taken, their spread being the reported uncertainty. A free scale trades off against a
time shift while the vehicle gathers speed, so the offset is good to a few hundredths of a second, not
milliseconds (benchmarks/RESULTS.md has measured figures).

Fallback ("onset"): when the model cannot be run, the first thruster command is matched with the
first frame where the tracked vehicle has moved 3 cm from where it rested.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from odin_id.controls import thruster_voltage_control

__all__ = [
    "ClockEstimate",
    "CLOCK_METHODS",
    "EVIDENCE",
    "clock_warnings",
    "PATH_METHODS",
    "SPEED_DRAG_FACTORS",
    "estimate_video_start",
    "first_command_time",
    "predicted_path",
    "speed_offset",
]

CLOCK_METHODS = {
    "auto": "speed correlation over the whole run, then the path fit after the first command searched near it",
    "speed": "cross-correlate the tracked horizontal speed with the model-predicted speed over the whole run",
    "path": "fit the model-predicted horizontal path (from thrusters.csv) to the track over trial offsets",
    "onset": "match the first thruster command with the track's motion onset",
}


@dataclass(frozen=True)
class ClockEstimate:
    """Estimated vehicle-clock time of video frame 0.

    Attributes
    ----------
    success, status, message
        status 0 ok; 1 no thruster command in the log; 2 the vehicle does not move in the track;
        3 the command happens outside the video.
    video_start_s : float
        Vehicle-clock time of frame 0 [s] (NaN on failure).
    method : str
        Key of CLOCK_METHODS used.
    score : float
        RMS residual of the path fit [m] ("path") or NaN.
    details : dict
    """

    success: bool
    status: int
    message: str
    video_start_s: float = float("nan")
    method: str = ""
    score: float = float("nan")
    details: dict = field(default_factory=dict)


def _columns(log, names):
    """Columns of a log as a float array (n, len(names)): a DataFrame's or a dict of arrays' (the
    odin_id.runs log readers, ``as_frame`` either way)."""
    return np.column_stack([np.asarray(log[c], float) for c in names])


_VOLTS = ("h1_V", "h2_V", "h3_V", "h4_V", "v1_V", "v2_V", "v3_V", "v4_V")


def first_command_time(thrusters, threshold_V=0.05, columns=("h1_V", "h2_V", "h3_V", "h4_V")):
    """Vehicle time [s] of the first horizontal thruster command above `threshold_V`, or None."""
    v = np.abs(_columns(thrusters, columns))
    hit = np.flatnonzero(np.any(v > threshold_V, axis=1))
    return float(np.asarray(thrusters["t_s"], float)[hit[0]]) if hit.size else None


PATH_METHODS = ("rk4",)
"""predicted_path's integrators besides odin_id.simulation.METHODS: "rk4" (the default), one fixed RK4 step per
command period (at most `max_step_s`), the commands held over it; all steps in a few CasADi calls."""


def predicted_path(thrusters, params, t0_s, t1_s, depth0_m=0.0, rate_hz=100.0, method="rk4", max_step_s=0.05):
    """Horizontal path of the model driven by the logged commands, from rest at t0_s.

    Parameters
    ----------
    thrusters : pandas.DataFrame or dict of arrays
        thrusters.csv (t_s, h1_V..v4_V).
    params : VehicleParams
    t0_s, t1_s : float
        Vehicle-time span [s] (the commands from 1 s before `t0_s` are used).
    depth0_m : float, default 0
    rate_hz : float, default 100
        Output rate [1/s].
    method : str, default "rk4"
        "rk4" (:data:`PATH_METHODS`: fixed steps of at most `max_step_s` inside each zero-order-hold command,
        much faster than DOP853 and within a millimetre of it over a minute of the example runs; see
        tests/test_track_clock.py) or one of odin_id.simulation.METHODS (adaptive, rtol 1e-7).
    max_step_s : float, default 0.05
        Longest RK4 step [s].

    Returns
    -------
    t : ndarray (n,)
        Vehicle times [s].
    xy : ndarray (n, 2)
        Model earth-frame x, y [m] relative to the start (start yaw 0).
    """
    if method not in PATH_METHODS:
        from odin_id.simulation import METHODS, simulate  # (scipy.integrate: only when asked for)

        if method not in METHODS:
            raise ValueError(
                f"unknown path method {method!r}; valid: {', '.join(PATH_METHODS + tuple(METHODS))}"
            )
    t = np.asarray(thrusters["t_s"], float)
    volts = _columns(thrusters, _VOLTS)
    keep = (t >= t0_s - 1.0) & (t <= t1_s)
    t, volts = t[keep], volts[keep]
    if t.size < 2:
        raise ValueError("fewer than two thruster commands in the fit window")
    t_end = max(t1_s, t[-1] + 1e-3)
    sig = thruster_voltage_control(t - t[0], volts, params, t_end=t_end - t[0])
    x0 = np.zeros(12)
    x0[2] = depth0_m
    te = np.arange(0.0, sig.t_end, 1.0 / rate_hz)
    if method == "rk4":
        tk, xk = _rk4_states(sig, params, x0, max_step_s)
        xy = np.column_stack([np.interp(te, tk, xk[:, 0]), np.interp(te, tk, xk[:, 1])])
    else:
        xy = simulate(sig, params, x0=x0, t_eval=te, method=method, rtol=1e-7, atol=1e-9).x[:, :2]
    return te + t[0], xy - xy[0]


_CHAIN = 256  # RK4 steps per CasADi call


@lru_cache(maxsize=1)
def _rk4_chain():
    """casadi Function chain(x0[12], U[6 x N], P[27 x N], H[1 x N]) -> states after each of N RK4 steps."""
    import casadi as ca  # deferred with the model: odin track loads CasADi only when the clock needs it

    from odin_id.model import NU, NX, rhs_function
    from odin_id.schemes import SCHEMES

    f = rhs_function()
    x, u, p, h = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("p", f.size1_in(2)), ca.SX.sym("h")
    step = ca.Function("odin_rk4_step", [x, u, p, h], [SCHEMES["rk4"](f, x, u, p, h)])
    return step.mapaccum("odin_rk4_chain", _CHAIN)


def _rk4_states(signal, params, x0, max_step_s):
    """States (times (n,), states (n, 12)) of fixed RK4 steps through a zero-order-hold ControlSignal.

    Each piece is cut into equal steps of at most `max_step_s`, the control held at the piece's mean (exact
    for the hold of logged commands). Raises RuntimeError when the state leaves the finite range.
    """
    knots = np.asarray(signal.knots, float)
    dur = np.diff(knots)
    n_sub = np.maximum(1, np.ceil(dur / max_step_s - 1e-9)).astype(int)
    u = 0.5 * (np.asarray(signal.u_start, float) + np.asarray(signal.u_end, float))
    U = np.repeat(u, n_sub, axis=0)
    H = np.repeat(dur / n_sub, n_sub)
    n = H.size
    pad = (-n) % _CHAIN
    U = np.vstack([U, np.zeros((pad, U.shape[1]))])
    Hp = np.concatenate([H, np.zeros(pad)])  # h = 0 steps leave the state as it is
    chain = _rk4_chain()
    P = np.repeat(params.to_vector()[:, None], _CHAIN, axis=1)
    xs, x = [], np.asarray(x0, float)
    for i in range(0, n + pad, _CHAIN):
        X = np.asarray(chain(x, U[i : i + _CHAIN].T, P, Hp[None, i : i + _CHAIN]))
        xs.append(X.T)
        x = X[:, -1]
    X = np.vstack([np.asarray(x0, float)[None]] + xs)[: n + 1]
    if not np.all(np.isfinite(X)):
        raise RuntimeError("the model simulation of the logged commands diverged")
    return knots[0] + np.concatenate([[0.0], np.cumsum(H)]), X


def _fit_residual(tau, t_video, z, tm, zm, lo, hi, min_cover=0.8):
    """RMS residual [m] of the complex similarity fit at offset tau, over vehicle times [lo, hi].

    Offsets at which the tracked frames cover less than `min_cover` of the window are refused (a short
    overlap of two resting stretches would otherwise fit perfectly).
    """
    tv = tau + t_video
    lo, hi = max(lo, tm[0]), min(hi, tm[-1])
    m = (tv >= lo) & (tv <= hi)
    if m.sum() < 10 or (tv[m][-1] - tv[m][0]) < min_cover * (hi - lo):
        return np.inf, None
    zp = np.interp(tv[m], tm, zm.real) + 1j * np.interp(tv[m], tm, zm.imag)
    zt = z[m]
    A = np.column_stack([zp, np.ones_like(zp)])
    coef, *_ = np.linalg.lstsq(A, zt, rcond=None)
    r = zt - A @ coef
    return float(np.sqrt(np.mean(np.abs(r) ** 2))), coef


def _fit_residuals(taus, t_video, z, tm, zm, lo, hi, min_cover=0.8, block=128, return_var=False):
    """:func:`_fit_residual`'s RMS residual [m] at many offsets at once (closed-form complex least squares).

    The same numbers as the one-offset version (inf where the tracked frames cover too little of the
    window), as masked sums over `block` offsets at a time, each over the frames (`t_video` ascending)
    that one of its offsets puts in the window. `return_var`: also the variance [m^2] of the tracked
    positions in the window at each offset (NaN where the residual is inf).
    """
    taus = np.asarray(taus, float)
    out = np.full(len(taus), np.inf)
    var = np.full(len(taus), np.nan)
    lo, hi = max(lo, tm[0]), min(hi, tm[-1])
    z0 = z.mean() if z.size else 0.0
    zt = z - z0  # centred: no cancellation in the sums
    for i0 in range(0, len(taus), block):
        tb = taus[i0 : i0 + block]
        k0, k1 = (
            np.searchsorted(t_video, lo - tb.max() - 1e-6),
            np.searchsorted(t_video, hi - tb.min() + 1e-6, "right"),
        )
        if k1 - k0 < 10:
            continue
        near = slice(k0, k1)
        tv = tb[:, None] + t_video[None, near]
        m = (tv >= lo) & (tv <= hi)
        cnt = m.sum(axis=1)
        has = cnt > 0
        first = tv[np.arange(len(tv)), np.argmax(m, axis=1)]
        last = tv[np.arange(len(tv)), m.shape[1] - 1 - np.argmax(m[:, ::-1], axis=1)]
        ok = has & (cnt >= 10) & (last - first >= min_cover * (hi - lo))
        if not ok.any():
            continue
        tv, m, cnt = tv[ok], m[ok].astype(float), cnt[ok].astype(float)
        zp = np.interp(tv, tm, zm) * m
        zq = zt[None, near] * m
        sp, st = zp.sum(axis=1), zq.sum(axis=1)
        spp = (zp.real**2 + zp.imag**2).sum(axis=1)
        spt = (np.conj(zp) * zq).sum(axis=1)
        det = spp * cnt - np.abs(sp) ** 2
        good = det > 1e-12 * np.maximum(spp * cnt, 1e-300)
        c = np.where(good, (spt * cnt - np.conj(sp) * st) / np.where(good, det, 1.0), 0.0)
        b = (st - c * sp) / cnt
        r = (zq - c[:, None] * zp - b[:, None]) * m
        out[np.flatnonzero(ok) + i0] = np.sqrt((r.real**2 + r.imag**2).sum(axis=1) / cnt)
        var[np.flatnonzero(ok) + i0] = (zq.real**2 + zq.imag**2).sum(axis=1) / cnt - np.abs(st / cnt) ** 2
    return (out, var) if return_var else out


def _speed(t, z, win_s=1.0):
    """Horizontal speed [m/s] of a complex path z(t) sampled at the uniform times t (Savitzky-Golay slope)."""
    h = float(np.median(np.diff(t)))
    w = max(5, int(round(win_s / h)) | 1)
    if w > len(t):
        w = len(t) if len(t) % 2 else len(t) - 1
    return np.abs(_savgol_slope(z, w, h))


def _savgol_slope(y, w, h):
    """First derivative of a Savitzky-Golay quadratic over `w` (odd) samples of spacing `h`.

    The same as ``scipy.signal.savgol_filter(y, w, 2, deriv=1, delta=h)`` (mode "interp": the first and
    last half windows take the derivative of the quadratic fitted to the first and last `w` samples),
    without importing scipy.signal (a third of a second). Works on complex `y`.
    """
    y = np.asarray(y)
    n, m = len(y), w // 2
    k = np.arange(-m, m + 1, dtype=float)
    out = np.empty(n, dtype=np.result_type(y, float))
    if n < w or w < 3:
        raise ValueError(f"Savitzky-Golay window {w} must be odd, >= 3 and at most the {n} samples")
    out[m : n - m] = np.convolve(y, k[::-1] / (k @ k * h), "valid")
    x = np.arange(w, dtype=float)
    V = np.column_stack([np.ones(w), x, x * x])
    for sl, pos in ((slice(0, w), np.arange(m)), (slice(n - w, n), np.arange(w - m, w))):
        c = np.linalg.lstsq(V, y[sl], rcond=None)[0]
        out[sl.start + pos] = (c[1] + 2 * c[2] * pos) / h
    return out


def _speed_ncc(tau_grid, t_video, s_track, valid, tm, sm, min_overlap, block=256):
    """Normalised cross-correlation of track speed with model speed at each trial offset (NaN: too little overlap).

    At offset tau the frames that are valid and whose vehicle time tau + t lies inside the model's span
    take part; both series lose their mean over those frames. On a grid of the frame interval over
    uniform frames (speed_offset's coarse search) the sums are 1-D correlations (:func:`_lattice_sums`),
    on any other grid masked sums over `block` offsets at a time (:func:`_masked_sums`): the same numbers
    either way.
    """
    tau_grid = np.asarray(tau_grid, float)
    a = np.where(valid, s_track, 0.0)
    sums = _lattice_sums(tau_grid, t_video, a, valid, tm, sm)
    n, sa, saa, sb, sbb, sab = (
        _masked_sums(tau_grid, t_video, a, valid, tm, sm, block) if sums is None else sums
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        saa = saa - sa * sa / n
        sbb = sbb - sb * sb / n
        sab = sab - sa * sb / n
        c = sab / np.sqrt(saa * sbb)
    c[(n < min_overlap) | ~(saa * sbb > 0)] = np.nan
    return c


def _masked_sums(tau_grid, t_video, a, valid, tm, sm, block=256):
    """:func:`_speed_ncc`'s sums (n, sum a, sum a^2, sum b, sum b^2, sum a b) at each trial offset, as masked
    sums over (offsets x frames) arrays `block` offsets at a time (`a`: the track speed, 0 at invalid frames;
    b: the model speed at the frame's vehicle time)."""
    out = np.empty((6, len(tau_grid)))
    for i0 in range(0, len(tau_grid), block):
        x = tau_grid[i0 : i0 + block, None] + t_video[None, :]
        m = (valid[None, :] & (x >= tm[0]) & (x <= tm[-1])).astype(float)
        b = np.interp(x, tm, sm) * m
        am = m * a
        out[:, i0 : i0 + block] = (
            m.sum(axis=1),
            am.sum(axis=1),
            (am * a).sum(axis=1),
            b.sum(axis=1),
            (b * b).sum(axis=1),
            (am * b).sum(axis=1),
        )
    return out


def _lattice_sums(tau_grid, t_video, a, valid, tm, sm, rtol=1e-6):
    """:func:`_masked_sums` as 1-D correlations when the trial offsets and the frame times are uniform with one
    step h (to `rtol` h; else None).

    Offset l and frame k put the frame at the lattice time X_(l+k) = tau_0 + t_0 + (l + k) h: with I_j = 1
    where X_j is inside the model's span and B_j = I_j sm(X_j), n_l = sum_k valid_k I_(l+k), sum a =
    sum_k a_k I_(l+k), sum a^2 likewise (I is one run of ones: differences of cumulative sums), and
    sum b = sum_k valid_k B_(l+k), sum b^2, sum a b (np.correlate). A lattice time within 4 rtol h of the
    span's ends (a frame exactly on the first model sample, common on the coarse grid) is left out and its
    (offset, frame) pairs are taken one by one as :func:`_masked_sums` takes them, so that the same frames
    take part as there, to the last rounding.
    """
    L, n = len(tau_grid), len(t_video)
    if L < 2 or n < 2:
        return None
    h = (t_video[-1] - t_video[0]) / (n - 1)
    if not (
        h > 0
        and np.max(np.abs(t_video - (t_video[0] + h * np.arange(n)))) <= rtol * h
        and np.max(np.abs(tau_grid - (tau_grid[0] + h * np.arange(L)))) <= rtol * h
    ):
        return None
    X = tau_grid[0] + t_video[0] + h * np.arange(L + n - 1)
    edge = np.flatnonzero((np.abs(X - tm[0]) <= 4 * rtol * h) | (np.abs(X - tm[-1]) <= 4 * rtol * h))
    inside = (X >= tm[0]) & (X <= tm[-1])
    inside[edge] = False
    run = np.flatnonzero(inside)  # one run: the edge times left out lie beyond its ends
    v = valid.astype(float)
    out = np.zeros((6, L))
    if run.size:
        lag = np.arange(L)
        first, stop = np.clip(run[0] - lag, 0, n), np.clip(run[-1] + 1 - lag, 0, n)
        cum = np.vstack([np.zeros(3), np.cumsum(np.column_stack([v, a, a * a]), axis=0)])
        out[:3] = (cum[np.maximum(stop, first)] - cum[first]).T
        B = np.interp(X, tm, sm) * inside
        out[3:] = (np.correlate(B, v, "valid"), np.correlate(B * B, v, "valid"), np.correlate(B, a, "valid"))
    for j in edge:
        lag = np.arange(max(0, j - n + 1), min(L, j + 1))
        k = j - lag
        x = tau_grid[lag] + t_video[k]
        m = valid[k] & (x >= tm[0]) & (x <= tm[-1])
        lag, k, b = lag[m], k[m], np.interp(x[m], tm, sm)
        out[:, lag] += (np.ones_like(b), a[k], a[k] * a[k], b, b * b, a[k] * b)
    return out


_PATH_CACHE = {}


def model_paths(thrusters, params, depth, window_s=8.0, lead_s=1.0):
    """The model paths :func:`estimate_video_start` asks for with these logs, simulated now.

    They depend on the logs and the parameters only, not on the track: the whole-log paths of
    :func:`speed_offset` (one per :data:`SPEED_DRAG_FACTORS`) and the path fit's window after the first
    command (`window_s`, `lead_s` as given to estimate_video_start). ``track_run`` has the last forked
    tracking part make them once its part is tracked (it usually finishes before the first) and hands
    them to :func:`remember_paths`. A case that fails is left out (the estimate meets the same error and
    reports it). Returns {cache key: path}.
    """
    t_cmd = first_command_time(thrusters)
    if t_cmd is None:
        return {}
    t = np.asarray(thrusters["t_s"], float)
    depth0 = float(np.asarray(depth["depth_m"], float)[0])
    lo, hi = t_cmd - lead_s, t_cmd + window_s
    cases = [dict(t0=float(t[0]), t1=float(t[-1]), drag_factor=f) for f in SPEED_DRAG_FACTORS]
    cases.append(dict(t0=lo - 1.0, t1=hi + 1.0, rate_hz=100.0))  # as _path_offsets asks
    made = {}
    for case in cases:
        try:
            path = _cached_path(thrusters, params, depth0_m=depth0, **case)
        except (ValueError, RuntimeError):
            continue
        made[_path_key(thrusters, params, depth0_m=depth0, **case)] = path
    return made


def remember_paths(paths):
    """Put model paths made elsewhere (:func:`model_paths`, e.g. in another process) in the cache."""
    for key, path in paths.items():
        _remember_path(key, path)


def _path_key(thrusters, params, t0, t1, depth0_m, rate_hz=50.0, drag_factor=1.0):
    """What identifies a model path of :func:`_cached_path`: the logged commands, the parameters, the drag
    factor, the span, the start depth and the rate."""
    return (
        hashlib.sha1(_columns(thrusters, ("t_s",) + _VOLTS)).hexdigest(),
        params.sha256,
        drag_factor,
        t0,
        t1,
        depth0_m,
        rate_hz,
    )


def _remember_path(key, path):
    if len(_PATH_CACHE) >= 8:
        _PATH_CACHE.pop(next(iter(_PATH_CACHE)))
    _PATH_CACHE[key] = path


def _cached_path(thrusters, params, t0, t1, depth0_m, rate_hz=50.0, drag_factor=1.0):
    """predicted_path with the drag coefficients (linear and cubic) scaled by `drag_factor`, remembered for the
    last few (log, parameters, factor, span) cases: `track_run` asks for the same simulations on every clock
    pass (the scaled parameters are made only for a new case)."""
    key = _path_key(thrusters, params, t0, t1, depth0_m, rate_hz, drag_factor)
    if key not in _PATH_CACHE:
        p = (
            params
            if drag_factor == 1.0
            else params.replace(
                drag_lin=tuple(np.asarray(params.drag_lin) * drag_factor),
                drag_cubic=tuple(np.asarray(params.drag_cubic) * drag_factor),
            )
        )
        _remember_path(key, predicted_path(thrusters, p, t0, t1, depth0_m, rate_hz=rate_hz))
    return _PATH_CACHE[key]


SPEED_DRAG_FACTORS = (0.85, 1.0, 1.15)
"""Drag scalings of :func:`speed_offset`'s model runs (half the range of their offsets is its uncertainty)."""


def speed_offset(
    t_video, z, ok, thrusters, params, depth0_m=0.0, drag_factors=SPEED_DRAG_FACTORS, win_s=1.0, search=None
):
    """Video-clock offset from the correlation of the tracked and the model-predicted horizontal speed.

    The model is driven from rest by every logged command (the whole run); speed, unlike position, does
    not drift with the model's yaw or drag error, so the whole overlap of video and log takes part and a
    run that starts with a heave or tilt phase is no harder than one that starts with a surge. The model's
    drag error, though, looks like a lag (a faster or slower speed response), so the fit is repeated with
    the drag coefficients scaled by `drag_factors` and half the range of those offsets is the reported
    uncertainty. `search` = (centre, half width) [s] limits the trial offsets (default: every offset at
    which video and log overlap).

    Returns
    -------
    dict with tau_s (offset, vehicle time of frame 0 [s]), ncc (peak correlation), offsets_s (one per drag
    factor), uncertainty_s; or None when the model predicts no horizontal motion.
    """
    t = np.asarray(thrusters["t_s"], float)
    t0, t1 = float(t[0]), float(t[-1])
    valid = np.asarray(ok, bool).copy()
    zi = z.copy()
    idx = np.flatnonzero(valid)
    zi[~valid] = np.interp(t_video[~valid], t_video[idx], z[idx].real) + 1j * np.interp(
        t_video[~valid], t_video[idx], z[idx].imag
    )
    s_track = _speed(t_video, zi, win_s)
    # frames within a smoothing window of a lost frame carry interpolated speed: leave them out
    h = float(np.median(np.diff(t_video)))
    k = max(1, int(round(0.5 * win_s / h)))
    valid &= np.convolve((~np.asarray(ok, bool)).astype(int), np.ones(2 * k + 1, int), "same") == 0
    dt = h
    span = t_video[-1] - t_video[0]
    offsets, peaks = [], []
    for f in drag_factors:
        tm, pm = _cached_path(thrusters, params, t0, t1, depth0_m, drag_factor=f)
        zm = pm[:, 0] + 1j * pm[:, 1]
        if np.max(np.abs(zm)) < 0.05:
            return None
        sm = _speed(tm, zm, win_s)
        grid = np.arange(tm[0] - span, tm[-1] + dt, dt)
        if search is not None:
            near = np.abs(grid - search[0]) <= search[1]
            grid = grid[near] if near.sum() >= 3 else grid
        min_overlap = max(10, int(0.5 * valid.sum()))
        c = _speed_ncc(grid, t_video, s_track, valid, tm, sm, min_overlap)
        if not np.isfinite(c).any():
            return None
        i = int(np.nanargmax(c))
        fine = np.arange(grid[i] - 1.5 * dt, grid[i] + 1.5 * dt + 1e-9, 0.002)
        cf = _speed_ncc(fine, t_video, s_track, valid, tm, sm, min_overlap)
        j = int(np.nanargmax(cf))
        offsets.append(float(fine[j]))
        peaks.append(float(cf[j]))
    k = list(drag_factors).index(1.0) if 1.0 in drag_factors else len(offsets) // 2
    unc = 0.5 * (max(offsets) - min(offsets)) if len(offsets) > 1 else float("nan")
    return {
        "tau_s": offsets[k],
        "ncc": peaks[k],
        "offsets_s": offsets,
        "drag_factors": list(drag_factors),
        "uncertainty_s": unc,
    }


YAW_RATE_LIMIT_RAD_S = np.deg2rad(6.0)
"""Fastest yaw change [rad/s] ODIN's IMU follows (docs/synth.md): IMU samples turning at (nearly) this rate
lag the true heading and are left out of the heading evidence."""

EVIDENCE = {
    "onset": "the first thruster command against the track's motion onset (the model's delay to move added)",
    "speed": "the tracked horizontal speed against the model-predicted speed, over the whole overlap",
    "path": "the model-predicted path after the first command fitted to the track (similarity fit)",
    "depth": "the depth log against the tracked apparent radius (1 / radius grows with depth)",
    "heading": "the IMU yaw against the tracked heading (a constant offset absorbed)",
}
"""The pieces of evidence :func:`estimate_video_start` combines (details["evidence"] keys)."""

MIN_PEAK = {"speed": 0.4, "path": 0.8, "depth": 0.5, "heading": 0.5}
"""Lowest peak correlation (the path fit: sqrt of the share of the track's variance it explains) for a
correlation curve to count as evidence."""

MODEL_ERROR_S = 0.05
"""Allowance [s, 1 sd] added in quadrature to the model-based pieces (speed, path, onset): a vehicle whose
drag and thrust differ from the model's by up to 20 % shifts their offsets by this much (tests/_clocksim.py
runs measure it), which their residuals do not show."""

CHECK_ONLY = ("heading", "onset")
"""Pieces that vote on agreement but do not move the estimate: the tracked heading lags the IMU's
rate-limited yaw in turns, and the motion onset carries the model's delay to move, so both are biased by
a tenth of a second or more where the speed and path fits are not."""

REPORT_ONLY = ("depth",)
"""Pieces reported in details["evidence"] but neither combined nor voting: the apparent radius also
changes off the camera axis, which follows the horizontal motion, so the depth piece's offset can be
biased by tenths of a second with a small fitted uncertainty (tests/_clocksim.py runs); it needs the
radius corrected for the horizontal position first."""

MAX_PIECE_SD_S = 0.5
"""A piece of evidence whose own uncertainty exceeds this [s] says too little to combine or to disagree."""

AMBIGUOUS_RATIO = 0.7
"""The best peak of the combined score is not clearly better than the second when the second reaches this
fraction of it."""


def _to_grid(t, y, valid, h, max_gap):
    """Frames (times `t`, values `y`, usable where `valid`) on the uniform grid t[0] + k h.

    Linear interpolation between the two valid frames around each grid time, masked where they are
    more than `max_gap` apart (a lost stretch) or the grid time lies outside the valid frames. Returns
    (grid times, values, mask)."""
    n = int(np.floor((t[-1] - t[0]) / h + 1e-9)) + 1
    g = t[0] + h * np.arange(n)
    tv, yv = t[valid], y[valid]
    if tv.size < 2:
        return g, np.zeros(n, dtype=np.asarray(y).dtype), np.zeros(n, bool)
    j = np.clip(np.searchsorted(tv, g), 1, tv.size - 1)
    t0, t1 = tv[j - 1], tv[j]
    w = np.clip((g - t0) / (t1 - t0), 0.0, 1.0)
    out = yv[j - 1] + w * (yv[j] - yv[j - 1])
    m = (t1 - t0 <= max_gap) & (g >= tv[0] - 1e-9) & (g <= tv[-1] + 1e-9)
    return g, np.where(m, out, 0), m


def _xcorr(x, y, n_lags):
    """c[l] = sum_k x[l + k] conj(y[k]) for l = 0 .. n_lags - 1 (FFT; len(x) = n_lags + len(y) - 1)."""
    n = len(x)
    size = 1 << int(np.ceil(np.log2(max(2, n))))
    cplx = np.iscomplexobj(x) or np.iscomplexobj(y)
    if cplx:
        c = np.fft.ifft(np.fft.fft(x, size) * np.conj(np.fft.fft(y, size)))
    else:
        c = np.fft.irfft(np.fft.rfft(x, size) * np.conj(np.fft.rfft(y, size)), size)
    return c[:n_lags]


def _lattice_ncc(a, ma, B, mb, min_n, return_n=False):
    """Normalised cross-correlation of a track series `a` (uniform grid, usable where `ma`) with a log series
    `B` sampled on the offset lattice (usable where `mb`; len(B) = n_lags + len(a) - 1), at every lag.

    At lag l frame k meets log sample l + k; both lose their mean over the pairs usable on both sides.
    Complex series give the modulus (a constant phase between them is absorbed). NaN where fewer than
    `min_n` pairs take part or a side is constant. `return_n`: also the number of pairs at each lag."""
    L = len(B) - len(a) + 1
    maf, mbf = ma.astype(float), mb.astype(float)
    A, Bm = np.where(ma, a, 0), np.where(mb, B, 0)
    n = np.rint(_xcorr(mbf, maf, L).real)
    sa = np.conj(_xcorr(mbf, A, L))  # sum a over the pairs
    saa = _xcorr(mbf, np.abs(A) ** 2, L).real
    sb = _xcorr(Bm, maf, L)
    sbb = _xcorr(np.abs(Bm) ** 2, maf, L).real
    sab = _xcorr(Bm, A, L)  # sum conj(a) b
    with np.errstate(invalid="ignore", divide="ignore"):
        va = saa - np.abs(sa) ** 2 / n
        vb = sbb - np.abs(sb) ** 2 / n
        c = (sab - np.conj(sa) * sb / n) / np.sqrt(va * vb)
    c = np.abs(c) if np.iscomplexobj(c) and (np.iscomplexobj(a) or np.iscomplexobj(B)) else c.real
    c[(n < min_n) | ~(va > 1e-12 * np.maximum(saa, 1e-300)) | ~(vb > 1e-12 * np.maximum(sbb, 1e-300))] = (
        np.nan
    )
    return (c, n) if return_n else c


def _shift_fit(tau, g, a, ma, b_at, h, sigma=True):
    """The affine fit a ~ alpha + beta b(tau + g) at one offset, and the 1-sd uncertainty of tau it gives.

    `b_at(t)` returns (values, usable) of the log series. The offset's variance is the residual variance
    over beta^2 sum |b'|^2, times the residuals' correlation length in samples (1 + 2 sum of their
    autocorrelation up to its first zero: model errors are smooth, not white). Returns (ncc, sigma [s],
    pairs) or None."""
    b, mb = b_at(tau + g)
    m = ma & mb
    if m.sum() < 20:
        return None
    x, y = b[m], a[m]
    xc, yc = x - x.mean(), y - y.mean()
    sxx = float(np.sum(np.abs(xc) ** 2))
    syy = float(np.sum(np.abs(yc) ** 2))
    if sxx <= 0 or syy <= 0:
        return None
    beta = np.sum(np.conj(xc) * yc) / sxx
    ncc = float(np.abs(np.sum(np.conj(yc) * xc)) / np.sqrt(sxx * syy))
    if not np.iscomplexobj(beta):
        ncc = float(np.sum(yc * xc) / np.sqrt(sxx * syy))
    if not sigma:
        return ncc, np.nan, int(m.sum())
    r = np.zeros(len(g), dtype=np.result_type(a, b, complex) if np.iscomplexobj(a) else float)
    r[m] = yc - beta * xc
    b1, m1 = b_at(tau + g + 0.5 * h)
    b0, m0 = b_at(tau + g - 0.5 * h)
    md = m & m0 & m1
    slope2 = float(np.sum(np.abs((b1 - b0)[md] / h) ** 2)) * m.sum() / max(md.sum(), 1)
    if slope2 <= 0 or beta == 0:
        return None
    var_r = float(np.sum(np.abs(r[m]) ** 2) / max(m.sum() - 2, 1))
    kappa = _correlation_length(r, m)
    sigma = np.sqrt(var_r * kappa / (np.abs(beta) ** 2 * slope2))
    return ncc, float(sigma), int(m.sum())


def _correlation_length(r, m, max_lag=300):
    """1 + 2 sum_k rho_k of a masked residual series up to the first non-positive rho (at least 1)."""
    rr = np.where(m, r, 0)
    n = len(rr)
    size = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.fft(rr, size)
    ac = np.fft.ifft(f * np.conj(f))[: min(max_lag, n)].real
    fm = np.fft.rfft(m.astype(float), size)
    cnt = np.rint(np.fft.irfft(fm * np.conj(fm), size)[: min(max_lag, n)])
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (ac / np.maximum(cnt, 1)) / (ac[0] / max(cnt[0], 1))
    kappa = 1.0
    for k in range(1, len(rho)):
        if not (rho[k] > 0) or cnt[k] < 10:
            break
        kappa += 2 * rho[k]
    return kappa


def _peaks(curve, sep):
    """Indices of the local maxima of `curve` (NaN: none), best first, at least `sep` samples apart."""
    c = np.where(np.isfinite(curve), curve, -np.inf)
    out = []
    order = np.argsort(-c)
    taken = np.zeros(len(c), bool)
    for i in order:
        if not np.isfinite(c[i]) or len(out) >= 5:
            break
        if taken[i]:
            continue
        lo, hi = max(0, i - 1), min(len(c), i + 2)
        if c[i] >= c[lo:hi].max():
            out.append(int(i))
        taken[max(0, i - sep) : i + sep + 1] = True
    return out


def _refine(evaluate, tau0, h, step=0.002, reach_s=0.0):
    """The offset near `tau0` where `evaluate(tau)` (a score) peaks: the best of a grid of step h within
    `reach_s`, then a fine grid of `step` within 1.5 h of it (moved on while the best is at its edge), then
    the vertex of the parabola through the best point and its neighbours. None: no finite score."""
    if reach_s > 0:
        coarse = tau0 + h * np.arange(-int(round(reach_s / h)), int(round(reach_s / h)) + 1)
        s = np.array([evaluate(t) for t in coarse])
        if not np.isfinite(s).any():
            return None
        tau0 = float(coarse[int(np.nanargmax(s))])
    for _ in range(10):
        fine = np.arange(tau0 - 1.5 * h, tau0 + 1.5 * h + 1e-9, step)
        s = np.array([evaluate(t) for t in fine])
        if not np.isfinite(s).any():
            return None
        j = int(np.nanargmax(s))
        if 0 < j < len(s) - 1:
            break
        tau0 = float(fine[j])
    if 0 < j < len(s) - 1 and np.all(np.isfinite(s[j - 1 : j + 2])):
        d = s[j - 1] - 2 * s[j] + s[j + 1]
        if d < 0:
            return float(fine[j] + 0.5 * step * (s[j - 1] - s[j + 1]) / d)
    return float(fine[j])


def _interp_log(t_log, values, valid=None):
    """b_at(t) -> (values, usable) of a log series: linear interpolation inside the log's span (complex
    values interpolated as they are); `valid` marks usable log samples (default all)."""
    t_log = np.asarray(t_log, float)
    v = np.asarray(values)
    ok = np.ones(len(t_log), bool) if valid is None else np.asarray(valid, bool)

    def at(t):
        inside = (t >= t_log[0]) & (t <= t_log[-1])
        if np.iscomplexobj(v):
            out = np.interp(t, t_log, v.real) + 1j * np.interp(t, t_log, v.imag)
        else:
            out = np.interp(t, t_log, v)
        if valid is not None:
            inside &= np.interp(t, t_log, ok.astype(float)) > 0.999
        return out, inside

    return at


def _log_on_lattice(b_at, tau_lo, g0, h, n_lattice):
    """A log series sampled at the lattice times tau_lo + g0 + j h (j < n_lattice): (values, usable)."""
    return b_at(tau_lo + g0 + h * np.arange(n_lattice))


def _speed_on_grid(zg, mg, h, win_s=1.0):
    """Horizontal speed [m/s] of the grid path, usable where the smoothing window holds no masked sample."""
    w = max(5, int(round(win_s / h)) | 1)
    idx = np.flatnonzero(mg)
    if idx.size < w:
        return np.zeros(len(zg)), np.zeros(len(zg), bool)
    k = np.arange(len(zg))
    zf = np.interp(k, idx, zg[idx].real) + 1j * np.interp(k, idx, zg[idx].imag)
    w = min(w, len(zg) if len(zg) % 2 else len(zg) - 1)
    s = np.abs(_savgol_slope(zf, w, h))
    usable = np.convolve((~mg).astype(int), np.ones(w, int), "same") == 0
    return s, usable


def _rate_limited_heading(pg, mp, h, rate_limit, smooth_s=0.3, max_gap_s=1.0):
    """The tracked heading (unit phasors on the grid, usable where `mp`) as a yaw-rate-limited IMU reports it.

    The heading is smoothed over `smooth_s`, unwrapped (across a gap of at most `max_gap_s` the shorter
    way round, interpolated inside it) and passed through the same rate limit as the IMU. A limiter's
    output depends on where it started; the IMU's and this one's agree from the first sample at which
    both have caught up with the heading, so the samples before the first catch-up after frame 0 and after
    each longer gap are masked. Returns (phasors, usable, caught, broken): caught where the limiter is on the heading,
    broken at the first usable sample after a long gap. `rate_limit` None: the heading as it is.
    """
    if rate_limit is None or not np.isfinite(rate_limit) or mp.sum() < 5:
        return pg, mp, np.ones(len(mp), bool), np.zeros(len(mp), bool)
    n = len(pg)
    w = max(1, int(round(smooth_s / h)) | 1)
    num = np.convolve(np.where(mp, pg, 0), np.ones(w), "same")
    den = np.convolve(mp.astype(float), np.ones(w), "same")
    idx = np.flatnonzero(mp)
    ang = np.unwrap(np.angle(num[idx] / np.maximum(den[idx], 1e-9)))
    a = np.interp(np.arange(n), idx, ang)
    gap = np.diff(idx) * h > max_gap_s
    broken = np.zeros(n, bool)  # the first usable sample after a long gap (and frame 0's)
    broken[idx[0]] = True
    broken[idx[1:][gap]] = True
    step = rate_limit * h
    out = np.empty(n)
    caught = np.zeros(n, bool)
    out[0], caught[0] = a[0], False
    for k in range(1, n):
        d = a[k] - out[k - 1]
        caught[k] = abs(d) <= step
        out[k] = a[k] if caught[k] else out[k - 1] + np.copysign(step, d)
    return np.exp(1j * out), caught & mp, caught, broken


def _since_caught(caught, broken):
    """Samples from the first `caught` one after each `broken` one (and after the start) on."""
    usable = np.zeros(len(caught), bool)
    on = False
    for k in range(len(caught)):
        if broken[k]:
            on = False
        on = on or bool(caught[k])
        usable[k] = on
    return usable


def _heading_at(ti, yaw, rate_limit, mp, caught, broken):
    """b_at for the heading piece at the grid times tau + g: the IMU yaw phasor, usable from the first sample
    at which both the IMU (its yaw turning slower than the limit) and the rate-limited track heading have
    caught up with the true heading (after frame 0 and each long gap): from there on both limiters give
    the same output."""
    plain = _interp_log(ti, np.exp(1j * np.unwrap(yaw)))
    follows = _interp_log(ti, _imu_follows(ti, yaw, rate_limit).astype(float))

    def at(x):
        b, inside = plain(x)
        f = follows(x)[0] > 0.999
        return b, inside & mp & f & caught

    return at


def _imu_follows(t, yaw, rate_limit, win_s=0.3):
    """IMU samples whose yaw follows the true heading: the smoothed yaw rate below 0.8 of the rate limit."""
    h = float(np.median(np.diff(t)))
    w = max(5, int(round(win_s / h)) | 1)
    if rate_limit is None or not np.isfinite(rate_limit) or len(t) < w:
        return np.ones(len(t), bool)
    rate = _savgol_slope(np.unwrap(yaw), w, h)
    return np.abs(rate) < 0.8 * rate_limit


def estimate_video_start(
    t_video,
    xy,
    ok,
    thrusters,
    depth,
    params,
    method="auto",
    window_s=8.0,
    lead_s=1.0,
    speed_search=None,
    radius_px=None,
    heading_rad=None,
    imu=None,
    min_overlap_s=None,
    yaw_rate_limit_rad_s=YAW_RATE_LIMIT_RAD_S,
):
    """Estimate the vehicle-clock time of video frame 0 from a pool-frame track and the run's logs.

    Every offset at which video and logs overlap by at least `min_overlap_s` is searched. The pieces of
    evidence (:data:`EVIDENCE`) that can be made each give a correlation curve over those offsets on a
    lattice of the frame interval (the track resampled onto a uniform grid, gaps masked, so that dropped
    frames and a variable frame rate are handled): their peak-significance scores (a curve's value less its
    median over all offsets, over its robust spread) are summed, and the best peak of the sum is the
    estimate's neighbourhood. There each piece is refined to its own offset with a 1-sd uncertainty (from
    the fit's residuals and the curvature of the signal, the model-based ones widened by their
    drag-scaling spread), and the offsets are combined by inverse variance, the uncertainty inflated by
    the scatter between them (Birge ratio). A piece disagrees when its offset is more than 3 sd from the
    combination or its own best peak is elsewhere.

    Parameters
    ----------
    t_video : ndarray (n,)
        Each frame's own time on the video clock [s] (the container's timestamps), increasing; not
        necessarily uniform.
    xy : ndarray (n, 2)
        Tracked pool position [m] (NaN where lost).
    ok : ndarray of bool (n,)
        Frames with a position.
    thrusters, depth : pandas.DataFrame or dict of arrays
        The run's thruster and depth logs as ``odin_id.runs.read_thrusters`` / ``read_depth`` give them.
    params : VehicleParams
        The vehicle model the paths are predicted with.
    method : str, default "auto"
        One of CLOCK_METHODS: "auto" combines every piece of evidence; "speed", "path", "onset" use that one
        only (over the whole search range).
    window_s, lead_s : float, default 8, 1
        The path fit's window after / before the first horizontal command [s] (refined over 0.5, 0.75 and
        1 times `window_s`, half the range of those offsets added to its uncertainty).
    speed_search : (float, float), optional
        (centre, half width) [s]: search only these offsets (a later pass of ``track_run`` near the first
        pass's estimate); the second-best peak is then the best within that span only.
    radius_px : ndarray (n,), optional
        The sphere's tracked image radius [px] per frame: the depth evidence.
    heading_rad : ndarray (n,), optional
        Tracked pool-frame heading [rad] per frame (NaN where unknown), with `imu`: the heading evidence.
    imu : pandas.DataFrame or dict of arrays, optional
        The IMU log (t_s, yaw_rad, ...).
    min_overlap_s : float, optional
        Least overlap of video and logs searched [s] (default: a quarter of the shorter of the two, at
        least 5 s).
    yaw_rate_limit_rad_s : float, default YAW_RATE_LIMIT_RAD_S
        The IMU's yaw rate limit (None: the IMU follows any turn).

    Returns
    -------
    ClockEstimate
        ``details`` has "evidence" ({name: {offset_s, uncertainty_s, peak, peak_offset_s, agrees}}),
        "agree", "disagreeing", "uncertainty_s", "best_score", "second_peak_s", "second_score",
        "ambiguous", and the onset's and the speed correlation's figures.
    """
    if method not in CLOCK_METHODS:
        raise ValueError(f"unknown clock method {method!r}; valid: {', '.join(CLOCK_METHODS)}")
    thr = thrusters
    t_cmd = first_command_time(thr)
    if t_cmd is None:
        return ClockEstimate(False, 1, "thrusters.csv has no horizontal thruster command to align with")
    t_video = np.asarray(t_video, float)
    xy = np.asarray(xy, float)
    if t_video.size > 1 and np.any(np.diff(t_video) < 0):
        raise ValueError("frame times (t_video) must not decrease")
    ok = np.asarray(ok, bool) & np.all(np.isfinite(xy), axis=1)
    ok &= np.concatenate([[True], np.diff(t_video) > 0])  # a repeated timestamp: the first frame only
    if ok.sum() < 10:
        return ClockEstimate(False, 2, "too few tracked frames")
    z = xy[:, 0] + 1j * xy[:, 1]
    onset = _onset(t_video, z, ok)
    if onset is None:
        return ClockEstimate(False, 2, "the tracked vehicle never moves 3 cm from where it starts")
    t_move, at_rest_s, move_m = onset
    details = {
        "first_command_s": t_cmd,
        "motion_onset_video_s": t_move,
        "onset_estimate_s": t_cmd - t_move,
    }
    t_thr = np.asarray(thr["t_s"], float)
    depth0 = float(np.asarray(depth["depth_m"], float)[0])
    h = float(np.median(np.diff(t_video[ok])))
    g, zg, mg = _to_grid(t_video, z, ok, h, 2.5 * h)
    span_v = g[-1] - g[0]
    log_lo, log_hi = float(t_thr[0]), float(t_thr[-1])
    span_l = log_hi - log_lo
    if min_overlap_s is None:
        min_overlap_s = max(5.0, 0.25 * min(span_v, span_l))
    m_ov = min(min_overlap_s, 0.9 * span_v, 0.9 * span_l)
    tau_lo, tau_hi = log_lo - g[-1] + m_ov, log_hi - g[0] - m_ov
    if speed_search is not None:
        tau_lo = max(tau_lo, speed_search[0] - speed_search[1])
        tau_hi = min(tau_hi, speed_search[0] + speed_search[1])
    if tau_hi < tau_lo:
        return ClockEstimate(False, 3, "video and logs never overlap by enough", details=details)
    L = int(np.floor((tau_hi - tau_lo) / h)) + 1
    lattice = tau_lo + h * np.arange(L)
    n_lat = L + len(g) - 1
    details["search_s"] = [float(lattice[0]), float(lattice[-1])]
    min_n = max(20, int(0.5 * m_ov / h))
    use = EVIDENCE if method == "auto" else (method,)

    curves, refine, errors, pairs = {}, {}, {}, {}
    # -- speed
    if "speed" in use:
        try:
            tm, pm = _cached_path(thr, params, log_lo, log_hi, depth0)
            zm = pm[:, 0] + 1j * pm[:, 1]
            if np.max(np.abs(zm)) < 0.05:
                raise ValueError("the model predicts no horizontal motion")
            sg, ms = _speed_on_grid(zg, mg, h)
            sm_at = _interp_log(tm, _speed(tm, zm))
            B, mb = _log_on_lattice(sm_at, tau_lo, g[0], h, n_lat)
            curves["speed"], pairs["speed"] = _lattice_ncc(sg, ms, B, mb, min_n, return_n=True)
            refine["speed"] = (sg, ms, sm_at, True)
        except (ValueError, RuntimeError) as exc:
            errors["speed"] = str(exc)
    # -- depth against the apparent radius
    if "depth" in use and radius_px is not None:
        r = np.asarray(radius_px, float)
        good = ok & np.isfinite(r) & (r > 0)
        if good.sum() >= 20:
            _, ig, mi = _to_grid(t_video, np.where(good, 1.0 / np.where(good, r, 1.0), 0.0), good, h, 2.5 * h)
            d_at = _interp_log(np.asarray(depth["t_s"], float), np.asarray(depth["depth_m"], float))
            B, mb = _log_on_lattice(d_at, tau_lo, g[0], h, n_lat)
            curves["depth"], pairs["depth"] = _lattice_ncc(ig, mi, B, mb, min_n, return_n=True)
            refine["depth"] = (ig, mi, d_at, True)
    # -- heading against the IMU yaw
    if "heading" in use and heading_rad is not None and imu is not None:
        hd = np.asarray(heading_rad, float)
        good = ok & np.isfinite(hd)
        if good.sum() >= 20:
            _, pg, mp = _to_grid(t_video, np.exp(1j * np.where(good, hd, 0.0)), good, h, 2.5 * h)
            pg = np.where(mp, pg / np.maximum(np.abs(pg), 1e-9), 0)
            pl, mu, caught, broken = _rate_limited_heading(pg, mp, h, yaw_rate_limit_rad_s)
            ti, yaw = np.asarray(imu["t_s"], float), np.asarray(imu["yaw_rad"], float)
            y_at = _interp_log(ti, np.exp(1j * np.unwrap(yaw)))
            B, mb = _log_on_lattice(y_at, tau_lo, g[0], h, n_lat)
            curves["heading"], pairs["heading"] = _lattice_ncc(pl, mu, B, mb, min_n, return_n=True)
            refine["heading"] = (
                pl,
                mp,
                _heading_at(ti, yaw, yaw_rate_limit_rad_s, mp, caught, broken),
                False,
            )
    # -- the path after the first command
    # the path fit and the onset need the first command inside the video: the video must show the vehicle
    # at rest before it moves (a vehicle moving at frame 0 was commanded before it)
    if "path" in use and at_rest_s < 0.5:
        errors["path"] = "the vehicle is moving at frame 0: the first command is before the video"
    elif "path" in use:
        lo, hi = t_cmd - lead_s, t_cmd + window_s
        try:
            tmp, pmp = _cached_path(thr, params, lo - 1.0, hi + 1.0, depth0, rate_hz=100.0)
            zmp = pmp[:, 0] + 1j * pmp[:, 1]
            if np.max(np.abs(zmp)) < 0.05:
                raise ValueError(
                    "the model predicts no horizontal motion in the window after the first command"
                )
            w_fit = min(window_s, max(1.0, 0.9 * span_v - lead_s))
            rms, var = _fit_residuals(
                lattice, t_video[ok], z[ok], tmp, zmp, lo, t_cmd + w_fit, return_var=True
            )
            with np.errstate(invalid="ignore", divide="ignore"):
                c = np.sqrt(np.clip(1.0 - rms**2 / var, 0.0, 1.0))
            c[~np.isfinite(rms)] = np.nan
            if np.isfinite(c).any():
                curves["path"] = c
            else:
                errors["path"] = "the first command falls outside the video"
        except (ValueError, RuntimeError) as exc:
            errors["path"] = str(exc)

    evidence = {}
    usable = {}
    for name, c in curves.items():
        if not np.isfinite(c).any():
            continue
        i = int(np.nanargmax(c))
        evidence[name] = {"peak": float(c[i]), "peak_offset_s": float(lattice[i])}
        if c[i] >= MIN_PEAK[name]:
            usable[name] = c
        else:
            evidence[name]["note"] = f"peak {c[i]:.2f} below {MIN_PEAK[name]}: not used"
    # the onset counts when the video shows the vehicle at rest before it moves and the log rests before
    # the first command
    onset_ok = "onset" in use and at_rest_s >= 0.5 and t_cmd - log_lo >= 0.5
    if method == "onset":
        if not onset_ok:
            return ClockEstimate(False, 3, "the motion onset is not in the video", details=details)
    elif not usable:
        why = "; ".join(f"{k}: {v}" for k, v in errors.items()) or "no correlation peak is clear enough"
        return ClockEstimate(
            False, 3, f"no clock evidence ({why})", details={**details, "evidence": evidence}
        )

    # the combined score over every offset
    # the combined score over every offset: the sum of the whole-overlap correlations' Fisher z, each
    # weighted by the square root of its share of pairs (a short overlap correlates well by chance) (the path
    # fit only when it is the method asked for: it is local to the first command and refines below; the
    # depth piece is a check near the peak: the apparent radius also changes off the camera axis, which
    # follows the horizontal motion and gives it false peaks)
    sep = max(3, int(round(1.0 / h)))
    total = np.zeros(L)
    global_ = [k for k in usable if k not in ("path", "depth") or k == method]
    for name in global_:
        weight = np.sqrt(pairs[name] / max(pairs[name].max(), 1.0)) if name in pairs else 1.0
        total += weight * np.arctanh(np.clip(np.nan_to_num(usable[name], nan=0.0), 0.0, 0.999))
    if global_:
        pk = _peaks(total, sep)
        i1 = pk[0]
        i2 = pk[1] if len(pk) > 1 else None
        tau1 = float(lattice[i1])
    else:  # onset only
        i1, i2, tau1 = None, None, None

    def command_in_video(tau):
        return g[0] + 0.2 <= t_cmd - tau <= g[-1] - 0.5 * window_s

    # the onset's own offset: the model's time to move as far as the track's threshold, after the command
    if onset_ok and (tau1 is None or command_in_video(tau1)):
        on = _onset_offset(thr, params, depth0, t_cmd, t_move, move_m, h, lead_s, window_s)
        if on is not None:
            evidence["onset"] = on
            if tau1 is None:
                tau1 = on["offset_s"]
    if tau1 is None:
        return ClockEstimate(False, 3, "no clock evidence", details={**details, "evidence": evidence})

    # each usable piece refined near the combined peak
    for name in usable:
        c = usable[name]
        if name == "path" and not command_in_video(tau1):
            evidence[name]["note"] = "the first command is outside the video at the combined peak"
            continue
        j0 = int(np.clip(np.searchsorted(lattice, tau1 - 0.5), 0, L - 1))
        j1 = int(np.clip(np.searchsorted(lattice, tau1 + 0.5), 1, L))
        seg = c[j0:j1]
        if not np.isfinite(seg).any():
            evidence[name]["note"] = "no correlation at the combined peak"
            continue
        jl = j0 + int(np.nanargmax(seg))
        if name != "path":
            jl = int(np.clip(np.searchsorted(lattice, tau1), 0, L - 1))
        if name == "path":
            res = _refine_path(
                t_video, z, ok, thr, params, depth0, t_cmd, window_s, lead_s, float(lattice[jl]), h
            )
        else:
            res = _refine_corr(name, refine[name], g, float(lattice[jl]), h, thr, params, depth0, zg, mg)
        if res is None:
            evidence[name]["note"] = "no fit at the combined peak"
            continue
        evidence[name].update(res)
        evidence[name]["local_peak"] = float(c[jl])
    # inverse-variance combination, agreement
    for k in ("speed", "path", "onset"):
        if "uncertainty_s" in evidence.get(k, {}):
            evidence[k]["uncertainty_s"] = float(np.hypot(evidence[k]["uncertainty_s"], MODEL_ERROR_S))
    for v in evidence.values():
        if v.get("uncertainty_s", 0.0) > MAX_PIECE_SD_S:
            v["note"] = f"too broad (+-{v['uncertainty_s']:.2f} s): not used"
            v["offset_s_broad"] = v.pop("offset_s")
    if "offset_s" in evidence.get("depth", {}):  # reported, not combined (see REPORT_ONLY)
        evidence["depth"]["note"] = "reported only: not combined"
    fitted = {
        k: v
        for k, v in evidence.items()
        if k not in REPORT_ONLY and "offset_s" in v and np.isfinite(v.get("uncertainty_s", np.nan))
    }
    if any(k not in CHECK_ONLY for k in fitted):  # the precise pieces set the estimate, the others check it
        fitted = {k: v for k, v in fitted.items() if k not in CHECK_ONLY}
    if not fitted:
        return ClockEstimate(
            False, 3, "no clock evidence could be refined", details={**details, "evidence": evidence}
        )
    off = np.array([v["offset_s"] for v in fitted.values()])
    sd = np.array([max(v["uncertainty_s"], 1e-4) for v in fitted.values()])
    wt = 1.0 / sd**2
    tau = float(np.sum(wt * off) / np.sum(wt))
    sd_mean = float(np.sqrt(1.0 / np.sum(wt)))
    if len(off) > 1:
        chi2 = float(np.sum(wt * (off - tau) ** 2))
        birge = np.sqrt(chi2 / (len(off) - 1))
        unc = sd_mean * max(1.0, birge)
    else:
        unc = sd_mean
    if "heading" not in fitted:  # model-based pieces share the model's error (heading only checks)
        unc = max(unc, MODEL_ERROR_S)
    disagree = []
    for name, v in evidence.items():
        if name in REPORT_ONLY:
            continue
        if "offset_s" in v and np.isfinite(v.get("uncertainty_s", np.nan)):
            v["agrees"] = bool(abs(v["offset_s"] - tau) <= 3.0 * np.hypot(v["uncertainty_s"], unc))
        # a strong piece whose own best peak lies elsewhere votes against
        if name in global_ and abs(v["peak_offset_s"] - tau) > max(1.0, 3 * v.get("uncertainty_s", 0.0)):
            lp = v.get("local_peak", 0.0)
            if np.arctanh(min(v["peak"], 0.999)) - np.arctanh(np.clip(lp, 0.0, 0.999)) > 0.5:
                v["agrees"] = False
                v["note"] = f"its own best peak is at {v['peak_offset_s']:.3f} s ({v['peak']:.2f})"
        if v.get("agrees") is False:
            disagree.append(name)
    best = float(total[i1]) if i1 is not None else float("nan")
    second = float(total[i2]) if i2 is not None else float("nan")
    ambiguous = bool(i2 is not None and second >= AMBIGUOUS_RATIO * best)
    if "onset" in evidence and not usable:
        ambiguous = False
    details.update(
        {
            "evidence": evidence,
            "agree": not disagree,
            "disagreeing": disagree,
            "uncertainty_s": float(unc),
            "best_score": best,
            "second_peak_s": float(lattice[i2]) if i2 is not None else None,
            "second_score": second if i2 is not None else None,
            "ambiguous": ambiguous,
            "frame_interval_s": h,
        }
    )
    if "speed" in evidence and "offset_s" in evidence["speed"]:
        sp = evidence["speed"]
        details.update(
            {
                "speed_offset_s": sp["offset_s"],
                "ncc": sp.get("local_peak", sp["peak"]),
                "speed_uncertainty_s": sp["uncertainty_s"],
            }
        )
    used = ", ".join(f"{k} {v['offset_s']:.3f}+-{v['uncertainty_s']:.3f} s" for k, v in fitted.items())
    msg = f"clock evidence combined ({used}): {tau:.3f} +- {unc:.3f} s"
    if disagree:
        msg += f"; disagreeing: {', '.join(disagree)}"
    if ambiguous:
        msg += f"; a second peak at {lattice[i2]:.3f} s scores {second / best:.0%} of the best"
    return ClockEstimate(True, 0, msg, tau, method, best, details)


def _onset(t_video, z, ok):
    """(video time [s] of the motion onset, seconds at rest before it, the distance threshold [m]), or None.

    The onset is the first frame from which the vehicle stays more than max(3 cm, 4 x the noise of its
    first frames) away from where it rested for 5 frames in a row."""
    zs = z[ok]
    rest = zs[: max(10, int(ok.sum() * 0.02))]
    c0 = np.median(rest.real) + 1j * np.median(rest.imag)
    noise = 1.4826 * np.median(np.abs(rest - c0))
    thr = max(0.03, 4.0 * noise)
    far = (np.abs(z - c0) > thr) & ok
    run5 = np.convolve(far.astype(int), np.ones(5, int), "full")[4:] == 5
    moved = run5 if run5.any() else far
    if not moved.any():
        return None
    k = int(np.argmax(moved))
    first = int(np.argmax(ok))
    return float(t_video[k]), float(t_video[k] - t_video[first]), float(thr)


def _onset_offset(thr, params, depth0, t_cmd, t_move, move_m, h, lead_s, window_s):
    """The onset evidence: {offset_s, uncertainty_s} from the model's time to move `move_m` after t_cmd."""
    try:
        tm, pm = _cached_path(
            thr, params, t_cmd - lead_s - 1.0, t_cmd + window_s + 1.0, depth0, rate_hz=100.0
        )
    except (ValueError, RuntimeError):
        return None
    d = np.abs((pm[:, 0] - pm[0, 0]) + 1j * (pm[:, 1] - pm[0, 1]))
    far = np.flatnonzero((d > move_m) & (tm >= t_cmd))
    if not far.size:
        return None
    delay = float(tm[far[0]] - t_cmd)
    # a thrust error of 20 % changes the time to cover a distance from rest by ~10 %; the frame interval
    # and the threshold crossing add a frame or so
    sd = float(np.sqrt((0.1 * delay) ** 2 + h**2 + 0.02**2))
    return {"offset_s": t_cmd + delay - t_move, "uncertainty_s": sd, "model_delay_s": delay}


def _refine_corr(name, series, g, tau0, h, thr, params, depth0, zg, mg):
    """A correlation piece refined near tau0: {offset_s, uncertainty_s, ncc} (the speed's uncertainty
    widened by half the range of its offsets over SPEED_DRAG_FACTORS)."""
    a, ma, b_at, _ = series

    def score(t):
        r = _shift_fit(t, g, a, ma, b_at, h, sigma=False)
        return np.nan if r is None else (r[0] if np.isfinite(r[0]) else np.nan)

    tau = _refine(score, tau0, h, reach_s=0.5)
    if tau is None:
        return None
    fit = _shift_fit(tau, g, a, ma, b_at, h)
    if fit is None:
        return None
    out = {"offset_s": tau, "uncertainty_s": fit[1], "ncc": fit[0], "fit_sd_s": fit[1]}
    if name == "speed":
        t_thr = np.asarray(thr["t_s"], float)
        offs = []
        for f in SPEED_DRAG_FACTORS:
            if f == 1.0:
                offs.append(tau)
                continue
            try:
                tm, pm = _cached_path(thr, params, float(t_thr[0]), float(t_thr[-1]), depth0, drag_factor=f)
            except (ValueError, RuntimeError):
                continue
            zm = pm[:, 0] + 1j * pm[:, 1]
            bf = _interp_log(tm, _speed(tm, zm))

            def sc(t, bf=bf):
                r = _shift_fit(t, g, a, ma, bf, h, sigma=False)
                return np.nan if r is None else r[0]

            t_f = _refine(sc, tau, h)
            if t_f is not None:
                offs.append(t_f)
        spread = 0.5 * (max(offs) - min(offs)) if len(offs) > 1 else 0.0
        out.update({"offsets_s": offs, "drag_factors": list(SPEED_DRAG_FACTORS), "drag_spread_s": spread})
        out["uncertainty_s"] = float(np.hypot(fit[1], spread))
    return out


def _refine_path(t_video, z, ok, thr, params, depth0, t_cmd, window_s, lead_s, tau0, h):
    """The path piece refined near tau0 over three windows: {offset_s, uncertainty_s, residual_m, ...}."""
    path = _path_offsets(t_video, z, ok, thr, params, depth0, t_cmd, window_s, lead_s, tau0, 2 * h)
    if isinstance(path, str):
        return None
    taus, fits, windows = path
    k = int(np.argsort(taus)[len(taus) // 2])
    tau = taus[k]
    w, rms, coef = fits[k]
    spread = 0.5 * (max(taus) - min(taus)) if len(taus) > 1 else 0.0
    lo, hi = t_cmd - lead_s, t_cmd + w
    tm, pm = _cached_path(thr, params, lo - 1.0, hi + 1.0 + (window_s - w), depth0, rate_hz=100.0)
    zm = pm[:, 0] + 1j * pm[:, 1]
    sd = _path_sigma(tau, t_video[ok], z[ok], tm, zm, lo, hi)
    if sd is None:
        return None
    return {
        "offset_s": tau,
        "uncertainty_s": float(np.hypot(sd, spread)),
        "fit_sd_s": sd,
        "window_spread_s": spread,
        "offsets_s": taus,
        "fit_windows_s": windows,
        "residual_m": rms,
        "scale": float(np.abs(coef[0])),
        "start_yaw_rad": float(np.angle(coef[0])),
    }


def _path_sigma(tau, tz, zz, tm, zm, lo, hi):
    """1-sd of the path fit's offset at tau: residual variance x correlation length / (|c|^2 sum |z_m'|^2)."""
    rms, coef = _fit_residual(tau, tz, zz, tm, zm, lo, hi)
    if coef is None:
        return None
    tv = tau + tz
    lo, hi = max(lo, tm[0]), min(hi, tm[-1])
    m = (tv >= lo) & (tv <= hi)
    zp = np.interp(tv[m], tm, zm.real) + 1j * np.interp(tv[m], tm, zm.imag)
    r = zz[m] - coef[0] * zp - coef[1]
    vm = np.gradient(zm, tm)
    v = np.interp(tv[m], tm, vm.real) + 1j * np.interp(tv[m], tm, vm.imag)
    s2 = float(np.sum(np.abs(v) ** 2)) * abs(coef[0]) ** 2
    if s2 <= 0:
        return None
    kappa = _correlation_length(r, np.ones(len(r), bool))
    return float(np.sqrt(np.mean(np.abs(r) ** 2) * kappa / s2))


def clock_warnings(estimate, max_uncertainty_s=0.1):
    """The "clock-uncertain" warnings of a clock estimate (a list, empty when it is sure).

    One warning when the evidence disagrees, the uncertainty exceeds `max_uncertainty_s`, or the best peak
    of the combined score is not clearly better than the second (:data:`AMBIGUOUS_RATIO`); the message
    says which and names ``--video-start S`` and ``video.start_s`` in experiment.toml.
    """
    from odin_id.stage_warnings import stage_warning

    if not estimate.success:
        return []
    d = estimate.details
    why = []
    if d.get("disagreeing"):
        ev = d.get("evidence", {})
        parts = [
            f"{k} says {ev[k]['offset_s']:.3f} s" if "offset_s" in ev.get(k, {}) else k
            for k in d["disagreeing"]
        ]
        why.append(f"the evidence disagrees ({', '.join(parts)})")
    unc = d.get("uncertainty_s")
    if unc is None or not np.isfinite(unc):
        why.append("its uncertainty is unknown")
    elif unc > max_uncertainty_s:
        why.append(f"it is uncertain by +-{unc:.2f} s")
    if d.get("ambiguous"):
        why.append(
            f"a second peak at {d['second_peak_s']:.3f} s scores {d['second_score'] / d['best_score']:.0%} of the best"
        )
    if not why:
        return []
    return [
        stage_warning(
            "clock-uncertain",
            f"the video clock estimate {estimate.video_start_s:.3f} s (vehicle time of frame 0) is not sure: "
            f"{'; '.join(why)}; give the video start with --video-start S or video.start_s in experiment.toml",
        )
    ]


def _path_offsets(t_video, z, ok, thr, params, depth0, t_cmd, window_s, lead_s, centre, half_width):
    """Path fits after the first command over three window lengths, offsets searched within centre +- half_width.

    Returns (offsets [s], fits [(window, rms, coef)], windows) or a string saying why there is no fit.
    """
    lo, hi = t_cmd - lead_s, t_cmd + window_s
    try:
        tm, pm = _cached_path(thr, params, lo - 1.0, hi + 1.0, depth0, rate_hz=100.0)
    except (ValueError, RuntimeError) as exc:
        return f"model path unavailable ({exc})"
    zm = pm[:, 0] + 1j * pm[:, 1]
    if np.max(np.abs(zm)) < 0.05:
        return "the model predicts no horizontal motion in the window after the first command"
    tz, zz = t_video[ok], z[ok]
    dt = float(np.median(np.diff(t_video))) if t_video.size > 1 else 1 / 30
    span = t_video[-1] - t_video[0]
    # the fit window must fit in the video: shorter runs get shorter windows
    windows = [w for w in (0.5 * window_s, 0.75 * window_s, window_s) if lead_s + w <= 0.9 * span]
    if not windows:
        windows = [max(1.0, 0.9 * span - lead_s)]
    grid = np.arange(t_cmd - span, t_cmd + dt, dt)
    near = np.abs(grid - centre) <= half_width
    grid = grid[near] if near.any() else grid
    taus, fits = [], []
    for w in windows:
        lo, hi = t_cmd - lead_s, t_cmd + w
        res = _fit_residuals(grid, tz, zz, tm, zm, lo, hi)
        if not np.isfinite(res).any():
            continue
        i = int(np.nanargmin(res))
        fine = np.arange(grid[i] - 1.5 * dt, grid[i] + 1.5 * dt + 1e-9, 0.001)
        rf = _fit_residuals(fine, tz, zz, tm, zm, lo, hi)
        j = int(np.argmin(rf))
        taus.append(float(fine[j]))
        fits.append((w, float(rf[j]), _fit_residual(fine[j], tz, zz, tm, zm, lo, hi)[1]))
    if not taus:
        return "the first command falls outside the video"
    return taus, fits, windows
