"""Overhead pool video: camera geometry, the video reader, detection, tracking, the clock, the renderer.

``odin_id.video.calibration`` is the one camera-geometry module (lens distortion, the surface homography,
Snell refraction at the water surface), used by both the renderer and the tracker; ``geometry`` adds the
sphere seen through it. ``frames`` is the one video reader. The public names are importable from the
package (``from odin_id.video import track_pixels``), each imported from its module on first use.
Reading and writing a run folder is ``odin_id.stages.track``'s.
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "CameraModel": "calibration",
    "SurfaceHomography": "calibration",
    "overhead_camera": "calibration",
    "fit_surface_homography": "calibration",
    "refract_to_depth": "calibration",
    "surface_crossing": "calibration",
    "image_to_pool": "geometry",
    "sphere_radius_px": "geometry",
    "water_mask": "geometry",
    "snap_markings": "geometry",
    "marking_candidates": "markings",
    "pool_template": "markings",
    "snap_to_candidate": "markings",
    "VideoInfo": "frames",
    "VideoFrames": "frames",
    "probe_video": "frames",
    "read_frames": "frames",
    "sample_frames": "frames",
    "BackgroundModel": "background",
    "background_model": "background",
    "DetectorSettings": "detect",
    "SphereDetection": "detect",
    "find_candidates": "detect",
    "measure_sphere": "detect",
    "pool_heading": "heading",
    "tilt_marker": "heading",
    "TrackerSettings": "track",
    "PixelTrack": "track",
    "track_pixels": "track",
    "track_segments": "parts",
    "ClockEstimate": "clock",
    "estimate_video_start": "clock",
    "draw_frame": "overlay",
    "PoolScene": "render",
    "RenderEffects": "render",
    "Renderer": "render",
    "write_video": "render",
    "Board": "lens",
    "LensFit": "lens",
    "parse_board": "lens",
    "detect_corners": "lens",
    "select_views": "lens",
    "calibrate": "lens",
    "holdout_rms": "lens",
    "coverage_grid": "lens",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
