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

Outliers: the coarse pass applies the fusion's Mahalanobis gate with the default noise; the fine
pass applies it with the coarse estimate (so a default far too small cannot trim real noise away).

Cost: each pass is one Python loop over the measurements of the axis; on runs longer than
``max_data_s`` the estimation uses ``n_windows`` windows spread over the run (each filter started
diffuse), a sub-problem of fixed size whose estimates are as consistent as the whole run's.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["NoiseEstimate", "estimate_noise", "profile_loglik"]

_P0 = np.diag([1e6, 1e8, 1e8])      # diffuse prior, in units of the scale variance s^2
_BURN = 3                           # innovations not scored after a diffuse start (state dimension)
_MIN_SAMPLES = 50                   # a channel needs this many scored samples to be estimated
_COARSE = {"lam": (5.0, 0.5), "ratio": (3.0, 0.5), "lam2": (4.0, 0.5)}   # half span, step [decades]
_FINE = {"lam": (0.5, 0.1), "lam2": (0.5, 0.125), "ratio": (0.5, 0.125)}
_AXES = ("x", "y", "z", "roll", "pitch", "yaw")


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
            ch[name] = {"sd": float(self.channel_sd[name] * k), "default_sd": float(self.default_sd[name] * k),
                        "unit": "deg" if name in angle_channels else "m",
                        "samples": int(self.samples.get(name, 0)), "rejected_by_gate": int(self.rejected.get(name, 0)),
                        "estimated": name in self.samples and self.samples[name] >= _MIN_SAMPLES}
        proc = {a: {"jerk": float(self.jerk[i]), "default_jerk": float(self.default_jerk[i]),
                    "unit": "m^2/s^5" if i < 3 else "rad^2/s^5", "estimated": a not in self.kept_default}
                for i, a in enumerate(_AXES)}
        return {"method": "maximum likelihood over the Kalman innovations (profile over the scale, "
                          "vectorised log grid + quadratic refinement)",
                "success": self.success, "message": self.message, "channels": ch, "process": proc,
                "kept_default": dict(self.kept_default), "windows_s": [list(map(float, w)) for w in self.windows_s],
                "loglik": self.loglik, "seconds": float(self.seconds)}


def _transition(dt):
    from odin_id.fusion import _transition as tr   # the one definition of the white-jerk model
    return tr(dt)


def _events(chans, windows):
    """Merge the channels of one axis (same times for every stacked dataset) into an event list.

    chans: list over channels c of (t (m_c,), Z (m_c, D), w (m_c,), wrap)
    """
    t = np.concatenate([c[0] for c in chans])
    ch = np.concatenate([np.full(c[0].size, i) for i, c in enumerate(chans)])
    Z = np.concatenate([c[1] for c in chans], axis=0)
    w = np.concatenate([c[2] for c in chans])
    wrap = np.concatenate([np.full(c[0].size, bool(c[3])) for c in chans])
    o = np.lexsort((ch, t))
    t, ch, Z, w, wrap = t[o], ch[o], Z[o], w[o], wrap[o]
    keep = np.zeros(t.size, bool)
    reset = np.zeros(t.size, bool)
    for a, b in windows:
        m = (t >= a) & (t <= b)
        if m.any():
            keep |= m
            reset[np.argmax(m)] = True
    t, ch, Z, w, wrap, reset = t[keep], ch[keep], Z[keep], w[keep], wrap[keep], reset[keep]
    dt = np.diff(t, prepend=t[0] if t.size else 0.0)
    return {"t": t, "ch": ch, "Z": Z, "w": w, "wrap": wrap, "reset": reset, "dt": dt}


def _filter_pass(ev, members, gate=None, ref=None, ref_scale2=None, reopen=np.inf):
    """Unit-scale Kalman filters of D stacked datasets x B parameter points over one event list.

    Parameters
    ----------
    ev : dict from :func:`_events` (Z has D columns).
    members : (lam (D, B), ratio (D, B, C))
        q / s^2 of each point [1/s^5] and the variance of channel c / s^2 (column 0 is 1).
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
    B = lam.shape[1]
    C = ratio.shape[2]
    M = D * B
    dm = np.repeat(np.arange(D), B)
    lamM = lam.reshape(M)[:, None, None]
    ratioM = ratio.reshape(M, C)
    x = np.zeros((M, 3))
    P = np.tile(_P0, (M, 1, 1))
    nis, logS = np.zeros(M), np.zeros(M)
    n = np.zeros(D, int)
    nc = np.zeros((D, C), int)
    burn = np.zeros(D, int)
    run_rej = np.zeros(D, int)
    rejected = np.zeros((D, C), int)
    refM = None if gate is None else np.asarray(ref) + np.arange(D) * B
    g2 = np.inf if gate is None else gate * gate
    cache = {}
    t_dt, t_ch, t_w, t_wrap, t_reset = ev["dt"], ev["ch"], ev["w"], ev["wrap"], ev["reset"]
    all_d = np.ones(D, bool)
    for i in range(m):
        zM = Z[i][dm]
        if t_reset[i]:
            x[:] = 0.0
            x[:, 0] = zM
            P[:] = _P0
            burn[:] = _BURN
            run_rej[:] = 0
        elif t_dt[i] > 0:
            key = round(float(t_dt[i]), 9)
            FQ = cache.get(key)
            if FQ is None:
                FQ = cache[key] = _transition(t_dt[i])
            F, Q = FQ
            x = x @ F.T
            P = F @ P @ F.T + lamM * Q
        c = t_ch[i]
        S = P[:, 0, 0] + ratioM[:, c] * t_w[i]
        nu = zM - x[:, 0]
        if t_wrap[i]:
            nu = (nu + np.pi) % (2 * np.pi) - np.pi
        acc = all_d
        if refM is not None:
            rej = nu[refM] ** 2 > g2 * S[refM] * ref_scale2
            if rej.any():
                lost = rej & (run_rej + 1 >= reopen)
                if lost.any():              # the filter lost this dataset: restart it diffuse here
                    lm = lost[dm]
                    x[lm] = 0.0
                    x[lm, 0] = zM[lm]
                    P[lm] = _P0
                    burn[lost] = _BURN
                    S = np.where(lm, P[:, 0, 0] + ratioM[:, c] * t_w[i], S)
                    nu = np.where(lm, 0.0, nu)
                rej = rej & ~lost
                run_rej = np.where(rej, run_rej + 1, 0)
                rejected[rej, c] += 1
                acc = ~rej
            else:
                run_rej[:] = 0
        K = P[:, :, 0] / S[:, None]
        if acc is not all_d and not acc.all():
            K = K * acc[dm][:, None]
        x = x + K * nu[:, None]
        P = P - K[:, :, None] * P[:, None, 0, :]
        score = acc & (burn == 0)
        if score.all():
            nis += nu * nu / S
            logS += np.log(S)
            n += 1
            nc[:, c] += 1
        elif score.any():
            sM = score[dm]
            nis += np.where(sM, nu * nu / S, 0.0)
            logS += np.where(sM, np.log(S), 0.0)
            n += score
            nc[score, c] += 1
        burn = np.where(acc & (burn > 0), burn - 1, burn)
    return nis.reshape(D, B), logS.reshape(D, B), n, rejected, nc


def _axis_offsets(half_step):
    half, step = half_step
    k = int(round(half / step))
    return step * np.arange(-k, k + 1)


def _offsets(table, two):
    """Grid offsets [decades] of (log lambda, log variance ratio), flattened (B,) each."""
    if not two:
        du = _axis_offsets(table["lam"])
        return du, np.zeros(du.size)
    U, V = np.meshgrid(_axis_offsets(table["lam2"]), _axis_offsets(table["ratio"]), indexing="ij")
    return U.ravel(), V.ravel()


def _members(lam0, rho0, du, dv, two):
    """(lam (D, B), ratio (D, B, C)) of the grid points around each dataset's centre."""
    lam = 10.0 ** (lam0[:, None] + du[None, :])
    if not two:
        return lam, np.ones(lam.shape + (1,))
    r = 10.0 ** (rho0[:, None] + dv[None, :])
    return lam, np.stack([np.ones_like(r), r], axis=2)


def profile_loglik(nis, logS, n):
    """Profile log-likelihood and the concentrated scale variance of :func:`_filter_pass` sums.

    Returns
    -------
    ll (D, B), s2 (D, B)
    """
    n = np.maximum(np.asarray(n, float), 1.0)[:, None]
    s2 = nis / n
    ll = -0.5 * (n * (np.log(2 * np.pi * s2) + 1.0) + logS)
    return ll, s2


def _refine_1d(u, ll):
    """Argmax of ll(u) by a parabola through the best point and its neighbours (clipped)."""
    j = int(np.argmax(ll))
    if 0 < j < u.size - 1:
        a, b, _ = np.polyfit(u[j - 1:j + 2], ll[j - 1:j + 2], 2)
        if a < 0:
            return float(np.clip(-b / (2 * a), u[j - 1], u[j + 1]))
    return float(u[j])


def _refine_2d(U, V, ll):
    """Argmax of ll on a 2-D grid by a quadratic surface over the 3 x 3 block around the best point."""
    j, k = np.unravel_index(int(np.argmax(ll)), ll.shape)
    j0, k0 = int(np.clip(j, 1, ll.shape[0] - 2)), int(np.clip(k, 1, ll.shape[1] - 2))
    uu = U[j0 - 1:j0 + 2, k0 - 1:k0 + 2].ravel()
    vv = V[j0 - 1:j0 + 2, k0 - 1:k0 + 2].ravel()
    yy = ll[j0 - 1:j0 + 2, k0 - 1:k0 + 2].ravel()
    du, dv = uu - U[j0, k0], vv - V[j0, k0]
    A = np.column_stack([du * du, dv * dv, du * dv, du, dv, np.ones(9)])
    c = np.linalg.lstsq(A, yy, rcond=None)[0]
    H = np.array([[2 * c[0], c[2]], [c[2], 2 * c[1]]])
    if np.all(np.linalg.eigvalsh(H) < 0):
        d = np.linalg.solve(H, -c[3:5])
        su, sv = U[1, 0] - U[0, 0], V[0, 1] - V[0, 0]
        d = np.clip(d, [-su, -sv], [su, sv])
        return float(U[j0, k0] + d[0]), float(V[j0, k0] + d[1])
    return float(U[j, k]), float(V[j, k])


def _windows(t0, t1, max_data_s, n_windows):
    if t1 - t0 <= max_data_s:
        return [(t0, t1)]
    w = max_data_s / n_windows
    starts = t0 + (t1 - t0 - w) * np.arange(n_windows) / max(n_windows - 1, 1)
    return [(float(s), float(s + w)) for s in starts]


def estimate_noise(channels, jerk, gate_sigma=5.0, gate_reopen=10, max_data_s=120.0, n_windows=4,
                   t_range=None):
    """Maximum-likelihood noise of every measurement channel and the jerk density of every axis.

    Parameters
    ----------
    channels : list of (axis, t (m,), z (m,), sigma (m,), is_angle, name)
        The fusion's measurement channels (:func:`odin_id.fusion.measurement_channels` order; the
        sigma arrays hold the defaults). The smallest sigma of a channel is its nominal sd; the
        per-sample shape sigma / nominal (heading confidence) is kept.
    jerk : array_like, shape (6,)
        Default jerk spectral density per axis [m^2/s^5, rad^2/s^5] (centre of the search).
    gate_sigma : float, default 5.0
        The fusion's Mahalanobis gate [sd].
    gate_reopen : int, default 10
    max_data_s : float, default 120.0
        Longer runs are estimated on `n_windows` windows of max_data_s / n_windows [s] spread over the run.
    n_windows : int, default 4
    t_range : (float, float), optional
        Time span of the data [s] (default: that of the channels).

    Returns
    -------
    NoiseEstimate
        ``success`` False (and the defaults kept) when no axis had enough data; an axis whose
        likelihood is maximal at the edge of the search (its jerk or variance ratio not determined
        by the data) keeps its defaults, named in ``kept_default``.
    """
    t_start = time.perf_counter()
    jerk = np.asarray(jerk, float)
    if jerk.shape != (6,) or not np.all(np.isfinite(jerk)) or np.any(jerk <= 0):
        raise ValueError(f"estimate_noise: `jerk` must be 6 positive numbers, got {jerk}")
    chans = [(int(a), np.asarray(t, float), np.asarray(z, float), np.asarray(s, float), bool(w), str(nm))
             for a, t, z, s, w, nm in channels]
    default_sd = {c[5]: float(np.min(c[3])) for c in chans if c[1].size}
    if t_range is None:
        ts = [c[1] for c in chans if c[1].size]
        if not ts:
            raise ValueError("estimate_noise: the channels hold no samples")
        t_range = (min(float(t[0]) for t in ts), max(float(t[-1]) for t in ts))
    windows = _windows(float(t_range[0]), float(t_range[1]), float(max_data_s), int(n_windows))
    sd = dict(default_sd)
    q = jerk.copy()
    samples, rejected, kept, loglik = {}, {}, {}, {}
    # axes with the same channel times are stacked as datasets of one pass (x with y, roll with pitch)
    per_axis = {}
    for c in chans:
        if c[1].size:
            per_axis.setdefault(c[0], []).append(c)
    groups = {}
    for a, cs in sorted(per_axis.items()):
        key = tuple((c[1].size, c[1].tobytes().__hash__(), c[4]) for c in cs)
        groups.setdefault(key, []).append(a)
    for key, axes in groups.items():
        cs0 = per_axis[axes[0]]
        # channels with too few samples in the windows are left out of the estimation (defaults kept)
        inwin = [sum(int(np.sum((c[1] >= a) & (c[1] <= b))) for a, b in windows) for c in cs0]
        use = [j for j, nwin in enumerate(inwin) if nwin >= _MIN_SAMPLES + _BURN]
        if not use:
            for a in axes:
                kept[_AXES[a]] = "too few samples"
            continue
        if len(use) > 2:
            raise ValueError(f"estimate_noise: axis {_AXES[axes[0]]} has {len(use)} channels (at most 2 supported)")
        names = [[per_axis[a][j][5] for j in use] for a in axes]
        ev_ch = []
        for j in use:
            Z = np.column_stack([per_axis[a][j][2] for a in axes])
            shape2 = (cs0[j][3] / default_sd[cs0[j][5]]) ** 2
            ev_ch.append((cs0[j][1], Z, shape2, cs0[j][4]))
        ev = _events(ev_ch, windows)
        s0 = np.array([default_sd[nm[0]] for nm in names])
        lam0 = np.log10(np.array([jerk[a] for a in axes]) / s0 ** 2)
        rho0 = (np.log10(np.array([(default_sd[nm[1]] / default_sd[nm[0]]) ** 2 for nm in names]))
                if len(use) == 2 else np.zeros(len(axes)))
        two = len(use) == 2
        du, dv = _offsets(_COARSE, two)
        centre = int(np.argmin(du ** 2 + dv ** 2))
        # coarse pass: the gate decided at the defaults
        res = _filter_pass(ev, _members(lam0, rho0, du, dv, two), gate_sigma, [centre] * len(axes), s0 ** 2,
                           gate_reopen)
        ll, s2 = profile_loglik(res[0], res[1], res[2])
        fine_d, lam1, rho1, ref_s2, ll_def = [], [], [], [], {}
        for d, a in enumerate(axes):
            jb = int(np.argmax(ll[d]))
            ll_def[d] = float(ll[d, centre])
            ends = []
            if abs(du[jb]) >= _COARSE["lam2" if two else "lam"][0] - 1e-9:
                ends.append(f"jerk ({'lower' if du[jb] < 0 else 'upper'} end, "
                            f"{10 ** (lam0[d] + du[jb]) * s0[d] ** 2:.3g})")
            if two and abs(dv[jb]) >= _COARSE["ratio"][0] - 1e-9:
                ends.append(f"{names[d][1]} / {names[d][0]} variance ratio")
            if ends:
                kept[_AXES[a]] = ("likelihood largest at the end of the search for the " + " and ".join(ends)
                                  + ": not determined by the data, defaults kept")
                continue
            fine_d.append(d)
            lam1.append(lam0[d] + du[jb])
            rho1.append(rho0[d] + dv[jb])
            ref_s2.append(s2[d, jb])
        if not fine_d:
            continue
        # fine pass around each coarse optimum, the gate decided at that optimum
        ev_f = dict(ev, Z=ev["Z"][:, fine_d])
        fu, fv = _offsets(_FINE, two)
        cf = int(np.argmin(fu ** 2 + fv ** 2))
        nis, lS, n, rej, nc = _filter_pass(ev_f, _members(np.array(lam1), np.array(rho1), fu, fv, two),
                                           gate_sigma, [cf] * len(fine_d), np.array(ref_s2), gate_reopen)
        llf, s2f = profile_loglik(nis, lS, n)
        for i, d in enumerate(fine_d):
            a = axes[d]
            if two:
                nu_, nv_ = _FINE_SHAPE
                uf, vf = lam1[i] + _axis_offsets(_FINE["lam2"]), rho1[i] + _axis_offsets(_FINE["ratio"])
                L = llf[i].reshape(nu_, nv_)
                ub, vb = _refine_2d(*np.meshgrid(uf, vf, indexing="ij"), L)
                s2b = float(10 ** _bilinear(uf, vf, np.log10(s2f[i].reshape(nu_, nv_)), ub, vb))
                ll_est = float(_bilinear(uf, vf, L, ub, vb))
                sd[names[d][1]] = float(np.sqrt(s2b * 10 ** vb))
            else:
                uf = lam1[i] + fu
                ub = _refine_1d(uf, llf[i])
                s2b = float(10 ** np.interp(ub, uf, np.log10(s2f[i])))
                ll_est = float(np.interp(ub, uf, llf[i]))
            q[a] = s2b * 10 ** ub
            sd[names[d][0]] = float(np.sqrt(s2b))
            for jj, nm in enumerate(names[d]):
                samples[nm] = int(nc[i, jj])
                rejected[nm] = int(rej[i, jj])
            loglik[_AXES[a]] = {"default": ll_def[d], "estimate": ll_est}
    ok = any(_AXES[a] not in kept for a in per_axis)
    msg = "ok" if ok else "no axis had enough data to estimate its noise: defaults kept"
    return NoiseEstimate(ok, 0 if ok else 1, msg, sd, q, default_sd, jerk.copy(), samples, rejected, kept,
                         windows, loglik, time.perf_counter() - t_start)


def _bilinear(u, v, G, ub, vb):
    j = int(np.clip(np.searchsorted(u, ub) - 1, 0, u.size - 2))
    k = int(np.clip(np.searchsorted(v, vb) - 1, 0, v.size - 2))
    a = (ub - u[j]) / (u[j + 1] - u[j])
    b = (vb - v[k]) / (v[k + 1] - v[k])
    return ((1 - a) * (1 - b) * G[j, k] + a * (1 - b) * G[j + 1, k] + (1 - a) * b * G[j, k + 1]
            + a * b * G[j + 1, k + 1])


_FINE_SHAPE = (_axis_offsets(_FINE["lam2"]).size, _axis_offsets(_FINE["ratio"]).size)
