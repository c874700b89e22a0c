"""The tracking overlay: the run's video with the detection, the Kalman gate and the track drawn on it.

The standard call::

    frame = draw_frame(bgr, k, px, row)      # frame k of the video, px: PixelTrack, row: track.csv's row k

(:func:`odin_id.stages.track.write_overlay` writes a run's whole video with it.)

Per frame: the fitted outline (green; red dashed when the frame is lost), the prediction and its gate
(yellow circle), the heading (a line from the centre, when the marker was seen), the last two seconds
of the track (cyan), and a caption with the frame, the vehicle time, the pool position and the
confidence. People check trackers by watching them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["draw_frame"]


def draw_frame(frame, k, px, row, trail=60):
    """Draw frame `k`'s tracking state on a BGR frame (in place) and return it.

    Parameters
    ----------
    frame : ndarray (H, W, 3) uint8
    k : int
    px : odin_id.video.track.PixelTrack
    row : pandas.Series or None
        The frame's track.csv row (t_s, x_m, y_m, heading_rad, confidence, lost).
    trail : int, default 60
        Frames of track drawn behind the vehicle.
    """
    sh = 4
    S = 1 << sh

    def pt(u, v):
        return int(round(u * S)), int(round(v * S))

    lo = max(0, k - trail)
    seg = np.column_stack([px.u_px[lo : k + 1], px.v_px[lo : k + 1]])
    ok = np.all(np.isfinite(seg), axis=1)
    for a, b, ka, kb in zip(seg[:-1], seg[1:], ok[:-1], ok[1:]):
        if ka and kb:
            cv2.line(frame, pt(*a), pt(*b), (255, 255, 0), 1, cv2.LINE_AA, sh)
    pu, pv, g = px.pred_u_px[k], px.pred_v_px[k], px.gate_px[k]
    if np.isfinite(pu) and np.isfinite(pv) and np.isfinite(g):
        cv2.circle(
            frame,
            pt(pu, pv),
            int(round((px.radius_px[k] if np.isfinite(px.radius_px[k]) else 8) * S + g * S)),
            (0, 220, 255),
            1,
            cv2.LINE_AA,
            sh,
        )
        cv2.drawMarker(frame, (int(round(pu)), int(round(pv))), (0, 220, 255), cv2.MARKER_CROSS, 6, 1)
    if not px.lost[k]:
        u, v, r = px.u_px[k], px.v_px[k], px.radius_px[k]
        cv2.circle(frame, pt(u, v), int(round(r * S)), (0, 255, 0), 1, cv2.LINE_AA, sh)
        a = px.marker_angle_rad[k]
        if np.isfinite(a) and px.marker_confidence[k] > 0:
            cv2.line(
                frame,
                pt(u, v),
                pt(u + 1.6 * r * math.cos(a), v + 1.6 * r * math.sin(a)),
                (0, 0, 255),
                1,
                cv2.LINE_AA,
                sh,
            )
    elif np.isfinite(pu):
        cv2.circle(frame, pt(pu, pv), 10 * S, (0, 0, 255), 1, cv2.LINE_AA, sh)
    if row is not None:
        if row["lost"]:
            txt = f"frame {k}  t {row['t_s']:.2f} s  LOST"
        else:
            txt = (
                f"frame {k}  t {row['t_s']:.2f} s  x {row['x_m']:.3f} y {row['y_m']:.3f} m  "
                f"conf {row['confidence']:.2f}"
            )
        cv2.putText(frame, txt, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(frame, txt, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return frame
