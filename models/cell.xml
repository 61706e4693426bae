<!--
  The collaborative screwing cell (environment). sim.world assembles the whole model from it:
    cell.xml  + panda.xml attached at site "robot_mount" (the base frame X_B = world frame)
              + drill.xml attached at the Panda's flange site X_E
              + screw.xml attached at every hole site "hole_<i>" (prefix "s<i>_").
  Table top at z = 0 (the robot stands on it); the work plate with a grid of M6 threaded holes in
  front of the robot can be tilted (config table.tilt_deg, about the plate's x axis). A RealSense
  D435i ("d435i", 58 deg vertical FOV) on a stand looks at the plate from the operator's side.
  The virtual button board: a green (GO) and a red (REST) marker flat on the table.
  Collision classes: environment contype=1 conaffinity=2; robot contype=2 conaffinity=1.
-->
<mujoco model="cotwin_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="1"/>
  <visual>
    <global offwidth="1280" offheight="720"/>
    <quality shadowsize="2048"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.28 0.3 0.32"
             width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="steel" rgba="0.62 0.64 0.67 1" specular="0.6" shininess="0.6"/>
    <material name="tabletop" rgba="0.55 0.5 0.42 1"/>
  </asset>
  <default>
    <default class="env">
      <!-- priority 1: a robot/tool contact with the cell uses these stiff parameters -->
      <geom contype="1" conaffinity="2" condim="3" friction="0.6 0.005 0.0001" group="0"
            priority="1" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2"/>
    </default>
  </default>
  <worldbody>
    <light name="sun" pos="0.6 -0.6 2.2" dir="-0.2 0.3 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <light name="fill" pos="1.5 0.8 1.5" dir="-1 -0.5 -1" diffuse="0.3 0.3 0.3"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor" class="visual"/>
    <geom name="table" type="box" pos="0.45 0 -0.03" size="0.75 0.55 0.03" material="tabletop"
          class="env"/>
    <geom name="table_leg" type="box" pos="0.45 0 -0.39" size="0.6 0.45 0.33"
          rgba="0.3 0.3 0.32 1" class="visual"/>
    <site name="robot_mount" pos="0 0 0" size="0.01"/>

    <!-- work plate: pedestal origin 5 cm above the table; tilt set by sim.world -->
    <body name="plate" pos="0.52 0 0.05">
      <geom name="plate_g" type="box" pos="0 0 -0.01" size="0.09 0.14 0.01" material="steel"
            class="env"/>
      <geom name="pedestal" type="box" pos="0 0 -0.035" size="0.06 0.1 0.015"
            rgba="0.25 0.25 0.27 1" class="visual"/>
      <site name="hole_0" pos="-0.04 -0.08 0" size="0.003" rgba="0.1 0.1 0.1 1"/>
      <site name="hole_1" pos="-0.04 0.0 0" size="0.003" rgba="0.1 0.1 0.1 1"/>
      <site name="hole_2" pos="-0.04 0.08 0" size="0.003" rgba="0.1 0.1 0.1 1"/>
      <site name="hole_3" pos="0.04 -0.08 0" size="0.003" rgba="0.1 0.1 0.1 1"/>
      <site name="hole_4" pos="0.04 0.0 0" size="0.003" rgba="0.1 0.1 0.1 1"/>
      <site name="hole_5" pos="0.04 0.08 0" size="0.003" rgba="0.1 0.1 0.1 1"/>
    </body>

    <!-- virtual button board -->
    <geom name="button_go" type="box" pos="0.62 0.34 0.0015" size="0.035 0.035 0.0015"
          rgba="0.1 0.8 0.2 1" class="env"/>
    <geom name="button_rest" type="box" pos="0.78 0.34 0.0015" size="0.035 0.035 0.0015"
          rgba="0.85 0.1 0.1 1" class="env"/>

    <!-- RealSense D435i on a stand at the operator's side -->
    <body name="camera_stand" pos="1.05 0 0.62">
      <geom name="stand_pole" type="cylinder" pos="0.03 0 -0.33" size="0.012 0.32"
            rgba="0.2 0.2 0.2 1" class="visual"/>
      <geom name="d435i_body" type="box" size="0.0125 0.045 0.0125" rgba="0.15 0.15 0.15 1"
            class="visual"/>
      <camera name="d435i" pos="0 0 0" xyaxes="0 1 0 -0.71962 0 0.69437" fovy="58"/>
    </body>

    <!-- the simulated operator (sim.operator moves these mocap bodies; no collision) -->
    <body name="operator_torso" mocap="true" pos="1.35 0 0.25">
      <geom name="op_torso" type="capsule" fromto="0 0 -0.25 0 0 0.25" size="0.16"
            rgba="0.25 0.4 0.65 1" class="visual"/>
      <geom name="op_head" type="sphere" pos="0 0 0.45" size="0.1" rgba="0.9 0.75 0.62 1"
            class="visual"/>
    </body>
    <body name="operator_hand" mocap="true" pos="0.95 -0.25 0.25">
      <geom name="op_palm" type="box" size="0.045 0.04 0.012" rgba="0.9 0.75 0.62 1"
            class="visual" group="4"/>
      <geom name="op_fingers" type="box" pos="-0.07 0 0" size="0.03 0.038 0.008"
            rgba="0.9 0.75 0.62 1" class="visual" group="4"/>
    </body>
  </worldbody>
</mujoco>
