"""The scenario schema: good files load into the typed Scenario, every kind of bad file gives one
clear ConfigError naming the file, the key, the value and what is allowed."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from heli3dof.blocks.signals import PRBS, Chirp, Gusts, RateLimited, Steps, Sum
from heli3dof.config.scenario_schema import load_scenario
from heli3dof.errors import ConfigError
from heli3dof.experiment.build import build_loop
from heli3dof.paths import ROOT, SCENARIOS

SHIPPED = sorted(SCENARIOS.glob("*.toml"))


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(tmp_path: Path, text: str) -> ConfigError:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    exc = info.value
    message = str(exc)
    assert str(path) in message and f"key '{exc.key}'" in message and "allowed:" in message
    assert repr(exc.value) in message
    assert "\n" not in message  # one clear line
    return exc


# --- good files -----------------------------------------------------------------------------

@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenarios_load_and_build(path: Path):
    s = load_scenario(path)
    assert s.name == path.stem
    loop = build_loop(s)
    assert loop.stop_time == s.stop_time and loop.sample_time == 1e-3


def test_paper_scenario_values():
    s = load_scenario(SCENARIOS / "paper-exact.toml")
    assert s.stop_time == 30.0 and s.compensation == "exact" and s.plant.fmu == "builtin"
    assert s.plant.parameters.name == "nominal" and s.controller.design_parameters == s.plant.parameters
    (d,) = s.disturbances
    assert d.input == "w_d" and d.signal.type == "step" and d.signal.time == 5.0 and d.signal.value == 0.647
    assert s.observer.enabled and s.observer.method == "place" and len(s.observer.poles) == 7
    assert s.sensor.quantise and s.sensor.counts == (4096, 4096, 8192)
    assert s.output.every == 10 and s.output.signals[0] == "time"
    loop = build_loop(s)
    assert loop.u0 == pytest.approx(4.2039, abs=1e-4) and loop.compensator.mode == "exact"
    assert loop.disturbances["w_d"].step(4.999) == 0.0 and loop.disturbances["w_d"].step(5.0) == 0.647


def test_minimal_file_takes_the_defaults(tmp_path: Path):
    s = load_scenario(write(tmp_path, "stop_time = 2\n", "tiny.toml"))
    assert s.name == "tiny" and s.description == "" and s.compensation == "exact"
    assert s.controller.method == "riccati" and s.controller.sample_time == 1e-3
    assert s.elevation.type == "constant" and s.elevation.value == 0.0 and s.disturbances == ()
    assert s.max_angle == math.inf and s.max_rate == 50.0  # no angle limit: the stops bound the angles
    assert s.output.formats == ("csv", "mat", "json", "png") and s.output.every == 1


def test_docs_example_loads(tmp_path: Path):
    text = (ROOT / "docs" / "scenarios.md").read_text()
    match = re.search(r"## A complete example\n\n```toml\n(.*?)```", text, re.S)
    assert match, "docs/scenarios.md lost its complete example"
    s = load_scenario(write(tmp_path, match.group(1)))
    assert s.plant.parameters["tau_m"] == 0.05 and s.travel.rate_limit == 0.5
    assert isinstance(build_loop(s).disturbances["w_d"], Sum)


def test_docs_excitation_example_loads(tmp_path: Path):
    text = (ROOT / "docs" / "scenarios.md").read_text()
    match = re.search(r"## `\[\[excitation\]\]`.*?```toml\n(.*?)```", text, re.S)
    assert match, "docs/scenarios.md lost its excitation example"
    s = load_scenario(write(tmp_path, "stop_time = 25\n" + match.group(1)))
    assert [e.input for e in s.excitations] == ["both", "V_f", "V_b"]
    loop = build_loop(s)
    assert loop.excitation["V_b"].step(22.0) == 0.2 and loop.excitation["V_f"].step(22.0) == 0.0


def test_clay_uses_the_plants_g_and_arm_and_design_may_differ(tmp_path: Path):
    s = load_scenario(write(tmp_path, """
stop_time = 3
[plant.overrides]
L_a = 0.7
[design]
parameters = "nominal"
[[disturbance]]
type = "clay"
time = 1.0
mass = 0.2
[[disturbance]]
input = "w_t"
type = "gust"
amplitude = 0.1
duration = 0.5
rate = 2
seed = 3
"""))
    assert s.plant.parameters["L_a"] == 0.7 and s.controller.design_parameters["L_a"] == 0.66
    loop = build_loop(s)
    clay = loop.disturbances["w_d"]
    assert isinstance(clay, Steps) and clay.step(1.0) == pytest.approx(0.2 * 9.81 * 0.7)
    assert isinstance(loop.disturbances["w_t"], Gusts)
    assert loop.compensator.gain == pytest.approx(1.0 / (2 * 0.1188 * 0.66))  # the design's arm


def test_excitations_load_and_build_one_block_per_motor(tmp_path: Path):
    s = load_scenario(write(tmp_path, """
stop_time = 5
[[excitation]]
type = "chirp"
amplitude = 0.5
f0 = 0.2
f1 = 3
duration = 2
[[excitation]]
input = "V_f"
type = "steps"
times = [1, 2]
values = [0.1, -0.1]
[[excitation]]
input = "V_b"
type = "prbs"
amplitude = 0.2
bit_time = 0.05
start = 3
duration = 1
seed = 2
[[excitation]]
input = "V_b"
type = "ramp"
start = 4
slope = 0.1
"""))
    assert [(e.input, e.signal.type) for e in s.excitations] == [
        ("both", "chirp"), ("V_f", "steps"), ("V_b", "prbs"), ("V_b", "ramp")]
    chirp = s.excitations[0].signal
    assert (chirp.amplitude, chirp.f0, chirp.f1, chirp.start, chirp.duration) == (0.5, 0.2, 3.0, 0.0, 2.0)
    loop = build_loop(s)
    f, b = loop.excitation["V_f"], loop.excitation["V_b"]
    assert isinstance(f, Sum) and isinstance(f.parts[0], Chirp) and isinstance(b, Sum)
    assert isinstance(b.parts[1], PRBS) and f.parts[0] is not b.parts[0]  # a block per motor
    t = np.arange(5001) * 1e-3
    c = Chirp(0.5, 0.2, 3.0, 2.0).sample(t)
    steps = np.where(t >= 2, -0.1, np.where(t >= 1, 0.1, 0.0))
    np.testing.assert_allclose(f.sample(t), c + steps, atol=1e-15)
    np.testing.assert_allclose(b.sample(t) - c, PRBS(0.2, 0.05, 1.0, 3.0, seed=2).sample(t)
                               + 0.1 * np.clip(t - 4.0, 0.0, None), atol=1e-14)
    assert load_scenario(write(tmp_path, "stop_time = 1\n")).excitations == ()
    assert build_loop(load_scenario(write(tmp_path, "stop_time = 1\n"))).excitation == {}


def test_matched_design_inherits_plant_overrides(tmp_path: Path):
    s = load_scenario(write(tmp_path, "stop_time = 1\n[plant.overrides]\nK_t = 0.15\n"
                                      "[design.overrides]\nb_e = 0.1\n"))
    assert s.controller.design_parameters["K_t"] == 0.15 and s.controller.design_parameters["b_e"] == 0.1
    assert s.plant.parameters["b_e"] == 0.0


def test_references_and_observer_variants(tmp_path: Path):
    s = load_scenario(write(tmp_path, """
stop_time = 5
[reference]
elevation = { type = "steps", times = [1, 2], values = [0.1, 0.2], rate_limit = 0.5 }
travel = { type = "ramp", start = 1, slope = 0.1, stop = 3 }
[observer]
poles = [-8, -9, [-10, 2], [-10, -2], -12, -13, -14]
[controller]
Q = [[10, 0, 0, 0, 0, 0, 0, 0], [0, 0.1, 0, 0, 0, 0, 0, 0], [0, 0, 200, 0, 0, 0, 0, 0],
     [0, 0, 0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 20, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0],
     [0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 2]]
R = [[0.05, 0], [0, 0.05]]
"""))
    loop = build_loop(s)
    assert isinstance(loop.reference.elevation, RateLimited)
    np.testing.assert_allclose(loop.reference.travel.sample(np.array([0.0, 2.0, 4.0])), [0.0, 0.1, 0.2])
    assert complex(-10, 2) in s.observer.poles
    assert loop.observer is not None
    placed = np.log(loop.observer.design.poles_d.astype(complex)) / 1e-3  # continuous equivalents
    asked = np.array(s.observer.poles)
    np.testing.assert_allclose(np.sort_complex(placed), np.sort_complex(asked), atol=1e-6)
    off = load_scenario(write(tmp_path, "stop_time = 1\n[observer]\nenabled = false\n"))
    assert off.compensation == "off" and build_loop(off).observer is None
    kalman = load_scenario(write(tmp_path, "stop_time = 1\n[observer]\nmethod = 'kalman'\n"
                                           "process_noise = [1e-5, 1e-5, 1e-5, 0.01]\n"))
    assert build_loop(kalman).observer is not None


# --- bad files ------------------------------------------------------------------------------

def test_missing_file(tmp_path: Path):
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "an existing scenario file" in str(info.value)


def test_unparsable_file(tmp_path: Path):
    """file:line:column and what TOML expected (column 15: the '2' after "stop_time = 1 ")."""
    path = write(tmp_path, "stop_time = 1 2\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.key == "file"
    assert str(info.value) == (f"{path}:1:15: not valid TOML: "
                               "Expected newline or end of document after a statement")


@pytest.mark.parametrize("text, key, value", [
    ("stop_time = 1\nstoptime = 2\n", "stoptime", 2),
    ("stop_time = 1\n[controler]\nmethod = 'lmi'\n", "controler", {"method": "lmi"}),
    ("stop_time = 1\n[observer]\nenable = true\n", "observer.enable", True),
    ("stop_time = 1\n[reference.elevation]\ntype = 'constant'\ntimes = [1]\n",
     "reference.elevation.times", [1]),
    ("stop_time = 1\n[[disturbance]]\ntype = 'step'\ntime = 1\nvalue = 1\nmass = 2\n",
     "disturbance[0].mass", 2),
    ("stop_time = 1\n[plant.overrides]\nKt = 0.1\n", "plant.overrides.Kt", 0.1),
    ("stop_time = 1\n[plant.variables]\nfront = 'V1'\n", "plant.variables.front", "V1"),
    ("stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = 1\nf0 = 0.1\nf1 = 1\nduration = 1\n"
     "frequency = 2\n", "excitation[0].frequency", 2),
    ("stop_time = 1\n[[excitation]]\ntype = 'step'\ntime = 1\nvalue = 1\n[[excitation]]\ntype = 'step'\n"
     "time = 1\nvalue = 1\nslope = 2\n", "excitation[1].slope", 2),
])
def test_unknown_keys_are_refused(tmp_path: Path, text: str, key: str, value: object):
    exc = error_of(tmp_path, text)
    assert exc.key == key and exc.value == value
    assert "known key" in exc.allowed or "one of" in exc.allowed


@pytest.mark.parametrize("method, key, value, applies", [
    ("kalman", "poles", [-1], "place"),
    ("place", "process_noise", [0, 0, 0, 1], "kalman"),
    ("place", "measurement_noise", [1, 1, 1], "kalman"),
])
def test_observer_key_of_the_other_method_says_so(tmp_path: Path, method: str, key: str, value: object,
                                                  applies: str):
    """A known key of [observer] that does not apply to the method is not called unknown."""
    exc = error_of(tmp_path, f"stop_time = 1\n[observer]\nmethod = '{method}'\n{key} = {value}\n")
    assert exc.key == f"observer.{key}" and exc.value == value
    assert exc.allowed.startswith(f"no '{key}' with observer.method = '{method}': it applies to "
                                  f"method = '{applies}' only")
    assert "known key" not in exc.allowed


@pytest.mark.parametrize("text, key", [
    ("stop_time = '30'\n", "stop_time"),
    ("stop_time = true\n", "stop_time"),
    ("stop_time = 1\nname = 3\n", "name"),
    ("stop_time = 1\nplant = 'builtin'\n", "plant"),
    ("stop_time = 1\n[sensor]\nquantise = 1\n", "sensor.quantise"),
    ("stop_time = 1\n[sensor]\ncounts = [4096, 4096.5, 8192]\n", "sensor.counts"),
    ("stop_time = 1\n[controller]\nQ = [1, 2, 3]\n", "controller.Q"),
    ("stop_time = 1\n[controller]\nR = 'identity'\n", "controller.R"),
    ("stop_time = 1\n[plant.overrides]\nK_t = 'a'\n", "plant.overrides.K_t"),
    ("stop_time = 1\n[reference]\nelevation = 'up'\n", "reference.elevation"),
    ("stop_time = 1\n[disturbance]\ntype = 'step'\n", "disturbance"),
    ("stop_time = 1\n[excitation]\ntype = 'step'\n", "excitation"),
    ("stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = '1 V'\nf0 = 0.1\nf1 = 1\nduration = 1\n",
     "excitation[0].amplitude"),
    ("stop_time = 1\n[output]\nformats = 'csv'\n", "output.formats"),
    ("stop_time = 1\n[plant.variables]\nV_f = 3\n", "plant.variables.V_f"),
])
def test_wrong_types_are_refused(tmp_path: Path, text: str, key: str):
    assert error_of(tmp_path, text).key == key


@pytest.mark.parametrize("text, key, allowed", [
    ("name = 'x'\n", "stop_time", "required"),
    ("stop_time = -1\n", "stop_time", "> 0"),
    ("stop_time = 1\nname = 'a b'\n", "name", "letters"),
    ("stop_time = 0.0005\n", "controller.sample_time", "<= stop_time"),
    ("stop_time = 1\n[plant]\nfmu = 'missing.fmu'\n", "plant.fmu", "existing .fmu"),
    ("stop_time = 1\n[plant]\nparameters = 'nosuchset'\n", "plant.parameters", "nominal"),
    ("stop_time = 1\n[plant.overrides]\nK_t = -1\n", "plant.overrides.K_t", "> 0"),
    ("stop_time = 1\n[plant]\nparameters = 'quanser-catalog'\n", "plant.parameters", "allow_negative_hover"),
    ("stop_time = 1\n[design]\nparameters = 'quanser-catalog'\n", "design.parameters", "hover voltage"),
    ("stop_time = 1\n[controller]\nmethod = 'lqr'\n", "controller.method", "'riccati', 'lmi'"),
    ("stop_time = 1\n[controller]\nR = [1, 0]\n", "controller.R", "> 0"),
    ("stop_time = 1\n[controller]\ndelay_samples = 2\n", "controller.delay_samples", "0 (the voltage"),
    ("stop_time = 1\n[controller]\ndelay_samples = -1\n", "controller.delay_samples", ">= 0"),
    ("stop_time = 1\n[controller]\nQ = [1, 1, 1, 1, 1, 1, 1, -1]\n", "controller.Q", ">= 0"),
    ("stop_time = 1\n[observer]\npoles = [-1, -2, -3, -4, -5, -6, 7]\n", "observer.poles", "negative"),
    ("stop_time = 1\n[observer]\npoles = [-1, -2, -3, -4, -5, -6, [-7, 1]]\n", "observer.poles", "conjugate"),
    ("stop_time = 1\n[compensation]\nmode = 'paper'\n", "compensation.mode", "'paper-eq14'"),
    ("stop_time = 1\n[observer]\nenabled = false\n[compensation]\nmode = 'exact'\n", "compensation.mode",
     "'off'"),
    ("stop_time = 1\n[reference.travel]\ntype = 'steps'\ntimes = [2, 1]\nvalues = [0, 1]\n",
     "reference.travel.times", "increasing"),
    ("stop_time = 1\n[reference.travel]\ntype = 'steps'\ntimes = [1]\nvalues = [0, 1]\n",
     "reference.travel.values", "1 finite"),
    ("stop_time = 1\n[reference.travel]\ntype = 'ramp'\nslope = 1\nrate_limit = 0\n",
     "reference.travel.rate_limit", "> 0"),
    ("stop_time = 1\n[[disturbance]]\ntype = 'wind'\n", "disturbance[0].type", "'gust'"),
    ("stop_time = 1\n[[disturbance]]\ntype = 'step'\ntime = 1\n", "disturbance[0].value", "required"),
    ("stop_time = 1\n[[disturbance]]\ntype = 'clay'\ntime = 1\ninput = 'w_p'\n", "disturbance[0].input",
     "'w_d'"),
    ("stop_time = 1\n[[disturbance]]\ntype = 'gust'\namplitude = 1\nduration = 0\nrate = 1\n",
     "disturbance[0].duration", "> 0"),
    ("stop_time = 1\n[[excitation]]\ninput = 'V_x'\ntype = 'step'\ntime = 1\nvalue = 1\n",
     "excitation[0].input", "'both', 'V_f', 'V_b'"),
    ("stop_time = 1\n[[excitation]]\ninput = 'w_d'\ntype = 'step'\ntime = 1\nvalue = 1\n",
     "excitation[0].input", "'V_f'"),
    ("stop_time = 1\n[[excitation]]\ntype = 'gust'\n", "excitation[0].type", "'chirp'"),
    ("stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = 1\nf0 = 0.1\nf1 = 0\nduration = 1\n",
     "excitation[0].f1", "> 0"),
    ("stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = 1\nf0 = 0.1\nf1 = -2\nduration = 1\n",
     "excitation[0].f1", "> 0 Hz"),
    ("stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = 1\nf0 = 0.1\nf1 = 1\nduration = -1\n",
     "excitation[0].duration", "> 0"),
    ("stop_time = 1\n[[excitation]]\ntype = 'chirp'\namplitude = 1\nf1 = 1\nduration = 1\n",
     "excitation[0].f0", "required"),
    ("stop_time = 1\n[[excitation]]\ntype = 'prbs'\namplitude = 1\nbit_time = 0.1\nduration = 0\n",
     "excitation[0].duration", "> 0"),
    ("stop_time = 1\n[[excitation]]\ntype = 'steps'\ntimes = [1, 2]\nvalues = [1]\n",
     "excitation[0].values", "2 finite"),
    ("stop_time = 1\n[sensor]\nnoise_std = -0.1\n", "sensor.noise_std", ">= 0"),
    ("stop_time = 1\n[simulation]\nmax_rate = 0\n", "simulation.max_rate", "> 0"),
    ("stop_time = 1\n[output]\nformats = ['pdf']\n", "output.formats", "'svg'"),
    ("stop_time = 1\n[output]\nsignals = ['elevation', 'altitude']\n", "output.signals", "elevation_ref"),
    ("stop_time = 1\n[output]\ninterval = 0.0015\n", "output.interval", "multiple"),
])
def test_bad_values_are_refused(tmp_path: Path, text: str, key: str, allowed: str):
    exc = error_of(tmp_path, text)
    assert exc.key == key and allowed in exc.allowed
