"""``gmmkvs demo --out DIR``: the whole loop on a simulated AUBO-C5, over a real ROS 2 graph.

Steps (each timed; any failure ends the run with a non-zero exit status):

1. start ``sim_arm``, ``recorder``, ``learner`` and ``generator`` as child processes on
   loopback DDS (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID``),
   with a session params file derived from ``config/gmmkvs.yaml``;
2. record a bag of the whole session (every topic, raw CDR) with
   :class:`gmmkvs_ros.data.bag_writer.Rosbag2McapWriter`;
3. play each sample demonstration (``msg_samples/demos``) through the simulated arm's
   hand-guided mode while the recorder records it (``~/start`` / ``~/stop``);
4. hold out some demonstrations, set the learner's ``bag_paths`` to the others and call
   ``~/train``;
5. for each held-out demonstration: move the arm to its start pose (a validated
   trajectory, as an operator jogging the arm), call ``~/generate``, let the simulated arm
   execute, and compare the executed tool path with the held-out demonstration;
6. print k, the per-trajectory errors and the final distances to the target; write
   ``results.json``, the plots and the session bag; always stop the processes
   (also on Ctrl-C / SIGTERM).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from gmmkvs_ros.errors import CliError

NAME = "demo"
HELP = (
    "Run the whole loop on a simulated AUBO-C5 (sim_arm, recorder, learner, generator on "
    "loopback DDS): record the sample demonstrations, train, generate from held-out starts"
)

NODES = ("sim_arm", "recorder", "learner", "generator")
_SERVICES = ("/sim_arm/hand_guide", "/recorder/start", "/recorder/stop", "/learner/train",
             "/generator/generate", "/generator/stop")


class DemoFailed(CliError, RuntimeError):
    """A step of the demo failed; the message says which and why."""


class _Interrupted(Exception):
    """SIGTERM/SIGINT while the demo runs (teardown still happens)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path,
                        help="output folder (demos/, model/, plots/, session bag, logs/, results.json)")
    parser.add_argument("--demos", type=Path, default=None,
                        help="folder of demonstration bags (default: the package's msg_samples/demos)")
    parser.add_argument("--limit", type=int, default=0,
                        help="use only the first N demonstrations (0: all)")
    parser.add_argument("--holdout", default="3,6,9",
                        help="1-based indices of the demonstrations held out of training and "
                             "generated from (default 3,6,9)")
    parser.add_argument("--space", choices=("cartesian", "joint"), default="cartesian",
                        help="learning space of the skill (default cartesian)")
    parser.add_argument("--k-method", default="kvs", choices=("kvs", "elbow", "bic"),
                        help="k selection (default kvs)")
    parser.add_argument("--guide-speed", type=float, default=2.0,
                        help="playback speed factor of the hand-guided demonstrations (default "
                             "2.0: the 9 samples hold 62 s of motion; the path shapes do not change)")
    parser.add_argument("--velocity-scaling", type=float, default=0.5,
                        help="generator velocity_scaling in (0, 1] (default 0.5)")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 37)")
    parser.add_argument("--timeout", type=float, default=240.0,
                        help="give up after this many seconds in all (default 240; the run takes "
                             "about 80-100 s on 2 cores)")


# --------------------------------------------------------------------------------------
# Geometry helpers (no ROS)
# --------------------------------------------------------------------------------------
def resample_by_arc_length(points: np.ndarray, n: int = 200) -> np.ndarray:
    """Resample a path (m, 3) at ``n`` points equally spaced along its length.

    Generated and demonstrated motions have different speed profiles, so they are
    compared as paths: point i of each is at the same fraction of its own length.
    """
    from gmmkvs_ros.experiments.metrics import resample_arc_length

    return resample_arc_length(points, n)


def compare_paths(reference: np.ndarray, executed: np.ndarray, target: np.ndarray,
                  n: int = 200) -> dict[str, float]:
    """MAE / RMSE / overall (mm) between two tool paths resampled by arc length, and the
    distance (mm) of the executed end point to ``target``."""
    from gmmkvs_ros.experiments.metrics import evaluate

    ref = resample_by_arc_length(reference, n)
    exe = resample_by_arc_length(executed, n)
    scores = evaluate(ref, exe, target=np.asarray(target, float))
    return {key: float(value) * 1000.0 for key, value in scores.items()}


# --------------------------------------------------------------------------------------
# The orchestrating node (own rclpy Context, spun in a thread)
# --------------------------------------------------------------------------------------
class _Session:
    """Client side of the demo: service calls, state tracking and the session bag."""

    def __init__(self, domain_id: int, bag_dir: Path) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("gmmkvs_demo", context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.context)
        self.executor.add_node(self.node)
        self._cond = threading.Condition()
        self.q: np.ndarray | None = None
        self.v: np.ndarray | None = None
        self.state_count = 0
        self._capture: list[tuple[float, np.ndarray]] | None = None
        self.events: list[dict] = []
        self.model_announcements: list[dict] = []
        self._clients: dict[str, Any] = {}
        self.node.create_subscription(JointState, "/joint_states", self._on_state, 100)
        self.node.create_subscription(String, "/sim_arm/events", self._on_event, 100)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, "/learner/model", self._on_model, latched)
        # Session bag: every topic in the graph, raw CDR, subscribed as topics appear.
        self._bag_lock = threading.Lock()
        self.bag = Rosbag2McapWriter(bag_dir, fsync=False)
        self._bag_topics: dict[str, Any] = {}
        self.bag_skipped: dict[str, str] = {}
        self._discover_timer = self.node.create_timer(0.25, self._discover_topics)
        self._thread = threading.Thread(target=self._spin, name="gmmkvs-demo-spin", daemon=True)
        self._thread.start()

    # -- spinning / shutdown ---------------------------------------------------------
    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        import rclpy

        self._discover_timer.cancel()
        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=10.0)
        with self._bag_lock:
            if not self.bag.closed:
                self.bag.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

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

    def _on_event(self, msg: Any) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        with self._cond:
            self.events.append(event)
            self._cond.notify_all()

    def _on_model(self, msg: Any) -> None:
        try:
            info = json.loads(msg.data)
        except ValueError:
            return
        with self._cond:
            self.model_announcements.append(info)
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
    def _client(self, srv_type: Any, name: str, timeout: float) -> Any:
        cli = self._clients.get(name)
        if cli is None:
            cli = self.node.create_client(srv_type, name)
            self._clients[name] = cli
        if not cli.wait_for_service(timeout_sec=timeout):
            raise DemoFailed(f"service {name} not available after {timeout:.0f} s")
        return cli

    def call(self, srv_type: Any, name: str, request: Any, timeout: float) -> Any:
        cli = self._client(srv_type, name, timeout=10.0)
        done = threading.Event()
        future = cli.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            cli.remove_pending_request(future)
            raise DemoFailed(f"service {name} did not answer within {timeout:.0f} s")
        return future.result()

    def trigger(self, name: str, timeout: float = 30.0, check: bool = True) -> tuple[Any, dict]:
        from std_srvs.srv import Trigger

        from gmmkvs_ros.ros.conversions import parse_trigger_message

        resp = self.call(Trigger, name, Trigger.Request(), timeout)
        if check and not resp.success:
            raise DemoFailed(f"{name} failed: {resp.message}")
        return resp, parse_trigger_message(resp.message)

    def set_parameters(self, node: str, values: dict[str, Any]) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        results = self.call(SetParameters, f"/{node}/set_parameters", req, 10.0).results
        bad = [f"{k}: {r.reason}" for k, r in zip(values, results) if not r.successful]
        if bad:
            raise DemoFailed(f"/{node} refused parameters: {'; '.join(bad)}")

    def wait_services(self, names: Sequence[str], timeout: float) -> None:
        from std_srvs.srv import Trigger

        deadline = time.monotonic() + timeout
        for name in names:
            self._client(Trigger, name, max(1.0, deadline - time.monotonic()))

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
    def publisher(self, msg_type: Any, topic: str) -> Any:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        pub = self.node.create_publisher(msg_type, topic, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.wait(lambda: pub.get_subscription_count() > 0, 10.0, f"a subscriber on {topic}")
        return pub

    def wait_at_rest(self, q_goal: np.ndarray | None, tol: float, timeout: float, what: str) -> None:
        def at_rest() -> bool:
            if self.q is None:
                return False
            still = float(np.max(np.abs(self.v))) < 1e-4
            near = q_goal is None or float(np.max(np.abs(self.q - q_goal))) < tol
            return still and near

        self.wait(at_rest, timeout, what)


def _move_to(session: _Session, pub: Any, q_goal: np.ndarray, limits: Any) -> float:
    """Jog the arm to ``q_goal`` with a validated straight joint-space trajectory; returns s."""
    from gmmkvs_ros.ros.conversions import trajectory_to_msg
    from gmmkvs_ros.robot.timing import time_parameterize, validate_joint_trajectory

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
    t0 = time.monotonic()
    n_events = len(session.events)
    pub.publish(trajectory_to_msg(traj))
    session.wait_event("finished", n_events, traj.duration + 10.0)
    session.wait_at_rest(q_goal, 1e-3, 5.0, "the arm to reach the start pose")
    return time.monotonic() - t0


# --------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------
def _execution_mode() -> tuple[str, str]:
    """("action" | "topic", what to tell the user): the action whenever control_msgs imports."""
    from gmmkvs_ros.ros.nodes._execution import import_follow_joint_trajectory

    action, why = import_follow_joint_trajectory()
    if action is not None:
        return "action", ("the generator executes through FollowJointTrajectory "
                          "(sim_arm serves it as joint_trajectory_controller does)")
    return "topic", (f"control_msgs is not importable ({why}): the generator runs with "
                     "execution: topic (no results, no cancel); `make demo` builds the "
                     "interface first, a robot has ros-jazzy-control-msgs")


def _session_params(out: Path, args: argparse.Namespace) -> Path:
    import yaml

    from gmmkvs_ros.data.paths import config_path

    base = yaml.safe_load(config_path("gmmkvs.yaml").read_text())
    model = out / "model" / "skill.json"

    def section(node: str) -> dict:
        return base.setdefault(node, {}).setdefault("ros__parameters", {})

    section("recorder").update({"demo_dir": str(out / "demos")})
    section("sim_arm").update({"hand_guided_speed": float(args.guide_speed),
                               "hand_guided_hold_before": 0.5, "hand_guided_hold_after": 0.3})
    section("learner").update({"demo_dir": str(out / "demos"), "model_path": str(model),
                               "plot_dir": str(out / "plots"), "space": args.space,
                               "k_method": args.k_method})
    section("generator").update({"model_path": str(model),
                                 "velocity_scaling": float(args.velocity_scaling),
                                 "execution": _execution_mode()[0]})
    path = out / "params.yaml"
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(base, sort_keys=False))
    os.replace(tmp, path)
    return path


class _Processes:
    """The four node processes; always torn down (SIGTERM, then SIGKILL)."""

    def __init__(self, params: Path, log_dir: Path, env: dict[str, str]) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.exit_codes: dict[str, int | None] = {}
        log_dir.mkdir(parents=True, exist_ok=True)
        for node in NODES:
            log = log_dir / f"{node}.log"
            self.logs[node] = log
            with open(log, "wb") as fh:
                # Own session: a Ctrl-C in the terminal reaches only the demo, which then
                # stops the nodes in order and checks their exit status.
                self.procs[node] = subprocess.Popen(
                    [sys.executable, "-m", f"gmmkvs_ros.ros.nodes.{node}", "--ros-args",
                     "--params-file", str(params)],
                    stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True)

    def check_alive(self) -> None:
        for node, proc in self.procs.items():
            if proc.poll() is not None:
                tail = self.logs[node].read_text(errors="replace")[-2000:]
                raise DemoFailed(f"{node} exited with status {proc.returncode}:\n{tail}")

    def stop(self, timeout: float = 15.0) -> dict[str, int | None]:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        killed = False
        for node, proc in self.procs.items():
            try:
                self.exit_codes[node] = proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
                self.exit_codes[node] = None  # did not stop on SIGTERM
                killed = True
        if killed:  # SIGKILL leaves Fast DDS shared-memory files behind
            tool = Path(sys.executable).parent / "fastdds"
            if tool.exists():
                subprocess.run([str(tool), "shm", "clean"], capture_output=True, timeout=30,
                               check=False)
        return self.exit_codes


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------
class _Clock:
    def __init__(self, budget: float) -> None:
        self.t0 = time.monotonic()
        self.budget = budget
        self.steps: dict[str, float] = {}

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def left(self) -> float:
        left = self.budget - self.elapsed()
        if left <= 0:
            raise DemoFailed(f"the demo took longer than --timeout {self.budget:.0f} s")
        return left

    def log(self, text: str) -> None:
        print(f"[{self.elapsed():6.1f} s] {text}", flush=True)


_MARKER = ".gmmkvs_demo"


def _prepare_out(out: Path) -> None:
    """Create ``out``, or empty a folder an earlier ``gmmkvs demo`` made (never anything else).

    Bags are never overwritten, so a second run into the same folder replaces the first
    run's outputs. A non-empty folder without the marker file is refused.
    """
    import shutil

    if out.exists() and any(out.iterdir()):
        if not (out / _MARKER).is_file():
            raise DemoFailed(f"--out {out} is not empty and was not written by gmmkvs demo; "
                             "choose a new or empty folder")
        for child in out.iterdir():
            if child.name == _MARKER:
                continue
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    out.mkdir(parents=True, exist_ok=True)
    (out / _MARKER).write_text("written by `gmmkvs demo`; rerunning it replaces this folder's content\n")


def _sample_bags(args: argparse.Namespace) -> list[Path]:
    from gmmkvs_ros.data.demos import find_bags
    from gmmkvs_ros.data.paths import samples_dir

    folder = args.demos if args.demos is not None else samples_dir() / "demos"
    bags = sorted(find_bags(folder)) if Path(folder).exists() else []
    if args.limit > 0:
        bags = bags[: args.limit]
    if len(bags) < 2:
        raise DemoFailed(f"need at least 2 demonstration bags in {folder}, found {len(bags)}; "
                         "run `gmmkvs make-samples` or pass --demos")
    return bags


def _holdout(spec: str, n: int) -> list[int]:
    try:
        idx = sorted({int(x) for x in spec.split(",") if x.strip()})
    except ValueError:
        raise DemoFailed(f"--holdout {spec!r}: give 1-based indices like 3,6,9") from None
    idx = [i for i in idx if 1 <= i <= n]
    if not idx or len(idx) >= n:
        raise DemoFailed(f"--holdout {spec!r} leaves no training or no test demonstration "
                         f"among {n}; give 1-based indices below {n}")
    return [i - 1 for i in idx]


def _tool_positions(skill: Any, Q: np.ndarray) -> np.ndarray:
    return skill.space_.tool_positions(Q)


def _target_position(skill: Any) -> np.ndarray:
    return skill.space_.model_to_tool(np.asarray(skill.model_.target_, dtype=float)[None])[0]


def run(args: argparse.Namespace) -> int:
    """Run the demo; 0 when every step succeeded."""
    out: Path = args.out.expanduser().resolve()
    try:
        _prepare_out(out)
    except DemoFailed as err:
        print(f"gmmkvs demo: {err}", file=sys.stderr)
        return 2
    domain = args.domain_id if args.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "37"))
    if not 0 <= domain <= 101:
        print(f"gmmkvs demo: --domain-id {domain} must be in 0..101", file=sys.stderr)
        return 2
    # Loopback only, for this process and every child.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    env = dict(os.environ, PYTHONUNBUFFERED="1", MPLBACKEND="Agg")

    def _on_signal(signum: int, _frame: Any) -> None:
        raise _Interrupted(signal.Signals(signum).name)

    old_handlers = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    clock = _Clock(args.timeout)
    results: dict[str, Any] = {"out": str(out), "domain_id": domain, "ok": False}
    procs: _Processes | None = None
    session: _Session | None = None
    status = 1
    try:
        bags = _sample_bags(args)
        held = _holdout(args.holdout, len(bags))
        session_bag = out / f"session_{time.strftime('%Y%m%d_%H%M%S')}"
        params = _session_params(out, args)
        results["execution"], note = _execution_mode()
        clock.log(note)
        clock.log(f"starting {', '.join(NODES)} on ROS_DOMAIN_ID={domain} (loopback only)")
        procs = _Processes(params, out / "logs", env)
        results["pids"] = {n: p.pid for n, p in procs.procs.items()}
        session = _Session(domain, session_bag)
        session.wait_services(_SERVICES, timeout=min(60.0, clock.left()))
        session.wait(lambda: session.q is not None, 10.0, "/joint_states from sim_arm")
        procs.check_alive()
        session.check_alone(domain)
        clock.steps["startup"] = clock.elapsed()
        clock.log("all nodes up")
        results.update(_run_steps(session, procs, clock, bags, held, out, args))
        results["ok"] = True
        status = 0
    except DemoFailed as err:
        results["error"] = str(err)
        print(f"gmmkvs demo: FAILED: {err}", file=sys.stderr, flush=True)
    except _Interrupted as err:
        results["error"] = f"interrupted ({err})"
        print(f"gmmkvs demo: interrupted ({err}); stopping the nodes", file=sys.stderr, flush=True)
        status = 130
    except Exception as err:  # report any other failure too, after the teardown below
        results["error"] = f"{type(err).__name__}: {err}"
        print(f"gmmkvs demo: FAILED: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not skip teardown
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            if session is not None:
                session.close()
                results["session_bag"] = {"path": str(session.bag.bag_dir),
                                          "messages": session.bag.message_count,
                                          "topics": sorted(session._bag_topics),
                                          "skipped": session.bag_skipped}
            if procs is not None:
                codes = procs.stop()
                results["exit_codes"] = codes
                bad = {n: c for n, c in codes.items() if c != 0}
                if bad and status == 0:
                    status = 1
                    results["ok"] = False
                    results["error"] = f"nodes did not exit 0 on SIGTERM: {bad}"
                    print(f"gmmkvs demo: FAILED: nodes did not exit 0 on SIGTERM: {bad}",
                          file=sys.stderr)
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
        results["wall_time"] = clock.elapsed()
        results["step_times"] = clock.steps
        _write_json(out / "results.json", results)
    if status == 0:
        clock.log(f"done in {clock.elapsed():.1f} s; results in {out / 'results.json'}; "
                  f"session bag {results['session_bag']['path']} "
                  f"({results['session_bag']['messages']} messages)")
    return status


def _run_steps(session: _Session, procs: _Processes, clock: _Clock, bags: list[Path],
               held: list[int], out: Path, args: argparse.Namespace) -> dict[str, Any]:
    from sensor_msgs.msg import JointState  # noqa: F401  (keeps the import cost up front)
    from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg

    from gmmkvs_ros.data.demos import preprocess, read_demonstration
    from gmmkvs_ros.robot.skill import MotionSkill
    from gmmkvs_ros.robot.timing import load_joint_limits

    res: dict[str, Any] = {}
    # 1. record every demonstration through the hand-guided simulated arm
    recorded: list[dict] = []
    t_rec = time.monotonic()
    for i, bag in enumerate(bags):
        name = f"demo_{i + 1:02d}"
        session.set_parameters("sim_arm", {"hand_guided_bag": str(bag)})
        session.set_parameters("recorder", {"demo_name": name})
        n_events = len(session.events)
        _, guide = session.trigger("/sim_arm/hand_guide", timeout=10.0)
        # the arm is placed at the first pose during the call; record from a state after it
        count = session.state_count
        session.wait(lambda: session.state_count > count + 2, 5.0, "joint states after placing")
        session.trigger("/recorder/start", timeout=10.0)
        session.wait_event("hand_guide_done", n_events,
                           timeout=min(float(guide.get("duration", 60.0)) + 10.0, clock.left()))
        _, info = session.trigger("/recorder/stop", timeout=20.0)
        path = info.get("path") or str(out / "demos" / name)
        recorded.append({"name": name, "source": str(bag), "path": path,
                         "duration": info.get("duration"), "messages": info.get("count"),
                         "drops": info.get("drops")})
        clock.log(f"recorded {name} from {bag.name}: {_fmt(info.get('duration'))} s, "
                  f"{recorded[-1]['messages']} messages, {info.get('drops')} missing "
                  "(nominal stamp periods spanned minus intervals received)")
        procs.check_alive()
    clock.steps["record"] = time.monotonic() - t_rec
    res["recorded"] = recorded

    # 2. train on the demonstrations not held out
    train_paths = [r["path"] for j, r in enumerate(recorded) if j not in held]
    session.set_parameters("learner", {"bag_paths": train_paths})
    n_models = len(session.model_announcements)
    t0 = time.monotonic()
    _, summary = session.trigger("/learner/train", timeout=min(60.0, clock.left()))
    res["train_round_trip"] = time.monotonic() - t0
    clock.steps["train"] = res["train_round_trip"]
    announced = session.wait(lambda: len(session.model_announcements) > n_models
                             and session.model_announcements[-1], 10.0, "the ~/model announcement")
    res["training"] = summary
    res["announcement"] = announced
    k = summary.get("k")
    clock.log(f"trained: k = {k} ({summary.get('method')}, theta {_fmt(summary.get('theta'))}) from "
              f"{summary.get('n_demos')} demonstrations, {summary.get('n_points')} points, "
              f"{summary.get('training_time', float('nan')):.2f} s")
    skill = MotionSkill.load(summary.get("model_path") or announced["model_path"])
    target = _target_position(skill)

    # 3. generate from each held-out start, execute, compare
    limits = load_joint_limits()
    from gmmkvs_ros.experiments.metrics import nearest_demo_floor, peak_error

    # the data's floor: the nearest TRAINING demonstration moved to the held-out start
    train_xyz = [_tool_positions(skill, preprocess(read_demonstration(recorded[i]["path"]))[0].positions)
                 for i in range(len(recorded)) if i not in held]
    pub = session.publisher(JointTrajectoryMsg, "/joint_trajectory_controller/joint_trajectory")
    trials = []
    t_gen = time.monotonic()
    for j in held:
        rec = recorded[j]
        raw = read_demonstration(rec["path"])
        demo, _ = preprocess(raw)
        q_start = np.asarray(raw.positions[0], float)  # where the person started (at rest)
        demo_xyz = _tool_positions(skill, demo.positions)
        move_time = _move_to(session, pub, q_start, limits)
        # wait until the generator's view of the state is fresh and at rest
        session.wait_at_rest(q_start, 1e-3, 5.0, "the arm at rest at the start pose")
        # The generator has its own subscription: give it the same at-rest states too.
        count = session.state_count
        session.wait(lambda: session.state_count > count + 10, 5.0, "joint states at rest")
        n_events = len(session.events)
        session.start_capture()
        t0 = time.monotonic()
        deadline = t0 + 5.0
        while True:
            resp, gen = session.trigger("/generator/generate", timeout=30.0, check=False)
            if resp.success:
                break
            # it may still hold an older state from the end of the jog; anything else fails
            if "the arm is moving" not in resp.message or time.monotonic() > deadline:
                raise DemoFailed(f"/generator/generate failed: {resp.message}")
            count = session.state_count
            session.wait(lambda: session.state_count > count + 5, 5.0, "joint states")
        gen_time = time.monotonic() - t0
        session.wait_event("accepted", n_events, 10.0)
        done = session.wait_event("finished", n_events, float(gen.get("duration", 30.0)) + 10.0)
        # events and joint states travel on different topics: capture until the states
        # show the final pose too
        q_final = np.asarray(done.get("positions", session.state()[0]), float)
        session.wait_at_rest(q_final, 1e-6, 5.0, "joint states at the end of the motion")
        captured = session.stop_capture()
        executed_q = np.array([q for _, q in captured])
        executed_xyz = _tool_positions(skill, executed_q)
        errors = compare_paths(demo_xyz, executed_xyz, target)
        floor_shift = nearest_demo_floor(demo_xyz, train_xyz)[0] * 1000.0 if train_xyz else None
        floor_fade = (nearest_demo_floor(demo_xyz, train_xyz, adapt="fade")[0] * 1000.0
                      if train_xyz else None)
        trial = {
            "held_out": rec["name"], "source": rec["source"], "start": q_start.tolist(),
            "move_to_start_s": move_time, "generate_round_trip_s": gen_time,
            "duration_s": gen.get("duration"), "points": gen.get("points"),
            "predicted_final_distance_mm": 1000.0 * float(gen.get("final_distance", float("nan")))
            if args.space == "cartesian" else None,
            "mae_mm": errors["mae"], "rmse_mm": errors["rmse"], "overall_mm": errors["overall"],
            "final_distance_to_target_mm": errors["final_distance"],
            "floor_shift_mm": floor_shift, "floor_fade_mm": floor_fade,
            "lift_error_mm": peak_error(demo_xyz, executed_xyz) * 1000.0,
            "executed_xyz": executed_xyz[:: max(1, len(executed_xyz) // 200)].tolist(),
            "demo_xyz": demo_xyz[:: max(1, len(demo_xyz) // 200)].tolist(),
        }
        trials.append(trial)
        clock.log(f"{rec['name']} held out: generated {gen.get('duration', float('nan')):.2f} s, "
                  f"{gen.get('points')} points; executed vs demonstration MAE {errors['mae']:.1f} mm, "
                  f"RMSE {errors['rmse']:.1f} mm (floor {_fmt(floor_shift)} / {_fmt(floor_fade)} "
                  f"mm); final distance to target {errors['final_distance']:.2f} mm")
        procs.check_alive()
    clock.steps["generate_and_execute"] = time.monotonic() - t_gen
    res["trials"] = trials
    res["k"] = k
    res["target_xyz"] = target.tolist()
    plots = list(summary.get("plots") or [])
    plot = _plot_trials(out / "plots" / "held_out_trials.png", trials, recorded, held, target)
    if plot:
        plots.append(plot)
    res["plots"] = plots
    _print_table(k, summary, trials)
    return res


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, (int, float)) else str(value)


def _print_table(k: Any, summary: dict, trials: list[dict]) -> None:
    print()
    print(f"k = {k} (method {summary.get('method')}, theta {_fmt(summary.get('theta'))}), "
          f"trained on {summary.get('n_demos')} demonstrations / {summary.get('n_points')} points")
    print(f"{'held-out':<10} {'MAE mm':>8} {'RMSE mm':>8} {'overall':>8} {'floor':>7} "
          f"{'fade fl.':>8} {'lift mm':>8} {'final mm':>9} {'pred. mm':>9} {'dur. s':>7} {'points':>7}")

    def num(v: Any, w: int, nd: int) -> str:
        return f"{v:{w}.{nd}f}" if isinstance(v, (int, float)) else "n/a".rjust(w)

    for t in trials:
        pred = t["predicted_final_distance_mm"]
        print(f"{t['held_out']:<10} {t['mae_mm']:8.2f} {t['rmse_mm']:8.2f} {t['overall_mm']:8.2f} "
              f"{num(t.get('floor_shift_mm'), 7, 2)} {num(t.get('floor_fade_mm'), 8, 2)} "
              f"{num(t.get('lift_error_mm'), 8, 2)} {t['final_distance_to_target_mm']:9.3f} "
              f"{num(pred, 9, 3)} {float(t['duration_s'] or float('nan')):7.2f} {t['points']!s:>7}")
    if trials:
        keys = ("mae_mm", "rmse_mm", "overall_mm", "floor_shift_mm", "floor_fade_mm",
                "lift_error_mm", "final_distance_to_target_mm")
        mean = {key: (float(np.mean([t[key] for t in trials]))
                      if all(isinstance(t.get(key), (int, float)) for t in trials) else None)
                for key in keys}
        print(f"{'mean':<10} {mean['mae_mm']:8.2f} {mean['rmse_mm']:8.2f} {mean['overall_mm']:8.2f} "
              f"{num(mean['floor_shift_mm'], 7, 2)} {num(mean['floor_fade_mm'], 8, 2)} "
              f"{num(mean['lift_error_mm'], 8, 2)} {mean['final_distance_to_target_mm']:9.3f}")
    print("(errors: executed tool path vs the held-out demonstration, both resampled by arc "
          "length; floor: the nearest training demonstration moved to the held-out start, "
          "translated / its offset faded out along its length; lift: peak-height error; "
          "final: executed end point to the model's target)")
    print(flush=True)


def _plot_trials(path: Path, trials: list[dict], recorded: list[dict], held: list[int],
                 target: np.ndarray) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for t, color in zip(trials, ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")):
        d = np.asarray(t["demo_xyz"])
        e = np.asarray(t["executed_xyz"])
        for ax, (a, b) in zip(axes, ((0, 1), (0, 2))):
            ax.plot(d[:, a], d[:, b], "--", color=color, lw=1, label=f"{t['held_out']} demonstrated")
            ax.plot(e[:, a], e[:, b], "-", color=color, lw=2, label=f"{t['held_out']} generated")
    for ax, (a, b), lab in zip(axes, ((0, 1), (0, 2)), (("x", "y"), ("x", "z"))):
        ax.plot(target[a], target[b], "k*", ms=12, label="target")
        ax.set_xlabel(f"{lab[0]} [m]")
        ax.set_ylabel(f"{lab[1]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_title("top view")
    axes[1].set_title("side view")
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle("held-out starts: executed GMM-KVS trajectories (solid) vs demonstrations (dashed)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return str(path)


def _write_json(path: Path, data: dict) -> None:
    def default(o: Any) -> Any:
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        return str(o)

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=default))
    os.replace(tmp, path)
