"""Switchings and singular arcs of a discretised control, counted as in the seed paper.

The standard call::

    rep = count_switchings(t, u, lower, upper)     # t (N+1,), u (N, 6): u[k] on [t[k], t[k+1])
    rep.count, rep.times                           # 21, array of switching times [s]
    rep.singular_components                        # ("tau3",)

Counting (Chyba et al. 2008, section on the direct method): a *switching* is a time at which any
component of the control jumps from one bound to the other, or enters or leaves a singular arc
(an arc on which it stays strictly inside its bounds). Jumps of several components at the same
time count once.

A direct-method solution is only piecewise constant on the grid and chatters a little near the
switchings, so the labels are made robust in three steps (thresholds in brackets, defaults):

1. the control is averaged over a sliding window of half `min_arc_s` [default: 1 % of the final
   time, at least 3 grid intervals]: chattering between the bounds, the way a discretised
   solution approximates a singular arc, averages to an interior value;
2. each interval's averaged value is labelled ``"lower"``/``"upper"`` when it lies within `tol` of
   that bound, relative to the component's range [1 % of upper - lower], else ``"singular"``;
3. arcs shorter than `min_arc_s` are merged into their neighbours, shortest first (a clean jump
   between the bounds leaves an interior stretch of about one window, which is not a singular arc;
   an isolated blip is noise); the entry to and exit from a singular arc are then moved to the
   nearest change of the raw (unaveraged) label within one window, undoing the averaging's shift;
4. component switching times within `time_tol` [default: 2 grid intervals] of each other form one
   switching, placed at their mean.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.model import CONTROL_NAMES

__all__ = ["count_switchings", "SwitchingReport", "ComponentArc", "ARC_LABELS"]

ARC_LABELS = ("lower", "upper", "singular")


@dataclass(frozen=True)
class ComponentArc:
    """One arc of one control component: `label` ("lower", "upper" or "singular") on [t0_s, t1_s]."""

    label: str
    t0_s: float
    t1_s: float

    @property
    def duration_s(self):
        return self.t1_s - self.t0_s


@dataclass(frozen=True)
class SwitchingReport:
    """Result of :func:`count_switchings`.

    Attributes
    ----------
    count : int
        Number of switchings (simultaneous component switchings counted once).
    times : ndarray, shape (count,)
        Switching times [s].
    singular_components : tuple of str
        Control names with at least one singular arc (after merging short arcs).
    arcs : dict
        Control name -> tuple of :class:`ComponentArc`, covering [t[0], t[-1]].
    component_times : dict
        Control name -> ndarray of that component's switching times [s].
    thresholds : dict
        The `bound_tol`, `min_arc_s` and `time_tol` used.
    """

    count: int
    times: np.ndarray
    singular_components: tuple
    arcs: dict
    component_times: dict
    thresholds: dict


def count_switchings(t, u, lower, upper, tol=0.01, min_arc_s=None, time_tol=None, names=CONTROL_NAMES):
    """Count the switchings and find the singular arcs of a piecewise-constant control.

    Parameters
    ----------
    t : array_like, shape (N + 1,)
        Grid times [s], strictly increasing.
    u : array_like, shape (N, m)
        Control on each interval: ``u[k]`` holds on [t[k], t[k+1]) [N, N m]. An array of N + 1 rows
        (plan.json samples, whose last row is not used) is accepted and its last row dropped.
    lower, upper : array_like, shape (m,)
        Control bounds.
    tol : float, default 0.01
        Bound tolerance relative to ``upper - lower``: a value this close to a bound is on it.
    min_arc_s : float, optional
        Arcs shorter than this are merged into their neighbours [s]; the averaging window is half
        of it. Default: 1 % of the duration, but at least three grid intervals.
    time_tol : float, optional
        Component switchings closer than this are one switching [s]. Default: two grid intervals.
    names : sequence of str, default the six DOF control names

    Returns
    -------
    SwitchingReport
    """
    t = np.asarray(t, dtype=float).ravel()
    u = np.asarray(u, dtype=float)
    if t.size < 2 or np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("`t` must be a strictly increasing, finite time grid with at least 2 times")
    if u.ndim != 2 or u.shape[0] not in (t.size - 1, t.size):
        raise ValueError(f"`u` must have shape ({t.size - 1}, m) (one row per interval), got {u.shape}")
    u = u[: t.size - 1]
    lo = np.broadcast_to(np.asarray(lower, dtype=float), (u.shape[1],))
    hi = np.broadcast_to(np.asarray(upper, dtype=float), (u.shape[1],))
    if np.any(hi <= lo):
        raise ValueError("every upper bound must exceed its lower bound")
    if not np.all(np.isfinite(u)):
        raise ValueError("`u` contains NaN or infinite values")
    if len(names) != u.shape[1]:
        names = tuple(f"u{j + 1}" for j in range(u.shape[1]))
    if not 0 < tol < 0.5:
        raise ValueError(f"`tol` must be in (0, 0.5) (a fraction of the control range), got {tol}")
    dt_max = float(np.max(np.diff(t)))
    span = float(t[-1] - t[0])
    if min_arc_s is None:
        min_arc_s = max(0.01 * span, 3.0 * dt_max)
    if time_tol is None:
        time_tol = 2.0 * dt_max * (1 + 1e-9)

    window = 0.5 * min_arc_s
    ua = _window_average(t, u, window)
    arcs, comp_times, all_times, singular = {}, {}, [], []
    for j, name in enumerate(names):
        runs = _merge_short(_runs(_labels(ua[:, j], lo[j], hi[j], tol), t), min_arc_s * (1 + 1e-9))
        _snap_singular_edges(runs, t, _labels(u[:, j], lo[j], hi[j], tol), window)
        arcs[name] = tuple(ComponentArc(ARC_LABELS[r[0]], r[1], r[2]) for r in runs)
        times = np.array([r[1] for r in runs[1:]])
        comp_times[name] = times
        all_times.extend(times.tolist())
        if any(r[0] == 2 for r in runs):
            singular.append(name)
    times = _cluster(np.sort(np.array(all_times)), time_tol)
    return SwitchingReport(
        count=int(times.size),
        times=times,
        singular_components=tuple(singular),
        arcs=arcs,
        component_times=comp_times,
        thresholds={"bound_tol": float(tol), "min_arc_s": float(min_arc_s), "time_tol": float(time_tol)},
    )


def _window_average(t, u, width):
    """Average of the piecewise-constant u over [m - width/2, m + width/2] around each interval's
    midpoint m (clipped to the grid), from the exact cumulative integral."""
    cum = np.vstack([np.zeros(u.shape[1]), np.cumsum(u * np.diff(t)[:, None], axis=0)])
    mid = 0.5 * (t[:-1] + t[1:])
    a = np.clip(mid - width / 2, t[0], t[-1])
    b = np.clip(mid + width / 2, t[0], t[-1])
    ia = np.column_stack([np.interp(a, t, cum[:, j]) for j in range(u.shape[1])])
    ib = np.column_stack([np.interp(b, t, cum[:, j]) for j in range(u.shape[1])])
    return (ib - ia) / (b - a)[:, None]


def _labels(v, lo, hi, tol):
    """0 on the lower bound, 1 on the upper bound, 2 inside (tolerance relative to the range)."""
    lab = np.full(v.size, 2)
    lab[v <= lo + tol * (hi - lo)] = 0
    lab[v >= hi - tol * (hi - lo)] = 1
    return lab


def _snap_singular_edges(runs, t, raw, window):
    """Move each boundary between a bound arc and a singular arc to the nearest raw label change."""
    changes = t[1:-1][np.diff(raw) != 0]
    if changes.size == 0:
        return
    for a, b in zip(runs[:-1], runs[1:]):
        if (a[0] == 2) == (b[0] == 2):
            continue
        k = int(np.argmin(np.abs(changes - a[2])))
        new = changes[k]
        if abs(new - a[2]) <= window and a[1] < new < b[2]:
            a[2] = b[1] = float(new)


def _runs(lab, t):
    """Maximal runs of equal labels as [label, t0, t1]."""
    edges = np.flatnonzero(np.diff(lab)) + 1
    starts = np.r_[0, edges]
    ends = np.r_[edges, lab.size]
    return [[int(lab[a]), float(t[a]), float(t[b])] for a, b in zip(starts, ends)]


def _merge_short(runs, min_arc_s):
    """Merge arcs shorter than `min_arc_s` into their neighbours, shortest first, until none is left.

    A short arc between two arcs of the same label joins them (a blip); between two different labels
    it is split at its midpoint (a jump through the interior: one switching, at the jump); at either
    end of the grid it joins its only neighbour.
    """
    runs = [list(r) for r in runs]
    while len(runs) > 1:
        dur = [r[2] - r[1] for r in runs]
        k = int(np.argmin(dur))
        if dur[k] >= min_arc_s:
            break
        left = runs[k - 1] if k > 0 else None
        right = runs[k + 1] if k + 1 < len(runs) else None
        if left is not None and right is not None and left[0] == right[0]:
            left[2] = right[2]
            del runs[k : k + 2]
        elif left is not None and right is not None:
            mid = 0.5 * (runs[k][1] + runs[k][2])
            left[2], right[1] = mid, mid
            del runs[k]
        elif right is None:
            left[2] = runs[k][2]
            del runs[k]
        else:
            right[1] = runs[k][1]
            del runs[k]
    return runs


def _cluster(times, time_tol):
    """Group sorted times whose successive gaps are within `time_tol`; one time (the mean) per group."""
    if times.size == 0:
        return times
    groups, cur = [], [times[0]]
    for v in times[1:]:
        if v - cur[-1] <= time_tol:
            cur.append(v)
        else:
            groups.append(np.mean(cur))
            cur = [v]
    groups.append(np.mean(cur))
    return np.array(groups)
