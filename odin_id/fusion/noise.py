"""Noise levels of the fusion estimated from the data: maximum likelihood over the innovations.

The standard call (``odin_id.fusion.fuse(..., estimate_noise=True)`` does it for you)::

    est = estimate_noise(channels, jerk)       # the fusion's channels and its default jerk per axis
    est.channel_sd["video_x"], est.jerk        # estimated sd [m or rad] and jerk density per axis
    channels = est.apply(channels)             # the same channels with the estimated noise

Each earth-frame axis of the fusion is its own linear-Gaussian state-space model (white-jerk
constant acceleration, scalar measurements), so the Kalman filter's log-likelihood of the data
of one axis,

    log L = -1/2 sum_i (nu_i^2 / S_i + log(2 pi S_i)),

depends only on that axis' jerk density q and the variances of its measurement channels. With
``q = s^2 lambda``, every channel variance a fixed ratio times ``s^2`` and the prior scaled by
``s^2`` too, the filter's innovations do not depend on ``s`` and the variances scale with it, so
``s^2`` is concentrated out exactly: ``s^2_hat = mean(nu_i^2 / S~_i)`` of the unit-scale filter,
and the profile log-likelihood ``-N/2 log s^2_hat - 1/2 sum log S~_i`` is a function of lambda
(and of the variance ratio of a second channel, yaw: IMU and video heading) alone. The filter is
started diffuse in each data window and its first three innovations (the state's dimension) are
not scored (the diffuse likelihood; for q -> 0 it gives the unbiased RSS / (N - 3) of a quadratic
fit). The profile is maximised on a log grid (one vectorised filter pass evaluates the whole
grid), refined on a finer grid around the best point and interpolated by a quadratic.

Outliers: the coarse pass applies the fusion's Mahalanobis gate with the default noise (re-decided
at the ungated optimum when that rejects over 1 % of the samples: defaults far too small must not
trim real noise away); the fine pass applies it at the coarse estimate.

Yaw has two process regimes: the steps where the IMU is rate limited (spinning) get their own jerk
density, estimated jointly (``regimes``).

Cost: each pass is one Python loop over the measurements of the axis; on runs longer than
``max_data_s`` the estimation uses ``n_windows`` windows spread over the run (each filter started
diffuse), a sub-problem of fixed size whose estimates are as consistent as the whole run's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from odin_id.fusion.smoother import transition
from odin_id.measurements import AXES

__all__ = ["NoiseEstimate", "estimate_noise", "profile_loglik"]

_P0 = np.diag([1e6, 1e8, 1e8])  # diffuse prior, in units of the scale variance s^2
_BURN = 3  # innovations not scored after a diffuse start (state dimension)
_MIN_SAMPLES = 50  # a channel (or a regime) needs this many samples to be estimated
# the search, in decades of (lambda = q / s^2, q_fast / q, variance ratio): (half span, step)
_COARSE_1 = ((5.0, 0.5),)  # one channel
_COARSE_2 = ((4.0, 0.5), None, (3.0, 0.5))  # two channels
_COARSE_FAST = ((3.0, 0.5), (3.0, 0.5), None)  # then both regimes' jerk, at the variance ratio found
_FINE_STEP = {1: 0.1, 2: 0.125, 3: 0.25}  # fine grid: +-0.5 decade around the optimum


@dataclass(frozen=True)
class NoiseEstimate:
    """Result of :func:`estimate_noise`.

    Attributes
    ----------
    channel_sd : dict
        Channel name -> estimated noise sd [m or rad] of the channel's nominal sample (per-sample
        weights such as the heading confidence are kept relative to it).
    jerk : ndarray, shape (6,)
        Estimated white-jerk spectral density per axis x, y, z, roll, pitch, yaw [m^2/s^5, rad^2/s^5].
    default_sd, default_jerk : dict, ndarray
        The values they replace.
    samples : dict
        Channel name -> number of scored innovations.
    rejected : dict
        Channel name -> samples left out by the gate in the final pass.
    kept_default : dict
        Axis name -> why that axis kept its defaults (absent: estimated).
    windows_s : list of (float, float)
        Data windows used [s].
    loglik : dict
        Axis name -> {"default", "estimate"}: profile log-likelihood at the defaults (coarse pass)
        and at the estimate (fine pass, on the same windows).
    seconds : float
        Wall time of the estimation [s].
    jerk_fast : dict
        Axis name -> jerk density of its fast regime (yaw while spinning), when it has one.
    at_bound : dict
        Axis name -> which parameter's likelihood was largest at the end of its search (the
        estimate is taken there: poorly determined by the data).
    """

    success: bool
    status: int
    message: str
    channel_sd: dict
    jerk: np.ndarray
    default_sd: dict
    default_jerk: np.ndarray
    samples: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)
    kept_default: dict = field(default_factory=dict)
    windows_s: list = field(default_factory=list)
    loglik: dict = field(default_factory=dict)
    seconds: float = 0.0
    jerk_fast: dict = field(default_factory=dict)
    at_bound: dict = field(default_factory=dict)

    def apply(self, channels):
        """The channels (fusion tuples) with their sigma scaled to the estimated noise."""
        out = []
        for axis, t, z, sigma, wrap, name in channels:
            f = self.channel_sd[name] / self.default_sd[name] if name in self.channel_sd else 1.0
            out.append((axis, t, z, np.asarray(sigma, float) * f, wrap, name))
        return out

    def summary(self, angle_channels=()):
        """Plain dict for fusion.json: every estimate beside the default it replaces (angles in deg)."""
        deg = 180.0 / np.pi
        ch = {}
        for name in self.default_sd:
            k = deg if name in angle_channels else 1.0
            ch[name] = {
                "sd": float(self.channel_sd[name] * k),
                "default_sd": float(self.default_sd[name] * k),
                "unit": "deg" if name in angle_channels else "m",
                "samples": int(self.samples.get(name, 0)),
                "rejected_by_gate": int(self.rejected.get(name, 0)),
                "estimated": name in self.samples and self.samples[name] >= _MIN_SAMPLES,
            }
        proc = {
            a: {
                "jerk": float(self.jerk[i]),
                "default_jerk": float(self.default_jerk[i]),
                "unit": "m^2/s^5" if i < 3 else "rad^2/s^5",
                "estimated": a in self.loglik,
            }
            for i, a in enumerate(AXES)
        }
        for a, v in self.jerk_fast.items():
            proc[a]["jerk_fast"] = float(v)
        return {
            "method": "maximum likelihood over the Kalman innovations (profile over the scale, vectorised "
            "log grid + quadratic refinement); yaw jerk_fast: while the IMU yaw is rate limited",
            "success": self.success,
            "message": self.message,
            "channels": ch,
            "process": proc,
            "kept_default": dict(self.kept_default),
            "at_search_bound": dict(self.at_bound),
            "windows_s": [list(map(float, w)) for w in self.windows_s],
            "loglik": self.loglik,
            "seconds": float(self.seconds),
        }


def _events(chans, windows):
    """Merge the channels of one axis (same times for every stacked dataset) into an event list.

    chans: list over channels c of (t (m_c,), Z (m_c, D), w (m_c,), wrap, regime (m_c,) int)
    """
    t = np.concatenate([c[0] for c in chans])
    ch = np.concatenate([np.full(c[0].size, i) for i, c in enumerate(chans)])
    Z = np.concatenate([c[1] for c in chans], axis=0)
    w = np.concatenate([c[2] for c in chans])
    wrap = np.concatenate([np.full(c[0].size, bool(c[3])) for c in chans])
    reg = np.concatenate([c[4] for c in chans]).astype(int)
    o = np.lexsort((ch, t))
    t, ch, Z, w, wrap, reg = t[o], ch[o], Z[o], w[o], wrap[o], reg[o]
    keep = np.zeros(t.size, bool)
    reset = np.zeros(t.size, bool)
    for a, b in windows:
        m = (t >= a) & (t <= b)
        if m.any():
            keep |= m
            reset[np.argmax(m)] = True
    t, ch, Z, w, wrap, reg, reset = t[keep], ch[keep], Z[keep], w[keep], wrap[keep], reg[keep], reset[keep]
    dt = np.diff(t, prepend=t[0] if t.size else 0.0)
    return {"t": t, "ch": ch, "Z": Z, "w": w, "wrap": wrap, "reset": reset, "dt": dt, "reg": reg}


def _filter_pass(ev, members, gate=None, ref=None, ref_scale2=None, reopen=np.inf):
    """Unit-scale Kalman filters of D stacked datasets x B parameter points over one event list.

    Parameters
    ----------
    ev : dict from :func:`_events` (Z has D columns).
    members : (lam (D, B, R), ratio (D, B, C))
        q / s^2 of each point in each process regime r [1/s^5] (the regime of the step ending at
        an event is ``ev["reg"]``) and the variance of channel c / s^2 (column 0 is 1).
    gate : float, optional
        Mahalanobis gate [sd]; decided for all points of dataset d by point ``ref[d]`` with the
        absolute scale variance ``ref_scale2[d]`` (the same samples are left out for every point).
    reopen : int
        Consecutive rejections after which dataset d restarts diffuse (the fusion's gate reopening).

    Returns
    -------
    nis (D, B), logS (D, B), n (D,) scored, rejected (D, C), n_channel (D, C) scored
    """
    lam, ratio = members
    Z = ev["Z"]
    m, D = Z.shape
    B, R = lam.shape[1], lam.shape[2]
    C = ratio.shape[2]
    M = D * B
    dm = np.repeat(np.arange(D), B)
    ZM = Z[:, dm]
    lamR = [np.ascontiguousarray(lam.reshape(M, R)[:, r : r + 1]) for r in range(R)]
    rcol = [np.ascontiguousarray(ratio.reshape(M, C)[:, c]) for c in range(C)]
    p0 = _P0.reshape(9)
    x = np.zeros((M, 3))
    P = np.tile(p0, (M, 1))  # covariances flattened row-major (M, 9)
    nis, logS = np.zeros(M), np.zeros(M)
    n = np.zeros(D, int)
    nc = np.zeros((D, C), int)
    burn = np.zeros(D, int)
    run_rej = np.zeros(D, int)
    rejected = np.zeros((D, C), int)
    refM = None if gate is None else [int(r_) + d * B for d, r_ in enumerate(ref)]
    thr = None if gate is None else [gate * gate * float(v) for v in np.broadcast_to(ref_scale2, (D,))]
    # per-event data as Python scalars, transitions looked up by index (the loop is the cost)
    dts = ev["dt"]
    keys = np.round(dts, 9)
    uniq, kidx = np.unique(keys, return_inverse=True)
    table = []
    for dt in uniq:
        F, Q = transition(float(dt))
        # vec(F P F^T) = (F kron F) vec(P): one matrix product for the whole batch
        table.append((np.ascontiguousarray(F.T), np.kron(F, F).T.copy(), Q.reshape(1, 9)))
    step = ((dts > 0) & ~ev["reset"]).tolist()
    t_reset, t_ch, t_w, t_wrap, t_reg = (ev[k].tolist() for k in ("reset", "ch", "w", "wrap", "reg"))
    kidx = kidx.tolist()
    prodS = np.ones(M)  # log S summed as the log of products of 8 (one log per 8 events)
    n_prod = 0
    fast_n = [0] * C  # scored events with every dataset scored (counted at the end)
    burning = False
    two_pi = 2 * np.pi
    for i in range(m):
        zM = ZM[i]
        if t_reset[i]:
            x[:] = 0.0
            x[:, 0] = zM
            P[:] = p0
            burn[:] = _BURN
            burning = True
            run_rej[:] = 0
        elif step[i]:
            Ft, FF, Qf = table[kidx[i]]
            x = x @ Ft
            P = P @ FF
            P += lamR[t_reg[i]] * Qf
        c = t_ch[i]
        w = t_w[i]
        S = P[:, 0] + (rcol[c] if w == 1.0 else rcol[c] * w)
        nu = zM - x[:, 0]
        if t_wrap[i]:
            nu = (nu + np.pi) % two_pi - np.pi
        acc = None
        if refM is not None:
            rej = [nu.item(refM[d]) ** 2 > thr[d] * S.item(refM[d]) for d in range(D)]
            if any(rej):
                rej = np.array(rej)
                lost = rej & (run_rej + 1 >= reopen)
                if lost.any():  # the filter lost this dataset: restart it diffuse here
                    lm = lost[dm]
                    x[lm] = 0.0
                    x[lm, 0] = zM[lm]
                    P[lm] = p0
                    burn[lost] = _BURN
                    burning = True
                    S = np.where(lm, P[:, 0] + rcol[c] * w, S)
                    nu = np.where(lm, 0.0, nu)
                rej = rej & ~lost
                run_rej = np.where(rej, run_rej + 1, 0)
                rejected[rej, c] += 1
                acc = ~rej
            elif run_rej.any():
                run_rej[:] = 0
        row = P[:, 0:3]
        K = row / S[:, None]
        if acc is not None:
            K *= acc[dm][:, None]
        x += K * nu[:, None]
        P -= (K[:, :, None] * row[:, None, :]).reshape(M, 9)
        if not burning and acc is None:
            nis += nu * nu / S
            prodS *= S
            fast_n[c] += 1
        else:
            score = burn == 0
            if acc is not None:
                score &= acc
            if score.any():
                sM = score[dm]
                nis += np.where(sM, nu * nu / S, 0.0)
                prodS *= np.where(sM, S, 1.0)
                n += score
                nc[score, c] += 1
            if burning:
                dec = burn > 0
                if acc is not None:
                    dec &= acc
                burn[dec] -= 1
                burning = bool(burn.any())
        n_prod += 1
        if n_prod == 8:
            logS += np.log(prodS)
            prodS[:] = 1.0
            n_prod = 0
    logS += np.log(prodS)
    n += sum(fast_n)
    nc += np.array(fast_n)[None, :]
    return nis.reshape(D, B), logS.reshape(D, B), n, rejected, nc


def _offsets(dims):
    """Grid offsets (B, 3) [decades] over the active dimensions ((half, step) or None)."""
    axes = [
        np.arange(-int(round(d[0] / d[1])), int(round(d[0] / d[1])) + 1) * d[1] if d else np.zeros(1)
        for d in (tuple(dims) + (None,) * (3 - len(dims)))
    ]
    G = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([g.ravel() for g in G])


def _members(base, offs):
    """(lam (D, B, 2), ratio (D, B, 2)) from log10 (lambda, fast factor, ratio) centres (D, 3) + offsets (B, 3)."""
    L = base[:, None, :] + offs[None, :, :]
    lam = 10.0 ** np.stack([L[..., 0], L[..., 0] + L[..., 1]], axis=2)
    ratio = np.stack([np.ones(L.shape[:2]), 10.0 ** L[..., 2]], axis=2)
    return lam, ratio


def profile_loglik(nis, logS, n):
    """Profile log-likelihood and the concentrated scale variance from unit-scale filter sums.

    Parameters
    ----------
    nis, logS : ndarray (D, B)
        Sums of nu^2 / S~ and log S~ over the scored innovations.
    n : ndarray (D,)
        Number of scored innovations.

    Returns
    -------
    ll (D, B), s2 (D, B)
    """
    n = np.maximum(np.asarray(n, float), 1.0)[:, None]
    s2 = nis / n
    with np.errstate(divide="ignore", invalid="ignore"):
        ll = -0.5 * (n * (np.log(2 * np.pi * s2) + 1.0) + logS)
    return ll, s2


def _refine(offs, ll, ls2, step, active):
    """Quadratic interpolation of ll (and log s2) around the best grid point of a fine grid.

    Returns (offset (3,), log10 s2, ll) at the maximum of the quadratic fitted to the best point
    and its grid neighbours (clipped to one step), or at the best point when that fit has no maximum.
    """
    b = int(np.argmax(ll))
    act = np.flatnonzero(active)
    near = np.all(np.abs(offs[:, act] - offs[b, act]) <= 1.01 * step, axis=1)
    X = offs[near][:, act] - offs[b, act]
    k = act.size
    pairs = [(i, j) for i in range(k) for j in range(i, k)]

    def design(x):
        return np.column_stack(
            [np.ones(len(x))] + [x[:, i] for i in range(k)] + [x[:, i] * x[:, j] for i, j in pairs]
        )

    if X.shape[0] >= 1 + k + len(pairs):
        A = design(X)
        c_ll = np.linalg.lstsq(A, ll[near], rcond=None)[0]
        c_s2 = np.linalg.lstsq(A, ls2[near], rcond=None)[0]
        g = c_ll[1 : 1 + k]
        H = np.zeros((k, k))
        for (i, j), c in zip(pairs, c_ll[1 + k :]):
            H[i, j] += c if i != j else 2 * c
            if i != j:
                H[j, i] += c
        if np.all(np.linalg.eigvalsh(H) < 0):
            d = np.clip(np.linalg.solve(H, -g), -step, step)
            out = offs[b].copy()
            out[act] += d
            return out, float(design(d[None])[0] @ c_s2), float(design(d[None])[0] @ c_ll)
    return offs[b].copy(), float(ls2[b]), float(ll[b])


def _windows(t0, t1, max_data_s, n_windows):
    if t1 - t0 <= max_data_s:
        return [(t0, t1)]
    w = max_data_s / n_windows
    starts = t0 + (t1 - t0 - w) * np.arange(n_windows) / max(n_windows - 1, 1)
    return [(float(s), float(s + w)) for s in starts]


def _at_edge(offs, dims):
    """Names of the dimensions whose best offset lies on the edge of the search."""
    out = []
    for j, d in enumerate(tuple(dims) + (None,) * (3 - len(dims))):
        if d and abs(offs[j]) >= d[0] - 1e-9:
            out.append(
                ("jerk", "fast-regime jerk", "variance ratio")[j]
                + (" (lower end)" if offs[j] < 0 else " (upper end)")
            )
    return out


def estimate_noise(
    channels, jerk, gate_sigma=5.0, gate_reopen=10, max_data_s=300.0, n_windows=6, t_range=None, regimes=None
):
    """Maximum-likelihood noise of every measurement channel and the jerk density of every axis.

    Parameters
    ----------
    channels : list of (axis, t (m,), z (m,), sigma (m,), is_angle, name)
        The fusion's measurement channels (:func:`odin_id.measurements.measurement_channels` order; the
        sigma arrays hold the defaults). The smallest sigma of a channel is its nominal sd; the
        per-sample shape sigma / nominal (heading confidence) is kept.
    jerk : array_like, shape (6,)
        Default jerk spectral density per axis [m^2/s^5, rad^2/s^5] (centre of the search).
    gate_sigma : float, default 5.0
        The fusion's Mahalanobis gate [sd].
    gate_reopen : int, default 10
    max_data_s : float, default 300.0
        Longer runs are estimated on `n_windows` windows of max_data_s / n_windows [s] spread
        over the run (each started diffuse), which bounds the cost.
    n_windows : int, default 6
    t_range : (float, float), optional
        Time span of the data [s] (default: that of the channels).
    regimes : dict, optional
        Axis index -> callable ``fast(t) -> bool array``: the steps ending at times where it is
        true have their own jerk density (yaw: while the IMU is rate limited, i.e. spinning).

    Returns
    -------
    NoiseEstimate
        ``success`` False (and the defaults kept) when no axis had enough data; an axis without
        enough samples or with a degenerate likelihood (constant data) keeps its defaults, named in
        ``kept_default``; a maximum at the edge of the search is taken there and named in ``at_bound``.
    """
    t_start = time.perf_counter()
    jerk = np.asarray(jerk, float)
    if jerk.shape != (6,) or not np.all(np.isfinite(jerk)) or np.any(jerk <= 0):
        raise ValueError(f"estimate_noise: `jerk` must be 6 positive numbers, got {jerk}")
    regimes = dict(regimes or {})
    chans = [
        (int(a), np.asarray(t, float), np.asarray(z, float), np.asarray(s, float), bool(w), str(nm))
        for a, t, z, s, w, nm in channels
    ]
    default_sd = {c[5]: float(np.min(c[3])) for c in chans if c[1].size}
    if t_range is None:
        ts = [c[1] for c in chans if c[1].size]
        if not ts:
            raise ValueError("estimate_noise: the channels hold no samples")
        t_range = (min(float(t[0]) for t in ts), max(float(t[-1]) for t in ts))
    windows = _windows(float(t_range[0]), float(t_range[1]), float(max_data_s), int(n_windows))
    # what is found, filled in group by group (NoiseEstimate's channel_sd, jerk, jerk_fast, samples, rejected,
    # kept_default, loglik, at_bound)
    out = {
        "sd": dict(default_sd),
        "q": jerk.copy(),
        "q_fast": {},
        "samples": {},
        "rejected": {},
        "kept": {},
        "loglik": {},
        "at_bound": {},
    }
    per_axis = {}
    for c in chans:
        if c[1].size:
            per_axis.setdefault(c[0], []).append(c)
    # axes with the same channel times and no regime are stacked as datasets of one pass
    # (x with y, roll with pitch)
    groups = {}
    for a, cs in sorted(per_axis.items()):
        # same times, same per-sample noise shape, same wrap
        key = (
            (a,)
            if a in regimes
            else tuple(
                (c[1].size, hash(c[1].tobytes()), hash((c[3] / np.min(c[3])).tobytes()), c[4]) for c in cs
            )
        )
        groups.setdefault(key, []).append(a)
    for axes in groups.values():
        _estimate_group(axes, per_axis, regimes, windows, default_sd, jerk, gate_sigma, gate_reopen, out)
    ok = any(AXES[a] not in out["kept"] for a in per_axis)
    msg = (
        "ok"
        if ok
        else "no axis had enough data to estimate its noise: "
        + "; ".join(f"{a}: {why}" for a, why in out["kept"].items())
    )
    return NoiseEstimate(
        ok,
        0 if ok else 1,
        msg,
        out["sd"],
        out["q"],
        default_sd,
        jerk.copy(),
        out["samples"],
        out["rejected"],
        out["kept"],
        windows,
        out["loglik"],
        time.perf_counter() - t_start,
        out["q_fast"],
        out["at_bound"],
    )


def _estimate_group(axes, per_axis, regimes, windows, default_sd, jerk, gate_sigma, gate_reopen, out):
    """Estimate the stacked axes of one group (see :func:`estimate_noise`) into the dicts of `out`."""
    cs0 = per_axis[axes[0]]
    inwin = [sum(int(np.sum((c[1] >= a) & (c[1] <= b))) for a, b in windows) for c in cs0]
    use = [j for j, nwin in enumerate(inwin) if nwin >= _MIN_SAMPLES + _BURN]
    if not use:
        for a in axes:
            out["kept"][AXES[a]] = "too few samples: defaults kept"
        return
    if len(use) > 2:
        raise ValueError(
            f"estimate_noise: axis {AXES[axes[0]]} has {len(use)} channels (at most 2 supported)"
        )
    two = len(use) == 2
    names = [[per_axis[a][j][5] for j in use] for a in axes]
    fast = regimes.get(axes[0])
    ev_ch = []
    for j in use:
        t = cs0[j][1]
        Z = np.column_stack([per_axis[a][j][2] for a in axes])
        reg = np.asarray(fast(t), bool).astype(int) if fast is not None else np.zeros(t.size, int)
        ev_ch.append((t, Z, (cs0[j][3] / default_sd[cs0[j][5]]) ** 2, cs0[j][4], reg))
    ev = _events(ev_ch, windows)
    has_fast = fast is not None and int(np.sum(ev["reg"][1:] * (ev["dt"][1:] > 0))) >= _MIN_SAMPLES
    s0 = np.array([default_sd[nm[0]] for nm in names])
    base = np.zeros((len(axes), 3))
    base[:, 0] = np.log10(np.array([jerk[a] for a in axes]) / s0**2)
    if two:
        base[:, 2] = np.log10(np.array([(default_sd[nm[1]] / default_sd[nm[0]]) ** 2 for nm in names]))
    coarse = _COARSE_2 if two else _COARSE_1
    stages = [coarse] + ([_COARSE_FAST] if has_fast else [])
    ref_s2 = s0**2
    live = list(range(len(axes)))
    ll_def = {}
    for k, dims in enumerate(stages):
        grid = _offsets(dims)
        offs = grid.copy()
        if k == 1:  # both regimes' jerk on their own axes: fast = slow + offs[:, 1]
            offs[:, 1] -= offs[:, 0]
        centre = int(np.argmin(np.sum(offs**2, axis=1)))
        evk = dict(ev, Z=ev["Z"][:, live])
        mem = _members(base[live], offs)
        nis, lS, n, rej, _ = _filter_pass(evk, mem, gate_sigma, [centre] * len(live), ref_s2, gate_reopen)
        ll, s2 = profile_loglik(nis, lS, n)
        if k == 0 and np.any(rej.sum(axis=1) > 0.01 * ev["t"].size):
            # the defaults are far off (their gate cut real noise): gate at the ungated optimum instead
            nis, lS, n, _, _ = _filter_pass(evk, mem)
            llu, s2u = profile_loglik(nis, lS, n)
            jb = [
                int(np.nanargmax(np.where(np.isfinite(r_), r_, -np.inf))) if np.isfinite(r_).any() else centre
                for r_ in llu
            ]
            nis, lS, n, rej, _ = _filter_pass(
                evk, mem, gate_sigma, jb, s2u[np.arange(len(live)), jb], gate_reopen
            )
            ll, s2 = profile_loglik(nis, lS, n)
        nxt, nxt_s2 = [], []
        for i, d in enumerate(live):
            a = axes[d]
            if not (np.all(np.isfinite(ll[i])) and np.all(s2[i] > 0)):
                out["kept"][AXES[a]] = "degenerate likelihood (constant or non-finite data): defaults kept"
                continue
            if k == 0:
                ll_def[d] = float(ll[i, centre])
            jb = int(np.argmax(ll[i]))
            edge = _at_edge(grid[jb], dims)
            if edge:  # a maximum on the boundary: taken there (and refined), reported
                out["at_bound"][AXES[a]] = (
                    "likelihood largest at the end of the search for the "
                    + ", ".join(edge)
                    + f" (+-{max(d_[0] for d_ in dims if d_):g} decades from the "
                    "previous value): poorly determined by the data"
                )
            base[d] += offs[jb]
            nxt.append(d)
            nxt_s2.append(s2[i, jb])
        live, ref_s2 = nxt, np.array(nxt_s2)
        if not live:
            return
    # fine grid around the optimum of every active dimension, the gate decided at that optimum
    active = np.array([True, has_fast, two])
    step = _FINE_STEP[int(active.sum())]
    offs = _offsets([(0.5, step) if on else None for on in active])
    centre = int(np.argmin(np.sum(offs**2, axis=1)))
    evf = dict(ev, Z=ev["Z"][:, live])
    nis, lS, n, rej, nc = _filter_pass(
        evf, _members(base[live], offs), gate_sigma, [centre] * len(live), ref_s2, gate_reopen
    )
    ll, s2 = profile_loglik(nis, lS, n)
    for i, d in enumerate(live):
        a = axes[d]
        off, ls2, ll_est = _refine(offs, ll[i], np.log10(s2[i]), step, active)
        p = base[d] + off
        s2b = 10.0**ls2
        out["q"][a] = s2b * 10.0 ** p[0]
        if has_fast:
            out["q_fast"][AXES[a]] = s2b * 10.0 ** (p[0] + p[1])
        out["sd"][names[d][0]] = float(np.sqrt(s2b))
        if two:
            out["sd"][names[d][1]] = float(np.sqrt(s2b * 10.0 ** p[2]))
        for jj, nm in enumerate(names[d]):
            out["samples"][nm] = int(nc[i, jj])
            out["rejected"][nm] = int(rej[i, jj])
        out["loglik"][AXES[a]] = {"default": ll_def[d], "estimate": ll_est}
