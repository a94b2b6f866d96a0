<!-- The station-calibration bar (scenes/rigs/calibration_bar.toml) free in an empty room:
     a floor and the bar on a free joint, carried along a motion file
     (scenes/motions/calibration/, played by twin/motion.py on the free joint).
     Body frame: on the floor midway between the feet, x along the bar, z up.  Geom groups:
     0 floor, 1 the bar (occludes), 2 the photodiode boards. -->
<mujoco model="calibration_bar">
  <option timestep="0.002"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="6 6 0.1" group="0" rgba="0.8 0.8 0.8 1"/>
    <body name="calbar" pos="0 0 0">
      <freejoint name="calbar_free"/>
      <geom name="bar" type="box" size="0.55 0.015 0.012" pos="0 0 0.018" group="1" rgba="0.7 0.7 0.75 1"/>
      <geom name="foot_l" type="box" size="0.015 0.03 0.003" pos="-0.45 0 0.003" group="1"/>
      <geom name="foot_r" type="box" size="0.015 0.03 0.003" pos="0.45 0 0.003" group="1"/>
      <geom name="board_l" type="box" size="0.025 0.025 0.0015" pos="-0.5 0 0.0315" group="2" rgba="0.1 0.5 0.1 1"/>
      <geom name="board_r" type="box" size="0.025 0.025 0.0015" pos="0.5 0 0.0315" group="2" rgba="0.1 0.5 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
