"""Coverage study: do the fit's 95 % intervals cover the truth in at least 9 of 10 seeded runs?

    python benchmarks/fit_coverage.py [N_SEEDS] [SECONDS] [--tether] [--window=S] [--first=SEED]
                                      [--truth-model=EFFECTS] [--thruster-lag=auto|none|S]
                                      [--free=GROUP,GROUP,...]

For each seed (1..N_SEEDS, or from --first): `odin synth --excite --no-video` (the project's generator; tether drag off unless
--tether; --truth-model: a truth the model cannot represent, e.g. `--truth-model=all` or
`--truth-model=lag=0.3`, docs/synth.md) with a track from truth + 1 cm noise, `odin fuse`, `odin fit`
(all groups; --window: the multiple-shooting window, default the fit's). Each fitted parameter is judged
against the run's truth by name: model parameters against truth_params.toml, a map point NAME@VOLTS
against the true thruster's steady thrust at that voltage (truth.json `truth_model.thrust_at_knots`, or
the true curve, or the true piecewise-linear map); parameters in `truth_model.undefined_truth` (the cubic
term a quadratic drag replaces) are left out and counted. Prints, per parameter, in how many runs the interval
covered the truth, the mean relative error, the rms and largest |z| = |estimate - truth| / se (rms z
near 1: honest intervals; a large max with an rms near 1: one bad seed, a bias rather than a too
small variance) and the mean z (a systematic bias shows as a mean z far from 0, ~ +-2 / sqrt(N) by
chance), the overall fraction of intervals covering the truth, and the worst ratio se / CRLB
(>= 1 by construction). With exact 95 % intervals, P(a parameter is covered in <= 8 of 10 runs) is
8.6 %: about 5 of 63 parameters land there by chance.
"""

import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

# one BLAS thread: on a shared 2-core machine multi-threaded OpenBLAS thrashes under load
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import _idsim  # noqa: E402

from odin_id.params import load_params  # noqa: E402
from odin_id.stages.fit import fit_runs  # noqa: E402
from odin_id.stages.fuse import fuse_run  # noqa: E402


def truth_by_name(run):
    """{fitted parameter name: true value} of a synthetic run (NaN: no true value in this run)."""
    from odin_id.params import MODEL_PARAM_NAMES
    from odin_id.runs import read_truth_info
    from odin_id.synthesis.mismatch import curve_thrust_from_info

    p = load_params(run / "truth_params.toml")
    info = read_truth_info(run)
    tm = info.get("truth_model") or {}
    out = dict(zip(MODEL_PARAM_NAMES, p.to_vector()))
    for name in tm.get("undefined_truth", []):
        out[name] = np.nan
    maps = {t.name: t for t in p.thrusters}
    # the pool current (a fitted nuisance of the pool day): 0 without the `current` effect
    cur = (tm.get("current") or {}).get("velocity_pool_mps", [0.0, 0.0])
    out["current_x"], out["current_y"] = float(cur[0]), float(cur[1])

    def thruster(name):
        th, volts = name.split("@")
        v = float(volts.rstrip("V"))
        knots = (tm.get("thrust_at_knots") or {}).get(th)
        if knots is not None and v in knots["knots_V"]:
            return knots["thrust_N"][knots["knots_V"].index(v)]
        curve = curve_thrust_from_info(info, th, v)
        return float(curve) if curve is not None else float(np.interp(v, maps[th].volts, maps[th].newtons))

    return out, thruster


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    n = int(args[0]) if args else 10
    seconds = float(args[1]) if len(args) > 1 else 90.0
    cover, err, n_fit, ratio = defaultdict(int), defaultdict(list), defaultdict(int), []
    zs = defaultdict(list)
    win = [float(a.split("=", 1)[1]) for a in sys.argv[1:] if a.startswith("--window=")]
    kw = {"window_s": win[0]} if win else {}
    for a in sys.argv[1:]:
        if a.startswith("--thruster-lag="):
            kw["thruster_lag"] = a.split("=", 1)[1]
        if a.startswith("--free="):  # e.g. the default groups plus added_mass
            kw["free"] = a.split("=", 1)[1].split(",")
    first = [int(a.split("=", 1)[1]) for a in sys.argv[1:] if a.startswith("--first=")]
    first = first[0] if first else 1
    tm = [a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--truth-model=")]
    tm = tm[0] if tm else None
    undefined, flagged, n_pairs = defaultdict(int), 0, 0
    with tempfile.TemporaryDirectory() as d:
        for seed in range(first, first + n):
            run = _idsim.synth_run(
                Path(d) / f"s{seed}", seconds, seed, tether="--tether" in sys.argv, truth_model=tm
            )
            fuse_run(run)
            res, _ = fit_runs([run], load_params(), **kw)
            model_truth, thruster_truth = truth_by_name(run)
            tab = res.table
            tv = np.array([model_truth[m] if m in model_truth else thruster_truth(m) for m in tab.name])
            for i in np.flatnonzero(tab.fitted & ~np.isfinite(tv)):
                undefined[tab.name[i]] += 1
            flagged += int(np.sum(tab.fitted & tab.identifiability.isin(["weak", "unidentifiable"])))
            n_pairs += int(np.sum(tab.fitted))
            ok = tab.fitted & tab.se.notna() & np.isfinite(tv)
            for i in np.flatnonzero(ok):
                name = tab.name[i]
                n_fit[name] += 1
                cover[name] += bool(tab.ci_low[i] <= tv[i] <= tab.ci_high[i])
                zs[name].append((0.5 * (tab.ci_low[i] + tab.ci_high[i]) - tv[i]) / tab.se[i])
                err[name].append((tab.value[i] - tv[i]) / abs(tv[i]) if tv[i] else np.nan)
                ratio.append(tab.se[i] / tab.crlb[i])
            inside = np.mean([(tab.ci_low[i] <= tv[i] <= tab.ci_high[i]) for i in np.flatnonzero(ok)])
            lin = [i for i in range(len(tab)) if tab.name[i].startswith("drag_lin")]
            drag = "  ".join(
                f"{100 * (tab.value[i] - tv[i]) / abs(tv[i]):+5.1f} % (CRLB {100 * tab.rel_crlb[i]:.1f} %)"
                for i in lin
            )
            print(
                f"seed {seed}: {ok.sum()} fitted, {100 * inside:.0f} % inside their 95 % interval; "
                f"linear drag surge/sway/heave {drag}",
                flush=True,
            )
    print(f"\n{'parameter':18s} covered/runs  mean |rel err|  rms z  max |z|  mean z")
    for name in n_fit:
        z = np.array(zs[name])
        print(
            f"{name:18s} {cover[name]:3d}/{n_fit[name]:<3d}     {100 * np.nanmean(np.abs(err[name])):6.2f} %"
            f"     {np.sqrt(np.mean(z**2)):5.2f}  {np.max(np.abs(z)):6.2f}  {np.mean(z):+5.2f}"
        )
    good = sum(cover[k] >= 0.9 * n_fit[k] for k in n_fit)
    allz = np.concatenate([np.array(v) for v in zs.values()])
    print(
        f"\nparameters covered in >= 90 % of runs: {good}/{len(n_fit)}; intervals covering the truth: "
        f"{sum(cover.values())}/{sum(n_fit.values())}; rms z {np.sqrt(np.mean(allz**2)):.2f}; "
        f"min se/CRLB = {min(ratio):.3f}; flagged weak or unidentifiable: {flagged}/{n_pairs} "
        f"(parameter, seed) pairs" + (f"; truth model: {tm}" if tm else "")
    )
    if undefined:
        print("left out, no true value: " + ", ".join(f"{k} ({v} runs)" for k, v in undefined.items()))


if __name__ == "__main__":
    main()
