"""A scenario's run: its loop against its plant FMU, its signal files streamed while it goes."""

from __future__ import annotations

from pathlib import Path

from ..config.scenario import Scenario
from ..sim.loop import Loop, Result
from ..sim.master import run_loop
from .build import build_loop


def run_scenario(scenario: Scenario, folder: Path | None = None, loop: Loop | None = None) -> Result:
    """Run the scenario against its plant FMU (started at rest, motors at the plant's hover voltage).

    With `folder`, the scenario's signal files (CSV, MAT, Parquet: `output.formats`, `.signals`,
    `.interval`) are streamed into it while the run goes (`heli3dof.output.recording`), and the
    Result keeps only what its figures need (every `output.interval`, none without figures);
    without, the Result holds every sample. `Result.metrics` are those of every sample. `loop`:
    the scenario's blocks when already built (`build_loop`)."""
    from ..sim.plant import FMUPlant, resolve_fmu

    loop = build_loop(scenario) if loop is None else loop
    recorder = None
    if folder is not None:
        from ..output.recording import scenario_recorder

        recorder = scenario_recorder(Path(folder), scenario, loop.n_samples)
    params = scenario.plant.parameters
    hover = [params.u0, params.u0, 0.0, 0.0, 0.0]
    base = scenario.file.parent if scenario.file else None
    try:
        with FMUPlant(resolve_fmu(scenario.plant.fmu, base), params.values,
                      variable_map=scenario.plant.variables, initial_inputs=hover) as plant:
            result = run_loop(plant, loop, recorder)
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    ignored = scenario.controller.ignored_keys(scenario.data)
    if ignored:
        result.notes.append(f"{', '.join(ignored)} belong to another controller type; the "
                            f"{scenario.controller.type} controller ignores them")
    if plant.skipped_parameters:
        result.notes.append(f"the plant FMU has no parameter {', '.join(plant.skipped_parameters)}: "
                            "those values of the parameter set were not applied")
    return result
