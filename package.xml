<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gmmkvs_ros</name>
  <version>0.1.0</version>
  <description>
    Learning robot-arm motions from kinesthetic demonstrations: recorder, learner and generator
    nodes for the AUBO-C5, with a Gaussian Mixture Model whose number of components is chosen by
    k-value selection (GMM-KVS), Gaussian Mixture Regression and Pinocchio kinematics.
  </description>
  <maintainer email="gmmkvs-dev@example.com">gmmkvs_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ament_python is the build type (exported below), not a rosdep key. Every key here
       resolves for jazzy on ubuntu:noble (test/test_package_xml.py checks that each
       third-party import of the package has one). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>control_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <!-- launch/gmmkvs.launch.py and the `ros2 launch` command -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- python3-sklearn also brings threadpoolctl (a hard dependency of scikit-learn, apt and
       pip alike), which has no rosdep key of its own. -->
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>coal</exec_depend>
  <!-- pip keys: rosdep installs them with `pip3 install -U` as root, which needs
       PIP_BREAK_SYSTEM_PACKAGES=1 on Ubuntu 24.04 (PEP 668; see README). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-toppra-pip</exec_depend>
  <!-- mcap-ros2-support pulls the mcap library, which the bag writer imports -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>ament_copyright</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
