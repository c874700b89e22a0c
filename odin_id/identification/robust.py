"""Uncertainty that does not assume the model is right, and the checks that tell when it is not.

The Gauss-Newton covariance ``(J^T J)^-1`` of the output-error fit is right only when the residuals are
the white sensor noise the weights assume. When the vehicle is not the model (thruster lag, a tether,
drag of another form), the residuals carry the model error: they are smooth, correlated over seconds,
and the parameters are pulled by it. This module gives, at the fit's final point:

- a sandwich (Huber-White) covariance: the fit windows cut in blocks of :data:`SCORE_BLOCK_S`, each
  block's influence on the parameters (its score ``J_b^T r_b`` through the inverse information, corrected
  for the block's own leverage: the one-step change when the block is deleted, a block jackknife), and
  the Newey-West covariance of the influences over :data:`SCORE_LAGS` neighbouring blocks (Bartlett
  weights), so that the correlation of the residuals within a window and across window boundaries is
  taken in. The window unknowns (initial state, IMU yaw offset) are part of z, so it is the parameters'
  profile over them;
- a per-group parameter-consistency check: the fit windows in :data:`CONSISTENCY_GROUPS` consecutive
  groups (thirds of the run), one Gauss-Newton step from the final point on each group's data alone,
  and Cochran's Q of the groups' estimates per parameter against their model errors;
- a residual whiteness test per channel: Ljung-Box over :data:`WHITENESS_LAGS` lags of the normalised
  residuals, with the lag-1 autocorrelation as its size (the share of the residual variance that is
  smooth), and the time spans (fit windows) where it is structured;
- likely causes: thruster-lag probes. The outputs are simulated once more with each thruster's thrust
  (and all of them together) through a first-order lag of :data:`LAG_PROBE_S`; the change of the
  outputs, with what the fit's unknowns can absorb projected out, is regressed on the residuals
  (a score test): the lag that explains them best, its time constant, and the share it explains.

The standard call (what :func:`odin_id.identification.fit.output_error_fit` does)::

    d = mismatch_diagnostics(prob, z, r, J, row_factor, h_inv, theta_full, params, names, var_model)
    d["cov_robust"]               # (nth, nth) sandwich covariance of the fitted parameters
    d["whiteness"], d["consistency"], d["lag_probes"], d["mismatch"]
"""

from __future__ import annotations

import copy

import numpy as np
from scipy.stats import chi2

from odin_id.identification.shooting import WINDOW_UNKNOWNS, predict_measurement

__all__ = [
    "inverse_information",
    "newey_west_meat",
    "deleted_block_change",
    "influence_covariance",
    "ljung_box",
    "lag1_autocorrelation",
    "block_influences",
    "robust_covariance",
    "cochran_q",
    "mismatch_diagnostics",
    "mismatch_message",
    "SCORE_BLOCK_S",
    "SCORE_LAGS",
    "WHITENESS_LAGS",
    "CONSISTENCY_GROUPS",
    "LAG_PROBE_S",
]

SCORE_BLOCK_S = 1.0  # sandwich: the fit windows cut in blocks of this length [s] ...
SCORE_LAGS = 10  # ... correlated over this many neighbouring blocks (Bartlett weights)
WHITENESS_LAGS = 20  # Ljung-Box lags (samples; 0.6 s of the 33 Hz channels)
WHITENESS_P = 1e-3  # a channel is structured when its Ljung-Box p-value is below this ...
STRUCTURED_RHO = 0.5  # ... and half its residual variance (or more) is smooth (lag-1 autocorrelation)
CONSISTENCY_GROUPS = 3  # the fit windows in this many consecutive groups (thirds of the run)
CONSISTENCY_P = 1e-3  # groups disagree when a parameter's Cochran Q p-value, Bonferroni-corrected, is below
LAG_PROBE_S = 0.1  # time constant of the thruster-lag probes [s]
CAUSE_SHARE = 0.05  # a probe is a likely cause when it explains this share of the residual variance ...
CAUSE_LEAD = 2.0  # ... and this many times the share of the next probe of another kind


def inverse_information(N):
    """(N)^-1 of an information matrix by a scaled eigen-decomposition.

    Directions without information get a huge variance (1e14 times the best-determined one) instead of
    being dropped, so parameters in a null space of the data show up as unidentifiable rather than
    falsely precise; unknowns without any data (a zero diagonal) get an infinite variance.
    """
    dg = np.diag(N)
    has = dg > 1e-300 * max(dg.max(), 1.0)
    cov = np.zeros_like(N)
    cov[np.diag_indices_from(cov)] = np.inf
    if has.any():
        Ns = N[np.ix_(has, has)]
        d = np.sqrt(np.diag(Ns))
        w, V = np.linalg.eigh(Ns / np.outer(d, d))
        w = np.maximum(w, 1e-14 * w.max())
        cov[np.ix_(has, has)] = (V / w) @ V.T / np.outer(d, d)
    return cov


def newey_west_meat(scores, groups, lags):
    """B = sum_b s_b s_b^T + sum_l w_l sum_b (s_b s_{b-l}^T + s_{b-l} s_b^T), Bartlett w_l = 1 - l/(lags+1).

    Parameters
    ----------
    scores : (n_blocks, k) array
        Block scores in time order within each group.
    groups : (n_blocks,) array
        Blocks of different groups (runs) are independent (no cross terms).
    lags : int
    """
    S = np.asarray(scores, float)
    g = np.asarray(groups)
    B = S.T @ S
    for lag in range(1, lags + 1):
        if lag >= len(S):
            break
        same = g[lag:] == g[:-lag]
        A = S[lag:][same].T @ S[:-lag][same]
        B += (1.0 - lag / (lags + 1.0)) * (A + A.T)
    return B


def deleted_block_change(h_inv, cols, score, info, out=slice(None)):
    """The one-step change of a least-squares fit's unknowns when one block of its rows is deleted.

    (H - E N E^T)^-1 E s by the Woodbury identity, with H^-1 = `h_inv` the inverse information of all
    rows, the block's score s = J_b^T r_b (`score`; residuals r = model - data) and information N = J_b^T J_b (`info`) in the columns
    `cols` (E selects them): H^-1[:, L] (s + N (I - H^-1[L, L] N)^-1 H^-1[L, L] s). Exact for a linear
    least-squares problem. `out`: the rows of the result to return (e.g. the parameters only)."""
    HL = h_inv[np.ix_(cols, cols)]
    A = np.eye(len(cols)) - HL @ info
    try:
        corr = np.linalg.solve(A, HL @ score)
    except np.linalg.LinAlgError:
        corr = np.linalg.lstsq(A, HL @ score, rcond=None)[0]
    return h_inv[out][:, cols] @ (score + info @ corr)


def influence_covariance(deltas, groups, lags=SCORE_LAGS):
    """Covariance of an estimator from its blocks' deletion changes (:func:`deleted_block_change`):
    their Newey-West sum (:func:`newey_west_meat`) times the jackknife factor (n - 1) / n (n: the blocks
    with data). With `lags` = 0 it is the delete-one-block jackknife."""
    d = np.asarray(deltas, float)
    n = max(int(np.count_nonzero(np.any(d != 0, axis=1))), 2)
    C = newey_west_meat(d, groups, lags) * (n - 1) / n
    return 0.5 * (C + C.T)


def ljung_box(segments, lags=WHITENESS_LAGS):
    """Ljung-Box statistic and p-value of a residual series given as contiguous segments.

    Q = n (n + 2) sum_k rho_k^2 / (n - k), rho_k the autocorrelations (products within segments only),
    chi-square with `lags` degrees of freedom for white noise. Returns (Q, p); (nan, nan) when too short.
    """
    segs = [np.asarray(s, float) for s in segments if len(s) > 0]
    n = sum(s.size for s in segs)
    if n <= 2 * lags:
        return float("nan"), float("nan")
    mu = sum(s.sum() for s in segs) / n
    segs = [s - mu for s in segs]
    den = sum(float(s @ s) for s in segs)
    if den <= 0:
        return float("nan"), float("nan")
    Q = 0.0
    for k in range(1, lags + 1):
        rho = sum(float(s[k:] @ s[:-k]) for s in segs if s.size > k) / den
        Q += rho * rho / (n - k)
    Q *= n * (n + 2)
    return float(Q), float(chi2.sf(Q, lags))


def lag1_autocorrelation(segments):
    """Lag-1 autocorrelation of a series in contiguous segments (nan when too short): for a smooth error
    plus white noise it is the share of the variance that is smooth."""
    segs = [np.asarray(s, float) for s in segments if len(s) > 1]
    n = sum(s.size for s in segs)
    if n < 3:
        return float("nan")
    mu = sum(s.sum() for s in segs) / n
    segs = [s - mu for s in segs]
    den = sum(float(s @ s) for s in segs)
    return float(sum(float(s[1:] @ s[:-1]) for s in segs) / den) if den > 0 else float("nan")


def cochran_q(estimates, variances):
    """Cochran's Q of independent estimates of one quantity: sum w (x - x_pooled)^2, w = 1 / var.

    Returns (Q, p) with p from chi-square with (number of estimates - 1) degrees of freedom."""
    x, v = np.asarray(estimates, float), np.asarray(variances, float)
    w = 1.0 / v
    pooled = np.sum(w * x) / np.sum(w)
    Q = float(np.sum(w * (x - pooled) ** 2))
    return Q, float(chi2.sf(Q, x.size - 1))


def _window_cols(nth, xoff, bcol, w):
    """Columns of z of the local Jacobian block of window w (the layout of ``_JacBlocks.normal``)."""
    base = xoff + WINDOW_UNKNOWNS * w
    return np.concatenate([base + np.arange(12), np.arange(nth), bcol + np.arange(2), [base + 12]])


def _row_times(shooter):
    """Time of every residual row of one run, in the order of its Jacobian block's rows."""
    return np.concatenate([m["t"] for m in shooter.meas])


def block_influences(prob, J, r, h_inv, block_s=SCORE_BLOCK_S):
    """Each block's influence on the fitted parameters: the one-step change when the block is deleted.

    The fit windows are cut in blocks of about `block_s`; block b has the score s_b = J_b^T r_b and the
    information N_b = J_b^T J_b (in its window's columns L of z). Deleting it moves the unknowns by
    delta_b = (H - N_b)^-1 s_b (:func:`deleted_block_change`).
    Unlike the plain score H^-1 s_b, this accounts for what the block's own data contribute to its fit
    (its window's initial state is fitted partly from it), which otherwise makes the sandwich too small
    when the blocks are few against the unknowns (a block jackknife, CR3).

    Returns (deltas (n_blocks, nth): the parameter part, groups (n_blocks,) run index), in time order.
    """
    nth = J.nth
    hi = np.where(np.isfinite(h_inv), h_inv, 0.0)
    out, grp = [], []
    for ir, (s, (rows, win, D, xoff, bcol)) in enumerate(zip(prob.sh, J.blocks)):
        if J.row_scale is not None:
            D = D * J.row_scale[rows][:, None]
        t = _row_times(s)
        length = float(np.median(np.sum(s.h, axis=1)))
        nsub = max(1, int(round(length / block_s)))
        sub = np.clip(((t - s.t_win0[win]) / (length / nsub)).astype(int), 0, nsub - 1)
        b = win * nsub + sub
        order = np.argsort(b, kind="stable")
        cuts = np.flatnonzero(np.diff(b[order])) + 1
        deltas = np.zeros((s.W * nsub, nth))
        for seg in np.split(order, cuts):
            if seg.size == 0:
                continue
            Db = D[seg]
            sb = Db.T @ r[rows[seg]]
            if not np.any(sb):
                continue  # a left-out window (zero weight)
            L = _window_cols(nth, xoff, bcol, int(win[seg[0]]))
            deltas[b[seg[0]]] = deleted_block_change(hi, L, sb, Db.T @ Db, slice(None, nth))
        out.append(deltas)
        grp.append(np.full(s.W * nsub, ir))
    return np.vstack(out), np.concatenate(grp)


def robust_covariance(prob, J, r, h_inv, block_s=SCORE_BLOCK_S, lags=SCORE_LAGS):
    """The mismatch-robust covariance of the fitted parameters (nth, nth):
    :func:`influence_covariance` of the blocks' influences (:func:`block_influences`)."""
    deltas, grp = block_influences(prob, J, r, h_inv, block_s)
    return influence_covariance(deltas, grp, lags)


def _group_sum(values, index, n):
    """Row sums of `values` (m, k) by group `index` (m,) into (n, k) (a sorted reduce: np.add.at is slow)."""
    out = np.zeros((n, values.shape[1]))
    if index.size == 0:
        return out
    order = np.argsort(index, kind="stable")
    idx = index[order]
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(idx)) + 1])
    out[idx[cuts]] = np.add.reduceat(values[order], cuts, axis=0)
    return out


def _jt(J, v):
    """J^T v without the normal matrix (window by window, as ``_JacBlocks.normal``)."""
    nth = J.nth
    g = np.zeros(J.shape[1])
    for rows, win, D, xoff, bcol in J.blocks:
        if J.row_scale is not None:
            D = D * J.row_scale[rows][:, None]
        W = int(win.max()) + 1 if win.size else 0
        loc = _group_sum(D * v[rows][:, None], win, W)
        for w in range(W):
            g[_window_cols(nth, xoff, bcol, w)] += loc[w]
    return g


def _channel_segments(prob, J, r):
    """Per channel: list of (run index, window index, t, normalised residual) of the kept windows."""
    out = {}
    for ir, (s, (rows, win, _D, _x, _b)) in enumerate(zip(prob.sh, J.blocks)):
        k = 0
        for m in s.meas:
            n = m["t"].size
            rr, ww, tt = r[rows[k : k + n]], win[k : k + n], m["t"]
            k += n
            for w in np.unique(ww):
                if not prob.window_ok[ir][w]:
                    continue
                sel = ww == w
                out.setdefault(m["name"], []).append((ir, int(w), tt[sel], rr[sel]))
    return out


def _spans(items, rho_lim):
    """Merged time spans [t0, t1] (per run) of the windows whose residual lag-1 autocorrelation
    exceeds `rho_lim`, each with its largest autocorrelation."""
    spans = []
    for run in sorted({i[0] for i in items}):
        cur = None
        for _ir, _w, t, e in sorted((i for i in items if i[0] == run), key=lambda i: i[1]):
            rho = lag1_autocorrelation([e])
            if np.isfinite(rho) and rho > rho_lim:
                if cur is not None and cur["window_last"] == _w - 1:
                    cur["t1_s"] = float(t[-1])
                    cur["window_last"] = _w
                    cur["rho"] = max(cur["rho"], rho)
                else:
                    cur = {
                        "run": run,
                        "t0_s": float(t[0]),
                        "t1_s": float(t[-1]),
                        "window_last": _w,
                        "rho": rho,
                    }
                    spans.append(cur)
            else:
                cur = None
    for sp in spans:
        sp.pop("window_last")
    return spans


def whiteness(prob, J, r, lags=WHITENESS_LAGS):
    """Per channel: Ljung-Box Q and p, lag-1 autocorrelation, structured (bool), spans."""
    res = {}
    for name, items in _channel_segments(prob, J, r).items():
        segs = [i[3] for i in items]
        Q, p = ljung_box(segs, lags)
        rho = lag1_autocorrelation(segs)
        structured = bool(np.isfinite(p) and p < WHITENESS_P and rho > STRUCTURED_RHO)
        res[name] = {
            "ljung_box_q": Q,
            "ljung_box_p": p,
            "lags": lags,
            "lag1_autocorrelation": rho,
            "structured": structured,
            "spans": _spans(items, STRUCTURED_RHO) if structured else [],
        }
    return res


def consistency(prob, Ju, r_used, names, var_all, groups=CONSISTENCY_GROUPS):
    """Do consecutive groups of fit windows agree on the parameters within their model errors?

    Each group's estimate is one Gauss-Newton step from the final point on the group's rows alone (with
    the weights of the model standard errors); per parameter, Cochran's Q of the groups' estimates.
    A parameter is tested when every group determines it (variance below 25 x its share of the whole,
    `var_all`: the parameters' model variances from all the windows)."""
    nth = Ju.nth
    order = [(ir, w) for ir, ok in enumerate(prob.window_ok) for w in np.flatnonzero(ok)]
    G = min(groups, len(order))
    if G < 2:
        return {"groups": G, "tested": [], "disagree": [], "p_min": None}
    parts = np.array_split(np.arange(len(order)), G)
    n_rows = Ju.shape[0]
    in_blocks = np.zeros(n_rows, bool)
    for rows, *_ in Ju.blocks:
        in_blocks[rows] = True
    est, var, spans = [], [], []
    v_all = np.asarray(var_all, float)
    for part in parts:
        f = np.where(in_blocks, 0.0, 1.0)  # prior rows stay in every group
        sel = {(order[k][0], order[k][1]) for k in part}
        t0, t1 = np.inf, -np.inf
        for ir, (rows, win, *_rest) in enumerate(Ju.blocks):
            keep = np.array([(ir, int(w)) in sel for w in range(prob.sh[ir].W)])
            f[rows[keep[win]]] = 1.0
            if keep.any():
                tw = prob.sh[ir].t_win0[keep]
                t0, t1 = min(t0, tw.min()), max(t1, tw.max() + np.sum(prob.sh[ir].h[keep][-1]))
        N, g = Ju.scaled(f).normal(r_used)
        C = inverse_information(N)
        dz = -np.where(np.isfinite(C), C, 0.0) @ g
        est.append(dz[:nth])
        var.append(np.diag(C)[:nth])
        spans.append([float(t0), float(t1)])
    est, var = np.array(est), np.array(var)
    tested, rows_out = [], []
    for j in range(nth):
        if not (np.all(np.isfinite(var[:, j])) and np.all(var[:, j] < 25.0 * G * v_all[j])):
            continue
        Q, p = cochran_q(est[:, j], var[:, j])
        tested.append(j)
        rows_out.append({"name": names[j], "q": Q, "p": p, "z": (est[:, j] / np.sqrt(var[:, j])).tolist()})
    p_min = min((x["p"] for x in rows_out), default=None)
    lim = CONSISTENCY_P / max(len(rows_out), 1)
    return {
        "groups": G,
        "group_spans_s": spans,
        "tested": [x["name"] for x in rows_out],
        "parameters": rows_out,
        "p_min": p_min,
        "p_limit": lim,
        "disagree": [x["name"] for x in sorted(rows_out, key=lambda x: x["p"]) if x["p"] < lim],
    }


def _lag_changes(shooter, nw, thruster_cols, tau):
    """Per thruster, the control change (W, K, 6) when its thrust goes through a first-order lag of time
    constant `tau` (the step average of the lagged minus the commanded thrust, continuous over the run).

    `thruster_cols`: the newton columns of each thruster. Returns (n_thrusters, W, K, 6)."""
    u = np.stack([np.einsum("wkij,j->wki", shooter.M[..., c], nw[c]) for c in thruster_cols])
    h = shooter.h
    W, K = h.shape
    du = np.zeros_like(u)
    y = u[:, 0, 0].copy()
    for w in range(W):
        for j in range(K):
            hj = h[w, j]
            if hj <= 0:
                continue
            x = u[:, w, j]
            a = np.exp(-hj / tau)
            du[:, w, j] = (y - x) * tau * (1 - a) / hj
            y = a * y + (1 - a) * x
    return du


def _probe_sensitivities(prob, z, theta_full, r, J, changes, n_probes):
    """The normalised output change of each probe (n_probes, n_rows): the runs re-simulated with the
    control plus the probe's control change ``changes(shooter, X0)`` (n_probes, W, K, 6), X0 the states of
    the fit's final point; also the residual sum of squares over the data rows and J^T r."""
    th, x0s, biases = prob.unpack(z, theta_full)
    p, nw = prob.layout.split(th)
    data_rows = np.zeros(r.size, bool)
    for rows, *_ in J.blocks:
        data_rows[rows] = True
    rr = float(r[data_rows] @ r[data_rows])
    G = np.zeros((n_probes, r.size))
    for ir, (s, x0, (rows, *_)) in enumerate(zip(prob.sh, x0s, J.blocks)):
        X0 = s.simulate(x0[:, :12], p, nw)
        for k, d_u in enumerate(changes(s, X0)):
            probed = copy.copy(s)  # the same windows, the control plus the probe's change
            probed.M = np.concatenate([s.M, d_u[..., None]], axis=3)
            X1 = probed.simulate(x0[:, :12], p, np.concatenate([nw, [1.0]]))
            i = 0
            for m in s.meas:
                d = predict_measurement(X1, m, s.K, biases[ir], x0[:, 12]) - predict_measurement(
                    X0, m, s.K, biases[ir], x0[:, 12]
                )
                ok = prob.window_ok[ir][m["step"] // s.K]
                G[k, rows[i : i + d.size]] = np.where(ok, d / prob.sigma[m["name"]], 0.0)
                i += d.size
    return G, rr, _jt(J, r)


def lag_probes(prob, z, theta_full, r, J, h_inv, params, tau=LAG_PROBE_S):
    """Score tests of a first-order thruster lag: per thruster and all together.

    Returns a list of dicts (probe, tau_s, share, lm) sorted by share: `tau_s` the lag time constant the
    residuals point to (negative: the thrust leads the command), `share` the part of the residual sum of
    squares it explains, `lm` the score statistic (chi-square, 1 dof, for white residuals)."""
    p, nw = prob.layout.split(prob.unpack(z, theta_full)[0])
    sizes = [len(t.volts) for t in params.thrusters]
    starts = np.concatenate([[0], np.cumsum(sizes)])
    cols = [np.arange(starts[i], starts[i + 1]) for i in range(len(sizes))]
    names = [t.name for t in params.thrusters] + ["all thrusters"]

    def changes(s, X0):
        du = _lag_changes(s, nw, cols, tau)
        return np.concatenate([du, du.sum(axis=0, keepdims=True)])

    G, rr, jr = _probe_sensitivities(prob, z, theta_full, r, J, changes, len(names))
    out = []
    for name, g in zip(names, G):
        jg = _jt(J, g)
        gg = float(g @ g - jg @ h_inv @ jg)
        gr = float(g @ r - jg @ h_inv @ jr)
        if not (np.isfinite(gg) and gg > 0):
            continue
        out.append(
            {
                "probe": name,
                "tau_s": -tau * gr / gg,
                "share": gr * gr / gg / max(rr, 1e-300),
                "lm": gr * gr / gg,
            }
        )
    return sorted(out, key=lambda x: -x["share"])


DRAG_AXES = ("surge", "sway", "heave")


def drag_law_probes(prob, z, theta_full, r, J, h_inv):
    """Score tests of the drag law: per body axis, a quadratic drag force -|nu_i| nu_i (1 N s^2/m^2) that
    the fit's linear + cubic law does not have, and what allowing it would do to the fitted parameters.

    Returns a list of dicts (probe, axis, share, lm, extra_var) sorted by share: `share` the part of the
    residual sum of squares the probe explains, `lm` the score statistic, `extra_var` (nth,) the variance
    each fitted parameter gains when the quadratic coefficient is a nuisance parameter (the Schur
    complement term) plus the square of the shift its estimate would make: the uncertainty of the
    parameters under the wider drag law (only the first J.nth unknowns, the parameters)."""

    def changes(s, X0):
        nu = X0[:, :-1, 6:9]  # water-relative body velocity at the start of each step
        du = np.zeros((3,) + s.M.shape[:3])
        for a in range(3):
            du[a, :, :, a] = -np.abs(nu[..., a]) * nu[..., a]
        return du

    G, rr, jr = _probe_sensitivities(prob, z, theta_full, r, J, changes, 3)
    out = []
    for a, g in enumerate(G):
        jg = _jt(J, g)
        hjg = h_inv @ jg
        gg = float(g @ g - jg @ hjg)
        gr = float(g @ r - jg @ h_inv @ jr)
        if not (np.isfinite(gg) and gg > 0):
            continue
        beta = gr / gg
        lead = hjg[: J.nth]
        out.append(
            {
                "probe": f"quadratic drag, {DRAG_AXES[a]}",
                "axis": a,
                "share": gr * gr / gg / max(rr, 1e-300),
                "lm": gr * gr / gg,
                "extra_var": lead**2 * (1.0 / gg + beta**2),
            }
        )
    return sorted(out, key=lambda x: -x["share"])


def mismatch_diagnostics(prob, z, r, J, row_factor, h_inv, theta_full, params, names, var_model):
    """Everything of this module at the fit's final point.

    Parameters
    ----------
    prob : ShootingProblem
    z, r, J
        Final unknowns, normalised residuals and Jacobian (the estimator's weights ``prob.sigma``).
    row_factor : (n_rows,) array
        Per residual row, ``prob.sigma / sigma_used`` (the weights of the model standard errors).
    h_inv : (nz, nz) array
        Inverse information of J (:func:`inverse_information`).
    theta_full : array
        The candidate vector the unknowns are unpacked into.
    params : VehicleParams
    names : list of str
        Names of the fitted parameters (the first ``J.nth`` unknowns of z).
    var_model : (nth,) array
        Their model-based variances (the diagonal of the Gauss-Newton covariance).

    Returns
    -------
    dict
        ``cov_robust`` (nth, nth), ``whiteness`` (per channel), ``consistency``, ``lag_probes``,
        ``mismatch`` (bool), ``structured_channels``, ``likely_cause`` (a probe or None). The lag probes
        are run only when there is a mismatch (structured channels or disagreeing parts).
    """
    nth = J.nth
    cov_rob = robust_covariance(prob, J, r, h_inv)
    bad = ~np.isfinite(np.diag(h_inv)[:nth])
    cov_rob[bad, :] = cov_rob[:, bad] = 0.0
    cov_rob[bad, bad] = np.inf
    white = whiteness(prob, J, r)
    cons = consistency(prob, J.scaled(row_factor), r * row_factor, names, var_model)
    structured = [c for c, w in white.items() if w["structured"]]
    mismatch = bool(structured or cons["disagree"])
    probes, drag = [], []  # the probes cost a simulation each: only to name the cause of a mismatch
    extra_var, drag_axes = np.zeros(nth), []
    if mismatch:
        h_ok = np.where(np.isfinite(h_inv), h_inv, 0.0)
        probes = lag_probes(prob, z, theta_full, r, J, h_ok, params)
        drag = drag_law_probes(prob, z, theta_full, r, J, h_ok)
        # a drag law the residuals point to widens every parameter's uncertainty by what allowing it
        # would change (the split of linear and cubic drag on that axis above all)
        for q in drag:
            if q["share"] >= CAUSE_SHARE:
                extra_var += np.where(bad, 0.0, q["extra_var"])
                drag_axes.append(q["axis"])
        for q in drag:
            q.pop("extra_var")
    cause = None
    if mismatch and probes:
        best = probes[0]
        # "all thrusters" and one thruster are the same kind when one thruster carries the lag
        other = [q for q in probes[1:] if q["probe"] != "all thrusters" and best["probe"] != "all thrusters"]
        nxt = other[0]["share"] if other else 0.0
        if best["tau_s"] > 0 and best["share"] >= CAUSE_SHARE and best["share"] >= CAUSE_LEAD * nxt:
            cause = best
    return {
        "cov_robust": cov_rob,
        "whiteness": white,
        "consistency": cons,
        "lag_probes": probes,
        "drag_probes": drag,
        "drag_law_axes": [DRAG_AXES[a] for a in drag_axes],
        "extra_var": extra_var,
        "structured_channels": structured,
        "mismatch": mismatch,
        "likely_cause": cause,
    }


def mismatch_message(diag, run_names=None):
    """The text of the ``model-mismatch`` warning from :func:`mismatch_diagnostics` (None: no mismatch)."""
    if not diag.get("mismatch"):
        return None
    parts = []
    for c in diag["structured_channels"]:
        w = diag["whiteness"][c]
        spans = sorted(w["spans"], key=lambda s: -(s["t1_s"] - s["t0_s"]))[:3]
        where = ", ".join(
            (f"{run_names[s['run']]} " if run_names and len(run_names) > 1 else "")
            + f"{s['t0_s']:.0f}-{s['t1_s']:.0f} s"
            for s in spans
        )
        parts.append(
            f"{c} (lag-1 autocorrelation {w['lag1_autocorrelation']:.2f}"
            + (f"; at {where})" if where else ")")
        )
    dis = diag["consistency"].get("disagree") or []
    said = []
    if parts:
        said.append("the fit's residuals are structured in " + "; ".join(parts))
    if dis:
        said.append(
            f"the {diag['consistency']['groups']} parts of the run disagree beyond their errors on "
            + ", ".join(dis[:6])
            + (f" and {len(dis) - 6} more" if len(dis) > 6 else "")
        )
    msg = "the model does not describe this vehicle: " + ", and ".join(said)
    cause = diag.get("likely_cause")
    if cause:
        what = (
            "check the thrusters' response time and the clock offset of the thruster log"
            if cause["probe"] == "all thrusters"
            else f"check thruster {cause['probe']} (its response, its driver)"
        )
        msg += (
            f". Likely cause: a thrust lag of about {cause['tau_s']:.2f} s ({cause['probe']}; it explains "
            f"{100 * cause['share']:.0f} % of the residual variance): {what}"
        )
    else:
        msg += ". Check the thruster lag, the tether and the clock offsets"
    axes = diag.get("drag_law_axes") or []
    if axes:
        msg += (
            f". The residuals also follow a quadratic (|v| v) drag in {', '.join(axes)}, which the fit's "
            "linear + cubic law does not have: the intervals are widened by what such a term would change "
            "(the linear and cubic drag of that axis most), and those drag terms are flagged weak"
        )
    return msg + ". Use the robust intervals (--covariance larger or robust), not the model-based ones"
