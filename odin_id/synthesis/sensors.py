"""Synthetic vehicle sensors: IMU and depth logs at 33 Hz with documented, seeded imperfections.

The standard call::

    spec = SensorSpec()                                  # the default magnitudes below
    imu = imu_log(t, x, spec, rng)                       # DataFrame t_s, roll_rad, pitch_rad, yaw_rad
    depth = depth_log(t, x, spec, rng)                   # DataFrame t_s, depth_m
    imu = log_glitches(imu, spec, rng)                   # occasional dropped / duplicated lines

`t`, `x` are the truth samples on the vehicle clock (truth.csv); the logs are sampled every
``spec.period_s`` (30 ms, ODIN's on-board loop) on the same clock.

Default magnitudes (docs/synth.md lists them with the video effects):

============================  ==========================================================
IMU roll/pitch white noise    0.1 deg (1 sigma)
IMU roll/pitch bias           drawn once per run, N(0, 0.2 deg)
IMU yaw white noise           0.2 deg
IMU yaw bias                  drawn once per run, N(0, 2 deg)
IMU yaw drift                 constant rate drawn U(-1, 1) deg/min + random walk 0.02 deg/sqrt(s)
IMU yaw rate limit            6 deg/s: the reported heading follows the true heading no faster
                              (ODIN's IMU cannot follow fast heading changes); roll/pitch follow
depth white noise             3 mm (1 sigma), then quantised to 2 mm steps; no bias
IMU misalignment              none (``odin synth --truth-model imu``: a fixed rotation <= 1 deg)
dropped log lines             each line with probability 0.3 %
duplicated log lines          each line with probability 0.2 % (written twice, identical)
============================  ==========================================================
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from odin_id.measurements import rate_limited
from odin_id.model import body_to_pool, wrap_angle
from odin_id.runs import DEPTH_COLUMNS, IMU_COLUMNS

__all__ = ["SensorSpec", "imu_log", "depth_log", "log_glitches", "sample_times", "rate_limited_angle"]

_DEG = np.pi / 180.0


@dataclass(frozen=True)
class SensorSpec:
    """Sensor imperfections (angles [deg], lengths [m], times [s], probabilities [1])."""

    period_s: float = 0.03
    imu_tilt_noise_deg: float = 0.1
    imu_tilt_bias_deg: float = 0.2
    imu_yaw_noise_deg: float = 0.2
    imu_yaw_bias_deg: float = 2.0
    imu_yaw_drift_deg_per_min: float = 1.0
    imu_yaw_random_walk_deg_per_rts: float = 0.02
    imu_yaw_rate_limit_deg_s: float = 6.0
    depth_noise_m: float = 0.003
    depth_quantum_m: float = 0.002
    drop_probability: float = 0.003
    duplicate_probability: float = 0.002

    def __post_init__(self):
        for k, v in asdict(self).items():
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"sensor spec `{k}` must be finite and >= 0, got {v}")
        if self.period_s <= 0:
            raise ValueError(f"sensor spec `period_s` must be > 0, got {self.period_s}")
        if self.drop_probability + self.duplicate_probability >= 0.5:
            raise ValueError("sensor spec: drop + duplicate probabilities must stay well below 0.5")

    def to_dict(self):
        return asdict(self)


def sample_times(t_start, t_end, period_s):
    """Log times ``t_start + k period`` within [t_start, t_end] [s] (integer-indexed, no drift)."""
    n = int(np.floor((t_end - t_start) / period_s + 1e-9))
    return t_start + np.arange(n + 1) * period_s


def rate_limited_angle(t, angle, max_rate):
    """Follow `angle` (rad, unwrapped or wrapped) no faster than `max_rate` [rad/s], starting on it."""
    return rate_limited(t, np.unwrap(np.asarray(angle, dtype=float)), max_rate)


def _imu_frame_attitude(x, rotation):
    """States `x` (n, 12) with the Z-Y-X Euler angles of the frame ``R_body_to_pool(x) @ rotation``."""
    x = np.array(x, dtype=float, copy=True)
    for k in range(x.shape[0]):
        R = body_to_pool(x[k]) @ rotation
        x[k, 3] = np.arctan2(R[2, 1], R[2, 2])
        x[k, 4] = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
        x[k, 5] = np.arctan2(R[1, 0], R[0, 0])
    return x


def _at(t_log, t, x, cols):
    return np.column_stack([np.interp(t_log, t, x[:, c]) for c in cols])


def imu_log(t, x, spec=SensorSpec(), rng=None, misalignment=None):
    """IMU log (roll, pitch, yaw) from truth samples.

    Parameters
    ----------
    t : array_like, shape (n,)
        Truth times [s] (vehicle clock).
    x : array_like, shape (n, 12)
        Truth states (model order: position, Euler angles, body velocities, body rates).
    spec : SensorSpec
    rng : numpy.random.Generator
    misalignment : ndarray, shape (3, 3), optional
        Fixed rotation body -> IMU frame: the IMU reports the attitude of the frame
        ``R_body_to_pool @ misalignment`` (default: aligned with the body).

    Returns
    -------
    DataFrame with IMU_COLUMNS; yaw wrapped to [-pi, pi).
    """
    rng = np.random.default_rng() if rng is None else rng
    t, x = np.asarray(t, float), np.asarray(x, float)
    if misalignment is not None:
        x = _imu_frame_attitude(x, np.asarray(misalignment, float))
    tl = sample_times(t[0], t[-1], spec.period_s)
    att = _at(tl, t, np.column_stack([x[:, 3], x[:, 4], np.unwrap(x[:, 5])]), (0, 1, 2))
    n = tl.size
    tilt_bias = rng.normal(0.0, spec.imu_tilt_bias_deg * _DEG, 2)
    roll = att[:, 0] + tilt_bias[0] + rng.normal(0.0, spec.imu_tilt_noise_deg * _DEG, n)
    pitch = att[:, 1] + tilt_bias[1] + rng.normal(0.0, spec.imu_tilt_noise_deg * _DEG, n)
    yaw_follow = rate_limited_angle(tl, att[:, 2], spec.imu_yaw_rate_limit_deg_s * _DEG)
    drift_rate = rng.uniform(-1.0, 1.0) * spec.imu_yaw_drift_deg_per_min * _DEG / 60.0
    walk = np.concatenate(
        [
            [0.0],
            np.cumsum(rng.normal(0.0, spec.imu_yaw_random_walk_deg_per_rts * _DEG * np.sqrt(np.diff(tl)))),
        ]
    )
    yaw = (
        yaw_follow
        + rng.normal(0.0, spec.imu_yaw_bias_deg * _DEG)
        + drift_rate * (tl - tl[0])
        + walk
        + rng.normal(0.0, spec.imu_yaw_noise_deg * _DEG, n)
    )
    return pd.DataFrame(dict(zip(IMU_COLUMNS, (tl, roll, pitch, wrap_angle(yaw)))))


def depth_log(t, x, spec=SensorSpec(), rng=None):
    """Depth log from truth samples: noise, then quantisation (see the module table)."""
    rng = np.random.default_rng() if rng is None else rng
    t, x = np.asarray(t, float), np.asarray(x, float)
    tl = sample_times(t[0], t[-1], spec.period_s)
    z = np.interp(tl, t, x[:, 2]) + rng.normal(0.0, spec.depth_noise_m, tl.size)
    if spec.depth_quantum_m > 0:
        z = np.round(z / spec.depth_quantum_m) * spec.depth_quantum_m
    return pd.DataFrame(dict(zip(DEPTH_COLUMNS, (tl, z))))


def log_glitches(df, spec=SensorSpec(), rng=None):
    """Drop or duplicate occasional lines of a log (never the first or last line).

    Returns
    -------
    DataFrame; ``attrs["dropped"]`` and ``attrs["duplicated"]`` give the times affected.
    """
    rng = np.random.default_rng() if rng is None else rng
    n = len(df)
    r = rng.uniform(size=n)
    drop = r < spec.drop_probability
    dup = (r >= spec.drop_probability) & (r < spec.drop_probability + spec.duplicate_probability)
    drop[[0, -1]] = dup[[0, -1]] = False
    reps = np.where(drop, 0, np.where(dup, 2, 1))
    out = df.iloc[np.repeat(np.arange(n), reps)].reset_index(drop=True)
    out.attrs["dropped"] = df["t_s"].to_numpy()[drop].tolist()
    out.attrs["duplicated"] = df["t_s"].to_numpy()[dup].tolist()
    return out
