"""[[vehicle.markings]] in experiment.toml (odin_id/runs.py): read as documented in docs/formats.md, the
default when absent, one clear error per malformed entry; and the body-frame marking geometry
(video/heading.py marking_mask) against points placed by hand on the unit sphere."""

import numpy as np
import pytest
from test_runs import make_run

from odin_id.runs import DEFAULT_MARKINGS, Marking, parse_markings, read_experiment
from odin_id.video.heading import marking_mask, marking_polarity, yaw_markings

PATCH_BAND = [
    {"kind": "patch", "polarity": "bright", "azimuth_deg": 0.0, "elevation_deg": 40.0, "extent_deg": 12.0},
    {"kind": "band", "polarity": "dark", "elevation_deg": 0.0, "extent_deg": 10.0},
]


def test_markings_read_from_experiment_toml(tmp_path):
    run = make_run(tmp_path, extra={"vehicle": {"markings": PATCH_BAND}})
    exp = read_experiment(run)
    assert exp.markings == (
        Marking("patch", "bright", 0.0, 40.0, 12.0),
        Marking("band", "dark", 0.0, 0.0, 10.0),
    )
    assert "vehicle" not in exp.extra
    assert not [w for w in exp.warnings if "vehicle" in w["message"]]


def test_markings_absent_are_none(tmp_path):
    exp = read_experiment(make_run(tmp_path))
    assert exp.markings is None
    assert DEFAULT_MARKINGS[0].kind == "stripe" and DEFAULT_MARKINGS[0].polarity == "dark"


@pytest.mark.parametrize(
    "entry, key",
    [
        ({"kind": "dot", "polarity": "dark"}, "vehicle.markings[0].kind"),
        ({"kind": "patch", "polarity": "grey"}, "vehicle.markings[0].polarity"),
        ({"kind": "patch", "polarity": "dark", "colour": "red"}, "unknown key `colour`"),
        ({"kind": "patch", "polarity": "dark", "elevation_deg": 120.0}, "vehicle.markings[0].elevation_deg"),
        ({"kind": "patch", "polarity": "dark", "extent_deg": 0.0}, "vehicle.markings[0].extent_deg"),
        ({"kind": "patch", "polarity": "dark", "azimuth_deg": "front"}, "vehicle.markings[0].azimuth_deg"),
    ],
)
def test_malformed_marking_names_the_key(tmp_path, entry, key):
    run = make_run(tmp_path, extra={"vehicle": {"markings": [entry]}})
    with pytest.raises(ValueError) as e:
        read_experiment(run)
    msg = str(e.value)
    assert key in msg and "experiment.toml" in msg and "\n" not in msg


def test_markings_must_be_an_array_of_tables():
    with pytest.raises(ValueError, match=r"vehicle.markings: must be a non-empty array"):
        parse_markings({"kind": "patch"})


def test_marking_geometry_on_hand_placed_points():
    """A point at the patch centre, one just inside and one just outside its radius; a band point and one
    above it; the stripe's top, a point along it and one beside it."""

    def at(az, el):
        az, el = np.radians(az), np.radians(el)
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])

    patch = (Marking("patch", "bright", 30.0, 40.0, 12.0),)
    pts = np.array([at(30, 40), at(30, 51.5), at(30, 52.5), at(-150, 40)])
    assert marking_mask(pts, patch).tolist() == [True, True, False, False]
    band = (Marking("band", "dark", 0.0, 0.0, 10.0),)
    assert marking_mask(np.array([at(77, 9.5), at(200, -9.5), at(0, 10.5)]), band).tolist() == [
        True,
        True,
        False,
    ]
    stripe = DEFAULT_MARKINGS
    pts = np.array([at(0, 90), at(0, 30), at(0, 8), at(20, 30), at(180, 30)])
    assert marking_mask(pts, stripe).tolist() == [True, True, False, False, False]
    assert yaw_markings(band) == () and marking_polarity(band) == 0
    assert marking_polarity(band + patch) == 1 and marking_polarity(stripe) == -1


def test_synth_markings_option_reaches_the_renderer(tmp_path):
    """`odin synth --markings patch-band`: recorded in truth.json's effects; the default stays ODIN's."""
    import json
    from pathlib import Path

    from odin_id.cli.main import main

    plan = str(Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json")
    for name, extra in (("a", ["--markings", "patch-band"]), ("b", [])):
        out = tmp_path / name
        args = ["synth", str(out), "--plan", plan, "--seconds", "1", "--size", "160x90", "--quiet"]
        assert main(args + extra) == 0
        fx = json.loads((out / "truth.json").read_text())["effects"]
        assert fx["markings"] == ("patch-band" if extra else "odin")
