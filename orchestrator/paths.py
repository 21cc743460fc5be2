"""Where the project's folders are (the package runs from its source tree: `pip install -e .`)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FMU_SRC = ROOT / "fmu_src"
MODELS = ROOT / "models"
SCENARIOS = ROOT / "scenarios"
BUILD = ROOT / "build"
FMU_BUILD = BUILD / "fmu"
RESULTS = ROOT / "results"
