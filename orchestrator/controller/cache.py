"""Designs cached on disk by their inputs (`build/cache/design/`): a run whose controller was
designed before loads it instead of importing python-control, whose import (with matplotlib
and scipy.signal behind it) is most of the start-up of `heli3dof run`.

The key is a hash of the function, its arguments (pickled: arrays by value), the source of the
design modules and the versions of python-control, numpy and scipy, so that a change to any
of them designs afresh; a value is the pickled design (arrays bit for bit). A file that cannot
be read is designed again; one that cannot be written is skipped. `HELI3DOF_DESIGN_CACHE=0`
turns the cache off.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import platform
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

from ..paths import BUILD

CACHE = BUILD / "cache" / "design"
ENV = "HELI3DOF_DESIGN_CACHE"
#: the subpackages whose code a design depends on (every module of them, so that a split or a new
#: module changes the key)
SOURCES = ("controller", "model")
F = TypeVar("F", bound=Callable[..., Any])


@functools.cache
def _salt() -> bytes:
    """What else a design depends on: the code, the libraries, the machine's BLAS kernels."""
    h = hashlib.sha256()
    root = Path(__file__).parent.parent
    for folder in SOURCES:
        for path in sorted((root / folder).glob("*.py")):
            h.update(path.name.encode() + b"\0" + path.read_bytes())
    for package in ("control", "numpy", "scipy"):
        try:
            h.update(f"{package}={metadata.version(package)};".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{package}=?;".encode())
    h.update(f"{platform.machine()};{os.environ.get('OPENBLAS_CORETYPE', '')}".encode())
    return h.digest()


def _key(name: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> str | None:
    try:
        blob = pickle.dumps((name, args, sorted(kwargs.items())), protocol=4)
    except Exception:  # an argument that does not pickle: no caching
        return None
    return hashlib.sha256(_salt() + blob).hexdigest()


def cached(function: F) -> F:
    """`function` with its results cached on disk by its arguments."""
    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        key = None if os.environ.get(ENV) == "0" else _key(function.__qualname__, args, kwargs)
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
