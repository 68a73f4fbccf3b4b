"""The arms' measured state, every control period: the compiled kernels that read one
MjData of a :class:`~iiwa_coop.world.scene.Scene` (joints, flange positions and Jacobians,
their checks, the physics signals, the flange orientations) and :class:`Sensor`, which
takes the views of the data and the scene's indices once and calls them."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from iiwa_coop.jit import borrowing, njit
from iiwa_coop.world.scene import Scene, hinge_jacobians_into
from iiwa_coop.world.wrench import weld_first_rows, weld_signals_into


@borrowing(cache=True)
def rotation_rows_into(xaxis, site_xmat, joint_ids, site_ids, jac, ee_rot):
    """``controller.task: pose``: rows 3..5 of the (N, 6, 7) flange Jacobians, each hinge's
    world axis (the flange's angular velocity per joint speed), and the flange rotations
    ``ee_rot`` (N, 3, 3) from ``site_xmat`` (compiled: once per control period)."""
    for i in range(joint_ids.shape[0]):
        for k in range(joint_ids.shape[1]):
            for r in range(3):
                jac[i, 3 + r, k] = xaxis[joint_ids[i, k], r]
        for r in range(3):
            for c in range(3):
                ee_rot[i, r, c] = site_xmat[site_ids[i], 3 * r + c]


SENSED_FINE, SENSED_NAN, SENSED_WARNING, SENSED_FAST = 0, 1, 2, 3
"""What :func:`sense_into` found: a fine state, a non-finite measured state, a MuJoCo
warning, a speed beyond the limit."""


@borrowing(cache=True)
def sense_into(
    xaxis, xanchor, site_xpos, qpos, qvel, warnings, joint_ids, site_ids, qpos_adr,
    check_physics, max_speed, q, ee_pos, jac,
):  # fmt: skip
    """The arms' measured state into ``q`` (N, 7), ``ee_pos`` (N, 3), ``jac`` (N, 3, 7),
    and its checks (compiled: once per control period). Returns :data:`SENSED_FINE`, or
    the first failed check: a non-finite joint angle or flange position, then with
    ``check_physics`` a MuJoCo warning counted, then any ``|qvel|`` beyond ``max_speed``."""
    hinge_jacobians_into(xaxis, xanchor, site_xpos, joint_ids, site_ids, jac)
    finite = True
    for i in range(q.shape[0]):
        for k in range(q.shape[1]):
            q[i, k] = qpos[qpos_adr[i, k]]
            finite = finite and math.isfinite(q[i, k])
        for r in range(3):
            ee_pos[i, r] = site_xpos[site_ids[i], r]
            finite = finite and math.isfinite(ee_pos[i, r])
    if not finite:
        return SENSED_NAN
    if not check_physics:
        return SENSED_FINE
    for k in range(warnings.size):
        if warnings[k] != 0:
            return SENSED_WARNING
    for k in range(qvel.size):
        if abs(qvel[k]) > max_speed:
            return SENSED_FAST
    return SENSED_FINE


@borrowing(cache=True)
def physics_signals_into(
    qvel, site_xpos, efc_force, n_eq_rows, dof_adr, flange_ids, grasp_ids, welds_in_order,
    qvel_out, violation_out, force_out,
):  # fmt: skip
    """The recorded physics signals: the arms' joint speeds, each weld's gap (m) and, where
    every weld is active in arm order (six rows each, MuJoCo's equality rows first), its
    translational force (N). False where the force needs the general path
    (:meth:`~iiwa_coop.world.scene.Scene.weld_force_n`)."""
    n_arms = dof_adr.shape[0]
    for i in range(n_arms):
        for k in range(dof_adr.shape[1]):
            qvel_out[i, k] = qvel[dof_adr[i, k]]
        gap = 0.0
        for r in range(3):
            d = site_xpos[flange_ids[i], r] - site_xpos[grasp_ids[i], r]
            gap += d * d
        violation_out[i] = math.sqrt(gap)
    if not (welds_in_order and n_eq_rows == 6 * n_arms):
        return False
    for i in range(n_arms):
        f = 0.0
        for r in range(3):
            f += efc_force[6 * i + r] * efc_force[6 * i + r]
        force_out[i] = math.sqrt(f)
    return True


class Sensor:
    """The arms' measured state of one MjData, every control period, through the compiled
    :func:`sense_into` and :func:`physics_signals_into` (the views of ``data`` and the
    scene's indices are taken once)."""

    def __init__(self, scene: Scene, data: mujoco.MjData, max_speed: float) -> None:
        self.scene, self.data, self.max_speed = scene, data, float(max_speed)
        self._state = (data.xaxis, data.xanchor, data.site_xpos, data.qpos, data.qvel)
        self._warnings = data.warning.number  # a view: counts as MuJoCo updates them
        self._arms = (scene.joint_ids, scene.flange_site_ids, scene.qpos_adr)
        self._welds = (scene.dof_adr, scene.flange_site_ids, scene.grasp_site_ids)
        self._in_order = scene.welds_in_arm_order
        self._first_rows = 6 * np.arange(scene.n_arms, dtype=np.int64)
        body, model = scene.payload_body_id, scene.model
        self._payload = (
            int(model.jnt_dofadr[model.body_jntadr[body]]),
            data.xmat[body].reshape(3, 3),
            data.xpos[body],
            data.site_xpos,
            scene.grasp_site_ids,
            scene.config.grasp == "rigid",
            np.zeros((scene.n_arms, 3)),
        )
        self._sparse = bool(mujoco.mj_isSparse(model))
        self._site_xmat = data.site_xmat

    def sense(
        self,
        q: np.ndarray,
        ee_pos: np.ndarray,
        jac: np.ndarray,
        physics: bool,
        ee_rot: np.ndarray | None = None,
    ) -> int:
        """:func:`sense_into` (returns its verdict, :data:`SENSED_FINE` if all is well);
        with ``ee_rot`` (``task: pose``) also the flange rotations and the Jacobians'
        rotational rows (:func:`rotation_rows_into`)."""
        if ee_rot is not None:
            data, (joint_ids, site_ids, _) = self.data, self._arms
            rotation_rows_into(data.xaxis, data.site_xmat, joint_ids, site_ids, jac, ee_rot)
        return sense_into(
            *self._state, self._warnings, *self._arms, physics, self.max_speed, q, ee_pos, jac
        )

    def physics_signals(self, qvel: np.ndarray, violation: np.ndarray, force: np.ndarray) -> None:
        """The joint speeds (N, 7), weld gaps (N,) m and weld forces (N,) N into the arrays."""
        data = self.data
        if not physics_signals_into(
            data.qvel, data.site_xpos, data.efc_force, data.ne, *self._welds, self._in_order,
            qvel, violation, force,
        ):  # fmt: skip
            force[:] = self.scene.weld_force_n(data)

    def flange_quats(self, out: np.ndarray) -> np.ndarray:
        """(N, 4) the flanges' world orientations (w, x, y, z) into ``out``."""
        rotations_to_quats_into(self._site_xmat, self.scene.flange_site_ids, out)
        return out

    def weld_wrenches(self, wrench: np.ndarray, internal: np.ndarray) -> None:
        """(N, 6) each weld's wrench on the payload, world frame, the torque about its grasp
        point, into ``wrench`` (:func:`~iiwa_coop.world.wrench.weld_wrenches_into`), and their
        internal part into ``internal`` (:func:`~iiwa_coop.world.wrench.internal_wrench_into`)."""
        scene, data = self.scene, self.data
        if self._in_order and data.ne == 6 * scene.n_arms:
            first = self._first_rows  # every weld active: six rows each, in equality order
        else:
            first = weld_first_rows(data, scene.weld_ids)
        dof0, rot, origin, site_xpos, grasps, rigid, offset = self._payload
        weld_signals_into(
            data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind, self._sparse,
            scene.model.nv, data.efc_force, first, dof0, rot, origin, site_xpos, grasps, rigid,
            offset, wrench, internal,
        )  # fmt: skip


@borrowing(cache=True)
def rotations_to_quats_into(xmat, ids, out):
    """out[i] (w, x, y, z), w >= 0: the unit quaternion of the rotation ``xmat[ids[i]]``
    (9 entries, row-major), :func:`rotation_to_quat_into`'s."""
    for i in range(ids.shape[0]):
        rotation_to_quat_into(xmat[ids[i]], out[i])


@njit(cache=True)
def rotation_to_quat_into(m, out):
    """out (w, x, y, z), w >= 0: the unit quaternion of the rotation ``m`` (9 entries,
    row-major), by Shepperd's method (the largest of the four squares first)."""
    trace = m[0] + m[4] + m[8]
    big = max(trace, m[0], m[4], m[8])
    if big == trace:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = s / 4.0, (m[7] - m[5]) / s, (m[2] - m[6]) / s, (m[3] - m[1]) / s
    elif big == m[0]:
        s = 2.0 * math.sqrt(1.0 + m[0] - m[4] - m[8])
        w, x, y, z = (m[7] - m[5]) / s, s / 4.0, (m[1] + m[3]) / s, (m[2] + m[6]) / s
    elif big == m[4]:
        s = 2.0 * math.sqrt(1.0 + m[4] - m[0] - m[8])
        w, x, y, z = (m[2] - m[6]) / s, (m[1] + m[3]) / s, s / 4.0, (m[5] + m[7]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[8] - m[0] - m[4])
        w, x, y, z = (m[3] - m[1]) / s, (m[2] + m[6]) / s, (m[5] + m[7]) / s, s / 4.0
    sign = -1.0 if w < 0.0 else 1.0
    norm = sign / math.sqrt(w * w + x * x + y * y + z * z)
    out[0], out[1], out[2], out[3] = w * norm, x * norm, y * norm, z * norm


class FlangeFit:
    """:func:`~iiwa_coop.results.metrics.flange_fit_pose` for one state at a time, set up
    once for the flanges at t = 0 ``ee0`` (N, 3) and the payload's home pose ``home``
    (7,): the kinematic loop's payload pose, every control period (the damper rows
    against the payload sense it, :mod:`iiwa_coop.control.avoidance`), one compiled call,
    :func:`flange_fit_into`, in either run loop."""

    def __init__(self, ee0: np.ndarray, home: np.ndarray) -> None:
        mean0 = ee0.mean(axis=0)
        self.start = np.ascontiguousarray(ee0 - mean0)  # (N, 3) the grasp points, centred
        self.offset = home[:3] - mean0  # (3,) the payload's origin from their mean
        self.home_rot = np.zeros(9)  # its home rotation, row-major
        mujoco.mju_quat2Mat(self.home_rot, home[3:])

    def pose_into(self, ee: np.ndarray, out: np.ndarray) -> None:
        """The fitted pose for the flanges ``ee`` (N, 3) into ``out`` (7,): position,
        then unit quaternion (w, x, y, z), w >= 0."""
        flange_fit_into(self.start, self.offset, self.home_rot, ee, out)


@borrowing(cache=True, nogil=True)
def flange_fit_into(start, offset, home_rot, ee, out):
    """:class:`FlangeFit`'s pose (Kabsch): the mean of the flanges ``ee`` (N, 3) plus the
    rotation ``R = V diag(1, 1, det(U V^T)) U^T`` (``U S V^T`` the SVD of ``start^T (ee -
    mean)``) of the ``offset``; the quaternion of ``R`` times the ``home_rot``
    (:func:`rotations_to_quats_into`). Into ``out`` (7,)."""
    n = ee.shape[0]
    mean = np.zeros(3)
    for i in range(n):
        for r in range(3):
            mean[r] += ee[i, r]
    mean /= n
    cross = np.zeros((3, 3))
    for i in range(n):
        for r in range(3):
            for c in range(3):
                cross[r, c] += start[i, r] * (ee[i, c] - mean[c])
    u, _, vt = np.linalg.svd(cross)
    flip = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    turn = np.zeros((3, 3))
    for r in range(3):
        for c in range(3):
            for k in range(3):
                turn[r, c] += vt[k, r] * (flip if k == 2 else 1.0) * u[c, k]
    rot = np.zeros(9)
    for r in range(3):
        out[r] = mean[r] + turn[r, 0] * offset[0] + turn[r, 1] * offset[1] + turn[r, 2] * offset[2]
        for c in range(3):
            for k in range(3):
                rot[3 * r + c] += turn[r, k] * home_rot[3 * k + c]
    rotation_to_quat_into(rot, out[3:])
