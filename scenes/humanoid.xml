<!--
  Humanoid for the Lighthouse V1 body-tracking twin: a kinematic model (played back from
  scenes/motions/*.toml, never simulated with contact dynamics) whose geoms occlude the
  stations' sweeps the way a body does, carrying the paper's five receiver nodes
  (sec. V.B, figs 11/12: plexus, both upper legs, both lower legs).

  Frames. World: z up. Body at rest: faces +x, y to its left, z up; every joint frame is
  parallel to the pelvis frame when all joint angles are 0 (standing, arms hanging, palms
  facing the thighs). The root (free joint) is the pelvis frame, its origin midway between
  the hip joint centres.

  Proportions: stature H = 1.75 m. Segment lengths and landmark heights are the fractions
  of H in D. A. Winter, "Biomechanics and Motor Control of Human Movement", 4th ed. (Wiley,
  2009), fig. 4.1 (after Drillis & Contini, 1966):
    hip joint (greater trochanter) 0.530 H = 0.9275 m   knee 0.285 H = 0.4988 m
    ankle 0.039 H = 0.0683 m    shoulder 0.818 H = 1.4315 m    chin 0.870 H = 1.5225 m
    thigh 0.245 H = 0.4288 m    shank 0.246 H = 0.4305 m    foot length 0.152 H = 0.266 m
    foot width 0.055 H = 0.096 m    upper arm 0.186 H = 0.3255 m    forearm 0.146 H = 0.2555 m
    hand 0.108 H = 0.189 m    shoulder width 0.259 H = 0.453 m    chest width 0.174 H = 0.305 m
    hip width 0.191 H = 0.334 m    head (chin to vertex) 0.130 H = 0.2275 m
  Assumed (not in the table, typical adult male values): hip joint centres 0.18 m apart,
  spine joints (L5/S1 0.10 m and T12/L1 0.27 m above the hip joint line, C7 at 1.4675 m),
  chest depth 0.22 m, limb girths (capsule radii). See docs/humanoid.md.

  Joint ranges (degrees) follow the normal adult ranges of motion of the American Academy of
  Orthopaedic Surgeons ("Joint Motion: Method of Measuring and Recording", 1965); the
  thoracolumbar totals are split between lumbar and thorax joints. Signs: flexion positive
  for hip/shoulder/lumbar/thorax/knee/elbow, ankle dorsiflexion and toe (MTP) extension
  positive, abduction and internal rotation positive (both sides), lumbar/thorax bend and
  rotation positive to the left. Three-dof joints are three hinges applied in the order flex, abd/bend, rot.

  Geom groups: 0 floor, 1 body (the occluders a ray cast selects), 2 node boards.
  Nodes: body node_<name> with a site of the same name; its frame has z along the outward
  surface normal, x towards the proximal end of the segment (up at rest), y = z cross x;
  the origin is the centre of the 50 x 50 x 3 mm board.
-->
<mujoco model="humanoid">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002"/>

  <default>
    <geom contype="0" conaffinity="0" density="1000"/>
    <default class="body">
      <geom group="1" rgba="0.80 0.65 0.55 1"/>
      <!-- armature keeps the mass matrix regular when two hinge axes of a 3-dof joint align
           (gimbal lock, e.g. shoulder abducted 90 deg); it has no effect on playback -->
      <joint type="hinge" limited="true" armature="0.01"/>
    </default>
    <default class="node">
      <geom type="box" size="0.025 0.025 0.0015" group="2" rgba="0.1 0.7 0.2 1"/>
      <site type="box" size="0.025 0.025 0.0015" group="2" rgba="0.1 0.7 0.2 0.3"/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="6 6 0.05" group="0" rgba="0.5 0.5 0.5 1"/>

    <body name="pelvis" pos="0 0 0.9275" childclass="body">
      <freejoint name="root"/>
      <geom name="pelvis" type="ellipsoid" pos="-0.01 0 0.04" size="0.10 0.167 0.10"/>

      <!-- lumbar spine, L5/S1 -->
      <body name="abdomen" pos="0 0 0.10">
        <joint name="lumbar_flex" axis="0 1 0" range="-15 50"/>
        <joint name="lumbar_bend" axis="-1 0 0" range="-20 20"/>
        <joint name="lumbar_rot" axis="0 0 1" range="-15 15"/>
        <geom name="abdomen" type="ellipsoid" pos="0 0 0.07" size="0.10 0.14 0.11"/>

        <!-- thoracic spine, T12/L1 -->
        <body name="thorax" pos="0 0 0.17">
          <joint name="thorax_flex" axis="0 1 0" range="-10 30"/>
          <joint name="thorax_bend" axis="-1 0 0" range="-15 15"/>
          <joint name="thorax_rot" axis="0 0 1" range="-30 30"/>
          <!-- chest: 0.22 m deep, chest width 0.174 H less the arms' clearance, centred at
               the sternum node height 1.25 m (0.714 H) so the node sits on its equator -->
          <geom name="chest" type="ellipsoid" pos="0 0 0.0525" size="0.11 0.145 0.21"/>
          <geom name="shoulder_girdle" type="capsule" fromto="-0.01 -0.17 0.21 -0.01 0.17 0.21" size="0.055"/>

          <body name="node_chest" pos="0.1115 0 0.0525" xyaxes="0 0 1 0 -1 0">
            <geom name="node_chest" class="node"/>
            <site name="node_chest" class="node"/>
          </body>

          <!-- neck, C7/T1 -->
          <body name="head" pos="0 0 0.27">
            <joint name="neck" type="ball" range="0 70"/>
            <geom name="neck" type="capsule" fromto="0 0 0 0 0 0.07" size="0.055"/>
            <geom name="head" type="ellipsoid" pos="0.01 0 0.1685" size="0.098 0.078 0.114"/>
          </body>

          <!-- right arm; shoulder joint centres 0.38 m apart so that the upper arm's outer
               surface spans the shoulder width 0.259 H -->
          <body name="upper_arm_r" pos="0 -0.19 0.234">
            <joint name="shoulder_r_flex" axis="0 -1 0" range="-50 180"/>
            <joint name="shoulder_r_abd" axis="-1 0 0" range="-30 180"/>
            <joint name="shoulder_r_rot" axis="0 0 1" range="-90 70"/>
            <geom name="upper_arm_r" type="capsule" fromto="0 0 -0.02 0 0 -0.3055" size="0.042"/>
            <body name="forearm_r" pos="0 0 -0.3255">
              <joint name="elbow_r" axis="0 -1 0" range="0 150"/>
              <geom name="forearm_r" type="capsule" fromto="0 0 -0.01 0 0 -0.2405" size="0.036"/>
              <geom name="hand_r" type="box" pos="0 0 -0.35" size="0.042 0.015 0.0945"/>
            </body>
          </body>

          <!-- left arm (mirror image) -->
          <body name="upper_arm_l" pos="0 0.19 0.234">
            <joint name="shoulder_l_flex" axis="0 -1 0" range="-50 180"/>
            <joint name="shoulder_l_abd" axis="1 0 0" range="-30 180"/>
            <joint name="shoulder_l_rot" axis="0 0 -1" range="-90 70"/>
            <geom name="upper_arm_l" type="capsule" fromto="0 0 -0.02 0 0 -0.3055" size="0.042"/>
            <body name="forearm_l" pos="0 0 -0.3255">
              <joint name="elbow_l" axis="0 -1 0" range="0 150"/>
              <geom name="forearm_l" type="capsule" fromto="0 0 -0.01 0 0 -0.2405" size="0.036"/>
              <geom name="hand_l" type="box" pos="0 0 -0.35" size="0.042 0.015 0.0945"/>
            </body>
          </body>
        </body>
      </body>

      <!-- right leg -->
      <body name="thigh_r" pos="0 -0.09 0">
        <joint name="hip_r_flex" axis="0 -1 0" range="-30 120"/>
        <joint name="hip_r_abd" axis="-1 0 0" range="-30 45"/>
        <joint name="hip_r_rot" axis="0 0 1" range="-45 45"/>
        <geom name="thigh_r" type="capsule" fromto="0 0 -0.02 0 0 -0.4088" size="0.075"/>
        <body name="node_thigh_r" pos="0.0765 0 -0.20" xyaxes="0 0 1 0 -1 0">
          <geom name="node_thigh_r" class="node"/>
          <site name="node_thigh_r" class="node"/>
        </body>
        <body name="shank_r" pos="0 0 -0.42875">
          <joint name="knee_r" axis="0 1 0" range="0 135"/>
          <geom name="shank_r" type="capsule" fromto="0 0 -0.02 0 0 -0.3905" size="0.055"/>
          <body name="node_shank_r" pos="0.0565 0 -0.18" xyaxes="0 0 1 0 -1 0">
            <geom name="node_shank_r" class="node"/>
            <site name="node_shank_r" class="node"/>
          </body>
          <body name="foot_r" pos="0 0 -0.4305">
            <joint name="ankle_r" axis="0 -1 0" range="-50 20"/>
            <!-- heel 0.05 m behind the ankle, sole 0.039 H below it; the metatarsal heads (MTP
                 joint, where the foot pivots in heel rise) at 0.73 of the foot length from the heel -->
            <geom name="foot_r" type="box" pos="0.047 0 -0.04825" size="0.097 0.048 0.02"/>
            <geom name="heel_r" type="capsule" fromto="-0.012 0 -0.03 0.06 0 -0.03" size="0.038"/>
            <body name="toes_r" pos="0.144 0 -0.048">
              <joint name="toe_r" axis="0 -1 0" range="-40 70"/>
              <geom name="toes_r" type="box" pos="0.036 0 -0.00775" size="0.036 0.045 0.0125"/>
            </body>
          </body>
        </body>
      </body>

      <!-- left leg (mirror image) -->
      <body name="thigh_l" pos="0 0.09 0">
        <joint name="hip_l_flex" axis="0 -1 0" range="-30 120"/>
        <joint name="hip_l_abd" axis="1 0 0" range="-30 45"/>
        <joint name="hip_l_rot" axis="0 0 -1" range="-45 45"/>
        <geom name="thigh_l" type="capsule" fromto="0 0 -0.02 0 0 -0.4088" size="0.075"/>
        <body name="node_thigh_l" pos="0.0765 0 -0.20" xyaxes="0 0 1 0 -1 0">
          <geom name="node_thigh_l" class="node"/>
          <site name="node_thigh_l" class="node"/>
        </body>
        <body name="shank_l" pos="0 0 -0.42875">
          <joint name="knee_l" axis="0 1 0" range="0 135"/>
          <geom name="shank_l" type="capsule" fromto="0 0 -0.02 0 0 -0.3905" size="0.055"/>
          <body name="node_shank_l" pos="0.0565 0 -0.18" xyaxes="0 0 1 0 -1 0">
            <geom name="node_shank_l" class="node"/>
            <site name="node_shank_l" class="node"/>
          </body>
          <body name="foot_l" pos="0 0 -0.4305">
            <joint name="ankle_l" axis="0 -1 0" range="-50 20"/>
            <geom name="foot_l" type="box" pos="0.047 0 -0.04825" size="0.097 0.048 0.02"/>
            <geom name="heel_l" type="capsule" fromto="-0.012 0 -0.03 0.06 0 -0.03" size="0.038"/>
            <body name="toes_l" pos="0.144 0 -0.048">
              <joint name="toe_l" axis="0 -1 0" range="-40 70"/>
              <geom name="toes_l" type="box" pos="0.036 0 -0.00775" size="0.036 0.045 0.0125"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
