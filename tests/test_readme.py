"""The README's Python snippet, run from an empty folder as a new user would (the installed package only)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_readme_snippet_runs_from_an_empty_folder(tmp_path):
    snippet = re.search(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    out = subprocess.run(
        [sys.executable, "-c", snippet], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    t_end, *xyz = map(float, re.findall(r"-?\d+\.\d*(?:e-?\d+)?", out.stdout)[:4])
    # the comment in the snippet: 42.55 s, (6, 0, -0.03) m
    assert abs(t_end - 42.55) < 0.01 and abs(xyz[0] - 6.0) < 0.01 and abs(xyz[1]) < 0.01
