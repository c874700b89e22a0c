"""The run folder (docs/formats.md): column contracts, validated log reading, derived/ outputs.

The standard calls::

    df = read_log_csv("RUN/depth.csv", DEPTH_COLUMNS)      # validated: columns, NaN, time order
    write_csv(df, "RUN/derived/track.csv")                 # atomic
    write_trajectory_csv(t, x, "traj.csv")                 # truth.csv columns

Raw files of a run are only ever read; everything the toolkit writes goes to RUN/derived/.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from odin_id.fileio import atomic_path

__all__ = ["TRUTH_COLUMNS", "IMU_COLUMNS", "DEPTH_COLUMNS", "THRUSTER_COLUMNS", "read_log_csv",
           "write_csv", "write_trajectory_csv", "trajectory_frame"]

TRUTH_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad",
                 "u_mps", "v_mps", "w_mps", "p_radps", "q_radps", "r_radps")
IMU_COLUMNS = ("t_s", "roll_rad", "pitch_rad", "yaw_rad")
DEPTH_COLUMNS = ("t_s", "depth_m")
THRUSTER_COLUMNS = ("t_s", "h1_V", "h2_V", "h3_V", "h4_V", "v1_V", "v2_V", "v3_V", "v4_V")


def read_log_csv(path, columns, *, strictly_increasing=True, allow_nan=False):
    """Read a CSV log and check it against its column contract.

    Parameters
    ----------
    path : str or Path
    columns : sequence of str
        Required columns (extra columns are kept).
    strictly_increasing : bool, default True
        Require ``t_s`` strictly increasing (False: non-decreasing, duplicates allowed).
    allow_nan : bool, default False

    Raises
    ------
    ValueError
        Naming the file and what is wrong: missing file, missing column, non-numeric or NaN
        values, time going backwards.
    """
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise ValueError(f"log file {str(path)!r} not found") from None
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise ValueError(f"log file {str(path)!r} is not a readable CSV file: {exc}") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: missing column `{missing[0]}` (expected columns: {', '.join(columns)})")
    for c in columns:
        if not pd.api.types.is_numeric_dtype(df[c]):
            raise ValueError(f"{path}: column `{c}` must be numeric")
        if not allow_nan and df[c].isna().any():
            row = int(np.flatnonzero(df[c].isna().to_numpy())[0])
            raise ValueError(f"{path}: column `{c}` has a NaN or empty value at data row {row + 1}")
    if len(df) == 0:
        raise ValueError(f"{path}: the log has no data rows")
    if "t_s" in columns:
        dt = np.diff(df["t_s"].to_numpy(dtype=float))
        bad = dt <= 0 if strictly_increasing else dt < 0
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ValueError(f"{path}: time `t_s` goes backwards or repeats at data row {k + 2} "
                             f"({df['t_s'].iloc[k + 1]} after {df['t_s'].iloc[k]})")
    return df


def write_csv(df, path, float_format="%.9g"):
    """Write a DataFrame as CSV atomically (no index)."""
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False, float_format=float_format)


def trajectory_frame(t, x):
    """DataFrame with the truth.csv columns from times (n,) and states (n, 12)."""
    data = np.column_stack([np.asarray(t, float), np.asarray(x, float)])
    return pd.DataFrame(data, columns=list(TRUTH_COLUMNS))


def write_trajectory_csv(t, x, path):
    """Write a state trajectory with the truth.csv columns, atomically."""
    write_csv(trajectory_frame(t, x), path, float_format="%.12g")
