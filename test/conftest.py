"""Test-wide settings. DDS must stay on loopback: set before anything can import rclpy."""
import os

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "37")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def control_msgs_env() -> dict:
    """The test-only control_msgs (FollowJointTrajectory), built once and hash-checked.

    Built by test/build_interfaces.py into the gitignored .cache/interfaces/ (about 20-40 s
    the first time, then reused across sessions). The returned PYTHONPATH, LD_LIBRARY_PATH
    and AMENT_PREFIX_PATH are also set in os.environ, so node processes started afterwards
    import it too.
    """
    from build_interfaces import activate, ensure_control_msgs

    return activate(ensure_control_msgs())
