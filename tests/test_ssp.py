"""SSP exchange: parameter sets as .ssv files (read back bitwise), the .ssp package of the plant
FMU with its sets, read by fmpy's SSP reader, simulated by fmpy's SSP simulator."""

from __future__ import annotations

import argparse
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.ssp.ssd import read_ssd
from fmpy.ssp.ssd import read_ssv as fmpy_read_ssv

from heli3dof.errors import ConfigError, FMUError
from heli3dof.model.params import available_sets, load_parameter_set
from heli3dof.model.variables import parameter_names
from heli3dof.output.ssp import (
    add_export_ssp_arguments,
    bindings,
    export_ssp,
    export_ssp_main,
    read_ssv,
    ssv_text,
    write_ssv,
)
from heli3dof.sim.plant import FMUPlant, resolve_fmu

NOMINAL = load_parameter_set("nominal")
#: A set with every kind of value: awkward floats, friction, lag, the linear model, an initial state.
ODD = NOMINAL.with_overrides({"K_t": 0.1 + 0.2, "M_w": 1.9500000000000002, "b_e": 1e-17, "b_t": 0.2,
                              "tau_m": 0.05, "model": 0, "eps0": -0.3, "step_size": 5e-4}, name="odd & <set>")


@pytest.mark.parametrize("name", available_sets())
def test_shipped_sets_round_trip_through_ssv(name: str, tmp_path: Path):
    pset = load_parameter_set(name)
    back = read_ssv(write_ssv(pset, tmp_path / f"{name}.ssv"))
    assert back.name == pset.name and back.description == pset.description
    assert dict(back.values) == dict(pset.values)


def test_every_value_round_trips_bitwise(tmp_path: Path):
    back = read_ssv(write_ssv(ODD, tmp_path / "odd.ssv"))
    assert back.name == "odd & <set>"
    for k in parameter_names():
        assert back[k] == ODD[k] and type(back[k]) is type(float(ODD[k]) if k != "model" else 0), k
    # fmpy's reader validates the file against the SSP 1.0 schema and sees every parameter with its unit
    ps = fmpy_read_ssv(str(tmp_path / "odd.ssv"))
    seen = {p.name: p for p in ps.parameters}
    assert set(seen) == set(parameter_names())
    assert (seen["K_t"].type, seen["K_t"].unit, float(seen["K_t"].value)) == ("Real", "N/V", 0.1 + 0.2)
    assert (seen["model"].type, seen["model"].value) == ("Integer", "0")


def test_export_ssp_is_read_by_fmpy(tmp_path: Path):
    fmu = resolve_fmu("builtin")
    out = export_ssp(tmp_path / "heli.ssp", [NOMINAL, ODD], fmu)
    with zipfile.ZipFile(out) as zf:
        names = set(zf.namelist())
    assert {"SystemStructure.ssd", "resources/Heli3DoF.fmu", "resources/nominal.ssv",
            "resources/odd____set_.ssv", "odd____set_.ssd"} <= names
    b = bindings(out)
    assert (b["system"], b["component"], b["source"]) == ("Heli3DoF", "plant", "resources/Heli3DoF.fmu")
    assert b["binding"] == "resources/nominal.ssv" and b["set"] == "nominal"
    bound = b["parameters"]
    assert isinstance(bound, dict)
    assert {k: float(v) for k, v in bound.items()} == {k: float(v) for k, v in NOMINAL.values.items()}
    ssd = read_ssd(str(out))
    component = ssd.system.elements[0]
    kinds = {c.name: c.kind for c in component.connectors}
    assert kinds["V_f"] == "input" and kinds["elevation"] == "output" and kinds["K_t"] == "parameter"
    assert len(ssd.system.connections) == 11
    # the variant SSD binds the other set and is valid against the same schema
    from fmpy.ssp.ssd import validate_tree
    from lxml import etree

    with zipfile.ZipFile(out) as zf:
        root = etree.fromstring(zf.read("odd____set_.ssd"))
    validate_tree(root, "SystemStructureDescription.xsd")
    assert b'source="resources/odd____set_.ssv"' in etree.tostring(root)
    assert dict(read_ssv(out, "resources/odd____set_.ssv").values) == dict(ODD.values)


def test_fmpy_simulates_the_package_with_its_parameters(tmp_path: Path):
    """fmpy's SSP simulator (which takes the parameters as an argument, named by component path)
    runs the packaged FMU with the bound set: the same trajectory as our own plant handle."""
    from fmpy.ssp.simulation import simulate_ssp

    pset = NOMINAL.with_overrides({"K_t": 0.125, "b_e": 0.3, "M_f": 0.74}, name="rig")
    out = export_ssp(tmp_path / "rig.ssp", [pset], resolve_fmu("builtin"))
    ps = fmpy_read_ssv(str(out), resource=bindings(out)["binding"])
    for p in ps.parameters:
        p.name = "plant." + p.name
    volts = 5.0
    rows = simulate_ssp(str(out), stop_time=0.5, step_size=1e-3, parameter_set=ps,
                        input={"V_f": lambda t: volts, "V_b": lambda t: volts})
    # fmpy passes the system input on to the plant one step late (its connections follow the step)
    with FMUPlant(resolve_fmu("builtin"), pset.values) as plant:
        expected = []
        for k in range(len(rows)):
            v = 0.0 if k == 0 else volts
            plant.step(k * 1e-3, 1e-3, np.array([v, v, 0.0, 0.0, 0.0]))
            expected.append(plant.outputs()[:3].copy())
    got = np.column_stack([rows["plant.elevation"], rows["plant.pitch"], rows["plant.travel"]])
    assert np.abs(got - np.array(expected)).max() < 1e-12
    assert abs(got[-1, 0]) > 1e-3  # it moved


def test_export_ssp_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    parser = argparse.ArgumentParser()
    add_export_ssp_arguments(parser)
    write_ssv(ODD, tmp_path / "odd.ssv")
    args = parser.parse_args(["nominal", str(tmp_path / "odd.ssv"), "--out", str(tmp_path / "p.ssp"),
                              "--ssv-dir", str(tmp_path / "ssv")])
    assert export_ssp_main(args) == 0
    assert "default binding: nominal" in capsys.readouterr().out
    assert read_ssv(tmp_path / "ssv" / "nominal.ssv").values == NOMINAL.values
    assert bindings(tmp_path / "p.ssp")["set"] == "nominal"
    args = parser.parse_args(["--out", str(tmp_path / "all.ssp")])  # every set of models/, nominal first
    assert export_ssp_main(args) == 0
    with zipfile.ZipFile(tmp_path / "all.ssp") as zf:
        assert {f"resources/{n}.ssv" for n in available_sets()} <= set(zf.namelist())
    with pytest.raises(ConfigError, match="a .ssp file"):
        export_ssp_main(parser.parse_args(["--out", str(tmp_path / "x.zip")]))


def test_bad_files_are_refused(tmp_path: Path):
    bad = tmp_path / "bad.ssv"
    bad.write_text("<ParameterSet/>")
    with pytest.raises(ConfigError, match="valid against the schema"):
        read_ssv(bad)
    unknown = ssv_text(NOMINAL).replace('name="K_t"', 'name="thrust"')
    (tmp_path / "unknown.ssv").write_text(unknown)
    with pytest.raises(ConfigError, match="Parameter 'thrust'.*a plant parameter"):
        read_ssv(tmp_path / "unknown.ssv")
    negative = ssv_text(NOMINAL).replace('value="0.72" unit="kg"', 'value="-1.0" unit="kg"', 1)
    (tmp_path / "negative.ssv").write_text(negative)
    with pytest.raises(ConfigError, match="key 'M_f' has value -1.0; allowed: a number > 0"):
        read_ssv(tmp_path / "negative.ssv")
    with pytest.raises(ConfigError, match="existing SSP parameter file"):
        read_ssv(tmp_path / "missing.ssv")
    not_fmu = tmp_path / "x.fmu"
    not_fmu.write_text("no zip")
    with pytest.raises(FMUError, match="not a readable FMU"):
        export_ssp(tmp_path / "x.ssp", [NOMINAL], not_fmu)
