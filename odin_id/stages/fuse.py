"""The fusion stage: a run folder's logs and derived/track.csv -> derived/state.csv and fusion.json.

The standard call (what `odin fuse RUN` does)::

    res = fuse_run("RUN")         # FusionResult of odin_id.fusion.fuse; files written as one set
    res.summary["warnings"]       # e.g. fusion-samples-rejected (also in fusion.json)
    res.summary["truth_rmse"]     # synthetic runs: the smoother and the filter against truth.csv

The track is read only through its manifest (:func:`odin_id.stage_outputs.require_stage`): a track.csv
left by an interrupted or older `odin track`, or changed since, is refused. state.csv and fusion.json are
one output set (derived/fuse.manifest.json, docs/outputs.md) recording the logs and the track they were
made from.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from pathlib import Path

import numpy as np

from odin_id.fileio import write_json
from odin_id.fusion import fuse, noise_from_config
from odin_id.measurements import TRACK_REQUIRED_COLUMNS
from odin_id.model import wrap_angle
from odin_id.runs import (
    derived_dir,
    read_depth,
    read_experiment,
    read_imu,
    read_log_csv,
    read_truth,
    write_csv,
)
from odin_id.stage_outputs import require_stage, stage_outputs
from odin_id.stage_warnings import stage_warning

__all__ = ["fuse_run", "truth_errors", "fusion_warnings"]

_DEG = np.pi / 180.0

REJECTED_WARN_FRACTION = 0.05
"""A sensor whose samples the gate rejected above this fraction gets a ``fusion-samples-rejected`` warning."""


def fuse_run(run_dir, noise=None, write=True, estimate_noise=None):
    """Fuse a run folder: read its logs and derived/track.csv, write derived/state.csv and fusion.json.

    Parameters
    ----------
    run_dir : str or Path
        Run folder (docs/formats.md) with derived/track.csv from `odin track`.
    noise : FusionNoise, optional
        Default: the ``[fusion]`` table of experiment.toml over the documented sensor specs.
    write : bool, default True
    estimate_noise : bool, optional
        Estimate the noise from the data (see :func:`odin_id.fusion.fuse`); default ``noise.estimate_noise``
        (experiment.toml ``[fusion] estimate_noise``, false unless set).

    Returns
    -------
    odin_id.fusion.FusionResult (its summary gains "truth_rmse" when the run has a truth.csv)

    Raises
    ------
    ValueError
        A missing or invalid experiment.toml, log or track (named); nothing is written then.
    """
    exp = read_experiment(run_dir)
    if noise is None:
        noise = noise_from_config(exp.extra.get("fusion"), where=f"{exp.experiment_path} [fusion]")
    imu, depth = read_imu(exp), read_depth(exp)
    require_stage(exp.run_dir, "track")
    der = Path(exp.run_dir) / "derived"
    track_path, tj = der / "track.csv", der / "track.json"
    data = [track_path] + ([tj] if tj.is_file() else []) + [exp.log_paths[k] for k in ("imu", "depth")]
    if exp.truth_path is not None:
        data.append(exp.truth_path)
    options = {"noise": dataclasses.asdict(noise), "estimate_noise": estimate_noise}
    with (
        stage_outputs(derived_dir(exp), "fuse", data, [exp.experiment_path], options)
        if write
        else contextlib.nullcontext()
    ) as out:
        track = read_log_csv(track_path, TRACK_REQUIRED_COLUMNS, allow_nan=True)
        res = fuse(track, depth, imu, noise, estimate_noise=estimate_noise)
        if tj.is_file():
            try:
                info = json.loads(tj.read_text())
                res.summary["track_clock"] = {k: v for k, v in info.items() if "clock" in k or "start" in k}
            except json.JSONDecodeError:
                pass
        res.summary["run"] = str(exp.run_dir)
        if exp.truth_path is not None:
            truth = read_truth(exp)
            res.summary["truth_rmse"] = {
                "smoother": truth_errors(res.state, truth),
                "filter": truth_errors(res.filtered, truth),
            }
        summary = {
            "format": res.summary.get("format"),
            "warnings": list(exp.warnings) + fusion_warnings(res.summary),
        }
        summary.update({k: v for k, v in res.summary.items() if k not in summary})
        res.summary.clear()
        res.summary.update(summary)
        if write:
            write_csv(res.state, out.path("state.csv"))
            write_json(out.path("fusion.json"), res.summary)
    return res


def fusion_warnings(summary):
    """The fusion's warnings (list of :func:`odin_id.stage_warnings.stage_warning`) from its summary:
    ``fusion-samples-rejected`` for each sensor channel whose samples the gate rejected above
    :data:`REJECTED_WARN_FRACTION`."""
    out = []
    for name, c in summary.get("sources", {}).items():
        n = c.get("used", 0) + c.get("rejected_by_gate", 0)
        if n and c.get("rejected_by_gate", 0) > REJECTED_WARN_FRACTION * n:
            out.append(
                stage_warning(
                    "fusion-samples-rejected",
                    f"the gate rejected {c['rejected_by_gate']} of {n} {name} samples "
                    f"({100 * c['rejected_by_gate'] / n:.0f} %): that sensor disagrees with the others "
                    "(check its log, the clock offset in track.json and the [fusion] noise levels)",
                )
            )
    return out


def truth_errors(state, truth):
    """RMS errors of a fused state against truth.csv (synthetic runs): position, velocity, attitude.

    Returns
    -------
    dict: horizontal_position_m, depth_m, body_velocity_mps (3), roll_deg, pitch_deg, yaw_deg,
    body_rate_degps (3).
    """
    t = state["t_s"].to_numpy(float)
    tr = {c: np.interp(t, truth["t_s"].to_numpy(float), truth[c].to_numpy(float)) for c in truth.columns}
    yaw_t = np.interp(t, truth["t_s"].to_numpy(float), np.unwrap(truth["yaw_rad"].to_numpy(float)))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))
    return {
        "horizontal_position_m": rms(np.hypot(state["x_m"] - tr["x_m"], state["y_m"] - tr["y_m"])),
        "depth_m": rms(state["z_m"] - tr["z_m"]),
        "body_velocity_mps": [rms(state[c] - tr[c]) for c in ("u_mps", "v_mps", "w_mps")],
        "roll_deg": rms(state["roll_rad"] - tr["roll_rad"]) / _DEG,
        "pitch_deg": rms(state["pitch_rad"] - tr["pitch_rad"]) / _DEG,
        "yaw_deg": rms(wrap_angle(state["yaw_rad"].to_numpy(float) - yaw_t)) / _DEG,
        "body_rate_degps": [rms(state[c] - tr[c]) / _DEG for c in ("p_radps", "q_radps", "r_radps")],
    }
