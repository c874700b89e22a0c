"""The synthetic-run generator's algorithms: what a pool run would have recorded, with its truth.

Modules (import the one you need; writing a run folder is odin_id.stages.synth's):

- ``synthesis.truth``      the truth vehicle: TruthPerturbation, perturb_params, TetherDrag,
                           simulate_truth (the 33 Hz closed loop) -> TruthRun
- ``synthesis.placement``  a plan's start pose in the pool, the pool-wall check
- ``synthesis.sensors``    IMU, depth and log-glitch models (SensorSpec, imu_log, depth_log, log_glitches)

See docs/synth.md.
"""
