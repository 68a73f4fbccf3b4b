"""One KUKA LBR iiwa 7 R800 on its own: joint count, model file, hardware limits, kinematics.

The kinematics are the paper's standard DH chain (Table 1), in numpy, so that the scenario
checks need neither MuJoCo nor a compiled model::

    T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i),
    d = (0.34, 0, 0.4, 0, 0.4, 0, 0.126) m, a = 0, alpha = pi/2 (links 1-6), 0 (link 7).

``assets/iiwa7/iiwa7.xml`` is built from the same table (its base body ``link0`` is DH frame
0, its ``attachment_site`` DH frame 7); the tests check both against each other.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np


def _arm_xml_path() -> Path:
    """The arm model: ``assets/`` beside the package (a checkout, an editable install),
    else the copy that the wheel carries as ``iiwa_coop.assets``."""
    beside = Path(__file__).resolve().parents[2] / "assets" / "iiwa7" / "iiwa7.xml"
    if beside.is_file():
        return beside
    return Path(str(resources.files("iiwa_coop.assets") / "iiwa7" / "iiwa7.xml"))


ARM_XML_PATH = _arm_xml_path()
ARM_DOF = 7
FLANGE_SITE = "attachment_site"

# Table 1 of the paper (standard DH), m and rad.
DH_D_M = np.array([0.34, 0.0, 0.4, 0.0, 0.4, 0.0, 0.126])
DH_A_M = np.zeros(ARM_DOF)
DH_ALPHA_RAD = np.array([np.pi / 2] * 6 + [0.0])

# KUKA LBR iiwa 7 R800 data sheet: joint ranges +-, rad; top joint speeds, rad/s.
HARDWARE_JOINT_LIMITS_RAD = np.deg2rad([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
HARDWARE_JOINT_SPEEDS_RAD_S = np.deg2rad([98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0])


def _dh_frames(q: np.ndarray) -> np.ndarray:
    """(N, 8, 4, 4) poses of DH frames 0..7 in the base frame at joints q (N, 7)."""
    q = np.asarray(q, dtype=np.float64)
    n = len(q)
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(DH_ALPHA_RAD), np.sin(DH_ALPHA_RAD)
    link = np.zeros((n, ARM_DOF, 4, 4))
    link[..., 0, 0], link[..., 0, 1], link[..., 0, 2] = ct, -st * ca, st * sa
    link[..., 1, 0], link[..., 1, 1], link[..., 1, 2] = st, ct * ca, -ct * sa
    link[..., 2, 1], link[..., 2, 2] = sa, ca
    link[..., 0, 3], link[..., 1, 3], link[..., 2, 3] = DH_A_M * ct, DH_A_M * st, DH_D_M
    link[..., 3, 3] = 1.0
    frames = np.empty((n, ARM_DOF + 1, 4, 4))
    frames[:, 0] = np.eye(4)
    for i in range(ARM_DOF):
        frames[:, i + 1] = frames[:, i] @ link[:, i]
    return frames


def flange_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange position (N, 3), m, and rotation (N, 3, 3) in the arm's base frame at joints
    q (N, 7), rad."""
    flange = _dh_frames(q)[:, ARM_DOF]
    return flange[:, :3, 3].copy(), flange[:, :3, :3].copy()


def flange_pose_jacobians(q: np.ndarray) -> np.ndarray:
    """(N, 6, 7) Jacobians of the flange's twist in the arm's base frame: rows 0..2 the
    translational ones (:func:`flange_jacobians`), m/rad, rows 3..5 the angular velocity
    per joint speed, ``z_{k-1}`` (``controller.task: pose``)."""
    frames = _dh_frames(q)
    axes = frames[:, :ARM_DOF, :3, 2]
    lever = frames[:, ARM_DOF, None, :3, 3] - frames[:, :ARM_DOF, :3, 3]
    return np.concatenate([np.cross(axes, lever), axes], axis=2).transpose(0, 2, 1)


def flange_jacobians(q: np.ndarray) -> np.ndarray:
    """(N, 3, 7) translational Jacobians of the flange in the arm's base frame, m/rad:
    column k is ``z_{k-1} x (p_7 - p_{k-1})`` (joint k turns about DH frame k-1's z axis)."""
    frames = _dh_frames(q)
    axes = frames[:, :ARM_DOF, :3, 2]
    lever = frames[:, ARM_DOF, None, :3, 3] - frames[:, :ARM_DOF, :3, 3]
    return np.cross(axes, lever).transpose(0, 2, 1)
