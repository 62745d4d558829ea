"""FollowJointTrajectory execution without a graph: the built interface, results, goals.

The graph tests (generator <-> sim_arm) are in test/test_action_execution.py.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def test_built_interface_is_jazzys_type(control_msgs_env):
    import build_interfaces as bi
    from control_msgs.action import FollowJointTrajectory
    from control_msgs.msg import JointComponentTolerance

    install = Path(control_msgs_env["AMENT_PREFIX_PATH"].split(":")[0]).parent
    hashes = bi.built_hashes(install)
    for name, want in bi.JAZZY_HASHES.items():
        assert hashes[name] == want, name
    r = FollowJointTrajectory.Result
    assert (r.SUCCESSFUL, r.INVALID_GOAL, r.INVALID_JOINTS, r.OLD_HEADER_TIMESTAMP,
            r.PATH_TOLERANCE_VIOLATED, r.GOAL_TOLERANCE_VIOLATED) == (0, -1, -2, -3, -4, -5)
    assert JointComponentTolerance.ROTATION == 5


def test_patch_cmake_paths_replaces_the_wheel_builders_paths(tmp_path):
    import sysconfig

    import build_interfaces as bi

    f = tmp_path / "share" / "pkg" / "cmake" / "pkgExport.cmake"
    f.parent.mkdir(parents=True)
    f.write_text('INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
                 '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"\n')
    untouched = tmp_path / "share" / "other.cmake"
    untouched.write_text("set(X 1)\n")
    assert bi.patch_cmake_paths(tmp_path) == 1
    text = f.read_text()
    paths = sysconfig.get_paths()
    assert "/opt/python" not in text
    assert paths["include"] in text and paths["purelib"] + "/numpy/_core/include" in text
    assert bi.patch_cmake_paths(tmp_path) == 0  # idempotent
    assert untouched.read_text() == "set(X 1)\n"


def test_interface_env_prepends_and_keeps_the_venv_paths(tmp_path):
    import build_interfaces as bi

    env = bi.interface_env(tmp_path, {"LD_LIBRARY_PATH": "/venv/libs", "PYTHONPATH": ""})
    assert env["LD_LIBRARY_PATH"] == f"{tmp_path}/control_msgs/lib:/venv/libs"
    assert env["PYTHONPATH"] == str(bi.site_dir(tmp_path))
    assert env["AMENT_PREFIX_PATH"].startswith(f"{tmp_path}/control_msgs:")


def test_classify_result_tells_preemption_from_failures():
    from gmmkvs_ros.ros.nodes._execution import classify_result

    assert classify_result(4, 0, "Goal successfully reached!", False) == ("succeeded", "")
    assert classify_result(5, 0, "", False)[0] == "canceled"
    assert classify_result(6, -4, "x", False) == ("aborted", "path tolerance violated")
    assert classify_result(6, -5, "x", False) == ("aborted", "goal tolerance violated")
    assert classify_result(6, -1, "Current goal preempted by new incoming action.",
                           False)[0] == "preempted"
    assert classify_result(6, -1, "whatever", True)[0] == "preempted"
    assert classify_result(6, -1, "controller inactive", False) == ("aborted", "controller inactive")


def test_goal_carries_the_tolerances_of_the_parameters(control_msgs_env):
    from control_msgs.action import FollowJointTrajectory

    from gmmkvs_ros.ros.conversions import trajectory_to_msg
    from gmmkvs_ros.data.arm import JOINT_NAMES
    from gmmkvs_ros.robot.timing import JointTrajectory
    from gmmkvs_ros.ros.nodes._execution import ExecutionSettings, make_goal

    traj = JointTrajectory(joint_names=JOINT_NAMES, times=np.array([0.5, 1.0]),
                           positions=np.zeros((2, 6)), velocities=np.zeros((2, 6)),
                           accelerations=None)
    s = ExecutionSettings(goal_time_tolerance=0.75, path_tolerance=0.2, goal_tolerance=-1.0)
    goal = make_goal(FollowJointTrajectory, trajectory_to_msg(traj), s)
    assert [t.name for t in goal.path_tolerance] == list(JOINT_NAMES)
    assert all(t.position == 0.2 and t.velocity == 0.0 for t in goal.path_tolerance)
    assert all(t.position == -1.0 for t in goal.goal_tolerance)
    assert (goal.goal_time_tolerance.sec, goal.goal_time_tolerance.nanosec) == (0, 750_000_000)
    assert len(goal.trajectory.points) == 2


