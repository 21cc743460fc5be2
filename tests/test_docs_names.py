"""Every dotted name `heli3dof.x.y` the README and the docs mention exists: a module that imports,
or an attribute of one; a function or class is named where it is defined, not where it is
imported (the package's own API names aside), so that a reader who opens that module finds it.
The layout moves modules; the pages must follow."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "benchmarks" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
NAME = re.compile(r"\bheli3dof(?:\.[A-Za-z_][A-Za-z0-9_]*)+")


def _names() -> list[tuple[str, str]]:
    out = []
    for page in PAGES:
        for name in sorted(set(NAME.findall(page.read_text()))):
            out.append((page.relative_to(ROOT).as_posix(), name))
    return out


def _resolve(name: str) -> object:
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:n]))
        except ModuleNotFoundError:
            continue
        for attr in parts[n:]:
            owner, obj = obj, getattr(obj, attr)
            defined = getattr(obj, "__module__", None)
            where = getattr(owner, "__name__", defined)
            # the package itself re-exports the API on purpose (heli3dof.run, heli3dof.Result)
            if callable(obj) and defined is not None and where != "heli3dof" and defined != where:
                raise AttributeError(f"{attr} is defined in {defined}")
        return obj
    raise ModuleNotFoundError(name)


def test_the_pages_mention_names() -> None:
    assert len(_names()) > 20  # the check below has something to check


@pytest.mark.parametrize(("page", "name"), _names())
def test_dotted_name_exists(page: str, name: str) -> None:
    try:
        _resolve(name)
    except (ModuleNotFoundError, AttributeError) as exc:
        pytest.fail(f"{page} names {name}, which does not exist ({exc})")


#: Files the pages tell a user to write (examples, not part of the tree).
USER_FILES = {"models/NAME.toml", "models/my-rig.toml", "models/some-set.toml"}
PATH = re.compile(r"(?<![\w/.])(?:orchestrator|fmu_src|benchmarks|tests|scenarios|models|docs)/[\w./-]*[\w/]")


def _paths() -> list[tuple[str, str]]:
    out = []
    for page in PAGES:
        for path in sorted(set(PATH.findall(page.read_text())) - USER_FILES):
            out.append((page.relative_to(ROOT).as_posix(), path))
    return out


@pytest.mark.parametrize(("page", "path"), _paths())
def test_path_exists(page: str, path: str) -> None:
    """A file or folder of the tree the pages point to is there (results/ and build/ are made)."""
    assert (ROOT / path).exists() or any(ROOT.glob(path)), f"{page} points to {path}, not in the tree"
