"""The package's own exception types: each names the key, the bad value and what is valid."""

from __future__ import annotations

import reprlib

MAX_VALUE_CHARS = 80  #: an echoed value is cut to this many characters, with an ellipsis

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, MAX_VALUE_CHARS, MAX_VALUE_CHARS
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8


def short_repr(value: object, limit: int = MAX_VALUE_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters. Bounded in time and memory whatever the
    value holds (a YAML alias bomb, a 5 MB string, a list nested 900 deep): only the first
    few items of each container, three levels deep, are looked at."""
    try:
        text = _REPR.repr(value)
    except Exception:  # a value whose repr fails still gets a message
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


class IiwaCoopError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(IiwaCoopError):
    """A scenario key holds a value that cannot be used.

    The message is one line: ``key: got VALUE; VALID``, VALUE cut to :data:`MAX_VALUE_CHARS`.
    """

    def __init__(self, key: str, value: object, valid: str) -> None:
        self.key = key
        self.value = value
        self.valid = valid
        super().__init__(f"{key}: got {short_repr(value)}; {valid}")


class CostError(ConfigError):
    """A scenario that would take more time or memory than allowed (``--force`` runs it)."""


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


class ControllerError(IiwaCoopError):
    """A per-arm controller (:mod:`iiwa_coop.arms.interface`) raised, or returned what the
    interface does not allow, during a run: the run stops as diverged and keeps what it
    recorded. The message names the arm and the controller."""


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
