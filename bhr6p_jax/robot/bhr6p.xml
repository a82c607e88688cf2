<!--
BHR-6P-like position-controlled biped: 1.6 m tall, 45 kg, 12 actuated leg joints.

Frames: world x forward, y left, z up. Pelvis frame at the root; zero pose = legs straight down,
which puts the pelvis frame 0.127 + 0.330 + 0.330 + 0.112 = 0.899 m above the sole plane.
Leg order and names follow the project conventions: hip_yaw (z), hip_roll (x), hip_pitch (y),
knee (y), ankle_pitch (y), ankle_roll (x); the three hip axes meet at the hip centre
(0.032, +-0.075, -0.127) and the two ankle axes meet at the ankle point. Knee flexion is positive.
The waist, arms and head of the real robot are held rigid: their mass is lumped into the pelvis
body's explicit inertial, where it sits on a human-sized robot (trunk CoM a few cm above the
pelvis frame, whole-robot CoM about 0.80 m above the ground with straight legs).
-->
<mujoco model="bhr6p">
  <!-- Radians everywhere: without angle="radian" a range of "-0.05 2.4" would be read in degrees.
       inertiafromgeom="false": every body carries an explicit <inertial>, so the visual geoms never
       change the mass distribution. -->
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>

  <!-- timestep 2 ms: the stiffest loop is a servo (kp 3000) on a joint whose inertia is at least
       its 0.2 kg m^2 armature, so omega <= 122 rad/s and omega*dt <= 0.25, far inside the explicit
       stability limit (2); it gives two physics steps per 4 ms control period and keeps the
       contact time constant (default solref 0.02 s) above the recommended 2 dt.
       solver Newton, iterations 2, ls_iterations 4: from the warm start Newton converges in one to
       three iterations, far fewer than CG; a small fixed budget keeps MJX's cost per step low.
       For reverse-mode gradients through mjx.step set opt.iterations = 1 on the loaded model:
       above one iteration MJX runs a lax.while_loop, which reverse mode cannot differentiate.
       integrator Euler, eulerdamp disabled: MJX 3.17 supports Euler (with or without implicit
       damping), RK4 and implicitfast.  Joint damping 2 plus servo kv 30 on at least 0.2 kg m^2
       gives c*dt/I <= 0.32, stable explicitly, and disabling eulerdamp saves the second
       mass-matrix factorization that implicit damping (or implicitfast) costs every step.
       The default pyramidal friction cone is kept: MJX supports it and it is the cheaper one. -->
  <option timestep="0.002" iterations="2" ls_iterations="4" solver="Newton" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.25 0.28 0.32" rgb2="0.35 0.38 0.42"/>
    <material name="grid" texture="grid" texrepeat="2 2" texuniform="true"/>
    <material name="body" rgba="0.75 0.76 0.80 1"/>
    <material name="limb" rgba="0.30 0.40 0.55 1"/>
    <material name="sole" rgba="0.15 0.15 0.15 1"/>
  </asset>

  <default>
    <!-- armature: reflected rotor inertia of the high-ratio gear train of a position-controlled
         joint; it also bounds the smallest joint inertia from below, which is what makes the stiff
         servos stable at a 2 ms step. -->
    <joint armature="0.2" damping="2"/>
    <!-- Contact bits: only the sole spheres (contype=1, conaffinity=0) and the terrain
         (contype=0, conaffinity=1) can make a pair, and the sole edges (contype=2) only with
         course boxes (conaffinity=3), so MJX instantiates 8 sphere x terrain-geom pairs, 4
         capsule x box pairs on a course, and no self-collisions; every other robot geom is visual. -->
    <geom contype="0" conaffinity="0" group="1" material="body"/>
    <site group="4" size="0.01" rgba="1 0.2 0.2 1"/>
    <!-- Stiff position servos: the controllers only move references.  ctrlrange = joint range. -->
    <position kp="3000" kv="30" forcerange="-250 250" inheritrange="1"/>
    <default class="limb">
      <geom material="limb"/>
    </default>
    <!-- Sole: 4 small spheres per foot, one at each corner of the 0.27 x 0.16 m sole, bottoms on the
         sole plane.  Sphere-plane and sphere-heightfield are the cheapest MJX collision functions,
         give a well-defined support polygon (the sole rectangle), and a tilted foot touches with an
         edge or a corner just as a rigid sole would.  Radius 5 mm keeps the corners where the
         conventions put them. -->
    <default class="sole">
      <geom type="sphere" size="0.005" contype="1" conaffinity="0" condim="3"
            friction="1 0.005 0.0001" group="3" material="sole"/>
    </default>
    <!-- Sole edges: a thin capsule along each long edge of the sole between its corner spheres,
         4 mm above the sole plane, colliding only with course boxes (contype 2).  Four corner
         spheres leave nothing between heel and toe: a foot landing with its heel a centimetre
         past a stair's edge stood on its toe spheres alone and tipped back over the edge, where
         a rigid sole rests on the edge.  On a flat or tilted face the capsules stay clear of the
         ground even under a landing's load (a standing foot's spheres sink about 0.5 mm), so the
         sole still touches with its corners there; across a box's edge they rest on the edge
         after about a degree of tipping.  Heightfields and the floor have no sharp convex edges
         to catch, and MJX keeps only the deepest of a capsule's heightfield contacts, which
         made the force on a rough field jump. -->
    <default class="sole_edge">
      <geom type="capsule" size="0.005" contype="2" conaffinity="0" condim="3"
            friction="1 0.005 0.0001" group="3" material="sole"/>
    </default>
    <default class="sole_visual">
      <geom type="box" material="sole" group="1"/>
    </default>
    <default class="corner">
      <site size="0.006" rgba="0.1 0.9 0.1 1"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <!-- The floor only receives contacts (conaffinity=1); the terrain module adds geoms with the
         same bits. -->
    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" group="0"
          material="grid"/>

    <body name="pelvis" pos="0 0 0.899">
      <freejoint name="root"/>
      <!-- Trunk, waist, arms and head held rigid: 33 kg of the 45 kg. -->
      <inertial pos="0.025 0 0.040" mass="33" diaginertia="1.60 1.45 0.45"/>
      <camera name="track" mode="trackcom" pos="0 -3.0 0.2" xyaxes="1 0 0 0 0.2 1"/>
      <site name="imu" pos="0 0 0" size="0.015"/>
      <site name="head_top" pos="0 0 0.701"/>
      <geom name="pelvis_geom" type="box" size="0.08 0.13 0.06" pos="0 0 -0.03"/>
      <geom name="torso_geom" type="box" size="0.09 0.15 0.19" pos="0 0 0.23"/>
      <geom name="neck_geom" type="capsule" size="0.035" fromto="0 0 0.42 0 0 0.50"/>
      <geom name="head_geom" type="sphere" size="0.1" pos="0 0 0.601"/>
      <geom name="left_arm_geom" type="capsule" size="0.04" fromto="0 0.20 0.38 0.02 0.21 0.0"
            class="limb"/>
      <geom name="right_arm_geom" type="capsule" size="0.04" fromto="0 -0.20 0.38 0.02 -0.21 0.0"
            class="limb"/>

      <!-- Left leg. -->
      <body name="left_hip_yaw_link" pos="0.032 0.075 -0.127">
        <joint name="left_hip_yaw" axis="0 0 1" range="-0.6 0.6"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
        <body name="left_hip_roll_link">
          <joint name="left_hip_roll" axis="1 0 0" range="-0.5 0.5"/>
          <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
          <body name="left_thigh">
            <joint name="left_hip_pitch" axis="0 1 0" range="-2.0 0.7"/>
            <inertial pos="0 0 -0.14" mass="2.8" diaginertia="0.028 0.028 0.005"/>
            <geom name="left_thigh_geom" type="capsule" size="0.05" fromto="0 0 -0.03 0 0 -0.30"
                  class="limb"/>
            <body name="left_shank" pos="0 0 -0.330">
              <joint name="left_knee" axis="0 1 0" range="-0.05 2.4"/>
              <inertial pos="0 0 -0.13" mass="1.9" diaginertia="0.018 0.018 0.0024"/>
              <geom name="left_shank_geom" type="capsule" size="0.04" fromto="0 0 -0.03 0 0 -0.30"
                    class="limb"/>
              <body name="left_ankle_pitch_link" pos="0 0 -0.330">
                <joint name="left_ankle_pitch" axis="0 1 0" range="-1.0 1.0"/>
                <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
                <!-- The foot is the body below the ankle-roll joint: a force/torque sensor on a
                     site of this body measures what the foot exchanges with the ankle link. -->
                <body name="left_foot">
                  <joint name="left_ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
                  <inertial pos="0.02 0.0 -0.07" mass="1.0" diaginertia="0.0024 0.0064 0.0082"/>
                  <site name="left_ft" pos="0 0 0"/>
                  <geom name="left_ankle_geom" type="box" size="0.04 0.03 0.04" pos="0 0 -0.05"/>
                  <geom name="left_sole_visual" class="sole_visual" size="0.135 0.08 0.01"
                        pos="0.02 0.02 -0.102"/>
                  <geom name="left_sole_0" class="sole" pos="0.155 0.100 -0.107"/>
                  <geom name="left_sole_1" class="sole" pos="0.155 -0.060 -0.107"/>
                  <geom name="left_sole_2" class="sole" pos="-0.115 -0.060 -0.107"/>
                  <geom name="left_sole_3" class="sole" pos="-0.115 0.100 -0.107"/>
                  <geom name="left_edge_0" class="sole_edge" fromto="-0.105 0.100 -0.103 0.145 0.100 -0.103"/>
                  <geom name="left_edge_1" class="sole_edge" fromto="-0.105 -0.060 -0.103 0.145 -0.060 -0.103"/>
                  <site name="left_corner_0" class="corner" pos="0.155 0.100 -0.112"/>
                  <site name="left_corner_1" class="corner" pos="0.155 -0.060 -0.112"/>
                  <site name="left_corner_2" class="corner" pos="-0.115 -0.060 -0.112"/>
                  <site name="left_corner_3" class="corner" pos="-0.115 0.100 -0.112"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- Right leg: the mirror image; its outer side is -y, so d = 0.060 and b = 0.100. -->
      <body name="right_hip_yaw_link" pos="0.032 -0.075 -0.127">
        <joint name="right_hip_yaw" axis="0 0 1" range="-0.6 0.6"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
        <body name="right_hip_roll_link">
          <joint name="right_hip_roll" axis="1 0 0" range="-0.5 0.5"/>
          <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
          <body name="right_thigh">
            <joint name="right_hip_pitch" axis="0 1 0" range="-2.0 0.7"/>
            <inertial pos="0 0 -0.14" mass="2.8" diaginertia="0.028 0.028 0.005"/>
            <geom name="right_thigh_geom" type="capsule" size="0.05" fromto="0 0 -0.03 0 0 -0.30"
                  class="limb"/>
            <body name="right_shank" pos="0 0 -0.330">
              <joint name="right_knee" axis="0 1 0" range="-0.05 2.4"/>
              <inertial pos="0 0 -0.13" mass="1.9" diaginertia="0.018 0.018 0.0024"/>
              <geom name="right_shank_geom" type="capsule" size="0.04" fromto="0 0 -0.03 0 0 -0.30"
                    class="limb"/>
              <body name="right_ankle_pitch_link" pos="0 0 -0.330">
                <joint name="right_ankle_pitch" axis="0 1 0" range="-1.0 1.0"/>
                <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
                <body name="right_foot">
                  <joint name="right_ankle_roll" axis="1 0 0" range="-0.5 0.5"/>
                  <inertial pos="0.02 0.0 -0.07" mass="1.0" diaginertia="0.0024 0.0064 0.0082"/>
                  <site name="right_ft" pos="0 0 0"/>
                  <geom name="right_ankle_geom" type="box" size="0.04 0.03 0.04" pos="0 0 -0.05"/>
                  <geom name="right_sole_visual" class="sole_visual" size="0.135 0.08 0.01"
                        pos="0.02 -0.02 -0.102"/>
                  <geom name="right_sole_0" class="sole" pos="0.155 0.060 -0.107"/>
                  <geom name="right_sole_1" class="sole" pos="0.155 -0.100 -0.107"/>
                  <geom name="right_sole_2" class="sole" pos="-0.115 -0.100 -0.107"/>
                  <geom name="right_sole_3" class="sole" pos="-0.115 0.060 -0.107"/>
                  <geom name="right_edge_0" class="sole_edge" fromto="-0.105 0.060 -0.103 0.145 0.060 -0.103"/>
                  <geom name="right_edge_1" class="sole_edge" fromto="-0.105 -0.100 -0.103 0.145 -0.100 -0.103"/>
                  <site name="right_corner_0" class="corner" pos="0.155 0.060 -0.112"/>
                  <site name="right_corner_1" class="corner" pos="0.155 -0.100 -0.112"/>
                  <site name="right_corner_2" class="corner" pos="-0.115 -0.100 -0.112"/>
                  <site name="right_corner_3" class="corner" pos="-0.115 0.060 -0.112"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="left_hip_yaw" joint="left_hip_yaw"/>
    <position name="left_hip_roll" joint="left_hip_roll"/>
    <position name="left_hip_pitch" joint="left_hip_pitch"/>
    <position name="left_knee" joint="left_knee"/>
    <position name="left_ankle_pitch" joint="left_ankle_pitch"/>
    <position name="left_ankle_roll" joint="left_ankle_roll"/>
    <position name="right_hip_yaw" joint="right_hip_yaw"/>
    <position name="right_hip_roll" joint="right_hip_roll"/>
    <position name="right_hip_pitch" joint="right_hip_pitch"/>
    <position name="right_knee" joint="right_knee"/>
    <position name="right_ankle_pitch" joint="right_ankle_pitch"/>
    <position name="right_ankle_roll" joint="right_ankle_roll"/>
  </actuator>

  <sensor>
    <!-- Ankle 6-axis force/torque sensors (F^rel, tau^rel), in the foot frame at the ankle point.
         Raw MuJoCo convention; kinematics.ground_wrench turns them into the ground reaction. -->
    <force name="left_force" site="left_ft"/>
    <torque name="left_torque" site="left_ft"/>
    <force name="right_force" site="right_ft"/>
    <torque name="right_torque" site="right_ft"/>
    <!-- IMU on the pelvis. -->
    <framequat name="body_quat" objtype="site" objname="imu"/>
    <gyro name="body_gyro" site="imu"/>
    <accelerometer name="body_accel" site="imu"/>
  </sensor>

  <keyframe>
    <!-- Standing with slightly bent knees: hip pitch -0.2, knee 0.4, ankle pitch -0.2 keeps the
         ankles under the hips and the feet flat; pelvis height 0.127 + 0.66 cos(0.2) + 0.112. -->
    <key name="stand"
         qpos="0 0 0.8858442 1 0 0 0
               0 0 -0.2 0.4 -0.2 0
               0 0 -0.2 0.4 -0.2 0"
         ctrl="0 0 -0.2 0.4 -0.2 0
               0 0 -0.2 0.4 -0.2 0"/>
  </keyframe>
</mujoco>
