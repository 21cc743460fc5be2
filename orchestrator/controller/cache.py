"""Designs cached on disk by their inputs (`build/cache/design/`): a run whose controller was
designed before loads it instead of importing python-control, whose import (with matplotlib
and scipy.signal behind it) is most of the start-up of `heli3dof run`.

The key is a hash of what a design depends on: the function, its arguments (pickled: arrays by
value), the code it runs and the versions of python-control, numpy and scipy, so that a change
to any of them designs afresh. The code is the function's module and every heli3dof module it
imports, directly or not (found in their import statements), each as its syntax tree without
docstrings (`code_version`): an edit that cannot change a number (a comment, a docstring, the
layout, a module the design does not import) keeps the key, any other edit of that code
changes it. A value is the pickled design (arrays bit for bit). A file that cannot be read is
designed again; one that cannot be written is skipped. `HELI3DOF_DESIGN_CACHE=0` turns the
cache off.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import pickle
import platform
import sys
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

from ..paths import BUILD

CACHE = BUILD / "cache" / "design"
ENV = "HELI3DOF_DESIGN_CACHE"
PACKAGE = Path(__file__).resolve().parent.parent
F = TypeVar("F", bound=Callable[..., Any])


def _source(module: str) -> Path | None:
    """The file of heli3dof module `module` (dotted, without the leading `heli3dof`), if it is one."""
    base = PACKAGE.joinpath(*module.split(".")) if module else PACKAGE
    candidates = [base.with_suffix(".py")] if module else []
    return next((p for p in [*candidates, base / "__init__.py"] if p.is_file()), None)


def _without_docstrings(tree: ast.Module) -> ast.Module:
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        first = node.body[0] if node.body else None
        if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                and isinstance(first.value.value, str):
            node.body = node.body[1:] or [ast.Pass()]
    return tree


def _run_time_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of `tree` but those under `if TYPE_CHECKING:` (annotations, never run)."""
    nodes, todo = [], [tree]
    while todo:
        node = todo.pop()
        nodes.append(node)
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo += node.orelse
        else:
            todo += ast.iter_child_nodes(node)
    return nodes


def _imports(tree: ast.Module, module: str, is_package: bool) -> set[str]:
    """The heli3dof modules (dotted, relative to the package) that `module` imports anywhere in it."""
    found: set[str] = set()
    here = module.split(".") if module else []
    if not is_package:
        here = here[:-1]
    for node in _run_time_nodes(tree):
        if isinstance(node, ast.ImportFrom):
            dotted = node.module.split(".") if node.module else []
            if node.level:  # from .x (level 1: this package), from ..x (its parent), ...
                target = here[:len(here) - node.level + 1] + dotted
            elif dotted[:1] == ["heli3dof"]:
                target = dotted[1:]
            else:
                continue
            name = ".".join(target)
            found.add(name)
            found.update(f"{name}.{a.name}".lstrip(".") for a in node.names)
        elif isinstance(node, ast.Import):
            found.update(".".join(a.name.split(".")[1:]) for a in node.names
                         if a.name.split(".")[0] == "heli3dof")
    return {m for m in found if _source(m) is not None}


def _read(path: Path) -> str:
    return path.read_text()


def code_version(module: str, read: Callable[[Path], str] = _read) -> str:
    """A digest of the code of heli3dof module `module` (dotted, relative to the package: e.g.
    `controller.servo`) and of every heli3dof module it imports, directly or not, and of the
    packages they are in: their syntax trees without docstrings, so that comments, docstrings and
    layout do not count. `read` gives a file's text (tests hand it an edited copy).

    Parsing them takes some 30 ms, so the digest of the files as they are is noted beside the
    cache (`code-<module>.json`: the modules, a hash of their bytes, the version) and reused
    while those bytes are the same (a changed import changes the bytes of its file)."""
    if read is not _read:
        return _digest(_closure(module, read))
    note = CACHE / f"code-{module or 'heli3dof'}.json"
    try:
        known = json.loads(note.read_text())
        if _bytes_hash(known["modules"]) == known["bytes"]:
            return str(known["version"])
    except Exception:  # missing, unreadable, or a module gone: work it out
        pass
    trees = _closure(module, read)
    version = _digest(trees)
    try:
        CACHE.mkdir(parents=True, exist_ok=True)
        tmp = note.with_name(f".{note.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"modules": sorted(trees), "bytes": _bytes_hash(sorted(trees)),
                                   "version": version}))
        os.replace(tmp, note)
    except OSError:
        pass
    return version


def _bytes_hash(modules: list[str]) -> str:
    """A hash of the files of `modules` as they are on disk (OSError if one is gone)."""
    h = hashlib.sha256()
    for name in modules:
        path = _source(name)
        if path is None:
            raise OSError(f"no module {name}")
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _closure(module: str, read: Callable[[Path], str]) -> dict[str, str]:
    """{module: its syntax tree without docstrings, dumped} of `module` and what it imports."""
    seen: dict[str, str] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        path = _source(name)
        if name in seen or path is None:
            continue
        tree = _without_docstrings(ast.parse(read(path)))
        seen[name] = ast.dump(tree)
        todo += _imports(tree, name, path.name == "__init__.py")
        todo += [".".join(name.split(".")[:i]) for i in range(len(name.split(".")))]  # its packages
    return seen


def _digest(trees: dict[str, str]) -> str:
    h = hashlib.sha256()
    for name in sorted(trees):
        h.update(name.encode() + b"\0" + trees[name].encode() + b"\0")
    return h.hexdigest()


@functools.cache
def _salt(module: str) -> bytes:
    """What else a design depends on: the code, the Python, the libraries, the BLAS kernels."""
    h = hashlib.sha256()
    h.update(code_version(module).encode())
    h.update(f"python={sys.version_info[0]}.{sys.version_info[1]};".encode())
    for package in ("control", "numpy", "scipy"):
        try:
            h.update(f"{package}={metadata.version(package)};".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{package}=?;".encode())
    h.update(f"{platform.machine()};{os.environ.get('OPENBLAS_CORETYPE', '')}".encode())
    return h.digest()


def _key(function: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> str | None:
    try:
        blob = pickle.dumps((function.__qualname__, args, sorted(kwargs.items())), protocol=4)
    except Exception:  # an argument that does not pickle: no caching
        return None
    module = function.__module__.partition(".")[2] if "." in function.__module__ else ""
    return hashlib.sha256(_salt(module) + blob).hexdigest()


def cached(function: F) -> F:
    """`function` with its results cached on disk by its arguments."""
    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        key = None if os.environ.get(ENV) == "0" else _key(function, args, kwargs)
        if key is None:
            return function(*args, **kwargs)
        path = CACHE / f"{key}.pickle"
        try:
            with open(path, "rb") as f:
                return pickle.load(f)
        except Exception:  # missing, truncated or from an older format: design again
            pass
        value = function(*args, **kwargs)
        try:
            CACHE.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{key}.{os.getpid()}.tmp")
            with open(tmp, "wb") as f:
                pickle.dump(value, f, protocol=4)
            os.replace(tmp, path)
        except OSError:
            pass
        return value

    return wrapper  # type: ignore[return-value]
