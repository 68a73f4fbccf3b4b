"""A box tray as the payload: its inertia, grasp points on its rim, arms placed around it."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from iiwa_coop.config import parse_scenario
from iiwa_coop.errors import ConfigError
from iiwa_coop.world.scene import SceneConfig, build_scene, rim_points
from tests.conftest import load_raw

TRAY_M = (0.6, 0.4, 0.02)


def _tray_scene(n_arms: int = 6, jitter_m: float = 0.0, **kwargs):
    q0 = 1.0 + 0.1 * np.random.default_rng(n_arms).standard_normal((n_arms, 7))
    config = SceneConfig(
        arm_count=n_arms, initial_joints_rad=q0, payload_shape="box", payload_size_m=TRAY_M,
        placement_jitter_m=jitter_m, **kwargs,
    )  # fmt: skip
    return build_scene(config)


def test_rim_points_of_six_arms_on_a_tray():
    """Equal arc length (2 m / 6) from the middle of the +x side: one arm on each short
    side, two on each long side, symmetric."""
    points, normals = rim_points(TRAY_M, 6)
    third = 0.5 / 3.0
    expected = [[0.3, 0.0], [third, 0.2], [-third, 0.2], [-0.3, 0.0], [-third, -0.2], [third, -0.2]]
    np.testing.assert_allclose(points, expected, atol=1e-15)
    np.testing.assert_allclose(normals, [[1, 0], [0, 1], [0, 1], [-1, 0], [0, -1], [0, -1]])


def test_a_rim_point_on_a_corner_faces_the_diagonal():
    points, normals = rim_points((0.4, 0.4, 0.02), 8)
    np.testing.assert_allclose(points[1], [0.2, 0.2], atol=1e-15)
    np.testing.assert_allclose(normals[1], [np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)


def test_the_tray_has_its_mass_and_the_inertia_of_a_box():
    scene = _tray_scene(payload_mass_kg=3.0)
    model, body = scene.model, scene.payload_body_id
    x, y, z = TRAY_M
    expected = 3.0 / 12.0 * np.array([y**2 + z**2, x**2 + z**2, x**2 + y**2])
    assert model.body_mass[body] == pytest.approx(3.0, rel=1e-12)
    np.testing.assert_allclose(model.body_inertia[body], expected, rtol=1e-9)
    np.testing.assert_allclose(model.body_ipos[body], 0.0, atol=1e-15)
    assert scene.load_share_n == pytest.approx(3.0 * 9.81 / 6, rel=1e-12)


@pytest.mark.parametrize("jitter_m", [0.0, 0.03])
def test_grasps_are_on_the_rim_and_the_welds_hold_at_the_start(jitter_m):
    scene = _tray_scene(jitter_m=jitter_m, grasp="rigid")
    data = scene.make_data()
    local = scene.grasp_local_m
    a, b = TRAY_M[0] / 2, TRAY_M[1] / 2
    on_rim = np.isclose(np.abs(local[:, 0]), a, atol=1e-12) | np.isclose(
        np.abs(local[:, 1]), b, atol=1e-12
    )
    assert on_rim.all()
    assert np.all(np.abs(local[:, :2]) <= [a + 1e-12, b + 1e-12])
    np.testing.assert_allclose(local[:, 2], 0.0, atol=1e-12)  # at the mid-plane
    assert scene.weld_violation_m(data).max() < 1e-12
    for flange, grasp in zip(scene.flange_site_ids, scene.grasp_site_ids, strict=True):
        np.testing.assert_allclose(data.site_xmat[flange], data.site_xmat[grasp], atol=1e-12)
    if jitter_m:
        exact = _tray_scene(grasp="rigid").grasp_local_m
        moved = np.linalg.norm(local - exact, axis=1)
        assert moved.max() <= jitter_m + 1e-12 and moved.max() > 0.2 * jitter_m


def test_arms_reach_in_across_the_rim_from_pedestals_of_their_own_height():
    scene = _tray_scene()
    model, data = scene.model, scene.make_data()
    _, normals = rim_points(TRAY_M, 6)
    for i in range(6):
        base = data.xpos[model.body(f"arm{i + 1}/link0").id]
        reach = scene.flange_positions(data)[i, :2] - base[:2]
        np.testing.assert_allclose(reach / np.linalg.norm(reach), -normals[i], atol=1e-12)
        pedestal = model.geom(f"pedestal{i + 1}")
        assert pedestal.pos[2] + pedestal.size[1] == pytest.approx(base[2], abs=1e-12)
        assert base[2] > 0.05
    centre = data.xpos[scene.payload_body_id]
    np.testing.assert_allclose(centre[:2], 0.0, atol=1e-15)
    np.testing.assert_allclose(scene.flange_positions(data)[:, 2], centre[2], atol=1e-12)


def test_the_tray_scene_round_trips_through_xml(tmp_path):
    scene = _tray_scene(grasp="rigid")
    model = mujoco.MjModel.from_xml_path(str(scene.write_xml(tmp_path / "tray.xml")))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    gap = data.site_xpos[scene.flange_site_ids] - data.site_xpos[scene.grasp_site_ids]
    assert np.abs(gap).max() < 1e-12
    assert model.body_mass[scene.payload_body_id] == pytest.approx(2.0, rel=1e-12)


def _raw_tray(**payload) -> dict:
    raw = copy.deepcopy(load_raw("circle10"))
    raw["arms"] = {**raw["arms"], "count": 4}
    raw["topology"] = {"edges": [[1, 2], [2, 3], [3, 4], [4, 1]], "leaders": [1]}
    raw["payload"] = payload
    return raw


@pytest.mark.parametrize(
    ("payload", "key"),
    [
        ({"shape": "box"}, "payload.size"),
        ({"shape": "hub", "size": [0.6, 0.4, 0.02]}, "payload.size"),
    ],
)
def test_a_box_needs_a_size_and_a_hub_has_none(payload, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_scenario(_raw_tray(**payload))


def test_a_box_size_is_three_positive_lengths():
    for bad in ([0.6, 0.4], [0.6, 0.4, 0.0], [0.6, 0.4, "0.02"]):
        with pytest.raises(ConfigError, match=r"payload\.size"):
            parse_scenario(_raw_tray(shape="box", size=bad))


def test_the_tray_scenario_builds_its_box():
    from iiwa_coop.run.assemble import build_scene_checked

    s, warnings = parse_scenario(_raw_tray(shape="box", size=list(TRAY_M), grasp="rigid"))
    assert warnings == []
    scene = build_scene_checked(s)
    assert scene.model.geom("payload/box").size.tolist() == pytest.approx([0.3, 0.2, 0.01])
    assert scene.config.grasp == "rigid"
