"""The plant FMU's variable table (`fmu_src/variables.toml`), read once."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

from .._toml import tomllib
from ..paths import FMU_SRC

TABLE = FMU_SRC / "variables.toml"

#: The plant interface every plant FMU must offer (names of the contract).
INPUTS = ("V_f", "V_b", "w_d", "w_p", "w_t")
OUTPUTS = ("elevation", "pitch", "travel", "elevation_rate", "pitch_rate", "travel_rate")
INPUT_UNITS = {"V_f": "V", "V_b": "V", "w_d": "N.m", "w_p": "N.m", "w_t": "N.m"}
OUTPUT_UNITS = {name: ("rad" if i < 3 else "rad/s") for i, name in enumerate(OUTPUTS)}


@dataclass(frozen=True)
class Variable:
    """One row of the variable table."""

    name: str
    vr: int
    type: str  # "real" or "integer"
    causality: str
    variability: str
    description: str
    initial: str | None = None
    start: float | int | None = None
    unit: str | None = None
    min: float | None = None
    max: float | None = None
    derivative: str | None = None
    state: bool = False
    event_indicator: bool = False


@cache
def load_table(path: Path = TABLE) -> tuple[Variable, ...]:
    """The variables in table order."""
    with open(path, "rb") as f:
        rows = tomllib.load(f)["variable"]
    return tuple(Variable(**row) for row in rows)


def parameter_defaults(path: Path = TABLE) -> dict[str, float]:
    """Start values of the parameters that the table itself fixes (not the physical ones)."""
    return {
        v.name: v.start
        for v in load_table(path)
        if v.causality == "parameter" and v.start is not None
    }


def parameter_names(path: Path = TABLE) -> tuple[str, ...]:
    """Names of all tunable-before-initialisation parameters, in table order."""
    return tuple(v.name for v in load_table(path) if v.causality == "parameter")
