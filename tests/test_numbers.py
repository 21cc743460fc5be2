"""The numbers of the signal CSVs (`heli3dof.output.numbers`), against CPython's own float repr
(David Gay's dtoa: the shortest decimal that reads back, the closest of them) as the independent
reference: every value reads back bit for bit and is the same decimal number as repr's."""

from __future__ import annotations

import math
import struct
import sys
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from heli3dof.output.numbers import csv_rows, number
from heli3dof.output.results import write_csv
from heli3dof.sim.loop import SIGNALS, Result

EDGES = [0.0, -0.0, 1.0, -1.0, 0.1, 0.2, 0.3, 1 / 3, 2 / 3, 1e-4, 1e-5, 9.999999999999999e-5, 2.5e-7, 1e15,
         1e16, 1e17, 1.5e16, 123456789012345678.0, float(2**53), float(2**53 + 2), 2.0**-1074, 2.0**-1022,
         2.0**-1022 - 2.0**-1074, sys.float_info.max, sys.float_info.min, sys.float_info.epsilon, 5e-324,
         1e-323, 1e308, 1e22, 1e23, 9007199254740993.0, 0.1 + 0.2, 4.203856749311297, -2.6469779601696886e-23,
         *(2.0**k for k in range(-1074, 1024, 7)), *(10.0**k for k in range(-323, 309)),
         *(math.nextafter(10.0**k, math.inf) for k in range(-300, 300, 13)),
         *(math.nextafter(2.0**k, 0.0) for k in range(-1000, 1000, 17))]


def random_doubles(n: int, seed: int) -> np.ndarray:
    """Doubles of random bit patterns (every exponent alike), finite ones only."""
    bits = np.random.default_rng(seed).integers(0, 2**64, size=n, dtype=np.uint64, endpoint=False)
    x = bits.view(np.float64)
    return x[np.isfinite(x)]


def same_double(text: str, x: float) -> bool:
    return struct.pack("<d", float(text)) == struct.pack("<d", x)


@pytest.mark.parametrize("source", ["edges", "random", "signals"])
def test_every_value_reads_back_and_is_reprs_decimal(source: str) -> None:
    if source == "edges":
        values = np.array(EDGES + [-v for v in EDGES])
    elif source == "random":
        values = random_doubles(300_000, 20261215)
    else:  # what a run writes: angles, rates, voltages around hover, times on the 1 ms grid
        rng = np.random.default_rng(7)
        values = np.concatenate([np.arange(60001) * 1e-3, rng.normal(0.0, 0.3, 50000),
                                 4.2 + rng.normal(0.0, 1e-3, 50000), rng.normal(0.0, 1e-9, 50000)])
    width = 8
    values = np.concatenate([values, np.zeros(-len(values) % width)])  # whole rows, every value kept
    lines = csv_rows(values.reshape(-1, width)).split("\n")
    assert lines[-1] == "" and len(lines) == len(values) // width + 1
    texts = [t for line in lines[:-1] for t in line.split(",")]
    assert len(texts) == len(values)
    bad = [(t, repr(x)) for t, x in zip(texts, values.tolist(), strict=True)
           if not same_double(t, x) or Decimal(t) != Decimal(repr(x))]
    assert not bad, bad[:10]
    # the same decimal as repr's is also as short as repr's (the shortest that reads back)


def test_non_finite_values_are_written_as_numpy_reads_them() -> None:
    rows = np.array([[0.5, np.nan, 1e-5], [np.inf, -np.inf, -0.0], [1.0, 2.0, 3.0]])
    assert csv_rows(rows) == "0.5,nan,0.00001\ninf,-inf,-0.0\n1.0,2.0,3.0\n"
    assert [number(x) for x in (np.nan, np.inf, -np.inf, 0.25)] == ["nan", "inf", "-inf", "0.25"]
    back = np.loadtxt(csv_rows(rows).splitlines(), delimiter=",")
    assert np.array_equal(back, rows, equal_nan=True)


def test_shapes() -> None:
    assert csv_rows(np.zeros((0, 3))) == ""
    assert csv_rows(np.zeros((2, 0))) == "\n\n"
    assert csv_rows(np.array([[1, 2]], dtype=np.int64)) == "1.0,2.0\n"  # as doubles
    assert csv_rows(np.ones((3, 2))[:, ::-1]) == "1.0,1.0\n" * 3         # a strided view
    with pytest.raises(ValueError, match="2-D"):
        csv_rows(np.zeros(3))


def test_a_written_csv_reads_back_bitwise_with_fmpy(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    data = rng.normal(0.0, 1.0, (40000, len(SIGNALS))) * np.logspace(-12, 6, len(SIGNALS))
    data[:, 0] = np.arange(len(data)) * 1e-3
    data[5, 3] = np.nan  # one row value by value
    result = Result(data)
    back = read_csv(str(write_csv(tmp_path / "s.csv", result)))
    for j, name in enumerate(SIGNALS):
        assert np.array_equal(back[name], data[:, j], equal_nan=True), name
