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


# ------------------------------------------------------------------------ no graph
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
    from gmmkvs_ros.robot.kinematics import JOINT_NAMES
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
    from gmmkvs_ros.robot.kinematics import JOINT_NAMES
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
    from gmmkvs_ros.data.demos import Demonstration, write_demonstration
    from gmmkvs_ros.robot.kinematics import JOINT_NAMES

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


def test_stop_cancels_the_active_goal_and_the_arm_holds(nodes, probe, watch):
    _home(probe, watch)
    _set(probe, "generator", {"velocity_scaling": 0.2, "acceleration_scaling": 0.2})
    try:
        n_ev = len(watch["events"])
        resp = _generate(probe)
        assert resp.success, resp.message
        gid = _fields(resp)["execution"]["goal_id"]
        n_states = len(watch["states"])
        watch["states"].wait_for(
            lambda ms: len(ms) > n_states and np.max(np.abs(ms[-1].velocity)) > 0.02,
            10.0, "the arm moving")
        stop = probe.trigger("/generator/stop", timeout=15.0)
    finally:
        _set(probe, "generator", {"velocity_scaling": 0.8, "acceleration_scaling": 0.8})
    assert stop.success, stop.message
    assert "canceled goal" in stop.message and gid[:8] in stop.message
    done = _wait_execution(watch, gid, ("succeeded", "aborted", "canceled"), 10.0)
    assert done["state"] == "canceled", done
    ev = _wait_event(watch, "goal_canceled", n_ev, 10.0)
    n_after = len(watch["states"])
    held = _held(watch, n_after)
    np.testing.assert_allclose(held, ev["positions"], atol=1e-9)
    assert not _events(watch, "finished", n_ev)  # the motion did not complete
    # no hold trajectory was sent: cancel alone stopped it
    assert len(_events(watch, "accepted", n_ev)) == 1


def test_stop_while_generate_waits_for_the_result_answers_canceled(nodes, probe, watch):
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
    assert stop.success and "canceled goal" in stop.message, stop.message
    resp = answer["r"]
    assert not resp.success, resp.message
    assert _fields(resp)["execution"]["state"] == "canceled" and "canceled" in resp.message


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
