"""Plant parameter sets (`models/*.toml`) and the quantities derived from them.

A parameter set file holds `name`, `description` and a `[parameters]` table of FMU parameter
names with SI values. Parameters it does not name take the FMU's defaults from the variable
table; the physical defaults of the FMU are the `nominal` set itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .._toml import read_toml
from ..errors import ConfigError
from ..paths import MODELS
from .variables import parameter_defaults, parameter_names

#: Physical parameters every set must give (the rest have FMU defaults).
PHYSICAL = ("g", "K_t", "M_f", "M_b", "M_w", "L_a", "L_h", "L_w")
POSITIVE = ("K_t", "M_f", "M_b", "M_w", "L_a", "L_h", "L_w", "V_max", "step_size")
NON_NEGATIVE = ("g", "tau_m", "b_e", "b_p", "b_t")
STOPS = (("eps_min", "eps_max"), ("rho_min", "rho_max"))  # mechanical stops, rad (lower, upper)


@dataclass(frozen=True)
class ParameterSet:
    """A complete set of plant parameters (every FMU parameter has a value), SI units."""

    name: str
    values: Mapping[str, float]
    description: str = ""
    source: Path | None = field(default=None, compare=False)

    def __getitem__(self, key: str) -> float:
        return self.values[key]

    def with_overrides(self, overrides: Mapping[str, float], name: str | None = None) -> ParameterSet:
        """A copy with some values replaced (checked like a file's)."""
        values = dict(self.values)
        values.update(overrides)
        _check(values, self.source, prefix="")
        return ParameterSet(name or self.name, values, self.description, self.source)

    @property
    def J_e(self) -> float:
        """Elevation (and travel) inertia, kg m^2 (paper e1 = e3)."""
        return elevation_inertia(self.values)

    @property
    def J_p(self) -> float:
        """Pitch inertia, kg m^2 (paper e2)."""
        return pitch_inertia(self.values)

    @property
    def u0(self) -> float:
        """Hover voltage per motor, V (paper Eq. 2)."""
        return hover_voltage(self.values)


def elevation_inertia(p: Mapping[str, float]) -> float:
    """J_e = (M_f+M_b) L_a^2 + M_w L_w^2, kg m^2."""
    return (p["M_f"] + p["M_b"]) * p["L_a"] ** 2 + p["M_w"] * p["L_w"] ** 2


def pitch_inertia(p: Mapping[str, float]) -> float:
    """J_p = (M_f+M_b) L_h^2, kg m^2."""
    return (p["M_f"] + p["M_b"]) * p["L_h"] ** 2


def hover_voltage(p: Mapping[str, float]) -> float:
    """u0 = ((M_f+M_b) L_a - M_w L_w) g / (2 K_t L_a), V per motor (paper Eq. 2)."""
    return ((p["M_f"] + p["M_b"]) * p["L_a"] - p["M_w"] * p["L_w"]) * p["g"] / (2.0 * p["K_t"] * p["L_a"])


def available_sets() -> list[str]:
    """Names of the parameter sets shipped in `models/`."""
    return sorted(p.stem for p in MODELS.glob("*.toml"))


def resolve_path(name_or_path: str | Path) -> Path:
    """A set name (`nominal`) or a path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    candidate = MODELS / f"{name_or_path}.toml"
    if not candidate.exists():
        raise ConfigError(None, "parameter set", str(name_or_path),
                          f"the name of a set in {MODELS}: {', '.join(available_sets())}; or the path of a "
                          f"parameter set .toml file",
                          message=f"no parameter set named '{name_or_path}'; the sets in {MODELS} are "
                                  f"{', '.join(available_sets())} (or give the path of a parameter set "
                                  ".toml file)")
    return candidate


def load_parameter_set(name_or_path: str | Path = "nominal",
                       overrides: Mapping[str, float] | None = None) -> ParameterSet:
    """Read a parameter set file, complete it with the FMU defaults, apply overrides."""
    path = resolve_path(name_or_path)
    data = read_toml(path, "parameter set file (.toml)")
    table = data.get("parameters")
    if not isinstance(table, dict):
        raise ConfigError(path, "parameters", table, "a [parameters] table of name = value")
    values: dict[str, float] = dict(parameter_defaults())
    values.update(table)
    if overrides:
        values.update(overrides)
    _check(values, path, prefix="parameters.")
    return ParameterSet(str(data.get("name", path.stem)), values, str(data.get("description", "")), path)


def _check(values: Mapping[str, object], path: Path | None, prefix: str) -> None:
    known = set(parameter_names())
    for key, value in values.items():
        if key not in known:
            raise ConfigError(path, prefix + key, value, f"a plant parameter, one of {sorted(known)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(path, prefix + key, value, "a finite number")
    for key in PHYSICAL:
        if key not in values:
            raise ConfigError(path, prefix + key, None, "a value (physical parameters have no default)")
    for key in POSITIVE:
        if not float(values[key]) > 0.0:  # type: ignore[arg-type]
            raise ConfigError(path, prefix + key, values[key], "a number > 0")
    for key in NON_NEGATIVE:
        if float(values[key]) < 0.0:  # type: ignore[arg-type]
            raise ConfigError(path, prefix + key, values[key], "a number >= 0")
    if values["model"] not in (0, 1):
        raise ConfigError(path, prefix + "model", values["model"], "0 (linear) or 1 (nonlinear)")
    if not 0.0 <= float(values["restitution"]) < 1.0:  # type: ignore[arg-type]
        raise ConfigError(path, prefix + "restitution", values["restitution"], "a number in [0, 1)")
    for lower, upper in STOPS:
        if not float(values[lower]) < float(values[upper]):  # type: ignore[arg-type]
            raise ConfigError(path, prefix + lower, values[lower],
                              f"a number below {upper} = {values[upper]} (rad; a stop at or beyond "
                              "+-1000 rad is no stop)")
