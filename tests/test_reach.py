"""Reachability (iiwa_coop.run.reach) against independent truths: MuJoCo's kinematics, closed-form
reach of a straight arm, the figures measured when the check was built, and real kinematic runs."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from iiwa_coop.cli import main
from iiwa_coop.config import initial_joints_rad, load_scenario
from iiwa_coop.run.reach import (
    MARGINAL_CLEARANCE,
    MISS_TOL_M,
    check_reach,
    flange_kinematics,
    flange_targets,
    joint_box,
    peak_speed_m_s,
    reachable_start,
    sample_times_s,
    solve_bounded_ik,
    start_joints_rad,
    track_path,
)
from iiwa_coop.run.runner import run_scenario
from iiwa_coop.world.arm import ARM_XML_PATH, flange_jacobians, flange_poses

CIRCLE10 = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"
BOX = (np.full(7, -1.5), np.full(7, 1.5))
SHOULDER_M = np.array([0.0, 0.0, 0.34])
STRAIGHT_REACH_M = 0.4 + 0.4 + 0.126  # shoulder to flange, joints 2, 4, 6 at 0


def circle10(seed: int, *extra: str):
    overrides = [f"seed={seed}", "mode=kinematic", "output.video=false", "output.plots=false"]
    return load_scenario(CIRCLE10, [*overrides, *extra])[0]


def test_compiled_kinematics_equal_mujoco_and_the_arm_model():
    """The compiled kernel against mj_kinematics of assets/iiwa7 and against arm.py."""
    model = mujoco.MjModel.from_xml_path(str(ARM_XML_PATH))
    data = mujoco.MjData(model)
    q = np.random.default_rng(3).uniform(-2.0, 2.0, (20, 7))
    pos, jac = flange_kinematics(q)
    for q_i, p_i in zip(q, pos, strict=True):
        data.qpos[:] = q_i
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(p_i, data.site("attachment_site").xpos, atol=1e-12)
    np.testing.assert_allclose(pos, flange_poses(q)[0], atol=1e-12)
    np.testing.assert_allclose(jac, flange_jacobians(q), atol=1e-12)


def test_bounded_ik_hits_reachable_targets_inside_the_bounds():
    """Targets that FK of joints inside the box reaches, from random starts: FK of the
    returned joints within 1e-9 m (MuJoCo's FK), every joint inside the box."""
    rng = np.random.default_rng(7)
    goal_q = rng.uniform(-1.4, 1.4, (200, 7))
    target, _ = flange_kinematics(goal_q)
    q, miss = solve_bounded_ik(rng.uniform(-1.5, 1.5, (200, 7)), target, *BOX, max_iter=300)
    # a random start can stall in a local minimum; those are what restarts are for
    hit = miss < 1e-9
    assert hit.mean() > 0.9
    assert np.all((q >= -1.5) & (q <= 1.5))
    model = mujoco.MjModel.from_xml_path(str(ARM_XML_PATH))
    data = mujoco.MjData(model)
    for q_i, t_i in zip(q[hit], target[hit], strict=True):
        data.qpos[:] = q_i
        mujoco.mj_kinematics(model, data)
        assert np.linalg.norm(data.site("attachment_site").xpos - t_i) < 1e-9


@pytest.mark.parametrize("tilt_rad", [0.0, 0.5, 2.0])
def test_miss_beyond_reach_equals_the_closed_form(tilt_rad):
    """|flange - shoulder| <= 0.4 + 0.4 + 0.126 m (triangle inequality), with equality for
    a straight arm, which joints 4 and 6 at pi give (a box of +-3.2 rad, wider than the
    iiwa's): a target 1.2 m from the shoulder misses by exactly 1.2 - 0.926 m."""
    direction = np.array([np.sin(tilt_rad), 0.0, np.cos(tilt_rad)])
    target = np.tile(SHOULDER_M + 1.2 * direction, (16, 1))
    wide = (np.full(7, -3.2), np.full(7, 3.2))
    starts = np.random.default_rng(1).uniform(-3.2, 3.2, (16, 7))
    q, miss = solve_bounded_ik(starts, target, *wide, max_iter=500)
    assert miss.min() == pytest.approx(1.2 - STRAIGHT_REACH_M, abs=1e-9)
    assert np.all(np.abs(q) <= 3.2)


def test_miss_past_a_joint_bound_equals_the_chord():
    """Only joint 1 free, in [-1.5, 1.5]: the reachable set is an arc of the circle that
    the flange sweeps about the base's z axis. A target on that circle 0.5 rad past the
    bound misses by the chord 2 rho sin(0.25) to the arc's end, and joint 1 sits on it."""
    fixed = np.array([0.0, 0.7, 0.2, -1.1, 0.3, 0.9, 0.0])
    lo, hi = fixed.copy(), fixed.copy()
    lo[0], hi[0] = -1.5, 1.5
    pos, _ = flange_kinematics(fixed[None])
    rho, phi = np.hypot(*pos[0, :2]), np.arctan2(pos[0, 1], pos[0, 0])
    beyond = phi + 2.0  # joint 1 at 2.0 rad would put the flange there
    target = np.array([[rho * np.cos(beyond), rho * np.sin(beyond), pos[0, 2]]])
    q, miss = solve_bounded_ik(fixed[None], target, lo, hi, max_iter=500)
    assert miss[0] == pytest.approx(2 * rho * np.sin(0.25), abs=1e-9)
    assert q[0, 0] == pytest.approx(1.5, abs=1e-12)
    np.testing.assert_array_equal(q[0, 1:], fixed[1:])


def test_track_path_follows_a_reachable_path_continuously():
    """A path that FK traces from a smooth joint path is followed to 1e-9 m, in small steps."""
    t = np.linspace(0.0, 1.0, 101)
    joint_path = 0.5 + 0.3 * np.sin(np.outer(t, np.arange(1, 8)))
    targets, _ = flange_kinematics(joint_path)
    path, miss = track_path(joint_path[:1], targets[None], *BOX)
    assert miss.max() < 1e-9
    assert np.abs(np.diff(path[0], axis=0)).max() < 0.1


# The reachability check's measurement (bounded IK from 40-60 random starts at 0.25 s resolution):
# seed -> (arm, window start s, window end s, worst miss mm)
ISSUE_FIGURES = {
    0: (10, 3.6, 4.6, 5.0),
    4: (1, 4.25, 5.75, 12.0),
    11: (2, 5.0, 6.75, 15.0),
    14: (2, 4.25, 7.5, 48.0),
    21: (1, 4.0, 6.0, 19.0),
}


@pytest.mark.parametrize("seed", sorted(ISSUE_FIGURES))
def test_check_agrees_with_the_issue_figures(seed):
    arm, start_s, end_s, miss_mm = ISSUE_FIGURES[seed]
    report = check_reach(circle10(seed))
    assert [a.arm for a in report.unreachable] == [arm]
    ((found_start, found_end),) = report.arms[arm - 1].windows_s
    assert found_start == pytest.approx(start_s, abs=0.25)
    assert found_end == pytest.approx(end_s, abs=0.25)
    # the issue rounds the misses to the mm
    assert 1e3 * report.arms[arm - 1].worst_miss_m == pytest.approx(miss_mm, abs=0.5, rel=0.05)


def test_track_path_with_centring_makes_the_objectives_self_motion():
    """A fixed target: with the centring gain, the path stays on the target (to the IK's
    1e-12 m) while the joints move by the null-space part of -dt c, as numpy's pseudo-inverse
    gives it, and the centring cost falls; without the gain the joints stay put."""
    q0 = np.array([[0.3, 0.9, -0.4, 1.1, 0.2, 0.8, -0.3]])
    target = flange_kinematics(q0)[0]
    targets = np.repeat(target[:, None, :], 40, axis=1)
    gain, dt_s = 2.0, 0.02
    path, miss = track_path(q0, targets, *BOX, centring=(gain, dt_s))
    still, _ = track_path(q0, targets, *BOX)
    assert miss.max() < 1e-10 and np.abs(still - q0).max() == 0.0
    c = gain * q0[0] / 1.5**2  # BOX is +-1.5 rad: mid 0, half range 1.5
    jac = flange_jacobians(q0)[0]
    drift = -dt_s * (np.eye(7) - np.linalg.pinv(jac) @ jac) @ c
    # the IK's pull back onto the target is second order in the drift (|drift| 5.3e-3 rad,
    # measured gap 1.0e-5); the range-space part of -dt c, which it leaves out, is 2.0e-2 rad
    assert np.abs(path[0, 1] - q0[0] - drift).max() < 0.01 * np.abs(drift).max()
    cost = 0.5 * gain * ((path[0] / 1.5) ** 2).sum(axis=1)
    assert np.all(np.diff(cost) < 0)


def test_reachable_seed_is_cleared_and_targets_start_at_the_flanges():
    s = circle10(1)
    report = check_reach(s)
    assert not report.unreachable
    assert report.miss_m.max() <= MISS_TOL_M
    q0 = initial_joints_rad(s)
    times = sample_times_s(s)
    # the target moves at most 1 mm between samples
    steps = np.linalg.norm(np.diff(flange_targets(s, q0, times), axis=1), axis=2)
    assert steps.max() <= 1e-3 + 1e-12
    np.testing.assert_allclose(flange_targets(s, q0, times)[:, 0], flange_kinematics(q0)[0])


def test_flagged_window_contains_the_first_infeasible_period_of_a_real_run():
    """Seed 0 (5 s, kinematic): the QP of arm 10 turns infeasible first; the check predicts
    it from its start's path (velocity level) before the target leaves the reach."""
    s = circle10(0, "duration=5.0")
    report = check_reach(s)
    arm = report.arms[9]
    rollout = run_scenario(s, write=False).rollout
    infeasible = rollout.series["infeasible"]
    first_row = int(np.argmax(infeasible.any(axis=1)))
    assert np.flatnonzero(infeasible[first_row]).tolist() == [9]
    first_s = float(rollout.series["t"][first_row])
    assert arm.velocity_from_s is not None
    assert arm.velocity_from_s <= first_s <= arm.windows_s[0][1]


def test_reachable_start_keeps_the_grasp_points_and_widens_the_clearance():
    s = circle10(1, "arms.initial_joints.reachable=true")
    paper = initial_joints_rad(s)
    start = reachable_start(s, paper)
    flange_paper, _ = flange_kinematics(paper)
    flange_start, _ = flange_kinematics(start.joints_rad)
    assert np.abs(flange_start - flange_paper).max() < 1e-9
    lo, hi = joint_box(s)
    assert np.all((start.joints_rad >= lo) & (start.joints_rad <= hi))
    np.testing.assert_array_equal(start_joints_rad(s), start.joints_rad)
    # the paper's start is one of the candidates, so the chosen one is at least as clear
    paper_arms = check_reach(circle10(1)).arms
    assert np.all(start.speed_clearance_m_s >= [a.speed_clearance_m_s for a in paper_arms])
    assert np.mean(start.speed_clearance_m_s) > np.mean([a.speed_clearance_m_s for a in paper_arms])
    # what validate reports for the new start is what the search measured
    arms = check_reach(s).arms
    np.testing.assert_allclose([a.margin_rad for a in arms], start.margin_rad, atol=1e-9)
    np.testing.assert_allclose(
        [a.speed_clearance_m_s for a in arms], start.speed_clearance_m_s, atol=1e-9
    )


def test_reachable_start_runs_without_an_infeasible_period():
    s = circle10(1, "arms.initial_joints.reachable=true")
    rollout = run_scenario(s, write=False).rollout
    np.testing.assert_array_equal(rollout.series["q"][0], start_joints_rad(s))
    assert not rollout.series["infeasible"].any()


def test_an_arm_no_start_can_serve_is_drawn_again_and_said_at_load(capsys):
    """Seed 0, arm 10: the target leaves the reach of every configuration on its grasp
    point, so its initial joints are drawn again (a new grasp point), and validate says so."""
    args = ["validate", str(CIRCLE10), "--set", "seed=0", "--set"]
    assert main([*args, "arms.initial_joints.reachable=true"]) == 0
    lines = [w for w in capsys.readouterr().err.splitlines() if "initial_joints.reachable" in w]
    assert len(lines) == 1 and "arm 10: no start on its drawn grasp point" in lines[0]
    s = circle10(0, "arms.initial_joints.reachable=true")
    paper, start = initial_joints_rad(s), start_joints_rad(s)
    moved = np.flatnonzero(
        np.abs(flange_kinematics(start)[0] - flange_kinematics(paper)[0]).max(1) > 1e-9
    )
    assert moved.tolist() == [9]  # only arm 10's grasp point moved
    assert all(not a.windows_s for a in check_reach(s).arms)


def test_a_speed_marginal_arm_is_drawn_again_and_its_qp_stays_feasible():
    """Seed 95, arm 1: every start on its grasp point follows the path, but the best keeps
    only 0.9 mm/s between v_d and the edge of (12c), and the controller's own redundancy
    resolution (which departs from the IK path) made the QP infeasible for 324 periods at
    4.79 to 5.11 s. Redrawn, every arm keeps MARGINAL_CLEARANCE of the peak speed, only arm
    1's grasp point moved, and the run stays feasible through that time."""
    s = circle10(95, "arms.initial_joints.reachable=true", "controller.redundancy=centring",
                 "controller.infeasible=least_squares", "duration=5.5")  # fmt: skip
    paper, start = initial_joints_rad(s), reachable_start(s, initial_joints_rad(s))
    assert start.speed_clearance_m_s.min() >= MARGINAL_CLEARANCE * peak_speed_m_s(s)
    moved = np.flatnonzero(
        np.abs(flange_kinematics(start.joints_rad)[0] - flange_kinematics(paper)[0]).max(1) > 1e-9
    )
    assert moved.tolist() == [0]
    assert any("arm 1: no start on its drawn grasp point" in w for w in start.warnings)
    assert not run_scenario(s, write=False).rollout.series["infeasible"].any()


@pytest.mark.slow
def test_a_redrawn_start_runs_seed_0_without_an_infeasible_period():
    """The paper's start of seed 0 is infeasible from 2.955 s (arm 10); the reachable start
    is not, and tracks within the paper's 1e-4 m."""
    s = circle10(0, "arms.initial_joints.reachable=true")
    metrics = run_scenario(s, write=False).metrics
    assert metrics["infeasible_steps"] == 0
    assert metrics["tracking_error_max_m"] < 1e-4


def test_validate_prints_the_report_and_strict_is_one_error_line(capsys):
    assert main(["validate", str(CIRCLE10), "--set", "seed=0"]) == 0
    out = capsys.readouterr().out
    assert "reachability: arm 10: target out of reach 3.6" in out
    assert out.count("reachability: arm") == 10
    assert main(["validate", str(CIRCLE10), "--set", "seed=0", "--strict"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("error: arms.initial_joints: got 'arm 10 out of reach")
    assert captured.err.count("\n") == 1


def test_run_strict_refuses_and_leaves_no_folder(tmp_path, capsys):
    args = ["run", str(CIRCLE10), "--set", "seed=0", "--set", f"output.dir={tmp_path}"]
    assert main([*args, "--strict"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not any(tmp_path.iterdir())
