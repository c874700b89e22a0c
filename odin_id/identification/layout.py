"""The unknowns of the fit: parameter groups, their layout in one vector, the control basis.

The standard call::

    lay = parameter_layout(params, free=["cb", "thrusters"], fix=["thrusters.h1"])
    lay.names, lay.free, lay.theta0        # candidate unknowns, which are fitted, start values
    M = control_basis(volts, params)       # u = M @ newtons (exact: PL maps and TCMs are linear)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.params import MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, THRUSTER_NAMES
from odin_id.thrusters import pl_basis

__all__ = ["PARAM_GROUPS", "parameter_layout", "control_basis", "zoh_index"]

_MODEL_GROUPS = {
    "drag_lin": ("drag_lin_1", "drag_lin_2", "drag_lin_3"),
    "drag_cubic": ("drag_cubic_1", "drag_cubic_2", "drag_cubic_3"),
    "rot_drag_lin": ("rot_drag_lin_1", "rot_drag_lin_2", "rot_drag_lin_3"),
    "rot_drag_cubic": ("rot_drag_cubic_1", "rot_drag_cubic_2", "rot_drag_cubic_3"),
    "cb": ("xB", "yB", "zB"),
}
PARAM_GROUPS = tuple(_MODEL_GROUPS) + ("thrusters",) + tuple(f"thrusters.{n}" for n in THRUSTER_NAMES)
"""Groups for ``free``/``fix``: the model groups, all thruster maps, or one thruster's map."""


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

    @property
    def theta0(self):
        return np.array(
            [self.p0[m] if m >= 0 else self.n0[k] for m, k in zip(self.model_idx, self.newton_idx)]
        )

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
        Groups to fit (default: all of PARAM_GROUPS).
    fix : sequence of str
        Groups to keep at their value (applied after `free`).
    """
    for g in list(free or ()) + list(fix):
        if g not in PARAM_GROUPS:
            raise ValueError(f"unknown parameter group {g!r} (valid: {', '.join(PARAM_GROUPS)})")
    free_set = set(free) if free else set(PARAM_GROUPS)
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
    return _Layout(
        tuple(names),
        tuple(units),
        tuple(groups),
        np.array(mi),
        np.array(ni),
        np.array(fr),
        params.to_vector(),
        np.concatenate(params.thruster_newtons),
    )


def control_basis(volts, params):
    """Matrix M (n, 6, n_newtons) with six DOF control u = M @ newtons for voltages `volts` (n, 8).

    The PL maps are linear in their thrust values (hat basis, ``odin_id.thrusters.pl_basis``) and
    the TCMs are linear in the thrusts, so this is exact.
    """
    volts = np.atleast_2d(np.asarray(volts, float))
    sizes = [len(t.volts) for t in params.thrusters]
    M = np.zeros((volts.shape[0], 6, sum(sizes)))
    th, tv = np.array(params.tcm_h), np.array(params.tcm_v)
    rows_h, rows_v = (0, 1, 5), (2, 3, 4)
    k = 0
    for i, t in enumerate(params.thrusters):
        basis = np.stack(pl_basis(volts[:, i], t.volts), axis=1)  # (n, n_i)
        col = th[:, i] if i < 4 else tv[:, i - 4]
        rows = rows_h if i < 4 else rows_v
        for r, c in zip(rows, col):
            M[:, r, k : k + sizes[i]] = c * basis
        k += sizes[i]
    return M


def zoh_index(t_cmd, t):
    """Index of the command (times `t_cmd`) in force at each time `t` (zero-order hold)."""
    return np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, t_cmd.size - 1)
