"""Benchmark: fuse + fit of a synthetic excitation run (default 300 s), with accuracy against truth.

    python benchmarks/fuse_fit.py [SECONDS] [SEED] [--tether]

Hold-out: a 120 s run of the same true vehicle (another seed), predicted open loop over 30 s
windows by Table 2, the refit and the true parameters (position RMSE against the fused position,
the truth and the track; the ratio refit / Table 2 is the issue's figure, bar 1/3).

Makes the run with `odin synth --excite --no-video` (the project's generator) plus a video track from
truth + 1 cm noise (tests/_idsim.py), then times `odin fuse` and the fit, and prints the fusion errors
and each drag/CB parameter against the truth. Timings on a shared machine are inflated.
"""

import os
import sys
import tempfile
import time
from pathlib import Path

# one BLAS thread: on a shared 2-core machine multi-threaded OpenBLAS thrashes under load
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import _idsim  # noqa: E402

from odin_id.params import load_params  # noqa: E402
from odin_id.stages.fit import fit_runs, load_fit_run  # noqa: E402
from odin_id.stages.fuse import fuse_run  # noqa: E402

HOLDOUT_S = 120.0


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    seconds = float(args[0]) if args else 300.0
    seed = int(args[1]) if len(args) > 1 else 1
    with tempfile.TemporaryDirectory() as d:
        tether = "--tether" in sys.argv
        run = _idsim.synth_run(Path(d) / "run", seconds, seed, tether=tether)
        # held-out run: the same true vehicle, another seed's excitation and noise
        # (120 s: four 30 s prediction windows; two windows make the ratio noisy)
        hold = _idsim.synth_run(
            Path(d) / "hold", HOLDOUT_S, seed + 100, tether=tether, truth_params=run / "truth_params.toml"
        )
        fuse_run(hold)
        t0, c0 = time.perf_counter(), time.process_time()
        fr = fuse_run(run)
        t1, _ = time.perf_counter(), time.process_time()
        res, rep = fit_runs([run], load_params())
        t2, c2 = time.perf_counter(), time.process_time()
        from odin_id.identification import predict_windows
        from odin_id.runs import read_truth

        hr, htr = load_fit_run(hold), read_truth(hold)
        rep["holdout"] = {
            name: predict_windows(hr, p, truth=htr)
            for name, p in (
                ("table2", load_params()),
                ("refit", res.params),
                ("truth", load_params(run / "truth_params.toml")),
            )
        }
        truth = load_params(run / "truth_params.toml")
    e = fr.summary["truth_rmse"]
    print(
        f"run {seconds:g} s seed {seed} (tether {'on' if tether else 'off'}): fuse {t1 - t0:.1f} s, "
        f"fit {t2 - t1:.1f} s, total {t2 - t0:.1f} s wall; CPU time of this process {c2 - c0:.1f} s"
    )
    for k in ("smoother", "filter"):
        print(
            f"  {k}: position {100 * e[k]['horizontal_position_m']:.2f} cm, depth {100 * e[k]['depth_m']:.2f} cm, "
            f"velocity {max(e[k]['body_velocity_mps']) * 100:.2f} cm/s, roll {e[k]['roll_deg']:.2f} "
            f"pitch {e[k]['pitch_deg']:.2f} deg"
        )
    tv = dict(
        zip(
            (
                "drag_lin_1",
                "drag_lin_2",
                "drag_lin_3",
                "drag_cubic_1",
                "drag_cubic_2",
                "drag_cubic_3",
                "rot_drag_lin_1",
                "rot_drag_lin_2",
                "rot_drag_lin_3",
                "rot_drag_cubic_1",
                "rot_drag_cubic_2",
                "rot_drag_cubic_3",
                "xB",
                "yB",
                "zB",
            ),
            truth.to_vector()[[15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 3, 4, 5]],
        )
    )
    newt = np.concatenate(truth.thruster_newtons)
    cover = []
    for r in res.table.itertuples():
        t = tv[r.name] if r.name in tv else newt[res.table.index.get_loc(r.Index) - 15]
        inside = r.ci_low <= t <= r.ci_high if r.se == r.se else None
        if r.fitted:
            cover.append(bool(inside))
        if r.name in tv:
            print(
                f"  {r.name:16s} fit {r.value: .5g} truth {t: .5g} ({100 * (r.value - t) / abs(t):+.1f} %) "
                f"se {r.se:.3g} crlb {r.crlb:.3g} {r.identifiability} {'in 95%' if inside else 'OUTSIDE 95%'}"
            )
    print(f"  95 % intervals cover the truth for {sum(cover)}/{len(cover)} fitted parameters")
    thr = res.table[res.table.group.str.startswith("thrusters") & res.table.fitted]
    tn = newt[thr.index - 15]
    rel = np.abs(thr.value.to_numpy() - tn) / np.abs(tn)
    print(
        f"  thruster map points fitted: {len(thr)}, max error {100 * rel.max():.1f} %, "
        f"within 5 %: {(rel <= 0.05).sum()}/{len(thr)}; not excited (flagged): "
        f"{(res.table.identifiability == 'unidentifiable').sum()}"
    )
    h = rep["holdout"]
    from odin_id.identification import HOLDOUT_HORIZON_S, HOLDOUT_OBSERVE_S

    print(
        f"  hold-out {HOLDOUT_S:g} s run (same vehicle, seed {seed + 100}), open-loop predictions over {HOLDOUT_HORIZON_S:g} s windows "
        f"({HOLDOUT_OBSERVE_S:g} s observed, {h['refit']['scored_s']:.0f} s scored), position RMSE:"
    )
    for key in ("position_rmse_fused_m", "position_rmse_truth_m", "position_rmse_m"):
        print(
            f"    {key:22s} Table 2 {100 * h['table2'][key]:.2f} cm, refit {100 * h['refit'][key]:.2f} cm, "
            f"true parameters {100 * h['truth'][key]:.2f} cm (refit / Table 2 = "
            f"{h['refit'][key] / h['table2'][key]:.2f})"
        )


if __name__ == "__main__":
    main()
