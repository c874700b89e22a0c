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


def _fit_residuals(taus, t_video, z, tm, zm, lo, hi, min_cover=0.8, block=128):
    """:func:`_fit_residual`'s RMS residual [m] at many offsets at once (closed-form complex least squares).

    The same numbers as the one-offset version (inf where the tracked frames cover too little of the
    window), as masked sums over `block` offsets at a time, each over the frames (`t_video` ascending)
    that one of its offsets puts in the window.
    """
    taus = np.asarray(taus, float)
    out = np.full(len(taus), np.inf)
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
    return out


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
):
    """Estimate the vehicle-clock time of video frame 0 from a pool-frame track and the run's logs.

    Parameters
    ----------
    t_video : ndarray (n,)
        Frame times on the video clock (k / fps) [s].
    xy : ndarray (n, 2)
        Tracked pool position [m] (NaN where lost).
    ok : ndarray of bool (n,)
        Frames with a position.
    thrusters, depth : pandas.DataFrame or dict of arrays
        The run's thruster and depth logs as ``odin_id.runs.read_thrusters`` / ``read_depth`` give them.
    params : VehicleParams
        The vehicle model the paths are predicted with.
    method : str, default "auto"
        One of CLOCK_METHODS (:func:`speed_offset` for "speed"). "auto" takes the path fit when the model
        predicts horizontal motion after the first command, searched within +-max(0.3 s, 3 x the speed
        estimate's uncertainty) of the speed estimate, and the speed estimate otherwise; the motion onset
        is used only when neither can be made, and the message says so.
    speed_search : (float, float), optional
        (centre, half width) [s] of the speed correlation's trial offsets (``track_run``'s later passes
        search within 1 s of the previous pass's speed offset); default: all.
    window_s, lead_s : float, default 8, 1
        Fit window after / before the first horizontal command [s]. The fit is made over windows of
        0.5, 0.75 and 1 times `window_s` (those that fit in the video); the median offset is returned and
        half their range is reported as ``details["uncertainty_s"]``.

    Returns
    -------
    ClockEstimate
    """
    if method not in CLOCK_METHODS:
        raise ValueError(f"unknown clock method {method!r}; valid: {', '.join(CLOCK_METHODS)}")
    thr = thrusters
    t_cmd = first_command_time(thr)
    if t_cmd is None:
        return ClockEstimate(False, 1, "thrusters.csv has no horizontal thruster command to align with")
    t_video = np.asarray(t_video, float)
    ok = np.asarray(ok, bool) & np.all(np.isfinite(xy), axis=1)
    if ok.sum() < 10:
        return ClockEstimate(False, 2, "too few tracked frames")
    z = xy[:, 0] + 1j * xy[:, 1]
    zs = z[ok]
    rest = zs[: max(10, int(ok.sum() * 0.02))]
    c0 = np.median(rest.real) + 1j * np.median(rest.imag)
    noise = 1.4826 * np.median(np.abs(rest - c0))
    far = np.abs(z - c0) > max(0.03, 4.0 * noise)
    far &= ok
    # moved: the first frame from which the vehicle stays away for 5 frames in a row
    run5 = np.convolve(far.astype(int), np.ones(5, int), "full")[4:] == 5
    moved = run5 if run5.any() else far
    if not moved.any():
        return ClockEstimate(False, 2, "the tracked vehicle never moves 3 cm from where it starts")
    t_move = float(t_video[np.argmax(moved)])
    onset = t_cmd - t_move  # the vehicle starts moving a little after the command: a first guess
    details = {"first_command_s": t_cmd, "motion_onset_video_s": t_move, "onset_estimate_s": onset}
    if method == "onset":
        return ClockEstimate(
            True, 0, "motion onset matched to the first thruster command", onset, "onset", details=details
        )
    depth0 = float(np.asarray(depth["depth_m"], float)[0])
    centre, half_width, sp = onset, max(3.0, 0.25 * (t_video[-1] - t_video[0])), None
    if method in ("speed", "auto"):
        try:
            sp = speed_offset(t_video, z, ok, thr, params, depth0, search=speed_search)
        except (ValueError, RuntimeError) as exc:
            details["speed_error"] = str(exc)
        if sp is not None:
            details.update(
                {
                    "speed_offset_s": sp["tau_s"],
                    "ncc": sp["ncc"],
                    "speed_offsets_s": sp["offsets_s"],
                    "drag_factors": sp["drag_factors"],
                    "speed_uncertainty_s": sp["uncertainty_s"],
                }
            )
            centre, half_width = sp["tau_s"], max(0.3, 3.0 * sp["uncertainty_s"])
    speed_est = None
    if sp is not None:
        msg = (
            f"tracked speed correlated with the model-predicted speed over the whole run (peak {sp['ncc']:.2f}, "
            f"+-{sp['uncertainty_s']:.3f} s for a +-15 % drag error)"
        )
        if sp["ncc"] < 0.5:
            msg += "; weak correlation: check the estimate or give --video-start"
        speed_est = ClockEstimate(
            True,
            0,
            msg,
            sp["tau_s"],
            "speed",
            float("nan"),
            {**details, "uncertainty_s": sp["uncertainty_s"]},
        )
        if method == "speed":
            return speed_est
    path = _path_offsets(t_video, z, ok, thr, params, depth0, t_cmd, window_s, lead_s, centre, half_width)
    if isinstance(path, str):
        if speed_est is not None:
            return ClockEstimate(
                True,
                0,
                speed_est.message + f" (path refinement skipped: {path})",
                speed_est.video_start_s,
                "speed",
                float("nan"),
                {**speed_est.details, "path_skipped": path},
            )
        details["path_error"] = path
        if "outside the video" in path:
            return ClockEstimate(False, 3, path, details=details)
        return ClockEstimate(
            True,
            0,
            f"{path}; motion onset used (uncertain by seconds: give --video-start if it is known)",
            onset,
            "onset",
            details=details,
        )
    taus, fits, windows = path
    k = int(np.argsort(taus)[len(taus) // 2])
    tau = taus[k]
    w, rms, coef = fits[k]
    spread = 0.5 * (max(taus) - min(taus)) if len(taus) > 1 else float("nan")
    details.update(
        {
            "fit_windows_s": windows,
            "offsets_s": taus,
            "uncertainty_s": spread,
            "scale": float(np.abs(coef[0])),
            "start_yaw_rad": float(np.angle(coef[0])),
            "residual_m": rms,
        }
    )
    if len(taus) < 2:
        msg = (
            "model-predicted path fitted to the track over one short window only (a short run): the offset "
            "is uncertain, give --video-start if it is known"
        )
    else:
        msg = f"model-predicted path fitted to the track over {len(taus)} windows (spread +-{spread:.3f} s)"
    if sp is not None:
        msg += f", searched within +-{half_width:.2f} s of the speed correlation's {sp['tau_s']:.3f} s"
    return ClockEstimate(True, 0, msg, tau, "auto" if method == "auto" else "path", rms, details)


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
