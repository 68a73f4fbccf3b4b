"""The shipped full-pose scenarios (``task: pose``) meet the full-pose task's kinematic targets:
position tracking <= 1e-4 m and orientation <= 1e-3 rad over t >= settle, joint bounds
never exceeded, no infeasible period. Measured from the flanges themselves against the
rigid-body motion the command asks of each: ``r_i* = r_i(0) + d_0 + (R_d - I) o_i`` and
``F_i* = R_d F_i(0)``, with ``o_i = r_i(0) - p_0``."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from iiwa_coop import so3
from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import displacement, summarize
from iiwa_coop.run.assemble import assemble
from iiwa_coop.run.sim import Simulation, simulate
from tests.conftest import SCENARIOS


def kinematic_errors(name: str, *sets: str) -> dict[str, float]:
    """The worst position (m) and orientation (rad) error of any flange over t >= settle,
    how far the joints went past their bounds (rad; <= 0 inside), the infeasible periods."""
    s, _ = load_scenario(SCENARIOS / name, ["mode=kinematic", "output.video=false", *sets])
    loop = Simulation(assemble(s))
    scene, data, traj = loop.scene, loop.data, loop.trajectory
    sites = scene.flange_site_ids
    pos0 = data.site_xpos[sites].copy()
    rot0 = data.site_xmat[sites].reshape(-1, 3, 3).copy()
    lever = pos0 - loop.sensing.payload_pos
    settle_step = round(s.settle_time_s / s.control_dt)
    worst = {"position_m": 0.0, "orientation_rad": 0.0, "joint_excess_rad": -np.inf}
    infeasible = 0
    lo, hi = s.arms.joint_limits
    for step in range(loop.n_control):
        loop.advance(step)
        infeasible += int(loop.controller.telemetry()["infeasible"].any())
        worst["joint_excess_rad"] = max(
            worst["joint_excess_rad"], float(np.max(np.maximum(loop.q_kin - hi, lo - loop.q_kin)))
        )
        if step + 1 < settle_step:
            continue
        t_s = (step + 1) * s.control_dt  # the state after the period
        r_d = traj.rotation(t_s)
        want = pos0 + traj.displacement(t_s) + lever @ (r_d - np.eye(3)).T
        pos_err = np.linalg.norm(data.site_xpos[sites] - want, axis=1).max()
        rot = data.site_xmat[sites].reshape(-1, 3, 3)
        rot_err = np.linalg.norm(so3.log(rot @ np.swapaxes(r_d @ rot0, -1, -2)), axis=1).max()
        worst["position_m"] = max(worst["position_m"], float(pos_err))
        worst["orientation_rad"] = max(worst["orientation_rad"], float(rot_err))
    return worst | {"infeasible_periods": infeasible}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["circle10_pose.yaml", "tray6.yaml"])
def test_pose_scenarios_meet_the_kinematic_targets(name: str) -> None:
    """Measured: circle10_pose 1.4e-5 m, 2.0e-6 rad; tray6 2.9e-5 m, 6.7e-5 rad."""
    errors = kinematic_errors(name)
    assert errors["infeasible_periods"] == 0
    assert errors["joint_excess_rad"] <= 0.0
    assert errors["position_m"] <= 1e-4
    assert errors["orientation_rad"] <= 1e-3


def test_the_summary_tracks_a_turning_payload_by_its_flanges_targets() -> None:
    """tray6 turns the tray, so a flange's commanded displacement is d_0 + (R_d - I) o_i,
    not d_0. The summary's tracking error uses it (targets built here with scipy's
    rotations from the recorded lever arms), and stays at the kinematic target, where the
    position task's |d_i - d_0| is the tray's turn."""
    s = load_scenario(SCENARIOS / "tray6.yaml", ["mode=kinematic", "duration=3.0"])[0]
    rollout = simulate(s)
    series, lever = rollout.series, rollout.grasp_lever_m
    assert lever is not None and lever.shape == (6, 3)
    p_0 = series["ee_pos"][0] - lever  # one payload position behind every flange
    np.testing.assert_allclose(p_0, p_0[:1].repeat(6, axis=0), atol=1e-12)
    turn = Rotation.from_matrix(s.trajectory.build().rotation(series["t"]))
    target = series["r_d"][:, None, :] + np.stack([turn.apply(o) - o for o in lever], axis=1)
    error = np.linalg.norm(displacement(series) - target, axis=-1)
    settled = series["t"] >= s.settle_time_s
    summary = summarize(rollout)
    assert summary["tracking_error_max_m"] == pytest.approx(error[settled].max(), rel=1e-9)
    assert summary["tracking_error_max_m"] < 1e-4
    naive = np.linalg.norm(displacement(series) - series["r_d"][:, None, :], axis=-1)
    assert naive[settled].max() > 100 * summary["tracking_error_max_m"]
    assert summary["grasp_lever_m"] == lever.tolist()
