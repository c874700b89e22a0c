"""The excitation designer against the fit: predicted standard errors vs what the fit reports.

    python benchmarks/excite_design.py [SECONDS] [SEED] [--nominal-truth] [--candidates=K]

`odin excite` (design time measured) in the box 1..24 x 1..15 x 0.4..4.6 m of the synthetic pool; then
`odin synth --excite-schedule` (Table 2 perturbed by the seed, or Table 2 itself with --nominal-truth; no
tether, no video) with a track from truth
+ 1 cm noise, `odin fuse`, `odin fit`. Prints, per parameter, the designed (predicted) se, the fit's
CRLB and se, their ratios, the error against the truth in se, the share of parameters whose predicted se
is within 30 % of the fit's CRLB and of its se, and the goal check on the fitted run.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import _idsim  # noqa: E402

from odin_id.params import default_params_path, load_params  # noqa: E402
from odin_id.planning.constraints import PoolBox  # noqa: E402
from odin_id.runs import read_truth, write_csv  # noqa: E402
from odin_id.stage_outputs import record_outputs  # noqa: E402
from odin_id.stages.excite import design_excitation_file  # noqa: E402
from odin_id.stages.fit import fit_runs  # noqa: E402
from odin_id.stages.fuse import fuse_run  # noqa: E402

BOX = PoolBox((1.0, 1.0, 0.4), (24.0, 15.0, 4.6))


def main():
    pos = [a for a in sys.argv[1:] if not a.startswith("--")]
    seconds = float(pos[0]) if pos else 90.0
    seed = int(pos[1]) if len(pos) > 1 else 0
    kk = [int(a.split("=", 1)[1]) for a in sys.argv[1:] if a.startswith("--candidates=")]
    extra = ["--truth-params", str(default_params_path())] if "--nominal-truth" in sys.argv else []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        t0 = time.perf_counter()
        des, info = design_excitation_file(
            d / "excitation.csv", seconds, BOX, seed=seed, candidates=kk[0] if kk else 4, progress=False
        )
        print(
            f"design: {time.perf_counter() - t0:.1f} s wall ({time.strftime('%H:%M')}), log det "
            f"{des.log_det:.1f} vs start {des.start_log_det:.1f}, weak {des.weak}",
            flush=True,
        )
        run = d / "run"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "odin_id",
                "synth",
                str(run),
                "--excite-schedule",
                str(d / "excitation.csv"),
                "--no-video",
                "--no-tether",
                "--seed",
                str(seed + 1),
                "--quiet",
                "--force",
            ]
            + extra,
            check=True,
        )
        tr = _idsim.track_from_truth(read_truth(run), seed)
        (run / "derived").mkdir(exist_ok=True)
        write_csv(tr, run / "derived" / "track.csv")
        (run / "derived" / "track.json").write_text('{"clock_offset_s": 0.0, "source": "truth + noise"}')
        record_outputs(run / "derived", "track", ["track.csv", "track.json"])
        fuse_run(run)
        t1 = time.perf_counter()
        res, _ = fit_runs([run], load_params())
        print(f"fit: {time.perf_counter() - t1:.1f} s", flush=True)
        tab = res.table.set_index("name")
        truth = load_params(run / "truth_params.toml")
        tv = dict(
            zip(
                tab.index,
                np.concatenate(
                    [
                        truth.to_vector()[[15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 3, 4, 5]],
                        np.concatenate(truth.thruster_newtons),
                    ]
                ),
            )
        )
        r_crlb, r_se, zs = [], [], []
        print(
            f"{'parameter':16s} {'pred se':>10s} {'fit crlb':>10s} {'fit se':>10s} {'pred/crlb':>9s} "
            f"{'pred/se':>8s} {'rel se fit':>10s} {'z':>6s}"
        )
        for p in info["parameters"]:
            n = p["name"]
            if p["se"] is None or not tab.fitted[n] or not np.isfinite(tab.crlb[n]):
                continue
            a, b = p["se"] / tab.crlb[n], p["se"] / tab.se[n]
            z = (tab.value[n] - tv[n]) / tab.se[n]
            r_crlb.append(a)
            r_se.append(b)
            zs.append(z)
            ref = 1e-3 if p["group"] == "cb" else abs(tab.value[n])
            print(
                f"{n:16s} {p['se']:10.4g} {tab.crlb[n]:10.4g} {tab.se[n]:10.4g} {a:9.3f} {b:8.3f} "
                f"{100 * tab.se[n] / ref:9.2f}% {z:6.2f}"
            )
        r_crlb, r_se = np.array(r_crlb), np.array(r_se)
        print(
            f"\npredicted se / fit CRLB: median {np.median(r_crlb):.3f}, within 30 %: "
            f"{np.mean(np.abs(r_crlb - 1) <= 0.3):.0%} of {r_crlb.size}; range {r_crlb.min():.2f}..{r_crlb.max():.2f}"
        )
        print(
            f"predicted se / fit se:   median {np.median(r_se):.3f}, within 30 %: "
            f"{np.mean(np.abs(r_se - 1) <= 0.3):.0%}; range {r_se.min():.2f}..{r_se.max():.2f}"
        )
        print(f"rms z (estimate - truth) / se: {np.sqrt(np.mean(np.square(zs))):.2f}")
        goal = [p for p in info["parameters"] if p["goal"] is not None and p["fitted"]]
        miss = [
            p["name"]
            for p in goal
            if tab.se[p["name"]] / (1e-3 if p["group"] == "cb" else abs(tab.value[p["name"]])) > p["goal"]
        ]
        print(f"goal on the fitted run (fit se): {len(goal) - len(miss)} of {len(goal)} met; missed: {miss}")


if __name__ == "__main__":
    main()
