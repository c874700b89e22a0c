"""Identification excitation: seeded thruster-voltage commands that excite every model term in the pool.

The standard call (the truth simulator calls the commander every 30 ms with the true state)::

    cmd = IdentificationExcitation(nominal_params, pool=(25.0, 16.0, 5.0), seed=7)
    volts = cmd(t, x)           # eight commanded voltages [V] (h1..h4, v1..v4)
    cmd.phases                  # [(t_start, kind), ...] what was done when

Phases (drawn from the seed): every other phase is a push (a run starts with one); in between, the
other kinds in shuffled rounds (the first round starts with a spin), so a 90 s run has four to five pushes (alternately along surge and sway)
and usually each other kind once:

=========  ============================================================================================
push       5-9 s of 35-100 % horizontal thrust (all four horizontal thrusters; the level drawn per push,
           so the pushes end at several distinct speeds, ~0.14-0.27 m/s) along the body SURGE axis,
           then SWAY at the next push (alternating; + or -, whichever has more room, the direction then
           fixed in the pool frame), then a COAST of 6-9 s: horizontal thrusters at 0 V, the speed
           decays under drag alone. The thrust stops early when the target (<= 8 m away in the safe
           box) is less than 0.5 m + 5 s x speed away, so the coast ends near it. Linear and cubic
           drag separate only with several terminal speeds and the decay through the low speeds,
           where the linear term dominates; the coast sees drag / (m + M_f) without the thruster maps.
           All along, heave force steps (held 1-2 s, uniform between 95 % of the vertical thrusters'
           full thrust up and down: both ends of the vertical maps) excite heave drag at the same time;
           a step that starts within 0.7 m of the depth band's edge goes back towards its middle;
           and a thrust n (1, 1, 1, 1) on the horizontal thrusters (n in held 1-2 s steps, up to 35 %
           of the smallest full thrust): TCM_h cannot see it, so the nominal force stays, but a pure
           surge or sway push would otherwise put the four thrusters at one +-voltage, where the
           maps' +V / -V asymmetry is invisible (it is the null combination h1+h2+h3+h4)
spin       5-8 s of yaw torque at 40-100 % of what the horizontal thrusters give, alternating sign
           every 2-4 s: fast rotations (up to ~50 deg/s) for the yaw drag terms; the same null-vector
           thrust steps as the pushes
tilt       5-8 s of roll/pitch torque steps of up to 2.5 N m against the CB restoring moment (CB, roll and
           pitch drag)
random     8-12 s of independent random voltages on every thruster (uniform over the full map range,
           dead band included), held 0.4-1.5 s each: separates the thrusters that the TCMs mix
           (TCM_h cannot see h1+h2+h3+h4, TCM_v cannot see v1-v2+v3-v4 at a common voltage)
rest       3-4 s of zero voltage: decay to rest, CB equilibrium
=========  ============================================================================================

Why pushes at several levels with coasts rather than one long full-thrust push per round: the
linear surge/sway drag is then identified several times better (``benchmarks/fit_coverage.py``;
the figures are in benchmarks/RESULTS.md).

Pool keeping: outside the phases' own motion, a PD law on the TRUE position (as a pool operator would
steer) holds the depth band and the horizontal safe box (2.5 m from every wall by default); when the
vehicle leaves the safe box or the depth band it overrides the phase's horizontal or vertical demand.
The resulting six DOF demand is allocated to thrusts with the NOMINAL parameters (what the vehicle
knows) and converted to voltages with the nominal PL maps; the voltages are what is logged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.model import body_to_pool
from odin_id.planning.constraints import holding_control as _holding_control
from odin_id.thrusters import (
    AllocationError,
    allocate,
    thrust_from_volts,
    thrusts_to_control,
    volts_from_thrust,
)

__all__ = [
    "IdentificationExcitation",
    "ExcitationSettings",
    "PlanCommander",
    "PHASE_KINDS",
    "volts_for_control",
    "holding_control",
]


def holding_control(params):
    """Six DOF control holding ODIN level at rest (planning.constraints.holding_control at zero attitude)."""
    return _holding_control(params, np.zeros(6))


PHASE_KINDS = ("push", "spin", "tilt", "random", "rest")
_OTHERS = ("spin", "tilt", "random", "rest")  # a push, then one of these (shuffled rounds), a push, ...
_PUSH_S = (5.0, 9.0)  # thrust part of a push [s]; a coast of _COAST_S follows
_COAST_S = (6.0, 9.0)
_PUSH_LEVEL = (0.35, 1.0)  # of the horizontal thrust: several distinct terminal speeds
_COAST_TAU_S = 5.0  # coast distance ~ speed x this [m]: the push stops that far before its target
_NULL_LEVEL = 0.35  # thrust along TCM_h's null vector during pushes and spins, of the full thrust
_HEAVE_LEVEL = 0.95  # heave steps during a push: up to this fraction of the vertical thrust
_DURATIONS = {"spin": (5.0, 8.0), "tilt": (5.0, 8.0), "random": (8.0, 12.0), "rest": (3.0, 4.0)}


@dataclass(frozen=True)
class ExcitationSettings:
    """The excitation's tunable sizes (defaults: the table of the module docstring).

    Ranges are (low, high) of a uniform draw; levels are fractions of the thrust available.
    ``others`` is the set of non-push kinds shuffled into each round (a kind may appear twice).
    The excitation designer (odin_id.identification.design) searches over these.
    """

    push_s: tuple = _PUSH_S
    coast_s: tuple = _COAST_S
    push_level: tuple = _PUSH_LEVEL
    null_level: float = _NULL_LEVEL
    heave_level: float = _HEAVE_LEVEL
    spin_level: tuple = (0.4, 1.0)
    spin_s: tuple = _DURATIONS["spin"]
    tilt_s: tuple = _DURATIONS["tilt"]
    random_s: tuple = _DURATIONS["random"]
    rest_s: tuple = _DURATIONS["rest"]
    others: tuple = _OTHERS

    def durations(self):
        return {"spin": self.spin_s, "tilt": self.tilt_s, "random": self.random_s, "rest": self.rest_s}


@dataclass
class _Phase:
    kind: str
    t0: float
    t1: float
    data: dict


class IdentificationExcitation:
    """Seeded excitation commander with pool keeping (see the module docstring).

    Parameters
    ----------
    params : VehicleParams
        Nominal parameters (TCMs, thruster maps, CB and weight for the feed-forward).
    pool : (float, float, float), default (25, 16, 5)
        Pool length, width, depth [m].
    seed : int, default 0
    margin_m : float, default 2.5
        Distance of the safe box from the walls [m].
    depth_band_m : (float, float), default (1.0, 3.5)
        Depths the vehicle is kept within [m].
    start_rest_s : float, default 2.0
        Zero command at the start [s].
    settings : ExcitationSettings, optional
        Phase sizes (default: the module docstring's).
    """

    def __init__(
        self,
        params,
        pool=(25.0, 16.0, 5.0),
        seed=0,
        margin_m=2.5,
        depth_band_m=(1.0, 3.5),
        start_rest_s=2.0,
        settings=None,
    ):
        self.params = params
        self.settings = settings or ExcitationSettings()
        self.L, self.W, self.D = (float(v) for v in pool)
        self.margin = float(margin_m)
        if 2 * self.margin >= min(self.L, self.W):
            raise ValueError(f"`margin_m` {margin_m} leaves no room in a {self.L} x {self.W} m pool")
        self.zlo, self.zhi = (float(v) for v in depth_band_m)
        self.rng = np.random.default_rng(seed)
        self.start_rest_s = float(start_rest_s)
        self.phases = []
        self._cur = None
        self._queue = []
        self._hold_u = holding_control(params)
        g_h = min(min(-t.gmin, t.gmax) for t in params.thrusters[:4])
        self.g_h = g_h
        # horizontal force: 2.83 g_h along surge/sway, 2 g_h along a diagonal (allocation scales it down)
        self.f_h_max = 2.6 * g_h
        self.tau3_max = 0.9 * 4 * abs(params.tcm_h[2][0]) * g_h
        self.g_v_max = min(min(-t.gmin, t.gmax) for t in params.thrusters[4:])
        # heave force down (phi_nu3 > 0: reverse vertical thrust) and up, all four vertical thrusters
        self.heave_down = 4 * min(-t.gmin for t in params.thrusters[4:])
        self.heave_up = 4 * min(t.gmax for t in params.thrusters[4:])

    # -- phase schedule ----------------------------------------------------------------------------
    def _next_kind(self):
        if not self.phases or self.phases[-1][1] != "push":
            return "push"  # a run starts with a push, every other phase is one
        if not self._queue:
            kinds = list(self.settings.others)
            self.rng.shuffle(kinds)
            # the first round starts with a spin: short runs get the yaw dynamics too
            if len(self.phases) == 1 and "spin" in kinds:
                kinds.remove("spin")
                kinds.append("spin")
            self._queue = kinds
        return self._queue.pop()

    def _start_phase(self, t, x):
        kind = self._next_kind()
        st = self.settings
        durations = st.durations()
        dur = self.rng.uniform(*durations[kind]) if kind in durations else 0.0
        data = {
            "anchor": self._safe_point(x[:2]),
            "z_ref": float(np.clip(x[2], self.zlo + 0.3, self.zhi - 0.3)),
        }
        if kind == "push":
            data["target"] = self._push_target(x)
            data["level"] = self.rng.uniform(*st.push_level)
            data["push_s"] = self.rng.uniform(*st.push_s)
            dur = data["push_s"] + self.rng.uniform(*st.coast_s)
            data["coast_t"] = None
            data["steps"] = self._steps(t, dur, 1.0, 2.0, 1)
            data["heave_sign"] = {}
            data["null"] = self._steps(t, dur, 1.0, 2.0, 1)
        elif kind == "spin":
            data["level"] = self.rng.uniform(*st.spin_level)
            data["sign"] = self.rng.choice([-1.0, 1.0])
            data["switch"] = self.rng.uniform(2.0, 4.0)
            data["null"] = self._steps(t, dur, 1.0, 2.0, 1)
        elif kind == "tilt":
            data["steps"] = self._steps(t, dur, 1.0, 2.0, 3)
        elif kind == "random":
            data["steps"] = self._random_volts(t, dur)
        self._cur = _Phase(kind, t, t + dur, data)
        self.phases.append((float(t), kind))

    def _safe_point(self, xy):
        return np.clip(xy, [self.margin, self.margin], [self.L - self.margin, self.W - self.margin])

    def _push_target(self, x):
        """Target of the next push: along the body surge axis, then sway, alternating (the heading the
        vehicle has now), in the direction (+ or -) with more room, at most 8 m away in the safe box."""
        axis = sum(k == "push" for _, k in self.phases) % 2  # 0: surge, 1: sway
        ang = x[5] + 0.5 * np.pi * axis
        lo = np.array([self.margin, self.margin])
        hi = np.array([self.L - self.margin, self.W - self.margin])
        best, best_room = None, -1.0
        for sgn in self.rng.permutation([-1.0, 1.0]):
            d = sgn * np.array([np.cos(ang), np.sin(ang)])
            with np.errstate(divide="ignore", invalid="ignore"):
                steps = np.where(d > 0, (hi - x[:2]) / d, np.where(d < 0, (lo - x[:2]) / d, np.inf))
            room = float(max(np.min(steps), 0.0))
            if room >= 6.0:
                return x[:2] + min(room, 8.0) * d
            if room > best_room:
                best, best_room = x[:2] + room * d, room
        return best

    def _steps(self, t0, dur, hold_lo, hold_hi, ncomp):
        times, vals, t = [], [], t0
        while t < t0 + dur:
            times.append(t)
            vals.append(self.rng.uniform(-1.0, 1.0, ncomp))
            t += self.rng.uniform(hold_lo, hold_hi)
        return np.array(times), np.array(vals)

    def _random_volts(self, t0, dur):
        times, vals, t = [], [], t0
        p = self.params
        while t < t0 + dur:
            vh = [self.rng.uniform(tm.volts[0], tm.volts[-1]) for tm in p.thrusters[:4]]
            vmaps = p.thrusters[4:]
            for _ in range(50):
                c = self.rng.uniform(vmaps[0].volts[0], vmaps[0].volts[-1])
                vv = np.clip(
                    c + self.rng.uniform(-2.0, 2.0, 4),
                    [m.volts[0] for m in vmaps],
                    [m.volts[-1] for m in vmaps],
                )
                u = thrusts_to_control(thrust_from_volts(np.r_[np.zeros(4), vv], p), p)
                if abs(u[3] - self._hold_u[3]) < 2.5 and abs(u[4] - self._hold_u[4]) < 2.5:
                    break
            else:
                vv = np.zeros(4)
            times.append(t)
            vals.append(np.r_[vh, vv])
            t += self.rng.uniform(0.4, 1.5)
        return np.array(times), np.array(vals)

    # -- control -----------------------------------------------------------------------------------
    def _horizontal_pd(self, x, target, kp=6.0, kd=60.0, fmax=12.0):
        R = body_to_pool(x)
        v = R @ x[6:9]
        f = kp * (target - x[:2]) - kd * v[:2]
        nf = np.linalg.norm(f)
        if nf > fmax:
            f *= fmax / nf
        return (R.T @ np.r_[f, 0.0])[:2]

    def _depth_pd(self, x, z_ref, kp=30.0, kd=150.0):
        w = (body_to_pool(x) @ x[6:9])[2]
        return float(np.clip(kp * (z_ref - x[2]) - kd * w, -0.8 * 4 * self.g_v_max, 0.8 * 4 * self.g_v_max))

    def __call__(self, t, x):
        """Commanded voltages (8,) [V] at time `t` [s] for true state `x` (12,)."""
        x = np.asarray(x, dtype=float)
        if t < self.start_rest_s:
            return np.zeros(8)
        if self._cur is None or t >= self._cur.t1:
            self._start_phase(t, x)
        ph = self._cur
        d = ph.data
        u = self._hold_u.copy()
        raw_volts = None
        coast = False
        if ph.kind == "push":
            R = body_to_pool(x)
            e = d["target"] - x[:2]
            dist = np.linalg.norm(e)
            speed = np.linalg.norm((R @ x[6:9])[:2])
            if d["coast_t"] is None and (t - ph.t0 >= d["push_s"] or dist < 0.5 + _COAST_TAU_S * speed):
                d["coast_t"] = float(t)  # thrust off: coast to the target
            coast = d["coast_t"] is not None
            if not coast:
                f = d["level"] * self.f_h_max * e / max(dist, 1e-9)
                u[:2] = (R.T @ np.r_[f, 0.0])[:2]
                u[5] = -8.0 * x[11]  # damp yaw so the push stays a push
            else:
                u[:2] = 0.0
                u[5] = 0.0
            # heave steps all along (both ends of the v maps); a step that starts within 0.7 m of the
            # depth band's edge goes back towards its middle (the video track is poorer deep down)
            times, vals = d["steps"]
            k = int(np.searchsorted(times, t, side="right") - 1)
            if k not in d["heave_sign"]:
                near = 1.0 if x[2] < self.zlo + 0.7 else (-1.0 if x[2] > self.zhi - 0.7 else 0.0)
                d["heave_sign"][k] = near if near else np.sign(vals[k][0])
            s = d["heave_sign"][k] * abs(vals[k][0])
            u[2] += self.settings.heave_level * s * (self.heave_down if s > 0 else self.heave_up)
        elif ph.kind == "spin":
            k = int((t - ph.t0) // d["switch"])
            u[5] = d["sign"] * (-1.0) ** k * d["level"] * self.tau3_max
            u[:2] = self._horizontal_pd(x, d["anchor"], fmax=4.0)
            u[2] += self._depth_pd(x, d["z_ref"])
        elif ph.kind == "tilt":
            times, vals = d["steps"]
            s = vals[np.searchsorted(times, t, side="right") - 1]
            u[3] += 2.5 * s[0]
            u[4] += 2.5 * s[1]
            u[:2] = self._horizontal_pd(x, d["anchor"], fmax=4.0)
            u[2] += self._depth_pd(x, d["z_ref"]) + 4.0 * s[2]
        elif ph.kind == "random":
            times, vals = d["steps"]
            raw_volts = vals[np.searchsorted(times, t, side="right") - 1].copy()
        elif ph.kind == "rest":
            raw_volts = np.zeros(8)

        # pool keeping: override when out of the safe box / depth band
        out_xy = bool(
            np.any(x[:2] < self.margin) or x[0] > self.L - self.margin or x[1] > self.W - self.margin
        )
        out_z = bool(x[2] < self.zlo or x[2] > self.zhi)
        if raw_volts is not None:
            if not (out_xy or out_z):
                return raw_volts
            vol = volts_for_control(self._recovery(x), self.params, self._hold_u)
            if not out_xy:
                vol[:4] = raw_volts[:4]
            if not out_z:
                vol[4:] = raw_volts[4:]
            return vol
        rec = self._recovery(x)
        if out_xy:
            u[:2] = rec[:2]
            u[5] = rec[5]
            coast = False
        if out_z:
            u[2] = rec[2]
        vol = volts_for_control(u, self.params, self._hold_u)
        if coast:
            vol[:4] = 0.0  # horizontal thrusters off: a pure drag decay
        elif "null" in d and not out_xy:
            vol[:4] = self._null_shift(vol[:4], d["null"], t)
        return vol

    def _null_shift(self, vh, steps, t):
        """Horizontal voltages with a thrust n (1, 1, 1, 1) added (n in held steps, up to
        _NULL_LEVEL of the smallest full thrust): TCM_h cannot see it (the nominal force and torque
        stay), but it puts the four thrusters at different voltages, which separates their maps."""
        p = self.params
        times, vals = steps
        n = vals[np.searchsorted(times, t, side="right") - 1][0] * self.settings.null_level * self.g_h
        g = thrust_from_volts(np.r_[vh, np.zeros(4)], p)[:4] + n
        g = np.clip(g, [tm.gmin for tm in p.thrusters[:4]], [tm.gmax for tm in p.thrusters[:4]])
        return volts_from_thrust(np.r_[g, np.zeros(4)], p)[:4]

    def _recovery(self, x):
        """Six DOF demand back into the safe box and the depth band (PD on the true state)."""
        u = self._hold_u.copy()
        inward = 0.5 * np.sign(np.array([self.L, self.W]) / 2 - x[:2])
        u[:2] = self._horizontal_pd(x, self._safe_point(x[:2]) + inward, fmax=self.f_h_max)
        u[2] += self._depth_pd(x, float(np.clip(x[2], self.zlo + 0.4, self.zhi - 0.4)))
        u[5] = -8.0 * x[11]
        return u


def volts_for_control(u, params, hold=None):
    """Voltages (8,) that make the nominal vehicle produce six DOF control `u` [N, N m].

    When the thrusters cannot give `u`, the part of `u` beyond `hold` (default zero) is scaled down
    until they can.
    """
    u = np.asarray(u, dtype=float)
    hold = np.zeros(6) if hold is None else np.asarray(hold, dtype=float)
    for scale in (1.0, 0.9, 0.8, 0.65, 0.5, 0.35, 0.2, 0.0):
        try:
            return volts_from_thrust(allocate(hold + scale * (u - hold), params), params)
        except AllocationError:
            continue
    return np.zeros(8)


class PlanCommander:
    """Plays an on-board schedule open loop, as ODIN does: one row of eight voltages per 30 ms tick.

    Parameters
    ----------
    volts : ndarray, shape (n, 8)
        The schedule's voltages (planning.schedule.plan_schedule: interval-averaged plan control,
        allocated and converted with the NOMINAL maps); row k holds from t0 + k period.
    t0 : float, default 0
        Vehicle time at which the plan starts [s].
    period_s : float, default 0.03
    hold_volts : array_like, shape (8,), optional
        Command before the start and after the last row (default zeros). The synthetic runs use the
        nominal holding control (heave against the net weight, torques against the CB offset), so the
        vehicle waits level at rest, as ODIN does before a run.
    """

    def __init__(self, volts, t0=0.0, period_s=0.03, hold_volts=None):
        self.volts = np.asarray(volts, dtype=float)
        if self.volts.ndim != 2 or self.volts.shape[1] != 8:
            raise ValueError(f"`volts` must have shape (n, 8), got {self.volts.shape}")
        self.t0, self.period_s = float(t0), float(period_s)
        self.hold = np.zeros(8) if hold_volts is None else np.asarray(hold_volts, dtype=float)

    def __call__(self, t, x):
        k = int(np.floor((t - self.t0) / self.period_s + 1e-6))
        if k < 0 or k >= len(self.volts):
            return self.hold.copy()
        return self.volts[k].copy()
