<!--
  arm2: the test suite's two-link arm, each joint three hinges (x, y, z) like arm4's, for tests
  of the physics step's rewrites (mjcomm.physics.linalg) that need a kinematic tree with coupled
  bodies but not arm4's size: its mjx.step compiles in a fraction of arm4's time. The rollouts
  against C MuJoCo still run on arm4. Same conventions as arm4: SI units,
  contacts off, no joint limits, implicitfast, torque motors with ctrlrange.
-->
<mujoco model="arm2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.02" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <joint type="hinge" damping="0.5" armature="0.02"/>
    <geom contype="0" conaffinity="0" density="1000" rgba="0.25 0.45 0.8 1"/>
    <motor gear="1"/>
  </default>
  <worldbody>
    <light name="key" pos="1 -2 3" dir="-0.3 0.6 -1"/>
    <camera name="front" pos="0 -3.5 1.7" xyaxes="1 0 0 0 0.03 1"/>
    <camera name="side" pos="3.5 0 1.7" xyaxes="0 1 0 -0.03 0 1"/>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.8 0.8 0.8 1"/>
    <body name="link1" pos="0 0 1.8">
      <joint name="j1_x" axis="1 0 0"/>
      <joint name="j1_y" axis="0 1 0"/>
      <joint name="j1_z" axis="0 0 1"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.03"/>
      <body name="link2" pos="0 0 -0.4">
        <joint name="j2_x" axis="1 0 0"/>
        <joint name="j2_y" axis="0 1 0"/>
        <joint name="j2_z" axis="0 0 1"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.027"/>
        <geom name="hand" type="box" pos="0 0 -0.37" size="0.05 0.012 0.03"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j1_x" joint="j1_x" ctrlrange="-12 12"/>
    <motor name="j1_y" joint="j1_y" ctrlrange="-12 12"/>
    <motor name="j1_z" joint="j1_z" ctrlrange="-4 4"/>
    <motor name="j2_x" joint="j2_x" ctrlrange="-8 8"/>
    <motor name="j2_y" joint="j2_y" ctrlrange="-8 8"/>
    <motor name="j2_z" joint="j2_z" ctrlrange="-3 3"/>
  </actuator>
</mujoco>
