"""Overhead pool video: the shared camera geometry (calibration), the synthetic renderer (render) and the tracker.

``video.calibration`` is the one geometry module: lens distortion, the surface homography and Snell
refraction at the water surface, used by both the renderer and the tracker.
"""
