"""iiwa-coop: KUKA iiwa arms carrying one payload under distributed RNN control.

Implements "Cooperative Kinematic Control for Multiple Redundant Manipulators Under
Partially Known Information Using Recurrent Neural Network" (IEEE Access, 2020) in MuJoCo.
"""

from __future__ import annotations

import contextlib
import ctypes.util
import os
import stat
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

try:
    __version__ = metadata.version("iiwa-coop")  # pyproject.toml holds the one number
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
__all__ = ["run_batch", "run_scenario"]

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


def _can_write(folder: Path) -> bool:
    """Whether ``folder`` could be made (its nearest existing ancestor is writable) and written."""
    for candidate in (folder, *folder.parents):
        if candidate.exists():
            return candidate.is_dir() and os.access(candidate, os.W_OK | os.X_OK)
    return False


def _private_folder(folder: Path) -> bool:
    """Make ``folder`` (mode 0700) and say whether it is this user's alone.

    numba's cache holds pickles that it loads: in a shared place such as /tmp, a folder made
    by another user would run that user's code here.
    """
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = folder.lstat()
    except OSError:
        return False
    shared = stat.S_IWGRP | stat.S_IWOTH
    mine = not hasattr(os, "getuid") or info.st_uid == os.getuid()
    return stat.S_ISDIR(info.st_mode) and mine and not info.st_mode & shared


def _user_id() -> str:
    return str(os.getuid()) if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")


def _choose_numba_cache() -> None:
    """numba's compile cache needs a writable folder chosen before numba is first imported.

    ``@njit(cache=True)`` raises at import ("no locator available") where it can write
    neither the package's ``__pycache__`` nor the user's cache folder: a system-wide install
    or a container image run by another user. Keep ``NUMBA_CACHE_DIR`` when it is set, and
    numba's default beside the package when that is writable; else use the user's cache
    folder (``$XDG_CACHE_HOME`` or ``~/.cache``), else a private one in the temporary folder;
    else turn the cache off (``IIWA_COOP_NUMBA_CACHE=off``, read by :mod:`iiwa_coop.jit`:
    each process compiles its kernels afresh) and say so once.
    """
    if os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("IIWA_COOP_NUMBA_CACHE") == "off":
        return
    package = Path(__file__).resolve().parent
    sources = [package, *(p.parent for p in package.glob("*/__init__.py"))]
    if all(_can_write(folder / "__pycache__") for folder in sources):
        return
    user_cache = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    candidates = [Path(user_cache) / "numba"] if os.path.isabs(user_cache) else []
    with contextlib.suppress(FileNotFoundError):  # raised where no temporary folder is usable
        candidates.append(Path(tempfile.gettempdir()) / f"iiwa-coop-numba-{_user_id()}")
    for folder in candidates:
        if _can_write(folder) and _private_folder(folder):
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            return
    os.environ["IIWA_COOP_NUMBA_CACHE"] = "off"
    print(
        "warning: numba's compile cache is off: neither the package's __pycache__ nor "
        f"{' nor '.join(map(str, candidates)) or 'a cache folder'} is writable (set "
        "NUMBA_CACHE_DIR to a writable folder); each process compiles its kernels afresh",
        file=sys.stderr,
    )


_choose_numba_cache()


def _choose_matplotlib_config() -> None:
    """Matplotlib's config and font-cache folder, chosen before matplotlib is first imported.

    Where ``$XDG_CONFIG_HOME/matplotlib`` (or ``~/.config/matplotlib``) cannot be written,
    matplotlib makes a new temporary folder in every process and warns in three lines each
    time. Keep ``MPLCONFIGDIR`` when it is set; else use a private folder in the temporary
    folder that every process of this user shares (its font cache is built once).
    """
    if os.environ.get("MPLCONFIGDIR"):
        return
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.expanduser("~/.config")
    if os.path.isabs(config) and _can_write(Path(config) / "matplotlib"):
        return
    with contextlib.suppress(FileNotFoundError):  # raised where no temporary folder is usable
        folder = Path(tempfile.gettempdir()) / f"iiwa-coop-matplotlib-{_user_id()}"
        if _can_write(folder) and _private_folder(folder):
            os.environ["MPLCONFIGDIR"] = str(folder)


_choose_matplotlib_config()


def __getattr__(name: str) -> Any:
    """``from iiwa_coop import run_scenario`` (or ``run_batch``) without importing MuJoCo for
    every submodule."""
    if name == "run_scenario":
        from iiwa_coop.run.runner import run_scenario

        return run_scenario
    if name == "run_batch":
        from iiwa_coop.run.batch import run_batch

        return run_batch
    raise AttributeError(f"module 'iiwa_coop' has no attribute {name!r}")
