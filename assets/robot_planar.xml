<!-- GRITSbot X, planar fidelity. Structure and names only: magic_mj/scene.py sets every physical
     value (mass, inertia, gains, limits, sizes) from magic_mj/robot.py when it attaches a robot.
     The chassis moves in the plane (slide x, slide y, hinge yaw). Each wheel is a site at its
     contact point on the floor; `drive_*` is the wheel motor (a velocity servo on the wheel's
     ground speed along the heading, ctrl in wheel rad/s through gear 1/r) and `grip_*` the tyre's
     lateral grip (a damper on the contact point's side-slip velocity). Both are force-limited to
     the friction limit. -->
<mujoco model="gritsbot_x_planar">
  <worldbody>
    <body name="chassis">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>
      <geom name="hull" type="sphere" size="0.055" group="3"/>
      <geom name="shell" type="cylinder" size="0.05 0.03" pos="0 0 0.04" contype="0" conaffinity="0" group="1"/>
      <geom name="nose" type="box" size="0.012 0.02 0.004" pos="0.032 0 0.072" rgba="1 1 1 1" contype="0" conaffinity="0" group="1"/>
      <geom name="wheel_l_vis" type="cylinder" size="0.016 0.005" pos="0 0.0525 0.016" euler="90 0 0" rgba=".1 .1 .1 1" contype="0" conaffinity="0" group="1"/>
      <geom name="wheel_r_vis" type="cylinder" size="0.016 0.005" pos="0 -0.0525 0.016" euler="90 0 0" rgba=".1 .1 .1 1" contype="0" conaffinity="0" group="1"/>
      <site name="contact_l" pos="0 0.0525 0"/>
      <site name="contact_r" pos="0 -0.0525 0"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="drive_l" site="contact_l" gear="62.5 0 0 0 0 0" kv="0.001"/>
    <velocity name="drive_r" site="contact_r" gear="62.5 0 0 0 0 0" kv="0.001"/>
    <general name="grip_l" site="contact_l" gear="0 1 0 0 0 0" gainprm="0" biastype="affine" biasprm="0 0 -1"/>
    <general name="grip_r" site="contact_r" gear="0 1 0 0 0 0" gainprm="0" biastype="affine" biasprm="0 0 -1"/>
  </actuator>
</mujoco>
