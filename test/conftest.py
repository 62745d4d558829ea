"""Test-wide settings. DDS must stay on loopback: set before anything can import rclpy."""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "37")
os.environ.setdefault("MPLBACKEND", "Agg")
