<!-- GRITSbot X, wheeled (reference) fidelity. Structure and names only: magic_mj/scene.py sets
     the physical values from magic_mj/robot.py. Free-joint chassis, two hinge wheels driven by
     velocity motors (ctrl in rad/s), two frictionless ball casters; wheels and casters touch the
     floor through friction contacts. The hull sphere collides with robots, ball and walls only. -->
<mujoco model="gritsbot_x_wheeled">
  <worldbody>
    <body name="chassis">
      <freejoint name="root"/>
      <inertial pos="0 0 0.01" mass="1" diaginertia="1 1 1"/>
      <geom name="hull" type="sphere" size="0.055" group="3"/>
      <geom name="shell" type="cylinder" size="0.05 0.03" pos="0 0 0.024" contype="0" conaffinity="0" group="1"/>
      <geom name="nose" type="box" size="0.012 0.02 0.004" pos="0.032 0 0.056" rgba="1 1 1 1" contype="0" conaffinity="0" group="1"/>
      <geom name="caster_f" type="sphere" size="0.006" pos="0.04 0 -0.01" condim="1" group="3"/>
      <geom name="caster_b" type="sphere" size="0.006" pos="-0.04 0 -0.01" condim="1" group="3"/>
      <body name="wheel_l" pos="0 0.0525 0">
        <joint name="wheel_l" type="hinge" axis="0 1 0"/>
        <geom name="tyre_l" type="sphere" size="0.016" group="3"/>
        <geom name="wheel_l_vis" type="cylinder" size="0.016 0.005" euler="90 0 0" rgba=".1 .1 .1 1" contype="0" conaffinity="0" group="1" mass="0"/>
      </body>
      <body name="wheel_r" pos="0 -0.0525 0">
        <joint name="wheel_r" type="hinge" axis="0 1 0"/>
        <geom name="tyre_r" type="sphere" size="0.016" group="3"/>
        <geom name="wheel_r_vis" type="cylinder" size="0.016 0.005" euler="90 0 0" rgba=".1 .1 .1 1" contype="0" conaffinity="0" group="1" mass="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="drive_l" joint="wheel_l" kv="0.001"/>
    <velocity name="drive_r" joint="wheel_r" kv="0.001"/>
  </actuator>
</mujoco>
