"""The client side of ``gmmkvs demo``: one node that watches, records and drives the graph.

:class:`Session` is the graph harness's client node (:class:`gmmkvs_ros.ros.graph.GraphNode`)
plus what the demo tracks: the latest joint state (and a capture of them while a motion
runs), sim_arm's events, the learner's model announcements and a bag of every topic of the
session. :func:`move_to` jogs the arm with a validated trajectory.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gmmkvs_ros.errors import CliError
from gmmkvs_ros.ros.graph import GraphNode, latched_qos

#: Node names of the demo's graph (a second one of each means a shared domain).
NODES = ("sim_arm", "recorder", "learner", "generator")


class DemoFailed(CliError, RuntimeError):
    """A step of the demo failed; the message says which and why."""



# --------------------------------------------------------------------------------------
# The orchestrating node (the graph harness's client node, 3 executor threads)
# --------------------------------------------------------------------------------------
class Session(GraphNode):
    """Client side of the demo: state tracking, sim_arm events and the session bag.

    Service calls, parameter sets and service waits are :class:`GraphNode`'s (they raise
    TimeoutError naming what did not answer).
    """

    def __init__(self, domain_id: int, bag_dir: Path) -> None:
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

        super().__init__(domain_id, "gmmkvs_demo", threads=3)
        self._cond = threading.Condition()
        self.q: np.ndarray | None = None
        self.v: np.ndarray | None = None
        self.state_count = 0
        self._capture: list[tuple[float, np.ndarray]] | None = None
        self.events: list[dict] = []
        self.model_announcements: list[dict] = []
        # Session bag: every topic in the graph, raw CDR, subscribed as topics appear.
        self._bag_lock = threading.Lock()
        self.bag = Rosbag2McapWriter(bag_dir, fsync=False)
        self._bag_topics: dict[str, Any] = {}
        self.bag_skipped: dict[str, str] = {}
        self.node.create_subscription(JointState, "/joint_states", self._on_state, 100)
        self.node.create_subscription(String, "/sim_arm/events",
                                      lambda m: self._on_json(self.events, m), 100)
        self.node.create_subscription(String, "/learner/model",
                                      lambda m: self._on_json(self.model_announcements, m),
                                      latched_qos())
        self._discover_timer = self.node.create_timer(0.25, self._discover_topics)

    def close(self) -> None:
        """Stop spinning (no callback runs after it), then close the session bag."""
        self._discover_timer.cancel()
        super().close()
        with self._bag_lock:
            if not self.bag.closed:
                self.bag.close()

    # -- callbacks --------------------------------------------------------------------
    def _on_state(self, msg: Any) -> None:
        from gmmkvs_ros.ros.conversions import joint_state_to_arrays

        try:
            sample = joint_state_to_arrays(msg)
        except ValueError:
            return
        with self._cond:
            self.q = sample.positions
            self.v = sample.velocities if sample.velocities is not None else np.zeros(6)
            self.state_count += 1
            if self._capture is not None:
                self._capture.append((time.monotonic(), sample.positions))
            self._cond.notify_all()

    def _on_json(self, into: list[dict], msg: Any) -> None:
        """Append a std_msgs/String's JSON to ``into`` (sim_arm events, model announcements)."""
        try:
            value = json.loads(msg.data)
        except ValueError:
            return
        with self._cond:
            into.append(value)
            self._cond.notify_all()

    def _discover_topics(self) -> None:
        import importlib

        from gmmkvs_ros.data.bag_metadata import default_qos_profile
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._bag_topics or topic in self.bag_skipped or not types:
                continue
            msgtype = types[0]
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # only subscribers so far: nothing to record yet
            pkg, _, name = msgtype.split("/")
            try:
                cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
            except (ImportError, AttributeError) as err:
                self.bag_skipped[topic] = f"type {msgtype} not importable: {err}"
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for i in infos)
            qos = QoSProfile(
                depth=1000,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            offered = []
            for i in infos:
                prof = default_qos_profile("reliable" if i.qos_profile.reliability
                                           == ReliabilityPolicy.RELIABLE else "best_effort",
                                           depth=max(1, int(i.qos_profile.depth)))
                if i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                    prof["durability"] = "transient_local"
                offered.append(prof)
            try:
                with self._bag_lock:
                    self.bag.add_topic(topic, msgtype, offered)
            except ValueError as err:  # a type outside the Jazzy typestore
                self.bag_skipped[topic] = str(err)
                continue
            self._bag_topics[topic] = self.node.create_subscription(
                cls, topic, lambda data, t=topic: self._record(t, data), qos, raw=True)

    def _record(self, topic: str, data: bytes) -> None:
        now = time.time_ns()
        with self._bag_lock:
            if not self.bag.closed:
                self.bag.write_raw(topic, data, now)

    # -- waiting ----------------------------------------------------------------------
    def wait(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate()
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DemoFailed(f"timed out after {timeout:.0f} s waiting for {what}")
                self._cond.wait(min(remaining, 0.1))

    def wait_event(self, kind: str, start_index: int, timeout: float) -> dict:
        def found() -> dict | None:
            for ev in self.events[start_index:]:
                if ev.get("event") == kind:
                    return ev
            return None

        return self.wait(found, timeout, f"sim_arm event {kind!r}")

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        with self._cond:
            if self.q is None:
                raise DemoFailed("no /joint_states from sim_arm")
            return self.q.copy(), self.v.copy()

    def start_capture(self) -> None:
        with self._cond:
            self._capture = []

    def stop_capture(self) -> list[tuple[float, np.ndarray]]:
        with self._cond:
            out, self._capture = self._capture or [], None
        return out

    # -- services / parameters ----------------------------------------------------------
    def trigger_ok(self, name: str, timeout: float = 30.0, check: bool = True) -> tuple[Any, dict]:
        """Call a Trigger service: (response, its JSON fields); DemoFailed when it fails."""
        from gmmkvs_ros.ros.conversions import parse_trigger_message

        resp = self.trigger(name, timeout)
        if check and not resp.success:
            raise DemoFailed(f"{name} failed: {resp.message}")
        return resp, parse_trigger_message(resp.message)

    def set_ok(self, node: str, values: dict[str, Any]) -> None:
        """Set parameters of ``node``; DemoFailed with the node's reasons if it refuses."""
        results = self.set_parameters(node, values, timeout=10.0)
        bad = [f"{k}: {r.reason}" for k, r in zip(values, results) if not r.successful]
        if bad:
            raise DemoFailed(f"/{node} refused parameters: {'; '.join(bad)}")

    def check_alone(self, domain: int) -> None:
        """Fail if another graph shares the domain (its nodes would answer our calls)."""
        names = [n for n, _ns in self.node.get_node_names_and_namespaces()]
        twice = sorted({n for n in NODES if names.count(n) > 1})
        publishers = self.node.count_publishers("/joint_states")
        if twice or publishers > 1:
            raise DemoFailed(
                f"ROS_DOMAIN_ID={domain} is in use by another graph ({', '.join(twice) or 'nodes'} "
                f"running twice, {publishers} /joint_states publishers); choose a free domain "
                "with --domain-id or ROS_DOMAIN_ID")

    # -- moving the arm -------------------------------------------------------------
    def matched_publisher(self, msg_type: Any, topic: str) -> Any:
        """A reliable publisher on ``topic`` once a subscriber has matched it."""
        pub = self.publisher(msg_type, topic, 10)
        self.wait_for_subscribers(pub, 1, 10.0)
        return pub

    def wait_at_rest(self, q_goal: np.ndarray | None, tol: float, timeout: float, what: str) -> None:
        def at_rest() -> bool:
            if self.q is None:
                return False
            still = float(np.max(np.abs(self.v))) < 1e-4
            near = q_goal is None or float(np.max(np.abs(self.q - q_goal))) < tol
            return still and near

        self.wait(at_rest, timeout, what)


def move_to(session: Session, pub: Any, q_goal: np.ndarray, limits: Any, skill: Any) -> float:
    """Jog the arm to ``q_goal`` with a validated straight joint-space trajectory; returns s.

    The jog passes the same gates as a generated motion: limits, start state and timing
    (:func:`validate_joint_trajectory`), then the skill's workspace and self-collision
    check with the default settings (the generator's defaults in the demo).
    """
    from gmmkvs_ros.ros.conversions import trajectory_to_msg
    from gmmkvs_ros.robot.timing import time_parameterize
    from gmmkvs_ros.robot.gate import validate_joint_trajectory

    q_now, v_now = session.state()
    if float(np.max(np.abs(q_goal - q_now))) < 1e-4:
        return 0.0
    path = q_now + np.linspace(0.0, 1.0, 50)[:, None] * (q_goal - q_now)[None, :]
    traj = time_parameterize(path, limits, velocity_scaling=0.6, acceleration_scaling=0.6,
                             waypoint_period=0.02)
    report = validate_joint_trajectory(traj, limits, q_now, current_velocities=v_now,
                                       velocity_scaling=0.6, acceleration_scaling=0.6)
    if not report.ok:
        raise DemoFailed("move to the start pose rejected: " + "; ".join(report.reasons))
    ws = skill.check_workspace(traj, q_now, v_now)
    if not ws.ok:
        raise DemoFailed("move to the start pose rejected by the workspace check: "
                         + "; ".join(ws.reasons))
    t0 = time.monotonic()
    n_events = len(session.events)
    pub.publish(trajectory_to_msg(traj))
    session.wait_event("finished", n_events, traj.duration + 10.0)
    session.wait_at_rest(q_goal, 1e-3, 5.0, "the arm to reach the start pose")
    return time.monotonic() - t0
