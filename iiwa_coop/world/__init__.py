"""The physical world: one iiwa's model and kinematics (:mod:`~iiwa_coop.world.arm`), the
MuJoCo scene with its welds and sensing (:mod:`~iiwa_coop.world.scene`), and the weld
wrenches read from MuJoCo's constraint rows (:mod:`~iiwa_coop.world.wrench`).

Importing it checks the installed MuJoCo against ``MUJOCO_REQUIRED`` (the lower bound
in pyproject.toml), before anything loads MuJoCo: an older one is one line naming both
versions (:class:`~iiwa_coop.errors.IiwaCoopError`, exit 2), not an XML or attribute error
from deep inside a run."""

from __future__ import annotations

import re
from importlib import metadata

from iiwa_coop.errors import IiwaCoopError

MUJOCO_REQUIRED = "4.0"
"""The lowest MuJoCo the scene loads and runs in (``GLContext.as_current``, the offscreen
views, first came in 4.0.0)."""


def _release(version: str) -> tuple[int, ...]:
    match = re.match(r"\d+(\.\d+)*", version)
    return tuple(int(part) for part in match.group().split(".")) if match else ()


def check_mujoco() -> None:
    """IiwaCoopError where the installed MuJoCo is older than :data:`MUJOCO_REQUIRED`."""
    try:
        installed = metadata.version("mujoco")
    except metadata.PackageNotFoundError:
        return  # importing mujoco says that it is missing
    if _release(installed) < _release(MUJOCO_REQUIRED):
        raise IiwaCoopError(
            f"MuJoCo {installed} is installed; iiwa-coop needs mujoco>={MUJOCO_REQUIRED} "
            f"(pip install 'mujoco>={MUJOCO_REQUIRED}')"
        )


check_mujoco()
