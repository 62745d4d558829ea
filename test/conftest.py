"""Test-wide settings. DDS must stay on loopback: set before anything can import rclpy.

* ROS_DOMAIN_ID: never the one ``make demo`` uses (37): when it is unset or 37, the tests
  take a free id from :func:`rosgraph.allocate_domain_id` (which never returns 37 nor the
  benchmarks' ids), so a demo running on the same machine and the suite never meet.
* Hypothesis profiles (test/hypothesis_profiles.py): ``ci`` by default (derandomized),
  ``bench`` with GMMKVS_HYPOTHESIS_PROFILE=bench (random, ten times the examples).
"""
import os

import hypothesis_profiles  # noqa: F401  (registers and loads the profile)
from rosgraph import allocate_domain_id

#: ROS_DOMAIN_ID of ``make demo`` (Makefile DEMO_DOMAIN_ID).
DEMO_DOMAIN_ID = "37"

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if os.environ.get("ROS_DOMAIN_ID", "") in ("", DEMO_DOMAIN_ID):
    os.environ["ROS_DOMAIN_ID"] = str(allocate_domain_id())
os.environ.setdefault("MPLBACKEND", "Agg")
