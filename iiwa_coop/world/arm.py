"""One KUKA LBR iiwa 7 R800 on its own: joint count, model file, hardware limits, kinematics.

The kinematics are the paper's standard DH chain (Table 1), in numpy, so that the scenario
checks need neither MuJoCo nor a compiled model::

    T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i),
    d = (0.34, 0, 0.4, 0, 0.4, 0, 0.126) m, a = 0, alpha = pi/2 (links 1-6), 0 (link 7).

``assets/iiwa7/iiwa7.xml`` is built from the same table (its base body ``link0`` is DH frame
0, its ``attachment_site`` DH frame 7); the tests check both against each other.
"""

from __future__ import annotations

import math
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


_DH_COS_ALPHA, _DH_SIN_ALPHA = np.cos(DH_ALPHA_RAD), np.sin(DH_ALPHA_RAD)


def dh_chain(q, pos, rot, jac, frames):
    """Table 1's DH chain at joints q (7,), rad, written once for numpy and numba alike
    (:mod:`iiwa_coop.run.reach` compiles this same function for its IK).

    Out, in the arm's base frame: pos (3,) the flange position p_7, m; rot (3, 3) its
    rotation R_7; jac (3, 7) the translational Jacobian, column k ``z_k x (p_7 - p_k)``
    (joint k + 1 turns about DH frame k's z axis), m/rad; frames (7, 2, 3) the joint axes
    z_k and origins p_k, k = 0..6 (``frames[:, 0]`` is the angular Jacobian's columns).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    for k in range(ARM_DOF):
        frames[k, 0, 0], frames[k, 0, 1], frames[k, 0, 2] = r02, r12, r22
        frames[k, 1, 0], frames[k, 1, 1], frames[k, 1, 2] = px, py, pz
        c, s = math.cos(q[k]), math.sin(q[k])
        ca, sa, d, a = _DH_COS_ALPHA[k], _DH_SIN_ALPHA[k], DH_D_M[k], DH_A_M[k]
        # R Rz(theta) Rx(alpha), row by row; p + R Rz(theta) (a, 0, d)
        x0, y0 = r00 * c + r01 * s, -r00 * s + r01 * c
        x1, y1 = r10 * c + r11 * s, -r10 * s + r11 * c
        x2, y2 = r20 * c + r21 * s, -r20 * s + r21 * c
        px, py, pz = px + d * r02 + a * x0, py + d * r12 + a * x1, pz + d * r22 + a * x2
        r00, r01, r02 = x0, y0 * ca + r02 * sa, -y0 * sa + r02 * ca
        r10, r11, r12 = x1, y1 * ca + r12 * sa, -y1 * sa + r12 * ca
        r20, r21, r22 = x2, y2 * ca + r22 * sa, -y2 * sa + r22 * ca
    pos[0], pos[1], pos[2] = px, py, pz
    rot[0, 0], rot[0, 1], rot[0, 2] = r00, r01, r02
    rot[1, 0], rot[1, 1], rot[1, 2] = r10, r11, r12
    rot[2, 0], rot[2, 1], rot[2, 2] = r20, r21, r22
    for k in range(ARM_DOF):
        ax, ay, az = frames[k, 0, 0], frames[k, 0, 1], frames[k, 0, 2]
        dx, dy, dz = px - frames[k, 1, 0], py - frames[k, 1, 1], pz - frames[k, 1, 2]
        jac[0, k] = ay * dz - az * dy
        jac[1, k] = az * dx - ax * dz
        jac[2, k] = ax * dy - ay * dx


def _chains(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`dh_chain` of each row of q (N, 7): pos (N, 3), rot (N, 3, 3), jac (N, 3, 7)
    and frames (N, 7, 2, 3)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, ARM_DOF)
    n = len(q)
    pos, rot = np.empty((n, 3)), np.empty((n, 3, 3))
    jac, frames = np.empty((n, 3, ARM_DOF)), np.empty((n, ARM_DOF, 2, 3))
    for b in range(n):
        dh_chain(q[b].tolist(), pos[b], rot[b], jac[b], frames[b])
    return pos, rot, jac, frames


def flange_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange position (N, 3), m, and rotation (N, 3, 3) in the arm's base frame at joints
    q (N, 7), rad."""
    pos, rot, _, _ = _chains(q)
    return pos, rot


def flange_pose_jacobians(q: np.ndarray) -> np.ndarray:
    """(N, 6, 7) Jacobians of the flange's twist in the arm's base frame: rows 0..2 the
    translational ones (:func:`flange_jacobians`), m/rad, rows 3..5 the angular velocity
    per joint speed, ``z_{k-1}`` (``controller.task: pose``)."""
    _, _, jac, frames = _chains(q)
    return np.concatenate([jac, frames[:, :, 0].transpose(0, 2, 1)], axis=1)


def flange_jacobians(q: np.ndarray) -> np.ndarray:
    """(N, 3, 7) translational Jacobians of the flange in the arm's base frame, m/rad:
    column k is ``z_{k-1} x (p_7 - p_{k-1})`` (joint k turns about DH frame k-1's z axis)."""
    return _chains(q)[2]
