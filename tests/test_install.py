"""The wheel (`pip wheel .`, as `python -m build` makes it) carries the built FMUs and the native
kernel: installed into a fresh venv and run with a PATH that holds no C compiler and no CMake,
`heli3dof run`, `batch`, `demo` and `import heli3dof` work, from another folder, and give the
checkout's signals bit for bit.

Lean: the wheel is built once per test run; the dependencies come from a wheelhouse under
build/ (filled from the package index the first time, then reused offline)."""

from __future__ import annotations

import filecmp
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from heli3dof.fmu.platforms import fmu_platforms, select
from heli3dof.paths import BUILD

ROOT = Path(__file__).resolve().parents[1]
WHEELHOUSE = BUILD / "wheelhouse"
TIMEOUT = 900
#: the programs a machine without a C toolchain lacks
COMPILERS = ("cc", "gcc", "c89", "c99", "cmake", "ctest", "cpack", "clang", "tcc", "g++", "c++")
#: a study of four runs (two plants x compensation off/exact), 6 s each
STUDY = """name = "small"
base = "scenarios/paper-exact.toml"
[set]
stop_time = 6.0
[matrix]
"compensation.mode" = ["off", "exact"]
[monte_carlo]
runs = 2
seed = 7
design = "nominal"
[[monte_carlo.draw]]
name = "mass"
parameters = ["M_f", "M_b", "M_w"]
distribution = "uniform"
low = -0.1
high = 0.1
relative = true
[output]
traces = ["csv"]
"""


def _run(command: list[str], **kwargs) -> subprocess.CompletedProcess[str]:  # noqa: ANN003
    result = subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT, **kwargs)
    assert result.returncode == 0, f"{' '.join(command)}: exit {result.returncode}\n{result.stderr[-4000:]}"
    return result


def no_compiler_path(folder: Path) -> str:
    """A folder of links to every program on PATH but a compiler or CMake (and nothing of a venv,
    whose bin/ may hold pip's cmake): the PATH of a machine without a C toolchain."""
    folder.mkdir()
    for directory in os.environ.get("PATH", "").split(os.pathsep):
        if not directory or (Path(directory) / "activate").exists() or not Path(directory).is_dir():
            continue
        for program in Path(directory).iterdir():
            name = program.name
            if name in COMPILERS or name.startswith(("gcc-", "cmake")) or "-gcc" in name or "clang" in name \
                    or not os.access(program, os.X_OK) or (folder / name).exists():
                continue
            (folder / name).symlink_to(program)
    for name in ("cc", "gcc", "cmake"):
        assert shutil.which(name, path=str(folder)) is None
    return str(folder)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out), str(ROOT)])
    (built,) = out.glob("heli3dof-*.whl")
    return built


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel and its pinned dependencies (from the wheelhouse)."""
    venv = tmp_path_factory.mktemp("fresh") / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    install = [sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--quiet",
               "-c", str(ROOT / "constraints.txt"), "--no-index", "--find-links", str(WHEELHOUSE), str(wheel)]
    if subprocess.run(install, capture_output=True, timeout=TIMEOUT).returncode != 0:  # fill it first
        _run([sys.executable, "-m", "pip", "download", "--quiet", "-c", str(ROOT / "constraints.txt"),
              "-d", str(WHEELHOUSE), str(wheel)])
        for copy in WHEELHOUSE.glob("heli3dof-*"):  # only the dependencies stay
            copy.unlink()
        _run(install)
    return venv


@pytest.fixture(scope="module")
def bare(venv: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The environment of a machine without a C compiler or CMake, with nothing built before."""
    home = tmp_path_factory.mktemp("home")
    return {**os.environ, "PATH": no_compiler_path(home / "bin"), "HOME": str(home),
            "HELI3DOF_BUILD": str(home / "build"), "MPLBACKEND": "Agg"}


def test_wheel_carries_the_fmus_the_kernel_and_every_module(wheel: Path, tmp_path: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    assert wheel.name.endswith("-py3-none-linux_x86_64.whl"), wheel.name
    # every module of the source folder (pyproject lists the subpackages by hand: this is the check)
    modules = {"heli3dof/" + p.relative_to(ROOT / "orchestrator").as_posix()
               for p in (ROOT / "orchestrator").rglob("*.py")}
    assert modules <= names, f"{wheel.name} lacks {sorted(modules - names)}"
    for needed in ("heli3dof/sim/native/libheli_lockstep.so", "heli3dof/_data/fmu/Heli3DoF.fmu",
                   "heli3dof/_data/fmu/Heli3DoF-fmi3.fmu", "heli3dof/_data/fmu_src/model.c",
                   "heli3dof/_data/models/nominal.toml", "heli3dof/_data/scenarios/paper-exact.toml",
                   "heli3dof/_data/scenarios/studies/mismatch-mc.toml"):
        assert needed in names, f"{wheel.name} lacks {needed}"
    assert not any(n.startswith("orchestrator/") for n in names)
    with zipfile.ZipFile(wheel) as z:
        (tmp_path / "x.fmu").write_bytes(z.read("heli3dof/_data/fmu/Heli3DoF.fmu"))
    # every platform whose toolchain is here
    assert fmu_platforms(tmp_path / "x.fmu") == [p.name for p in select(None)[0]]


def test_installed_wheel_runs_without_a_compiler_and_matches_the_checkout(
        venv: Path, bare: dict[str, str], tmp_path: Path, fmus: dict[int, str]) -> None:
    """`heli3dof run paper-exact` and a 4-run batch from the wheel, with no cc, gcc or cmake on
    PATH, write the same signal files as the checkout's run, byte for byte."""
    heli = str(venv / "bin" / "heli3dof")
    (tmp_path / "study.toml").write_text(STUDY.replace("scenarios/paper-exact.toml",
                                                       str(ROOT / "scenarios" / "paper-exact.toml")))
    checkout = [sys.executable, "-m", "heli3dof"]
    for who, command, env in (("wheel", [heli], bare), ("checkout", checkout, None)):
        out = tmp_path / who
        _run([*command, "run", "paper-exact", "--out", str(out)], cwd=tmp_path, env=env)
        _run([*command, "batch", str(tmp_path / "study.toml"), "--workers", "2", "--quiet", "--no-figures",
              "--out", str(out)], cwd=tmp_path, env=env)
    assert not (Path(bare["HELI3DOF_BUILD"]) / "fmu").exists(), "the installed wheel built an FMU"
    assert not (Path(bare["HELI3DOF_BUILD"]) / "native").exists(), "the installed wheel built the kernel"
    for name in ("signals.csv", "signals.mat"):
        assert filecmp.cmp(tmp_path / "wheel" / "paper-exact" / name,
                           tmp_path / "checkout" / "paper-exact" / name, shallow=False), name
    metrics = [json.loads((tmp_path / who / "paper-exact" / "metrics.json").read_text())
               for who in ("wheel", "checkout")]
    for m in metrics:  # where and how fast it ran
        del m["file"], m["wall_time"]
    assert metrics[0] == metrics[1]
    wheel_study, checkout_study = tmp_path / "wheel" / "small", tmp_path / "checkout" / "small"
    signals = sorted(p.relative_to(checkout_study) for p in checkout_study.rglob("*.csv"))
    # the summary, the worst runs and the 4 runs' traces
    assert {Path("summary.csv"), Path("worst.csv")} <= set(signals) and len(signals) == 6, signals
    for relative in signals:
        assert filecmp.cmp(wheel_study / relative, checkout_study / relative, shallow=False), relative


def test_installed_wheel_imports_and_runs_the_demo(venv: Path, bare: dict[str, str], tmp_path: Path) -> None:
    python = str(venv / "bin" / "python")
    code = ("import heli3dof, sys; r = heli3dof.run('paper-exact', set={'stop_time': 6.0}); "
            "print(heli3dof.__file__); print(r.status, r.metrics.elevation_dip)")
    result = _run([python, "-c", code], cwd=tmp_path, env=bare)
    where, line = result.stdout.splitlines()[:2]
    assert Path(where).is_relative_to(venv)
    status, dip = line.split()
    assert status == "ok" and abs(float(dip) - 0.0365) < 1e-3  # the paper experiment, exact compensation
    demo = _run([str(venv / "bin" / "heli3dof"), "demo", "--out", str(tmp_path / "demo")], cwd=tmp_path,
                env=bare)
    assert (tmp_path / "demo").is_dir() and "error" not in demo.stderr.lower()
