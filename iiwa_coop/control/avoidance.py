"""Collision avoidance in the distributed scheme: velocity-damper rows of each arm's QP (12)
(``controller.avoidance``; docs/avoidance.md).

For each counted pair of geoms closer than the influence distance ``d_i`` (two arms' links,
an arm's link and the payload, an arm's link and a pedestal: the pairs
:class:`~iiwa_coop.world.clearance.Clearance` counts), with signed distance ``d``, closest
points ``p_i`` (on arm i's link) and ``p_o`` (on the other body), and unit normal ``n``
from ``p_i`` towards ``p_o``, the velocity damper of Faverjon and Tournassoud (as in
Kanoun, Lamiraux and Wieber's task-priority work) asks::

    d' = n^T (v_o - J_pi x_i)  >=  -beta,   beta = xi (d - d_s) / (d_i - d_s)

with ``J_p`` the translational Jacobian of the closest point on its link, ``d_s`` the
safety distance and ``xi`` (m/s) the damper's speed. Arm i owns only its own seven columns:

- *two arms*, ``v_o = J_pj x_j``: the pair's bound is split in halves, arm i adds the row
  ``n^T J_pi x_i <= beta / 2`` and arm j the row ``-n^T J_pj x_j <= beta / 2``; their sum
  is the damper.
- *the payload*, which arm i's flange holds: ``v_o`` is the payload point's velocity that
  arm i's own joints give it through the weld, ``J_P x_i`` with ``J_P`` the Jacobian of a
  point ``P`` carried by the flange (all seven joints). A rigid grasp carries the payload
  point itself, ``P = p_o``; a point grasp carries only the grasp point, ``P`` the flange
  site (the payload does not turn with the flange, and the team turns it only as its
  formation turns). One row, the whole bound: ``n^T (J_pi - J_P) x_i <= beta``.
- *a pedestal*, fixed: ``v_o = 0``, the row ``n^T J_pi x_i <= beta``.

The sensing model is a proximity channel between physically adjacent bodies: at the start
of a period each arm measures, for its links within ``d_i`` of another arm, the payload or
a pedestal, the distance, the normal and the closest points (as a proximity skin or a depth
camera on the arm would), from the joint angles of every arm and the payload's pose.
Nothing travels over the communication graph, whose messages and faults are the paper's.
The geometry is MuJoCo's own (:class:`~iiwa_coop.world.clearance.Clearance`:
``mj_collision`` as the broad phase, ``mj_geomDistance`` for each pair); the point
Jacobians are ``mj_jac``'s columns on the same posed copy of the scene. A period's rows are
one compiled call through MuJoCo's C API (:func:`damper_rows_at`), in either run loop,
which leaves out the ``mj_geomDistance`` of a pair that a bound from an earlier state
proves beyond ``d_i`` (:func:`~iiwa_coop.world.clearance.tracked_pairs`): the same rows,
to the bit, as measuring every pair (tests/test_avoidance.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from iiwa_coop.control.qp import Inequalities
from iiwa_coop.errors import ConfigError
from iiwa_coop.jit import borrowing, njit
from iiwa_coop.world.arm import ARM_DOF
from iiwa_coop.world.capi import DataFields, c_api_problem_once, data_fields, function_addresses
from iiwa_coop.world.clearance import (
    ARM_ARM,
    ARM_PAYLOAD,
    Clearance,
    PairTracker,
    tracked_pairs,
)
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


class DamperRows(NamedTuple):
    """What :func:`damper_rows_at` reads and writes, one compiled call a period (the
    reference loop's and the compiled loop's, :mod:`iiwa_coop.run.compiled`): the probe's
    C calls (``mj_kinematics``, ``mj_collision``, ``mj_geomDistance``), its model
    (address), the pairs it tracks (:class:`~iiwa_coop.world.clearance.PairTracker`), its
    data (address) and :class:`~iiwa_coop.world.capi.DataFields`; the scene's
    qpos to pose (``qpos``, then the data's view ``data_qpos``) and where the arms' joints
    and the payload's pose go in it; the counted geoms; the damper; the probe's frames;
    the grasp; and the rows' arrays, :class:`Avoidance`'s own."""

    functions: tuple[int, int, int]
    model: int
    tracker: PairTracker
    data: int
    fields: DataFields
    qpos: np.ndarray
    data_qpos: np.ndarray
    qpos_adr: np.ndarray  # (N, 7)
    payload_adr: int
    geom_arm: np.ndarray
    payload_geom: np.ndarray
    safety_m: float
    influence_m: float
    xi_m_s: float
    speed_min: float
    speed_max: float
    joint_ids: np.ndarray
    geom_joints: np.ndarray
    xaxis: np.ndarray
    xanchor: np.ndarray
    site_xpos: np.ndarray
    flange_site_ids: np.ndarray
    rigid_grasp: bool
    keys: np.ndarray
    source: np.ndarray
    a: np.ndarray
    b: np.ndarray
    n_rows: np.ndarray
    min_dist: np.ndarray


class Avoidance:
    """Each period, every arm's damper rows (:meth:`rows`) from what it senses (module
    docstring). A row's multiplier follows its pair of geoms from period to period while
    the pair stays within the influence distance (:meth:`carry`); ``source`` (N, P) holds
    the slot each row's pair held in the last period (-1 for a new pair).

    After :meth:`rows`: ``min_dist_m`` (N,) the smallest distance each arm senses to
    another body (the influence distance where none is within it).

    ``compiled``: the :class:`DamperRows` of one compiled call a period, through MuJoCo's C
    API (:mod:`iiwa_coop.world.capi`); None where that does not answer, and the rows are
    sensed through the bindings, :meth:`Clearance.measure`, to the same bits."""

    def __init__(
        self, scene: Scene, damper: Damper, speed_limits_rad_s: tuple[float, float]
    ) -> None:
        self.scene, self.damper = scene, damper
        self.speed_limits_rad_s = (float(speed_limits_rad_s[0]), float(speed_limits_rad_s[1]))
        self.clearance = Clearance(scene, horizon_m=damper.influence_m)
        self.qpos = scene.model.key_qpos[0].copy()
        self.qpos_adr = np.asarray(scene.qpos_adr)
        self._arm_qpos = _as_slice(self.qpos_adr.ravel())
        self.dof_adr = np.asarray(scene.dof_adr)
        n, p = scene.n_arms, damper.max_rows
        self.keys = np.full((n, p, 2), -1, dtype=np.int64)
        self.source = np.full((n, p), -1, dtype=np.int64)
        self.ineq = Inequalities(np.zeros((n, p, ARM_DOF)), np.zeros((n, p)), np.zeros(n, np.int64))
        self.min_dist_m = np.full(n, damper.influence_m)
        self.joint_ids = np.asarray(scene.joint_ids)
        self.geom_joints = _joints_moving(self.clearance.model)
        data = self.clearance.data  # its frames, read once: views of the posed copy
        self._frames = (data.xaxis, data.xanchor, data.site_xpos)
        self._grasp = (np.asarray(scene.flange_site_ids), scene.config.grasp == "rigid")
        self.payload_qpos = slice(scene.payload_qpos_adr, scene.payload_qpos_adr + 7)
        self.compiled = self._damper_rows() if c_api_problem_once() is None else None

    def _damper_rows(self) -> DamperRows:
        c, d, ineq = self.clearance, self.damper, self.ineq
        calls = function_addresses()
        functions = (calls["mj_kinematics"], calls["mj_collision"], calls["mj_geomDistance"])
        return DamperRows(
            functions, c.model._address, c.tracker(), c.data._address, data_fields(),
            self.qpos, c.data.qpos, self.qpos_adr, self.scene.payload_qpos_adr, c.geom_arm,
            c._payload_geom, d.safety_m, d.influence_m, d.xi_m_s, *self.speed_limits_rad_s,
            self.joint_ids, self.geom_joints, *self._frames, *self._grasp, self.keys,
            self.source, ineq.a, ineq.b, ineq.count, self.min_dist_m,
        )  # fmt: skip

    def rows(self, q: np.ndarray, payload_pose: np.ndarray) -> Inequalities:
        """The damper rows of every arm at joint angles ``q`` (N, 7), rad, with the payload
        at ``payload_pose`` (7,) (position, m; unit quaternion): the nearest ``max_rows``
        pairs of each arm, nearest first (``count[i]`` slots in use). The returned arrays
        are reused by the next call."""
        if self.compiled is not None:
            damper_rows_at(self.compiled, q, payload_pose)
            return self.ineq
        self.qpos[self._arm_qpos] = q.reshape(-1)
        self.qpos[self.payload_qpos] = payload_pose
        found = self.clearance.measure(self.qpos)
        d, ineq = self.damper, self.ineq
        damper_rows_into(
            found.arm, found.geom, found.kind, found.dist_m, found.point_m, found.normal,
            d.safety_m, d.influence_m, d.xi_m_s, *self.speed_limits_rad_s, self.joint_ids,
            self.geom_joints, *self._frames, *self._grasp, self.keys, self.source, ineq.a,
            ineq.b, ineq.count, self.min_dist_m,
        )  # fmt: skip
        return ineq

    def carry(self, mu: np.ndarray) -> None:
        """Move the network's multipliers ``mu`` (N, P) to the slots of the last
        :meth:`rows` call: a kept pair's multiplier follows it, a fresh one starts at 0."""
        if mu.shape == self.source.shape:
            carry_into(mu, self.source)


@borrowing(cache=True, nogil=True)
def damper_rows_at(rows, q, payload_pose):
    """:meth:`Avoidance.rows` in one compiled call (:class:`DamperRows` ``rows``): the
    scene's qpos at the joints ``q`` (N, 7) and the payload's pose (7,), the pairs that
    sense (:func:`~iiwa_coop.world.clearance.tracked_pairs`), then :func:`damper_rows_into`."""
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            rows.qpos[rows.qpos_adr[i, j]] = q[i, j]
    for r in range(7):
        rows.qpos[rows.payload_adr + r] = payload_pose[r]
    for r in range(rows.qpos.size):  # a loop: a slice copy compiles its shape error's message
        rows.data_qpos[r] = rows.qpos[r]
    geom, arm, kind, dist, point, normal = tracked_pairs(
        rows.functions, rows.model, rows.data, rows.fields, rows.geom_arm, rows.payload_geom,
        rows.influence_m, rows.tracker,
    )  # fmt: skip
    damper_rows_into(
        arm, geom, kind, dist, point, normal, rows.safety_m, rows.influence_m, rows.xi_m_s,
        rows.speed_min, rows.speed_max, rows.joint_ids, rows.geom_joints, rows.xaxis,
        rows.xanchor, rows.site_xpos, rows.flange_site_ids, rows.rigid_grasp, rows.keys,
        rows.source, rows.a, rows.b, rows.n_rows, rows.min_dist,
    )  # fmt: skip


@borrowing(cache=True, nogil=True)
def carry_into(mu, source):
    """``mu[i, s] = mu[i, source[i, s]]`` (the value before the call), 0 where ``source``
    is -1 (compiled)."""
    last = np.empty(mu.shape[1])
    for i in range(mu.shape[0]):
        for slot in range(mu.shape[1]):  # loops, not slice copies: those compile their
            last[slot] = mu[i, slot]  # shape error's message (about 4 s the first time)
        for slot in range(mu.shape[1]):
            mu[i, slot] = last[source[i, slot]] if source[i, slot] >= 0 else 0.0


@njit(cache=True, nogil=True)
def damper_rows_into(
    pair_arm, pair_geom, kind, dist, point, normal, safety_m, influence_m, xi_m_s,
    speed_min, speed_max, joint_ids, geom_joints, xaxis, xanchor, site_xpos,
    flange_site_ids, rigid_grasp, keys, source, a, b, count, min_dist,
):  # fmt: skip
    """Every arm's damper rows (module docstring) from the geom pairs found
    (:class:`~iiwa_coop.world.clearance.Proximity`'s arrays), into ``a`` (N, P, 7),
    ``b`` (N, P), ``count`` (N,): per arm its nearest ``P`` pairs within ``influence_m``,
    nearest first, leaving out a row that no joint speed in ``[speed_min, speed_max]``
    (rad/s) can break (``max_x a x <= b`` over that box, which holds the bounds (12c)):
    such a row never binds, and its multiplier would stay 0. A row is ``sign n^T J_p``
    less, against the payload, ``n^T J_P`` (:func:`_point_jacobian_row`; sign +1 on a
    pair's first geom, -1 on its second), and its bound half the damper's between two
    arms, the whole against the payload or a pedestal. ``keys`` (N, P, 2) the slots' geom
    pairs, last period's in, this period's out; ``source`` (N, P) the slot each row's pair
    held last period, -1 if new; ``min_dist`` (N,) the smallest distance each arm senses
    (``influence_m`` if none). Compiled."""
    p, dof = b.shape[1], a.shape[2]
    n_sides = 0
    for k in range(dist.size):
        if dist[k] < influence_m:
            n_sides += 2 if kind[k] == ARM_ARM else 1
    cand_pair = np.empty(n_sides, dtype=np.int64)
    cand_side = np.empty(n_sides, dtype=np.int64)
    order_key = np.empty(n_sides)
    c = 0
    for k in range(dist.size):
        if dist[k] < influence_m:
            for side in range(2 if kind[k] == ARM_ARM else 1):
                cand_pair[c], cand_side[c] = k, side
                order_key[c] = pair_arm[k, side] * 4.0 * influence_m + (dist[k] + influence_m)
                c += 1
    order = np.argsort(order_key, kind="mergesort")
    old_keys = keys.copy()
    keys[:] = -1
    count[:] = 0
    min_dist[:] = influence_m
    other = np.empty(3)
    for c in order:
        k, side = cand_pair[c], cand_side[c]
        arm = pair_arm[k, side]
        min_dist[arm] = min(min_dist[arm], dist[k])
        slot = count[arm]
        if slot >= p:
            continue
        sign = 1.0 if side == 0 else -1.0
        _point_jacobian_row(
            point[k, side], normal[k], sign, geom_joints[pair_geom[k, side]], joint_ids[arm],
            xaxis, xanchor, a[arm, slot],
        )  # fmt: skip
        if kind[k] == ARM_PAYLOAD:  # the payload point, carried by this arm's flange
            for r in range(3):
                other[r] = point[k, 1, r] if rigid_grasp else site_xpos[flange_site_ids[arm], r]
            _point_jacobian_row(
                other, normal[k], -1.0, dof, joint_ids[arm], xaxis, xanchor, a[arm, slot], True
            )
        share = 0.5 if kind[k] == ARM_ARM else 1.0
        b[arm, slot] = share * xi_m_s * (dist[k] - safety_m) / (influence_m - safety_m)
        reach = 0.0  # the most a x can be over the speed box
        for j in range(dof):
            reach += max(a[arm, slot, j] * speed_max, a[arm, slot, j] * speed_min)
        if reach <= b[arm, slot]:
            continue
        count[arm] += 1
        keys[arm, slot, 0], keys[arm, slot, 1] = pair_geom[k, 0], pair_geom[k, 1]
        source[arm, slot] = -1
        for old in range(p):
            if (
                old_keys[arm, old, 0] == pair_geom[k, 0]
                and old_keys[arm, old, 1] == pair_geom[k, 1]
            ):
                source[arm, slot] = old


@njit(cache=True, nogil=True)
def _point_jacobian_row(
    point, normal, sign, n_moving, arm_joints, xaxis, xanchor, out, add=False
):  # fmt: skip
    """``out = sign n^T J`` (or ``out +=`` with ``add``), ``J`` the translational
    Jacobian over one arm's seven joints of ``point`` carried by a body that its first
    ``n_moving`` joints move: column j ``axis_j x (point - anchor_j)`` for those joints,
    zero for the rest (as ``mj_jac``). Compiled."""
    for j in range(out.size):
        value = 0.0
        if j < n_moving:
            jid = arm_joints[j]
            rx = point[0] - xanchor[jid, 0]
            ry = point[1] - xanchor[jid, 1]
            rz = point[2] - xanchor[jid, 2]
            ax, ay, az = xaxis[jid, 0], xaxis[jid, 1], xaxis[jid, 2]
            value = (
                (ay * rz - az * ry) * normal[0]
                + (az * rx - ax * rz) * normal[1]
                + (ax * ry - ay * rx) * normal[2]
            )
        out[j] = out[j] + sign * value if add else sign * value


def _as_slice(addresses: np.ndarray) -> slice | np.ndarray:
    """``addresses`` as a slice where they run one after another (the scene puts the arms'
    joints in one block), which numpy writes faster than an index array; else as they
    are."""
    start = int(addresses[0])
    if np.array_equal(addresses, np.arange(start, start + addresses.size)):
        return slice(start, start + addresses.size)
    return addresses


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
