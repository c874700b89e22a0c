"""Simulation speed: a 30 s, 6-arc plan with 0.9 s ramps, DOP853 at rtol 1e-10 / atol 1e-12."""

import time

import numpy as np

from odin_id import load_params, simulate
from odin_id.controls import arcs_control
from odin_id.model import rhs


def main():
    p = load_params()
    rng = np.random.default_rng(0)
    lo, hi = p.control_bounds
    sig = arcs_control(rng.dirichlet(np.ones(6)) * 24.6 + 0.9, rng.uniform(lo, hi, (6, 6)) * 0.6, 0.9)
    x, u, pv = np.full(12, 0.1), np.ones(6), p.to_vector()
    n = 20000
    t = time.perf_counter()
    for _ in range(n):
        rhs(x, u, pv)
    print(f"rhs (NumPy, generated): {(time.perf_counter() - t) / n * 1e6:.1f} us per call")
    for method in ("DOP853", "cvodes"):
        t = time.perf_counter()
        res = simulate(sig, p, method=method)
        print(f"simulate 30 s plan, {method}: {time.perf_counter() - t:.3f} s wall, nfev {res.nfev}")


if __name__ == "__main__":
    main()
