"""Malformed and unusual inputs (issue 18): each case has the outcome a careful user should get.

Every case is one row of CASES: what is wrong, the call, the expected outcome kind and the pattern the
error or warning must match. The kinds: "error" (one-line ValueError, or exit status 2 with one
`error:` line, naming the file, key or option and the expected form), "warning" (a stage_warning with
the expected code, no error), "ok" (accepted without warning, for inputs that are legal). A case whose
call raises anything else is a "traceback"; one that passes bad data without a word is "silent".
The reference is the data contract (docs/formats.md) and the physics (the pool's depth, +-pi/2 tilt,
the maps' voltage range, the vehicle's control box), not the code under test.

`python -m pytest -s tests/test_bad_input.py` prints the counts of cases tried and of each outcome.
"""

from __future__ import annotations

import collections
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from odin_id.params import default_params_path, load_params
from odin_id.runs import (
    TRACK_COLUMNS,
    derived_dir,
    read_depth,
    read_experiment,
    read_imu,
    read_log_csv,
    read_thrusters,
    voltage_range_warnings,
    write_csv,
)

EXPERIMENT = """\
[run]
name = "bad-input"

[video]
file = "video.mkv"
fps = 30.0
start_s = 0.0

[camera]
position_m = [12.5, 8.0, 10.0]
points = [
  { pixel = [159.5, 52.3], pool = [0.0, 0.0] },
  { pixel = [1119.5, 52.3], pool = [25.0, 0.0] },
  { pixel = [1119.5, 666.7], pool = [25.0, 16.0] },
  { pixel = [159.5, 666.7], pool = [0.0, 16.0] },
]

[pool]
length_m = 25.0
width_m = 16.0
depth_m = 5.0

[logs]
imu = "imu.csv"
depth = "depth.csv"
thrusters = "thrusters.csv"
"""

PLAN = {
    "format": "odin-plan/1",
    "method": "stpp",
    "switches": 1,
    "start": [0.0] * 12,
    "target": [1.0] + [0.0] * 11,
    "final_time_s": 4.0,
    "ramp_s": 0.5,
    "arcs": [
        {"duration_s": 2.0, "control": [4.0, 0.0, 0.0, 0.0, 0.0, 0.0]},
        {"duration_s": 2.0, "control": [-4.0, 0.0, 0.0, 0.0, 0.0, 0.0]},
    ],
    "params": {"source": "table2", "sha256": "x"},
    "solver": {"status": "optimal"},
    "check": {},
}

N = 20  # log samples (10 Hz)
THRUSTERS = ("h1_V", "h2_V", "h3_V", "h4_V", "v1_V", "v2_V", "v3_V", "v4_V")


def make_run(root):
    """A small run folder: experiment.toml, 2 s of logs, a placeholder video, derived/track.csv, plan.json."""
    run = Path(root) / "day" / "run"
    (run / "derived").mkdir(parents=True)
    (run / "experiment.toml").write_text(EXPERIMENT)
    (run / "video.mkv").write_bytes(b"not decoded by these cases")
    t = np.arange(N) / 10.0
    write_csv(
        {"t_s": t, "roll_rad": np.full(N, 0.01), "pitch_rad": np.full(N, -0.02), "yaw_rad": t / 10},
        run / "imu.csv",
    )
    write_csv({"t_s": t, "depth_m": np.linspace(0.5, 1.5, N)}, run / "depth.csv")
    write_csv({"t_s": t, **{c: np.full(N, 0.5) for c in THRUSTERS}}, run / "thrusters.csv")
    track = {c: np.zeros(N) for c in TRACK_COLUMNS}
    track.update(
        t_s=t, frame=np.arange(N), x_m=np.linspace(5, 6, N), y_m=np.full(N, 4.0), lost=np.zeros(N, int)
    )
    write_csv(track, run / "derived" / "track.csv")
    (run / "plan.json").write_text(json.dumps(PLAN))
    return run


# -- edits of the run folder ---------------------------------------------------------------------------


def set_cell(name, column, row, value):
    """Edit data row `row` (1-based) of CSV `name` in the run folder: `column` := `value` (text)."""

    def edit(run):
        path = run / name
        lines = path.read_text().splitlines()
        cols = lines[0].split(",")
        cells = lines[row].split(",")
        cells[cols.index(column)] = value
        lines[row] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")

    return edit


def set_column(name, column, values):
    def edit(run):
        path = run / name
        lines = path.read_text().splitlines()
        i = lines[0].split(",").index(column)
        for k in range(1, len(lines)):
            cells = lines[k].split(",")
            cells[i] = values(k)
            lines[k] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")

    return edit


def toml_sub(old, new):
    def edit(run):
        text = (run / "experiment.toml").read_text()
        assert old in text, old
        (run / "experiment.toml").write_text(text.replace(old, new, 1))

    return edit


def toml_add(text):
    def edit(run):
        with open(run / "experiment.toml", "a") as f:
            f.write("\n" + text + "\n")

    return edit


def plan_set(**changes):
    def edit(run):
        d = json.loads((run / "plan.json").read_text())
        d.update(changes)
        (run / "plan.json").write_text(json.dumps(d))

    return edit


def params_file(edit_text):
    """A params.toml beside the run (copied from Table 2 and edited) named by [run] params."""

    def edit(run):
        text = Path(default_params_path()).read_text()
        (run / "p.toml").write_text(edit_text(text))
        toml_sub('name = "bad-input"', 'name = "bad-input"\nparams = "p.toml"')(run)

    return edit


def _sub_key(key, value):
    return lambda text: re.sub(rf"(?m)^{re.escape(key)} = .*$", f"{key} = {value}", text, count=1)


# -- calls ---------------------------------------------------------------------------------------------


def logs(run):
    exp = read_experiment(run)
    read_imu(exp), read_depth(exp), read_thrusters(exp)
    read_log_csv(run / "derived" / "track.csv", ("t_s", "x_m", "y_m"), allow_nan=True)
    return exp.warnings


def logs_fast(run):
    """The pandas-free path odin track reads the logs by."""
    exp = read_experiment(run)
    read_imu(exp, as_frame=False), read_depth(exp, as_frame=False), read_thrusters(exp, as_frame=False)
    return []


def experiment(run):
    return read_experiment(run).warnings


def params(run):
    exp = read_experiment(run)
    load_params(exp.params_path)
    return exp.warnings


def plan(run):
    from odin_id.planning.plan import read_plan

    return list(read_plan(run / "plan.json", load_params()).warnings)


def voltages(run):
    exp = read_experiment(run)
    return voltage_range_warnings(read_thrusters(exp), load_params(), exp.log_paths["thrusters"])


def derived(run):
    derived_dir(run)
    return []


def geometry(size):
    def call(run):
        from odin_id.video.calibration_check import check_camera_geometry

        exp = read_experiment(run)
        check_camera_geometry(exp.camera, size, exp.pool)
        return []

    return call


def homography(run):
    from odin_id.video.calibration import fit_surface_homography

    cam = read_experiment(run).camera
    fit_surface_homography(cam.points_pixel, cam.points_pool)
    return []


def cli(*argv):
    """`odin ARGV` with RUN in argv replaced by the run folder; a non-zero status becomes the error."""

    def call(run):
        import contextlib
        import io

        from odin_id.cli.main import main

        args = [str(run) if a == "RUN" else str(run / a[4:]) if a.startswith("RUN/") else a for a in argv]
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = main(args)
            except SystemExit as exc:  # argparse
                rc = exc.code
        lines = [ln for ln in err.getvalue().splitlines() if "error:" in ln]
        if rc != 0:
            assert rc == 2 and len(lines) == 1, err.getvalue()
            raise ValueError(lines[0])
        return []

    return call


def lens_beside(size):
    def edit(run):
        from odin_id.lensfile import Lens, write_lens

        K = np.array([[800.0, 0, 640], [0, 800, 360], [0, 0, 1]])
        write_lens(Lens(K, np.zeros(5), size), run.parent / "lens.toml")
        toml_sub("position_m = [12.5, 8.0, 10.0]", 'lens = "../lens.toml"')(run)

    return edit


SWAPPED = """points = [
  { pixel = [0.0, 0.0], pool = [159.5, 52.3] },
  { pixel = [25.0, 0.0], pool = [1119.5, 52.3] },
  { pixel = [25.0, 16.0], pool = [1119.5, 666.7] },
  { pixel = [0.0, 16.0], pool = [159.5, 666.7] },
]"""


def _points(text):
    return re.sub(r"points = \[.*?\n\]", lambda m: text, EXPERIMENT, flags=re.S)


def mirrored(run):
    text = (run / "experiment.toml").read_text()
    text = text.replace("pool = [0.0, 0.0]", "pool = [0.0, A]").replace(
        "pool = [25.0, 0.0]", "pool = [25.0, B]"
    )
    text = text.replace("pool = [25.0, 16.0]", "pool = [25.0, 0.0]").replace(
        "pool = [0.0, 16.0]", "pool = [0.0, 0.0]"
    )
    text = text.replace("[0.0, A]", "[0.0, 16.0]").replace("[25.0, B]", "[25.0, 16.0]")
    (run / "experiment.toml").write_text(text)


def swapped(run):
    (run / "experiment.toml").write_text(_points(SWAPPED))


def nothing(run):
    pass


C = collections.namedtuple("C", "name edit call kind match")
CASES = [
    # logs: non-finite values, refused like NaN, naming file, column and data row
    C(
        "inf roll in imu.csv",
        set_cell("imu.csv", "roll_rad", 3, "inf"),
        logs,
        "error",
        r"imu.csv: column `roll_rad` has an infinite value .* data row 3",
    ),
    C(
        "-inf pitch in imu.csv (fast path)",
        set_cell("imu.csv", "pitch_rad", 5, "-inf"),
        logs_fast,
        "error",
        r"imu.csv: column `pitch_rad` .*infinite.* data row 5",
    ),
    C(
        "inf in depth.csv",
        set_cell("depth.csv", "depth_m", 7, "inf"),
        logs,
        "error",
        r"depth.csv: column `depth_m` .*infinite.*row 7",
    ),
    C(
        "inf in thrusters.csv",
        set_cell("thrusters.csv", "h1_V", 2, "Infinity"),
        logs,
        "error",
        r"thrusters.csv: column `h1_V` .*infinite.*row 2",
    ),
    C(
        "inf in track.csv",
        set_cell("derived/track.csv", "x_m", 4, "inf"),
        logs,
        "error",
        r"track.csv: column `x_m` .*infinite.*row 4",
    ),
    C(
        "inf time",
        set_cell("depth.csv", "t_s", 20, "inf"),
        logs,
        "error",
        r"depth.csv: column `t_s` .*infinite",
    ),
    C(
        "NaN in depth.csv",
        set_cell("depth.csv", "depth_m", 3, "nan"),
        logs,
        "error",
        r"depth.csv: column `depth_m` has a NaN",
    ),
    # logs: physically impossible values
    C(
        "depth 1e6 m",
        set_cell("depth.csv", "depth_m", 9, "1e6"),
        logs,
        "error",
        r"depth.csv: column `depth_m` = 1e\+06 at data row 9 .*pool depth 5 m",
    ),
    C(
        "depth deeper than the pool",
        set_cell("depth.csv", "depth_m", 9, "5.2"),
        logs_fast,
        "error",
        r"depth.csv.*`depth_m` = 5.2 .*between -0.05 m and the pool depth",
    ),
    C(
        "depth above the water",
        set_cell("depth.csv", "depth_m", 2, "-0.4"),
        logs,
        "error",
        r"depth.csv.*`depth_m` = -0.4 at data row 2",
    ),
    C("depth a little above (sensor offset)", set_cell("depth.csv", "depth_m", 2, "-0.03"), logs, "ok", None),
    C(
        "roll in degrees",
        set_column("imu.csv", "roll_rad", lambda k: "12.0"),
        logs,
        "error",
        r"imu.csv: column `roll_rad` = 12 at data row 1 .*degrees written as radians",
    ),
    C(
        "pitch beyond -pi/2",
        set_cell("imu.csv", "pitch_rad", 6, "-1.6"),
        logs,
        "error",
        r"`pitch_rad` = -1.6 at data row 6",
    ),
    C("yaw beyond pi (yaw is free)", set_cell("imu.csv", "yaw_rad", 6, "4.0"), logs, "ok", None),
    C(
        "true/false depth column",
        set_column("depth.csv", "depth_m", lambda k: "True"),
        logs,
        "error",
        r"depth.csv: column `depth_m` must be numeric, got true/false",
    ),
    C(
        "text in depth column",
        set_cell("depth.csv", "depth_m", 3, "deep"),
        logs,
        "error",
        r"depth.csv: column `depth_m` must be numeric",
    ),
    C(
        "voltages outside the maps",
        set_column("thrusters.csv", "h2_V", lambda k: "9.0" if k <= 5 else "0.5"),
        voltages,
        "warning",
        r"voltage-outside-map: .*thrusters.csv: 25.0% of the 20 samples .*h2_V 25.0% \(map -5 .. 5 V\)",
    ),
    C("voltages inside the maps", nothing, voltages, "ok", None),
    # experiment.toml: unknown keys warned with the closest known one; documented extensions silent
    C(
        "[video] start (typo of start_s)",
        toml_sub("start_s = 0.0", "start = 0.0"),
        experiment,
        "warning",
        r"unknown-key: .*unknown key `video.start` .*did you mean `video.start_s`\?",
    ),
    C(
        "[pool] refractive",
        toml_sub("depth_m = 5.0", "depth_m = 5.0\nrefractive = 1.34"),
        experiment,
        "warning",
        r"`pool.refractive` .*did you mean `pool.refractive_index`",
    ),
    C(
        "[vidoe] table",
        toml_add('[vidoe]\nfile = "v.mkv"'),
        experiment,
        "warning",
        r"top-level key `vidoe` .*did you mean \[video\]",
    ),
    C(
        "top-level key",
        lambda run: (run / "experiment.toml").write_text('nmae = "x"\n' + EXPERIMENT),
        experiment,
        "warning",
        r"top-level key `nmae`",
    ),
    C(
        "point key typo",
        toml_sub(
            "{ pixel = [159.5, 52.3], pool = [0.0, 0.0] }",
            "{ pixel = [159.5, 52.3], pool = [0.0, 0.0], pol = 1 }",
        ),
        experiment,
        "warning",
        r"`camera.points\[0\].pol` .*did you mean `camera.points\[0\].pool`",
    ),
    C(
        "[synth] and [fusion] extensions",
        toml_add("[synth]\nseed = 3\n[fusion]\ngate_sigma = 4.0"),
        experiment,
        "ok",
        None,
    ),
    # experiment.toml: booleans and strings are not numbers
    C(
        "pool.length_m = true",
        toml_sub("length_m = 25.0", "length_m = true"),
        experiment,
        "error",
        r"experiment.toml: key `pool.length_m` must be a finite number, got True",
    ),
    C(
        'pool.width_m = "16"',
        toml_sub("width_m = 16.0", 'width_m = "16"'),
        experiment,
        "error",
        r"key `pool.width_m` must be a finite number, got '16'",
    ),
    C(
        "video.fps = true",
        toml_sub("fps = 30.0", "fps = true"),
        experiment,
        "error",
        r"key `video.fps` must be a finite number",
    ),
    C(
        "position_m with a bool",
        toml_sub("[12.5, 8.0, 10.0]", "[12.5, true, 10.0]"),
        experiment,
        "error",
        r"key `camera.position_m` must be an array of numbers of shape \(3,\), got True",
    ),
    C(
        "pixel as strings",
        toml_sub("pixel = [159.5, 52.3]", 'pixel = ["159.5", "52.3"]'),
        experiment,
        "error",
        r"key `camera.points\[0\].pixel` must be an array of numbers",
    ),
    C(
        "plan_start_s = nan",
        toml_sub('name = "bad-input"', 'name = "bad-input"\nplan_start_s = nan'),
        experiment,
        "error",
        r"key `run.plan_start_s` must be a finite number",
    ),
    # experiment.toml: paths stay in the run folder or the day folder above it
    C(
        "video.file escapes the run",
        toml_sub('file = "video.mkv"', 'file = "../../../../etc/passwd"'),
        experiment,
        "error",
        r"key `video.file` names '../../../../etc/passwd', which is outside the run folder and its parent folder",
    ),
    C(
        "logs.imu absolute elsewhere",
        toml_sub('imu = "imu.csv"', 'imu = "/etc/hostname"'),
        experiment,
        "error",
        r"key `logs.imu` .*outside the run folder",
    ),
    C(
        "params in the day folder",
        lambda run: (
            shutil.copy(default_params_path(), run.parent / "p.toml"),
            toml_sub('name = "bad-input"', 'name = "bad-input"\nparams = "../p.toml"')(run),
        ),
        params,
        "ok",
        None,
    ),
    C(
        "params two folders up",
        lambda run: (
            shutil.copy(default_params_path(), run.parent.parent / "p.toml"),
            toml_sub('name = "bad-input"', 'name = "bad-input"\nparams = "../../p.toml"')(run),
        ),
        params,
        "error",
        r"key `run.params` names '../../p.toml', which is outside",
    ),
    C(
        "derived/ is a file",
        lambda run: (shutil.rmtree(run / "derived"), (run / "derived").write_text("x")),
        derived,
        "error",
        r"derived is a file, not a folder",
    ),
    # params.toml: booleans and strings are not numbers
    C(
        "m_kg = true",
        params_file(_sub_key("m_kg", "true")),
        params,
        "error",
        r"p.toml: key `m_kg` must be a number \[kg\], got True",
    ),
    C(
        'm_kg = "30"',
        params_file(_sub_key("m_kg", '"30"')),
        params,
        "error",
        r"p.toml: key `m_kg` must be a number \[kg\], got '30'",
    ),
    C(
        "drag_lin with a string",
        params_file(_sub_key("drag_lin", '[-1.0, "a", -1.0]')),
        params,
        "error",
        r"key `drag_lin` must be an array of numbers of shape \(3,\) .*got 'a'",
    ),
    C(
        "volts with a bool",
        params_file(lambda t: re.sub(r"volts = \[[^\]]*?(-?\d+\.\d+)", r"volts = [true", t, count=1)),
        params,
        "error",
        r"`thrusters.h1.volts` must be a list of numbers, got True",
    ),
    # plan.json: one clear line for every mis-typed key
    C(
        '"solver": 5',
        plan_set(solver=5),
        plan,
        "error",
        r"plan.json: key `solver` must be a JSON object \(\{\"wall_s\"",
    ),
    C(
        '"switches": [1]',
        plan_set(switches=[1]),
        plan,
        "error",
        r"plan.json: key `switches` must be a whole number >= 0 .*got \[1\]",
    ),
    C(
        '"switches": "two"',
        plan_set(switches="two"),
        plan,
        "error",
        r"plan.json: key `switches` must be a whole number .*got 'two'",
    ),
    C('"switches": true', plan_set(switches=True), plan, "error", r"key `switches` must be a whole number"),
    C(
        '"params": "table2"',
        plan_set(params="table2"),
        plan,
        "error",
        r"plan.json: key `params` must be a JSON object \(\{\"source\": \"table2\"",
    ),
    C('"ramp_s": true', plan_set(ramp_s=True), plan, "error", r"key `ramp_s` must be a number >= 0"),
    C(
        "start with a string",
        plan_set(start=[0.0] * 11 + ["0"]),
        plan,
        "error",
        r"key `start` must be a list of 12 numbers",
    ),
    C(
        '"final_time_s": "4"',
        plan_set(final_time_s="4"),
        plan,
        "error",
        r"key `final_time_s` must be a number",
    ),
    C(
        "control outside the box",
        plan_set(arcs=[{"duration_s": 4.0, "control": [0, 0, 30.0, 0, 0, 0]}]),
        plan,
        "error",
        r"plan.json: `arcs\[0\].control\[2\]` = 30 is outside the control box \[-5, 25\]",
    ),
    C(
        "unknown plan key",
        plan_set(finaltime=4.0),
        plan,
        "warning",
        r"unknown key `finaltime` .*did you mean `final_time_s`",
    ),
    C(
        "unknown arc key",
        plan_set(arcs=[{"duration_s": 4.0, "control": [1, 0, 0, 0, 0, 0], "ramp": 1}]),
        plan,
        "warning",
        r"`arcs\[0\].ramp`",
    ),
    C(
        "BOM in plan.json",
        lambda run: (run / "plan.json").write_bytes(b"\xef\xbb\xbf" + (run / "plan.json").read_bytes()),
        plan,
        "ok",
        None,
    ),
    C(
        "latin-1 plan.json",
        lambda run: (run / "plan.json").write_bytes(
            (run / "plan.json").read_text().replace("stpp", "stpp\xe9").encode("latin-1")
        ),
        plan,
        "error",
        r"plan file .*plan.json' is not UTF-8 text",
    ),
    # camera geometry, checked before decoding
    C(
        "mirrored pool frame",
        mirrored,
        homography,
        "error",
        r"mirrored \(a left-handed pool frame\).*x runs along the pool's length and y across",
    ),
    C("right-handed pool frame", nothing, homography, "ok", None),
    C(
        "pixel and pool swapped",
        swapped,
        geometry((1280, 720)),
        "error",
        r"`pixel` and `pool` values look swapped",
    ),
    C(
        "pool point far outside",
        toml_sub("pool = [25.0, 16.0]", "pool = [250.0, 16.0]"),
        geometry((1280, 720)),
        "error",
        r"points\[2\].pool = \[250.0, 16.0\] lies more than 3 m outside the 25 x 16 m pool",
    ),
    C(
        "pixels outside the frame",
        toml_sub("pixel = [1119.5, 666.7]", "pixel = [1119.5, 766.7]"),
        geometry((1280, 720)),
        "error",
        r"points\[2\].pixel = \[1119.5, 766.7\] is outside the video's 1280x720 frame",
    ),
    C(
        "half-size re-encode",
        nothing,
        geometry((640, 360)),
        "error",
        r"outside the video's 640x360 frame \(all of them fit a frame twice as large",
    ),
    C(
        "lens measured at another size",
        lens_beside((1280, 720)),
        geometry((640, 360)),
        "error",
        r"lens.toml' was measured on 1280x720 frames but the video's are 640x360 \(the video is 0.5 times",
    ),
    C("lens and video agree", lens_beside((1280, 720)), geometry((1280, 720)), "ok", None),
    # options: ranges checked when the command line is parsed
    C(
        "odin fit --window -5",
        nothing,
        cli("fit", "RUN", "--window", "-5"),
        "error",
        r"odin fit: error: argument --window: must be a number in \[2, 600\] s, got -5",
    ),
    C(
        "odin fuse --rate 1e6",
        nothing,
        cli("fuse", "RUN", "--rate", "1e6"),
        "error",
        r"argument --rate: must be a number in \(0, 1000\] Hz, got 1e6",
    ),
    C(
        "odin track --video-start nan",
        nothing,
        cli("track", "RUN", "--video-start", "nan"),
        "error",
        r"argument --video-start: must be a finite number, got 'nan'",
    ),
    C(
        "odin replan --starts 0",
        nothing,
        cli("replan", "RUN", "--starts", "0"),
        "error",
        r"argument --starts: must be a whole number in \[1, 1000\]",
    ),
    C(
        "odin replan --radius 0",
        nothing,
        cli("replan", "RUN", "--monte-carlo", "10", "--radius", "0"),
        "error",
        r"argument --radius: must be a number in \(0, 100\] m",
    ),
    C(
        "odin compare --plan-start inf",
        nothing,
        cli("compare", "RUN", "--plan-start", "inf"),
        "error",
        r"argument --plan-start: must be a finite number, got 'inf'",
    ),
    C(
        "odin demo --starts -3",
        nothing,
        cli("demo", "RUN/demo", "--starts", "-3"),
        "error",
        r"argument --starts: must be a whole number in \[1, 1000\]",
    ),
    C(
        "odin track --parallel 0",
        nothing,
        cli("track", "RUN", "--parallel", "0"),
        "error",
        r"argument --parallel: must be a whole number in \[1, 64\]",
    ),
    C(
        "odin synth --fps 0",
        nothing,
        cli("synth", "RUN/new", "--fps", "0"),
        "error",
        r"argument --fps: must be a number in \[1, 240\]",
    ),
    C(
        "odin synth --seed -1",
        nothing,
        cli("synth", "RUN/new", "--seed", "-1"),
        "error",
        r"argument --seed: must be a whole number in \[0, 4294967295\]",
    ),
    C(
        "odin plan --switches 99",
        nothing,
        cli("plan", "--target", "1", "0", "0", "0", "0", "0", "--switches", "99"),
        "error",
        r"argument --switches: must be a whole number in \[0, 12\]",
    ),
    C(
        "odin plan --ramp inf",
        nothing,
        cli("plan", "--target", "1", "0", "0", "0", "0", "0", "--ramp", "inf"),
        "error",
        r"argument --ramp: must be a finite number",
    ),
    C(
        "odin lens --max-views 3",
        nothing,
        cli("lens", "RUN/video.mkv", "--board", "checkerboard:9x6:25", "--max-views", "3"),
        "error",
        r"argument --max-views: must be a whole number in \[8, 1000\]",
    ),
    C(
        "odin calibrate --port 70000",
        nothing,
        cli("calibrate", "RUN", "--port", "70000"),
        "error",
        r"argument --port: must be a whole number in \[0, 65535\]",
    ),
    C(
        "odin export-fmu --step 0",
        nothing,
        cli("export-fmu", "--out", "RUN/x.fmu", "--step", "0"),
        "error",
        r"argument --step: must be a number in \[1e-05, 1\] s",
    ),
    C(
        "odin bench --nodes 1",
        nothing,
        cli("bench", "table1", "--nodes", "1"),
        "error",
        r"argument --nodes: must be a whole number in \[10, 100000\]",
    ),
    C(
        "odin simulate: control outside the box",
        plan_set(arcs=[{"duration_s": 4.0, "control": [9.0, 0, 0, 0, 0, 0]}]),
        cli("simulate", "RUN/plan.json"),
        "error",
        r"odin simulate: error: .*plan.json: `arcs\[0\].control\[0\]` = 9 is outside the control box \[-8, 8\]",
    ),
]

OUTCOMES = collections.Counter()


def outcome(call, run):
    """(kind, text) of `call(run)`: ("error", message), ("warning", "code: message" lines), ("ok", ""),
    or ("traceback", the exception) for any exception but ValueError."""
    try:
        warnings = call(run)
    except ValueError as exc:
        return "error", str(exc)
    except Exception as exc:  # noqa: BLE001 (counted as a traceback, the failure this file looks for)
        return "traceback", f"{type(exc).__name__}: {exc}"
    if warnings:
        return "warning", "\n".join(f"{w['code']}: {w['message']}" for w in warnings)
    return "ok", ""


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_case(case, tmp_path):
    """Each malformed input gets its documented outcome; a bad input accepted without a word is
    "silent"."""
    run = make_run(tmp_path)
    case.edit(run)
    before = sorted(p.relative_to(run) for p in run.rglob("*")) if (run / "derived").is_dir() else None
    kind, text = outcome(case.call, run)
    if kind == "ok" and case.kind != "ok":
        kind = "silent"
    OUTCOMES[kind] += 1
    OUTCOMES["tried"] += 1
    assert kind == case.kind, f"{case.name}: expected {case.kind}, got {kind}: {text}"
    if case.match:
        assert re.search(case.match, text), f"{case.name}: {text!r} does not match {case.match!r}"
    if kind == "error":
        assert "\n" not in text, f"{case.name}: the message is not one line: {text!r}"
    if before is not None:  # nothing written (no output, no temporary file)
        assert sorted(p.relative_to(run) for p in run.rglob("*")) == before


def test_epoch_clock_survives_csv_round_trip(tmp_path):
    """Unix-epoch times (t_s ~ 1.7e9 s) keep every digit through write_csv and read_log_csv, on both the
    pandas and the pandas-free path, whatever the float format; the reference is the input itself."""
    import pandas as pd

    t = 1.7e9 + np.cumsum(np.full(50, 1 / 30.0)) + 1e-6 * np.arange(50)
    cols = {"t_s": t, "x_m": np.linspace(0, 1, 50)}
    for fmt in (None, "%.9g"):
        write_csv(cols, tmp_path / "fast.csv", float_format=fmt)
        write_csv(pd.DataFrame(cols), tmp_path / "ref.csv", float_format=fmt)
        assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "ref.csv").read_bytes()
        for as_frame in (True, False):
            back = read_log_csv(tmp_path / "fast.csv", ("t_s", "x_m"), as_frame=as_frame)
            np.testing.assert_array_equal(np.asarray(back["t_s"]), t)


def test_epoch_clock_through_the_fusion(tmp_path):
    """The fusion of a run whose clock is shifted by 1.7e9 s (a Unix-epoch vehicle clock), written and read
    back as a run folder, equals the fusion of the same run at t = 0, shifted: the reference is the
    unshifted run. Times come back to the microsecond."""
    from odin_id.fusion import fuse

    t = np.arange(0.0, 12.0, 1 / 30.0)
    ti = np.arange(0.0, 12.0, 0.01) + 0.004
    x, y, z = 5 + 0.1 * t, 4 + 0.05 * np.sin(t), 1.0 + 0.02 * t
    track = {c: np.full(t.size, np.nan) for c in TRACK_COLUMNS}
    track.update(t_s=t, frame=np.arange(t.size), x_m=x, y_m=y, heading_rad=np.full(t.size, 0.2))
    track.update(
        confidence=np.full(t.size, 0.95), lost=np.zeros(t.size, int), heading_confidence=np.ones(t.size)
    )
    imu = {
        "t_s": ti,
        "roll_rad": 0.01 * np.sin(ti),
        "pitch_rad": np.full(ti.size, 0.02),
        "yaw_rad": np.full(ti.size, 0.2),
    }
    depth = {"t_s": ti + 0.007, "depth_m": np.interp(ti + 0.007, t, z)}
    out = {}
    for shift in (0.0, 1.7e9):
        run = tmp_path / f"r{shift:g}"
        (run / "derived").mkdir(parents=True)
        for name, table in (("derived/track.csv", track), ("imu.csv", imu), ("depth.csv", depth)):
            write_csv(dict(table, t_s=table["t_s"] + shift), run / name)
        (run / "experiment.toml").write_text(
            EXPERIMENT.split("[video]")[0] + "[pool]" + EXPERIMENT.split("[pool]")[1]
        )
        (run / "thrusters.csv").write_text("t_s," + ",".join(THRUSTERS) + "\n" + f"{shift},0,0,0,0,0,0,0,0\n")
        exp = read_experiment(run)
        tr = read_log_csv(run / "derived" / "track.csv", ("t_s", "x_m", "y_m"), allow_nan=True)
        np.testing.assert_allclose(tr["t_s"].to_numpy() - shift, t, rtol=0, atol=1e-6)
        out[shift] = fuse(tr, read_depth(exp), read_imu(exp)).state
    a, b = out[0.0], out[1.7e9]
    assert len(a) == len(b)
    np.testing.assert_allclose(b["t_s"].to_numpy() - 1.7e9, a["t_s"].to_numpy(), rtol=0, atol=1e-6)
    for c in ("x_m", "y_m", "z_m", "roll_rad", "u_mps"):
        np.testing.assert_allclose(b[c].to_numpy(), a[c].to_numpy(), rtol=0, atol=1e-4, err_msg=c)


def test_fit_start_not_finite_names_the_runs():
    """The fit's first residuals being non-finite names the runs and what to check (a stand-in problem
    whose residuals are NaN: the message, not the fit, is under test)."""
    from types import SimpleNamespace

    from odin_id.identification.fit import levenberg_marquardt

    class Problem:
        sh = [SimpleNamespace(name="excite1"), SimpleNamespace(name="excite2")]

        def residuals(self, z, theta, jac=False):
            return np.array([1.0, math.nan, 2.0]), None

    with pytest.raises(RuntimeError, match=r"not finite \(1 of 3, runs excite1, excite2\).*odin fuse"):
        levenberg_marquardt(Problem(), np.zeros(2), np.zeros(2))


def test_corrupt_packet_names_file_frame_and_rest(tmp_path):
    """A video with garbage in the middle (bytes overwritten in the file, independent of the reader) stops
    with one error naming the file, the last frame decoded and its time, and that the rest was not read."""
    import av

    from odin_id.video.frames import VideoFrames

    path = tmp_path / "v.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=30)
        s.width, s.height, s.pix_fmt = 96, 64, "yuv420p"
        rng = np.random.default_rng(0)
        for _ in range(60):
            img = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    data = bytearray(path.read_bytes())
    n = len(data)
    data[n // 2 : n // 2 + 3000] = np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    frames = VideoFrames(path)
    with pytest.raises(ValueError) as exc:
        for _ in frames:
            pass
    msg = str(exc.value)
    assert re.search(
        r"v.mp4': a corrupt or unreadable packet after frame (\d+), at [\d.]+ s of the video; "
        r"decoding stopped and the rest of the video was not read",
        msg,
    ), msg
    k = int(re.search(r"after frame (\d+)", msg).group(1))
    assert 0 < k < 60 and frames.frames_read == k + 1


def test_zz_counts(capsys):
    """Print the counts of cases tried and of each outcome (`pytest -s`); every case ran."""
    if OUTCOMES["tried"] != len(CASES):
        pytest.skip("run the whole file to count the cases")
    with capsys.disabled():
        print(
            f"\nbad-input cases: {OUTCOMES['tried']} tried, {OUTCOMES['error']} clear errors, "
            f"{OUTCOMES['warning']} warnings, {OUTCOMES['ok']} accepted (legal), "
            f"{OUTCOMES['traceback']} tracebacks, {OUTCOMES['silent']} silent"
        )
    assert OUTCOMES["traceback"] == OUTCOMES["silent"] == 0
