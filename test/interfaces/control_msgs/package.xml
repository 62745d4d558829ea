<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- TEST-ONLY stand-in for ros-jazzy-control-msgs (not on PyPI): only the three interfaces
       the generator and sim_arm use, written from their field lists so the type hashes equal
       Jazzy's (test/build_interfaces.py checks that). On a robot use the apt package. -->
  <name>control_msgs</name>
  <version>5.8.0</version>
  <description>FollowJointTrajectory, JointTolerance and JointComponentTolerance, built for the gmmkvs_ros tests.</description>
  <maintainer email="gmmkvs-dev@example.com">gmmkvs_ros developers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>action_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <depend>trajectory_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
