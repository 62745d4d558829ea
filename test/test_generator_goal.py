"""generator's ``goal_position`` over a real rclpy graph: set at run time, validated, used.

Processes: sim_arm and generator (dry_run, so nothing moves and each plan starts from the
same state) on this module's own ROS_DOMAIN_ID; a probe sets parameters, calls
~/generate and reads the latched ~/planned_path preview.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

import rosgraph as rg
from bad_bags import READY, motion

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from nav_msgs.msg import Path as PathMsg

    from gmmkvs_ros.robot.skill import MotionSkill

    work: Path = tmp_path_factory.mktemp("generator_goal")
    times, pos = [], []
    for seed in range(5):
        t, q = motion(seed=seed, duration=2.5, rate=100.0)
        times.append(t)
        pos.append(q)
    skill = MotionSkill(k_max=10, random_state=0).fit(times, pos)  # the default: phase mode
    model = work / "skill.json"
    skill.save(model)
    domain = rg.allocate_domain_id()
    probe = rg.Probe(domain, name="generator_goal_probe")
    path = probe.subscribe(PathMsg, "/generator/planned_path", rg.latched_qos())
    group = rg.node_group(domain, work / "logs")
    group.start("sim_arm", params={"initial_positions": list(map(float, READY))})
    gen = group.start("generator", params={"model_path": str(model), "dry_run": True,
                                           "execution": "topic"})
    try:
        group.wait_ready(probe, ["/generator/generate"], timeout=30.0)
        yield {"probe": probe, "path": path, "skill": skill, "gen": gen}
    finally:
        group.stop()
        probe.close()
        rg.release_domain_id(domain)


def _clear_goal(probe):
    """goal_position = [] typed as a double array (an untyped [] would be a byte array)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    req = SetParameters.Request()
    req.parameters = [Parameter("goal_position", Parameter.Type.DOUBLE_ARRAY, []).to_parameter_msg()]
    return list(probe.call(SetParameters, "/generator/set_parameters", req, 10.0).results)


def _generate(probe):
    def attempt():
        r = probe.trigger("/generator/generate", timeout=20.0)
        return r if r.success or "received yet" not in r.message else None

    return rg.wait_until(attempt, 15.0, "a generate answer with joint states", interval=0.05)


def _preview_end(path_collector, n_before):
    path_collector.wait_for(n_before + 1, timeout=10.0, what="a new preview")
    msg = path_collector.messages[-1]
    p = msg.poses[-1].pose.position
    return np.array([p.x, p.y, p.z])


def test_goal_position_moves_the_end_of_the_plan_and_the_preview(setup):
    probe, path, skill = setup["probe"], setup["path"], setup["skill"]
    target = np.asarray(skill.model_.target_)
    n = len(path)
    r = _generate(probe)
    assert r.success, r.message
    np.testing.assert_allclose(_preview_end(path, n), target, atol=1e-3)

    goal = target + np.array([0.03, -0.04, 0.02])
    (res,) = probe.set_parameters("generator", {"goal_position": goal.tolist()})
    assert res.successful, res.reason
    n = len(path)
    r = _generate(probe)
    assert r.success, r.message
    np.testing.assert_allclose(_preview_end(path, n), goal, atol=1e-3)

    # back to the learned target with an empty list
    (res,) = _clear_goal(probe)
    assert res.successful, res.reason
    n = len(path)
    assert _generate(probe).success
    np.testing.assert_allclose(_preview_end(path, n), target, atol=1e-3)


@pytest.mark.parametrize("value, reason", [
    ([0.3, 0.1], "3 finite numbers"),
    ([float("nan"), 0.1, 0.3], "finite"),
    ([1.5, 0.0, 0.3], "beyond the arm's reach"),
])
def test_bad_goal_position_is_refused_and_the_node_keeps_running(setup, value, reason):
    probe = setup["probe"]
    (res,) = probe.set_parameters("generator", {"goal_position": value})
    assert not res.successful and reason in res.reason
    assert setup["gen"].alive
    # the refused value did not replace the previous one (empty: the learned target)
    n = len(setup["path"])
    assert _generate(probe).success
    np.testing.assert_allclose(_preview_end(setup["path"], n), setup["skill"].model_.target_,
                               atol=1e-3)


def test_reachable_radius_but_unreachable_pose_fails_the_plan_with_the_reason(setup):
    probe = setup["probe"]
    (res,) = probe.set_parameters("generator", {"goal_position": [0.0, 0.0, 0.95]})
    assert res.successful, res.reason
    try:
        r = _generate(probe)
        assert not r.success and "goal" in r.message, r.message
        assert setup["gen"].alive
    finally:
        _clear_goal(probe)
    time.sleep(0.1)
    assert _generate(probe).success
