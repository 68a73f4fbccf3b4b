"""The paper's scheme on the full pose (``controller.task: pose``): each arm's estimate of
the payload's pose, the formation error on SE(3), and the rigid-body twist map
(docs/pose.md derives them step by step).

What arm i knows locally: its own flange pose ``(r_i(t), F_i(t))`` (position and rotation,
world frame) and, at t = 0, the payload's initial position ``p_0`` (the only shared fact):
its lever arm ``o_i = r_i(0) - p_0``. With a rigid grasp the flange turns with the payload,
so the arm's estimate of the payload's rotation since t = 0 is its own flange's,
``dR_i = F_i(t) F_i(0)^T``, and of the payload's displacement
``dp_i = r_i(t) - p_0 - dR_i o_i``. Both are what it sends its neighbours, as the 6-vector
``s_i = (dp_i, log dR_i)`` (:func:`pose_displacement_into`), with its 6-D twist estimate
``xihat_i = (vhat_i, what_i)`` of the command ``xi_d = (v_d, w_d)``.

Per period, generalising the paper's equations:

- (7) on the 6-D twist: ``c_i = sum_j a_ij (xihat_i - xihat_j) + b_i (xihat_i - xi_d)``,
  the same observer with the Kronecker factor ``I_6``;
- (9) on the pose: ``e_p,i = sum_j a_ij (dp_i - dp_j) + b_i (dp_i - d_0)`` as before, and
  ``e_r,i = sum_j a_ij log(dR_i dR_j^T) + b_i log(dR_i R_d^T)`` through the SO(3) log;
- (10) on the payload's twist, ``v*_i = vhat_i - k e_p,i``, ``w*_i = what_i - k_r e_r,i``,
  carried to the flange by the rigid-body map ``u_i = (v*_i + w*_i x dR_i o_i, w*_i)``
  (:func:`pose_qps_into`), so that an arm that meets ``J_i x = u_i`` (12a) moves its
  payload estimate with exactly ``dp_i' = v*_i``, ``dR_i' = [w*_i]x dR_i``;
- (12) with the 6 x 7 flange Jacobian (translational rows over rotational rows, world
  frame), the same bounds (12c), solved by the network (16) with ``n = 6``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types
from numba.extending import overload

from iiwa_coop import so3
from iiwa_coop.control.disagreement import (
    disagreement_into,
    disagreement_pair_into,
    in_degrees_into,
)
from iiwa_coop.control.qp import scalar_bounds_into
from iiwa_coop.errors import ConfigError
from iiwa_coop.jit import borrowing, njit
from iiwa_coop.trajectory import Trajectory

exp_into = njit(cache=True)(so3.exp_into)
"""Compiled :func:`iiwa_coop.so3.exp_into` (one rotation vector to its matrix)."""
log_into = njit(cache=True)(so3.log_into)
"""Compiled :func:`iiwa_coop.so3.log_into` (one rotation matrix to its vector)."""

POSE_DIM = 6
"""The task dimension of ``controller.task: pose``: (v, w) and (dp, log dR)."""

SAMPLE_BLOCK = 1000
"""Control periods of the command evaluated at once (:meth:`PoseTask.reference`)."""


@borrowing(cache=True)
def pose_displacement_into(ee_pos, ee_pos0, ee_rot, ee_rot0, lever, out):
    """Each arm's estimate of the payload's pose since t = 0, ``out[i] = (dp_i, log dR_i)``
    (N, 6): ``dR_i = F_i F_i(0)^T``, ``dp_i = r_i - r_i(0) + o_i - dR_i o_i`` from the
    flange positions ``ee_pos`` (N, 3), rotations ``ee_rot`` (N, 3, 3), their values at
    t = 0 and the lever arms ``o_i = r_i(0) - p_0`` (N, 3)."""
    turn = np.empty((3, 3))
    for i in range(ee_pos.shape[0]):
        for r in range(3):
            for c in range(3):
                acc = 0.0
                for k in range(3):
                    acc += ee_rot[i, r, k] * ee_rot0[i, c, k]
                turn[r, c] = acc
        for r in range(3):
            moved = 0.0
            for k in range(3):
                moved += turn[r, k] * lever[i, k]
            out[i, r] = ee_pos[i, r] - ee_pos0[i, r] + (lever[i, r] - moved)
        log_into(turn, out[i, 3:])


@njit(cache=True)
def rotations_into(own_s, turns):
    """Each arm's estimate of the payload's rotation as a matrix, ``turns[i] = exp(own_s[i,
    3:])`` (N, 3, 3), from the poses ``own_s`` (N, 6) it sends: computed once per period and
    shared by the formation error (9) and the rigid-body map (10) (compiled)."""
    for i in range(own_s.shape[0]):
        exp_into(own_s[i, 3:], turns[i])


@njit(cache=True)
def _add_relative_log(turn, other, scratch, out):
    """``out (3,) += log(turn other^T)`` for rotations ``turn``, ``other`` (3, 3);
    ``scratch`` (3, 3) and (3,)."""
    rel, err = scratch
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for k in range(3):
                acc += turn[r, k] * other[c, k]
            rel[r, c] = acc
    log_into(rel, err)
    for r in range(3):
        out[r] += err[r]


@njit(cache=True)
def pose_errors_into(own_xi, rec_xi, xi_d, own_s, turns, rec_s, s_d, dst, b, c_out, e_out, weight):
    """The 6-D disagreement c_i of (7) and the pose formation error e_i of (9) (module
    docstring), over the messages addressed to each arm, into ``c_out``, ``e_out`` (N, 6)
    and ``weight`` (N,) ``sum_j a_ij + b_i``. ``own_*`` (N, 6), ``rec_*`` (E, 6) what each
    message carried, ``xi_d``, ``s_d`` (1, 6) the command; ``turns`` (N, 3, 3) each arm's
    rotation estimate (:func:`rotations_into`), each received rotation vector and the
    command's turned into a matrix once. False if a message is addressed to no arm
    (compiled)."""
    if not in_degrees_into(dst, weight):
        return False
    disagreement_into(own_xi, rec_xi, dst, weight, b, xi_d, c_out)
    disagreement_into(own_s[:, :3], rec_s[:, :3], dst, weight, b, s_d[:, :3], e_out[:, :3])
    heard, command = np.empty((3, 3)), np.empty((3, 3))
    scratch = (np.empty((3, 3)), np.empty(3))
    for i in range(e_out.shape[0]):
        for r in range(3, 6):
            e_out[i, r] = 0.0
    for k in range(dst.size):
        exp_into(rec_s[k, 3:], heard)
        _add_relative_log(turns[dst[k]], heard, scratch, e_out[dst[k], 3:])
    exp_into(s_d[0, 3:], command)
    for i in range(e_out.shape[0]):
        if b[i]:
            _add_relative_log(turns[i], command, scratch, e_out[i, 3:])
        weight[i] += 1.0 * b[i]
    return True


def task_errors_into(shared, turns, rest):
    """c_i (7) and e_i (9) of either task, their arguments written once: ``shared`` = (own
    velocity estimates, received ones, command, own displacement) and ``rest`` = (received
    displacements, command, dst, b, c_out, e_out, weight) of
    :func:`~iiwa_coop.control.disagreement.disagreement_pair_into` (the 3-D task, ``turns``
    None) or of :func:`pose_errors_into` (the 6-D task, with the rotations ``turns``
    between them). False if a message is addressed to no arm. In a kernel the task is
    chosen by ``turns``' type, so that only its callee compiles
    (:func:`iiwa_coop.jit.row_or_none`)."""
    if turns is None:
        return disagreement_pair_into(*shared, *rest)
    return pose_errors_into(*shared, turns, *rest)


@overload(task_errors_into)
def _task_errors_into(shared, turns, rest):
    if isinstance(turns, types.NoneType):
        return lambda shared, turns, rest: disagreement_pair_into(*shared, *rest)
    return lambda shared, turns, rest: pose_errors_into(*shared, turns, *rest)


@njit(cache=True)
def pose_qps_into(xihat, e, turns, lever, k_r, q, p, u, lo, hi):
    """The period's 6-D QPs: the feedback twist ``v* = vhat - k e_p``, ``w* = what - k_r
    e_r`` (10) carried to the flange, ``u = (v* + w* x dR o, w*)`` with each arm's rotation
    estimate ``dR`` in ``turns`` (N, 3, 3) (:func:`rotations_into`), and the bounds (12c)
    from the record ``p`` (:data:`~iiwa_coop.control.qp.QP_PARAMS`) (compiled)."""
    arm = np.empty(3)
    for i in range(u.shape[0]):
        for r in range(3):
            acc = 0.0
            for k in range(3):
                acc += turns[i, r, k] * lever[i, k]
            arm[r] = acc
        wx = xihat[i, 3] - k_r * e[i, 3]
        wy = xihat[i, 4] - k_r * e[i, 4]
        wz = xihat[i, 5] - k_r * e[i, 5]
        u[i, 0] = xihat[i, 0] - p.k * e[i, 0] + (wy * arm[2] - wz * arm[1])
        u[i, 1] = xihat[i, 1] - p.k * e[i, 1] + (wz * arm[0] - wx * arm[2])
        u[i, 2] = xihat[i, 2] - p.k * e[i, 2] + (wx * arm[1] - wy * arm[0])
        u[i, 3], u[i, 4], u[i, 5] = wx, wy, wz
    scalar_bounds_into(q, p.angle_min, p.angle_max, p.speed_min, p.speed_max, p.alpha, lo, hi)


class PoseTask:
    """What ``controller.task: pose`` adds to the controller: the lever arms and flange
    rotations measured at t = 0 (:meth:`reset`), the 6-D command ``xi_d = (v_d, w_d)``
    and ``s_d = (d_0, log R_d)`` (:meth:`reference`), and each arm's 6-D estimate of the
    payload's pose (:meth:`displacement`). ``k_r`` is the orientation feedback gain, 1/s."""

    def __init__(self, trajectory: Trajectory, k_r: float) -> None:
        if not (math.isfinite(k_r) and k_r >= 0.0):
            raise ConfigError("controller.k_r", k_r, "a finite number >= 0 (1/s)")
        self.trajectory, self.k_r = trajectory, float(k_r)
        self.lever = np.zeros((0, 3))
        self.ee_pos0 = np.zeros((0, 3))
        self.ee_rot0 = np.zeros((0, 3, 3))
        self._disp = np.zeros((0, POSE_DIM))
        self._first = 0
        self._xi = self._s = np.zeros((0, POSE_DIM))
        self._dt_s = -1.0

    def reset(self, ee_pos: np.ndarray, ee_rot: np.ndarray | None, payload_pos: object) -> None:
        """Measure each arm's grasp at t = 0: its flange pose and lever arm ``o_i = r_i(0) -
        p_0`` from the payload's initial position ``payload_pos`` (3,), m."""
        if ee_rot is None or payload_pos is None:
            raise ConfigError(
                "Sensing", "no ee_rot or payload_pos", "flange rotations and the payload's "
                "initial position (controller.task: pose)",
            )  # fmt: skip
        p_0 = np.asarray(payload_pos, dtype=np.float64)
        self.ee_pos0 = np.array(ee_pos, dtype=np.float64)
        self.ee_rot0 = np.array(ee_rot, dtype=np.float64)
        self.lever = self.ee_pos0 - p_0
        self._disp = np.zeros((len(self.lever), POSE_DIM))
        self._xi = self._s = np.zeros((0, POSE_DIM))

    def displacement(self, ee_pos: np.ndarray, ee_rot: np.ndarray | None) -> np.ndarray:
        """(N, 6) ``s_i = (dp_i, log dR_i)``, each arm's from its own flange (a fresh array)."""
        if ee_rot is None:
            raise ConfigError("Sensing.ee_rot", None, "flange rotations (controller.task: pose)")
        disp = np.empty(self._disp.shape)
        pose_displacement_into(ee_pos, self.ee_pos0, ee_rot, self.ee_rot0, self.lever, disp)
        return disp

    def reference(self, t_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(xi_d, s_d)`` (6,) each at ``t_s``: evaluated :data:`SAMPLE_BLOCK` control
        periods at a time on the grid ``t = step dt_s``, directly off it."""
        step = round(t_s / dt_s)
        if step * dt_s != t_s or step < 0:
            xi, s = self._evaluate(np.array([t_s]))
            return xi[0], s[0]
        k = step - self._first
        if dt_s != self._dt_s or not 0 <= k < len(self._xi):
            self._xi, self._s = self._evaluate(np.arange(step, step + SAMPLE_BLOCK) * dt_s)
            self._first, self._dt_s, k = step, dt_s, 0
        return self._xi[k], self._s[k]

    def block(self, step: int, dt_s: float) -> tuple[int, np.ndarray, np.ndarray]:
        """The sampled block that holds period ``step``, as :meth:`reference` reads it: the
        block's first period, then ``s_d`` and ``xi_d`` (B, 6) of its periods (the order of
        :meth:`~iiwa_coop.trajectory.SampledTrajectory.block`'s ``d_0`` and ``v_d``)."""
        self.reference(step * dt_s, dt_s)
        return self._first, self._s, self._xi

    def _evaluate(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        traj = self.trajectory
        xi = np.concatenate([traj.velocity(t_s), traj.angular_velocity(t_s)], axis=1)
        phi = so3.log(traj.rotation(t_s))
        s = np.concatenate([traj.displacement(t_s), phi], axis=1)
        return np.ascontiguousarray(xi), np.ascontiguousarray(s)
