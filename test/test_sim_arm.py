"""sim_arm: interpolation and JTC rejection rules (no graph), then the node over a real graph."""
from __future__ import annotations

import json

import numpy as np
import pytest
from builtin_interfaces.msg import Duration, Time
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from trajectory_msgs.msg import JointTrajectoryPoint

from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.ros.nodes._sim_model import Spline, check_trajectory_msg
from gmmkvs_ros.ros.nodes.sim_arm import READY_POSE

import rosgraph

NAN6 = np.full(6, np.nan)


# ----------------------------------------------------------------------------- no graph
def test_ready_pose_is_not_singular():
    kin = ArmKinematics()
    assert kin.manipulability(np.array(READY_POSE)) > 1e3 * kin.manipulability(np.zeros(6))
    assert kin.manipulability(np.array(READY_POSE)) > 0.05


def test_spline_cubic_and_quintic_meet_boundary_conditions():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(3, 6))
    v = rng.normal(size=(3, 6))
    a = rng.normal(size=(3, 6))
    t = np.array([0.0, 0.7, 1.5])
    eps = 1e-6
    for acc in (np.full((3, 6), np.nan), a):
        sp = Spline(t, q, v, acc)
        for i, ti in enumerate(t[:-1]):
            qi, vi, ai = sp.sample(ti)
            np.testing.assert_allclose(qi, q[i], atol=1e-12)
            np.testing.assert_allclose(vi, v[i], atol=1e-12)
            if not np.isnan(acc).any():
                np.testing.assert_allclose(ai, a[i], atol=1e-9)
            # left limit at the next knot equals that knot's values
            ql, vl, al = sp.sample(t[i + 1] - eps)
            np.testing.assert_allclose(ql, q[i + 1], atol=1e-4)
            np.testing.assert_allclose(vl, v[i + 1], atol=1e-3)
            # the velocity is the derivative of the position
            qp, _, _ = sp.sample(ti + 0.1 + eps)
            qm, vm, _ = sp.sample(ti + 0.1 - eps)
            np.testing.assert_allclose((qp - qm) / (2 * eps), vm, atol=1e-4)
    # past the end: hold the last position at rest
    qe, ve, _ = Spline(t, q, v, a).sample(5.0)
    np.testing.assert_array_equal(qe, q[-1])
    assert not ve.any()


def test_spline_linear_without_velocities():
    q = np.array([np.zeros(6), np.ones(6)])
    sp = Spline(np.array([0.0, 2.0]), q, np.array([np.zeros(6), NAN6]), np.array([NAN6, NAN6]))
    qm, vm, _ = sp.sample(0.5)
    np.testing.assert_allclose(qm, 0.25)
    np.testing.assert_allclose(vm, 0.5)


def _msg(times=(0.5, 1.0), names=JOINT_NAMES, vel=True, acc=False, last_vel=0.0, n=6):
    msg = JointTrajectoryMsg()
    msg.joint_names = list(names)
    for i, t in enumerate(times):
        p = JointTrajectoryPoint(positions=[0.1 * i] * n,
                                 time_from_start=Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9))))
        if vel:
            p.velocities = [last_vel if i == len(times) - 1 else 0.2] * n
        if acc:
            p.accelerations = [0.0] * n
        msg.points.append(p)
    return msg


def _bad(kind):
    if kind == "empty names":
        return _msg(names=[]), "empty joint_names"
    if kind == "no points":
        return _msg(times=()), "empty trajectory"
    if kind == "five joints":
        return _msg(names=JOINT_NAMES[:5], n=5), "partial goals are not allowed"
    if kind == "unknown joint":
        return _msg(names=JOINT_NAMES[:5] + ("elbow_joint",)), "unknown joint"
    if kind == "repeated joint":
        return _msg(names=JOINT_NAMES[:5] + ("shoulder_joint",)), "repeated joint"
    if kind == "moving at the end":
        return _msg(last_vel=0.3), "non-zero velocity"
    if kind == "equal times":
        return _msg(times=(0.5, 0.5)), "not strictly greater"
    if kind == "decreasing times":
        return _msg(times=(1.0, 0.5)), "not strictly greater"
    if kind == "short positions":
        m = _msg()
        m.points[1].positions = [0.0] * 5
        return m, "5 positions for 6 joints"
    if kind == "short velocities":
        m = _msg()
        m.points[0].velocities = [0.0] * 4
        return m, "4 velocities for 6 joints"
    if kind == "short accelerations":
        m = _msg(acc=True)
        m.points[0].accelerations = [0.0] * 3
        return m, "3 accelerations for 6 joints"
    if kind == "nan position":
        m = _msg()
        m.points[0].positions[2] = float("nan")
        return m, "NaN or infinite"
    if kind == "stamp in the past":
        m = _msg()
        m.header.stamp = Time(sec=100)
        return m, "ends in the past"
    raise AssertionError(kind)


BAD_KINDS = ["empty names", "no points", "five joints", "unknown joint", "repeated joint",
             "moving at the end", "equal times", "decreasing times", "short positions",
             "short velocities", "short accelerations", "nan position", "stamp in the past"]


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_check_rejects_what_jtc_rejects(kind):
    msg, reason = _bad(kind)
    got = check_trajectory_msg(msg, JOINT_NAMES, now_s=1000.0)
    assert got is not None and reason in got


def test_check_accepts_reordered_and_positions_only():
    assert check_trajectory_msg(_msg(names=JOINT_NAMES[::-1]), JOINT_NAMES, 1000.0) is None
    assert check_trajectory_msg(_msg(vel=False), JOINT_NAMES, 1000.0) is None
    future = _msg()
    future.header.stamp = Time(sec=1001)
    assert check_trajectory_msg(future, JOINT_NAMES, 1000.0) is None


# ----------------------------------------------------------------------------- graph
@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    dom = rosgraph.allocate_domain_id()
    logs = tmp_path_factory.mktemp("sim_arm_logs")
    arm = rosgraph.NodeProcess("sim_arm", dom, log_dir=logs)
    demo_dir = tmp_path_factory.mktemp("sim_arm_demos")
    # the recorder records what the hand-guided arm does (auto segmentation)
    rec = rosgraph.NodeProcess("recorder", dom, log_dir=logs,
                               params={"demo_dir": str(demo_dir), "segmentation": "auto",
                                       "status_period": 0.05, "still_time": 0.3})
    bad = rosgraph.NodeProcess("sim_arm", dom, params={"publish_rate": 0.5}, log_dir=logs)
    probe = rosgraph.Probe(dom, "sim_arm_probe")
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    states = probe.subscribe(JointState, "/joint_states", 1000)
    events = probe.subscribe(String, "/sim_arm/events", 100)
    from diagnostic_msgs.msg import DiagnosticArray

    diags = probe.subscribe(DiagnosticArray, "/diagnostics", 100)
    from rclpy.qos import QoSProfile

    rec_status = probe.subscribe(String, "/recorder/status",
                                 QoSProfile(depth=100, durability=1, reliability=1))
    pub = probe.publisher(JointTrajectoryMsg, "/joint_trajectory_controller/joint_trajectory", 10)
    try:
        yield {"arm": arm, "bad": bad, "probe": probe, "states": states, "events": events,
               "pub": pub, "dom": dom, "rec_status": rec_status, "demo_dir": demo_dir,
               "diags": diags}
    finally:
        probe.close()
        rc = arm.terminate()
        bad.close()
        rec.close()
        rosgraph.release_domain_id(dom)
    assert rc == 0, arm.output()


def _events(col, kind):
    return [json.loads(m.data) for m in col.messages if json.loads(m.data)["event"] == kind]


def _wait_event(col, kind, n=1, timeout=15.0):
    return col.wait_for(lambda msgs: len(_events(col, kind)) >= n, timeout, f"{n} {kind} event(s)")


def test_bad_publish_rate_is_refused_at_startup(graph):
    rc = graph["bad"].wait(30)
    out = graph["bad"].output()
    assert rc == 2, out
    assert "publish_rate" in out and "1000.0" in out


def test_publishes_joint_states_at_200_hz_from_ready_pose(graph):
    states = graph["states"]
    states.wait_for(1, 30, "first /joint_states")
    first = len(states)
    states.wait_for(first + 200, 30, "200 more /joint_states")
    msgs = states.messages[first:first + 200]
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    dt = np.diff(stamps)
    on_time = float(np.mean(np.abs(dt - 0.005) < 0.001))
    print(f"sim_arm /joint_states: mean rate {rate:.1f} Hz, median period "
          f"{np.median(dt) * 1e3:.2f} ms, {on_time:.0%} of periods within 5 +- 1 ms")
    # The timer period is 5 ms. A starved CPU (shared CI) delays ticks, so the mean rate is
    # a benchmark figure, not a gate here: check that the 5 ms period is there at all.
    assert on_time > 0.1
    assert np.all(dt > 0)
    assert list(msgs[0].name) == list(JOINT_NAMES)
    # the arm starts at the ready pose: the probe's first message (received before any test
    # commanded a motion, whatever the order)
    np.testing.assert_allclose(states.messages[0].position, READY_POSE, atol=1e-12)
    assert len(msgs[0].velocity) == 6
    # like joint_state_broadcaster for hardware without effort interfaces
    assert len(msgs[0].effort) == 6 and np.all(np.isnan(msgs[0].effort))


def _traj(q_from, q_to, duration, n=5, acc=False):
    msg = JointTrajectoryMsg()
    msg.joint_names = list(JOINT_NAMES)
    s = np.linspace(0, 1, n + 1)[1:]
    for k, sk in enumerate(s):
        blend = 3 * sk**2 - 2 * sk**3
        dblend = (6 * sk - 6 * sk**2) / duration
        q = q_from + (q_to - q_from) * blend
        v = (q_to - q_from) * dblend
        t = duration * sk
        p = JointTrajectoryPoint(positions=q.tolist(), velocities=v.tolist(),
                                 time_from_start=Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9))))
        if acc:
            p.accelerations = [0.0] * 6
        msg.points.append(p)
    msg.points[-1].velocities = [0.0] * 6
    return msg


def _current(states):
    return np.array(states.last().position)


def test_follows_trajectory_and_new_message_replaces_old(graph):
    probe, states, events, pub = graph["probe"], graph["states"], graph["events"], graph["pub"]
    probe.wait_for_subscribers(pub)
    states.wait_for(1)
    q0 = _current(states)
    far = q0 + np.array([0.5, -0.3, 0.2, 0.4, -0.4, 0.6])
    n_acc = len(_events(events, "accepted"))
    n_fin = len(_events(events, "finished"))
    pub.publish(_traj(q0, far, 20.0))  # long: replaced before it ends
    _wait_event(events, "accepted", n_acc + 1)
    # the arm starts moving toward `far` (/joint_states may lag the event: wait for it)
    states.wait_for(lambda ms: np.linalg.norm(np.array(ms[-1].position) - q0) > 1e-3, 10,
                    "the arm moving")
    moved = _current(states)
    near = q0 + np.array([0.1, 0.1, -0.1, 0.0, 0.1, -0.1])
    pub.publish(_traj(moved, near, 0.6, acc=True))
    _wait_event(events, "accepted", n_acc + 2)
    _wait_event(events, "finished", n_fin + 1, timeout=20)
    fin = _events(events, "finished")[-1]
    np.testing.assert_allclose(fin["positions"], near, atol=1e-9)
    # /joint_states may lag the event on a loaded machine: wait for the holding state
    states.wait_for(lambda ms: np.allclose(ms[-1].position, near, atol=1e-9, rtol=0), 10,
                    "/joint_states holding the final point")
    # the path between was smooth: no step larger than max speed * period
    qs = np.array([m.position for m in states.messages[-150:]])
    assert np.abs(np.diff(qs, axis=0)).max() < 0.05
    assert len(_events(events, "finished")) == n_fin + 1  # the replaced one never finished


def test_rejections_are_logged_counted_and_do_not_move(graph):
    probe, states, events, pub = graph["probe"], graph["states"], graph["events"], graph["pub"]
    probe.wait_for_subscribers(pub)
    states.wait_for(1)
    before = _current(states)
    n0 = len(_events(events, "rejected"))
    kinds = ["no points", "five joints", "moving at the end", "equal times", "stamp in the past"]
    for kind in kinds:
        pub.publish(_bad(kind)[0])
    _wait_event(events, "rejected", n0 + len(kinds))
    reasons = [e["reason"] for e in _events(events, "rejected")[n0:]]
    for kind, reason in zip(kinds, reasons):
        assert _bad(kind)[1] in reason
    mark = len(states)
    states.wait_for(mark + 5)
    np.testing.assert_allclose(_current(states), before, atol=1e-12)
    assert "trajectory rejected (topic): empty trajectory" in graph["arm"].output()


def test_diagnostics_report_mode_and_rejections(graph):
    def sim_status(msgs):
        for m in reversed(msgs):
            for st in m.status:
                if st.name == "gmmkvs_ros: /sim_arm":
                    return st
        return None

    # this test's own rejection (whatever ran before): the diagnostics must count it
    probe, events, pub = graph["probe"], graph["events"], graph["pub"]
    probe.wait_for_subscribers(pub)
    n0 = len(_events(events, "rejected"))
    pub.publish(_bad("stamp in the past")[0])
    _wait_event(events, "rejected", n0 + 1)
    n_rej = _events(events, "rejected")[-1]["count"]
    st = graph["diags"].wait_for(
        lambda msgs: (s := sim_status(msgs)) is not None
        and int({kv.key: kv.value for kv in s.values}["rejected"]) >= n_rej and s,
        15, "sim_arm diagnostics counting the rejections")
    values = {kv.key: kv.value for kv in st.values}
    assert st.hardware_id == "aubo_c5_simulated" and "SIMULATED" in st.message
    assert values["mode"] in ("holding", "executing")
    assert "ends in the past" in values["last_rejection"]


def test_bad_parameter_set_is_rejected_with_reason(graph):
    probe = graph["probe"]
    res = probe.set_parameters("sim_arm", {"hand_guided_speed": -1.0})
    assert not res[0].successful and "hand_guided_speed" in res[0].reason
    res = probe.set_parameters("sim_arm", {"publish_rate": 100.0})
    assert not res[0].successful  # read-only after start
    res = probe.set_parameters("sim_arm", {"hand_guided_speed": 2.0})
    assert res[0].successful
    assert probe.get_parameters("sim_arm", ["hand_guided_speed"])["hand_guided_speed"] == 2.0


def test_hand_guide_with_a_missing_bag_fails_cleanly(graph, tmp_path):
    probe = graph["probe"]
    assert probe.set_parameters("sim_arm", {"hand_guided_bag": str(tmp_path / "nope")})[0].successful
    r = probe.trigger("/sim_arm/hand_guide")
    assert not r.success and "cannot play the demonstration" in r.message and "nope" in r.message
    r = probe.trigger("/sim_arm/hand_guide_cancel")
    assert not r.success and "nothing to cancel" in r.message
    assert graph["arm"].alive()


def test_hand_guided_plays_the_demonstration(graph, tmp_path):
    from gmmkvs_ros.data.demos import write_demonstration
    from gmmkvs_ros.data.demonstration import Demonstration

    probe, states, events = graph["probe"], graph["states"], graph["events"]
    t = np.arange(0, 1.5, 0.005)
    q = np.array(READY_POSE) + 0.3 * np.sin(np.pi * t / t[-1])[:, None] * np.linspace(1, -1, 6)
    bag = tmp_path / "drag"
    write_demonstration(Demonstration(times=t, joint_names=JOINT_NAMES, positions=q), bag)
    res = probe.set_parameters("sim_arm", {"hand_guided_bag": str(bag), "hand_guided_speed": 1.0,
                                           "hand_guided_hold_before": 0.2,
                                           "hand_guided_hold_after": 0.2})
    assert all(r.successful for r in res)
    n_done = len(_events(events, "hand_guide_done"))
    rec_status = graph["rec_status"]
    rec_status.wait_for(1, 20, "recorder status")
    saved_before = json.loads(rec_status.last().data)["saved"]
    mark = len(states)
    resp = probe.trigger("/sim_arm/hand_guide")
    assert resp.success, resp.message
    again = probe.trigger("/sim_arm/hand_guide")
    assert not again.success and "already hand-guided" in again.message
    _wait_event(events, "hand_guide_done", n_done + 1, timeout=30)
    states.wait_for(lambda ms: np.array_equal(ms[-1].position, q[-1]), 10,
                    "/joint_states at the last demo pose")  # may lag the done event
    msgs = states.messages[mark:]
    # the simulator places the arm at the first pose at once (approach_time 0)
    placed = next(i for i, m in enumerate(msgs) if np.array_equal(m.position, q[0]))
    msgs = msgs[placed:]
    played = np.array([m.position for m in msgs])
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
    # every published pose lies on the demonstrated path (samples 5 ms apart, <= 3.2 mrad)
    dist = np.linalg.norm(played[:, None, :] - q[None, :, :], axis=2).min(axis=1)
    assert dist.max() < 3e-3
    # ... and the drag takes the demonstration's time (stamps, not receive times)
    moving = np.flatnonzero((np.abs(played - q[0]).max(axis=1) > 1e-9)
                            & (np.abs(played - q[-1]).max(axis=1) > 1e-9))
    # (a late first tick on a loaded machine shortens the measured span by its delay)
    assert stamps[moving[-1]] - stamps[moving[0]] == pytest.approx(t[-1] - t[0], abs=0.1)
    np.testing.assert_allclose(played[-1], q[-1], atol=1e-9)
    # the recorder (auto segmentation) recorded the drag; data.demos reads its bag back
    from gmmkvs_ros.data.demos import read_demonstration

    col = rec_status
    col.wait_for(lambda ms: json.loads(ms[-1].data)["saved"] == saved_before + 1
                 and json.loads(ms[-1].data)["state"] == "waiting_for_motion", 20, "the drag saved")
    last = json.loads(col.last().data)["last"]
    demo = read_demonstration(last["path"])
    assert demo.duration == pytest.approx(last["duration"], abs=1e-6)
    assert demo.duration > 0.9 * (t[-1] - t[0])
    dist = np.linalg.norm(demo.positions[:, None, :] - q[None, :, :], axis=2).min(axis=1)
    assert dist.max() < 3e-3  # the recorded drag lies on the demonstrated path


# ------------------------------------------------- action tolerances (no graph, no control_msgs)
def _settings(**over):
    from gmmkvs_ros.ros.nodes.sim_arm import SimArmSettings

    base = dict(joint_names=JOINT_NAMES, initial_positions=READY_POSE, publish_rate=200.0,
                joint_states_topic="/joint_states", trajectory_topic="/t", action_name="/a",
                path_tolerance=0.0, goal_tolerance=0.0, stopped_velocity_tolerance=0.01,
                goal_time=0.0, fault_stalled_joint="", fault_stall_after=0.0,
                fault_lagging_joint="", fault_lag=0.0, check_limits=True, hand_guided_bag="",
                hand_guided_speed=1.0, hand_guided_approach_time=0.0, hand_guided_hold_before=0.5,
                hand_guided_hold_after=1.0)
    base.update(over)
    return SimArmSettings(**base)


def _tol(name, position=0.0, velocity=0.0, acceleration=0.0):
    from types import SimpleNamespace

    return SimpleNamespace(name=name, position=position, velocity=velocity, acceleration=acceleration)


def _goal(path=(), goal=(), goal_time=0.0):
    from types import SimpleNamespace

    return SimpleNamespace(path_tolerance=list(path), goal_tolerance=list(goal),
                           goal_time_tolerance=Duration(sec=int(goal_time),
                                                        nanosec=int(round((goal_time % 1) * 1e9))))


def test_goal_tolerances_zero_keeps_default_negative_disables_positive_replaces():
    from gmmkvs_ros.ros.nodes._sim_model import goal_tolerances

    s = _settings(path_tolerance=0.2, goal_tolerance=0.05, goal_time=1.5)
    tol = goal_tolerances(_goal(path=[_tol("wrist1_joint", position=-1.0),
                                      _tol("foreArm_joint", position=0.0, velocity=0.3)],
                                goal=[_tol("shoulder_joint", position=0.001)]), JOINT_NAMES, s)
    w, e, sh = JOINT_NAMES.index("wrist1_joint"), JOINT_NAMES.index("foreArm_joint"), 0
    assert tol.path[0, w] == 0.0            # negative: not checked
    assert tol.path[0, e] == 0.2            # 0: the controller's default
    assert tol.path[1, e] == 0.3            # positive: replaces
    assert tol.goal[0, sh] == 0.001 and tol.goal[0, 1] == 0.05
    assert np.all(tol.goal[1] == 0.01)      # stopped velocity tolerance
    assert tol.goal_time == 1.5             # goal_time_tolerance 0: the default
    assert goal_tolerances(_goal(goal_time=0.25), JOINT_NAMES, s).goal_time == 0.25


def test_goal_tolerance_for_an_unknown_joint_is_a_rejection_reason():
    from gmmkvs_ros.ros.nodes._sim_model import goal_tolerances

    why = goal_tolerances(_goal(goal=[_tol("elbow", position=0.1)]), JOINT_NAMES, _settings())
    assert isinstance(why, str) and "'elbow'" in why and "goal_tolerance" in why


def test_tolerance_violation_names_the_joint_and_quantity():
    from gmmkvs_ros.ros.nodes._sim_model import tolerance_violation

    tol = np.zeros((3, 6))
    tol[0, 3] = 0.05
    err = np.zeros((3, 6))
    err[0, 2] = 5.0                          # unchecked joint: no violation
    assert tolerance_violation(err, tol, JOINT_NAMES) is None
    err[0, 3] = -0.06
    why = tolerance_violation(err, tol, JOINT_NAMES)
    assert JOINT_NAMES[3] in why and "position" in why and "-0.06" in why
