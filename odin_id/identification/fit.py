"""The fit: refit drag, centre of buoyancy and thruster maps from fused pool runs.

The standard call::

    data = [FitRun.from_frames(state, thrusters, track, depth, imu, fusion_summary, name="run1")]
    res = identify(data, params)               # params: the starting VehicleParams (Table 2)
    res.params                                  # refit VehicleParams (with a [fit] section)
    res.table                                   # DataFrame: value, se, ci95, crlb, flags per parameter

Unknowns (groups, see ``PARAM_GROUPS``): per-axis linear and cubic drag, translational and
rotational (12), the CB (xB, yB, zB), and each thruster's thrust value at each of its voltage
breakpoints, the added masses M_f (with m and the trim fixed, the restoring terms set the scale), and
the pool current (cx, cy). Masses, inertias, added inertias, g and rho g V stay at the given parameter
file: a common scale of mass, drag and thrust is not identifiable from motion data (and the buoyancy
comes from the vehicle's trim).

Stage 1 (equation error, :mod:`odin_id.identification.equation_error`): with the smoothed states
and accelerations of the fusion, the dynamic equations are affine in all unknowns; weighted (Huber-
reweighted) linear least squares give a unique start.

Stage 2 (output error, multiple shooting, :mod:`odin_id.identification.shooting`): each window of
the run has its own free initial state; the model is simulated from the logged commands and its
output compared with the measurements themselves. (No continuity ties between windows: tight ties
make the problem as non-convex as single shooting.) Solved here by Levenberg-Marquardt on the
sparse Jacobian, assembled window by window (the problem has a few hundred unknowns).

Uncertainty: channel noise is re-estimated from the residuals (never below the documented sensor
noise; inflated for residual autocorrelation); standard errors from the Gauss-Newton covariance,
the Cramer-Rao bound from the same Jacobian with the documented sensor noise; beside them a
mismatch-robust sandwich covariance and the mismatch checks (:mod:`odin_id.identification.robust`),
the larger of the two standard errors by default (``covariance``). Parameters the runs do not excite
are kept at their starting value and flagged "unidentifiable"; relative CRLB (or reported se, the
larger) above 1 % is "fair", above 10 % "weak", above 100 % "unidentifiable"; correlations above 0.9
are listed.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from tqdm import tqdm

from odin_id.identification.equation_error import (
    MIN_EXCITATION_S,
    deadband_profile,
    equation_error_fit,
    lag_profile,
    with_lags,
)
from odin_id.identification.layout import parameter_layout, reknot_params, thruster_knots, voltage_coverage
from odin_id.identification.robust import DRAG_AXES, inverse_information, mismatch_diagnostics
from odin_id.identification.shooting import ShootingProblem

__all__ = [
    "FitResult",
    "identify",
    "output_error_fit",
    "levenberg_marquardt",
    "DEFAULT_WINDOW_S",
    "COVARIANCE_CHOICES",
]

_WINDOW_REJECT = 3.0  # windows with residual RMS above 3x the median (and above 3) are left out
DEFAULT_WINDOW_S = 15.0  # multiple-shooting window of stage 2 [s] (reached by continuation from 5 s)
_MIN_WINDOW_S = 5.0
COVARIANCE_CHOICES = ("larger", "model", "robust")
"""Which covariance gives the reported se, intervals and FitResult.covariance: the larger of the two per
parameter (default), the Gauss-Newton (model-based) one, or the mismatch-robust sandwich."""


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`identify`.

    Attributes
    ----------
    params : VehicleParams
        The refit parameters (fixed and unidentifiable ones at their starting values), with ``fit``.
    table : DataFrame
        One row per candidate parameter: name, unit, group, start, stage1, value, se, ci_low,
        ci_high, crlb, rel_crlb, identifiability, fitted (bool), note.
    correlations : list of (name_a, name_b, r)
        Pairs with |r| > 0.9.
    residuals : dict
        Per run and channel: t, residual (physical units) of stage 2.
    channel_sigma : dict
        Per channel: documented, estimated and used noise.
    covariance : dict
        ``{"names": [...], "matrix": [[...]]}``: the covariance of the fitted parameters (the ``se`` of the
        table are the roots of its diagonal), for drawing parameter sets (odin_id.planning.robustness).
        It is the chosen one (``diagnostics["covariance_used"]``): with "larger", the model covariance
        with each parameter's row and column scaled by max(1, se_robust / se_model).
    diagnostics : dict
        The mismatch checks of :func:`odin_id.identification.robust.mismatch_diagnostics` (whiteness per
        channel, consistency of the run's parts, thruster-lag probes, ``mismatch``, ``likely_cause``) and
        ``covariance_used``; empty without stage 2.
    """

    success: bool
    status: int
    message: str
    params: object
    table: pd.DataFrame
    correlations: list
    residuals: dict = field(repr=False)
    channel_sigma: dict
    iterations: int = 0
    cost: float = float("nan")
    windows: dict = field(default_factory=dict)
    covariance: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)


def levenberg_marquardt(problem, z0, theta_full, max_iter=30, tol=1e-7, progress=None, active=None):
    """Levenberg-Marquardt with Marquardt scaling on the normal equations of the window Jacobian.

    `active` (bool mask over z): only these unknowns move (the others are held).
    """
    z = z0.copy()
    act = np.ones(z.size, bool) if active is None else np.asarray(active, bool)
    r, J = problem.residuals(z, theta_full, jac=True)
    cost = 0.5 * r @ r
    if not np.isfinite(cost):
        raise RuntimeError(
            f"the fit's residuals at the start are not finite ({int(np.sum(~np.isfinite(r)))} of {r.size}, "
            f"runs {', '.join(getattr(s, 'name', '?') for s in getattr(problem, 'sh', []))}): a NaN or "
            "infinite value in a run's derived/state.csv or logs, or starting parameters whose model "
            "diverges; re-run `odin fuse` on the runs and check the params file"
        )
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported after the loop)
        N, g = J.normal(r)
        ia = np.flatnonzero(act)
        N, g = N[np.ix_(ia, ia)], g[ia]
        dN = np.maximum(np.diag(N), 1e-12 * max(np.diag(N).max(), 1.0))
        improved = False
        for _ in range(12):
            try:
                dz = np.zeros(z.size)
                dz[act] = -np.linalg.solve(N + lam * np.diag(dN), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            try:
                r_new = problem.residuals(z + dz, theta_full)
            except RuntimeError:
                lam *= 10
                continue
            c_new = 0.5 * r_new @ r_new
            if np.isfinite(c_new) and c_new < cost:
                improved = True
                break
            lam *= 5
        if progress is not None:
            progress.update(1)
            progress.set_postfix(cost=f"{cost:.6g}", lam=f"{lam:.1e}")
        if not improved:
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        z = z + dz
        lam = max(lam / 3, 1e-9)
        r, J = problem.residuals(z, theta_full, jac=True)
        cost = 0.5 * r @ r
        if rel < tol:
            break
    return z, r, J, cost, it


def output_error_fit(
    runs, layout, params, theta_start, free, window_s=5.0, max_iter=30, progress=False, covariance=True
):
    """Stage 2: multiple-shooting output-error fit. Returns (theta, info dict)."""
    prob = ShootingProblem(runs, layout, params, window_s)
    prob.set_free(free)
    z0 = prob.pack(theta_start, [s.x0_guess for s in prob.sh], np.zeros((len(prob.sh), 2)))
    bar = None
    if progress:
        bar = tqdm(total=2 * max_iter, desc="odin fit (output error)", unit="it", leave=False)
    # the windows' initial states first (parameters held): puts every window in its basin
    hold = np.zeros(z0.size, bool)
    hold[prob.nth :] = True
    z0, _, _, _, it0 = levenberg_marquardt(prob, z0, theta_start, 8, 1e-4, progress=bar, active=hold)
    # windows the model cannot follow even with their own initial state (a lost heading during a
    # fast spin, a glitch) are left out of the fit, counted and reported
    rms = prob.window_rms(z0, theta_start)
    for ir, rw in enumerate(rms):
        lim = max(_WINDOW_REJECT * np.median(rw), 3.0)
        prob.window_ok[ir] = rw <= lim
    z, r, J, cost, it1 = levenberg_marquardt(prob, z0, theta_start, max_iter, progress=bar)
    it1 += it0
    if not covariance:
        if bar is not None:
            bar.close()
        return prob.unpack(z, theta_start)[0], {"iterations": it1, "cost": float(cost)}
    # re-estimate the channel noise (never below the documented level), refit once
    theta, _, _ = prob.unpack(z, theta_start)
    _, phys = prob.residuals(z, theta_start, physical=True)
    phys = _kept_residuals(prob, phys)  # a left-out window's residuals are not the sensors' noise
    est, infl = {}, {}
    for name in prob.sigma:
        e = np.concatenate([phys[run][name][1] for run in phys if name in phys[run]])
        est[name] = float(np.sqrt(np.mean(e**2))) if e.size else prob.nominal[name]
        es = [phys[run][name] for run in phys if name in phys[run]]
        rho = _lag1(es)
        infl[name] = float(np.sqrt((1 + rho) / (1 - rho))) if rho > 0 else 1.0
    prob.sigma = {k: est[k] for k in prob.sigma}
    z, r, J, cost, it2 = levenberg_marquardt(prob, z, theta_start, max_iter, progress=bar)
    if bar is not None:
        bar.close()
    theta, x0s, biases = prob.unpack(z, theta_start)
    yaw_off = [x[:, 12] for x in x0s]
    x0s = [x[:, :12] for x in x0s]
    # covariance with the conservative noise; CRLB with the documented noise
    used = {k: max(est[k], prob.nominal[k]) * infl[k] for k in prob.sigma}
    Ju = prob.rescaled(J, prob.sigma, used)
    Jn = prob.rescaled(J, prob.sigma, prob.nominal)
    cov = _cov(Ju)
    crlb_cov = _cov(Jn)
    # the mismatch-robust covariance and the checks, with the estimator's own weights
    row_factor = np.array([1.0 if c is None else prob.sigma[c] / used[c] for c in prob.row_channel])
    diag = mismatch_diagnostics(
        prob,
        z,
        r,
        J,
        row_factor,
        _cov(J),
        theta_start,
        params,
        [layout.names[c] for c in prob.cand_of_col],
        np.diag(cov)[: prob.nth],
    )
    _, phys = prob.residuals(z, theta_start, physical=True)
    info = {
        "cov": cov[: prob.nth, : prob.nth],
        "cov_robust": diag.pop("cov_robust"),
        "extra_var": diag.pop("extra_var"),
        "diagnostics": diag,
        "crlb_cov": crlb_cov[: prob.nth, : prob.nth],
        "cand_of_col": prob.cand_of_col,
        "iterations": it1 + it2,
        "cost": float(cost),
        "sigma": {
            k: {
                "documented": prob.nominal[k],
                "estimated": est[k],
                "autocorr_inflation": infl[k],
                "used_for_errors": used[k],
            }
            for k in prob.sigma
        },
        "residuals": phys,
        "imu_bias_rad": biases,
        "x0": x0s,
        "imu_yaw_offset_rad": yaw_off,
        "windows": {
            s.name: {
                "total": int(s.W),
                "left_out": int((~ok).sum()),
                "diverged": int(dv.sum()),
                "dropped_thruster_commands": s.n_dropped_commands,
                "windows_ended_at_dropped_commands": s.n_gap_breaks,
                "left_out_start_s": [float(t) for t in s.t_win0[~ok]],
            }
            for s, ok, dv in zip(prob.sh, prob.window_ok, prob.diverged_windows)
        },
    }
    return theta, info


def _window_schedule(window_s):
    """Continuation in the window length: from windows of >= 5 s up to `window_s` in steps of 3x.

    Short windows are nearly linear in the unknowns (a safe basin); each longer stage starts from
    the previous parameters. Long windows carry the information of the slow dynamics (the drag /
    thrust balance: ODIN's surge time constant (m + M_f) / |D| is ~7 s, and a free initial state
    every 5 s absorbs most of it)."""
    ws = [float(window_s)]
    while ws[0] / 3.0 >= _MIN_WINDOW_S - 1e-9:
        ws.insert(0, ws[0] / 3.0)
    return ws


def _kept_residuals(prob, phys):
    """`phys` (run -> channel -> (t, e)) restricted to the windows the fit keeps."""
    out = {}
    for s, ok in zip(prob.sh, prob.window_ok):
        for m in s.meas:
            t, e = phys[s.name][m["name"]]
            keep = ok[m["step"] // s.K]
            out.setdefault(s.name, {})[m["name"]] = (t[keep], e[keep])
    return out


def _lag1(series):
    num = den = 0.0
    for _t, e in series:
        e = e - e.mean()
        num += float(e[1:] @ e[:-1])
        den += float(e @ e)
    return min(max(num / den, 0.0), 0.95) if den > 0 else 0.0


def _cov(J):
    """(J^T J)^-1 (:func:`odin_id.identification.robust.inverse_information`: directions without
    information get a huge variance instead of being dropped, unknowns without data an infinite one)."""
    return inverse_information(J.normal()[0])


def _map_notes(notes, lay, coverage, deadbands):
    """Add to the table's `notes` (index -> text): map points outside the commanded voltages of the runs
    (`coverage`, name -> (lo, hi) V) are extrapolated; the dead-band points name the fitted dead band."""
    for i in np.flatnonzero(lay.newton_idx >= 0):
        name, at = lay.groups[i].split(".", 1)[1], float(lay.names[i].split("@")[1][:-1])
        lo, hi = coverage[name]
        db = deadbands.get(name)
        if db and abs(at) <= db["deadband_V"] + 1e-9:
            se = (
                f" +- {db['se_V']:.2g} V"
                if np.isfinite(db["se_V"])
                else " (no profile minimum inside the grid)"
            )
            how = (
                "profile of stage 1"
                if db["determined"]
                else "kept at the start: the runs do not determine it"
            )
            notes[i] = notes.get(i, "") + f"; dead band {db['deadband_V']:.3g} V{se} ({how})"
        if not lo - 0.01 <= at <= hi + 0.01:  # (auto knots round the highest command up to 0.01 V)
            old = notes.get(i, "").lstrip("; ")
            notes[i] = f"extrapolated: beyond the commanded voltages [{lo:.3g}, {hi:.3g}] V" + (
                f"; {old}" if old else ""
            )


def _isotonic(y, w):
    """Pool-adjacent-violators: the non-decreasing sequence closest to y in weighted least squares."""
    blocks = [[float(y[i]), float(w[i]), 1] for i in range(len(y))]
    i = 0
    while i < len(blocks) - 1:
        if blocks[i][0] > blocks[i + 1][0]:
            a, b = blocks[i], blocks[i + 1]
            wt = a[1] + b[1]
            blocks[i] = [(a[0] * a[1] + b[0] * b[1]) / wt, wt, a[2] + b[2]]
            del blocks[i + 1]
            i = max(i - 1, 0)
        else:
            i += 1
    return np.concatenate([[v] * n for v, _, n in blocks])


def identify(
    runs,
    params,
    free=None,
    fix=(),
    window_s=DEFAULT_WINDOW_S,
    max_iter=30,
    stage2=True,
    progress=False,
    source=None,
    knots=None,
    fit_deadband=None,
    thruster_lag=None,
    covariance="larger",
):
    """Refit drag, CB and thruster maps from one or more runs (stage 1, then stage 2).

    Parameters
    ----------
    runs : list of FitRun
    params : VehicleParams
        Starting values; masses, inertias, added masses, g, rho g V and the fixed groups stay.
    free, fix : sequence of str
        Parameter groups (PARAM_GROUPS) to fit / to keep.
    window_s : float, default DEFAULT_WINDOW_S (15)
        Multiple-shooting window length [s] (each window has its own free initial state), reached
        by continuation from 5 s windows (``_window_schedule``).
    stage2 : bool, default True
        False: stop after the equation-error stage (its covariance is then reported).
    source : list of str, optional
        Run names/paths recorded in the [fit] section.
    knots : str, optional
        The thruster maps' knots (``odin fit --thruster-knots``, :func:`odin_id.identification.layout.
        thruster_knots`): None keeps the params file's, "auto" places them where the runs have commands, or
        a list; the fit starts from the params file's maps re-sampled on them.
    fit_deadband : bool, optional
        Fit each fitted thruster's dead band (:func:`odin_id.identification.equation_error.deadband_profile`,
        before stage 1; stage 2 keeps it); default: when `knots` is given.
    thruster_lag : None, "none", "auto" or float
        The thrusters' first-order lag (``odin fit --thruster-lag``): None / "none" keeps the params file's
        ``lag_s`` (none without the key); "auto" fits one time constant per fitted thruster
        (:func:`odin_id.identification.equation_error.lag_profile`, before stage 1; stage 2 keeps it); a
        number [s] sets it for every fitted thruster.
    covariance : {"larger", "model", "robust"}, default "larger"
        Which covariance gives ``se``, the intervals, the identifiability flags and
        ``FitResult.covariance`` (:data:`COVARIANCE_CHOICES`): per parameter the larger of the
        model-based (Gauss-Newton) and the mismatch-robust (sandwich) one, or either. The table has both
        (``se_model``, ``se_robust``); without stage 2 there is only the model one.

    Returns
    -------
    FitResult
    """
    if not runs:
        raise ValueError("identify: give at least one run")
    if covariance not in COVARIANCE_CHOICES:
        raise ValueError(
            f"identify: covariance must be one of {', '.join(COVARIANCE_CHOICES)}, got {covariance!r}"
        )
    commands = [(r.t_cmd, r.volts) for r in runs]
    if knots is not None:  # only the fitted maps get new knots: a fixed map stays exactly as given
        lay0 = parameter_layout(params, free, fix)
        fitted = {g for g, f in zip(lay0.groups, lay0.free) if f}
        kn = thruster_knots(knots, params, commands)
        kn = [k if f"thrusters.{t.name}" in fitted else None for k, t in zip(kn, params.thrusters)]
        params = reknot_params(params, kn)
    deadbands = {}
    if fit_deadband if fit_deadband is not None else knots is not None:
        params, deadbands = deadband_profile(runs, params, free, fix)
    params, lags = _thruster_lags(runs, params, free, fix, thruster_lag)
    lay = parameter_layout(params, free, fix)
    if not lay.free.any():
        raise ValueError("identify: every parameter group is fixed; nothing to fit")
    th1, info1 = equation_error_fit(runs, lay, params)
    free = info1["free"]
    coverage = voltage_coverage(commands)
    notes = {}
    for i in range(len(lay.names)):
        if lay.free[i] and not free[i] and lay.newton_idx[i] >= 0 and info1["deadband"][i]:
            notes[i] = "dead band: held at 0 N (a thrust offset along a TCM null vector is unobservable)"
        elif lay.free[i] and not free[i]:
            notes[i] = (
                (
                    f"not excited: voltage breakpoint reached for {info1['excitation'][i]:.2g} s "
                    f"(need {MIN_EXCITATION_S} s)"
                )
                if lay.newton_idx[i] >= 0
                else "not excited by the runs"
            )
    _map_notes(notes, lay, coverage, deadbands)
    if stage2:
        # continuation: short windows first (nearly linear in the unknowns: a safe basin), then
        # the full window length from there
        theta_s = th1
        for w in _window_schedule(window_s):
            theta_s, info_w = output_error_fit(
                runs,
                lay,
                params,
                theta_s,
                free,
                w,
                max_iter if w == window_s else 10,
                progress,
                covariance=(w == window_s),
            )
        theta, info2 = theta_s, info_w
        cov_model, crlb, cov_robust = info2["cov"], info2["crlb_cov"], info2["cov_robust"]
        cols = info2["cand_of_col"]
    else:
        theta, info2 = th1, None
        cols = np.flatnonzero(free)
        cov_model = crlb = info1["cov"]
        cov_robust = None
    cov, cov_used = _chosen_covariance(cov_model, cov_robust, covariance)
    drag_law = info2["diagnostics"].get("drag_law_axes", []) if info2 else []
    drag_law_names = _drag_law_names(drag_law)
    if drag_law and covariance != "model":  # the uncertainty of the drag law the residuals point to
        cov = cov + np.diag(info2["extra_var"])
    se = np.full(len(lay.names), np.nan)
    se_model = np.full(len(lay.names), np.nan)
    se_robust = np.full(len(lay.names), np.nan)
    cr = np.full(len(lay.names), np.nan)
    se[cols] = np.sqrt(np.maximum(np.diag(cov), 0))
    se_model[cols] = np.sqrt(np.maximum(np.diag(cov_model), 0))
    if cov_robust is not None:
        se_robust[cols] = np.sqrt(np.maximum(np.diag(cov_robust), 0))
    cr[cols] = np.sqrt(np.maximum(np.diag(crlb), 0))
    corr = cov / np.outer(se[cols], se[cols])
    pairs = []
    for a in range(cols.size):
        for b in range(a + 1, cols.size):
            if abs(corr[a, b]) > 0.9:
                pairs.append((lay.names[cols[a]], lay.names[cols[b]], float(corr[a, b])))
    # identifiability from the relative Cramer-Rao bound or the reported se, whichever is larger (a
    # parameter the model mismatch makes uncertain is flagged, not given a narrow interval)
    ident = []
    for i in range(len(lay.names)):
        if not lay.free[i] or info1["deadband"][i]:
            ident.append("fixed")
        elif not free[i]:
            ident.append("unidentifiable")
        else:
            ref = {"cb": 1e-3, "current": 0.01}.get(lay.groups[i], abs(theta[i]))  # CB: 1 mm, current: 1 cm/s
            rel = np.nanmax([cr[i], se[i]]) / max(ref, 1e-12)
            if not np.isfinite(rel) or rel > 1.0:
                ident.append("unidentifiable")
                notes.setdefault(
                    i,
                    "Cramer-Rao bound above 100 % of the value"
                    if cr[i] >= se[i] or not np.isfinite(se[i])
                    else f"standard error ({cov_used}) above 100 % of the value",
                )
            elif rel > 0.10 or lay.names[i] in drag_law_names:
                ident.append("weak")
                if lay.names[i] in drag_law_names:
                    notes[i] = (
                        notes.get(i, "") + "; the residuals follow a quadratic drag on this axis: the "
                        "linear/cubic split depends on the drag law"
                    )
            elif rel > 0.01:
                ident.append("fair")
            else:
                ident.append("good")
    # a valid parameter file: drag <= 0, monotonic thruster maps
    final = theta.copy()
    for i in range(len(lay.names)):
        if ident[i] == "unidentifiable" and free[i]:
            notes[i] = notes.get(i, "") + "; kept at the starting value"
            final[i] = lay.theta0[i]
        if lay.groups[i] == "added_mass" and final[i] <= 0:
            notes[i] = notes.get(i, "") + f"; fitted {final[i]:.4g} <= 0 kept at the starting value"
            final[i] = lay.theta0[i]
        if lay.groups[i].startswith(("drag", "rot_drag")) and final[i] > 0:
            notes[i] = notes.get(i, "") + f"; fitted {final[i]:.4g} > 0 (wrong sign) clipped to 0"
            final[i] = 0.0
    p, nw = lay.split(final)
    sizes = [len(t.volts) for t in params.thrusters]
    maps, k = [], 0
    for n in sizes:
        seg = nw[k : k + n]
        tmap = params.thrusters[len(maps)]
        if tmap.deadband_V is not None:  # each side keeps its sign: the dead band stays at 0 N
            v = np.asarray(tmap.volts)
            seg = np.where(
                v > tmap.deadband_V,
                np.maximum(seg, 0.0),
                np.where(v < -tmap.deadband_V, np.minimum(seg, 0.0), seg),
            )
        if np.any(np.diff(seg) < 0):
            wts = (
                1.0
                / np.maximum(np.nan_to_num(se[np.flatnonzero(lay.newton_idx >= 0)[k : k + n]], nan=1.0), 1e-6)
                ** 2
            )
            seg2 = _isotonic(seg, wts)
            for j in np.flatnonzero(np.abs(seg2 - seg) > 0):
                ci = np.flatnonzero(lay.newton_idx == k + j)[0]
                notes[ci] = (
                    notes.get(ci, "") + f"; {seg[j]:.4g} N adjusted to {seg2[j]:.4g} N (monotonic map)"
                )
            seg = seg2
        maps.append(seg)
        k += n
    start = lay.theta0
    table = pd.DataFrame(
        {
            "name": lay.names,
            "unit": lay.units,
            "group": lay.groups,
            "start": start,
            "stage1": th1,
            "value": np.concatenate(
                [p[lay.model_idx[lay.model_idx >= 0]], np.concatenate(maps), final[lay.current_idx >= 0]]
            ),
            "se": se,
            "se_model": se_model,
            "se_robust": se_robust,
            "ci_low": theta - 1.96 * se,
            "ci_high": theta + 1.96 * se,
            "crlb": cr,
            "rel_crlb": cr / np.maximum(np.abs(theta), 1e-12),
            "identifiability": ident,
            "fitted": free,
            "note": [notes.get(i, "").lstrip("; ") for i in range(len(lay.names))],
        }
    )
    fit_section = {
        "source_runs": list(source or [r.name for r in runs]),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "method": "equation error (weighted LS) + multiple-shooting output error (LM)"
        if stage2
        else "equation error (weighted LS)",
        "fitted": [n for n, f in zip(lay.names, free) if f],
        # the vehicle's parameters (the pool current is in `current_mps`)
        "standard_error": {
            n: float(s)
            for n, s, f, g in zip(lay.names, se, free, lay.groups)
            if f and np.isfinite(s) and g != "current"
        },
        "unidentifiable": [n for n, s in zip(lay.names, ident) if s == "unidentifiable"],
        "weak": [n for n, s in zip(lay.names, ident) if s == "weak"],
        "voltage_range_V": {n: list(r) for n, r in coverage.items()},
        "covariance_used": cov_used,
    }
    if deadbands:
        fit_section["deadband_V"] = {
            n: {"value": b["deadband_V"], "determined": b["determined"]}
            | ({"se": b["se_V"]} if np.isfinite(b["se_V"]) else {})
            for n, b in deadbands.items()
        }
    if lags:
        fit_section["lag_s"] = {
            n: {"value": b["lag_s"], "determined": b["determined"]}
            | ({"se": b["se_s"]} if np.isfinite(b["se_s"]) else {})
            for n, b in lags.items()
        }
    ci = np.flatnonzero(lay.current_idx >= 0)
    if free[ci].any():  # a property of the pool day, not of the vehicle: information only
        fit_section["current_mps"] = {
            "x": float(final[ci[0]]),
            "y": float(final[ci[1]]),
            "se_x": float(se[ci[0]]),
            "se_y": float(se[ci[1]]),
        }
    desc = f"refit by odin fit from {', '.join(fit_section['source_runs'])}"
    newp = params.with_vector(p).with_thruster_newtons(maps)
    newp = newp.replace(name=f"{params.name}-refit", description=desc, fit=fit_section)
    res = info2["residuals"] if info2 else {}
    sig = info2["sigma"] if info2 else {}
    return FitResult(
        True,
        0,
        "ok",
        newp,
        table,
        pairs,
        res,
        sig,
        info2["iterations"] if info2 else 0,
        info2["cost"] if info2 else float("nan"),
        info2["windows"] if info2 else {},
        # the vehicle's parameters only (drawn by odin_id.planning.robustness): the current is the pool's
        _covariance_record(
            lay.names, cols, cov, [s if g != "current" else "fixed" for s, g in zip(ident, lay.groups)]
        ),
        dict(info2["diagnostics"], covariance_used=cov_used) if info2 else {"covariance_used": cov_used},
    )


def _thruster_lags(runs, params, free, fix, spec):
    """(params with the thrusters' lags of `spec`, the lag profile's record or {}); see :func:`identify`."""
    if spec is None or spec == "none":
        return params, {}
    if spec == "auto":
        return lag_profile(runs, params, free, fix)
    try:
        tau = float(spec)
    except (TypeError, ValueError):
        tau = float("nan")
    if not (np.isfinite(tau) and tau >= 0):
        raise ValueError(f"--thruster-lag: expected auto, none or a time constant >= 0 [s], got {spec!r}")
    lay = parameter_layout(params, free, fix)
    fitted = {g for g, f in zip(lay.groups, lay.free) if f}
    return with_lags(params, [tau if f"thrusters.{t.name}" in fitted else None for t in params.thrusters]), {}


def _drag_law_names(axes):
    """The drag parameters of the body axes (names from robust.DRAG_AXES) whose drag law is in doubt."""
    return {f"drag_{k}_{DRAG_AXES.index(a) + 1}" for a in axes for k in ("lin", "cubic")}


def _chosen_covariance(cov_model, cov_robust, choice):
    """(covariance, name of the one used) for `choice` in COVARIANCE_CHOICES.

    "larger": the model covariance with each parameter's row and column scaled by max(1, se_robust /
    se_model): its diagonal is the larger variance of the two, its correlations are the model's (a
    well-conditioned matrix to draw parameter sets from, unlike a sandwich from few windows)."""
    if cov_robust is None or choice == "model":
        return cov_model, "model"
    if choice == "robust":
        return cov_robust, "robust"
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.sqrt(np.diag(cov_robust) / np.diag(cov_model))
    f = np.where(np.isfinite(ratio), np.maximum(ratio, 1.0), 1.0)
    return cov_model * np.outer(f, f), "larger"


def _covariance_record(names, cols, cov, ident):
    """FitResult.covariance: the fitted parameters with a finite variance (unidentifiable ones, kept at
    their starting value, are left out)."""
    cov = np.asarray(cov, float)
    keep = [
        k
        for k, c in enumerate(cols)
        if ident[c] not in ("unidentifiable", "fixed") and np.isfinite(cov[k, k]) and cov[k, k] >= 0
    ]
    sub = cov[np.ix_(keep, keep)]
    if not np.all(np.isfinite(sub)):
        keep, sub = [], np.zeros((0, 0))
    return {"names": [names[cols[k]] for k in keep], "matrix": sub.tolist()}
