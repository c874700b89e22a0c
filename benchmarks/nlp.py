"""Time-optimal direct method to (6, 4, 1, 0, 0, 0) from rest, Table 2 (g = 9.80): solver variants.

Run by hand:  /work/venv/bin/python benchmarks/nlp.py [--nodes 1000 400] [--variants ...]

Each variant is solved in a fresh process (so the CasADi build and the compiled-stage cache are
measured as a first call would see them) and prints: final time, switchings, singular components,
iterations per solve, build and solve wall time, time per iteration, CPU time and the DOP853
re-simulation error. Paper: 26.58 s, 21 switchings, singular arcs on tau3 (15 minutes, 2007).
Variants:

- ``ipopt-sx-plain``: the whole NLP expanded on SX and differentiated by CasADi, IPOPT/MUMPS,
  solved directly on N from the straight-line guess (the plain transcription, reference);
- ``ipopt-plain``: stage-wise derivatives (compiled C), IPOPT/MUMPS, directly on N;
- ``ipopt``: the default: loose solve on N = 100, then N warm-started (primal and multipliers);
- ``fatrop-plain`` / ``fatrop``: fatrop (Riccati-based interior point), the same two ways.
"""

import argparse
import json
import subprocess
import sys
import time

import numpy as np

VARIANTS = {
    "ipopt-sx-plain": {"solver": "ipopt-sx", "coarse_nodes": 0},
    "ipopt-plain": {"solver": "ipopt", "coarse_nodes": 0},
    "ipopt": {"solver": "ipopt"},
    "fatrop-plain": {"solver": "fatrop", "coarse_nodes": 0},
    "fatrop": {"solver": "fatrop"},
}
TARGET = [6.0, 4.0, 1.0] + [0.0] * 9


def run_one(variant, nodes):
    """Solve once in this process and return the figures as a dict."""
    from odin_id.params import load_params
    from odin_id.planning.nlp import solve_nlp

    params = load_params()
    cpu, wall = time.process_time(), time.perf_counter()
    res = solve_nlp(params, np.zeros(12), np.array(TARGET), nodes=nodes, **VARIANTS[variant])
    out = {
        "variant": variant,
        "nodes": nodes,
        "success": res.success,
        "status": res.status,
        "T_s": res.final_time_s,
        "switchings": res.switchings,
        "singular": list(res.singular_components),
        "iterations": res.iterations,
        "wall_s": time.perf_counter() - wall,
        "cpu_s": time.process_time() - cpu,
        "solves": res.details.get("solves", []),
        "resim_error": res.check.get("final_state_error"),
    }
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, nargs="+", default=[1000, 400])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--one", nargs=2, metavar=("VARIANT", "NODES"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(args.one[0], int(args.one[1]))))
        return
    print("target (6, 4, 1, 0, 0, 0), Table 2, Heun; paper: 26.58 s, 21 switchings, singular tau3")
    print("timings on a shared 2-core machine are inflated by the other load; CPU time is per process")
    hdr = (
        f"{'variant':<15} {'N':>5} {'T [s]':>9} {'sw':>3} {'singular':<14} {'iters':<12} {'build s':>8} "
        f"{'solve s':>8} {'s/iter':>7} {'wall s':>7} {'cpu s':>6} {'resim':>8}"
    )
    print(hdr)
    for nodes in args.nodes:
        for v in args.variants:
            proc = subprocess.run(
                [sys.executable, __file__, "--one", v, str(nodes)], capture_output=True, text=True
            )
            if proc.returncode != 0:
                print(f"{v:<15} {nodes:>5} failed: {proc.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            its = "+".join(str(s["iterations"]) for s in r["solves"])
            build = sum(s["build_s"] for s in r["solves"])
            solve = sum(s["solve_s"] for s in r["solves"])
            per = solve / max(1, r["iterations"])
            T = f"{r['T_s']:.4f}" if r["success"] else r["status"][:9]
            resim = f"{r['resim_error']:.1e}" if r["resim_error"] is not None else "-"
            print(
                f"{v:<15} {nodes:>5} {T:>9} {r['switchings']:>3} {','.join(r['singular']) or '-':<14} {its:<12} "
                f"{build:>8.2f} {solve:>8.2f} {per:>7.3f} {r['wall_s']:>7.2f} {r['cpu_s']:>6.2f} {resim:>8}",
                flush=True,
            )


if __name__ == "__main__":
    main()
