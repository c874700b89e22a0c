"""The repository's shape: one installed namespace, and a module map that matches the tree.

These check the source tree itself (not a behaviour): every import goes through ``odin_id`` (the folders
planning/ and video/ install as odin_id.planning and odin_id.video, so a bare ``import video`` would only
work from a checkout, as a second copy of the modules), and docs/architecture.md names every module file.
"""

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE_DIRS = ("odin_id", "planning", "video", "data", "tests", "benchmarks")
_BARE_IMPORT = re.compile(r"^\s*(from|import)\s+(planning|video)(\.|\s|$)", re.M)


def _python_files(*dirs):
    return sorted(p for d in dirs for p in (ROOT / d).rglob("*.py") if "__pycache__" not in p.parts)


def test_no_import_bypasses_the_odin_id_namespace():
    bad = [
        f"{p.relative_to(ROOT)}: {m.group(0).strip()}"
        for p in _python_files(*SOURCE_DIRS)
        for m in _BARE_IMPORT.finditer(p.read_text(encoding="utf-8"))
    ]
    assert not bad, "imports outside the odin_id namespace:\n" + "\n".join(bad)


def test_architecture_map_names_every_module_file():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named = set(re.findall(r"\b((?:odin_id|planning|video|data)/[\w/]*\w\.py)\b", text))
    every = {str(p.relative_to(ROOT)) for p in _python_files("odin_id", "planning", "video", "data")}
    modules = {f for f in every if not f.endswith(("/__init__.py", "/__main__.py"))}
    assert not modules - named, f"module files missing from docs/architecture.md: {sorted(modules - named)}"
    assert not named - every, f"docs/architecture.md names files that do not exist: {sorted(named - every)}"


def test_every_package_is_installed():
    # the wheel's package list is explicit (pyproject.toml): a new subpackage must be added there
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    folder = {pkg: Path(path) for pkg, path in project["package-dir"].items()}
    expected = set()
    for init in _python_files("odin_id", "planning", "video", "data"):
        if init.name != "__init__.py":
            continue
        rel = init.parent.relative_to(ROOT)
        mapped = [pkg for pkg, path in folder.items() if rel == path or path in rel.parents]
        if mapped:
            expected.add(".".join([mapped[0], *rel.relative_to(folder[mapped[0]]).parts]))
        else:
            expected.add(".".join(rel.parts))
    assert expected == set(project["packages"])
