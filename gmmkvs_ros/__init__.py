"""gmmkvs_ros: learn AUBO-C5 motions from demonstrations with GMM-KVS + GMR (ROS 2 Jazzy).

The numerical core (:mod:`gmmkvs_ros.core`) imports without rclpy; only
:mod:`gmmkvs_ros.conversions` and :mod:`gmmkvs_ros.nodes` touch ROS types.
"""

__version__ = "0.1.0"
