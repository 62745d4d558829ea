<?xml version="1.0"?>
<!--
  AUBO-C5 6-DOF arm, kinematics + limits + inertials only (no meshes).
  Written for gmmkvs_ros from the maker's published figures (AUBO ROS 2 driver
  aubo_description/urdf/aubo_C5.urdf and the aubo_description repository);
  see docs/kinematics.md for the source notes.
  - joint names are the driver's (the trajectory controller matches joints by name);
  - position limits: the driver's +-3.05 rad (stricter than aubo_description's +-2 pi);
  - velocity limits: the stricter of the two sources (2.566 / 3.107 rad/s);
  - no acceleration limits are published: see config/joint_limits.yaml.
  - collision: one <cylinder> per link along its kinematic segment (joint origin to the next
    joint origin, radii 0.04-0.075 m): a simple envelope for the validation gate's
    self-collision check, NOT the real shell; the gate checks each cylinder as a capsule
    (cylinder plus hemispherical caps, so never smaller); see docs/kinematics.md.
  The tool frame is not in this file: ArmKinematics(tool_offset=...) adds it on top of
  the flange frame, so a different tool never needs an edited URDF.
-->
<robot name="aubo_c5">
  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/>
    <child link="aubo_base"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="aubo_base">
    <!-- base housing, table to the shoulder joint: checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0 0 0.061" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.122"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.000129 0.001249 0.016678" rpy="0 0 0"/>
      <mass value="1.539"/>
      <inertia ixx="0.003278" ixy="0" ixz="0" iyy="0.003017" iyz="0" izz="0.005841"/>
    </inertial>
  </link>

  <joint name="shoulder_joint" type="revolute">
    <parent link="aubo_base"/>
    <child link="shoulder_Link"/>
    <origin xyz="0 0 0.122" rpy="0 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="133" velocity="2.566"/>
  </joint>
  <link name="shoulder_Link">
    <!-- shoulder axis to the upper-arm joint (y, 0.1215 m): checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0 0.06075 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.065" length="0.1215"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.00001 0.001807 -0.013854" rpy="0 0 0"/>
      <mass value="4.849"/>
      <inertia ixx="0.011842" ixy="0" ixz="0" iyy="0.0118" iyz="0" izz="0.008103"/>
    </inertial>
  </link>

  <joint name="upperArm_joint" type="revolute">
    <parent link="shoulder_Link"/>
    <child link="upperArm_Link"/>
    <origin xyz="0 0.1215 0" rpy="-1.5707963267948966 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="133" velocity="2.566"/>
  </joint>
  <link name="upperArm_Link">
    <!-- upper arm, joint to joint along x (0.408 m): checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0.204 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.06" length="0.408"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.2040 0 0.006603" rpy="0 0 0"/>
      <mass value="10.836"/>
      <inertia ixx="0.026024" ixy="0" ixz="0" iyy="0.432805" iyz="0" izz="0.425155"/>
    </inertial>
  </link>

  <joint name="foreArm_joint" type="revolute">
    <parent link="upperArm_Link"/>
    <child link="foreArm_Link"/>
    <origin xyz="0.408 0 0" rpy="-3.141592653589793 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="133" velocity="2.566"/>
  </joint>
  <link name="foreArm_Link">
    <!-- forearm, joint to joint along x (0.376 m): checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0.188 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.376"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.264626 -0.00002 0.093611" rpy="0 0 0"/>
      <mass value="2.849"/>
      <inertia ixx="0.003634" ixy="0" ixz="0" iyy="0.065327" iyz="0" izz="0.064676"/>
    </inertial>
  </link>

  <joint name="wrist1_joint" type="revolute">
    <parent link="foreArm_Link"/>
    <child link="wrist1_Link"/>
    <origin xyz="0.376 0 0" rpy="3.141592653589793 0 1.5707963267948966"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="13.5" velocity="3.107"/>
  </joint>
  <link name="wrist1_Link">
    <!-- wrist 1 to wrist 2 along y (0.1025 m): checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0 0.05125 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.1025"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.000038 0.011278 -0.001539" rpy="0 0 0"/>
      <mass value="1.628"/>
      <inertia ixx="0.001951" ixy="0" ixz="0" iyy="0.001154" iyz="0" izz="0.001931"/>
    </inertial>
  </link>

  <joint name="wrist2_joint" type="revolute">
    <parent link="wrist1_Link"/>
    <child link="wrist2_Link"/>
    <origin xyz="0 0.1025 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="13.5" velocity="3.107"/>
  </joint>
  <link name="wrist2_Link">
    <!-- wrist 2 to wrist 3 along -y (0.094 m): checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0 -0.047 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.094"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.000038 -0.011278 -0.001539" rpy="0 0 0"/>
      <mass value="1.628"/>
      <inertia ixx="0.001951" ixy="0" ixz="0" iyy="0.001154" iyz="0" izz="0.001931"/>
    </inertial>
  </link>

  <joint name="wrist3_joint" type="revolute">
    <parent link="wrist2_Link"/>
    <child link="wrist3_Link"/>
    <origin xyz="0 -0.094 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="13.5" velocity="3.107"/>
  </joint>
  <link name="wrist3_Link">
    <!-- flange disc, 20 mm behind the flange face: checked as a capsule (robot/collision.py) -->
    <collision>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.02"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.000022 0.0006 -0.017081" rpy="0 0 0"/>
      <mass value="0.198"/>
      <inertia ixx="0.000118" ixy="0" ixz="0" iyy="0.000112" iyz="0" izz="0.000184"/>
    </inertial>
  </link>

  <!-- Tool flange = origin of wrist3_Link (maker's convention). -->
  <joint name="flange_joint" type="fixed">
    <parent link="wrist3_Link"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>
</robot>
