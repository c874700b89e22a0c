"""Control signals u(t): plan arcs with ramps, time samples, thruster-voltage logs.

Every tool evaluates the six DOF control through this module (simulator, planners, FMU tests,
vehicle schedules), so the semantics of docs/formats.md exist once:

- arcs run back to back from t = 0; arc k holds ``controls[k]`` for ``durations[k]``;
- with ramp r > 0, each change of control (from zero at t = 0 into arc 1, and from arc k to
  arc k+1) is a linear ramp that starts at the arc's start and reaches the arc's value after r
  seconds, inside that arc; every duration must be >= r;
- samples hold their value until the next sample time (zero-order hold);
- thruster voltages are held the same way and pass through the PL maps and the TCMs; a thruster with
  a lag (``lag_s`` = tau in its map) follows its held thrust through ``tau dg/dt = g(V) - g`` from rest at
  the first command: each command's interval is cut into pieces of at most tau / 10, exact at their
  ends (:func:`odin_id.thrusters.lag_times`) and linear between (0.2 % of the thrust step at most).

A signal is a :class:`ControlSignal`: pieces on which u is affine in t. Integrators step piece by
piece, so no step straddles a kink.

The standard call::

    sig = arcs_control([20.0, 8.0], [[8, 8, 25, 0, 0, 0], [-8, -8, -5, 0, 0, 0]], ramp_s=0.9)
    sig(3.0)          # u at t = 3 s, shape (6,)
    sig.t_end         # 28.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.thrusters import control_from_volts, lag_times, thrust_from_volts, thrusts_to_control

__all__ = ["ControlSignal", "arcs_control", "sampled_control", "thruster_voltage_control"]


@dataclass(frozen=True)
class ControlSignal:
    """Piecewise-affine six DOF control.

    Attributes
    ----------
    knots : ndarray, shape (n + 1,)
        Piece boundaries [s], strictly increasing, knots[0] = 0 for plans.
    u_start, u_end : ndarray, shape (n, 6)
        Control at the start and end of each piece; u is linear in t in between.
    """

    knots: np.ndarray
    u_start: np.ndarray
    u_end: np.ndarray

    def __post_init__(self):
        k = np.asarray(self.knots, dtype=float)
        if k.ndim != 1 or k.size < 2 or np.any(np.diff(k) <= 0):
            raise ValueError("control signal: knots must be a strictly increasing time vector")
        for name in ("u_start", "u_end"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (k.size - 1, 6):
                raise ValueError(f"control signal: `{name}` must have shape ({k.size - 1}, 6), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError("control contains NaN or infinite values")
            object.__setattr__(self, name, a)
        object.__setattr__(self, "knots", k)

    @property
    def t_end(self):
        """Time [s] of the end of the signal."""
        return float(self.knots[-1])

    @property
    def t_start(self):
        return float(self.knots[0])

    def pieces(self):
        """Iterate over (t0, t1, u0, u1) of each affine piece."""
        for i in range(self.knots.size - 1):
            yield self.knots[i], self.knots[i + 1], self.u_start[i], self.u_end[i]

    def piece_index(self, t):
        """Index of the piece containing time(s) `t` (the last piece includes its end)."""
        return np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, self.knots.size - 2)

    def __call__(self, t):
        """u(t), shape (6,) for scalar t or (len(t), 6). Outside the signal: the end values held."""
        t = np.asarray(t, dtype=float)
        i = self.piece_index(t)
        t0, t1 = self.knots[i], self.knots[i + 1]
        s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)[..., None]
        return self.u_start[i] + s * (self.u_end[i] - self.u_start[i])


def arcs_control(durations, controls, ramp_s=0.0):
    """Signal of a plan's arcs (docs/formats.md semantics).

    Parameters
    ----------
    durations : sequence of float, length K
        Arc durations [s], each > 0 and >= `ramp_s`.
    controls : array_like, shape (K, 6)
        Six DOF control held on each arc [N, N m].
    ramp_s : float, default 0.0
        Linear ramp time at each change of control [s].
    """
    d = np.asarray(durations, dtype=float).ravel()
    c = np.asarray(controls, dtype=float)
    if d.size == 0:
        raise ValueError("a plan needs at least one arc")
    if c.shape != (d.size, 6):
        raise ValueError(f"`controls` must have shape ({d.size}, 6), got {c.shape}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(c))):
        raise ValueError("arc durations or controls contain NaN or infinite values")
    if not np.isfinite(ramp_s) or ramp_s < 0:
        raise ValueError(f"`ramp_s` must be >= 0, got {ramp_s}")
    if np.any(d <= 0):
        raise ValueError(f"every arc duration must be > 0 s, got {d.tolist()}")
    if ramp_s > 0 and np.any(d < ramp_s - 1e-12):
        k = int(np.argmax(d < ramp_s - 1e-12))
        raise ValueError(
            f"arc {k + 1} lasts {d[k]:.6g} s, shorter than the ramp ({ramp_s} s): every arc "
            "must be at least as long as the ramp"
        )
    knots, us, ue = [0.0], [], []
    prev = np.zeros(6)
    t = 0.0
    for dk, ck in zip(d, c):
        if ramp_s > 0:
            knots.append(t + min(ramp_s, dk))
            us.append(prev)
            ue.append(ck)
        if dk > ramp_s:
            knots.append(t + dk)
            us.append(ck)
            ue.append(ck)
        t += dk
        prev = ck
    knots = np.array(knots)
    # a ramp exactly as long as its arc leaves no constant piece; knots stay strictly increasing
    return ControlSignal(knots, np.array(us), np.array(ue))


def sampled_control(t_s, controls, t_end=None):
    """Zero-order-hold signal: ``controls[i]`` holds on [t_s[i], t_s[i+1]).

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Strictly increasing sample times [s].
    controls : array_like, shape (n, 6)
        Six DOF control at each sample.
    t_end : float, optional
        End of the last sample's interval. Without it the last sample time is the end of the
        signal and its control is not used.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    c = np.asarray(controls, dtype=float)
    if c.ndim != 2 or c.shape[1] != 6 or c.shape[0] != t.size:
        raise ValueError(f"`controls` must have shape ({t.size}, 6), got {c.shape}")
    _check_time(t, "t_s")
    if t_end is None:
        knots, vals = t, c[:-1]
    else:
        if t_end <= t[-1]:
            raise ValueError(f"`t_end` ({t_end}) must be after the last sample ({t[-1]})")
        knots, vals = np.append(t, t_end), c
    if knots.size < 2:
        raise ValueError("a sampled control needs at least two sample times")
    return ControlSignal(knots, vals, vals)


def thruster_voltage_control(t_s, volts, params, t_end=None):
    """Zero-order-hold signal from logged thruster voltages (thrusters.csv) through PL maps and TCMs.

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Strictly increasing command times [s].
    volts : array_like, shape (n, 8)
        Commanded voltages [V], order h1..h4, v1..v4.
    params : VehicleParams
        Thruster maps and TCMs.
    t_end : float, optional
        See :func:`sampled_control`.
    """
    v = np.asarray(volts, dtype=float)
    if v.ndim != 2 or v.shape[1] != 8:
        raise ValueError(f"`volts` must have shape (n, 8) (h1..h4, v1..v4), got {v.shape}")
    tau = np.array([t.tau_s for t in params.thrusters])
    if not np.any(tau > 0):
        return sampled_control(t_s, control_from_volts(v, params), t_end=t_end)
    # thruster lag: pieces of at most tau / 10 inside every command, exact at their ends
    base = sampled_control(t_s, np.zeros((v.shape[0], 6)), t_end=t_end)
    t_cmd = np.asarray(t_s, float).ravel()
    step = 0.1 * float(tau[tau > 0].min())
    knots = [base.knots[:1]]
    for a, b in zip(base.knots[:-1], base.knots[1:]):
        n = max(int(np.ceil((b - a) / step - 1e-9)), 1)
        knots.append(a + (b - a) * np.arange(1, n + 1) / n)
    knots = np.concatenate(knots)
    u = thrusts_to_control(lag_times(t_cmd, thrust_from_volts(v, params), tau, knots), params)
    return ControlSignal(knots, u[:-1], u[1:])  # the lagged thrust is continuous


def _check_time(t, name):
    if not np.all(np.isfinite(t)):
        raise ValueError(f"`{name}` contains NaN or infinite times")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(
            f"`{name}` must be strictly increasing: t[{k + 1}] = {t[k + 1]} follows t[{k}] = {t[k]}"
        )
