"""The truth vehicle of a synthetic run: perturbed Table 2, unmodelled tether drag, the 33 Hz loop.

The standard call::

    truth_params = perturb_params(load_params(), rng)           # a "true" vehicle near Table 2
    truth = simulate_truth(commander, truth_params, x0, 30.0)   # TruthRun: 100 Hz states, 33 Hz volts

The foundation model (odin_id.model, through odin_id.simulation) with the "true" parameters. The
commanded voltages are held for each 30 ms control period (33 Hz) and pass through the TRUE thruster
maps. The unmodelled tether drag is an extra body-frame force added to the control of each period,
evaluated from the state at the start of the period (zero-order hold at 33 Hz):
``F_pool = -c (vx, vy, 0)``, rotated into the body frame; it adds no torque.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from odin_id.controls import sampled_control
from odin_id.model import body_to_pool
from odin_id.simulation import simulate
from odin_id.thrusters import control_from_volts

__all__ = [
    "TruthPerturbation",
    "perturb_params",
    "TetherDrag",
    "TruthRun",
    "control_periods",
    "simulate_truth",
]


@dataclass(frozen=True)
class TruthPerturbation:
    """Relative/absolute sizes of the default truth perturbation of Table 2 (all uniform, seeded).

    Attributes
    ----------
    drag_rel : float, default 0.15
        Each of the 12 drag coefficients scaled by U(1 - d, 1 + d).
    cb_abs_m : (float, float, float), default (0.0006, 0.0006, 0.0015)
        xB, yB, zB shifted by U(-a, a) [m].
    thruster_rel : float, default 0.10
        Each non-zero thrust value of each PL map scaled by U(1 - d, 1 + d), kept monotonic.
    """

    drag_rel: float = 0.15
    cb_abs_m: tuple = (0.0006, 0.0006, 0.0015)
    thruster_rel: float = 0.10

    def to_dict(self):
        return dataclasses.asdict(self)


def perturb_params(params, rng, spec=TruthPerturbation()):
    """A "true" vehicle: `params` with drag, CB and thruster maps perturbed (see TruthPerturbation)."""

    def scale(v):
        return tuple(float(a * rng.uniform(1 - spec.drag_rel, 1 + spec.drag_rel)) for a in v)

    cb = tuple(float(c + rng.uniform(-a, a)) for c, a in zip(params.cb_m, spec.cb_abs_m))
    newtons = []
    for tm in params.thrusters:
        n = np.array(tm.newtons, dtype=float)
        n = n * rng.uniform(1 - spec.thruster_rel, 1 + spec.thruster_rel, n.size)
        # keep the map non-decreasing through zero: negative side increasing, positive side increasing
        n = np.maximum.accumulate(n)
        newtons.append(n)
    p = params.replace(
        drag_lin=scale(params.drag_lin),
        drag_cubic=scale(params.drag_cubic),
        rot_drag_lin=scale(params.rot_drag_lin),
        rot_drag_cubic=scale(params.rot_drag_cubic),
        cb_m=cb,
    )
    p = p.with_thruster_newtons(newtons)
    return p.replace(name="synthetic-truth", description=f"{params.name} perturbed by {spec.to_dict()}")


@dataclass(frozen=True)
class TetherDrag:
    """Unmodelled tether drag: horizontal force -c (vx, vy) in the pool frame [N], c in [N s/m]."""

    coefficient_N_s_per_m: float = 1.5

    def body_force(self, x):
        if self.coefficient_N_s_per_m == 0:
            return np.zeros(3)
        R = body_to_pool(x)
        v = R @ x[6:9]
        return R.T @ np.array([-self.coefficient_N_s_per_m * v[0], -self.coefficient_N_s_per_m * v[1], 0.0])


def control_periods(seconds, period_s, rate_hz):
    """(truth samples per control period, control periods in `seconds`) of a closed-loop truth run."""
    per = int(round(period_s * rate_hz))
    if per < 1 or abs(per / rate_hz - period_s) > 1e-12:
        raise ValueError(f"`period_s` ({period_s}) must be a whole number of truth samples at {rate_hz} Hz")
    n_per = int(np.floor(seconds / period_s + 1e-9))
    if n_per < 1:
        raise ValueError(f"`seconds` must cover at least one control period, got {seconds}")
    return per, n_per


@dataclass(frozen=True)
class TruthRun:
    """Truth of a run: states at 100 Hz and the commanded voltages at 33 Hz (both vehicle clock).

    ``thrust`` (n, 8): each thruster's thrust at the times `t` [N], given by the mismatched truth
    (odin_id.synthesis.mismatch); None from :func:`simulate_truth`.
    """

    t: np.ndarray
    x: np.ndarray
    command_t: np.ndarray
    volts: np.ndarray
    thrust: np.ndarray = None


def simulate_truth(
    commander, truth_params, x0, seconds, tether=TetherDrag(), period_s=0.03, rate_hz=100, progress=None
):
    """Closed-loop truth: every `period_s` the commander sees the true state and commands voltages.

    Parameters
    ----------
    commander : callable (t, x) -> volts (8,)
    truth_params : VehicleParams
        The true vehicle (its thruster maps turn the commanded voltages into thrust).
    x0 : array_like, shape (12,)
        Initial state (pool frame).
    seconds : float
        Duration [s].
    tether : TetherDrag
    period_s : float, default 0.03
        Control period [s]; must be a whole number of output samples.
    rate_hz : float, default 100
        Output rate of the truth states [Hz].
    progress : callable(int), optional
        Called with the number of periods done.

    Returns
    -------
    TruthRun
    """
    per, n_per = control_periods(seconds, period_s, rate_hz)
    t_out = np.arange(n_per * per + 1) / rate_hz
    xs = np.empty((t_out.size, 12))
    x = np.asarray(x0, dtype=float).copy()
    xs[0] = x
    volts = np.empty((n_per, 8))
    for k in range(n_per):
        i0, i1 = k * per, (k + 1) * per
        t0, t1 = t_out[i0], t_out[i1]
        v = np.round(np.asarray(commander(t0, x), dtype=float), 3)
        volts[k] = v
        u = control_from_volts(v, truth_params)
        u[:3] += tether.body_force(x)
        res = simulate(
            sampled_control([t0, t1], [u, u]),
            truth_params,
            x0=x,
            t_eval=t_out[i0 : i1 + 1],
            rtol=1e-9,
            atol=1e-11,
        )
        xs[i0 : i1 + 1] = res.x
        x = res.x[-1].copy()
        if progress is not None:
            progress(k + 1)
    return TruthRun(t_out, xs, t_out[: n_per * per : per].copy(), volts)
