"""Plug-in controllers: ``controller.method: "package.module:ClassName"`` names a class that
implements :class:`~iiwa_coop.arms.interface.ArmController`; ``controller.params`` are its
keyword arguments (docs/controllers.md).

:func:`arm_controllers` imports the module (the working directory first on ``sys.path``, as
``python -m`` has it), finds the class, constructs one instance per arm and checks that each
has the interface. Everything that can go wrong there (a missing module or class, a module
that fails to import, a class that lacks the interface, parameters it refuses) is a
:class:`~iiwa_coop.errors.ConfigError` naming the key, raised by the scenario checks before
anything runs.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import sys
from collections.abc import Callable, Mapping
from typing import Any

from iiwa_coop.arms.interface import ArmController
from iiwa_coop.errors import ConfigError, IiwaCoopError

PLUGIN_PATTERN = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")
"""``package.module:ClassName``: a dotted module path, a colon, a class name."""

MAX_MESSAGE_SIZE = 4096
"""The most floats one arm may send per period (``message_size``)."""

_INTERFACE = (("reset", 1), ("send", 1), ("act", 2))  # method, positional arguments
_WHAT = "a class implementing iiwa_coop.arms.interface.ArmController"


def is_plugin(method: str) -> bool:
    """``method`` names a plug-in (``module:Class``), not a built-in method."""
    return ":" in method


def load_class(spec: str) -> type:
    """The class that ``spec`` (``package.module:ClassName``) names."""
    if not PLUGIN_PATTERN.match(spec):
        raise ConfigError("controller.method", spec, "expected 'package.module:ClassName'")
    module_name, class_name = spec.split(":")
    if os.getcwd() not in sys.path:  # a console script's sys.path lacks the working directory
        sys.path.append(os.getcwd())  # last: it never shadows an installed module
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name is not None and (module_name + ".").startswith(err.name + "."):
            raise ConfigError(
                "controller.method",
                spec,
                f"no module named '{err.name}' (importable from the working directory, "
                "PYTHONPATH or the environment)",
            ) from None
        raise _import_failed(spec, module_name, err) from None
    except Exception as err:  # the module's own code failed: a syntax error, an import
        raise _import_failed(spec, module_name, err) from None
    cls = getattr(module, class_name, None)
    if cls is None:
        valid = f"module '{module_name}' has no '{class_name}'"
        raise ConfigError("controller.method", spec, valid)
    if not isinstance(cls, type):
        valid = f"'{class_name}' is a {type(cls).__name__}; expected {_WHAT}"
        raise ConfigError("controller.method", spec, valid)
    return cls


def _import_failed(spec: str, module_name: str, err: Exception) -> ConfigError:
    return ConfigError(
        "controller.method", spec, f"importing '{module_name}' failed: {type(err).__name__}: {err}"
    )


def construct(spec: str, cls: type, params: Mapping[str, Any]) -> ArmController:
    """``cls(**params)``, checked to have the interface."""
    try:
        arm = cls(**params)
    except Exception as err:  # TypeError: parameters it does not take; others: it refused
        reason = str(err) if isinstance(err, IiwaCoopError) else f"{type(err).__name__}: {err}"
        valid = f"{spec} refused them: {reason} (it takes {_signature(cls)})"
        raise ConfigError("controller.params", dict(params), valid) from None
    check_interface(spec, arm)
    return arm


def _signature(cls: type) -> str:
    """``(a, b=1.0)``: the names the class takes (and their defaults)."""
    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return "(...)"
    shown = [p.name if p.default is p.empty else f"{p.name}={p.default!r}" for p in params]
    return f"({', '.join(shown)})"


def check_interface(spec: str, arm: object) -> None:
    """``arm`` has ``message_size`` and ``reset(view)``, ``send(view)``, ``act(view, inbox)``."""
    for name, n_args in _INTERFACE:
        method = getattr(arm, name, None)
        if not callable(method):
            raise ConfigError("controller.method", spec, f"expected {_WHAT}: it has no {name}()")
        if not _takes(method, n_args):
            args = "view, inbox" if n_args == 2 else "view"
            raise ConfigError(
                "controller.method", spec, f"expected {_WHAT}: {name} must take ({args})"
            )
    size = getattr(arm, "message_size", None)
    if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= MAX_MESSAGE_SIZE:
        raise ConfigError(
            f"{spec}.message_size", size, f"expected an integer in 0..{MAX_MESSAGE_SIZE}"
        )
    telemetry = getattr(arm, "telemetry", None)
    if telemetry is not None and not (callable(telemetry) and _takes(telemetry, 0)):
        raise ConfigError("controller.method", spec, f"expected {_WHAT}: telemetry must take ()")


def _takes(method: Callable[..., Any], n_args: int) -> bool:
    """``method`` can be called with ``n_args`` positional arguments."""
    try:
        inspect.signature(method).bind(*range(n_args))
    except TypeError:
        return False
    except ValueError:  # no signature to read (a builtin): trust it
        return True
    return True


def arm_controllers(spec: str, params: Mapping[str, Any], n_arms: int) -> list[ArmController]:
    """One checked instance of the class ``spec`` per arm, each made with ``params``."""
    cls = load_class(spec)
    return [construct(spec, cls, params) for _ in range(n_arms)]


def describe(spec: str, params: Mapping[str, Any]) -> str:
    """One line for ``validate``: the class, its parameters and what each arm sends."""
    (arm,) = arm_controllers(spec, params, 1)
    given = ", ".join(f"{k}={v!r}" for k, v in params.items())
    return f"{spec}({given}), one per arm, each sending {arm.message_size} numbers a period"
