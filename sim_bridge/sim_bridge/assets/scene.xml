<!--
  Tabletop scene for the Bridge-style tasks: a table whose top is the world z = 0 plane, the robot
  mount at the world origin (the robot is attached there in code, so any MJCF with wx250s joint
  names can be swapped in), lights without shadows, and the fixed third-person "primary" camera
  placed over the robot's shoulder like BridgeData V2's main view. Objects are added by
  sim_bridge.objects; the wrist camera is added on the robot's gripper body by sim_bridge.model.
-->
<mujoco model="mix3d_tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast" cone="elliptic" impratio="10"
          solver="Newton" iterations="50" ls_iterations="20"/>
  <size memory="20M"/>

  <visual>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.35 0.35 0.35" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <global offwidth="1280" offheight="1024"/>
    <map znear="0.01" zfar="20"/>
  </visual>

  <asset>
    <texture name="wood" type="2d" builtin="flat" rgb1="0.62 0.5 0.38" width="64" height="64"/>
    <material name="table" texture="wood" rgba="1 1 1 1"/>
    <material name="floor" rgba="0.35 0.35 0.38 1"/>
    <material name="wall" rgba="0.82 0.82 0.8 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.3 -0.3 1.5" dir="0 0.2 -1" directional="true" castshadow="false"
           diffuse="0.5 0.5 0.5"/>
    <light name="fill" pos="-0.5 0.5 1.2" dir="0.5 -0.3 -1" directional="true" castshadow="false"
           diffuse="0.25 0.25 0.25"/>
    <geom name="floor" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="floor"/>
    <geom name="table" type="box" size="0.42 0.45 0.02" pos="0.25 0 -0.02" material="table"
          friction="0.8 0.005 0.0001"/>
    <geom name="table_leg" type="box" size="0.35 0.38 0.365" pos="0.25 0 -0.405" material="table"
          contype="0" conaffinity="0"/>
    <geom name="back_wall" type="box" size="0.02 1.0 0.6" pos="0.9 0 0.2" material="wall"
          contype="0" conaffinity="0"/>
    <body name="workspace_center" pos="0.32 0 0.0"/>
    <frame name="robot_mount" pos="0 0 0"/>
    <camera name="primary" pos="-0.08 -0.28 0.48" mode="targetbody" target="workspace_center" fovy="50"/>
  </worldbody>
</mujoco>
