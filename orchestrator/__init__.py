"""heli3dof: a 3DoF helicopter plant FMU driven by a Python co-simulation orchestrator."""

__version__ = "0.1.0"
