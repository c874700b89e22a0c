"""The lens file (lens.toml, written by ``odin lens``) and the lens distortion models.

One lens file per camera, usually in the day folder: experiment.toml's ``[camera] lens = "../lens.toml"``
points to it (docs/formats.md). It holds OpenCV intrinsics measured in air on a printed board::

    [lens]
    model = "standard"            # "standard": k1 k2 p1 p2 k3; "fisheye": k1 k2 k3 k4 (cv2.fisheye)
    image_size = [1920, 1080]     # width, height [px] of the frames it was measured on
    matrix = [[1402.1, 0.0, 961.3], [0.0, 1401.7, 538.9], [0.0, 0.0, 1.0]]
    distortion = [-0.301, 0.102, 0.0001, -0.0002, -0.016]
    rms_px = 0.18                 # RMS reprojection error of the board corners [px]
    views = 24                    # board views the fit used
    board = "checkerboard:9x6:25"

The standard calls::

    lens = read_lens("../lens.toml")          # Lens, validated; ValueError naming the file and key
    write_lens(lens, "lens.toml")              # atomic
    distortion_model(lens.distortion)          # "standard" / "fisheye", from the number of coefficients
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odin_id.fileio import atomic_write_text, read_toml

__all__ = ["DISTORTION_MODELS", "Lens", "distortion_model", "read_lens", "write_lens"]

DISTORTION_MODELS = {
    "standard": 5,  # k1 k2 p1 p2 k3 (Brown-Conrady, cv2.calibrateCamera)
    "fisheye": 4,  # k1 k2 k3 k4 (equidistant, cv2.fisheye)
}
"""The lens distortion models and their number of coefficients: a distortion vector's length says its
model everywhere in memory; files name the model too."""


def distortion_model(distortion):
    """The model of a distortion vector ("standard": 5 coefficients, "fisheye": 4), or None for None.

    Raises
    ------
    ValueError
        Any other number of coefficients, or non-finite ones.
    """
    if distortion is None:
        return None
    D = np.asarray(distortion, dtype=float).ravel()
    if not np.all(np.isfinite(D)):
        raise ValueError(f"lens distortion coefficients must be finite, got {D.tolist()}")
    for name, n in DISTORTION_MODELS.items():
        if D.size == n:
            return name
    raise ValueError(
        f"lens distortion must be 5 numbers (standard: k1 k2 p1 p2 k3) or 4 (fisheye: k1 k2 k3 k4), "
        f"got {D.size}"
    )


@dataclass(frozen=True)
class Lens:
    """A camera's intrinsics, as measured by ``odin lens``.

    Attributes
    ----------
    matrix : ndarray, shape (3, 3)
        [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] [px].
    distortion : ndarray, shape (5,) or (4,)
        Standard k1 k2 p1 p2 k3, or fisheye k1..k4.
    image_size : tuple of int
        (width, height) [px] of the frames the lens was measured on; videos must have this size.
    rms_px : float or None
        RMS reprojection error of the board corners [px].
    views : int or None
        Number of board views used.
    board : str or None
        The board, as given to ``odin lens --board``.
    extra : dict
        Further keys of the [lens] table (held-out error, coverage, ...), kept as read.
    """

    matrix: np.ndarray
    distortion: np.ndarray
    image_size: tuple
    rms_px: float = None
    views: int = None
    board: str = None
    extra: dict = field(default_factory=dict)

    @property
    def model(self):
        return distortion_model(self.distortion)


_KNOWN = {"model", "image_size", "matrix", "distortion", "rms_px", "views", "board"}


def read_lens(path):
    """Read and validate a lens file.

    Raises
    ------
    ValueError
        Naming the file and the key: missing file, invalid TOML, no [lens] table, a wrong model, shape or
        value.
    """
    path = Path(path)
    d = read_toml(path, f"lens file {str(path)!r}", " (write one with `odin lens`)")
    sec = d.get("lens")
    if not isinstance(sec, dict):
        raise ValueError(f"{path}: missing table [lens] (a lens file is written by `odin lens`)")

    def err(key, what):
        return ValueError(f"{path}: key `lens.{key}` {what}")

    model = sec.get("model")
    if not isinstance(model, str) or model not in DISTORTION_MODELS:
        raise err("model", f"must be one of {', '.join(map(repr, DISTORTION_MODELS))}, got {model!r}")
    K = _numbers(sec.get("matrix"), (3, 3), err, "matrix")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise err("matrix", "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    n = DISTORTION_MODELS[model]
    D = _numbers(sec.get("distortion"), (n,), err, "distortion")
    size = sec.get("image_size")
    if (
        not isinstance(size, list)
        or len(size) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 8 for s in size)
    ):
        raise err("image_size", f"must be [width, height] in whole pixels, got {size!r}")
    rms = sec.get("rms_px")
    if rms is not None and (isinstance(rms, bool) or not isinstance(rms, (int, float)) or not rms >= 0):
        raise err("rms_px", f"must be a number >= 0, got {rms!r}")
    views = sec.get("views")
    if views is not None and (isinstance(views, bool) or not isinstance(views, int) or views < 1):
        raise err("views", f"must be a whole number >= 1, got {views!r}")
    board = sec.get("board")
    if board is not None and not isinstance(board, str):
        raise err("board", f"must be a string, got {board!r}")
    return Lens(
        K,
        D,
        (int(size[0]), int(size[1])),
        None if rms is None else float(rms),
        views,
        board,
        {k: v for k, v in sec.items() if k not in _KNOWN},
    )


def _numbers(v, shape, err, key):
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise err(key, f"must be an array of numbers of shape {shape}, got {v!r}") from None
    if v is None or a.shape != shape:
        raise err(key, f"must have shape {shape}, got {None if v is None else a.shape}")
    if any(
        isinstance(x, bool) or not isinstance(x, (int, float)) for x in np.asarray(v, dtype=object).ravel()
    ):
        raise err(key, "must hold numbers, not booleans or strings")
    if not np.all(np.isfinite(a)):
        raise err(key, "contains NaN or infinite values")
    return a


def write_lens(lens, path, comment="written by `odin lens` (docs/formats.md)"):
    """Write `lens` as a lens file, atomically."""

    def num(x):
        x = float(x)
        if not math.isfinite(x):
            raise ValueError(f"lens values must be finite, got {x}")
        return repr(x)

    def arr(a):
        a = np.asarray(a, float)
        if a.ndim == 2:
            return "[" + ", ".join(arr(r) for r in a) + "]"
        return "[" + ", ".join(num(x) for x in a) + "]"

    lines = [f"# lens file: {comment}", "[lens]"]
    lines.append(f'model = "{distortion_model(lens.distortion)}"')
    lines.append(f"image_size = [{int(lens.image_size[0])}, {int(lens.image_size[1])}]")
    lines.append(f"matrix = {arr(lens.matrix)}")
    lines.append(f"distortion = {arr(lens.distortion)}")
    if lens.rms_px is not None:
        lines.append(f"rms_px = {num(lens.rms_px)}")
    if lens.views is not None:
        lines.append(f"views = {int(lens.views)}")
    if lens.board is not None:
        lines.append(f"board = {json.dumps(lens.board)}")
    for k, v in lens.extra.items():
        if isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, int):
            lines.append(f"{k} = {v}")
        elif isinstance(v, float):
            lines.append(f"{k} = {num(v)}")
        elif isinstance(v, str):
            lines.append(f"{k} = {json.dumps(v)}")
        else:
            lines.append(f"{k} = {arr(v)}")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return Path(path)
