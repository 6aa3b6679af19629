<mujoco model="abduljabbar_one_link">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.002" integrator="Euler" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 -2 3" dir="0 0.5 -1"/>
    <geom name="floor" type="plane" size="2 2 0.01" pos="0 0 -0.3" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <body name="link0_root" pos="0 0 0">
      <inertial pos="0 0 0.039676375" mass="0.00778609183" diaginertia="4.101881182e-06 4.089715414e-06 2.027628081e-08"/>
      <joint type="hinge" axis="1 0 0" name="j0_motor" stiffness="0" damping="0" armature="0.00032063"/>
      <geom type="box" size="0.00125 0.0025 0.039676375" pos="0 0 0.039676375" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
      <site name="link0_root" pos="0 0 0" size="0.004"/>
      <site name="link0_gauge" pos="0 0 0.02" size="0.004"/>
      <body name="link0_seg1" pos="0 0 0.07935275">
        <inertial pos="0 0 0.136925875" mass="0.02687033371" diaginertia="0.0001679838791 0.0001679418942 6.997482737e-08"/>
        <joint type="hinge" axis="1 0 0" name="link0_s1_x" stiffness="0.761128" damping="0"/>
        <joint type="hinge" axis="0 1 0" name="link0_s1_y" stiffness="0.190282" damping="0"/>
        <geom type="box" size="0.00125 0.0025 0.136925875" pos="0 0 0.136925875" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
        <body name="link0_seg2" pos="0 0 0.27385175">
          <inertial pos="0 0 0.13430425" mass="0.02635586602" diaginertia="0.0001585207084 0.0001584795273 6.863506776e-08"/>
          <joint type="hinge" axis="1 0 0" name="link0_s2_x" stiffness="0.6630166667" damping="0"/>
          <joint type="hinge" axis="0 1 0" name="link0_s2_y" stiffness="0.1657541667" damping="0"/>
          <geom type="box" size="0.00125 0.0025 0.13430425" pos="0 0 0.13430425" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
          <body name="link0_seg3" pos="0 0 0.2686085">
            <inertial pos="0 0 0.1321225" mass="0.0259277194" diaginertia="0.0001509218409 0.0001508813288 6.75201026e-08"/>
            <joint type="hinge" axis="1 0 0" name="link0_s3_x" stiffness="0.6734726667" damping="0"/>
            <joint type="hinge" axis="0 1 0" name="link0_s3_y" stiffness="0.1683681667" damping="0"/>
            <geom type="box" size="0.00125 0.0025 0.1321225" pos="0 0 0.1321225" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
            <body name="link0_tip" pos="0 0 0.264245">
              <inertial pos="0 0 0.09782297641" mass="0.03570998904" diaginertia="3.938298247e-05 3.936551374e-05 1.313228881e-07"/>
              <joint type="hinge" axis="1 0 0" name="link0_s4_x" stiffness="0.6679693333" damping="0"/>
              <joint type="hinge" axis="0 1 0" name="link0_s4_y" stiffness="0.1669923333" damping="0"/>
              <geom type="box" size="0.00125 0.0025 0.056971" pos="0 0 0.056971" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
              <geom name="payload" type="box" size="0.0025 0.0025 0.0025" pos="0 0 0.116442" rgba="0.8 0.3 0.2 1" contype="0" conaffinity="0"/>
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
