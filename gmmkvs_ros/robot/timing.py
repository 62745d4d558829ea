"""Time parameterisation of joint paths and the gate every trajectory passes before the arm.

Two parts, no ROS imports:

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
* :func:`validate_joint_trajectory` re-derives what the controller will execute (cubic
  Hermite per segment with positions+velocities, quintic with accelerations, plus the
  segment from the measured state to the first point) and bounds it rigorously. It is the
  only gate to the controller: it returns every reason it rejects.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from gmmkvs_ros.robot.kinematics import JOINT_NAMES, ArmKinematics
from gmmkvs_ros.errors import RobotError

__all__ = [
    "JointLimits",
    "JointTrajectory",
    "TimingError",
    "ValidationReport",
    "load_joint_limits",
    "sample_trajectory",
    "time_parameterize",
    "validate_joint_trajectory",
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
    vpeak, apeak, _, _ = _motion_bounds(traj.times, traj.positions, traj.velocities,
                                        traj.accelerations, q_now, v_now, -big, big, vmax, 48)
    return float(np.max(vpeak / vmax)), float(np.max(apeak / amax))


# ---------------------------------------------------------------------------- validation
@dataclass
class ValidationReport:
    """Verdict of :func:`validate_joint_trajectory`.

    Attributes
    ----------
    ok : bool
    reasons : list of str
        Every problem found, each starting with a short code (``joint_names:``,
        ``shape:``, ``non_finite:``, ``times:``, ``final_velocity:``,
        ``final_acceleration:``, ``start:``, ``position_limit:``, ``velocity_limit:``,
        ``acceleration_limit:``) followed by what is wrong and what to do.
    max_velocity_ratio, max_acceleration_ratio : float
        Largest |v| / scaled limit and |a| / scaled limit on the interpolated motion.
    min_limit_distance : float
        Closest approach (rad) of the interpolated motion to a position limit.
    """

    ok: bool
    reasons: list[str] = field(default_factory=list)
    max_velocity_ratio: float = float("nan")
    max_acceleration_ratio: float = float("nan")
    min_limit_distance: float = float("nan")

    @property
    def codes(self) -> set[str]:
        """The set of reason codes (text before the first colon)."""
        return {r.split(":", 1)[0] for r in self.reasons}

    def __bool__(self) -> bool:
        return self.ok


def _cubic_coeffs(p0, v0, p1, v1, h):
    h = h[:, None]
    c2 = (3.0 * (p1 - p0) / h - 2.0 * v0 - v1) / h
    c3 = (2.0 * (p0 - p1) / h + v0 + v1) / (h * h)
    return [p0, v0, c2, c3]


def _quintic_coeffs(p0, v0, a0, p1, v1, a1, h):
    h = h[:, None]
    d = p1 - p0
    c3 = (20.0 * d - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h**2) / (2.0 * h**3)
    c4 = (-30.0 * d + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h**2) / (2.0 * h**4)
    c5 = (12.0 * d - 6.0 * (v1 + v0) * h - (a0 - a1) * h**2) / (2.0 * h**5)
    return [p0, v0, 0.5 * a0, c3, c4, c5]


def _polyval(coeffs, tau, der):
    """Derivative ``der`` of sum c_k tau^k; coeffs (S,6) each, tau broadcastable to (S,6)."""
    out = np.zeros_like(coeffs[0])
    for k in range(len(coeffs) - 1, der - 1, -1):
        f = math.factorial(k) / math.factorial(k - der)
        out = out * tau + f * coeffs[k]
    return out


def _max_abs_quadratic(q0, q1, q2, h):
    """max |q0 + q1 tau + q2 tau^2| on [0, h] (arrays (S,6), h (S,1)): exact."""
    m = np.maximum(np.abs(q0), np.abs(q0 + q1 * h + q2 * h * h))
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = -q1 / (2.0 * q2)
    inside = np.isfinite(tv) & (tv > 0) & (tv < h)
    tv = np.where(inside, tv, 0.0)
    return np.where(inside, np.maximum(m, np.abs(q0 + q1 * tv + q2 * tv * tv)), m)


def _sampled_max(coeffs, h, der, n_sub, rows):
    """Largest sampled value and smallest, on ``rows`` segments: arrays (r,6)."""
    C = [c[rows][:, None, :] for c in coeffs]
    tau = (h[rows] * np.linspace(0.0, 1.0, n_sub + 1)[None, :])[:, :, None]
    vals = _polyval(C, tau, der)
    return vals.max(axis=1), vals.min(axis=1)


def _segment_bounds(coeffs, h, p_lo_ok, p_hi_ok, vmax, n_sub):
    """Rigorous bounds of one batch of polynomial segments (S segments, 6 joints).

    Acceleration: exact (its extrema are at the ends or at roots of the quadratic jerk).
    Velocity and position: a cheap enclosure from the neighbouring derivative bound; only
    segments whose enclosure touches a limit are sampled, with the sampling error bound
    ``max|f''| (h/n)^2 / 8`` added, so the result is never below the true extreme.
    Returns vmax_seg, amax_seg, p_lo, p_hi, each (S, 6).
    """
    hh = h[:, None]
    deg = len(coeffs) - 1
    c = coeffs
    if deg == 3:
        a0, a1 = 2.0 * c[2], 2.0 * c[2] + 6.0 * c[3] * hh
        A = np.maximum(np.abs(a0), np.abs(a1))
        J = np.abs(6.0 * c[3])
    else:
        # jerk j = 6c3 + 24c4 t + 60c5 t^2; acceleration extrema at j = 0 or the ends
        A = np.maximum(np.abs(2.0 * c[2]), np.abs(_polyval(c, hh, 2)))
        q0, q1, q2 = 6.0 * c[3], 24.0 * c[4], 60.0 * c[5]
        disc = q1 * q1 - 4.0 * q2 * q0
        sq = np.sqrt(np.maximum(disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            roots = [(-q1 + sq) / (2.0 * q2), (-q1 - sq) / (2.0 * q2),
                     np.where(q2 == 0.0, -q0 / q1, np.nan)]
        for r in roots:
            ok = np.isfinite(r) & (r > 0) & (r < hh) & (disc >= 0)
            if np.any(ok):
                A = np.where(ok, np.maximum(A, np.abs(_polyval(c, np.where(ok, r, 0.0), 2))), A)
        J = _max_abs_quadratic(q0, q1, q2, hh)
    delta2 = (hh / n_sub) ** 2 / 8.0
    v0, v1 = np.abs(c[1]), np.abs(_polyval(c, hh, 1))
    Vb = 0.5 * (v0 + v1 + A * hh)
    rows = np.nonzero(np.any(Vb > vmax, axis=1))[0]
    if rows.size:
        vhi, vlo = _sampled_max(c, h[:, None], 1, n_sub, rows)
        est = np.maximum(np.abs(vhi), np.abs(vlo)) + J[rows] * delta2[rows]
        Vb[rows] = np.minimum(Vb[rows], est)
    p0, p1 = c[0], _polyval(c, hh, 0)
    mid = 0.5 * (p0 + p1)
    p_hi = mid + 0.5 * Vb * hh
    p_lo = mid - 0.5 * Vb * hh
    # never beyond the endpoint enclosure from the linear bounds either
    rows = np.nonzero(np.any((p_hi > p_hi_ok) | (p_lo < p_lo_ok), axis=1))[0]
    if rows.size:
        phi, plo = _sampled_max(c, h[:, None], 0, n_sub, rows)
        corr = A[rows] * delta2[rows]
        p_hi[rows] = np.minimum(p_hi[rows], phi + corr)
        p_lo[rows] = np.maximum(p_lo[rows], plo - corr)
    return Vb, A, p_lo, p_hi


def _motion_bounds(t, P, V, A, q_now, v_now, lo, hi, vmax, n_sub):
    """Peaks of the controller's motion: vpeak (6,), apeak (6,), worst position excess
    beyond [lo, hi] (the first segment may stay where the arm already is), and the
    closest approach to [lo, hi]'s outside as (p_lo_min (6,), p_hi_max (6,))."""
    nj = P.shape[1]
    h0 = np.array([t[0]])
    batches = [(_cubic_coeffs(q_now[None], v_now[None], P[:1], V[:1], h0), h0, True)]
    if A is not None:
        batches.append((_quintic_coeffs(q_now[None], v_now[None], np.zeros((1, nj)),
                                        P[:1], V[:1], A[:1], h0), h0, True))
    if len(t) > 1:
        h = np.diff(t)
        c = (_cubic_coeffs(P[:-1], V[:-1], P[1:], V[1:], h) if A is None
             else _quintic_coeffs(P[:-1], V[:-1], A[:-1], P[1:], V[1:], A[1:], h))
        batches.append((c, h, False))
    vpeak = np.abs(V).max(axis=0)
    apeak = np.zeros(nj)
    excess = -np.inf
    p_min = P.min(axis=0)
    p_max = P.max(axis=0)
    for coeffs, h, first in batches:
        hi_eff = np.maximum(hi, q_now) if first else hi
        lo_eff = np.minimum(lo, q_now) if first else lo
        vb, ab, plo, phi = _segment_bounds(coeffs, h, lo_eff, hi_eff, vmax, n_sub)
        vpeak = np.maximum(vpeak, vb.max(axis=0))
        apeak = np.maximum(apeak, ab.max(axis=0))
        excess = max(excess, float(np.max(np.maximum(phi - hi_eff, lo_eff - plo))))
        p_min = np.minimum(p_min, plo.min(axis=0))
        p_max = np.maximum(p_max, phi.max(axis=0))
    return vpeak, apeak, excess, (p_min, p_max)


def validate_joint_trajectory(
    traj: JointTrajectory,
    limits: JointLimits,
    current_positions: np.ndarray,
    *,
    current_velocities: np.ndarray | None = None,
    velocity_scaling: float | None = None,
    acceleration_scaling: float | None = None,
    position_margin: float | None = None,
    start_tolerance: float | None = None,
    samples_per_segment: int = 48,
    rel_tol: float = 1e-6,
) -> ValidationReport:
    """Check a trajectory as the controller will execute it from the measured state.

    The controller interpolates from the current state to the first point over its
    ``time_from_start``, then between points: cubic Hermite with positions+velocities,
    quintic with accelerations (the first segment is checked with both, since a driver
    may report no acceleration state). Per segment, the acceleration extremes are exact,
    velocity and position are bounded by an enclosure, and only segments whose enclosure
    touches a limit are sampled, with the sampling error bound added: the result is never
    below the true extreme.

    Parameters
    ----------
    traj : JointTrajectory
    limits : JointLimits
    current_positions : array_like (6,)
        Measured joint positions in ``limits.joint_names`` order.
    current_velocities : array_like (6,), optional
        Measured joint velocities (default zero).
    velocity_scaling, acceleration_scaling : float in (0, 1], optional
        Default ``limits.velocity_scaling`` / ``limits.acceleration_scaling``.
    position_margin, start_tolerance : float, optional
        Default from ``limits``.
    samples_per_segment : int
        Samples per flagged segment (error bound added on top).
    rel_tol : float
        Relative slack on the velocity/acceleration limits for rounding.

    Returns
    -------
    ValidationReport
        ``ok`` and all reasons it rejects.
    """
    reasons: list[str] = []
    vmax, amax = limits.scaled(velocity_scaling, acceleration_scaling)
    margin = limits.position_margin if position_margin is None else float(position_margin)
    start_tol = limits.start_tolerance if start_tolerance is None else float(start_tolerance)
    want = tuple(limits.joint_names)
    nj = len(want)

    names = tuple(traj.joint_names) if traj.joint_names is not None else ()
    if len(names) != nj or sorted(names) != sorted(want) or len(set(names)) != nj:
        reasons.append(
            f"joint_names: {names} must name exactly the {nj} joints {want}, each once "
            "(the controller refuses partial or unknown joints)"
        )
        return ValidationReport(False, reasons)
    order = [names.index(n) for n in want]

    def arr(x):
        return None if x is None else np.asarray(x, dtype=float)

    t, P = arr(traj.times), arr(traj.positions)
    V, A = arr(traj.velocities), arr(traj.accelerations)
    n = 0 if t is None else (t.shape[0] if t.ndim == 1 else -1)
    if n <= 0:
        reasons.append("shape: times must be a non-empty 1-D array (an empty trajectory does not stop the arm)")
        return ValidationReport(False, reasons)
    if V is None:
        reasons.append(
            "shape: velocities are missing; the controller would interpolate linearly "
            "(velocity jumps): give velocities at every point"
        )
    for label, a in (("positions", P), ("velocities", V), ("accelerations", A)):
        if a is not None and a.shape != (n, nj):
            reasons.append(f"shape: {label} has shape {a.shape}, expected ({n}, {nj})")
    if reasons:
        return ValidationReport(False, reasons)
    P, V = P[:, order], V[:, order]
    A = A[:, order] if A is not None else None
    q_now = np.asarray(current_positions, dtype=float).reshape(-1)
    v_now = (np.zeros(nj) if current_velocities is None
             else np.asarray(current_velocities, dtype=float).reshape(-1))
    if q_now.shape != (nj,) or v_now.shape != (nj,):
        reasons.append(f"shape: current state must have {nj} positions and velocities")
        return ValidationReport(False, reasons)

    bad = [lab for lab, a in (("times", t), ("positions", P), ("velocities", V),
                              ("accelerations", A), ("current state", np.r_[q_now, v_now]))
           if a is not None and not np.all(np.isfinite(a))]
    if bad:
        reasons.append(f"non_finite: NaN or inf in {', '.join(bad)}")
        return ValidationReport(False, reasons)

    if t[0] <= 0.0:
        reasons.append(
            f"times: first time_from_start is {t[0]:.6g} s; it must be > 0 (a point at 0 s "
            "is applied as a jump)"
        )
    dts = np.diff(t)
    if np.any(dts <= 0.0):
        i = int(np.argmax(dts <= 0.0))
        reasons.append(f"times: time_from_start not strictly increasing at point {i + 1}")
    if np.any(V[-1] != 0.0):
        reasons.append(
            f"final_velocity: last point velocity {np.max(np.abs(V[-1])):.3g} rad/s is not "
            "zero (the controller rejects it); end the trajectory at rest"
        )
    if A is not None and np.any(A[-1] != 0.0):
        reasons.append(
            f"final_acceleration: last point acceleration {np.max(np.abs(A[-1])):.3g} rad/s^2 "
            "is not zero; end the trajectory at rest"
        )
    if np.any(q_now < limits.lower) or np.any(q_now > limits.upper):
        j = int(np.argmax(np.maximum(limits.lower - q_now, q_now - limits.upper)))
        reasons.append(
            f"start: measured {want[j]} = {q_now[j]:.4f} rad is outside its limits "
            f"[{limits.lower[j]}, {limits.upper[j]}]; move the arm back inside by hand first"
        )
    dev = np.abs(P[0] - q_now)
    if np.max(dev) > start_tol:
        j = int(np.argmax(dev))
        reasons.append(
            f"start: first point is {dev[j]:.4f} rad from the measured {want[j]} "
            f"(tolerance {start_tol}); plan from the measured state or add an approach segment"
        )

    # --- what the controller executes: current state -> point 0 -> ... -> point n-1
    lo, hi = limits.lower + margin, limits.upper - margin
    vr = ar = float("nan")
    min_dist = float("nan")
    pos_worst = float(np.max(np.maximum(P - hi, lo - P)))
    if not any(r.startswith("times:") for r in reasons):
        vpeak, apeak, excess, (p_min, p_max) = _motion_bounds(
            t, P, V, A, q_now, v_now, lo, hi, vmax * (1.0 + rel_tol), samples_per_segment)
        pos_worst = max(pos_worst, excess)
        min_dist = float(min(np.min(p_min - limits.lower), np.min(limits.upper - p_max)))
        vr = float(np.max(vpeak / vmax))
        ar = float(np.max(apeak / amax))
        if vr > 1.0 + rel_tol:
            j = int(np.argmax(vpeak / vmax))
            reasons.append(
                f"velocity_limit: {want[j]} reaches {vpeak[j]:.4g} rad/s = {vr:.3f} x the "
                f"scaled limit {vmax[j]:.4g}; re-time the path or lower velocity_scaling"
            )
        if ar > 1.0 + rel_tol:
            j = int(np.argmax(apeak / amax))
            reasons.append(
                f"acceleration_limit: {want[j]} reaches {apeak[j]:.4g} rad/s^2 = {ar:.3f} x "
                f"the scaled limit {amax[j]:.4g}; re-time the path or lower acceleration_scaling"
            )
    if pos_worst > 1e-9:
        reasons.append(
            f"position_limit: the motion leaves [lower + {margin}, upper - {margin}] by "
            f"{pos_worst:.4g} rad; keep the path away from the joint limits"
        )
    return ValidationReport(not reasons, reasons, vr, ar, min_dist)


# ---------------------------------------------------------------------------- sampling
def sample_trajectory(
    traj: JointTrajectory,
    current_positions: np.ndarray,
    current_velocities: np.ndarray | None = None,
    rate: float = 200.0,
    joint_names: tuple[str, ...] = JOINT_NAMES,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the controller's interpolated motion, sampled at ``rate`` Hz.

    The same interpolation :func:`validate_joint_trajectory` bounds: from the measured
    state (at t = 0) to the first point, then between points, quintic when the points
    carry accelerations and cubic Hermite otherwise. The first segment is sampled both
    ways (a driver may report no acceleration state), so its times appear twice.
    Samples fall on the grid ``k / rate`` plus every waypoint time, so both the
    controller's update instants and the points themselves are included.

    Parameters
    ----------
    traj : JointTrajectory
        A well-formed trajectory (it passed :func:`validate_joint_trajectory`).
    current_positions, current_velocities : array_like (6,)
        Measured state in ``joint_names`` order (velocities default zero).
    rate : float
        Samples per second (the controller's update rate, 200 Hz on the AUBO driver).
    joint_names : tuple of str
        Column order of the result.

    Returns
    -------
    t : ndarray (k,)
        Sample times (s from the start of execution).
    Q : ndarray (k, 6)
        Joint positions (rad) in ``joint_names`` order.
    """
    if not (math.isfinite(rate) and rate > 0):
        raise TimingError(f"sample rate must be > 0 Hz, got {rate!r}")
    order = [tuple(traj.joint_names).index(n) for n in joint_names]
    t = np.asarray(traj.times, dtype=float)
    P = np.asarray(traj.positions, dtype=float)[:, order]
    V = np.asarray(traj.velocities, dtype=float)[:, order]
    A = None if traj.accelerations is None else np.asarray(traj.accelerations, float)[:, order]
    nj = len(joint_names)
    q_now = np.asarray(current_positions, dtype=float).reshape(nj)
    v_now = np.zeros(nj) if current_velocities is None else np.asarray(
        current_velocities, dtype=float).reshape(nj)
    T = np.concatenate([[0.0], t])
    grid = np.arange(int(math.floor(T[-1] * rate + 1e-9)) + 1) / rate
    tau_all = np.union1d(grid, T)
    seg = np.clip(np.searchsorted(T, tau_all, side="right") - 1, 0, len(t) - 1)
    tau = tau_all - T[seg]
    h = np.diff(T)
    first = seg == 0
    out_t, out_q = [], []
    # first segment: current state -> point 0, cubic and (with accelerations) quintic
    families = [_cubic_coeffs(q_now[None], v_now[None], P[:1], V[:1], h[:1])]
    if A is not None:
        families.append(_quintic_coeffs(q_now[None], v_now[None], np.zeros((1, nj)),
                                        P[:1], V[:1], A[:1], h[:1]))
    for c in families:
        C = [ck[np.zeros(int(first.sum()), dtype=int)] for ck in c]
        out_t.append(tau_all[first])
        out_q.append(_polyval(C, tau[first][:, None], 0))
    rest = ~first
    if np.any(rest) and len(t) > 1:
        k = seg[rest] - 1  # segment k runs from point k to point k + 1
        c = (_cubic_coeffs(P[:-1], V[:-1], P[1:], V[1:], h[1:]) if A is None
             else _quintic_coeffs(P[:-1], V[:-1], A[:-1], P[1:], V[1:], A[1:], h[1:]))
        out_t.append(tau_all[rest])
        out_q.append(_polyval([ck[k] for ck in c], tau[rest][:, None], 0))
    return np.concatenate(out_t), np.vstack(out_q)
