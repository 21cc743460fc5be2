"""The Python API, `import heli3dof` (docs/api.md): plain functions returning objects with named fields.

Sign convention (the paper's): the servo's control law is `u = +K x_e`; python-control and
MATLAB write `u = -K x`, so their gain is `-K`.
"""

from __future__ import annotations

import time as _time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .config.scenario import Scenario
from .config.scenario_schema import scenario_from_dict
from .controller.design import Design
from .controller.discrete import DEFAULT_SAMPLE_TIME
from .errors import ConfigError

if TYPE_CHECKING:
    import pandas

    from .config.study import Study
    from .identification.identify import Identification
    from .sim.loop import Result as _Run
    from .sim.metrics import Metrics
    from .studies.batch import BatchOutcome

ScenarioLike = Scenario | str | Path | Mapping[str, Any]


def load_scenario(source: ScenarioLike, set: Mapping[str, Any] | None = None) -> Scenario:
    """A validated scenario from a file path, a shipped scenario's name (`"paper-exact"`) or a dict
    of the file's content, with `set` (dotted key -> value, e.g. `{"disturbance.0.value": 0.3}`)
    applied and validated as part of it. Bad input raises `heli3dof.ConfigError` naming the
    file, the key, the value and what is allowed."""
    from .config.scenario_schema import load_scenario as _load

    if isinstance(source, Scenario):
        if not set:
            return source
        return scenario_from_dict(source.data, source.file, {**source.changes, **set})
    if isinstance(source, Mapping):
        return scenario_from_dict(source, None, set)
    return _load(source, set)


@dataclass
class Result:
    """A run: its signals by name (`result["elevation"]`, rad), `time` (s), `units`, `metrics`,
    `status` (ok | diverged | error) and `message`, the `scenario` that made it."""

    scenario: Scenario
    run: _Run = field(repr=False)
    metrics: Metrics
    wall_time: float                       #: s

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.run.units:
            raise KeyError(f"no signal {name!r}; signals: {', '.join(self.names)}")
        return self.run[name]

    @property
    def time(self) -> np.ndarray:
        """Sample times, s."""
        return self.run["time"]

    @property
    def names(self) -> list[str]:
        """Signal names, `time` first."""
        return self.run.names

    @property
    def units(self) -> dict[str, str]:
        """Signal name -> unit."""
        return dict(self.run.units)

    @property
    def status(self) -> str:
        return self.run.status

    @property
    def message(self) -> str:
        return self.run.message

    @property
    def notes(self) -> list[str]:
        return list(self.run.notes)

    @property
    def data(self) -> np.ndarray:
        """(samples, signals) array, columns in the order of `names`."""
        return self.run.data

    def to_pandas(self) -> pandas.DataFrame:
        """The signals as a pandas DataFrame indexed by time (s); units in `df.attrs["units"]`.
        Needs the optional extra `heli3dof[pandas]`."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Result.to_pandas() needs pandas: pip install 'heli3dof[pandas]'") from None
        df = pd.DataFrame(self.data[:, 1:], columns=self.names[1:],
                          index=pd.Index(self.time, name="time"))
        df.attrs["units"] = self.units
        return df

    def save(self, folder: str | Path, formats: Sequence[str] | None = None) -> Path:
        """Write the run's files (as `heli3dof run`) into `folder/<scenario name>/`: `formats`
        from csv, mat, json, png, svg (default: the scenario's `output.formats`), and the
        effective scenario as `scenario.toml`. Returns that folder."""
        from dataclasses import replace

        from .config.scenario import OUTPUT_FORMATS
        from .output.results import write_scenario_run

        scenario = self.scenario
        if formats is not None:
            bad = [f for f in formats if f not in OUTPUT_FORMATS]
            if bad or isinstance(formats, str):
                raise ConfigError("Result.save", "formats", list(formats) if not isinstance(formats, str)
                                  else formats, "a list of formats from " + ", ".join(OUTPUT_FORMATS))
            scenario = replace(scenario, output=replace(scenario.output, formats=tuple(formats)))
        return write_scenario_run(Path(folder), scenario, self.run, self.metrics, self.wall_time)


def run(scenario: ScenarioLike, set: Mapping[str, Any] | None = None, *, controller: Any = None,
        allow_code: bool = False) -> Result:
    """Run a scenario (path, shipped name, dict or `Scenario`, with `set` changes) against its
    plant FMU (built on first use). Nothing is written; `Result.save` writes the files.

    `controller` replaces the scenario's: a discrete python-control `StateSpace` (dt = the
    sample time, input labels from `heli3dof.controller.interface.INPUTS`, outputs u_f, u_b; it
    runs in the native kernel), or any object with `inputs` and `step(t, x) -> (u_f, u_b)`
    (and optionally `reset()`; it runs on the numpy path). A scenario whose file names code
    (`controller.type = "python"`) runs only with `allow_code=True`."""
    from .experiment.run import run_scenario

    s = load_scenario(scenario, set)
    if controller is not None:
        s = with_controller(s, controller)
    elif s.controller.type == "python" and not allow_code:
        raise ConfigError(s.file or "heli3dof.run", "controller.entry", s.controller.entry,
                          "a scenario that names code runs it only with heli3dof.run(..., allow_code=True) "
                          "(heli3dof run: --allow-code)")
    start = _time.perf_counter()
    r = run_scenario(s)
    return Result(s, r, r.metrics, _time.perf_counter() - start)  # the metrics of every sample


def with_controller(s: Scenario, controller: Any) -> Scenario:
    """The scenario with `controller` (a discrete python-control StateSpace, or an object with
    `inputs` and `step`) in place of its own; its `data` (what `Result.save` writes as
    scenario.toml) holds the state space's matrices, or names the object's class."""
    import copy
    from dataclasses import replace

    from .blocks.controllers import check_inputs
    from .config.scenario import LQ_SERVO_KEYS, OWN_KEYS, TRACKING_KEYS
    from .controller.interface import ControllerSpecError, from_statespace
    from .errors import Heli3DoFError

    data = copy.deepcopy(dict(s.data))
    table = {k: v for k, v in data.get("controller", {}).items()
             if k not in ("type", *OWN_KEYS, *LQ_SERVO_KEYS, *TRACKING_KEYS)}
    if all(hasattr(controller, name) for name in ("A", "B", "C", "D", "dt")):
        try:
            lin = from_statespace(controller, s.controller.sample_time)
        except ControllerSpecError as exc:
            raise ConfigError("heli3dof.run", f"controller.{exc.field}", exc.value, exc.allowed) from None
        table.update(type="state-space", A=lin.A.tolist(), B=lin.B.tolist(), C=lin.C.tolist(),
                     D=lin.D.tolist(), inputs=list(lin.inputs), outputs=["u_f", "u_b"], x0=lin.x0.tolist())
        data["controller"] = table
        out = scenario_from_dict(data, s.file)
        return replace(out, changes=s.changes,
                       controller=replace(out.controller, linear=replace(lin, x0=lin.x0)))
    try:
        check_inputs(controller)
    except Heli3DoFError as exc:
        raise ConfigError("heli3dof.run", "controller", type(controller).__name__, str(exc)) from None
    cls = type(controller)
    table.update(type="python", entry=f"{cls.__module__}:{cls.__qualname__}")
    data["controller"] = table
    spec = replace(s.controller, type="python", entry=table["entry"], args={}, linear=None,
                   instance=controller)
    return replace(s, controller=spec, data=data)


def design(source: ScenarioLike | None = None, set: Mapping[str, Any] | None = None, *,
           params: str | Path | None = None, method: str = "riccati",
           sample_time: float = DEFAULT_SAMPLE_TIME, allow_negative_hover: bool = False) -> Design:
    """The LQ servo and observer design of a scenario (its design set and overrides, Q, R,
    sample time, method, observer; `source` a path, shipped name, dict or `Scenario`), or of a
    parameter set (`params=` a name or .toml path, with the default weights, `method` and
    `sample_time` in s). The returned `Design` holds `K`, `K_d` (paper sign, `u = +K x_e`),
    `G`, `poles`, `margins()` and `to_ss()`."""
    from .controller.design import design as _design
    from .experiment.build import scenario_design

    if source is not None and params is not None:
        raise ConfigError("heli3dof.design", "params", str(params), "either a scenario or params=, not both")
    if source is None:
        return _design(str(params or "nominal"), method=method, sample_time=sample_time,
                       allow_negative_hover=allow_negative_hover)
    return scenario_design(load_scenario(source, set))


def load_study(path: str | Path, set: Mapping[str, Any] | None = None) -> Study:
    """A validated study file (docs/batch.md) with `set` changes: keys of the study schema
    (`monte_carlo.runs`), or scenario keys, which go to the study's [set] table."""
    from .config.study_schema import load_study as _load

    return _load(path, set)


def batch(study: str | Path | Study, workers: int = 1, backend: str = "process",
          out: str | Path = "results", set: Mapping[str, Any] | None = None,
          scheduler: str | None = None, progress: bool = False, figures: bool | None = None,
          retry_failed: bool = False, allow_code: bool = False) -> BatchOutcome:
    """Run a study (a file or a `Study`) into `out/<study name>/` on `workers` processes
    (`backend` "process" or "dask"), resuming what is on disk. Returns a `BatchOutcome` (folder,
    runs, statuses, failures, elapsed s, files); the per-run table is `outcome.folder /
    "summary.csv"`. A study whose runs name Python code runs only with `allow_code=True`."""
    from .config.study import Study as _Study
    from .studies.batch import run_batch

    s = study if isinstance(study, _Study) and not set else load_study(
        study.file if isinstance(study, _Study) else study, set)
    return run_batch(s, Path(out), workers=workers, backend=backend, scheduler=scheduler,
                     progress=progress, retry_failed=retry_failed, figures=figures, allow_code=allow_code)


def identify(logs: Sequence[str | Path], prior: str | Path = "nominal", model: str = "nonlinear",
             fix: Mapping[str, float] | None = None, free: Sequence[str] = (),
             name: str = "identified") -> Identification:
    """Fit the identifiable parameter groups to logged runs (CSV files as `heli3dof run` writes;
    docs/identification.md). Returns an `Identification` (`.parameters`, the fitted set;
    `.fit`, estimates with confidence intervals)."""
    from .identification.identify import identify as _identify

    return _identify(list(logs), prior=prior, model=model, fix=fix, free=free, name=name)


def build_fmu(out: str | Path | None = None) -> dict[int, Path]:
    """Build the plant FMUs (FMI 2.0 and 3.0) into `out` (default: the build folder);
    returns {2: path, 3: path}."""
    from .fmu.build import build_fmus
    from .paths import FMU_BUILD

    return build_fmus(Path(out) if out is not None else FMU_BUILD)
