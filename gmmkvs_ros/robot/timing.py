"""Time parameterisation of joint paths (no ROS imports).

* :func:`time_parameterize` turns a geometric joint path (m, 6) into a
  :class:`JointTrajectory` sampled every ``waypoint_period`` seconds, with positions,
  velocities and accelerations at every point (so joint_trajectory_controller interpolates
  quintic, not linear), within the velocity limits x ``velocity_scaling`` and acceleration
  limits x ``acceleration_scaling``, starting and ending at rest (final velocity and
  acceleration exactly zero). An optional approach segment goes from the measured state to
  the first path point. Default method ``"spline"``: a cubic spline through the waypoints
  over joint-space arc length, and a time-optimal speed profile along it computed by a
  forward/backward pass on a dense grid with a conservative split of the acceleration
  budget between path acceleration and curvature, then averaged over a short moving
  window so the acceleration is continuous. ``"toppra"`` uses the toppra library
  (TOPP-RA) on the same spline; docs/kinematics.md compares the two with figures.
The gate every trajectory passes before the arm,
:func:`~gmmkvs_ros.robot.gate.validate_joint_trajectory`, and
:func:`~gmmkvs_ros.robot.gate.sample_trajectory` (the controller's interpolated motion) live
in :mod:`gmmkvs_ros.robot.gate`; timing uses the gate's
:func:`~gmmkvs_ros.robot.gate.motion_bounds` to keep its output inside the limits as executed.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.robot.gate import motion_bounds
from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.errors import RobotError

__all__ = [
    "JointLimits",
    "JointTrajectory",
    "TimingError",
    "load_joint_limits",
    "time_parameterize",
]

_METHODS = ("spline", "toppra")


class TimingError(RobotError, ValueError):
    """Bad input to time parameterisation or limit loading (the message says what to fix)."""


# ---------------------------------------------------------------------------- limits
@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, arrays of shape (6,) in ``joint_names`` order.

    Attributes
    ----------
    lower, upper : ndarray (6,)
        Position limits (rad).
    velocity : ndarray (6,)
        Velocity limits (rad/s).
    acceleration : ndarray (6,)
        Acceleration limits (rad/s^2).
    joint_names : tuple of str
    velocity_scaling, acceleration_scaling : float
        Defaults in (0, 1] used when a caller passes none.
    position_margin : float
        Distance (rad) waypoints keep from every position limit.
    start_tolerance : float
        Largest per-joint distance (rad) of the first point from the measured state.
    waypoint_period : float
        Default resampling period (s).
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    joint_names: tuple[str, ...] = JOINT_NAMES
    velocity_scaling: float = 0.3
    acceleration_scaling: float = 0.3
    position_margin: float = 0.02
    start_tolerance: float = 0.01
    waypoint_period: float = 0.01

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "acceleration"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (len(self.joint_names),) or not np.all(np.isfinite(arr)):
                raise TimingError(
                    f"JointLimits.{name} must be {len(self.joint_names)} finite numbers, got {arr!r}"
                )
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        if np.any(self.lower >= self.upper):
            raise TimingError("every lower position limit must be below the upper one")
        if np.any(self.velocity <= 0) or np.any(self.acceleration <= 0):
            raise TimingError("velocity and acceleration limits must be positive")
        _check_scaling("velocity_scaling", self.velocity_scaling)
        _check_scaling("acceleration_scaling", self.acceleration_scaling)
        if not (self.position_margin >= 0 and self.start_tolerance >= 0 and self.waypoint_period > 0):
            raise TimingError(
                "position_margin and start_tolerance must be >= 0 and waypoint_period > 0"
            )

    def scaled(self, velocity_scaling: float | None = None,
               acceleration_scaling: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scaled (velocity (6,), acceleration (6,)) limits; None means this object's default."""
        vs = self.velocity_scaling if velocity_scaling is None else velocity_scaling
        as_ = self.acceleration_scaling if acceleration_scaling is None else acceleration_scaling
        _check_scaling("velocity_scaling", vs)
        _check_scaling("acceleration_scaling", as_)
        return self.velocity * vs, self.acceleration * as_


def _check_scaling(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 < value <= 1.0):
        raise TimingError(f"{name} must be in (0, 1], got {value!r}")


def load_joint_limits(path: str | Path | None = None, urdf: str | Path | None = None, *,
                      kinematics: ArmKinematics | None = None) -> JointLimits:
    """Limits from ``config/joint_limits.yaml`` and the URDF.

    Position and velocity limits come from the URDF (the YAML's ``max_velocity`` is used
    only where it is stricter); acceleration limits, scaling defaults, margin, start
    tolerance and waypoint period from the YAML.

    Parameters
    ----------
    path : str or Path, optional
        YAML file (MoveIt ``joint_limits`` layout). Default ``config/joint_limits.yaml``.
    urdf : str or Path, optional
        URDF path or XML. Default ``config/aubo_c5.urdf``.
    kinematics : ArmKinematics, optional
        An already built model of the arm (e.g. of the robot's own description), used
        instead of ``urdf``.
    """
    import yaml

    if path is None:
        from gmmkvs_ros.data.paths import config_path

        path = config_path("joint_limits.yaml")
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as err:
        raise TimingError(f"cannot read joint limits file {path}: {err}") from err
    except yaml.YAMLError as err:
        raise TimingError(f"{path} is not valid YAML ({err}); fix the syntax") from err
    if not isinstance(doc, dict) or not isinstance(doc.get("joint_limits"), dict):
        raise TimingError(f"{path} needs a 'joint_limits:' mapping with one entry per joint")
    kin = kinematics if kinematics is not None else ArmKinematics(urdf)
    table = doc["joint_limits"]
    vel = kin.velocity_limits.copy()
    acc = np.empty(6)
    for i, name in enumerate(kin.joint_names):
        entry = table.get(name)
        if not isinstance(entry, dict) or "max_acceleration" not in entry:
            raise TimingError(
                f"{path}: joint {name!r} has no max_acceleration; add "
                f"'joint_limits: {name}: max_acceleration: <rad/s^2>'"
            )
        acc[i] = float(entry["max_acceleration"])
        if entry.get("max_velocity") is not None:
            vel[i] = min(vel[i], float(entry["max_velocity"]))
    kwargs = {}
    for key, field_name in (
        ("default_velocity_scaling_factor", "velocity_scaling"),
        ("default_acceleration_scaling_factor", "acceleration_scaling"),
        ("position_margin", "position_margin"),
        ("start_tolerance", "start_tolerance"),
        ("waypoint_period", "waypoint_period"),
    ):
        if doc.get(key) is not None:
            kwargs[field_name] = float(doc[key])
    try:
        return JointLimits(kin.lower, kin.upper, vel, acc, kin.joint_names, **kwargs)
    except TimingError as err:
        raise TimingError(f"{path}: {err}") from err


# ---------------------------------------------------------------------------- trajectory
@dataclass
class JointTrajectory:
    """A joint trajectory as the controller receives it.

    Attributes
    ----------
    joint_names : tuple of str
    times : ndarray (n,)
        ``time_from_start`` of each point (s), strictly increasing, first > 0.
    positions, velocities : ndarray (n, 6)
    accelerations : ndarray (n, 6) or None
    """

    joint_names: tuple[str, ...]
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray | None = None

    @property
    def duration(self) -> float:
        """``time_from_start`` of the last point (s)."""
        return float(self.times[-1]) if len(self.times) else 0.0

    def __len__(self) -> int:
        return len(self.times)


# ---------------------------------------------------------------------------- timing core
def _clean_path(path: np.ndarray, min_spacing: float = 1e-9) -> np.ndarray:
    """Thin a path so consecutive points are >= ``min_spacing`` apart (joint-space arc).

    Arc length must strictly increase for the spline, and points much closer than the path
    bends (a converged rollout creeping towards its target, IK noise at the tolerance
    level) would read as huge curvature. A point is kept once the arc length walked since
    the last kept point reaches ``min_spacing``; the first and last points always stay.
    """
    if len(path) < 2:
        return path
    d = np.diff(path, axis=0)
    step = np.sqrt(np.einsum("ij,ij->i", d, d)).tolist()
    keep = [0]
    acc = 0.0
    for i, st in enumerate(step, start=1):
        acc += st
        if acc >= min_spacing:
            keep.append(i)
            acc = 0.0
    last = len(path) - 1
    if keep[-1] != last:
        if len(keep) > 1 and acc < min_spacing:
            keep[-1] = last  # end exactly on the last point
        else:
            keep.append(last)
    out = path[keep]
    if len(out) > 1:
        dd = np.diff(out, axis=0)
        if np.any(np.einsum("ij,ij->i", dd, dd) <= 1e-24):
            # only after back-and-forth creeping: drop zero-length chords
            ok = np.concatenate([[True], np.einsum("ij,ij->i", dd, dd) > 1e-24])
            ok[-1] = True
            out = out[ok]
            if len(out) > 1 and np.dot(out[-1] - out[-2], out[-1] - out[-2]) <= 1e-24:
                out = np.delete(out, -2, axis=0)
    return out


def _spline(path: np.ndarray) -> tuple[CubicSpline, np.ndarray]:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    bc = "natural" if len(path) > 2 else "not-a-knot"
    return CubicSpline(s, path, bc_type=bc, axis=0), s


def _grid(knots: np.ndarray, min_points: int = 400) -> np.ndarray:
    """Knots refined so a sparse path is still checked between its waypoints."""
    r = max(1, int(math.ceil(min_points / max(len(knots) - 1, 1))))
    if r == 1:
        return knots
    frac = np.linspace(0.0, 1.0, r, endpoint=False)
    g = (knots[:-1, None] + np.diff(knots)[:, None] * frac[None, :]).ravel()
    return np.concatenate([g, knots[-1:]])


def _profile_spline(sp: CubicSpline, s: np.ndarray, vmax: np.ndarray, amax: np.ndarray):
    """Speed profile along the path: grid (N,), path speed sd (N,), times t (N,)."""
    g = _grid(s)
    d1 = np.abs(sp(g, 1))
    d2 = np.abs(sp(g, 2))
    tiny = 1e-12
    # sd^2 bounded by velocity limits and by half the acceleration budget for curvature
    x_v = np.min((vmax / np.maximum(d1, tiny)) ** 2, axis=1)
    x_c = np.min(amax / (2.0 * np.maximum(d2, tiny)), axis=1)
    x_lim = np.minimum(x_v, x_c)
    # the rest of the budget bounds the path acceleration |sdd|
    sdd = np.min((amax - d2 * x_lim[:, None]) / np.maximum(d1, tiny), axis=1)
    sdd = np.maximum(sdd, 0.0)
    ds = np.diff(g)
    step = 2.0 * ds * np.minimum(sdd[:-1], sdd[1:])
    n = len(g)
    x = x_lim.copy()
    x[0] = x[-1] = 0.0
    xl = x.tolist()
    st = step.tolist()
    for k in range(n - 1):  # forward: accelerate as hard as allowed
        v = xl[k] + st[k]
        if v < xl[k + 1]:
            xl[k + 1] = v
    for k in range(n - 2, -1, -1):  # backward: brake in time
        v = xl[k + 1] + st[k]
        if v < xl[k]:
            xl[k] = v
    sd = np.sqrt(np.maximum(np.asarray(xl), 0.0))
    denom = sd[:-1] + sd[1:]
    if np.any(denom <= 0):
        raise TimingError("the path cannot be timed: zero admissible speed (check the limits)")
    dt = 2.0 * ds / denom
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return g, sd, t


def _law(g, sd, t, u):
    """Base time law at times u (clamped to rest outside [0, T]): s, sdot, sddot, int_0^u s."""
    T, L = float(t[-1]), float(g[-1])
    uc = np.clip(u, 0.0, T)
    k = np.clip(np.searchsorted(t, uc, side="right") - 1, 0, len(g) - 2)
    ds = np.diff(g)
    sdd_all = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)  # constant on each interval
    h = np.diff(t)
    cum = np.concatenate([[0.0], np.cumsum(g[:-1] * h + 0.5 * sd[:-1] * h**2 + sdd_all * h**3 / 6.0)])
    tau = uc - t[k]
    sdd = sdd_all[k]
    s = np.minimum(g[k] + sd[k] * tau + 0.5 * sdd * tau**2, L)
    sdot = np.maximum(sd[k] + sdd * tau, 0.0)
    integ = cum[k] + g[k] * tau + 0.5 * sd[k] * tau**2 + sdd * tau**3 / 6.0
    before, after = u < 0.0, u > T
    s = np.where(before, 0.0, s)
    sdot = np.where(before | after, 0.0, sdot)
    sdd = np.where(before | after, 0.0, sdd)
    integ = np.where(before, 0.0, np.where(after, cum[-1] + L * (u - T), integ))
    return s, sdot, sdd, integ


def _sample_spline(sp, g, sd, t, period, stretch=1.0, smoothing=0.0):
    """Resample the profile every ``period`` s.

    The time law s(t) is slowed down uniformly by ``stretch`` (at least; rounded so the
    end falls on a whole period), then averaged over a moving window of ``smoothing``
    seconds: the mean of an admissible speed/acceleration over the window is itself
    within the same bounds, and the averaged law has continuous acceleration (bounded
    jerk), so the controller's quintic between samples no longer rounds off steps.
    The motion gets ``smoothing`` seconds longer and still starts and ends at rest.
    """
    T = float(t[-1])
    W = float(smoothing)
    n = max(1, int(math.ceil((stretch * T + W) / period - 1e-9)))
    c = (n * period - W) / T  # >= stretch: slowing down uniformly keeps every limit
    tau = np.arange(n + 1) * period
    if W > 0:
        s1, v1, _, i1 = _law(g, sd, t, tau / c)
        s0, v0, _, i0 = _law(g, sd, t, (tau - W) / c)
        S = np.clip(c * (i1 - i0) / W, 0.0, g[-1])
        Sd = (s1 - s0) / W
        Sdd = (v1 - v0) / (c * W)
    else:
        S, v, a, _ = _law(g, sd, t, tau / c)
        Sd, Sdd = v / c, a / c**2
    S[-1] = g[-1]
    d1, d2 = sp(S, 1), sp(S, 2)
    pos = sp(S)
    vel = d1 * Sd[:, None]
    acc = d1 * Sdd[:, None] + d2 * (Sd**2)[:, None]
    return tau, pos, vel, acc


def _toppra_profile(path, vmax, amax):
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    logging.getLogger("toppra").setLevel(logging.ERROR)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    ss = s / s[-1]
    geo = ta.SplineInterpolator(ss, path)
    vlim = np.vstack([-vmax, vmax]).T
    alim = np.vstack([-amax, amax]).T
    inst = algo.TOPPRA(
        [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim)],
        geo, parametrizer="ParametrizeConstAccel",
    )
    traj = inst.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise TimingError("toppra found no feasible time parameterisation for this path")
    return traj


def _sample_toppra(traj, period, stretch=1.0):
    T = float(traj.duration)
    n = max(1, int(math.ceil(stretch * T / period - 1e-9)))
    c = n * period / T
    tt = np.arange(n + 1) * period / c
    tt[-1] = T
    return (np.arange(n + 1) * period, traj(tt), traj(tt, 1) / c, traj(tt, 2) / c**2)


def _segment_profile(path: np.ndarray, vmax, amax, method, min_spacing=1e-9):
    """Rest-to-rest timing law of one path (sampled later, possibly slowed down)."""
    path = _clean_path(path, min_spacing)
    if len(path) == 1:
        return ("point", path)
    if method == "toppra":
        return ("toppra", path, _toppra_profile(path, vmax, amax))
    sp, s = _spline(path)
    return ("spline", path, sp, *_profile_spline(sp, s, vmax * _HEADROOM, amax * _HEADROOM))


def _sample_segment(prof, period, stretch, smoothing=0.0):
    """(t (n,), pos (n,6), vel (n,6), acc (n,6)) with t[0] = 0, at rest at both ends."""
    if prof[0] == "point":
        z = np.zeros((1, prof[1].shape[1]))
        return np.zeros(1), prof[1].copy(), z, z.copy()
    if prof[0] == "toppra":
        t, pos, vel, acc = _sample_toppra(prof[2], period, stretch)
    else:
        t, pos, vel, acc = _sample_spline(*prof[2:], period, stretch, smoothing)
    path = prof[1]
    # exact rest at both ends and exact end points (the controller checks the final velocity)
    pos[0], pos[-1] = path[0], path[-1]
    vel[0] = vel[-1] = 0.0
    acc[0] = acc[-1] = 0.0
    return t, pos, vel, acc


#: Fraction of the scaled limits the planner uses: room for the controller's quintic
#: between samples (the validator checks the full limits on the interpolated motion).
_HEADROOM = 0.95


def time_parameterize(
    path: np.ndarray,
    limits: JointLimits,
    velocity_scaling: float | None = None,
    acceleration_scaling: float | None = None,
    waypoint_period: float | None = None,
    *,
    approach_from: np.ndarray | None = None,
    start_delay: float | None = None,
    method: str = "spline",
    smoothing: float | None = None,
    min_spacing: float = 1e-3,
) -> JointTrajectory:
    """Time a joint path within scaled limits, rest to rest, resampled at a fixed period.

    Parameters
    ----------
    path : array_like of shape (m, 6)
        Joint positions (rad) in ``limits.joint_names`` order, m >= 1.
    limits : JointLimits
    velocity_scaling, acceleration_scaling : float in (0, 1], optional
        Fractions of the limits; default ``limits.velocity_scaling`` etc.
    waypoint_period : float, optional
        Spacing (s) of the output points; default ``limits.waypoint_period``.
    approach_from : array_like of shape (6,), optional
        Measured current joint positions. When they differ from ``path[0]`` a straight
        joint-space approach segment (rest to rest, same limits) is prepended, so the
        trajectory starts where the arm is.
    start_delay : float, optional
        ``time_from_start`` of the first point, which holds the path start. It must be
        > 0 (a first point at 0 s is applied as a jump). The default is the time the
        controller needs to close a deviation of ``limits.start_tolerance`` from rest
        within the scaled limits (rounded up to whole periods), so the trajectory still
        passes the gate when the measured state drifts inside the tolerance (encoder
        noise) between planning and sending.
    method : {"spline", "toppra"}
    smoothing : float, optional
        Spline method: width (s) of the moving average applied to the time law, which
        makes acceleration continuous (bounded jerk); default ``max(0.1, 4 periods)``;
        0 gives the raw bang-bang profile. Each segment gets this much longer.
    min_spacing : float
        Path points closer than this (rad of joint-space arc) to the previously kept one
        are dropped (first and last kept): points far denser than the path bends carry
        noise that reads as curvature and would slow the motion down for nothing.

    Returns
    -------
    JointTrajectory
        Points every ``waypoint_period`` (after ``start_delay``), positions, velocities and
        accelerations (n, 6); final velocity and acceleration exactly zero.
    """
    P, vmax, amax, period, smooth, delay, min_spacing = _timing_args(
        path, limits, velocity_scaling, acceleration_scaling, waypoint_period, start_delay,
        method, smoothing, min_spacing)
    profiles = []
    if approach_from is not None:
        q_now = np.asarray(approach_from, dtype=float)
        if q_now.shape != (P.shape[1],) or not np.all(np.isfinite(q_now)):
            raise TimingError("approach_from must be 6 finite joint positions")
        if np.max(np.abs(q_now - P[0])) > 1e-9:
            profiles.append(_segment_profile(np.vstack([q_now, P[0]]), vmax, amax, method))
    profiles.append(_segment_profile(P, vmax, amax, method, min_spacing))

    # The profile is exact at the samples, but the controller's quintic between samples
    # rounds off acceleration steps (up to ~1.3x at a bang-bang switch): measure the
    # interpolated motion and slow the whole trajectory down uniformly until it fits.
    stretch = 1.0
    for _ in range(_MAX_STRETCH_ROUNDS):
        traj = _assemble(profiles, period, stretch, delay, limits.joint_names, smooth)
        vr, ar = _interpolated_peaks(traj, traj.positions[0], np.zeros(P.shape[1]), vmax, amax)
        worst = max(vr, math.sqrt(max(ar, 0.0)))
        if worst <= 1.0:
            return traj
        stretch *= worst * 1.01
    raise TimingError(
        "could not time the path within the limits (interpolated peaks still above the "
        "limits after slowing down); the path is probably not smooth: resample it densely"
    )


def _timing_args(path, limits, velocity_scaling, acceleration_scaling, waypoint_period,
                 start_delay, method, smoothing, min_spacing):
    """Checked arguments of :func:`time_parameterize` (TimingError naming the bad one):
    (path (m, 6), vmax (6,), amax (6,), period, smoothing, start delay, min_spacing)."""
    if method not in _METHODS:
        raise TimingError(f"method must be one of {_METHODS}, got {method!r}")
    P = np.asarray(path, dtype=float)
    if P.ndim != 2 or P.shape[1] != len(limits.joint_names) or P.shape[0] < 1:
        raise TimingError(
            f"path must have shape (m, {len(limits.joint_names)}) with m >= 1, got {P.shape}"
        )
    if not np.all(np.isfinite(P)):
        raise TimingError("path contains NaN or inf; fix the planner output before timing it")
    vmax, amax = limits.scaled(velocity_scaling, acceleration_scaling)
    period = limits.waypoint_period if waypoint_period is None else float(waypoint_period)
    if not (math.isfinite(period) and period > 0):
        raise TimingError(f"waypoint_period must be > 0 s, got {waypoint_period!r}")
    if smoothing is None:
        smooth = max(0.1, 4.0 * period) if method == "spline" else 0.0
    else:
        smooth = float(smoothing)
        if not (math.isfinite(smooth) and smooth >= 0):
            raise TimingError(f"smoothing must be >= 0 s, got {smoothing!r}")
        if smooth > 0 and method != "spline":
            raise TimingError("smoothing applies to method='spline' only; pass smoothing=0")
    if start_delay is None:
        delay = _settle_time(limits.start_tolerance, vmax, amax, period)
    else:
        delay = float(start_delay)
    if not (math.isfinite(delay) and delay > 0):
        raise TimingError("start_delay must be > 0 s (a first point at 0 s is a jump)")

    if not (math.isfinite(min_spacing) and min_spacing >= 0):
        raise TimingError(f"min_spacing must be >= 0 rad, got {min_spacing!r}")
    min_spacing = max(float(min_spacing), 1e-12)
    return P, vmax, amax, period, smooth, delay, min_spacing


_MAX_STRETCH_ROUNDS = 6


def _settle_time(tol: float, vmax: np.ndarray, amax: np.ndarray, period: float) -> float:
    """Shortest first-segment time for which a rest-to-rest cubic over ``tol`` rad keeps
    |a| = 6 tol / h^2 and |v| = 1.5 tol / h within the limits, in whole periods."""
    h = max(period, math.sqrt(6.0 * tol / float(np.min(amax))), 1.5 * tol / float(np.min(vmax)))
    return math.ceil(h / period - 1e-9) * period


def _assemble(profiles, period, stretch, delay, joint_names, smoothing=0.0) -> JointTrajectory:
    pieces = [_sample_segment(p, period, stretch, smoothing) for p in profiles]
    times, pos, vel, acc = [pieces[0][0]], [pieces[0][1]], [pieces[0][2]], [pieces[0][3]]
    for t, p, v, a in pieces[1:]:
        # junction point is shared (both at rest there): keep one copy
        times.append(t[1:] + times[-1][-1])
        pos.append(p[1:])
        vel.append(v[1:])
        acc.append(a[1:])
    return JointTrajectory(
        joint_names=tuple(joint_names),
        times=np.concatenate(times) + delay,
        positions=np.vstack(pos),
        velocities=np.vstack(vel),
        accelerations=np.vstack(acc),
    )


def _interpolated_peaks(traj, q_now, v_now, vmax, amax):
    """(velocity ratio, acceleration ratio) of the executed motion."""
    nj = traj.positions.shape[1]
    big = np.full(nj, np.inf)
    vpeak, apeak, _, _ = motion_bounds(traj.times, traj.positions, traj.velocities,
                                       traj.accelerations, q_now, v_now, -big, big, vmax, 48)
    return float(np.max(vpeak / vmax)), float(np.max(apeak / amax))
