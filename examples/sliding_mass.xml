<!-- A 1 kg puck sliding on a table, pushed by two force actuators along x and y.
     What stlqp's double-integrator model (examples/sliding_mass.toml) leaves out:
     viscous damping 0.1 N s/m and dry friction 0.05 N on each slide joint, and
     MuJoCo's own integrator at a 2 ms timestep. The actuators saturate at 2 N,
     the spec's input limits. Contacts are off: the puck floats at table height,
     its friction is the joints'. Joint and actuator names are the spec's state
     and input names (docs/mujoco.md). -->
<mujoco model="sliding mass">
  <option timestep="0.002" integrator="implicitfast"/>
  <worldbody>
    <geom name="table" type="plane" size="12 12 0.1" rgba="0.85 0.85 0.8 1" contype="0" conaffinity="0"/>
    <body name="puck" pos="0 0 0.05">
      <joint name="px" type="slide" axis="1 0 0" damping="0.1" frictionloss="0.05"/>
      <joint name="py" type="slide" axis="0 1 0" damping="0.1" frictionloss="0.05"/>
      <geom type="cylinder" size="0.1 0.05" mass="1" contype="0" conaffinity="0" rgba="0.2 0.4 0.8 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="ax" joint="px" gear="1" ctrllimited="true" ctrlrange="-2 2"/>
    <motor name="ay" joint="py" gear="1" ctrllimited="true" ctrlrange="-2 2"/>
  </actuator>
</mujoco>
