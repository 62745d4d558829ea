"""The ROS-free motion and fault model of sim_arm: what a JTC-like controller computes.

* :class:`Spline`: JTC's interpolation (linear, cubic Hermite, quintic per segment);
* :func:`check_trajectory_msg`: why joint_trajectory_controller would reject a message;
* :func:`goal_tolerances` / :func:`tolerance_violation`: a FollowJointTrajectory goal's
  tolerances over the controller's defaults, and the first one violated;
* :class:`_Faults`: the injected faults of one motion;
* :func:`hand_guide_spline`: the motion of a demonstration played as a hand-guided drag.

Messages are read by duck typing (their fields), so nothing here needs rclpy; sim_arm
(the node) wires these to topics, the action server and its timer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from gmmkvs_ros.ros.conversions import seconds_from_duration

if TYPE_CHECKING:  # annotations only
    from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg

    from gmmkvs_ros.ros.nodes.sim_arm import SimArmSettings


class Spline:
    """Piecewise polynomial through knots, per segment of the best order the data allow.

    Linear when an end lacks velocities, cubic Hermite with velocities at both ends,
    quintic with velocities and accelerations at both ends (as JTC interpolates).
    Coefficients are computed once for all segments, so a sample costs one search and
    one polynomial evaluation (it runs in the 200 Hz timer).

    Parameters
    ----------
    times : ndarray, shape (m,)
        Strictly increasing knot times (s), first knot at 0 (the current state).
    positions : ndarray, shape (m, d)
    velocities : ndarray, shape (m, d); rows of NaN mean "not given"
    accelerations : ndarray, shape (m, d); rows of NaN mean "not given"
    """

    def __init__(self, times: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                 accelerations: np.ndarray) -> None:
        self.times = np.asarray(times, float)
        q = np.asarray(positions, float)
        v = np.asarray(velocities, float)
        a = np.asarray(accelerations, float)
        self.q_end = q[-1].copy()
        self.duration = float(self.times[-1])
        T = np.diff(self.times)[:, None]                      # (m-1, 1)
        q0, q1, v0, v1, a0, a1 = q[:-1], q[1:], v[:-1], v[1:], a[:-1], a[1:]
        has_v = ~(np.isnan(v0).any(axis=1) | np.isnan(v1).any(axis=1))
        has_a = has_v & ~(np.isnan(a0).any(axis=1) | np.isnan(a1).any(axis=1))
        v0, v1 = np.nan_to_num(v0), np.nan_to_num(v1)
        a0, a1 = np.nan_to_num(a0), np.nan_to_num(a1)
        h = q1 - q0
        c = np.zeros((len(T), 6, q.shape[1]))                 # c[k, j] * s**j
        c[:, 0] = q0
        # linear
        c[:, 1] = h / T
        # cubic Hermite
        cub = has_v & ~has_a
        c[cub, 1] = v0[cub]
        c[cub, 2] = ((3 * h - (2 * v0 + v1) * T) / T**2)[cub]
        c[cub, 3] = ((-2 * h + (v0 + v1) * T) / T**3)[cub]
        # quintic
        qu = has_a
        c[qu, 1] = v0[qu]
        c[qu, 2] = (a0 / 2)[qu]
        c[qu, 3] = ((20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3))[qu]
        c[qu, 4] = ((-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4))[qu]
        c[qu, 5] = ((12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5))[qu]
        self._c = c

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration (each (d,)) at time ``t`` (held past the end)."""
        if t >= self.duration:
            z = np.zeros_like(self.q_end)
            return self.q_end.copy(), z, z.copy()
        t = max(t, float(self.times[0]))
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        i = min(max(i, 0), len(self.times) - 2)
        s = t - self.times[i]
        c = self._c[i]
        q = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        v = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        a = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        return q, v, a


def check_trajectory_msg(msg: JointTrajectoryMsg, joint_names: Sequence[str], now_s: float) -> str | None:
    """Why joint_trajectory_controller (Jazzy, partial goals off) would reject ``msg``.

    Returns None when the message is acceptable. ``now_s`` is the current time (s),
    used for messages with a non-zero ``header.stamp``.
    """
    names = list(msg.joint_names)
    n = len(joint_names)
    if not names:
        return "empty joint_names"
    if not msg.points:
        return ("empty trajectory (no points); JTC rejects it since 4.5 and it does NOT stop "
                "the arm: send one point at the current position instead")
    if len(set(names)) != len(names):
        return f"repeated joint names in {names}"
    unknown = [j for j in names if j not in joint_names]
    if unknown:
        return f"unknown joint(s) {unknown}; the controller's joints are {list(joint_names)}"
    if len(names) != n:
        return (f"{len(names)} joints given, the controller has {n} and partial goals are "
                f"not allowed: give all of {list(joint_names)}")
    prev = -math.inf
    for i, p in enumerate(msg.points):
        if len(p.positions) != n:
            return f"point {i} has {len(p.positions)} positions for {n} joints"
        if len(p.velocities) not in (0, n):
            return f"point {i} has {len(p.velocities)} velocities for {n} joints"
        if len(p.accelerations) not in (0, n):
            return f"point {i} has {len(p.accelerations)} accelerations for {n} joints"
        values = list(p.positions) + list(p.velocities) + list(p.accelerations)
        if not all(math.isfinite(x) for x in values):
            return f"point {i} has a NaN or infinite value (simulator check; JTC does not test)"
        t = seconds_from_duration(p.time_from_start)
        if t <= prev:
            return (f"time_from_start of point {i} ({t:.9f} s) is not strictly greater than "
                    f"that of point {i - 1} ({prev:.9f} s)")
        prev = t
    last = msg.points[-1]
    if last.velocities and any(v != 0.0 for v in last.velocities):
        return "the last point has a non-zero velocity; a trajectory must end at rest"
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    if stamp != 0.0 and stamp + prev < now_s:
        return (f"header.stamp {stamp:.3f} + duration {prev:.3f} s ends in the past "
                f"(now {now_s:.3f}); use stamp 0 to start now")
    return None


#: error_string values of joint_trajectory_controller (Jazzy) for each outcome.
PREEMPTED_TEXT = "Current goal preempted by new incoming action."
SUCCESS_TEXT = "Goal successfully reached!"
CANCELED_TEXT = "Goal canceled"


@dataclass
class _Tolerance:
    """Per-joint tolerances of one goal, rows position / velocity / acceleration, shape (3, 6).

    0 means "not checked" (JTC stores a "no check" request, a negative tolerance in the
    goal, as 0 too).
    """

    path: np.ndarray
    goal: np.ndarray
    goal_time: float  # s after the last point; 0 = no limit


def goal_tolerances(goal: Any, names: Sequence[str], settings: "SimArmSettings") -> _Tolerance | str:
    """Tolerances of a FollowJointTrajectory goal over the controller's defaults.

    In a goal's JointTolerance a value 0 keeps the controller's default, a negative value
    disables the check, a positive one replaces the default. Returns the reason string when
    a tolerance names a joint the controller does not have.
    """
    default_path = np.zeros((3, len(names)))
    default_path[0] = settings.path_tolerance
    default_goal = np.zeros((3, len(names)))
    default_goal[0] = settings.goal_tolerance
    default_goal[1] = settings.stopped_velocity_tolerance
    out = []
    for what, tolerances, default in (("path_tolerance", goal.path_tolerance, default_path),
                                      ("goal_tolerance", goal.goal_tolerance, default_goal)):
        tol = default.copy()
        for t in tolerances:
            if t.name not in names:
                return f"{what} names joint {t.name!r}; the controller's joints are {list(names)}"
            j = list(names).index(t.name)
            for row, value in enumerate((t.position, t.velocity, t.acceleration)):
                if not math.isfinite(value):
                    return f"{what} of {t.name} has a non-finite value"
                if value < 0:
                    tol[row, j] = 0.0
                elif value > 0:
                    tol[row, j] = value
        out.append(tol)
    goal_time = seconds_from_duration(goal.goal_time_tolerance)
    if goal_time < 0:
        return f"goal_time_tolerance {goal_time} s is negative"
    return _Tolerance(path=out[0], goal=out[1],
                      goal_time=goal_time if goal_time > 0 else settings.goal_time)


def tolerance_violation(error: np.ndarray, tol: np.ndarray, names: Sequence[str]) -> str | None:
    """First violated tolerance as text, or None; ``error`` and ``tol`` are (3, 6)."""
    bad = (tol > 0) & (np.abs(error) > tol)
    if not bad.any():
        return None
    row, j = (int(i[0]) for i in np.nonzero(bad))
    what = ("position", "velocity", "acceleration")[row]
    return f"{names[j]} {what} error {error[row, j]:+.4g} exceeds the tolerance {tol[row, j]:.4g}"


@dataclass(frozen=True)
class _Faults:
    """Injected faults of one motion: taken from the parameters when the motion starts, so
    a parameter change never makes the simulated arm jump in the middle of one."""

    stalled: int | None = None      # joint index
    stall_after: float = 0.0        # s into the motion
    lagging: int | None = None      # joint index
    lag: float = 0.0                # s

    @classmethod
    def of(cls, s: "SimArmSettings", names: Sequence[str]) -> "_Faults":
        names = list(names)
        return cls(
            stalled=names.index(s.fault_stalled_joint) if s.fault_stalled_joint else None,
            stall_after=s.fault_stall_after,
            lagging=names.index(s.fault_lagging_joint) if s.fault_lagging_joint and s.fault_lag > 0 else None,
            lag=s.fault_lag)


def hand_guide_spline(times: np.ndarray, positions: np.ndarray, velocities: np.ndarray | None,
                      q_now: np.ndarray, *, speed: float, approach_time: float,
                      hold_before: float, hold_after: float) -> tuple[Spline, float, float]:
    """The commanded motion of a demonstration replayed as if a person dragged the arm.

    Parameters
    ----------
    times : ndarray, shape (m,)
        Demonstration stamps (s), m >= 2.
    positions : ndarray, shape (m, 6)
        Joint positions (rad) in the controller's joint order.
    velocities : ndarray, shape (m, 6), or None
        Recorded velocities (rad/s); finite differences when absent or not finite.
    q_now : ndarray, shape (6,)
        Where the arm is (the start of the approach).
    speed : float
        Playback speed factor.
    approach_time : float
        Seconds of a rest-to-rest move to the first pose; 0: the arm is placed there at
        once (the caller moves it).
    hold_before, hold_after : float
        Seconds at rest at the first pose before the drag and at the last one after it.

    Returns
    -------
    guide : Spline
    drag_start, drag_end : float
        Times (s, from the start of the guide) when the drag starts and ends.
    """
    t = np.asarray(times, float)
    q = np.asarray(positions, float)
    t = (t - t[0]) / speed
    if velocities is not None and np.all(np.isfinite(velocities)):
        v = np.asarray(velocities, float) * speed
    else:
        v = np.gradient(q, t, axis=0)
    # a drag starts and ends at rest: a recorded non-zero end velocity would make the
    # spline overshoot the demonstrated path while settling
    v = v.copy()
    v[0] = 0.0
    v[-1] = 0.0
    nan = np.full((1, 6), np.nan)
    rest = np.zeros((1, 6))
    parts_t, parts_q, parts_v, parts_a = [], [], [], []
    t0 = 0.0
    if approach_time > 0:
        # quintic rest-to-rest move to the first pose, then hold
        parts_t += [np.array([0.0])]
        parts_q += [np.asarray(q_now, float)[None]]
        parts_v += [rest]
        parts_a += [rest]
        t0 = approach_time
    hold_b = max(hold_before, 1e-3)
    parts_t += [np.array([t0]), t0 + hold_b + t]
    parts_q += [q[:1], q]
    parts_v += [rest, v]
    # demo samples are interpolated by cubic Hermite (no accelerations given)
    parts_a += [rest, np.full_like(q, np.nan)]
    end = t0 + hold_b + t[-1]
    if hold_after > 0:
        parts_t += [np.array([end + hold_after])]
        parts_q += [q[-1:]]
        parts_v += [rest]
        parts_a += [nan]
    all_t = np.concatenate(parts_t)
    keep = np.concatenate([[True], np.diff(all_t) > 1e-9])
    guide = Spline(all_t[keep], np.vstack(parts_q)[keep], np.vstack(parts_v)[keep],
                   np.vstack(parts_a)[keep])
    return guide, t0 + hold_b, end
