"""sim_arm: a SIMULATED AUBO-C5 driver for demos and tests (no hardware is touched).

It stands in for the AUBO ROS 2 driver + ``joint_trajectory_controller`` (JTC):

* publishes ``/joint_states`` (sensor_msgs/JointState, positions and velocities of the
  six joints in driver order, efforts NaN as joint_state_broadcaster fills interfaces the
  hardware lacks) at ``publish_rate`` (200 Hz like the driver's controller_manager);
* subscribes ``/joint_trajectory_controller/joint_trajectory`` and follows trajectories
  the way JTC does: ``header.stamp`` 0 means "start now"; the segment from the current
  state to the first point takes that point's ``time_from_start``; segments are
  interpolated linearly (positions only), with cubic Hermite splines (positions +
  velocities) or quintic splines (positions + velocities + accelerations); a new
  message replaces the running trajectory; after the last point the arm holds it;
* rejects what JTC rejects (empty names or points, wrong joint count, unknown or
  repeated joint, sizes that differ, ``time_from_start`` not strictly increasing, last
  point with non-zero velocity, non-zero stamp whose end lies in the past) plus
  non-finite values, logging the reason, counting it in ``/diagnostics`` and
  publishing it on ``~/events``;
* ``~/hand_guide`` (std_srvs/Trigger) plays the demonstration bag ``hand_guided_bag``
  as if a person dragged the arm (the real driver has no such service: there the
  operator switches the arm to hand-guiding on the pendant). While hand-guided, the
  arm ignores (rejects) controller trajectories, like a real arm in drag-teach mode.
  ``~/hand_guide_cancel`` stops the playback where it is.
* serves ``action_name`` (control_msgs/action/FollowJointTrajectory) as JTC does, when
  control_msgs is importable (else it says so and serves the topic only): a goal is
  rejected for the topic's reasons (or a tolerance naming an unknown joint); an accepted
  goal replaces the running motion and ABORTS the previous goal (INVALID_GOAL, "Current
  goal preempted by new incoming action."); feedback (desired, actual, error) each cycle;
  a path tolerance violated while moving ABORTS it (PATH_TOLERANCE_VIOLATED) and holds;
  after the last point it SUCCEEDS once inside the goal tolerances, or ABORTS
  (GOAL_TOLERANCE_VIOLATED) and holds when still outside after goal_time_tolerance (0:
  no limit); a cancel is always accepted: CANCELED, then it holds where the arm is.
  Tolerances in a goal override the defaults ``path_tolerance``, ``goal_tolerance``,
  ``stopped_velocity_tolerance`` and ``goal_time`` (0 keeps the default, negative: no check).
* fault injection (the trajectory is fine, the arm is not), for both interfaces:
  ``fault_stalled_joint`` freezes ``fault_stall_after`` s into each motion;
  ``fault_lagging_joint`` follows the commanded motion ``fault_lag`` s late. /joint_states
  and the action's ``actual`` show the faulty arm; ``desired`` the commanded motion. The
  faults set when a motion starts apply to that motion (a change never makes the arm jump).

``~/events`` (std_msgs/String, JSON, reliable, depth 100) reports ``accepted``,
``rejected`` (with ``reason`` and ``source``: topic or action), ``finished``,
``goal_succeeded``, ``goal_aborted``, ``goal_canceled`` (with ``goal_id``, ``error_code``,
``error_string``), ``hand_guide_started`` and ``hand_guide_done`` events so tests and
scripts can wait for them.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from action_msgs.msg import GoalStatus
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from trajectory_msgs.msg import JointTrajectoryPoint

from gmmkvs_ros.ros.conversions import (
    duration_from_seconds,
    joint_state_msg,
    seconds_from_duration,
    time_from_seconds,
    trigger_message,
    uuid_text,
)
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.ros.params import ParameterBinding, ParamSpec, settings_from
from gmmkvs_ros.ros.nodes._common import OK, WARN, DiagnosticsPublisher, run_node
from gmmkvs_ros.ros.nodes._execution import import_follow_joint_trajectory
from gmmkvs_ros.ros.nodes._sim_model import (
    CANCELED_TEXT,
    PREEMPTED_TEXT,
    SUCCESS_TEXT,
    Spline,
    _Faults,
    _Tolerance,
    check_trajectory_msg,
    goal_tolerances,
    hand_guide_spline,
    tolerance_violation,
)

__all__ = ["READY_POSE", "SimArm", "main"]

#: Default start pose (rad): elbow bent, wrist2 at 90 deg, tool about (0.55, -0.12, 0.27) m;
#: manipulability 0.083, whereas all zeros is the stretched singular pose of this arm.
READY_POSE: tuple[float, ...] = (0.0, -0.26, 1.74, 0.43, 1.57, 0.0)


#: joint_state_broadcaster sizes position, velocity and effort to the joint count and
#: leaves interfaces the hardware lacks at NaN; the AUBO driver exports no effort state.
_NO_EFFORT = np.full(6, np.nan)


def _check_names(names: Sequence[str]) -> str | None:
    if len(names) != 6 or sorted(names) != sorted(JOINT_NAMES):
        return f"give the six joints {list(JOINT_NAMES)} (in any order); got {list(names)}"
    return None


def _joint_or_empty(value: str) -> str | None:
    if value and value not in JOINT_NAMES:
        return f"{value!r} is not a joint; give one of {list(JOINT_NAMES)} or \"\" for none"
    return None


SPECS = (
    ParamSpec("joint_names", list(JOINT_NAMES), "Joint names in driver order (controller joints).",
              kind="str_list", length=6, read_only=True,
              check=lambda v: _check_names(v)),
    ParamSpec("initial_positions", list(READY_POSE),
              "Start pose (rad) in joint_names order; default: non-singular ready pose.",
              kind="float_list", length=6, min=-3.05, max=3.05, read_only=True),
    ParamSpec("publish_rate", 200.0, "Rate of /joint_states (Hz).", min=1.0, max=1000.0,
              read_only=True),
    ParamSpec("joint_states_topic", "/joint_states", "Topic of the simulated joint states.",
              read_only=True),
    ParamSpec("trajectory_topic", "/joint_trajectory_controller/joint_trajectory",
              "Topic the simulated joint_trajectory_controller follows.", read_only=True),
    ParamSpec("action_name", "/joint_trajectory_controller/follow_joint_trajectory",
              "control_msgs/FollowJointTrajectory action served like JTC's (when control_msgs "
              "is importable).", read_only=True),
    # JTC's `constraints` defaults (Jazzy): no path or goal position check, a stopped
    # velocity tolerance of 0.01 rad/s, no time limit for settling.
    ParamSpec("path_tolerance", 0.0,
              "Default path position tolerance (rad) of every joint; 0 = not checked.",
              min=0.0, max=10.0),
    ParamSpec("goal_tolerance", 0.0,
              "Default goal position tolerance (rad) of every joint; 0 = not checked.",
              min=0.0, max=10.0),
    ParamSpec("stopped_velocity_tolerance", 0.01,
              "Default goal velocity tolerance (rad/s); 0 = not checked.", min=0.0, max=10.0),
    ParamSpec("goal_time", 0.0,
              "Default seconds after the last point to reach the goal tolerance; 0 = no limit.",
              min=0.0, max=600.0),
    # Fault injection, so that tolerance aborts happen for real (the trajectory is fine,
    # the arm is not).
    ParamSpec("fault_stalled_joint", "",
              "Joint that stops following (\"\" = none): it freezes fault_stall_after s into "
              "each motion.", check=_joint_or_empty),
    ParamSpec("fault_stall_after", 0.0, "Seconds into a motion when fault_stalled_joint freezes.",
              min=0.0, max=600.0),
    ParamSpec("fault_lagging_joint", "",
              "Joint that follows the commanded motion fault_lag s late (\"\" = none).",
              check=_joint_or_empty),
    ParamSpec("fault_lag", 0.0, "Delay (s) of fault_lagging_joint.", min=0.0, max=10.0),
    ParamSpec("check_limits", True, "Count and log commanded positions outside the URDF limits."),
    ParamSpec("hand_guided_bag", "",
              "Demonstration bag ~/hand_guide plays; empty = msg_samples/demos/demo_01."),
    ParamSpec("hand_guided_speed", 1.0, "Playback speed factor of the hand-guided demonstration.",
              min=0.05, max=20.0),
    ParamSpec("hand_guided_approach_time", 0.0,
              "Seconds to move to the demonstration's first pose; 0 places the arm there at once "
              "(a simulator shortcut).", min=0.0, max=60.0),
    ParamSpec("hand_guided_hold_before", 0.5, "Seconds still at the first pose before the drag.",
              min=0.0, max=60.0),
    ParamSpec("hand_guided_hold_after", 1.0,
              "Seconds still at the last pose before hand_guide_done is reported.",
              min=0.0, max=60.0),
)


@settings_from(SPECS)
class SimArmSettings:
    """Validated parameters of :class:`SimArm` (fields and defaults: :data:`SPECS`)."""


@dataclass
class _ActiveGoal:
    """The FollowJointTrajectory goal being executed and how it will end."""

    handle: Any                  # rclpy ServerGoalHandle
    tolerance: _Tolerance
    outcome: Future              # (state, error_code, error_string), set from the timer
    id: str


class SimArm(Node):
    """Simulated AUBO-C5: /joint_states publisher + JTC-like trajectory follower."""

    def __init__(self, **kwargs) -> None:
        super().__init__("sim_arm", **kwargs)
        self._params = ParameterBinding(self, SPECS, SimArmSettings)
        s = self._params.settings
        self._names = tuple(s.joint_names)
        # Controller joints follow the configured order; the state is kept in that order.
        self._q = np.asarray(s.initial_positions, float)
        self._v = np.zeros(6)
        self._a = np.zeros(6)
        self._lower, self._upper = self._limits()
        # The commanded motion (JTC's desired state); kept past its end so a faulty joint
        # stays off it. None = hold self._q.
        self._spline: Spline | None = None
        self._spline_start = 0.0
        self._faults = _Faults()  # as set when the current motion started
        self._mode = "holding"  # holding | executing | hand_guided
        self._guide: Spline | None = None
        self._guide_start = 0.0
        self._guide_name = ""
        self._goal: _ActiveGoal | None = None
        self.counters = {"received": 0, "accepted": 0, "rejected": 0, "finished": 0,
                         "hand_guided": 0, "trajectories_outside_limits": 0,
                         "states_outside_limits": 0, "goals_succeeded": 0, "goals_aborted": 0,
                         "goals_canceled": 0}
        self._last_rejection = ""
        self._last_goal = ""

        qos_ctrl = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              history=HistoryPolicy.KEEP_LAST)
        self._pub = self.create_publisher(JointState, s.joint_states_topic, 100)
        self._events = self.create_publisher(String, "~/events", 100)
        self.create_subscription(JointTrajectoryMsg, s.trajectory_topic, self._on_trajectory, qos_ctrl)
        self.create_service(Trigger, "~/hand_guide", self._on_hand_guide)
        self.create_service(Trigger, "~/hand_guide_cancel", self._on_hand_guide_cancel)
        self._action_type, self._action_error = import_follow_joint_trajectory()
        self._action_server = None
        if self._action_type is not None:
            self._action_server = ActionServer(
                self, self._action_type, s.action_name, execute_callback=self._execute_goal,
                goal_callback=self._on_goal, handle_accepted_callback=self._on_goal_accepted,
                cancel_callback=lambda _goal: CancelResponse.ACCEPT)
            serving = f" and the action {s.action_name}"
        else:
            serving = ""
            self.get_logger().warning(
                f"control_msgs is not importable ({self._action_error}): the FollowJointTrajectory "
                f"action {s.action_name} is NOT served, only the topic. Install "
                "ros-jazzy-control-msgs (on PyPI-only machines: `python test/build_interfaces.py` "
                "and export what it prints).")
        self._diag = DiagnosticsPublisher(self, self._status, hardware_id="aubo_c5_simulated")
        self._timer = self.create_timer(1.0 / s.publish_rate, self._tick)
        self.get_logger().info(
            f"SIMULATED AUBO-C5 at {np.round(self._q, 3).tolist()}; /joint_states at "
            f"{s.publish_rate:g} Hz on {s.joint_states_topic}, following {s.trajectory_topic}"
            f"{serving}")

    # -- helpers ---------------------------------------------------------------------------
    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        from gmmkvs_ros.robot.kinematics import ArmKinematics

        kin = ArmKinematics()
        index = [list(kin.joint_names).index(n) for n in self._names]
        return np.asarray(kin.lower)[index], np.asarray(kin.upper)[index]

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _event(self, kind: str, **fields) -> None:
        self._events.publish(String(data=json.dumps({"event": kind, **fields}, default=str)))

    def _status(self):
        s = self._params.settings
        values = {"mode": self._mode, **self.counters, "last_rejection": self._last_rejection,
                  "last_goal": self._last_goal, "action_served": self._action_server is not None,
                  "goal_active": self._goal is not None,
                  "positions": np.round(self._q, 4).tolist()}
        faults = self._faults_text(s)
        if faults:
            values["faults"] = faults
        if self.counters["states_outside_limits"] or self.counters["trajectories_outside_limits"]:
            return WARN, "SIMULATED arm: commanded positions outside the joint limits", values
        if faults:
            return WARN, f"SIMULATED arm: {self._mode}, fault injected ({faults})", values
        if self._mode == "hand_guided":
            return OK, f"SIMULATED arm: hand-guided ({self._guide_name})", values
        return OK, f"SIMULATED arm: {self._mode}", values

    @staticmethod
    def _faults_text(s: "SimArmSettings") -> str:
        parts = []
        if s.fault_stalled_joint:
            parts.append(f"{s.fault_stalled_joint} stalls {s.fault_stall_after:g} s into each motion")
        if s.fault_lagging_joint and s.fault_lag > 0:
            parts.append(f"{s.fault_lagging_joint} lags {s.fault_lag:g} s")
        return "; ".join(parts)

    def _reject(self, reason: str, source: str) -> None:
        self.counters["rejected"] += 1
        self._last_rejection = reason
        self.get_logger().error(f"trajectory rejected ({source}): {reason}")
        self._event("rejected", reason=reason, source=source, count=self.counters["rejected"])

    # -- trajectory following ---------------------------------------------------------------
    def _check(self, msg: JointTrajectoryMsg, now: float) -> str | None:
        reason = check_trajectory_msg(msg, self._names, now)
        if reason is None and self._mode == "hand_guided":
            reason = "the arm is being hand-guided; trajectories are ignored until the drag ends"
        return reason

    def _on_trajectory(self, msg: JointTrajectoryMsg) -> None:
        self.counters["received"] += 1
        reason = self._check(msg, self._now())
        if reason is not None:
            self._reject(reason, "topic")
            return
        if self._goal is not None:
            # JTC would go on judging the goal against the new trajectory; the simulator
            # ends it instead, so a client never waits for a motion it no longer commands.
            self._end_goal(GoalStatus.STATUS_ABORTED, -1,
                           "Current goal preempted by a trajectory on the topic.")
        self._follow(msg, "topic")

    def _follow(self, msg: JointTrajectoryMsg, source: str) -> None:
        """Replace the running motion by ``msg`` (already checked), starting from the state now."""
        now = self._now()
        names = list(msg.joint_names)
        index = [names.index(n) for n in self._names]
        m = len(msg.points)
        times = np.empty(m + 1)
        q = np.empty((m + 1, 6))
        v = np.full((m + 1, 6), np.nan)
        a = np.full((m + 1, 6), np.nan)
        q0, v0, a0 = self._actual(now)
        times[0], q[0], v[0], a[0] = 0.0, q0, v0, a0
        for i, p in enumerate(msg.points, start=1):
            times[i] = seconds_from_duration(p.time_from_start)
            q[i] = np.asarray(p.positions)[index]
            if p.velocities:
                v[i] = np.asarray(p.velocities)[index]
            if p.accelerations:
                a[i] = np.asarray(p.accelerations)[index]
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        start = now if stamp == 0.0 else stamp
        if times[1] <= 0.0:
            # time_from_start 0 on the first point: JTC applies it at once (a jump).
            self._q, self._v = q[1].copy(), np.nan_to_num(v[1])
            times, q, v, a = times[1:], q[1:], v[1:], a[1:]
            if len(times) == 1:
                times = np.array([0.0, 1e-9])
                q, v, a = np.vstack([q, q]), np.vstack([v, v]), np.vstack([a, a])
        self._spline = Spline(times, q, v, a)
        self._spline_start = start
        self._faults = _Faults.of(self._params.settings, self._names)
        self._mode = "executing"
        self.counters["accepted"] += 1
        if self._params.settings.check_limits:
            outside = np.any((q < self._lower - 1e-9) | (q > self._upper + 1e-9))
            if outside:
                self.counters["trajectories_outside_limits"] += 1
                self.get_logger().warning("trajectory commands positions outside the joint limits")
        self.get_logger().info(
            f"trajectory accepted ({source}): {m} points, {self._spline.duration:.3f} s")
        self._event("accepted", points=m, duration=self._spline.duration, source=source,
                    count=self.counters["accepted"])

    def _desired(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The commanded state (JTC's desired) at ``now``."""
        if self._mode == "hand_guided" and self._guide is not None:
            return self._guide.sample(max(0.0, now - self._guide_start))
        if self._spline is not None:
            return self._spline.sample(max(0.0, now - self._spline_start))
        return self._q.copy(), np.zeros(6), np.zeros(6)

    def _actual(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The measured state at ``now``: the desired one, bent by the injected faults."""
        q, v, a = self._desired(now)
        if self._mode == "hand_guided" or self._spline is None:
            return q, v, a
        f = self._faults
        elapsed = max(0.0, now - self._spline_start)
        if f.lagging is not None:
            j = f.lagging
            lq, lv, la = self._spline.sample(max(0.0, elapsed - f.lag))
            q[j], v[j], a[j] = lq[j], lv[j], la[j]
        if f.stalled is not None:
            j = f.stalled
            q[j] = self._spline.sample(min(elapsed, f.stall_after))[0][j]
            if elapsed >= f.stall_after:
                v[j] = a[j] = 0.0
        return q, v, a

    def _settle_time(self) -> float:
        """Seconds after the end of the commanded motion until the measured one ends too."""
        return self._faults.lag if self._faults.lagging is not None else 0.0

    def _hold(self, now: float) -> None:
        """Stop where the arm is (JTC's hold after an abort or a cancel)."""
        self._q, _, _ = self._actual(now)
        self._v[:] = 0.0
        self._a[:] = 0.0
        self._spline = None
        if self._mode == "executing":
            self._mode = "holding"

    def _tick(self) -> None:
        now = self._now()
        q, v, a = self._actual(now)
        self._q, self._v, self._a = q, v, a
        if self._goal is not None:
            self._judge_goal(now)
        if (self._mode == "executing" and self._spline is not None
                and now - self._spline_start >= self._spline.duration + self._settle_time()):
            self._mode = "holding"
            self._v[:] = 0.0
            self.counters["finished"] += 1
            self._event("finished", positions=self._q.tolist(), count=self.counters["finished"])
        elif self._mode == "hand_guided" and now - self._guide_start >= self._guide.duration:
            self._mode = "holding"
            self._v[:] = 0.0
            self.counters["hand_guided"] += 1
            self._event("hand_guide_done", bag=self._guide_name, positions=self._q.tolist())
        if self._params.settings.check_limits and (
            np.any(self._q < self._lower - 1e-6) or np.any(self._q > self._upper + 1e-6)
        ):
            self.counters["states_outside_limits"] += 1
        self._pub.publish(joint_state_msg(self._q, self._v, self._names, stamp=now,
                                          efforts=_NO_EFFORT))

    # -- FollowJointTrajectory ------------------------------------------------------------
    def _on_goal(self, goal: Any) -> GoalResponse:
        """Accept or reject a goal as JTC does (same checks as the topic, plus tolerances)."""
        self.counters["received"] += 1
        reason = self._check(goal.trajectory, self._now())
        if reason is None:
            tol = goal_tolerances(goal, self._names, self._params.settings)
            reason = tol if isinstance(tol, str) else None
        if reason is not None:
            self._reject(reason, "action")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_goal_accepted(self, handle: Any) -> None:
        if self._goal is not None:
            self._end_goal(GoalStatus.STATUS_ABORTED, self._action_type.Result.INVALID_GOAL,
                           PREEMPTED_TEXT)
        goal = handle.request
        tol = goal_tolerances(goal, self._names, self._params.settings)
        gid = uuid_text(handle.goal_id.uuid)
        self._follow(goal.trajectory, "action")
        self._goal = _ActiveGoal(handle=handle, tolerance=tol, outcome=Future(), id=gid)
        handle.execute()

    async def _execute_goal(self, handle: Any) -> Any:
        """Wait for the timer to decide the goal's end, then report it."""
        goal = self._goal
        if goal is None or goal.handle is not handle:  # preempted before it started
            state, code, text = GoalStatus.STATUS_ABORTED, -1, PREEMPTED_TEXT
        else:
            state, code, text = await goal.outcome
        if state == GoalStatus.STATUS_SUCCEEDED:
            handle.succeed()
        elif state == GoalStatus.STATUS_CANCELED:
            handle.canceled()
        else:
            handle.abort()
        return self._action_type.Result(error_code=int(code), error_string=text)

    def _end_goal(self, state: int, code: int, text: str) -> None:
        goal, self._goal = self._goal, None
        if goal is None:
            return
        key = {GoalStatus.STATUS_SUCCEEDED: "goals_succeeded",
               GoalStatus.STATUS_CANCELED: "goals_canceled"}.get(state, "goals_aborted")
        self.counters[key] += 1
        name = key[len("goals_"):]
        self._last_goal = f"{name}: {text}"
        line = f"goal {goal.id[:8]} {name} (error_code {code}): {text}"
        if state == GoalStatus.STATUS_SUCCEEDED:  # one severity per call site (rclpy)
            self.get_logger().info(line)
        else:
            self.get_logger().warning(line)
        self._event(f"goal_{name}", goal_id=goal.id, error_code=int(code), error_string=text,
                    positions=self._q.tolist())
        goal.outcome.set_result((state, code, text))

    def _judge_goal(self, now: float) -> None:
        """JTC's per-cycle goal handling: cancel, feedback, path and goal tolerances."""
        goal = self._goal
        result = self._action_type.Result
        if goal.handle.is_cancel_requested:
            self._hold(now)
            self._end_goal(GoalStatus.STATUS_CANCELED, result.SUCCESSFUL, CANCELED_TEXT)
            return
        qd, vd, ad = self._desired(now)
        error = np.vstack([qd - self._q, vd - self._v, ad - self._a])
        fb = self._action_type.Feedback()
        fb.header.stamp = time_from_seconds(now)
        fb.joint_names = list(self._names)
        fb.desired = JointTrajectoryPoint(positions=qd.tolist(), velocities=vd.tolist(),
                                          accelerations=ad.tolist())
        fb.actual = JointTrajectoryPoint(positions=self._q.tolist(), velocities=self._v.tolist(),
                                         accelerations=self._a.tolist())
        fb.error = JointTrajectoryPoint(positions=error[0].tolist(), velocities=error[1].tolist(),
                                        accelerations=error[2].tolist())
        elapsed = now - self._spline_start
        duration = self._spline.duration
        fb.desired.time_from_start = fb.actual.time_from_start = duration_from_seconds(
            min(max(elapsed, 0.0), duration))
        goal.handle.publish_feedback(fb)
        if elapsed < duration:
            why = tolerance_violation(error, goal.tolerance.path, self._names)
            if why is not None:
                self._hold(now)
                self._end_goal(GoalStatus.STATUS_ABORTED, result.PATH_TOLERANCE_VIOLATED,
                               f"Aborted due to path tolerance violation: {why}")
            return
        why = tolerance_violation(error, goal.tolerance.goal, self._names)
        if why is None:
            self._end_goal(GoalStatus.STATUS_SUCCEEDED, result.SUCCESSFUL, SUCCESS_TEXT)
        elif goal.tolerance.goal_time > 0 and elapsed > duration + goal.tolerance.goal_time:
            self._hold(now)
            self._end_goal(GoalStatus.STATUS_ABORTED, result.GOAL_TOLERANCE_VIOLATED,
                           f"Aborted due to goal tolerance violation "
                           f"{goal.tolerance.goal_time:g} s after the last point: {why}")

    # -- hand guiding -----------------------------------------------------------------------
    def _on_hand_guide(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        s = self._params.settings
        if self._mode == "hand_guided":
            response.success = False
            response.message = f"already hand-guided ({self._guide_name}); wait for hand_guide_done or call ~/hand_guide_cancel"
            return response
        try:
            guide, info = self._build_guide(s)
        except (ValueError, OSError) as err:  # DemoError is a ValueError
            response.success = False
            response.message = f"cannot play the demonstration: {err}"
            self.get_logger().error(response.message)
            return response
        now = self._now()
        if self._goal is not None:  # like a controller switched off for drag-teach
            self._hold(now)
            self._end_goal(GoalStatus.STATUS_ABORTED, self._action_type.Result.INVALID_GOAL,
                           "the arm was switched to hand-guiding")
        self._guide = guide
        self._guide_start = now
        self._guide_name = info["bag"]
        self._spline = None
        self._mode = "hand_guided"
        self._event("hand_guide_started", **info)
        response.success = True
        response.message = trigger_message(
            f"hand-guiding the SIMULATED arm through {Path(info['bag']).name}: "
            f"{info['duration']:.2f} s in total", info)
        self.get_logger().info(response.message)
        return response

    def _on_hand_guide_cancel(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._mode != "hand_guided":
            response.success = False
            response.message = "not hand-guided: nothing to cancel"
            return response
        self._q, _, _ = self._actual(self._now())
        self._mode = "holding"
        self._guide = None
        self._event("hand_guide_done", bag=self._guide_name, cancelled=True, positions=self._q.tolist())
        response.success = True
        response.message = f"hand-guiding cancelled; holding {np.round(self._q, 4).tolist()}"
        return response

    def _build_guide(self, s: SimArmSettings) -> tuple[Spline, dict]:
        from gmmkvs_ros.data.demos import read_demonstration
        from gmmkvs_ros.data.paths import samples_dir

        bag = Path(s.hand_guided_bag).expanduser() if s.hand_guided_bag else samples_dir() / "demos" / "demo_01"
        demo = read_demonstration(bag, joint_names=self._names)
        if len(demo.times) < 2:
            raise ValueError(f"{bag} holds {len(demo.times)} joint states; a drag needs at least 2")
        guide, drag_start, drag_end = hand_guide_spline(
            demo.times, demo.positions, demo.velocities, self._actual(self._now())[0],
            speed=s.hand_guided_speed, approach_time=s.hand_guided_approach_time,
            hold_before=s.hand_guided_hold_before, hold_after=s.hand_guided_hold_after)
        if s.hand_guided_approach_time <= 0:
            self._q = np.asarray(demo.positions[0], float).copy()  # simulator shortcut: placed there
        info = {"bag": str(bag), "samples": int(len(demo.times)), "duration": guide.duration,
                "drag_start": drag_start, "drag_end": drag_end}
        return guide, info


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run gmmkvs_ros sim_arm``: run the simulated arm until SIGINT/SIGTERM."""
    return run_node(SimArm, args)


if __name__ == "__main__":
    sys.exit(main())
