"""gmmkvs_ros: learn AUBO-C5 motions from demonstrations with GMM-KVS + GMR (ROS 2 Jazzy).

Layers, in data-flow order (docs/architecture.md has the map and the import rule):
:mod:`~gmmkvs_ros.data` (bags, demonstrations) -> :mod:`~gmmkvs_ros.learning` (k selection,
GMM, GMR) -> :mod:`~gmmkvs_ros.robot` (kinematics, timing, safety gate, skill) ->
:mod:`~gmmkvs_ros.app` (pipelines) -> :mod:`~gmmkvs_ros.ros` (messages, nodes) and
:mod:`~gmmkvs_ros.cli`. Only :mod:`gmmkvs_ros.ros` touches rclpy and ROS message types;
:mod:`gmmkvs_ros.core` names the public ROS-free API.
"""

__version__ = "0.1.0"
