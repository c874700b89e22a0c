"""Synthetic overhead pool video: a physically placed ODIN in a rendered pool, with water effects.

The standard call::

    r = Renderer(camera, PoolScene(), RenderEffects(), seed=1)   # precomputes the static pool once
    frame, info = r.render(k, pose, blur_poses)                  # uint8 BGR image, info["centre_px"]
    write_video("video.mkv", r, poses, fps=30.0, codec="ffv1")    # every frame, progress bar

All geometry comes from video/calibration.py (the tracker uses the same module). Every pixel's ray is
traced: through the lens (distortion), to the flat water surface, bent by Snell's law, then to the
pool floor or a wall, or to ODIN's 65 cm sphere (exact ray-sphere intersection at the vehicle's true
position and attitude, 3 x 3 supersampled, 2 x 2 when its window spans 30 px or more). So the vehicle appears exactly where refraction and
perspective put it; ``info["centre_px"]`` is the image of the sphere centre
(:func:`odin_id.video.calibration.project_underwater_points`).

The water is at deck level (the deck, coping and markings lie in the surface plane z = 0).
Effects (RenderEffects; default sizes in docs/synth.md): caustics on the floor and walls, a moving
glare patch, surface ripples that shift what is seen through the water by a fraction of a pixel,
bubble bursts, a person passing on the deck and optional vehicle occlusions, motion blur over the
exposure, sensor noise; off by default, the conditions of a busy pool: swimmers crossing over the
vehicle, a tether from its top to the deck, sun glitter on the surface and clouds dimming the light.
Frame k uses its own random stream (seed, k): frames are reproducible one by one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from odin_id.model import body_to_pool
from odin_id.params import HULL_RADIUS_M
from odin_id.video.calibration import (
    N_WATER,
    project_surface_points,
    project_underwater_points,
    refracted_directions,
    surface_points_from_pixels,
)
from odin_id.video.frames import video_writer

__all__ = [
    "PoolScene",
    "RenderEffects",
    "Renderer",
    "write_video",
    "CODECS",
    "measure_markers",
    "pose_at",
]

CODECS = {"ffv1": ("FFV1", ".mkv"), "mp4v": ("mp4v", ".mp4")}

# colours (BGR, 0..255)
_DECK = np.array([178.0, 184.0, 188.0])
_COPING = np.array([236.0, 240.0, 242.0])
_MARK = np.array([25.0, 25.0, 30.0])
_FLOOR = np.array([214.0, 196.0, 128.0])
_WALL = np.array([226.0, 210.0, 150.0])
_LANE = np.array([110.0, 45.0, 20.0])
_WATER = np.array([150.0, 118.0, 38.0])
_HULL = np.array([40.0, 195.0, 238.0])
_MOUNT = np.array([55.0, 55.0, 60.0])
_HEADING = np.array([35.0, 35.0, 215.0])


@dataclass(frozen=True)
class PoolScene:
    """The pool: a rectangle of `length_m` x `width_m` x `depth_m` with lane lines along x.

    Attributes
    ----------
    length_m, width_m, depth_m : float
    lane_spacing_m : float, default 2.0
        Lane lines on the floor at y = spacing, 2 spacing, ... (black-blue stripes, T ends 2 m from walls).
    coping_m : float, default 0.35
        White coping band around the water [m].
    marker_radius_m : float, default 0.12
        Dark discs on the coping whose pool coordinates are known (calibration markings).
    n_water : float, default 1.333
    """

    length_m: float = 25.0
    width_m: float = 16.0
    depth_m: float = 5.0
    lane_spacing_m: float = 2.0
    coping_m: float = 0.35
    marker_radius_m: float = 0.12
    n_water: float = N_WATER

    def lane_lines(self):
        ys = np.arange(
            self.lane_spacing_m, self.width_m - 0.5 * self.lane_spacing_m + 1e-9, self.lane_spacing_m
        )
        return ys

    def markers(self):
        """Calibration markings on the coping: (n, 2) pool (x, y) [m], in the surface plane."""
        off = self.coping_m / 2
        L, W = self.length_m, self.width_m
        pts = [
            (-off, -off),
            (L + off, -off),
            (L + off, W + off),
            (-off, W + off),
            (L / 2, -off),
            (L / 2, W + off),
            (L / 4, -off),
            (3 * L / 4, W + off),
        ]
        pts += [(-off, y) for y in self.lane_lines()[::2]] + [(L + off, y) for y in self.lane_lines()[1::2]]
        return np.array(pts, dtype=float)


@dataclass(frozen=True)
class RenderEffects:
    """Water and camera effects (sizes; 0 / False / () switches one off). See docs/synth.md.

    Attributes
    ----------
    caustics : float, default 0.12
        Relative brightness of the caustic pattern on the floor and walls (1 sigma of the modulation).
    caustic_period_s : float, default 3.0
        The caustic pattern loops with this period [s].
    glare : float, default 70.0
        Peak brightness added by the moving glare patch [grey levels].
    ripple_px : float, default 0.25
        Amplitude of the apparent image shift through the water caused by surface ripples [px].
    bubbles_per_min : float, default 2.0
        Rate of bubble bursts from the thrusters [1/min] (each about 1.5 s).
    passer : bool, default True
        A person walks along the deck once per run (an occluder that never covers the water).
    occlusions : tuple of (t_start, duration), default ()
        Frame times [s, video clock from frame 0] at which a floating board covers the vehicle.
    exposure_s : float, default 1/60
        Exposure time for motion blur [s] (0: none).
    noise : float, default 1.5
        Sensor (luminance) noise, 1 sigma [grey levels].
    swimmers : tuple of (t_start, duration), default ()
        A swimmer (dark suit, skin-coloured head, arms and legs, about 1.8 m long, arms stroking) crosses
        the surface over the vehicle in each interval [s, video clock]: halfway through it is right above
        the vehicle's image, and it hides what is under it.
    swimmer_travel_m : float, default 4.0
        Distance a swimmer covers in its interval [m].
    tether : bool, default False
        A yellow cable from the vehicle's top to the deck point `tether_anchor_m`: it rises from the top
        to the surface over a horizontal run of about twice the depth (a sagging curve that sways
        sideways over time, refracted point by point), then floats to the anchor.
    tether_anchor_m : (float, float), default (12.5, -0.4)
        Pool (x, y) where the tether leaves the water onto the deck [m].
    tether_diameter_m : float, default 0.03
        Drawn thickness of the cable [m] (at least 1 px).
    glitter : float, default 0.0
        Mean number of sun glints per frame: small bright specular spots on the surface (new places every
        frame), spread over a sun-glitter patch a fifth of the image across that drifts over the water.
    clouds : tuple of (t_start, duration), default ()
        Intervals [s] in which a cloud dims the whole image by `cloud_dimming` (a smooth ramp down over
        the first third, back up over the last third).
    cloud_dimming : float, default 0.3
        Relative dimming at the cloud's darkest.
    """

    caustics: float = 0.12
    caustic_period_s: float = 3.0
    glare: float = 70.0
    ripple_px: float = 0.25
    bubbles_per_min: float = 2.0
    passer: bool = True
    occlusions: tuple = ()
    exposure_s: float = 1.0 / 60.0
    noise: float = 1.5
    swimmers: tuple = ()
    swimmer_travel_m: float = 4.0
    tether: bool = False
    tether_anchor_m: tuple = (12.5, -0.4)
    tether_diameter_m: float = 0.03
    glitter: float = 0.0
    clouds: tuple = ()
    cloud_dimming: float = 0.3

    @classmethod
    def none(cls):
        """All effects off (geometry checks)."""
        return cls(
            caustics=0.0,
            glare=0.0,
            ripple_px=0.0,
            bubbles_per_min=0.0,
            passer=False,
            occlusions=(),
            exposure_s=0.0,
            noise=0.0,
        )

    def to_dict(self):
        return dataclasses.asdict(self)


def pose_at(t, truth_t, truth_x):
    """Pose (x, y, z, roll, pitch, yaw) at time(s) `t` interpolated from truth samples (yaw unwrapped)."""
    cols = [np.interp(t, truth_t, truth_x[:, i]) for i in range(5)]
    cols.append(np.interp(t, truth_t, np.unwrap(truth_x[:, 5])))
    return np.stack(cols, axis=-1)


def _smooth_field(rng, shape, n_waves, scale):
    """Sum of random plane waves on a grid (h, w), values ~ N(0, 1)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.zeros(shape, np.float32)
    for _ in range(n_waves):
        a = rng.uniform(0, 2 * np.pi)
        k = rng.uniform(0.6, 1.4) * 2 * np.pi / scale
        ph = rng.uniform(0, 2 * np.pi)
        out += np.cos(k * (np.cos(a) * xx + np.sin(a) * yy) + ph).astype(np.float32)
    return out / np.sqrt(n_waves / 2)


class Renderer:
    """Renders frames of ODIN in the pool for one camera (see the module docstring).

    Parameters
    ----------
    camera : odin_id.video.calibration.CameraModel
    scene : PoolScene
    effects : RenderEffects
    seed : int
    duration_s : float, default 60
        Video length [s] (places the deck passer and the bubble bursts).
    """

    _SS = 3  # supersampling per axis for the vehicle (2 when it is large in the image)
    _BANK = 32  # frames in the caustic / ripple loops
    _RIPPLE_BANK = 16  # ripple frames whose remap tables are cached (~5.5 MB each at 1280x720)

    def __init__(self, camera, scene=PoolScene(), effects=RenderEffects(), seed=0, duration_s=60.0):
        self.camera, self.scene, self.effects, self.seed = camera, scene, effects, int(seed)
        self.duration_s = float(duration_s)
        w, h = camera.size
        self.size = (w, h)
        rng = np.random.default_rng([self.seed, 7])
        self._build_background()
        self._build_banks(rng)
        self._build_events(rng)

    # -- static scene ----------------------------------------------------------------------------------
    def _build_background(self):
        w, h = self.size
        sc = self.scene
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        px = np.stack([uu, vv], axis=-1).reshape(-1, 2)
        sxy = surface_points_from_pixels(px, self.camera)
        x, y = sxy[:, 0], sxy[:, 1]
        inside = (x > 0) & (x < sc.length_m) & (y > 0) & (y < sc.width_m)
        col = np.empty((px.shape[0], 3))
        # deck: concrete slabs, coping band, markers
        out = ~inside
        dx = np.maximum.reduce([-x, x - sc.length_m, np.zeros_like(x)])
        dy = np.maximum.reduce([-y, y - sc.width_m, np.zeros_like(y)])
        edge = np.maximum(dx, dy)
        joints = (np.abs(((x + 0.02) % 1.0) - 0.5) > 0.485) | (np.abs(((y + 0.02) % 1.0) - 0.5) > 0.485)
        col[out] = _DECK
        col[out & joints] = _DECK * 0.85
        col[out & (edge < sc.coping_m)] = _COPING
        for m in sc.markers():
            d = np.hypot(x - m[0], y - m[1])
            col[out & (d < sc.marker_radius_m)] = _MARK
        # water: refracted rays to the floor or a wall
        d = refracted_directions(sxy[inside], self.camera.position_m, sc.n_water)
        S = sxy[inside]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = sc.depth_m / d[:, 2]
            tx = np.where(
                d[:, 0] > 0,
                (sc.length_m - S[:, 0]) / d[:, 0],
                np.where(d[:, 0] < 0, -S[:, 0] / d[:, 0], np.inf),
            )
            ty = np.where(
                d[:, 1] > 0,
                (sc.width_m - S[:, 1]) / d[:, 1],
                np.where(d[:, 1] < 0, -S[:, 1] / d[:, 1], np.inf),
            )
        t = np.minimum.reduce([t_floor, tx, ty])
        P = np.column_stack([S, np.zeros(len(S))]) + t[:, None] * d
        floor = t_floor <= np.minimum(tx, ty)
        c = np.where(floor[:, None], _FLOOR, _WALL)
        fx, fy = P[:, 0], P[:, 1]
        grout = (np.abs((fx % 0.25) - 0.125) > 0.115) | (np.abs((fy % 0.25) - 0.125) > 0.115)
        wall_grout = np.abs((P[:, 2] % 0.25) - 0.125) > 0.115
        c = np.where((floor & grout)[:, None] | (~floor & wall_grout)[:, None], c * 0.9, c)
        lane = np.zeros(len(S), bool)
        for yl in sc.lane_lines():
            stripe = (np.abs(fy - yl) < 0.125) & (fx > 2.0) & (fx < sc.length_m - 2.0)
            tee = (np.abs(fy - yl) < 0.5) & (
                (np.abs(fx - 2.0) < 0.125) | (np.abs(fx - (sc.length_m - 2.0)) < 0.125)
            )
            lane |= floor & (stripe | tee)
            # lane targets on the end walls
            lane |= (
                (~floor)
                & (np.abs(fy - yl) < 0.125)
                & (P[:, 2] > 0.3)
                & (P[:, 2] < 1.3)
                & ((fx < 1e-6) | (fx > sc.length_m - 1e-6))
            )
        c[lane] = _LANE
        att = np.exp(-t / 14.0)[:, None]
        col[inside] = c * att + _WATER * (1 - att)
        self._surface_xy = sxy.reshape(h, w, 2)
        self.background = col.reshape(h, w, 3).astype(np.float32)
        self.water_mask = inside.reshape(h, w)
        rows, cols = np.nonzero(self.water_mask.any(axis=1))[0], np.nonzero(self.water_mask.any(axis=0))[0]
        m = 4  # the low-resolution effect fields spill a few pixels past the water's edge
        self._wbox = (
            (max(rows[0] - m, 0), min(rows[-1] + m + 1, h), max(cols[0] - m, 0), min(cols[-1] + m + 1, w))
            if rows.size
            else (0, h, 0, w)
        )
        self._caustic_weight = (inside.reshape(h, w).astype(np.float32))[..., None]
        fxy = np.full((px.shape[0], 2), np.nan)
        # caustic pattern coordinates: floor (x, y); walls get their depth mixed in
        fxy[inside] = P[:, :2] + np.outer(P[:, 2], [0.8, 0.6])
        self._floor_xy = fxy.reshape(h, w, 2)

    def _build_banks(self, rng):
        w, h = self.size
        fx = self.effects
        lw, lh = max(8, w // 2), max(8, h // 2)
        self._low = (lw, lh)
        # caustics: evaluated at the floor points seen by a low-res grid, looping in time
        fl = cv2.resize(
            np.nan_to_num(self._floor_xy.astype(np.float32)), (lw, lh), interpolation=cv2.INTER_AREA
        )
        X, Y = fl[..., 0], fl[..., 1]
        wl = cv2.resize(self._caustic_weight[..., 0], (lw, lh), interpolation=cv2.INTER_AREA)
        nw = 5
        waves = [
            (rng.uniform(0, 2 * np.pi), rng.uniform(2.0, 4.0), rng.uniform(0, 2 * np.pi), rng.choice([1, 2]))
            for _ in range(nw)
        ]
        # the modulation factor 1 + a * (caustic - mean) at low resolution, zero on the deck
        self._caustic = np.empty((self._BANK, lh, lw), np.float32)
        for k in range(self._BANK):
            ph = 2 * np.pi * k / self._BANK
            s = sum(np.sin(kk * (np.cos(a) * X + np.sin(a) * Y) + p0 + m * ph) for a, kk, p0, m in waves)
            net = (1.0 - np.abs(s) / np.sqrt(nw)).clip(0, 1) ** 3
            self._caustic[k] = 1.0 + fx.caustics * wl * (net - net.mean()) / max(net.std(), 1e-6)
        # ripples: smooth displacement fields in pixels, looping
        base = [_smooth_field(rng, (lh, lw), 6, 0.3 * lw) for _ in range(2)]
        base2 = [_smooth_field(rng, (lh, lw), 6, 0.3 * lw) for _ in range(2)]
        self._ripple = np.empty((self._BANK, 2, lh, lw), np.float32)
        for k in range(self._BANK):
            a = 2 * np.pi * k / self._BANK
            for j in range(2):
                self._ripple[k, j] = np.cos(a) * base[j] + np.sin(a) * base2[j]
        self._ripple *= fx.ripple_px / max(1e-6, float(np.abs(self._ripple).max())) * wl[None, None]
        mapx, mapy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self._map_id = (mapx, mapy)
        self._ripple_cache = {}
        # sensor noise bank (cropped at random offsets per frame)
        # luminance noise (the same on the three channels): realistic for a colour camera after its
        # processing, and it keeps lossless FFV1 files a third smaller than independent channel noise
        self._noise = (
            np.repeat((fx.noise * rng.standard_normal((4, h + 16, w + 16, 1))).astype(np.float32), 3, axis=3)
            if fx.noise > 0
            else None
        )
        # glare sprite
        gs = max(8, int(0.07 * w))
        gy, gx = np.mgrid[-2 * gs : 2 * gs + 1, -3 * gs : 3 * gs + 1].astype(np.float32)
        self._glare = np.exp(-0.5 * ((gx / (1.5 * gs)) ** 2 + (gy / gs) ** 2)).astype(np.float32)

    def _build_events(self, rng):
        fx = self.effects
        T = max(self.duration_s, 1e-3)
        n_b = rng.poisson(fx.bubbles_per_min * T / 60.0) if fx.bubbles_per_min > 0 else 0
        self._bursts = [(rng.uniform(0, T), rng.integers(1 << 30)) for _ in range(n_b)]
        self._passer = (
            (rng.uniform(0.2, 0.8) * T, rng.uniform(6.0, 10.0), rng.choice([0, 1])) if fx.passer else None
        )
        self._glare_path = rng.uniform(0, 2 * np.pi, 4)
        # the busy-pool effects draw from a stream of their own: the default effects' draws are unchanged
        brng = np.random.default_rng([self.seed, 11])
        self._swim_dirs = brng.uniform(0, 2 * np.pi, len(fx.swimmers))
        self._tether_phase = float(brng.uniform(0, 2 * np.pi))
        self._glitter_path = brng.uniform(0, 2 * np.pi, 2)

    # -- per frame -------------------------------------------------------------------------------------
    def _window(self, centre_px, depth, grow=1.0):
        K = self.camera.matrix
        h = self.camera.position_m[2]
        half = int(np.ceil(grow * 1.25 * K[0, 0] * HULL_RADIUS_M / (h + depth / self.scene.n_water))) + 3
        w, hh = self.size
        u0, v0 = int(np.floor(centre_px[0])) - half, int(np.floor(centre_px[1])) - half
        u1, v1 = u0 + 2 * half + 2, v0 + 2 * half + 2
        return max(u0, 0), max(v0, 0), min(u1, w), min(v1, hh)

    def _vehicle(self, frame, poses):
        """Ray-trace the sphere for each blur pose into `frame` (float32, in place).

        Returns the image of the centre and the silhouette (u0, v0, bool mask of the pixels at least half
        covered) or None."""
        p0 = poses[len(poses) // 2]
        centre = project_underwater_points(p0[None, :3], self.camera, self.scene.n_water)[0]
        for grow in (1.0, 1.6, 2.5):
            win = self._window(centre, p0[2], grow)
            if win[2] <= win[0] or win[3] <= win[1]:
                return centre, None
            acc, cov, ss = self._trace(win, poses)
            # the silhouette must not touch the window's edge (unless that is the image's edge)
            w, h = self.size
            edge = np.zeros_like(cov, dtype=bool)
            if win[0] > 0:
                edge[:, 0] = True
            if win[2] < w:
                edge[:, -1] = True
            if win[1] > 0:
                edge[0, :] = True
            if win[3] < h:
                edge[-1, :] = True
            if not np.any(cov[edge] > 0):
                break
        u0, v0, u1, v1 = win
        nsub = ss * ss * len(poses)
        bg = frame[v0:v1, u0:u1]
        frame[v0:v1, u0:u1] = ((acc + (nsub - cov)[..., None] * bg) / nsub).astype(np.float32)
        return centre, (u0, v0, cov >= 0.5 * nsub)

    def _trace(self, win, poses):
        """Supersampled colour sums and hit counts of the sphere over window `win` for the blur poses."""
        u0, v0, u1, v1 = win
        ss = self._SS if (u1 - u0) < 30 else 2
        off = (np.arange(ss) + 0.5) / ss - 0.5
        uu = (np.arange(u0, u1)[:, None] + off[None, :]).ravel()
        vv = (np.arange(v0, v1)[:, None] + off[None, :]).ravel()
        U, V = np.meshgrid(uu, vv)
        S = self._surface_at(U.ravel(), V.ravel())
        d = refracted_directions(S, self.camera.position_m, self.scene.n_water)
        S3 = np.column_stack([S, np.zeros(len(S))])
        acc = np.zeros((len(S), 3))
        cov = np.zeros(len(S))
        light = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
        mounts = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.radians([45, 135, 225, 315])])
        r = HULL_RADIUS_M
        for p in poses:
            c = p[:3]
            oc = S3 - c
            b = np.einsum("ij,ij->i", d, oc)
            disc = b * b - (np.einsum("ij,ij->i", oc, oc) - r * r)
            hit = disc >= 0
            if not hit.any():
                continue
            t = -b[hit] - np.sqrt(disc[hit])
            P = S3[hit] + t[:, None] * d[hit]
            n = (P - c) / r
            Rb = body_to_pool(p)
            nb = n @ Rb  # body-frame normals (R^T n)
            col = np.tile(_HULL, (len(nb), 1))
            mount = (nb @ mounts.T).max(axis=1) > np.cos(np.radians(17))
            col[mount] = _MOUNT
            head = (nb[:, 2] < -0.15) & (np.abs(nb[:, 1]) < 0.14) & (nb[:, 0] > 0)
            col[head] = _HEADING
            diff = np.clip(n @ light, 0, None)
            hv = light - d[hit]
            hv /= np.linalg.norm(hv, axis=1, keepdims=True)
            spec = 0.35 * np.clip(np.einsum("ij,ij->i", n, hv), 0, None) ** 30
            shade = col * (0.32 + 0.68 * diff)[:, None] + 255.0 * spec[:, None]
            att = np.exp(-t / 14.0)[:, None]
            acc[hit] += shade * att + _WATER * (1 - att)
            cov[hit] += 1.0
        hw, ww = v1 - v0, u1 - u0
        acc = acc.reshape(hw, ss, ww, ss, 3).sum(axis=(1, 3))
        cov = cov.reshape(hw, ss, ww, ss).sum(axis=(1, 3))
        return acc, cov, ss

    def _ripple_maps(self, j):
        """Fixed-point remap tables of ripple loop frame j (built on first use, then reused)."""
        if j not in self._ripple_cache:
            w, h = self.size
            r0, r1, c0, c1 = self._wbox  # only the water (and its rim) ripples
            rp = self._ripple[j * self._BANK // self._RIPPLE_BANK]
            mx = (
                self._map_id[0][r0:r1, c0:c1]
                + cv2.resize(rp[0], (w, h), interpolation=cv2.INTER_LINEAR)[r0:r1, c0:c1]
            )
            my = (
                self._map_id[1][r0:r1, c0:c1]
                + cv2.resize(rp[1], (w, h), interpolation=cv2.INTER_LINEAR)[r0:r1, c0:c1]
            )
            self._ripple_cache[j] = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        return self._ripple_cache[j]

    def _surface_at(self, u, v):
        """Surface points of subpixel positions: bilinear in the per-pixel ray map (exact at pixel centres).

        The map is smooth (lens distortion over a fraction of a pixel), so the interpolation error is far
        below 1e-4 px; near the image border it falls back to the exact inverse projection.
        """
        w, h = self.size
        iu, iv = np.floor(u).astype(int), np.floor(v).astype(int)
        ok = (iu >= 0) & (iv >= 0) & (iu < w - 1) & (iv < h - 1)
        out = np.empty((u.size, 2))
        if (~ok).any():
            out[~ok] = surface_points_from_pixels(np.column_stack([u[~ok], v[~ok]]), self.camera)
        a, b = (u - iu)[ok, None], (v - iv)[ok, None]
        m = self._surface_xy
        i, j = iv[ok], iu[ok]
        out[ok] = (
            (1 - a) * (1 - b) * m[i, j]
            + a * (1 - b) * m[i, j + 1]
            + (1 - a) * b * m[i + 1, j]
            + a * b * m[i + 1, j + 1]
        )
        return out

    def render(self, k, pose, blur_poses=None, t_s=None):
        """Frame `k` with ODIN at `pose` (x, y, z, roll, pitch, yaw) [m, rad], pool frame.

        Parameters
        ----------
        k : int
            Frame index (selects the frame's random stream and the loops' phase).
        pose : array_like, shape (6,), or None
            None: the empty pool (no vehicle, no bubbles; ``centre_px`` is NaN), e.g. glare-only frames.
        blur_poses : array_like, shape (m, 6), optional
            Poses over the exposure (motion blur); default just `pose`.
        t_s : float, optional
            Frame time from frame 0 [s] (default k / 30).

        Returns
        -------
        frame : ndarray, (h, w, 3) uint8, BGR
        info : dict
            ``centre_px`` (image of the sphere centre [px]), ``occluded`` (bool: a board covers the
            vehicle, or swimmers hide more than half of its silhouette), ``visible_fraction`` (the share of
            the silhouette that no board or swimmer hides; 1 when nothing does).
        """
        fx = self.effects
        t = k / 30.0 if t_s is None else float(t_s)
        rng = np.random.default_rng([self.seed, int(k)])
        empty = pose is None
        pose = np.full(6, np.nan) if empty else np.asarray(pose, dtype=float)
        poses = np.asarray(blur_poses, dtype=float) if blur_poses is not None else pose[None]
        w, h = self.size
        phase = (t / max(fx.caustic_period_s, 1e-6)) % 1.0 * self._BANK
        kb = int(phase) % self._BANK
        frame = self.background.copy()
        r0, r1, c0, c1 = self._wbox
        if fx.caustics > 0:
            caus = cv2.resize(self._caustic[kb], (w, h), interpolation=cv2.INTER_LINEAR)
            frame[r0:r1, c0:c1] *= caus[r0:r1, c0:c1, None]
        centre, silhouette = (np.full(2, np.nan), None) if empty else self._vehicle(frame, poses)
        occluded = False
        cover = None  # what hides the vehicle (uint8 (h, w)), drawn only while a swimmer is in the frame
        for o0, od in fx.occlusions:
            if o0 <= t < o0 + od and not empty:
                occluded = True
                rad = int(round(2.2 * self.camera.matrix[0, 0] * HULL_RADIUS_M / self.camera.position_m[2]))
                cv2.circle(
                    frame,
                    (int(round(centre[0])), int(round(centre[1]))),
                    rad,
                    (70.0, 80.0, 60.0),
                    -1,
                    cv2.LINE_AA,
                )
        if fx.tether and not empty:
            self._draw_tether(frame, pose, t)
        if not empty:
            self._bubbles(frame, t, pose, rng)
        if fx.glitter > 0:
            self._add_glitter(frame, t, k)
        if fx.swimmers:
            cover = self._draw_swimmers(frame, t, centre)
        if fx.glare > 0:
            self._add_glare(frame, t, rng)
        if self._passer is not None:
            self._draw_passer(frame, t)
        if fx.clouds:
            frame *= np.float32(self._cloud_factor(t))
        visible = 0.0 if occluded else 1.0
        if cover is not None and silhouette is not None and not occluded:
            u0, v0, sil = silhouette
            hidden = cover[v0 : v0 + sil.shape[0], u0 : u0 + sil.shape[1]] > 0
            visible = 1.0 - np.count_nonzero(hidden & sil) / max(np.count_nonzero(sil), 1)
            occluded = visible < 0.5
        if self._noise is not None:
            i = int(rng.integers(len(self._noise)))
            oy, ox = (int(v) for v in rng.integers(0, 16, 2))
            frame += self._noise[i, oy : oy + h, ox : ox + w]
        img = cv2.convertScaleAbs(frame)  # round and saturate to 0..255 (all colours are > 0)
        if fx.ripple_px > 0:
            m1, m2 = self._ripple_maps(int(phase * self._RIPPLE_BANK / self._BANK) % self._RIPPLE_BANK)
            img[r0:r1, c0:c1] = cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return img, {"centre_px": centre, "occluded": occluded, "visible_fraction": visible}

    def _cloud_factor(self, t):
        """Global illumination at time t: 1 - cloud_dimming at a cloud's darkest (smooth ramps)."""
        f = 1.0
        for c0, cd in self.effects.clouds:
            s = (t - c0) / max(cd, 1e-6)
            if 0 < s < 1:
                x = min(1.0, 3.0 * min(s, 1.0 - s))
                f -= self.effects.cloud_dimming * x * x * (3 - 2 * x)
        return f

    def _draw_tether(self, frame, pose, t):
        """The cable from the vehicle's top to the deck: a sagging rise to the surface, then afloat."""
        fx, cam = self.effects, self.camera
        p = np.asarray(pose[:3], float)
        z0 = max(p[2] - HULL_RADIUS_M, 0.0)
        anchor = np.asarray(fx.tether_anchor_m, float)
        d = anchor - p[:2]
        L = float(np.hypot(*d))
        if L < 1e-6:
            return
        along = d / L
        side = np.array([-along[1], along[0]])
        run = min(max(1.0, 2.0 * z0), 0.8 * L)
        s = np.linspace(0.0, 1.0, 25)
        sway = 0.3 * np.sin(np.pi * s) * np.sin(0.5 * t + self._tether_phase)
        xy = p[:2] + np.outer(s * run, along) + np.outer(sway, side)
        depth = z0 * (1.0 - s) ** 2
        under = project_underwater_points(np.column_stack([xy[:-1], depth[:-1]]), cam, self.scene.n_water)
        q = np.linspace(0.0, 1.0, 16)
        bow = 0.4 * np.sin(np.pi * q) * np.sin(0.3 * t + 2 * self._tether_phase)
        afloat = xy[-1] + np.outer(q, anchor - xy[-1]) + np.outer(bow, side)
        px = np.vstack([under, project_surface_points(afloat, cam)])
        px = px[np.all(np.isfinite(px), axis=1)]
        if len(px) < 2:
            return
        width = max(1, int(round(cam.matrix[0, 0] * fx.tether_diameter_m / cam.position_m[2])))
        cv2.polylines(
            frame, [np.round(px * 16).astype(np.int32)], False, (30.0, 200.0, 235.0), width, cv2.LINE_AA, 4
        )

    def _add_glitter(self, frame, t, k):
        """Sun glints: small bright spots at new random places each frame, within a drifting patch."""
        w, h = self.size
        g = np.random.default_rng([self.seed, int(k), 3])
        a = self._glitter_path
        cx = w * (0.5 + 0.25 * np.sin(2 * np.pi * t / 20.0 + a[0]))
        cy = h * (0.5 + 0.25 * np.sin(2 * np.pi * t / 27.0 + a[1]))
        n = int(g.poisson(self.effects.glitter))
        u = np.rint(g.normal(cx, 0.1 * w, n)).astype(int)
        v = np.rint(g.normal(cy, 0.1 * w, n)).astype(int)
        amp = g.uniform(60.0, 200.0, n)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        sigma = 0.7
        layer = np.zeros((h, w), np.float32)
        np.add.at(layer, (v[ok], u[ok]), (amp[ok] * 2 * np.pi * sigma**2).astype(np.float32))
        layer = cv2.GaussianBlur(layer, (0, 0), sigma) * self.water_mask
        frame += layer[..., None]

    def _draw_swimmers(self, frame, t, centre):
        """Swimmers crossing over the vehicle's image; returns the mask of what they hide (uint8 (h, w))."""
        fx, cam = self.effects, self.camera
        w, h = self.size
        cover = np.zeros((h, w), np.uint8)
        if np.all(np.isfinite(centre)):
            over = surface_points_from_pixels(np.asarray(centre, float)[None], cam)[0]
        else:
            over = np.array([self.scene.length_m / 2, self.scene.width_m / 2])
        suit, skin = (45.0, 40.0, 38.0), (120.0, 150.0, 200.0)
        for i, (t0, dur) in enumerate(fx.swimmers):
            s = (t - t0) / max(dur, 1e-6)
            if not 0 <= s <= 1:
                continue
            a = self._swim_dirs[i]
            fwd, left = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
            c = over + (s - 0.5) * fx.swimmer_travel_m * fwd
            ph = 2 * np.pi * t / 1.4 + i
            ring = np.linspace(0, 2 * np.pi, 28, endpoint=False)
            parts = []
            for sgn, legph in ((1, 0.0), (-1, np.pi)):  # legs (skin), under the suit
                hip = c - 0.28 * fwd + sgn * 0.09 * left
                tip = hip - 0.85 * fwd + (sgn * 0.06 + 0.05 * np.sin(4 * ph + legph)) * left
                parts.append((_segment(hip, tip, 0.13), skin))
            parts.append((c + np.outer(0.34 * np.cos(ring), fwd) + np.outer(0.2 * np.sin(ring), left), suit))
            parts.append((c + 0.47 * fwd + 0.11 * np.column_stack([np.cos(ring), np.sin(ring)]), skin))
            for sgn, armph in ((1, 0.0), (-1, np.pi)):  # arms: the crawl seen from above
                sh = c + 0.25 * fwd + sgn * 0.2 * left
                tip = sh + 0.65 * np.cos(ph + armph) * fwd + sgn * 0.2 * abs(np.sin(ph + armph)) * left
                parts.append((_segment(sh, tip, 0.1), skin))
            for xy, col in parts:
                px = project_surface_points(xy, cam)
                if not np.all(np.isfinite(px)):
                    continue
                poly = [np.round(px * 16).astype(np.int32)]
                cv2.fillPoly(frame, poly, col, cv2.LINE_AA, 4)
                cv2.fillPoly(cover, poly, 1, cv2.LINE_8, 4)
        return cover

    def _add_glare(self, frame, t, rng):
        w, h = self.size
        a = self._glare_path
        cx = w * (0.5 + 0.3 * np.sin(2 * np.pi * t / 47.0 + a[0]) + 0.05 * np.sin(2 * np.pi * t / 9.0 + a[1]))
        cy = h * (0.5 + 0.3 * np.sin(2 * np.pi * t / 61.0 + a[2]) + 0.05 * np.sin(2 * np.pi * t / 7.0 + a[3]))
        g = self._glare
        gh, gw = g.shape
        u0, v0 = int(cx) - gw // 2, int(cy) - gh // 2
        su0, sv0 = max(0, -u0), max(0, -v0)
        fu0, fv0 = max(0, u0), max(0, v0)
        fu1, fv1 = min(w, u0 + gw), min(h, v0 + gh)
        if fu1 <= fu0 or fv1 <= fv0:
            return
        patch = g[sv0 : sv0 + fv1 - fv0, su0 : su0 + fu1 - fu0]
        flicker = 0.85 + 0.15 * rng.uniform()
        wm = self.water_mask[fv0:fv1, fu0:fu1]
        frame[fv0:fv1, fu0:fu1] += (self.effects.glare * flicker * patch * wm)[..., None]

    def _bubbles(self, frame, t, pose, rng):
        K = self.camera.matrix
        for tb, bs in self._bursts:
            age = t - tb
            if not 0 <= age < 1.5:
                continue
            brng = np.random.default_rng(bs)
            n = 14
            ang = brng.uniform(0, 2 * np.pi, n)
            speed = brng.uniform(0.2, 0.6, n)
            rise = brng.uniform(0.6, 1.0, n)
            start = brng.uniform(0, 0.5, n)
            a = np.clip(age - start, 0, None)
            pts = np.column_stack(
                [
                    pose[0] + (0.35 + speed * a) * np.cos(ang),
                    pose[1] + (0.35 + speed * a) * np.sin(ang),
                    np.clip(pose[2] - rise * a, 0.02, None),
                ]
            )
            live = (age > start) & (pts[:, 2] > 0.03)
            if not live.any():
                continue
            px = project_underwater_points(pts[live], self.camera, self.scene.n_water)
            rad = max(1.0, 0.02 * K[0, 0] / self.camera.position_m[2] * 10)
            for q in px:
                if np.all(np.isfinite(q)):
                    cv2.circle(
                        frame,
                        (int(round(q[0] * 4)), int(round(q[1] * 4))),
                        int(round(rad * 4)),
                        (235.0, 235.0, 230.0),
                        1,
                        cv2.LINE_AA,
                        2,
                    )

    def _draw_passer(self, frame, t):
        t0, dur, side = self._passer
        s = (t - t0) / dur
        if not 0 <= s <= 1:
            return
        sc = self.scene
        x = -2.0 + s * (sc.length_m + 4.0)
        y = -0.9 if side == 0 else sc.width_m + 0.9
        body = project_surface_points(np.array([[x, y], [x + 0.35, y], [x, y + 0.25]]), self.camera)
        if not np.all(np.isfinite(body)):
            return
        ax = int(max(2, np.linalg.norm(body[1] - body[0])))
        ay = int(max(2, np.linalg.norm(body[2] - body[0])))
        cv2.ellipse(
            frame,
            (int(body[0][0]), int(body[0][1])),
            (ax, ay),
            0,
            0,
            360,
            (40.0, 45.0, 70.0),
            -1,
            cv2.LINE_AA,
        )


def _segment(a, b, width):
    """Polygon (pool x, y) of a limb: a band of `width` from a to b with rounded ends."""
    d = np.asarray(b, float) - a
    ang = np.arctan2(d[1], d[0])
    half = np.linspace(-np.pi / 2, np.pi / 2, 7)
    r = width / 2
    end_b = b + r * np.column_stack([np.cos(ang + half), np.sin(ang + half)])
    end_a = a + r * np.column_stack([np.cos(ang + np.pi + half), np.sin(ang + np.pi + half)])
    return np.vstack([end_b, end_a])


def measure_markers(renderer, rng, click_px=0.7):
    """Pixels of the scene's calibration markers "as a person picks them" on the rendered image.

    The darkness-weighted centroid of each marker disc in the rendered background (no vehicle, no
    noise), plus a click error N(0, click_px) per coordinate. Markers outside the image are skipped.

    Returns
    -------
    pixels : ndarray (n, 2) [px], pool : ndarray (n, 2) [m]
    """
    pool = renderer.scene.markers()
    guess = project_surface_points(pool, renderer.camera)
    img = renderer.background.mean(axis=2)
    w, h = renderer.size
    K = renderer.camera.matrix
    r = int(np.ceil(K[0, 0] * renderer.scene.marker_radius_m / renderer.camera.position_m[2])) + 2
    dark, light = _MARK.mean(), _COPING.mean()
    out_px, out_pool = [], []
    for g, p in zip(guess, pool):
        if not np.all(np.isfinite(g)):
            continue
        u, v = int(round(g[0])), int(round(g[1]))
        if u - r < 0 or v - r < 0 or u + r >= w or v + r >= h:
            continue
        win = img[v - r : v + r + 1, u - r : u + r + 1]
        # darkness on the white coping: 1 inside the disc, partial at its rim, 0 on the coping
        wgt = np.clip((light - win) / (light - dark), 0, 1)
        wgt[win > 0.5 * (light + dark)] = 0.0  # keep the disc and its darker rim pixels only
        if wgt.sum() <= 0:
            continue
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        out_px.append([u + (wgt * xx).sum() / wgt.sum(), v + (wgt * yy).sum() / wgt.sum()])
        out_pool.append(p)
    px = np.array(out_px) + rng.normal(0.0, click_px, (len(out_px), 2))
    return px, np.array(out_pool)


def write_video(path, renderer, poses, fps=30.0, codec="ffv1", blur_poses=None, progress=True):
    """Render and write every frame.

    Parameters
    ----------
    path : str or Path
        Output file (its suffix should match the codec: .mkv for ffv1, .mp4 for mp4v).
    renderer : Renderer
    poses : ndarray, shape (n, 6)
        Vehicle pose of each frame.
    fps : float, default 30
    codec : str, default "ffv1"
        One of ``CODECS``.
    blur_poses : ndarray, shape (n, m, 6), optional
        Poses over each frame's exposure.
    progress : bool, default True
        tqdm progress bar on stderr.

    Returns
    -------
    centres : ndarray, shape (n, 2)
        The image of the sphere centre in each frame [px].
    occluded : ndarray of bool, shape (n,)
        Frames in which a board covers the vehicle.

    Raises
    ------
    ValueError
        An unknown codec, or a file OpenCV cannot write (:func:`odin_id.video.frames.video_writer`).
    """
    if codec not in CODECS:
        raise ValueError(f"unknown codec {codec!r}; choose one of {', '.join(CODECS)}")
    from tqdm import tqdm

    wr = video_writer(path, float(fps), renderer.size, CODECS[codec][0])
    centres = np.empty((len(poses), 2))
    occluded = np.zeros(len(poses), dtype=bool)
    try:
        for k in tqdm(range(len(poses)), desc="render", unit="frame", disable=not progress, leave=False):
            bp = None if blur_poses is None else blur_poses[k]
            frame, info = renderer.render(k, poses[k], bp, t_s=k / fps)
            wr.write(frame)
            centres[k] = info["centre_px"]
            occluded[k] = info["occluded"]
    finally:
        wr.release()
    return centres, occluded
