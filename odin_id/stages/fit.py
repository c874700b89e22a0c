"""The fit stage: fused run folders -> the refit parameters, report.json and plots in derived/fit/.

The standard call (what `odin fit RUN --holdout RUN2` does)::

    res, report = fit_runs(["RUN"], params, holdout="RUN2")   # FitResult and the report.json dict
    report["warnings"]                                         # e.g. fit-worse-than-start, parameters-weak
    write_fit_outputs(res, report, "RUN/derived/fit")          # params.toml, report.json, PNGs

The runs are read only through the fuse and track manifests (:func:`odin_id.stage_outputs.require_stage`):
a state.csv whose track was re-made since, or a set left by an interrupted stage, is refused. The fit's
files are one output set (FIT_FOLDER/fit.manifest.json, docs/outputs.md), recording every run's files.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from odin_id.fileio import ensure_writable_dir, save_figure, write_json
from odin_id.fusion import ACCELERATION_COLUMNS, noise_from_config
from odin_id.identification import (
    DEFAULT_WINDOW_S,
    HOLDOUT_HORIZON_S,
    HOLDOUT_OBSERVE_S,
    FitRun,
    identify,
    predict_windows,
)
from odin_id.identification.data import MODEL_STATE_COLUMNS
from odin_id.measurements import TRACK_REQUIRED_COLUMNS
from odin_id.params import load_params, save_params
from odin_id.runs import (
    read_depth,
    read_experiment,
    read_imu,
    read_log_csv,
    read_thrusters,
    read_truth,
    voltage_range_warnings,
)
from odin_id.stage_outputs import require_stage, stage_outputs
from odin_id.stage_warnings import stage_warning

__all__ = [
    "load_fit_run",
    "fit_runs",
    "fit_options",
    "write_fit_outputs",
    "json_table",
    "fit_warnings",
    "uncertainty_summary",
    "mismatch_summary",
    "FIGURES",
]

FIGURES = ("residuals.png", "parameters.png", "holdout.png")
"""The plots a fit may write (a refit without them moves an earlier fit's away, with the rest of its set)."""


def load_fit_run(run_dir):
    """FitRun of a fused run folder (derived/state.csv, fusion.json, track, logs).

    Raises
    ------
    ValueError
        Naming the missing, unrecorded or changed file and the stage to run (`odin fuse`, `odin track`),
        or the invalid log.
    """
    exp = read_experiment(run_dir)
    der = Path(exp.run_dir) / "derived"
    require_stage(exp.run_dir, "fuse")
    require_stage(exp.run_dir, "track")
    state = read_log_csv(der / "state.csv", ("t_s",) + MODEL_STATE_COLUMNS + ACCELERATION_COLUMNS)
    try:
        summary = json.loads((der / "fusion.json").read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{der / 'fusion.json'} is not valid JSON: {exc}") from None
    noise = noise_from_config(exp.extra.get("fusion"), where=f"{exp.experiment_path} [fusion]")
    track = read_log_csv(der / "track.csv", TRACK_REQUIRED_COLUMNS, allow_nan=True)
    return FitRun.from_frames(
        state,
        read_thrusters(exp),
        track,
        read_depth(exp),
        read_imu(exp),
        summary,
        noise,
        name=str(exp.run_dir),
    )


def fit_options(
    params,
    free=None,
    fix=(),
    window_s=DEFAULT_WINDOW_S,
    covariance="larger",
    holdout=None,
    holdout_horizon_s=HOLDOUT_HORIZON_S,
    thruster_knots=None,
    thruster_lag="auto",
):
    """The options a fit's manifest records (:func:`fit_runs`'s arguments that change its result); `odin
    day` asks whether a fit is current with the same record."""
    options = {
        "start_params_sha256": params.sha256,
        "free": None if free is None else list(free),
        "fix": list(fix),
        "window_s": window_s,
        "covariance": covariance,
        "holdout": None if holdout is None else str(holdout),
        "holdout_horizon_s": holdout_horizon_s if holdout is not None else None,
    }
    if thruster_knots is not None:
        options["thruster_knots"] = str(thruster_knots)
    options["thruster_lag"] = str(thruster_lag)
    return options


def fit_runs(
    run_dirs,
    params=None,
    holdout=None,
    free=None,
    fix=(),
    window_s=DEFAULT_WINDOW_S,
    progress=False,
    holdout_horizon_s=HOLDOUT_HORIZON_S,
    thruster_knots=None,
    thruster_lag="auto",
    covariance="larger",
):
    """Fit from run folders; evaluate the prediction error on a held-out run.

    `thruster_knots`: the maps' knots (``identify(knots=...)``, ``odin fit --thruster-knots``).
    `thruster_lag`: "auto", "none" or a time constant [s] (``identify(thruster_lag=...)``,
    ``odin fit --thruster-lag``).

    `covariance` (:data:`odin_id.identification.fit.COVARIANCE_CHOICES`) chooses the standard errors
    of the intervals: the larger of the model-based and the mismatch-robust one (default), or either
    (``report["uncertainty"]``, each parameter's ``se_model`` and ``se_robust``). The mismatch checks
    (residual whiteness per channel, consistency of the run's parts, thruster-lag probes) are
    ``report["mismatch"]``; a ``model-mismatch`` warning when they find one.

    The hold-out score (``report["holdout"]``, see :func:`predict_windows`) runs the starting
    and the refit model open loop over `holdout_horizon_s` windows of the held-out run and gives
    the position/depth RMSE against the measured track, the fused position and (synthetic runs)
    the truth, each with the ratio refit / start.

    Returns
    -------
    (FitResult, report dict)
    """
    params = params if params is not None and not isinstance(params, str) else load_params(params)
    runs = [load_fit_run(d) for d in run_dirs]
    if holdout is not None:  # check the hold-out before the (long) fit, not after it
        if not holdout_horizon_s > HOLDOUT_OBSERVE_S:
            raise ValueError(
                f"the hold-out window (--holdout-window) must be longer than the "
                f"{HOLDOUT_OBSERVE_S:g} s observed at its start, got {holdout_horizon_s:g} s"
            )
        hr = load_fit_run(holdout)
    res = identify(
        runs,
        params,
        free=free,
        fix=fix,
        window_s=window_s,
        progress=progress,
        source=[str(d) for d in run_dirs],
        knots=thruster_knots,
        thruster_lag=thruster_lag,
        covariance=covariance,
    )
    report = {
        "format": "odin-fit-report/1",
        "warnings": [],
        "runs": [str(d) for d in run_dirs],
        "start_params": {"name": params.name, "sha256": params.sha256},
        "refit_params_sha256": res.params.sha256,
        "iterations": res.iterations,
        "windows": res.windows,
        "channel_noise": res.channel_sigma,
        "parameters": json_table(res.table),
        "covariance": res.covariance,
        "uncertainty": uncertainty_summary(res),
        "mismatch": mismatch_summary(res),
        "correlations_above_0.9": res.correlations,
        "unidentifiable": list(res.table.name[res.table.identifiability == "unidentifiable"]),
        "weak": list(res.table.name[res.table.identifiability == "weak"]),
        "voltage_range_V": res.params.fit.get("voltage_range_V"),
    }
    for key in ("deadband_V", "lag_s", "current_mps"):
        if key in res.params.fit:
            report[key] = res.params.fit[key]
    if holdout is not None:
        exp = read_experiment(holdout)
        truth = read_truth(exp) if exp.truth_path is not None else None
        before = predict_windows(hr, params, holdout_horizon_s, HOLDOUT_OBSERVE_S, truth=truth)
        after = predict_windows(hr, res.params, holdout_horizon_s, HOLDOUT_OBSERVE_S, truth=truth)

        def pair(key):
            return {
                "start": before[key],
                "refit": after[key],
                "refit_over_start": after[key] / before[key] if before[key] > 0 else float("nan"),
            }

        report["holdout"] = {
            "run": str(holdout),
            "horizon_s": float(holdout_horizon_s),
            "observe_s": HOLDOUT_OBSERVE_S,
            "scored_s": after["scored_s"],
            "position_rmse_m": pair("position_rmse_m"),
            "position_rmse_fused_m": pair("position_rmse_fused_m"),
            "depth_rmse_m": pair("depth_rmse_m"),
            "depth_rmse_fused_m": pair("depth_rmse_fused_m"),
            "windows": before["windows"],
            "diverged_windows": {"start": before["diverged_windows"], "refit": after["diverged_windows"]},
        }
        if truth is not None:
            report["holdout"]["position_rmse_vs_truth_m"] = pair("position_rmse_truth_m")
            report["holdout"]["depth_rmse_vs_truth_m"] = pair("depth_rmse_truth_m")
        report["_holdout_series"] = (before, after)
    report["warnings"] = _input_warnings(run_dirs, holdout, params) + fit_warnings(report)
    data, config = _fit_inputs(list(run_dirs) + ([holdout] if holdout is not None else []))
    options = fit_options(
        params, free, fix, window_s, covariance, holdout, holdout_horizon_s, thruster_knots, thruster_lag
    )
    report["_record"] = {"data": data, "config": config, "options": options}
    return res, report


def uncertainty_summary(res):
    """report.json ``uncertainty``: which covariance the intervals use and how the two compare."""
    from odin_id.identification.robust import SCORE_BLOCK_S, SCORE_LAGS

    tab = res.table[res.table.fitted]
    ratio = (tab.se_robust / tab.se_model).to_numpy(float)
    ratio = ratio[np.isfinite(ratio)]
    return {
        "covariance_used": res.diagnostics.get("covariance_used", "model"),
        "robust_method": f"sandwich: {SCORE_BLOCK_S:g} s blocks' deletion changes, Newey-West over "
        f"{SCORE_LAGS} blocks (odin_id.identification.robust)",
        "robust_over_model_median": float(np.median(ratio)) if ratio.size else None,
        "robust_over_model_max": float(np.max(ratio)) if ratio.size else None,
        "robust_above_model": [
            str(n) for n, a, b in zip(tab.name, tab.se_model, tab.se_robust) if np.isfinite(b) and b > a
        ],
    }


def mismatch_summary(res):
    """report.json ``mismatch``: the residual whiteness per channel, the consistency of the run's parts,
    the thruster-lag probes, and the verdict (``detected``, ``message``); None without stage 2."""
    from odin_id.identification.robust import mismatch_message

    d = res.diagnostics
    if "whiteness" not in d:
        return None
    return {
        "detected": bool(d["mismatch"]),
        "message": mismatch_message(d, list(res.windows)),
        "structured_channels": d["structured_channels"],
        "whiteness": d["whiteness"],
        "consistency": d["consistency"],
        "lag_probes": d["lag_probes"],
        "drag_probes": d.get("drag_probes", []),
        "drag_law_axes": d.get("drag_law_axes", []),
        "likely_cause": d["likely_cause"],
    }


def _fit_inputs(run_dirs):
    """(data files, config files) a fit of these run folders read."""
    data, config = [], []
    for d in run_dirs:
        exp = read_experiment(d)
        der = Path(exp.run_dir) / "derived"
        data += [der / "state.csv", der / "fusion.json", der / "track.csv"]
        data += [exp.log_paths[k] for k in ("thrusters", "depth", "imu")]
        if exp.truth_path is not None:
            data.append(exp.truth_path)
        config.append(exp.experiment_path)
    return list(dict.fromkeys(data)), list(dict.fromkeys(config))


def _input_warnings(run_dirs, holdout, params):
    """The runs' unknown-key warnings and their thruster commands outside the maps of `params`."""
    out = []
    for d in list(run_dirs) + ([holdout] if holdout is not None else []):
        exp = read_experiment(d)
        out += list(exp.warnings)
        out += voltage_range_warnings(read_thrusters(exp), params, exp.log_paths["thrusters"])
    return out


def fit_warnings(report):
    """The fit's warnings from its report (list of :func:`odin_id.stage_warnings.stage_warning`).

    - ``fit-worse-than-start``: on the hold-out run the refit's open-loop position or depth RMSE (against
      the fused state) is above the starting parameters';
    - ``fit-windows-diverged``: windows of a run left out of the fit (most often: the simulation diverged);
    - ``parameters-weak``: the parameters the data identify only weakly or not at all;
    - ``model-mismatch``: the residuals are structured or the run's parts disagree (``report["mismatch"]``).
    """
    out = []
    mm = report.get("mismatch") or {}
    if mm.get("detected") and mm.get("message"):
        out.append(stage_warning("model-mismatch", mm["message"]))
    ho = report.get("holdout")
    if ho:
        worse = []
        for key, what in (("position_rmse_fused_m", "position"), ("depth_rmse_fused_m", "depth")):
            h = ho.get(key) or {}
            r = h.get("refit_over_start")
            if isinstance(r, float) and math.isfinite(r) and r > 1.0:
                worse.append(
                    f"{what} RMSE {100 * h['refit']:.2f} cm vs {100 * h['start']:.2f} cm at the start "
                    f"(x{r:.2f})"
                )
        if worse:
            out.append(
                stage_warning(
                    "fit-worse-than-start",
                    f"the refit predicts the held-out run {ho['run']} worse than the starting parameters: "
                    + "; ".join(worse)
                    + ". Keep the starting parameters, or fit from more (or more exciting) runs",
                )
            )
    for name, w in (report.get("windows") or {}).items():
        if w.get("left_out"):
            most = " (most of them: the fused state is probably wrong, check derived/fusion.json)"
            out.append(
                stage_warning(
                    "fit-windows-diverged",
                    f"run {name}: {w['left_out']} of {w['total']} fit windows left out, "
                    f"{w.get('diverged', 0)} because the simulation diverged"
                    + (most if w["left_out"] > w["total"] / 2 else ""),
                )
            )
    weak, unid = report.get("weak") or [], report.get("unidentifiable") or []
    if weak or unid:
        parts = ([f"weak: {', '.join(weak)}"] if weak else []) + (
            [f"unidentifiable: {', '.join(unid)}"] if unid else []
        )
        out.append(
            stage_warning(
                "parameters-weak",
                "the runs identify these parameters poorly (wide intervals; see report.json parameters): "
                + "; ".join(parts)
                + ". Fix them (--fix) or add runs that excite them",
            )
        )
    return out


def json_table(table):
    rows = []
    for rec in table.to_dict("records"):
        rows.append(
            {
                k: (
                    None
                    if isinstance(v, float) and not np.isfinite(v)
                    else (
                        float(v)
                        if isinstance(v, (np.floating, float))
                        else (bool(v) if isinstance(v, (np.bool_, bool)) else v)
                    )
                )
                for k, v in rec.items()
            }
        )
    return rows


def write_fit_outputs(res, report, out_dir):
    """Write params.toml, report.json and the PNG plots into `out_dir` as one output set (with
    OUT_DIR/fit.manifest.json, recording the runs' files the fit read: docs/outputs.md).

    Raises ValueError when another `odin fit` is writing to `out_dir` (its lock), when a run's fuse or
    track outputs changed during the fit, or when the disk is full."""
    out = ensure_writable_dir(Path(out_dir))
    series = report.pop("_holdout_series", None)
    record = report.pop("_record", {})
    ho = report.get("holdout", {})
    win = f"{ho.get('horizon_s', HOLDOUT_HORIZON_S):g} s windows, first {ho.get('observe_s', HOLDOUT_OBSERVE_S):g} s observed"
    figs = {}
    # residuals of stage 2 per channel
    chans = sorted({c for r in res.residuals.values() for c in r})
    if chans:
        fig = Figure(figsize=(10, 1.8 * len(chans)))
        axs = fig.subplots(len(chans), 1, sharex=True, squeeze=False)
        for ax, c in zip(axs[:, 0], chans):
            for d in res.residuals.values():
                if c in d:
                    t, e = d[c]
                    scale = 180 / np.pi if c.startswith(("imu", "video_heading")) else 100.0
                    ax.plot(t, e * scale, ".", ms=1)
            ax.set_ylabel(c + (" [deg]" if c.startswith(("imu", "video_heading")) else " [cm]"), fontsize=7)
        axs[-1, 0].set_xlabel("t [s] (vehicle clock)")
        fig.suptitle("output-error residuals (measured - model)")
        figs["residuals.png"] = fig
    # parameter change with 95 % intervals
    tab = res.table[res.table.fitted]
    if len(tab):
        fig = Figure(figsize=(10, max(3, 0.16 * len(tab))))
        ax = fig.subplots()
        rel = (tab.value - tab.start) / np.maximum(np.abs(tab.start), 1e-3)
        err = 1.96 * tab.se / np.maximum(np.abs(tab.start), 1e-3)
        y = np.arange(len(tab))
        ax.errorbar(100 * rel, y, xerr=100 * np.minimum(err, 10), fmt="o", ms=3)
        ax.set_yticks(y, tab.name, fontsize=6)
        ax.axvline(0, color="k", lw=0.5)
        ax.set_xlabel("refit vs start [%] with 95 % interval")
        figs["parameters.png"] = fig
    if series is not None:
        before, after = series
        fig = Figure(figsize=(10, 7))
        axs = fig.subplots(3, 1, sharex=True)
        for ax, c, lab in zip(axs, ("video_x", "video_y", "depth"), ("x [m]", "y [m]", "depth [m]")):
            ax.plot(before[c]["t"], before[c]["meas"], "k.", ms=1, label="measured")
            ax.plot(before[c]["t"], before[c]["pred"], "-", lw=0.8, label=f"start params ({win})")
            ax.plot(after[c]["t"], after[c]["pred"], "-", lw=0.8, label=f"refit ({win})")
            ax.set_ylabel(lab)
        axs[0].legend(fontsize=7)
        axs[-1].set_xlabel("t [s]")
        fig.suptitle("held-out run: measured vs predicted")
        figs["holdout.png"] = fig
    for run in report.get("runs", []) + ([ho["run"]] if ho else []):  # not changed during the fit
        require_stage(run, "fuse")
        require_stage(run, "track")
    data, config, options = record.get("data", []), record.get("config", []), record.get("options", {})
    with stage_outputs(out, "fit", data, config, options, replaces=FIGURES) as files:
        save_params(res.params, files.path("params.toml"))
        write_json(files.path("report.json"), report)
        for name, fig in figs.items():
            save_figure(fig, files.path(name), dpi=110)
    return out
