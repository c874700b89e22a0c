"""plan.json: the prescribed plan, read and written in format ``odin-plan/1`` (docs/formats.md).

The standard calls::

    plan = read_plan("plan.json")          # validated; errors name the file and the key
    sig = plan.control_signal()            # odin_id.controls.ControlSignal (ramps included)
    write_plan(plan, "out/plan.json")      # atomic

Only this module touches the plan file format.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odin_id.controls import arcs_control, sampled_control
from odin_id.fileio import atomic_write_text
from odin_id.stage_warnings import unknown_key_warnings

__all__ = [
    "Plan",
    "Arc",
    "read_plan",
    "write_plan",
    "plan_to_json",
    "plan_from_dict",
    "check_plan_controls",
    "PLAN_FORMAT",
    "PLAN_KEYS",
]

PLAN_FORMAT = "odin-plan/1"


@dataclass(frozen=True)
class Arc:
    """One arc: the six DOF control [N, N m] held for `duration_s` [s]."""

    duration_s: float
    control: tuple


@dataclass(frozen=True)
class Plan:
    """A prescribed plan (docs/formats.md, plan.json).

    Attributes
    ----------
    method : str
        "stpp", "nlp", "pure", ... (free text for hand-made plans).
    start, target : tuple of 12 float
        Start (at rest) and target states.
    arcs : tuple of Arc
        Piecewise-constant controls; empty for sampled plans.
    ramp_s : float
        Ramp time at each change of control [s].
    samples : dict or None
        ``{"t_s": [...], "control": [[6], ...]}`` for methods that are not piecewise constant.
    final_time_s : float
        Sum of the durations (or the last sample time).
    warnings : tuple of dict
        ``unknown-key`` warnings of the file it was read from (:func:`odin_id.stage_warnings.stage_warning`),
        for the reading stage's JSON; not written back.
    """

    method: str
    start: tuple
    target: tuple
    arcs: tuple = ()
    ramp_s: float = 0.0
    switches: int = None
    samples: dict = None
    params: dict = field(default_factory=dict)
    solver: dict = field(default_factory=dict)
    check: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  # unknown keys, kept on write
    warnings: tuple = field(default=(), compare=False)

    @property
    def final_time_s(self):
        if self.arcs:
            return float(sum(a.duration_s for a in self.arcs))
        return float(self.samples["t_s"][-1])

    def control_signal(self):
        """The plan's six DOF control as a ControlSignal (formats.md semantics)."""
        if self.arcs:
            return arcs_control(
                [a.duration_s for a in self.arcs], [a.control for a in self.arcs], self.ramp_s
            )
        return sampled_control(self.samples["t_s"], self.samples["control"])

    def to_dict(self):
        d = {"format": PLAN_FORMAT, "method": self.method}
        if self.switches is not None:
            d["switches"] = int(self.switches)
        d.update(
            {
                "start": list(self.start),
                "target": list(self.target),
                "final_time_s": self.final_time_s,
                "ramp_s": self.ramp_s,
                "arcs": [{"duration_s": a.duration_s, "control": list(a.control)} for a in self.arcs],
            }
        )
        if self.samples is not None:
            d["samples"] = {
                "t_s": list(map(float, self.samples["t_s"])),
                "control": [list(map(float, c)) for c in self.samples["control"]],
            }
        d.update({"params": self.params, "solver": self.solver, "check": self.check})
        for k, v in self.extra.items():
            d.setdefault(k, v)
        return d

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


PLAN_KEYS = (
    "format",
    "method",
    "switches",
    "start",
    "target",
    "final_time_s",
    "ramp_s",
    "arcs",
    "samples",
    "params",
    "solver",
    "check",
)
"""The top-level keys of plan.json (docs/formats.md); others are kept on write, with an unknown-key warning."""
_ARC_KEYS = ("duration_s", "control")
_SAMPLE_KEYS = ("t_s", "control")
CONTROL_TOLERANCE = 1e-6
"""Relative slack [of the bound's size] within which a plan's control may exceed the control box (an
optimiser's solution lies on its bounds up to rounding)."""


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(v):
    """True when `v` is a number or (nested) lists of numbers only (no bools, strings or tables)."""
    if isinstance(v, list):
        return all(_numbers(x) for x in v)
    return _is_number(v)


_TABLE_FORM = {
    "params": '{"source": "table2", "sha256": "..."}',
    "solver": '{"wall_s": 1.9, "starts": 8, "status": "optimal"}',
    "check": '{"final_state_error": 1e-7, "integrator": "DOP853"}',
}


def _table(d, key, where):
    v = d.get(key)
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise ValueError(f"{where}: key `{key}` must be a JSON object ({_TABLE_FORM[key]}), got {v!r}")
    return dict(v)


def _vec(d, key, n, where):
    v = d.get(key)
    if v is None:
        raise ValueError(f"{where}: missing key `{key}` (expected a list of {n} numbers)")
    if not isinstance(v, list) or not _numbers(v):
        raise ValueError(f"{where}: key `{key}` must be a list of {n} numbers, got {v!r}")
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: key `{key}` must be a list of {n} numbers") from None
    if a.shape != (n,):
        raise ValueError(f"{where}: key `{key}` must be a list of {n} numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: key `{key}` contains NaN or infinite values")
    return tuple(map(float, a))


def plan_from_dict(d, where="<plan>"):
    """Validate a plan.json-shaped dict and build a :class:`Plan`."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: a plan must be a JSON object")
    fmt = d.get("format")
    if fmt != PLAN_FORMAT:
        raise ValueError(f"{where}: key `format` must be {PLAN_FORMAT!r}, got {fmt!r}")
    start = _vec(d, "start", 12, where)
    target = _vec(d, "target", 12, where)
    if not isinstance(d.get("method", ""), str):
        raise ValueError(f"{where}: key `method` must be a string, got {d['method']!r}")
    ramp = d.get("ramp_s", 0.0)
    if not _is_number(ramp) or not math.isfinite(ramp) or ramp < 0:
        raise ValueError(f"{where}: key `ramp_s` must be a number >= 0, got {ramp!r}")
    arcs_in = d.get("arcs", [])
    if not isinstance(arcs_in, list):
        raise ValueError(f"{where}: key `arcs` must be a list of {{duration_s, control}} objects")
    arcs = []
    for k, a in enumerate(arcs_in):
        w = f"{where}: arcs[{k}]"
        if not isinstance(a, dict):
            raise ValueError(f"{w} must be an object with `duration_s` and `control`")
        dur = a.get("duration_s")
        if not isinstance(dur, (int, float)) or isinstance(dur, bool) or not math.isfinite(dur) or dur <= 0:
            raise ValueError(f"{w}.duration_s must be a number > 0 [s], got {dur!r}")
        arcs.append(Arc(float(dur), _vec(a, "control", 6, w)))
    samples = d.get("samples")
    if not arcs:
        if not isinstance(samples, dict):
            raise ValueError(f"{where}: a plan needs `arcs` or `samples` ({{t_s, control}})")
        for k in _SAMPLE_KEYS:
            if not isinstance(samples.get(k, []), list) or not _numbers(samples.get(k, [])):
                raise ValueError(f"{where}: `samples.{k}` must be a list of numbers (lists of 6 for control)")
        try:
            t = np.asarray(samples.get("t_s", []), dtype=float)
            c = np.asarray(samples.get("control", []), dtype=float)
        except ValueError:  # ragged lists
            raise ValueError(f"{where}: `samples.control` must be n lists of 6 numbers") from None
        if t.ndim != 1 or t.size < 2 or c.shape != (t.size, 6):
            raise ValueError(
                f"{where}: `samples` needs `t_s` (n >= 2) and `control` of shape (n, 6), "
                f"got {t.shape} and {c.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(c))):
            raise ValueError(f"{where}: `samples` contains NaN or infinite values")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{where}: `samples.t_s` must be strictly increasing")
        samples = {"t_s": t.tolist(), "control": c.tolist()}
    if ramp > 0 and arcs:
        short = [k for k, a in enumerate(arcs) if a.duration_s < ramp - 1e-12]
        if short:
            raise ValueError(
                f"{where}: arcs[{short[0]}].duration_s = {arcs[short[0]].duration_s} is shorter "
                f"than ramp_s = {ramp}"
            )
    stated = d.get("final_time_s")
    if stated is not None and (not _is_number(stated) or not math.isfinite(stated)):
        raise ValueError(f"{where}: key `final_time_s` must be a number [s], got {stated!r}")
    if arcs and stated is not None:
        total = sum(a.duration_s for a in arcs)
        if abs(stated - total) > 1e-6 * max(1.0, total):
            raise ValueError(
                f"{where}: `final_time_s` = {stated} differs from the sum of arc durations ({total:.9g} s)"
            )
    sw = d.get("switches")
    if sw is not None and (not isinstance(sw, int) or isinstance(sw, bool) or sw < 0):
        raise ValueError(f"{where}: key `switches` must be a whole number >= 0 (STPP switchings), got {sw!r}")
    warnings = unknown_key_warnings(d, PLAN_KEYS, where, fate="is kept but not used")
    for k, a in enumerate(arcs_in):
        warnings += unknown_key_warnings(a, _ARC_KEYS, where, f"arcs[{k}].", fate="is kept but not used")
    if isinstance(d.get("samples"), dict):
        warnings += unknown_key_warnings(
            d["samples"], _SAMPLE_KEYS, where, "samples.", fate="is kept but not used"
        )
    return Plan(
        method=str(d.get("method", "unknown")),
        start=start,
        target=target,
        arcs=tuple(arcs),
        ramp_s=float(ramp),
        switches=sw,
        samples=samples if not arcs else None,
        params=_table(d, "params", where),
        solver=_table(d, "solver", where),
        check=_table(d, "check", where),
        extra={k: v for k, v in d.items() if k not in PLAN_KEYS},
        warnings=tuple(warnings),
    )


def check_plan_controls(plan, params, where="<plan>"):
    """Raise ValueError if a control of `plan` lies outside the vehicle's control box.

    Parameters
    ----------
    plan : Plan
    params : VehicleParams
        Its ``control_bounds`` (params.toml ``control_min`` / ``control_max``) are the box.
    where : str
        The plan file, for the message.

    Raises
    ------
    ValueError
        Naming the arc (or sample), the control component and the box, for the first control outside it
        by more than :data:`CONTROL_TOLERANCE` of the box's size.
    """
    lo, hi = (np.asarray(b, float) for b in params.control_bounds)
    slack = CONTROL_TOLERANCE * np.maximum(hi - lo, 1.0)
    if plan.arcs:
        rows, name = np.array([a.control for a in plan.arcs], float), "arcs[{k}].control[{j}]"
    else:
        rows, name = np.asarray(plan.samples["control"], float), "samples.control[{k}][{j}]"
    bad = (rows < lo - slack) | (rows > hi + slack)
    if np.any(bad):
        k, j = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{where}: `{name.format(k=k, j=j)}` = {rows[k, j]:.6g} is outside the control box "
            f"[{lo[j]:.6g}, {hi[j]:.6g}] of the vehicle parameters {params.name!r} "
            "(params.toml control_min / control_max)"
        )


def read_plan(path, params=None):
    """Read and validate plan.json at `path`.

    Parameters
    ----------
    path : str or Path
    params : VehicleParams, optional
        When given, the plan's controls must lie in its control box (:func:`check_plan_controls`).

    Returns
    -------
    Plan
        Its ``warnings`` hold an ``unknown-key`` warning per key the format does not know.

    Raises
    ------
    ValueError
        If the file is missing, not JSON, or does not follow ``odin-plan/1``, or (with `params`) has a
        control outside the box; the message names the file and the offending key.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"plan file {str(path)!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    except FileNotFoundError:
        raise ValueError(f"plan file {str(path)!r} not found") from None
    except IsADirectoryError:
        raise ValueError(f"plan file {str(path)!r} is a folder, expected a plan.json file") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"plan file {str(path)!r} is not valid JSON: {exc}") from None
    plan = plan_from_dict(d, where=str(path))
    if params is not None:
        check_plan_controls(plan, params, str(path))
    return plan


def plan_to_json(plan):
    """The plan as JSON text: indented, with each list of numbers on one line."""
    text = json.dumps(plan.to_dict(), indent=2)
    return re.sub(
        r"\[\s*([-+0-9.eE,\s]*?)\s*\]",
        lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",") if v.strip()) + "]",
        text,
    )


def write_plan(plan, path):
    """Write `plan` to `path` as JSON (odin-plan/1), atomically."""
    atomic_write_text(path, plan_to_json(plan) + "\n")
