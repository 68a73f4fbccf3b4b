"""Reachability of each arm's flange path inside the joint bounds, known before running.

At consensus the formation (9)-(10) asks arm ``i``'s flange to follow
``r_i(t) = r_i(0) + d_0(t)``, ``d_0 = r_d(t) - r_d(0)``. The QP (12) can give the task
velocity ``u_i`` only while that target stays inside the arm's workspace within the joint
bounds ``{FK(q) : lo <= q <= hi}`` (``arms.joint_limits``, the bounds of (12c)); where it leaves
it, no objective and no solver can follow it. This module answers, before a run:

- :func:`check_reach`: per arm, the windows of time in which the target is out of reach of
  every configuration, and the worst miss (the distance from the target to the reachable set),
  by bounded inverse kinematics along the path: each sample warm-started from the previous
  one, and, where that misses, restarted from random configurations;
- along the continuous path from the arm's start: the smallest joint margin, and how close
  the task velocity v_d comes to the edge of what joint speeds within (12c) give (the QP
  turns infeasible there, usually a little before the target leaves the reach);
- :class:`TeamClearance`: along those paths, the whole team posed (every arm on its
  tracked joints, the payload at its desired pose), the pairs of arms, and of an arm and the
  payload or a pedestal, that come within ``physics.safety_distance``, measured by MuJoCo
  (:class:`~iiwa_coop.world.clearance.Clearance`);
- :func:`reachable_start`: a start with the flange on the same grasp point whose own
  continuous joint path stays within reach with the largest such clearance, then, for the
  arms that come within the safety distance of another arm, the payload or a pedestal
  along the path, the candidate that keeps the most distance from the rest of the team
  and the pedestals; an arm that no candidate keeps clear is warned about
  (``arms.initial_joints.reachable: true``).

Time resolution: the miss is 1-Lipschitz in the target, so between two samples at which the
target moves by at most ``SAMPLE_STEP_M`` the miss exceeds the sampled one by at most
``SAMPLE_STEP_M / 2``; any window that misses by more than ``MISS_TOL_M + SAMPLE_STEP_M / 2``
is found, and window edges are known to half a sample. Samples this close also keep the
warm-started solve on the branch the controller follows: a Gauss-Newton step from the previous
sample is the minimum-norm joint step, which is what the QP's objective picks. With
``controller.redundancy: centring`` the joints also make that objective's self-motion between
two samples (:func:`track_path`), the branch the centring QP takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import mujoco
import numpy as np

from iiwa_coop.config import Scenario, initial_joints_rad, worst_direction_speed_m_s
from iiwa_coop.config.checks import REACH_SAMPLE_STEP_M, reach_samples
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.errors import ConfigError
from iiwa_coop.jit import njit
from iiwa_coop.trajectory import max_speed_m_s
from iiwa_coop.world.arm import (
    ARM_DOF,
    HARDWARE_JOINT_LIMITS_RAD,
    dh_chain,
    flange_jacobians,
    flange_poses,
)
from iiwa_coop.world.clearance import ARM_REACH_M, CLEARANCE_HORIZON_M, Clearance
from iiwa_coop.world.scene import WELDED_LINKS, Scene, SceneConfig, build_scene

SAMPLE_STEP_M = REACH_SAMPLE_STEP_M  # the target moves at most this far between two samples
MISS_TOL_M = 1e-5  # a sample is out of reach where the best configuration misses by more
RESTARTS = 24  # random configurations tried per arm at each sample the warm start misses
START_CANDIDATES = 24  # random configurations on the grasp point tried by reachable_start
REDRAWS = 20  # fresh draws of an arm's initial joints when no start on its grasp point serves
MARGINAL_CLEARANCE = 0.05  # below this fraction of the peak path speed a start is marginal
START_CLEARANCE_SPACING_S = 0.05  # the start search measures the team's clearance this often
SWEEP_CHUNK = 16  # samples per chunk of the start search's sweep of one arm's candidates
KEPT_SPEED_SHARE = 0.5  # the team step keeps at least this share of an arm's speed clearance
START_ROUNDS = 3  # rounds of the start search's coordinate descent on the team's clearance
_MAX_ITER = 60
_CONVERGED_M = 1e-12

# arm.py's DH chain, compiled: one chain serves the numpy checks and the IK
# (pos, rot, jac, frames as :func:`iiwa_coop.world.arm.dh_chain` fills them).
_dh_chain = njit(cache=True)(dh_chain)


def flange_kinematics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange position (B, 3) and translational Jacobian (B, 3, 7) of a lone iiwa at joints
    q (B, 7), in its base frame (m, m/rad), by the compiled kernel the IK runs on."""
    q = np.ascontiguousarray(q, dtype=float)
    pos, jac = np.empty((len(q), 3)), np.empty((len(q), 3, ARM_DOF))
    frames, rot = np.empty((ARM_DOF, 2, 3)), np.empty((3, 3))
    for b in range(len(q)):
        _dh_chain(q[b], pos[b], rot, jac[b], frames)
    return pos, jac


@njit(cache=True)
def _damped_step(jac, err, held, mu, step):
    """step = Jf^T (Jf Jf^T + mu I)^-1 e, Jf = jac without the held columns (Cholesky 3x3)."""
    a = np.zeros((3, 3))
    for i in range(3):
        for j in range(i + 1):
            acc = 0.0
            for k in range(ARM_DOF):
                if not held[k]:
                    acc += jac[i, k] * jac[j, k]
            a[i, j] = acc
        a[i, i] += mu
    l00 = np.sqrt(a[0, 0])
    l10, l20 = a[1, 0] / l00, a[2, 0] / l00
    l11 = np.sqrt(a[1, 1] - l10 * l10)
    l21 = (a[2, 1] - l20 * l10) / l11
    l22 = np.sqrt(a[2, 2] - l20 * l20 - l21 * l21)
    y0 = err[0] / l00
    y1 = (err[1] - l10 * y0) / l11
    y2 = (err[2] - l20 * y0 - l21 * y1) / l22
    w2 = y2 / l22
    w1 = (y1 - l21 * w2) / l11
    w0 = (y0 - l10 * w1 - l20 * w2) / l00
    for k in range(ARM_DOF):
        step[k] = 0.0 if held[k] else jac[0, k] * w0 + jac[1, k] * w1 + jac[2, k] * w2


@njit(cache=True)
def _ik_row(q, target, lo, hi, max_iter):
    """Bounded IK of one arm in place (see :func:`solve_bounded_ik`); returns the miss."""
    frames, rot = np.empty((ARM_DOF, 2, 3)), np.empty((3, 3))
    pos, jac, err = np.empty(3), np.empty((3, ARM_DOF)), np.empty(3)
    pos_new, jac_new, err_new = np.empty(3), np.empty((3, ARM_DOF)), np.empty(3)
    q_new, step = np.empty(ARM_DOF), np.empty(ARM_DOF)
    held = np.zeros(ARM_DOF, dtype=np.bool_)
    for k in range(ARM_DOF):
        q[k] = min(max(q[k], lo[k]), hi[k])
    _dh_chain(q, pos, rot, jac, frames)
    for i in range(3):  # loops, not slice copies: those compile their shape error's message
        err[i] = target[i] - pos[i]
    miss = np.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
    mu = 1e-6
    for _ in range(max_iter):
        if miss <= _CONVERGED_M:
            break
        for k in range(ARM_DOF):
            grad = jac[0, k] * err[0] + jac[1, k] * err[1] + jac[2, k] * err[2]
            # held on its bound where the descent direction points out
            held[k] = (q[k] <= lo[k] + 1e-12 and grad < 0) or (q[k] >= hi[k] - 1e-12 and grad > 0)
        _damped_step(jac, err, held, mu, step)
        for k in range(ARM_DOF):
            q_new[k] = min(max(q[k] + step[k], lo[k]), hi[k])
        _dh_chain(q_new, pos_new, rot, jac_new, frames)
        for i in range(3):
            err_new[i] = target[i] - pos_new[i]
        miss_new = np.sqrt(err_new[0] ** 2 + err_new[1] ** 2 + err_new[2] ** 2)
        if miss_new < miss:
            gain = miss - miss_new
            for k in range(ARM_DOF):
                q[k] = q_new[k]
            jac, jac_new, err, err_new, miss = jac_new, jac, err_new, err, miss_new
            mu = max(mu / 4.0, 1e-12)
            if gain < 1e-10:
                break
        else:
            mu *= 8.0
            if mu > 1e2:
                break
    return miss


@njit(cache=True)
def _ik_batch(q, target, lo, hi, max_iter, miss):
    for b in range(q.shape[0]):
        miss[b] = _ik_row(q[b], target[b], lo, hi, max_iter)


@njit(cache=True)
def _centring_drift(q, lo, hi, gain, dt_s):
    """In place, the self-motion of the centring objective over dt_s:
    q -= dt_s (I - J^+ J) c, c = gain (q - q_mid) / (range / 2)^2, clipped into the box: the
    null-space part of the controller's command x = J^+ u - (I - J^+ J) c
    (``controller.redundancy: centring``)."""
    frames, rot = np.empty((ARM_DOF, 2, 3)), np.empty((3, 3))
    pos, jac, jc = np.empty(3), np.empty((3, ARM_DOF)), np.zeros(3)
    c, step = np.empty(ARM_DOF), np.empty(ARM_DOF)
    _dh_chain(q, pos, rot, jac, frames)
    for k in range(ARM_DOF):
        half = 0.5 * (hi[k] - lo[k])
        c[k] = gain * (q[k] - 0.5 * (hi[k] + lo[k])) / (half * half)
        for i in range(3):
            jc[i] += jac[i, k] * c[k]
    _damped_step(jac, jc, np.zeros(ARM_DOF, dtype=np.bool_), 1e-12, step)  # J^+ J c
    for k in range(ARM_DOF):
        q[k] = min(max(q[k] - dt_s * (c[k] - step[k]), lo[k]), hi[k])


@njit(cache=True)
def _track_batch(q, targets, lo, hi, give_up_m, centring_gain, dt_s, path, miss):
    for b in range(q.shape[0]):
        for k in range(targets.shape[1]):
            if k > 0 and centring_gain > 0.0:
                _centring_drift(q[b], lo, hi, centring_gain, dt_s)
            miss[b, k] = _ik_row(q[b], targets[b, k], lo, hi, _MAX_ITER)
            gave_up = miss[b, k] > give_up_m
            for r in range(k, targets.shape[1] if gave_up else k + 1):  # held from k on
                for j in range(ARM_DOF):
                    path[b, r, j] = q[b, j]
            if gave_up:
                break


def solve_bounded_ik(
    q: np.ndarray, target: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int = _MAX_ITER
) -> tuple[np.ndarray, np.ndarray]:
    """``min |FK(q) - target|`` subject to lo <= q <= hi, for a batch (B, 7) of starts.

    Projected Levenberg-Marquardt: joints on a bound whose descent direction points out are
    held; the damped minimum-norm step ``J^T (J J^T + mu I)^-1 e`` of the others is clipped
    into the box and kept where it lowers the miss (mu shrinks), else retried (mu grows).
    Returns the joints and the miss (B,) in metres: a local minimum, the global one when it
    is 0 up to round-off.
    """
    q = np.array(q, dtype=float)
    miss = np.empty(len(q))
    target = np.ascontiguousarray(target, dtype=float)
    _ik_batch(q, target, np.asarray(lo, float), np.asarray(hi, float), max_iter, miss)
    return q, miss


def track_path(
    q_start: np.ndarray,
    targets: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    give_up_m: float = np.inf,
    centring: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Follow targets (B, T, 3) from q_start (B, 7), each sample warm-started from the last:
    the joint path (B, T, 7) and the miss (B, T) along one continuous branch. A row that
    misses by more than ``give_up_m`` is no longer followed (its later misses are inf).
    ``centring``: (gain rad^2/s, sample step s); with a gain, the joints between two samples
    also make the self-motion of the controller's centring objective (its null-space part),
    so that the branch followed is the one ``controller.redundancy: centring`` takes."""
    q = np.array(q_start, dtype=float)
    targets = np.ascontiguousarray(targets, dtype=float)
    path = np.empty((*targets.shape[:2], ARM_DOF))
    miss = np.full(targets.shape[:2], np.inf)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    gain, dt_s = float(centring[0]), float(centring[1])
    _track_batch(q, targets, lo, hi, give_up_m, gain, dt_s, path, miss)
    return path, miss


def controller_centring(s: Scenario, times_s: np.ndarray) -> tuple[float, float]:
    """:func:`track_path`'s ``centring`` for the scenario's controller and samples."""
    c = s.controller
    gain = c.centring_gain if c.redundancy == "centring" else 0.0
    return gain, float(times_s[1] - times_s[0]) if len(times_s) > 1 else 0.0


@dataclass(frozen=True)
class ArmReach:
    """One arm's answer. ``windows_s``: the [start, end] times (s) in which no configuration
    inside the bounds reaches the target (by more than MISS_TOL_M); ``worst_miss_m``: the
    largest distance from the target to the reachable set. Along the continuous path from
    the arm's start: ``margin_rad``, the smallest distance of any joint to its bound (None
    where that path loses the target); ``speed_clearance_m_s``, the least distance of v_d
    inside the task velocities that joint speeds within (12c) give (< 0: outside);
    ``velocity_from_s``, the first time at which v_d is outside (the QP (12) turns
    infeasible there, before the target leaves the reach)."""

    arm: int  # 1-based
    windows_s: tuple[tuple[float, float], ...]
    worst_miss_m: float
    margin_rad: float | None
    speed_clearance_m_s: float
    velocity_from_s: float | None

    def line(self) -> str:
        if self.windows_s:
            spans = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in self.windows_s)
            where = (
                f"target out of reach {spans}, missing by up to {1e3 * self.worst_miss_m:.1f} mm"
            )
        else:
            where = "reachable over the whole path"
        if self.velocity_from_s is not None:
            start = f"(12) infeasible from {self.velocity_from_s:.2f} s"
        else:
            margin = "" if self.margin_rad is None else f"joint margin {self.margin_rad:.3f} rad, "
            start = f"{margin}speed clearance {1e3 * self.speed_clearance_m_s:.1f} mm/s"
        return f"arm {self.arm}: {where}; on its start's path: {start}"


@dataclass(frozen=True)
class ReachReport:
    times_s: np.ndarray  # (T,)
    miss_m: np.ndarray  # (N, T) distance from each arm's target to its reachable set
    start_miss_m: np.ndarray  # (N, T) miss along the continuous path from each arm's start
    arms: tuple[ArmReach, ...]
    peak_speed_m_s: float  # max |v_d|
    start_warnings: tuple[str, ...] = ()  # of reachable_start, with initial_joints.reachable
    encounters: tuple[Encounter, ...] = ()  # pairs within safety_m along the start's paths
    safety_m: float = 0.0  # physics.safety_distance
    clearance_predicted: bool = True  # False under controller.task: pose
    avoidance: bool = False  # controller.avoidance is on: the paths are the scheme's without it

    def clearance_lines(self) -> list[str]:
        """validate's clearance report: one line per pair within the safety distance."""
        if not self.clearance_predicted:
            return [
                "clearance: not predicted under controller.task: pose (the check tracks the "
                "position task's joint paths, which the pose task's orientation feedback leaves)"
            ]
        if not self.encounters:
            return [
                "clearance: no two arms, nor an arm and the payload or a pedestal, come "
                f"within {1e3 * self.safety_m:g} mm along the path ({len(self.times_s)} samples)"
            ]
        return [self._encounter_line(e) for e in self.encounters]

    def _encounter_line(self, e: Encounter) -> str:
        """One pair's clearance line; with ``controller.avoidance`` said to be on paths that
        the damper rows are there to bend."""
        line = f"clearance: {e.line(self.safety_m)}"
        if self.avoidance:
            line += ", on the paths without avoidance (controller.avoidance is on)"
        return line

    @property
    def unreachable(self) -> tuple[ArmReach, ...]:
        """Arms whose target leaves the reach of every configuration (issue 13's check)."""
        return tuple(a for a in self.arms if a.windows_s)

    @property
    def failing(self) -> tuple[ArmReach, ...]:
        """Arms whose QP (12) the check finds infeasible: out of reach, or v_d outside what
        the bounds (12c) give along the start's path."""
        return tuple(a for a in self.arms if a.windows_s or a.velocity_from_s is not None)

    @property
    def marginal(self) -> tuple[ArmReach, ...]:
        """Arms not failing whose start's path keeps less than MARGINAL_CLEARANCE of the
        path's peak speed between v_d and the edge of what the bounds (12c) give."""
        edge = MARGINAL_CLEARANCE * self.peak_speed_m_s
        return tuple(a for a in self.arms if a not in self.failing and a.speed_clearance_m_s < edge)

    def warnings(self) -> list[str]:
        """Load-time warnings of ``run``: failing arms, then marginal ones."""
        lines = list(self.start_warnings) + [f"reachability: {a.line()}" for a in self.failing]
        lines += [self._encounter_line(e) for e in self.encounters]
        return lines + [
            f"reachability: arm {a.arm}: its start's path passes "
            f"{1e3 * a.speed_clearance_m_s:.1f} mm/s from the edge of the joint-speed bounds "
            f"(12c) (< {100 * MARGINAL_CLEARANCE:g} % of the path's peak "
            f"{1e3 * self.peak_speed_m_s:.1f} mm/s): the QP (12) may turn infeasible"
            for a in self.marginal
        ]

    def error(self) -> ConfigError:
        """The ``--strict`` error: one line naming the first failing arm."""
        first, more = self.failing[0], len(self.failing) - 1
        if first.windows_s:
            spans = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in first.windows_s)
            what = f"arm {first.arm} out of reach {spans}, by {1e3 * first.worst_miss_m:.1f} mm"
        else:
            what = f"arm {first.arm}: (12) infeasible from {first.velocity_from_s:.2f} s"
        return ConfigError(
            "arms.initial_joints",
            what + (f" (and {more} more arms)" if more else ""),
            "a flange path inside arms.joint_limits (see iiwa-coop validate)",
        )


def peak_speed_m_s(s: Scenario) -> float:
    return max_speed_m_s(s.trajectory.build(), s.duration)


def sample_times_s(s: Scenario) -> np.ndarray:
    """Sample times over [0, duration]: the target moves at most SAMPLE_STEP_M between two
    (:func:`~iiwa_coop.config.checks.reach_samples`, which the cost check counts)."""
    return np.linspace(0.0, s.duration, int(reach_samples(s)))


def joint_box(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The bounds (7,) of (12c): arms.joint_limits inside the arm model's own joint ranges."""
    lo, hi = s.arms.joint_limits
    return np.maximum(lo, -HARDWARE_JOINT_LIMITS_RAD), np.minimum(hi, HARDWARE_JOINT_LIMITS_RAD)


def flange_targets(s: Scenario, q0: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """(N, T, 3) targets r_i(0) + d_0(t) in each arm's base frame, for the scene built from
    the start q0 (N, 7): p_i(q0) + R_i^T d_0(t), R_i the base's orientation in the world."""
    d0 = s.trajectory.build().displacement(times_s)  # (T, 3)
    p0, _ = flange_poses(q0)
    return p0[:, None, :] + np.einsum("nji,tj->nti", base_rotations(s, q0), d0)


_BASES: dict[str, np.ndarray] = {}


def base_rotations(s: Scenario, q0: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world orientation of each arm's base in the scene built from the start q0:
    the scene yaws each base so that its flange reaches towards the ring's centre (or a box's
    rim), which depends on the arm count, the flange positions, the seed, the placement
    jitter and the payload's shape."""
    key = s.model_dump_json(include={"seed", "arms", "payload"}) + repr(q0.tolist())
    if key not in _BASES:
        placement = SceneConfig(
            arm_count=s.arms.count,
            initial_joints_rad=q0,
            seed=s.seed,
            placement_jitter_m=s.arms.placement_jitter,
            payload_shape=s.payload.shape,
            payload_size_m=s.payload.size_m(),
        )
        scene = build_scene(placement)
        data = scene.make_data()
        base_ids = [scene.model.body(f"arm{i + 1}/link0").id for i in range(s.arms.count)]
        _BASES[key] = data.xmat[base_ids].reshape(-1, 3, 3).copy()
    return _BASES[key]


def team_scene(s: Scenario, q0: np.ndarray) -> Scene:
    """The scene a run of ``s`` builds from the start q0 (N, 7): its placement, payload and
    grasp sites (the contacts are the clearance probe's own)."""
    return build_scene(
        SceneConfig(
            arm_count=s.arms.count,
            initial_joints_rad=q0,
            grasp=s.payload.grasp,
            seed=s.seed,
            placement_jitter_m=s.arms.placement_jitter,
            ring_radius_m=s.arms.ring_radius,
            payload_shape=s.payload.shape,
            payload_size_m=s.payload.size_m(),
        )
    )


@dataclass(frozen=True)
class Encounter:
    """A pair that comes within the safety distance along the tracked paths: ``arm`` its
    arm (1-based), ``other`` what the arm comes close to (``arm 4``, ``the payload``,
    ``pedestal 5``), ``links`` the bodies of its closest geoms then (a pedestal's own
    name), ``dist_m`` its least signed distance (< 0: interpenetrating), ``at_s`` when,
    and ``from_s`` the first sample within the safety distance."""

    arm: int
    other: str
    links: tuple[str, str]
    dist_m: float
    at_s: float
    from_s: float

    def line(self, safety_m: float) -> str:
        return (
            f"arm {self.arm} and {self.other} come within {1e3 * safety_m:g} mm from "
            f"{self.from_s:.2f} s, closest {1e3 * self.dist_m:.1f} mm at {self.at_s:.2f} s "
            f"({self.links[0]}, {self.links[1]})"
        )


class Sweep(NamedTuple):
    """:meth:`TeamClearance.sweep`'s distances at T' sample times: of each recorded pair
    of arms (T', P), of each arm to the payload (T', N) and to the nearest pedestal
    (T', N), and the geoms of each closest pair (the arm's first), (T', P, 2) and
    (T', N, 2)."""

    arm_arm_m: np.ndarray
    arm_payload_m: np.ndarray
    arm_pedestal_m: np.ndarray
    arm_arm_geoms: np.ndarray
    arm_payload_geoms: np.ndarray
    arm_pedestal_geoms: np.ndarray


class TeamClearance:
    """The clearance of the whole team along tracked joint paths, by
    :class:`~iiwa_coop.world.clearance.Clearance` (MuJoCo's ``mj_geomDistance``): at each
    sample time every arm on its joints, the payload at its desired pose
    (``p(0) + d_0(t)``, ``R_d(t)``), i.e. the team at consensus on the path, and the
    pedestals where they stand."""

    def __init__(self, s: Scenario, q0: np.ndarray, times_s: np.ndarray) -> None:
        self.safety_m = float(s.physics.safety_distance)
        self.times_s = np.asarray(times_s, float)
        self.probe = Clearance(team_scene(s, q0), max(CLEARANCE_HORIZON_M, 2 * self.safety_m))
        trajectory = s.trajectory.build()
        qpos = np.tile(self.probe.model.key_qpos[0], (len(self.times_s), 1))
        qpos[:, :3] += trajectory.displacement(self.times_s)
        for row, rot in zip(qpos, trajectory.rotation(self.times_s), strict=True):
            mujoco.mju_mat2Quat(row[3:7], rot.ravel())
        self._qpos = qpos

    def sweep(self, path: np.ndarray, samples: slice | np.ndarray = slice(None)) -> Sweep:
        """The probe's distances (:class:`Sweep`) along joint paths (N, T, 7), at the
        sample times ``samples``."""
        probe, qpos, path = self.probe, self._qpos[samples].copy(), path[:, samples]
        qpos[:, 7:] = np.transpose(path, (1, 0, 2)).reshape(len(qpos), -1)
        n_t, n_p, n_arms = len(qpos), len(probe.arm_pairs), path.shape[0]
        out = Sweep(
            np.empty((n_t, n_p)), np.empty((n_t, n_arms)), np.empty((n_t, n_arms)),
            np.empty((n_t, n_p, 2), int), np.empty((n_t, n_arms, 2), int),
            np.empty((n_t, n_arms, 2), int),
        )  # fmt: skip
        for k in range(n_t):
            probe.measure(qpos[k])
            for name, values in zip(Sweep._fields, out, strict=True):
                values[k] = getattr(probe, name)  # Clearance's minima of the same names
        return out

    def per_arm_m(self, path: np.ndarray, samples: slice | np.ndarray = slice(None)) -> np.ndarray:
        """(N,) each arm's least distance to any other arm, the payload or a pedestal along
        joint paths (N, T, 7), at the sample times ``samples``."""
        swept = self.sweep(path, samples)
        least = np.minimum(swept.arm_payload_m, swept.arm_pedestal_m).min(axis=0)
        pairs, pair_least = self.probe.arm_pairs, swept.arm_arm_m.min(axis=0)
        np.minimum.at(least, pairs[:, 0], pair_least)
        np.minimum.at(least, pairs[:, 1], pair_least)
        return least

    def arm_distances_m(
        self,
        arm: int,
        paths: np.ndarray,
        rest: np.ndarray,
        samples: np.ndarray,
        floor_m: float = -np.inf,
        enough_m: float = np.inf,
    ) -> np.ndarray:
        """(C, S, 3) the least distance of arm ``arm`` (0-based), on each of the joint paths
        (C, T, 7), to the other arms, on ``rest`` (N, T, 7), to the payload and to the
        pedestals, at the sample indices ``samples`` (S,), swept in that order, SWEEP_CHUNK
        at a time.

        A max-min search on :func:`_team_score` (each least distance counted up to
        ``enough_m``): a path's sweep stops after the chunk in which its score so far reads
        the floor or less (its later samples read the horizon), the floor being ``floor_m``
        raised to the score of each path swept to the end. The rest of the team is posed
        once per sample; each path poses only this arm (``mj_kinematics``), MuJoCo's
        bounding spheres (``geom_rbound``) keep the geom pairs that may lie within the
        horizon, and ``mj_geomDistance`` measures them, as
        :class:`~iiwa_coop.world.clearance.Clearance` does."""
        model, horizon = self.probe.model, self.probe.horizon_m
        data = mujoco.MjData(model)
        mine, other, counted, kind = self._arm_geoms(arm)
        qpos = self._qpos[samples].copy()
        qpos[:, 7:] = np.transpose(rest[:, samples], (1, 0, 2)).reshape(len(qpos), -1)
        rest_pos, rest_mat = _geom_poses(model, data, qpos, other)
        base = data.xpos[model.body(f"arm{arm + 1}/link0").id]
        apart = np.linalg.norm(rest_pos - base, axis=-1) - model.geom_rbound[other]
        keep = (apart < ARM_REACH_M + horizon).any(axis=0)  # within this arm's reach
        other, counted, kind = other[keep], counted[:, keep], kind[keep]
        rest_pos, rest_mat = rest_pos[:, keep], rest_mat[:, keep]
        cols = slice(7 + ARM_DOF * arm, 7 + ARM_DOF * (arm + 1))
        reach_m = model.geom_rbound[mine][:, None] + model.geom_rbound[other][None] + horizon
        reach_m[~counted] = 0.0
        reach_sq = np.where(counted, reach_m, 0.0) ** 2
        rest_sq = np.einsum("sgi,sgi->sg", rest_pos, rest_pos)
        out = np.full((len(paths), len(samples), 3), horizon)
        for c, path in enumerate(paths[:, samples]):
            for start in range(0, len(samples), SWEEP_CHUNK):
                chunk = slice(start, start + SWEEP_CHUNK)
                rows = qpos[chunk].copy()
                rows[:, cols] = path[chunk]
                pos, mat = _geom_poses(model, data, rows, mine)
                gap_sq = np.einsum("sgi,shi->sgh", pos, -2.0 * rest_pos[chunk])
                gap_sq += np.einsum("sgi,sgi->sg", pos, pos)[:, :, None] + rest_sq[chunk][:, None]
                near = gap_sq < reach_sq
                for k in np.flatnonzero(near.any(axis=(1, 2))).tolist():
                    data.geom_xpos[mine], data.geom_xmat[mine] = pos[k], mat[k]
                    data.geom_xpos[other] = rest_pos[start + k]
                    data.geom_xmat[other] = rest_mat[start + k]
                    for g, h in zip(*np.nonzero(near[k]), strict=True):
                        d = mujoco.mj_geomDistance(model, data, mine[g], other[h], horizon, None)
                        out[c, start + k, kind[h]] = min(out[c, start + k, kind[h]], d)
                if _team_score(out[c], enough_m, samples) <= floor_m:
                    break
            else:
                floor_m = max(floor_m, _team_score(out[c], enough_m, samples))
        return out

    def _arm_geoms(self, arm: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The probe's collision geoms of arm ``arm``; those of the other arms, the payload
        and the pedestals (the probe's other solid geoms, as Clearance tells them apart);
        which of their pairs count: not the payload with the welded links, nor two geoms
        fixed to one body (the arm's base, welded to the world, and a pedestal: MuJoCo never
        collides them); and each other geom's column of :meth:`arm_distances_m` (0: an
        arm's, 1: the payload's, 2: a pedestal's)."""
        probe, model = self.probe, self.probe.model
        solid = model.geom_contype > 0
        mine = np.flatnonzero(solid & (probe.geom_arm == arm))
        other = np.flatnonzero(solid & (probe.geom_arm != arm))
        welded = [model.body(f"arm{arm + 1}/{link}").id for link in WELDED_LINKS]
        grasp = np.isin(model.geom_bodyid[mine], welded)
        weld = model.body_weldid[model.geom_bodyid]
        counted = ~(grasp[:, None] & probe._payload_geom[other][None])
        counted &= weld[mine][:, None] != weld[other][None]
        kind = np.where(probe.geom_arm[other] >= 0, 0, np.where(probe._payload_geom[other], 1, 2))
        return mine, other, counted, kind

    def encounters(self, path: np.ndarray) -> tuple[Encounter, ...]:
        """The pairs of arms, and of an arm and the payload or a pedestal, that come within
        the safety distance along joint paths (N, T, 7), closest first (of the pedestals,
        the one closest then)."""
        swept = self.sweep(path)
        dist = np.concatenate([swept.arm_arm_m, swept.arm_payload_m, swept.arm_pedestal_m], 1)
        geoms = np.concatenate(
            [swept.arm_arm_geoms, swept.arm_payload_geoms, swept.arm_pedestal_geoms], 1
        )
        found = []
        for p in np.flatnonzero(dist.min(axis=0) < self.safety_m):
            k = int(np.argmin(dist[:, p]))
            g1, g2 = geoms[k, p]
            found.append(
                Encounter(
                    arm=int(self.probe.geom_arm[g1]) + 1,
                    other=self._owner(g2),
                    links=(self.probe.link_name(g1), self.probe.link_name(g2)),
                    dist_m=float(dist[k, p]),
                    at_s=float(self.times_s[k]),
                    from_s=float(self.times_s[np.argmax(dist[:, p] < self.safety_m)]),
                )
            )
        return tuple(sorted(found, key=lambda e: e.dist_m))

    def _owner(self, geom: int) -> str:
        """What a probe geom belongs to, as an encounter names it: ``arm 4``, ``the
        payload`` or ``pedestal 5`` (the geom ``pedestal5``)."""
        arm = int(self.probe.geom_arm[geom])
        if arm >= 0:
            return f"arm {arm + 1}"
        if self.probe._payload_geom[geom]:
            return "the payload"
        return self.probe.model.geom(geom).name.replace("pedestal", "pedestal ")


def _team_score(distances_m: np.ndarray, enough_m: float, samples: np.ndarray) -> float:
    """The start search's score of one arm's path from its distances (S, 3) to the other
    arms, to the payload and to the pedestals at the sample indices ``samples`` (S,): the
    least of each along the path, and again at the start (sample 0, if among them), each
    counted up to ``enough_m``, summed. Each distance can raise it, so an arm that no
    candidate keeps clear of the payload along the path still takes the candidate that
    parts it from the other arms and the pedestals, and one that starts clear of it: a run
    can part bodies that come close (``controller.avoidance``), not bodies that start
    inside each other."""
    score = np.minimum(distances_m.min(axis=0), enough_m).sum()
    at_start = distances_m[samples == 0]
    if len(at_start):
        score += np.minimum(at_start[0], enough_m).sum()
    return float(score)


def _geom_poses(
    model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, geoms: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The world positions (S, G, 3) and orientations (S, G, 9) of ``geoms`` at each row
    of ``qpos`` (S, nq), by ``mj_kinematics``."""
    pos, mat = np.empty((len(qpos), len(geoms), 3)), np.empty((len(qpos), len(geoms), 9))
    for k, row in enumerate(qpos):
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        pos[k], mat[k] = data.geom_xpos[geoms], data.geom_xmat[geoms]
    return pos, mat


def clear_caches() -> None:
    """Forget the cached base orientations and reachable starts."""
    _BASES.clear()
    _STARTS.clear()


def start_joints_rad(s: Scenario) -> np.ndarray:
    """The (N, 7) joints a run starts from: the scenario's initial joints or, with
    ``arms.initial_joints.reachable``, :func:`reachable_start` on their grasp points."""
    q0 = initial_joints_rad(s)
    return reachable_start(s, q0).joints_rad if s.arms.initial_joints.reachable else q0


def check_reach(s: Scenario, q0: np.ndarray | None = None) -> ReachReport:
    """Per arm, where its flange target leaves the reachable set within the joint bounds.

    Two passes over the samples of :func:`sample_times_s`: the continuous path from the
    arm's start q0 (default: the scenario's initial joints), then, at every sample where that
    path misses, RESTARTS random configurations plus the best of the previous sample; the
    miss is the least of all. Random draws come from the scenario seed (repeatable). At
    every one of those samples the whole team is posed on its start's paths
    (:class:`TeamClearance`): the pairs that come within ``physics.safety_distance``;
    not under ``controller.task: pose``, whose joints leave those position-task paths.
    """
    q0 = start_joints_rad(s) if q0 is None else np.asarray(q0, float)
    times = sample_times_s(s)
    targets = flange_targets(s, q0, times)
    lo, hi = joint_box(s)
    path, start_miss = track_path(q0, targets, lo, hi, centring=controller_centring(s, times))
    miss = _restarted_miss(targets, path, start_miss, lo, hi, np.random.default_rng(s.seed))
    margin = np.minimum(path - lo, hi - path).min(axis=(1, 2))
    shortfall = velocity_shortfall_m_s(s, path, _task_velocities(s, q0, times))
    answers = tuple(
        ArmReach(
            arm=i + 1,
            windows_s=_windows(times, miss[i] > MISS_TOL_M),
            worst_miss_m=float(miss[i].max()),
            margin_rad=float(margin[i]) if start_miss[i].max() <= MISS_TOL_M else None,
            speed_clearance_m_s=-float(shortfall[i].max()),
            velocity_from_s=_first_time(times, shortfall[i] > 0),
        )
        for i in range(len(q0))
    )
    start_warnings = (
        reachable_start(s, initial_joints_rad(s)).warnings
        if s.arms.initial_joints.reachable
        else ()
    )
    predicted = s.controller.task == "position"
    encounters = TeamClearance(s, q0, times).encounters(path) if predicted else ()
    return ReachReport(
        times, miss, start_miss, answers, peak_speed_m_s(s), start_warnings, encounters,
        s.physics.safety_distance, predicted, s.controller.avoidance is not None,
    )  # fmt: skip


def _restarted_miss(
    targets: np.ndarray,
    path: np.ndarray,
    start_miss: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """(N, T) least miss: the start's path, or, where that misses, RESTARTS random joints, the
    start's joints there and the best of the previous such sample, each solved to the end."""
    miss = start_miss.copy()
    warm = path[:, 0].copy()
    for k in np.flatnonzero((start_miss > MISS_TOL_M).any(axis=0)):
        arms = np.flatnonzero(start_miss[:, k] > MISS_TOL_M)
        seeds = rng.uniform(lo, hi, size=(arms.size, RESTARTS + 2, ARM_DOF))
        seeds[:, 0], seeds[:, 1] = warm[arms], path[arms, k]
        goal = np.repeat(targets[arms, k], RESTARTS + 2, axis=0)
        q, found = solve_bounded_ik(seeds.reshape(-1, ARM_DOF), goal, lo, hi)
        found, q = found.reshape(arms.size, -1), q.reshape(arms.size, -1, ARM_DOF)
        best = np.argmin(found, axis=1)
        miss[arms, k] = np.minimum(miss[arms, k], found[np.arange(arms.size), best])
        warm[arms] = q[np.arange(arms.size), best]
    return miss


def _first_time(times_s: np.ndarray, flags: np.ndarray) -> float | None:
    return float(times_s[np.argmax(flags)]) if flags.any() else None


def _task_velocities(s: Scenario, q0: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """(N, T, 3) v_d(t) in each arm's base frame."""
    velocity = s.trajectory.build().velocity(times_s)
    return np.einsum("nji,tj->nti", base_rotations(s, q0), velocity)


def velocity_shortfall_m_s(s: Scenario, path: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(..., T) how far the task velocity (..., T, 3) lies outside the zonotope J(q) [lo, hi]
    of joint velocities inside (12c) along the joints path (..., T, 7); <= 0 inside.

    The zonotope's facet normals are the unit cross products n of pairs of Jacobian columns,
    its support h(n) = sum_k max(n.J_k lo_k, n.J_k hi_k): the shortfall is max_n (n.v - h(n)).
    """
    flat = np.ascontiguousarray(path.reshape(-1, ARM_DOF))
    (q_min, q_max), (dq_min, dq_max) = s.arms.joint_limits, s.arms.velocity_limits
    v_lo, v_hi = velocity_bounds(flat, q_min, q_max, dq_min, dq_max, s.controller.alpha)
    out = np.empty(len(flat))
    _shortfall_batch(flat, np.ascontiguousarray(velocity.reshape(-1, 3)), v_lo, v_hi, out)
    return out.reshape(path.shape[:-1])


@njit(cache=True)
def _shortfall_batch(q, velocity, v_lo, v_hi, out):
    frames, rot = np.empty((ARM_DOF, 2, 3)), np.empty((3, 3))
    pos, jac = np.empty(3), np.empty((3, ARM_DOF))
    normal = np.empty(3)
    for b in range(q.shape[0]):
        _dh_chain(q[b], pos, rot, jac, frames)
        scale = 0.0
        for i in range(ARM_DOF):
            scale = max(scale, jac[0, i] ** 2 + jac[1, i] ** 2 + jac[2, i] ** 2)
        worst = -np.inf
        for i in range(ARM_DOF):
            for j in range(i + 1, ARM_DOF):
                normal[0] = jac[1, i] * jac[2, j] - jac[2, i] * jac[1, j]
                normal[1] = jac[2, i] * jac[0, j] - jac[0, i] * jac[2, j]
                normal[2] = jac[0, i] * jac[1, j] - jac[1, i] * jac[0, j]
                length = np.sqrt(normal @ normal)
                if length <= 1e-9 * scale:
                    continue  # parallel columns (joint 7's is 0: the flange is on its axis)
                normal /= length
                for sign in (1.0, -1.0):
                    support = 0.0
                    for k in range(ARM_DOF):
                        proj = sign * (normal[0] * jac[0, k] + normal[1] * jac[1, k])
                        proj += sign * normal[2] * jac[2, k]
                        support += max(proj * v_lo[b, k], proj * v_hi[b, k])
                    worst = max(worst, sign * (normal @ velocity[b]) - support)
        out[b] = worst


def _windows(times_s: np.ndarray, out: np.ndarray) -> tuple[tuple[float, float], ...]:
    """[first, last] sample times of each run of consecutive True samples."""
    edges = np.diff(np.concatenate([[0], out.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return tuple((float(times_s[a]), float(times_s[b])) for a, b in zip(starts, ends, strict=True))


@dataclass(frozen=True)
class ReachableStart:
    """Per arm, the configuration ``joints_rad`` (N, 7) on its grasp point whose continuous
    path keeps the largest ``speed_clearance_m_s`` (N,) (see :class:`ArmReach`), and that
    path's smallest joint margin ``margin_rad`` (N,); nan where no start follows the path.
    ``warnings``: the arms for which no start follows the path inside the bounds."""

    joints_rad: np.ndarray
    margin_rad: np.ndarray
    speed_clearance_m_s: np.ndarray
    warnings: tuple[str, ...]
    pool: _Candidates | None = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class _Candidates:
    """The start search's candidates on the grasp points: per arm, C configurations
    ``joints_rad`` (N, C, 7), their tracked joint paths ``path`` (N, C, T, 7) at
    :func:`sample_times_s`, their speed clearance ``score`` (N, C) (-inf where a path does
    not follow the target), their smallest joint margin ``margin_rad`` (N, C), and the one
    chosen per arm ``chosen`` (N,)."""

    joints_rad: np.ndarray
    path: np.ndarray
    score: np.ndarray
    margin_rad: np.ndarray
    chosen: np.ndarray

    def paths(self, choice: np.ndarray) -> np.ndarray:
        """(N, T, 7) the team's joint paths for one candidate index per arm."""
        return self.path[np.arange(len(choice)), choice]


_STARTS: dict[str, ReachableStart] = {}


def reachable_start(s: Scenario, q_grasp: np.ndarray) -> ReachableStart:
    """A start for ``arms.initial_joints.reachable``. First the redundancy: the flange stays
    where q_grasp (N, 7) puts it and START_CANDIDATES random configurations per arm are
    pulled onto that grasp point by bounded IK (to 1e-10 m); each follows the path by
    :func:`track_path`, and of those whose path stays within reach (and whose start passes
    the load-time peak-speed check in every direction), the one whose task velocity keeps
    the largest clearance inside the bounds (12c) wins. The arm's own q_grasp is a
    candidate too. Cached.

    No configuration helps an arm whose target leaves the reach of every configuration:
    the target path p_i(0) + R_i^T d_0(t) depends on the grasp point only. For such an arm,
    and for one whose best start is speed-marginal (its path keeps less than
    MARGINAL_CLEARANCE of the peak path speed inside (12c), where the controller's own
    redundancy resolution, which departs from the IK path, can turn the QP infeasible), the
    initial joints are drawn again from the scenario's ``mean + std * randn`` (up to
    REDRAWS times, seeded), which moves its grasp point (the scene places the payload's grasp
    sites where the flanges start); a draw is kept where it raises the arm's clearance, and
    the redraws stop once every arm has a clearance above the margin. With explicit
    ``values`` the joints are kept and the arm is warned about.

    Last, the team (:func:`_team_start`): an arm whose path comes within
    ``physics.safety_distance`` of another arm, the payload or a pedestal takes, among its
    candidates that keep MARGINAL_CLEARANCE of speed clearance, the one farthest from the
    rest of the team and the pedestals (coordinate descent, up to START_ROUNDS rounds); not
    under ``controller.task: pose``, whose joints leave the tracked paths.
    """
    key = s.model_dump_json(include={"seed", "duration", "arms", "trajectory", "controller"})
    key += repr(np.asarray(q_grasp).tolist())
    if key not in _STARTS:
        _STARTS[key] = _team_start(s, _redrawn_start(s, np.asarray(q_grasp, float)))
    return _STARTS[key]


def _redrawn_start(s: Scenario, q_grasp: np.ndarray) -> ReachableStart:
    """:func:`_search_start`, then fresh draws of the initial joints for the arms without a
    start that follows the path with a speed clearance of MARGINAL_CLEARANCE; a draw is
    kept for the arms whose clearance it raises."""
    start = _search_start(s, q_grasp)
    spec = s.arms.initial_joints
    if spec.values is not None:
        return start
    lo, hi = joint_box(s)
    wanted_m_s = MARGINAL_CLEARANCE * peak_speed_m_s(s)
    rng = np.random.default_rng([s.seed, REDRAWS])  # a stream apart from the first draw's
    q, redrawn = q_grasp.copy(), np.zeros(len(q_grasp), bool)
    for _ in range(REDRAWS):
        short = ~(start.speed_clearance_m_s >= wanted_m_s)  # nan: no start follows the path
        if not short.any():
            break
        trial_q = q.copy()
        trial_q[short] = np.clip(
            spec.mean + spec.std * rng.standard_normal((short.sum(), ARM_DOF)), lo, hi
        )
        trial = _search_start(s, trial_q)
        better = short & (_clearance_or_worst(trial) > _clearance_or_worst(start))
        if better.any():  # every base's yaw depends on all grasp points: search q anew
            q[better], redrawn = trial_q[better], redrawn | better
            start = trial if np.array_equal(better, short) else _search_start(s, q)
    moved = tuple(
        f"arms.initial_joints.reachable: arm {i + 1}: no start on its drawn grasp point "
        "follows the path with a speed clearance above "
        f"{100 * MARGINAL_CLEARANCE:g} % of the peak path speed; its initial joints were "
        "drawn again (a new grasp point)"
        for i in np.flatnonzero(redrawn)
    )
    return replace(start, warnings=moved + start.warnings)


def _clearance_or_worst(start: ReachableStart) -> np.ndarray:
    return np.nan_to_num(start.speed_clearance_m_s, nan=-np.inf)


def _search_start(s: Scenario, q_grasp: np.ndarray) -> ReachableStart:
    n_arms, n_cand = len(q_grasp), START_CANDIDATES + 1
    times = sample_times_s(s)
    targets = flange_targets(s, q_grasp, times)
    lo, hi = joint_box(s)
    seeds = np.random.default_rng(s.seed).uniform(lo, hi, size=(n_arms, n_cand, ARM_DOF))
    seeds[:, 0] = q_grasp
    grasp = np.repeat(targets[:, 0], n_cand, axis=0)
    cand, miss0 = solve_bounded_ik(seeds.reshape(-1, ARM_DOF), grasp, lo, hi, max_iter=300)
    path, miss = track_path(
        cand, np.repeat(targets, n_cand, axis=0), lo, hi, MISS_TOL_M, controller_centring(s, times)
    )
    follows = (miss0 <= 1e-10) & (miss.max(axis=1) <= MISS_TOL_M) & _fast_enough(s, cand)
    velocity = np.repeat(_task_velocities(s, q_grasp, times), n_cand, axis=0)
    clearance = -velocity_shortfall_m_s(s, path, velocity).max(axis=1)
    score = np.where(follows, clearance, -np.inf).reshape(n_arms, n_cand)
    margin = np.minimum(path - lo, hi - path).min(axis=(1, 2)).reshape(n_arms, n_cand)
    pool = _Candidates(
        cand.reshape(n_arms, n_cand, ARM_DOF), path.reshape(n_arms, n_cand, *path.shape[1:]),
        score, margin, np.argmax(score, axis=1),
    )  # fmt: skip
    return _chosen_start(pool, q_grasp)


def _chosen_start(pool: _Candidates, q_grasp: np.ndarray) -> ReachableStart:
    """The start of the candidates ``pool.chosen``; an arm without a candidate that follows
    the path keeps q_grasp (nan clearance and margin)."""
    rows = np.arange(len(q_grasp)), pool.chosen
    found = np.isfinite(pool.score[rows])
    joints = np.where(found[:, None], pool.joints_rad[rows], q_grasp)
    clearance_m_s = np.where(found, pool.score[rows], np.nan)
    margin_rad = np.where(found, pool.margin_rad[rows], np.nan)
    return ReachableStart(joints, margin_rad, clearance_m_s, _start_warnings(clearance_m_s), pool)


def _team_start(s: Scenario, start: ReachableStart) -> ReachableStart:
    """The team step of :func:`reachable_start`: the chosen starts' paths posed together
    (:class:`TeamClearance`, every START_CLEARANCE_SPACING_S); each arm within
    ``physics.safety_distance`` of another arm, the payload or a pedestal, closest first,
    takes the candidate on its grasp point (of those that follow the path with a speed
    clearance of at least KEPT_SPEED_SHARE of its own and MARGINAL_CLEARANCE of the peak
    path speed, or its own if less) that keeps the most distance from the rest of the team,
    as it stands, and the pedestals (:func:`_best_for_arm`); up to START_ROUNDS rounds, an
    arm searched again only after another arm has moved. The result is confirmed at every
    sample; an arm still within the safety distance is warned about."""
    pool, safety_m = start.pool, float(s.physics.safety_distance)
    if pool is None or s.controller.task == "pose" or s.arms.count < 2:
        return start
    times = sample_times_s(s)
    team = TeamClearance(s, start.joints_rad, times)
    step_s = times[1] - times[0] if len(times) > 1 else START_CLEARANCE_SPACING_S
    coarse = np.arange(0, len(times), max(1, round(START_CLEARANCE_SPACING_S / step_s)))
    rows = np.arange(len(pool.chosen))
    own_m_s = pool.score[rows, pool.chosen]
    floor_m_s = np.maximum(
        np.minimum(MARGINAL_CLEARANCE * peak_speed_m_s(s), own_m_s), KEPT_SPEED_SHARE * own_m_s
    )
    choice = pool.chosen.copy()
    stale = np.ones(len(choice), bool)  # another arm moved since this arm's last search
    for _ in range(START_ROUNDS):
        least = team.per_arm_m(pool.paths(choice), coarse)
        close = np.flatnonzero((least < safety_m) & stale)
        if not len(close):
            break
        for i in close[np.argsort(least[close])]:
            best = _best_for_arm(team, pool, choice, int(i), floor_m_s[i], coarse, safety_m)
            stale[i] = False
            if best != choice[i]:
                choice[i], stale[np.arange(len(choice)) != i] = best, True
    least = team.per_arm_m(pool.paths(choice))
    chosen = _chosen_start(replace(pool, chosen=choice), start.joints_rad)
    crowded = tuple(
        f"arms.initial_joints.reachable: arm {i + 1}: no start on its grasp point keeps "
        f"{1e3 * safety_m:g} mm from the other arms, the payload and the pedestals along "
        f"the path (best {1e3 * least[i]:.1f} mm; see iiwa-coop validate)"
        for i in np.flatnonzero(least < safety_m)
    )
    redrawn = tuple(w for w in start.warnings if "drawn again" in w)
    return replace(chosen, warnings=redrawn + chosen.warnings + crowded)


def _best_for_arm(
    team: TeamClearance,
    pool: _Candidates,
    choice: np.ndarray,
    arm: int,
    floor_m_s: float,
    samples: np.ndarray,
    safety_m: float,
) -> int:
    """The candidate of ``arm`` with at least ``floor_m_s`` of speed clearance whose
    :func:`_team_score` against the rest of the team (on ``choice``) and the pedestals at
    ``samples``, each distance counted up to ``safety_m``, is the largest; ties go to the
    larger speed clearance, and the current candidate is kept unless another scores more.
    The samples are swept closest first (as the current candidate sees them), so that a
    candidate that cannot win is dropped early."""
    rest = pool.paths(choice)
    seen = team.arm_distances_m(arm, rest[arm][None], rest, samples)[0]
    current = _team_score(seen, safety_m, samples)
    samples = samples[np.argsort(seen.min(axis=1), kind="stable")]
    score = pool.score[arm]
    allowed = np.flatnonzero(np.isfinite(score) & (score >= floor_m_s))
    others = allowed[np.argsort(-score[allowed], kind="stable")]
    others = others[others != choice[arm]]
    if not len(others):
        return int(choice[arm])
    swept = team.arm_distances_m(arm, pool.path[arm, others], rest, samples, current, safety_m)
    got = np.array([_team_score(d, safety_m, samples) for d in swept])
    return int(others[np.argmax(got)]) if got.max() > current else int(choice[arm])


def _start_warnings(clearance_m_s: np.ndarray) -> tuple[str, ...]:
    """Per arm: no start follows the path (nan), or its best one cannot give v_d (<= 0)."""
    return tuple(
        f"arms.initial_joints.reachable: arm {i + 1}: no configuration on its grasp point "
        f"follows the path inside arms.joint_limits ({START_CANDIDATES + 1} tried; see "
        "iiwa-coop validate)"
        if np.isnan(c)
        else f"arms.initial_joints.reachable: arm {i + 1}: on the best start's path the "
        f"bounds (12c) cannot give the task velocity (short by {-1e3 * c:.1f} mm/s)"
        for i, c in enumerate(clearance_m_s)
        if not c > 0
    )


def _fast_enough(s: Scenario, q: np.ndarray) -> np.ndarray:
    """(B,) whether joints q (B, 7) pass the load-time check of the path's peak speed: every
    direction at that speed is reachable inside (12c) (config.worst_direction_speed_m_s)."""
    (q_min, q_max), (dq_min, dq_max) = s.arms.joint_limits, s.arms.velocity_limits
    lo, hi = velocity_bounds(q, q_min, q_max, dq_min, dq_max, s.controller.alpha)
    jac = flange_jacobians(q)
    peak = peak_speed_m_s(s)
    speeds = [worst_direction_speed_m_s(j, a, b) for j, a, b in zip(jac, lo, hi, strict=True)]
    return np.array(speeds) >= peak
