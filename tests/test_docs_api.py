"""docs/api.md: every Python code block runs, in order, in one namespace (the examples cannot rot)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from orchestrator.paths import ROOT

DOC = ROOT / "docs" / "api.md"


def blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_every_code_block_of_the_api_page_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    code = blocks(DOC.read_text())
    assert len(code) >= 8
    monkeypatch.chdir(tmp_path)  # the page's relative paths work from any folder
    namespace: dict[str, object] = {}
    for i, block in enumerate(code):
        exec(compile(block, f"{DOC}:block{i + 1}", "exec"), namespace)  # noqa: S102
    assert (tmp_path / "observer-sweep.png").stat().st_size > 10_000
    assert sorted(os.listdir(tmp_path / "results" / "paper-exact")) == ["metrics.json", "scenario.toml",
                                                                         "signals.csv"]
