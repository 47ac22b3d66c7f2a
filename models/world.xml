<!-- rover_mj world: ground, light, camera. Rovers, terrain zones and obstacles are
     added in code (rover_mj/world.py) with mujoco.MjSpec.
     Collision bits: ground contype=0 conaffinity=4 (wheels, contype 4, touch it);
     obstacles contype=0 conaffinity=6 (chassis bit 2 and wheel bit 4 touch them);
     rovers never touch each other (their conaffinity is 0). -->
<mujoco model="rover_mj_world">
  <!-- g = 3.7 m/s^2 (Mars) is the default; the scenario overrides option/gravity and timestep. -->
  <option timestep="0.001" gravity="0 0 -3.7" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.62 0.45 0.32" rgb2="0.58 0.42 0.30"
             width="512" height="512"/>
    <material name="ground" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 50" dir="0.2 0.3 -1" directional="true"/>
    <geom name="ground" type="plane" size="0 0 0.1" material="ground" contype="0" conaffinity="4"
          condim="3" friction="1 0.005 0.0001"/>
    <camera name="overview" pos="0 0 60" xyaxes="1 0 0 0 1 0" mode="fixed"/>
  </worldbody>
</mujoco>
