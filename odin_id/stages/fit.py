"""The fit stage: fused run folders -> the refit parameters, report.json and plots in derived/fit/.

The standard call (what `odin fit RUN --holdout RUN2` does)::

    res, report = fit_runs(["RUN"], params, holdout="RUN2")   # FitResult and the report.json dict
    write_fit_outputs(res, report, "RUN/derived/fit")          # params.toml, report.json, PNGs
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from odin_id.fileio import atomic_write_text, ensure_writable_dir, save_figure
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
from odin_id.runs import read_depth, read_experiment, read_imu, read_log_csv, read_thrusters, read_truth

__all__ = ["load_fit_run", "fit_runs", "write_fit_outputs", "json_table"]


def load_fit_run(run_dir):
    """FitRun of a fused run folder (derived/state.csv, fusion.json, track, logs).

    Raises
    ------
    ValueError
        Naming the missing file (run `odin fuse` first) or the invalid log.
    """
    exp = read_experiment(run_dir)
    der = Path(exp.run_dir) / "derived"
    for f in ("state.csv", "fusion.json", "track.csv"):
        if not (der / f).is_file():
            raise ValueError(f"{der / f} not found: run `odin fuse {exp.run_dir}` first")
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


def fit_runs(
    run_dirs,
    params=None,
    holdout=None,
    free=None,
    fix=(),
    window_s=DEFAULT_WINDOW_S,
    progress=False,
    holdout_horizon_s=HOLDOUT_HORIZON_S,
):
    """Fit from run folders; evaluate the prediction error on a held-out run.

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
    )
    report = {
        "format": "odin-fit-report/1",
        "runs": [str(d) for d in run_dirs],
        "start_params": {"name": params.name, "sha256": params.sha256},
        "refit_params_sha256": res.params.sha256,
        "iterations": res.iterations,
        "windows": res.windows,
        "channel_noise": res.channel_sigma,
        "parameters": json_table(res.table),
        "correlations_above_0.9": res.correlations,
        "unidentifiable": list(res.table.name[res.table.identifiability == "unidentifiable"]),
        "weak": list(res.table.name[res.table.identifiability == "weak"]),
    }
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
    return res, report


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
    """Write params.toml, report.json and the PNG plots into `out_dir` (atomically, each file)."""
    out = ensure_writable_dir(Path(out_dir))
    series = report.pop("_holdout_series", None)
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
    save_params(res.params, out / "params.toml")
    atomic_write_text(out / "report.json", json.dumps(report, indent=2, default=float))
    for name, fig in figs.items():
        save_figure(fig, out / name, dpi=110)
    return out
