# sensor_msgs/msg/JointState: the AUBO-C5 at the start pose of demo_01.
# ros2 topic pub --once /joint_states sensor_msgs/msg/JointState "$(cat joint_state.yaml)"
header:
  stamp: {sec: 0, nanosec: 0}
  frame_id: ''
name: [shoulder_joint, upperArm_joint, foreArm_joint, wrist1_joint, wrist2_joint, wrist3_joint]
position: [-0.493684, -0.165173, 2.202089, 0.797562, 1.570485, -0.493714]
velocity: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
effort: []
