<mujoco model="iiwa7">
  <!--
    KUKA LBR iiwa 7 R800 from the paper's standard DH table (Table 1):
      T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i),
      d = 0.34 0 0.4 0 0.4 0 0.126, a = 0, alpha = pi/2 (links 1-6), 0 (link 7).
    Body link<i> has its origin on joint i's axis and its z axis along it, so that
    link<i> = (DH frame i-1) Rz(theta_i); child link<i+1> sits at pos="0 0 d_i" with
    quat = Rx(alpha_i). The base body link0 is DH frame 0 and attachment_site is DH frame 7.
    Sources of every number: README.md next to this file.
  -->
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast"/>

  <default>
    <default class="iiwa">
      <joint axis="0 0 1" armature="0.1" damping="0.2"/>
      <!-- Collide only with geoms whose conaffinity has bit 2 (the scene's floor): no
           self-collision. The scene (iiwa_coop/world/scene.py) sets every arm's
           conaffinity to 2 for arm-arm contacts, with <exclude> pairs within an arm. -->
      <geom type="capsule" contype="2" conaffinity="0" material="grey"/>
      <site size="0.01" rgba="1 0 0 1" group="4"/>
      <velocity kv="100"/>
      <default class="joint1">
        <joint range="-2.9670597283903604 2.9670597283903604"/>
        <velocity forcerange="-176 176"/>
      </default>
      <default class="joint2">
        <joint range="-2.0943951023931953 2.0943951023931953"/>
        <velocity forcerange="-176 176"/>
      </default>
      <default class="joint3">
        <joint range="-2.9670597283903604 2.9670597283903604"/>
        <velocity forcerange="-110 110"/>
      </default>
      <default class="joint4">
        <joint range="-2.0943951023931953 2.0943951023931953"/>
        <velocity forcerange="-110 110"/>
      </default>
      <default class="joint5">
        <joint range="-2.9670597283903604 2.9670597283903604" armature="0.05"/>
        <velocity forcerange="-110 110"/>
      </default>
      <default class="joint6">
        <joint range="-2.0943951023931953 2.0943951023931953" armature="0.05"/>
        <velocity forcerange="-40 40"/>
      </default>
      <default class="joint7">
        <joint range="-3.0543261909900767 3.0543261909900767" armature="0.05"/>
        <velocity forcerange="-40 40"/>
      </default>
      <default class="housing">
        <geom type="cylinder" material="orange"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="grey" rgba="0.62 0.63 0.65 1" specular="0.4" shininess="0.4"/>
    <material name="dark" rgba="0.25 0.25 0.27 1"/>
    <material name="orange" rgba="1 0.4235 0.0392 1" specular="0.3" shininess="0.3"/>
    <material name="black" rgba="0.08 0.08 0.08 1"/>
  </asset>

  <worldbody>
    <body name="link0" childclass="iiwa">
      <inertial pos="0 0 0.075" mass="4.84" diaginertia="0.02372 0.02372 0.02928"/>
      <geom name="base" type="cylinder" size="0.11 0.075" pos="0 0 0.075" material="dark"/>
      <body name="link1">
        <inertial pos="0 0 0.26" mass="3.38" diaginertia="0.01602 0.01602 0.009506"/>
        <joint name="joint1" class="joint1"/>
        <geom name="link1_body" type="cylinder" size="0.075 0.0675" pos="0 0 0.2225"/>
        <geom name="shoulder" class="housing" size="0.078 0.085" pos="0 0 0.34"
              quat="0.7071067811865476 0.7071067811865476 0 0"/>
        <body name="link2" pos="0 0 0.34" quat="0.7071067811865476 0.7071067811865476 0 0">
          <inertial pos="0 -0.09 0" mass="3.41" diaginertia="0.01554 0.008355 0.01554"/>
          <joint name="joint2" class="joint2"/>
          <geom name="link2_body" size="0.068" fromto="0 0 0 0 -0.19 0"/>
          <body name="link3" quat="0.7071067811865476 0.7071067811865476 0 0">
            <inertial pos="0 0 0.3" mass="3.98" diaginertia="0.01814 0.01814 0.009751"/>
            <joint name="joint3" class="joint3"/>
            <geom name="link3_ring" class="housing" size="0.07 0.012" pos="0 0 0.2"/>
            <geom name="link3_body" size="0.066" fromto="0 0 0.21 0 0 0.34"/>
            <geom name="elbow" class="housing" size="0.072 0.078" pos="0 0 0.4"
                  quat="0.7071067811865476 0.7071067811865476 0 0"/>
            <body name="link4" pos="0 0 0.4" quat="0.7071067811865476 0.7071067811865476 0 0">
              <inertial pos="0 -0.09 0" mass="3.42" diaginertia="0.01501 0.007225 0.01501"/>
              <joint name="joint4" class="joint4"/>
              <geom name="link4_body" size="0.064" fromto="0 0 0 0 -0.19 0"/>
              <body name="link5" quat="0.7071067811865476 0.7071067811865476 0 0">
                <inertial pos="0 0 0.3" mass="2.12" diaginertia="0.008975 0.008975 0.003816"/>
                <joint name="joint5" class="joint5"/>
                <geom name="link5_ring" class="housing" size="0.064 0.012" pos="0 0 0.2"/>
                <geom name="link5_body" size="0.06" fromto="0 0 0.21 0 0 0.34"/>
                <geom name="wrist" class="housing" size="0.062 0.068" pos="0 0 0.4"
                      quat="0.7071067811865476 0.7071067811865476 0 0"/>
                <body name="link6" pos="0 0 0.4"
                      quat="0.7071067811865476 0.7071067811865476 0 0">
                  <inertial pos="0 -0.03 0" mass="2.25" diaginertia="0.0039 0.00405 0.0039"/>
                  <joint name="joint6" class="joint6"/>
                  <geom name="link6_body" size="0.055" fromto="0 0 0 0 -0.06 0"/>
                  <body name="link7" quat="0.7071067811865476 0.7071067811865476 0 0">
                    <inertial pos="0 0 0.1" mass="0.5"
                              diaginertia="0.0004031 0.0004031 0.0005062"/>
                    <joint name="joint7" class="joint7"/>
                    <geom name="link7_body" type="cylinder" size="0.048 0.0225"
                          pos="0 0 0.0925"/>
                    <geom name="flange" type="cylinder" size="0.04 0.0055" pos="0 0 0.1205"
                          material="black"/>
                    <site name="attachment_site" pos="0 0 0.126"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity class="joint1" name="actuator1" joint="joint1"/>
    <velocity class="joint2" name="actuator2" joint="joint2"/>
    <velocity class="joint3" name="actuator3" joint="joint3"/>
    <velocity class="joint4" name="actuator4" joint="joint4"/>
    <velocity class="joint5" name="actuator5" joint="joint5"/>
    <velocity class="joint6" name="actuator6" joint="joint6"/>
    <velocity class="joint7" name="actuator7" joint="joint7"/>
  </actuator>

  <keyframe>
    <!-- The paper's mean initial configuration (every joint at 1 rad). -->
    <key name="home" qpos="1 1 1 1 1 1 1" ctrl="0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
