<?xml version="1.0"?>
<!--
  dVRK Patient Side Manipulator (PSM) with a large needle driver, as a serial chain.
  Written for dvrk-twin from the modified-DH table of the dVRK (see README.md beside this file
  for the derivation of every joint origin, the masses and the differences from the real arm).
  Every link frame below is the DH frame of the same number; the root link "rcm" is the remote
  centre of motion, the frame of the dVRK's local/measured_cp.
-->
<robot name="dvrk_psm">
  <material name="instrument_black"><color rgba="0.08 0.08 0.09 1"/></material>
  <material name="cannula_grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="steel"><color rgba="0.78 0.80 0.83 1"/></material>
  <material name="jaw_steel"><color rgba="0.62 0.64 0.68 1"/></material>
  <material name="housing_blue"><color rgba="0.20 0.35 0.65 1"/></material>

  <!-- Step 0: the RCM, fixed in the world (mass 0 with a fixed base). -->
  <link name="rcm">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

  <!-- Step 1: yaw. T1 = RotX(+pi/2) RotZ(q1 + pi/2). -->
  <joint name="yaw" type="revolute">
    <parent link="rcm"/>
    <child link="yaw_link"/>
    <origin xyz="0 0 0" rpy="1.5707963268 -1.5707963268 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.588" upper="1.588" effort="4.97" velocity="1.5708"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="yaw_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.20"/>
      <inertia ixx="4e-4" ixy="0" ixz="0" iyy="4e-4" iyz="0" izz="4e-4"/>
    </inertial>
  </link>

  <!-- Step 2: pitch. T2 = RotX(-pi/2) RotZ(q2 - pi/2). Carries the cannula (visual only). -->
  <joint name="pitch" type="revolute">
    <parent link="yaw_link"/>
    <child link="pitch_link"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 -1.5707963268 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.925" upper="0.925" effort="4.97" velocity="1.5708"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="pitch_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.20"/>
      <inertia ixx="4e-4" ixy="0" ixz="0" iyy="4e-4" iyz="0" izz="4e-4"/>
    </inertial>
    <!-- Cannula around the shaft: from 60 mm above to 20 mm below the RCM (shaft runs along -y2). -->
    <visual>
      <origin xyz="0 0.02 0" rpy="1.5707963268 0 0"/>
      <geometry><cylinder radius="0.0058" length="0.08"/></geometry>
      <material name="cannula_grey"/>
    </visual>
  </link>

  <!-- Step 3: insertion (prismatic). T3 = RotX(+pi/2) TransZ(q3 - 0.4318). Carries the housing. -->
  <joint name="insertion" type="prismatic">
    <parent link="pitch_link"/>
    <child link="insertion_link"/>
    <origin xyz="0 0.4318 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.240" effort="14.81" velocity="0.2"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="insertion_link">
    <inertial>
      <origin xyz="0 0 -0.02"/>
      <mass value="0.10"/>
      <inertia ixx="5e-5" ixy="0" ixz="0" iyy="5e-5" iyz="0" izz="5e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02"/>
      <geometry><box size="0.05 0.07 0.04"/></geometry>
      <material name="housing_blue"/>
    </visual>
  </link>

  <!-- Step 4: roll. T4 = TransZ(0.4162) RotZ(q4). The instrument shaft, 8.4 mm diameter. -->
  <joint name="roll" type="revolute">
    <parent link="insertion_link"/>
    <child link="roll_link"/>
    <origin xyz="0 0 0.4162" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.538" upper="4.538" effort="0.33" velocity="18.85"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="roll_link">
    <inertial>
      <origin xyz="0 0 -0.2081"/>
      <mass value="0.05"/>
      <inertia ixx="7.2e-4" ixy="0" ixz="0" iyy="7.2e-4" iyz="0" izz="1e-6"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.2096"/>
      <geometry><cylinder radius="0.0042" length="0.4132"/></geometry>
      <material name="instrument_black"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.2096"/>
      <geometry><cylinder radius="0.0042" length="0.4132"/></geometry>
    </collision>
  </link>

  <!-- Step 5: wrist pitch. T5 = RotX(-pi/2) RotZ(q5 - pi/2). The clevis runs 9.1 mm along x5. -->
  <joint name="wrist_pitch" type="revolute">
    <parent link="roll_link"/>
    <child link="wrist_pitch_link"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 -1.5707963268 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.396" upper="1.396" effort="0.25" velocity="18.85"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="wrist_pitch_link">
    <inertial>
      <origin xyz="0.0045 0 0"/>
      <mass value="0.005"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
    <visual>
      <origin xyz="0.0045 0 0" rpy="0 1.5707963268 0"/>
      <geometry><cylinder radius="0.0036" length="0.0091"/></geometry>
      <material name="steel"/>
    </visual>
    <visual>
      <geometry><cylinder radius="0.0015" length="0.0086"/></geometry>
      <material name="steel"/>
    </visual>
    <collision>
      <origin xyz="0.0045 0 0" rpy="0 1.5707963268 0"/>
      <geometry><cylinder radius="0.0036" length="0.0091"/></geometry>
    </collision>
    <collision>
      <geometry><cylinder radius="0.0015" length="0.0086"/></geometry>
    </collision>
  </link>

  <!-- Step 6: wrist yaw. T6 = RotX(-pi/2) TransX(0.0091) RotZ(q6 - pi/2). The jaw pivot. -->
  <joint name="wrist_yaw" type="revolute">
    <parent link="wrist_pitch_link"/>
    <child link="wrist_yaw_link"/>
    <origin xyz="0.0091 0 0" rpy="-1.5707963268 -1.5707963268 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.396" upper="1.396" effort="0.20" velocity="18.85"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="wrist_yaw_link">
    <inertial>
      <mass value="0.003"/>
      <inertia ixx="5e-8" ixy="0" ixz="0" iyy="5e-8" iyz="0" izz="5e-8"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.0014" length="0.0040"/></geometry>
      <material name="steel"/>
    </visual>
  </link>

  <!-- Step 7: the jaws. Each finger turns about the wrist-yaw axis z6 by half the jaw opening;
       the fingers extend along +y6, which is the tool's approach axis (tool z). The joint of the
       finger on the +x6 side turns about -z6, so both fingers take +jaw/2 to open. -->
  <joint name="jaw_left" type="revolute">
    <parent link="wrist_yaw_link"/>
    <child link="jaw_left_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.349" upper="0.698" effort="0.08" velocity="9.42"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="jaw_left_link">
    <inertial>
      <origin xyz="-0.0008 0.005 0"/>
      <mass value="0.002"/>
      <inertia ixx="2e-8" ixy="0" ixz="0" iyy="2e-8" iyz="0" izz="2e-8"/>
    </inertial>
    <visual>
      <origin xyz="-0.0008 0.005 0"/>
      <geometry><box size="0.0016 0.0100 0.0035"/></geometry>
      <material name="jaw_steel"/>
    </visual>
    <collision>
      <origin xyz="-0.0008 0.005 0"/>
      <geometry><box size="0.0016 0.0100 0.0035"/></geometry>
    </collision>
  </link>
  <joint name="jaw_right" type="revolute">
    <parent link="wrist_yaw_link"/>
    <child link="jaw_right_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.349" upper="0.698" effort="0.08" velocity="9.42"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
  <link name="jaw_right_link">
    <inertial>
      <origin xyz="0.0008 0.005 0"/>
      <mass value="0.002"/>
      <inertia ixx="2e-8" ixy="0" ixz="0" iyy="2e-8" iyz="0" izz="2e-8"/>
    </inertial>
    <visual>
      <origin xyz="0.0008 0.005 0"/>
      <geometry><box size="0.0016 0.0100 0.0035"/></geometry>
      <material name="jaw_steel"/>
    </visual>
    <collision>
      <origin xyz="0.0008 0.005 0"/>
      <geometry><box size="0.0016 0.0100 0.0035"/></geometry>
    </collision>
  </link>

  <!-- Step 8: the tool tip, the large needle driver's tooltip offset (a rotation only):
       [[0,-1,0],[0,0,1],[-1,0,0]]. -->
  <joint name="tool_tip" type="fixed">
    <parent link="wrist_yaw_link"/>
    <child link="tool_tip_link"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 1.5707963268 0"/>
  </joint>
  <link name="tool_tip_link">
    <inertial>
      <mass value="0.0001"/>
      <inertia ixx="1e-10" ixy="0" ixz="0" iyy="1e-10" iyz="0" izz="1e-10"/>
    </inertial>
  </link>
</robot>
