<!--
  The static environment of every iiwa-coop scene: floor, sky, materials, the light and
  the cameras. iiwa_coop/scene.py loads it with MjSpec.from_file, then adds the payload (the
  first body of the tree), one pedestal per arm and the arms (MjSpec.attach with the prefix
  arm{i}/), and places the light and the cameras for the ring's size (the poses below are
  overwritten).

  Contact bits: the arms have contype 2 (iiwa7/iiwa7.xml), the payload contype 4 and
  conaffinity 0, so the floor's conaffinity 6 makes them touch the floor only.
-->
<mujoco model="iiwa_coop_environment">
  <compiler angle="radian"/>
  <option integrator="implicitfast"/>

  <visual>
    <global offwidth="1920" offheight="1080" azimuth="-90" elevation="-25"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
  </visual>

  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0"
             width="512" height="3072"/>
    <texture name="groundplane" type="2d" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texrepeat="5 5" texuniform="true"/>
    <material name="pedestal" rgba="0.35 0.36 0.38 1"/>
    <material name="payload" rgba="0.15 0.45 0.85 1" specular="0.5"/>
  </asset>

  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" material="groundplane" contype="0"
          conaffinity="6"/>
    <light name="sun" type="directional" pos="0 0 4" dir="0.3 0.2 -1" diffuse="0.6 0.6 0.6"
           castshadow="true"/>
    <camera name="overview" pos="0 -3 1" fovy="45"/>
    <camera name="top" pos="0 0 3" quat="1 0 0 0" fovy="45"/>
  </worldbody>
</mujoco>
