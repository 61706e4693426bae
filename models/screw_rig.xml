<!--
  Screw test rig: the drill's drive train (rotor, clutch, spindle: same inertias, bit and tcp as
  models/drill.xml) on a carriage
  above one threaded hole, so the thread, clutch, engagement and cam-out can be measured under a
  known, held axial force without the arm and its controller (sim.scenarios.screw_physics, tests).
  sim.world.add_screw attaches models/screw.xml at site "hole_0".

  Carriage "rig": slides rig_x, rig_y (lateral springs, like the arm's Cartesian stiffness; their
  stiffness, damping and the spring's rest point = the bit's lateral offset are set by
  sim.scenarios.screw_physics.ScrewRig from RigConfig) and rig_z (vertical, axial force applied
  on it). Body "drill" (bit pointing down, -z of the world) can be tilted about x by the rig.
  Units SI, world z up, hole_0 at the origin.
-->
<mujoco model="screw_rig">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="1"/>
  <worldbody>
    <geom name="plate_g" type="box" pos="0 0 -0.01" size="0.05 0.05 0.01" contype="1"
          conaffinity="2"/>
    <site name="hole_0" pos="0 0 0"/>
    <body name="rig" pos="0 0 0.0265">
      <joint name="rig_x" type="slide" axis="1 0 0" stiffness="1000" damping="72"/>
      <joint name="rig_y" type="slide" axis="0 1 0" stiffness="1000" damping="72"/>
      <joint name="rig_z" type="slide" axis="0 0 1" damping="50"/>
      <inertial pos="0 0 0" mass="1.28" diaginertia="0.01 0.01 0.01"/>
      <body name="drill" quat="0 1 0 0">
        <site name="tcp" pos="0 0 0.005"/>
        <body name="drill_rotor">
          <joint name="drill_rotor" type="hinge" axis="0 0 1" armature="5e-3" damping="0.0005"
                 frictionloss="0.01"/>
          <inertial pos="0 0 0" mass="0.02" diaginertia="2e-6 2e-6 2e-6"/>
          <body name="spindle">
            <joint name="spindle" type="hinge" axis="0 0 1" frictionloss="1.2"
                   solreffriction="0.002 1" solimpfriction="0.99 0.999 0.001"/>
            <inertial pos="0 0 0" mass="0.1" diaginertia="2.0e-4 2.0e-4 2.0e-5"/>
            <geom name="bit_tip" type="sphere" pos="0 0 0.0025" size="0.0025" contype="2"
                  condim="1" conaffinity="1" solref="0.005 1" solimp="0.99 0.999 0.0005"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- DC motor line tau = stall*u - (stall/omega_0)*omega on the rotor; sim.screw sets the
         numbers from DrillConfig. Velocity term is an actuator bias: integrated implicitly. -->
    <general name="drill_motor" joint="drill_rotor" gaintype="fixed" gainprm="5"
             biastype="affine" biasprm="0 0 -0.1194" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
