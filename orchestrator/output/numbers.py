"""The numbers of the signal CSV files: rows of doubles as text, each value the shortest decimal
that reads back as the same double, as orjson writes it (Ryu: the digits of Python's repr, about
eight times as fast on a run's signals; small and large magnitudes as `2.5e-7`, `1e+16`), and the
non-finite values as `nan`, `inf` and `-inf` (numpy's and fmpy's readers take them; JSON has no
such numbers, orjson would write null)."""

from __future__ import annotations

import math

import numpy as np
import orjson


def csv_rows(data: np.ndarray) -> str:
    """The rows of `data` (2-D, float64) as comma-separated lines, each ending in a newline."""
    a = np.ascontiguousarray(data, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"csv_rows: a 2-D array is needed, not one of shape {a.shape}")
    if not len(a):
        return ""
    # "[[x,y],[z,w]]": the rows are what lies between the brackets
    body = orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY).decode("ascii")[2:-2].replace("],[", "\n")
    finite = np.isfinite(a).all(axis=1)
    if not finite.all():  # orjson wrote null for these: the rows that hold them again, value by value
        lines = body.split("\n")
        for i in np.flatnonzero(~finite).tolist():
            lines[i] = ",".join(map(number, a[i].tolist()))
        body = "\n".join(lines)
    return body + "\n"


def number(x: float) -> str:
    """One value as `csv_rows` writes it."""
    return orjson.dumps(x).decode("ascii") if math.isfinite(x) else repr(float(x))
