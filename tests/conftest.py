"""Shared fixtures: the built FMUs (built once per session) and a small FMI harness."""

from __future__ import annotations

import pytest

from heli3dof.fmu.build import ensure_fmus

from .fmu_harness import Harness


@pytest.fixture(scope="session")
def fmus() -> dict[int, str]:
    """{2: path of Heli3DoF.fmu, 3: path of Heli3DoF-fmi3.fmu}, built when missing."""
    return {v: str(p) for v, p in ensure_fmus().items()}


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def version(request: pytest.FixtureRequest) -> int:
    return int(request.param)


@pytest.fixture
def open_plant(fmus: dict[int, str]):
    """open_plant(version, kind='cs', name='plant') -> Harness; every harness is freed afterwards."""
    opened: list[Harness] = []

    def _open(version: int, kind: str = "cs", name: str = "plant") -> Harness:
        h = Harness(fmus[version], version, kind, name)
        opened.append(h)
        return h

    yield _open
    for h in opened:
        h.free()
