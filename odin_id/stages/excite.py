"""`odin excite`: design the identification excitation for a vehicle, a pool box and a duration.

The standard calls::

    box = PoolBox(lower=(1, 1, 0.4), upper=(24, 15, 4.6))
    des, info = design_excitation_file("excitation.csv", 90.0, box, params_path=None, seed=0)
    volts, t_s, start = read_excitation("excitation.csv")      # the schedule (and the designed start pose)

Writes the 33 Hz schedule (``excitation.csv``: ``t_s, h1_V .. v4_V``, the thrusters.csv columns) and,
beside it, ``excitation.json`` (same name, .json): the predicted standard error of every parameter, the
goal check, the predicted path's extent, the design's options and warnings (formats.md, "excitation.csv
and excitation.json"). The algorithm is :func:`odin_id.identification.design.design_excitation`.
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path

import numpy as np

import odin_id
from odin_id.controls import thruster_voltage_control
from odin_id.fileio import write_json
from odin_id.identification.design import PERIOD_S, DesignGoal, design_excitation
from odin_id.params import load_params
from odin_id.runs import THRUSTER_COLUMNS, read_log_csv, write_csv
from odin_id.simulation import simulate
from odin_id.stage_warnings import stage_warning
from odin_id.synthesis.truth import perturb_params

__all__ = ["design_excitation_file", "read_excitation", "excitation_json_path", "EXCITATION_FORMAT"]

EXCITATION_FORMAT = "odin-excitation/1"


def excitation_json_path(csv_path):
    """The report beside a schedule: excitation.csv -> excitation.json."""
    return Path(csv_path).with_suffix(".json")


def design_excitation_file(
    out_csv,
    seconds,
    box,
    params_path=None,
    margin_m=1.0,
    start=None,
    seed=0,
    candidates=4,
    min_point_s=0.5,
    goal=None,
    progress=True,
):
    """Design the excitation and write the schedule CSV and its JSON report (atomically).

    Parameters
    ----------
    out_csv : str or Path
        The schedule to write; the report goes beside it (.json).
    seconds : float
    box : odin_id.planning.constraints.PoolBox
    params_path : str, optional
        The vehicle's params.toml (default the packaged Table 2).
    margin_m, start, seed, candidates, min_point_s, goal, progress
        As for :func:`odin_id.identification.design.design_excitation`.

    Returns
    -------
    (ExcitationDesign, dict)
        The design and the report written to the JSON file.
    """
    out_csv = Path(out_csv)
    if out_csv.suffix.lower() != ".csv":
        raise ValueError(f"--out {str(out_csv)!r}: the schedule must be a .csv file")
    goal = goal or DesignGoal()
    params = load_params(params_path)
    des = design_excitation(
        params,
        seconds,
        box,
        margin_m=margin_m,
        start=start,
        seed=seed,
        n_candidates=candidates,
        min_point_s=min_point_s,
        goal=goal,
        progress=progress,
    )
    warnings = []
    if des.weak or des.constraint_note:
        warnings.append(stage_warning("excitation-weak", _weak_message(des, seconds)))
    x = des.x
    lo, hi = np.asarray(box.lower), np.asarray(box.upper)
    rows = []
    for r in des.table.itertuples(index=False):
        rows.append(
            {
                "name": r.name,
                "unit": r.unit,
                "group": r.group,
                "value": float(r.value),
                "se": None if not np.isfinite(r.se) else float(r.se),
                "rel_se": None if not np.isfinite(r.rel_se) else float(r.rel_se),
                "goal": r.goal,
                "meets_goal": r.meets_goal,
                "fitted": bool(r.fitted),
                "excitation_s": None if not np.isfinite(r.excitation_s) else float(r.excitation_s),
            }
        )
    info = {
        "format": EXCITATION_FORMAT,
        "schedule": out_csv.name,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "version": odin_id.__version__,
        "seconds": float(des.t_cmd.size * PERIOD_S),
        "period_s": PERIOD_S,
        "rows": int(des.t_cmd.size),
        "params": str(params_path) if params_path else "packaged Table 2",
        "params_sha256": params.sha256,
        "pool_box": {"lower": list(box.lower), "upper": list(box.upper)},
        "margin_m": float(margin_m),
        "start_pose": [float(v) for v in (*x[0, :3], x[0, 5])],
        "seed": int(seed),
        "candidates_per_window": int(candidates),
        "design_s": float(des.wall_s),
        "log_det_information": des.log_det,
        "start_log_det_information": des.start_log_det,
        "kept_start": bool(des.kept_start),
        "predicted_path": {
            "min": [float(v) for v in x[:, :3].min(axis=0)],
            "max": [float(v) for v in x[:, :3].max(axis=0)],
            "closest_to_box_m": float(min(np.min(x[:, :3] - lo), np.min(hi - x[:, :3]))),
        },
        "drift_check": drift_check(des, params, box, seed),
        "goal": {"linear": goal.linear, "cubic": goal.cubic, "met": not des.weak},
        "weak": list(des.weak),
        "parameters": rows,
        "warnings": warnings,
    }
    write_csv(_schedule_frame(des.t_cmd, des.volts), out_csv, float_format="%.3f")
    write_json(excitation_json_path(out_csv), info)
    return des, info


def drift_check(des, params, box, seed=0, n=3):
    """The schedule played open loop on `n` vehicles near `params` (odin_id.synthesis.perturb_params:
    drag +-15 %, CB, maps +-10 %), as the real vehicle will play it: how far each path ends up from the
    nominal prediction, and how close it comes to the box (no margin). Tells whether `margin_m` covers
    the real vehicle's drift.
    """
    rng = np.random.default_rng([int(seed), 23])
    lo, hi = np.asarray(box.lower), np.asarray(box.upper)
    t_eval = des.t[::10]
    out = []
    for _ in range(n):
        tp = perturb_params(params, rng)
        sig = thruster_voltage_control(des.t_cmd, des.volts, tp, t_end=des.t[-1])
        x = simulate(sig, tp, x0=des.x[0], t_eval=t_eval).x
        dev = np.linalg.norm(x[:, :3] - des.x[::10, :3], axis=1)
        out.append(
            {
                "max_deviation_m": float(dev.max()),
                "closest_to_box_m": float(min(np.min(x[:, :3] - lo), np.min(hi - x[:, :3]))),
            }
        )
    return {
        "vehicles": n,
        "perturbation": "Table 2 style: drag +-15 %, CB +-0.6/0.6/1.5 mm, maps +-10 %",
        "max_deviation_m": max(o["max_deviation_m"] for o in out),
        "closest_to_box_m": min(o["closest_to_box_m"] for o in out),
        "runs": out,
    }


def _weak_message(des, seconds, shown=8):
    """The excitation-weak message: how many parameters miss their goal, the worst ones first."""
    tab = des.table.set_index("name")
    worst = sorted(des.weak, key=lambda n: -np.nan_to_num(tab.rel_se[n] / tab.goal[n], nan=np.inf))
    parts = [
        f"{n} {100 * tab.rel_se[n]:.1f} %" if np.isfinite(tab.rel_se[n]) else f"{n} not excited"
        for n in worst[:shown]
    ]
    msg = ""
    if parts:
        more = f" (+{len(worst) - shown} more, in the JSON's `weak`)" if len(worst) > shown else ""
        msg = f"{len(worst)} parameters predicted above their goal (1 sd): " + ", ".join(parts) + more
    if des.constraint_note:
        msg = (msg + "; " if msg else "") + des.constraint_note
    return msg + (
        f"; a longer run (--seconds, now {seconds:g}), a larger --pool-box or more --candidates may reach it"
    )


def _schedule_frame(t_cmd, volts):
    import pandas as pd

    df = pd.DataFrame(np.asarray(volts, float), columns=list(THRUSTER_COLUMNS[1:]))
    df.insert(0, "t_s", np.round(np.asarray(t_cmd, float), 6))
    return df


def read_excitation(path):
    """A schedule written by `odin excite` (or any CSV of the thrusters.csv columns).

    Returns
    -------
    volts : ndarray (n, 8)
    t_s : ndarray (n,)
        Row times [s], from 0 on a uniform 30 ms grid.
    start_pose : ndarray (4,) or None
        The designed start (x, y, z, yaw) from the JSON beside the CSV, when there is one.

    Raises
    ------
    ValueError
        A missing file or column, NaN values, times not on the 30 ms grid from 0.
    """
    df = read_log_csv(path, THRUSTER_COLUMNS)
    t = df["t_s"].to_numpy(float)
    if t.size < 2 or abs(t[0]) > 1e-6 or np.max(np.abs(np.diff(t) - PERIOD_S)) > 1e-6:
        raise ValueError(
            f"{str(path)!r}: `t_s` must start at 0 and step by {PERIOD_S} s (one row per 33 Hz command)"
        )
    volts = df[list(THRUSTER_COLUMNS[1:])].to_numpy(float)
    pose = None
    js = excitation_json_path(path)
    if js.is_file():
        try:
            doc = json.loads(js.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{str(js)!r}: not readable JSON ({e})") from None
        if doc.get("format") == EXCITATION_FORMAT and doc.get("start_pose") is not None:
            pose = np.asarray(doc["start_pose"], float)
    return volts, t, pose
