"""Property-based tests (hypothesis) of every log reader and schema loader on malformed input.

Generated tables and documents: random columns (missing, extra, repeated, reordered), cell types (text,
booleans, empty), non-finite values (nan, inf, 1e400), time orders (sorted, reversed, repeated), encodings
(UTF-8, UTF-8 with BOM, latin-1) and line endings (LF, CRLF). The properties, from the data contract
(docs/formats.md), not from the code: a reader either raises ValueError with a message naming the file,
or returns data that meets the contract (every required value finite, time in order, depth and tilt
physically possible, the schema's numbers numbers and in range). Anything else (another exception, a
non-finite or out-of-range value accepted) fails.

Deterministic in CI: ``derandomize=True`` (examples from a fixed seed), modest max_examples, no deadline.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odin_id.lensfile import read_lens
from odin_id.measurements import TRACK_REQUIRED_COLUMNS
from odin_id.params import default_params_path, load_params
from odin_id.planning.plan import read_plan
from odin_id.runs import (
    DEPTH_COLUMNS,
    IMU_COLUMNS,
    MAX_TILT_RAD,
    MIN_DEPTH_M,
    THRUSTER_COLUMNS,
    TRUTH_COLUMNS,
    read_depth,
    read_experiment,
    read_imu,
    read_log_csv,
    read_thrusters,
    read_truth,
)

SETTINGS = settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
POOL_DEPTH_M = 5.0
EXPERIMENT = {
    "run": {"name": "prop"},
    "pool": {"length_m": 25.0, "width_m": 16.0, "depth_m": POOL_DEPTH_M},
    "logs": {"imu": "imu.csv", "depth": "depth.csv", "thrusters": "thrusters.csv"},
}

# -- CSV tables ----------------------------------------------------------------------------------------

CELL = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "Infinity", "1e400", "-1e400"]),
    st.sampled_from(["", "abc", "True", "false", "é", " 1.5 "]),
    st.floats(-10, 10, allow_nan=False).map(repr),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-3, 3).map(str),
)


@st.composite
def csv_tables(draw, required):
    """(text, encoding) of a CSV table around the `required` columns: half the tables are valid but for
    one cell of a required column (so each kind of defect meets the reader alone), the others have
    random defects anywhere (missing columns, time orders, several bad cells)."""
    one = draw(st.booleans())
    names = [c for c in required if one or draw(st.floats(0, 1)) < 0.92]
    names += draw(st.lists(st.sampled_from(["note", "t_s", "extra_é", "depth_m", ""]), max_size=2))
    names = draw(st.permutations(names)) if names else ["x"]
    n = draw(st.integers(1, 7))
    order = "sorted" if one else draw(st.sampled_from(["sorted", "reversed", "repeated", "random"]))
    t = np.cumsum(draw(st.lists(st.floats(0.001, 1.0), min_size=n, max_size=n)))
    if order == "reversed":
        t = t[::-1]
    elif order == "repeated" and n > 1:
        t[1] = t[0]
    elif order == "random":
        t = np.array(draw(st.lists(st.floats(-5, 5), min_size=n, max_size=n)))
    # most tables have one or two defects among valid cells, so each defect meets the reader alone
    p_bad = 0.0 if one else draw(st.sampled_from([0.0, 0.04, 0.1, 0.3]))
    rows = []
    for k in range(n):
        cells = []
        for c in names:
            good = draw(st.floats(0, 1)) >= p_bad
            if c == "t_s" and good:
                cells.append(repr(float(t[k])))
            elif good:
                cells.append(repr(draw(st.floats(-1.0, 1.0))))
            else:
                cells.append(draw(CELL))
        rows.append(cells)
    if one:
        k, c = draw(st.integers(0, n - 1)), names.index(draw(st.sampled_from(list(required))))
        rows[k][c] = draw(CELL)
    rows = [",".join(r) for r in rows]
    if n > 1 and draw(st.booleans()):  # a duplicated line
        rows.insert(1, rows[0])
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    text = eol.join([",".join(names)] + rows) + draw(st.sampled_from([eol, "", eol + eol]))
    enc = draw(st.sampled_from(["utf-8", "utf-8-sig", "latin-1"]))
    return text, enc


def _write(path, text, enc):
    path.write_bytes(text.encode(enc, errors="replace"))


def _run(tmp_path):
    run = tmp_path / "day" / "run"
    run.mkdir(parents=True, exist_ok=True)
    (run / "experiment.toml").write_text(tomli_w.dumps(EXPERIMENT))
    for name, cols in (
        ("imu.csv", IMU_COLUMNS),
        ("depth.csv", DEPTH_COLUMNS),
        ("thrusters.csv", THRUSTER_COLUMNS),
    ):
        (run / name).write_text(",".join(cols) + "\n" + ",".join(["0.5"] * len(cols)) + "\n")
    return run


def _meets_contract(log, columns, allow_nan=False, strictly=True):
    """The data a reader returned meets the column contract: every required column there, numeric,
    finite (NaN only where allowed), time in order."""
    for c in columns:
        a = np.asarray(log[c])
        assert a.dtype.kind in "fiu", (c, a.dtype)
        a = a.astype(float)
        assert not np.any(np.isinf(a)), c
        assert allow_nan or not np.any(np.isnan(a)), c
    dt = np.diff(np.asarray(log["t_s"], float))
    assert np.all(dt > 0) if strictly else np.all(dt >= 0)


def _names_file(exc, path):
    assert Path(path).name in str(exc), f"the message does not name {Path(path).name}: {exc}"
    assert "\n" not in str(exc).strip()


READERS = {
    "imu": (read_imu, "imu.csv", IMU_COLUMNS),
    "depth": (read_depth, "depth.csv", DEPTH_COLUMNS),
    "thrusters": (read_thrusters, "thrusters.csv", THRUSTER_COLUMNS),
}


@pytest.mark.parametrize("as_frame", [True, False], ids=["pandas", "fast"])
@pytest.mark.parametrize("which", list(READERS))
def test_run_log_readers(which, as_frame, tmp_path):
    """read_imu / read_depth / read_thrusters: ValueError naming the log, or data meeting the contract
    and the physics (depth within [-0.05 m, pool depth], roll and pitch within +-pi/2)."""
    reader, name, columns = READERS[which]
    run = _run(tmp_path)

    @SETTINGS
    @given(csv_tables(columns))
    def prop(table):
        _write(run / name, *table)
        try:
            log = reader(run, as_frame=as_frame)
        except ValueError as exc:
            _names_file(exc, name)
            return
        _meets_contract(log, columns)
        if which == "depth":
            d = np.asarray(log["depth_m"], float)
            assert np.all((d >= MIN_DEPTH_M) & (d <= POOL_DEPTH_M))
        if which == "imu":
            for c in ("roll_rad", "pitch_rad"):
                assert np.all(np.abs(np.asarray(log[c], float)) <= MAX_TILT_RAD)

    prop()


@pytest.mark.parametrize(
    "name, columns, allow_nan",
    [("track.csv", TRACK_REQUIRED_COLUMNS, True), ("truth.csv", TRUTH_COLUMNS[:4], False)],
)
def test_track_and_truth_readers(name, columns, allow_nan, tmp_path):
    """The track.csv reader (read_log_csv with NaN allowed, as the fusion and the fit read it) and
    read_truth: ValueError naming the file, or finite data in time order."""
    run = _run(tmp_path)

    @SETTINGS
    @given(csv_tables(columns))
    def prop(table):
        text, enc = table
        if name == "truth.csv":  # the other truth columns, valid, so the table's own columns decide
            lines = text.replace("\r\n", "\n").split("\n")
            rest = TRUTH_COLUMNS[4:]
            lines = [lines[0] + "," + ",".join(rest)] + [
                ln + "," + ",".join(["0.0"] * len(rest)) if ln else ln for ln in lines[1:]
            ]
            text = "\n".join(lines)
        _write(run / name, text, enc)
        try:
            if name == "truth.csv":
                log = read_truth(run)
                columns_ = TRUTH_COLUMNS
            else:
                log = read_log_csv(run / name, columns, allow_nan=allow_nan)
                columns_ = columns
        except ValueError as exc:
            _names_file(exc, name)
            return
        _meets_contract(log, columns_ if name == "truth.csv" else ("t_s",), allow_nan=allow_nan)
        if allow_nan:
            for c in columns:
                assert not np.any(np.isinf(np.asarray(log[c], float)))

    prop()


# -- schema documents ----------------------------------------------------------------------------------

BAD_VALUE = st.one_of(
    st.booleans(),
    st.sampled_from(["", "5", "1.5", "abc", "../../../../etc/passwd", "/etc/hostname"]),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -1.0, 0, 7]),
    st.lists(st.one_of(st.floats(-2, 2), st.booleans(), st.text(max_size=2)), max_size=4),
    st.dictionaries(st.sampled_from(["a", "source"]), st.integers(0, 3), max_size=2),
)


def _leaves(d, prefix=()):
    """(path, value) of every leaf of a nested dict/list document."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, prefix + (k,))
    elif isinstance(d, list) and d and isinstance(d[0], (dict, list)):
        for i, v in enumerate(d):
            yield from _leaves(v, prefix + (i,))
    else:
        yield prefix, d


def _get(d, path):
    for k in path:
        d = d[k]
    return d


def _set(d, path, value):
    for k in path[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[path[-1]]
    else:
        d[path[-1]] = value


_DELETE = object()


@st.composite
def mutated(draw, base):
    """(document, (path, value)): `base` with up to two leaves replaced by bad values, deleted, or an
    unknown key added."""
    doc = json.loads(json.dumps(base))
    leaves = list(_leaves(doc))
    changes = []
    for _ in range(draw(st.integers(1, 2))):
        path, _ = draw(st.sampled_from(leaves))
        kind = draw(st.sampled_from(["value", "value", "value", "delete", "unknown"]))
        try:
            if kind == "delete":
                _set(doc, path, _DELETE)
            elif kind == "unknown":
                _set(doc, path[:-1] + (str(path[-1]) + "x",), draw(BAD_VALUE))
            else:
                v = draw(BAD_VALUE)
                old = _get(doc, path)
                if isinstance(old, list) and old and draw(st.booleans()):  # one element of a list
                    path = path + (draw(st.integers(0, len(old) - 1)),)
                    if isinstance(_get(doc, path), list):
                        path = path + (0,)
                _set(doc, path, v)
                changes.append((path, v))
        except (KeyError, IndexError, TypeError):  # an earlier change removed the parent
            pass
    return doc, changes


def _not_a_number(v):
    if isinstance(v, list):
        return any(_not_a_number(x) for x in v)
    return isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)


ENCODINGS = st.sampled_from(["utf-8", "utf-8-sig", "crlf"])


def _encode(text, enc):
    if enc == "crlf":
        return text.replace("\n", "\r\n").encode()
    return text.encode(enc)


def _toml(doc):
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):  # a mutation TOML cannot hold (mixed arrays are fine in TOML 1.0)
        return None


def test_experiment_loader(tmp_path):
    """read_experiment: ValueError naming experiment.toml, or an Experiment whose numbers are finite and
    in range, whose files lie in the run or day folder, and that did not take a non-number for a number."""
    run = _run(tmp_path)
    (run / "video.mkv").write_bytes(b"x")
    base = dict(
        EXPERIMENT,
        video={"file": "video.mkv", "fps": 30.0, "start_s": 1.5},
        camera={
            "position_m": [12.5, 8.0, 10.0],
            "points": [
                {"pixel": [float(10 * i), float(7 * i * i)], "pool": [float(i), float(i % 2)]}
                for i in range(4)
            ],
        },
    )
    numeric = {("pool", k) for k in ("length_m", "width_m", "depth_m")} | {
        ("video", "fps"),
        ("video", "start_s"),
        ("run", "plan_start_s"),
    }

    @SETTINGS
    @given(mutated(base), ENCODINGS)
    def prop(mut, enc):
        doc, changes = mut
        text = _toml(doc)
        if text is None:
            return
        (run / "experiment.toml").write_bytes(_encode(text, enc))
        try:
            exp = read_experiment(run)
        except ValueError as exc:
            _names_file(exc, "experiment.toml")
            return
        for path, v in changes:
            if tuple(path[:2]) in numeric or (path[0] == "camera" and "lens" not in path):
                assert not _not_a_number(v), f"{path} = {v!r} accepted"
        p = exp.pool
        assert all(math.isfinite(x) and x > 0 for x in (p.length_m, p.width_m, p.depth_m))
        assert p.refractive_index >= 1
        assert exp.video_fps is None or (math.isfinite(exp.video_fps) and exp.video_fps > 0)
        assert exp.video_start_s is None or math.isfinite(exp.video_start_s)
        if exp.camera is not None:
            for a in (exp.camera.points_pixel, exp.camera.points_pool, exp.camera.position_m):
                assert a is None or np.all(np.isfinite(a))
        day = run.parent.resolve()
        for f in [exp.video_path, exp.params_path, exp.plan_path, *exp.log_paths.values()]:
            assert f is None or Path(f).resolve().is_relative_to(day)

    prop()


def test_params_loader(tmp_path):
    """load_params: ValueError naming the file, or parameters with every value finite; a bool or a string
    where a number belongs is never read as one."""
    base = tomllib.loads(Path(default_params_path()).read_text())
    path = tmp_path / "p.toml"

    @SETTINGS
    @given(mutated(base), ENCODINGS)
    def prop(mut, enc):
        doc, changes = mut
        text = _toml(doc)
        if text is None:
            return
        path.write_bytes(_encode(text, enc))
        try:
            p = load_params(path)
        except ValueError as exc:
            _names_file(exc, "p.toml")
            return
        for key, v in changes:
            if key[0] not in ("name", "description", "fit"):
                assert not _not_a_number(v), f"{key} = {v!r} accepted"
        assert np.all(np.isfinite(p.to_vector()))
        assert all(np.all(np.isfinite(n)) for n in p.thruster_newtons)

    prop()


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
    "check": {"integrator": "DOP853"},
}


def test_plan_loader(tmp_path):
    """read_plan (with the vehicle's control box): ValueError naming plan.json, or a plan whose states,
    durations and controls are finite numbers, durations > 0, controls inside the box."""
    params = load_params()
    lo, hi = params.control_bounds
    path = tmp_path / "plan.json"

    @SETTINGS
    @given(mutated(PLAN), st.sampled_from(["utf-8", "utf-8-sig", "latin-1", "crlf"]))
    def prop(mut, enc):
        doc, changes = mut
        text = json.dumps(doc, ensure_ascii=False) + ("é" if enc == "latin-1" else "")
        path.write_bytes(_encode(text, enc) if enc != "latin-1" else text.encode("latin-1", errors="replace"))
        try:
            plan = read_plan(path, params)
        except ValueError as exc:
            _names_file(exc, "plan.json")
            return
        assert np.all(np.isfinite(plan.start)) and np.all(np.isfinite(plan.target))
        assert plan.switches is None or (isinstance(plan.switches, int) and plan.switches >= 0)
        assert (
            isinstance(plan.params, dict) and isinstance(plan.solver, dict) and isinstance(plan.check, dict)
        )
        assert math.isfinite(plan.ramp_s) and plan.ramp_s >= 0
        for a in plan.arcs:
            assert math.isfinite(a.duration_s) and a.duration_s > 0
            c = np.asarray(a.control)
            assert (
                np.all(np.isfinite(c))
                and np.all(c >= lo - 1e-6 * (hi - lo))
                and np.all(c <= hi + 1e-6 * (hi - lo))
            )
        for path_, v in changes:
            if path_[0] in ("start", "target", "ramp_s", "switches", "final_time_s") or path_[0] == "arcs":
                assert not _not_a_number(v), f"{path_} = {v!r} accepted"

    prop()


LENS = {
    "lens": {
        "model": "standard",
        "image_size": [1280, 720],
        "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 360.0], [0.0, 0.0, 1.0]],
        "distortion": [-0.1, 0.02, 0.0, 0.0, 0.0],
        "rms_px": 0.2,
        "views": 20,
    }
}


def test_lens_loader(tmp_path):
    """read_lens: ValueError naming the file, or a lens with finite intrinsics, positive focal lengths and
    a whole-pixel image size."""
    path = tmp_path / "lens.toml"

    @SETTINGS
    @given(mutated(LENS), ENCODINGS)
    def prop(mut, enc):
        doc, changes = mut
        text = _toml(doc)
        if text is None:
            return
        path.write_bytes(_encode(text, enc))
        try:
            lens = read_lens(path)
        except ValueError as exc:
            _names_file(exc, "lens.toml")
            return
        assert np.all(np.isfinite(lens.matrix)) and lens.matrix[0, 0] > 0 and lens.matrix[1, 1] > 0
        assert np.all(np.isfinite(lens.distortion))
        assert all(isinstance(s, int) and s >= 8 for s in lens.image_size)

    prop()


@pytest.mark.parametrize("loader", ["experiment", "params", "lens"])
def test_latin1_toml_names_the_file(loader, tmp_path):
    """A TOML file saved as latin-1 (a non-ASCII comment) is refused naming the file (never a bare codec
    error)."""
    run = _run(tmp_path)
    text = "# pool of the Université\n" + tomli_w.dumps(EXPERIMENT)
    path = {
        "experiment": run / "experiment.toml",
        "params": tmp_path / "p.toml",
        "lens": tmp_path / "l.toml",
    }[loader]
    path.write_bytes(text.encode("latin-1"))
    call = {
        "experiment": lambda: read_experiment(run),
        "params": lambda: load_params(path),
        "lens": lambda: read_lens(path),
    }
    with pytest.raises(ValueError) as exc:
        call[loader]()
    assert path.name in str(exc.value), str(exc.value)


def _number_paths(doc, prefix=()):
    """Paths of every number in `doc` (scalars and list elements, bools excluded)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _number_paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _number_paths(v, prefix + (i,))
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        yield prefix


NON_NUMBERS = [True, False, "1.5", "5"]


def _schemas(tmp_path):
    """name -> (valid document, file, write(doc), load()) of every schema loader."""
    run = _run(tmp_path)
    (run / "video.mkv").write_bytes(b"x")
    exp = dict(
        EXPERIMENT,
        run={"name": "prop", "plan_start_s": 2.0},
        video={"file": "video.mkv", "fps": 30.0, "start_s": 1.5},
        camera={
            "position_m": [12.5, 8.0, 10.0],
            "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 360.0], [0.0, 0.0, 1.0]],
            "distortion": [-0.1, 0.02, 0.0, 0.0, 0.0],
            "points": [
                {"pixel": [10.0 + 9 * i, 7.0 + i * i], "pool": [float(i), float(i % 2)]} for i in range(4)
            ],
        },
    )
    exp["pool"] = dict(EXPERIMENT["pool"], refractive_index=1.333)
    params = tomllib.loads(Path(default_params_path()).read_text())
    plan_path, params_path, lens_path = tmp_path / "plan.json", tmp_path / "p.toml", tmp_path / "lens.toml"
    return {
        "experiment": (
            exp,
            lambda d: (run / "experiment.toml").write_text(tomli_w.dumps(d)),
            lambda: read_experiment(run),
            "experiment.toml",
        ),
        "params": (
            params,
            lambda d: params_path.write_text(tomli_w.dumps(d)),
            lambda: load_params(params_path),
            "p.toml",
        ),
        "plan": (
            PLAN,
            lambda d: plan_path.write_text(json.dumps(d)),
            lambda: read_plan(plan_path),
            "plan.json",
        ),
        "lens": (
            LENS,
            lambda d: lens_path.write_text(tomli_w.dumps(d)),
            lambda: read_lens(lens_path),
            "lens.toml",
        ),
    }


@pytest.mark.parametrize("schema", ["experiment", "params", "plan", "lens"])
def test_no_non_number_is_read_as_a_number(schema, tmp_path):
    """Every number of a valid document, replaced in turn by true, false, "1.5" and "5", is refused with a
    ValueError naming the file: an exhaustive sweep (every number of the document, no sampling), where
    the random documents above only meet some of them."""
    doc, write, load, name = _schemas(tmp_path)[schema]
    write(doc)
    load()  # the unchanged document is valid
    paths = list(_number_paths(doc))
    assert len(paths) > 10
    accepted = []
    for path in paths:
        for v in NON_NUMBERS:
            d = json.loads(json.dumps(doc))
            _set(d, path, v)
            write(d)
            try:
                load()
            except ValueError as exc:
                _names_file(exc, name)
            else:
                accepted.append((path, v))
    assert not accepted, f"non-numbers read as numbers: {accepted[:5]}"
