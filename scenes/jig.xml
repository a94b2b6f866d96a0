<!-- The paper's single-node measurement jig (section V.A): a table with a pegboard that sets
     the node's X in 5 cm and Y in 10 cm steps and a protractor that turns gamma about Z.
     World frame: origin at the jig's (0, 0) peg on the floor, z up, metres.
     The node is a mocap body: the twin places it at each jig pose.  Geom groups:
     0 floor, 1 occluding structure, 2 node boards (higher groups would be visual only). -->
<mujoco model="jig">
  <option timestep="0.002"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="5 5 0.1" group="0" rgba="0.8 0.8 0.8 1"/>
    <!-- table: top surface at z = 0.78; the node's photodiodes sit at jig.z_m = 0.80 -->
    <body name="table" pos="0.3 0.35 0">
      <geom name="table_top" type="box" size="0.45 0.45 0.01" pos="0 0 0.77" group="1" rgba="0.6 0.45 0.3 1"/>
      <geom name="leg_1" type="box" size="0.02 0.02 0.38" pos="0.4 0.4 0.38" group="1"/>
      <geom name="leg_2" type="box" size="0.02 0.02 0.38" pos="-0.4 0.4 0.38" group="1"/>
      <geom name="leg_3" type="box" size="0.02 0.02 0.38" pos="0.4 -0.4 0.38" group="1"/>
      <geom name="leg_4" type="box" size="0.02 0.02 0.38" pos="-0.4 -0.4 0.38" group="1"/>
    </body>
    <!-- the hardware stack: core board with the photodiode add-on on top (paper, fig. 7) -->
    <body name="node" mocap="true" pos="0.1 0.2 0.8">
      <geom name="node_stack" type="box" size="0.03 0.025 0.008" pos="0 0 -0.0085" group="2" rgba="0.1 0.5 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
