"""The arm model iiwa7.xml against the paper's DH table (Table 1) and KUKA's data sheet."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from iiwa_coop.world.arm import (
    ARM_DOF,
    ARM_XML_PATH,
    FLANGE_SITE,
    HARDWARE_JOINT_LIMITS_RAD,
    flange_jacobians,
    flange_poses,
)
from iiwa_coop.world.scene import SceneConfig, build_scene

# Table 1 of the paper, standard DH: T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
DH_D_M = (0.34, 0.0, 0.4, 0.0, 0.4, 0.0, 0.126)
DH_A_M = (0.0,) * 7
DH_ALPHA_RAD = (np.pi / 2,) * 6 + (0.0,)
KUKA_RANGE_DEG = (170, 120, 170, 120, 170, 120, 175)
KUKA_TORQUE_NM = (176, 176, 110, 110, 110, 40, 40)


def dh_flange_pose(q: np.ndarray) -> np.ndarray:
    """4x4 pose of DH frame 7 in DH frame 0."""
    pose = np.eye(4)
    for theta, d, a, alpha in zip(q, DH_D_M, DH_A_M, DH_ALPHA_RAD, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        pose = pose @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return pose


@pytest.fixture(scope="module")
def arm() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(ARM_XML_PATH))
    return model, mujoco.MjData(model)


def random_joints(model: mujoco.MjModel, count: int, seed: int) -> np.ndarray:
    lo, hi = model.jnt_range.T
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, model.nq))


def test_flange_pose_equals_dh_chain(arm):
    model, data = arm
    site = model.site("attachment_site").id
    pos_err = rot_err = 0.0
    for q in random_joints(model, 100, seed=1):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pose = dh_flange_pose(q)
        pos_err = max(pos_err, np.abs(data.site_xpos[site] - pose[:3, 3]).max())
        rot_err = max(rot_err, np.abs(data.site_xmat[site].reshape(3, 3) - pose[:3, :3]).max())
    assert pos_err < 1e-9
    assert rot_err < 1e-9


def test_zero_pose_by_hand(arm):
    """theta = 0 with every alpha = +pi/2 folds the chain: by hand, the elbow (DH frame 3) is
    0.4 m below the shoulder, at z = -0.06 m, and the flange points down at z = 0.214 m."""
    model, data = arm
    data.qpos[:] = 0.0
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.xpos[model.body("link4").id], [0, 0, -0.06], atol=1e-12)
    site = model.site("attachment_site").id
    np.testing.assert_allclose(data.site_xpos[site], [0, 0, 0.214], atol=1e-12)
    np.testing.assert_allclose(
        data.site_xmat[site].reshape(3, 3), np.diag([1.0, -1.0, -1.0]), atol=1e-12
    )


def test_site_jacobian_matches_finite_differences(arm):
    model, data = arm
    site = model.site("attachment_site").id
    step = 1e-6
    jac = np.zeros((3, model.nv))
    for q in random_joints(model, 10, seed=2):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        mujoco.mj_jacSite(model, data, jac, None, site)
        fd = np.zeros_like(jac)
        for k in range(model.nv):
            ends = []
            for sign in (1.0, -1.0):
                qvel = np.zeros(model.nv)
                qvel[k] = sign
                qpos = q.copy()
                mujoco.mj_integratePos(model, qpos, qvel, step)
                data.qpos[:] = qpos
                mujoco.mj_kinematics(model, data)
                ends.append(data.site_xpos[site].copy())
            fd[:, k] = (ends[0] - ends[1]) / (2.0 * step)
        assert np.abs(jac - fd).max() < 1e-6


def test_joint_ranges_are_kuka(arm):
    model, _ = arm
    limit = np.deg2rad(KUKA_RANGE_DEG)
    np.testing.assert_allclose(model.jnt_range, np.column_stack([-limit, limit]), atol=1e-12)
    assert np.all(model.jnt_limited == 1)
    assert np.all(model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)


def test_actuators_are_velocity_servos_at_kuka_torque_limits(arm):
    model, _ = arm
    torque = np.array(KUKA_TORQUE_NM, dtype=float)
    assert model.nu == 7
    np.testing.assert_array_equal(model.actuator_forcerange, np.column_stack([-torque, torque]))
    assert np.all(model.actuator_forcelimited == 1)
    kv = model.actuator_gainprm[:, 0]
    assert np.all(kv > 0)
    np.testing.assert_array_equal(model.actuator_biasprm[:, 2], -kv)
    np.testing.assert_array_equal(model.actuator_trnid[:, 0], np.arange(7))


def test_mass_and_inertia_are_plausible(arm):
    model, _ = arm
    assert 22.0 <= model.body_mass.sum() <= 26.0
    links = [model.body(f"link{i}").id for i in range(1, 8)]
    assert np.all(model.body_mass[links] > 0.1)
    inertia = model.body_inertia[links]
    assert np.all(inertia > 0)
    # Principal moments of a real body obey the triangle inequality.
    assert np.all(2.0 * inertia.max(axis=1) <= inertia.sum(axis=1) + 1e-12)
    assert np.all(model.dof_armature > 0)
    assert np.all(model.dof_damping > 0)


def test_names_follow_menagerie(arm):
    model, _ = arm
    for i in range(8):
        model.body(f"link{i}")
    for i in range(1, 8):
        model.joint(f"joint{i}")
        model.actuator(f"actuator{i}")
    assert model.site("attachment_site").bodyid[0] == model.body("link7").id


def test_arm_module_kinematics_equal_mujoco(arm):
    """iiwa_coop.world.arm's numpy DH chain (used where MuJoCo is not loaded) against MuJoCo's
    forward kinematics and site Jacobian of the same model."""
    model, data = arm
    site = model.site(FLANGE_SITE).id
    q = random_joints(model, 50, seed=3)
    pos, rot = flange_poses(q)
    jac = flange_jacobians(q)
    expected = np.zeros((3, model.nv))
    for i, q_i in enumerate(q):
        data.qpos[:] = q_i
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, expected, None, site)
        np.testing.assert_allclose(pos[i], data.site_xpos[site], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rot[i], data.site_xmat[site].reshape(3, 3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(jac[i], expected, rtol=0, atol=1e-12)


def test_arm_module_limits_are_the_models(arm):
    model, _ = arm
    assert model.nq == model.nu == ARM_DOF
    np.testing.assert_array_equal(model.jnt_range[:, 1], HARDWARE_JOINT_LIMITS_RAD)
    np.testing.assert_allclose(HARDWARE_JOINT_LIMITS_RAD, np.deg2rad(KUKA_RANGE_DEG), atol=1e-15)


def test_contact_on_scene_under_random_controls():
    """Menagerie's model test on the contact-on team scene (six arms on a ring of 0.65 m, so
    that links meet): 2 s of random velocity targets, re-drawn every 0.1 s, then the state
    is finite and MuJoCo raised no warning; arm-arm contacts did occur."""
    rng = np.random.default_rng(0)
    q0 = rng.normal(1.0, 0.1, size=(6, ARM_DOF))
    scene = build_scene(SceneConfig(arm_count=6, initial_joints_rad=q0, ring_radius_m=0.65,
                                    contacts=True))  # fmt: skip
    model, data = scene.model, scene.make_data()
    owner = np.array([model.body(b).name.partition("/")[0] for b in model.geom_bodyid])
    arm_arm = 0
    for step in range(2000):
        if step % 100 == 0:
            data.ctrl[scene.actuator_ids.ravel()] = rng.uniform(-0.7, 0.7, scene.actuator_ids.size)
        mujoco.mj_step(model, data)
        pairs = owner[data.contact.geom]
        arm_arm += int(
            np.sum(np.char.startswith(pairs, "arm").all(axis=1) & (pairs[:, 0] != pairs[:, 1]))
        )
    assert data.warning.number.sum() == 0
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
    assert arm_arm > 0
