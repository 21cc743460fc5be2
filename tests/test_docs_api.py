"""docs/api.md: every Python code block runs, in order, in one fresh interpreter (the examples
cannot rot), from a folder outside the checkout, as a user would run them."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from heli3dof.paths import ROOT

DOC = ROOT / "docs" / "api.md"

RUNNER = """
import re, sys
text = open(sys.argv[1], encoding="utf-8").read()
namespace = {}
for i, block in enumerate(re.findall(r"^```python\\n(.*?)^```", text, flags=re.S | re.M)):
    exec(compile(block, f"{sys.argv[1]}, block {i + 1}", "exec"), namespace)
"""


def blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_every_code_block_of_the_api_page_runs(tmp_path: Path) -> None:
    assert len(blocks(DOC.read_text())) >= 8
    proc = subprocess.run([sys.executable, "-c", RUNNER, str(DOC)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "heli3dof.ConfigError" not in proc.stderr
    assert (tmp_path / "observer-sweep.png").stat().st_size > 10_000
    assert sorted(os.listdir(tmp_path / "results" / "paper-exact")) == ["metrics.json", "run.json",
                                                                         "scenario.toml", "signals.csv"]
    assert "key 'disturbance[0].value' has value 'big'" in proc.stdout
