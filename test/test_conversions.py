"""ros/conversions.py: arrays <-> ROS messages (no graph needed, messages are plain objects)."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from trajectory_msgs.msg import JointTrajectoryPoint
from visualization_msgs.msg import Marker

from gmmkvs_ros.ros import conversions as cv
from gmmkvs_ros.data.arm import JOINT_NAMES


def test_joint_state_reordered_by_name():
    order = [3, 0, 5, 1, 4, 2]
    msg = JointState()
    msg.name = [JOINT_NAMES[i] for i in order] + ["gripper_joint"]
    msg.position = [float(i) for i in order] + [9.0]
    msg.velocity = [10.0 * i for i in order] + [9.0]
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 500_000_000
    s = cv.joint_state_to_arrays(msg)
    np.testing.assert_array_equal(s.positions, np.arange(6.0))
    np.testing.assert_array_equal(s.velocities, 10.0 * np.arange(6.0))
    assert s.stamp == pytest.approx(12.5)


def test_joint_state_missing_and_repeated_joints_are_named():
    msg = cv.joint_state_msg(np.zeros(6))
    msg.name = list(JOINT_NAMES[:5]) + [JOINT_NAMES[0]]
    with pytest.raises(cv.JointNameError, match="missing wrist3_joint.*repeated shoulder_joint"):
        cv.joint_state_to_arrays(msg)
    short = cv.joint_state_msg(np.zeros(6))
    short.position = [0.0] * 5
    with pytest.raises(cv.JointNameError, match="6 names but 5 positions"):
        cv.joint_state_to_arrays(short)


def test_joint_state_without_velocity_and_roundtrip_through_cdr():
    q = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    msg = cv.joint_state_msg(q, stamp=3.25)
    back = deserialize_message(serialize_message(msg), JointState)
    s = cv.joint_state_to_arrays(back)
    np.testing.assert_array_equal(s.positions, q)
    assert s.velocities is None and s.stamp == 3.25
    with pytest.raises(ValueError, match="5 positions for 6 joint names"):
        cv.joint_state_msg(np.zeros(5))


@pytest.mark.parametrize("velocity,problem", [
    ([], "no velocities"), ([0.0] * 5, "6 names but 5 velocities"), ([0.0] * 7, "6 names but 7"),
])
def test_joint_state_missing_or_malformed_velocities_are_reported(velocity, problem):
    msg = cv.joint_state_msg(np.zeros(6))
    msg.velocity = velocity
    s = cv.joint_state_to_arrays(msg)
    assert s.velocities is None and problem in s.velocity_problem
    msg.velocity = [0.5] * 6
    s = cv.joint_state_to_arrays(msg)
    assert s.velocity_problem == "" and np.all(s.velocities == 0.5)


@pytest.mark.parametrize("seconds, sec, nsec", [
    (0.0, 0, 0), (0.1, 0, 100_000_000), (1.999999999, 1, 999_999_999),
    (2.9999999999, 3, 0), (12345.005, 12345, 5_000_000),
])
def test_duration_exact(seconds, sec, nsec):
    d = cv.duration_from_seconds(seconds)
    assert (d.sec, d.nanosec) == (sec, nsec)
    assert cv.seconds_from_duration(d) == pytest.approx(seconds, abs=1e-9)


@pytest.mark.parametrize("bad", [-0.001, float("nan"), float("inf")])
def test_duration_rejects_bad(bad):
    with pytest.raises(ValueError, match="finite number of seconds"):
        cv.duration_from_seconds(bad)


def _core_traj(n=5, with_acc=True):
    from gmmkvs_ros.robot import timing

    rng = np.random.default_rng(0)
    t = np.cumsum(np.full(n, 0.1))
    q = rng.normal(size=(n, 6))
    v = rng.normal(size=(n, 6))
    v[-1] = 0.0
    a = rng.normal(size=(n, 6)) if with_acc else None
    return timing.JointTrajectory(joint_names=JOINT_NAMES, times=t, positions=q,
                                  velocities=v, accelerations=a)


@pytest.mark.parametrize("with_acc", [True, False])
def test_trajectory_roundtrip(with_acc):
    traj = _core_traj(with_acc=with_acc)
    msg = cv.trajectory_to_msg(traj)
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0
    assert list(msg.joint_names) == list(JOINT_NAMES)
    assert all(len(p.velocities) == 6 for p in msg.points)
    assert all(len(p.accelerations) == (6 if with_acc else 0) for p in msg.points)
    assert [(p.time_from_start.sec, p.time_from_start.nanosec) for p in msg.points][:2] == [
        (0, 100_000_000), (0, 200_000_000)]
    back = cv.msg_to_trajectory(deserialize_message(serialize_message(msg), JointTrajectoryMsg))
    np.testing.assert_allclose(back.times, traj.times, atol=1e-9)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_array_equal(back.velocities, traj.velocities)
    if with_acc:
        np.testing.assert_array_equal(back.accelerations, traj.accelerations)
    else:
        assert back.accelerations is None


def test_msg_to_trajectory_reorders_and_rejects_unknown():
    msg = JointTrajectoryMsg()
    order = [5, 4, 3, 2, 1, 0]
    msg.joint_names = [JOINT_NAMES[i] for i in order]
    msg.points = [JointTrajectoryPoint(positions=[float(i) for i in order],
                                       time_from_start=Duration(sec=1))]
    back = cv.msg_to_trajectory(msg)
    np.testing.assert_array_equal(back.positions[0], np.arange(6.0))
    msg.joint_names[0] = "elbow_joint"
    with pytest.raises(cv.JointNameError, match="missing wrist3_joint"):
        cv.msg_to_trajectory(msg)


def test_trajectory_to_msg_needs_the_controller_joints():
    traj = _core_traj()
    traj.joint_names = JOINT_NAMES[:5] + ("elbow_joint",)
    with pytest.raises(cv.JointNameError, match="rejects partial or unknown joints"):
        cv.trajectory_to_msg(traj)
    traj.joint_names = JOINT_NAMES[::-1]  # another order is fine (matched by name)
    assert list(cv.trajectory_to_msg(traj).joint_names) == list(JOINT_NAMES[::-1])


def test_trajectory_to_msg_rejects_bad_input():
    traj = _core_traj()
    traj.positions[2, 1] = np.nan
    with pytest.raises(ValueError, match="positions contain NaN"):
        cv.trajectory_to_msg(traj)
    traj = _core_traj()
    traj.times[3] = traj.times[2]
    with pytest.raises(ValueError, match="strictly increasing"):
        cv.trajectory_to_msg(traj)


def test_tool_path_messages():
    p = np.column_stack([np.linspace(0, 1, 7), np.zeros(7), np.full(7, 0.5)])
    path = cv.tool_path_to_path_msg(p, frame_id="base_link")
    assert len(path.poses) == 7 and path.header.frame_id == "base_link"
    assert path.poses[-1].pose.position.x == 1.0 and path.poses[0].pose.orientation.w == 1.0
    ma = cv.tool_path_markers(p)
    assert [m.action for m in ma.markers][0] == Marker.DELETEALL
    line = ma.markers[1]
    assert line.type == Marker.LINE_STRIP and len(line.points) == 7
    assert ma.markers[3].pose.position.x == 1.0  # end sphere at the path's end
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        cv.tool_path_markers(np.zeros((4, 2)))


def test_trigger_message_roundtrip():
    msg = cv.trigger_message("recorded demo_0001 (1.00 s)",
                             {"name": "demo_0001", "count": np.int64(200), "duration": 1.0})
    assert msg.startswith("recorded demo_0001")
    assert cv.parse_trigger_message(msg) == {"name": "demo_0001", "count": 200, "duration": 1.0}
    assert cv.parse_trigger_message("no payload") == {}
