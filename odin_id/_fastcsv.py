"""Pandas-free CSV reading and writing of all-numeric tables, for ``odin track``'s start-up.

``odin track`` never imports pandas (a measurable part of the command's time, see
benchmarks/RESULTS.md): it reads its logs and writes track.csv through these two functions.
The reference is pandas (``read_csv`` / ``DataFrame.to_csv``), which ``odin_id.runs`` uses for every
other file; the tests compare the two. The column contract (required columns, NaN, time order) is
checked by ``odin_id.runs`` on the result of either path.
"""

from __future__ import annotations

import csv
import io

import numpy as np

__all__ = ["read_numeric", "csv_text"]


def read_numeric(path):
    """{name: float64 array} of a CSV file whose header names are distinct and whose every field is a
    number (NumPy's parser), else None (a missing file, empty fields, text, ragged rows: left to pandas)."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            lines = f.read().splitlines()
        names = next(csv.reader(lines[:1]), [])
        rows = [ln for ln in lines[1:] if ln.strip()]
        if not rows:
            return None
        data = np.loadtxt(rows, delimiter=",", ndmin=2, dtype=float, comments=None)
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not names or len(set(names)) != len(names) or data.shape[1] != len(names):
        return None
    return {n: data[:, i] for i, n in enumerate(names)}


def csv_text(columns, float_format, exact=()):
    """CSV text of a dict of 1-D numeric columns, as ``DataFrame.to_csv(index=False)`` writes them: floats
    by `float_format` (None: the shortest text that reads back to the same float, as pandas writes them
    without a format), NaN as an empty field, integers and booleans as they print; the float columns named
    in `exact` always as with None."""
    columns = {name: np.asarray(a) for name, a in columns.items()}
    for name, a in columns.items():
        if a.ndim != 1:
            raise ValueError(f"write_csv: column {name!r} must be 1-D, got shape {a.shape}")
    if len({a.size for a in columns.values()}) > 1:
        raise ValueError(
            "write_csv: columns of different lengths: "
            + ", ".join(f"{name} {a.size}" for name, a in columns.items())
        )
    head = io.StringIO()
    csv.writer(head, lineterminator="\n").writerow(list(columns))
    fields = []
    for name, a in columns.items():
        if a.dtype.kind == "f":
            if float_format is None or name in exact:
                fields.append(["" if x != x else repr(x) for x in a.tolist()])
            else:
                fields.append(["" if x != x else float_format % x for x in a.tolist()])
        elif a.dtype.kind in "iub":
            fields.append([str(x) for x in a.tolist()])
        else:
            raise TypeError(f"write_csv: column {name!r} is not numeric ({a.dtype})")
    rows = "".join(",".join(r) + "\n" for r in zip(*fields))
    return head.getvalue() + rows
