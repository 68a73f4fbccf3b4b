"""The per-arm controller interface (public): the types a plug-in controller sees, loading
a plug-in ``module:Class``, a team of per-arm controllers, and the paper's scheme written
per arm.

``from iiwa_coop.arms import ArmController, ArmView, Inbox`` (or the same names from
``iiwa_coop.arm_interface``) is the stable path for plug-in authors.
"""

from iiwa_coop.arms.interface import ArmController, ArmLimits, ArmView, Command, Inbox

__all__ = ["ArmController", "ArmLimits", "ArmView", "Command", "Inbox"]
