<!--
  SO-101 arm (TheRobotStudio SO-ARM101), primitive geoms only (no meshes), for MuJoCo C and MJX.

  Sources (robots_and_libero_facts.md, section A):
    kinematics  the chain table of A.3 (from menagerie robotstudio_so101/so101.xml, 191a7ba): body
                pos/quat exactly as the table gives them (quaternions as written; the compiler
                normalises them), every joint a hinge about its body's local z; the TCP site
                `gripperframe` and the `baseframe` site (A.4)
    joints      LeRobot motor names (A.8), ranges of the menagerie joints (A.3); damping 0.60,
                frictionloss 0.052, armature 0.028 on every joint (A.5, class sts3215)
    servos      STS3215 position servos, kp 998.22 N m/rad, kv 2.731 N m s/rad, force +-2.94 N m
                (= 30 kg cm, the 12 V stall torque, A.5/A.6); ctrlranges as in the menagerie file,
                including its asymmetric wrist_roll ctrlrange (the joint limit is +-2.7438)
    inertials   masses and centres of mass of A.3 (0.632 kg with the base; 0.644 kg with the
                camera mount)
    camera      wrist_cam on camera_mount (A.4)
    options     timestep 5 ms, implicitfast, elliptic cones, impratio 10 (A.2)

  Modelling choices
  * Rotational inertias: the facts list masses and centres of mass but not the fullinertia values,
    so each link gets the diagonal inertia of a uniform box of its envelope (the collision box).
    Joint armature (0.028 kg m^2) is about 100x larger than any of these, so the servo dynamics
    barely depend on them.
  * wrist_cam: fovy 48.46 deg, the vertical field of view of the menagerie camera's sensorsize
    0.00324 m and focal length 0.0036 m (2 atan(0.00162 / 0.0036)); the project's renderer
    (envs/render.py) supports fovy cameras only. The image aspect is the caller's choice.
  * Gripper: revolute moving jaw (joint `gripper`, q = 0 jaws together, +1.745 rad wide open) on
    body moving_jaw_so101_v1; the fixed jaw belongs to body `gripper`. Pads are thin boxes whose
    inner faces sit 1 mm either side of `gripperframe` at q = 0, with the menagerie's gripper
    contact parameters (condim 6, friction 1 / 5e-3 / 5e-4, solref 0.01 1, priority 1).
  * Servo torque is clipped at +-2.94 N m (forcelimited). MuJoCo C drops a saturated actuator's kv
    term from the implicit integrator's derivative while MJX keeps it, so the two backends may part
    ways while a joint is saturated (see the note in franka_mjcf/panda.xml).
  * No gravity compensation: the real servos carry the arm's weight themselves; with kp = 998 the
    static sag is about 1 mrad (tests/test_so101.py holds a pose for 1 s).

  Geom conventions
    group 1: rendered AND used for contacts (boxes on every link, jaw pads)
    group 2: rendered only (base plate, jaw arm, camera mount)
  Collision geoms have contype = 2, conaffinity = 1; scene geoms with MuJoCo's default 1 / 1 touch
  them, but no two robot geoms ever do (2 & 1 = 0), so there is no self-collision, adjacent or
  not. Visual geoms have 0 / 0. A scene that uses explicit <pair>s only (as envs/scene.py does for
  the Panda) can zero the collision geoms' masks and pair the group-1 geoms it needs.
-->
<mujoco model="so101">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="10"
          iterations="10" ls_iterations="20"/>

  <asset>
    <material name="so101_body" rgba="0.95 0.75 0.15 1"/>
    <material name="so101_servo" rgba="0.12 0.12 0.13 1"/>
    <material name="so101_jaw" rgba="0.85 0.85 0.85 1"/>
  </asset>

  <default>
    <default class="so101">
      <joint type="hinge" axis="0 0 1" damping="0.6" frictionloss="0.052" armature="0.028"/>
      <geom contype="0" conaffinity="0" density="0"/>
      <site group="4" rgba="1 0 0 1" size="0.004"/>
      <default class="visual">
        <geom type="box" group="2" material="so101_servo"/>
      </default>
      <default class="collision">
        <geom type="box" group="1" contype="2" conaffinity="1" material="so101_body"/>
        <default class="collision_gripper">
          <geom material="so101_jaw" condim="6" friction="1 5e-3 5e-4" solref="0.01 1" priority="1"/>
        </default>
      </default>
      <default class="sts3215">
        <position kp="998.22" kv="2.731" forcerange="-2.94 2.94"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="so101">
      <inertial pos="0.01372 -0.00005 0.03348" mass="0.147" diaginertia="0.000117 0.000138 0.000178"/>
      <site name="baseframe"/>
      <geom name="base_plate" class="visual" pos="0.02 0 0.003" size="0.06 0.05 0.003"/>
      <geom name="base_box" class="collision" pos="0.025 0 0.028" size="0.045 0.04 0.028"/>

      <!-- local z points down (180 deg about y): pan axis = base -z -->
      <body name="shoulder" pos="0.0388353 0 0.0624" quat="0 0 -1 0">
        <inertial pos="-0.03076 -0.000017 -0.02527" mass="0.100006" diaginertia="3.87e-05 4.34e-05 3.7e-05"/>
        <joint name="shoulder_pan" range="-1.91986 1.91986"/>
        <geom name="shoulder_box" class="collision" pos="-0.028 0 -0.028" size="0.025 0.022 0.026"/>

        <!-- local x = base -z, local y = base -x, local z (lift axis) = base +y -->
        <body name="upper_arm" pos="-0.0303992 -0.0182778 -0.0542" quat="1 -1 -1 -1">
          <inertial pos="-0.08985 -0.00838 0.01841" mass="0.103" diaginertia="3.26e-05 0.000145 0.000156"/>
          <joint name="shoulder_lift" range="-1.7453293 1.7453293"/>
          <!-- the links sit 18.3 mm along the pitch axes, in the base's y = 0 plane -->
          <geom name="upper_arm_box" class="collision" fromto="0 0 0.0183 -0.11257 -0.028 0.0183" size="0.016 0.016"/>

          <body name="lower_arm" pos="-0.11257 -0.028 0" quat="1 0 0 1">
            <inertial pos="-0.09807 0.00324 0.01828" mass="0.104" diaginertia="2.01e-05 0.000181 0.000179"/>
            <joint name="elbow_flex" range="-1.69 1.69"/>
            <geom name="lower_arm_box" class="collision" fromto="0 0 0.0183 -0.1349 0.0052 0.0183" size="0.015 0.015"/>

            <body name="wrist" pos="-0.1349 0.0052 0" quat="1 0 0 -1">
              <inertial pos="-0.0001 -0.03861 0.02812" mass="0.079" diaginertia="3.13e-05 1.52e-05 3.13e-05"/>
              <joint name="wrist_flex" range="-1.658063 1.658063"/>
              <geom name="wrist_box" class="collision" pos="0 -0.035 0.022" size="0.017 0.028 0.016"/>

              <!-- fixed jaw + wrist-roll servo; roll axis (local z) runs back along the forearm,
                   so local -z is the approach direction and local x points up at q = 0 -->
              <body name="gripper" pos="0 -0.0611 0.0181" quat="0.0172091 -0.0172091 0.706897 0.706897">
                <inertial pos="0.00021 0.00025 -0.02519" mass="0.087" diaginertia="9.66e-05 9.27e-05 2.95e-05"/>
                <joint name="wrist_roll" range="-2.7438473 2.7438473"/>
                <geom name="gripper_box" class="collision" pos="0.002 0.004 -0.024" size="0.021 0.024 0.022"/>
                <!-- inner face at local x = 0.011, 1 mm below gripperframe -->
                <geom name="fixed_jaw_pad" class="collision_gripper" pos="0.005 0 -0.075" size="0.006 0.009 0.03"/>
                <site name="gripperframe" pos="0.012 -0.000218 -0.098127" quat="1 0 1 0"/>

                <body name="camera_mount">
                  <!-- the body's mass is its geom's (A.3: no <inertial>, 0.012 kg) -->
                  <geom name="camera_mount_box" class="visual" pos="0 0.042 -0.032" size="0.008 0.01 0.008"
                        mass="0.012"/>
                  <camera name="wrist_cam" pos="0 0.055 -0.045" euler="-0.57 0 0" fovy="48.46"/>
                </body>

                <!-- hinge axis = gripper -y; +q swings the jaw tip away from the fixed jaw -->
                <body name="moving_jaw_so101_v1" pos="0.0202 0.0188 -0.0234" quat="1 1 0 0">
                  <inertial pos="-0.00158 -0.03002 0.01928" mass="0.012" diaginertia="5.95e-06 3.88e-07 5.69e-06"/>
                  <joint name="gripper" range="-0.174533 1.7453292"/>
                  <geom name="moving_jaw_arm" class="visual" material="so101_jaw" pos="-0.002 -0.013 0.009"
                        size="0.005 0.012 0.01"/>
                  <!-- in gripper coordinates at q = 0: x 0.013 .. 0.021 (inner face 1 mm above
                       gripperframe), z -0.045 .. -0.105, y +-0.009 -->
                  <geom name="moving_jaw_pad" class="collision_gripper" pos="-0.0032 -0.0516 0.0188"
                        size="0.004 0.03 0.009"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_pan" class="sts3215" joint="shoulder_pan" ctrlrange="-1.91986 1.91986"/>
    <position name="shoulder_lift" class="sts3215" joint="shoulder_lift" ctrlrange="-1.74533 1.74533"/>
    <position name="elbow_flex" class="sts3215" joint="elbow_flex" ctrlrange="-1.69 1.69"/>
    <position name="wrist_flex" class="sts3215" joint="wrist_flex" ctrlrange="-1.65806 1.65806"/>
    <position name="wrist_roll" class="sts3215" joint="wrist_roll" ctrlrange="-2.74385 2.84121"/>
    <position name="gripper" class="sts3215" joint="gripper" ctrlrange="-0.17453 1.74533"/>
  </actuator>
</mujoco>
