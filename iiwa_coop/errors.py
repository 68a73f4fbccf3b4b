"""The package's own exception types: each names the key, the bad value and what is valid."""

from __future__ import annotations


class IiwaCoopError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(IiwaCoopError):
    """A scenario key holds a value that cannot be used.

    The message is one line: ``key: got VALUE; VALID``.
    """

    def __init__(self, key: str, value: object, valid: str) -> None:
        self.key = key
        self.value = value
        self.valid = valid
        super().__init__(f"{key}: got {value!r}; {valid}")


class UsageError(IiwaCoopError):
    """A function was called with arguments no caller in this package should pass (a shape,
    a dtype): a programmer's mistake, not bad input. The CLI reports it as an internal
    error, never as exit code 2.

    The message is one line: ``name: got VALUE; expected EXPECTED``.
    """

    def __init__(self, name: str, value: object, expected: str) -> None:
        self.name = name
        self.value = value
        self.expected = expected
        super().__init__(f"{name}: got {value!r}; expected {expected}")


class EnvironmentProblem(IiwaCoopError):
    """This machine lacks what a command needs (a display for the viewer); the input may be
    fine. The CLI exits with its own code (3) for it."""


class SimulationError(IiwaCoopError):
    """The simulation cannot go on (a MuJoCo warning, a NaN, an exploding state)."""

    def __init__(self, message: str, time_s: float) -> None:
        self.time_s = time_s
        super().__init__(f"t = {time_s:.4f} s: {message}")


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised by the CLI's handler like SIGINT's KeyboardInterrupt, so that a run
    stops between two control periods and keeps what it recorded."""
