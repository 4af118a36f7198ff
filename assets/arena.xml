<!-- The Robotarium testbed floor, lights and cameras. Walls, goals, robots and the ball are
     added by magic_mj/scene.py. Units: metres. -->
<mujoco model="robotarium_arena">
  <visual>
    <global offwidth="1920" offheight="1080"/>
    <quality shadowsize="2048"/>
    <headlight ambient=".4 .4 .4" diffuse=".5 .5 .5" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".86 .86 .84" rgb2=".80 .80 .78" width="512" height="512" mark="edge" markrgb=".6 .6 .6"/>
    <material name="floor" texture="grid" texrepeat="16 10" reflectance="0"/>
    <material name="wall" rgba=".35 .35 .38 1"/>
    <material name="goal" rgba=".95 .95 .95 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0 0 4" dir="0 0 -1" diffuse=".6 .6 .6" castshadow="false"/>
    <geom name="floor" type="plane" size="1.7 1.1 0.05" material="floor" contype="0" conaffinity="0"/>
    <camera name="top" pos="0 0 3.4" xyaxes="1 0 0 0 1 0" fovy="41"/>
    <camera name="perspective" pos="0 -2.31 2.76" xyaxes="1 0 0 0 0.766 0.643" fovy="45"/>
  </worldbody>
</mujoco>
