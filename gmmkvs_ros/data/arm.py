"""The AUBO-C5's joint names: the one fact about the arm that the data layer needs.

Bags are read and written in this joint order; the kinematics (:mod:`gmmkvs_ros.robot.kinematics`)
and every node use the same tuple. It sits here, at the bottom of the layers, so that
:mod:`gmmkvs_ros.data` needs nothing from :mod:`gmmkvs_ros.robot`.
"""
from __future__ import annotations

#: The six AUBO-C5 joints in the driver's (and the trajectory controller's) order.
JOINT_NAMES: tuple[str, ...] = (
    "shoulder_joint",
    "upperArm_joint",
    "foreArm_joint",
    "wrist1_joint",
    "wrist2_joint",
    "wrist3_joint",
)
