"""Pure functions from a Rollout to the numbers in ``summary.json`` (SI units).

Steady-state figures (tracking, formation, observer, equality residual, the static weld
forces) are taken over ``t >= settle_time`` (half the duration by default), as the paper's
figures show the converged regime (the whole run where no recorded period is that late:
``metrics_window_s`` says which recorded times were used); limit excesses, stretch and the
other weld figures cover the whole run. ``weld_force_static_n`` is per arm, the median
translational weld force over
the settled window; ``payload_weight_n`` is ``m g``. The weld torques (about each grasp
point) follow the forces; the internal force and torque (:mod:`iiwa_coop.wrench`: the part of
the welds' wrenches that cancels on the payload) are the largest per arm over the settled
window. All are taken over the recorded control
periods (every one, unless ``output.record_every > 1``), except ``infeasible_steps``, which
counts every period. The last recorded period starts at
``duration - control_dt``: ``tracking_error_final_m`` is taken there.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from iiwa_coop.config import Scenario
from iiwa_coop.rollout import Rollout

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


def tracking_error(series: dict[str, np.ndarray]) -> np.ndarray:
    """``|d_i(t) - d_0(t)|`` per time and arm, (T, N), metres."""
    return np.linalg.norm(displacement(series) - series["r_d"][:, None, :], axis=-1)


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
    err = tracking_error(series)
    out: dict[str, Any] = {
        "tracking_error_max_m": float(err[settled].max()),
        "tracking_error_final_m": float(err[-1].max()),
        "formation_error_max_m": float(max_pairwise_spread(displacement(series)[settled]).max()),
        "joint_angle_excess_max_rad": limit_excess(series["q"], *s.arms.joint_limits),
        "joint_velocity_excess_max_rad_s": limit_excess(
            series["joint_vel_cmd"], *s.arms.velocity_limits
        ),
    }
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
    return out


def _physics_metrics(s: Scenario, series: dict[str, np.ndarray]) -> dict[str, Any]:
    settled = _settled(series, s.settle_time_s)
    payload_disp = series["payload_pos"] - series["payload_pos"][:1]
    payload_err = np.linalg.norm(payload_disp - series["r_d"], axis=-1)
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
        "joint_velocity_measured_excess_max_rad_s": limit_excess(
            series["qvel"], *s.arms.velocity_limits
        ),
    }
