"""Vehicle parameters: the immutable parameter object, the params.toml schema, load/save, sha256.

The standard call::

    p = load_params()                      # packaged Table 2 set
    p = load_params("derived/fit/params.toml")
    p.sha256                               # identifies the physical content (plans record it)
    p2 = p.replace(drag_lin=(-30.0, -30.0, -30.0))

The model's symbolic parameter vector (``MODEL_PARAM_NAMES``, 27 scalars) and the thruster map
values (``p.thruster_newtons``, 8 x n breakpoints) are views of this object; the CasADi model,
identification and the FMU all use these two orders.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from odin_id.data import example
from odin_id.fileio import atomic_write_text, read_toml

__all__ = [
    "ThrusterMap",
    "VehicleParams",
    "load_params",
    "save_params",
    "params_from_dict",
    "default_params_path",
    "THRUSTER_NAMES",
    "MODEL_PARAM_NAMES",
    "MODEL_PARAM_UNITS",
    "HULL_RADIUS_M",
]

THRUSTER_NAMES = ("h1", "h2", "h3", "h4", "v1", "v2", "v3", "v4")
HULL_RADIUS_M = 0.325
"""ODIN's hull radius [m] (a 65 cm sphere): the rendered and the tracked sphere, the clearance in the pool."""

# key -> (shape, unit, sign rule); sign: "+" > 0, "0+" >= 0, "0-" <= 0, None any finite value
_SCHEMA = {
    "m_kg": ((), "kg", "+"),
    "g_mps2": ((), "m/s2", "+"),
    "rho_g_V_N": ((), "N", "+"),
    "cb_m": ((3,), "m", None),
    "added_mass_kg": ((3,), "kg", "0+"),
    "inertia_kgm2": ((3,), "kg.m2", "+"),
    "added_inertia_kgm2": ((3,), "kg.m2", "0+"),
    "drag_lin": ((3,), "N.s/m", "0-"),
    "drag_cubic": ((3,), "N.s3/m3", "0-"),
    "rot_drag_lin": ((3,), "N.m.s/rad", "0-"),
    "rot_drag_cubic": ((3,), "N.m.s3/rad3", "0-"),
    "control_min": ((6,), "N|N.m", None),
    "control_max": ((6,), "N|N.m", None),
    "tcm_h": ((3, 4), "1|m", None),
    "tcm_v": ((3, 4), "1|m", None),
}
_SIGN_TEXT = {"+": "> 0", "0+": ">= 0", "0-": "<= 0 (drag opposes motion)"}

# Order of the model's symbolic parameter vector p (CasADi model, identification, FMU).
_VECTOR_FIELDS = (
    ("m_kg", "m", "kg"),
    ("g_mps2", "g", "m/s2"),
    ("rho_g_V_N", "rho_g_V", "N"),
    ("cb_m", "xB yB zB", "m"),
    ("added_mass_kg", "Mf", "kg"),
    ("inertia_kgm2", "Ib", "kg.m2"),
    ("added_inertia_kgm2", "Jf", "kg.m2"),
    ("drag_lin", "drag_lin", "N.s/m"),
    ("drag_cubic", "drag_cubic", "N.s3/m3"),
    ("rot_drag_lin", "rot_drag_lin", "N.m.s/rad"),
    ("rot_drag_cubic", "rot_drag_cubic", "N.m.s3/rad3"),
)
MODEL_PARAM_NAMES = []
MODEL_PARAM_UNITS = []
for _key, _short, _unit in _VECTOR_FIELDS:
    if _SCHEMA[_key][0] == ():
        MODEL_PARAM_NAMES.append(_short)
        MODEL_PARAM_UNITS.append(_unit)
    else:
        if _key == "cb_m":
            MODEL_PARAM_NAMES += ["xB", "yB", "zB"]
        else:
            MODEL_PARAM_NAMES += [f"{_short}_{c}" for c in ("1", "2", "3")]
        MODEL_PARAM_UNITS += [_unit] * 3
MODEL_PARAM_NAMES = tuple(MODEL_PARAM_NAMES)
MODEL_PARAM_UNITS = tuple(MODEL_PARAM_UNITS)


@dataclass(frozen=True)
class ThrusterMap:
    """Piecewise-linear voltage-to-thrust map of one thruster.

    Attributes
    ----------
    name : str
        Thruster name, one of ``THRUSTER_NAMES``.
    volts : tuple of float
        Strictly increasing breakpoints [V].
    newtons : tuple of float
        Thrust at each breakpoint [N], non-decreasing; ``newtons[0] <= 0 <= newtons[-1]``.
    deadband_V : float or None
        The dead band d [V]: thrust is 0 for ``|V| <= d`` and rises from there. When given, the knots next
        to zero are at -d and +d with 0 N (the map itself holds the dead band, so every user of the map
        follows it); None (a file without the key): the dead band is whatever the map's zero knots say.
    lag_s : float or None
        First-order time constant tau [s] of the thrust: ``tau dg/dt = g(V) - g`` (the thrust follows the
        map's value at the commanded voltage with this lag). None (a file without the key) or 0: no lag.
    """

    name: str
    volts: tuple
    newtons: tuple
    deadband_V: float = None
    lag_s: float = None

    @property
    def tau_s(self):
        """The thrust's time constant [s] (0 without ``lag_s``)."""
        return float(self.lag_s) if self.lag_s else 0.0

    @property
    def gmin(self):
        """Most negative thrust [N] (the map's left end)."""
        return self.newtons[0]

    @property
    def gmax(self):
        """Most positive thrust [N] (the map's right end)."""
        return self.newtons[-1]


@dataclass(frozen=True)
class VehicleParams:
    """ODIN's physical parameters (paper Table 2 schema). Immutable; use :meth:`replace`.

    Vectors are tuples of floats in body-axis order (surge, sway, heave / roll, pitch, yaw).
    See ``docs/formats.md`` for the file schema and units.
    """

    m_kg: float
    g_mps2: float
    rho_g_V_N: float
    cb_m: tuple
    added_mass_kg: tuple
    inertia_kgm2: tuple
    added_inertia_kgm2: tuple
    drag_lin: tuple
    drag_cubic: tuple
    rot_drag_lin: tuple
    rot_drag_cubic: tuple
    control_min: tuple
    control_max: tuple
    tcm_h: tuple
    tcm_v: tuple
    thrusters: tuple  # of ThrusterMap, in THRUSTER_NAMES order
    name: str = "unnamed"
    description: str = ""
    fit: dict = field(default=None, compare=False)
    source_path: str = field(default=None, compare=False)

    def __post_init__(self):
        _validate(self, "<VehicleParams>")

    # -- views used by the model, identification and the FMU ---------------------------------------
    def to_vector(self):
        """Model parameter vector p, shape (27,), in ``MODEL_PARAM_NAMES`` order."""
        out = []
        for key, _, _ in _VECTOR_FIELDS:
            v = getattr(self, key)
            out += [v] if np.ndim(v) == 0 else list(v)
        return np.array(out, dtype=float)

    def with_vector(self, p):
        """A copy with the model parameters taken from vector `p` (``MODEL_PARAM_NAMES`` order)."""
        p = np.asarray(p, dtype=float).ravel()
        if p.shape != (len(MODEL_PARAM_NAMES),):
            raise ValueError(f"parameter vector: expected {len(MODEL_PARAM_NAMES)} values, got {p.size}")
        changes, i = {}, 0
        for key, _, _ in _VECTOR_FIELDS:
            if _SCHEMA[key][0] == ():
                changes[key] = float(p[i])
                i += 1
            else:
                changes[key] = tuple(float(x) for x in p[i : i + 3])
                i += 3
        return self.replace(**changes)

    @property
    def thruster_volts(self):
        """Voltage breakpoints, list of 8 arrays [V]."""
        return [np.array(t.volts) for t in self.thrusters]

    @property
    def thruster_newtons(self):
        """Thrust values at the breakpoints, list of 8 arrays [N]."""
        return [np.array(t.newtons) for t in self.thrusters]

    def with_thruster_newtons(self, newtons):
        """A copy with thrust values replaced (list of 8 sequences, breakpoints and dead bands unchanged)."""
        maps = tuple(
            ThrusterMap(t.name, t.volts, tuple(float(x) for x in n), t.deadband_V, t.lag_s)
            for t, n in zip(self.thrusters, newtons, strict=True)
        )
        return self.replace(thrusters=maps)

    @property
    def control_bounds(self):
        """(lower, upper) six DOF control box, arrays of shape (6,)."""
        return np.array(self.control_min), np.array(self.control_max)

    @property
    def net_weight_N(self):
        """G = m g - rho g V [N] (negative: positively buoyant)."""
        return self.m_kg * self.g_mps2 - self.rho_g_V_N

    def replace(self, **changes):
        """A validated copy with `changes` applied (``fit`` is dropped unless given)."""
        changes = {k: _canon(k, v) for k, v in changes.items()}
        changes.setdefault("fit", None)
        return dataclasses.replace(self, **changes)

    # -- identity and serialisation ---------------------------------------------------------------
    def physical_dict(self):
        """Everything that affects the physics, as plain Python types (the sha256 input)."""
        d = {k: _plain(getattr(self, k)) for k in _SCHEMA}
        d["thrusters"] = {t.name: _thruster_dict(t) for t in self.thrusters}
        return d

    @property
    def sha256(self):
        """SHA-256 of the canonical physical content (name, description and [fit] excluded)."""
        canon = json.dumps(self.physical_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canon.encode()).hexdigest()

    def to_dict(self):
        """The params.toml content as a dict."""
        d = {"name": self.name, "description": self.description}
        d.update(self.physical_dict())
        if self.fit:
            d["fit"] = self.fit
        return d


def _thruster_dict(t):
    """One [thrusters.NAME] table; the optional keys only when set (a file without them keeps its sha256)."""
    d = {"volts": list(t.volts), "newtons": list(t.newtons)}
    if t.deadband_V is not None:
        d["deadband_V"] = float(t.deadband_V)
    if t.lag_s is not None:
        d["lag_s"] = float(t.lag_s)
    return d


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return float(v)


def _canon(key, v):
    if key in _SCHEMA:
        shape = _SCHEMA[key][0]
        if shape == ():
            return float(v)
        a = np.asarray(v, dtype=float)
        return tuple(map(float, a)) if a.ndim == 1 else tuple(tuple(map(float, r)) for r in a)
    return v


def _validate(p, where):
    for key, (shape, unit, sign) in _SCHEMA.items():
        v = getattr(p, key)
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: key `{key}` must be numeric [{unit}], got {v!r}") from None
        if a.shape != shape:
            want = "a number" if shape == () else f"an array of shape {shape}"
            raise ValueError(f"{where}: key `{key}` must be {want}, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: key `{key}` has a non-finite value: {v!r}")
        bad = {"+": a <= 0, "0+": a < 0, "0-": a > 0}.get(sign)
        if bad is not None and np.any(bad):
            raise ValueError(
                f"{where}: key `{key}` = {_plain(v) if shape else v} has a physically wrong sign: "
                f"expected {_SIGN_TEXT[sign]} [{unit}]"
            )
    lo, hi = np.array(p.control_min), np.array(p.control_max)
    if np.any(lo >= hi):
        raise ValueError(f"{where}: `control_min` must be below `control_max` in every component")
    names = tuple(t.name for t in p.thrusters)
    if names != THRUSTER_NAMES:
        raise ValueError(
            f"{where}: thrusters must be [thrusters.NAME] tables for {', '.join(THRUSTER_NAMES)}; "
            f"got {', '.join(names) or 'none'}"
        )
    for t in p.thrusters:
        v, n = np.asarray(t.volts, float), np.asarray(t.newtons, float)
        key = f"thrusters.{t.name}"
        if v.ndim != 1 or v.shape != n.shape or v.size < 2:
            raise ValueError(f"{where}: `{key}` needs `volts` and `newtons` of equal length >= 2")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(n))):
            raise ValueError(f"{where}: `{key}` has a non-finite breakpoint")
        if np.any(np.diff(v) <= 0):
            raise ValueError(f"{where}: `{key}.volts` must be strictly increasing, got {list(t.volts)}")
        if np.any(np.diff(n) < 0):
            raise ValueError(
                f"{where}: `{key}.newtons` must be non-decreasing (a monotonic map), got {list(t.newtons)}"
            )
        if not (n[0] < 0 < n[-1]):
            raise ValueError(
                f"{where}: `{key}.newtons` must go from negative to positive thrust, got {list(t.newtons)}"
            )
        if t.deadband_V is not None:
            d = t.deadband_V
            if isinstance(d, bool) or not isinstance(d, (int, float)) or not (np.isfinite(d) and d > 0):
                raise ValueError(f"{where}: `{key}.deadband_V` must be a number > 0 [V], got {d!r}")
            at = [np.flatnonzero(np.abs(v - s * d) <= 1e-9 * max(1.0, d)) for s in (-1.0, 1.0)]
            if any(a.size == 0 for a in at) or any(n[a[0]] != 0.0 for a in at):
                raise ValueError(
                    f"{where}: `{key}.deadband_V` = {d:g} V needs breakpoints at -{d:g} and +{d:g} V with "
                    f"0 N (the knots next to zero sit at the dead band's edges), got volts {list(t.volts)} "
                    f"and newtons {list(t.newtons)}"
                )
        if t.lag_s is not None:
            a = t.lag_s
            if isinstance(a, bool) or not isinstance(a, (int, float)) or not (np.isfinite(a) and a >= 0):
                raise ValueError(f"{where}: `{key}.lag_s` must be a number >= 0 [s], got {a!r}")


def _not_a_number(v):
    """The first element of `v` (a number or nested lists) that is not a number: a bool, a string, a table,
    None; else None. ``np.asarray(..., float)`` would read True as 1 and "1.5" as 1.5."""
    if isinstance(v, (list, tuple)):
        for x in v:
            bad = _not_a_number(x)
            if bad is not None:
                return bad
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        return (v,)
    return None


def params_from_dict(d, where="<dict>"):
    """Build :class:`VehicleParams` from a params.toml-shaped dict; errors name `where` and the key."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a table of parameters")
    missing = [k for k in _SCHEMA if k not in d]
    if missing:
        raise ValueError(
            f"{where}: missing key `{missing[0]}` "
            f"(expected {_SCHEMA[missing[0]][0] or 'a number'} in [{_SCHEMA[missing[0]][1]}])"
        )
    th = d.get("thrusters")
    if not isinstance(th, dict):
        raise ValueError(f"{where}: missing [thrusters.NAME] tables (expected {', '.join(THRUSTER_NAMES)})")
    maps = []
    for name in THRUSTER_NAMES:
        t = th.get(name)
        if not isinstance(t, dict) or "volts" not in t or "newtons" not in t:
            raise ValueError(f"{where}: missing `thrusters.{name}` table with `volts` and `newtons`")
        for k in ("volts", "newtons"):
            bad = _not_a_number(t[k]) if isinstance(t[k], list) else (t[k],)
            if bad is not None:
                raise ValueError(f"{where}: `thrusters.{name}.{k}` must be a list of numbers, got {bad[0]!r}")
        db = t.get("deadband_V")
        if db is not None and _not_a_number(db) is not None:
            raise ValueError(f"{where}: `thrusters.{name}.deadband_V` must be a number [V], got {db!r}")
        lag = t.get("lag_s")
        if lag is not None and _not_a_number(lag) is not None:
            raise ValueError(f"{where}: `thrusters.{name}.lag_s` must be a number [s], got {lag!r}")
        try:
            maps.append(
                ThrusterMap(
                    name,
                    tuple(float(x) for x in t["volts"]),
                    tuple(float(x) for x in t["newtons"]),
                    None if db is None else float(db),
                    None if lag is None else float(lag),
                )
            )
        except (TypeError, ValueError):
            raise ValueError(f"{where}: `thrusters.{name}` breakpoints must be lists of numbers") from None
    kw = {}
    for k, (shape, unit, _) in _SCHEMA.items():
        bad = _not_a_number(d[k])
        if bad is not None:
            want = "a number" if shape == () else f"an array of numbers of shape {shape}"
            raise ValueError(f"{where}: key `{k}` must be {want} [{unit}], got {bad[0]!r}")
        try:
            a = np.asarray(d[k], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: key `{k}` must be numeric [{unit}], got {d[k]!r}") from None
        if a.shape != shape:
            want = "a number" if shape == () else f"an array of shape {shape}"
            raise ValueError(f"{where}: key `{k}` must be {want}, got shape {a.shape}")
        kw[k] = _canon(k, a)
    fields = dict(
        kw,
        thrusters=tuple(maps),
        name=str(d.get("name", "unnamed")),
        description=str(d.get("description", "")),
        fit=d.get("fit"),
    )
    _validate(types.SimpleNamespace(**fields), where)  # errors name the file, not the class
    return VehicleParams(**fields)


def default_params_path():
    """Path of the packaged Table 2 parameter file."""
    return example("params/table2.toml")


def load_params(path=None):
    """Load a params.toml file (default: the packaged Table 2 set).

    Parameters
    ----------
    path : str or Path, optional
        File in the params.toml schema (docs/formats.md).

    Returns
    -------
    VehicleParams

    Raises
    ------
    ValueError
        If the file is missing, is not TOML, or a key is missing, mis-shaped or has a wrong sign;
        the message names the file and the key.
    """
    path = Path(path) if path is not None else default_params_path()
    d = read_toml(path, f"parameter file {str(path)!r}")
    return dataclasses.replace(params_from_dict(d, where=str(path)), source_path=str(path))


def save_params(params, path):
    """Write `params` to `path` in the params.toml schema, atomically. Round-trips exactly."""
    d = params.to_dict()
    text = tomli_w.dumps({k: v for k, v in d.items() if v is not None and v != {}})
    atomic_write_text(path, text)
