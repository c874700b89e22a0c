"""The synthetic-run generator's algorithms: what a pool run would have recorded, with its truth.

The public names are importable from the package (``from odin_id.synthesis import simulate_truth``),
each imported from its module on first use; writing a run folder is odin_id.stages.synth's. Modules:

- ``synthesis.truth``      the truth vehicle: TruthPerturbation, perturb_params, TetherDrag,
                           simulate_truth (the 33 Hz closed loop) -> TruthRun
- ``synthesis.mismatch``   a truth the estimator cannot represent (``odin synth --truth-model``):
                           parse_truth_model, draw_mismatch -> Mismatch, simulate_mismatch_truth
- ``synthesis.placement``  a plan's start pose in the pool, the pool-wall check
- ``synthesis.sensors``    IMU, depth and log-glitch models (SensorSpec, imu_log, depth_log, log_glitches)
- ``synthesis.board``      a checkerboard seen through a known lens (BoardLens, render_board,
                           render_board_video): the truth for ``odin lens``

See docs/synth.md.
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "TruthPerturbation": "truth",
    "perturb_params": "truth",
    "TetherDrag": "truth",
    "TruthRun": "truth",
    "simulate_truth": "truth",
    "TruthModel": "mismatch",
    "parse_truth_model": "mismatch",
    "draw_mismatch": "mismatch",
    "Mismatch": "mismatch",
    "ThrusterCurve": "mismatch",
    "simulate_mismatch_truth": "mismatch",
    "plan_start_pose": "placement",
    "inside_pool": "placement",
    "SensorSpec": "sensors",
    "imu_log": "sensors",
    "depth_log": "sensors",
    "log_glitches": "sensors",
    "BoardLens": "board",
    "render_board": "board",
    "board_poses": "board",
    "board_sweep": "board",
    "render_board_video": "board",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
