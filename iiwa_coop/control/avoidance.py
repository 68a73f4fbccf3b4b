"""Collision avoidance in the distributed scheme: velocity-damper rows of each arm's QP (12)
(``controller.avoidance``; docs/avoidance.md).

For each pair of geoms of two arms i and j closer than the influence distance ``d_i``, with
signed distance ``d``, closest points ``p_i`` (on arm i's link) and ``p_j``, and unit normal
``n`` from ``p_i`` towards ``p_j``, the velocity damper of Faverjon and Tournassoud (as in
Kanoun, Lamiraux and Wieber's task-priority work) asks::

    d' = n^T (J_pj x_j - J_pi x_i)  >=  -xi (d - d_s) / (d_i - d_s)

with ``J_p`` the translational Jacobian of the closest point on its link, ``d_s`` the
safety distance and ``xi`` (m/s) the damper's speed. Arm i owns only its own seven columns,
so the pair's bound is split in halves: arm i adds the row ``n^T J_pi x_i <= beta / 2`` and
arm j the row ``-n^T J_pj x_j <= beta / 2`` (``beta`` the right-hand side above). Each half
is what the brief form ``-n_i^T J_p x_i <= xi (d - d_s) / (d_i - d_s) / 2`` reads with
``n_i`` the normal pointing from the neighbour towards arm i; their sum is the damper.

The sensing model is a proximity channel between physically adjacent arms: at the start of
a period each arm measures, for its links within ``d_i`` of a neighbour's, the distance,
the normal and the closest point on its own link (as a proximity skin or a depth camera on
the arm would). Nothing travels over the communication graph, whose messages and faults
are the paper's. The geometry is MuJoCo's own (:class:`iiwa_coop.world.clearance.Clearance`:
``mj_collision`` as the broad phase, ``mj_geomDistance`` for each pair); the point
Jacobians are ``mj_jac`` on the same posed copy of the scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from iiwa_coop.control.qp import Inequalities
from iiwa_coop.errors import ConfigError
from iiwa_coop.world.arm import ARM_DOF
from iiwa_coop.world.clearance import ARM_ARM, Clearance
from iiwa_coop.world.scene import Scene


@dataclass(frozen=True)
class Damper:
    """The velocity damper's parameters: the safety distance ``d_s`` (m), the influence
    distance ``d_i`` (m) within which a pair of geoms adds rows, the damper's speed ``xi``
    (m/s) and the most rows one arm takes per period (its nearest pairs)."""

    safety_m: float = 0.01
    influence_m: float = 0.10
    xi_m_s: float = 1.0
    max_rows: int = 8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.safety_m) and self.safety_m >= 0.0):
            raise ConfigError("controller.avoidance.safety_m", self.safety_m, "a number >= 0 (m)")
        if not (math.isfinite(self.influence_m) and self.influence_m > self.safety_m):
            raise ConfigError(
                "controller.avoidance.influence_m", self.influence_m, "a number > safety_m (m)"
            )
        if not (math.isfinite(self.xi_m_s) and self.xi_m_s > 0.0):
            raise ConfigError("controller.avoidance.xi", self.xi_m_s, "a number > 0 (m/s)")
        if not (isinstance(self.max_rows, int) and self.max_rows >= 1):
            raise ConfigError("controller.avoidance.max_rows", self.max_rows, "an integer >= 1")

    def bound_m_s(self, dist_m: np.ndarray) -> np.ndarray:
        """The pair's damper bound ``xi (d - d_s) / (d_i - d_s)`` (m/s), before the split."""
        return self.xi_m_s * (dist_m - self.safety_m) / (self.influence_m - self.safety_m)


class Avoidance:
    """Each period, every arm's damper rows (:meth:`rows`) from what it senses (module
    docstring). A row's multiplier follows its pair of geoms from period to period while
    the pair stays within the influence distance (:meth:`carry`); ``fresh`` (N, P) marks
    the slots whose pair is new this period.

    After :meth:`rows`: ``min_dist_m`` (N,) the smallest distance each arm senses to a
    neighbour (the influence distance where none is within it)."""

    def __init__(self, scene: Scene, damper: Damper) -> None:
        self.scene, self.damper = scene, damper
        self.clearance = Clearance(scene, horizon_m=damper.influence_m)
        self.qpos = scene.model.key_qpos[0].copy()
        self.qpos_adr = np.asarray(scene.qpos_adr)
        self.dof_adr = np.asarray(scene.dof_adr)
        n, p = scene.n_arms, damper.max_rows
        self.keys = np.full((n, p, 2), -1, dtype=np.int64)
        self.fresh = np.zeros((n, p), dtype=np.bool_)
        self.ineq = Inequalities(np.zeros((n, p, ARM_DOF)), np.zeros((n, p)), np.zeros(n, np.int64))
        self.min_dist_m = np.full(n, damper.influence_m)
        self._moves: list[tuple[int, int, int]] = []  # (arm, old slot, new slot)
        self.joint_ids = np.asarray(scene.joint_ids)
        self.geom_joints = _joints_moving(self.clearance.model)

    def rows(self, q: np.ndarray) -> Inequalities:
        """The damper rows of every arm at joint angles ``q`` (N, 7), rad: the nearest
        ``max_rows`` pairs of each arm, in their slots (``count[i]`` slots in use, the
        slots ``0..count[i]-1``). The returned arrays are reused by the next call."""
        self.qpos[self.qpos_adr] = q
        found = self.clearance.measure(self.qpos)
        near = np.flatnonzero((found.kind == ARM_ARM) & (found.dist_m < self.damper.influence_m))
        # each pair gives a row to each of its two arms: (pair, side)
        pair = np.repeat(near, 2)
        side = np.tile([0, 1], near.size)
        arm = found.arm[pair, side]
        dist = found.dist_m[pair]
        order = np.lexsort((side, pair, dist, arm))  # by arm, then nearest first
        pair, side, arm, dist = pair[order], side[order], arm[order], dist[order]
        n_arms, p = self.keys.shape[:2]
        rank = np.arange(arm.size) - np.searchsorted(arm, arm)  # 0, 1, .. within each arm
        keep = rank < p
        pair, side, arm, dist, slot = pair[keep], side[keep], arm[keep], dist[keep], rank[keep]
        self.min_dist_m[:] = self.damper.influence_m
        np.minimum.at(self.min_dist_m, arm, dist)
        a, b, count = self.ineq.a, self.ineq.b, self.ineq.count
        count[:] = np.bincount(arm, minlength=n_arms)
        sign = np.where(side == 0, 1.0, -1.0)  # the normal points from geom 0 to geom 1
        geom = found.geom[pair, side]
        a[arm, slot] = sign[:, None] * self._normal_jacobians(
            arm, geom, found.point_m[pair, side], found.normal[pair]
        )
        b[arm, slot] = 0.5 * self.damper.bound_m_s(dist)
        self._match(arm, slot, found.geom[pair])
        return self.ineq

    def _normal_jacobians(
        self, arm: np.ndarray, geom: np.ndarray, point: np.ndarray, normal: np.ndarray
    ) -> np.ndarray:
        """(R, 7) ``n^T J_p`` of each row: the point Jacobian of ``point`` (R, 3) on
        ``geom``'s link of ``arm``, column j ``axis_j x (p - anchor_j)`` for the joints that
        move the link (the hinge chain's, as ``mj_jac`` computes it), projected on
        ``normal`` (R, 3)."""
        data = self.clearance.data
        joints = self.joint_ids[arm]
        axis, anchor = data.xaxis[joints], data.xanchor[joints]  # (R, 7, 3)
        moved = np.arange(ARM_DOF) < self.geom_joints[geom][:, None]
        cols = np.cross(axis, point[:, None, :] - anchor)
        return np.einsum("rjc,rc->rj", cols, normal) * moved

    def _match(self, arm: np.ndarray, slot: np.ndarray, keys: np.ndarray) -> None:
        """Record this period's geom pair of each slot, and where each pair sat last
        period (:meth:`carry`): ``fresh`` marks the slots whose pair is new."""
        old = {
            (int(i), int(g1), int(g2)): int(k)
            for i, k in zip(*np.nonzero(self.keys[..., 0] >= 0), strict=True)
            for g1, g2 in [self.keys[i, k]]
        }
        self.keys[:] = -1
        self.keys[arm, slot] = keys
        self.fresh[:] = True
        self._moves = []
        for i, k, (g1, g2) in zip(arm.tolist(), slot.tolist(), keys.tolist(), strict=True):
            src = old.get((i, g1, g2))
            if src is not None:
                self._moves.append((i, src, k))
                self.fresh[i, k] = False

    def carry(self, mu: np.ndarray) -> None:
        """Move the network's multipliers ``mu`` (N, P) to the slots of the last
        :meth:`rows` call: a kept pair's multiplier follows it, a fresh one starts at 0."""
        if mu.shape != self.fresh.shape:
            return
        old = mu.copy()
        mu[:] = 0.0
        for arm, src, dst in self._moves:
            mu[arm, dst] = old[arm, src]


def _joints_moving(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) how many hinge joints move each geom's body: an arm's link k is moved by
    its joints 1..k (0 for the bases and the world)."""
    n_joints = np.zeros(model.nbody, dtype=np.int64)
    for body in range(1, model.nbody):
        hinge = mujoco.mjtJoint.mjJNT_HINGE
        own = sum(model.jnt_type[j] == hinge for j in _body_joints(model, body))
        n_joints[body] = n_joints[model.body_parentid[body]] + own
    return n_joints[model.geom_bodyid]


def _body_joints(model: mujoco.MjModel, body: int) -> range:
    start = model.body_jntadr[body]
    return range(start, start + model.body_jntnum[body]) if start >= 0 else range(0)
