<!-- rover_mj reference rover: the paper's point mass (Sec. II.B, Eq. 8).
     A body on two planar slide joints (x, y) and two force motors (gear 1, newtons).
     Names the adapter needs (rover_mj/rovers/point_mass.py): joints "x", "y",
     actuators "fx", "fy", geom "hull", site "center".
     The hull touches obstacles only (contype 2, frictionless condim 1), never the ground
     or another rover; terrain friction is applied by the adapter as external force.
     The mass, the hull radius and F_max are overwritten per rover from the scenario;
     the values below are only placeholders that make the file compile on its own.
     ctrlrange/forcerange = +-F_max per axis are an outer guard: the controller
     saturates the force vector's norm (Eqs. 9-10). -->
<mujoco model="point_mass">
  <worldbody>
    <body name="base" pos="0 0 0.3">
      <joint name="x" type="slide" axis="1 0 0" damping="0" armature="0" frictionloss="0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0" armature="0" frictionloss="0"/>
      <inertial pos="0 0 0" mass="30" diaginertia="1 1 1"/>
      <geom name="hull" type="sphere" size="0.3" contype="2" conaffinity="0" condim="1" mass="0"
            rgba="0.85 0.85 0.9 1"/>
      <site name="center" pos="0 0 0" size="0.02"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="1" ctrllimited="true" ctrlrange="-45 45"
           forcelimited="true" forcerange="-45 45"/>
    <motor name="fy" joint="y" gear="1" ctrllimited="true" ctrlrange="-45 45"
           forcelimited="true" forcerange="-45 45"/>
  </actuator>
</mujoco>
