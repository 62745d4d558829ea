"""Conversions between numpy arrays / core dataclasses and ROS 2 messages.

This is the only module that knows both sides: :mod:`gmmkvs_ros.core` never sees a ROS
type, and the nodes never build messages field by field.

* ``sensor_msgs/JointState``  <-> arrays in a fixed joint order (messages may list the
  joints in any order; the arm's order is restored by name),
* ``trajectory_msgs/JointTrajectory`` <-> :class:`gmmkvs_ros.robot.timing.JointTrajectory`
  (``header.stamp`` 0 = "start now", all joints, velocities in every point),
* a planned tool path (n, 3) -> ``nav_msgs/Path`` and ``visualization_msgs/MarkerArray``,
* ``std_srvs/Trigger`` response messages carrying a JSON payload.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from trajectory_msgs.msg import JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from gmmkvs_ros.robot.kinematics import DEFAULT_BASE_FRAME
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.errors import RosError

__all__ = [
    "JointNameError",
    "JointStateSample",
    "joint_name_mismatch",
    "joint_state_to_arrays",
    "joint_state_msg",
    "duration_from_seconds",
    "seconds_from_duration",
    "time_from_seconds",
    "seconds_from_time",
    "trajectory_to_msg",
    "msg_to_trajectory",
    "tool_path_to_path_msg",
    "tool_path_markers",
    "trigger_message",
    "parse_trigger_message",
]

_NS = 1_000_000_000


class JointNameError(RosError, ValueError):
    """A message's joint names do not match the arm's (missing, unknown or repeated)."""


@dataclass(frozen=True)
class JointStateSample:
    """One JointState as arrays in the arm's joint order.

    Attributes
    ----------
    stamp : float
        ``header.stamp`` in seconds.
    positions : ndarray, shape (d,)
    velocities : ndarray, shape (d,) or None
        None when the message carries no velocities, or not one per joint name.
    velocity_problem : str
        Why ``velocities`` is None (``"no velocities"``, or the length mismatch), empty
        when they are given. A reader that needs speeds must estimate them or refuse;
        it must never take a missing velocity as rest.
    """

    stamp: float
    positions: np.ndarray
    velocities: np.ndarray | None
    velocity_problem: str = ""


def joint_name_mismatch(names: Sequence[str], expected: Sequence[str] = JOINT_NAMES) -> str | None:
    """Describe how ``names`` differ from the ``expected`` set, or None if they match.

    Extra joints are tolerated (a driver may publish grippers too); missing or repeated
    expected joints are not.  Linear time in ``len(names)`` (one pass with a counter and
    set look-ups): a message with tens of thousands of names must not stall a node.
    The message lists at most a few names of each kind, so it stays short too.
    """
    from collections import Counter

    names = list(names)
    counts = Counter(names)
    wanted = set(expected)
    missing = [n for n in expected if n not in counts]
    repeated = sorted(n for n, c in counts.items() if c > 1)
    if not missing and not repeated:
        return None
    parts = []
    if missing:
        parts.append("missing " + _few(missing))
    if repeated:
        parts.append("repeated " + _few(repeated))
    unknown = [n for n in counts if n not in wanted]
    if unknown:
        parts.append("unknown " + _few(unknown))
    got = _few(names) if names else "none"
    return (
        "joint names do not match the arm: " + "; ".join(parts)
        + f" (expected {', '.join(expected)}; got {got})"
    )


def _few(items: Sequence[str], limit: int = 12) -> str:
    """``a, b, c`` or ``a, b, ... (+N more)``: names in messages stay readable."""
    if len(items) <= limit:
        return ", ".join(items)
    return ", ".join(items[:limit]) + f", ... (+{len(items) - limit} more)"


def joint_state_to_arrays(
    msg: JointState, joint_names: Sequence[str] = JOINT_NAMES
) -> JointStateSample:
    """Positions (and velocities) of ``msg`` reordered to ``joint_names``.

    Velocities are optional in a JointState: when the field is empty or its length differs
    from ``name``'s, ``velocities`` is None and ``velocity_problem`` says which.

    Raises
    ------
    JointNameError
        A joint of ``joint_names`` is missing or repeated, or ``position`` is shorter
        than ``name``.
    """
    names = list(msg.name)
    problem = joint_name_mismatch(names, joint_names)
    if problem:
        raise JointNameError(problem)
    if len(msg.position) != len(names):
        raise JointNameError(
            f"JointState has {len(names)} names but {len(msg.position)} positions; "
            "the publisher must fill one position per joint name"
        )
    index = [names.index(n) for n in joint_names]
    pos = np.asarray(msg.position, dtype=float)[index]
    vel, problem = None, ""
    if len(msg.velocity) == len(names):
        vel = np.asarray(msg.velocity, dtype=float)[index]
    elif len(msg.velocity) == 0:
        problem = "no velocities"
    else:
        problem = (f"JointState has {len(names)} names but {len(msg.velocity)} velocities "
                   "(malformed; ignored)")
    return JointStateSample(seconds_from_time(msg.header.stamp), pos, vel, problem)


def joint_state_msg(
    positions: Sequence[float] | np.ndarray,
    velocities: Sequence[float] | np.ndarray | None = None,
    joint_names: Sequence[str] = JOINT_NAMES,
    stamp: Time | float | None = None,
    frame_id: str = "",
    efforts: Sequence[float] | np.ndarray | None = None,
) -> JointState:
    """A JointState with ``positions`` (d,) and optional ``velocities`` / ``efforts`` (d,)."""
    pos = np.asarray(positions, dtype=float).reshape(-1)
    if pos.shape[0] != len(joint_names):
        raise ValueError(f"{pos.shape[0]} positions for {len(joint_names)} joint names")
    msg = JointState()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp if isinstance(stamp, Time) else time_from_seconds(float(stamp))
    msg.name = list(joint_names)
    msg.position = pos.tolist()
    if velocities is not None:
        vel = np.asarray(velocities, dtype=float).reshape(-1)
        if vel.shape != pos.shape:
            raise ValueError(f"{vel.shape[0]} velocities for {pos.shape[0]} positions")
        msg.velocity = vel.tolist()
    if efforts is not None:
        eff = np.asarray(efforts, dtype=float).reshape(-1)
        if eff.shape != pos.shape:
            raise ValueError(f"{eff.shape[0]} efforts for {pos.shape[0]} positions")
        msg.effort = eff.tolist()
    return msg


def _split_ns(seconds: float, what: str) -> tuple[int, int]:
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"{what} must be a finite number of seconds >= 0, got {seconds!r}")
    # Round once in integer nanoseconds so 0.1 s becomes exactly 100000000 ns.
    return divmod(int(round(seconds * _NS)), _NS)


def duration_from_seconds(seconds: float) -> Duration:
    """``builtin_interfaces/Duration`` for ``seconds`` >= 0, rounded to the nanosecond."""
    sec, nsec = _split_ns(seconds, "a duration")
    return Duration(sec=sec, nanosec=nsec)


def seconds_from_duration(d: Duration) -> float:
    """Seconds of a ``builtin_interfaces/Duration``."""
    return d.sec + d.nanosec * 1e-9


def time_from_seconds(seconds: float) -> Time:
    """``builtin_interfaces/Time`` for ``seconds`` >= 0 since the epoch."""
    sec, nsec = _split_ns(seconds, "a time stamp")
    return Time(sec=sec, nanosec=nsec)


def seconds_from_time(t: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return t.sec + t.nanosec * 1e-9


def uuid_text(uuid: Sequence[int] | bytes) -> str:
    """An action goal id (unique_identifier_msgs/UUID ``uuid``, 16 bytes) as canonical text."""
    import uuid as _uuid

    return str(_uuid.UUID(bytes=bytes(bytearray(uuid))))


def trajectory_to_msg(traj: Any, joint_names: Sequence[str] | None = JOINT_NAMES) -> JointTrajectoryMsg:
    """Controller message of a :class:`gmmkvs_ros.robot.timing.JointTrajectory`.

    ``header.stamp`` stays 0 ("start now"); every point carries positions and
    velocities, and accelerations when the trajectory has them.

    Parameters
    ----------
    traj : gmmkvs_ros.robot.timing.JointTrajectory
        ``joint_names`` (d,), ``times`` (n,) strictly increasing seconds from the start,
        ``positions`` (n, d), ``velocities`` (n, d), ``accelerations`` (n, d) or None.
    joint_names : sequence of str or None
        The controller's joints: the trajectory must name exactly these (any order),
        since the controller rejects partial goals. None skips the check.

    Raises
    ------
    JointNameError
        The trajectory's joints are not exactly ``joint_names``.
    ValueError
        Shapes disagree, a value is not finite or times do not increase.
    """
    names = list(traj.joint_names)
    if joint_names is not None and (len(names) != len(joint_names) or set(names) != set(joint_names)):
        raise JointNameError(
            f"trajectory joints {names} are not the controller's {list(joint_names)}: "
            "the controller rejects partial or unknown joints"
        )
    t = np.asarray(traj.times, dtype=float).reshape(-1)
    q = np.asarray(traj.positions, dtype=float)
    v = np.asarray(traj.velocities, dtype=float)
    a = None if traj.accelerations is None else np.asarray(traj.accelerations, dtype=float)
    n, d = t.shape[0], len(names)
    for label, arr in (("positions", q), ("velocities", v), ("accelerations", a)):
        if arr is None:
            continue
        if arr.shape != (n, d):
            raise ValueError(f"trajectory {label} have shape {arr.shape}; expected ({n}, {d})")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"trajectory {label} contain NaN or inf")
    if n == 0:
        raise ValueError("trajectory has no points; the controller rejects empty trajectories")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0) or t[0] < 0:
        raise ValueError("trajectory times must be finite, >= 0 and strictly increasing")
    msg = JointTrajectoryMsg()
    msg.joint_names = names
    points = []
    for i in range(n):
        p = JointTrajectoryPoint()
        p.positions = q[i].tolist()
        p.velocities = v[i].tolist()
        if a is not None:
            p.accelerations = a[i].tolist()
        p.time_from_start = duration_from_seconds(float(t[i]))
        points.append(p)
    msg.points = points
    return msg


def msg_to_trajectory(msg: JointTrajectoryMsg, joint_names: Sequence[str] = JOINT_NAMES):
    """Core :class:`~gmmkvs_ros.robot.timing.JointTrajectory` of a controller message.

    Joints are reordered to ``joint_names``. Velocities are zeros unless every point
    has them (a positions-only trajectory); accelerations are None unless every point
    has them.

    Raises
    ------
    JointNameError
        The message's joints are not exactly ``joint_names`` (in any order).
    ValueError
        Points have inconsistent sizes.
    """
    from gmmkvs_ros.robot.timing import JointTrajectory  # core dataclass, no ROS inside

    names = list(msg.joint_names)
    if sorted(names) != sorted(joint_names):
        raise JointNameError(
            joint_name_mismatch(names, joint_names)
            or f"unknown joints {sorted(set(names) - set(joint_names))}; expected {list(joint_names)}"
        )
    d = len(names)
    index = [names.index(n) for n in joint_names]
    n = len(msg.points)
    t = np.empty(n)
    q = np.empty((n, d))
    v = np.zeros((n, d))
    a = np.zeros((n, d))
    have_v = all(len(p.velocities) == d for p in msg.points)
    have_a = n > 0 and all(len(p.accelerations) == d for p in msg.points)
    for i, p in enumerate(msg.points):
        if len(p.positions) != d:
            raise ValueError(f"point {i} has {len(p.positions)} positions for {d} joints")
        t[i] = seconds_from_duration(p.time_from_start)
        q[i] = np.asarray(p.positions)[index]
        if have_v:
            v[i] = np.asarray(p.velocities)[index]
        if have_a:
            a[i] = np.asarray(p.accelerations)[index]
    return JointTrajectory(
        joint_names=tuple(joint_names),
        times=t,
        positions=q,
        velocities=v,
        accelerations=a if have_a else None,
    )


def _check_path(tool_path: np.ndarray) -> np.ndarray:
    p = np.asarray(tool_path, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"tool path must have shape (n, 3); got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("tool path contains NaN or inf")
    return p


def tool_path_to_path_msg(
    tool_path: np.ndarray,
    frame_id: str = DEFAULT_BASE_FRAME,
    stamp: Time | None = None,
    orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
) -> Path:
    """``nav_msgs/Path`` of a tool path (n, 3) in metres, all poses with one orientation."""
    p = _check_path(tool_path)
    msg = Path()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    poses = []
    for xyz in p:
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(c) for c in xyz)
        (ps.pose.orientation.x, ps.pose.orientation.y,
         ps.pose.orientation.z, ps.pose.orientation.w) = (float(c) for c in orientation_xyzw)
        poses.append(ps)
    msg.poses = poses
    return msg


def tool_path_markers(
    tool_path: np.ndarray,
    frame_id: str = DEFAULT_BASE_FRAME,
    stamp: Time | None = None,
    ns: str = "gmmkvs_plan",
    line_width: float = 0.005,
    color_rgba: Sequence[float] = (0.1, 0.6, 1.0, 1.0),
) -> MarkerArray:
    """Markers of a tool path (n, 3): clear the namespace, a line strip, start and end spheres.

    The first marker is DELETEALL so a shorter new plan leaves no stale pieces behind.
    """
    p = _check_path(tool_path)
    clear = Marker(action=Marker.DELETEALL, ns=ns)
    clear.header.frame_id = frame_id
    markers = [clear]

    def base(mid: int, mtype: int) -> Marker:
        m = Marker(ns=ns, id=mid, type=mtype, action=Marker.ADD)
        m.header.frame_id = frame_id
        if stamp is not None:
            m.header.stamp = stamp
        m.pose.orientation.w = 1.0
        return m

    line = base(0, Marker.LINE_STRIP)
    line.scale.x = float(line_width)
    line.color = ColorRGBA(r=float(color_rgba[0]), g=float(color_rgba[1]),
                           b=float(color_rgba[2]), a=float(color_rgba[3]))
    line.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in p]
    markers.append(line)
    if len(p):
        for mid, xyz, rgba in ((1, p[0], (0.1, 0.9, 0.1, 1.0)), (2, p[-1], (0.9, 0.1, 0.1, 1.0))):
            s = base(mid, Marker.SPHERE)
            s.scale.x = s.scale.y = s.scale.z = 4 * float(line_width)
            s.pose.position = Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))
            s.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
            markers.append(s)
    return MarkerArray(markers=markers)


_SEP = " | "


def trigger_message(headline: str, fields: Mapping[str, Any] | None = None) -> str:
    """Trigger response text: a human headline, then ``" | "`` and a JSON object.

    Example: ``recorded demo_0003 (4.21 s, 842 messages, 0 drops) | {"name": ...}``.
    Read it back with :func:`parse_trigger_message`.
    """
    if not fields:
        return headline
    return headline + _SEP + json.dumps(dict(fields), sort_keys=True, default=_json_default)


def parse_trigger_message(message: str) -> dict[str, Any]:
    """The JSON fields of a :func:`trigger_message` (empty dict if there are none)."""
    if _SEP not in message:
        return {}
    try:
        value = json.loads(message.rsplit(_SEP, 1)[1])
    except json.JSONDecodeError:
        return {}
    return value if isinstance(value, dict) else {}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
