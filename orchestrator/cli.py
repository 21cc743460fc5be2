"""The `heli3dof` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from .errors import Heli3DoFError


def _build_fmu(args: argparse.Namespace) -> None:
    from .fmu_build import build_fmus

    for path in build_fmus(Path(args.out) if args.out else Path("build/fmu").resolve()).values():
        print(path)


def _info(args: argparse.Namespace) -> None:
    from fmpy import dump

    dump(args.fmu)


def _demo(args: argparse.Namespace) -> None:
    from .demo import run_demo

    run_demo(Path(args.out))


def parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(prog="heli3dof", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build-fmu", help="build Heli3DoF.fmu (FMI 2.0) and Heli3DoF-fmi3.fmu (FMI 3.0)")
    b.add_argument("--out", help="output folder (default: build/fmu)")
    b.set_defaults(run=_build_fmu)

    i = sub.add_parser("info", help="print an FMU's interface")
    i.add_argument("fmu")
    i.set_defaults(run=_info)

    d = sub.add_parser("demo", help="the main job: build the FMU and run the paper's experiment")
    d.add_argument("--out", default="results", help="folder for results and figures")
    d.set_defaults(run=_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: user errors print one clear message and exit 2, without a traceback."""
    args = parser().parse_args(argv)
    try:
        args.run(args)
    except Heli3DoFError as exc:
        print(f"heli3dof: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
