<!--
  Franka Emika Panda, written from its public kinematics and inertial parameters.

  Kinematics: modified (Craig) DH parameters of the Franka documentation,
    joint  a [m]     d [m]   alpha [rad]
    1      0         0.333   0
    2      0         0       -pi/2
    3      0         0.316   pi/2
    4      0.0825    0       pi/2
    5      -0.0825   0.384   -pi/2
    6      0         0       pi/2
    7      0.088     0       pi/2
    flange 0         0.107   0
  Each body frame IS the DH frame i: pos = (a, 0, 0) + RotX(alpha)(0, 0, d), quat = RotX(alpha),
  hinge about the body z axis (RotZ(theta) commutes with TransZ(d)).
  Inertials: link masses, centres of mass and inertia tensors in the link (DH) frames as published
  with franka_ros (franka_description), the values also used by Gaz et al. (RA-L 2019) as prior.
  Actuators: direct joint torque (motor), limits 87,87,87,87,12,12,12 N m.
  Joint damping / armature: viscous friction of the order identified by Gaz et al. (0.05-0.1
  N m s/rad) and the reflected rotor inertia. The Coulomb friction that the Panda's inner torque
  loop leaves uncompensated is applied by sim.world on the motor side of the joint torque sensors
  (it is in tau_J, as on the real arm), so MuJoCo's frictionloss is not used here.
  Geometry: capsules sized like the real links (no meshes).
  Units: SI. Collision classes: robot geoms contype=2 conaffinity=1 (collide with the environment,
  which is contype=1 conaffinity=2, never with themselves).
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="panda">
      <!-- the range is a mechanical end stop: a stiff limit constraint (2 ms), not a soft one -->
      <joint damping="0.1" armature="0.1" solreflimit="0.002 1" solimplimit="0.95 0.99 0.001"/>
      <geom type="capsule" contype="2" conaffinity="1" rgba="0.95 0.95 0.95 1" group="1"
            density="0" condim="3" friction="0.6 0.005 0.0001"/>
      <default class="panda_wrist">
        <joint damping="0.05" armature="0.05"/>
      </default>
      <default class="panda_dark">
        <geom rgba="0.25 0.25 0.27 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-07 0.00015 8.2299e-06"/>
      <geom name="link0_c" fromto="-0.06 0 0.03 0.0 0 0.03" size="0.11" class="panda_dark"/>
      <site name="X_B" pos="0 0 0" size="0.01" rgba="1 1 1 0"/>

      <body name="link1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684"
                  fullinertia="0.70337 0.70661 0.0091170 -0.00013900 0.0067720 0.019169"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom name="link1_c" fromto="0 0 -0.26 0 0 -0.06" size="0.06"/>
        <geom name="link1_s" fromto="0 -0.06 0 0 0.06 0" size="0.06"/>

        <body name="link2" pos="0 0 0" quat="0.70710678 -0.70710678 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926"
                    fullinertia="0.0079620 0.028110 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628"/>
          <geom name="link2_c" fromto="0 0 0 0 -0.25 0" size="0.06"/>

          <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom name="link3_c" fromto="0 0 -0.2 0 0 -0.05" size="0.06"/>
            <geom name="link3_s" fromto="0.0825 0 -0.05 0.0825 0 0.05" size="0.055"/>

            <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
              <geom name="link4_c" fromto="-0.0825 0.05 0 -0.0825 0.25 0" size="0.055"/>

              <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" class="panda_wrist"/>
                <geom name="link5_c" fromto="0 0 -0.26 0 0 -0.12" size="0.06"/>
                <geom name="link5_b" fromto="0 0.08 -0.12 0 0.08 -0.05" size="0.025"/>

                <body name="link6" pos="0 0 0" quat="0.70710678 0.70710678 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" class="panda_wrist"/>
                  <geom name="link6_c" fromto="0 0 -0.03 0 0 0.01" size="0.055" class="panda_dark"/>
                  <geom name="link6_s" fromto="0.0 0 0 0.088 0 0" size="0.045"/>

                  <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" class="panda_wrist"/>
                    <geom name="link7_c" fromto="0 0 0.0 0 0 0.09" size="0.045" class="panda_dark"/>
                    <geom name="flange_g" type="cylinder" pos="0 0 0.1" size="0.031 0.007"
                          class="panda_dark"/>
                    <!-- X_E: the flange frame, d = 0.107 m along the link-7 axis -->
                    <site name="X_E" pos="0 0 0.107" size="0.012" rgba="1 0.5 0 0"/>
                    <!-- touch point on the robot side of the F/T sensor: seen by the joint
                         torques only (a hand on the wrist, 3.7 cm before the flange) -->
                    <site name="touch_flange" pos="0 0 0.07" size="0.015" rgba="0.2 0.6 1 0.4"/>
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
    <motor name="tau1" joint="joint1" ctrlrange="-87 87"/>
    <motor name="tau2" joint="joint2" ctrlrange="-87 87"/>
    <motor name="tau3" joint="joint3" ctrlrange="-87 87"/>
    <motor name="tau4" joint="joint4" ctrlrange="-87 87"/>
    <motor name="tau5" joint="joint5" ctrlrange="-12 12"/>
    <motor name="tau6" joint="joint6" ctrlrange="-12 12"/>
    <motor name="tau7" joint="joint7" ctrlrange="-12 12"/>
  </actuator>
</mujoco>
