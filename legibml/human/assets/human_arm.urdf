<?xml version="1.0"?>
<!--
  A right human arm as a serial chain (legibml.human.arm.ArmChain).

  Base frame "shoulder" at the glenohumeral joint centre: x = the person's
  right, y = forward, z = up. Zero posture: arm hanging straight down (upper
  arm and forearm along -z), forearm in mid-position (thumb forward).

  Link lengths (Winter, D. A., Biomechanics and Motor Control of Human
  Movement, 4th ed., Wiley 2009, Fig. 4.1 after Drillis & Contini 1966, segment lengths as
  fractions of body height H, here H = 1.75 m):
    upper arm, shoulder to elbow centre: 0.186 H = 0.3255 m
    forearm, elbow to wrist centre:      0.146 H = 0.2555 m

  Joint limits: normal active ranges of motion from the American Academy of
  Orthopaedic Surgeons (Joint Motion: Method of Measuring and Recording,
  1965; Greene & Heckman, The Clinical Measurement of Joint Motion, AAOS
  1994), in radians:
    shoulder_flexion    extension 60 deg .. flexion 180 deg        [-1.0472, 3.1416]
    shoulder_abduction  cross-body adduction 45 deg .. abduction 180 deg [-0.7854, 3.1416]
    shoulder_rotation   external 90 deg .. internal 70 deg         [-1.5708, 1.2217]
    elbow_flexion       0 .. flexion 150 deg                       [0, 2.6180]
    wrist_pronation     supination 80 deg .. pronation 80 deg      [-1.3963, 1.3963]
    wrist_flexion       extension 70 deg .. flexion 80 deg         [-1.2217, 1.3963]
    wrist_deviation     ulnar 30 deg .. radial 20 deg              [-0.5236, 0.3491]
  Positive angles are the named motion (flexion, abduction, internal
  rotation, pronation, radial deviation).

  The end link "hand" is the wrist joint centre, the point the Kinect tracks:
  the three wrist joints sit at that point and do not move it.
  Velocity and effort values are placeholders required by the URDF format.
  No inertial, visual or collision elements: kinematics only.
-->
<robot name="human_right_arm">
  <link name="shoulder"/>
  <link name="upper_arm_flexed"/>
  <link name="upper_arm_abducted"/>
  <link name="upper_arm"/>
  <link name="forearm"/>
  <link name="wrist_pronated"/>
  <link name="wrist_flexed"/>
  <link name="hand"/>

  <joint name="shoulder_flexion" type="revolute">
    <parent link="shoulder"/>
    <child link="upper_arm_flexed"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0471975511965976" upper="3.141592653589793" effort="100" velocity="10"/>
  </joint>
  <joint name="shoulder_abduction" type="revolute">
    <parent link="upper_arm_flexed"/>
    <child link="upper_arm_abducted"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.7853981633974483" upper="3.141592653589793" effort="100" velocity="10"/>
  </joint>
  <joint name="shoulder_rotation" type="revolute">
    <parent link="upper_arm_abducted"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.2217304763960306" effort="100" velocity="10"/>
  </joint>
  <joint name="elbow_flexion" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 -0.3255" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="2.6179938779914944" effort="100" velocity="10"/>
  </joint>
  <joint name="wrist_pronation" type="revolute">
    <parent link="forearm"/>
    <child link="wrist_pronated"/>
    <origin xyz="0 0 -0.2555" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3962634015954636" upper="1.3962634015954636" effort="100" velocity="10"/>
  </joint>
  <joint name="wrist_flexion" type="revolute">
    <parent link="wrist_pronated"/>
    <child link="wrist_flexed"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2217304763960306" upper="1.3962634015954636" effort="100" velocity="10"/>
  </joint>
  <joint name="wrist_deviation" type="revolute">
    <parent link="wrist_flexed"/>
    <child link="hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5235987755982988" upper="0.3490658503988659" effort="100" velocity="10"/>
  </joint>
</robot>
