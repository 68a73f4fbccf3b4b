"""Pure functions from a Rollout to the numbers in ``summary.json`` (SI units).

Steady-state figures (tracking, formation, observer, equality residual, the static weld
forces) are taken over ``t >= settle_time`` (half the duration by default), as the paper's
figures show the converged regime (the whole run where no recorded period is that late:
``metrics_window_s`` says which recorded times were used); limit excesses, stretch and the
other weld figures cover the whole run. ``weld_force_static_n`` is per arm, the median
translational weld force over
the settled window; ``payload_weight_n`` is ``m g``. The weld torques (about each grasp
point) follow the forces; the internal force and torque (:mod:`iiwa_coop.world.wrench`: the part of
the welds' wrenches that cancels on the payload) are the largest per arm over the settled
window. All are taken over the recorded control
periods (every one, unless ``output.record_every > 1``), except ``infeasible_steps`` and
``rnn_step_cap_periods``, which count every period. The last recorded period starts at
``duration - control_dt``: ``tracking_error_final_m`` is taken there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from iiwa_coop import so3
from iiwa_coop.config import Scenario
from iiwa_coop.results.rollout import CLOSEST_KINDS, Rollout, penetration_s

if TYPE_CHECKING:
    from iiwa_coop.world.scene import Scene

_PAIR_CHUNK = 512  # time rows per block in pairwise computations, to bound memory
GRAVITY_M_S2 = 9.81  # MuJoCo's default |gravity|, which the scenes keep


def displacement(series: dict[str, np.ndarray]) -> np.ndarray:
    """``d_i(t) = r_i(t) - r_i(0)``, (T, N, 3)."""
    ee = series["ee_pos"]
    return ee - ee[:1]


def rotation_matrices(quat: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4) (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(quat, float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product ``a b`` of quaternions (..., 4) (w, x, y, z)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([w, aw * bv + bw * av + np.cross(av, bv)], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotation_quats(rot: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions of rotation matrices (..., 3, 3), through the SO(3) log
    (:func:`iiwa_coop.so3.log`, accurate near 0 and pi)."""
    phi = so3.log(rot)
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    scale = 0.5 * np.sinc(angle / (2.0 * np.pi))  # sin(angle / 2) / angle
    return np.concatenate([np.cos(angle / 2.0), scale * phi], axis=-1)


def quat_angle_rad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle (rad, in [0, pi]) of the rotation between unit quaternions a and b (..., 4):
    ``4 atan2(|a - s b|, |a + s b|)``, s = +-1 the sign of ``a . b`` (q and -q are one
    rotation); accurate for small and large angles alike."""
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    return 4.0 * np.arctan2(
        np.linalg.norm(a - sign * b, axis=-1), np.linalg.norm(a + sign * b, axis=-1)
    )


def rotation_displacement(quat: np.ndarray) -> np.ndarray:
    """``q_i(t) q_i(0)^*`` (T, N, 4) or (T, 4): each frame's rotation since t = 0, world
    frame (the rotational ``d_i``)."""
    return quat_multiply(quat, quat_conjugate(quat[:1]))


def orientation_error(quat: np.ndarray, rot_d: np.ndarray) -> np.ndarray:
    """The angle (rad) between each frame's rotation since t = 0 and the desired one,
    ``angle(R(t), R_d(t) R(0))``: (T, N) for quaternions (T, N, 4), (T,) for (T, 4);
    ``rot_d`` (T, 3, 3) is ``R_d(t)``."""
    desired = rotation_quats(rot_d)
    if quat.ndim == 3:
        desired = desired[:, None, :]
    return quat_angle_rad(rotation_displacement(quat), desired)


def max_pairwise_angle_rad(quat: np.ndarray) -> np.ndarray:
    """``max_ij angle(q_i, q_j)`` per time for quaternions (T, N, 4), pair by pair over
    ``i < j`` (:func:`quat_angle_rad` is symmetric to the bit)."""
    out = np.zeros(len(quat))
    for i in range(quat.shape[1]):
        for j in range(i + 1, quat.shape[1]):
            np.maximum(out, quat_angle_rad(quat[:, i], quat[:, j]), out=out)
    return out


def payload_world_pose(rollout: Rollout, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) position and (T, 4) quaternion of the payload per recorded row: as recorded
    in physics mode, :func:`flange_fit_pose` of the recorded flanges in kinematic mode."""
    series = rollout.series
    if "payload_pos" in series:
        return series["payload_pos"], series["payload_quat"]
    home = scene.model.key("home").qpos[scene.payload_qpos_adr : scene.payload_qpos_adr + 7]
    return flange_fit_pose(series["ee_pos"][0], series["ee_pos"], home)


def flange_fit_pose(
    ee0: np.ndarray, ee: np.ndarray, home: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where the payload is when nothing simulates it (kinematic mode): its home pose
    ``home`` (7,) (position, quaternion) moved by the rigid motion that puts the grasp
    points (the flanges ``ee0`` (N, 3) at t = 0) best where the flanges ``ee`` (T, N, 3)
    are. Kabsch: the rotation from the SVD of the points' cross-covariance; without
    rotation, the mean flange displacement. The grasp points move rigidly only if the arms
    keep formation; two arms leave the turn about their line undetermined. Returns (T, 3)
    positions and (T, 4) quaternions."""
    start, now = ee0 - ee0.mean(axis=0), ee - ee.mean(axis=1, keepdims=True)
    u, _, vt = np.linalg.svd(np.einsum("ni,tnj->tij", start, now))
    flip = np.ones((len(ee), 3))
    flip[:, 2] = np.sign(np.linalg.det(u @ vt))
    turn = np.einsum("tji,tj,tkj->tik", vt, flip, u)  # V diag(1, 1, det) U^T
    pos = ee.mean(axis=1) + np.einsum("tij,j->ti", turn, home[:3] - ee0.mean(axis=0))
    return pos, rotation_quats(turn @ rotation_matrices(home[3:]))


def tracking_error(series: dict[str, np.ndarray], target: np.ndarray | None = None) -> np.ndarray:
    """``|d_i(t) - d_0(t)|`` per time and arm, (T, N), metres; against ``target`` (T, N, 3),
    each flange's commanded displacement (:func:`flange_targets`), where it is given."""
    goal = series["r_d"][:, None, :] if target is None else target
    return np.linalg.norm(displacement(series) - goal, axis=-1)


def flange_targets(rollout: Rollout) -> np.ndarray | None:
    """(T, N, 3) what the command asks of each flange under ``controller.task: pose``: the
    payload's displacement plus its turn's lever motion, ``d_0(t) + (R_d(t) - I) o_i``
    (``o_i = r_i(0) - p_0``, docs/pose.md); None for the position task, whose target is
    ``d_0(t)`` for every flange."""
    lever = rollout.grasp_lever_m
    if lever is None or not rollout.series:
        return None
    series = rollout.series
    rot_d = rollout.scenario.trajectory.build().rotation(series["t"])
    turn = np.einsum("tij,nj->tni", rot_d, lever) - lever
    return series["r_d"][:, None, :] + turn


def max_pairwise_spread(points: np.ndarray) -> np.ndarray:
    """``max_ij |p_i - p_j|`` per time for points (T, N, 3), chunked over time."""
    out = np.empty(len(points))
    for start in range(0, len(points), _PAIR_CHUNK):
        block = points[start : start + _PAIR_CHUNK]
        diff = block[:, :, None, :] - block[:, None, :, :]
        out[start : start + len(block)] = np.sqrt((diff**2).sum(-1)).max(axis=(1, 2))
    return out


def stretch(series: dict[str, np.ndarray]) -> np.ndarray:
    """Largest change, over flange pairs, of the distance between two flanges, (T,)."""
    ee = series["ee_pos"]
    d0 = np.linalg.norm(ee[0, :, None] - ee[0, None, :], axis=-1)
    out = np.empty(len(ee))
    for start in range(0, len(ee), _PAIR_CHUNK):
        block = ee[start : start + _PAIR_CHUNK]
        dist = np.linalg.norm(block[:, :, None] - block[:, None, :], axis=-1)
        out[start : start + len(block)] = np.abs(dist - d0).max(axis=(1, 2))
    return out


def limit_excess(values: np.ndarray, lo: float, hi: float) -> float:
    """How far ``values`` go past [lo, hi]; <= 0 means inside."""
    return float(np.max(np.maximum(values - hi, lo - values)))


def _settled(series: dict[str, np.ndarray], settle_s: float) -> np.ndarray:
    mask = series["t"] >= settle_s - 1e-12
    return mask if mask.any() else np.ones_like(mask)


def realtime_factor(rollout: Rollout) -> float | None:
    """Simulated over wall time of the periods after the first: the first one carries the
    one-time start-up (scene build, numba compiling on a cold cache), in ``startup_s``."""
    running_s = rollout.wall_time_s - rollout.startup_s
    simulated_s = (rollout.control_steps - 1) * rollout.scenario.control_dt
    return simulated_s / running_s if running_s > 0 and simulated_s > 0 else None


def summarize(rollout: Rollout) -> dict[str, Any]:
    """Every ``summary.json`` key of a rollout. A state that grew past float range gives
    ``inf`` (JSON ``Infinity``), without numpy's overflow warnings."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _summarize(rollout)


def _summarize(rollout: Rollout) -> dict[str, Any]:
    s, series = rollout.scenario, rollout.series
    steps = len(series.get("t", ()))
    out: dict[str, Any] = {
        "scenario": s.name,
        "status": rollout.status,
        "mode": s.mode,
        "method": s.controller.method,
        "arms": s.arms.count,
        "seed": s.seed,
        "duration_s": s.duration,
        "simulated_s": rollout.control_steps * s.control_dt,
        "steps": rollout.control_steps,
        "settle_time_s": s.settle_time_s,
    }
    if steps:
        window_t = series["t"][_settled(series, s.settle_time_s)]
        out["metrics_window_s"] = [float(window_t[0]), float(window_t[-1])]
        out |= _motion_metrics(rollout)
    if rollout.grasp_lever_m is not None:  # with timeseries.npz, enough to recompute them
        out["grasp_lever_m"] = rollout.grasp_lever_m.tolist()
    if rollout.clearance is not None:
        out |= _clearance_metrics(rollout)
    if steps and s.mode == "physics":
        out |= _physics_metrics(s, series)
    out["mujoco_warnings"] = rollout.mujoco_warnings
    out["wall_time_s"] = rollout.wall_time_s
    out["startup_s"] = rollout.startup_s
    out["realtime_factor"] = realtime_factor(rollout)
    if rollout.message:
        out["message"] = rollout.message
    return out


def _motion_metrics(rollout: Rollout) -> dict[str, Any]:
    s, series = rollout.scenario, rollout.series
    settled = _settled(series, s.settle_time_s)
    target = flange_targets(rollout)
    err = tracking_error(series, target)
    # the formation: how far apart the flanges' errors are (with d_0 common to all in the
    # position task, the spread of their displacements)
    spread = displacement(series) if target is None else displacement(series) - target
    out: dict[str, Any] = {
        "tracking_error_max_m": float(err[settled].max()),
        "tracking_error_final_m": float(err[-1].max()),
        "formation_error_max_m": float(max_pairwise_spread(spread[settled]).max()),
        "joint_angle_excess_max_rad": limit_excess(series["q"], *s.arms.joint_limits),
        "joint_velocity_excess_max_rad_s": limit_excess(
            series["joint_vel_cmd"], *s.arms.velocity_limits
        ),
    }
    rot_d = s.trajectory.build().rotation(series["t"])
    turn = rotation_displacement(series["ee_quat"])[settled]
    out["orientation_error_max_rad"] = float(
        orientation_error(series["ee_quat"], rot_d)[settled].max()
    )
    out["orientation_formation_error_max_rad"] = float(max_pairwise_angle_rad(turn).max())
    if "vhat" in series:  # a controller's own signals, where it records them
        obs = np.linalg.norm(series["vhat"] - series["v_d"][:, None, :], axis=-1)
        out["observer_error_max"] = float(obs[settled].max())
    if "equality_residual" in series:
        out["equality_residual_max"] = float(series["equality_residual"][settled].max())
    if "infeasible" in series:
        recorded = int(series["infeasible"].any(axis=1).sum())
        out["infeasible_steps"] = recorded + rollout.unrecorded_infeasible_periods
        period_s = s.control_dt * s.output.record_every  # recorded periods only
        per_arm = series["infeasible"].sum(axis=0) * period_s
        out["infeasible_s_per_arm"] = [round(float(v), 9) for v in per_arm]
    if "lam" in series:
        out["lambda_abs_max"] = float(np.abs(series["lam"]).max())
    if rollout.step_cap_periods is not None:
        out["rnn_step_cap_periods"] = rollout.step_cap_periods
    return out


def _clearance_metrics(rollout: Rollout) -> dict[str, Any]:
    """The smallest clearance per kind of pair over the recorded periods (at most the
    clearance horizon: pairs never measured farther), where and when; the time with any
    two bodies interpenetrating."""
    assert rollout.clearance is not None
    out: dict[str, Any] = {}
    for kind, smallest in zip(CLOSEST_KINDS, rollout.clearance.min_m, strict=True):
        out[f"{kind}_clearance_min_m"] = smallest
        closest = rollout.closest.get(kind)  # None: no pair came within the horizon
        out[f"{kind}_clearance_min_at"] = closest and {
            "arms": list(closest.arms),
            "links": list(closest.links),
            "t_s": closest.t_s,
        }
    out["penetration_s"] = penetration_s(rollout)
    if "contact_force_n" in rollout.series:
        out["contact_force_max_n"] = float(rollout.series["contact_force_n"].max())
    return out


def _physics_metrics(s: Scenario, series: dict[str, np.ndarray]) -> dict[str, Any]:
    settled = _settled(series, s.settle_time_s)
    payload_disp = series["payload_pos"] - series["payload_pos"][:1]
    payload_err = np.linalg.norm(payload_disp - series["r_d"], axis=-1)
    rot_d = s.trajectory.build().rotation(series["t"])
    payload_turn_err = orientation_error(series["payload_quat"], rot_d)
    internal = series["internal_wrench"][settled]
    weld_torque = np.linalg.norm(series["weld_wrench"][..., 3:], axis=-1)
    return {
        "stretch_max_m": float(stretch(series).max()),
        "weld_violation_max_m": float(series["weld_violation"].max()),
        "weld_force_max_n": float(series["weld_force"].max()),
        "weld_force_static_n": np.median(series["weld_force"][settled], axis=0).tolist(),
        "weld_torque_max_nm": float(weld_torque.max()),
        "weld_torque_static_nm": np.median(weld_torque[settled], axis=0).tolist(),
        "internal_force_max_n": float(np.linalg.norm(internal[..., :3], axis=-1).max()),
        "internal_torque_max_nm": float(np.linalg.norm(internal[..., 3:], axis=-1).max()),
        "payload_weight_n": s.payload.mass * GRAVITY_M_S2,
        "payload_tracking_error_max_m": float(payload_err[settled].max()),
        "payload_orientation_error_max_rad": float(payload_turn_err[settled].max()),
        "joint_velocity_measured_excess_max_rad_s": limit_excess(
            series["qvel"], *s.arms.velocity_limits
        ),
    }
