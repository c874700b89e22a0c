"""Excitation design: the identification excitation tuned for the most information of the fit (D-optimal).

The standard call::

    box = PoolBox(lower=(2, 2, 0.6), upper=(23, 14, 4.4))         # where the vehicle's centre may go [m]
    des = design_excitation(params, 90.0, box, margin_m=1.0, seed=0, n_candidates=4)
    des.volts, des.t_cmd                  # the 33 Hz schedule (n, 8) [V] that the vehicle plays open loop
    des.table                             # predicted se and relative se of every parameter
    des.log_det, des.start_log_det        # information of the design and of the starting excitation

The design space is that of the seeded identification excitation (``odin_id.identification.excitation``:
pushes and coasts, spins, tilts, random voltages, rests, the TCM_h null-space thrust): its sizes
(``ExcitationSettings``), its phase mix and its seed. Each candidate is run closed loop, as the excitation runs it (its
pool keeping sees the state), on the NOMINAL parameters (RK4, one step per 30 ms command: the fit's own
integration); the voltages it commands are the schedule.

The information of a candidate is the fit's: the candidate's path is turned into the noise-free
measurement channels the fit would see (video x, y and heading at the video rate, depth, IMU roll,
pitch and bias-corrected yaw at 33 Hz, the yaw dropped where the IMU's rate limit is reached, noise
levels from :class:`odin_id.fusion.FusionNoise`), then the fit's own multiple-shooting Jacobian
(:class:`odin_id.identification.shooting.ShootingProblem`, the fit's window length) and its covariance
(``fit._cov``) give the Cramer-Rao bound of every parameter, with the windows' initial states and the
IMU biases as nuisance unknowns. The criterion (:func:`criterion`) is log det of the parameters'
Fisher information in relative units plus a 100 % prior (D-optimal), over every unknown but the
dead-band points.

Constraints: the predicted path (nominal parameters) stays `margin_m` inside the box (x, y and depth;
a continuation that leaves it is refused); every voltage within its thruster map's range (the
excitation only commands such voltages; checked); every map point away from the dead band excited for
at least `min_point_s` (the basis weight times time of the fit's stage 1; reported when not met).

Search, greedy by fit windows (the fit's windows are independent but for the two IMU biases, so the
run's information is nearly the sum of its windows'): for each window, K continuations of the
incumbent excitation (its own, and K - 1 with perturbed settings, sometimes another phase mix, and a
fresh seed) are simulated from where the design has got to; the one whose window adds the most to the
criterion is kept. The whole schedule is then evaluated as the fit would, beside the starting
excitation (default settings, the seed), which is kept if it has more information.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm import tqdm

from odin_id.fusion import ACCELERATION_COLUMNS, FusionNoise
from odin_id.identification.data import MODEL_STATE_COLUMNS, FitRun
from odin_id.identification.equation_error import MIN_EXCITATION_S, equation_error_fit
from odin_id.identification.excitation import ExcitationSettings, IdentificationExcitation
from odin_id.identification.fit import DEFAULT_WINDOW_S, _cov
from odin_id.identification.layout import parameter_layout
from odin_id.identification.shooting import ShootingProblem, _step_functions
from odin_id.model import rhs_batch, wrap_angle
from odin_id.params import THRUSTER_NAMES
from odin_id.thrusters import control_from_volts

__all__ = [
    "DesignGoal",
    "ExcitationDesign",
    "design_excitation",
    "evaluate_schedule",
    "simulate_commander",
    "design_fit_run",
    "predicted_covariance",
    "PERIOD_S",
]

PERIOD_S = 0.03
"""ODIN's on-board loop [s]: one schedule row per period (33 Hz)."""
_VIDEO_RATE_HZ = 30.0
_DEG = np.pi / 180.0


@dataclass(frozen=True)
class DesignGoal:
    """Accuracy goal of a design (1 sd, relative; CB relative to 1 mm as in the fit's flags).

    Attributes
    ----------
    linear : float, default 0.02
        Linear drag terms (translational and rotational), xB, yB, zB and every map point.
    cubic : float, default 0.07
        The cubic surge and sway drag terms.
    """

    linear: float = 0.02
    cubic: float = 0.07


@dataclass(frozen=True)
class ExcitationDesign:
    """Result of :func:`design_excitation`.

    Attributes
    ----------
    t_cmd : ndarray (n,)
        Command times [s] (row k holds from t_cmd[k] for PERIOD_S).
    volts : ndarray (n, 8)
        The schedule [V] (h1..h4, v1..v4).
    t, x : ndarray (n + 1,), (n + 1, 12)
        The predicted path on the nominal parameters (pool frame, the schedule's start at t = 0).
    table : DataFrame
        One row per parameter: name, unit, group, value (nominal), se, rel_se (CB: se / 1 mm),
        excitation_s (map points: basis weight x time), fitted (the fit would free it), goal, meets_goal.
    log_det, start_log_det : float
        The D-criterion (:func:`criterion`) of the design and of the starting excitation.
    settings : ExcitationSettings
        The settings of the last window's continuation.
    seed : int
        The design's seed (the starting excitation's and the search's).
    candidates : list of dict
        Every candidate evaluated: its window and number, settings, the criterion with it (log_det; None
        when refused) and why it was refused.
    weak : list of str
        Parameters the design is predicted to leave above their goal.
    wall_s : float
        Design time [s].
    kept_start : bool
        The starting excitation had more information than the search found, and is the design.
    constraint_note : str or None
        A constraint the design does not meet (a map point excited less than `min_point_s`), or None.
    """

    t_cmd: np.ndarray
    volts: np.ndarray
    t: np.ndarray
    x: np.ndarray
    table: pd.DataFrame
    log_det: float
    start_log_det: float
    settings: ExcitationSettings
    seed: int
    candidates: list
    weak: list
    wall_s: float = 0.0
    kept_start: bool = False
    constraint_note: str = None


def simulate_commander(commander, params, x0, seconds, period_s=PERIOD_S):
    """Closed-loop path of a commander on `params`: RK4, one step per command period.

    Returns (t (n + 1,), x (n + 1, 12), t_cmd (n,), volts (n, 8)); the commander sees the state at the
    start of each period, its voltages (rounded to 1 mV as the logs are) are held for the period.
    """
    sim, _ = _step_functions()
    n = int(np.floor(seconds / period_s + 1e-9))
    if n < 1:
        raise ValueError(f"`seconds` must cover at least one {period_s} s command period, got {seconds}")
    pv = params.to_vector()
    X = np.empty((n + 1, 12))
    X[0] = np.asarray(x0, float)
    V = np.empty((n, 8))
    t_cmd = np.arange(n) * period_s
    for k in range(n):
        V[k] = np.round(np.asarray(commander(t_cmd[k], X[k]), float), 3)
        X[k + 1] = np.asarray(sim(X[k], control_from_volts(V[k], params), pv, period_s)).ravel()
    return np.append(t_cmd, n * period_s), X, t_cmd, V


def _rate_limited(t, a, max_rate):
    out = np.empty_like(a)
    out[0] = a[0]
    steps = np.diff(t) * max_rate
    for k in range(1, a.size):
        out[k] = out[k - 1] + np.clip(a[k] - out[k - 1], -steps[k - 1], steps[k - 1])
    return out


def design_fit_run(t, x, t_cmd, volts, params, noise=None, name="design"):
    """The FitRun the fit would see on a noise-free run along path (t, x) with commands (t_cmd, volts).

    The channels are the fit's (``FitRun.from_frames``): video x, y, heading at 30 Hz, depth and IMU at
    33 Hz; the IMU yaw follows the heading no faster than the IMU's rate limit (so the fit's channel
    drops the same samples); the fusion's outputs are taken as exact (heading offset 0, IMU yaw bias
    known), with the documented noise levels of `noise` (default FusionNoise()).
    """
    noise = noise or FusionNoise()
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    u = np.array([control_from_volts(v, params) for v in volts])
    u = np.vstack([u, u[-1]])
    xdot = rhs_batch(x, u, params)
    state = pd.DataFrame(x, columns=list(MODEL_STATE_COLUMNS))
    state.insert(0, "t_s", t)
    for j, c in enumerate(ACCELERATION_COLUMNS):
        state[c] = xdot[:, 6 + j]
    for c in MODEL_STATE_COLUMNS + ACCELERATION_COLUMNS:  # stage 1's weights only
        state[c + "_sd"] = 1e-3
    thr = pd.DataFrame(volts, columns=[f"{n}_V" for n in THRUSTER_NAMES])
    thr.insert(0, "t_s", t_cmd)
    tv = np.arange(t[0], t[-1], 1.0 / _VIDEO_RATE_HZ)

    def at(ts, j):
        return np.interp(ts, t, x[:, j])

    yaw = np.unwrap(x[:, 5])
    track = pd.DataFrame(
        {
            "t_s": tv,
            "x_m": at(tv, 0),
            "y_m": at(tv, 1),
            "heading_rad": wrap_angle(np.interp(tv, t, yaw)),
            "lost": 0,
        }
    )
    depth = pd.DataFrame({"t_s": t, "depth_m": x[:, 2]})
    imu_yaw = _rate_limited(t, yaw, noise.imu_yaw_rate_limit_dps * _DEG)
    imu = pd.DataFrame({"t_s": t, "roll_rad": x[:, 3], "pitch_rad": x[:, 4], "yaw_rad": wrap_angle(imu_yaw)})
    summary = {
        "video_heading": {"usable": True, "offset_rad": 0.0, "scatter_deg": noise.video_heading_deg},
        "imu_yaw_bias_knots": {"t_s": [float(t[0]), float(t[-1])], "rad": [0.0, 0.0], "estimated": True},
    }
    return FitRun.from_frames(state, thr, track, depth, imu, summary, noise, name=name)


def _jacobian(run, params, layout, free, window_s):
    """The fit's shooting problem on a noise-free run at the nominal parameters and the true window
    states, and its Jacobian (the channels' documented noise)."""
    prob = ShootingProblem([run], layout, params, window_s)
    prob.set_free(free)
    z = prob.pack(layout.theta0, [s.x0_guess for s in prob.sh], np.zeros((1, 2)))
    _, J = prob.residuals(z, layout.theta0, jac=True)
    return prob, J


def predicted_covariance(run, params, layout, free, window_s=DEFAULT_WINDOW_S):
    """Cramer-Rao covariance of the free parameters on a noise-free run, as the fit computes it.

    The fit's multiple-shooting problem at the true (here: nominal) parameters and the true window
    states, its Jacobian with the channels' documented noise, and the fit's covariance (``fit._cov``).

    Returns
    -------
    cov : ndarray (nf, nf)
        Over the candidates ``cols``.
    cols : ndarray (nf,)
        Candidate indices (into ``layout.names``) of the rows of `cov`.
    """
    prob, J = _jacobian(run, params, layout, free, window_s)
    return _cov(J)[: prob.nth, : prob.nth], prob.cand_of_col


def _information(prob, J, layout):
    """Fisher information of the parameters (relative units: |value|, the CB per 1 mm) from the fit's
    Jacobian, the nuisance unknowns (window states, IMU yaw offsets and biases) eliminated."""
    N, _ = J.normal()
    k = prob.nth
    Ntn, Nnn = N[:k, k:], N[k:, k:]
    Nnn = Nnn + 1e-12 * np.trace(Nnn) / Nnn.shape[0] * np.eye(Nnn.shape[0])
    info = N[:k, :k] - Ntn @ np.linalg.solve(Nnn, Ntn.T)
    sc = _scale(layout)[prob.cand_of_col]
    return info * np.outer(sc, sc)


def design_unknowns(layout):
    """The unknowns a design is judged on: every free candidate but the dead-band points (0 N), which the
    fit always holds."""
    return layout.free & ~((layout.newton_idx >= 0) & (layout.theta0 == 0.0))


def criterion(info):
    """The D-criterion: log det of information `info` (relative units) plus a 100 % prior (so that a
    parameter a run does not excite counts, and the criterion stays finite)."""
    return float(np.linalg.slogdet(info + np.eye(info.shape[0]))[1])


def evaluate_schedule(t, x, t_cmd, volts, params, free_groups=None, window_s=DEFAULT_WINDOW_S, noise=None):
    """Predicted standard errors of the fit on a run along (t, x) commanded by (t_cmd, volts).

    Returns
    -------
    table : DataFrame
        name, unit, group, value, se, rel_se, excitation_s, fitted: the se is the fit's Cramer-Rao bound
        over the unknowns the fit's stage 1 would free.
    log_det : float
        The D-criterion (:func:`criterion`) over :func:`design_unknowns`, comparable between schedules.
    """
    run = design_fit_run(t, x, t_cmd, volts, params, noise)
    lay = parameter_layout(params, free_groups)
    _, info1 = equation_error_fit([run], lay, params, iterations=1)
    free = info1["free"]
    design = design_unknowns(lay)
    prob, J = _jacobian(run, params, lay, free, window_s)
    cov, cols = _cov(J)[: prob.nth, : prob.nth], prob.cand_of_col
    if not np.array_equal(free, design):
        prob, J = _jacobian(run, params, lay, design, window_s)
    log_det = criterion(_information(prob, J, lay))
    se = np.full(len(lay.names), np.nan)
    se[cols] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    value = lay.theta0
    ref = np.where(np.array(lay.groups) == "cb", 1e-3, np.abs(value))
    table = pd.DataFrame(
        {
            "name": lay.names,
            "unit": lay.units,
            "group": lay.groups,
            "value": value,
            "se": se,
            "rel_se": se / np.maximum(ref, 1e-12),
            "excitation_s": np.where(lay.newton_idx >= 0, info1["excitation"], np.nan),
            "fitted": free,
        }
    )
    return table, log_det


def goal_of(name, group, goal=DesignGoal()):
    """The relative accuracy goal of one parameter (None: no goal)."""
    if group in ("drag_lin", "rot_drag_lin", "cb") or group.startswith("thrusters."):
        return goal.linear
    if name in ("drag_cubic_1", "drag_cubic_2"):
        return goal.cubic
    return None


# -- the design space -------------------------------------------------------------------------------------

# each design variable: (settings field, index in a (low, high) pair or None, lower, upper)
_SPACE = (
    ("push_level", 0, 0.2, 0.8),
    ("push_level", 1, 0.6, 1.0),
    ("push_s", 0, 3.0, 7.0),
    ("push_s", 1, 5.0, 10.0),
    ("coast_s", 0, 3.0, 8.0),
    ("coast_s", 1, 5.0, 10.0),
    ("null_level", None, 0.0, 0.7),
    ("heave_level", None, 0.5, 0.95),
    ("spin_level", 0, 0.2, 0.8),
    ("spin_s", 1, 5.0, 10.0),
    ("tilt_s", 1, 5.0, 10.0),
    ("random_s", 1, 8.0, 16.0),
    ("rest_s", 1, 2.0, 5.0),
)


# the phase mixes of a round (the non-push kinds between pushes): today's, and more of the random
# voltages (every thruster over its whole map) or of the spins
_MIXES = (
    ExcitationSettings().others,
    ("spin", "tilt", "random", "random", "rest"),
    ("spin", "random", "tilt", "random"),
    ("spin", "random", "spin", "tilt", "random", "rest"),
)


def _to_unit(settings):
    out = []
    for name, i, lo, hi in _SPACE:
        v = getattr(settings, name)
        v = v if i is None else v[i]
        out.append(np.clip((v - lo) / (hi - lo), 0.0, 1.0))
    return np.array(out)


def _from_unit(z, base):
    vals = {}
    for (name, i, lo, hi), zi in zip(_SPACE, np.clip(z, 0.0, 1.0)):
        v = lo + zi * (hi - lo)
        if i is None:
            vals[name] = float(v)
        else:
            pair = list(vals.get(name, getattr(base, name)))
            pair[i] = float(v)
            vals[name] = tuple(pair)
    for name, v in vals.items():  # a range (low, high) with low <= high
        if isinstance(v, tuple):
            vals[name] = (min(v), max(v))
    for name in ("spin_s", "tilt_s", "random_s", "rest_s"):
        lo, hi = vals.get(name, getattr(base, name))
        vals[name] = (min(getattr(base, name)[0], hi), hi)
    return dataclasses.replace(base, **vals)


def _commander_frame(box, margin_m, keep_extra_m):
    """The excitation's pool (L, W, D), its wall margin and depth band for a box: the box's corner is
    the excitation's pool origin (the dynamics do not depend on x, y)."""
    lo, hi = np.asarray(box.lower, float), np.asarray(box.upper, float)
    size = hi - lo
    keep = margin_m + keep_extra_m
    band = (lo[2] + margin_m + 0.4, hi[2] - margin_m - 0.4)
    return (float(size[0]), float(size[1]), float(hi[2])), keep, band


def _check_box(box, margin_m):
    lo, hi = np.asarray(box.lower, float), np.asarray(box.upper, float)
    room = hi - lo - 2 * margin_m
    if room[0] < 3.0 or room[1] < 3.0:
        raise ValueError(
            f"--pool-box {lo[0]:g} {hi[0]:g} {lo[1]:g} {hi[1]:g} {lo[2]:g} {hi[2]:g} with --margin "
            f"{margin_m:g} leaves {room[0]:.2f} x {room[1]:.2f} m horizontally: the excitation needs at "
            "least 3 x 3 m inside the margin"
        )
    if room[2] < 1.0:
        raise ValueError(
            f"--pool-box depth {lo[2]:g}..{hi[2]:g} m with --margin {margin_m:g} leaves {room[2]:.2f} m of "
            "depth: the excitation needs at least 1 m"
        )


def _violations(t, x, volts, params, box, margin_m, table, min_point_s):
    lo = np.asarray(box.lower, float) + margin_m
    hi = np.asarray(box.upper, float) - margin_m
    for j, axis in enumerate(("x", "y", "depth")):
        bad = (x[:, j] < lo[j] - 1e-9) | (x[:, j] > hi[j] + 1e-9)
        if bad.any():
            k = int(np.argmax(bad))
            return f"path leaves the box by the margin: {axis} = {x[k, j]:.2f} m at t = {t[k]:.1f} s"
    for i, tm in enumerate(params.thrusters):
        if volts[:, i].min() < tm.volts[0] - 1e-9 or volts[:, i].max() > tm.volts[-1] + 1e-9:
            return f"{tm.name} voltage outside its map [{tm.volts[0]:g}, {tm.volts[-1]:g}] V"
    pts = table[table.group.str.startswith("thrusters.") & (table.value != 0.0)]
    short = pts[~(pts.excitation_s >= max(min_point_s, MIN_EXCITATION_S))]
    if len(short):
        r = short.iloc[0]
        return f"map point {r['name']} excited {r.excitation_s:.2f} s only (need {min_point_s:g} s)"
    return None


def _scale(layout):
    """Parameter magnitudes: the D-criterion in relative units (CB relative to 1 mm)."""
    th = np.abs(layout.theta0)
    return np.where(np.array(layout.groups) == "cb", 1e-3, np.maximum(th, 1e-9))


def _segment_information(t, x, tc, V, params, layout, free, noise):
    """Fisher information (relative units) of the free parameters from one fit window along a path
    segment (:func:`_information` of that window's Jacobian)."""
    run = design_fit_run(t, x, tc, V, params, noise, name="segment")
    prob, J = _jacobian(run, params, layout, free, t[-1] - t[0] + 1.0)  # one window
    return _information(prob, J, layout)


def design_excitation(
    params,
    seconds,
    box,
    margin_m=1.0,
    start=None,
    seed=0,
    n_candidates=4,
    min_point_s=0.5,
    start_rest_s=2.0,
    window_s=DEFAULT_WINDOW_S,
    noise=None,
    goal=DesignGoal(),
    progress=False,
):
    """D-optimal identification excitation for `params` in `box` (see the module docstring).

    Parameters
    ----------
    params : VehicleParams
        The nominal vehicle (its model predicts the path; its maps turn thrust into voltages).
    seconds : float
        Length of the excitation [s].
    box : odin_id.planning.constraints.PoolBox
        Where the vehicle's centre may go (pool frame, z down) [m].
    margin_m : float, default 1.0
        Distance the predicted path keeps from the box (slack for the real vehicle's drift) [m].
    start : (x, y, z, yaw), optional
        Start pose [m, rad]; default the box's centre at mid depth, yaw 0.
    seed : int, default 0
        Seed of the starting excitation and of the search.
    n_candidates : int, default 4
        Candidate continuations per fit window (the incumbent's included).
    min_point_s : float, default 0.5
        Least excitation of every map point away from the dead band [s] (checked on the design).
    start_rest_s : float, default 2.0
        Zero command at the start [s].
    window_s : float
        The fit's multiple-shooting window [s] (its default): the design's segment.
    noise : FusionNoise, optional
    goal : DesignGoal
    progress : bool
        A tqdm bar over the candidates.

    Returns
    -------
    ExcitationDesign

    Raises
    ------
    ValueError
        Bad `seconds`, a box too small for the margin, a start outside the box, no candidate that
        keeps the path in the box.
    """
    t_wall = time.perf_counter()
    if not (np.isfinite(seconds) and 10.0 <= seconds <= 1800.0):
        raise ValueError(f"--seconds must be between 10 and 1800 s, got {seconds:g}")
    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise ValueError(f"--margin must be >= 0 m, got {margin_m:g}")
    if int(n_candidates) < 1:
        raise ValueError(f"--candidates must be >= 1, got {n_candidates}")
    _check_box(box, margin_m)
    lo, hi = np.asarray(box.lower, float), np.asarray(box.upper, float)
    if start is None:
        start = (*(0.5 * (lo[:2] + hi[:2])), 0.5 * (lo[2] + hi[2]), 0.0)
    start = np.asarray(start, float)
    if start.shape != (4,) or not np.all(np.isfinite(start)):
        raise ValueError(f"--start must be 4 finite numbers X,Y,Z,YAW, got {start.tolist()}")
    if np.any(start[:3] < lo + margin_m) or np.any(start[:3] > hi - margin_m):
        raise ValueError(
            f"--start {start[:3].tolist()} is not inside the box {lo.tolist()}..{hi.tolist()} by the margin "
            f"{margin_m:g} m"
        )
    x0 = np.zeros(12)
    x0[:3], x0[5] = start[:3], start[3]
    offset = np.zeros(12)
    offset[:2] = lo[:2]
    rng = np.random.default_rng([int(seed), 17])
    base = ExcitationSettings()
    pool, keep, band = _commander_frame(box, margin_m, 1.5)
    lay = parameter_layout(params)
    free = design_unknowns(lay)
    n_steps = int(np.floor(seconds / PERIOD_S + 1e-9))
    seg = max(int(round(window_s / PERIOD_S)), 4)
    n_seg = -(-n_steps // seg)
    K = int(n_candidates)

    def commander(settings, ex_seed):
        return IdentificationExcitation(params, pool, ex_seed, keep, band, start_rest_s, settings)

    def play(cmd, x_start, k0, k1):
        """Steps k0..k1 of commander `cmd` (changed in place) from state x_start."""
        t, x, tc, V = simulate_commander(
            lambda tt, xx: cmd(tt + k0 * PERIOD_S, xx - offset), params, x_start, (k1 - k0) * PERIOD_S
        )
        return t + k0 * PERIOD_S, x, tc + k0 * PERIOD_S, V

    def outside(x):
        return bool(np.any(x[:, :3] < lo + margin_m - 1e-9) or np.any(x[:, :3] > hi - margin_m + 1e-9))

    # greedy D-optimal by fit windows: each window, K continuations of the incumbent commander (its
    # own, and K - 1 with perturbed settings and a fresh seed); the one with the largest
    # log det(information so far + this window's + a 100 % prior) is kept
    acc = np.zeros((int(free.sum()),) * 2)
    inc = commander(base, int(seed))
    z_inc = _to_unit(base)
    step = 0.2
    xs, ts, tcs, Vs, cands = [x0[None]], [np.zeros(1)], [], [], []
    x_cur = x0
    bar = tqdm(total=n_seg * K, desc="odin excite (design)", unit="cand", disable=not progress, leave=False)
    for j in range(n_seg):
        k0, k1 = j * seg, min((j + 1) * seg, n_steps)
        best = None
        for c in range(K):
            cmd = copy.deepcopy(inc)
            z = z_inc
            if c > 0:
                z = np.clip(z_inc + step * rng.normal(size=z_inc.size), 0.0, 1.0)
                mix = inc.settings.others
                if rng.uniform() < 0.3:  # another phase mix, from the next phase on
                    mix = _MIXES[int(rng.integers(len(_MIXES)))]
                    cmd._queue = []
                cmd.settings = dataclasses.replace(_from_unit(z, base), others=mix)
                cmd.rng = np.random.default_rng(int(rng.integers(1 << 62)))
            rec = {"window": j, "candidate": c, "settings": dataclasses.asdict(cmd.settings)}
            t, x, tc, V = play(cmd, x_cur, k0, k1)
            if not np.all(np.isfinite(x)) or outside(x):
                rec.update(log_det=None, refused="the predicted path leaves the box by the margin")
            else:
                info = _segment_information(t, x, tc, V, params, lay, free, noise)
                ld = criterion(acc + info)
                rec.update(log_det=ld, refused=None)
                if best is None or ld > best[0]:
                    best = (ld, cmd, z, t, x, tc, V, info)
            cands.append(rec)
            bar.update(1)
        if best is None:
            bar.close()
            raise ValueError(
                f"no excitation keeps the predicted path {margin_m:g} m inside the box in the window starting "
                f"at {k0 * PERIOD_S:.1f} s; give a larger --pool-box, a smaller --margin or another --start"
            )
        ld, inc, z_new, t, x, tc, V, info = best
        step = 0.2 if np.any(z_new != z_inc) else max(0.7 * step, 0.05)
        z_inc = z_new
        acc = acc + info
        x_cur = x[-1]
        xs.append(x[1:])
        ts.append(t[1:])
        tcs.append(tc)
        Vs.append(V)
        bar.set_postfix(log_det=f"{ld:.1f}")
    bar.close()
    t_all, x_all = np.concatenate(ts), np.vstack(xs)
    tc_all, V_all = np.concatenate(tcs), np.vstack(Vs)
    table, log_det = evaluate_schedule(t_all, x_all, tc_all, V_all, params, window_s=window_s, noise=noise)
    # the starting excitation (default settings, the seed) for comparison, on the same criterion
    t0_, x0_, tc0, V0 = play(commander(base, int(seed)), x0, 0, n_steps)
    _, start_ld = evaluate_schedule(t0_, x0_, tc0, V0, params, window_s=window_s, noise=noise)
    kept_start = start_ld > log_det and not outside(x0_)
    if kept_start:
        t_all, x_all, tc_all, V_all = t0_, x0_, tc0, V0
        table, log_det = evaluate_schedule(
            t_all, x_all, tc_all, V_all, params, window_s=window_s, noise=noise
        )
    goals = [goal_of(nm, g, goal) for nm, g in zip(table.name, table.group)]
    table["goal"] = goals
    meets = []
    for g, r, fit, v in zip(goals, table.rel_se, table.fitted, table.value):
        if g is None or (not fit and v == 0.0):
            meets.append(None)
        else:
            meets.append(bool(fit and np.isfinite(r) and r <= g))
    table["meets_goal"] = meets
    weak = [nm for nm, m in zip(table.name, meets) if m is False]
    why = _violations(t_all, x_all, V_all, params, box, margin_m, table, min_point_s)
    return ExcitationDesign(
        tc_all,
        V_all,
        t_all,
        x_all,
        table,
        float(log_det),
        float(start_ld),
        base if kept_start else inc.settings,
        int(seed),
        cands,
        weak,
        time.perf_counter() - t_wall,
        kept_start,
        why,
    )
