"""Export the ODIN model as an FMU (FMI 2.0 or 3.0; Model Exchange and/or Co-Simulation).

The standard call::

    res = export_fmu(load_params("derived/fit/params.toml"), "odin.fmu", fmi_version=2, kind="both",
                     inputs="thrusters")
    res.path, res.token, res.binary          # the .fmu, its GUID, the shared library inside it

Steps: write the C sources (CasADi-generated right-hand side, config.h, model.c, shared FMI layer;
:mod:`odin_id.fmu.sources`) and modelDescription.xml in a temporary folder, compile them with the
system C compiler into ``binaries/x86_64-linux/odin.so`` (FMI 3; ``binaries/linux64`` for FMI 2;
``-O2 -fPIC -shared``, no CasADi, no Python), zip, and move the .fmu into place atomically. A failed
compile raises :class:`FmuBuildError` with the compiler's message, and nothing is written.

The compiler (``odin_id._cc.compile_shared``) is the `cc` argument, else the ``CC`` environment variable,
else ``gcc`` (or ``cc``).
"""

from __future__ import annotations

import platform
import shlex
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from odin_id import __version__
from odin_id._cc import CompileError, compile_shared
from odin_id.fileio import atomic_path
from odin_id.fmu.description import build_description, model_description
from odin_id.fmu.sources import MAX_SUBSTEPS, MODEL_IDENTIFIER, STATE_BOUNDS, write_sources
from odin_id.fmu.variables import INPUT_KINDS, fmu_variables
from odin_id.params import save_params

__all__ = [
    "export_fmu",
    "ExportResult",
    "FmuBuildError",
    "KINDS",
    "FMI_VERSIONS",
    "PLATFORM",
]

KINDS = {"me": ("me",), "cs": ("cs",), "both": ("me", "cs")}
"""`kind` choices: Model Exchange, Co-Simulation, or both in one FMU."""
FMI_VERSIONS = (2, 3)
PLATFORM = {2: "linux64", 3: "x86_64-linux"}
"""binaries/ folder of the Linux x86-64 library: FMI 2.0 and 3.0 name the platform differently."""
_CFLAGS = ("-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-std=c99", "-Wall")


class FmuBuildError(CompileError):
    """The FMU's C sources did not compile; ``compiler_output`` holds the compiler's messages."""

    not_written = "no FMU was written"


@dataclass(frozen=True)
class ExportResult:
    """Result of :func:`export_fmu`.

    Attributes
    ----------
    path : Path
        The written .fmu.
    fmi_version : int
    kinds : tuple of str
        ("me",), ("cs",) or ("me", "cs").
    inputs : str
        "thrusters" or "forces".
    token : str
        GUID / instantiationToken.
    binary : str
        Path of the shared library inside the FMU.
    n_variables : int
    compile_command : str
    success : bool
    status : int
    message : str
    """

    path: Path
    fmi_version: int
    kinds: tuple
    inputs: str
    token: str
    binary: str
    n_variables: int
    compile_command: str
    success: bool = True
    status: int = 0
    message: str = "FMU written"


def _token(params, fmi_version, kinds, inputs, step):
    key = f"odin-fmu/{__version__}/{params.sha256}/fmi{fmi_version}/{'+'.join(kinds)}/{inputs}/{step!r}"
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, key)) + "}"


def _check_args(fmi_version, kind, inputs, integrator_step_s):
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"unknown `fmi_version` {fmi_version!r}: choose one of 2, 3")
    if kind not in KINDS:
        raise ValueError(f"unknown `kind` {kind!r}: choose one of {', '.join(KINDS)}")
    if inputs not in INPUT_KINDS:
        raise ValueError(f"unknown `inputs` {inputs!r}: choose one of {', '.join(INPUT_KINDS)}")
    if not (integrator_step_s > 0 and integrator_step_s < float("inf")):
        raise ValueError(f"`integrator_step_s` must be > 0 s, got {integrator_step_s}")
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        raise RuntimeError(
            f"binaries are built for Linux x86-64 only (this is {platform.system()} "
            f"{platform.machine()}); build from the FMU's sources/ elsewhere"
        )


def export_fmu(
    params,
    out,
    *,
    fmi_version=2,
    kind="both",
    inputs="thrusters",
    integrator_step_s=0.01,
    cc=None,
    stop_time=30.0,
):
    """Write the ODIN model as an FMU.

    Parameters
    ----------
    params : VehicleParams
        Start values of every parameter; the thruster maps' voltage breakpoints are fixed structure.
    out : str or Path
        The .fmu to write (atomically; replaced if it exists).
    fmi_version : {2, 3}, default 2
    kind : {"me", "cs", "both"}, default "both"
        Model Exchange, Co-Simulation (internal RK4, error-controlled sub-steps), or both.
    inputs : {"thrusters", "forces"}, default "thrusters"
        Eight thruster voltages h1..v4 [V] through the PL maps and TCMs, or the six DOF control
        phi_nu1..tau3 [N, N m].
    integrator_step_s : float, default 0.01
        Default largest co-simulation RK4 step [s] (parameter ``integrator_step_s``).
    cc : str, optional
        C compiler command (default: $CC, else gcc).
    stop_time : float, default 30.0
        DefaultExperiment stop time [s].

    Returns
    -------
    ExportResult

    Raises
    ------
    ValueError
        For an unknown `fmi_version`, `kind` or `inputs`, or a bad step; with voltage inputs, for a
        thruster map with a lag (``thrusters.NAME.lag_s`` > 0: the FMU has no thrust states).
    FmuBuildError
        If compilation fails; no file is written.
    """
    _check_args(fmi_version, kind, inputs, integrator_step_s)
    lagged = [t for t in params.thrusters if t.tau_s > 0]
    if lagged and inputs == "thrusters":
        raise ValueError(
            f"the FMU has no thruster lag: `thrusters.{lagged[0].name}.lag_s` = {lagged[0].tau_s:g} s "
            f"(and {len(lagged) - 1} more) would be ignored; remove the `lag_s` keys from the params file or "
            "export with force inputs (`--inputs forces`) and lag the thrusts outside"
        )
    kinds = KINDS[kind]
    out = Path(out)
    if out.suffix.lower() != ".fmu":
        raise ValueError(f"`out` must end in .fmu, got {str(out)!r}")
    token = _token(params, fmi_version, kinds, inputs, float(integrator_step_s))
    variables = fmu_variables(params, inputs, integrator_step_s)
    with tempfile.TemporaryDirectory(prefix="odin-fmu-") as tmp:
        root = Path(tmp) / "fmu"
        src = root / "sources"
        src.mkdir(parents=True)
        sources = write_sources(
            src,
            params,
            fmi_version=fmi_version,
            kinds=kinds,
            inputs=inputs,
            token=token,
            integrator_step_s=integrator_step_s,
        )
        bindir = root / "binaries" / PLATFORM[fmi_version]
        bindir.mkdir(parents=True)
        binary = bindir / f"{MODEL_IDENTIFIER}.so"
        command = compile_shared(src, sources, binary, cc=cc, cflags=_CFLAGS, error=FmuBuildError)
        model_name = f"ODIN AUV ({params.name})"
        text = (
            f"ODIN spherical AUV (Chyba et al., Ocean Engineering 35, 2008): 12 states, {inputs} inputs; "
            f"parameters {params.name!r} sha256 {params.sha256[:16]}"
        )
        tool = f"odin-id {__version__} (odin export-fmu; right-hand side by CasADi {ca.__version__})"
        (root / "modelDescription.xml").write_text(
            model_description(
                variables,
                fmi_version=fmi_version,
                kinds=kinds,
                token=token,
                model_name=model_name,
                description=text,
                generation_tool=tool,
                sources=sources,
                stop_time=stop_time,
                step=integrator_step_s,
            ),
            encoding="utf-8",
        )
        if fmi_version == 3:
            (src / "buildDescription.xml").write_text(build_description(sources), encoding="utf-8")
        (root / "resources").mkdir()
        save_params(params, root / "resources" / "params.toml")  # the exact set behind the start values
        (root / "documentation").mkdir()
        portable = shlex.join(
            [
                "cc",
                *_CFLAGS,
                "-I",
                "sources",
                "-o",
                f"binaries/{PLATFORM[fmi_version]}/{MODEL_IDENTIFIER}.so",
                *[f"sources/{s}" for s in sources],
                "-lm",
            ]
        )
        (root / "documentation" / "index.html").write_text(
            _documentation(params, fmi_version, kinds, inputs, portable), encoding="utf-8"
        )
        with atomic_path(out) as tmp_fmu:
            with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zf:
                for f in sorted(root.rglob("*")):
                    if f.is_file():
                        zf.write(f, f.relative_to(root).as_posix())
    return ExportResult(
        out,
        fmi_version,
        kinds,
        inputs,
        token,
        f"binaries/{PLATFORM[fmi_version]}/{MODEL_IDENTIFIER}.so",
        len(variables),
        command,
    )


def _documentation(params, fmi_version, kinds, inputs, command):
    kinds_text = " and ".join({"me": "Model Exchange", "cs": "Co-Simulation"}[k] for k in kinds)
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>ODIN AUV FMU</title></head><body>
<h1>ODIN AUV ({params.name})</h1>
<p>FMI {fmi_version}.0 {kinds_text}. Inputs: {inputs}. Outputs: the 12 states b1 b2 b3 [m], phi theta psi [rad],
nu1 nu2 nu3 [m/s], Omega1 Omega2 Omega3 [rad/s]. Every model parameter is a tunable parameter; the parameter
set used for the start values is <code>resources/params.toml</code> (sha256 {params.sha256}).</p>
<p>Equations: Chyba, Haberkorn, Smith, Choi, Ocean Engineering 35 (2008); the right-hand side is generated by
CasADi from the ODIN toolkit's model (odin_id.model). Co-Simulation integrates with RK4, inputs held over each
communication step: sub-steps no longer than the parameter <code>integrator_step_s</code>, shortened where the
local error estimate asks for it (stiff drag at huge inputs); a step that would need more than {MAX_SUBSTEPS}
sub-steps, or that takes the state beyond |b| &lt;= {STATE_BOUNDS["m"]:g} m, |nu| &lt;= {STATE_BOUNDS["m/s"]:g} m/s,
|Omega| &lt;= {STATE_BOUNDS["rad/s"]:g} rad/s, is refused.
Parameter values that the toolkit's params.toml rules refuse (e.g. a mass &lt;= 0) are refused with an Error.</p>
<p>Rebuild from <code>sources/</code> (in the unzipped FMU folder), e.g.:<br><code>{command}</code></p>
</body></html>
"""
