"""A plant FMU that does not fit the plant interface is refused with the list of what is wrong;
differently named variables are mapped by the scenario."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from heli3dof.errors import FMUError
from heli3dof.sim.plant import FMUPlant


def variant(src: str, out: Path, edits: dict[str, str]) -> Path:
    """A copy of our FMU whose model description has some text replaced (same binary)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                for old, new in edits.items():
                    assert old in text
                    text = text.replace(old, new)
                data = text.encode()
            zout.writestr(item, data)
    return out


RENAMED = {'name="w_d"': 'name="tau_wind"', 'name="elevation"': 'name="eps"'}
WRONG_UNIT = {'name="pitch" valueReference="11" description="Pitch angle rho (0 = body horizontal, '
              'positive = front rotor up)" causality="output" variability="continuous" '
              'initial="calculated">\n      <Real unit="rad"': 'name="pitch" valueReference="11" '
              'description="Pitch angle rho (0 = body horizontal, positive = front rotor up)" '
              'causality="output" variability="continuous" initial="calculated">\n      <Real unit="deg"',
              "<UnitDefinitions>": '<UnitDefinitions><Unit name="deg">'
                                   '<BaseUnit rad="1" factor="0.017453292519943295"/></Unit>'}


def test_missing_signals_and_wrong_units_are_listed(fmus: dict[int, str], tmp_path: Path) -> None:
    path = variant(fmus[2], tmp_path / "odd.fmu", {**RENAMED, **WRONG_UNIT})
    with pytest.raises(FMUError) as err:
        FMUPlant(path)
    text = str(err.value)
    assert "missing input w_d [N.m]" in text
    assert "missing output elevation [rad]" in text
    assert "pitch has unit 'deg'" in text


def test_variable_map_makes_a_renamed_fmu_fit(fmus: dict[int, str], tmp_path: Path) -> None:
    path = variant(fmus[2], tmp_path / "renamed.fmu", RENAMED)
    hover = [4.2, 4.2, 0.3, 0.0, 0.0]
    with FMUPlant(path, variable_map={"w_d": "tau_wind", "elevation": "eps"}, initial_inputs=hover) as a, \
            FMUPlant(fmus[2], initial_inputs=hover) as b:
        for k in range(100):
            a.step(k * 0.01, 0.01, np.array(hover))
            b.step(k * 0.01, 0.01, np.array(hover))
        assert np.array_equal(a.outputs(), b.outputs())
        assert a.outputs()[0] != 0.0


def test_run_command_refuses_an_unfit_fmu(fmus: dict[int, str], tmp_path: Path) -> None:
    variant(fmus[2], tmp_path / "odd.fmu", {**RENAMED, **WRONG_UNIT})
    scenario = tmp_path / "s.toml"
    scenario.write_text('stop_time = 0.1\n[plant]\nfmu = "odd.fmu"\n')
    done = subprocess.run([sys.executable, "-m", "heli3dof.cli", "run", str(scenario), "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert done.returncode != 0
    assert "Traceback" not in done.stderr
    assert "missing input w_d" in done.stderr and "unit 'deg'" in done.stderr


def test_the_schema_knows_the_builtin_fmus_the_plant_handle_resolves() -> None:
    """`plant.fmu` names the config accepts (kept light for the command's start-up) are those
    `resolve_fmu` builds and resolves."""
    from heli3dof.config.keys import BUILTIN_FMUS
    from heli3dof.sim.plant import BUILTIN

    assert BUILTIN_FMUS == tuple(BUILTIN)
