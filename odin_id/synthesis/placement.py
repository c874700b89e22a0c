"""Where a synthetic run's vehicle starts and whether its path stays in the pool.

The pool is the box [0, L] x [0, W] x [0, D] (x, y along the pool, z the depth below the surface); the
vehicle's centre must stay a hull radius (odin_id.params.HULL_RADIUS_M) from every wall, the floor and
the surface. A plan's path is relative to its start pose; these functions place it in the pool.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from odin_id.params import HULL_RADIUS_M

__all__ = ["plan_start_pose", "inside_pool", "plan_to_pool", "plan_initial_state"]


def plan_start_pose(path_xyz, pool, radius=HULL_RADIUS_M):
    """Start position that centres a relative path (n, 3) horizontally in the pool, 0.6 m deep at least."""
    L, W, D = pool
    lo, hi = path_xyz.min(axis=0), path_xyz.max(axis=0)
    x0 = L / 2 - (lo[0] + hi[0]) / 2
    y0 = W / 2 - (lo[1] + hi[1]) / 2
    z0 = max(0.6, radius + 0.25 - lo[2])
    return np.array([x0, y0, z0])


def inside_pool(xyz, pool, radius=HULL_RADIUS_M):
    """(ok, index, message) for a path of centre positions (n, 3) against the pool walls, floor and surface.

    `index` is the first sample outside (-1 when the path stays inside), `message` says where it is.
    """
    L, W, D = pool
    lim_lo = np.array([radius, radius, radius])
    lim_hi = np.array([L - radius, W - radius, D - radius])
    names = ("x", "y", "depth")
    for j in range(3):
        bad = (xyz[:, j] < lim_lo[j]) | (xyz[:, j] > lim_hi[j])
        if bad.any():
            k = int(np.argmax(bad))
            return (
                False,
                k,
                (
                    f"{names[j]} = {xyz[k, j]:.3f} m, outside [{lim_lo[j]:.3f}, {lim_hi[j]:.3f}] m "
                    f"(pool {L} x {W} x {D} m, vehicle radius {radius} m)"
                ),
            )
    return True, -1, ""


def plan_to_pool(xyz, plan, pose):
    """Plan-frame positions (n, 3) -> pool frame: the plan's start pose is placed at `pose` (x, y, z, yaw)."""
    Rz = Rotation.from_euler("z", pose[3] - plan.start[5]).as_matrix()
    return pose[:3] + (np.asarray(xyz, float) - np.asarray(plan.start[:3], float)) @ Rz.T


def plan_initial_state(plan, pose):
    """The plan's 12-state start with its position and yaw replaced by `pose` (x, y, z, yaw)."""
    x = np.array(plan.start, dtype=float)
    x[:3] = pose[:3]
    x[5] = pose[3]
    return x
