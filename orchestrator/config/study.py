"""A study: many runs of one scenario, expanded into runs with their seeds.

A study (every key documented in `docs/batch.md`) is a base scenario (a scenario file, or an
inline `[scenario]` table) with changes for all runs (`[set]`), sweeps (`[matrix]`: dotted
scenario keys with lists of values, crossed), named alternatives (`[[case]]`, one more axis)
and a Monte Carlo block (`[monte_carlo]`: N samples per cell, per-parameter distributions, a
root seed; by default the controller stays designed on the cell's parameters while the plant
is drawn around them: a model-mismatch study).

`heli3dof.config.study_schema.load_study(path)` reads and validates a file into a `Study`.
`Study.run(i)` builds run i (cell-major: every sample of cell 0, then cell 1, ...) as a
scenario dict with its summary inputs and seed.

Seeds: Monte Carlo sample s draws from `numpy.random.SeedSequence(seed, spawn_key=(s, crc32(draw
name)))`, so a run's numbers depend only on the root seed and its identity, never on worker
count, backend or order; the draws of sample s are the same in every cell (common random
numbers: cells compare on the same plants), and adding a draw leaves the others unchanged.
"""

from __future__ import annotations

import copy
import json
import math
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..sim.metrics import AXES, SCALARS, STEP_FIGURES
from .keys import merge, set_key
from .scenario import Scenario
from .scenario_schema import scenario_from_dict
from .table import is_number

DISTRIBUTIONS = ("normal", "uniform")
DESIGN_MODES = ("nominal", "matched")
TRACE_FORMATS = ("csv", "mat")
FIGURE_FORMATS = ("png", "svg")
#: The most runs a study may have (docs/batch.md).
MAX_RUNS = 10**6
#: Metrics that figures and `[report].metrics` may name: the scalar figures of
#: `heli3dof.sim.metrics.Metrics`, and the tracking figures of a reference change, `<axis>_<figure>`
#: (its first change) or `<axis>_<k>_<figure>` (its k-th: `heli3dof.sim.metrics.step_column`).
METRICS = SCALARS
METRICS_ALLOWED = (", ".join(SCALARS) + "; or a reference change's figure <axis>_<figure> (its first "
                   "change) or <axis>_<k>_<figure> (its k-th, k >= 2), axis " + " or ".join(AXES)
                   + ", figure one of " + ", ".join(STEP_FIGURES))
DEFAULT_METRICS = ("elevation_dip", "settling_time")


# --- the typed study ------------------------------------------------------------------------

@dataclass(frozen=True)
class Axis:
    """One sweep: a scenario key and its values (a case axis: `key = "case"`, partial scenarios)."""

    key: str
    values: tuple[Any, ...]          # as applied (paths made absolute)
    labels: tuple[str, ...]          # cases: their names; keys: the values as text
    source: str                      # the study key that defines it, for messages
    written: tuple[Any, ...] = ()    # the values as the study file gives them (summary columns)

    @property
    def numeric(self) -> bool:
        return self.key != "case" and all(is_number(v) for v in self.values)


#: a normal draw's range, in standard deviations either side of the mean
SIGMAS = 3.0
#: a relative draw beyond this spread (+-50 %) is warned about: a percentage typed as a fraction?
WIDE_SPREAD = 0.5


@dataclass(frozen=True)
class Draw:
    """One `[[monte_carlo.draw]]`: a random number per sample applied to its targets."""

    name: str
    parameters: tuple[str, ...]      # plant parameters
    keys: tuple[str, ...]            # other numeric scenario keys
    distribution: str                # normal | uniform
    a: float                         # normal: mean; uniform: low
    b: float                         # normal: std; uniform: high
    relative: bool                   # value = nominal (1 + draw), else nominal + draw

    @property
    def column(self) -> str:
        return f"draw.{self.name}"

    def sample(self, root: int, sample: int) -> float:
        rng = np.random.default_rng(np.random.SeedSequence(root, spawn_key=(sample, _crc(self.name))))
        if self.distribution == "normal":
            return float(rng.normal(self.a, self.b))
        return float(rng.uniform(self.a, self.b))

    def targets(self) -> list[str]:
        return [f"plant.overrides.{p}" for p in self.parameters] + list(self.keys)

    def extremes(self) -> tuple[tuple[str, float], tuple[str, float]]:
        """The draw's range, each end with the key that gives it: (low, high) of a uniform draw,
        mean -+ 3 std of a normal one (99.7 % of its samples)."""
        if self.distribution == "normal":
            return ("std", self.a - SIGMAS * self.b), ("std", self.a + SIGMAS * self.b)
        return ("low", self.a), ("high", self.b)


@dataclass(frozen=True)
class MonteCarlo:
    """`[monte_carlo]`."""

    runs: int
    seed: int
    design: str                      # nominal | matched
    draws: tuple[Draw, ...]
    reseed: tuple[str, ...]          # integer keys given a per-sample seed (sensor noise, gusts)


@dataclass(frozen=True)
class BatchSettings:
    """`[batch]`: how runs are executed (never what they compute, except `record_interval`)."""

    group_size: int = 16             # runs advanced in lockstep, at most
    record_interval: float | None = None  # s; None: every sample (metrics as `heli3dof run`)
    timeout: float = 600.0           # s per run; 0: none
    recycle_after: int = 500         # tasks per worker process before it is replaced


@dataclass(frozen=True)
class OutputSettings:
    """`[output]` of a study."""

    traces: tuple[str, ...] = ()     # csv, mat: per-run signal files
    figures: bool = True
    figure_formats: tuple[str, ...] = ("png",)


@dataclass(frozen=True)
class ReportSettings:
    """`[report]`: which figures."""

    metrics: tuple[str, ...] = DEFAULT_METRICS
    map: tuple[str, str] | None = None
    by: str | None = None
    responses: tuple[str, ...] = ()  # signals drawn over time, every run (from the csv traces)


@dataclass(frozen=True)
class RunSpec:
    """One run of a study."""

    index: int
    cell: int
    sample: int
    run_id: str
    data: dict[str, Any]             # the run's scenario, as a scenario file's content
    inputs: dict[str, Any]           # summary columns: swept values, seed, draws, drawn values


@dataclass(frozen=True)
class Study:
    """A validated study file."""

    name: str
    description: str
    file: Path
    scenario_file: Path              # the base of the scenario's relative paths and its messages
    base: dict[str, Any]             # base scenario with [set] applied
    axes: tuple[Axis, ...]
    monte_carlo: MonteCarlo | None
    batch: BatchSettings
    output: OutputSettings
    report: ReportSettings
    nominals: tuple[tuple[float, ...], ...] = field(default=(), repr=False)  # per cell, per draw target
    cell_sample_times: tuple[tuple[float, float], ...] = field(default=(), repr=False)  # (Ts, stop)
    #: the study file's content with the `--set` changes applied, and those changes (dotted key -> value)
    data: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    changes: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    # --- sizes and names ------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        return math.prod(len(a.values) for a in self.axes)

    @property
    def n_samples(self) -> int:
        return self.monte_carlo.runs if self.monte_carlo else 1

    @property
    def n_runs(self) -> int:
        return self.n_cells * self.n_samples

    def run_id(self, cell: int, sample: int) -> str:
        wc, ws = max(3, len(str(self.n_cells - 1))), max(4, len(str(self.n_samples - 1)))
        return f"c{cell:0{wc}d}-s{sample:0{ws}d}"

    def input_columns(self) -> list[str]:
        """Summary columns of a run's inputs, in order."""
        columns = [a.key for a in self.axes]
        if self.monte_carlo:
            columns.append("seed")
            columns += [d.column for d in self.monte_carlo.draws]
            columns += [t for d in self.monte_carlo.draws for t in d.targets()]
        return columns

    def cell_values(self, cell: int) -> list[int]:
        """Index of each axis's value in the cell (row-major: the first axis varies slowest)."""
        out = []
        for axis in reversed(self.axes):
            cell, i = divmod(cell, len(axis.values))
            out.append(i)
        return out[::-1]

    def cell_label(self, cell: int) -> str:
        return ", ".join(f"{a.key} = {a.labels[i]}" for a, i in zip(self.axes, self.cell_values(cell),
                                                                     strict=True)) or "the base"

    # --- runs -----------------------------------------------------------------------------
    def cell_data(self, cell: int) -> dict[str, Any]:
        """The cell's scenario dict (before the Monte Carlo draws)."""
        data = copy.deepcopy(self.base)
        for axis, i in zip(self.axes, self.cell_values(cell), strict=True):
            if axis.key == "case":
                merge(data, axis.values[i])
                continue
            try:
                set_key(data, axis.key, copy.deepcopy(axis.values[i]))
            except KeyError as exc:
                raise ConfigError(self.file, axis.source, list(axis.values),
                                  f"a key that fits the scenario ({exc.args[0]})") from None
        if self.monte_carlo and self.monte_carlo.design == "nominal":
            pin_design(data)
        return data

    def run(self, index: int) -> RunSpec:
        """Run `index` (0 <= index < n_runs)."""
        if not 0 <= index < self.n_runs:
            raise IndexError(f"run {index} of a study of {self.n_runs} runs")
        cell, sample = divmod(index, self.n_samples)
        data = self.cell_data(cell)
        inputs: dict[str, Any] = {}
        for axis, i in zip(self.axes, self.cell_values(cell), strict=True):
            inputs[axis.key] = axis.labels[i] if axis.key == "case" else _column_value(axis.written[i])
        mc = self.monte_carlo
        if mc:
            inputs["seed"] = sample_seed(mc.seed, sample)
            for key in mc.reseed:
                set_key(data, key, key_seed(mc.seed, sample, key))
            nominal = iter(self.nominals[cell])
            drawn: dict[str, float] = {}
            for d in mc.draws:
                x = d.sample(mc.seed, sample)
                inputs[d.column] = x
                for target in d.targets():
                    base = next(nominal)
                    value = base * (1.0 + x) if d.relative else base + x
                    drawn[target] = value
                    set_key(data, target, value)
                    if mc.design == "matched" and target.startswith("plant.overrides."):
                        set_key(data, "design.overrides." + target.rsplit(".", 1)[1], value)
            inputs.update(drawn)
        return RunSpec(index, cell, sample, self.run_id(cell, sample), data, inputs)

    def runs(self) -> Iterator[RunSpec]:
        for i in range(self.n_runs):
            yield self.run(i)

    def scenario(self, spec: RunSpec) -> Scenario:
        """The validated scenario of a run (ConfigError for a drawn value out of range)."""
        return scenario_from_dict(spec.data, self.scenario_file)

    def code_entries(self) -> list[str]:
        """The Python controller classes (`controller.entry`, as written) its runs name, once each."""
        entries: dict[str, None] = {}
        for cell in range(self.n_cells):
            controller = self.cell_data(cell).get("controller", {})
            if isinstance(controller, dict) and controller.get("type") == "python":
                entries[str(controller.get("entry", ""))] = None
        return list(entries)

    def fmus(self) -> list[tuple[str, dict[str, str], int]]:
        """Distinct (plant.fmu, plant.variables) of the cells, with the first cell using each."""
        seen: dict[str, tuple[str, dict[str, str], int]] = {}
        for cell in range(self.n_cells):
            plant = self.cell_data(cell).get("plant", {})
            fmu, variables = plant.get("fmu", "builtin"), plant.get("variables", {})
            key = json.dumps([fmu, variables], sort_keys=True)
            seen.setdefault(key, (fmu, dict(variables), cell))
        return list(seen.values())


# --- dotted keys ----------------------------------------------------------------------------


def _crc(text: str) -> int:
    return zlib.crc32(text.encode())


def sample_seed(root: int, sample: int) -> int:
    """The seed of Monte Carlo sample `sample` (a summary column; 32 bits)."""
    return int(np.random.SeedSequence(root, spawn_key=(sample,)).generate_state(1)[0])


def key_seed(root: int, sample: int, key: str) -> int:
    """The integer given to a `reseed` key in sample `sample` (32 bits)."""
    return int(np.random.SeedSequence(root, spawn_key=(sample, _crc("reseed:" + key))).generate_state(1)[0])


def pin_design(data: dict[str, Any]) -> None:
    """Make the design explicit: the plant's set and overrides as they are now, so that later
    changes of the plant (the draws) no longer reach the controller."""
    design = data.setdefault("design", {})
    if not isinstance(design, dict) or "parameters" in design:
        return
    plant = data.get("plant", {})
    if not isinstance(plant, dict):
        return
    design["parameters"] = plant.get("parameters", "nominal")
    overrides = plant.get("overrides", {})
    if isinstance(overrides, dict) and overrides:
        design["overrides"] = {**overrides, **design.get("overrides", {})}


def _column_value(v: Any) -> Any:
    return v if isinstance(v, (int, float, str, bool)) else json.dumps(v, sort_keys=True)


def flatten_table(table: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Dotted keys of a [matrix] table: nested tables (bare dotted keys) flatten, lists end a key."""
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from flatten_table(value, full + ".")
        else:
            yield full, value
