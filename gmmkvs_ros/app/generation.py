"""What the generator node plans and answers, without ROS.

The node (:mod:`gmmkvs_ros.ros.nodes.generator`) is the adapter: it takes the joint states,
calls these functions and puts their results into service answers and diagnostics.

* :func:`refusal` says why nothing can be planned (no robot description, no model);
* :func:`plan_motion` plans from the measured state with the loaded skill and returns the
  tool path to preview (through FK for a joint-space skill);
* :func:`summary` and :func:`headline` are the JSON fields and the text of a ``~/generate``
  answer;
* :func:`health` is the level and message of the node's /diagnostics status.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from gmmkvs_ros.app.skill_slot import SlotSnapshot

__all__ = ["headline", "health", "plan_motion", "refusal", "summary"]


def refusal(snap: SlotSnapshot) -> str:
    """Why nothing can be planned with ``snap`` ("" when a skill is ready)."""
    if snap.description is None:
        return (f"no robot description: {snap.description_error}; start the driver's "
                "robot_state_publisher or set robot_description_source: file")
    if snap.skill is None:
        extra = f" ({snap.model_error})" if snap.model_error else ""
        return f"no model loaded{extra}; train one (call /learner/train) or set model_path"
    return ""


def plan_motion(skill: Any, q0: np.ndarray, v0: np.ndarray, *, velocity_scaling: float,
                acceleration_scaling: float, waypoint_period: float, workspace: Any,
                goal: Sequence[float] | None) -> tuple[Any, np.ndarray, dict[str, float]]:
    """Plan from the measured state (q0 (6,) rad, v0 (6,) rad/s) with ``skill``.

    Returns
    -------
    plan : gmmkvs_ros.robot.skill.Plan
    tool_path : ndarray (n, 3)
        The tool positions (m, base frame) to preview.
    timings : dict
        ``plan`` (s) and the skill's own timings.

    Raises
    ------
    gmmkvs_ros.robot.spaces.PlanningError
        The skill refused (its message says why).
    """
    t0 = time.perf_counter()
    plan = skill.plan(q0, velocity_scaling=velocity_scaling,
                      acceleration_scaling=acceleration_scaling, waypoint_period=waypoint_period,
                      current_velocities=v0, workspace=workspace, goal=goal)
    t_plan = time.perf_counter() - t0
    tool_path = plan.tool_path
    if tool_path is None:  # joint-space skill: preview the tool through FK
        tool_path = skill.space_.tool_positions(np.asarray(plan.trajectory.positions))
    timings = {"plan": t_plan, **{k: float(v) for k, v in dict(plan.timings).items()}}
    return plan, np.asarray(tool_path, dtype=float), timings


def summary(plan: Any, planned_with: dict, *, dry_run: bool, timings: dict,
            total_time: float, execution: dict | None) -> dict[str, Any]:
    """JSON fields of a ``~/generate`` answer for ``plan`` (model info ``planned_with``)."""
    times = np.asarray(plan.trajectory.times)
    ws = plan.workspace
    return {
        "duration": float(times[-1]),
        "points": int(times.shape[0]),
        "final_distance": float(plan.final_distance),
        "final_distance_unit": "m" if planned_with.get("space") == "cartesian" else "rad",
        "k": planned_with.get("k"),
        "model_path": planned_with.get("path"),
        "space": planned_with.get("space"),
        "dry_run": bool(dry_run),
        "published": not dry_run,
        "workspace": {"box": ws.box, "box_source": ws.box_source, "samples": ws.samples,
                      "notes": ws.notes},
        "timings": timings,
        "total_time": total_time,
        "execution": execution,
    }


def headline(fields: dict[str, Any], execution: str = "") -> str:
    """The text of a ``~/generate`` answer with :func:`summary` ``fields``."""
    text = (f"{'planned (dry run, not sent)' if fields['dry_run'] else 'sent'} trajectory: "
            f"{fields['duration']:.2f} s, {fields['points']} points, predicted final distance "
            f"to target {fields['final_distance']:.4g} {fields['final_distance_unit']}")
    return text + (f"; {execution}" if execution else "")


def health(snap: SlotSnapshot, *, conflict: str | None, state_error: str,
           state_age: float | None, max_state_age: float, checks_off: Sequence[str],
           dry_run: bool, topic: str) -> tuple[str, str]:
    """(level ``ok`` | ``warn`` | ``error``, message) of the generator's diagnostics."""
    if snap.description is None:
        return "warn", f"no robot description ({snap.description_error})"
    if conflict:
        return "error", f"{topic} is not one stream: {conflict}"
    if state_error:
        return "error", f"latest {topic} rejected: {state_error}"
    if not snap.info.get("loaded"):
        return "warn", "no model loaded"
    if state_age is None or state_age > max_state_age:
        return "warn", "no fresh joint states"
    if checks_off:
        return "warn", f"ready, but {' and '.join(checks_off)} OFF"
    return "ok", "ready" + (" (dry run)" if dry_run else "")
