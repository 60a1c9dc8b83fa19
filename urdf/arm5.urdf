<?xml version="1.0"?>
<!--
  The seed's 5-DOF desktop arm (../shared/seeds/000_a1784a6c182d4c1d.txt), hand-written for botlab.
  Primitives only (no mesh files), so Drake and any other URDF reader load it as it is.

  Joints, in the order of the plant's q (systems/arm_urdf.py names them):
    base_yaw        revolute about the base's +z (up); NEMA 17 stepper, actuator base_stepper
    shoulder_pitch  revolute about +y; MG996R servo, actuator shoulder_servo
    elbow_pitch     revolute about +y; MG996R servo, actuator elbow_servo
    wrist_roll      revolute about the forearm's axis (+z of the forearm); SG90, wrist_servo
    gripper         prismatic jaw along +y of the hand; SG90 on a rack, gripper_servo

  Frames: base_link sits on the table top under the yaw axis, x forward, y left, z up. At q = 0
  every link frame is parallel to base_link and the arm stands straight up (the "candle" pose
  that a bracket kit takes with every servo at 90 deg). Positive shoulder_pitch and elbow_pitch
  lean the arm forward and down (rotation about +y takes +z towards +x). The `tool` frame is the
  point between the jaw pads, on the wrist-roll axis: z along the approach direction, y the
  direction the moving jaw opens.

  Lengths (a typical desktop aluminium-bracket arm, e.g. the DIY MG996R/SG90 kits; assumed, the
  seed gives no dimensions; see ../shared/reference/arm.md for the servos):
    table to shoulder axis  0.045 + 0.025 = 0.070 m  (base housing + turntable bracket)
    shoulder to elbow       0.105 m
    elbow to wrist roll     0.100 m
    wrist roll to tool      0.070 m  (SG90 gripper: palm + half the 35 mm jaw pads)
  The standard DH table in systems/arm_dh.py is built from these joint origins and must agree with
  this file to 1e-9 m (tests/test_arm_dh.py).

  Joint limits: every servo turns 0..180 deg, mapped onto a 180 deg joint range centred on the
  candle pose (servo 90 deg = joint 0); the gripper's 180 deg of servo drive the jaw 0..40 mm
  (gap between the pads). The base stepper could turn further, but its range is kept to the
  same +/-90 deg: one command scale for every joint, and half a turn of cable twist at most.
  With the shoulder able to lean back past vertical, +/-90 deg of yaw still covers every
  azimuth. The servo-degree mapping is in systems/arm_servo_mounting.py (ARM_JOINT_SERVOS).
  Workspace that follows: the tool point reaches a shell 0.200 to 0.275 m from the shoulder axis
  (with the elbow within +/-90 deg the arm cannot fold closer than sqrt(0.105^2 + 0.17^2)); a
  block on the table is within reach 0.19 to 0.27 m from the base.

  Efforts and speeds (datasheet values at 4.8 V, reference/arm.md):
    MG996R  9.4 kg cm = 0.92 N m, 0.17 s / 60 deg = 6.16 rad/s
    SG90    1.8 kg cm = 0.18 N m, 0.10 s / 60 deg = 10.47 rad/s
    gripper SG90 on a pinion of 12.7 mm radius (40 mm of rack per 180 deg):
            0.18 / 0.0127 = 14 N, 10.47 * 0.0127 = 0.13 m/s
    NEMA 17 (17HS4401) direct drive: 0.40 N m holding torque; 3.14 rad/s (half a turn a second,
            what an A4988 keeps up under load); gearing and steps live with the stepper model.
  Joint damping and friction are 0: the actuator models (systems/arm_servo.py, arm_stepper.py,
  arm_pid.py) own the gearbox losses, so the number is written down in one place.

  Masses (servo + bracket, datasheet servo masses; brackets weighed as typical 2 mm aluminium
  kit parts; assumed):
    base_link    0.430 kg  NEMA 17 (0.28 kg) + housing and plate (0.15 kg); welded to the table
    turntable    0.105 kg  plate (0.03) + shoulder MG996R (0.055) + bracket (0.02)
    upper_arm    0.085 kg  two U brackets (2 x 0.015) + elbow MG996R (0.055) at the elbow end;
                           centre of mass 0.08 m from the shoulder
    forearm      0.035 kg  bracket tube (0.02) + wrist SG90 (0.009) + its horn plate (0.006)
    wrist        0.030 kg  gripper SG90 (0.009) + palm, rack guide and fixed jaw (0.021)
    gripper_jaw  0.008 kg  printed jaw with its rack
  Inertias are those of solid boxes (or a cylinder for the base) of the outline given in each
  link, about the centre of mass: rough, but the servos' position loops dominate the dynamics.

  Collision geometry: the two jaw pads (boxes, 20 x 5 x 35 mm) with rubber-pad friction and
  compliant-hydroelastic contact, so a block can be gripped; systems/arm_model.py adds the table
  (rigid) and the block (25 mm, 20 g, compliant). The other links have none: the sim studies
  grasps, not the arm hitting itself.
-->
<robot name="arm5" xmlns:drake="http://drake.mit.edu">
  <material name="black"><color rgba="0.10 0.10 0.10 1"/></material>
  <material name="silver"><color rgba="0.75 0.75 0.78 1"/></material>
  <material name="blue"><color rgba="0.15 0.35 0.80 1"/></material>
  <material name="orange"><color rgba="0.95 0.55 0.10 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.0225" rpy="0 0 0"/>
      <mass value="0.43"/>
      <inertia ixx="3.41e-4" ixy="0" ixz="0" iyy="3.41e-4" iyz="0" izz="5.38e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.045"/></geometry>
      <material name="black"/>
    </visual>
  </link>

  <joint name="base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="turntable"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="0.4" velocity="3.14"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="turntable">
    <inertial>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <mass value="0.105"/>
      <inertia ixx="3.94e-5" ixy="0" ixz="0" iyy="3.94e-5" iyz="0" izz="6.3e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.004" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.008"/></geometry>
      <material name="silver"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.017" rpy="0 0 0"/>
      <geometry><box size="0.04 0.055 0.02"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="shoulder_pitch" type="revolute">
    <parent link="turntable"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="0.92" velocity="6.16"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="upper_arm">
    <inertial>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <mass value="0.085"/>
      <inertia ixx="9.58e-5" ixy="0" ixz="0" iyy="8.45e-5" iyz="0" izz="2.41e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0525" rpy="0 0 0"/>
      <geometry><box size="0.03 0.05 0.105"/></geometry>
      <material name="silver"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.095" rpy="0 0 0"/>
      <geometry><box size="0.02 0.04 0.04"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.105" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="0.92" velocity="6.16"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="forearm">
    <inertial>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <mass value="0.035"/>
      <inertia ixx="3.18e-5" ixy="0" ixz="0" iyy="3.10e-5" iyz="0" izz="4.45e-6"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.025 0.03 0.10"/></geometry>
      <material name="silver"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><box size="0.023 0.012 0.022"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="wrist_roll" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963267948966" upper="1.5707963267948966" effort="0.18" velocity="10.47"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <!-- The hand: palm, gripper SG90 and the fixed jaw, whose inner face is 12.5 mm to the -y side of
       the roll axis, so that a gripped 25 mm block is centred on the tool frame. -->
  <link name="wrist">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="1.03e-5" ixy="0" ixz="0" iyy="1.03e-5" iyz="0" izz="8.0e-6"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.03 0.07 0.05"/></geometry>
      <material name="black"/>
    </visual>
    <visual>
      <origin xyz="0 -0.015 0.07" rpy="0 0 0"/>
      <geometry><box size="0.02 0.005 0.035"/></geometry>
      <material name="orange"/>
    </visual>
    <collision name="fixed_jaw_pad">
      <origin xyz="0 -0.015 0.07" rpy="0 0 0"/>
      <geometry><box size="0.02 0.005 0.035"/></geometry>
      <drake:proximity_properties>
        <!-- Rubber pads on the jaws (common on hobby grippers); assumed friction. -->
        <drake:mu_static value="0.9"/>
        <drake:mu_dynamic value="0.8"/>
        <!-- Hydroelastic: box-on-box point contact touches at one corner and a grasp rocks on
             it; a pressure field over the pad's face holds the block steadily. 1 MPa is soft
             rubber (Drake's documentation suggests 1e5-1e7 Pa for compliant grippers). -->
        <drake:compliant_hydroelastic/>
        <drake:hydroelastic_modulus value="1.0e6"/>
        <drake:hunt_crossley_dissipation value="10.0"/>
        <!-- For point contact, when a model runs without hydroelastics: 0.05 mm per newton. -->
        <drake:point_contact_stiffness value="2.0e4"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <!-- The joint frame sits on the fixed jaw's inner face, so q = gap between the pads (m). -->
  <joint name="gripper" type="prismatic">
    <parent link="wrist"/>
    <child link="gripper_jaw"/>
    <origin xyz="0 -0.0125 0.07" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="14" velocity="0.13"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="gripper_jaw">
    <inertial>
      <origin xyz="0 0.0025 0" rpy="0 0 0"/>
      <mass value="0.008"/>
      <inertia ixx="8.33e-7" ixy="0" ixz="0" iyy="1.08e-6" iyz="0" izz="2.83e-7"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0025 0" rpy="0 0 0"/>
      <geometry><box size="0.02 0.005 0.035"/></geometry>
      <material name="orange"/>
    </visual>
    <collision name="moving_jaw_pad">
      <origin xyz="0 0.0025 0" rpy="0 0 0"/>
      <geometry><box size="0.02 0.005 0.035"/></geometry>
      <drake:proximity_properties>
        <drake:mu_static value="0.9"/>
        <drake:mu_dynamic value="0.8"/>
        <drake:compliant_hydroelastic/>
        <drake:hydroelastic_modulus value="1.0e6"/>
        <drake:hunt_crossley_dissipation value="10.0"/>
        <drake:point_contact_stiffness value="2.0e4"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <!-- The tool point: between the jaw pads, on the roll axis. -->
  <joint name="tool_mount" type="fixed">
    <parent link="wrist"/>
    <child link="tool"/>
    <origin xyz="0 0 0.07" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>

  <transmission name="base_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="base_yaw">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="base_stepper"/>
  </transmission>
  <transmission name="shoulder_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_pitch">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_servo"/>
  </transmission>
  <transmission name="elbow_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="elbow_pitch">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="elbow_servo"/>
  </transmission>
  <transmission name="wrist_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_roll">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_servo"/>
  </transmission>
  <transmission name="gripper_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="gripper">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="gripper_servo"/>
  </transmission>
</robot>
