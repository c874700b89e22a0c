"""STPP speed: STPP_4 with 8 starts to (6, 4, 1, 0, 0, 0), no ramps (target <= 5 s on 2 cores).

The first call in the process builds the NLP (an MX graph around the segment functions, which are compiled
to C once per machine and then loaded from the cache; the very first run on a machine also compiles them,
about half a minute); the second reuses it, as a session planning several targets with the same p and
ramp does. The starts run in 2 worker processes by default (``--workers 1``: in this process); CPU time
includes the workers.

    python benchmarks/stpp.py [--workers N]
"""

import argparse

from odin_id.planning.bench import stpp_speed


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: 2 where possible)")
    args = ap.parse_args()
    for sw, ramp in ((4, 0.0), (2, 0.9)):
        for k, r in enumerate(stpp_speed(switches=sw, ramp_s=ramp, starts=8, workers=args.workers)):
            print(
                f"STPP_{sw} ramp {ramp} s, 8 starts, {r['workers']} workers, "
                f"{'cold' if k == 0 else 'warm'}: {r['wall_s']:.2f} s wall, "
                f"{r['cpu_s']:.2f} s CPU, T = {r['final_time_s']:.4f} s, {r['converged']}/8 starts converged, "
                f"DOP853 check {r['check_error']:.1e}"
            )


if __name__ == "__main__":
    main()
