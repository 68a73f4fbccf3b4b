"""Contacts between arms (``physics.contacts``): the scene's contact bits and exclusions,
a static hold against a hand computation, and the contact-on scene under random controls."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from iiwa_coop.world.arm import ARM_DOF, ARM_XML_PATH
from iiwa_coop.world.scene import SceneConfig, build_scene, contact_bits

PUSH_TORQUE_NM = 8.0


def _two_arms() -> mujoco.MjModel:
    """Two iiwa arms, bases 0.45 m apart on x, gravity compensated, with the scene's contact
    bits and the same exclusions within each arm; frictionless contacts (condim 1), so
    that statics fixes the contact force. Arm 1's joint 1 is driven by a motor; every other
    joint is held by a stiff position servo."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for i, x in ((1, 0.0), (2, 0.45)):
        arm = mujoco.MjSpec.from_file(str(ARM_XML_PATH))
        for key in list(arm.keys):
            arm.delete(key)
        for actuator in list(arm.actuators):
            arm.delete(actuator)
        for body in arm.bodies:
            body.gravcomp = 1.0
        spec.attach(arm, prefix=f"arm{i}/", frame=spec.worldbody.add_frame(pos=[x, 0, 0]))
        for a in range(ARM_DOF + 1):
            for b in range(a + 2, ARM_DOF + 1):
                spec.add_exclude(bodyname1=f"arm{i}/link{a}", bodyname2=f"arm{i}/link{b}")
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = contact_bits(geom.name, True)
        geom.condim = 1
    for i in (1, 2):
        for k in range(1, ARM_DOF + 1):
            joint = f"arm{i}/joint{k}"
            if (i, k) == (1, 1):
                spec.add_actuator(name="push", target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            else:
                servo = spec.add_actuator(target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
                servo.set_to_position(kp=5000.0, kv=200.0)
    return spec.compile()


def test_static_push_matches_the_lever_rule():
    """Arm 1, bent at joint 2 to reach across, turns about its vertical joint 1 under a
    motor torque tau into arm 2's upright links and comes to rest. Joint 1's balance is
    tau = sum over contacts of f_n ((p - a) x n) . z: each contact's normal force times its
    lever about the joint axis (a: the axis' anchor, n: the normal pushing arm 1 back), as
    by hand; gravity is compensated, the contact frictionless and the motion at rest."""
    model = _two_arms()
    data = mujoco.MjData(model)
    q1 = np.array([-0.6, 1.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # arm 1 leans towards +x, turned away
    adr = [model.joint(f"arm1/joint{k}").qposadr[0] for k in range(1, 8)]
    data.qpos[adr] = q1
    data.ctrl[1:ARM_DOF] = q1[1:]  # arm 1's servos hold joints 2-7 where they start
    data.ctrl[model.actuator("push").id] = PUSH_TORQUE_NM
    for _ in range(3000):
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel).max() < 1e-6  # at rest
    assert data.warning.number.sum() == 0
    joint = model.joint("arm1/joint1").id
    anchor, axis = data.xanchor[joint], data.xaxis[joint]
    arm_of = np.array([model.geom(g).name.partition("/")[0] for g in range(model.ngeom)])
    moment, touching = 0.0, 0
    force = np.zeros(6)
    for k in range(data.ncon):
        contact = data.contact[k]
        owners = arm_of[contact.geom]
        if set(owners) != {"arm1", "arm2"}:
            continue
        mujoco.mj_contactForce(model, data, k, force)
        assert force[0] > 0.0
        normal = contact.frame[:3] * (-1.0 if owners[0] == "arm1" else 1.0)  # onto arm 1
        moment += force[0] * np.cross(contact.pos - anchor, normal) @ axis
        touching += 1
    assert touching >= 1
    assert moment == pytest.approx(-PUSH_TORQUE_NM, rel=1e-3)


def test_scene_contact_bits_and_exclusions():
    """With contacts on, every arm geom can touch another arm's, the payload and the
    pedestals; no two links of one arm touch, nor the payload and links 6, 7 (MuJoCo's
    filter: contype/conaffinity, parent-child, <exclude>). With contacts off, the arms and
    payload touch the floor only."""
    q0 = np.full((3, ARM_DOF), 1.0)
    on = build_scene(SceneConfig(arm_count=3, initial_joints_rad=q0, contacts=True)).model
    off = build_scene(SceneConfig(arm_count=3, initial_joints_rad=q0, contacts=False)).model

    def can_touch(model, g1, g2):
        b1, b2 = model.geom_bodyid[[g1, g2]]
        if b1 == b2 or model.body_weldid[b1] == model.body_weldid[b2]:
            return False
        bits = (model.geom_contype[g1] & model.geom_conaffinity[g2]) | (
            model.geom_contype[g2] & model.geom_conaffinity[g1]
        )
        pair = (min(b1, b2) << 16) + max(b1, b2)
        parent = model.body_parentid[b1] == b2 or model.body_parentid[b2] == b1
        return bool(bits) and not parent and pair not in set(model.exclude_signature)

    def body(model, g):
        return model.body(model.geom_bodyid[g]).name

    geoms = range(on.ngeom)
    for g1 in geoms:
        for g2 in geoms:
            if g1 >= g2:
                continue
            n1, n2 = body(on, g1), body(on, g2)
            arm1, arm2 = n1.partition("/")[0], n2.partition("/")[0]
            if arm1.startswith("arm") and arm1 == arm2:
                assert not can_touch(on, g1, g2), (n1, n2)
            other = n2 if n1 == "payload" else n1 if n2 == "payload" else ""
            if other.endswith(("link6", "link7")):
                assert not can_touch(on, g1, g2), (n1, n2)
            if not can_touch(off, g1, g2):
                continue
            assert "world" in (n1, n2) and on.geom(min(g1, g2)).name == "floor", (n1, n2)
    arm1_links = [g for g in geoms if body(on, g) == "arm1/link4"]
    arm2_links = [g for g in geoms if body(on, g) == "arm2/link4"]
    payload = [g for g in geoms if body(on, g) == "payload"]
    pedestal = on.geom("pedestal2").id
    assert can_touch(on, arm1_links[0], arm2_links[0])
    assert can_touch(on, arm1_links[0], payload[0])
    assert can_touch(on, arm1_links[0], pedestal)
