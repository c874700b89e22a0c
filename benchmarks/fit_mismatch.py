"""The fit's mismatch checks and robust standard errors on the model's own truth and with thruster lag.

    python benchmarks/fit_mismatch.py [SECONDS] [SEEDS] [LAGS]     # e.g. 90 0,1,2,4 0,0.1,0.3

For each lag time constant (0: the truth is the model) and seed: tests/_idsim.py's run with the control
of every thruster through that first-order lag (tests/test_fit_robust_mismatch.py's stand-in; the
estimator cannot represent it), fused and fitted from Table 2. Prints whether the model-mismatch
checks fire (structured channels, the consistency of the run's thirds), the likely cause and its time
constant, the median and largest se_robust / se_model, and for the drag and CB terms the share of 95 %
intervals that cover the truth and the rms of (estimate - truth) / se, with the model-based se and
with the reported (larger) one; the fit's wall and CPU time.
"""

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import _idsim  # noqa: E402
from test_fit_robust_mismatch import lagged_control  # noqa: E402

from odin_id.identification import identify  # noqa: E402
from odin_id.params import load_params  # noqa: E402
from odin_id.stages.fit import mismatch_summary  # noqa: E402


def truth_values(p):
    names = {"drag_lin": p.drag_lin, "drag_cubic": p.drag_cubic, "rot_drag_lin": p.rot_drag_lin}
    names |= {"rot_drag_cubic": p.rot_drag_cubic}
    out = {f"{k}_{i + 1}": v for k, vs in names.items() for i, v in enumerate(vs)}
    return out | dict(zip(("xB", "yB", "zB"), p.cb_m))


def main(seconds=90.0, seeds=(0, 1, 2, 4), lags=(0.0, 0.3)):
    plain = _idsim.thruster_voltage_control
    for tau in lags:
        for seed in seeds:
            _idsim.thruster_voltage_control = lagged_control(tau) if tau > 0 else plain
            try:
                r = _idsim.make_run(seconds, seed)
            finally:
                _idsim.thruster_voltage_control = plain
            t0, c0 = time.time(), time.process_time()
            res = identify([_idsim.fit_run(r, f"seed{seed}")], load_params())
            wall, cpu = time.time() - t0, time.process_time() - c0
            mm = mismatch_summary(res)
            tab = res.table[res.table.fitted].set_index("name")
            ratio = (tab.se_robust / tab.se_model).to_numpy(float)
            tv = {n: v for n, v in truth_values(r.truth_params).items() if n in tab.index}
            z_model = np.array([(tab.loc[n].value - v) / tab.loc[n].se_model for n, v in tv.items()])
            z = np.array([(tab.loc[n].value - v) / tab.loc[n].se for n, v in tv.items()])
            cause = mm["likely_cause"]
            print(
                f"{time.strftime('%H:%M')} {seconds:g} s, lag {tau:g} s, seed {seed}: "
                f"mismatch {mm['detected']} (structured {','.join(mm['structured_channels']) or '-'}; "
                f"parts disagree on {len(mm['consistency']['disagree'])}); cause "
                + (
                    f"{cause['probe']} {cause['tau_s']:.3f} s ({100 * cause['share']:.0f} %)"
                    if cause
                    else "-"
                )
                + f"; se_robust/se_model median {np.median(ratio):.2f} max {np.max(ratio):.2f}; drag+CB "
                f"coverage {np.mean(np.abs(z_model) < 1.96):.2f} -> {np.mean(np.abs(z) < 1.96):.2f}, rms z "
                f"{np.sqrt(np.mean(z_model**2)):.2f} -> {np.sqrt(np.mean(z**2)):.2f}; weak/unidentifiable "
                f"{int(tab.identifiability.isin(['weak', 'unidentifiable']).sum())}/{len(tab)}; "
                f"fit {wall:.0f} s wall, {cpu:.0f} s CPU",
                flush=True,
            )


if __name__ == "__main__":
    a = sys.argv[1:]
    main(
        float(a[0]) if a else 90.0,
        tuple(int(s) for s in a[1].split(",")) if len(a) > 1 else (0, 1, 2, 4),
        tuple(float(s) for s in a[2].split(",")) if len(a) > 2 else (0.0, 0.3),
    )
