"""The arm: kinematics, collision, timing, the safety gate, braking and the motion skill; ROS-free."""
