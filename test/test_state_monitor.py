"""gmmkvs_ros.robot.state_monitor: which joint state a plan may start from (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest

from gmmkvs_ros.robot.state_monitor import JointStateMonitor, StateError

Q = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
T0 = 1_700_000_000.0  # node clock (s since the epoch)
RATE = 200.0


def _feed(mon, n, *, start=0, q=Q, v=np.zeros(6), speed=None, seq0=1, clock_offset=0.002,
          problem=""):
    """n messages at RATE from index ``start``: receive time i/RATE, stamp = clock."""
    for i in range(start, start + n):
        t = i / RATE
        pos = q if speed is None else q + speed * t
        mon.add(t, T0 + t + clock_offset, T0 + t, pos, v, problem, seq0 + i)
    return (start + n - 1) / RATE  # last receive time


def _state(mon, now, max_age=0.5):
    return mon.motion_state(now, T0 + now, max_age)


def test_a_steady_stream_plans_with_published_velocities():
    mon = JointStateMonitor()
    last = _feed(mon, 50)
    st = _state(mon, last + 0.001)
    np.testing.assert_array_equal(st.sample.positions, Q)
    assert st.velocity_source == "published" and np.all(st.peak_speed == 0)
    assert mon.counts["good"] == 50 and mon.counts["conflicts"] == 0


def test_messages_without_the_arm_are_ignored_and_never_the_state():
    mon = JointStateMonitor()
    with pytest.raises(StateError, match=r"no /joint_states received yet.*1 messages without .*gripper"):
        mon.ignore("joint names do not match the arm: missing ...; unknown gripper")
        _state(mon, 0.0)
    last = _feed(mon, 10)
    for _ in range(100):  # a 200 Hz gripper stream after the arm's last message
        mon.ignore("joint names do not match the arm: unknown gripper")
    st = _state(mon, last + 0.003)
    np.testing.assert_array_equal(st.sample.positions, Q)
    assert mon.counts["ignored"] == 101
    assert "gripper" in mon.snapshot()["joint_states_last_ignored"]


def test_a_malformed_newest_message_refuses_plans_but_keeps_the_last_good_state():
    mon = JointStateMonitor()
    last = _feed(mon, 10)
    mon.malformed("JointState has 6 names but 5 positions", last + 0.001)
    with pytest.raises(StateError, match="latest /joint_states rejected: .*5 positions"):
        _state(mon, last + 0.002)
    assert mon.newest_is_bad()
    np.testing.assert_array_equal(mon.last_good().positions, Q)
    reason = mon.add(last + 0.003, T0 + last + 0.003, T0 + last + 0.003,
                     np.r_[np.nan, Q[1:]], np.zeros(6), "", 100)
    assert "non-finite positions" in reason
    _feed(mon, 5, start=200, seq0=1000)  # good ones again
    assert not mon.newest_is_bad()
    _state(mon, 204 / RATE)


@pytest.mark.parametrize("offset,word", [(1.0, "behind"), (-1.0, "ahead of")])
def test_stamps_far_from_the_node_clock_are_rejected(offset, word):
    mon = JointStateMonitor()
    last = _feed(mon, 10)
    t = last + 0.005
    reason = mon.add(t, T0 + t, T0 + t - offset, Q, np.zeros(6), "", 50, max_stamp_offset=0.5)
    assert reason and word in reason
    assert mon.counts["stale_stamp"] == 1
    with pytest.raises(StateError, match=word):
        _state(mon, t + 0.001)


def test_a_second_stream_is_seen_by_sequence_numbers_and_expires():
    mon = JointStateMonitor(conflict_window=2.0)
    last = _feed(mon, 40, seq0=5000)
    # another publisher with fresh stamps and its own (small) sequence numbers
    t = last + 0.001
    assert mon.add(t, T0 + t, T0 + t, Q + 0.4, np.zeros(6), "", 7) is None
    with pytest.raises(StateError, match=r"not one consistent stream.*publishers: 2: /a, /b.*sequence"):
        mon.motion_state(t + 0.001, T0 + t + 0.001, 0.5, publishers="2: /a, /b")
    assert mon.conflict(t + 1.0) and mon.conflict(t + 2.5) is None
    _feed(mon, 10, start=int((t + 2.5) * RATE), seq0=9000)
    _state(mon, t + 2.5 + 10 / RATE)


def test_stamps_going_back_are_a_conflict_without_sequence_numbers():
    mon = JointStateMonitor()
    for i in range(5):
        mon.add(i / RATE, T0 + i / RATE, T0 + i / RATE, Q, np.zeros(6), "", None)
    assert mon.conflict(0.03) is None
    mon.add(0.03, T0 + 0.03, T0 + 0.001, Q, np.zeros(6), "", None)  # older than the last
    assert "header stamps went back" in mon.conflict(0.031)


@pytest.mark.parametrize("problem", ["no velocities", "JointState has 6 names but 5 velocities"])
def test_missing_velocities_are_estimated_never_taken_as_rest(problem):
    mon = JointStateMonitor()
    speed = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    last = _feed(mon, 40, v=None, speed=speed, problem=problem)
    st = _state(mon, last + 0.001)
    # stamps near 1.7e9 s resolve ~0.2 us: relative error ~1e-4 over 5 ms
    np.testing.assert_allclose(st.velocities, speed, atol=1e-3 * 0.5)
    np.testing.assert_allclose(st.peak_speed, speed, atol=1e-3 * 0.5)
    assert problem in st.velocity_source and "estimated" in st.velocity_source


def test_a_vibration_within_the_start_tolerance_is_seen():
    mon = JointStateMonitor()
    for i in range(40):  # +-2.5 mrad square steps every sample: 0.5 rad/s
        q = Q.copy()
        q[5] += 0.0025 * (i % 2)
        mon.add(i / RATE, T0 + i / RATE, T0 + i / RATE, q, None, "no velocities", i + 1)
    st = _state(mon, 40 / RATE)
    assert st.peak_speed[5] == pytest.approx(0.5, rel=1e-3)


def test_non_finite_velocities_are_estimated():
    mon = JointStateMonitor()
    last = _feed(mon, 10, v=np.full(6, np.nan))
    st = _state(mon, last)
    assert "non-finite velocities" in st.velocity_source and np.all(st.peak_speed == 0)


def test_one_state_without_velocities_has_an_unknown_speed():
    mon = JointStateMonitor()
    mon.add(0.0, T0, T0, Q, None, "no velocities", 1)
    with pytest.raises(StateError, match="speed is unknown.*never taken as rest"):
        _state(mon, 0.01)


def test_old_states_are_refused_by_receive_time_and_by_stamp():
    mon = JointStateMonitor()
    last = _feed(mon, 10)
    with pytest.raises(StateError, match="s old"):
        _state(mon, last + 0.6)
    # received just now, but its stamp is 0.8 s behind the node clock at planning time
    with pytest.raises(StateError, match="behind this node's clock"):
        mon.motion_state(last + 0.01, T0 + last + 0.8, 0.5)
