"""The physical world: one iiwa's model and kinematics (:mod:`~iiwa_coop.world.arm`), the
MuJoCo scene with its welds and sensing (:mod:`~iiwa_coop.world.scene`), and the weld
wrenches read from MuJoCo's constraint rows (:mod:`~iiwa_coop.world.wrench`)."""
