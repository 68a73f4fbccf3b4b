"""Recorded orientations (the flanges' quaternions against scipy's rotations) and how the
video shows them (the payload's frame and the desired one)."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from iiwa_coop.config import load_scenario, parse_scenario
from iiwa_coop.results.metrics import flange_fit_pose, payload_world_pose, stretch
from iiwa_coop.results.render import decorate, geom_owners, set_replay_state
from iiwa_coop.results.replay import build_replay
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.sensor import FlangeFit, rotations_to_quats_into
from tests.conftest import SCENARIOS, load_raw


def _random_rotations() -> Rotation:
    """1000 rotations: uniform, and angles near 0 and near pi (w near 0) about random axes."""
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, 1e-6, 200), np.pi - rng.uniform(0, 1e-6, 200)])
    special = Rotation.from_rotvec(axes * angles[:, None])
    return Rotation.concatenate([Rotation.random(600, random_state=3), special])


def test_rotation_matrices_to_quaternions_match_scipy():
    rot = _random_rotations()
    xmat = rot.as_matrix().reshape(-1, 9)
    out = np.empty((len(xmat), 4))
    rotations_to_quats_into(xmat, np.arange(len(xmat)), out)
    expected = np.roll(rot.as_quat(), 1, axis=1)  # scipy's x y z w to w x y z
    expected *= np.where(expected[:, :1] < 0, -1.0, 1.0)
    assert np.all(out[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-15)
    # near pi, q and -q both have w ~ 0: compare the rotations, not the signs
    same = np.abs(np.einsum("ij,ij->i", out, expected))
    np.testing.assert_allclose(same, 1.0, atol=1e-12)
    back = Rotation.from_quat(np.roll(out, -1, axis=1)).as_matrix()
    np.testing.assert_allclose(back, rot.as_matrix(), atol=1e-12)


def test_the_recorded_flange_quaternions_are_the_flange_sites_orientations():
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", ["duration=0.02", "output.video=false"])
    rollout = simulate(s)
    quat = rollout.series["ee_quat"]
    assert quat.shape == (20, 10, 4)
    scene = rollout.scene
    data = scene.make_data()  # row 0 is the home pose
    expected = Rotation.from_matrix(data.site_xmat[scene.flange_site_ids].reshape(-1, 3, 3))
    got = Rotation.from_quat(np.roll(quat[0], -1, axis=1))
    np.testing.assert_allclose((got.inv() * expected).magnitude(), 0.0, atol=1e-12)


def _tilting_tray(mode: str, duration_s: float = 1.0):
    raw = copy.deepcopy(load_raw("circle10"))
    raw |= {"duration": duration_s, "mode": mode}
    raw["arms"] = {**raw["arms"], "count": 6}
    raw["payload"] = {"mass": 2.0, "grasp": "rigid", "shape": "box", "size": [0.6, 0.4, 0.02]}
    raw["topology"] = {"edges": [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]], "leaders": [1]}
    raw["trajectory"]["orientation"] = {"type": "oscillate", "axis": [1, 0, 0], "amplitude": 0.2}
    raw["output"] = {"video": False, "plots": False}
    s, _ = parse_scenario(raw)
    return simulate(s)


def test_kinematic_replay_moves_the_payload_with_the_flanges_rigid_motion():
    """Kinematic mode: the replayed payload puts its grasp sites on the flanges, to the
    formation's own non-rigidity (the arms turn their flanges as they like under position
    control, but keep the grasp points' distances within the stretch)."""
    rollout = _tilting_tray("kinematic")
    scene, series = rollout.scene, rollout.series
    pos, quat = payload_world_pose(rollout, scene)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    data = mujoco.MjData(scene.model)
    spread = stretch(series).max()
    for row in (0, len(pos) // 2, len(pos) - 1):
        set_replay_state(scene, scene.model, data, series["q"][row], pos[row], quat[row])
        gap = data.site_xpos[scene.grasp_site_ids] - series["ee_pos"][row]
        assert np.abs(gap).max() < (1e-12 if row == 0 else 2.0 * spread + 1e-9)


def test_the_loops_flange_fit_is_the_recorded_runs_fit():
    """The kinematic loop's payload pose of one state (FlangeFit, for the damper rows
    against the payload) is the batch fit of the replay and the clearance
    (flange_fit_pose), to round-off: 200 flange sets moved by scipy's random rotations
    and a random shift, with 0.1 mm of non-rigid noise, each against a random home pose."""
    rng = np.random.default_rng(7)
    turns, homes = Rotation.random(200, random_state=8), Rotation.random(200, random_state=9)
    worst = 0.0
    for k in range(200):
        ee0 = rng.standard_normal((10, 3))
        ee = turns[k].apply(ee0) + rng.standard_normal(3) + 1e-4 * rng.standard_normal((10, 3))
        home = np.concatenate([rng.standard_normal(3), np.roll(homes[k].as_quat(), 1)])
        pos, quat = flange_fit_pose(ee0, ee[None], home)
        out = np.empty(7)
        FlangeFit(ee0, home).pose_into(ee, out)
        same_sign = np.sign(out[3:] @ quat[0])  # q and -q are one rotation
        worst = max(
            worst, np.abs(out[:3] - pos[0]).max(), np.abs(same_sign * out[3:] - quat[0]).max()
        )
    assert worst < 1e-12  # measured 1.8e-15


def test_the_video_draws_the_payload_frame_and_the_desired_one():
    rollout = _tilting_tray("physics", 0.5)
    replay = build_replay(rollout, rollout.scene, 10.0)
    start = Rotation.from_quat(np.roll(rollout.series["payload_quat"][0], -1))
    t = replay.t_s
    tilt = Rotation.from_rotvec(0.2 * np.sin(2 * np.pi * t / 10.0)[:, None] * [1.0, 0, 0])
    np.testing.assert_allclose(replay.desired_rot, (tilt * start).as_matrix(), atol=1e-12)
    scn = mujoco.MjvScene(rollout.scene.model, maxgeom=2000)
    decorate(scn, replay, len(t) - 1, geom_owners(rollout.scene))
    arrows = [
        scn.geoms[k] for k in range(scn.ngeom) if scn.geoms[k].type == mujoco.mjtGeom.mjGEOM_ARROW
    ]
    assert len(arrows) == 6  # x, y, z of the desired frame, then of the payload's
    payload_rot = Rotation.from_quat(np.roll(replay.payload_quat[-1], -1)).as_matrix()
    for axis, arrow in enumerate(arrows[3:]):
        np.testing.assert_allclose(arrow.pos, replay.payload_pos[-1], atol=1e-6)
        along = arrow.mat.reshape(3, 3)[:, 2]  # an arrow points along its z axis
        np.testing.assert_allclose(along, payload_rot[:, axis], atol=1e-6)
