"""`heli3dof identify`: the command's arguments and what it runs (docs/identification.md)."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Sequence
from pathlib import Path

from ..errors import ConfigError
from ..paths import MODELS as MODELS_DIR
from ..paths import RESULTS
from .groups import MODELS


def _parse_fixes(items: Sequence[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise ConfigError(None, "--fix", item, "NAME=VALUE with a finite number, e.g. --fix b_t=0 or "
                              "--fix friction_t=0.2")
        out[name.strip()] = value
    return out


def add_identify_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `heli3dof identify`."""
    parser.add_argument("logs", nargs="+", metavar="LOG", help="CSV logs (time, V_f, V_b and the angles)")
    parser.add_argument("--model", choices=MODELS, default="nonlinear",
                        help="plant equations fitted (default: nonlinear); linear writes a model = 0 set")
    parser.add_argument("--prior", default="nominal",
                        help="parameter set for everything not identified (default: nominal)")
    parser.add_argument("--fix", action="append", metavar="NAME=VALUE", default=[],
                        help="hold a group (e.g. friction_t=0) or a plant parameter (b_t=0, L_a=0.66) fixed; "
                             "repeatable")
    parser.add_argument("--free", action="append", metavar="GROUP", default=[],
                        help="also estimate GROUP (tau_m: the motor lag); repeatable")
    parser.add_argument("--column", action="append", metavar="ROLE=NAME", default=[],
                        help="the log's column for a role (time, V_f, V_b, elevation, pitch, travel), "
                             "e.g. --column elevation=eps_meas; repeatable")
    parser.add_argument("--window", type=float, default=1.0, metavar="S",
                        help="length of the fitted windows, s (default: 1)")
    parser.add_argument("--out", default=None, metavar="TOML",
                        help="parameter set file written (default: models/<name>.toml)")
    parser.add_argument("--name", default=None, help="name of the set (default: the --out file's stem, "
                        "else 'identified')")
    parser.add_argument("--figure", default=None, metavar="PATH",
                        help="figure of measured vs fitted angles (default: results/identify/<name>-fit.png)")
    parser.add_argument("--no-figure", action="store_true", help="write no figure")
    parser.add_argument("--force", action="store_true", help="replace an --out file not written by identify")


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def identify_main(args: argparse.Namespace) -> int:
    """`heli3dof identify`: fit, write the set and the figure, print the report."""
    from .identify import identify  # the fit (scipy) only when the command runs, not for --help
    from .report import plot_fit, report_text, write_parameter_set

    name = args.name or (Path(args.out).stem if args.out else "identified")
    if not _NAME.match(name):
        raise ConfigError(None, "--name", name,
                          "letters, digits, '.', '_', '-' (it names the set and its file)")
    out = Path(args.out) if args.out else MODELS_DIR / f"{name}.toml"
    if out.suffix != ".toml":
        raise ConfigError(None, "--out", str(out), "a .toml file (a parameter set)")
    ident = identify(args.logs, prior=args.prior, model=args.model, fix=_parse_fixes(args.fix),
                     free=tuple(args.free), window=args.window, name=name, columns=args.column)
    written = [write_parameter_set(out, ident, force=args.force)]
    if not args.no_figure:
        figure = Path(args.figure) if args.figure else RESULTS / "identify" / f"{name}-fit.png"
        written.append(plot_fit(ident, figure))
    print(report_text(ident))
    print("  files: " + ", ".join(str(p) for p in written))
    return 0
