"""Identification: logs made by the plant FMU with a known, perturbed parameter set are identified
back (groups within 1 % with encoder quantisation, within honest 95 % intervals with noise), the
identified set is a normal parameter set (plant, design model, mismatch study), and bad logs get
clear messages."""

from __future__ import annotations

import argparse
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from heli3dof._toml import tomllib
from heli3dof.config.scenario_schema import load_scenario
from heli3dof.errors import ConfigError, Heli3DoFError
from heli3dof.experiment.run import run_scenario
from heli3dof.identification.command import add_identify_arguments, identify_main
from heli3dof.identification.groups import GROUPS, group_scales, groups_of
from heli3dof.identification.identify import IdentificationError, identify, parameters_from_groups
from heli3dof.identification.logs import LogError, make_log, read_log
from heli3dof.model.params import load_parameter_set
from heli3dof.paths import SCENARIOS

NOMINAL = load_parameter_set("nominal")
#: The "rig": every group moved off the prior (heavier thrust, counterweight, unequal rotors,
#: friction on all three axes).
# The fit's model has no mechanical stops: the rig of these logs has its pitch stops out of reach
# (the release's overshoot would touch the 0.5585 rad stop by 0.1 mrad with these masses).
TRUE = NOMINAL.with_overrides({"K_t": 0.125, "M_w": 1.95, "M_f": 0.74, "M_b": 0.70, "b_e": 0.3, "b_p": 0.01,
                               "b_t": 0.2, "rho_min": -1000.0, "rho_max": 1000.0}, name="rig")
TRUE_GROUPS = groups_of(TRUE.values)
STEPS = SCENARIOS / "identify-steps.toml"
RELEASE = SCENARIOS / "identify-release.toml"


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Noise-free logs (encoder quantisation only) of the rig, by the builtin FMU."""
    folder = tmp_path_factory.mktemp("logs")
    return {"steps": make_log(STEPS, folder / "steps.csv", parameters=TRUE),
            "release": make_log(RELEASE, folder / "release.csv", parameters=TRUE)}


def relative_errors(groups: dict[str, float], free: tuple[str, ...]) -> dict[str, float]:
    return {g: abs(groups[g] - TRUE_GROUPS[g]) / abs(TRUE_GROUPS[g]) for g in free}


# --- the groups and their mapping back ------------------------------------------------------

def test_groups_map_back_to_the_parameters():
    values, notes = parameters_from_groups(TRUE_GROUPS, NOMINAL.values)
    assert not notes
    for name in ("K_t", "M_w", "L_w", "M_f", "M_b", "b_e", "b_p", "b_t"):
        assert values[name] == pytest.approx(TRUE[name], rel=1e-12), name
    # a common factor on every mass and on K_t is invisible: the prior's total mass anchors it
    masses = ("K_t", "M_f", "M_b", "M_w", "b_e", "b_p", "b_t")
    scaled = TRUE.with_overrides({k: 1.3 * TRUE[k] for k in masses})
    assert groups_of(scaled.values) == pytest.approx(TRUE_GROUPS, rel=1e-12)
    values, _ = parameters_from_groups(groups_of(scaled.values), NOMINAL.values)
    assert values["K_t"] == pytest.approx(TRUE["K_t"], rel=1e-12)


def test_inconsistent_groups_are_refused():
    bad = {**TRUE_GROUPS, "thrust_e": 10 * TRUE_GROUPS["thrust_e"]}  # J_e below (M_f+M_b) L_a^2
    with pytest.raises(IdentificationError, match="counterweight"):
        parameters_from_groups(bad, NOMINAL.values)


# --- round trips ------------------------------------------------------------------------------

def test_identifies_the_groups_within_1_percent_without_noise(logs: dict[str, Path]):
    start = time.perf_counter()
    ident = identify([logs["steps"], logs["release"]], "nominal", name="rig-id")
    wall = time.perf_counter() - start
    fit = ident.fit
    assert fit.free == ("thrust_e", "gravity_e", "friction_e", "thrust_p", "gravity_p", "friction_p",
                        "friction_t")
    errors = relative_errors(fit.groups, fit.free)
    assert max(errors.values()) < 0.01, errors
    # the set: K_t, M_w, L_w, M_f - M_b and the frictions solved for, the anchors kept
    p = ident.parameters
    for name in ("K_t", "M_w", "L_w", "M_f", "M_b", "b_e", "b_p", "b_t"):
        assert p[name] == pytest.approx(TRUE[name], rel=0.01), name
    assert (p["g"], p["L_a"], p["L_h"]) == (NOMINAL["g"], NOMINAL["L_a"], NOMINAL["L_h"])
    assert groups_of(p.values) == pytest.approx(fit.groups, rel=1e-9)
    # residuals at the encoder resolution: q / sqrt(12) = 4.4e-4 rad (elevation, pitch), 2.2e-4 (travel)
    for rms in fit.rms.values():
        assert rms[0] < 7e-4 and rms[1] < 7e-4 and rms[2] < 3.5e-4
    assert wall < 30.0
    print(f"\nnoise-free: max group error {100 * max(errors.values()):.3f} %, fit {wall:.2f} s "
          f"({fit.seconds_used:g} s of log)")


def test_confidence_intervals_cover_the_truth_over_seeds(tmp_path: Path):
    """8 seeds of 8 s logs with 2 mrad noise before quantisation: the 95 % intervals cover."""
    covered, total, worst, times = 0, 0, 0.0, []
    for seed in range(8):
        log = make_log(STEPS, tmp_path / f"noisy{seed}.csv", parameters=TRUE, noise_std=0.002,
                       seed=100 + seed, stop_time=8.0)
        start = time.perf_counter()
        fit = identify([log], "nominal").fit
        times.append(time.perf_counter() - start)
        for g in fit.free:
            lo, hi = fit.ci95[g]
            covered += lo <= TRUE_GROUPS[g] <= hi
            total += 1
            worst = max(worst, abs(fit.groups[g] - TRUE_GROUPS[g]) / fit.std[g])
        # with noise the groups are still close: within 3 % (of their size) each
        assert max(abs(fit.groups[g] - TRUE_GROUPS[g]) / fit.scales[g] for g in fit.free) < 0.03
    assert covered / total >= 0.8, f"{covered}/{total} intervals cover"
    assert worst < 4.5
    print(f"\ncoverage of the 95 % intervals: {covered}/{total}, worst |error|/std {worst:.2f}, "
          f"fit {np.mean(times):.2f} s per 8 s log")


def test_linear_model_and_motor_lag(tmp_path: Path):
    """--model linear on a log of the FMU's linear model, and the motor lag estimated (--free)."""
    linear = TRUE.with_overrides({"model": 0})
    log = make_log(STEPS, tmp_path / "linear.csv", parameters=linear)
    ident = identify([log], "nominal", model="linear")
    assert "gravity_p" not in ident.fit.groups and ident.parameters["model"] == 0
    assert max(relative_errors(ident.fit.groups, ident.fit.free).values()) < 0.01
    lagged = TRUE.with_overrides({"tau_m": 0.05})
    log = make_log(STEPS, tmp_path / "lag.csv", parameters=lagged, stop_time=12.0)
    ident = identify([log], "nominal", free=("tau_m",))
    assert "tau_m" in ident.fit.free
    assert ident.fit.groups["tau_m"] == pytest.approx(0.05, rel=0.03)
    assert ident.parameters["tau_m"] == pytest.approx(0.05, rel=0.03)


def test_fixed_groups_stay_fixed(logs: dict[str, Path]):
    ident = identify([logs["steps"]], "nominal", fix={"friction_t": TRUE_GROUPS["friction_t"], "b_p": 0.01})
    fit = ident.fit
    assert "friction_t" not in fit.free and "friction_p" not in fit.free
    assert fit.groups["friction_t"] == TRUE_GROUPS["friction_t"]
    assert fit.groups["friction_p"] == pytest.approx(0.01 / NOMINAL.J_p)  # b_p over the prior's J_p
    assert ident.overrides == {"b_p": 0.01}


def test_the_same_log_from_another_fmu(tmp_path: Path):
    """make_log drives any plant FMU: the FMI 3 build gives the FMI 2 build's log."""
    a = make_log(STEPS, tmp_path / "fmi2.csv", parameters=TRUE, stop_time=2.0)
    b = make_log(STEPS, tmp_path / "fmi3.csv", parameters=TRUE, stop_time=2.0, fmu="builtin-fmi3")
    assert a.read_text() == b.read_text()


# --- the identified set in use ----------------------------------------------------------------

def test_cli_writes_a_normal_parameter_set(logs: dict[str, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]):
    parser = argparse.ArgumentParser()
    add_identify_arguments(parser)
    out, figure = tmp_path / "models" / "rig.toml", tmp_path / "fit.png"
    args = parser.parse_args([str(logs["steps"]), "--out", str(out), "--figure", str(figure),
                              "--column", "elevation=elevation_meas"])
    assert identify_main(args) == 0
    printed = capsys.readouterr().out
    assert "thrust_e" in printed and "95 % interval" in printed and str(out) in printed
    assert figure.stat().st_size > 20_000
    p = load_parameter_set(out)
    assert p.name == "rig" and p["K_t"] == pytest.approx(TRUE["K_t"], rel=0.01)
    text = out.read_text()
    assert "steps.csv" in text and "# Identified groups (estimate, 95 % interval):" in text
    record = tomllib.loads(text)["identification"]
    assert record["model"] == "nonlinear"
    lo, hi = record["groups"]["thrust_e"]["ci95"]
    assert lo < TRUE_GROUPS["thrust_e"] < hi
    # written again: a file of identify is replaced, a hand-made one only with --force
    assert identify_main(parser.parse_args([str(logs["steps"]), "--out", str(out), "--no-figure"])) == 0
    hand = tmp_path / "hand.toml"
    hand.write_text((SCENARIOS.parent / "models" / "nominal.toml").read_text())
    args = parser.parse_args([str(logs["steps"]), "--out", str(hand), "--no-figure"])
    with pytest.raises(ConfigError, match="--force"):
        identify_main(args)

    # plant of a scenario, design model, mismatch study: design on nominal, plant identified; redesign
    for design in ("nominal", str(out)):
        scenario = tmp_path / f"use-{Path(design).stem}.toml"
        scenario.write_text(f'stop_time = 3.0\n[plant]\nparameters = "{out}"\n'
                            f'[design]\nparameters = "{design}"\n'
                            '[[disturbance]]\ntype = "clay"\ntime = 1.0\n')
        s = load_scenario(scenario)
        assert s.plant.parameters["K_t"] == p["K_t"]
        assert s.controller.design_parameters["K_t"] == (NOMINAL["K_t"] if design == "nominal" else p["K_t"])
        result = run_scenario(s)
        assert result.status == "ok" and np.abs(result["elevation"]).max() < 0.1


# --- bad logs ---------------------------------------------------------------------------------

HEADER = '"time","V_f","V_b","elevation","pitch","travel"'


def write_log(path: Path, rows: list[list[object]], header: str = HEADER) -> Path:
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n")
    return path


def good_rows(n: int = 50) -> list[list[object]]:
    return [[k * 0.001, 4.2, 4.2, 0.0, 0.0, 0.0] for k in range(n)]


def test_log_with_missing_columns(tmp_path: Path):
    path = write_log(tmp_path / "a.csv", [r[:5] for r in good_rows()], HEADER.rsplit(",", 1)[0])
    with pytest.raises(LogError) as info:
        read_log(path)
    message = str(info.value)
    assert str(path) in message and "travel (looked for 'travel_meas' or 'travel')" in message
    assert "--column" in message and "It has: time, V_f, V_b, elevation, pitch" in message
    with pytest.raises(LogError, match="'eps' \\(from --column\\)"):
        read_log(path, ["elevation=eps"])
    with pytest.raises(ConfigError, match="ROLE=COLUMN"):
        read_log(path, ["elevation"])
    with pytest.raises(ConfigError, match="ROLE one of"):
        read_log(path, ["height=eps"])


def test_log_with_non_monotonic_time(tmp_path: Path):
    rows = good_rows()
    rows[10][0], rows[11][0] = rows[11][0], rows[10][0]
    with pytest.raises(LogError, match=r"column 'time' \(time\), line 13: 0.01 s after 0.011 s; allowed: "
                                       "strictly increasing"):
        read_log(write_log(tmp_path / "b.csv", rows))
    rows = good_rows()
    for r in rows[20:]:
        r[0] += 0.0005
    with pytest.raises(LogError, match="sample time varies"):
        read_log(write_log(tmp_path / "c.csv", rows))


def test_log_with_nans_and_text(tmp_path: Path):
    rows = good_rows()
    rows[5][4] = "nan"
    rows[7][4] = ""
    with pytest.raises(LogError, match=r"column 'pitch' \(pitch\), line 7: value 'nan'; allowed: a finite "
                                       r"number \(2 such values"):
        read_log(write_log(tmp_path / "d.csv", rows))


def test_log_with_disturbance_torque(tmp_path: Path):
    rows = [[*r, 0.0 if k < 30 else 0.647] for k, r in enumerate(good_rows())]
    header = '"time","V_f","V_b","elevation","pitch","travel","w_d"'
    with pytest.raises(LogError, match=r"column 'w_d' \(w_d\), line 32: 0.647 N.m; allowed: 0"):
        read_log(write_log(tmp_path / "e.csv", rows, header))


def test_short_or_empty_logs(tmp_path: Path):
    with pytest.raises(LogError, match="at least 3 samples"):
        read_log(write_log(tmp_path / "f.csv", good_rows(2)))
    (tmp_path / "g.csv").write_text("")
    with pytest.raises(LogError, match="empty"):
        read_log(tmp_path / "g.csv")
    with pytest.raises(LogError, match="no such log file"):
        read_log(tmp_path / "missing.csv")
    with pytest.raises(IdentificationError, match="too short for one window of 1 s"):
        identify([write_log(tmp_path / "h.csv", good_rows(200))])


def test_too_little_excitation_names_the_groups(tmp_path: Path):
    """Hover with the matched plant: nothing moves; elevation steps only: pitch and travel do not."""
    text = STEPS.read_text()
    hover = re.sub(r"\[reference\.(elevation|travel)\].*?\n\n", "", text, flags=re.S)
    elevation_only = re.sub(r"\[reference\.travel\].*?\n\n", "", text, flags=re.S)
    for name, scenario, expected, absent in (
            ("hover", hover, ("thrust_e", "gravity_e", "friction_e", "thrust_p", "friction_t"), ()),
            ("elevation-only", elevation_only, ("thrust_p", "friction_p", "friction_t"),
             ("thrust_e (", "gravity_e (", "friction_e ("))):
        path = tmp_path / f"{name}.toml"
        path.write_text(scenario.replace('name = "identify-steps"', f'name = "{name}"'))
        log = make_log(path, tmp_path / f"{name}.csv", stop_time=6.0)
        with pytest.raises(IdentificationError) as info:
            identify([log])
        message = str(info.value)
        assert f"{name}.csv does not excite the plant enough" in message and "--fix" in message
        for g in expected:
            assert f"  - {g} ({GROUPS[g].formula}" in message, (name, g)
        for g in absent:
            assert g not in message, (name, g)
        if name == "hover":  # only u0 = gravity_e / (2 thrust_e) shows; the two weigh alike in the
            # weakest direction, so their order follows the last bits of the log
            assert re.search("only a combination of (thrust_e, gravity_e|gravity_e, thrust_e) is determined",
                             message), message


def test_bad_options_are_clear():
    parser = argparse.ArgumentParser()
    add_identify_arguments(parser)
    for argv, key, allowed in (
            (["x.csv", "--fix", "K_t=0.1"], "--fix", "solved for"),
            (["x.csv", "--fix", "mass=1"], "--fix", "a group"),
            (["x.csv", "--fix", "b_t"], "--fix", "NAME=VALUE"),
            (["x.csv", "--fix", "b_t=-1"], "--fix", ">= 0"),
            (["x.csv", "--free", "K_t"], "--free", "a group of the nonlinear model"),
            (["x.csv", "--window", "0"], "--window", "> 0 s"),
            (["x.csv", "--out", "rig.json"], "--out", ".toml"),
            (["x.csv", "--name", "a b"], "--name", "letters")):
        with pytest.raises(ConfigError) as info:
            identify_main(parser.parse_args(argv))
        assert info.value.key == key and allowed in str(info.value), argv
    with pytest.raises(LogError, match="no such log file"):
        identify_main(parser.parse_args(["missing.csv"]))
    assert issubclass(LogError, Heli3DoFError)


def test_scales_are_positive():
    scales = group_scales(groups_of(NOMINAL.values))
    assert all(v > 0 and math.isfinite(v) for v in scales.values())


def test_shipped_chirp_scenario_identifies_the_nominal_groups(tmp_path: Path) -> None:
    """The voltage-chirp excitation alone, default windows: the groups within 0.5 %, and each
    95 % interval covers the truth."""
    log = make_log(SCENARIOS / "identify-chirp.toml", tmp_path / "chirp.csv")
    ident = identify([log], prior="nominal")
    truth = groups_of(load_parameter_set("nominal").values)
    for g in ("thrust_e", "gravity_e", "thrust_p"):
        assert ident.fit.groups[g] == pytest.approx(truth[g], rel=5e-3), g
    for g in ident.fit.free:
        lo, hi = ident.fit.ci95[g]
        assert lo <= truth[g] <= hi, g
