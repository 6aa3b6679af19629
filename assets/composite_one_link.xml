<mujoco model="composite_one_link">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.0001818181818" integrator="Euler" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 -2 3" dir="0 0.5 -1"/>
    <geom name="floor" type="plane" size="2 2 0.01" pos="0 0 -0.3" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <body name="link0_root" pos="0 0 0">
      <inertial pos="0 0 0.039676375" mass="0.007935275" diaginertia="4.187748097e-06 4.577237845e-06 4.371013979e-07"/>
      <joint type="hinge" axis="1 0 0" name="j0_motor" stiffness="0" damping="0.199" armature="0.004"/>
      <joint type="hinge" axis="1 0 0" name="j0_drive" stiffness="50" damping="0.05"/>
      <geom type="box" size="0.0125 0.003 0.039676375" pos="0 0 0.039676375" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
      <site name="link0_root" pos="0 0 0" size="0.004"/>
      <site name="link0_gauge" pos="0 0 0.02" size="0.004"/>
      <body name="link0_seg1" pos="0 0 0.07935275">
        <inertial pos="0 0 0.136925875" mass="0.027385175" diaginertia="0.000171227589 0.0001725717446 1.508466723e-06"/>
        <joint type="hinge" axis="1 0 0" name="link0_s1_x" stiffness="82.201824" damping="0.082201824"/>
        <joint type="hinge" axis="0 1 0" name="link0_s1_y" stiffness="1427.115" damping="1.427115"/>
        <geom type="box" size="0.0125 0.003 0.136925875" pos="0 0 0.136925875" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
        <body name="link0_seg2" pos="0 0 0.27385175">
          <inertial pos="0 0 0.13430425" mass="0.02686085" diaginertia="0.0001615826212 0.0001629010412 1.479585154e-06"/>
          <joint type="hinge" axis="1 0 0" name="link0_s2_x" stiffness="71.6058" damping="0.0716058"/>
          <joint type="hinge" axis="0 1 0" name="link0_s2_y" stiffness="1243.15625" damping="1.24315625"/>
          <geom type="box" size="0.0125 0.003 0.13430425" pos="0 0 0.13430425" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
          <body name="link0_seg3" pos="0 0 0.2686085">
            <inertial pos="0 0 0.1321225" mass="0.0264245" diaginertia="0.0001538377578 0.0001551347603 1.455549542e-06"/>
            <joint type="hinge" axis="1 0 0" name="link0_s3_x" stiffness="72.735048" damping="0.072735048"/>
            <joint type="hinge" axis="0 1 0" name="link0_s3_y" stiffness="1262.76125" damping="1.26276125"/>
            <geom type="box" size="0.0125 0.003 0.1321225" pos="0 0 0.1321225" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
            <body name="link0_tip" pos="0 0 0.264245">
              <inertial pos="0 0 0.1142710196" mass="0.0789042" diaginertia="6.058676912e-05 6.114603444e-05 5.128297183e-06"/>
              <joint type="hinge" axis="1 0 0" name="link0_s4_x" stiffness="72.140688" damping="0.072140688"/>
              <joint type="hinge" axis="0 1 0" name="link0_s4_y" stiffness="1252.4425" damping="1.2524425"/>
              <geom type="box" size="0.0125 0.003 0.056971" pos="0 0 0.056971" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
              <geom name="payload" type="box" size="0.01 0.01 0.01" pos="0 0 0.123942" rgba="0.8 0.3 0.2 1" contype="0" conaffinity="0"/>
              <site name="tip" pos="0 0 0.113942" size="0.006"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j0" joint="j0_motor" gear="1"/>
  </actuator>
  <sensor>
    <force name="link0_force" site="link0_gauge"/>
    <torque name="link0_torque" site="link0_root"/>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
    <framelinvel name="tip_vel" objtype="site" objname="tip"/>
  </sensor>
</mujoco>
