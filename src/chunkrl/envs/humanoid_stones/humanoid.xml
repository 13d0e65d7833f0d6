<!-- ALLSTEPS's humanoid on floating stepping stones (facts: shared/reference/allsteps.md; the joints'
     and geoms' placement from ALLSTEPS's walker3d.xml, belinghy/SteppingStone, read in session 24).
     21 actuated hinges, torque = gear x action with gear = the torque limit (N m, allsteps.md;
     walker3d.xml marks its own gear section unsupported, the limits live in ALLSTEPS's robots.py).
     Body frames sit at their joints (walker3d.xml puts them elsewhere and offsets the joints), so
     the positions below are walker3d.xml's, moved: in the chest frame the abdomen_z/y joints are at
     z -0.175, abdomen_x at -0.30, the hips at (0, +-0.11, -0.38), the knees at -0.783, the ankles at
     -1.223 with the sole capsules on the ankle's axis (sole at -1.268); the shoulders at
     (0, +-0.23, 0.08) with the arms along -+y (a T pose at zero angles) and two shoulder spheres r 0.05
     at (0, +-0.15, 0.08) on the chest; the head at +0.25. The chest starts at 1.268 so the soles touch
     z = 0 (walker3d.xml's 1.32 puts them 0.052 m up). Height 1.618 m; density 1000 as in
     allsteps.md: 60.0 kg.
     Body geoms (contype 2, conaffinity 1) collide with stones (contype 1, conaffinity 2); with
     each other only through the explicit pairs below, PyBullet's self-collision set (sessions
     1-24 had the leg-leg pairs alone; humanoid_v1.xml still has).
     walker3d.xml's hip-knee tendons are not modelled: PyBullet's importer ignores tendons.
     The stones (mocap boxes of class "stone") are appended by physics.load_model, which
     chooses how many stone slots the model has.
     humanoid_v1.xml is the body of sessions 1-23 (joints at the capsules' ends, arms down), kept
     for the experts trained on it (env.py BODIES). -->
<mujoco model="allsteps_humanoid">
  <compiler angle="degree" inertiafromgeom="true" autolimits="true"/>
  <option timestep="0.004166666666666667" gravity="0 0 -9.81" integrator="implicitfast"/>
  <size nconmax="200"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <joint damping="0.1" armature="0.01" limited="true"/>
    <geom type="capsule" density="1000" friction="1.2 0.1 0.1" condim="3" contype="2" conaffinity="1" rgba="0.8 0.6 0.4 1"/>
    <motor ctrlrange="-1 1" ctrllimited="true"/>
    <default class="stone">
      <geom contype="1" conaffinity="2" friction="1.0 0.1 0.1" density="0"/>
    </default>
  </default>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.6 0.75 0.9" rgb2="0.2 0.3 0.4" width="64" height="64"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <body name="chest" pos="0 0 1.268">
      <camera name="track" mode="trackcom" pos="0 -3.2 0.3" xyaxes="1 0 0 0 0.2 1"/>
      <freejoint name="root"/>
      <geom name="torso" type="sphere" size="0.14"/>
      <geom name="head" type="sphere" pos="0 0 0.25" size="0.10"/>
      <geom name="right_shoulder" type="sphere" pos="0 -0.15 0.08" size="0.05"/>
      <geom name="left_shoulder" type="sphere" pos="0 0.15 0.08" size="0.05"/>

      <body name="right_upper_arm" pos="0 -0.23 0.08">
        <joint name="right_shoulder_x" axis="1 0 0" range="-60 100"/>
        <joint name="right_shoulder_z" axis="0 0 1" range="-35 120"/>
        <joint name="right_shoulder_y" axis="0 1 0" range="-60 60"/>
        <geom name="right_upper_arm" fromto="0 0 0 0 -0.25 0" size="0.035"/>
        <body name="right_lower_arm" pos="0 -0.28 0">
          <joint name="right_elbow" axis="0 0 1" range="0 120"/>
          <geom name="right_lower_arm" fromto="0 0 0 0 -0.25 0" size="0.035"/>
          <geom name="right_hand" type="sphere" pos="0 -0.30 0" size="0.04"/>
        </body>
      </body>

      <body name="left_upper_arm" pos="0 0.23 0.08">
        <joint name="left_shoulder_x" axis="-1 0 0" range="-60 100"/>
        <joint name="left_shoulder_z" axis="0 0 -1" range="-35 120"/>
        <joint name="left_shoulder_y" axis="0 1 0" range="-60 60"/>
        <geom name="left_upper_arm" fromto="0 0 0 0 0.25 0" size="0.035"/>
        <body name="left_lower_arm" pos="0 0.28 0">
          <joint name="left_elbow" axis="0 0 -1" range="0 120"/>
          <geom name="left_lower_arm" fromto="0 0 0 0 0.25 0" size="0.035"/>
          <geom name="left_hand" type="sphere" pos="0 0.30 0" size="0.04"/>
        </body>
      </body>
      <body name="waist" pos="0 0 -0.175">
        <joint name="abdomen_z" axis="0 0 1" range="-35 35"/>
        <joint name="abdomen_y" axis="0 1 0" range="-80 15"/>
        <geom name="waist" type="sphere" pos="0 0 0.005" size="0.09"/>
        <body name="pelvis" pos="0 0 -0.125">
          <joint name="abdomen_x" axis="1 0 0" range="-25 25"/>
          <geom name="butt" type="sphere" size="0.11"/>

        <body name="right_thigh" pos="0 -0.110 -0.08">
          <joint name="right_hip_x" axis="1 0 0" range="-25 5"/>
          <joint name="right_hip_z" axis="0 0 1" range="-40 35"/>
          <joint name="right_hip_y" axis="0 1 0" range="-100 20"/>
          <geom name="right_hip" type="sphere" size="0.08"/>
          <geom name="right_thigh" fromto="0 0 -0.06 0 0 -0.36" size="0.065"/>
          <body name="right_shin" pos="0 0 -0.403">
            <joint name="right_knee" axis="0 -1 0" range="-150 0"/>
            <geom name="right_shin" fromto="0 0 -0.02 0 0 -0.36" size="0.055"/>
            <body name="right_foot" pos="0 0 -0.44">
              <joint name="right_ankle" axis="0 1 0" range="-20 40"/>
              <geom name="right_foot_a" fromto="-0.04 0.02 0 0.18 0.03 0" size="0.045" friction="1.2"/>
              <geom name="right_foot_b" fromto="-0.04 -0.02 0 0.18 -0.03 0" size="0.045" friction="1.2"/>
            </body>
          </body>
        </body>

        <body name="left_thigh" pos="0 0.110 -0.08">
          <joint name="left_hip_x" axis="-1 0 0" range="-25 5"/>
          <joint name="left_hip_z" axis="0 0 -1" range="-40 35"/>
          <joint name="left_hip_y" axis="0 1 0" range="-100 20"/>
          <geom name="left_hip" type="sphere" size="0.08"/>
          <geom name="left_thigh" fromto="0 0 -0.06 0 0 -0.36" size="0.065"/>
          <body name="left_shin" pos="0 0 -0.403">
            <joint name="left_knee" axis="0 -1 0" range="-150 0"/>
            <geom name="left_shin" fromto="0 0 -0.02 0 0 -0.36" size="0.055"/>
            <body name="left_foot" pos="0 0 -0.44">
              <joint name="left_ankle" axis="0 1 0" range="-20 40"/>
              <geom name="left_foot_a" fromto="-0.04 0.02 0 0.18 0.03 0" size="0.045" friction="1.2"/>
              <geom name="left_foot_b" fromto="-0.04 -0.02 0 0.18 -0.03 0" size="0.045" friction="1.2"/>
            </body>
          </body>
        </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <!-- Self-contacts as PyBullet had them (URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS on
         walker3d.xml, session 25): every pair of links neither of which is the other's ancestor,
         where walker3d.xml's head and torso are links of their own fixed to the chest (so they
         meet the arms, the waist, the pelvis and the legs) and its contype/conaffinity (torso and
         butt 1/1, waist 2/2, the rest 3/3, used as Bullet's group/mask) keep the torso off the
         waist it overlaps. 141 pairs; tests/test_humanoid.py checks them against that rule. -->
    <pair geom1="torso" geom2="right_upper_arm"/>
    <pair geom1="torso" geom2="right_lower_arm"/>
    <pair geom1="torso" geom2="right_hand"/>
    <pair geom1="torso" geom2="left_upper_arm"/>
    <pair geom1="torso" geom2="left_lower_arm"/>
    <pair geom1="torso" geom2="left_hand"/>
    <pair geom1="torso" geom2="butt"/>
    <pair geom1="torso" geom2="right_hip"/>
    <pair geom1="torso" geom2="right_thigh"/>
    <pair geom1="torso" geom2="right_shin"/>
    <pair geom1="torso" geom2="right_foot_a"/>
    <pair geom1="torso" geom2="right_foot_b"/>
    <pair geom1="torso" geom2="left_hip"/>
    <pair geom1="torso" geom2="left_thigh"/>
    <pair geom1="torso" geom2="left_shin"/>
    <pair geom1="torso" geom2="left_foot_a"/>
    <pair geom1="torso" geom2="left_foot_b"/>
    <pair geom1="head" geom2="right_upper_arm"/>
    <pair geom1="head" geom2="right_lower_arm"/>
    <pair geom1="head" geom2="right_hand"/>
    <pair geom1="head" geom2="left_upper_arm"/>
    <pair geom1="head" geom2="left_lower_arm"/>
    <pair geom1="head" geom2="left_hand"/>
    <pair geom1="head" geom2="waist"/>
    <pair geom1="head" geom2="butt"/>
    <pair geom1="head" geom2="right_hip"/>
    <pair geom1="head" geom2="right_thigh"/>
    <pair geom1="head" geom2="right_shin"/>
    <pair geom1="head" geom2="right_foot_a"/>
    <pair geom1="head" geom2="right_foot_b"/>
    <pair geom1="head" geom2="left_hip"/>
    <pair geom1="head" geom2="left_thigh"/>
    <pair geom1="head" geom2="left_shin"/>
    <pair geom1="head" geom2="left_foot_a"/>
    <pair geom1="head" geom2="left_foot_b"/>
    <pair geom1="right_upper_arm" geom2="left_upper_arm"/>
    <pair geom1="right_upper_arm" geom2="left_lower_arm"/>
    <pair geom1="right_upper_arm" geom2="left_hand"/>
    <pair geom1="right_upper_arm" geom2="waist"/>
    <pair geom1="right_upper_arm" geom2="butt"/>
    <pair geom1="right_upper_arm" geom2="right_hip"/>
    <pair geom1="right_upper_arm" geom2="right_thigh"/>
    <pair geom1="right_upper_arm" geom2="right_shin"/>
    <pair geom1="right_upper_arm" geom2="right_foot_a"/>
    <pair geom1="right_upper_arm" geom2="right_foot_b"/>
    <pair geom1="right_upper_arm" geom2="left_hip"/>
    <pair geom1="right_upper_arm" geom2="left_thigh"/>
    <pair geom1="right_upper_arm" geom2="left_shin"/>
    <pair geom1="right_upper_arm" geom2="left_foot_a"/>
    <pair geom1="right_upper_arm" geom2="left_foot_b"/>
    <pair geom1="right_lower_arm" geom2="left_upper_arm"/>
    <pair geom1="right_lower_arm" geom2="left_lower_arm"/>
    <pair geom1="right_lower_arm" geom2="left_hand"/>
    <pair geom1="right_lower_arm" geom2="waist"/>
    <pair geom1="right_lower_arm" geom2="butt"/>
    <pair geom1="right_lower_arm" geom2="right_hip"/>
    <pair geom1="right_lower_arm" geom2="right_thigh"/>
    <pair geom1="right_lower_arm" geom2="right_shin"/>
    <pair geom1="right_lower_arm" geom2="right_foot_a"/>
    <pair geom1="right_lower_arm" geom2="right_foot_b"/>
    <pair geom1="right_lower_arm" geom2="left_hip"/>
    <pair geom1="right_lower_arm" geom2="left_thigh"/>
    <pair geom1="right_lower_arm" geom2="left_shin"/>
    <pair geom1="right_lower_arm" geom2="left_foot_a"/>
    <pair geom1="right_lower_arm" geom2="left_foot_b"/>
    <pair geom1="right_hand" geom2="left_upper_arm"/>
    <pair geom1="right_hand" geom2="left_lower_arm"/>
    <pair geom1="right_hand" geom2="left_hand"/>
    <pair geom1="right_hand" geom2="waist"/>
    <pair geom1="right_hand" geom2="butt"/>
    <pair geom1="right_hand" geom2="right_hip"/>
    <pair geom1="right_hand" geom2="right_thigh"/>
    <pair geom1="right_hand" geom2="right_shin"/>
    <pair geom1="right_hand" geom2="right_foot_a"/>
    <pair geom1="right_hand" geom2="right_foot_b"/>
    <pair geom1="right_hand" geom2="left_hip"/>
    <pair geom1="right_hand" geom2="left_thigh"/>
    <pair geom1="right_hand" geom2="left_shin"/>
    <pair geom1="right_hand" geom2="left_foot_a"/>
    <pair geom1="right_hand" geom2="left_foot_b"/>
    <pair geom1="left_upper_arm" geom2="waist"/>
    <pair geom1="left_upper_arm" geom2="butt"/>
    <pair geom1="left_upper_arm" geom2="right_hip"/>
    <pair geom1="left_upper_arm" geom2="right_thigh"/>
    <pair geom1="left_upper_arm" geom2="right_shin"/>
    <pair geom1="left_upper_arm" geom2="right_foot_a"/>
    <pair geom1="left_upper_arm" geom2="right_foot_b"/>
    <pair geom1="left_upper_arm" geom2="left_hip"/>
    <pair geom1="left_upper_arm" geom2="left_thigh"/>
    <pair geom1="left_upper_arm" geom2="left_shin"/>
    <pair geom1="left_upper_arm" geom2="left_foot_a"/>
    <pair geom1="left_upper_arm" geom2="left_foot_b"/>
    <pair geom1="left_lower_arm" geom2="waist"/>
    <pair geom1="left_lower_arm" geom2="butt"/>
    <pair geom1="left_lower_arm" geom2="right_hip"/>
    <pair geom1="left_lower_arm" geom2="right_thigh"/>
    <pair geom1="left_lower_arm" geom2="right_shin"/>
    <pair geom1="left_lower_arm" geom2="right_foot_a"/>
    <pair geom1="left_lower_arm" geom2="right_foot_b"/>
    <pair geom1="left_lower_arm" geom2="left_hip"/>
    <pair geom1="left_lower_arm" geom2="left_thigh"/>
    <pair geom1="left_lower_arm" geom2="left_shin"/>
    <pair geom1="left_lower_arm" geom2="left_foot_a"/>
    <pair geom1="left_lower_arm" geom2="left_foot_b"/>
    <pair geom1="left_hand" geom2="waist"/>
    <pair geom1="left_hand" geom2="butt"/>
    <pair geom1="left_hand" geom2="right_hip"/>
    <pair geom1="left_hand" geom2="right_thigh"/>
    <pair geom1="left_hand" geom2="right_shin"/>
    <pair geom1="left_hand" geom2="right_foot_a"/>
    <pair geom1="left_hand" geom2="right_foot_b"/>
    <pair geom1="left_hand" geom2="left_hip"/>
    <pair geom1="left_hand" geom2="left_thigh"/>
    <pair geom1="left_hand" geom2="left_shin"/>
    <pair geom1="left_hand" geom2="left_foot_a"/>
    <pair geom1="left_hand" geom2="left_foot_b"/>
    <pair geom1="right_hip" geom2="left_hip"/>
    <pair geom1="right_hip" geom2="left_thigh"/>
    <pair geom1="right_hip" geom2="left_shin"/>
    <pair geom1="right_hip" geom2="left_foot_a"/>
    <pair geom1="right_hip" geom2="left_foot_b"/>
    <pair geom1="right_thigh" geom2="left_hip"/>
    <pair geom1="right_thigh" geom2="left_thigh"/>
    <pair geom1="right_thigh" geom2="left_shin"/>
    <pair geom1="right_thigh" geom2="left_foot_a"/>
    <pair geom1="right_thigh" geom2="left_foot_b"/>
    <pair geom1="right_shin" geom2="left_hip"/>
    <pair geom1="right_shin" geom2="left_thigh"/>
    <pair geom1="right_shin" geom2="left_shin"/>
    <pair geom1="right_shin" geom2="left_foot_a"/>
    <pair geom1="right_shin" geom2="left_foot_b"/>
    <pair geom1="right_foot_a" geom2="left_hip"/>
    <pair geom1="right_foot_a" geom2="left_thigh"/>
    <pair geom1="right_foot_a" geom2="left_shin"/>
    <pair geom1="right_foot_a" geom2="left_foot_a"/>
    <pair geom1="right_foot_a" geom2="left_foot_b"/>
    <pair geom1="right_foot_b" geom2="left_hip"/>
    <pair geom1="right_foot_b" geom2="left_thigh"/>
    <pair geom1="right_foot_b" geom2="left_shin"/>
    <pair geom1="right_foot_b" geom2="left_foot_a"/>
    <pair geom1="right_foot_b" geom2="left_foot_b"/>
  </contact>
  <actuator>
    <motor name="abdomen_z" joint="abdomen_z" gear="60"/>
    <motor name="abdomen_y" joint="abdomen_y" gear="80"/>
    <motor name="abdomen_x" joint="abdomen_x" gear="60"/>
    <motor name="right_hip_x" joint="right_hip_x" gear="80"/>
    <motor name="right_hip_z" joint="right_hip_z" gear="60"/>
    <motor name="right_hip_y" joint="right_hip_y" gear="100"/>
    <motor name="right_knee" joint="right_knee" gear="90"/>
    <motor name="right_ankle" joint="right_ankle" gear="60"/>
    <motor name="left_hip_x" joint="left_hip_x" gear="80"/>
    <motor name="left_hip_z" joint="left_hip_z" gear="60"/>
    <motor name="left_hip_y" joint="left_hip_y" gear="100"/>
    <motor name="left_knee" joint="left_knee" gear="90"/>
    <motor name="left_ankle" joint="left_ankle" gear="60"/>
    <motor name="right_shoulder_x" joint="right_shoulder_x" gear="60"/>
    <motor name="right_shoulder_z" joint="right_shoulder_z" gear="60"/>
    <motor name="right_shoulder_y" joint="right_shoulder_y" gear="50"/>
    <motor name="right_elbow" joint="right_elbow" gear="60"/>
    <motor name="left_shoulder_x" joint="left_shoulder_x" gear="60"/>
    <motor name="left_shoulder_z" joint="left_shoulder_z" gear="60"/>
    <motor name="left_shoulder_y" joint="left_shoulder_y" gear="50"/>
    <motor name="left_elbow" joint="left_elbow" gear="60"/>
  </actuator>
</mujoco>
