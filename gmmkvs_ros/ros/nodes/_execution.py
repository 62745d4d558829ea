"""How the generator's trajectories reach the controller: FollowJointTrajectory or the topic.

joint_trajectory_controller (JTC) takes trajectories two ways. Its topic gives no answer at
all; its action ``control_msgs/action/FollowJointTrajectory`` says whether a goal was
accepted, sends feedback, and ends each goal with a result: succeeded, aborted (path or
goal tolerance), canceled, or aborted because a newer goal preempted it. MoveIt and every
executor use the action. :class:`ControllerExecution` is the client side for the generator:

* ``execution: action`` (default): :meth:`ControllerExecution.send` makes a goal carrying
  ``goal_time_tolerance`` and, for every joint, the path and goal tolerances of the
  parameters; it waits ``server_timeout`` for the server, then for the accept/reject
  answer, and raises :class:`ExecutionError` with the reason unless accepted.
  :meth:`~ControllerExecution.wait_result` blocks until the motion ends;
  :meth:`~ControllerExecution.cancel` cancels the active goal (JTC then holds).
* ``execution: topic``: publishes on ``trajectory_topic`` (reliable), refusing when nobody
  subscribes within ``server_timeout``, since a message nobody receives would be reported
  as sent.

Every goal's life goes to the latched ``~/execution`` topic (std_msgs/String, JSON with
``goal_id``, ``purpose`` (motion, or stop for a ``~/stop`` braking goal), ``state`` (executing, succeeded, aborted, canceled, preempted, sent),
``error_code``, ``error_string``, ``reason``, ``duration``, ``final_joint_error``), to the
log, and to /diagnostics (through :meth:`~ControllerExecution.diagnostic_values` and the
``on_outcome`` callback).

The node exits at start-up (:class:`~gmmkvs_ros.ros.params.ParameterError`) when
``execution: action`` is set and control_msgs is not importable, naming the fix.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from action_msgs.msg import GoalStatus
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg

from gmmkvs_ros.ros.conversions import duration_from_seconds, seconds_from_duration, uuid_text
from gmmkvs_ros.ros.params import ParameterBinding, ParameterError, ParamSpec, settings_from
from gmmkvs_ros.errors import RosError

__all__ = ["EXECUTION_PARAMS", "ControllerExecution", "ExecutionError", "ExecutionSettings",
           "Outcome", "classify_result", "headline", "import_follow_joint_trajectory", "make_goal"]

DEFAULT_ACTION = "/joint_trajectory_controller/follow_joint_trajectory"
#: Seconds wait_result waits beyond the planned duration and goal_time_tolerance.
RESULT_MARGIN = 10.0

_SUCCEEDED, _CANCELED, _ABORTED = (GoalStatus.STATUS_SUCCEEDED, GoalStatus.STATUS_CANCELED,
                                   GoalStatus.STATUS_ABORTED)
# control_msgs/FollowJointTrajectory.Result error codes (here too when control_msgs is absent).
_INVALID_GOAL, _PATH_TOLERANCE, _GOAL_TOLERANCE = -1, -4, -5


class ExecutionError(RosError, RuntimeError):
    """A trajectory did not reach the controller (no server, rejected, no subscriber)."""


def _tolerance_check(name: str):
    return lambda v: None if v == -1.0 or v >= 0.0 else (
        f"{name}={v!r}: give a tolerance > 0 (rad), 0 for the controller's default or -1 for no check")


EXECUTION_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("execution", "action",
              "How trajectories reach the controller: action (FollowJointTrajectory, with "
              "results and cancel) or topic (trajectory_topic, fire and forget)",
              choices=("action", "topic"), read_only=True),
    ParamSpec("action_name", DEFAULT_ACTION,
              "control_msgs/action/FollowJointTrajectory server of the controller",
              read_only=True,
              check=lambda v: None if v.startswith("/") else f"action_name={v!r} must start with /"),
    ParamSpec("server_timeout", 2.0,
              "Seconds to wait for the action server (execution: topic: for a subscriber), and then "
              "for its accept/reject answer",
              min=0.01, max=60.0),
    ParamSpec("goal_time_tolerance", 0.5,
              "Seconds after the last point the arm may take to get within goal_tolerance; "
              "0 = no limit (JTC's meaning)", min=0.0, max=60.0),
    ParamSpec("path_tolerance", 0.1,
              "rad, every joint: the controller aborts the goal when tracking is worse while "
              "moving; 0 = the controller's default, -1 = no check",
              min=-1.0, max=3.2, check=_tolerance_check("path_tolerance")),
    ParamSpec("goal_tolerance", 0.01,
              "rad, every joint: distance to the last point the goal must reach; "
              "0 = the controller's default, -1 = no check",
              min=-1.0, max=3.2, check=_tolerance_check("goal_tolerance")),
    ParamSpec("wait_for_result", False,
              "true: ~/generate answers after the motion ends, with its result; false: once "
              "the goal is accepted"),
)


@settings_from(EXECUTION_PARAMS)
class ExecutionSettings:
    """Validated execution parameters (fields and defaults: :data:`EXECUTION_PARAMS`)."""


def import_follow_joint_trajectory() -> tuple[Any, str]:
    """control_msgs' FollowJointTrajectory action type, or (None, why it cannot be imported)."""
    try:
        from control_msgs.action import FollowJointTrajectory
    except ImportError as err:
        return None, str(err)
    return FollowJointTrajectory, ""


def make_goal(action_type: Any, msg: JointTrajectoryMsg, settings: ExecutionSettings) -> Any:
    """The FollowJointTrajectory goal for ``msg`` with the tolerances of ``settings``.

    Every joint of the trajectory gets ``path_tolerance`` and ``goal_tolerance`` as its
    position tolerance (velocity and acceleration 0: the controller's defaults).
    """
    from control_msgs.msg import JointTolerance

    goal = action_type.Goal()
    goal.trajectory = msg
    goal.path_tolerance = [JointTolerance(name=n, position=float(settings.path_tolerance))
                           for n in msg.joint_names]
    goal.goal_tolerance = [JointTolerance(name=n, position=float(settings.goal_tolerance))
                           for n in msg.joint_names]
    goal.goal_time_tolerance = duration_from_seconds(settings.goal_time_tolerance)
    return goal


def classify_result(status: int, error_code: int, error_string: str, superseded: bool) -> tuple[str, str]:
    """(state, reason) of a finished goal.

    ``superseded``: a newer goal was sent after this one. JTC aborts the old goal with
    INVALID_GOAL and "Current goal preempted by new incoming action." when it accepts a
    newer one: that is a preemption, not a failure of the motion.
    """
    if status == _SUCCEEDED:
        return "succeeded", ""
    if status == _CANCELED:
        return "canceled", "canceled by the client"
    if status == _ABORTED:
        if error_code == _PATH_TOLERANCE:
            return "aborted", "path tolerance violated"
        if error_code == _GOAL_TOLERANCE:
            return "aborted", "goal tolerance violated"
        if error_code == _INVALID_GOAL and (superseded or "preempted" in error_string.lower()):
            return "preempted", "preempted by a newer goal"
        return "aborted", error_string or f"error_code {error_code}"
    return "unknown", f"goal status {status}"


@dataclass
class Outcome:
    """What became of one trajectory sent to the controller (JSON on ``~/execution``)."""

    goal_id: str
    state: str                      # executing | succeeded | aborted | canceled | preempted | sent
    planned_duration: float         # s, the trajectory's last time_from_start
    sent_at: float                  # monotonic s
    error_code: int | None = None
    error_string: str = ""
    reason: str = ""
    duration: float | None = None   # s from acceptance to the result
    final_joint_error: list[float] | None = None  # rad, desired - actual (last feedback)
    execution: str = "action"
    purpose: str = "motion"         # motion (~/generate) | stop (a ~/stop braking plan)
    superseded: bool = False
    done: threading.Event = field(default_factory=threading.Event)
    cancel_requested: bool = False

    def as_dict(self) -> dict[str, Any]:
        err = self.final_joint_error
        return {
            "goal_id": self.goal_id, "state": self.state, "execution": self.execution,
            "purpose": self.purpose,
            "error_code": self.error_code, "error_string": self.error_string,
            "reason": self.reason, "planned_duration": self.planned_duration,
            "duration": self.duration, "final_joint_error": err,
            "final_joint_error_max": None if err is None else float(np.max(np.abs(err))),
        }


class ControllerExecution:
    """Sends trajectories to the controller and follows what becomes of them.

    Parameters
    ----------
    node : rclpy.node.Node
        The generator node: it owns the parameters of :data:`EXECUTION_PARAMS` (declared
        here), the ``~/execution`` publisher and the action client.
    trajectory_topic : str
        The controller's JointTrajectory topic (``execution: topic``).
    on_outcome : callable, optional
        Called with each :class:`Outcome` when it changes (e.g. to publish diagnostics).
    specs : tuple of ParamSpec
        The parameter table declared on ``node`` (default :data:`EXECUTION_PARAMS`).

    Raises
    ------
    ParameterError
        A parameter is rejected, or ``execution: action`` without control_msgs.
    """

    def __init__(self, node: Node, trajectory_topic: str,
                 on_outcome: Callable[[Outcome], None] | None = None,
                 specs: tuple[ParamSpec, ...] = EXECUTION_PARAMS) -> None:
        self._node = node
        self._topic = trajectory_topic
        self._binding = ParameterBinding(node, specs, ExecutionSettings)
        self._on_outcome = on_outcome
        self._lock = threading.Lock()
        self._active: Outcome | None = None     # newest accepted goal not yet finished
        self._handles: dict[str, Any] = {}      # goal id -> ClientGoalHandle (unfinished)
        self._last: Outcome | None = None
        self._counts = {"sent": 0, "rejected": 0, "succeeded": 0, "aborted": 0,
                        "canceled": 0, "preempted": 0}
        s = self.settings
        latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._outcome_pub = node.create_publisher(String, "~/execution", latched)
        self._action_type = None
        self._client = None
        self._topic_pub = None
        if s.execution == "action":
            self._action_type, why = import_follow_joint_trajectory()
            if self._action_type is None:
                raise ParameterError(
                    f"node {node.get_name()!r}: execution=action needs "
                    f"control_msgs/action/FollowJointTrajectory, which is not importable ({why}). "
                    "Install it (sudo apt install ros-jazzy-control-msgs, or `rosdep install "
                    "--from-paths src -y`) and source /opt/ros/jazzy/setup.bash, or set "
                    "execution: topic to publish on trajectory_topic without results.")
            from rclpy.action import ActionClient

            # Its own reentrant group: goal answers, feedback and results are handled
            # while ~/generate or ~/stop wait for them on other executor threads.
            self._client = ActionClient(node, self._action_type, s.action_name,
                                        callback_group=ReentrantCallbackGroup())
        else:
            reliable = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                                  reliability=ReliabilityPolicy.RELIABLE)
            self._topic_pub = node.create_publisher(JointTrajectoryMsg, trajectory_topic, reliable)

    @property
    def settings(self) -> ExecutionSettings:
        """The current execution parameters."""
        return self._binding.settings

    @property
    def target(self) -> str:
        """Where trajectories go, for messages: the action or topic name."""
        s = self.settings
        return f"action {s.action_name}" if s.execution == "action" else f"topic {self._topic}"

    # -- sending ----------------------------------------------------------------------
    def send(self, msg: JointTrajectoryMsg, purpose: str = "motion") -> Outcome:
        """Send ``msg`` (validated by the caller) and return once the controller has it.

        ``purpose``: ``motion`` or ``stop`` (a braking plan, which preempts an active goal).

        Returns
        -------
        Outcome
            State ``executing`` (action, accepted) or ``sent`` (topic).

        Raises
        ------
        ExecutionError
            No action server within ``server_timeout``, no answer to the goal, the goal
            was rejected, or (topic) nobody subscribes to the topic.
        """
        s = self.settings
        planned = seconds_from_duration(msg.points[-1].time_from_start) if msg.points else 0.0
        if s.execution == "topic":
            return self._send_topic(msg, planned, purpose)
        if not self._client.wait_for_server(timeout_sec=s.server_timeout):
            raise ExecutionError(
                f"no FollowJointTrajectory server at {s.action_name} within server_timeout "
                f"{s.server_timeout:g} s: is the controller (joint_trajectory_controller, or "
                "sim_arm) running and active?")
        goal = make_goal(self._action_type, msg, s)
        with self._lock:
            older = self._active
            if older is not None:
                older.superseded = True  # its abort may arrive before our accept answer
        record = Outcome(goal_id="", state="sending", planned_duration=planned,
                         sent_at=time.monotonic(), purpose=purpose)
        answered = threading.Event()
        abandoned = threading.Event()

        def on_answer(f: Any) -> None:
            answered.set()
            handle = f.result()
            if abandoned.is_set() and handle is not None and handle.accepted:
                # accepted after we told the caller it failed: it must not move the arm
                self._node.get_logger().error(
                    f"goal {uuid_text(handle.goal_id.uuid)[:8]} was accepted after "
                    "server_timeout: canceling it")
                handle.cancel_goal_async()

        future = self._client.send_goal_async(
            goal, feedback_callback=lambda fb: self._on_feedback(record, fb))
        future.add_done_callback(on_answer)
        if not answered.wait(s.server_timeout):
            abandoned.set()
            if future.done() and future.result() is not None and future.result().accepted:
                future.result().cancel_goal_async()  # answered between the wait and the flag
            with self._lock:
                if older is not None and self._active is older:
                    older.superseded = False
            raise ExecutionError(
                f"{s.action_name} did not answer the goal within server_timeout "
                f"{s.server_timeout:g} s")
        handle = future.result()
        if handle is None or not handle.accepted:
            with self._lock:
                if older is not None and self._active is older:
                    older.superseded = False
                self._counts["rejected"] += 1
            raise ExecutionError(
                f"the controller rejected the trajectory ({s.action_name}); its log says why "
                "(joint names, timing, start state, or the controller is not active)")
        record.goal_id = uuid_text(handle.goal_id.uuid)
        record.state = "executing"
        with self._lock:
            self._active = record
            self._handles[record.goal_id] = handle
            self._counts["sent"] += 1
        handle.get_result_async().add_done_callback(lambda f: self._on_result(record, f))
        self._node.get_logger().info(
            f"goal {record.goal_id[:8]} ({purpose}) accepted by {s.action_name}: {planned:.2f} s, "
            f"{len(msg.points)} points")
        self._report(record)
        return record

    def _send_topic(self, msg: JointTrajectoryMsg, planned: float, purpose: str) -> Outcome:
        # like the action's server: up to server_timeout for the controller to be discovered
        deadline = time.monotonic() + self.settings.server_timeout
        while self._topic_pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise ExecutionError(
                    f"nobody subscribes to {self._topic} (waited server_timeout "
                    f"{self.settings.server_timeout:g} s): the trajectory would be lost; start "
                    "the controller (or sim_arm), or use execution: action to learn what it does")
            time.sleep(0.01)
        self._topic_pub.publish(msg)
        record = Outcome(goal_id="", state="sent", planned_duration=planned,
                         sent_at=time.monotonic(), execution="topic", purpose=purpose,
                         reason="published on the topic: the controller reports nothing back")
        record.done.set()
        with self._lock:
            self._counts["sent"] += 1
        self._report(record)
        return record

    # -- following --------------------------------------------------------------------
    def _on_feedback(self, record: Outcome, feedback_msg: Any) -> None:
        err = feedback_msg.feedback.error.positions
        if len(err):
            record.final_joint_error = [float(x) for x in err]

    def _on_result(self, record: Outcome, future: Any) -> None:
        try:
            res = future.result()
        except Exception as err:  # the server went away: say so instead of waiting forever
            status, code, text = -1, None, f"no result: {type(err).__name__}: {err}"
        else:
            status, code, text = int(res.status), int(res.result.error_code), res.result.error_string
        with self._lock:
            state, reason = classify_result(status, code if code is not None else 0, text,
                                            record.superseded)
            if state == "aborted" and record.cancel_requested and "preempted" not in reason:
                reason = f"{reason} (a cancel was requested)"
            record.state, record.error_code, record.error_string, record.reason = \
                state, code, text, reason
            record.duration = time.monotonic() - record.sent_at
            if self._active is record:
                self._active = None
            self._handles.pop(record.goal_id, None)
            if state in self._counts:
                self._counts[state] += 1
        log = self._node.get_logger()
        line = (f"goal {record.goal_id[:8]} {state}"
                f"{f' ({reason})' if reason and state != 'succeeded' else ''}: error_code {code}, "
                f"{text!r}, {record.duration:.2f} s")
        if record.final_joint_error is not None:
            line += f", final joint error {np.max(np.abs(record.final_joint_error)):.4g} rad"
        # one severity per call site: rclpy refuses a second one from the same line
        if state in ("succeeded", "preempted", "canceled"):
            log.info(line)
        else:
            log.error(line)
        self._report(record)
        record.done.set()

    def _report(self, record: Outcome) -> None:
        with self._lock:
            self._last = record
            text = json.dumps(record.as_dict())
        self._outcome_pub.publish(String(data=text))
        if self._on_outcome is not None:
            self._on_outcome(record)

    def wait_result(self, record: Outcome, timeout: float | None = None) -> Outcome:
        """Block until ``record`` ends (or ``timeout``, default: planned duration +
        goal_time_tolerance + :data:`RESULT_MARGIN`); returns it (state may be executing)."""
        if timeout is None:
            timeout = record.planned_duration + self.settings.goal_time_tolerance + RESULT_MARGIN
        record.done.wait(max(0.0, timeout - (time.monotonic() - record.sent_at)))
        return record

    def active(self) -> Outcome | None:
        """The goal the controller is executing for us, if any."""
        with self._lock:
            return self._active

    def cancel(self) -> Outcome | None:
        """Cancel the active goal; returns it once the controller accepted the cancel.

        Returns None when no goal is active (the caller then holds by other means).

        Raises
        ------
        ExecutionError
            The controller did not accept the cancel within ``server_timeout``.
        """
        s = self.settings
        with self._lock:
            record = self._active
            handle = None if record is None else self._handles.get(record.goal_id)
        if record is None or handle is None:
            return None
        record.cancel_requested = True
        answered = threading.Event()
        future = handle.cancel_goal_async()
        future.add_done_callback(lambda _f: answered.set())
        if not answered.wait(s.server_timeout):
            raise ExecutionError(
                f"{s.action_name} did not answer the cancel of goal {record.goal_id[:8]} "
                f"within {s.server_timeout:g} s")
        response = future.result()
        if record.done.is_set():  # it ended on its own meanwhile
            return record
        if not response.goals_canceling:
            raise ExecutionError(
                f"{s.action_name} refused to cancel goal {record.goal_id[:8]} "
                f"(return code {response.return_code})")
        return record

    # -- diagnostics ------------------------------------------------------------------
    def diagnostic_values(self) -> dict[str, Any]:
        """Key/values for the node's /diagnostics status."""
        with self._lock:
            last, active, counts = self._last, self._active, dict(self._counts)
        values: dict[str, Any] = {"execution": self.settings.execution,
                                  "execution_target": self.target,
                                  "goal_active": active.goal_id if active else "none",
                                  **{f"goals_{k}": v for k, v in counts.items()}}
        if last is not None:
            values["last_execution_state"] = last.state
            if last.reason:
                values["last_execution_reason"] = last.reason
            if last.error_string:
                values["last_execution_error_string"] = last.error_string
        return values

    def destroy(self) -> None:
        """Release the action client (before the node is destroyed)."""
        if self._client is not None:
            self._client.destroy()
            self._client = None


def headline(outcome: Outcome) -> str:
    """One line for a service answer about ``outcome``."""
    if outcome.state == "executing":
        return f"goal {outcome.goal_id[:8]} accepted, executing"
    if outcome.state == "sent":
        return "published on the topic (no result from the controller)"
    text = f"goal {outcome.goal_id[:8]} {outcome.state}"
    if outcome.reason and outcome.state != "succeeded":
        text += f" ({outcome.reason})"
    if outcome.final_joint_error is not None:
        text += f", final joint error {np.max(np.abs(outcome.final_joint_error)):.4g} rad"
    return text

