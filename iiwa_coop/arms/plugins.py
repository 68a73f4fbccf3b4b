"""Plug-in controllers: ``controller.method: "package.module:ClassName"`` names a class that
implements :class:`~iiwa_coop.arms.interface.ArmController`; ``controller.params`` are its
keyword arguments (docs/controllers.md).

Reading a scenario must not run code the user has not chosen to run, so a plug-in module is
imported only when it is allowed (:func:`find_allowed`): a module under the scenario's folder
or the working directory, or one named by ``--allow-plugin MODULE`` or the comma-separated
:data:`PLUGINS_ENV` (a package allows its submodules). Anything else, the standard library
and site-packages included, is refused before it is imported. The class is then checked for
the interface on the class itself (:func:`check_class`), and only then constructed, once per
arm, with ``controller.params``.

Everything that can go wrong (a module that is not allowed, a missing module or class, a
module that fails to import, a class that lacks the interface, parameters it refuses) is a
:class:`~iiwa_coop.errors.ConfigError` naming the key, raised by the scenario checks before
anything runs.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import inspect
import os
import re
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from iiwa_coop.arms.interface import ArmController
from iiwa_coop.errors import ConfigError, IiwaCoopError

PLUGIN_PATTERN = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")
"""``package.module:ClassName``: a dotted module path, a colon, a class name."""
MODULE_PATTERN = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
"""``package.module``: what ``--allow-plugin`` and :data:`PLUGINS_ENV` name."""

PLUGINS_ENV = "IIWA_COOP_PLUGINS"
"""Environment variable: plug-in modules allowed from anywhere, comma-separated."""
BUILT_IN = ("iiwa_coop.arms.paper_arm",)
"""The package's own plug-in modules, always allowed."""

MAX_MESSAGE_SIZE = 4096
"""The most floats one arm may send per period (``message_size``)."""

_INTERFACE = (("reset", 1), ("send", 1), ("act", 2))  # method, positional arguments
_WHAT = "a class implementing iiwa_coop.arms.interface.ArmController"
_allowed_names: set[str] = set()  # --allow-plugin, for the rest of the process
_allowed_folders: set[str] = set()  # the folders of the scenarios read in this process


def is_plugin(method: str) -> bool:
    """``method`` names a plug-in (``module:Class``), not a built-in method."""
    return ":" in method


def allow_plugins(
    names: Iterable[str] = (), folders: Iterable[str | os.PathLike[str]] = ()
) -> None:
    """Allow, for the rest of this process, the modules ``names`` (and their submodules)
    from anywhere, and the modules under ``folders`` (a scenario's folder)."""
    for name in names:
        _check_module_name("--allow-plugin", name)
        _allowed_names.add(name)
    _allowed_folders.update(str(Path(folder).resolve()) for folder in folders)


def plugin_policy() -> dict[str, list[str]]:
    """What this process allows (:func:`allow_plugins`' arguments), for a Ray worker to
    adopt: the names given here and in :data:`PLUGINS_ENV`, and the folders."""
    return {"names": sorted(_allowed_names | set(_env_names())), "folders": sorted(_folders())}


def _env_names() -> list[str]:
    names = [n.strip() for n in os.environ.get(PLUGINS_ENV, "").split(",") if n.strip()]
    for name in names:
        _check_module_name(PLUGINS_ENV, name)
    return names


def _check_module_name(key: str, name: str) -> None:
    if not MODULE_PATTERN.match(name):
        raise ConfigError(key, name, "expected a module name, e.g. mypkg.controllers")


def _folders() -> list[str]:
    """The folders whose modules are allowed: the scenarios' folders, the working one."""
    return list(dict.fromkeys([*sorted(_allowed_folders), os.getcwd()]))


def _named(module_name: str) -> bool:
    """``module_name`` or a package above it is allowed by name."""
    names = {*BUILT_IN, *_allowed_names, *_env_names()}
    parts = module_name.split(".")
    return any(".".join(parts[: k + 1]) in names for k in range(len(parts)))


def find_allowed(spec: str, module_name: str) -> str | None:
    """Where the allowed module ``module_name`` is to be imported from: an allowed folder
    that holds it, or None where it is allowed by name (imported as Python finds it).
    ConfigError, with nothing imported, where it is not allowed."""
    if _named(module_name):
        return None
    parts = module_name.split(".")
    top = parts[0]
    for folder in _folders():
        base = Path(folder, *parts)
        if not (base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()):
            continue
        loaded = sys.modules.get(top)
        origin = getattr(loaded, "__file__", None) or next(
            iter(getattr(loaded, "__path__", [])), None
        )
        shadowed = top in sys.builtin_module_names or importlib.machinery.FrozenImporter.find_spec(
            top
        )
        if shadowed or (loaded is not None and not _under(origin, folder)):
            valid = f"'{top}' is already a module of Python or of the environment; rename yours"
            raise ConfigError("controller.method", spec, valid)
        return folder
    raise ConfigError(
        "controller.method",
        spec,
        f"no module named '{module_name}' in the scenario's folder or the working directory, "
        f"and none allowed by --allow-plugin MODULE or {PLUGINS_ENV} (comma-separated); "
        "it was not imported",
    )


def _under(path: str | None, folder: str) -> bool:
    return path is not None and Path(path).resolve().is_relative_to(folder)


def load_class(spec: str) -> type:
    """The class that ``spec`` (``package.module:ClassName``) names, from an allowed module."""
    if not PLUGIN_PATTERN.match(spec):
        raise ConfigError("controller.method", spec, "expected 'package.module:ClassName'")
    module_name, class_name = spec.split(":")
    folder = find_allowed(spec, module_name)
    module = _import(spec, module_name, folder)
    cls = getattr(module, class_name, None)
    if cls is None:
        valid = f"module '{module_name}' has no '{class_name}'"
        raise ConfigError("controller.method", spec, valid)
    if not isinstance(cls, type):
        valid = f"'{class_name}' is a {type(cls).__name__}; expected {_WHAT}"
        raise ConfigError("controller.method", spec, valid)
    return cls


def _import(spec: str, module_name: str, folder: str | None) -> Any:
    """Import ``module_name``: from ``folder`` (first on ``sys.path`` while it is imported,
    last afterwards, where it never shadows an installed module), or as Python finds it
    (with the working directory last on ``sys.path``, as a console script lacks it)."""
    first = [folder] if folder is not None else []
    for entry in [*first, os.getcwd()]:
        if entry not in sys.path:
            sys.path.append(entry)
    saved = list(sys.path)
    sys.path[:0] = first
    try:
        return importlib.import_module(module_name)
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
    finally:
        sys.path[:] = saved


def _import_failed(spec: str, module_name: str, err: Exception) -> ConfigError:
    return ConfigError(
        "controller.method", spec, f"importing '{module_name}' failed: {type(err).__name__}: {err}"
    )


def check_class(spec: str, cls: type) -> None:
    """``cls`` has ``reset(view)``, ``send(view)``, ``act(view, inbox)``, optionally
    ``telemetry()``, and a ``message_size`` in 0..MAX_MESSAGE_SIZE if it sets one on the
    class: read from the class, without making an instance."""
    for name, n_args in (*_INTERFACE, ("telemetry", 0)):
        raw = inspect.getattr_static(cls, name, None)
        method = getattr(cls, name, None)
        if name == "telemetry" and raw is None:
            continue
        if not callable(method):
            raise ConfigError("controller.method", spec, f"expected {_WHAT}: it has no {name}()")
        if not _takes(method, n_args + inspect.isfunction(raw)):  # a function: self first
            args = {0: "", 1: "view", 2: "view, inbox"}[n_args]
            raise ConfigError(
                "controller.method", spec, f"expected {_WHAT}: {name} must take ({args})"
            )
    size = inspect.getattr_static(cls, "message_size", None)
    if size is not None and not hasattr(size, "__get__"):  # else: the instance's, checked then
        _check_size(spec, size)


def _check_size(spec: str, size: object) -> None:
    if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= MAX_MESSAGE_SIZE:
        raise ConfigError(
            f"{spec}.message_size", size, f"expected an integer in 0..{MAX_MESSAGE_SIZE}"
        )


def construct(spec: str, cls: type, params: Mapping[str, Any]) -> ArmController:
    """``cls(**params)`` (``cls`` checked by :func:`check_class`), with its message size."""
    try:
        arm = cls(**params)
    except Exception as err:  # TypeError: parameters it does not take; others: it refused
        reason = str(err) if isinstance(err, IiwaCoopError) else f"{type(err).__name__}: {err}"
        valid = f"{spec} refused them: {reason} (it takes {_signature(cls)})"
        raise ConfigError("controller.params", dict(params), valid) from None
    _check_size(spec, getattr(arm, "message_size", None))
    return arm


def _signature(cls: type) -> str:
    """``(a, b=1.0)``: the names the class takes (and their defaults)."""
    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return "(...)"
    shown = [p.name if p.default is p.empty else f"{p.name}={p.default!r}" for p in params]
    return f"({', '.join(shown)})"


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
    """One instance of the class ``spec`` per arm, each made with ``params``: the module
    allowed, the class checked, before any instance is made."""
    cls = load_class(spec)
    check_class(spec, cls)
    return [construct(spec, cls, params) for _ in range(n_arms)]


def describe(spec: str, params: Mapping[str, Any]) -> str:
    """One line for ``validate``: the class, its parameters and what each arm sends."""
    (arm,) = arm_controllers(spec, params, 1)
    given = ", ".join(f"{k}={v!r}" for k, v in params.items())
    return f"{spec}({given}), one per arm, each sending {arm.message_size} numbers a period"
