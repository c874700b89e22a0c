"""The `warnings` list every stage writes into its JSON output, and the one registry of its codes.

A stage that is not sure of a result says so here rather than in a log line: each warning is
``{"code": ..., "message": ...}``, with a stable kebab-case code from :data:`CODES` (documented in
docs/formats.md, "Warnings") and a message that says what is wrong and what to do about it. The stage
writes the list into its JSON file (track.json, fusion.json, fit/report.json, compare/metrics.json, ...),
the CLI prints each warning on stderr, and the reports show them first.

The standard calls::

    w = stage_warning("calibration-unverified", "only 4 points: ... add markings with `odin calibrate`")
    info["warnings"] = [w, ...]              # into the stage's JSON
    print_warnings(info["warnings"], "odin track")     # the CLI: one line each on stderr
    collect_warnings({"track": track_json, "fit": report_json})   # a report: every stage's, in order
"""

from __future__ import annotations

import difflib
import re
import sys

__all__ = ["CODES", "collect_warnings", "print_warnings", "stage_warning", "unknown_key_warnings"]

CODES = {
    # calibration (odin track, odin calibrate)
    "calibration-unverified": "fewer than 6 surface correspondences: no residual can test the calibration",
    "calibration-residual": "a calibration point misses by more than 2 cm on the pool surface (leave-one-out), "
    "or was dropped as an outlier",
    "lens-distortion-unknown": "no lens intrinsics, while straight pool lines image as curves",
    "camera-position-mismatch": "the given camera position and the pose estimated from the markings disagree",
    "camera-pose-uncertain": "the camera pose estimated from the markings is uncertain by more than 0.1 m",
    # video and clock (odin track)
    "clock-uncertain": "the video clock offset is uncertain by more than 0.1 s, or its evidence disagrees",
    "frame-times-invented": "the video has no timestamps: frame times come from a nominal frame rate",
    "frames-dropped": "the video's timestamps show dropped or duplicated frames",
    "frames-lost": "the vehicle was not tracked in more than 1 % of the frames",
    # inputs (every stage that reads them)
    "unknown-key": "a key of experiment.toml or plan.json is not one the toolkit knows (likely a typo)",
    "voltage-outside-map": "thruster commands outside the voltage range of the thruster maps",
    # fusion and fit
    "fusion-samples-rejected": "the fusion's gate rejected more than 5 % of a sensor's samples",
    "fit-windows-diverged": "fit windows whose integration diverged were left out of the fit",
    "parameters-weak": "parameters the data identify only weakly (wide intervals) or not at all",
    "fit-worse-than-start": "the refit predicts the hold-out run worse than the starting parameters",
    "model-mismatch": "the fit's residuals are structured or its windows disagree: the model does not "
    "describe this vehicle, and the model-based standard errors are too small",
    "map-extrapolated": "a thruster map is used at voltages the fitted data never reached",
    # excitation design (odin excite)
    "excitation-weak": "the designed excitation is predicted to leave parameters above their accuracy goal",
    # plan and comparison
    "plan-constraints-unmet": "the plan does not meet its constraints (target, pool box, control limits)",
    "recording-shorter-than-plan": "the recording ends before the plan does: compared over the overlap only",
}
"""Every warning code, with its one-line meaning (docs/formats.md lists the same)."""

_CODE = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*$")


def stage_warning(code, message):
    """One warning: ``{"code": code, "message": message}``.

    Parameters
    ----------
    code : str
        A key of :data:`CODES`.
    message : str
        What is wrong and what to do about it, in a sentence or two (one line when printed).

    Raises
    ------
    ValueError
        An unknown code or an empty message (a programming error: codes are registered in :data:`CODES`
        and docs/formats.md together).
    """
    if code not in CODES:
        raise ValueError(f"unknown warning code {code!r}; register it in odin_id.stage_warnings.CODES")
    message = " ".join(str(message).split())
    if not message:
        raise ValueError(f"warning {code!r} needs a message")
    return {"code": code, "message": message}


def unknown_key_warnings(table, known, where, prefix="", fate="is ignored"):
    """``unknown-key`` warnings for the keys of `table` not in `known`, each with the closest known one.

    Parameters
    ----------
    table : dict
    known : sequence of str
    where : str or Path
        The file, for the message.
    prefix : str
        The table's dotted name (e.g. ``"video."``), for the message.
    fate : str
        What happens to the key (e.g. "is kept but not used").

    Returns
    -------
    list of dict
    """
    out = []
    for k in table:
        if k in known:
            continue
        close = difflib.get_close_matches(str(k), list(known), n=1, cutoff=0.6)
        hint = f"did you mean `{prefix}{close[0]}`?" if close else f"known keys: {', '.join(known)}"
        out.append(
            stage_warning(
                "unknown-key", f"{where}: unknown key `{prefix}{k}` {fate} ({hint}; docs/formats.md)"
            )
        )
    return out


def print_warnings(warnings, command, stream=None):
    """Print each warning as one line ``COMMAND: warning [code]: message`` on stderr (or `stream`)."""
    stream = sys.stderr if stream is None else stream
    for w in warnings or ():
        print(f"{command}: warning [{w['code']}]: {w['message']}", file=stream)


def collect_warnings(documents):
    """The warnings of several stages' JSON documents, in the given order, each tagged with its stage.

    Parameters
    ----------
    documents : dict
        Stage name -> the stage's JSON document (dict) or None (stage not run). Entries of a document's
        ``warnings`` that are not ``{"code", "message"}`` tables are skipped (a report shows what it can).

    Returns
    -------
    list of dict: ``{"stage", "code", "message"}``.
    """
    out = []
    for stage, doc in documents.items():
        if not isinstance(doc, dict):
            continue
        for w in doc.get("warnings") or ():
            if isinstance(w, dict) and isinstance(w.get("code"), str) and isinstance(w.get("message"), str):
                out.append({"stage": stage, "code": w["code"], "message": w["message"]})
    return out


def _check_registry():
    bad = [c for c in CODES if not _CODE.match(c)]
    if bad:
        raise AssertionError(f"warning codes must be kebab-case: {bad}")


_check_registry()
