"""YAML text of the ROS messages ``ros2 topic pub`` takes (JointState, JointTrajectory).

Written by hand rather than with a YAML library so that the number format (fixed
decimals or the shortest round-trip repr) and the flow-style lists are exactly what
``ros2 topic pub`` users see in the samples; the result is valid YAML (tests parse it).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["joint_state_yaml", "joint_trajectory_yaml"]


def _fmt(x: float, digits: int | None = 6) -> str:
    return repr(float(x)) if digits is None else repr(round(float(x), digits))


def _comment_lines(comment: str) -> list[str]:
    return [f"# {c}" if c else "#" for c in comment.splitlines()]


def joint_state_yaml(names: Sequence[str], positions: np.ndarray, comment: str = "") -> str:
    """A ``sensor_msgs/msg/JointState`` (zero velocities) in the YAML ``ros2 topic pub`` takes.

    Parameters
    ----------
    names : sequence of str, length d
    positions : ndarray, shape (d,)
        Joint positions (rad), 6 decimals.
    comment : str, optional
        Lines put at the top as YAML comments.
    """
    lines = _comment_lines(comment) + [
        "header:",
        "  stamp: {sec: 0, nanosec: 0}",
        "  frame_id: ''",
        f"name: [{', '.join(names)}]",
        f"position: [{', '.join(_fmt(x) for x in positions)}]",
        f"velocity: [{', '.join('0.0' for _ in positions)}]",
        "effort: []",
    ]
    return "\n".join(lines) + "\n"


def joint_trajectory_yaml(
    names: Sequence[str],
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray | None = None,
    accelerations: np.ndarray | None = None,
    comment: str = "",
    digits: int | None = 6,
) -> str:
    """A ``trajectory_msgs/msg/JointTrajectory`` in the YAML ``ros2 topic pub`` takes.

    Parameters
    ----------
    names : sequence of str, length d
    times : ndarray, shape (n,)
        ``time_from_start`` of each point, s.
    positions : ndarray, shape (n, d)
    velocities, accelerations : ndarray, shape (n, d), optional
    comment : str, optional
        Lines put at the top as YAML comments (none by default).
    digits : int or None, default 6
        Decimals kept; None writes every float exactly (shortest round-trip repr).
    """
    lines = _comment_lines(comment) + [
        "header:",
        "  stamp: {sec: 0, nanosec: 0}",
        "  frame_id: ''",
        f"joint_names: [{', '.join(names)}]",
        "points:",
    ]
    for i, tt in enumerate(times):
        ns = int(round(float(tt) * 1e9))
        lines.append(f"- positions: [{', '.join(_fmt(x, digits) for x in positions[i])}]")
        if velocities is not None:
            lines.append(f"  velocities: [{', '.join(_fmt(x, digits) for x in velocities[i])}]")
        if accelerations is not None:
            lines.append(f"  accelerations: [{', '.join(_fmt(x, digits) for x in accelerations[i])}]")
        lines.append(f"  time_from_start: {{sec: {ns // 1_000_000_000}, nanosec: {ns % 1_000_000_000}}}")
    return "\n".join(lines) + "\n"
