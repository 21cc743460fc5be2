"""cmake_build reuses a build folder, and one configured for another source folder (the sources
moved, as orchestrator/native/ did to orchestrator/sim/native/) is configured anew instead of
CMake's refusal."""

from __future__ import annotations

from pathlib import Path

from heli3dof.fmu.build import cmake_build

PROJECT = """cmake_minimum_required(VERSION 3.16)
project(tiny C)
add_library(tiny SHARED tiny.c)
"""


def _source(folder: Path, value: int) -> Path:
    folder.mkdir()
    (folder / "CMakeLists.txt").write_text(PROJECT)
    (folder / "tiny.c").write_text(f"int tiny(void) {{ return {value}; }}\n")
    return folder


def test_a_build_folder_of_another_source_is_configured_anew(tmp_path: Path) -> None:
    build = tmp_path / "build"
    first, second = _source(tmp_path / "a", 1), _source(tmp_path / "b", 2)
    cmake_build(first, build)
    (build / "kept.txt").write_text("a file of the first configuration")
    cmake_build(first, build)  # the same source: the folder is reused
    assert (build / "kept.txt").is_file()
    cmake_build(second, build)  # another source: configured anew (CMake alone would refuse)
    cache = (build / "CMakeCache.txt").read_text()
    assert f"CMAKE_HOME_DIRECTORY:INTERNAL={second.resolve()}" in cache
    assert not (build / "kept.txt").exists()
    assert any(build.glob("libtiny.*"))
