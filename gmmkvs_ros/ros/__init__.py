"""The ROS 2 adapters: numpy <-> message conversions and the nodes. The only layer importing rclpy."""
