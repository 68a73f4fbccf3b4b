"""iiwa-coop: KUKA iiwa arms carrying one payload under distributed RNN control.

Implements "Cooperative Kinematic Control for Multiple Redundant Manipulators Under
Partially Known Information Using Recurrent Neural Network" (IEEE Access, 2020) in MuJoCo.
"""

from __future__ import annotations

import ctypes.util
import os
from importlib import metadata
from typing import Any

try:
    __version__ = metadata.version("iiwa-coop")  # pyproject.toml holds the one number
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
__all__ = ["run_scenario"]

_GL_OFF = ("disable", "disabled", "off", "false", "0")
_GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa", "glx": "GL", "glfw": "glfw"}


def _choose_gl_backend() -> None:
    """Offscreen rendering needs the GL backend chosen before mujoco is first imported.

    MuJoCo reads MUJOCO_GL once, at import, and raises there for an unknown value or a
    missing library. Default to EGL; for a backend that cannot load, record why (the run
    then writes everything but the video and says so) and disable GL.
    """
    requested = os.environ.setdefault("MUJOCO_GL", "egl").strip().lower()
    if requested in _GL_OFF:
        return
    if requested not in _GL_LIBRARIES:
        problem = f"MUJOCO_GL={requested} is not one of {', '.join(_GL_LIBRARIES)}"
    elif requested != "glfw" and ctypes.util.find_library(_GL_LIBRARIES[requested]) is None:
        problem = f"MUJOCO_GL={requested} but lib{_GL_LIBRARIES[requested]} is not installed"
    else:
        return
    os.environ["IIWA_COOP_GL_PROBLEM"] = problem  # read by iiwa_coop.results.render
    os.environ["MUJOCO_GL"] = "disable"


_choose_gl_backend()


def __getattr__(name: str) -> Any:
    """``from iiwa_coop import run_scenario`` without importing MuJoCo for every submodule."""
    if name == "run_scenario":
        from iiwa_coop.run.runner import run_scenario

        return run_scenario
    raise AttributeError(f"module 'iiwa_coop' has no attribute {name!r}")
