"""The clearance part of the reachability check against MuJoCo's own distance queries."""

from __future__ import annotations

import mujoco
import numpy as np

from iiwa_coop.config import initial_joints_rad, load_scenario
from iiwa_coop.run.reach import (
    MARGINAL_CLEARANCE,
    TeamClearance,
    _redrawn_start,
    check_reach,
    clear_caches,
    controller_centring,
    flange_targets,
    joint_box,
    peak_speed_m_s,
    reachable_start,
    sample_times_s,
    track_path,
)
from iiwa_coop.world.arm import flange_poses


def _scenario(name: str, *overrides: str):
    return load_scenario(f"scenarios/{name}.yaml", ["output.video=false", *overrides])[0]


def test_validate_finds_the_crowded_pair_and_its_distance_is_mujocos():
    """crowded8 without avoidance: its run drives arm 3's link 5 into arm 4's link 3 (38 mm
    deep near t = 5.7 s, the scenario's header); the check finds that pair, and its distance
    is mj_geomDistance's on the two geoms at the posed team."""
    s = _scenario("crowded8", "controller.avoidance=null")
    report = check_reach(s)
    first = report.encounters[0]
    assert first.arms == (3, 4) and first.links == ("arm3/link5", "arm4/link3")
    assert first.dist_m < -0.02 and 5.0 < first.at_s < 6.0
    assert any("arm 3 and arm 4" in line for line in report.clearance_lines())
    # the same state posed by hand: tracked joints at the closest sample, payload at r_d
    q0, times = initial_joints_rad(s), report.times_s
    lo, hi = joint_box(s)
    path, _ = track_path(q0, flange_targets(s, q0, times), lo, hi,
                         centring=controller_centring(s, times))  # fmt: skip
    team = TeamClearance(s, q0, times)
    k = int(np.argmin(np.abs(times - first.at_s)))
    model, data = team.probe.model, mujoco.MjData(team.probe.model)
    data.qpos[:] = model.key_qpos[0]
    data.qpos[:3] += s.trajectory.build().displacement(times[k])
    data.qpos[7:] = path[:, k].ravel()
    mujoco.mj_kinematics(model, data)
    bodies = [model.body(name).id for name in first.links]
    least = min(
        mujoco.mj_geomDistance(model, data, g1, g2, 0.05, None)
        for g1 in np.flatnonzero(model.geom_bodyid == bodies[0])
        for g2 in np.flatnonzero(model.geom_bodyid == bodies[1])
    )
    assert abs(least - first.dist_m) < 1e-9


def test_validate_finds_no_pair_on_circle10():
    report = check_reach(_scenario("circle10", "mode=kinematic"))
    assert report.encounters == ()
    assert report.clearance_lines()[0].startswith("clearance: no two arms")


def _reachable(seed: int, *overrides: str):
    return _scenario(
        "circle10", "mode=kinematic", f"seed={seed}", "arms.initial_joints.reachable=true",
        "controller.redundancy=centring", "controller.infeasible=least_squares", *overrides,
    )  # fmt: skip


def test_the_team_step_parts_the_arms_seed_1_drove_into_each_other():
    """circle10 seed 1 from the speed-clearance choice alone: arms 4 and 5 start 14.0 mm
    inside each other (its run measured arm_clearance_min_m = -13.99 mm at t = 0). After
    the team step, along the whole path (every validate sample, MuJoCo's distance) no two
    arms come within the safety distance; the arms it could not clear of the payload's rim
    are the ones warned about, with the distance the probe measures."""
    s = _reachable(1)
    times = sample_times_s(s)
    first = _redrawn_start(s, initial_joints_rad(s))
    team = TeamClearance(s, first.joints_rad, times)
    before, _, _, _ = team.sweep(first.pool.paths(first.pool.chosen))
    assert before.min() < -0.013  # the pair the run measured
    start = reachable_start(s, initial_joints_rad(s))
    paths = start.pool.paths(start.pool.chosen)
    arm_arm, _, _, _ = team.sweep(paths)
    assert arm_arm.min() >= s.physics.safety_distance
    least = team.per_arm_m(paths)
    warned = [w for w in start.warnings if "keeps 10 mm" in w]
    assert len(warned) == int((least < s.physics.safety_distance).sum()) > 0
    for i in np.flatnonzero(least < s.physics.safety_distance):
        assert any(f"arm {i + 1}: " in w and f"best {1e3 * least[i]:.1f} mm" in w for w in warned)
    # the chosen starts still follow the path with a speed clearance of at least 5 %
    assert np.all(start.speed_clearance_m_s >= MARGINAL_CLEARANCE * peak_speed_m_s(s) - 1e-12)
    np.testing.assert_allclose(flange_poses(start.joints_rad)[0],
                               flange_poses(first.joints_rad)[0], atol=1e-9)  # fmt: skip


def test_one_arm_sweep_equals_the_team_probe():
    """The start search's one-arm sweep (bounding spheres, then mj_geomDistance) reads what
    the whole team's probe (mj_collision, then mj_geomDistance) reads, arm by arm."""
    s = _reachable(1)
    start = reachable_start(s, initial_joints_rad(s))
    times = sample_times_s(s)
    team = TeamClearance(s, start.joints_rad, times)
    paths, every = start.pool.paths(start.pool.chosen), np.arange(0, len(times), 2)
    least = team.per_arm_m(paths, every)
    for i in range(len(paths)):
        swept = team.arm_distances_m(i, paths[i][None], paths, every, -np.inf)
        assert abs(swept.min() - least[i]) < 1e-12


def test_the_reachable_start_is_repeatable():
    s = _reachable(1)
    first = reachable_start(s, initial_joints_rad(s))
    clear_caches()
    again = reachable_start(s, initial_joints_rad(s))
    np.testing.assert_array_equal(first.joints_rad, again.joints_rad)
    assert first.warnings == again.warnings


def test_validate_does_not_predict_clearance_under_the_pose_task():
    """tray6 (controller.task: pose): the position-task paths the check tracks are not the
    pose task's, whose run keeps 21.6 mm; validate says so instead of naming pairs."""
    report = check_reach(_scenario("tray6", "mode=kinematic"))
    assert report.encounters == ()
    assert report.clearance_lines()[0].startswith("clearance: not predicted under")
    assert not [w for w in report.warnings() if w.startswith("clearance:")]
