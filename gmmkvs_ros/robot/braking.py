"""The motion ``~/stop`` sends: brake to rest from the measured state (no ROS imports).

A stop is the one command that must never be refused. :func:`braking_plan` turns the
measured joint positions ``q`` (6,) and velocities ``v`` (6,) into a one-point
:class:`~gmmkvs_ros.robot.timing.JointTrajectory` that brings the arm to rest within the
joint acceleration limits, along the direction it already moves (every joint keeps its
direction and only slows down; an arm at rest is held where it is). It is not judged by
the normal gate (:func:`~gmmkvs_ros.robot.gate.validate_joint_trajectory`): that gate
rightly refuses plans that start near a limit or above the scaled velocity, which are the
very states in which a stop matters most. :func:`check_braking` is the stop's own check.

The plan
--------
All joints stop together after ``T`` seconds on the straight joint-space line they move
along (the tool keeps its path direction). The single point is ``q + v T / 2`` with zero
velocity and acceleration, at ``time_from_start = T``. How the controller interpolates
from the current state to it:

* quintic (the point carries accelerations, the state's acceleration taken as 0): the
  unique quintic is the quartic ``p(s) = q + v T (s - s^3 + s^4 / 2)``, s = t / T, whose
  velocity ``v (1 - 3 s^2 + 2 s^3)`` falls monotonically to 0 and whose acceleration
  starts and ends at 0 with a peak of ``1.5 |v| / T`` at s = 1/2;
* cubic (positions and velocities only): constant deceleration ``|v| / T``.

``T = max(min_duration, max_j 1.5 |v_j| / a_j)`` x :data:`DURATION_MARGIN`, with ``a_j`` the
acceleration limit x ``acceleration_scaling``, so both interpolations stay within the
limits, and the cubic keeps a third of its budget for the latency between the measurement
and the controller receiving the point (it then starts slightly ahead of ``q`` and brakes a
little harder, see docs/safety.md).

The stopping distance cannot be shortened without exceeding the acceleration limits, so a
stop point beyond a position limit is reported in :attr:`BrakingPlan.notes`, never refused.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gmmkvs_ros.robot.gate import _cubic_coeffs, _polyval, _quintic_coeffs, _segment_bounds
from gmmkvs_ros.robot.timing import JointLimits, JointTrajectory

__all__ = [
    "DURATION_MARGIN",
    "PEAK_FACTOR",
    "BrakingCheck",
    "BrakingPlan",
    "braking_plan",
    "check_braking",
    "commanded_state",
]

#: Peak |acceleration| of the quartic braking profile is PEAK_FACTOR * |v| / T.
PEAK_FACTOR = 1.5
#: The braking time is lengthened by this factor (rounding of time_from_start to ns and of
#: the message values must not push the peak over the limit).
DURATION_MARGIN = 1.02


@dataclass(frozen=True)
class BrakingPlan:
    """What ~/stop sends and why.

    Attributes
    ----------
    trajectory : JointTrajectory
        One point: ``stop_positions`` (6,) rad, zero velocity and acceleration, at
        ``duration``.
    duration : float
        Seconds until the arm is at rest.
    stop_positions : ndarray (6,)
        Where every joint comes to rest (rad).
    mode : str
        ``"hold"`` (the arm is at rest: hold ``q``) or ``"brake"``.
    peak_deceleration : ndarray (6,)
        Largest |acceleration| of the quintic interpolation per joint (rad/s^2).
    notes : list of str
        Stop points beyond a position limit, a start outside the limits.
    """

    trajectory: JointTrajectory
    duration: float
    stop_positions: np.ndarray
    mode: str
    peak_deceleration: np.ndarray
    notes: list[str] = field(default_factory=list)


def _state(q, v, nj: int) -> tuple[np.ndarray, np.ndarray]:
    q = np.asarray(q, dtype=float).reshape(-1)
    v = np.asarray(v, dtype=float).reshape(-1)
    if q.shape != (nj,) or v.shape != (nj,):
        raise ValueError(f"q and v must have {nj} values each, got {q.shape} and {v.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        raise ValueError(f"q and v must be finite, got q={q.tolist()} v={v.tolist()}")
    return q, v


def braking_plan(
    q: np.ndarray,
    v: np.ndarray,
    limits: JointLimits,
    *,
    acceleration_scaling: float = 1.0,
    min_duration: float = 0.2,
) -> BrakingPlan:
    """The braking (or hold) trajectory from the state (q, v); never refuses a finite state.

    Parameters
    ----------
    q : array_like (6,)
        Joint positions (rad) in ``limits.joint_names`` order; may be near or beyond a
        limit.
    v : array_like (6,)
        Joint velocities (rad/s); may exceed the (scaled) velocity limits.
    limits : JointLimits
        Position limits (for the notes) and acceleration limits (rad/s^2).
    acceleration_scaling : float in (0, 1]
        Fraction of the acceleration limits the deceleration may use.
    min_duration : float
        Shortest ``time_from_start`` (s): the hold time of an arm at rest.

    Returns
    -------
    BrakingPlan

    Raises
    ------
    ValueError
        q or v is not 6 finite numbers, or a setting is out of range.
    """
    nj = len(limits.joint_names)
    q, v = _state(q, v, nj)
    if not (0.0 < acceleration_scaling <= 1.0):
        raise ValueError(f"acceleration_scaling must be in (0, 1], got {acceleration_scaling!r}")
    if not (np.isfinite(min_duration) and min_duration > 0):
        raise ValueError(f"min_duration must be > 0 s, got {min_duration!r}")
    amax = limits.acceleration * acceleration_scaling
    need = float(np.max(PEAK_FACTOR * np.abs(v) / amax))
    duration = max(float(min_duration), need) * DURATION_MARGIN
    moving = bool(np.any(v != 0.0))
    stop = q + 0.5 * v * duration if moving else q.copy()
    notes = []
    names = limits.joint_names
    for j in range(nj):
        if q[j] < limits.lower[j] or q[j] > limits.upper[j]:
            notes.append(f"{names[j]} starts outside its limits at {q[j]:.4f} rad "
                         f"([{limits.lower[j]}, {limits.upper[j]}])")
        if stop[j] > limits.upper[j] and v[j] > 0 or stop[j] < limits.lower[j] and v[j] < 0:
            side, lim = ("upper", limits.upper[j]) if v[j] > 0 else ("lower", limits.lower[j])
            notes.append(
                f"{names[j]} comes to rest at {stop[j]:.4f} rad, {abs(stop[j] - lim):.4f} rad "
                f"past its {side} limit {lim}: braking harder would exceed its acceleration "
                "limit; the driver's limits and the emergency stop must catch it")
    zeros = np.zeros((1, nj))
    traj = JointTrajectory(joint_names=tuple(names), times=np.array([duration]),
                           positions=stop[None, :], velocities=zeros, accelerations=zeros.copy())
    return BrakingPlan(traj, duration, stop, "brake" if moving else "hold",
                       PEAK_FACTOR * np.abs(v) / duration, notes)


@dataclass
class BrakingCheck:
    """Verdict of :func:`check_braking`: ``ok``, every reason, the peak acceleration ratio."""

    ok: bool
    reasons: list[str] = field(default_factory=list)
    max_acceleration_ratio: float = float("nan")


def _segments(traj: JointTrajectory, q: np.ndarray, v: np.ndarray, order: list[int]):
    """Polynomial segments the controller executes from (q, v): a list of (coeffs, h)."""
    t = np.asarray(traj.times, float)
    P = np.asarray(traj.positions, float)[:, order]
    V = np.asarray(traj.velocities, float)[:, order]
    A = None if traj.accelerations is None else np.asarray(traj.accelerations, float)[:, order]
    nj = P.shape[1]
    h0 = np.array([t[0]])
    # The first segment both ways: a driver may report no acceleration state (cubic).
    out = [(_cubic_coeffs(q[None], v[None], P[:1], V[:1], h0), h0)]
    if A is not None:
        out.append((_quintic_coeffs(q[None], v[None], np.zeros((1, nj)), P[:1], V[:1], A[:1], h0),
                    h0))
    if len(t) > 1:
        h = np.diff(t)
        c = (_cubic_coeffs(P[:-1], V[:-1], P[1:], V[1:], h) if A is None
             else _quintic_coeffs(P[:-1], V[:-1], A[:-1], P[1:], V[1:], A[1:], h))
        out.append((c, h))
    return out


def check_braking(
    traj: JointTrajectory,
    q: np.ndarray,
    v: np.ndarray,
    limits: JointLimits,
    *,
    acceleration_scaling: float = 1.0,
    samples_per_segment: int = 200,
    rel_tol: float = 1e-6,
) -> BrakingCheck:
    """The stop's own gate: is ``traj``, executed from (q, v), a braking motion?

    Checked on the controller's interpolation (cubic and quintic first segment, then the
    segments between points): six joints by name, finite values, times > 0 and
    increasing, rest (zero velocity and acceleration) at the last point; |acceleration|
    within the limits x ``acceleration_scaling`` (exact: the extremes of each polynomial);
    and, on ``samples_per_segment`` samples per segment, no joint ever speeds up or
    reverses, and a joint at rest stays where it is. Position limits are not checked:
    a stop near or beyond a limit must still be sent.

    Parameters
    ----------
    traj : JointTrajectory
    q, v : array_like (6,)
        The state the stop starts from (rad, rad/s), in ``limits.joint_names`` order.
    limits : JointLimits
    acceleration_scaling : float in (0, 1]
    samples_per_segment : int
    rel_tol : float
        Relative slack for rounding.

    Returns
    -------
    BrakingCheck
    """
    nj = len(limits.joint_names)
    want = tuple(limits.joint_names)
    names = tuple(traj.joint_names or ())
    if len(names) != nj or sorted(names) != sorted(want) or len(set(names)) != nj:
        return BrakingCheck(False, [f"joint_names: {names} must name exactly {want}, each once"])
    try:
        q, v = _state(q, v, nj)
    except ValueError as err:
        return BrakingCheck(False, [f"shape: {err}"])
    order = [names.index(n) for n in want]
    t = np.asarray(traj.times, float).reshape(-1)
    n = t.shape[0]
    arrays = {"positions": traj.positions, "velocities": traj.velocities,
              "accelerations": traj.accelerations}
    for label, a in arrays.items():
        if a is None:
            if label == "accelerations":
                continue
            return BrakingCheck(False, [f"shape: {label} missing"])
        a = np.asarray(a, float)
        if n == 0 or a.shape != (n, nj):
            return BrakingCheck(False, [f"shape: {label} has shape {a.shape}, expected ({n}, {nj})"])
        if not np.all(np.isfinite(a)):
            return BrakingCheck(False, [f"non_finite: NaN or inf in {label}"])
    if not np.all(np.isfinite(t)) or t[0] <= 0.0 or np.any(np.diff(t) <= 0.0):
        return BrakingCheck(False, ["times: time_from_start must be finite, > 0 and increasing"])
    reasons = []
    if np.any(np.asarray(traj.velocities, float)[-1] != 0.0) or (
            traj.accelerations is not None and np.any(np.asarray(traj.accelerations, float)[-1] != 0.0)):
        reasons.append("final_state: the last point must be at rest (zero velocity and acceleration)")
    amax = limits.acceleration * acceleration_scaling
    vtol = rel_tol * (np.abs(v) + limits.velocity)
    apeak = np.zeros(nj)
    speeding = reversing = drifting = False
    frac = np.linspace(0.0, 1.0, samples_per_segment + 1)
    for coeffs, h in _segments(traj, q, v, order):
        big = np.full(nj, np.inf)
        _, A, _, _ = _segment_bounds(coeffs, h, -big, big, big, 1)
        tau = (h[:, None] * frac[None, :])[:, :, None]          # (S, m, 1)
        C = [c[:, None, :] for c in coeffs]
        vel = _polyval(C, tau, 1)                                # (S, m, 6)
        acc = _polyval(C, tau, 2)
        pos = _polyval(C, tau, 0)
        # _segment_bounds finds the extremes at the jerk's roots, but its quadratic formula
        # loses them when the quintic term is ~1e-16 (the braking profile is a quartic):
        # the samples (s = 1/2 is one of them) cover that case.
        apeak = np.maximum(apeak, np.maximum(A.max(axis=0), np.abs(acc).max(axis=(0, 1))))
        # speed non-increasing: d/dt (v^2 / 2) = v a <= 0 (up to rounding)
        speeding |= bool(np.any(vel * acc > (vtol * amax)[None, None, :] + 1e-12))
        reversing |= bool(np.any(vel * np.sign(v)[None, None, :] < -vtol[None, None, :]))
        still = v == 0.0
        drifting |= bool(np.any(np.abs(pos[..., still] - q[still]) > 1e-9))
    ratio = float(np.max(apeak / amax))
    if ratio > 1.0 + rel_tol:
        j = int(np.argmax(apeak / amax))
        reasons.append(f"acceleration_limit: {want[j]} reaches {apeak[j]:.4g} rad/s^2 = "
                       f"{ratio:.3f} x its limit {amax[j]:.4g} while braking")
    if speeding:
        reasons.append("speed_increase: a joint speeds up during the stop")
    if reversing:
        reasons.append("reversal: a joint reverses its direction during the stop")
    if drifting:
        reasons.append("drift: a joint at rest moves during the stop")
    return BrakingCheck(not reasons, reasons, ratio)


def commanded_state(
    traj: JointTrajectory, q_start: np.ndarray, v_start: np.ndarray, elapsed: float
) -> tuple[np.ndarray, np.ndarray]:
    """The controller's setpoint ``elapsed`` seconds after it started ``traj`` from a state.

    What a ``~/stop`` with no usable joint state brakes from: the trajectory the node sent
    last, interpolated as the controller does (quintic when it carries accelerations,
    cubic otherwise; the first segment from the state (``q_start``, ``v_start``) the plan
    was validated against). Before 0 it is that state; after the last point it is the last
    point at rest.

    Parameters
    ----------
    traj : JointTrajectory
        Joints in the order of ``q_start``.
    q_start, v_start : array_like (6,)
    elapsed : float
        Seconds since the controller received ``traj``.

    Returns
    -------
    q, v : ndarray (6,)
    """
    t = np.asarray(traj.times, float)
    P = np.asarray(traj.positions, float)
    V = np.asarray(traj.velocities, float)
    q0 = np.asarray(q_start, float).reshape(-1)
    v0 = np.asarray(v_start, float).reshape(-1)
    if elapsed <= 0.0:
        return q0.copy(), v0.copy()
    if elapsed >= t[-1]:
        return P[-1].copy(), np.zeros_like(P[-1])
    A = None if traj.accelerations is None else np.asarray(traj.accelerations, float)
    T = np.r_[0.0, t]
    Pq, Vq = np.vstack([q0, P]), np.vstack([v0, V])
    i = int(np.searchsorted(T, elapsed, side="right") - 1)
    h = np.array([T[i + 1] - T[i]])
    if A is None:
        c = _cubic_coeffs(Pq[i:i + 1], Vq[i:i + 1], Pq[i + 1:i + 2], Vq[i + 1:i + 2], h)
    else:
        Aq = np.vstack([np.zeros_like(q0), A])
        c = _quintic_coeffs(Pq[i:i + 1], Vq[i:i + 1], Aq[i:i + 1],
                            Pq[i + 1:i + 2], Vq[i + 1:i + 2], Aq[i + 1:i + 2], h)
    tau = np.array([[elapsed - T[i]]])
    return _polyval(c, tau, 0)[0], _polyval(c, tau, 1)[0]
