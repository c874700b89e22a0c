"""The stage layer: the functions that read and write a run folder (``RUN/derived``).

Each stage calls the algorithms (``odin_id.video``, ``odin_id.fusion``, ``odin_id.identification``,
``odin_id.planning``, ``odin_id.fmu``) on the run's recordings and writes its outputs. The
CLI is a thin layer over these functions.

``from odin_id.stages import track_run``: each name is imported from its stage module on first use, so that
one command does not load the others' dependencies (``odin track`` runs without pandas or matplotlib).
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "track_run": "track",
    "write_track": "track",
    "write_overlay": "track",
    "TrackResult": "track",
    "evaluate_points": "calibrate",
    "read_points_csv": "calibrate",
    "save_camera_points": "calibrate",
    "CalibrationPage": "calibrate_page",
    "fuse_run": "fuse",
    "load_fit_run": "fit",
    "fit_runs": "fit",
    "write_fit_outputs": "fit",
    "replan_run": "replan",
    "ReplanResult": "replan",
    "compare_run_folder": "compare",
    "build_run_report": "report",
    "SynthConfig": "synth",
    "generate_run": "synth",
    "example_run": "synth",
    "example_config": "synth",
    "run_demo": "demo",
    "DemoSummary": "demo",
    "calibrate_lens": "lens",
    "write_lens_outputs": "lens",
    "LensResult": "lens",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
