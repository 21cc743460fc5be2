"""Exceptions with messages meant for the user (printed without a traceback by the CLI)."""


class Heli3DoFError(Exception):
    """Base class: an error whose message alone tells the user what to fix."""


class ConfigError(Heli3DoFError):
    """A bad parameter set, scenario or study file: names the file, key, value and what is allowed."""

    def __init__(self, file: object, key: str, value: object, allowed: str,
                 message: str | None = None) -> None:
        """`message` replaces the standard wording "FILE: key 'K' has value V; allowed: A"."""
        self.file, self.key, self.value, self.allowed = file, key, value, allowed
        where = f"{file}: " if file else ""
        super().__init__(message or f"{where}key '{key}' has value {value!r}; allowed: {allowed}")


class DesignError(Heli3DoFError):
    """A control design that cannot be made (bad weights, shapes, poles, sample time, model)."""


class FMUError(Heli3DoFError):
    """An FMU that cannot be built, loaded or used as a plant."""


class Heli3DoFWarning(UserWarning):
    """A value that is allowed but likely a slip (the command prints it as one line)."""
