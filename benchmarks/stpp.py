"""STPP speed: STPP_4 with 8 starts to (6, 4, 1, 0, 0, 0), no ramps (target <= 5 s on 2 cores).

The first call builds the CasADi NLP (symbolic RK4 graph and its Jacobian); the second reuses it, as a
session planning several targets with the same p and ramp does.

    python benchmarks/stpp.py
"""
from planning.bench import stpp_speed


def main():
    for sw, ramp in ((4, 0.0), (2, 0.9)):
        for k, r in enumerate(stpp_speed(switches=sw, ramp_s=ramp, starts=8)):
            print(f"STPP_{sw} ramp {ramp} s, 8 starts, {'cold' if k == 0 else 'warm'}: {r['wall_s']:.2f} s wall, "
                  f"{r['cpu_s']:.2f} s CPU, T = {r['final_time_s']:.4f} s, {r['converged']}/8 starts converged, "
                  f"DOP853 check {r['check_error']:.1e}")


if __name__ == "__main__":
    main()
