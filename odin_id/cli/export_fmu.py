"""`odin export-fmu --out odin.fmu`: the ODIN model as an FMU (FMI 2.0/3.0, Model Exchange and Co-Simulation)."""

from __future__ import annotations

import json
import sys

from odin_id.cli._args import number


def register(sub):
    p = sub.add_parser(
        "export-fmu",
        help="export the model as an FMU (FMI 2.0 or 3.0) for Simulink, OpenModelica, fmpy, ...",
        description="Generate C code of the ODIN model's right-hand side with CasADi, wrap it in an FMI 2.0 or 3.0 "
        "layer, compile it with the system C compiler (gcc; override with --cc or the CC environment "
        "variable) into binaries/ and write the .fmu (with sources/ to rebuild elsewhere). Inputs are "
        "the eight thruster voltages h1..h4, v1..v4 through the PL maps (default) or the six DOF "
        "forces/torques; outputs are the 12 states; every model parameter and thruster-map thrust "
        "value is a tunable parameter whose start value comes from the params file. The FMU needs "
        "neither Python nor CasADi. Check it with `odin check-fmu`.",
    )
    p.add_argument("--params", metavar="P.toml", help="vehicle parameters (default: packaged Table 2)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    p.add_argument(
        "--kind",
        choices=("me", "cs", "both"),
        default="both",
        help="Model Exchange, Co-Simulation (RK4 with error-controlled sub-steps), or both (default)",
    )
    p.add_argument(
        "--inputs",
        choices=("thrusters", "forces"),
        default="thrusters",
        help="thruster voltages through the PL maps (default) or six DOF forces/torques",
    )
    p.add_argument(
        "--step",
        type=number(1e-5, 1, unit="s"),
        default=0.01,
        metavar="S",
        help="default co-simulation RK4 step [s] (FMU parameter integrator_step_s; default 0.01)",
    )
    p.add_argument("--cc", metavar="COMPILER", help="C compiler command (default: $CC, else gcc)")
    p.add_argument("--out", required=True, metavar="odin.fmu", help="FMU file to write (atomically)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args):
    from odin_id.fmu.export import FmuBuildError, export_fmu
    from odin_id.params import load_params

    params = load_params(args.params)
    try:
        res = export_fmu(
            params,
            args.out,
            fmi_version=args.fmi,
            kind=args.kind,
            inputs=args.inputs,
            integrator_step_s=args.step,
            cc=args.cc,
        )
    except FmuBuildError as exc:
        if exc.compiler_output:
            print(exc.compiler_output, file=sys.stderr)
        raise RuntimeError(str(exc).split(" Compiler output:")[0]) from None
    info = {
        "path": str(res.path),
        "fmi_version": res.fmi_version,
        "kinds": list(res.kinds),
        "inputs": res.inputs,
        "token": res.token,
        "binary": res.binary,
        "n_variables": res.n_variables,
        "params": params.name,
        "params_sha256": params.sha256,
    }
    if args.json:
        print(json.dumps(info))
        return 0
    kinds = " + ".join({"me": "Model Exchange", "cs": "Co-Simulation"}[k] for k in res.kinds)
    print(
        f"wrote {res.path}: FMI {res.fmi_version}.0 {kinds}, inputs {res.inputs}, {res.n_variables} variables, "
        f"params {params.name} ({params.sha256[:12]})"
    )
    print(f"  binary {res.binary}; token {res.token}")
    print(f"  check it with: odin check-fmu {res.path}")
    return 0
