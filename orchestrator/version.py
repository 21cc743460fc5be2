"""The package's version (one place; `heli3dof --version`, run records and FMU metadata read it)."""

__version__ = "0.1.0"
