"""The Dask backend of a batch (optional extra `heli3dof[dask]`): a LocalCluster of worker
processes or an existing scheduler, fed a bounded number of tasks at a time."""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from ..errors import Heli3DoFError
from .backends import PER_SUBMIT, RUNS_PER_SUBMIT, failed_rows, single_run_tasks, warm_up
from .tasks import Done, Settings, Task
from .worker import exception_text, run_tasks

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    from ..config.study import Study


class DaskBackend:
    """dask.distributed: a LocalCluster of `workers` processes (one thread each), or the cluster
    of an existing scheduler. Tasks in flight are bounded (twice the workers), so memory stays
    flat whatever the number of runs."""

    name = "dask"

    def __init__(self, study: Study, settings: Settings, workers: int, scheduler: str | None) -> None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise Heli3DoFError("the dask backend needs the optional extra: pip install 'heli3dof[dask]' "
                                "(dask and distributed)") from None
        self.study, self.settings, self.scheduler = study, settings, scheduler
        self.workers = max(1, workers)
        self.cluster: Any = None
        self.client: Any = None
        self._ids = 10**9

    def __enter__(self) -> DaskBackend:
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except OSError as exc:
                raise Heli3DoFError(f"cannot reach the dask scheduler {self.scheduler}: {exc}") from None
            self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        else:
            import dask

            # As the process pool's workers: no statistical profiler (it samples every thread's
            # stack every 10 ms, taking the GIL from the runs), and glibc's own malloc tuning:
            # dask's nanny sets MALLOC_TRIM_THRESHOLD_, which also fixes the mmap threshold, so
            # every large array of a lockstep group is mapped and page-faulted afresh per task.
            with dask.config.set({"distributed.worker.profile.enabled": False,
                                  "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.client.wait_for_workers(self.workers, timeout=300)
        self.client.run(warm_up)  # the imports, on every worker, before `run` is timed
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def _next_id(self) -> int:
        self._ids += 1
        return self._ids

    def run(self, tasks: Iterable[Task], done: Done) -> None:
        from distributed import as_completed

        study = self.client.scatter(self.study, broadcast=True, hash=False)
        pending = iter(tasks)
        retry: deque[Task] = deque()
        flight: dict[Any, list[Task]] = {}
        completed = as_completed()

        def submit() -> bool:
            """One dask task for up to PER_SUBMIT tasks (a dask task costs ~25 ms of scheduler and
            worker time on top of the runs: fewer, larger ones keep that small)."""
            pack: list[Task] = [retry.popleft()] if retry else []  # a retried run goes alone
            while not retry and len(pack) < PER_SUBMIT and sum(len(t.items) for t in pack) < RUNS_PER_SUBMIT:
                task = next(pending, None)
                if task is None:
                    break
                pack.append(task)
            if not pack:
                return False
            future = self.client.submit(run_tasks, study, [t.items for t in pack], self.settings, pure=False)
            flight[future] = pack
            completed.add(future)
            return True

        for _ in range(2 * self.workers):
            if not submit():
                break
        for future in completed:
            pack = flight.pop(future)
            try:
                results = future.result()
            except Exception as exc:  # the worker died (KilledWorker) or the cluster failed
                for task in pack:
                    if len(task.items) > 1:
                        retry.extend(single_run_tasks(task, self._next_id))
                    elif len(pack) > 1:
                        retry.append(task)  # perhaps another task of the pack killed the worker
                    else:
                        done(task, failed_rows(self.study, task, "crashed",
                                                f"the dask task failed: {exception_text(exc)}"))
            else:
                for task, result in zip(pack, results, strict=True):
                    done(task, result)
            future.release()
            while len(flight) < 2 * self.workers and submit():
                pass
