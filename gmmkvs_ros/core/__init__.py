"""ROS-free numerical core: k selection, GMM/GMR trajectory models, kinematics, timing, bags.

Nothing under this package may import rclpy or any ``*_msgs`` package.
"""
