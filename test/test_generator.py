"""generator over a real rclpy graph with the simulated arm (sim_arm) as the controller.

Processes: sim_arm and generator, each on this module's own ROS_DOMAIN_ID (loopback);
a probe node watches the controller topic, /joint_states, sim_arm's ~/events and the
preview. Waits are bounded and condition-based.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

import rosgraph as rg
from bad_bags import READY, motion

pytestmark = pytest.mark.ros

CONTROLLER = "/joint_trajectory_controller/joint_trajectory"


def _fit_skill(n_components, seeds, space="cartesian", **skill_params):
    from gmmkvs_ros.robot.skill import MotionSkill

    times, pos = [], []
    for seed in seeds:
        t, q = motion(seed=seed, duration=2.5, rate=100.0)
        times.append(t)
        pos.append(q)
    return MotionSkill(space=space, n_components=n_components, k_max=10,
                       random_state=0, **skill_params).fit(times, pos)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("generator_graph")


@pytest.fixture(scope="module")
def models(work) -> dict[str, Path]:
    a = _fit_skill("kvs", range(5))
    b = _fit_skill(2, range(5, 9))
    paths = {"a": work / "model_a.json", "b": work / "model_b.json"}
    a.save(paths["a"])
    b.save(paths["b"])
    return paths


@pytest.fixture(scope="module")
def watch(probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from trajectory_msgs.msg import JointTrajectory

    return {
        "diag": probe.subscribe(DiagnosticArray, "/diagnostics", 100),
        "traj": probe.subscribe(JointTrajectory, CONTROLLER, 50),
        "events": probe.subscribe(String, "/sim_arm/events", 100),
        "states": probe.subscribe(JointState, "/joint_states", 1000),
        "path": probe.subscribe(PathMsg, "/generator/planned_path", rg.latched_qos()),
    }


@pytest.fixture(scope="module")
def nodes(domain, probe, models, work, watch):

    t0 = time.monotonic()
    group = rg.node_group(domain, work / "logs")
    sim = group.start("sim_arm", params={"initial_positions": list(map(float, READY))})
    gen = group.start("generator", params={
        "model_path": str(models["a"]), "velocity_scaling": 0.8, "acceleration_scaling": 0.8,
        # this module checks what reaches the topic; the action is test_action_execution.py's
        "execution": "topic"})
    group.wait_ready(probe, ["/generator/generate", "/sim_arm/hand_guide"], timeout=30.0)
    watch["states"].wait_for(1, timeout=15.0, what="/joint_states from sim_arm")
    rg.wait_generator_has_states(watch["diag"])  # its own subscription, matched on its own time
    print(f"\nsim_arm + generator up in {time.monotonic() - t0:.2f} s")
    with group:
        yield {"sim": sim, "gen": gen}


def _nth(collector, index, timeout):
    """The message number ``index`` (0-based) of a collector, waiting for it."""
    collector.wait_for(index + 1, timeout=timeout, what=f"message #{index + 1}")
    return collector.messages[index]


def _events(watch, kind, start=0):
    return [json.loads(m.data) for m in watch["events"].messages[start:]
            if json.loads(m.data).get("event") == kind]


def _wait_event(watch, kind, start, timeout):
    return watch["events"].wait_for(
        lambda msgs: [e for e in (json.loads(m.data) for m in msgs[start:]) if e.get("event") == kind],
        timeout=timeout, what=f"sim_arm event {kind}")[-1]


def _q(msg) -> np.ndarray:
    from gmmkvs_ros.ros.conversions import joint_state_to_arrays

    return joint_state_to_arrays(msg).positions


def _generate(probe, timeout=20.0):
    """~/generate until the generator has seen fresh joint states (discovery is not instant)."""
    last = []

    def attempt():
        r = probe.trigger("/generator/generate", timeout=timeout)
        last.append(r)
        return r if r.success or "received yet" not in r.message else None

    return rg.wait_until(attempt, 15.0, "a generate answer with joint states", interval=0.05)


def _jog(probe, watch, q_goal):
    """Move the simulated arm to q_goal with a validated trajectory (as an operator would)."""
    from gmmkvs_ros.ros.conversions import trajectory_to_msg
    from gmmkvs_ros.robot.timing import load_joint_limits, time_parameterize
    from gmmkvs_ros.robot.gate import validate_joint_trajectory

    limits = load_joint_limits()
    q_now = _q(watch["states"].last())
    path = q_now + np.linspace(0, 1, 30)[:, None] * (q_goal - q_now)[None, :]
    traj = time_parameterize(path, limits, velocity_scaling=0.8, acceleration_scaling=0.8,
                             waypoint_period=0.02)
    report = validate_joint_trajectory(traj, limits, q_now, velocity_scaling=0.8,
                                       acceleration_scaling=0.8)
    assert report.ok, report.reasons
    pub = _controller_pub(probe)
    n = len(watch["events"])
    pub.publish(trajectory_to_msg(traj))
    _wait_event(watch, "finished", n, traj.duration + 10.0)


def _home(probe, watch):
    """Jog the arm to READY unless it is there (each test starts from a known pose)."""
    watch["states"].wait_for(1, timeout=15.0, what="/joint_states from sim_arm")
    if np.max(np.abs(_q(watch["states"].last()) - READY)) > 1e-6:
        _jog(probe, watch, READY)
        watch["states"].wait_for(lambda ms: np.max(np.abs(_q(ms[-1]) - READY)) < 1e-6, 10.0,
                                 "the arm at READY")


_PUB = {}


def _controller_pub(probe):
    from trajectory_msgs.msg import JointTrajectory

    if "pub" not in _PUB:
        _PUB["pub"] = probe.publisher(JointTrajectory, CONTROLLER, 10)
        probe.wait_for_subscribers(_PUB["pub"], 1)
    return _PUB["pub"]


def test_generate_is_executed_by_sim_arm_to_the_target(nodes, probe, watch, models):
    from gmmkvs_ros.ros.conversions import parse_trigger_message
    from gmmkvs_ros.robot.kinematics import ArmKinematics
    from gmmkvs_ros.data.arm import JOINT_NAMES
    from gmmkvs_ros.robot.skill import MotionSkill

    skill = MotionSkill.load(str(models["a"]))
    target = np.asarray(skill.model_.target_)
    _home(probe, watch)
    n_traj, n_ev, n_path = len(watch["traj"]), len(watch["events"]), len(watch["path"])
    t0 = time.monotonic()
    resp = _generate(probe)
    rtt = time.monotonic() - t0
    assert resp.success, resp.message
    assert resp.message.startswith("sent trajectory")
    fields = parse_trigger_message(resp.message)
    assert fields["points"] > 2 and fields["duration"] > 0
    assert fields["final_distance"] < 0.01 and fields["k"] == skill.model_.n_components_
    msg = _nth(watch["traj"], n_traj, 10.0)
    # what the controller receives: start now, all joints, velocities everywhere, at rest last
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0
    assert list(msg.joint_names) == list(JOINT_NAMES)
    assert len(msg.points) == fields["points"]
    assert all(len(p.velocities) == 6 for p in msg.points)
    assert np.allclose(msg.points[-1].velocities, 0.0)
    accepted = _wait_event(watch, "accepted", n_ev, 10.0)
    assert accepted["points"] == fields["points"]
    finished = _wait_event(watch, "finished", n_ev, fields["duration"] + 10.0)
    assert not _events(watch, "rejected", n_ev)
    q_end = np.asarray(finished["positions"])
    np.testing.assert_allclose(q_end, msg.points[-1].positions, atol=1e-9)
    tool_end = ArmKinematics().fk_positions(q_end[None, :])[0]
    dist = float(np.linalg.norm(tool_end - target))
    print(f"\n~/generate round trip {rtt * 1e3:.1f} ms (incl. discovery retries); executed "
          f"{fields['duration']:.2f} s, final distance to target {dist * 1e3:.2f} mm "
          f"(predicted {fields['final_distance'] * 1e3:.2f} mm)")
    assert dist < 0.01
    assert dist == pytest.approx(fields["final_distance"], abs=1e-4)
    path = _nth(watch["path"], n_path, 10.0)
    end = path.poses[-1].pose.position
    assert np.linalg.norm([end.x - tool_end[0], end.y - tool_end[1], end.z - tool_end[2]]) < 1e-3


def test_diagnostics_report_the_generator_state(nodes, probe, watch):
    # this test's own trajectory (whatever ran before), executed to the end
    _home(probe, watch)
    n_ev = len(watch["events"])
    resp = _generate(probe)
    assert resp.success, resp.message
    _wait_event(watch, "finished", n_ev, 30.0)
    n_diag = len(watch["diag"])

    def generator_status(msgs):
        for m in reversed(msgs[n_diag:]):
            for st in m.status:
                if "generator" in st.name:
                    values = {kv.key: kv.value for kv in st.values}
                    if values.get("trajectories_published", "0") != "0":
                        return st, values
        return None

    st, values = watch["diag"].wait_for(generator_status, timeout=10.0,
                                        what="generator diagnostics after a trajectory")
    assert values["model_loaded"] == "True" and int(values["k"]) >= 1
    assert st.level == b"\x00", st.message  # OK: model loaded, joint states fresh


def test_stop_holds_the_arm_mid_motion(nodes, probe, watch):
    from gmmkvs_ros.ros.conversions import parse_trigger_message

    # seed 4: the longest of the training starts (seed 3's start has the wrist 4 cm below
    # the table plane z = 0, which the workspace gate refuses)
    _, q = motion(seed=4, duration=2.5)
    _jog(probe, watch, q[0])
    n_ev, n_traj = len(watch["events"]), len(watch["traj"])
    resp = _generate(probe)
    assert resp.success, resp.message
    planned_end = np.asarray(_nth(watch["traj"], n_traj, 10.0).points[-1].positions)
    _wait_event(watch, "accepted", n_ev, 10.0)
    # stop once the arm is clearly moving
    n_states = len(watch["states"])
    watch["states"].wait_for(
        lambda msgs: len(msgs) > n_states and np.max(np.abs(msgs[-1].velocity)) > 0.05,
        timeout=10.0, what="the arm moving")
    n_ev2 = len(watch["events"])
    n_stop = len(watch["states"])
    stop = probe.trigger("/generator/stop", timeout=10.0)
    assert stop.success, stop.message
    hold = np.asarray(parse_trigger_message(stop.message)["positions"])
    accepted = _wait_event(watch, "accepted", n_ev2, 10.0)
    assert accepted["points"] == 1  # a one-point hold, not an empty trajectory
    finished = _wait_event(watch, "finished", n_ev2, 10.0)
    q_stop = np.asarray(finished["positions"])
    np.testing.assert_allclose(q_stop, hold, atol=1e-9)  # braked back onto the hold point
    assert np.max(np.abs(planned_end - q_stop)) > 0.02  # the motion did not complete

    # and it stays there. Only states received after the stop call count: the state the
    # generator copied the hold position from is itself "at the hold position".
    def held(msgs, run_length=40):
        run = 0
        for i in range(n_stop, len(msgs)):
            run = run + 1 if np.max(np.abs(_q(msgs[i]) - q_stop)) < 1e-9 else 0
            if run >= run_length:
                return i + 1  # truthy
        return None

    end = watch["states"].wait_for(held, timeout=10.0,
                                   what="40 consecutive joint states at the hold position")
    after = np.array([_q(m) for m in watch["states"].messages[end - 40:]])
    assert np.max(np.abs(after - q_stop)) < 1e-9


def test_dry_run_publishes_the_preview_only(nodes, probe, watch):
    from gmmkvs_ros.ros.conversions import parse_trigger_message

    (res,) = probe.set_parameters("generator", {"dry_run": True})
    assert res.successful, res.reason
    try:
        n_traj, n_path, n_ev = len(watch["traj"]), len(watch["path"]), len(watch["events"])
        resp = _generate(probe)
        assert resp.success, resp.message
        fields = parse_trigger_message(resp.message)
        assert fields["dry_run"] is True and fields["published"] is False
        watch["path"].wait_for(n_path + 1, timeout=10.0, what="the preview path")
        # A trajectory would have been published before the response: give it a bounded
        # chance to show up anyway, then check none did.
        with pytest.raises(TimeoutError):
            watch["traj"].wait_for(n_traj + 1, timeout=1.0)
        assert len(watch["traj"]) == n_traj
        assert not _events(watch, "accepted", n_ev)
    finally:
        (res,) = probe.set_parameters("generator", {"dry_run": False})
        assert res.successful


def test_model_announcement_replaces_the_model(nodes, probe, watch, models):
    from std_msgs.msg import String

    from gmmkvs_ros.ros.conversions import parse_trigger_message

    def planned_with(key):
        def attempt():
            r = probe.trigger("/generator/generate", timeout=20.0)
            f = parse_trigger_message(r.message)
            return r if r.success and f.get("model_path") == str(models[key]) else None
        return rg.wait_until(attempt, 15.0, f"a plan with model {key}", 0.05)

    pub = probe.publisher(String, "/learner/model", rg.latched_qos())
    pub.publish(String(data=json.dumps({"model_path": str(models["b"]), "sequence": 7})))
    (res,) = probe.set_parameters("generator", {"dry_run": True})
    try:
        resp = planned_with("b")
        assert parse_trigger_message(resp.message)["k"] == 2
    finally:
        # the module's other tests plan with model a: announce it back
        pub.publish(String(data=json.dumps({"model_path": str(models["a"]), "sequence": 8})))
        planned_with("a")
        probe.set_parameters("generator", {"dry_run": False})
        probe.node.destroy_publisher(pub)


@pytest.mark.parametrize("name,value", [
    ("velocity_scaling", 1.5), ("velocity_scaling", 0.0), ("acceleration_scaling", -1.0),
    ("max_state_age", float("nan")), ("stop_duration", 0.0), ("dry_run", "yes"),
    ("trajectory_topic", "/elsewhere"),
])
def test_bad_parameter_rejected_at_run_time(nodes, probe, name, value):
    before = probe.get_parameters("generator", [name])[name]
    (res,) = probe.set_parameters("generator", {name: value})
    assert not res.successful and res.reason, f"{name}={value!r} accepted"
    assert probe.get_parameters("generator", [name])[name] == before
    assert nodes["gen"].alive()


@pytest.mark.parametrize("params,fragment", [
    ({"velocity_scaling": 2.0}, "velocity_scaling"),
    ({"joint_limits_path": "/nonexistent/limits.yaml"}, "joint_limits_path"),
], ids=["velocity_scaling", "joint_limits_path"])
def test_bad_parameter_rejected_at_start_up(domain, work, params, fragment):
    proc = rg.NodeProcess("generator", domain, log_dir=work / "logs_bad",
                          params={**params, "model_path": str(work / "none.json")})
    rc, out = proc.exit_status(timeout=60.0)
    assert rc == 2, out
    assert fragment in out and "Traceback" not in out, out


@pytest.mark.ends_module_nodes
def test_nodes_exit_0_on_sigterm(nodes):
    for name in ("gen", "sim"):
        t0 = time.monotonic()
        assert nodes[name].terminate(timeout=20.0) == 0, nodes[name].output()[-3000:]
        print(f"\n{name} stopped on SIGTERM in {time.monotonic() - t0:.2f} s")
