"""The warnings mechanism: one registry of codes, the same in the code and in docs/formats.md."""

import io
import re
from pathlib import Path

import pytest

from odin_id.stage_warnings import CODES, collect_warnings, print_warnings, stage_warning

FORMATS = Path(__file__).resolve().parents[1] / "docs" / "formats.md"


def test_registry_matches_docs():
    text = FORMATS.read_text(encoding="utf-8")
    section = text.split("## Warnings", 1)[1]
    documented = re.findall(r"^\| `([a-z0-9-]+)` \|", section, flags=re.M)
    assert documented == list(CODES)


def test_stage_warning_refuses_unknown_code_and_empty_message():
    assert stage_warning("clock-uncertain", "  off by\n 2 s ") == {
        "code": "clock-uncertain",
        "message": "off by 2 s",
    }
    with pytest.raises(ValueError, match="unknown warning code"):
        stage_warning("clock-unsure", "x")
    with pytest.raises(ValueError, match="needs a message"):
        stage_warning("clock-uncertain", " ")


def test_print_and_collect():
    w = [stage_warning("calibration-unverified", "only 4 points")]
    buf = io.StringIO()
    print_warnings(w, "odin track", buf)
    assert buf.getvalue() == "odin track: warning [calibration-unverified]: only 4 points\n"
    got = collect_warnings({"track": {"warnings": w + [{"code": 3}]}, "fit": None, "fuse": {}})
    assert got == [{"stage": "track", "code": "calibration-unverified", "message": "only 4 points"}]
