<!--
  arm4: a 4-joint articulated arm for the mjcomm embodied referential game.

  Units are SI throughout: lengths in metres, masses in kilograms (from geom density in kg/m^3),
  time in seconds, angles in radians, torques in newton-metres, damping in N*m*s/rad and
  armature (reflected rotor inertia) in kg*m^2.

  The arm hangs from a fixed mount; with zero torque it rests straight down, so the rest pose is
  the equilibrium and the cheapest gesture is to keep still. Each of the 4 articulated joints is
  three orthogonal hinges (x, y, z) meeting at one point, so every joint rotates freely about three
  axes like the agents of Bullard et al.; one torque motor drives each hinge (12 actuators).
  Motor controls are torques in N*m (gear 1), bounded by ctrlrange: the policy squashes its output
  into that range, so the range is never clamped.

  Kept free of active constraints so that reverse-mode gradients flow through mjx.step:
  contacts are disabled and no joint has a limit. Joint damping and armature, with the
  implicitfast integrator, keep rollouts stable at the full torque range.
-->
<mujoco model="arm4">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.02" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.82 0.9" rgb2="0.97 0.97 0.97"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="4 4"/>
    <material name="link" rgba="0.25 0.45 0.8 1"/>
    <material name="hub" rgba="0.9 0.55 0.2 1"/>
  </asset>
  <default>
    <joint type="hinge" damping="0.5" armature="0.02"/>
    <geom contype="0" conaffinity="0" density="1000" material="link"/>
    <motor gear="1"/>
  </default>
  <worldbody>
    <light name="key" pos="1 -2 3" dir="-0.3 0.6 -1" diffuse="0.8 0.8 0.8"/>
    <light name="fill" pos="-1.5 -1 2.5" dir="0.5 0.3 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="front" pos="0 -3.5 1.7" xyaxes="1 0 0 0 0.03 1"/>
    <camera name="side" pos="3.5 0 1.7" xyaxes="0 1 0 -0.03 0 1"/>
    <geom name="floor" type="plane" size="2 2 0.1" material="floor"/>
    <geom name="mount" type="box" pos="0 0 1.85" size="0.12 0.12 0.03" rgba="0.3 0.3 0.3 1"/>
    <body name="link1" pos="0 0 1.8">
      <joint name="j1_x" axis="1 0 0"/>
      <joint name="j1_y" axis="0 1 0"/>
      <joint name="j1_z" axis="0 0 1"/>
      <geom name="hub1" type="sphere" size="0.045" material="hub"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.03"/>
      <body name="link2" pos="0 0 -0.4">
        <joint name="j2_x" axis="1 0 0"/>
        <joint name="j2_y" axis="0 1 0"/>
        <joint name="j2_z" axis="0 0 1"/>
        <geom name="hub2" type="sphere" size="0.04" material="hub"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.027"/>
        <body name="link3" pos="0 0 -0.35">
          <joint name="j3_x" axis="1 0 0"/>
          <joint name="j3_y" axis="0 1 0"/>
          <joint name="j3_z" axis="0 0 1"/>
          <geom name="hub3" type="sphere" size="0.035" material="hub"/>
          <geom name="link3" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.024"/>
          <body name="link4" pos="0 0 -0.3">
            <joint name="j4_x" axis="1 0 0"/>
            <joint name="j4_y" axis="0 1 0"/>
            <joint name="j4_z" axis="0 0 1"/>
            <geom name="hub4" type="sphere" size="0.03" material="hub"/>
            <geom name="link4" type="capsule" fromto="0 0 0 0 0 -0.25" size="0.02"/>
            <geom name="hand" type="box" pos="0 0 -0.27" size="0.05 0.012 0.03" material="hub"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j1_x" joint="j1_x" ctrlrange="-12 12"/>
    <motor name="j1_y" joint="j1_y" ctrlrange="-12 12"/>
    <motor name="j1_z" joint="j1_z" ctrlrange="-4 4"/>
    <motor name="j2_x" joint="j2_x" ctrlrange="-6 6"/>
    <motor name="j2_y" joint="j2_y" ctrlrange="-6 6"/>
    <motor name="j2_z" joint="j2_z" ctrlrange="-2 2"/>
    <motor name="j3_x" joint="j3_x" ctrlrange="-3 3"/>
    <motor name="j3_y" joint="j3_y" ctrlrange="-3 3"/>
    <motor name="j3_z" joint="j3_z" ctrlrange="-1 1"/>
    <motor name="j4_x" joint="j4_x" ctrlrange="-1.5 1.5"/>
    <motor name="j4_y" joint="j4_y" ctrlrange="-1.5 1.5"/>
    <motor name="j4_z" joint="j4_z" ctrlrange="-0.5 0.5"/>
  </actuator>
  <keyframe>
    <!-- start_pose="raised": bent out of every vertical plane (so it has no mirror image) and
         held against gravity by the motors; a zero command then holds it (see Config.start_pose).
         The pose is j1_x 0.2, j2_y 0.3, j3_x -0.25, j4_y 0.2 rad. -->
    <key name="raised" qpos="0.2 0 0  0 0.3 0  -0.25 0 0  0 0.2 0"/>
  </keyframe>
</mujoco>
