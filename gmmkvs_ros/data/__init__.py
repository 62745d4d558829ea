"""Data: rosbag2 MCAP writing and recovery, demonstrations, the demo store, atomic file I/O; ROS-free."""
