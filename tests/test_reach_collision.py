"""The clearance part of the reachability check against MuJoCo's own distance queries."""

from __future__ import annotations

import mujoco
import numpy as np

from iiwa_coop.config import initial_joints_rad, load_scenario
from iiwa_coop.run.reach import (
    TeamClearance,
    check_reach,
    controller_centring,
    flange_targets,
    joint_box,
    track_path,
)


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
