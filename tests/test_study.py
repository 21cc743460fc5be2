"""Study files: good files expand into the runs they describe, with reproducible seeds; bad files
give one ConfigError naming the file, the study key, the value and what is allowed."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import pytest

from heli3dof.config.keys import get_key, merge, parse_key, set_key
from heli3dof.config.scenario_schema import load_scenario, scenario_from_dict
from heli3dof.config.study_schema import load_study
from heli3dof.errors import ConfigError, Heli3DoFWarning
from heli3dof.paths import ROOT, SCENARIOS

STUDIES = sorted((SCENARIOS / "studies").glob("*.toml"))
BASE = SCENARIOS / "paper-exact.toml"


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'base = "{BASE}"\n' + text)
    return path


def error_of(tmp_path: Path, text: str, raw: bool = False) -> ConfigError:
    path = tmp_path / "study.toml"
    path.write_text(text if raw else f'base = "{BASE}"\n' + text)
    with pytest.raises(ConfigError) as info:
        load_study(path)
    exc = info.value
    message = str(exc)
    assert str(path) in message and f"key '{exc.key}'" in message and "allowed:" in message, message
    return exc


# --- the schema's building blocks ----------------------------------------------------------

def test_dotted_keys_set_and_get() -> None:
    data = {"plant": {"fmu": "builtin"}, "disturbance": [{"type": "step", "value": 1.0}]}
    set_key(data, "plant.overrides.K_t", 0.2)
    set_key(data, "disturbance[0].value", 0.5)
    assert data["plant"] == {"fmu": "builtin", "overrides": {"K_t": 0.2}}
    assert get_key(data, "disturbance[0].value") == 0.5 and get_key(data, "x.y", None) is None
    with pytest.raises(KeyError, match="no \\[3\\]"):
        set_key(data, "disturbance[3].value", 1.0)
    with pytest.raises(ValueError):
        parse_key("plant..fmu")
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"b": 3}, "d": [1]}) == {"a": {"b": 3, "c": 2}, "d": [1]}


def test_scenario_from_dict_equals_load_scenario() -> None:
    from heli3dof._toml import tomllib

    data = tomllib.loads(BASE.read_text())
    assert scenario_from_dict(data, BASE) == load_scenario(BASE)
    with pytest.raises(ConfigError, match="'name'"):
        scenario_from_dict({k: v for k, v in data.items() if k != "name"})  # no file: a name is needed


# --- good files -----------------------------------------------------------------------------

@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_shipped_studies_load(path: Path) -> None:
    study = load_study(path)
    assert study.name == path.stem and study.n_runs == len(list(study.runs()))
    first = study.scenario(study.run(0))
    assert first.stop_time == 30.0
    if path.stem == "tracking-mismatch":  # the servos' steps, no wind
        assert not first.disturbances and first.elevation.times == (1.0,) and first.travel.times == (4.0,)
    else:  # the paper's wind-torque experiment
        assert first.disturbances[0].signal.time == 5.0


def test_shipped_study_sizes() -> None:
    mc = load_study(SCENARIOS / "studies" / "mismatch-mc.toml")
    assert mc.monte_carlo is not None and mc.monte_carlo.runs == 200 and mc.n_runs == 400
    sweep = load_study(SCENARIOS / "studies" / "compensation-sweep.toml")
    assert sweep.n_runs == 18 and sweep.monte_carlo is None
    swap = load_study(SCENARIOS / "studies" / "plant-swap.toml")
    cases = {swap.run(i).inputs["case"]: swap.scenario(swap.run(i)) for i in range(swap.n_runs)}
    assert set(cases) == {"fmi2", "fmi3", "linear", "helipy"}
    assert cases["fmi3"].plant.fmu == "builtin-fmi3" and cases["linear"].plant.parameters["model"] == 0
    helipy = cases["helipy"].plant
    assert helipy.fmu.endswith("HeliPy.fmu") and helipy.variables["V_f"] == "u_front"


def test_matrix_is_a_cartesian_product_in_row_major_order(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
[set]
stop_time = 2.0
[matrix]
"compensation.mode" = ["off", "exact"]
"disturbance[0].value" = [0.1, 0.2, 0.3]
plant.overrides.K_t = [0.11, 0.12]
"""))
    assert study.n_runs == 12 and study.n_samples == 1
    keys = ("compensation.mode", "disturbance[0].value", "plant.overrides.K_t")
    combos = [tuple(r.inputs[k] for k in keys) for r in study.runs()]
    assert combos[:3] == [("off", 0.1, 0.11), ("off", 0.1, 0.12), ("off", 0.2, 0.11)]
    assert combos[-1] == ("exact", 0.3, 0.12) and len(set(combos)) == 12
    s = study.scenario(study.run(11))
    assert s.stop_time == 2.0 and s.compensation == "exact" and s.disturbances[0].signal.value == 0.3
    assert s.plant.parameters["K_t"] == 0.12 and s.controller.design_parameters["K_t"] == 0.12  # matched
    assert study.run(5).run_id == "c005-s0000"


def test_monte_carlo_draws_are_reproducible_and_shared_across_cells(tmp_path: Path) -> None:
    text = """
[matrix]
"compensation.mode" = ["off", "exact"]
[monte_carlo]
runs = 5
seed = 11
[[monte_carlo.draw]]
name = "mass"
parameters = ["M_f", "M_b"]
distribution = "uniform"
low = -0.2
high = 0.2
[[monte_carlo.draw]]
name = "torque"
keys = ["disturbance[0].value"]
distribution = "normal"
mean = 0.0
std = 0.05
relative = false
"""
    study = load_study(write(tmp_path, text))
    assert study.n_runs == 10
    runs = list(study.runs())
    for s in range(5):  # common random numbers: sample s draws the same in both cells
        assert runs[s].inputs["draw.mass"] == runs[5 + s].inputs["draw.mass"]
        assert runs[s].inputs["seed"] == runs[5 + s].inputs["seed"]
    masses = [r.inputs["draw.mass"] for r in runs[:5]]
    assert len(set(masses)) == 5 and all(-0.2 <= m <= 0.2 for m in masses)
    r = runs[3]
    assert r.inputs["plant.overrides.M_f"] == pytest.approx(0.72 * (1 + r.inputs["draw.mass"]), rel=1e-15)
    assert r.inputs["disturbance[0].value"] == 0.647 + r.inputs["draw.torque"]
    s = study.scenario(r)
    assert s.plant.parameters["M_f"] == r.inputs["plant.overrides.M_f"]
    assert s.controller.design_parameters["M_f"] == 0.72  # design = "nominal": the controller is not drawn
    # the same file again: the same numbers, bit for bit; another seed: other numbers
    again = load_study(write(tmp_path, text, "again.toml"))
    assert [x.inputs for x in again.runs()] == [x.inputs for x in runs]
    other = load_study(write(tmp_path, text.replace("seed = 11", "seed = 12"), "other.toml"))
    assert other.run(0).inputs["draw.mass"] != runs[0].inputs["draw.mass"]
    # one more draw leaves the others unchanged
    more = load_study(write(tmp_path, text + """
[[monte_carlo.draw]]
name = "thrust"
parameters = ["K_t"]
distribution = "uniform"
low = -0.1
high = 0.1
""", "more.toml"))
    assert [x.inputs["draw.mass"] for x in more.runs()] == [x.inputs["draw.mass"] for x in runs]


def test_matched_design_follows_the_drawn_plant_and_reseed(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
[monte_carlo]
runs = 3
design = "matched"
reseed = ["sensor.seed"]
[[monte_carlo.draw]]
name = "thrust"
parameters = ["K_t"]
distribution = "normal"
std = 0.1
"""))
    seeds = set()
    for r in study.runs():
        s = study.scenario(r)
        assert s.controller.design_parameters["K_t"] == s.plant.parameters["K_t"] != 0.1188
        seeds.add(s.sensor.seed)
    assert len(seeds) == 3


def test_inline_scenario_paths_relative_to_the_study_and_cases(tmp_path: Path) -> None:
    (tmp_path / "sets").mkdir()
    (tmp_path / "sets" / "heavy.toml").write_text((ROOT / "models" / "nominal.toml").read_text()
                                                  .replace("M_w = 1.92", "M_w = 1.95"))
    path = tmp_path / "inline.toml"
    path.write_text("""
name = "inline"
[scenario]
stop_time = 1.0
[[case]]
name = "nominal"
[[case]]
name = "heavy"
set = { plant = { parameters = "sets/heavy.toml" } }
""")
    study = load_study(path)
    a, b = (study.scenario(r) for r in study.runs())
    assert a.plant.parameters["M_w"] == 1.92 and b.plant.parameters["M_w"] == 1.95
    assert study.run(1).inputs == {"case": "heavy"}


# --- bad files ------------------------------------------------------------------------------

@pytest.mark.parametrize("text,key", [
    ("bogus = 1\n", "bogus"),
    ("[matrix]\n\"compensation.mode\" = \"off\"\n", "matrix.compensation.mode"),
    ("[matrix]\n\"compensation.mode\" = []\n", "matrix.compensation.mode"),
    ("[matrix]\n\"compensation.mode\" = [\"off\", \"sideways\"]\n", "matrix.compensation.mode"),
    ("[matrix]\n\"compensation.moed\" = [\"off\"]\n", "matrix.compensation.moed"),
    ("[matrix]\n\"disturbance[4].value\" = [1.0]\n", "matrix.disturbance[4].value"),
    ("[matrix]\n\"plant.overrides.M_f\" = [0.5, -1.0]\n", "matrix.plant.overrides.M_f"),
    ("[set]\nstop_time = -1.0\n", "set"),
    ("[monte_carlo]\nseed = 1\n", "monte_carlo.runs"),
    ("[monte_carlo]\nruns = 0\n", "monte_carlo.runs"),
    ("[monte_carlo]\nruns = 2\ndesign = \"both\"\n", "monte_carlo.design"),
    ("[monte_carlo]\nruns = 2\n[[monte_carlo.draw]]\nname = \"m\"\nparameters = [\"M_q\"]\n"
     "distribution = \"normal\"\nstd = 0.1\n", "monte_carlo.draw[0].parameters"),
    ("[monte_carlo]\nruns = 2\n[[monte_carlo.draw]]\nname = \"m\"\nparameters = [\"M_f\"]\n"
     "distribution = \"lognormal\"\nstd = 0.1\n", "monte_carlo.draw[0].distribution"),
    ("[monte_carlo]\nruns = 2\n[[monte_carlo.draw]]\nname = \"m\"\nparameters = [\"M_f\"]\n"
     "distribution = \"uniform\"\nlow = 0.1\nhigh = -0.1\n", "monte_carlo.draw[0].high"),
    ("[monte_carlo]\nruns = 2\n[[monte_carlo.draw]]\nname = \"m\"\n"
     "distribution = \"normal\"\nstd = 0.1\n", "monte_carlo.draw[0].parameters"),
    ("[batch]\ngroup_size = 0\n", "batch.group_size"),
    ("[batch]\ntimeout = -1\n", "batch.timeout"),
    ("[batch]\nrecord_interval = 0.0015\n", "batch.record_interval"),
    ("[output]\ntraces = [\"png\"]\n", "output.traces"),
    ("[report]\nmetrics = [\"dip\"]\n", "report.metrics"),
    ("[report]\nmap = [\"draw.mass\", \"x\"]\n", "report.map"),
    ("[[case]]\nname = \"a\"\nset = { compensation = { mode = \"up\" } }\n", "case[0].set.compensation.mode"),
    ("[[case]]\nset = {}\n", "case[0].name"),
])
def test_bad_studies_name_the_key(tmp_path: Path, text: str, key: str) -> None:
    exc = error_of(tmp_path, text)
    assert exc.key == key, str(exc)


def test_missing_base_and_both_bases(tmp_path: Path) -> None:
    assert error_of(tmp_path, 'base = "nope.toml"\n', raw=True).key == "base"
    assert error_of(tmp_path, f'base = "{BASE}"\n[scenario]\nstop_time = 1.0\n', raw=True).key == "scenario"
    assert error_of(tmp_path, 'name = "x"\n', raw=True).key == "base"
    path = tmp_path / "bad.toml"
    path.write_text("base = ")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_study(path)


def test_a_missing_fmu_in_a_cell_is_not_a_load_error(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, '[matrix]\n"plant.fmu" = ["builtin", "nowhere.fmu"]\n'))
    assert study.n_runs == 2
    with pytest.raises(ConfigError, match="plant.fmu"):
        study.scenario(study.run(1))
    assert study.run(1).inputs["plant.fmu"] == "nowhere.fmu"  # as written in the study


def test_a_drawn_scenario_key_out_of_range_fails_the_run_not_the_study(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, """
[monte_carlo]
runs = 40
[[monte_carlo.draw]]
name = "length"
keys = ["stop_time"]
distribution = "uniform"
low = -40.0
high = 0.0
relative = false
"""))
    bad = [r for r in study.runs() if r.inputs["stop_time"] <= 0.0]
    assert bad and all(math.isfinite(r.inputs["draw.length"]) for r in bad)
    with pytest.raises(ConfigError, match="stop_time"):
        study.scenario(bad[0])


@pytest.mark.parametrize("draw, key, reach", [
    ('distribution = "normal"\nstd = 3.0', "std", "-5.76 kg"),          # 0.72 kg x (1 - 3 x 3)
    ('distribution = "uniform"\nlow = -2.0\nhigh = 0.1', "low", "-0.72 kg"),
    ('distribution = "uniform"\nlow = -0.1\nhigh = 0.2\nrelative = false', None, None),
    ('distribution = "uniform"\nlow = -0.8\nhigh = 0.0\nrelative = false', "low", "-0.08 kg"),
])
def test_a_draw_that_takes_a_parameter_outside_its_range_is_refused(
        tmp_path: Path, draw: str,
        key: str | None, reach: str | None) -> None:
    """M_f (nominal 0.72 kg) must stay above 0 (the plant's range [1e-06, 1000] kg): a range
    reaching below is refused at load, naming the end that does and where it leads."""
    text = f"""
[monte_carlo]
runs = 4
[[monte_carlo.draw]]
name = "mass"
parameters = ["M_f"]
{draw}
"""
    if key is None:
        load_study(write(tmp_path, text))
        return
    with pytest.raises(ConfigError) as info:
        load_study(write(tmp_path, text))
    assert info.value.key == f"monte_carlo.draw[0].{key}"
    assert f"reaches {reach}" in str(info.value) and "M_f" in str(info.value)


@pytest.mark.parametrize("draw, warned", [
    ("low = -0.2\nhigh = 10.0", True), ("low = -0.5\nhigh = 0.5", False), ("low = -0.6\nhigh = 0.1", True),
    ("low = -0.2\nhigh = 10.0\nrelative = false", False),
])
def test_a_relative_draw_beyond_fifty_percent_is_warned_about(tmp_path: Path, draw: str,
                                                             warned: bool) -> None:
    text = f"""
[monte_carlo]
runs = 4
[[monte_carlo.draw]]
name = "wind"
keys = ["disturbance[0].value"]
distribution = "uniform"
{draw}
"""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_study(write(tmp_path, text))
    ours = [w for w in caught if issubclass(w.category, Heli3DoFWarning)]
    assert len(ours) == (1 if warned else 0), [str(w.message) for w in caught]
    if warned:
        assert "monte_carlo.draw[0] (wind) is relative" in str(ours[0].message)
