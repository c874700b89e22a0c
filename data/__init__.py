"""The packaged example files (installed as ``odin_id.data``): parameters, plans, example-run recipes.

The standard call::

    from odin_id.data import example
    plan = read_plan(example("plans/surge_6m.json"))      # a Path, whatever the working directory

:func:`examples` lists the names.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["example", "examples"]

_SUFFIXES = (".toml", ".json", ".csv", ".mkv", ".mp4", ".md")


def examples():
    """Names of the packaged example files ("plans/surge_6m.json", "params/table2.toml", ...), sorted."""
    root = resources.files(__name__)
    names, todo = [], [(root, "")]
    while todo:
        folder, prefix = todo.pop()
        for entry in folder.iterdir():
            if entry.is_dir() and entry.name != "__pycache__":
                todo.append((entry, f"{prefix}{entry.name}/"))
            elif entry.is_file() and entry.name.endswith(_SUFFIXES):
                names.append(prefix + entry.name)
    return sorted(names)


def example(name):
    """Path of the packaged example file `name` (e.g. "plans/surge_6m.json"), found from any folder.

    Raises
    ------
    ValueError
        If there is no such example; the message lists the available ones.
    """
    available = examples()
    key = str(name).replace("\\", "/").strip("/")
    if key not in available:
        raise ValueError(f"no packaged example {str(name)!r}; available: {', '.join(available)}")
    return Path(str(resources.files(__name__).joinpath(*key.split("/"))))
