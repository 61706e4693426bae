<!--
  Tool chain at the Panda flange: ATI Mini45 F/T sensor, then an electric drill (1.3 kg) with a
  5 mm hex (Allen) bit for M6 socket-head screws.

  Frames (all z axes along the bit, pointing away from the robot):
    ft_sensor  body on the flange (robot side of the measuring plane), Mini45: 45 mm x 15.7 mm,
               0.0917 kg.
    X_T        site at the tool-side face of the sensor = origin of body "drill". The force/torque
               sensors "ft_force"/"ft_torque" measure the wrench between the drill subtree and the
               sensor, expressed in X_T.
    spindle    the drill's output shaft (hinge "spindle" about +z, relative to "drill_rotor"):
               chuck + bit, 2e-5 kg m^2 about the axis; the motor and gears sit behind the
               clutch (body "drill_rotor").
    tcp        the bit tip (X_C, the controlled point), 0.23 m from X_T.
  Drill housing: motor and gearbox along the axis, pistol grip and battery offset along +y, so the
  centre of mass sits off the axis (0, 0.035, 0.075) in X_T, as on a hand drill.
  The motor ("drill_motor"): a DC motor line on "drill_rotor"; the clutch between rotor and
  spindle slips above its setting (Coulomb friction of the spindle hinge, solved implicitly).
-->
<mujoco model="drill">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="tool">
      <geom contype="2" conaffinity="1" condim="3" group="1" density="0"
            friction="0.6 0.005 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="ft_sensor" childclass="tool">
      <inertial pos="0 0 0.00785" mass="0.0917" diaginertia="2.5e-5 2.5e-5 2.3e-5"/>
      <geom name="ft_sensor_g" type="cylinder" pos="0 0 0.00785" size="0.0225 0.00785"
            rgba="0.55 0.57 0.6 1"/>
      <body name="drill" pos="0 0 0.0157">
        <site name="X_T" pos="0 0 0" size="0.012" rgba="0 1 0.4 0"/>
        <inertial pos="0 0.035 0.075" mass="1.18" diaginertia="0.0062 0.0048 0.0026"/>
        <geom name="drill_mount" type="cylinder" pos="0 0 0.005" size="0.03 0.005"
              rgba="0.2 0.2 0.22 1"/>
        <geom name="drill_motor_g" type="cylinder" pos="0 0 0.08" size="0.032 0.07"
              rgba="0.85 0.45 0.1 1"/>
        <geom name="drill_grip" type="box" pos="0 0.075 0.07" size="0.018 0.05 0.025"
              rgba="0.15 0.15 0.15 1"/>
        <geom name="drill_battery" type="box" pos="0 0.13 0.07" size="0.04 0.02 0.045"
              rgba="0.15 0.15 0.15 1"/>
        <!-- touch point on the drill: seen by both the F/T sensor and the joint torques -->
        <site name="touch_tool" pos="0 0.04 0.1" size="0.015" rgba="1 0.3 0.3 0.4"/>
        <!-- X_C: the bit tip, on the (non-rotating) housing so its frame does not spin -->
        <site name="tcp" pos="0 0 0.23" size="0.004" rgba="1 1 0 0.8"/>
        <!-- drive train: "drill_rotor" = motor + gearbox output (the motor rotor's inertia
             reflected through the ~1:50 low gear as armature, 5e-3 kg m^2); the clutch couples
             it to "spindle" (chuck + bit, 2e-5 kg m^2 about the axis) by Coulomb friction on
             the spindle hinge, frictionloss = the clutch setting (sim.screw sets it) -->
        <body name="drill_rotor" pos="0 0 0.16">
          <joint name="drill_rotor" type="hinge" axis="0 0 1" armature="5e-3" damping="0.0005"
                 frictionloss="0.01"/>
          <inertial pos="0 0 0.005" mass="0.02" diaginertia="2e-6 2e-6 2e-6"/>
          <body name="spindle">
            <joint name="spindle" type="hinge" axis="0 0 1" frictionloss="1.2"
                   solreffriction="0.002 1" solimpfriction="0.99 0.999 0.001"/>
            <inertial pos="0 0 0.02" mass="0.1" diaginertia="2.0e-4 2.0e-4 2.0e-5"/>
            <geom name="chuck" type="cylinder" pos="0 0 0.012" size="0.018 0.012"
                  rgba="0.3 0.3 0.32 1"/>
            <geom name="bit" type="cylinder" pos="0 0 0.0455" size="0.0025 0.0215"
                  rgba="0.7 0.7 0.75 1" contype="0" conaffinity="0"/>
            <!-- collision of the bit end: the 5 mm hex key seen as its inscribed sphere;
                 frictionless (the hex flanks' torque is sim.screw's hex lock). Contact time
                 constant 5 ms: it stands for the axial compliance of bit, chuck and gearbox
                 bearings (about 1e6 N/m in the rig); at 3 ms the adaptive loop at
                 K_f z = 0.005 falls into a contact limit cycle -->
            <geom name="bit_tip" type="sphere" pos="0 0 0.0675" size="0.0025"
                  rgba="0.7 0.7 0.75 1" condim="1" solref="0.005 1" solimp="0.99 0.999 0.0005"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- DC motor line tau = stall*u - (stall/omega_0)*omega on the rotor; sim.screw sets
         the numbers from DrillConfig. Velocity term is an actuator bias: integrated implicitly. -->
    <general name="drill_motor" joint="drill_rotor" gaintype="fixed" gainprm="5"
             biastype="affine" biasprm="0 0 -0.1194" ctrlrange="-1 1"/>
  </actuator>
  <sensor>
    <force name="ft_force" site="X_T"/>
    <torque name="ft_torque" site="X_T"/>
  </sensor>
</mujoco>
