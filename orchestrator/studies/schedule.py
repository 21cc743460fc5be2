"""How a batch is cut into tasks: task size from the runs and the workers (every worker busy,
lockstep groups only as large as pays), estimated run costs, longest first."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from typing import TYPE_CHECKING

from .tasks import Task

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    from ..config.study import Study


#: Tasks per worker the runs are cut into, at least (balance, and progress in small steps).
TASKS_PER_WORKER = 4


def task_size(runs: int, workers: int, group_size: int) -> int:
    """Runs per task: `runs` spread over at least TASKS_PER_WORKER tasks per worker, so that
    every worker gets work and the progress moves in small steps, but no more than
    `group_size` (the lockstep group, whose speed-up saturates there): 8 runs on 2 workers are
    8 tasks of 1; 200 runs, tasks of 16."""
    per_task = math.ceil(runs / (max(1, workers) * TASKS_PER_WORKER))
    return max(1, min(group_size, per_task))


#: Relative cost per step of a run on a plant FMU that is not ours (e.g. a PythonFMU plant: its
#: steps run Python code), for the order of the tasks.
FOREIGN_PLANT_COST = 10.0


def run_costs(study: Study) -> list[float]:
    """An estimate of each run's cost (its steps, more on a plant FMU that is not ours), so that
    the tasks can be sent longest first: a few slow runs then start at once on different workers
    instead of queueing behind each other at the end."""
    from ..config.keys import BUILTIN_FMUS

    per_cell = []
    for cell in range(study.n_cells):
        ts, stop = study.cell_sample_times[cell] if study.cell_sample_times else (1e-3, 1.0)
        plant = study.cell_data(cell).get("plant", {})
        fmu = plant.get("fmu", "builtin") if isinstance(plant, dict) else "builtin"
        per_cell.append(stop / ts * (1.0 if fmu in BUILTIN_FMUS else FOREIGN_PLANT_COST))
    return [per_cell[i // study.n_samples] for i in range(study.n_runs)]


def pool_size(runs: int, workers: int, group_size: int) -> int:
    """Worker processes for `runs` runs: `workers`, but no more than there are tasks."""
    return min(workers, max(1, math.ceil(runs / task_size(runs, workers, group_size))))


def longest_first(tasks: Iterable[Task], costs: Sequence[float]) -> list[Task]:
    """The tasks by decreasing estimated cost (ties keep their order)."""
    return sorted(tasks, key=lambda t: -sum(costs[i] for i, _ in t.items))


def make_tasks(keys: Sequence[str], todo: Sequence[bool], size: int) -> Iterator[Task]:
    """Consecutive chunks of the run list (deterministic), each reduced to its runs still to do."""
    task_id = 0
    for start in range(0, len(keys), size):
        items = tuple((i, keys[i]) for i in range(start, min(start + size, len(keys))) if todo[i])
        if items:
            yield Task(task_id, items)
            task_id += 1
