"""The unknowns of the fit: parameter groups, their layout in one vector, the control basis.

The standard call::

    lay = parameter_layout(params, free=["cb", "thrusters"], fix=["thrusters.h1"])
    lay.names, lay.free, lay.theta0        # candidate unknowns, which are fitted, start values
    M = control_basis(volts, params)       # u = M @ newtons (exact: PL maps and TCMs are linear)
    p2 = reknot_params(params, thruster_knots("auto", params, [(t_cmd, volts)]))   # knots from the data

Thruster knots (``odin fit --thruster-knots``): ``None`` keeps the params file's knots; ``"auto"`` places
them where the runs have commands (:func:`auto_knots`); a list ``"-4,-2,-0.5,0.5,2,4"`` gives them for every
thruster; ``"h=-4,-2,-0.5,0.5,2,4;v1=auto"`` per thruster (a name h1..v4, or h / v for a group; thrusters
not named keep theirs). In a list, the innermost negative and positive knots are the dead band's edges: they
set the starting dead band (the mean of their magnitudes) and move with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.params import MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, THRUSTER_NAMES
from odin_id.thrusters import lag_filter, map_deadband, pl_basis, resample_map

__all__ = [
    "PARAM_GROUPS",
    "DEFAULT_GROUPS",
    "OPTIONAL_GROUPS",
    "CURRENT_NAMES",
    "parameter_layout",
    "control_basis",
    "zoh_index",
    "thruster_knots",
    "auto_knots",
    "reknot_params",
    "deadband_knots",
    "voltage_coverage",
    "AUTO_KNOTS_PER_SIDE",
    "KNOT_MIN_SPACING_V",
    "KNOT_MIN_DWELL_S",
]

AUTO_KNOTS_PER_SIDE = 3
"""Knots beyond the dead band on each side from `auto` (Table 2 has 3: 2, 3.5, 5 V)."""
KNOT_MIN_SPACING_V = 0.4
"""Automatic knots closer than this [V] to each other or to the dead band's edge are merged / dropped."""
KNOT_MIN_DWELL_S = 1.0
"""The outermost automatic knot has at least this much command time [s] at or beyond it."""
_LEVEL_BIN_V = 0.05  # commanded voltages are binned to this [V] ...
_LEVEL_DWELL_S = 0.25  # ... and a bin held this long in total [s] is a level the excitation has

_MODEL_GROUPS = {
    "drag_lin": ("drag_lin_1", "drag_lin_2", "drag_lin_3"),
    "drag_cubic": ("drag_cubic_1", "drag_cubic_2", "drag_cubic_3"),
    "rot_drag_lin": ("rot_drag_lin_1", "rot_drag_lin_2", "rot_drag_lin_3"),
    "rot_drag_cubic": ("rot_drag_cubic_1", "rot_drag_cubic_2", "rot_drag_cubic_3"),
    "cb": ("xB", "yB", "zB"),
    "added_mass": ("Mf_1", "Mf_2", "Mf_3"),
}
CURRENT_NAMES = ("current_x", "current_y")
"""The pool current's candidates: its pool-frame components cx, cy [m/s] (group ``current``)."""
PARAM_GROUPS = (
    tuple(_MODEL_GROUPS) + ("current", "thrusters") + tuple(f"thrusters.{n}" for n in THRUSTER_NAMES)
)
"""Groups for ``free``/``fix``: the model groups, the pool current, all thruster maps, or one thruster's map."""
OPTIONAL_GROUPS = ()
"""Groups fitted only when named in ``free`` (none at present; the added masses are fitted by default: with
the mass m and the trim fixed, a 90 s excitation determines them to ~1.5 %, docs/identification.md)."""
DEFAULT_GROUPS = tuple(g for g in PARAM_GROUPS if g not in OPTIONAL_GROUPS)
"""The groups fitted by default (``free=None``)."""


@dataclass(frozen=True)
class _Layout:
    names: tuple
    units: tuple
    groups: tuple
    model_idx: np.ndarray  # for each candidate: index into p (27) or -1
    newton_idx: np.ndarray  # for each candidate: index into concatenated newtons or -1
    free: np.ndarray  # bool per candidate
    p0: np.ndarray  # (27,)
    n0: np.ndarray  # (n_newtons,)
    current_idx: np.ndarray = None  # for each candidate: index into the current (cx, cy) or -1

    @property
    def theta0(self):
        return np.array(
            [
                self.p0[m] if m >= 0 else (self.n0[k] if k >= 0 else 0.0)
                for m, k in zip(self.model_idx, self.newton_idx)
            ]
        )

    def current(self, theta):
        """The pool current (cx, cy) [m/s] from candidate values `theta` (all candidates)."""
        c = np.zeros(2)
        ci = self.current_idx >= 0
        c[self.current_idx[ci]] = theta[ci]
        return c

    def split(self, theta):
        """Full p (27) and newtons vectors from candidate values `theta` (all candidates)."""
        p, n = self.p0.copy(), self.n0.copy()
        mi, ni = self.model_idx >= 0, self.newton_idx >= 0
        p[self.model_idx[mi]] = theta[mi]
        n[self.newton_idx[ni]] = theta[ni]
        return p, n


def parameter_layout(params, free=None, fix=()):
    """The candidate unknowns of `params` and which are free.

    Parameters
    ----------
    params : VehicleParams
    free : sequence of str, optional
        Groups to fit (default: DEFAULT_GROUPS, every group but the OPTIONAL_GROUPS).
    fix : sequence of str
        Groups to keep at their value (applied after `free`).

    The candidates are the model groups (in ``_MODEL_GROUPS`` order), the map points, then the current
    (``CURRENT_NAMES``, starting at 0 m/s: a property of the pool day, not of the vehicle).
    """
    for g in list(free or ()) + list(fix):
        if g not in PARAM_GROUPS:
            raise ValueError(f"unknown parameter group {g!r} (valid: {', '.join(PARAM_GROUPS)})")
    free_set = set(free) if free else set(DEFAULT_GROUPS)
    if "thrusters" in free_set:
        free_set |= {f"thrusters.{n}" for n in THRUSTER_NAMES}
    for g in fix:
        free_set.discard(g)
        if g == "thrusters":
            free_set -= {f"thrusters.{n}" for n in THRUSTER_NAMES}
    names, units, groups, mi, ni, fr = [], [], [], [], [], []
    for g, members in _MODEL_GROUPS.items():
        for m in members:
            k = MODEL_PARAM_NAMES.index(m)
            names.append(m)
            units.append(MODEL_PARAM_UNITS[k])
            groups.append(g)
            mi.append(k)
            ni.append(-1)
            fr.append(g in free_set)
    k = 0
    for t in params.thrusters:
        for v in t.volts:
            names.append(f"{t.name}@{v:+g}V")
            units.append("N")
            groups.append(f"thrusters.{t.name}")
            mi.append(-1)
            ni.append(k)
            fr.append(f"thrusters.{t.name}" in free_set)
            k += 1
    ci = [-1] * len(names)
    for j, n in enumerate(CURRENT_NAMES):
        names.append(n)
        units.append("m/s")
        groups.append("current")
        mi.append(-1)
        ni.append(-1)
        ci.append(j)
        fr.append("current" in free_set)
    return _Layout(
        tuple(names),
        tuple(units),
        tuple(groups),
        np.array(mi),
        np.array(ni),
        np.array(fr),
        params.to_vector(),
        np.concatenate(params.thruster_newtons),
        np.array(ci),
    )


def control_basis(volts, params, h=None, at="mean"):
    """Matrix M (n, 6, n_newtons) with six DOF control u = M @ newtons for voltages `volts` (n, 8).

    The PL maps are linear in their thrust values (hat basis, ``odin_id.thrusters.pl_basis``) and
    the TCMs are linear in the thrusts, so this is exact. With thruster lag (``ThrusterMap.lag_s``) and
    the hold times `h` (n,) [s] of the commands, each thruster's hat basis is lagged through its
    first-order filter (:func:`odin_id.thrusters.lag_filter`, exact for zero-order-hold commands; at rest
    at the first command): `at` = "mean" gives its mean over each step (the constant control of one
    integration step), "start" its value at each step's start. Without `h` the lag is ignored.
    """
    volts = np.atleast_2d(np.asarray(volts, float))
    sizes = [len(t.volts) for t in params.thrusters]
    M = np.zeros((volts.shape[0], 6, sum(sizes)))
    th, tv = np.array(params.tcm_h), np.array(params.tcm_v)
    rows_h, rows_v = (0, 1, 5), (2, 3, 4)
    k = 0
    for i, t in enumerate(params.thrusters):
        basis = np.stack(pl_basis(volts[:, i], t.volts), axis=1)  # (n, n_i)
        if h is not None and t.tau_s > 0:
            start, mean = lag_filter(basis, h, t.tau_s)
            basis = mean if at == "mean" else start[:-1]
        col = th[:, i] if i < 4 else tv[:, i - 4]
        rows = rows_h if i < 4 else rows_v
        for r, c in zip(rows, col):
            M[:, r, k : k + sizes[i]] = c * basis
        k += sizes[i]
    return M


def zoh_index(t_cmd, t):
    """Index of the command (times `t_cmd`) in force at each time `t` (zero-order hold)."""
    return np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, t_cmd.size - 1)


def _commands_dt(t_cmd):
    """How long each command was held [s] (the last one: the median period)."""
    t = np.asarray(t_cmd, float)
    dt = np.diff(t)
    return np.append(dt, np.median(dt) if dt.size else 0.0)


def auto_knots(tmap, commands, per_side=AUTO_KNOTS_PER_SIDE):
    """Knots beyond the dead band for one thruster, placed where the runs have commands.

    On each side of the dead band d (the map's, :func:`odin_id.thrusters.map_deadband`): the commanded
    voltages beyond d, in 0.05 V bins, that were held for 0.25 s or more in all are the excitation's levels;
    the knots are the quantiles (k - 1/2) / (per_side - 1/2) (k = 1 .. per_side - 1) of those levels (each
    counted once) and the highest commanded voltage (no command lies beyond the last fitted knot); knots
    closer than KNOT_MIN_SPACING_V are merged (the
    outer one kept) and rounded to 0.01 V. The params file's end knot stays when it lies further out (its
    thrust is then held where the runs do not reach it: the map keeps its range; within KNOT_MIN_SPACING_V
    of the highest command it replaces it). A side with less than
    KNOT_MIN_DWELL_S of commands keeps the params file's knots.

    Parameters
    ----------
    tmap : ThrusterMap
    commands : list of (voltages (n,), hold times (n,) [s])
        The thruster's commands in each run.

    Returns
    -------
    ndarray: knots beyond the dead band, increasing [V] (the edges +-d not included).
    """
    d = map_deadband(tmap)
    v = np.concatenate([c[0] for c in commands]) if commands else np.zeros(0)
    w = np.concatenate([c[1] for c in commands]) if commands else np.zeros(0)
    old = np.asarray(tmap.volts, float)
    out = []
    for sgn in (-1.0, 1.0):
        sel = sgn * v > d
        old_side = np.sort(sgn * old[sgn * old > d])
        if w[sel].sum() < KNOT_MIN_DWELL_S:
            out.append(sgn * old_side)
            continue
        # the commanded levels (0.05 V bins) held long enough, each counted once: a long push at one
        # voltage does not pull every knot onto it
        bins = np.round(sgn * v[sel] / _LEVEL_BIN_V).astype(int)
        levels, inv = np.unique(bins, return_inverse=True)
        dwell = np.bincount(inv, weights=w[sel])
        held = dwell >= _LEVEL_DWELL_S
        lv = levels[held] * _LEVEL_BIN_V
        if lv.size == 0:
            out.append(sgn * old_side)
            continue
        top = float(np.ceil(np.max(sgn * v[sel]) * 100 - 1e-9) / 100)  # no command beyond the last knot
        qs = [
            float(np.quantile(lv, (k - 0.5) / (per_side - 0.5), method="nearest")) for k in range(1, per_side)
        ]
        kept = [top]
        for q in sorted(qs, reverse=True):
            q = round(q, 2)
            if kept[-1] - q >= KNOT_MIN_SPACING_V and q - d >= KNOT_MIN_SPACING_V:
                kept.append(q)
        if old_side.size and old_side[-1] > kept[0]:  # the map keeps its range
            if old_side[-1] - kept[0] >= KNOT_MIN_SPACING_V:
                kept.insert(0, float(old_side[-1]))
            else:
                kept[0] = float(old_side[-1])
        out.append(sgn * np.array(kept))
    return np.sort(np.concatenate(out))


def _parse_list(text, where):
    try:
        k = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(
            f"{where}: expected `auto` or a comma-separated list of voltages, got {text!r}"
        ) from None
    k = np.array(k)
    if not np.all(np.isfinite(k)) or np.any(np.diff(k) <= 0):
        raise ValueError(f"{where}: the knots must be finite and strictly increasing, got {text!r}")
    neg, pos = k[k < 0], k[k > 0]
    if neg.size < 2 or pos.size < 2:
        raise ValueError(
            f"{where}: needs at least two negative and two positive knots (the innermost pair is the dead "
            f"band's edges), got {text!r}"
        )
    d = 0.5 * (abs(neg[-1]) + pos[0])
    return np.concatenate([neg[:-1], pos[1:]]), d


def thruster_knots(spec, params, commands):
    """The knots each thruster's map gets from a ``--thruster-knots`` spec (see the module docstring).

    Parameters
    ----------
    spec : str or None
        None: the params file's knots; "auto"; a list; or per thruster ``NAME=auto|LIST;...``.
    params : VehicleParams
    commands : list of (t_cmd (n,), volts (n, 8))
        The runs' thruster commands.

    Returns
    -------
    list of 8 entries, each None (keep the map) or (knots beyond the dead band, starting dead band [V]).

    Raises
    ------
    ValueError
        A malformed spec, naming `--thruster-knots` and what was expected.
    """
    if spec is None:
        return [None] * 8
    where = "--thruster-knots"
    text = str(spec).strip()
    if "=" in text:
        entries = {}
        for part in text.split(";"):
            if not part.strip():
                continue
            name, _, val = part.partition("=")
            name = name.strip()
            group = {"h": THRUSTER_NAMES[:4], "v": THRUSTER_NAMES[4:]}.get(name, (name,))
            if any(n not in THRUSTER_NAMES for n in group):
                raise ValueError(
                    f"{where}: unknown thruster {name!r} (expected one of {', '.join(THRUSTER_NAMES)}, h or v)"
                )
            for n in group:
                entries[n] = val.strip()
    else:
        entries = {n: text for n in THRUSTER_NAMES}
    out = []
    for i, tmap in enumerate(params.thrusters):
        val = entries.get(tmap.name)
        if val is None:
            out.append(None)
        elif val == "auto":
            cmds = [(np.asarray(V, float)[:, i], _commands_dt(t)) for t, V in commands]
            out.append((auto_knots(tmap, cmds), map_deadband(tmap)))
        else:
            out.append(_parse_list(val, f"{where} ({tmap.name})" if "=" in text else where))
    return out


def reknot_params(params, knots, deadbands=None):
    """`params` with each map re-sampled on its new knots and dead band (:func:`odin_id.thrusters.resample_map`).

    Parameters
    ----------
    knots : list of 8 (knots, dead band) or None, as :func:`thruster_knots` returns
    deadbands : sequence of 8 float or None, optional
        Dead bands [V] overriding the starting ones (None entries: keep).
    """
    maps = []
    for i, (tmap, kd) in enumerate(zip(params.thrusters, knots, strict=True)):
        d = None if deadbands is None else deadbands[i]
        if kd is None and d is None:
            maps.append(tmap)
            continue
        k = np.asarray(tmap.volts, float) if kd is None else kd[0]
        d0 = map_deadband(tmap) if kd is None else kd[1]
        if kd is None:  # keep the knots, move the dead band's edges
            k = k[np.abs(k) > d0 + 1e-12]
        maps.append(resample_map(tmap, k, d0 if d is None else d))
    return params.replace(thrusters=tuple(maps), name=params.name, description=params.description)


def deadband_knots(params):
    """Bool mask over the concatenated thrust values: the knots inside or at the edge of each dead band.

    Maps with ``deadband_V``: the knots with ``|v| <= d``; maps without: the knots at 0 N (the zero run a
    monotonic map has between its dead-band edges).
    """
    out = []
    for t in params.thrusters:
        v, n = np.asarray(t.volts, float), np.asarray(t.newtons, float)
        if t.deadband_V is not None:
            out.append(np.abs(v) <= t.deadband_V * (1 + 1e-9))
        else:
            out.append(n == 0.0)
    return np.concatenate(out)


def voltage_coverage(commands):
    """Per thruster, the (lowest, highest) commanded voltage [V] over the runs: where the fitted map is
    data, not extrapolation. `commands`: list of (t_cmd, volts (n, 8))."""
    V = np.vstack([np.asarray(v, float) for _, v in commands])
    return {n: (float(V[:, i].min()), float(V[:, i].max())) for i, n in enumerate(THRUSTER_NAMES)}
