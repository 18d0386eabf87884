<!--
  Franka Emika Panda arm + Franka Hand, primitive geoms only (no meshes), for MuJoCo C and MJX.

  Kinematics: the modified-DH chain of franka_ros franka_arm.xacro, written as MJCF bodies
  (every arm joint is a hinge about its body's local z). Hand on the flange (link7 + 0.107 m along z),
  turned -45 deg about z; TCP 0.1034 m along the hand z axis; fingers slide from z = 0.0584.
  Inertials: franka_ros inertial.yaml (identified values of Gaz et al.; not official Franka data).
  Actuators: position servos with menagerie panda.xml gains (kp, kv). Their torque is not clipped
  at forcerange: MuJoCo C drops a clamped actuator's kv term from the implicit integrator's
  derivative while MJX keeps it, so with clipping the two backends diverge whenever a joint
  saturates. The joint speed limits of franka_ros (dq_max, 2.175 / 2.61 rad/s) are enforced by
  the controller instead (envs/controller.py), which keeps the servo torques moderate. The
  gripper's velocity gain is the damping of its tendon, which is never clipped either.
  Gravity compensation (gravcomp="1" on the moving bodies): the Franka controller always cancels
  the arm's own weight (and robosuite's OSC, which LIBERO uses, adds it too), so the servos track
  their targets without a gravity sag; a payload is not compensated.

  Geom conventions
    group 1: rendered AND used for contacts (arm capsules, hand_collision, finger pads)
    group 2: rendered only (joint rings, finger bodies, flange)
    group 3: contacts only, not rendered (none in the robot itself)
  Every geom has contype = conaffinity = 0: a scene adds explicit <contact><pair> elements
  for the few geom pairs that matter, which keeps MJX's contact count small.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.005" integrator="implicitfast"/>

  <asset>
    <material name="panda_white" rgba="0.95 0.95 0.95 1"/>
    <material name="panda_dark" rgba="0.18 0.18 0.2 1"/>
    <material name="panda_finger" rgba="0.35 0.35 0.37 1"/>
    <material name="panda_pad" rgba="0.06 0.06 0.06 1"/>
  </asset>

  <default>
    <default class="panda">
      <!-- armature 0.1: reflected rotor inertia as in menagerie panda.xml; it also keeps the stiff
           position servos stable at a 5 ms step. damping 1: menagerie panda.xml. LIBERO's
           MountedPanda uses 0.1 / 0.01 on top of its OSC torque controller; here the servo's kv
           supplies most of the damping, so the passive term only needs to be small and nonzero. -->
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="1"/>
      <geom contype="0" conaffinity="0" density="0"/>
      <site group="4" rgba="1 0 0 1" size="0.004"/>
      <default class="link">
        <geom type="capsule" group="1" material="panda_white" rgba="0.95 0.95 0.95 1"/>
      </default>
      <default class="ring">
        <geom type="cylinder" group="2" material="panda_dark" rgba="0.18 0.18 0.2 1"/>
      </default>
      <default class="finger">
        <!-- franka_hand.xacro: prismatic along +y, 0 .. 0.04 m, damping 0.3. Armature 0.3 kg
             stands in for the reflected inertia of the finger drive; with it the stiff gripper
             servo (kp 8000 N/m) is stable at a 5 ms step (omega * dt ~ 0.3). -->
        <joint type="slide" axis="0 1 0" range="0 0.04" damping="0.3" armature="0.3"/>
        <geom type="box" group="2" material="panda_finger" rgba="0.35 0.35 0.37 1"/>
      </default>
      <default class="pad">
        <geom type="box" group="1" material="panda_pad" rgba="0.06 0.06 0.06 1"/>
      </default>
      <!-- joints 1-4: 87 N m; joints 5-7: 12 N m (franka_ros joint_limits.yaml) -->
      <!-- Franka's torque limits are 87 N m (joints 1-4) and 12 N m (joints 5-7), franka_ros
           joint_limits.yaml; they are not applied here (see the note at the top). -->
      <default class="servo_big">
        <position forcelimited="false"/>
      </default>
      <default class="servo_small">
        <position forcelimited="false"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial pos="-0.041018 -0.00014 0.049974" mass="0.629769"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-07 0.00015 8.2299e-06"/>
      <geom name="link0_foot" type="box" class="ring" size="0.11 0.09 0.015" pos="-0.035 0 0.015"/>
      <geom name="link0_capsule" class="link" fromto="0 0 0.06 0 0 0.15" size="0.075"/>

      <body name="link1" gravcomp="1" pos="0 0 0.333">
        <inertial pos="0.003875 0.002081 -0.04762" mass="4.970684"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1_ring" class="ring" pos="0 0 -0.185" size="0.072 0.01"/>
        <geom name="link1_capsule" class="link" fromto="0 0 -0.18 0 0 -0.07" size="0.065"/>

        <body name="link2" gravcomp="1" quat="1 -1 0 0">
          <inertial pos="-0.003141 -0.02872 0.003495" mass="0.646926"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_ring" class="ring" size="0.07 0.066"/>
          <geom name="link2_capsule" class="link" fromto="0 -0.04 0 0 -0.17 0" size="0.06"/>

          <body name="link3" gravcomp="1" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial pos="0.027518 0.039252 -0.066502" mass="3.228604"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3_ring" class="ring" pos="0 0 -0.15" size="0.064 0.01"/>
            <geom name="link3_capsule" class="link" fromto="0 0 -0.145 0 0 -0.03" size="0.06"/>
            <geom name="link3_elbow" class="link" fromto="0 0 -0.03 0.0825 0 -0.01" size="0.055"/>

            <body name="link4" gravcomp="1" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial pos="-0.05317 0.104419 0.027454" mass="3.587895"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_ring" class="ring" size="0.062 0.062"/>
              <geom name="link4_capsule" class="link" fromto="0 0.02 0 -0.0825 0.1 0" size="0.055"/>

              <body name="link5" gravcomp="1" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial pos="-0.011953 0.041065 -0.038437" mass="1.225946"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5_ring" class="ring" pos="0 0 -0.29" size="0.06 0.01"/>
                <geom name="link5_capsule" class="link" fromto="0 0 -0.285 0 0 -0.07" size="0.055"/>
                <geom name="link5_wrist" class="link" fromto="0 0.03 -0.07 0 0.03 -0.01" size="0.045"/>

                <body name="link6" gravcomp="1" quat="1 1 0 0">
                  <inertial pos="0.060149 -0.014117 -0.010517" mass="1.666555"
                            fullinertia="0.001964 0.00435 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_ring" class="ring" size="0.058 0.05"/>
                  <geom name="link6_capsule" class="link" fromto="0 0 0 0.088 0 0" size="0.05"/>

                  <body name="link7" gravcomp="1" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial pos="0.010517 -0.004252 0.061597" mass="0.735522"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_capsule" class="link" fromto="0 0 -0.02 0 0 0.07" size="0.05"/>
                    <geom name="flange" class="ring" pos="0 0 0.1" size="0.045 0.007"/>

                    <!-- Franka Hand: on the flange (0.107 m along link7 z), -45 deg about z. -->
                    <body name="hand" gravcomp="1" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <geom name="hand_adaptor" class="ring" pos="0 0 0.007" size="0.034 0.007"/>
                      <geom name="hand_collision" type="box" class="link" material="panda_dark"
                            rgba="0.18 0.18 0.2 1" size="0.022 0.1 0.022" pos="0 0 0.036"/>
                      <site name="tcp" pos="0 0 0.1034"/>
                      <!-- Wrist camera, after robosuite's eye_in_hand: 5 cm to the side of the hand
                           (hand +x, across the finger travel), looking along the approach axis
                           (camera -z = hand +z), image up = hand +x, so the fingertips show at the
                           bottom of the image with the gap between them in view. -->
                      <camera name="eye_in_hand" pos="0.05 0 0" quat="0 0.7071068 0.7071068 0" fovy="75"/>

                      <body name="left_finger" gravcomp="1" pos="0 0 0.0584">
                        <inertial pos="0 0 0" mass="0.015" diaginertia="2.375e-06 2.375e-06 7.5e-07"/>
                        <joint name="finger_joint1" class="finger"/>
                        <geom name="left_finger_body" class="finger" size="0.0105 0.006 0.027" pos="0 0.014 0.027"/>
                        <!-- pad: inner face on the finger's y = 0 plane, so the gap is 2 * q;
                             pad centre at hand z = 0.0584 + 0.045 = 0.1034 (the TCP). -->
                        <geom name="left_finger_pad" class="pad" size="0.0095 0.004 0.009" pos="0 0.004 0.045"/>
                      </body>
                      <body name="right_finger" gravcomp="1" pos="0 0 0.0584" quat="0 0 0 1">
                        <inertial pos="0 0 0" mass="0.015" diaginertia="2.375e-06 2.375e-06 7.5e-07"/>
                        <joint name="finger_joint2" class="finger"/>
                        <geom name="right_finger_body" class="finger" size="0.0105 0.006 0.027" pos="0 0.014 0.027"/>
                        <geom name="right_finger_pad" class="pad" size="0.0095 0.004 0.009" pos="0 0.004 0.045"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- the fingers mimic each other (franka_hand.xacro: finger_joint2 mimics finger_joint1) -->
    <joint name="finger_coupling" joint1="finger_joint1" joint2="finger_joint2"
           solimp="0.95 0.99 0.001" solref="0.01 1"/>
  </equality>

  <tendon>
    <!-- mean finger opening in metres (half the gap between the pads) -->
    <fixed name="gripper_opening" damping="800">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>

  <actuator>
    <position name="actuator1" class="servo_big" joint="joint1" kp="4500" kv="450" ctrlrange="-2.8973 2.8973"/>
    <position name="actuator2" class="servo_big" joint="joint2" kp="4500" kv="450" ctrlrange="-1.7628 1.7628"/>
    <position name="actuator3" class="servo_big" joint="joint3" kp="3500" kv="350" ctrlrange="-2.8973 2.8973"/>
    <position name="actuator4" class="servo_big" joint="joint4" kp="3500" kv="350" ctrlrange="-3.0718 -0.0698"/>
    <position name="actuator5" class="servo_small" joint="joint5" kp="2000" kv="200" ctrlrange="-2.8973 2.8973"/>
    <position name="actuator6" class="servo_small" joint="joint6" kp="2000" kv="200" ctrlrange="-0.0175 3.7525"/>
    <position name="actuator7" class="servo_small" joint="joint7" kp="2000" kv="200" ctrlrange="-2.8973 2.8973"/>
    <!-- ctrl = opening of each finger in metres (0.04 open, 0 closed). The servo drives the mean
         opening (tendon gripper_opening), so both fingers get half its force and the equality only
         keeps them symmetric (driving finger_joint1 alone makes finger_joint2 ring through the
         soft equality). Closing on an object of width w leaves an error of w / 2: each pad
         squeezes with kp * w / 4, i.e. 16 N on an 8 mm bowl wall and 100 N (Franka Hand: 70 N
         continuous, 140 N peak) on a 5 cm box. forcerange exceeds kp * 0.04, so the force is
         never clipped inside ctrlrange: a clipped servo loses its implicit damping and the
         fingers overshoot. kv / kp = 0.1 s: a full close takes about 0.25 s. -->
    <position name="gripper" class="panda" tendon="gripper_opening" kp="8000"
              forcerange="-400 400" ctrlrange="0 0.04"/>
  </actuator>
</mujoco>
