"""~/stop's choices (gmmkvs_ros.robot.stopping): what it brakes from, brake or cancel, its answer."""
from __future__ import annotations

import numpy as np
import pytest

from gmmkvs_ros.robot.braking import braking_plan
from gmmkvs_ros.robot.state_monitor import JointStateMonitor
from gmmkvs_ros.robot.stopping import BrakeSource, brake_source, stop_action, stop_summary
from gmmkvs_ros.robot.timing import load_joint_limits

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
V = np.array([0.3, 0.0, -0.2, 0.0, 0.0, 0.1])


def _monitor(received=10.0, velocities=V):
    m = JointStateMonitor()
    assert m.add(received, 100.0, 100.0, READY, velocities) is None
    return m


def test_fresh_state_is_moved_on_by_its_age_at_its_velocity():
    src = brake_source(_monitor(received=10.0), None, now=10.1, max_state_age=0.5)
    assert src.measured is True
    np.testing.assert_allclose(src.positions, READY + 0.1 * V)
    np.testing.assert_array_equal(src.velocities, V)
    assert src.how.startswith("the last good joint state (100 ms old, velocities published")


def test_stale_state_falls_back_to_the_setpoint_then_to_nothing():
    setpoint = (READY + 0.05, V / 2)
    src = brake_source(_monitor(received=10.0), setpoint, now=10.6, max_state_age=0.5)
    assert src.measured is False
    np.testing.assert_array_equal(src.positions, setpoint[0])
    np.testing.assert_array_equal(src.velocities, setpoint[1])
    assert "the last good one is 0.600 s old" in src.how
    assert brake_source(_monitor(received=10.0), None, now=10.6, max_state_age=0.5) is None
    assert "none received" in brake_source(JointStateMonitor(), setpoint, 1.0, 0.5).how
    assert brake_source(JointStateMonitor(), None, now=1.0, max_state_age=0.5) is None


def test_a_state_without_velocities_takes_the_setpoint_velocity_or_zero():
    m = _monitor(velocities=None)
    src = brake_source(m, (READY, V), now=10.0, max_state_age=0.5)
    assert src.measured and np.array_equal(src.velocities, V)
    assert "the setpoint velocity of the last trajectory sent" in src.how
    src = brake_source(m, None, now=10.0, max_state_age=0.5)
    assert np.array_equal(src.velocities, np.zeros(6)) and "velocity taken as zero" in src.how


@pytest.mark.parametrize("goal_active, source, want", [
    (True, "measured", "brake"), (True, "setpoint", "cancel"), (True, None, "cancel"),
    (False, "measured", "brake"), (False, "setpoint", "brake"), (False, None, "brake"),
])
def test_stop_action_brakes_from_measurements_and_cancels_a_goal_otherwise(goal_active, source, want):
    src = None if source is None else BrakeSource(READY, V, source, source == "measured")
    assert stop_action(goal_active, src) == want


def test_summary_says_what_was_sent_and_what_it_preempted():
    lim = load_joint_limits()
    plan = braking_plan(READY, V, lim)
    src = BrakeSource(READY, V, "the last good joint state (4 ms old)", True)
    text, fields = stop_summary(plan, src, {"goal_id": "b" * 36, "purpose": "stop"}, "a" * 36)
    assert text == (f"braking to rest over {plan.duration:.3f} s (from the last good joint state "
                    f"(4 ms old)); braking goal preempts goal aaaaaaaa")
    assert fields["preempted"] == "a" * 36 and fields["execution"]["purpose"] == "stop"
    assert fields["mode"] == "brake" and fields["measured"] is True
    np.testing.assert_allclose(fields["positions"], plan.stop_positions)
    hold = braking_plan(READY, np.zeros(6), lim)
    text, fields = stop_summary(hold, BrakeSource(READY, np.zeros(6), "x", True))
    assert text == "holding the current position (from x)" and fields["preempted"] is None
