"""The clearance part of the reachability check against MuJoCo's own distance queries."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from iiwa_coop.config import initial_joints_rad, load_scenario
from iiwa_coop.run.assemble import scene_config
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
    team_scene,
    track_path,
)
from iiwa_coop.world.arm import flange_poses
from iiwa_coop.world.clearance import Clearance
from iiwa_coop.world.scene import build_scene


def _scenario(name: str, *overrides: str):
    return load_scenario(f"scenarios/{name}.yaml", ["output.video=false", *overrides])[0]


def test_validate_finds_the_crowded_pair_and_its_distance_is_mujocos():
    """crowded8 without avoidance: its run drives arm 3's link 5 into arm 4's link 3 (38 mm
    deep near t = 5.7 s, the scenario's header); the check finds that pair, and its distance
    is mj_geomDistance's on the two geoms at the posed team."""
    s = _scenario("crowded8", "controller.avoidance=null")
    report = check_reach(s)
    first = report.encounters[0]
    assert (first.arm, first.other) == (3, "arm 4")
    assert first.links == ("arm3/link5", "arm4/link3")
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


def test_with_avoidance_the_lines_say_the_paths_are_without_it():
    """crowded8 as shipped (avoidance on): the same pairs on the same paths, each line (of
    validate and of the run's load-time warnings) saying that the paths are the scheme's
    without avoidance; without it, none does."""
    on, off = (
        check_reach(_scenario("crowded8", *sets)) for sets in ([], ["controller.avoidance=null"])
    )
    assert on.encounters == off.encounters and on.encounters
    suffix = ", on the paths without avoidance (controller.avoidance is on)"
    clearance = [line for line in on.warnings() if line.startswith("clearance:")]
    for lines in (on.clearance_lines(), clearance):
        assert len(lines) == len(on.encounters) and all(line.endswith(suffix) for line in lines)
    assert not any(suffix in line for line in off.clearance_lines() + off.warnings())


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
    before = team.sweep(first.pool.paths(first.pool.chosen)).arm_arm_m
    assert before.min() < -0.013  # the pair the run measured
    start = reachable_start(s, initial_joints_rad(s))
    paths = start.pool.paths(start.pool.chosen)
    assert team.sweep(paths).arm_arm_m.min() >= s.physics.safety_distance
    least = team.per_arm_m(paths)
    warned = [w for w in start.warnings if "keeps 10 mm" in w]
    assert len(warned) == int((least < s.physics.safety_distance).sum()) > 0
    for i in np.flatnonzero(least < s.physics.safety_distance):
        assert any(f"arm {i + 1}: " in w and f"best {1e3 * least[i]:.1f} mm" in w for w in warned)
    # the chosen starts still follow the path with a speed clearance of at least 5 %
    assert np.all(start.speed_clearance_m_s >= MARGINAL_CLEARANCE * peak_speed_m_s(s) - 1e-12)
    np.testing.assert_allclose(flange_poses(start.joints_rad)[0],
                               flange_poses(first.joints_rad)[0], atol=1e-9)  # fmt: skip


@pytest.mark.parametrize("seed", [1, 2])
def test_one_arm_sweep_equals_the_team_probe(seed):
    """The start search's one-arm sweep (bounding spheres, then mj_geomDistance) reads what
    the whole team's probe (mj_collision, then mj_geomDistance) reads, arm by arm and
    sample by sample: to the other arms, to the payload and to the pedestals. Seed 2 from
    the speed-clearance choice alone, whose arm 5 starts inside its pedestal."""
    s = _reachable(seed)
    start = _redrawn_start(s, initial_joints_rad(s))
    times = sample_times_s(s)
    team = TeamClearance(s, start.joints_rad, times)
    paths, every = start.pool.paths(start.pool.chosen), np.arange(0, len(times), 2)
    probe = team.sweep(paths, every)
    assert (probe.arm_pedestal_m < team.probe.horizon_m).any()  # pedestals within reading
    pairs = team.probe.arm_pairs
    for i in range(len(paths)):
        swept = team.arm_distances_m(i, paths[i][None], paths, every, -np.inf)[0]
        arm_arm = probe.arm_arm_m[:, (pairs == i).any(axis=1)].min(axis=1)
        want = np.column_stack([arm_arm, probe.arm_payload_m[:, i], probe.arm_pedestal_m[:, i]])
        np.testing.assert_allclose(swept, want, rtol=0, atol=1e-12)


def test_validate_names_an_arm_inside_its_pedestal():
    """circle10 seed 2 from the speed-clearance choice alone: arm 5's link 3 starts inside
    pedestal 5 (-15.1 mm); validate names the pedestal, at MuJoCo's distance of the posed
    team at t = 0."""
    s = _reachable(2)
    first = _redrawn_start(s, initial_joints_rad(s))
    report = check_reach(s, first.joints_rad)
    hit = next(e for e in report.encounters if e.other == "pedestal 5")
    assert (hit.arm, hit.links, hit.from_s, hit.at_s) == (5, ("arm5/link3", "pedestal5"), 0, 0)
    assert hit.dist_m < -0.01
    assert "clearance: arm 5 and pedestal 5 come within 10 mm from 0.00 s" in "\n".join(
        report.clearance_lines()
    )
    scene = team_scene(s, first.joints_rad)
    probe = Clearance(scene)
    probe.measure(scene.make_data().qpos)
    assert abs(probe.arm_pedestal_m[4] - hit.dist_m) < 1e-9


@pytest.mark.parametrize("seed", [2, 3])
def test_the_reachable_start_keeps_the_arms_off_their_pedestals(seed):
    """circle10 seeds 2 and 3: before the team step counted the pedestals, the reachable
    start put an arm's link 3 into its own pedestal at t = 0 (the runs' summary.json
    arm_pedestal_clearance_min_m: seed 2 arm 5, -23.9 mm; seed 3 arm 10, -36.2 mm). Now,
    in the run's own scene at the start joints, MuJoCo's distance of every arm to every
    pedestal is at least the safety distance, and validate finds no arm near a pedestal
    along the path."""
    s = _reachable(seed)
    scene = build_scene(scene_config(s))
    probe = Clearance(scene)
    probe.measure(scene.make_data().qpos)
    assert probe.arm_pedestal_m.min() >= s.physics.safety_distance
    assert not [e for e in check_reach(s).encounters if e.other.startswith("pedestal")]


@pytest.mark.parametrize("seed", [103, 106])
def test_the_reachable_start_starts_clear_of_the_payload(seed):
    """circle10 seeds 103 and 106: before the team step scored the start itself, the
    reachable start put a wrist into the payload at t = 0 (the runs' summary.json with
    avoidance on: seed 103 arm 9 link 5, -2.2 mm; seed 106 arm 10 link 5, -0.7 mm), which
    no damper can undo before the bodies have met. Now, in the run's own scene at the start
    joints, MuJoCo's distance of every arm to the payload, to the other arms and to the
    pedestals is at least the safety distance."""
    s = _reachable(seed)
    scene = build_scene(scene_config(s))
    probe = Clearance(scene)
    probe.measure(scene.make_data().qpos)
    least_m = min(probe.arm_payload_m.min(), probe.arm_arm_m.min(), probe.arm_pedestal_m.min())
    assert least_m >= s.physics.safety_distance  # measured 23.4 mm (103), 30.7 mm (106)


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
