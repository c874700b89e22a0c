"""The run folder (docs/formats.md): experiment.toml, column contracts, validated log reading, derived/ outputs.

The standard calls::

    run = read_experiment("RUN")               # validated experiment.toml -> Experiment
    imu = read_imu(run)                        # DataFrame t_s, roll_rad, pitch_rad, yaw_rad
    depth = read_depth(run)                    # t_s, depth_m
    cmd = read_thrusters(run)                  # t_s, h1_V .. v4_V (commanded)
    truth = read_truth(run)                    # synthetic runs only (truth.csv, 100 Hz)
    out = derived_dir(run)                     # RUN/derived/ (created), where every output goes
    df = read_log_csv("RUN/depth.csv", DEPTH_COLUMNS)      # validated: columns, NaN, time order
    write_csv(df, "RUN/derived/track.csv")                 # atomic
    write_trajectory_csv(t, x, "traj.csv")                 # truth.csv columns

Raw files of a run are only ever read; everything the toolkit writes goes to RUN/derived/.

Clock convention: every CSV's ``t_s`` is on the VEHICLE clock (truth.csv included); video frame k was
taken at vehicle time ``video_start_s + t_k``, t_k its presentation time after frame 0's (docs/formats.md). ``[video] start_s`` may be absent (the offset is
then unknown and the tracker estimates it).

Duplicated log lines: vehicle logs occasionally repeat a line. The log readers (:func:`read_imu`,
:func:`read_depth`, :func:`read_thrusters`) DROP rows that repeat the previous row exactly (every
column equal) and report how many in ``df.attrs["dropped_duplicates"]`` (DataFrames only); two rows
with the same ``t_s`` but different values are refused (time must be strictly increasing). Missing
lines (gaps) are left as they are. :func:`read_log_csv` itself stays strict.

pandas is imported by the functions that use it, not with this module: importing it is slow, and
``odin track`` reads experiment.toml and starts decoding the video before it reads a log. For the same
command the logs can be read, and numeric tables written, without pandas (``as_frame=False``, a dict of
columns to :func:`write_csv`): ``odin_id._fastcsv``, checked against pandas by the tests; both paths go
through the same column contract (benchmarks/RESULTS.md has the measured gain).
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from odin_id import _fastcsv
from odin_id.fileio import atomic_path, atomic_write_text, ensure_writable_dir, read_toml
from odin_id.lensfile import DISTORTION_MODELS, distortion_model, read_lens
from odin_id.stage_warnings import stage_warning, unknown_key_warnings

__all__ = [
    "TRUTH_COLUMNS",
    "IMU_COLUMNS",
    "DEPTH_COLUMNS",
    "THRUSTER_COLUMNS",
    "TRACK_COLUMNS",
    "read_log_csv",
    "write_csv",
    "EXACT_COLUMNS",
    "write_trajectory_csv",
    "trajectory_frame",
    "Experiment",
    "CameraSetup",
    "PoolGeometry",
    "read_experiment",
    "write_experiment",
    "read_imu",
    "read_depth",
    "read_thrusters",
    "read_truth",
    "read_truth_info",
    "derived_dir",
    "check_range",
    "EXPERIMENT_KEYS",
    "DEFAULT_MARKINGS",
    "MARKING_KEYS",
    "Marking",
    "parse_markings",
    "RUN_KINDS",
    "voltage_range_warnings",
    "MIN_DEPTH_M",
    "MAX_TILT_RAD",
    "EXPERIMENT_FILE",
    "DEFAULT_LOGS",
]

EXPERIMENT_FILE = "experiment.toml"
DEFAULT_LOGS = {"imu": "imu.csv", "depth": "depth.csv", "thrusters": "thrusters.csv"}

TRUTH_COLUMNS = (
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "u_mps",
    "v_mps",
    "w_mps",
    "p_radps",
    "q_radps",
    "r_radps",
)
IMU_COLUMNS = ("t_s", "roll_rad", "pitch_rad", "yaw_rad")
DEPTH_COLUMNS = ("t_s", "depth_m")
THRUSTER_COLUMNS = ("t_s", "h1_V", "h2_V", "h3_V", "h4_V", "v1_V", "v2_V", "v3_V", "v4_V")
TRACK_COLUMNS = (
    "t_s",
    "frame",
    "u_px",
    "v_px",
    "x_m",
    "y_m",
    "heading_rad",
    "confidence",
    "lost",
    "heading_confidence",
    "radius_px",
    "depth_m",
)
"""The columns of RUN/derived/track.csv, in the order `odin track` writes them (docs/formats.md)."""


def read_log_csv(path, columns, *, strictly_increasing=True, allow_nan=False, as_frame=True):
    """Read a CSV log and check it against its column contract.

    Parameters
    ----------
    path : str or Path
    columns : sequence of str
        Required columns (extra columns are kept).
    strictly_increasing : bool, default True
        Require ``t_s`` strictly increasing (False: non-decreasing, duplicates allowed).
    allow_nan : bool, default False
        Accept NaN (empty fields) in the required columns but ``t_s`` (infinities are always refused).
    as_frame : bool, default True
        Return a pandas DataFrame; False: a dict of NumPy arrays, one per column in the file's order
        (the required columns as float64), read without pandas (``odin_id._fastcsv``) when every field
        is a number (``odin track`` reads its logs so, sparing pandas' import); any other file is read
        by pandas (empty fields, text). Both are checked by the same column contract.

    Raises
    ------
    ValueError
        Naming the file and what is wrong: missing file, missing column, non-numeric or NaN
        values, time going backwards.
    """
    cols = None if as_frame else _fastcsv.read_numeric(path)
    df = None
    if cols is None:
        df = _read_csv_frame(path)
        cols = {c: df[c].to_numpy() for c in df.columns}
    _check_log(path, cols, columns, strictly_increasing, allow_nan)
    if as_frame:
        return df
    return {c: np.asarray(a, float) if c in columns else a for c, a in cols.items()}


def _read_csv_frame(path):
    import pandas as pd

    try:
        return pd.read_csv(path)
    except FileNotFoundError:
        raise ValueError(f"log file {str(path)!r} not found") from None
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise ValueError(f"log file {str(path)!r} is not a readable CSV file: {exc}") from None


def _check_log(path, cols, columns, strictly_increasing, allow_nan):
    """The column contract of :func:`read_log_csv` on the file's columns `cols` (name -> array)."""
    missing = [c for c in columns if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing column `{missing[0]}` (expected columns: {', '.join(columns)})")
    if len(next(iter(cols.values()))) == 0:
        raise ValueError(f"{path}: the log has no data rows")
    for c in columns:
        a = cols[c]
        if a.dtype.kind not in "fiu":
            got = "true/false values" if a.dtype.kind == "b" else "text"
            raise ValueError(f"{path}: column `{c}` must be numeric, got {got}")
        nan = np.isnan(a) if a.dtype.kind == "f" else np.zeros(a.shape, bool)
        if (not allow_nan or c == "t_s") and nan.any():  # a row without a time is never data
            raise ValueError(
                f"{path}: column `{c}` has a NaN or empty value at data row {int(np.argmax(nan)) + 1}"
            )
        inf = np.isinf(a) if a.dtype.kind == "f" else np.zeros(a.shape, bool)
        if inf.any():
            k = int(np.argmax(inf))
            raise ValueError(
                f"{path}: column `{c}` has an infinite value ({a[k]}) at data row {k + 1}; expected a finite number"
            )
    if "t_s" in columns:
        t = np.asarray(cols["t_s"], float)
        dt = np.diff(t)
        bad = dt <= 0 if strictly_increasing else dt < 0
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ValueError(
                f"{path}: time `t_s` goes backwards or repeats at data row {k + 2} ({t[k + 1]} after {t[k]})"
            )


EXACT_COLUMNS = ("t_s",)
"""Columns written with every digit whatever the float format: times, which may be Unix-epoch clocks
(t_s ~ 1.7e9 s, where ``%.9g`` keeps only 10 s)."""


def write_csv(table, path, float_format=None):
    """Write a table as CSV atomically (no index).

    `table` is a pandas DataFrame (written by its ``to_csv``) or a dict of NumPy columns (numbers and
    booleans), written without pandas byte for byte as ``to_csv`` writes the same columns: floats by
    `float_format` (default None: the shortest text that reads back to the same number), NaN as an empty
    field, integers and booleans as they print (``odin track`` writes track.csv so). The columns of
    :data:`EXACT_COLUMNS` (the time ``t_s``) are always written in full, whatever `float_format`.
    """
    with atomic_path(path) as tmp:
        if isinstance(table, dict):
            Path(tmp).write_text(_fastcsv.csv_text(table, float_format, EXACT_COLUMNS), encoding="utf-8")
        else:
            if float_format is not None:
                exact = [c for c in EXACT_COLUMNS if c in table.columns and table[c].dtype.kind == "f"]
                if exact:
                    table = table.assign(
                        **{c: ["" if x != x else repr(x) for x in table[c].tolist()] for c in exact}
                    )
            table.to_csv(tmp, index=False, float_format=float_format)


def trajectory_frame(t, x):
    """DataFrame with the truth.csv columns from times (n,) and states (n, 12)."""
    import pandas as pd

    data = np.column_stack([np.asarray(t, float), np.asarray(x, float)])
    return pd.DataFrame(data, columns=list(TRUTH_COLUMNS))


def write_trajectory_csv(t, x, path):
    """Write a state trajectory with the truth.csv columns, atomically."""
    write_csv(trajectory_frame(t, x), path, float_format="%.12g")


# -- experiment.toml ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraSetup:
    """The [camera] section of experiment.toml.

    Attributes
    ----------
    position_m : ndarray, shape (3,), or None
        Camera centre: pool x, y [m] and height above the water [m]; None when not given (then the
        intrinsics are, and the tracker estimates the pose from the points).
    points_pixel : ndarray, shape (n, 2)
        Pixels of the surface markings [px] (raw, distorted pixels when `distortion` is given).
    points_pool : ndarray, shape (n, 2)
        Their pool (x, y) on the water surface [m].
    matrix : ndarray, shape (3, 3), or None
        Intrinsic matrix [px].
    distortion : ndarray, shape (5,) or (4,), or None
        OpenCV standard k1, k2, p1, p2, k3, or fisheye k1..k4 (:data:`odin_id.lensfile.DISTORTION_MODELS`).
    lens_path : Path or None
        The lens file the intrinsics were read from (``camera.lens``), when they were.
    image_size : tuple of int or None
        (width, height) [px] the intrinsics were measured at (the lens file's); the video must match.
    """

    position_m: np.ndarray
    points_pixel: np.ndarray
    points_pool: np.ndarray
    matrix: np.ndarray = None
    distortion: np.ndarray = None
    lens_path: Path = None
    image_size: tuple = None

    @property
    def distortion_model(self):
        """ "standard", "fisheye" or None (no distortion given)."""
        return distortion_model(self.distortion)


@dataclass(frozen=True)
class PoolGeometry:
    """The [pool] section: a rectangular pool [m] and the water's refractive index."""

    length_m: float
    width_m: float
    depth_m: float
    refractive_index: float = 1.333


@dataclass(frozen=True)
class Experiment:
    """A run folder's experiment.toml, validated, with absolute paths.

    Attributes
    ----------
    run_dir : Path
    name : str
    params_path, plan_path : Path or None
        Vehicle parameter file and plan (None: packaged Table 2 / no plan).
    plan_start_s : float or None
        ``[run] plan_start_s``: vehicle-clock time at which the plan's t = 0 was started [s] (None:
        not recorded; find it from the first thruster command).
    markings : tuple of Marking or None
        ``[[vehicle.markings]]``: what is painted on the hull; None when not documented (the tracker then
        assumes ODIN's stripe, :data:`DEFAULT_MARKINGS`).
    kind : str or None
        ``[run] kind``: "excitation" (an identification run) or "plan" (a run of a plan) for `odin day`;
        None when not given (`odin day` then takes a run with a plan for a plan run).
    video_path : Path or None
        None when the run has no [video] section (log-only runs).
    video_fps : float or None
    video_start_s : float or None
        Vehicle-clock time of frame 0 [s]; None when unknown (to be estimated).
    camera : CameraSetup or None
    pool : PoolGeometry
    log_paths : dict
        "imu", "depth", "thrusters" -> Path.
    truth_path : Path or None
        truth.csv of a synthetic run, when present.
    extra : dict
        Unknown top-level sections, kept as read (documented extensions such as [synth] and [fusion]).
    warnings : list of dict
        ``unknown-key`` warnings (:func:`odin_id.stage_warnings.stage_warning`) for keys of the known
        sections that the toolkit does not know, each naming the closest known key; for the stage's JSON.
    """

    run_dir: Path
    name: str
    params_path: Path = None
    plan_path: Path = None
    plan_start_s: float = None
    video_path: Path = None
    video_fps: float = None
    video_start_s: float = None
    camera: CameraSetup = None
    pool: PoolGeometry = None
    log_paths: dict = field(default_factory=dict)
    truth_path: Path = None
    extra: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list, compare=False)
    kind: str = None
    markings: tuple = None

    @property
    def experiment_path(self):
        return self.run_dir / EXPERIMENT_FILE


RUN_KINDS = ("excitation", "plan")
"""The values of ``[run] kind`` (what a run of a pool day is for)."""

EXPERIMENT_KEYS = {
    "run": ("name", "params", "plan", "plan_start_s", "kind"),
    "video": ("file", "fps", "start_s"),
    "camera": ("lens", "position_m", "points", "matrix", "distortion", "distortion_model"),
    "pool": ("length_m", "width_m", "depth_m", "refractive_index"),
    "logs": tuple(DEFAULT_LOGS),
    "vehicle": ("markings",),
}
"""The keys of experiment.toml's sections (docs/formats.md). Any other top-level TABLE is an extension
kept in :attr:`Experiment.extra` (e.g. [synth], [fusion]); any other key is warned about."""
_POINT_KEYS = ("pixel", "pool")


@dataclass(frozen=True)
class Marking:
    """One marking painted on the hull, in body coordinates (``[[vehicle.markings]]``, docs/formats.md).

    Attributes
    ----------
    kind : str
        "stripe": along the meridian at `azimuth_deg`, from the top down to `elevation_deg`, `extent_deg`
        either side; "patch": a disc of angular radius `extent_deg` centred at (`azimuth_deg`,
        `elevation_deg`); "band": within `extent_deg` of the latitude `elevation_deg` all round (it gives
        no heading).
    polarity : str
        "dark" or "bright": darker or brighter than the hull in grey levels.
    azimuth_deg : float
        From body +x (the front) towards +y [deg].
    elevation_deg : float
        Above the body equator [deg] (90: the top, -90: the bottom).
    extent_deg : float
        Half-width (stripe, band) or radius (patch) [deg], > 0.
    """

    kind: str
    polarity: str
    azimuth_deg: float = 0.0
    elevation_deg: float = 0.0
    extent_deg: float = 10.0


MARKING_KEYS = ("kind", "polarity", "azimuth_deg", "elevation_deg", "extent_deg")
MARKING_KINDS = ("stripe", "patch", "band")
MARKING_POLARITIES = ("dark", "bright")

DEFAULT_MARKINGS = (Marking("stripe", "dark", azimuth_deg=0.0, elevation_deg=9.0, extent_deg=8.0),)
"""ODIN's own heading stripe (what the renderer paints by default): from the top towards the front
(body +x) down to 9 deg above the equator, 8 deg either side of the x-z plane."""


def parse_markings(value, where="vehicle.markings"):
    """``[[vehicle.markings]]`` (a list of tables) as a tuple of :class:`Marking`.

    Raises
    ------
    ValueError
        One line naming the entry and key: not a list of tables, an unknown or missing key, a kind or
        polarity not among the known ones, a number out of range.
    """
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where}: must be a non-empty array of tables ([[vehicle.markings]])")
    out = []
    for i, e in enumerate(value):
        at = f"{where}[{i}]"
        if not isinstance(e, dict):
            raise ValueError(f"{at}: must be a table with keys {', '.join(MARKING_KEYS)}")
        for k in e:
            if k not in MARKING_KEYS:
                raise ValueError(f"{at}: unknown key `{k}` (expected {', '.join(MARKING_KEYS)})")
        for k, allowed in (("kind", MARKING_KINDS), ("polarity", MARKING_POLARITIES)):
            if e.get(k) not in allowed:
                raise ValueError(f"{at}.{k}: must be one of {', '.join(allowed)}, got {e.get(k)!r}")
        nums = {}
        for k, lo, hi in (("azimuth_deg", -360, 360), ("elevation_deg", -90, 90), ("extent_deg", 0, 90)):
            v = e.get(k, getattr(Marking, k))
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi or v != v:
                raise ValueError(f"{at}.{k}: must be a number in [{lo}, {hi}], got {v!r}")
            nums[k] = float(v)
        if nums["extent_deg"] <= 0:
            raise ValueError(f"{at}.extent_deg: must be > 0, got {nums['extent_deg']}")
        out.append(Marking(e["kind"], e["polarity"], **nums))
    return tuple(out)


def _experiment_warnings(d, path):
    """The unknown-key warnings of an experiment.toml document `d`."""
    import difflib

    out = []
    for name, value in d.items():
        if name in EXPERIMENT_KEYS:
            if isinstance(value, dict):
                out += unknown_key_warnings(value, EXPERIMENT_KEYS[name], path, f"{name}.")
            continue
        close = difflib.get_close_matches(str(name), list(EXPERIMENT_KEYS), n=1, cutoff=0.75)
        if not isinstance(value, dict) or close:  # a key, or a table named like a section: a typo
            hint = f"did you mean [{close[0]}]?" if close else "keys belong in a [section]"
            out.append(
                stage_warning("unknown-key", f"{path}: unknown top-level key `{name}` is ignored ({hint})")
            )
    points = d.get("camera", {}).get("points") if isinstance(d.get("camera"), dict) else None
    for i, pt in enumerate(points if isinstance(points, list) else []):
        if isinstance(pt, dict):
            out += unknown_key_warnings(pt, _POINT_KEYS, path, f"camera.points[{i}].")
    return out


class _Where:
    def __init__(self, path):
        self.path = path

    def err(self, key, what):
        return ValueError(f"{self.path}: key `{key}` {what}")


def _section(d, name, where, required=True):
    sec = d.get(name)
    if sec is None:
        if required:
            raise ValueError(f"{where.path}: missing section [{name}]")
        return None
    if not isinstance(sec, dict):
        raise where.err(name, "must be a table")
    return sec


def _number(sec, key, where, prefix, required=True, default=None, positive=False):
    if key not in sec:
        if required:
            raise where.err(f"{prefix}.{key}", "is missing")
        return default
    v = sec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise where.err(f"{prefix}.{key}", f"must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise where.err(f"{prefix}.{key}", f"must be > 0, got {v!r}")
    return float(v)


def _non_number(v):
    """The first element of `v` (a number or nested lists) that is not a number (a bool, a string, a
    table), as a 1-tuple; None when all are numbers."""
    if isinstance(v, list):
        for x in v:
            bad = _non_number(x)
            if bad is not None:
                return bad
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return (v,)
    return None


def _array(v, shape, where, key):
    bad = _non_number(v)
    if bad is not None:
        raise where.err(key, f"must be an array of numbers of shape {shape}, got {bad[0]!r} in {v!r}")
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise where.err(key, f"must be an array of numbers of shape {shape}, got {v!r}") from None
    if a.shape != shape:
        raise where.err(key, f"must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise where.err(key, "contains NaN or infinite values")
    return a


def _absolute(path):
    """`path` made absolute and normalised lexically (``..`` removed; symbolic links are not followed: a
    link the user put into the run folder is theirs to make)."""
    return Path(os.path.normpath(os.path.abspath(path)))


def _file(run_dir, value, where, key, must_exist=True):
    """The path `value` of key `key`, relative to `run_dir`; it must lie inside the run folder or its
    parent (the day folder, where a shared lens file lives)."""
    if not isinstance(value, str) or not value:
        raise where.err(key, f"must be a file name (string), got {value!r}")
    p = Path(value)
    p = p if p.is_absolute() else run_dir / p
    day = _absolute(run_dir).parent
    target = _absolute(p)
    if target == day or not target.is_relative_to(day):
        raise where.err(
            key,
            f"names {value!r}, which is outside the run folder and its parent folder {str(day)!r}: "
            "files of a run must lie in the run folder (or, like a shared lens file, in the day folder "
            "above it)",
        )
    if must_exist and not p.is_file():
        raise where.err(key, f"names {value!r}, which does not exist in {run_dir}")
    return p


def _camera(sec, where, run_dir, complete=True):
    """The [camera] section; `complete` False accepts fewer than 4 points and no position (a camera that
    `odin calibrate` is still to calibrate)."""
    pts = sec.get("points", [] if not complete else None)
    if not isinstance(pts, list) or (complete and len(pts) < 4):
        n = len(pts) if isinstance(pts, list) else 0
        raise where.err("camera.points", f"needs at least 4 pixel <-> pool correspondences, got {n}")
    px, pool = [], []
    for i, p in enumerate(pts):
        if not isinstance(p, dict) or "pixel" not in p or "pool" not in p:
            raise where.err(f"camera.points[{i}]", "must be a table { pixel = [u, v], pool = [x, y] }")
        px.append(_array(p["pixel"], (2,), where, f"camera.points[{i}].pixel"))
        pool.append(_array(p["pool"], (2,), where, f"camera.points[{i}].pool"))
    K, D, lens_path, size = _intrinsics(sec, where, run_dir)
    pos = _array(sec.get("position_m"), (3,), where, "camera.position_m") if "position_m" in sec else None
    if pos is None and K is None and complete:
        raise where.err(
            "camera.position_m",
            "is missing: give the camera's x, y and height above the water [m], or the lens "
            '(`lens = "../lens.toml"` from `odin lens`, or `matrix`), from which the pose is estimated',
        )
    if pos is not None and pos[2] <= 0:
        raise where.err("camera.position_m", f"height above the water must be > 0 m, got {pos[2]}")
    return CameraSetup(
        pos, np.array(px, float).reshape(-1, 2), np.array(pool, float).reshape(-1, 2), K, D, lens_path, size
    )


def _intrinsics(sec, where, run_dir):
    """(matrix, distortion, lens file, image size) of [camera]: from `lens` or `matrix`/`distortion`."""
    if "lens" in sec:
        clash = [k for k in ("matrix", "distortion", "distortion_model") if k in sec]
        if clash:
            raise where.err(
                "camera.lens", f"and `camera.{clash[0]}` are both given: the lens file holds the intrinsics"
            )
        path = Path(os.path.normpath(_file(run_dir, sec["lens"], where, "camera.lens")))
        lens = read_lens(path)
        return lens.matrix, lens.distortion, path, lens.image_size
    K = _array(sec["matrix"], (3, 3), where, "camera.matrix") if "matrix" in sec else None
    if K is not None and (K[0, 0] <= 0 or K[1, 1] <= 0):
        raise where.err("camera.matrix", "must have positive focal lengths fx, fy")
    model = sec.get("distortion_model", "standard")
    if not isinstance(model, str) or model not in DISTORTION_MODELS:
        raise where.err(
            "camera.distortion_model",
            f"must be one of {', '.join(map(repr, DISTORTION_MODELS))}, got {model!r}",
        )
    n = DISTORTION_MODELS[model]
    D = _array(sec["distortion"], (n,), where, "camera.distortion") if "distortion" in sec else None
    if D is not None and K is None:
        raise where.err("camera.distortion", "needs `camera.matrix` too")
    return K, D, None, None


def read_experiment(run_dir, *, calibrated=True):
    """Read and validate RUN/experiment.toml (docs/formats.md).

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    calibrated : bool, default True
        Require a complete [camera] section for a run with a video (at least 4 points; a position or
        intrinsics). False accepts a camera still to be calibrated (``odin calibrate``): [camera] may be
        missing (an empty CameraSetup then) or have fewer points and no position.

    Returns
    -------
    Experiment

    Raises
    ------
    ValueError
        Naming the file and the key: missing folder or file, invalid TOML, missing or mis-typed key,
        a referenced file (video, params, plan) that does not exist.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ValueError(f"run folder {str(run_dir)!r} not found")
    path = run_dir / EXPERIMENT_FILE
    d = read_toml(path, str(path), f": a run folder needs an {EXPERIMENT_FILE} (docs/formats.md)")
    w = _Where(path)
    run = _section(d, "run", w, required=False) or {}
    name = run.get("name", run_dir.name)
    if not isinstance(name, str):
        raise w.err("run.name", f"must be a string, got {name!r}")
    params_path = _file(run_dir, run["params"], w, "run.params") if "params" in run else None
    plan_path = _file(run_dir, run["plan"], w, "run.plan") if "plan" in run else None
    plan_start = _number(run, "plan_start_s", w, "run", required=False)
    kind = run.get("kind")
    if kind is not None and kind not in RUN_KINDS:
        raise w.err("run.kind", f"must be one of {', '.join(map(repr, RUN_KINDS))}, got {kind!r}")

    video = _section(d, "video", w, required=False)
    video_path = fps = start = None
    if video is not None:
        if "file" not in video:
            raise w.err("video.file", "is missing")
        video_path = _file(run_dir, video["file"], w, "video.file")
        fps = _number(video, "fps", w, "video", required=False, positive=True)
        start = _number(video, "start_s", w, "video", required=False)
    cam = _section(d, "camera", w, required=video is not None and calibrated)
    if cam is None and not calibrated:
        cam = {}
    camera = _camera(cam, w, run_dir, complete=calibrated) if cam is not None else None

    pool_sec = _section(d, "pool", w)
    pool = PoolGeometry(
        *(_number(pool_sec, k, w, "pool", positive=True) for k in ("length_m", "width_m", "depth_m")),
        _number(pool_sec, "refractive_index", w, "pool", required=False, default=1.333, positive=True),
    )
    if pool.refractive_index < 1.0:
        raise w.err("pool.refractive_index", f"must be >= 1, got {pool.refractive_index}")

    logs = _section(d, "logs", w, required=False) or {}
    log_paths = {}
    for k, default in DEFAULT_LOGS.items():
        log_paths[k] = _file(run_dir, logs.get(k, default), w, f"logs.{k}", must_exist=False)
    vehicle = _section(d, "vehicle", w, required=False) or {}
    markings = None
    if "markings" in vehicle:
        markings = parse_markings(vehicle["markings"], f"{path}: vehicle.markings")
    truth = run_dir / "truth.csv"
    known = set(EXPERIMENT_KEYS)
    return Experiment(
        run_dir,
        name,
        params_path,
        plan_path,
        plan_start,
        video_path,
        fps,
        start,
        camera,
        pool,
        log_paths,
        truth if truth.is_file() else None,
        {k: v for k, v in d.items() if k not in known},
        _experiment_warnings(d, path),
        kind,
        markings,
    )


def write_experiment(
    run_dir,
    *,
    name,
    pool,
    camera=None,
    video_file=None,
    fps=None,
    start_s=None,
    params=None,
    plan=None,
    plan_start_s=None,
    logs=None,
    extra=None,
):
    """Write RUN/experiment.toml atomically (the generator's writer; inverse of :func:`read_experiment`).

    Parameters
    ----------
    run_dir : str or Path
    name : str
    pool : PoolGeometry
    camera : CameraSetup, optional
    video_file : str, optional
        Video file name inside the run folder; with `fps` [frames/s] and `start_s` [s] (None: omitted).
    params, plan : str, optional
        File names inside the run folder.
    plan_start_s : float, optional
        Vehicle-clock time at which the plan started [s].
    logs : dict, optional
        "imu"/"depth"/"thrusters" -> file name (default: the standard names).
    extra : dict, optional
        Further top-level tables (e.g. {"synth": {...}}).
    """

    def fl(a):
        return np.asarray(a, dtype=float).tolist()

    d = {"run": {"name": str(name)}}
    if params:
        d["run"]["params"] = str(params)
    if plan:
        d["run"]["plan"] = str(plan)
    if plan_start_s is not None:
        d["run"]["plan_start_s"] = float(plan_start_s)
    if video_file:
        d["video"] = {"file": str(video_file)}
        if fps is not None:
            d["video"]["fps"] = float(fps)
        if start_s is not None:
            d["video"]["start_s"] = float(start_s)
    if camera is not None:
        c = {}
        if camera.position_m is not None:
            c["position_m"] = fl(camera.position_m)
        c["points"] = [
            {"pixel": fl(p), "pool": fl(q)} for p, q in zip(camera.points_pixel, camera.points_pool)
        ]
        if camera.lens_path is not None:
            c["lens"] = os.path.relpath(camera.lens_path, run_dir)
        else:
            if camera.matrix is not None:
                c["matrix"] = fl(camera.matrix)
            if camera.distortion is not None:
                if camera.distortion_model != "standard":
                    c["distortion_model"] = camera.distortion_model
                c["distortion"] = fl(camera.distortion)
        d["camera"] = c
    d["pool"] = {
        "length_m": float(pool.length_m),
        "width_m": float(pool.width_m),
        "depth_m": float(pool.depth_m),
        "refractive_index": float(pool.refractive_index),
    }
    d["logs"] = dict(DEFAULT_LOGS, **(logs or {}))
    for k, v in (extra or {}).items():
        d[k] = v
    path = Path(run_dir) / EXPERIMENT_FILE
    text = _toml_document(d)
    if tomllib.loads(text) != d:  # the compact writer must say exactly what tomli_w would
        text = tomli_w.dumps(d)
    atomic_write_text(path, text)
    return path


def _toml_inline(v):
    """A value as inline TOML (arrays on one line, tables inline), as in docs/formats.md."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_inline(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_inline(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_document(d):
    lines = []
    for section, table in d.items():
        if not isinstance(table, dict):
            lines.insert(0, f"{section} = {_toml_inline(table)}")
            continue
        lines.append(f"[{section}]")
        for k, v in table.items():
            if k == "points" and isinstance(v, list):
                lines.append("points = [")
                lines += [f"  {_toml_inline(p)}," for p in v]
                lines.append("]")
            else:
                lines.append(f"{k} = {_toml_inline(v)}")
        lines.append("")
    return "\n".join(lines)


# -- logs ----------------------------------------------------------------------------------------------


def _experiment(run):
    return run if isinstance(run, Experiment) else read_experiment(run)


def _read_run_log(run, key, columns, as_frame=True):
    exp = _experiment(run)
    path = exp.log_paths[key]
    if not path.is_file():
        raise ValueError(
            f"{exp.experiment_path}: key `logs.{key}` names {path.name!r}, which does not exist "
            f"in {exp.run_dir}"
        )
    log = read_log_csv(path, columns, strictly_increasing=False, as_frame=as_frame)
    cols = {c: log[c].to_numpy() for c in log.columns} if as_frame else log
    # only exact repeats of the previous line count as duplicated log lines
    drop = np.zeros(len(cols["t_s"]), dtype=bool)
    if drop.size > 1:
        drop[1:] = True
        for a in cols.values():
            na = _isna(a)
            drop[1:] &= (a[1:] == a[:-1]) | (na[1:] & na[:-1])
    n = int(drop.sum())
    if n:
        if as_frame:
            log = log.loc[~drop].reset_index(drop=True)
        else:
            log = cols = {c: a[~drop] for c, a in cols.items()}
    t = np.asarray(log["t_s"], dtype=float)
    rep = np.diff(t) <= 0
    if np.any(rep):
        k = int(np.argmax(rep))
        raise ValueError(
            f"{path}: time `t_s` repeats at {t[k + 1]} s with different values (data rows "
            f"{k + 1} and {k + 2} after dropping exact duplicates)"
        )
    if as_frame:
        log.attrs["dropped_duplicates"] = n
        log.attrs["path"] = str(path)
    return log


def _isna(a):
    """Missing values of a log column (NaN; None too in a text column)."""
    if a.dtype.kind == "f":
        return np.isnan(a)
    if a.dtype.kind == "O":
        import pandas as pd

        return np.asarray(pd.isna(a), bool)
    return np.zeros(a.shape, bool)


MIN_DEPTH_M = -0.05
"""Shallowest depth a depth log may show [m] (z down: a little above the surface is sensor offset and
waves; more is a sign error or a wrong unit)."""
MAX_TILT_RAD = math.pi / 2
"""Largest roll or pitch magnitude an IMU log may show [rad]: beyond it, degrees were written as radians."""


def check_range(path, column, values, lo, hi, expected):
    """Raise ValueError naming `path`, `column` and the first data row outside [lo, hi].

    Parameters
    ----------
    path : str or Path
        The file the values were read from (for the message).
    column : str
    values : array_like
        The column's values (NaN is skipped: missing values are checked by :func:`read_log_csv`).
    lo, hi : float
        The physically possible range.
    expected : str
        What the range means, for the message (e.g. "between -0.05 m and the pool depth 5 m").
    """
    a = np.asarray(values, float)
    with np.errstate(invalid="ignore"):
        bad = (a < lo) | (a > hi)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(
            f"{path}: column `{column}` = {a[k]:.6g} at data row {k + 1} is out of range: {expected}"
        )


def read_imu(run, as_frame=True):
    """IMU log (t_s [s, vehicle clock], roll_rad, pitch_rad, yaw_rad) of a run (Experiment or folder);
    ``as_frame=False``: a dict of arrays (:func:`read_log_csv`). Roll and pitch beyond +-pi/2 are refused
    (degrees written as radians)."""
    exp = _experiment(run)
    log = _read_run_log(exp, "imu", IMU_COLUMNS, as_frame)
    for c in ("roll_rad", "pitch_rad"):
        check_range(
            exp.log_paths["imu"],
            c,
            log[c],
            -MAX_TILT_RAD,
            MAX_TILT_RAD,
            "expected radians within +-pi/2 (degrees written as radians?)",
        )
    return log


def read_depth(run, as_frame=True):
    """Depth log (t_s [s, vehicle clock], depth_m) of a run (Experiment or folder);
    ``as_frame=False``: a dict of arrays (:func:`read_log_csv`). Depths above :data:`MIN_DEPTH_M` or below
    the pool's floor (``[pool] depth_m``) are refused."""
    exp = _experiment(run)
    log = _read_run_log(exp, "depth", DEPTH_COLUMNS, as_frame)
    D = exp.pool.depth_m
    check_range(
        exp.log_paths["depth"],
        "depth_m",
        log["depth_m"],
        MIN_DEPTH_M,
        D,
        f"expected metres, z down, between {MIN_DEPTH_M} m and the pool depth {D:g} m "
        f"(experiment.toml [pool] depth_m)",
    )
    return log


def voltage_range_warnings(thrusters, params, path="thrusters.csv"):
    """Warnings (code ``voltage-outside-map``) for thruster commands outside the thruster maps' range.

    The model saturates a command beyond a map's last breakpoint (its thrust is held at the end value),
    so such samples say nothing the map knows: a few are a saturated command, many a wrong unit or map.

    Parameters
    ----------
    thrusters : DataFrame or dict of arrays
        The columns h1_V .. v4_V (:func:`read_thrusters`).
    params : VehicleParams
        Its ``thrusters`` maps give each thruster's voltage range.
    path : str or Path
        The log, for the message.

    Returns
    -------
    list of dict
        Empty, or one warning: the fraction of samples outside the range and the thrusters affected.
    """
    outside, n, names = None, 0, []
    for m in params.thrusters:
        col = f"{m.name}_V"
        if col not in thrusters:
            continue
        v = np.asarray(thrusters[col], float)
        with np.errstate(invalid="ignore"):
            bad = (v < m.volts[0]) | (v > m.volts[-1])
        outside = bad if outside is None else outside | bad
        n = v.size
        if bad.any():
            names.append(f"{col} {bad.mean():.1%} (map {m.volts[0]:g} .. {m.volts[-1]:g} V)")
    if outside is None or not outside.any():
        return []
    return [
        stage_warning(
            "voltage-outside-map",
            f"{path}: {outside.mean():.1%} of the {n} samples command a voltage outside the thruster maps' "
            f"range, which the model saturates: {', '.join(names)}; check the log's unit and the params "
            f"file's [thrusters.NAME] maps",
        )
    ]


def read_thrusters(run, as_frame=True):
    """Commanded thruster voltages (t_s [s, vehicle clock], h1_V .. v4_V) of a run (Experiment or folder);
    ``as_frame=False``: a dict of arrays (:func:`read_log_csv`)."""
    return _read_run_log(run, "thrusters", THRUSTER_COLUMNS, as_frame)


def read_truth(run):
    """truth.csv of a synthetic run (100 Hz, vehicle clock, TRUTH_COLUMNS).

    Raises
    ------
    ValueError
        If the run has no truth.csv (not a synthetic run).
    """
    exp = _experiment(run)
    if exp.truth_path is None:
        raise ValueError(f"run {str(exp.run_dir)!r} has no truth.csv (only synthetic runs have ground truth)")
    return read_log_csv(exp.truth_path, TRUTH_COLUMNS)


def read_truth_info(run):
    """truth.json of a synthetic run: the true video start, seed, truth parameters and every effect size."""
    exp = _experiment(run)
    path = exp.run_dir / "truth.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(
            f"run {str(exp.run_dir)!r} has no truth.json (only synthetic runs have ground truth)"
        ) from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None


def derived_dir(run, create=True):
    """RUN/derived/: the folder every toolkit output of a run goes to.

    Parameters
    ----------
    run : Experiment or str or Path
    create : bool, default True
        Create it if needed (and check that it can be written); False: only return its path, for a
        reader (which then finds its inputs missing if it does not exist).

    Raises
    ------
    ValueError
        If RUN/derived exists but is not a folder, or (`create`) cannot be created or written.
    """
    exp_dir = run.run_dir if isinstance(run, Experiment) else Path(run)
    path = exp_dir / "derived"
    if path.exists() and not path.is_dir():
        raise ValueError(
            f"{path} is a file, not a folder: the toolkit writes a run's outputs into RUN/derived/; "
            "move or rename that file"
        )
    return ensure_writable_dir(path) if create else path
