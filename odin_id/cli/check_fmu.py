"""`odin check-fmu odin.fmu`: validate an exported FMU and compare it with the native simulator."""

from __future__ import annotations

import json


def register(sub):
    p = sub.add_parser(
        "check-fmu",
        help="validate an ODIN FMU and compare its simulation with the native simulator",
        description="Run fmpy's validator on the FMU, then simulate a 30 s piecewise-constant input sequence "
        "(thruster voltages or forces, as the FMU's inputs) with fmpy - Model Exchange with CVode "
        "(rtol 1e-10) and Co-Simulation at a 10 ms step - and with the native DOP853 simulator "
        "(rtol 1e-10) on the same inputs and parameters, and print the largest difference per state. "
        "Exit status 1 if there are validation problems or a difference exceeds its tolerance.",
    )
    p.add_argument("fmu", metavar="odin.fmu", help="FMU written by `odin export-fmu`")
    p.add_argument(
        "--params",
        metavar="P.toml",
        help="parameters for both sides (default: the set stored in the FMU, resources/params.toml)",
    )
    p.add_argument("--t-end", type=float, default=30.0, metavar="S", help="simulated time [s] (default 30)")
    p.add_argument(
        "--me-tol", type=float, default=1e-6, help="Model Exchange tolerance, absolute (default 1e-6)"
    )
    p.add_argument(
        "--cs-tol", type=float, default=1e-4, help="Co-Simulation tolerance, absolute (default 1e-4)"
    )
    p.add_argument(
        "--cs-step",
        type=float,
        default=0.01,
        metavar="S",
        help="co-simulation communication step and output grid [s] (default 0.01)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args):
    from odin_id.fmu.check import check_fmu
    from odin_id.model import STATE_NAMES, STATE_UNITS
    from odin_id.params import load_params

    params = load_params(args.params) if args.params else None
    res = check_fmu(
        args.fmu, params, t_end=args.t_end, me_tol=args.me_tol, cs_tol=args.cs_tol, cs_step=args.cs_step
    )
    if args.json:
        print(
            json.dumps(
                {
                    "success": res.success,
                    "message": res.message,
                    "problems": res.problems,
                    "fmi_version": res.fmi_version,
                    "inputs": res.inputs,
                    "max_abs_diff": {
                        k: dict(zip(STATE_NAMES, map(float, v))) for k, v in res.max_abs_diff.items()
                    },
                    "tolerance": res.tolerance,
                }
            )
        )
        return res.status
    print(f"{args.fmu}: FMI {res.fmi_version}, inputs {res.inputs}, {res.t_end:g} s")
    if res.problems:
        print(f"validation: {len(res.problems)} problem(s)")
        for pr in res.problems:
            print(f"  - {pr}")
    else:
        print("validation: no problems (fmpy.validation.validate_fmu)")
    kinds = list(res.max_abs_diff)
    head = "".join(f"  {k.upper() + ' |FMU - native|':>20s}" for k in kinds)
    print(f"  {'state':7s} {'unit':6s}{head}")
    for i, (name, unit) in enumerate(zip(STATE_NAMES, STATE_UNITS)):
        print(f"  {name:7s} {unit:6s}" + "".join(f"  {res.max_abs_diff[k][i]:20.3e}" for k in kinds))
    print("  tolerance     " + "".join(f"  {res.tolerance[k]:20.1e}" for k in kinds))
    print(("OK: " if res.success else "FAILED: ") + res.message)
    return res.status
