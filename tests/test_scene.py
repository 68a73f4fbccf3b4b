"""The N-arm scene: names, welds satisfied at t = 0, clean stepping, holding, Jacobians, XML."""

from __future__ import annotations

from typing import get_args

import mujoco
import numpy as np
import pytest

from iiwa_coop.config.schema import Payload
from iiwa_coop.errors import ConfigError
from iiwa_coop.world.scene import (
    ENVIRONMENT_XML_PATH,
    PEDESTAL_RADIUS_M,
    Grasp,
    PayloadShape,
    Scene,
    SceneConfig,
    build_scene,
)

ARM_COUNTS = (2, 10, 50)

# Table 1 of the paper, standard DH: T_i = Rz(theta_i) Tz(d_i) Rx(alpha_i) (a = 0).
DH_D_M = (0.34, 0.0, 0.4, 0.0, 0.4, 0.0, 0.126)
DH_ALPHA_RAD = (np.pi / 2,) * 6 + (0.0,)


def dh_flange_pose(q: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    for theta, d, alpha in zip(q, DH_D_M, DH_ALPHA_RAD, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        pose = pose @ np.array(
            [[ct, -st * ca, st * sa, 0], [st, ct * ca, -ct * sa, 0], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    return pose


def paper_initial_joints(arm_count: int, seed: int = 0) -> np.ndarray:
    """The paper's initial joints: 1 + 0.1 randn for every joint."""
    return 1.0 + 0.1 * np.random.default_rng(seed).standard_normal((arm_count, 7))


def make_scene(arm_count: int, **kwargs) -> Scene:
    return build_scene(
        SceneConfig(
            arm_count=arm_count, initial_joints_rad=paper_initial_joints(arm_count), **kwargs
        )
    )


@pytest.fixture(scope="module", params=ARM_COUNTS, ids=lambda n: f"N{n}")
def scene(request) -> Scene:
    return make_scene(request.param)


def relative_angle_rad(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    cos = (np.trace(rot_a.T @ rot_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_names_and_sizes(scene):
    model, n = scene.model, scene.n_arms
    assert model.nu == 2 * 7 * n  # a velocity servo and a load motor per joint
    assert model.neq == n
    assert model.nq == 7 * n + 7
    for i in range(1, n + 1):
        assert model.site(f"arm{i}/attachment_site").id == scene.flange_site_ids[i - 1]
        assert model.body(f"arm{i}/link7").id == model.site_bodyid[scene.flange_site_ids[i - 1]]
        for k in range(1, 8):
            joint = model.joint(f"arm{i}/joint{k}")
            assert joint.qposadr[0] == scene.qpos_adr[i - 1, k - 1]
            assert joint.dofadr[0] == scene.dof_adr[i - 1, k - 1]
            actuator = model.actuator(f"arm{i}/actuator{k}")
            assert actuator.id == scene.actuator_ids[i - 1, k - 1]
            assert actuator.trnid[0] == joint.id
            load = model.actuator(f"arm{i}/load{k}")
            assert load.id == scene.load_actuator_ids[i - 1, k - 1] == 7 * n + actuator.id
            assert load.trnid[0] == joint.id
    names = [model.body(b).name for b in range(model.nbody)]
    assert not any(name.startswith(("arm0/", f"arm{n + 1}/")) for name in names)
    assert model.jnt_type[model.body_jntadr[scene.payload_body_id]] == mujoco.mjtJoint.mjJNT_FREE
    assert model.body_jntadr[scene.payload_body_id] >= 0
    assert scene.qpos_adr.flags.writeable is False


def test_welds_hold_at_start(scene):
    data = scene.make_data()
    assert scene.weld_violation_m(data).max() <= 1e-9
    for flange, grasp in zip(scene.flange_site_ids, scene.grasp_site_ids, strict=True):
        rot_f = data.site_xmat[flange].reshape(3, 3)
        rot_g = data.site_xmat[grasp].reshape(3, 3)
        assert np.abs(rot_f - rot_g).max() <= 1e-9
    np.testing.assert_array_equal(data.qpos[scene.qpos_adr], scene.config.initial_joints_rad)
    eq = scene.model
    assert np.all(eq.eq_type[scene.weld_ids] == mujoco.mjtEq.mjEQ_WELD)
    assert np.all(eq.eq_objtype[scene.weld_ids] == mujoco.mjtObj.mjOBJ_SITE)
    np.testing.assert_array_equal(eq.eq_obj1id[scene.weld_ids], scene.flange_site_ids)
    np.testing.assert_array_equal(eq.eq_obj2id[scene.weld_ids], scene.grasp_site_ids)
    np.testing.assert_allclose(eq.eq_solref[scene.weld_ids], [[0.004, 1.0]] * scene.n_arms)
    np.testing.assert_allclose(
        eq.eq_solimp[scene.weld_ids, :3], [[0.99, 0.999, 0.001]] * scene.n_arms
    )


def test_hundred_arms_build_with_welds_held():
    scene = make_scene(100)
    assert scene.weld_violation_m(scene.make_data()).max() <= 1e-9


def test_flanges_in_world_equal_dh_chain_after_base_pose(scene):
    """Kinematic mode: new joints, flange = (base link0 pose) * DH chain, the test's own FK."""
    data = scene.make_data()
    q = paper_initial_joints(scene.n_arms, seed=7)
    scene.set_arm_joints(data, q)
    positions = scene.flange_positions(data)
    for i in range(scene.n_arms):
        link0 = scene.model.body(f"arm{i + 1}/link0").id
        pose = dh_flange_pose(q[i])
        base_rot = data.xmat[link0].reshape(3, 3)
        expected = data.xpos[link0] + base_rot @ pose[:3, 3]
        assert np.abs(positions[i] - expected).max() < 1e-9
        flange_rot = data.site_xmat[scene.flange_site_ids[i]].reshape(3, 3)
        assert np.abs(flange_rot - base_rot @ pose[:3, :3]).max() < 1e-9


def test_random_small_velocity_targets_step_cleanly(scene):
    model, data = scene.model, scene.make_data()
    rng = np.random.default_rng(3)
    worst_violation_m = 0.0
    for _ in range(10):  # 1 s, a new target every 0.1 s
        data.ctrl[scene.actuator_ids] = rng.uniform(-0.1, 0.1, size=(scene.n_arms, 7))
        for _ in range(100):
            mujoco.mj_step(model, data)
        worst_violation_m = max(worst_violation_m, scene.weld_violation_m(data).max())
    assert np.all(data.warning.number == 0), data.warning.number
    assert np.all(np.isfinite(data.qpos))
    assert worst_violation_m < 1e-4


def test_zero_velocity_holds_formation_and_payload():
    """The payload weighs 2 kg; the home key's load torques hold it up."""
    scene = make_scene(10)
    model, data = scene.model, scene.make_data()

    def pairwise(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)

    start = pairwise(scene.flange_positions(data))
    payload_start = data.xpos[scene.payload_body_id].copy()
    stretch_m = 0.0
    for _ in range(200):  # 2 s
        for _ in range(10):
            mujoco.mj_step(model, data)
        stretch_m = max(stretch_m, np.abs(pairwise(scene.flange_positions(data)) - start).max())
    assert stretch_m < 1e-4
    assert np.linalg.norm(data.xpos[scene.payload_body_id] - payload_start) < 1e-3
    assert np.all(data.warning.number == 0)


def test_flange_jacobians_match_finite_differences_and_jac_site():
    scene = make_scene(10)
    model, data = scene.model, scene.make_data()
    arm, step = 3, 1e-6
    jac = scene.flange_jacobians(data)
    assert jac.shape == (10, 3, 7)
    qpos0 = data.qpos.copy()
    fd = np.zeros((3, 7))
    for k, dof in enumerate(scene.dof_adr[arm]):
        ends = []
        for sign in (1.0, -1.0):
            qvel = np.zeros(model.nv)
            qvel[dof] = sign
            data.qpos[:] = qpos0
            mujoco.mj_integratePos(model, data.qpos, qvel, step)
            mujoco.mj_kinematics(model, data)
            ends.append(data.site_xpos[scene.flange_site_ids[arm]].copy())
        fd[:, k] = (ends[0] - ends[1]) / (2.0 * step)
    assert np.abs(jac[arm] - fd).max() < 1e-6

    data.qpos[:] = qpos0
    scene.set_arm_joints(data, paper_initial_joints(10, seed=5))
    out = np.empty((10, 3, 7))
    assert scene.flange_jacobians(data, out=out) is out
    full = np.zeros((3, model.nv))
    for i in range(10):
        mujoco.mj_jacSite(model, data, full, None, int(scene.flange_site_ids[i]))
        assert np.abs(out[i] - full[:, scene.dof_adr[i]]).max() < 1e-12
        others = np.setdiff1d(np.arange(model.nv), scene.dof_adr[i])
        assert np.all(full[:, others[others >= 6]] == 0)  # no other arm moves this flange


def test_rigid_grasp_holds_orientation_point_grasp_does_not():
    """Spin arm 1's wrist (joint 7, about the flange axis) at 0.1 rad/s for 0.5 s."""
    angle_rad = {}
    for grasp in ("point", "rigid"):
        scene = make_scene(2, grasp=grasp)
        assert np.all(scene.model.eq_data[scene.weld_ids, 10] == (grasp == "rigid"))
        model, data = scene.model, scene.make_data()
        data.ctrl[scene.actuator_ids[0, 6]] = 0.1
        for _ in range(500):
            mujoco.mj_step(model, data)
        angle_rad[grasp] = relative_angle_rad(
            data.site_xmat[scene.flange_site_ids[0]].reshape(3, 3),
            data.site_xmat[scene.grasp_site_ids[0]].reshape(3, 3),
        )
        assert scene.weld_violation_m(data).max() < 1e-5
    assert angle_rad["point"] == pytest.approx(0.05, rel=0.02)
    assert angle_rad["rigid"] < 0.05 * angle_rad["point"]


def test_weld_force_is_the_payload_constraint_force():
    """With gravity on the payload and only weld 1 active, the payload's translational
    constraint force is exactly weld 1's translational force; an inactive weld reads 0."""
    scene = make_scene(2, grasp="rigid")
    model, data = scene.model, scene.make_data()
    data.eq_active[scene.weld_ids[1]] = 0
    for _ in range(50):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    dof = model.jnt_dofadr[model.body_jntadr[scene.payload_body_id]]
    payload_force_n = np.linalg.norm(data.qfrc_constraint[dof : dof + 3])
    force = scene.weld_force_n(data)
    assert force[1] == 0.0
    assert payload_force_n > 1.0
    assert force[0] == pytest.approx(payload_force_n, rel=1e-9)


def test_written_xml_reloads_identically(tmp_path):
    scene = make_scene(10)
    path = scene.write_xml(tmp_path / "scene.xml")
    model = mujoco.MjModel.from_xml_path(str(path))
    assert (model.nq, model.nv, model.nu, model.neq) == (
        scene.model.nq,
        scene.model.nv,
        scene.model.nu,
        scene.model.neq,
    )
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(data.qpos, scene.make_data().qpos)
    np.testing.assert_allclose(data.ctrl, scene.make_data().ctrl, rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(model.jnt_actfrcrange, scene.model.jnt_actfrcrange)
    np.testing.assert_array_equal(model.jnt_actfrclimited, scene.model.jnt_actfrclimited)
    flange = [model.site(f"arm{i}/attachment_site").id for i in range(1, 11)]
    grasp = [model.site(f"payload/grasp{i}").id for i in range(1, 11)]
    assert np.linalg.norm(data.site_xpos[flange] - data.site_xpos[grasp], axis=1).max() <= 1e-9


def test_physics_options_and_contacts(scene):
    model = scene.model
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.timestep == 0.001
    arm_bodies = [b for b in range(model.nbody) if model.body(b).name.startswith("arm")]
    assert np.all(model.body_gravcomp[arm_bodies] == 1.0)
    assert model.body_gravcomp[scene.payload_body_id] == 0.0  # the welds carry its weight
    assert model.body_mass[scene.payload_body_id] == pytest.approx(2.0, rel=1e-12)
    arm_geoms = np.isin(model.geom_bodyid, arm_bodies)
    payload_geoms = model.geom_bodyid == scene.payload_body_id
    movers = arm_geoms | payload_geoms
    # No pair of arm or payload geoms can collide: contype & conaffinity is 0 both ways.
    assert np.all(model.geom_contype[movers][:, None] & model.geom_conaffinity[movers] == 0)
    floor = model.geom("floor").id
    assert np.all(model.geom_contype[movers] & model.geom_conaffinity[floor])
    assert model.nkey == 1
    assert model.key(0).name == "home"
    np.testing.assert_allclose(
        -model.actuator_biasprm[scene.actuator_ids.ravel(), 2], scene.config.actuator_kv
    )
    torque = np.tile([176.0, 176, 110, 110, 110, 40, 40], scene.n_arms)
    np.testing.assert_array_equal(model.actuator_forcerange[scene.actuator_ids.ravel(), 1], torque)
    # the KUKA limits clamp the sum of servo and load torque on every joint
    joints = scene.joint_ids.ravel()
    assert np.all(model.jnt_actfrclimited[joints])
    np.testing.assert_array_equal(model.jnt_actfrcrange[joints], np.c_[-torque, torque])
    load = scene.load_actuator_ids.ravel()  # plain motors: torque = ctrl
    assert np.all(model.actuator_gainprm[load, 0] == 1.0)
    assert np.all(model.actuator_biastype[load] == mujoco.mjtBias.mjBIAS_NONE)
    assert not np.any(model.actuator_ctrllimited[load] | model.actuator_forcelimited[load])


def test_load_torques_are_the_flange_share_of_the_weight():
    """``J_i^T (0, 0, m g / N)`` against mj_jacSite; the home key holds them; the joint
    torque limit clamps servo plus load torque."""
    scene = make_scene(3, payload_mass_kg=6.0)
    model, data = scene.model, scene.make_data()
    assert scene.load_share_n == pytest.approx(6.0 * 9.81 / 3, rel=1e-12)
    torques = scene.load_torques_into(scene.flange_jacobians(data), np.empty((3, 7)))
    full = np.zeros((3, model.nv))
    for i in range(3):
        mujoco.mj_jacSite(model, data, full, None, int(scene.flange_site_ids[i]))
        expected = full[:, scene.dof_adr[i]].T @ [0.0, 0.0, 6.0 * 9.81 / 3]
        np.testing.assert_allclose(torques[i], expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(data.ctrl[scene.load_actuator_ids], torques, atol=1e-12)
    assert np.all(data.ctrl[scene.actuator_ids] == 0.0)
    data.ctrl[scene.load_actuator_ids[0, 0]] = 150.0
    data.ctrl[scene.actuator_ids[0, 0]] = 10.0  # the servo adds kv * 10 = 1000 N m
    mujoco.mj_forward(model, data)
    assert data.qfrc_actuator[scene.dof_adr[0, 0]] == pytest.approx(176.0, rel=1e-12)


def test_arms_face_the_payload_and_bases_keep_apart(scene):
    data = scene.make_data()
    bases = np.array(
        [data.xpos[scene.model.body(f"arm{i}/link0").id] for i in range(1, scene.n_arms + 1)]
    )
    reach = scene.flange_positions(data)[:, :2] - bases[:, :2]
    outward = bases[:, :2] / np.linalg.norm(bases[:, :2], axis=1, keepdims=True)
    reach_dir = reach / np.linalg.norm(reach, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ij,ij->i", reach_dir, outward), -1.0, atol=1e-12)
    gaps = np.linalg.norm(bases[:, None, :2] - bases[None, :, :2], axis=2)
    gaps[np.diag_indices(scene.n_arms)] = np.inf
    assert gaps.min() > 2.0 * PEDESTAL_RADIUS_M


def test_placement_jitter_follows_seed():
    def bases(seed: int, jitter_m: float) -> np.ndarray:
        s = make_scene(10, seed=seed, placement_jitter_m=jitter_m)
        return np.array([s.model.body(f"arm{i}/link0").pos for i in range(1, 11)])

    exact = bases(0, 0.0)
    radius = np.linalg.norm(exact[:, :2], axis=1)
    np.testing.assert_allclose(radius, radius[0], rtol=1e-12)
    jittered = bases(0, 0.02)
    offset = np.abs(jittered - exact)
    assert offset.max() <= 0.02
    assert offset.max() > 0.005
    np.testing.assert_array_equal(jittered, bases(0, 0.02))
    assert not np.array_equal(jittered, bases(1, 0.02))


@pytest.mark.parametrize("camera", ["overview", "top"])
def test_cameras_frame_every_arm(scene, camera):
    model, data = scene.model, scene.make_data()
    assert camera in scene.camera_names
    width, height = model.vis.global_.offwidth, model.vis.global_.offheight
    assert width >= 1280 and height >= 720
    cam = model.camera(camera).id
    half_v = np.tan(np.deg2rad(model.cam_fovy[cam]) / 2.0)
    half_h = half_v * width / height
    arm_bodies = [b for b in range(model.nbody) if model.body(b).name.startswith("arm")]
    points = np.vstack([data.xpos[arm_bodies], scene.flange_positions(data)])
    local = (points - data.cam_xpos[cam]) @ data.cam_xmat[cam].reshape(3, 3)
    depth = -local[:, 2]
    assert np.all(depth > 0)
    assert np.all(np.abs(local[:, 0] / depth) < 0.95 * half_h)
    assert np.all(np.abs(local[:, 1] / depth) < 0.95 * half_v)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"initial_joints_rad": np.ones((3, 6))}, "initial_joints_rad"),
        ({"initial_joints_rad": np.full((3, 7), np.nan)}, "initial_joints_rad"),
        ({"ring_radius_m": 0.0}, "ring_radius_m"),
        ({"ring_radius_m": np.inf}, "ring_radius_m"),
    ],
)
def test_bad_config_names_the_key(kwargs, key):
    """What the scenario's schema does not check (the rest it refuses: tests/test_config.py)."""
    args = {"arm_count": 3, "initial_joints_rad": np.ones((3, 7)), **kwargs}
    with pytest.raises(ConfigError) as info:
        SceneConfig(**args)
    assert info.value.key == key


def test_joints_outside_the_range_are_refused():
    q = np.ones((3, 7))
    q[1, 3] = 2.5  # joint 4 is limited to 120 deg = 2.094 rad
    with pytest.raises(ConfigError, match=r"initial_joints_rad\[1\]\[3\]"):
        build_scene(SceneConfig(arm_count=3, initial_joints_rad=q))


def test_flange_jacobians_are_the_hinge_cross_products_to_the_bit():
    """Against the array form axis_k x (p_flange - anchor_k) over MuJoCo's xaxis, xanchor."""
    scene = make_scene(10)
    data = scene.make_data()
    scene.set_arm_joints(data, paper_initial_joints(10, seed=9))
    joints = scene.model.dof_jntid[scene.dof_adr]
    axis = data.xaxis[joints]
    lever = data.site_xpos[scene.flange_site_ids][:, None, :] - data.xanchor[joints]
    want = np.stack([np.cross(a, b) for a, b in zip(axis, lever, strict=True)]).transpose(0, 2, 1)
    cross = np.empty_like(want)
    cross[:, 0] = axis[..., 1] * lever[..., 2] - axis[..., 2] * lever[..., 1]
    cross[:, 1] = axis[..., 2] * lever[..., 0] - axis[..., 0] * lever[..., 2]
    cross[:, 2] = axis[..., 0] * lever[..., 1] - axis[..., 1] * lever[..., 0]
    np.testing.assert_allclose(cross, want, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(scene.flange_jacobians(data), cross)


def test_the_static_environment_is_the_mjcf_file(scene):
    """Floor, sky, materials, light and cameras come from assets/environment.xml (loaded
    with MjSpec.from_file); the arms are attached under their prefixes, and the payload
    stays the first body of the tree (the sparse factorisation's fill-in depends on it)."""
    env = mujoco.MjSpec.from_file(str(ENVIRONMENT_XML_PATH)).compile()
    model = scene.model
    assert env.nbody == 1  # the world alone
    for kind, count in (("tex", env.ntex), ("mat", env.nmat), ("cam", env.ncam), ("light", 1)):
        names = [getattr(env, kind)(k).name for k in range(count)]
        assert names == [getattr(model, kind)(k).name for k in range(count)], kind
    assert (model.vis.global_.offwidth, model.vis.global_.offheight) == (1920, 1080)
    np.testing.assert_array_equal(model.mat_rgba[: env.nmat], env.mat_rgba)
    assert model.geom("floor").conaffinity[0] == env.geom("floor").conaffinity[0]
    assert model.body(1).name == "payload" and model.body(2).name == "arm1/link0"
    assert model.body_parentid[model.body("arm1/link0").id] == 0


def test_scene_config_literals_are_the_schema_s():
    """SceneConfig's grasp and shape types name the values the scenario's schema accepts."""
    fields = Payload.model_fields
    assert get_args(Grasp) == get_args(fields["grasp"].annotation)
    assert get_args(PayloadShape) == get_args(fields["shape"].annotation)
