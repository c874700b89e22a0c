"""Hold-out prediction: how well a parameter set predicts a run it was not fitted on.

The standard call::

    score = predict_windows(run, params, horizon_s=30.0, truth=truth_df)   # run: FitRun
    score["position_rmse_fused_m"]                                         # open-loop error [m]
"""

from __future__ import annotations

import numpy as np

from odin_id.identification.fit import levenberg_marquardt
from odin_id.identification.layout import parameter_layout
from odin_id.identification.shooting import WINDOW_UNKNOWNS, ShootingProblem, predict_measurement

__all__ = ["predict_windows", "HOLDOUT_HORIZON_S", "HOLDOUT_OBSERVE_S"]

HOLDOUT_HORIZON_S = 30.0  # hold-out prediction windows [s] (see predict_windows, docs/identification.md)
HOLDOUT_OBSERVE_S = 2.0  # of which the first seconds fix the initial state and are not scored


def predict_windows(run, params, horizon_s=HOLDOUT_HORIZON_S, observe_s=HOLDOUT_OBSERVE_S, truth=None):
    """Open-loop predictions of `params` over windows of `horizon_s` of a run.

    Each window's initial state is fitted, with `params`, to the measurements of its first
    `observe_s` seconds only (parameters held); the model then predicts the rest of the window
    open loop from the logged commands, and only that part is scored. So the score is the model's
    prediction error, not the smoother's initial-state error nor a fit of the scored data. (A
    dropped thruster-log line does not end a prediction window: the previous command is held.)

    The predicted positions are scored against the measured track, against the fused (smoothed)
    position of derived/state.csv (the sound reference on a real run: the track's own frame noise
    of ~1 cm would otherwise floor every model's score) and, given `truth`, against the truth.

    Parameters
    ----------
    run : FitRun
    params : VehicleParams
    horizon_s, observe_s : float
        Window length and observation segment [s].
    truth : DataFrame, optional
        truth.csv of a synthetic run: the errors are then also given against the true positions.

    Returns
    -------
    dict: per channel {"t", "meas", "pred", "err"} (scored samples), "position_rmse_m" (horizontal,
    against the track), "position_rmse_fused_m", "depth_rmse_m" (against the depth log),
    "depth_rmse_fused_m", "scored_s" (predicted time scored), "windows", "diverged_windows", and
    "position_rmse_truth_m", "depth_rmse_truth_m" when `truth` is given.
    """
    if not (0 <= observe_s < horizon_s):
        raise ValueError(f"hold-out: need 0 <= observe_s < horizon_s, got {observe_s}, {horizon_s}")
    lay = parameter_layout(params, free=None)
    prob = ShootingProblem([run], lay, params, horizon_s, split_at_dropped=False)
    sh = prob.sh[0]
    scored = []
    for m in sh.meas:
        w = m["step"] // sh.K
        late = (m["t"] - sh.t_win0[w]) >= observe_s
        scored.append(
            {
                k: (v[late] if isinstance(v, np.ndarray) and v.shape[:1] == late.shape else v)
                for k, v in m.items()
            }
        )
        for k, v in list(m.items()):
            if isinstance(v, np.ndarray) and v.shape[:1] == late.shape:
                m[k] = v[~late]
    prob.set_free(np.zeros(len(lay.names), bool))
    z0 = prob.pack(lay.theta0, [sh.x0_guess], np.zeros((1, 2)))
    # the IMU yaw offsets stay 0 here: over a 2 s observation the bias-corrected IMU yaw is the best
    # absolute heading there is (freeing them leaves the yaw to the video heading, which predicts worse)
    act = np.ones(z0.size, bool)
    act[prob.nth + WINDOW_UNKNOWNS * np.arange(sh.W) + 12] = False
    z, _, _, _, _ = levenberg_marquardt(prob, z0, lay.theta0, 8, 1e-5, active=act)
    x0 = prob.unpack(z, lay.theta0)[1][0][:, :12]
    X = sh.simulate(x0, params.to_vector(), np.concatenate(params.thruster_newtons))
    # a window the model cannot predict (its simulation diverges) is not scored, but counted
    good = ~(sh.diverged | prob.diverged_windows[0])
    if not good.any():
        raise RuntimeError(f"run {run.name}: the model simulation diverged in every prediction window")
    out = {"diverged_windows": int((~good).sum()), "windows": int(sh.W)}
    for m in scored:
        keep = good[m["step"] // sh.K]
        m = {
            k: (v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == keep.shape else v)
            for k, v in m.items()
        }
        e = predict_measurement(X, m, sh.K, (0.0, 0.0))
        out[m["name"]] = {"t": m["t"], "meas": m["z"], "pred": m["z"] + e, "err": e}
    if "video_x" not in out or out["video_x"]["t"].size == 0:
        raise ValueError(
            f"run {run.name}: no track samples to score after the first {observe_s:g} s of "
            f"the {horizon_s:g} s hold-out windows (run too short?)"
        )
    ex, ey = out["video_x"]["err"], out["video_y"]["err"]
    out["position_rmse_m"] = float(np.sqrt(np.mean(ex**2 + ey**2)))
    out["depth_rmse_m"] = float(np.sqrt(np.mean(out["depth"]["err"] ** 2)))
    out["scored_s"] = float(
        sum(max(0.0, min(horizon_s, float(sh.h[w].sum())) - observe_s) for w in np.flatnonzero(good))
    )
    for ref, key in ((run.state, "fused"), (truth, "truth")):
        if ref is None:
            continue
        tt = ref["t_s"].to_numpy(float)
        t = out["video_x"]["t"]
        px = out["video_x"]["pred"] - np.interp(t, tt, ref["x_m"].to_numpy(float))
        py = out["video_y"]["pred"] - np.interp(t, tt, ref["y_m"].to_numpy(float))
        pz = out["depth"]["pred"] - np.interp(out["depth"]["t"], tt, ref["z_m"].to_numpy(float))
        out[f"position_rmse_{key}_m"] = float(np.sqrt(np.mean(px**2 + py**2)))
        out[f"depth_rmse_{key}_m"] = float(np.sqrt(np.mean(pz**2)))
    return out
