"""Issue 14 safety findings 1-4 as regressions over a real rclpy graph.

Each test starts its own sim_arm (the controller) and generator on a fresh ROS_DOMAIN_ID,
so no test depends on another's leftovers. The independent check is a probe subscribed to
the controller topic (and sim_arm's ~/events): what the generator answers is not trusted.

1. ``~/stop`` while ``~/generate`` still plans: nothing planned before the stop may reach
   the controller afterwards;
2. a second /joint_states publisher with a stale pose (stamp 1000 s): every ~/generate is
   refused and nothing is sent;
3. a gripper-only JointState stream at 200 Hz: every ~/stop mid-motion brakes;
4. a moving arm whose JointStates carry no (or malformed) velocities: ~/generate refuses.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import rosgraph as rg
from bad_bags import READY, motion
from test_generator import _fit_skill

pytestmark = pytest.mark.ros

CONTROLLER = "/joint_trajectory_controller/joint_trajectory"


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hardening") / "model.json"
    _fit_skill("kvs", range(5)).save(path)
    return path


@pytest.fixture(scope="module")
def slow_model(tmp_path_factory) -> Path:
    """A state-mode skill: its rollout plus slow timing makes a planning window of a
    second or more, whatever the machine's load (the phase default plans in ~0.2 s)."""
    path = tmp_path_factory.mktemp("hardening_slow") / "model.json"
    _fit_skill("kvs", range(5), mode="state").save(path)
    return path


class Graph:
    """A probe, sim_arm (optional) and a generator on a domain of their own."""

    def __init__(self, model: Path, log_dir: Path, sim: bool = True, **gen_params) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        self.domain = rg.allocate_domain_id()
        self.probe = rg.Probe(self.domain, name="hardening_probe")
        self.traj = self.probe.subscribe(JointTrajectory, CONTROLLER, 50)
        self.events = self.probe.subscribe(String, "/sim_arm/events", 100)
        self.states = self.probe.subscribe(JointState, "/joint_states", 5000)
        self.diag = self.probe.subscribe(DiagnosticArray, "/diagnostics", 100)
        self.group = rg.node_group(self.domain, log_dir)
        if sim:
            self.group.start("sim_arm", params={"initial_positions": list(map(float, READY))})
        # what reaches the controller topic is checked here
        self.gen = self.group.start("generator", params={
            "model_path": str(model), "execution": "topic", **gen_params})
        try:
            self.group.wait_ready(self.probe, ["/generator/stop"], timeout=30.0)
            if sim:
                self.states.wait_for(1, timeout=20.0, what="/joint_states from sim_arm")
                rg.wait_generator_has_states(self.diag)
            # The first call of a new service client can wait seconds for discovery of
            # its reply path: pay that here, not in the middle of a motion (the arm is at
            # rest, so this stop holds it, or has no state and says so).
            self.probe.trigger("/generator/stop", timeout=30.0)
        except (TimeoutError, RuntimeError):
            out = self.group.outputs()
            self.close()
            raise AssertionError(f"nodes did not come up:\n{out}")

    def arm_states(self, start: int = 0) -> list:
        """The probe's /joint_states from index ``start`` that carry the arm's six joints."""
        return [m for m in self.states.messages[start:] if len(m.name) == 6]

    def events_of(self, kind: str, start: int = 0) -> list[dict]:
        out = [json.loads(m.data) for m in self.events.messages[start:]]
        return [e for e in out if e.get("event") == kind]

    def wait_event(self, kind: str, start: int, timeout: float) -> dict:
        return self.events.wait_for(
            lambda msgs: [e for e in (json.loads(m.data) for m in msgs[start:])
                          if e.get("event") == kind],
            timeout=timeout, what=f"sim_arm event {kind}")[-1]

    def ready_dry_run(self) -> None:
        """Wait (in dry-run) until a ~/generate succeeds: model loaded, states flowing."""
        (res,) = self.probe.set_parameters("generator", {"dry_run": True})
        assert res.successful, res.reason
        last = []

        def ok():
            r = self.probe.trigger("/generator/generate", timeout=30.0)
            last.append(r.message)
            return r.success

        try:
            rg.wait_until(ok, 30.0, "a successful dry-run ~/generate", interval=0.1)
        except TimeoutError:
            raise AssertionError(f"generator never planned: {last[-1:]}\n{self.gen.output()[-3000:]}")
        (res,) = self.probe.set_parameters("generator", {"dry_run": False})
        assert res.successful, res.reason

    def close(self) -> None:
        self.group.stop()
        self.probe.close()
        rg.release_domain_id(self.domain)


@pytest.fixture
def graph_factory(model, tmp_path):
    made = []

    def make(**kwargs) -> Graph:
        g = Graph(model, tmp_path / "logs", **kwargs)
        made.append(g)
        return g

    yield make
    for g in made:
        g.close()


def _settle(collector, n: int, timeout: float) -> None:
    """Give messages beyond the first ``n`` a bounded chance to arrive (none may)."""
    try:
        collector.wait_for(n + 1, timeout=timeout)
    except TimeoutError:
        pass


def _stamp_now(node):
    return node.get_clock().now().to_msg()


class Streamer:
    """Publishes JointState messages from the probe in a thread at a fixed rate."""

    def __init__(self, probe, fill, rate: float) -> None:
        from sensor_msgs.msg import JointState

        self.pub = probe.publisher(JointState, "/joint_states", 10)
        self._probe, self._fill, self._period = probe, fill, 1.0 / rate
        self._msg_type = JointState
        self._stop = threading.Event()
        self.count = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set():
            msg = self._msg_type()
            self._fill(msg, time.monotonic() - t0)
            self.pub.publish(msg)
            self.count += 1
            deadline = t0 + self.count * self._period
            self._stop.wait(max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._probe.node.destroy_publisher(self.pub)


# ------------------------------------------------------------------ 1. stop during planning
def test_stop_during_planning_cancels_the_plan(graph_factory, slow_model):
    from gmmkvs_ros.ros.conversions import parse_trigger_message
    from std_srvs.srv import Trigger

    g = graph_factory(model_path=str(slow_model))
    g.ready_dry_run()
    slow = {"velocity_scaling": 0.01, "acceleration_scaling": 0.01, "waypoint_period": 0.001}
    for res in g.probe.set_parameters("generator", {**slow, "dry_run": True}):
        assert res.successful, res.reason
    # How long the slow plan takes here (dry run), to call ~/stop well inside it.
    dry = g.probe.trigger("/generator/generate", timeout=120.0)
    assert dry.success, dry.message
    plan_time = parse_trigger_message(dry.message)["timings"]["plan"]
    assert plan_time > 0.3, f"planning too fast ({plan_time:.3f} s) to stop inside it"
    (res,) = g.probe.set_parameters("generator", {"dry_run": False})
    assert res.successful

    n_traj, n_ev = len(g.traj), len(g.events)
    cli = g.probe.client(Trigger, "/generator/generate")
    done = threading.Event()
    future = cli.call_async(Trigger.Request())
    future.add_done_callback(lambda _f: done.set())
    # Not a readiness wait: the stop must land inside the planning window measured above.
    time.sleep(0.4 * plan_time)
    assert not done.is_set(), "~/generate answered before ~/stop could be called"
    stop = g.probe.trigger("/generator/stop", timeout=10.0)
    assert stop.success, stop.message
    t_stop = time.monotonic()
    assert done.wait(120.0), "~/generate did not answer"
    gen = future.result()
    _settle(g.traj, n_traj + 1, 2.0)  # anything the generator might still send
    sent = g.traj.messages[n_traj:]
    points = [len(m.points) for m in sent]
    print(f"\nplan {plan_time:.2f} s; stop: {stop.message.split(' | ')[0]}; generate: "
          f"{gen.message.split(' | ')[0]}; controller got {points} points "
          f"{time.monotonic() - t_stop:.1f} s after the stop")
    assert points == [1], f"after ~/stop the controller received {points}-point trajectories"
    assert not gen.success and "cancelled" in gen.message, gen.message
    # and sim_arm executed only the stop, then rests where it said
    g.wait_event("finished", n_ev, 10.0)
    assert [e["points"] for e in g.events_of("accepted", n_ev)] == [1]
    for res in g.probe.set_parameters("generator", {"velocity_scaling": 0.5,
                                                    "acceleration_scaling": 0.5,
                                                    "waypoint_period": 0.01}):
        assert res.successful


# ------------------------------------------------------------ 2. a second, stale publisher
def test_second_stale_publisher_refuses_every_plan(graph_factory):
    from gmmkvs_ros.data.arm import JOINT_NAMES

    g = graph_factory()
    g.ready_dry_run()
    _, other = motion(seed=11, duration=2.5)
    stale_pose = other[0]  # another demonstration's start, at rest

    def stale(msg, _t):
        msg.header.stamp.sec = 1000  # a replayed or frozen stream
        msg.name = list(JOINT_NAMES)
        msg.position = [float(x) for x in stale_pose]
        msg.velocity = [0.0] * 6

    n_traj, n_ev = len(g.traj), len(g.events)
    streamer = Streamer(g.probe, stale, rate=100.0)
    try:
        g.probe.wait_for_publishers("/joint_states", 2)
        g.states.wait_for(lambda ms: ms[-1].header.stamp.sec == 1000, timeout=10.0,
                          what="the stale stream")
        answers = [g.probe.trigger("/generator/generate", timeout=30.0) for _ in range(6)]
    finally:
        streamer.close()
    _settle(g.traj, n_traj, 1.0)
    heads = [a.message.split(" | ")[0] for a in answers]
    print("\n" + "\n".join(heads))
    jumps = []
    for m in g.traj.messages[n_traj:]:
        jumps.append(float(np.max(np.abs(np.asarray(m.points[0].positions) - READY))))
    assert not jumps, f"trajectories reached the controller; first points {jumps} rad from the arm"
    assert not g.events_of("accepted", n_ev)
    assert all(not a.success for a in answers), heads
    assert all("stream" in h or "stamp" in h for h in heads), heads


# ------------------------------------------------- 3. gripper-only JointStates during ~/stop
def _jog_trajectory(q_from, q_to):
    from gmmkvs_ros.ros.conversions import trajectory_to_msg
    from gmmkvs_ros.robot.timing import load_joint_limits, time_parameterize

    limits = load_joint_limits()
    path = q_from + np.linspace(0, 1, 30)[:, None] * (q_to - q_from)[None, :]
    traj = time_parameterize(path, limits, velocity_scaling=0.3, acceleration_scaling=0.5,
                             waypoint_period=0.02)
    return trajectory_to_msg(traj)


def test_stop_brakes_mid_motion_with_a_gripper_stream(graph_factory):
    from gmmkvs_ros.ros.conversions import joint_state_to_arrays, parse_trigger_message
    from trajectory_msgs.msg import JointTrajectory

    g = graph_factory()
    clock = g.probe.node

    def gripper(msg, _t):
        msg.header.stamp = _stamp_now(clock)
        msg.name = ["gripper_finger_joint"]
        msg.position = [0.01]
        msg.velocity = [0.0]

    streamer = Streamer(g.probe, gripper, rate=200.0)
    pub = g.probe.publisher(JointTrajectory, CONTROLLER, 10)
    g.probe.wait_for_subscribers(pub, 2)  # sim_arm and the probe's own collector
    far = READY + np.array([0.8, 0.3, -0.4, 0.5, -0.4, 0.6])
    refused, problems = [], []
    try:
        for i in range(8):
            q_now = joint_state_to_arrays(g.arm_states()[-1]).positions
            n_ev, n_st = len(g.events), len(g.states)
            # the farther of the two poses: a long jog, with time to reach cruising speed
            target = max((far, READY), key=lambda q: float(np.max(np.abs(q - q_now))))
            jog = _jog_trajectory(q_now, target)
            cruise = 0.95 * max(np.max(np.abs(p.velocities)) for p in jog.points)
            pub.publish(jog)
            g.wait_event("accepted", n_ev, 10.0)
            # stop at cruising speed: the arm is not accelerating while the stop travels
            # (predicates look at the newest message only: they run on every message,
            # holding the collector's lock)
            g.states.wait_for(lambda ms: len(ms[-1].name) == 6
                              and max(map(abs, ms[-1].velocity)) > cruise,
                              timeout=10.0, what="the arm at cruising speed")
            n_ev, n_st = len(g.events), len(g.states)
            stop = g.probe.trigger("/generator/stop", timeout=10.0)

            def at_rest(ms):
                return len(ms[-1].name) == 6 and max(map(abs, ms[-1].velocity)) == 0

            if not stop.success:  # the jog goes on to its end
                refused.append(f"stop {i + 1}: {stop.message.split(' | ')[0]}")
                g.states.wait_for(at_rest, timeout=15.0, what="the arm at rest")
                continue
            fields = parse_trigger_message(stop.message)
            fin = g.wait_event("finished", n_ev, 15.0)  # the brake's end
            g.states.wait_for(at_rest, timeout=10.0, what="the arm at rest")
            after = [joint_state_to_arrays(m) for m in g.arm_states(n_st)]
            speeds = np.array([np.max(np.abs(s.velocities)) for s in after])
            if fields.get("mode") != "brake":
                problems.append(f"stop {i + 1} did not brake: {stop.message.split(' | ')[0]}")
            if np.max(np.abs(np.asarray(fin["positions"]) - fields["positions"])) > 1e-9:
                problems.append(f"stop {i + 1}: the arm rests at {fin['positions']}, not at "
                                f"the stop point {fields['positions']}")
            # braking: never faster than when the stop was called (sim_arm starts its
            # quintic from its own acceleration, hence the small allowance)
            if np.max(speeds) > 1.05 * speeds[0] + 0.01:
                problems.append(f"stop {i + 1}: speed rose from {speeds[0]:.3f} to "
                                f"{np.max(speeds):.3f} rad/s after the stop")
    finally:
        streamer.close()
        g.probe.node.destroy_publisher(pub)
    print(f"\n{8 - len(refused)} of 8 stops answered with a 200 Hz gripper stream "
          f"({streamer.count} gripper messages); refused: {refused}; problems: {problems}")
    assert not refused, f"{len(refused)} of 8 stops refused mid-motion: {refused}"
    assert not problems, problems


# ------------------------------------------------- 4. a moving arm without usable velocities
@pytest.mark.parametrize("velocity", [[], [0.0] * 5], ids=["empty", "five_values"])
def test_moving_arm_without_velocities_is_not_at_rest(graph_factory, velocity):
    from gmmkvs_ros.data.arm import JOINT_NAMES

    g = graph_factory(sim=False)
    clock = g.probe.node
    still = {"on": True}

    def arm(msg, t):
        # wrist3 vibrates at 0.5 rad/s (50 x max_start_speed) within +-4 mrad: the start
        # tolerance (10 mrad) cannot see it, only the speed can
        phase = (t * 0.5 / 0.004) % 4.0
        tri = 0.004 * (phase if phase < 1 else 2 - phase if phase < 3 else phase - 4)
        q = READY.copy()
        if not still["on"]:
            q[5] += tri
        msg.header.stamp = _stamp_now(clock)
        msg.name = list(JOINT_NAMES)
        msg.position = [float(x) for x in q]
        msg.velocity = list(velocity)

    streamer = Streamer(g.probe, arm, rate=200.0)
    try:
        g.ready_dry_run()  # at rest the same stream plans (speed estimated: zero)
        n_traj = len(g.traj)
        still["on"] = False
        g.states.wait_for(lambda ms: abs(ms[-1].position[5] - READY[5]) > 1e-3, timeout=10.0,
                          what="the vibrating stream")
        answers = [g.probe.trigger("/generator/generate", timeout=30.0) for _ in range(4)]
    finally:
        streamer.close()
    _settle(g.traj, n_traj, 1.0)
    heads = [a.message.split(" | ")[0] for a in answers]
    print("\n" + "\n".join(heads))
    assert len(g.traj) == n_traj, f"{len(g.traj) - n_traj} trajectories sent for a moving arm"
    assert all(not a.success and "moving" in h for a, h in zip(answers, heads)), heads


# ------------------------------------------------------ ~/stop without any usable joint state
def test_stop_without_joint_states_brakes_from_the_commanded_setpoint(graph_factory):
    from gmmkvs_ros.ros.conversions import parse_trigger_message

    g = graph_factory()
    g.ready_dry_run()
    n_traj = len(g.traj)
    resp = g.probe.trigger("/generator/generate", timeout=30.0)
    assert resp.success, resp.message
    g.traj.wait_for(n_traj + 1, timeout=10.0, what="the planned trajectory")
    # the driver dies mid-motion: no joint states any more
    time.sleep(0.5)  # part-way into the ~4 s motion (a moment, not a readiness wait)
    g.group["sim_arm"].kill()
    n_states = len(g.states)
    rg.wait_until(lambda: len(g.states) == n_states, 5.0, "no more joint states")
    time.sleep(0.6)  # older than max_state_age (0.5 s)
    stop = g.probe.trigger("/generator/stop", timeout=10.0)
    head = stop.message.split(" | ")[0]
    print(f"\n{head}")
    assert stop.success, stop.message
    fields = parse_trigger_message(stop.message)
    assert "setpoint of the last trajectory sent" in fields["source"], head
    g.traj.wait_for(n_traj + 2, timeout=10.0, what="the brake")
    msg = g.traj.messages[n_traj + 1]
    assert len(msg.points) == 1
    np.testing.assert_allclose(msg.points[0].positions, fields["positions"], atol=1e-9)
    assert np.all(np.asarray(msg.points[0].velocities) == 0.0)


def test_stop_with_nothing_to_brake_from_says_so(graph_factory):
    g = graph_factory(sim=False)
    n_traj = len(g.traj)
    stop = g.probe.trigger("/generator/stop", timeout=10.0)
    print(f"\n{stop.message.split(' | ')[0]}")
    assert not stop.success
    assert "nothing to brake from" in stop.message and "emergency stop" in stop.message
    _settle(g.traj, n_traj, 0.5)
    assert len(g.traj) == n_traj
