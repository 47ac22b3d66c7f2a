<!-- rover_mj wheeled rover: two-wheel differential drive with a front caster.
     Adapter: rover_mj/rovers/diff_drive.py (model = "diff_drive").

     Names the adapter needs (all under the rover's prefix "<name>/"):
       body     "chassis"      root body, free joint "root"; its origin is the axle midpoint P,
                               its +X axis the heading s
       joint    "root"         free joint of the chassis
       body     "left_wheel", "right_wheel"   at (0, +b, 0) and (0, -b, 0) in the chassis frame
       joint    "left_spin", "right_spin"     wheel hinges, axis +Y (positive = rolling forward)
       geom     "left_tire", "right_tire"     sphere collision geoms of radius r (one contact each)
       geom     "caster"       front caster sphere: condim 1, priority 1, friction 0
       geom     "hull"         chassis box: touches obstacles only
       actuator "left_motor", "right_motor"   torque motors on the wheel hinges, gear 1 (N m)

     Collision bits (see models/world.xml): tires and caster contype 4 conaffinity 0 (they touch
     the ground, conaffinity 4, and obstacles, conaffinity 6); hull contype 2 conaffinity 0
     (obstacles only); rovers never touch each other.

     The adapter overwrites per rover from the scenario: total mass m (chassis + wheels), wheel
     radius r, track 2 b, CoM offset c ahead of the axle (chassis inertial position), caster
     position, hull size, and ctrlrange = forcerange = +-F_max r / 2 on both motors (straight ahead
     the drive force limit is then F_max). The values below are placeholders (m = 30 kg, r = 0.1,
     b = 0.25, c = 0.1, F_max = 45 N) that make the file compile on its own.

     Terrain: rolling resistance and viscous drag act at the wheel hinges, rewritten every step
     by the adapter (dof_frictionloss = mu m g r / 2, dof_damping = beta m g r^2 / 2); the tight
     solreffriction / solimpfriction make the Coulomb part a stiff stiction. Lateral grip is the
     tire-ground contact friction. -->
<mujoco model="diff_drive">
  <worldbody>
    <body name="chassis" pos="0 0 0.1">
      <freejoint name="root"/>
      <inertial pos="0.10714 0 0" mass="28" diaginertia="0.4 0.9 1.2"/>
      <geom name="hull" type="box" size="0.3 0.18 0.05" pos="0.05 0 0.06" contype="2"
            conaffinity="0" condim="1" mass="0" rgba="0.85 0.85 0.9 1"/>
      <geom name="caster" type="sphere" size="0.03" pos="0.3 0 -0.07" contype="4" conaffinity="0"
            condim="1" priority="1" friction="0 0 0" mass="0" rgba="0.3 0.3 0.3 1"/>
      <site name="axle" pos="0 0 0" size="0.02"/>
      <body name="left_wheel" pos="0 0.25 0">
        <joint name="left_spin" type="hinge" axis="0 1 0" damping="0" armature="0"
               frictionloss="0" solreffriction="0.004 1" solimpfriction="0.999 0.9999 0.001"/>
        <inertial pos="0 0 0" mass="1" diaginertia="0.0027 0.005 0.0027"/>
        <geom name="left_tire" type="sphere" size="0.1" contype="4" conaffinity="0" condim="3"
              friction="1 0.005 0.0001" mass="0" rgba="0.15 0.15 0.15 1"/>
      </body>
      <body name="right_wheel" pos="0 -0.25 0">
        <joint name="right_spin" type="hinge" axis="0 1 0" damping="0" armature="0"
               frictionloss="0" solreffriction="0.004 1" solimpfriction="0.999 0.9999 0.001"/>
        <inertial pos="0 0 0" mass="1" diaginertia="0.0027 0.005 0.0027"/>
        <geom name="right_tire" type="sphere" size="0.1" contype="4" conaffinity="0" condim="3"
              friction="1 0.005 0.0001" mass="0" rgba="0.15 0.15 0.15 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="left_motor" joint="left_spin" gear="1" ctrllimited="true" ctrlrange="-2.25 2.25"
           forcelimited="true" forcerange="-2.25 2.25"/>
    <motor name="right_motor" joint="right_spin" gear="1" ctrllimited="true" ctrlrange="-2.25 2.25"
           forcelimited="true" forcerange="-2.25 2.25"/>
  </actuator>
</mujoco>
