"""The data of one run as the fit sees it: fused state, thruster commands, measurement channels.

The standard call::

    run = FitRun.from_frames(state, thrusters, track, depth, imu, fusion_summary, name="run1")
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from odin_id.fusion import ACCELERATION_COLUMNS, FusionNoise
from odin_id.measurements import imu_yaw_channel, measurement_channels, video_heading_channel
from odin_id.params import THRUSTER_NAMES
from odin_id.runs import TRUTH_COLUMNS

__all__ = ["FitRun", "MODEL_STATE_COLUMNS"]

MODEL_STATE_COLUMNS = TRUTH_COLUMNS[1:]
"""The twelve model states (eta, nu, Omega) in derived/state.csv, in the model's order: truth.csv's names
(fusion's POSE_COLUMNS + VELOCITY_COLUMNS)."""


@dataclass(frozen=True)
class FitRun:
    """One run's data for the fit (all times on the vehicle clock).

    Attributes
    ----------
    name : str
    state : DataFrame
        Fusion output (derived/state.csv columns).
    t_cmd : ndarray (n,)
        Thruster command times [s] (strictly increasing).
    volts : ndarray (n, 8)
        Commanded voltages [V], held until the next command.
    channels : list
        Measurement channels (``odin_id.measurements.measurement_channels`` + IMU yaw).
    """

    name: str
    state: pd.DataFrame
    t_cmd: np.ndarray
    volts: np.ndarray
    channels: list = field(repr=False)

    @classmethod
    def from_frames(cls, state, thrusters, track, depth, imu, fusion_summary=None, noise=None, name="run"):
        """Build from DataFrames: fusion state, thrusters log, track, depth and IMU logs.

        `fusion_summary` (derived/fusion.json) supplies the IMU yaw bias; without it the IMU yaw
        is not used.
        """
        noise = noise or FusionNoise()
        missing = [c for c in ("t_s",) + MODEL_STATE_COLUMNS + ACCELERATION_COLUMNS if c not in state.columns]
        if missing:
            raise ValueError(
                f"run {name}: state (derived/state.csv) lacks column `{missing[0]}`: run `odin fuse` first"
            )
        cols = ["t_s"] + [f"{n}_V" for n in THRUSTER_NAMES]
        miss = [c for c in cols if c not in thrusters.columns]
        if miss:
            raise ValueError(f"run {name}: thrusters log lacks column `{miss[0]}`")
        thr = thrusters.drop_duplicates(subset=["t_s"], keep="first")
        t_cmd = thr["t_s"].to_numpy(float)
        V = thr[cols[1:]].to_numpy(float)
        if not (np.all(np.isfinite(t_cmd)) and np.all(np.isfinite(V))):
            raise ValueError(f"run {name}: thrusters log has NaN values")
        if np.any(np.diff(t_cmd) <= 0):
            raise ValueError(f"run {name}: thrusters log time `t_s` goes backwards")
        t0, t1 = float(state["t_s"].iloc[0]), float(state["t_s"].iloc[-1])
        chans, meta = measurement_channels(track, depth, imu, noise, t_range=(t0, t1))
        # the heading as the fusion used it: its offset against the IMU removed, its measured
        # scatter as noise, outliers (marker read as the wrong end) dropped
        vh = (fusion_summary or {}).get("video_heading")
        if vh and vh.get("usable") is False:  # the fusion's gate found them at odds with the IMU
            axis, t, z, sigma, wrap, cname = chans[5]
            none = np.zeros(0, bool)
            chans[5] = (axis, t[none], np.asarray(z)[none], np.asarray(sigma)[none], wrap, cname)
        elif vh:
            chans[5] = video_heading_channel(chans[5], vh["offset_rad"], vh["scatter_deg"])[0]
        else:
            chans[5] = video_heading_channel(chans[5])[0]
        if fusion_summary and "imu_yaw_bias_knots" in fusion_summary:
            k = fusion_summary["imu_yaw_bias_knots"]
            if k.get("estimated"):
                chans.append(imu_yaw_channel(meta, noise, k["t_s"], k["rad"], True))
        return cls(name, state, t_cmd, V, chans)
