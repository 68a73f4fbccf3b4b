"""The public path of the per-arm controller interface (re-exported from
:mod:`iiwa_coop.arms.interface`); plug-in authors import from here or from
:mod:`iiwa_coop.arms`."""

from iiwa_coop.arms.interface import ArmController, ArmLimits, ArmView, Command, Inbox

__all__ = ["ArmController", "ArmLimits", "ArmView", "Command", "Inbox"]
