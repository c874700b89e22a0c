"""A truth vehicle the estimator cannot represent exactly (`odin synth --truth-model`).

The standard call::

    model = parse_truth_model("lag=0.3,current")             # or "all", "curves,imu", ...
    mm = draw_mismatch(model, truth_params, seed)            # every size drawn (or given), frozen
    truth = simulate_mismatch_truth(commander, truth_params, mm, x0, 90.0)   # TruthRun (+ thrust)
    imu = imu_log(truth.t, truth.x, spec, rng, misalignment=mm.imu_rotation())
    save_params(mm.recorded_params(truth_params), "truth_params.toml")
    info["truth_model"] = mm.to_dict(truth_params)

The effects (``EFFECTS``; ``--truth-model NAME[=VALUE],...``, or ``all``). Each size is drawn from the
run's seed (its own random stream per effect, so a size does not depend on which other effects are on)
unless VALUE gives it:

==========  ======================================================  ===============================  =========
name        what the true vehicle does                              drawn                            VALUE
==========  ======================================================  ===============================  =========
curves      smooth thruster curves: ``g = c_f (V - d)^p_f`` for     d ~ U(0.3, 0.5) V per thruster;  d [V]
            V > d, ``-c_r (-d - V)^p_r`` for V < -d, 0 inside the   (c, p) per side: least squares
            dead band (forward and reverse separately); the         on the truth's map points
            voltage is clipped to the map's range (saturation)      beyond d
lag         first-order lag of each thrust, ``tau dg/dt = g(V) -    tau ~ U(0.05, 0.3) s per         tau [s]
            g``: one state per thruster, integrated with the truth  thruster
quadratic   one translational axis has ``D2 |v| v`` instead of      the axis: surge, sway or heave   the axis
            ``D3 v^3``; ``D2 = D3 v0`` with v0 = 0.2 m/s (the same  (uniform)
            force at a typical speed)
added-mass  the added masses ``M_f,i (1 + e_i)``                    e_i ~ U(-0.1, 0.1) per axis      e (all)
current     a uniform horizontal water current, constant in the     speed U(0.01, 0.03) m/s,         speed
            pool frame: the drag acts on the velocity relative to   direction U(0, 360) deg          [m/s]
            the water; positions (truth.csv) stay over ground
imu         a fixed rotation body -> IMU frame applied to the       axis uniform on the sphere,      angle
            logged attitude (odin_id.synthesis.sensors.imu_log)     angle U(0.25, 1.0) deg           [deg]
==========  ======================================================  ===============================  =========

The truth's right-hand side (:func:`mismatch_rhs`) is written here, not generated from
``odin_id.model.odin_dynamics``, and integrated with SciPy's ``solve_ivp`` (DOP853), one control period
at a time. Reused from the foundation, because that physics does not change: the body -> pool
rotation (``odin_id.model.body_to_pool``) and the TCMs (``odin_id.thrusters.thrusts_to_control``). The
Euler-angle rates, the rigid-body and added-mass (Coriolis, Munk) terms and the restoring moments are the
same physics as docs/model.md, written out again; with every effect off the right-hand side equals
``odin_id.model.rhs`` (a test checks it). The tether drag is the default truth's (TetherDrag, over ground,
held for each control period). Which effects the fit models is in docs/synth.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odin_id.model import body_to_pool
from odin_id.params import THRUSTER_NAMES
from odin_id.synthesis.truth import TetherDrag, TruthRun, control_periods
from odin_id.thrusters import thrust_from_volts, thrusts_to_control

__all__ = [
    "EFFECTS",
    "AXES",
    "TYPICAL_SPEED_MPS",
    "TruthModel",
    "parse_truth_model",
    "ThrusterCurve",
    "fit_thruster_curve",
    "QuadraticDrag",
    "Mismatch",
    "draw_mismatch",
    "mismatch_rhs",
    "simulate_mismatch_truth",
    "curve_thrust_from_info",
]

EFFECTS = ("curves", "lag", "quadratic", "added-mass", "current", "imu")
"""The truth-model effects, in the order they are listed and drawn."""

AXES = ("surge", "sway", "heave")
TYPICAL_SPEED_MPS = 0.2
"""Speed at which the quadratic drag term gives the same force as the cubic one it replaces [m/s]."""

_STREAM = {name: 20 + k for k, name in enumerate(EFFECTS)}  # random stream per effect: [seed, stream]
_OPTION = "--truth-model"

# (low, high) of each effect's given VALUE (inclusive), for the error message
_VALUE_RANGE = {
    "curves": (0.0, 1.5, "V"),
    "lag": (0.001, 2.0, "s"),
    "added-mass": (-0.5, 0.5, ""),
    "current": (0.0, 0.2, "m/s"),
    "imu": (0.0, 10.0, "deg"),
}


@dataclass(frozen=True)
class TruthModel:
    """Which effects are on, and the sizes given (the others are drawn from the seed).

    Attributes
    ----------
    effects : tuple of str
        Names from EFFECTS, in EFFECTS order.
    values : tuple of (str, value)
        Given sizes: a float, or for ``quadratic`` an axis name from AXES.
    """

    effects: tuple = ()
    values: tuple = ()

    def value(self, name):
        """The given size of effect `name`, or None (drawn)."""
        return dict(self.values).get(name)

    def __bool__(self):
        return bool(self.effects)

    def to_text(self):
        """The ``--truth-model`` text that gives this model back."""
        given = dict(self.values)
        return ",".join(f"{e}={given[e]}" if e in given else e for e in self.effects)


def _option_error(text):
    return ValueError(
        f"{_OPTION}: {text}; expected 'all' or a comma list of {', '.join(EFFECTS)}, each optionally "
        "NAME=VALUE (e.g. 'lag=0.3,current')"
    )


def parse_truth_model(text):
    """A TruthModel from ``--truth-model`` text: ``all`` or ``NAME[=VALUE],...`` (see the module table).

    ``all`` may be combined with values (``all,lag=0.3``). None or "" gives the empty model (no effect).

    Raises
    ------
    ValueError
        Naming ``--truth-model``: an unknown effect, a repeated one, a bad or out-of-range value.
    """
    if isinstance(text, TruthModel):
        return text
    if text is None or not str(text).strip():
        return TruthModel()
    chosen, named, values = set(), set(), {}
    for item in str(text).split(","):
        item = item.strip()
        name, _, val = item.partition("=")
        name = name.strip().lower()
        if name == "all" and not val:
            chosen |= set(EFFECTS)
            continue
        if name not in EFFECTS:
            raise _option_error(f"unknown effect {name!r}" if name else "an empty item")
        if name in named:
            raise _option_error(f"effect {name!r} given twice")
        named.add(name)
        chosen.add(name)
        if not val and "=" not in item:
            continue
        val = val.strip()
        if name == "quadratic":
            if val.lower() not in AXES:
                raise _option_error(f"quadratic={val!r}: the axis must be one of {', '.join(AXES)}")
            values[name] = val.lower()
            continue
        try:
            v = float(val)
        except ValueError:
            raise _option_error(f"{name}={val!r} is not a number") from None
        lo, hi, unit = _VALUE_RANGE[name]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise _option_error(f"{name}={val} must be in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}")
        values[name] = v
    effects = tuple(e for e in EFFECTS if e in chosen)
    return TruthModel(effects, tuple((e, values[e]) for e in effects if e in values))


# -- thruster curves ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ThrusterCurve:
    """A smooth voltage -> thrust curve: a power law on each side of a dead band.

    ``g(V) = forward_coef (V - d)^forward_exp`` for V > d, ``-reverse_coef (-d - V)^reverse_exp`` for
    V < -d, 0 for |V| <= d (d = dead_band_V); V is first clipped to [v_min, v_max] (saturation, as the
    piecewise-linear maps do beyond their end breakpoints).
    """

    name: str
    dead_band_V: float
    forward_coef: float
    forward_exp: float
    reverse_coef: float
    reverse_exp: float
    v_min: float
    v_max: float

    def thrust(self, volts):
        """Thrust [N] at `volts` (float or array)."""
        v = np.clip(np.asarray(volts, dtype=float), self.v_min, self.v_max)
        fwd = np.maximum(v - self.dead_band_V, 0.0)
        rev = np.maximum(-v - self.dead_band_V, 0.0)
        return self.forward_coef * fwd**self.forward_exp - self.reverse_coef * rev**self.reverse_exp

    def to_dict(self):
        return {
            "dead_band_V": self.dead_band_V,
            "forward": {"coefficient_N": self.forward_coef, "exponent": self.forward_exp},
            "reverse": {"coefficient_N": self.reverse_coef, "exponent": self.reverse_exp},
            "volts_range_V": [self.v_min, self.v_max],
        }

    @classmethod
    def from_dict(cls, name, d):
        """The curve recorded by :meth:`to_dict` (truth.json ``truth_model.curves.thrusters.NAME``)."""
        return cls(
            name,
            float(d["dead_band_V"]),
            float(d["forward"]["coefficient_N"]),
            float(d["forward"]["exponent"]),
            float(d["reverse"]["coefficient_N"]),
            float(d["reverse"]["exponent"]),
            float(d["volts_range_V"][0]),
            float(d["volts_range_V"][1]),
        )


def _power_law_fit(x, g):
    """(c, p) minimising sum (c x^p - g)^2 over points x > 0, g >= 0; p within [1, 3]."""
    from scipy.optimize import least_squares

    x, g = np.asarray(x, float), np.asarray(g, float)
    pos = g > 0
    if pos.sum() >= 2:
        p0, logc = np.polyfit(np.log(x[pos]), np.log(g[pos]), 1)
        p0, c0 = float(np.clip(p0, 1.05, 2.95)), float(np.exp(logc))
    else:
        p0, c0 = 1.5, float(max(g.max(), 1e-3) / max(x.max(), 1e-3) ** 1.5)
    res = least_squares(
        lambda q: q[0] * x ** q[1] - g, [c0, p0], bounds=([1e-9, 1.0], [np.inf, 3.0]), method="trf"
    )
    return float(res.x[0]), float(res.x[1])


def fit_thruster_curve(thruster_map, dead_band_V):
    """The power-law curve (ThrusterCurve) closest to a thruster's map points, by least squares.

    Parameters
    ----------
    thruster_map : odin_id.params.ThrusterMap
        The points (volts, newtons) to fit; only those beyond the dead band on each side are used.
    dead_band_V : float
        Half-width d of the dead band [V].
    """
    v, n = np.asarray(thruster_map.volts, float), np.asarray(thruster_map.newtons, float)
    fwd, rev = v > dead_band_V, v < -dead_band_V
    if fwd.sum() < 2 or rev.sum() < 2:
        raise ValueError(
            f"{_OPTION}: curves={dead_band_V:g} leaves fewer than 2 map points of thruster "
            f"{thruster_map.name} beyond the dead band on one side"
        )
    cf, pf = _power_law_fit(v[fwd] - dead_band_V, np.maximum(n[fwd], 0.0))
    cr, pr = _power_law_fit(-v[rev] - dead_band_V, np.maximum(-n[rev], 0.0))
    return ThrusterCurve(thruster_map.name, float(dead_band_V), cf, pf, cr, pr, float(v[0]), float(v[-1]))


# -- the drawn mismatch ------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuadraticDrag:
    """Drag ``D1 v + coefficient |v| v`` on `axis` (0 surge, 1 sway, 2 heave) instead of the cubic term."""

    axis: int
    coefficient: float  # [N s^2/m^2], negative like the model's drag coefficients
    replaced_cubic: float  # the D3 it replaces [N s^3/m^3]
    matched_speed_mps: float


@dataclass(frozen=True)
class Mismatch:
    """The drawn effects of a truth model (None: the effect is off).

    Attributes
    ----------
    model : TruthModel
    curves : tuple of 8 ThrusterCurve or None
    lag_s : tuple of 8 float or None
        Thrust time constants, h1..v4 [s].
    quadratic : QuadraticDrag or None
    added_mass_rel : tuple of 3 float or None
        Relative added-mass errors e (true M_f = Table's M_f (1 + e)).
    current_mps : tuple of 2 float or None
        Water velocity (x, y) in the pool frame [m/s].
    imu_rotvec_rad : tuple of 3 float or None
        Rotation body -> IMU frame as a rotation vector (axis x angle) [rad].
    """

    model: TruthModel
    curves: tuple = None
    lag_s: tuple = None
    quadratic: QuadraticDrag = None
    added_mass_rel: tuple = None
    current_mps: tuple = None
    imu_rotvec_rad: tuple = None

    def imu_rotation(self):
        """Rotation matrix body -> IMU frame (3, 3), or None without the ``imu`` effect."""
        if self.imu_rotvec_rad is None:
            return None
        from scipy.spatial.transform import Rotation

        return Rotation.from_rotvec(self.imu_rotvec_rad).as_matrix()

    def vehicle(self, params):
        """`params` with the true added masses (the parameters the dynamics use)."""
        if self.added_mass_rel is None:
            return params
        return params.replace(
            added_mass_kg=tuple(m * (1 + e) for m, e in zip(params.added_mass_kg, self.added_mass_rel))
        )

    def thrust_from_volts(self, volts, params):
        """Steady thrust (8,) or (n, 8) of each thruster at `volts`: the curves, else the maps of `params`."""
        if self.curves is None:
            return thrust_from_volts(volts, params)
        volts = np.asarray(volts, dtype=float)
        return np.stack([c.thrust(volts[..., i]) for i, c in enumerate(self.curves)], axis=-1)

    def recorded_params(self, params):
        """The truth as far as the params.toml schema can say it (truth_params.toml).

        The true added masses; with ``curves`` the thrust values at each map's own knot voltages taken
        from the true curves. The quadratic drag, lag, current and IMU rotation have no place in the
        schema (they are in truth.json).
        """
        p = self.vehicle(params)
        if self.curves is not None:
            p = p.with_thruster_newtons(
                [c.thrust(np.array(t.volts)) for c, t in zip(self.curves, p.thrusters)]
            )
            p = p.replace(description=f"{p.description}; thruster maps: the true curves at the knots")
        return p

    def to_dict(self, params):
        """truth.json's ``truth_model``: the effects, each with its drawn (or given) size.

        Every thruster's steady thrust at the knot voltages of `params`' maps (``thrust_at_knots_N``) is
        recorded for judging fitted map points, whether or not ``curves`` is on.
        """
        d = {
            "effects": list(self.model.effects),
            "spec": self.model.to_text(),
            "given": dict(self.model.values),
        }
        d["thrust_at_knots"] = {
            t.name: {
                "knots_V": list(t.volts),
                "thrust_N": self.thrust_from_volts(np.tile(np.array(t.volts)[:, None], (1, 8)), params)[
                    :, i
                ].tolist(),
            }
            for i, t in enumerate(params.thrusters)
        }
        if self.curves is not None:
            d["curves"] = {
                "fitted_to": "the truth's map points beyond the dead band (least squares)",
                "thrusters": {c.name: c.to_dict() for c in self.curves},
            }
        if self.lag_s is not None:
            d["lag"] = {"time_constant_s": dict(zip(THRUSTER_NAMES, self.lag_s))}
        if self.quadratic is not None:
            q = self.quadratic
            d["quadratic"] = {
                "axis": AXES[q.axis],
                "coefficient_N_s2_per_m2": q.coefficient,
                "replaces": f"drag_cubic_{q.axis + 1}",
                "replaced_cubic_N_s3_per_m3": q.replaced_cubic,
                "matched_speed_mps": q.matched_speed_mps,
            }
        if self.added_mass_rel is not None:
            d["added_mass"] = {
                "relative_error": list(self.added_mass_rel),
                "true_added_mass_kg": list(self.vehicle(params).added_mass_kg),
                "nominal_added_mass_kg": list(params.added_mass_kg),
            }
        if self.current_mps is not None:
            vx, vy = self.current_mps
            d["current"] = {
                "velocity_pool_mps": [vx, vy, 0.0],
                "speed_mps": math.hypot(vx, vy),
                "direction_deg": math.degrees(math.atan2(vy, vx)) % 360.0,
            }
        if self.imu_rotvec_rad is not None:
            r = np.asarray(self.imu_rotvec_rad)
            angle = float(np.linalg.norm(r))
            d["imu"] = {
                "rotation_vector_rad": r.tolist(),
                "angle_deg": math.degrees(angle),
                "axis": (r / angle).tolist() if angle > 0 else [1.0, 0.0, 0.0],
                "rotation_body_to_imu": self.imu_rotation().tolist(),
            }
        d["undefined_truth"] = [] if self.quadratic is None else [f"drag_cubic_{self.quadratic.axis + 1}"]
        return d


def draw_mismatch(model, params, seed):
    """Draw every effect of `model` for the true vehicle `params` (see the module table).

    Parameters
    ----------
    model : TruthModel or str
        The effects (a str is parsed by :func:`parse_truth_model`).
    params : VehicleParams
        The true vehicle without the mismatch (its map points are what the curves are fitted to).
    seed : int
        The run's seed; effect k draws from ``numpy.random.default_rng([seed, 20 + k])``.

    Returns
    -------
    Mismatch
    """
    model = parse_truth_model(model)

    def rng(name):
        return np.random.default_rng([int(seed), _STREAM[name]])

    kw = {}
    on = set(model.effects)
    if "curves" in on:
        given = model.value("curves")
        d = rng("curves").uniform(0.3, 0.5, 8) if given is None else np.full(8, given)
        kw["curves"] = tuple(fit_thruster_curve(t, float(di)) for t, di in zip(params.thrusters, d))
    if "lag" in on:
        given = model.value("lag")
        tau = rng("lag").uniform(0.05, 0.3, 8) if given is None else np.full(8, given)
        kw["lag_s"] = tuple(float(v) for v in tau)
    if "quadratic" in on:
        given = model.value("quadratic")
        axis = int(rng("quadratic").integers(3)) if given is None else AXES.index(given)
        d3 = params.drag_cubic[axis]
        kw["quadratic"] = QuadraticDrag(axis, d3 * TYPICAL_SPEED_MPS, d3, TYPICAL_SPEED_MPS)
    if "added-mass" in on:
        given = model.value("added-mass")
        e = rng("added-mass").uniform(-0.1, 0.1, 3) if given is None else np.full(3, given)
        kw["added_mass_rel"] = tuple(float(v) for v in e)
    if "current" in on:
        r = rng("current")
        speed, direction = r.uniform(0.01, 0.03), r.uniform(0.0, 2 * np.pi)
        if model.value("current") is not None:
            speed = model.value("current")
        kw["current_mps"] = (float(speed * np.cos(direction)), float(speed * np.sin(direction)))
    if "imu" in on:
        r = rng("imu")
        axis = r.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.deg2rad(r.uniform(0.25, 1.0))
        if model.value("imu") is not None:
            angle = np.deg2rad(model.value("imu"))
        kw["imu_rotvec_rad"] = tuple(float(v) for v in axis * angle)
    return Mismatch(model, **kw)


# -- the truth's right-hand side ----------------------------------------------------------------------


@dataclass(frozen=True)
class _Physics:
    """Constants of :func:`mismatch_rhs` (from the true vehicle and the mismatch)."""

    m: float
    G: float
    rgv: float
    cb: tuple
    mf: tuple
    mi: tuple
    ji: tuple
    d1: tuple
    d3: tuple
    r1: tuple
    r3: tuple
    quad_axis: int
    quad_coef: float
    current: np.ndarray  # (3,) pool frame
    B: np.ndarray  # (6, 8) thrusts -> six DOF control (the TCMs)
    lag_s: np.ndarray  # (8,) or None


def _physics(params, mm):
    p = mm.vehicle(params)
    mf = tuple(p.added_mass_kg)
    ji = tuple(a + b for a, b in zip(p.inertia_kgm2, p.added_inertia_kgm2))
    cur = np.zeros(3) if mm.current_mps is None else np.array([mm.current_mps[0], mm.current_mps[1], 0.0])
    q = mm.quadratic
    return _Physics(
        m=p.m_kg,
        G=p.net_weight_N,
        rgv=p.rho_g_V_N,
        cb=tuple(p.cb_m),
        mf=mf,
        mi=tuple(p.m_kg + a for a in mf),
        ji=ji,
        d1=tuple(p.drag_lin),
        d3=tuple(p.drag_cubic),
        r1=tuple(p.rot_drag_lin),
        r3=tuple(p.rot_drag_cubic),
        quad_axis=-1 if q is None else q.axis,
        quad_coef=0.0 if q is None else q.coefficient,
        current=cur,
        B=thrusts_to_control(np.eye(8), p).T,
        lag_s=None if mm.lag_s is None else np.array(mm.lag_s),
    )


def mismatch_rhs(z, thrust_cmd, force_body, c):
    """Time derivative of the truth state z: 12 model states, then (with lag) 8 thrusts [N].

    Parameters
    ----------
    z : ndarray, shape (12,) or (20,)
        Pool-frame position, Euler angles, body velocity over ground, body rates; with lag, the thrusts.
    thrust_cmd : ndarray, shape (8,)
        Steady thrust of each thruster at the commanded voltage (the curves or the true maps) [N].
    force_body : ndarray, shape (3,)
        Extra body-frame force (the tether) [N].
    c : _Physics

    Notes
    -----
    The drag uses the velocity relative to the water ``nu - R^T v_current``; on the quadratic axis it is
    ``D1 v + D2 |v| v``. Inertia, Coriolis/Munk and restoring terms are the foundation's (docs/model.md).
    """
    phi, th = z[3], z[4]
    n1, n2, n3, o1, o2, o3 = z[6], z[7], z[8], z[9], z[10], z[11]
    g = z[12:20] if c.lag_s is not None else thrust_cmd
    u = c.B @ g
    u[:3] += force_body
    R = body_to_pool(z)
    bdot = R @ z[6:9]
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
    phid = o1 + (o2 * sf + o3 * cf) * st / ct
    thd = o2 * cf - o3 * sf
    psid = (sf * o2 + cf * o3) / ct
    # drag on the velocity relative to the water
    vr = z[6:9] - R.T @ c.current
    dnu = [c.d1[i] * vr[i] + c.d3[i] * vr[i] ** 3 for i in range(3)]
    if c.quad_axis >= 0:
        a = c.quad_axis
        dnu[a] = c.d1[a] * vr[a] + c.quad_coef * abs(vr[a]) * vr[a]
    dom = [c.r1[i] * w + c.r3[i] * w**3 for i, w in enumerate((o1, o2, o3))]
    mi, mf, ji, G, rgv = c.mi, c.mf, c.ji, c.G, c.rgv
    xb, yb, zb = c.cb
    n1d = (-mi[2] * n3 * o2 + mi[1] * n2 * o3 + dnu[0] - G * st + u[0]) / mi[0]
    n2d = (mi[2] * n3 * o1 - mi[0] * n1 * o3 + dnu[1] + G * ct * sf + u[1]) / mi[1]
    n3d = (-mi[1] * n2 * o1 + mi[0] * n1 * o2 + dnu[2] + G * ct * cf + u[2]) / mi[2]
    o1d = (
        (ji[1] - ji[2]) * o2 * o3
        + (mf[1] - mf[2]) * n2 * n3
        + dom[0]
        + rgv * (-yb * ct * cf + zb * ct * sf)
        + u[3]
    ) / ji[0]
    o2d = (
        (ji[2] - ji[0]) * o1 * o3 + (mf[2] - mf[0]) * n1 * n3 + dom[1] + rgv * (zb * st + xb * ct * cf) + u[4]
    ) / ji[1]
    o3d = (
        (ji[0] - ji[1]) * o1 * o2
        + (mf[0] - mf[1]) * n1 * n2
        + dom[2]
        + rgv * (-xb * ct * sf - yb * st)
        + u[5]
    ) / ji[2]
    out = [bdot[0], bdot[1], bdot[2], phid, thd, psid, n1d, n2d, n3d, o1d, o2d, o3d]
    if c.lag_s is not None:
        return np.concatenate([out, (thrust_cmd - g) / c.lag_s])
    return np.array(out)


def _rhs_t(t, z, thrust_cmd, force_body, c):
    return mismatch_rhs(z, thrust_cmd, force_body, c)


def simulate_mismatch_truth(
    commander,
    truth_params,
    mismatch,
    x0,
    seconds,
    tether=None,
    period_s=0.03,
    rate_hz=100,
    progress=None,
    rtol=1e-9,
    atol=1e-11,
):
    """Closed-loop truth with the mismatch effects; the same loop as ``truth.simulate_truth``.

    Every `period_s` the commander sees the true state (over ground) and commands voltages (rounded to
    1 mV); they are held for the period. The tether force is evaluated from the state at the period's
    start. Each period is one ``solve_ivp`` (DOP853) of :func:`mismatch_rhs`. With lag the thrusts start
    at their steady value for the first command.

    Parameters
    ----------
    commander : callable (t, x) -> volts (8,)
    truth_params : VehicleParams
        The true vehicle without the mismatch (Mismatch.vehicle adds the added-mass error).
    mismatch : Mismatch
    x0 : array_like, shape (12,)
    seconds : float
    tether : TetherDrag, optional
        Default ``TetherDrag()`` (the default truth's tether).
    period_s, rate_hz : float
        Control period [s] (a whole number of output samples) and output rate [Hz].
    progress : callable(int), optional
    rtol, atol : float
        solve_ivp tolerances.

    Returns
    -------
    TruthRun
        With ``thrust`` (n, 8): the thrust of each thruster at the output times [N].
    """
    from scipy.integrate import solve_ivp

    per, n_per = control_periods(seconds, period_s, rate_hz)
    tether = TetherDrag() if tether is None else tether
    c = _physics(truth_params, mismatch)
    maps = mismatch.vehicle(truth_params)
    t_out = np.arange(n_per * per + 1) / rate_hz
    xs = np.empty((t_out.size, 12))
    thrust = np.empty((t_out.size, 8))
    z = np.asarray(x0, dtype=float).copy()
    volts = np.empty((n_per, 8))
    for k in range(n_per):
        i0, i1 = k * per, (k + 1) * per
        t0, t1 = t_out[i0], t_out[i1]
        v = np.round(np.asarray(commander(t0, z[:12]), dtype=float), 3)
        volts[k] = v
        g_cmd = mismatch.thrust_from_volts(v, maps)
        if k == 0:
            xs[0], thrust[0] = z[:12], g_cmd
            if c.lag_s is not None:
                z = np.concatenate([z, g_cmd])
        f_body = tether.body_force(z[:12])
        res = solve_ivp(
            _rhs_t,
            (t0, t1),
            z,
            args=(g_cmd, f_body, c),
            method="DOP853",
            t_eval=t_out[i0 : i1 + 1],
            rtol=rtol,
            atol=atol,
        )
        if not res.success:
            raise RuntimeError(f"the mismatched truth failed to integrate at t = {t0:.2f} s: {res.message}")
        xs[i0 + 1 : i1 + 1] = res.y[:12, 1:].T
        if c.lag_s is not None:
            thrust[i0 + 1 : i1 + 1] = res.y[12:, 1:].T
        else:  # held for the period: the thrust in force from each sample on
            thrust[i0 : i1 + 1] = g_cmd
        z = res.y[:, -1].copy()
        if progress is not None:
            progress(k + 1)
    return TruthRun(t_out, xs, t_out[: n_per * per : per].copy(), volts, thrust=thrust)


def curve_thrust_from_info(info, thruster, volts):
    """Steady true thrust [N] of `thruster` at `volts` from a truth.json dict, or None without curves.

    For judging fitted map points at knot voltages other than those recorded in ``thrust_at_knots``.
    """
    tm = (info or {}).get("truth_model") or {}
    curves = (tm.get("curves") or {}).get("thrusters")
    if not curves:
        return None
    return ThrusterCurve.from_dict(thruster, curves[thruster]).thrust(volts)
