"""Experiments reproducing the paper (offline; no ROS).

* :mod:`gmmkvs_ros.experiments.simulation`: Table 1 and Figs 4-10 on the three 2-D
  benchmark systems (protocol in docs/reproduction.md), run by ``gmmkvs reproduce``.
"""
