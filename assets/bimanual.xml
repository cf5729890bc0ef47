<!--
  ptejax bimanual block-sorting scene (primitives only, MJX-friendly).
  World frame: z up, table top at z = 0, the arms stand at y = -0.42 facing +y,
  the right arm at x = +0.28, the left arm at x = -0.28 (seen from behind the arms).
  Blocks are added by ptejax/scene.py (MjSpec), one free body per block, so the
  same file serves the one-block and four-block tasks. Contacts are listed
  explicitly in scene.py (<contact><pair>): only fingers-block, block-table,
  block-box wall and block-block pairs exist; every other geom has
  contype = conaffinity = 0.
-->
<mujoco model="ptejax_bimanual">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="5"
          ls_iterations="3" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <custom>
    <numeric name="max_contact_points" data="64"/>
  </custom>
  <size memory="4M"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <!-- mjx.ray needs at least one material (gather error otherwise). -->
  <asset>
    <material name="mat_default" rgba="0.8 0.8 0.8 1"/>
    <material name="mat_table" rgba="0.62 0.48 0.34 1"/>
    <material name="mat_floor" rgba="0.30 0.30 0.32 1"/>
    <material name="mat_arm" rgba="0.85 0.85 0.88 1"/>
    <material name="mat_joint" rgba="0.25 0.25 0.28 1"/>
    <material name="mat_finger" rgba="0.15 0.15 0.15 1"/>
    <material name="mat_box" rgba="0.90 0.90 0.90 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" material="mat_default" friction="1.0 0.005 0.0001"
          solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <joint damping="15" armature="0.05"/>
    <position kp="300" ctrlrange="-3.2 3.2" forcerange="-80 80"/>
    <default class="arm">
      <geom type="capsule" size="0.035" material="mat_arm" mass="0.6"/>
    </default>
    <default class="finger">
      <geom type="box" size="0.006 0.004 0.022" material="mat_finger" mass="0.03"/>
      <joint type="slide" axis="0 1 0" range="0 0.042" damping="2" armature="0.01"/>
      <position kp="1500" ctrlrange="0 0.042" forcerange="-4 4"/>
    </default>
    <default class="wall">
      <geom type="box" material="mat_box"/>
    </default>
  </default>

  <worldbody>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="mat_floor"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="0.62 0.36 0.02" material="mat_table"/>

    <!-- Two open boxes (floor = the table), inner 0.16 x 0.16, walls 0.07 high.
         Their colour marks (box_mark_*) are set per episode by the renderer. -->
    <body name="box_r" pos="0.47 0 0">
      <geom name="box_r_w0" class="wall" pos=" 0.09 0 0.035" size="0.01 0.10 0.035"/>
      <geom name="box_r_w1" class="wall" pos="-0.09 0 0.035" size="0.01 0.10 0.035"/>
      <geom name="box_r_w2" class="wall" pos="0  0.09 0.035" size="0.08 0.01 0.035"/>
      <geom name="box_r_w3" class="wall" pos="0 -0.09 0.035" size="0.08 0.01 0.035"/>
      <geom name="box_r_mark" type="box" pos="0 0 0.0005" size="0.08 0.08 0.0005" material="mat_box"/>
    </body>
    <body name="box_l" pos="-0.47 0 0">
      <geom name="box_l_w0" class="wall" pos=" 0.09 0 0.035" size="0.01 0.10 0.035"/>
      <geom name="box_l_w1" class="wall" pos="-0.09 0 0.035" size="0.01 0.10 0.035"/>
      <geom name="box_l_w2" class="wall" pos="0  0.09 0.035" size="0.08 0.01 0.035"/>
      <geom name="box_l_w3" class="wall" pos="0 -0.09 0.035" size="0.08 0.01 0.035"/>
      <geom name="box_l_mark" type="box" pos="0 0 0.0005" size="0.08 0.08 0.0005" material="mat_box"/>
    </body>

    <!-- Head stereo pair: fixed, behind and above the arms, sees the centre and both boxes.
         Eyes 6 cm apart along the camera x axis. -->
    <camera name="head_l" pos="-0.03 -0.62 0.78" xyaxes="1 0 0 0 0.70 0.714" fovy="68"/>
    <camera name="head_r" pos=" 0.03 -0.62 0.78" xyaxes="1 0 0 0 0.70 0.714" fovy="68"/>
    <camera name="overview" pos="0 -1.45 1.05" xyaxes="1 0 0 0 0.6 0.8" fovy="45"/>

    <!-- Right arm: 6R chain (yaw, pitch, pitch, roll, pitch, roll) + parallel gripper. -->
    <body name="base_r" pos="0.28 -0.42 0">
      <geom type="box" size="0.06 0.06 0.03" pos="0 0 0.03" material="mat_joint"/>
      <body name="r_link1" pos="0 0 0.06" gravcomp="1">
        <joint name="r_j1" axis="0 0 1" range="-3.14 3.14"/>
        <geom class="arm" fromto="0 0 0 0 0 0.06" material="mat_joint"/>
        <body name="r_link2" pos="0 0 0.06" gravcomp="1">
          <joint name="r_j2" axis="1 0 0" range="-2.0 2.0"/>
          <geom class="arm" fromto="0 0 0 0 0 0.32"/>
          <body name="r_link3" pos="0 0 0.32" gravcomp="1">
            <joint name="r_j3" axis="1 0 0" range="-2.7 2.7"/>
            <geom class="arm" fromto="0 0 0 0 0 0.28" size="0.03"/>
            <body name="r_link4" pos="0 0 0.28" gravcomp="1">
              <joint name="r_j4" axis="0 0 1" range="-3.14 3.14"/>
              <geom type="sphere" size="0.034" material="mat_joint" mass="0.3"/>
              <body name="r_link5" pos="0 0 0" gravcomp="1">
                <joint name="r_j5" axis="1 0 0" range="-2.2 2.2"/>
                <geom class="arm" fromto="0 0 0 0 0 0.06" size="0.028"/>
                <body name="r_link6" pos="0 0 0.06" gravcomp="1">
                  <joint name="r_j6" axis="0 0 1" range="-3.14 3.14"/>
                  <geom type="box" size="0.03 0.05 0.012" pos="0 0 0.012" material="mat_joint" mass="0.2"/>
                  <camera name="wrist_r_l" pos="0.05 0.015 0.0" xyaxes="0 -1 0 -1 0 0" fovy="80"/>
                  <camera name="wrist_r_r" pos="0.05 -0.015 0.0" xyaxes="0 -1 0 -1 0 0" fovy="80"/>
                  <site name="tcp_r" pos="0 0 0.10" size="0.005"/>
                  <body name="r_finger_a" pos="0 0 0.076" gravcomp="1">
                    <joint name="r_fa" class="finger"/>
                    <geom name="r_finger_a" class="finger"/>
                  </body>
                  <body name="r_finger_b" pos="0 0 0.076" quat="0 0 0 1" gravcomp="1">
                    <joint name="r_fb" class="finger"/>
                    <geom name="r_finger_b" class="finger"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Left arm: the same chain at x = -0.28. -->
    <body name="base_l" pos="-0.28 -0.42 0">
      <geom type="box" size="0.06 0.06 0.03" pos="0 0 0.03" material="mat_joint"/>
      <body name="l_link1" pos="0 0 0.06" gravcomp="1">
        <joint name="l_j1" axis="0 0 1" range="-3.14 3.14"/>
        <geom class="arm" fromto="0 0 0 0 0 0.06" material="mat_joint"/>
        <body name="l_link2" pos="0 0 0.06" gravcomp="1">
          <joint name="l_j2" axis="1 0 0" range="-2.0 2.0"/>
          <geom class="arm" fromto="0 0 0 0 0 0.32"/>
          <body name="l_link3" pos="0 0 0.32" gravcomp="1">
            <joint name="l_j3" axis="1 0 0" range="-2.7 2.7"/>
            <geom class="arm" fromto="0 0 0 0 0 0.28" size="0.03"/>
            <body name="l_link4" pos="0 0 0.28" gravcomp="1">
              <joint name="l_j4" axis="0 0 1" range="-3.14 3.14"/>
              <geom type="sphere" size="0.034" material="mat_joint" mass="0.3"/>
              <body name="l_link5" pos="0 0 0" gravcomp="1">
                <joint name="l_j5" axis="1 0 0" range="-2.2 2.2"/>
                <geom class="arm" fromto="0 0 0 0 0 0.06" size="0.028"/>
                <body name="l_link6" pos="0 0 0.06" gravcomp="1">
                  <joint name="l_j6" axis="0 0 1" range="-3.14 3.14"/>
                  <geom type="box" size="0.03 0.05 0.012" pos="0 0 0.012" material="mat_joint" mass="0.2"/>
                  <camera name="wrist_l_l" pos="0.05 0.015 0.0" xyaxes="0 -1 0 -1 0 0" fovy="80"/>
                  <camera name="wrist_l_r" pos="0.05 -0.015 0.0" xyaxes="0 -1 0 -1 0 0" fovy="80"/>
                  <site name="tcp_l" pos="0 0 0.10" size="0.005"/>
                  <body name="l_finger_a" pos="0 0 0.076" gravcomp="1">
                    <joint name="l_fa" class="finger"/>
                    <geom name="l_finger_a" class="finger"/>
                  </body>
                  <body name="l_finger_b" pos="0 0 0.076" quat="0 0 0 1" gravcomp="1">
                    <joint name="l_fb" class="finger"/>
                    <geom name="l_finger_b" class="finger"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="r_a1" joint="r_j1"/>
    <position name="r_a2" joint="r_j2"/>
    <position name="r_a3" joint="r_j3"/>
    <position name="r_a4" joint="r_j4"/>
    <position name="r_a5" joint="r_j5"/>
    <position name="r_a6" joint="r_j6"/>
    <position name="r_afa" joint="r_fa" class="finger"/>
    <position name="r_afb" joint="r_fb" class="finger"/>
    <position name="l_a1" joint="l_j1"/>
    <position name="l_a2" joint="l_j2"/>
    <position name="l_a3" joint="l_j3"/>
    <position name="l_a4" joint="l_j4"/>
    <position name="l_a5" joint="l_j5"/>
    <position name="l_a6" joint="l_j6"/>
    <position name="l_afa" joint="l_fa" class="finger"/>
    <position name="l_afb" joint="l_fb" class="finger"/>
  </actuator>
</mujoco>
