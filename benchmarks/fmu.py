"""FMU speed: export time, and 60 s of simulation in fmpy (ME with CVode, CS at 10 ms) with thruster inputs.

Target (issue 4): 60 s of Model Exchange simulation in fmpy <= 0.2 s. Run: python benchmarks/fmu.py
The figure is the best of 5 repeats of the whole fmpy call (extract, load, instantiate, simulate); the
extraction is reused (fmpy accepts a folder) so the timing is the simulation, not unzipping.
"""

import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract, simulate_fmu

from odin_id import load_params
from odin_id.fmu import export_fmu
from odin_id.fmu.check import fmpy_input_table, reference_inputs
from odin_id.model import STATE_NAMES
from odin_id.params import THRUSTER_NAMES


def _best(f, repeats=5):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    p = load_params()
    t_end = 60.0
    t_s, volts = reference_inputs("thrusters", t_end)
    table = fmpy_input_table(t_s, volts, THRUSTER_NAMES, t_end)
    with tempfile.TemporaryDirectory() as tmp:
        for fmi in (2, 3):
            t = time.perf_counter()
            res = export_fmu(p, Path(tmp) / f"odin{fmi}.fmu", fmi_version=fmi, kind="both")
            print(f"FMI {fmi}: export (CasADi codegen + gcc -O2 + zip): {time.perf_counter() - t:.2f} s")
            unzipped = extract(str(res.path), str(Path(tmp) / f"x{fmi}"))
            for label, kw in (
                (
                    "ME CVode default tolerance (1e-5), 0.1 s output",
                    dict(fmi_type="ModelExchange", output_interval=0.1),
                ),
                (
                    "ME CVode rtol 1e-10, 0.01 s output",
                    dict(fmi_type="ModelExchange", relative_tolerance=1e-10, output_interval=0.01),
                ),
                ("CS RK4, 10 ms communication step", dict(fmi_type="CoSimulation", output_interval=0.01)),
            ):
                wall, r = _best(
                    lambda kw=kw, unzipped=unzipped: simulate_fmu(
                        unzipped, stop_time=t_end, input=table, output=list(STATE_NAMES), **kw
                    )
                )
                print(
                    f"  60 s {label}: {wall:.3f} s wall (best of 5), {r.size} output rows, "
                    f"final b = {np.round([r['b1'][-1], r['b2'][-1], r['b3'][-1]], 4).tolist()}"
                )


if __name__ == "__main__":
    main()
