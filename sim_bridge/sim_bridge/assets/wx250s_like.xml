<!--
  mix3d's own WidowX-250-like 6-DoF arm with a parallel gripper, built from MuJoCo primitives.
  Joint names, joint axes, joint ranges and link offsets follow the Trossen WidowX 250 s
  (Interbotix wx250s) kinematics so that policies see the same joint-space geometry as the real arm.
  Arm geoms use contype=2 / conaffinity=1: they touch the world and the objects but not each other
  (the primitive links overlap at the joints, where the real links nest).
-->
<mujoco model="wx250s_like">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="arm">
      <joint axis="0 1 0" frictionloss="0.1" armature="0.1" damping="0.5"/>
      <position kp="80" inheritrange="1" dampratio="1.0" forcerange="-35 35"/>
      <geom contype="2" conaffinity="1" rgba="0.12 0.12 0.13 1" friction="1 0.005 0.0001"/>
      <default class="finger">
        <joint type="slide" frictionloss="0.05" armature="0.02" damping="1"/>
        <geom type="box" rgba="0.2 0.2 0.22 1" friction="1.5 0.02 0.0001" condim="4"
              solref="0.01 1" solimp="0.95 0.99 0.001"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base_link" childclass="arm">
      <inertial pos="-0.038 0 0.019" mass="0.539" diaginertia="0.0025 0.0021 0.0007"/>
      <geom name="base_geom" type="cylinder" size="0.055 0.036" pos="0 0 0.036"/>
      <body name="shoulder_link" pos="0 0 0.072">
        <inertial pos="0 0 0.0066" mass="0.481" diaginertia="0.00059 0.00056 0.00038"/>
        <joint name="waist" axis="0 0 1" range="-3.14158 3.14158"/>
        <geom type="cylinder" size="0.045 0.02" pos="0 0 0.018"/>
        <body name="upper_arm_link" pos="0 0 0.03865">
          <inertial pos="0.0172 0 0.191" mass="0.431" diaginertia="0.0036 0.0035 0.0004"/>
          <joint name="shoulder" range="-1.88496 1.98968"/>
          <geom type="capsule" size="0.024" fromto="0 0 0.02 0 0 0.22"/>
          <geom type="capsule" size="0.022" fromto="0 0 0.22 0.04975 0 0.25"/>
          <body name="upper_forearm_link" pos="0.04975 0 0.25">
            <inertial pos="0.108 0 0" mass="0.235" diaginertia="0.00089 0.00089 0.00004"/>
            <joint name="elbow" range="-2.14675 1.6057"/>
            <geom type="capsule" size="0.021" fromto="0.02 0 0 0.17 0 0"/>
            <body name="lower_forearm_link" pos="0.175 0 0">
              <inertial pos="0.0374 0.0052 0" mass="0.221" diaginertia="0.00018 0.00017 0.00006"/>
              <joint name="forearm_roll" axis="1 0 0" range="-3.14158 3.14158"/>
              <geom type="capsule" size="0.019" fromto="0.0 0 0 0.06 0 0"/>
              <body name="wrist_link" pos="0.075 0 0">
                <inertial pos="0.0424 0 0.0106" mass="0.085" diaginertia="0.000033 0.000031 0.000027"/>
                <joint name="wrist_angle" axis="0 1 0" range="-1.74533 2.14675"/>
                <geom type="box" size="0.025 0.022 0.018" pos="0.03 0 0"/>
                <body name="gripper_link" pos="0.065 0 0">
                  <inertial pos="0.0325 0 0.009" mass="0.11" diaginertia="0.0002 0.0002 0.0002"/>
                  <joint name="wrist_rotate" axis="1 0 0" range="-3.14158 3.14158"/>
                  <geom name="palm" type="box" size="0.017 0.045 0.016" pos="0.046 0 0"/>
                  <site name="gripper_site" pos="0.105 0 0" size="0.005" rgba="1 0 0 0" group="4"/>
                  <body name="left_finger_link" pos="0.066 0 0">
                    <inertial pos="0.025 0 0" mass="0.016" diaginertia="0.000005 0.000004 0.0000015"/>
                    <joint name="left_finger" class="finger" range="0.015 0.037"/>
                    <geom name="left_pad" class="finger" size="0.025 0.005 0.013" pos="0.025 -0.005 0"/>
                  </body>
                  <body name="right_finger_link" pos="0.066 0 0">
                    <inertial pos="0.025 0 0" mass="0.016" diaginertia="0.000005 0.000004 0.0000015"/>
                    <joint name="right_finger" class="finger" range="-0.037 -0.015"/>
                    <geom name="right_pad" class="finger" size="0.025 0.005 0.013" pos="0.025 0.005 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint joint1="left_finger" joint2="right_finger" polycoef="0 -1 0 0 0" solref="0.01 1"/>
  </equality>

  <actuator>
    <position class="arm" name="waist" joint="waist"/>
    <position class="arm" name="shoulder" joint="shoulder"/>
    <position class="arm" name="elbow" joint="elbow"/>
    <position class="arm" name="forearm_roll" joint="forearm_roll"/>
    <position class="arm" name="wrist_angle" joint="wrist_angle"/>
    <position class="arm" name="wrist_rotate" joint="wrist_rotate"/>
    <position class="arm" name="gripper" joint="left_finger" kp="400" forcerange="-8 8"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 -0.96 1.16 0 -0.3 0 0.037 -0.037" ctrl="0 -0.96 1.16 0 -0.3 0 0.037"/>
  </keyframe>
</mujoco>
