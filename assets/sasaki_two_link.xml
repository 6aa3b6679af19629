<mujoco model="sasaki_two_link">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.0001176470588" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 -2 3" dir="0 0.5 -1"/>
    <geom name="floor" type="plane" size="2 2 0.01" pos="0 0 -0.3" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <body name="link0_root" pos="0 0 0">
      <inertial pos="0 0 0.017457605" mass="0.02193787345" diaginertia="2.365765445e-06 2.365765445e-06 2.742234181e-07"/>
      <joint type="hinge" axis="0 0 1" name="j0_motor" stiffness="0" damping="2" armature="10.5"/>
      <joint type="hinge" axis="0 0 1" name="j0_drive" stiffness="23" damping="0.5"/>
      <joint type="hinge" axis="1 0 0" name="j1_motor" stiffness="0" damping="1" armature="0.37"/>
      <joint type="hinge" axis="1 0 0" name="j1_drive" stiffness="23" damping="0.5"/>
      <geom type="cylinder" size="0.005 0.017457605" pos="0 0 0.017457605" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
      <site name="link0_root" pos="0 0 0" size="0.004"/>
      <site name="link0_gauge" pos="0 0 0.02" size="0.004"/>
      <body name="link0_seg1" pos="0 0 0.03491521">
        <inertial pos="0 0 0.060247385" mass="0.07570909685" diaginertia="9.207481432e-05 9.207481432e-05 9.463637106e-07"/>
        <joint type="hinge" axis="1 0 0" name="link0_s1_x" stiffness="983.2942068" damping="0.1966588414"/>
        <joint type="hinge" axis="0 1 0" name="link0_s1_y" stiffness="983.2942068" damping="0.1966588414"/>
        <geom type="cylinder" size="0.005 0.060247385" pos="0 0 0.060247385" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
        <body name="link0_seg2" pos="0 0 0.12049477">
          <inertial pos="0 0 0.05909387" mass="0.07425954715" diaginertia="8.690435074e-05 8.690435074e-05 9.282443393e-07"/>
          <joint type="hinge" axis="1 0 0" name="link0_s2_x" stiffness="856.5450848" damping="0.171309017"/>
          <joint type="hinge" axis="0 1 0" name="link0_s2_y" stiffness="856.5450848" damping="0.171309017"/>
          <geom type="cylinder" size="0.005 0.05909387" pos="0 0 0.05909387" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
          <body name="link0_seg3" pos="0 0 0.11818774">
            <inertial pos="0 0 0.0581339" mass="0.07305321327" diaginertia="8.27522529e-05 8.27522529e-05 9.131651658e-07"/>
            <joint type="hinge" axis="1 0 0" name="link0_s3_x" stiffness="870.0530943" damping="0.1740106189"/>
            <joint type="hinge" axis="0 1 0" name="link0_s3_y" stiffness="870.0530943" damping="0.1740106189"/>
            <geom type="cylinder" size="0.005 0.0581339" pos="0 0 0.0581339" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
            <body name="link0_tip" pos="0 0 0.1162678">
              <inertial pos="0 0 0.04830451966" mass="0.4315004228" diaginertia="2.514363665e-05 2.514363665e-05 3.937552851e-07"/>
              <joint type="hinge" axis="1 0 0" name="link0_s4_x" stiffness="862.943389" damping="0.1725886778"/>
              <joint type="hinge" axis="0 1 0" name="link0_s4_y" stiffness="862.943389" damping="0.1725886778"/>
              <geom type="cylinder" size="0.005 0.02506724" pos="0 0 0.02506724" rgba="0.55 0.6 0.7 1" contype="0" conaffinity="0"/>
              <geom type="cylinder" size="0.025 0.03" pos="0 0 0.05013448" euler="0 1.5708 0" rgba="0.25 0.25 0.3 1" contype="0" conaffinity="0"/>
              <body name="link1_root" pos="0 0 0.05013448">
                <inertial pos="0 0 0.017457605" mass="0.00468181225" diaginertia="4.943493911e-07 4.943493911e-07 3.7454498e-08"/>
                <joint type="hinge" axis="1 0 0" name="j2_motor" stiffness="0" damping="1" armature="0.084"/>
                <joint type="hinge" axis="1 0 0" name="j2_drive" stiffness="23" damping="0.5"/>
                <geom type="cylinder" size="0.004 0.017457605" pos="0 0 0.017457605" rgba="0.8 0.8 0.85 1" contype="0" conaffinity="0"/>
                <site name="link1_root" pos="0 0 0" size="0.004"/>
                <site name="link1_gauge" pos="0 0 0.02" size="0.004"/>
                <body name="link1_seg1" pos="0 0 0.03491521">
                  <inertial pos="0 0 0.060247385" mass="0.01615725325" diaginertia="1.9613545e-05 1.9613545e-05 1.29258026e-07"/>
                  <joint type="hinge" axis="1 0 0" name="link1_s1_x" stiffness="151.5035259" damping="0.03030070518"/>
                  <joint type="hinge" axis="0 1 0" name="link1_s1_y" stiffness="151.5035259" damping="0.03030070518"/>
                  <geom type="cylinder" size="0.004 0.060247385" pos="0 0 0.060247385" rgba="0.8 0.8 0.85 1" contype="0" conaffinity="0"/>
                  <body name="link1_seg2" pos="0 0 0.12049477">
                    <inertial pos="0 0 0.05909387" mass="0.0158479015" diaginertia="1.851080047e-05 1.851080047e-05 1.26783212e-07"/>
                    <joint type="hinge" axis="1 0 0" name="link1_s2_x" stiffness="131.9743364" damping="0.02639486728"/>
                    <joint type="hinge" axis="0 1 0" name="link1_s2_y" stiffness="131.9743364" damping="0.02639486728"/>
                    <geom type="cylinder" size="0.004 0.05909387" pos="0 0 0.05909387" rgba="0.8 0.8 0.85 1" contype="0" conaffinity="0"/>
                    <body name="link1_seg3" pos="0 0 0.11818774">
                      <inertial pos="0 0 0.0581339" mass="0.015590455" diaginertia="1.762527093e-05 1.762527093e-05 1.2472364e-07"/>
                      <joint type="hinge" axis="1 0 0" name="link1_s3_x" stiffness="134.0556169" damping="0.02681112338"/>
                      <joint type="hinge" axis="0 1 0" name="link1_s3_y" stiffness="134.0556169" damping="0.02681112338"/>
                      <geom type="cylinder" size="0.004 0.0581339" pos="0 0 0.0581339" rgba="0.8 0.8 0.85 1" contype="0" conaffinity="0"/>
                      <body name="link1_tip" pos="0 0 0.1162678">
                        <inertial pos="0 0 0.06729564269" mass="0.106722578" diaginertia="4.08954942e-05 4.08954942e-05 2.672044729e-05"/>
                        <joint type="hinge" axis="1 0 0" name="link1_s4_x" stiffness="132.9601712" damping="0.02659203424"/>
                        <joint type="hinge" axis="0 1 0" name="link1_s4_y" stiffness="132.9601712" damping="0.02659203424"/>
                        <geom type="cylinder" size="0.004 0.02506724" pos="0 0 0.02506724" rgba="0.8 0.8 0.85 1" contype="0" conaffinity="0"/>
                        <geom name="payload" type="box" size="0.02 0.02 0.02" pos="0 0 0.07013448" rgba="0.8 0.3 0.2 1" contype="0" conaffinity="0"/>
                        <site name="tip" pos="0 0 0.05013448" size="0.006"/>
                      </body>
                    </body>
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
    <motor name="j0" joint="j0_motor" gear="1"/>
    <motor name="j1" joint="j1_motor" gear="1"/>
    <motor name="j2" joint="j2_motor" gear="1"/>
  </actuator>
  <sensor>
    <force name="link0_force" site="link0_gauge"/>
    <torque name="link0_torque" site="link0_root"/>
    <force name="link1_force" site="link1_gauge"/>
    <torque name="link1_torque" site="link1_root"/>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
    <framelinvel name="tip_vel" objtype="site" objname="tip"/>
  </sensor>
</mujoco>
