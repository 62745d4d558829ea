"""Execution through control_msgs/FollowJointTrajectory: generator (client) <-> sim_arm (server).

Both run as processes on this module's own ROS_DOMAIN_ID, against the test-only
control_msgs built by test/build_interfaces.py, whose type hashes are checked to be
Jazzy's (so the real joint_trajectory_controller speaks the same type). Abort paths come
from sim_arm's fault injection (a stalled or lagging joint), not from doctored results.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

import rosgraph as rg
from bad_bags import READY
from test_generator import _events, _fit_skill, _wait_event  # sim_arm ~/events helpers

pytestmark = pytest.mark.ros

ACTION = "/joint_trajectory_controller/follow_joint_trajectory"
CONTROLLER = "/joint_trajectory_controller/joint_trajectory"


# ------------------------------------------------------------------------ graph
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("action_graph")


@pytest.fixture(scope="module")
def model(work) -> Path:
    path = work / "model.json"
    _fit_skill("kvs", range(5)).save(path)
    return path


@pytest.fixture(scope="module")
def probe(control_msgs_env, probe):
    """conftest's probe, created once the test-only control_msgs is on the paths."""
    return probe


@pytest.fixture(scope="module")
def watch(probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    return {
        "execution": probe.subscribe(String, "/generator/execution", rg.latched_qos()),
        "events": probe.subscribe(String, "/sim_arm/events", 200),
        "states": probe.subscribe(JointState, "/joint_states", 1000),
        "diag": probe.subscribe(DiagnosticArray, "/diagnostics", 100),
    }


@pytest.fixture(scope="module")
def nodes(domain, probe, model, work, watch, control_msgs_env):

    group = rg.node_group(domain, work / "logs")
    sim = group.start("sim_arm", params={"initial_positions": list(map(float, READY))})
    gen = group.start("generator", params={
        "model_path": str(model), "velocity_scaling": 0.8, "acceleration_scaling": 0.8,
        "execution": "action", "server_timeout": 5.0})
    group.wait_ready(probe, ["/generator/generate"], timeout=30.0)
    watch["states"].wait_for(1, timeout=15.0, what="/joint_states from sim_arm")
    rg.wait_generator_has_states(watch["diag"])  # its own subscription, matched on its own time
    assert "NOT served" not in sim.output()
    with group:
        yield {"sim": sim, "gen": gen}


def _executions(watch, start=0):
    return [json.loads(m.data) for m in watch["execution"].messages[start:]]


def _wait_execution(watch, goal_id, states, timeout):
    def found(msgs):
        for m in reversed(msgs):
            e = json.loads(m.data)
            if e["goal_id"] == goal_id and e["state"] in states:
                return e
        return None

    return watch["execution"].wait_for(found, timeout=timeout,
                                       what=f"~/execution of goal {goal_id[:8]} in {states}")


def _q(watch) -> np.ndarray:
    return np.asarray(watch["states"].last().position, float)


def _set(probe, node, values):
    for r in probe.set_parameters(node, values):
        assert r.successful, r.reason


_PUB: dict = {}


def _home(probe, watch):
    """Faults off, then jog the arm to READY over the topic (sim_arm keeps it)."""
    from trajectory_msgs.msg import JointTrajectory

    from gmmkvs_ros.ros.conversions import trajectory_to_msg
    from gmmkvs_ros.robot.timing import load_joint_limits, time_parameterize

    _set(probe, "sim_arm", {"fault_stalled_joint": "", "fault_lagging_joint": "",
                            "fault_lag": 0.0, "fault_stall_after": 0.0})
    if "pub" not in _PUB:
        _PUB["pub"] = probe.publisher(JointTrajectory, CONTROLLER, 10)
        probe.wait_for_subscribers(_PUB["pub"], 1)
    q_now = _q(watch)
    if np.max(np.abs(q_now - READY)) < 1e-6:
        return
    path = q_now + np.linspace(0, 1, 30)[:, None] * (READY - q_now)[None, :]
    traj = time_parameterize(path, load_joint_limits(), velocity_scaling=0.8,
                             acceleration_scaling=0.8, waypoint_period=0.02)
    n = len(watch["events"])
    _PUB["pub"].publish(trajectory_to_msg(traj))
    _wait_event(watch, "finished", n, traj.duration + 10.0)
    watch["states"].wait_for(lambda ms: np.allclose(ms[-1].position, READY, atol=1e-9), 10,
                             "the arm at READY")


def _generate(probe, timeout=30.0):
    """~/generate, retried while the generator has not seen joint states yet (discovery)."""
    def attempt():
        r = probe.trigger("/generator/generate", timeout=timeout)
        return r if r.success or "received yet" not in r.message else None

    return rg.wait_until(attempt, 20.0, "a generate answer with joint states", interval=0.05)


def _fields(resp):
    from gmmkvs_ros.ros.conversions import parse_trigger_message

    return parse_trigger_message(resp.message)


def _moving_joint(model) -> tuple[str, float]:
    """The joint the plan from READY moves most, and by how much (rad)."""
    from gmmkvs_ros.data.arm import JOINT_NAMES
    from gmmkvs_ros.robot.skill import MotionSkill

    plan = MotionSkill.load(str(model)).plan(READY, velocity_scaling=0.8, acceleration_scaling=0.8)
    q = np.asarray(plan.trajectory.positions)
    travel = np.abs(q[-1] - READY)
    j = int(np.argmax(travel))
    return JOINT_NAMES[j], float(travel[j])


def _held(watch, since, n=40):
    """Wait for n consecutive identical joint states after index ``since``; returns them."""
    def run(msgs):
        count = 0
        for i in range(max(since, 1), len(msgs)):
            same = np.array_equal(msgs[i].position, msgs[i - 1].position)
            count = count + 1 if same else 0
            if count >= n:
                return list(msgs[i].position)
        return None

    return np.asarray(watch["states"].wait_for(run, timeout=10.0,
                                               what=f"{n} identical joint states (holding)"))


def test_generate_succeeds_once_accepted_and_reports_success(nodes, probe, watch):
    _home(probe, watch)
    n_ex, n_ev = len(watch["execution"]), len(watch["events"])
    resp = _generate(probe)
    assert resp.success, resp.message
    f = _fields(resp)
    ex = f["execution"]
    assert ex["state"] == "executing" and len(ex["goal_id"]) == 36, ex
    assert "accepted" in resp.message
    done = _wait_execution(watch, ex["goal_id"], ("succeeded", "aborted", "canceled"),
                           f["duration"] + 15.0)
    assert done["state"] == "succeeded", done
    assert done["error_code"] == 0 and done["error_string"] == "Goal successfully reached!"
    assert done["duration"] >= 0.9 * f["duration"]
    assert len(done["final_joint_error"]) == 6 and done["final_joint_error_max"] <= 0.01
    ev = _wait_event(watch, "goal_succeeded", n_ev, 10.0)
    assert ev["goal_id"] == ex["goal_id"]
    assert not _events(watch, "rejected", n_ev)
    # nothing went over the topic: the goal carried the trajectory
    assert [e["source"] for e in _events(watch, "accepted", n_ev)] == ["action"]
    assert [e["state"] for e in _executions(watch, n_ex)][-1] == "succeeded"

    def generator_status(msgs):
        for m in reversed(msgs):
            for st in m.status:
                values = {kv.key: kv.value for kv in st.values}
                if "generator" in st.name and values.get("last_execution_state") == "succeeded":
                    return values
        return None

    values = watch["diag"].wait_for(generator_status, 10.0, "generator diagnostics of the result")
    assert values["execution"] == "action" and values["goal_active"] == "none"
    assert int(values["goals_succeeded"]) >= 1
    assert "goal" in nodes["gen"].output() and "succeeded" in nodes["gen"].output()


def test_wait_for_result_answers_after_the_motion(nodes, probe, watch):
    _home(probe, watch)
    _set(probe, "generator", {"wait_for_result": True})
    try:
        n_ev = len(watch["events"])
        t0 = time.monotonic()
        resp = _generate(probe, timeout=60.0)
        elapsed = time.monotonic() - t0
    finally:
        _set(probe, "generator", {"wait_for_result": False})
    assert resp.success, resp.message
    f = _fields(resp)
    assert f["execution"]["state"] == "succeeded", f["execution"]
    assert "succeeded" in resp.message
    assert elapsed >= f["duration"]  # the answer came after the motion, not at acceptance
    # sim_arm had reported the end before the answer arrived
    assert _events(watch, "goal_succeeded", n_ev)


def test_rejected_goal_fails_generate_with_the_reason(nodes, probe, watch, work):
    """sim_arm in drag-teach mode (like an inactive controller) rejects every goal."""
    from gmmkvs_ros.data.demos import write_demonstration
    from gmmkvs_ros.data.arm import JOINT_NAMES
    from gmmkvs_ros.data.demonstration import Demonstration

    _home(probe, watch)
    bag = work / "still_drag"
    t = np.arange(0.0, 1.0, 0.01)
    write_demonstration(Demonstration(times=t, joint_names=JOINT_NAMES,
                                      positions=np.tile(READY, (len(t), 1))), bag)
    _set(probe, "sim_arm", {"hand_guided_bag": str(bag), "hand_guided_hold_before": 60.0})
    n_ev, n_ex = len(watch["events"]), len(watch["execution"])
    r = probe.trigger("/sim_arm/hand_guide")
    assert r.success, r.message
    try:
        n = len(watch["states"])  # loading the bag paused sim_arm's timer: fresh states first
        watch["states"].wait_for(n + 20, 10.0, "joint states while hand-guided")
        resp = _generate(probe)
    finally:
        assert probe.trigger("/sim_arm/hand_guide_cancel").success
    assert not resp.success
    assert "rejected" in resp.message and ACTION in resp.message, resp.message
    rej = _wait_event(watch, "rejected", n_ev, 10.0)
    assert rej["source"] == "action" and "hand-guided" in rej["reason"]
    assert not _events(watch, "accepted", n_ev)
    assert len(watch["execution"]) == n_ex  # no goal: nothing to report


def test_path_tolerance_abort_under_a_stalled_joint(nodes, probe, watch, model):
    joint, travel = _moving_joint(model)
    assert travel > 0.15, "the test motion must move a joint beyond path_tolerance 0.1"
    _home(probe, watch)
    _set(probe, "sim_arm", {"fault_stalled_joint": joint, "fault_stall_after": 0.0})
    n_ev = len(watch["events"])
    resp = _generate(probe)
    assert resp.success, resp.message  # accepted: the trajectory is fine, the arm is not
    gid = _fields(resp)["execution"]["goal_id"]
    done = _wait_execution(watch, gid, ("succeeded", "aborted", "canceled"), 20.0)
    assert done["state"] == "aborted" and done["error_code"] == -4, done
    assert done["reason"] == "path tolerance violated" and joint in done["error_string"]
    assert done["duration"] < _fields(resp)["duration"]  # aborted while moving
    n_states = len(watch["states"])
    ev = _wait_event(watch, "goal_aborted", n_ev, 10.0)
    held = _held(watch, n_states)
    np.testing.assert_allclose(held, ev["positions"], atol=1e-9)  # JTC holds after the abort
    assert not _events(watch, "finished", n_ev)


def test_goal_tolerance_abort_after_goal_time_tolerance(nodes, probe, watch, model):
    joint, _ = _moving_joint(model)
    _home(probe, watch)
    # the lag makes the joint arrive 1.5 s late; it may take only 0.3 s to settle
    _set(probe, "sim_arm", {"fault_lagging_joint": joint, "fault_lag": 1.5})
    _set(probe, "generator", {"path_tolerance": -1.0, "goal_time_tolerance": 0.3})
    try:
        resp = _generate(probe)
        assert resp.success, resp.message
        f = _fields(resp)
        done = _wait_execution(watch, f["execution"]["goal_id"],
                               ("succeeded", "aborted", "canceled"), f["duration"] + 15.0)
    finally:
        _set(probe, "generator", {"path_tolerance": 0.1, "goal_time_tolerance": 0.5})
    assert done["state"] == "aborted" and done["error_code"] == -5, done
    assert done["reason"] == "goal tolerance violated" and joint in done["error_string"]
    assert done["duration"] >= f["duration"] + 0.3 - 0.05
    assert done["final_joint_error_max"] > 0.01


def _start_slow_motion(probe, watch):
    """A motion at 0.2 of the limits from READY; returns (goal id, number of sim_arm events
    before it was sent, after the jog home)."""
    _home(probe, watch)
    _set(probe, "generator", {"velocity_scaling": 0.2, "acceleration_scaling": 0.2})
    n_ev = len(watch["events"])
    resp = _generate(probe)
    assert resp.success, resp.message
    n_states = len(watch["states"])
    watch["states"].wait_for(
        lambda ms: len(ms) > n_states and np.max(np.abs(ms[-1].velocity)) > 0.02,
        10.0, "the arm moving")
    return _fields(resp)["execution"]["goal_id"], n_ev


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_stop_brakes_the_active_goal_to_rest_within_the_limits(nodes, probe, watch):
    """~/stop sends the braking plan as a goal that preempts the motion (issue 15.1)."""
    from gmmkvs_ros.robot.timing import load_joint_limits

    limits = load_joint_limits()
    n_ex = len(watch["execution"])
    try:
        gid, n_ev = _start_slow_motion(probe, watch)
        n_stop = len(watch["states"])
        stop = probe.trigger("/generator/stop", timeout=15.0)
    finally:
        _set(probe, "generator", {"velocity_scaling": 0.8, "acceleration_scaling": 0.8})
    assert stop.success, stop.message
    f = _fields(stop)
    assert f["mode"] == "brake" and f["measured"] is True, f
    assert "braking to rest" in stop.message and f"preempts goal {gid[:8]}" in stop.message
    assert f["preempted"] == gid
    brake = f["execution"]
    assert brake["purpose"] == "stop" and brake["state"] == "executing" and brake["goal_id"] != gid
    # (~/execution is latched with depth 1: the motion's "preempted" may be replaced by the
    # braking goal's next record before the probe takes it; sim_arm's events keep both)
    old = _wait_event(watch, "goal_aborted", n_ev, 10.0)
    assert old["goal_id"] == gid and old["error_code"] == -1, old
    assert old["error_string"] == "Current goal preempted by new incoming action."
    done = _wait_execution(watch, brake["goal_id"], ("succeeded", "aborted", "canceled"),
                           f["time_from_start"] + 10.0)
    assert done["state"] == "succeeded" and done["purpose"] == "stop", done
    # the arm decelerated: every joint kept its direction and slowed down within the limits
    n_done = len(watch["states"])
    held = _held(watch, n_done)
    states = watch["states"].messages[n_stop - 1:n_done]
    t = np.array([_stamp(m) for m in states])
    v = np.array([m.velocity for m in states])
    assert np.all(np.diff(t) > 0)
    amax = np.asarray(limits.acceleration)  # stop_acceleration_scaling 1.0
    T = f["time_from_start"]
    assert np.all(np.asarray(f["peak_deceleration"]) <= amax), f["peak_deceleration"]
    assert np.max(np.abs(v[-1])) == 0.0
    # the braking motion: the last time_from_start seconds before the arm came to rest
    # (sim_arm starts it from its state when the goal is accepted); within it no joint
    # reverses or speeds up (never toward a limit faster than the arm already moved)
    rest = int(np.argmax(np.all(v == 0.0, axis=1)))
    window = (t >= t[rest] - T + 0.011) & (t <= t[rest])
    vw = v[window]
    assert len(vw) >= 10, len(vw)
    # Deceleration within the limits. The controller starts the plan from its state when
    # the goal arrives, not from the measured one the plan was made from: the latency
    # between them (milliseconds on an idle machine, far more on a loaded one) adds, by
    # linearity of the quintic, at most 5.78 |dq| / T^2 + 3.95 |dv| / T + |a| (its start
    # offsets in position and velocity, and its acceleration then).
    i0 = int(np.argmax(window))
    qa = np.asarray(states[i0].position)
    aa = np.abs(v[i0] - v[i0 - 1]) / (t[i0] - t[i0 - 1])
    ahead = t[i0] - (t[rest] - T)  # the window starts this long after the acceptance
    dq = np.abs(qa - (np.asarray(f["from_positions"]) + np.asarray(f["from_velocities"]) * ahead))
    dv = np.abs(v[i0] - np.asarray(f["from_velocities"]))
    latency = 5.78 * dq / T**2 + 3.95 * dv / T + aa
    decel = np.abs(np.diff(v, axis=0)) / np.diff(t)[:, None]
    assert np.all(decel <= amax * 1.001 + latency + 1e-6), (decel.max(axis=0), amax, latency)
    # The plan starts from the measured state; the arm is a little further on (and, when
    # accelerating, faster) when the goal arrives, so it passes the rest point slightly
    # and comes back to it: 5 mrad at most plus what the latency explains (the quintic's
    # position excursion is at most |dq| + 0.198 |dv| T + 0.0173 |a| T^2).
    qw = np.array([m.position for m in states])[window]
    overshoot = np.max((qw - np.asarray(f["positions"])[None, :]) * np.sign(vw[0])[None, :], axis=0)
    allowed = 0.005 + dq + 0.198 * dv * T + 0.0173 * aa * T**2
    assert np.all(overshoot <= allowed), ("overshoot beyond the rest point (rad)", overshoot, allowed)
    assert np.all(np.abs(vw) <= np.abs(vw[0])[None, :] + 0.011 * amax), "a joint sped up"
    # it came to rest where the plan said, and nothing moves it afterwards
    np.testing.assert_allclose(held, f["positions"], atol=1e-6)
    time.sleep(0.5)
    np.testing.assert_array_equal(watch["states"].last().position, held)
    accepted = _events(watch, "accepted", n_ev)
    assert [e["source"] for e in accepted] == ["action", "action"]  # the motion, then the brake
    assert len(_events(watch, "finished", n_ev)) == 1  # the braking motion only
    assert "canceled" not in [e["state"] for e in _executions(watch, n_ex)]
    assert not _events(watch, "goal_canceled", n_ev)


def test_stop_while_generate_waits_for_the_result_answers_preempted(nodes, probe, watch):
    import threading

    _home(probe, watch)
    _set(probe, "generator", {"wait_for_result": True, "velocity_scaling": 0.2,
                              "acceleration_scaling": 0.2})
    answer: dict = {}
    waiter = threading.Thread(target=lambda: answer.update(r=_generate(probe, timeout=60.0)))
    try:
        n_states = len(watch["states"])
        waiter.start()
        watch["states"].wait_for(
            lambda ms: len(ms) > n_states and np.max(np.abs(ms[-1].velocity)) > 0.02,
            15.0, "the arm moving")
        assert "r" not in answer  # still waiting for the result
        stop = probe.trigger("/generator/stop", timeout=15.0)
        waiter.join(30.0)
    finally:
        waiter.join(60.0)
        _set(probe, "generator", {"wait_for_result": False, "velocity_scaling": 0.8,
                                  "acceleration_scaling": 0.8})
    assert stop.success and "braking to rest" in stop.message, stop.message
    resp = answer["r"]
    assert not resp.success, resp.message
    ex = _fields(resp)["execution"]
    assert ex["state"] == "preempted" and ex["goal_id"] == _fields(stop)["preempted"], ex
    assert "preempted" in resp.message


def test_stop_cancels_when_no_measured_state_is_fresh(probe, domain, work, model, control_msgs_env):
    """Joint states at 2 Hz, max_state_age 0.01 s at the stop: nothing measured to brake from,
    so the goal is canceled (the controller holds) and the answer says so."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    states = probe.subscribe(JointState, "/slow/joint_states", 100)
    execution = probe.subscribe(String, "/gen_slow/execution", latched)
    events = probe.subscribe(String, "/sim_slow/events", 200)
    sim = rg.NodeProcess("sim_arm", domain, log_dir=work / "logs_slow",
                         params={"initial_positions": list(map(float, READY)), "publish_rate": 2.0,
                                 "action_name": "/slow/follow_joint_trajectory"},
                         ros_args=["-r", "__node:=sim_slow", "-r", "/joint_states:=/slow/joint_states",
                                   "-r", f"{CONTROLLER}:=/slow/joint_trajectory"])
    gen = _extra_generator(domain, work, model, "gen_slow", execution="action",
                           action_name="/slow/follow_joint_trajectory", server_timeout=5.0,
                           joint_states_topic="/slow/joint_states", max_state_age=0.9,
                           velocity_scaling=0.2, acceleration_scaling=0.2)
    try:
        probe.client(Trigger, "/gen_slow/generate", timeout=30.0)
        states.wait_for(2, timeout=15.0, what="/slow/joint_states")

        def attempt():
            r = probe.trigger("/gen_slow/generate", timeout=30.0)
            return r if r.success or "received yet" not in r.message else None

        resp = rg.wait_until(attempt, 30.0, "gen_slow generating", interval=0.05)
        assert resp.success, resp.message
        gid = _fields(resp)["execution"]["goal_id"]
        n = len(states)
        states.wait_for(lambda ms: len(ms) > n and np.max(np.abs(ms[-1].velocity)) > 0.02,
                        15.0, "the slow arm moving")
        for r in probe.set_parameters("gen_slow", {"max_state_age": 0.01}):
            assert r.successful, r.reason
        n = len(states)
        states.wait_for(n + 1, 5.0, "a fresh slow state")  # the next one comes 0.5 s later
        time.sleep(0.05)
        n_ev = len(events)
        stop = probe.trigger("/gen_slow/stop", timeout=15.0)
        assert stop.success, stop.message
        f = _fields(stop)
        assert f["mode"] == "cancel", f
        assert "no measured joint state to brake from" in stop.message
        assert f"canceled goal {gid[:8]}" in stop.message
        done = execution.wait_for(
            lambda ms: next((json.loads(m.data) for m in reversed(ms)
                             if json.loads(m.data)["goal_id"] == gid
                             and json.loads(m.data)["state"] != "executing"), None),
            10.0, "the slow goal's end")
        assert done["state"] == "canceled", done
        events.wait_for(lambda ms: any(json.loads(m.data).get("event") == "goal_canceled"
                                       for m in ms[n_ev:]), 10.0, "sim_slow goal_canceled")
        # no braking goal was sent: the cancel alone stopped it
        assert not [m for m in events.messages[n_ev:] if json.loads(m.data).get("event") == "accepted"]
        assert gen.alive()
    finally:
        gen.close()
        sim.close()


def test_second_generate_preempts_a_goal_still_settling(nodes, probe, watch, model):
    """Goal 1 cannot settle (a stalled joint, no time limit); goal 2 preempts it."""
    joint, _ = _moving_joint(model)
    _home(probe, watch)
    # the joint freezes at 60 % of the motion: no path check, no settling time limit
    _set(probe, "generator", {"path_tolerance": -1.0, "goal_time_tolerance": 0.0})
    try:
        _set(probe, "sim_arm", {"fault_stalled_joint": joint, "fault_stall_after": 0.6})
        n_ev = len(watch["events"])
        first = _generate(probe)
        assert first.success, first.message
        f1 = _fields(first)
        # the arm moves, then comes to rest short of the goal while goal 1 still executes
        n_states = len(watch["states"])
        moving = watch["states"].wait_for(
            lambda ms: next((i for i in range(n_states, len(ms))
                             if np.max(np.abs(ms[i].velocity)) > 0.02), None), 10.0,
            "the arm moving")
        _held(watch, moving)
        assert not _events(watch, "goal_aborted", n_ev) and not _events(watch, "goal_succeeded", n_ev)
        assert _executions(watch)[-1]["state"] == "executing"
        # the fault applies to the motion it started with: clearing it does not move the arm
        _set(probe, "sim_arm", {"fault_stalled_joint": ""})
        second = _generate(probe)
    finally:
        _set(probe, "generator", {"path_tolerance": 0.1, "goal_time_tolerance": 0.5})
    assert second.success, second.message
    g1, g2 = f1["execution"]["goal_id"], _fields(second)["execution"]["goal_id"]
    assert g1 != g2
    old = _wait_execution(watch, g1, ("succeeded", "aborted", "canceled", "preempted"), 10.0)
    assert old["state"] == "preempted", old
    assert old["error_code"] == -1
    assert old["error_string"] == "Current goal preempted by new incoming action."
    new = _wait_execution(watch, g2, ("succeeded", "aborted", "canceled"),
                          _fields(second)["duration"] + 15.0)
    assert new["state"] == "succeeded", new


def _extra_generator(domain, work, model, name, **params):
    proc = rg.NodeProcess("generator", domain, log_dir=work / "logs_extra",
                          params={"model_path": str(model), **params},
                          ros_args=["-r", f"__node:={name}"])
    return proc


def test_no_server_within_server_timeout(nodes, probe, watch, work, model, domain):
    _home(probe, watch)
    proc = _extra_generator(domain, work, model, "gen_noserver", execution="action",
                            action_name="/nobody/follow_joint_trajectory", server_timeout=0.5)
    try:
        def attempt():
            r = probe.trigger("/gen_noserver/generate", timeout=30.0)
            return r if "received yet" not in r.message else None

        resp = rg.wait_until(attempt, 60.0, "gen_noserver answering with joint states")
        assert not resp.success
        assert "no FollowJointTrajectory server at /nobody/follow_joint_trajectory" in resp.message
        assert "server_timeout 0.5 s" in resp.message
        assert proc.alive()
    finally:
        proc.close()


def test_topic_execution_refuses_without_a_subscriber(nodes, probe, watch, work, model, domain):
    _home(probe, watch)
    proc = _extra_generator(domain, work, model, "gen_topic", execution="topic",
                            trajectory_topic="/nobody/joint_trajectory")
    try:
        def attempt():
            r = probe.trigger("/gen_topic/generate", timeout=30.0)
            return r if "received yet" not in r.message else None

        resp = rg.wait_until(attempt, 30.0, "gen_topic answering with joint states")
        assert not resp.success
        assert "nobody subscribes to /nobody/joint_trajectory" in resp.message, resp.message
    finally:
        proc.close()


def test_without_control_msgs_generator_exits_naming_the_fix_and_sim_arm_serves_the_topic(
        domain, work):
    no_iface = {"PYTHONPATH": "", "AMENT_PREFIX_PATH": ""}
    gen = rg.NodeProcess("generator", domain, log_dir=work / "logs_noiface", env=no_iface,
                         params={"model_path": str(work / "none.json"), "execution": "action"},
                         ros_args=["-r", "__node:=gen_noiface"])
    rc, out = gen.exit_status(timeout=60.0)
    assert rc == 2, out
    assert "ros-jazzy-control-msgs" in out and "execution: topic" in out and "Traceback" not in out
    sim = rg.NodeProcess("sim_arm", domain, log_dir=work / "logs_noiface", env=no_iface,
                         ros_args=["-r", "__node:=sim_noiface", "-r",
                                   "/joint_states:=/noiface/joint_states", "-r",
                                   f"{CONTROLLER}:=/noiface/joint_trajectory"])
    try:
        rg.wait_until(lambda: "NOT served" in sim.output() or not sim.alive(), 30.0,
                      "sim_arm saying the action is not served")
        assert sim.alive(), sim.output()
        assert "only the topic" in sim.output()
    finally:
        sim.close()
