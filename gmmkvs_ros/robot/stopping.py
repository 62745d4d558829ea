"""What ``~/stop`` brakes from and what it answers (no ROS imports).

The generator node's ``~/stop`` is a thin adapter over this module and
:mod:`gmmkvs_ros.robot.braking`:

* :func:`brake_source` picks the state the braking plan starts from: the last good
  measured joint state when it is fresh, else the controller's setpoint of the last
  trajectory the node sent, else nothing;
* :func:`stop_action` decides between braking and canceling: with a goal active on the
  controller, a braking goal preempts it (joint_trajectory_controller replaces an active
  goal by a newly accepted one), but only from a MEASURED state; without one the goal is
  canceled (the controller then holds), since a setpoint is no measurement of where a
  preempted or aborted arm really is;
* :func:`stop_summary` is the answer of a sent braking plan (headline and JSON fields).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gmmkvs_ros.robot.braking import BrakingPlan
from gmmkvs_ros.robot.state_monitor import JointStateMonitor

__all__ = ["BrakeSource", "brake_source", "stop_action", "stop_summary"]


@dataclass(frozen=True)
class BrakeSource:
    """The state a stop brakes from.

    Attributes
    ----------
    positions, velocities : ndarray (6,)
        rad and rad/s, in the monitor's joint order.
    how : str
        Where they come from, for the answer and the log.
    measured : bool
        True for a fresh measured joint state; False for the controller's setpoint.
    """

    positions: np.ndarray
    velocities: np.ndarray
    how: str
    measured: bool


def brake_source(monitor: JointStateMonitor, commanded: tuple[np.ndarray, np.ndarray] | None,
                 now: float, max_state_age: float) -> BrakeSource | None:
    """The state a stop brakes from, or None when nothing is known.

    1. the last GOOD joint state if it is younger than ``max_state_age`` (whatever came
       after it: a gripper's message, a malformed one), moved on by its age at its
       velocity (the latency a real stream has); its velocity as published, else estimated
       from positions, else the controller's setpoint velocity, else zero. Also while two
       streams of the arm's joints are seen (the answer says so): the setpoint of a
       trajectory sent long ago is no better a guess, and a stale stream is rejected by
       its stamps before it can become the good state;
    2. else the controller's setpoint from the last trajectory sent (``commanded``: q (6,),
       v (6,); a hold at its last point once it has ended);
    3. else None.

    Parameters
    ----------
    monitor : JointStateMonitor
        The node's joint state monitor.
    commanded : (q (6,), v (6,)) or None
        The controller's setpoint now (:func:`~gmmkvs_ros.robot.braking.commanded_state`).
    now : float
        Monotonic seconds, the clock of the monitor's receive times.
    max_state_age : float
        Oldest usable joint state (s since it was received).
    """
    good = monitor.last_good()
    conflict = monitor.conflict(now)
    warn = f"; WARNING: {conflict}" if conflict else ""
    if good is not None and now - good.received <= max_state_age:
        age = now - good.received
        v, _, source = monitor.velocities_of(good)
        if v is None:
            if commanded is not None:
                v, source = commanded[1], f"{source}: the setpoint velocity of the last trajectory sent"
            else:
                v, source = np.zeros_like(good.positions), (
                    f"{source}, nothing sent by this node: velocity taken as zero")
        return BrakeSource(good.positions + v * age, v, (
            f"the last good joint state ({age * 1e3:.0f} ms old, velocities {source}){warn}"), True)
    if commanded is not None:
        what = ("none received" if good is None else
                f"the last good one is {now - good.received:.3f} s old")
        return BrakeSource(commanded[0], commanded[1], (
            f"the controller's setpoint of the last trajectory sent (no usable joint state: {what})"),
            False)
    return None


def stop_action(goal_active: bool, source: BrakeSource | None) -> str:
    """``"brake"`` or ``"cancel"``: how a stop stops.

    ``"cancel"`` when a controller goal is active and no measured state is usable
    (``source`` None or a setpoint): the braking plan would start from a guess. Otherwise
    ``"brake"`` (a braking goal preempts an active goal; without a goal the braking plan is
    the only way to stop, from the setpoint when nothing was measured). The caller brakes
    when a cancel fails, and cancels when braking is impossible or fails.
    """
    if goal_active and (source is None or not source.measured):
        return "cancel"
    return "brake"


def stop_summary(plan: BrakingPlan, source: BrakeSource,
                 execution: dict[str, Any] | None = None,
                 preempted: str = "") -> tuple[str, dict[str, Any]]:
    """(headline, fields) of the answer to a stop that sent ``plan`` from ``source``.

    ``execution``: the braking goal's ``~/execution`` record (action), ``preempted``: the id
    of the goal it replaced.
    """
    what = ("holding the current position" if plan.mode == "hold"
            else f"braking to rest over {plan.duration:.3f} s")
    headline = f"{what} (from {source.how})"
    if preempted:
        headline += f"; braking goal preempts goal {preempted[:8]}"
    if plan.notes:
        headline += f"; WARNING: {'; '.join(plan.notes)}"
    fields = {"mode": plan.mode, "positions": plan.stop_positions.tolist(),
              "time_from_start": plan.duration, "from_positions": source.positions.tolist(),
              "from_velocities": source.velocities.tolist(), "source": source.how,
              "measured": source.measured, "notes": plan.notes,
              "peak_deceleration": plan.peak_deceleration.tolist(),
              "preempted": preempted or None, "execution": execution}
    return headline, fields
