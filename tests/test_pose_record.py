"""Recorded orientations: the flanges' quaternions against scipy's rotations."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from iiwa_coop.config import load_scenario
from iiwa_coop.scene import rotations_to_quats_into
from iiwa_coop.sim import simulate
from tests.conftest import SCENARIOS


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
