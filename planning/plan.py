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

__all__ = ["Plan", "Arc", "read_plan", "write_plan", "plan_to_json", "plan_from_dict", "PLAN_FORMAT"]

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


def _vec(d, key, n, where):
    v = d.get(key)
    if v is None:
        raise ValueError(f"{where}: missing key `{key}` (expected a list of {n} numbers)")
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
    ramp = d.get("ramp_s", 0.0)
    if not isinstance(ramp, (int, float)) or not math.isfinite(ramp) or ramp < 0:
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
        t = np.asarray(samples.get("t_s", []), dtype=float)
        c = np.asarray(samples.get("control", []), dtype=float)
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
    if arcs and isinstance(stated, (int, float)):
        total = sum(a.duration_s for a in arcs)
        if abs(stated - total) > 1e-6 * max(1.0, total):
            raise ValueError(
                f"{where}: `final_time_s` = {stated} differs from the sum of arc durations ({total:.9g} s)"
            )
    known = {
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
    }
    sw = d.get("switches")
    return Plan(
        method=str(d.get("method", "unknown")),
        start=start,
        target=target,
        arcs=tuple(arcs),
        ramp_s=float(ramp),
        switches=None if sw is None else int(sw),
        samples=samples if not arcs else None,
        params=dict(d.get("params") or {}),
        solver=dict(d.get("solver") or {}),
        check=dict(d.get("check") or {}),
        extra={k: v for k, v in d.items() if k not in known},
    )


def read_plan(path):
    """Read and validate plan.json at `path`.

    Raises
    ------
    ValueError
        If the file is missing, not JSON, or does not follow ``odin-plan/1``; the message names
        the file and the offending key.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"plan file {str(path)!r} not found") from None
    except IsADirectoryError:
        raise ValueError(f"plan file {str(path)!r} is a folder, expected a plan.json file") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"plan file {str(path)!r} is not valid JSON: {exc}") from None
    return plan_from_dict(d, where=str(path))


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
