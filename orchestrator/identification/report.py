"""What an identification leaves: its report (text and JSON summary), the identified parameter set
as a `models/<name>.toml` file with where its values came from, and the figure of measured
against fitted angles."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError, Heli3DoFError
from ..model.variables import parameter_defaults, parameter_names
from .groups import ANGLES, GROUPS, MODEL_GROUPS
from .identify import Identification


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def report_text(ident: Identification) -> str:
    """The identification in a few lines: groups with 95 % intervals, residuals, the mapped set."""
    r = ident.fit
    lines = [f"identified '{ident.parameters.name}' ({r.model} model) from {len(ident.logs)} log(s), "
             f"{r.seconds_used:g} s in {r.n_windows} windows of {r.window:g} s; fit {r.wall_time:.2f} s, "
             f"{r.nfev} evaluations",
             f"  prior: {ident.prior.name}" + (f" with {_kv(ident.overrides)}" if ident.overrides else ""),
             "  group          estimate      95 % interval                   prior        unit"]
    for g in MODEL_GROUPS[r.model]:
        v, prior = r.groups[g], r.prior_groups[g]
        if g in r.free:
            lo, hi = r.ci95[g]
            ci = f"[{lo:.6g}, {hi:.6g}]"
            rel = f" (+-{100 * 1.96 * r.std[g] / r.scales[g]:.2g} % of size)"
        else:
            ci, rel = "fixed", ""
        lines.append(f"  {g:<13}  {v:<12.6g}  {ci:<30}  {prior:<11.6g}  {GROUPS[g].unit}{rel}")
    lines.append("  residual RMS (rad, elevation/pitch/travel): "
                 + "; ".join(f"{n}: " + " / ".join(f"{x:.3g}" for x in rms) for n, rms in r.rms.items()))
    lines.append(f"  intervals: Newey-West over {r.bandwidth} lags (variance x{r.variance_factor:.3g} of the "
                 f"white-noise one); condition of the scaled Jacobian {r.condition:.3g}")
    p = ident.parameters
    anchors = ", ".join(f"{k} = {_fmt(p[k])}" for k in ("g", "L_a", "L_h"))
    total = _fmt(p["M_f"] + p["M_b"])
    lines.append(f"  parameters (anchored on the prior's {anchors}, M_f + M_b = {total}):")
    lines.append("    " + ", ".join(f"{k} = {_fmt(p[k])}" for k in
                                    ("K_t", "M_w", "L_w", "M_f", "M_b", "b_e", "b_p", "b_t", "tau_m")))
    lines.append(f"    J_e = {p.J_e:.5g} kg.m^2, J_p = {p.J_p:.5g} kg.m^2, hover u0 = {p.u0:.5g} V")
    lines += [f"  note: {n}" for n in ident.notes]
    return "\n".join(lines)


def _kv(d: Mapping[str, float]) -> str:
    return ", ".join(f"{k} = {_fmt(v)}" for k, v in d.items())


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def parameter_set_text(ident: Identification) -> str:
    """The TOML of the identified set (comment block, name, description, [parameters],
    [identification])."""
    p, r = ident.parameters, ident.fit
    defaults = parameter_defaults()
    always = ("g", "K_t", "M_f", "M_b", "M_w", "L_a", "L_h", "L_w", "b_e", "b_p", "b_t", "tau_m", "model")
    keys = [k for k in parameter_names() if k in always or (k in defaults and p[k] != defaults[k])]
    units = {"g": "m/s^2", "K_t": "N/V", "M_f": "kg", "M_b": "kg", "M_w": "kg", "L_a": "m", "L_h": "m",
             "L_w": "m", "b_e": "N.m.s/rad", "b_p": "N.m.s/rad", "b_t": "N.m.s/rad", "tau_m": "s",
             "V_max": "V"}
    how = {"K_t": "solved: thrust_p J_p / L_h", "M_w": "solved from thrust_e, gravity_e",
           "L_w": "solved from thrust_e, gravity_e", "g": "prior (anchor)", "L_a": "prior (anchor)",
           "L_h": "prior (anchor)", "b_e": "friction_e J_e", "b_p": "friction_p J_p", "b_t": "friction_t J_e",
           "tau_m": "tau_m", "model": f"{r.model} model"}
    if r.model == "nonlinear":
        how["M_f"] = how["M_b"] = "prior M_f + M_b (anchor), M_f - M_b from gravity_p"
    else:
        how["M_f"] = how["M_b"] = "prior (anchor)"
    out = [f'# Parameter set "{p.name}": identified by `heli3dof identify` ({ident.date}).', "#",
           f"# Logs: {', '.join(ident.log_files)}",
           f"# Fit: {r.model} plant equations, simulation error over {r.n_windows} windows of {r.window:g} s "
           f"({r.seconds_used:g} s of log), RK4 at the log's sample time;",
           f"#      {r.nfev} evaluations, {r.wall_time:.2f} s. Residual RMS (rad, elevation/pitch/travel): "
           + "; ".join(" / ".join(f"{x:.3g}" for x in rms) for rms in r.rms.values()) + ".",
           f"# Prior: {ident.prior.name}" + (f" with {_kv(ident.overrides)}" if ident.overrides else "")
           + "; it anchors the scale that motion cannot show:",
           "#        g, L_a, L_h and M_f + M_b are the prior's; K_t, M_w, L_w, M_f - M_b and the frictions",
           "#        are solved from the identified groups (docs/identification.md).",
           "# Identified groups (estimate, 95 % interval):"]
    for g in MODEL_GROUPS[r.model]:
        if g in r.free:
            lo, hi = r.ci95[g]
            ci = f"[{lo:.6g}, {hi:.6g}]"
        else:
            ci = "fixed"
        out.append(f"#   {g:<11} = {r.groups[g]:<12.6g} {ci} {GROUPS[g].unit}   ({GROUPS[g].formula})")
    out += [f"# Note: {n}" for n in ident.notes]
    out += [f"# Derived: J_e = {p.J_e:.5g} kg.m^2, J_p = {p.J_p:.5g} kg.m^2, hover voltage "
            f"u0 = {p.u0:.5g} V.", "",
            f"name = {_toml_str(p.name)}", f"description = {_toml_str(p.description)}", "", "[parameters]"]
    for k in keys:
        v = p[k]
        text = str(int(v)) if k == "model" else repr(float(v))
        notes = [x for x in (units.get(k, ""), how.get(k, "")) if x]
        comment = "  # " + ", ".join(notes) if notes else ""
        out.append(f"{k} = {text}{comment}")
    out += ["", "[identification]", f"date = {_toml_str(ident.date)}", f"model = {_toml_str(r.model)}",
            f"prior = {_toml_str(ident.prior.name)}",
            "logs = [" + ", ".join(_toml_str(f) for f in ident.log_files) + "]",
            f"window = {r.window!r}", f"windows = {r.n_windows}", f"wall_time = {r.wall_time!r}",
            "free = [" + ", ".join(_toml_str(g) for g in r.free) + "]", "", "[identification.groups]"]
    for g in MODEL_GROUPS[r.model]:
        if g in r.free:
            lo, hi = r.ci95[g]
            out.append(f"{g} = {{ value = {r.groups[g]!r}, std = {r.std[g]!r}, ci95 = [{lo!r}, {hi!r}], "
                       f"unit = {_toml_str(GROUPS[g].unit)} }}")
        else:
            out.append(f"{g} = {{ value = {r.groups[g]!r}, fixed = true, "
                       f"unit = {_toml_str(GROUPS[g].unit)} }}")
    return "\n".join(out) + "\n"


def write_parameter_set(path: str | Path, ident: Identification, force: bool = False) -> Path:
    """Write the identified set as a parameter set file (atomically). An existing file that
    `identify` did not write is kept unless `force`."""
    from .._toml import tomllib
    from ..atomic import atomic_file

    path = Path(path)
    if path.exists() and not force:
        try:
            with open(path, "rb") as f:
                ours = "identification" in tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError):
            ours = False
        if not ours:
            raise ConfigError(None, "--out", str(path), "a new file, or one written by `heli3dof identify` "
                              "(this one was not: use --force to replace it)")
    text = parameter_set_text(ident)
    try:
        with atomic_file(path) as f:
            f.write(text)
    except OSError as exc:
        raise Heli3DoFError(f"cannot write {path}: {exc}") from None
    return path


def plot_fit(ident: Identification, path: str | Path) -> Path:
    """Measured (grey) against fitted (coloured, restarted per window) angles, one column per log,
    and the residuals."""
    import matplotlib as mpl
    from matplotlib.figure import Figure

    from ..output.plots import STYLE, save

    r = ident.fit
    n = len(ident.logs)
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=(5.5 * n + 1.0, 9.0), layout="constrained")
        axes = fig.subplots(4, n, squeeze=False, sharex="col")
        colours = ("#1f77b4", "#d62728", "#2ca02c")
        for j, (lg, (t, fitted)) in enumerate(zip(ident.logs, r.fitted, strict=True)):
            for c, angle in enumerate(ANGLES):
                ax = axes[c, j]
                ax.plot(lg.time, lg.y[:, c], color="0.6", lw=2.2, label="measured")
                ax.plot(t, fitted[:, c], color=colours[c], lw=1.0, label="fitted")
                ax.set_ylabel(f"{angle} (rad)")
                if c == 0:
                    rms = ", ".join(f"{x:.2g}" for x in r.rms[lg.name])
                    ax.set_title(f"{lg.name}\nresidual RMS {rms} rad", fontsize=9)
                    ax.legend(loc="best")
                axes[3, j].plot(t, lg.y[:, c] - fitted[:, c], color=colours[c], lw=0.6, label=angle)
            axes[3, j].set_ylabel("residual (rad)")
            axes[3, j].set_xlabel("time (s)")
            axes[3, j].legend(loc="best", ncols=3)
        est = ", ".join(f"{g} {r.groups[g]:.4g}" for g in r.free[:4])
        fig.suptitle(f"{ident.parameters.name}: measured vs fitted ({r.model}; {est} ...)", fontsize=10)
        return save(fig, Path(path))


def summary(ident: Identification) -> dict[str, Any]:
    """A plain dict of the estimate (for JSON reports and studies)."""
    r = ident.fit
    return {"name": ident.parameters.name, "model": r.model, "groups": r.groups, "free": list(r.free),
            "std": r.std, "ci95": {k: list(v) for k, v in r.ci95.items()}, "rms": r.rms,
            "parameters": dict(ident.parameters.values), "wall_time": r.wall_time, "notes": ident.notes}
