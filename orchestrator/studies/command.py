"""`heli3dof batch`: the command's arguments and what it runs (docs/batch.md)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigError, Heli3DoFError
from .backends import BACKENDS
from .batch import run_batch
from .store import SUMMARY

if TYPE_CHECKING:  # imported where used: `heli3dof --help` stays light
    pass


def add_batch_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of `heli3dof batch` (the CLI wires `batch_main` as the command)."""
    parser.add_argument("study", help="study file (.toml, see docs/batch.md) or the name of a shipped study "
                                      "(e.g. mismatch-mc)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                        help="worker processes (default: the CPU count; 0 with the process backend: "
                             "run in this process)")
    parser.add_argument("--backend", choices=BACKENDS, default="process",
                        help="process: a local process pool (default); dask: dask.distributed "
                             "(needs heli3dof[dask])")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="dask: the address of an existing scheduler (default: a LocalCluster)")
    parser.add_argument("--out", default="results", help="results folder (default: results); the study "
                                                         "writes into OUT/<study name>/")
    parser.add_argument("--retry-failed", action="store_true",
                        help="recompute runs recorded as error, exception, timeout, crashed or failed")
    parser.add_argument("--no-figures", action="store_true", help="write the summary only")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--allow-code", action="store_true",
                        help="run the Python code the study names (controller.type = \"python\" in a "
                             "run); without it such a study is refused")
    from ..config.overrides import add_set_argument

    add_set_argument(parser, "study (a study key such as monte_carlo.runs, or a key of the base scenario "
                             "such as stop_time, applied before [set] and the sweeps)")


def batch_main(args: argparse.Namespace) -> int:
    """`heli3dof batch`: 0 when every run has a result and none failed (diverged runs are results),
    1 when some failed (error, exception, timeout, crashed, failed), 2 for a bad study (raised as
    Heli3DoFError for the CLI to print), 130 when interrupted (what is on disk is kept)."""
    from ..config.study_schema import load_study

    if args.scheduler and args.backend != "dask":
        raise ConfigError(None, "--scheduler", args.scheduler, "only with --backend dask")
    from ..config.overrides import parse_assignments

    study = load_study(args.study, parse_assignments(getattr(args, "set", None) or []))
    try:
        o = run_batch(study, Path(args.out), workers=args.workers, backend=args.backend,
                      scheduler=args.scheduler, progress=not args.quiet, retry_failed=args.retry_failed,
                      figures=False if args.no_figures else None, allow_code=args.allow_code)
    except KeyboardInterrupt:
        print(f"{study.name}: interrupted; finished runs are on disk, run the same command again to "
              "complete the study", file=sys.stderr)
        return 130
    counts = ", ".join(f"{n} {s}" for s, n in sorted(o.statuses.items()))
    print(f"{study.name}: {o.runs} runs ({counts}); {o.computed} computed now with {o.backend} x "
          f"{o.workers}, {o.reused} from disk, {o.elapsed:.1f} s ({o.runs_per_second:.1f} runs/s)")
    for (status, _), (n, first, text) in o.failures.items():
        print(f"  {n} {status}{' like' if n > 1 else ''}: run {first}: {text}")
    for metric, runs in o.worst.items():
        if runs:
            run_id, value, status, limits = runs[0]
            what = ", ".join(x for x in (status if status != "ok" else "", limits) if x)
            print(f"  worst {metric}: run {run_id}, {value or 'none'}{f' ({what})' if what else ''}")
    print(f"  summary: {o.folder / SUMMARY}")
    for path in o.files:
        if path.suffix in (".png", ".svg"):
            print(f"  figure: {path}")
    return 1 if o.failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m heli3dof.studies.command STUDY ...` (the same as `heli3dof batch`)."""
    parser = argparse.ArgumentParser(prog="python -m heli3dof.studies.command", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_batch_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return batch_main(args)
    except Heli3DoFError as exc:
        print(f"heli3dof: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
