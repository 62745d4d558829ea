"""The gate every trajectory passes before the arm: :func:`validate_joint_trajectory`.

It re-derives what joint_trajectory_controller will execute (cubic Hermite per segment
with positions+velocities, quintic with accelerations, plus the segment from the measured
state to the first point) and bounds it rigorously. It is the only gate to the controller:
it returns every reason it rejects. The polynomial helpers here are the controller's
interpolation model; :mod:`gmmkvs_ros.robot.timing` measures the peaks of the motions it
times with :func:`motion_bounds`. No ROS imports.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gmmkvs_ros.data.arm import JOINT_NAMES

if TYPE_CHECKING:  # types only: timing imports this module's interpolation helpers
    from gmmkvs_ros.robot.timing import JointLimits, JointTrajectory

__all__ = ["ValidationReport", "motion_bounds", "sample_trajectory", "validate_joint_trajectory"]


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


def motion_bounds(t, P, V, A, q_now, v_now, lo, hi, vmax, n_sub):
    """Rigorous peaks of the motion the controller interpolates from the measured state.

    Used by the gate and by :mod:`gmmkvs_ros.robot.timing` (which measures the motions it
    times with the same model), so both bound the same interpolation.

    Parameters
    ----------
    t : ndarray, shape (m,)
        Point times from the start of execution (s), strictly increasing; ``t[0]`` is
        the duration of the segment from the measured state.
    P, V : ndarray, shape (m, n)
        Point positions (rad) and velocities (rad/s).
    A : ndarray, shape (m, n), or None
        Point accelerations (rad/s^2); None means cubic Hermite segments, else quintic.
    q_now, v_now : ndarray, shape (n,)
        Measured position (rad) and velocity (rad/s) the first segment starts from.
    lo, hi : ndarray, shape (n,)
        Position bounds (rad) whose excess is measured; ``-inf``/``inf`` for none.
    vmax : ndarray, shape (n,)
        Velocity limits (rad/s): segments whose cheap velocity enclosure stays below them
        are not sampled.
    n_sub : int
        Samples per segment where an enclosure touches a limit.

    Returns
    -------
    vpeak, apeak : ndarray, shape (n,)
        Peak absolute velocity (rad/s) and acceleration (rad/s^2) per joint (upper
        bounds, never below the true peaks).
    excess : float
        Worst position excess beyond [lo, hi] (rad; negative inside). The first segment
        may stay where the arm already is (its bounds widen to include ``q_now``).
    (p_min, p_max) : tuple of ndarray, shape (n,)
        Lowest and highest position reached per joint (rad).
    """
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
    vmax, amax = limits.scaled(velocity_scaling, acceleration_scaling)
    margin = limits.position_margin if position_margin is None else float(position_margin)
    start_tol = limits.start_tolerance if start_tolerance is None else float(start_tolerance)
    want = tuple(limits.joint_names)
    reasons, arrays = _well_formed(traj, want, current_positions, current_velocities)
    if arrays is None:
        return ValidationReport(False, reasons)
    t, P, V, A, q_now, v_now = arrays
    reasons += _endpoint_reasons(t, P, V, A, q_now, limits, start_tol, want)

    # what the controller executes: current state -> point 0 -> ... -> point n-1
    timed = not any(r.startswith("times:") for r in reasons)
    peaks = _motion_reasons(t, P, V, A, q_now, v_now, limits, vmax, amax, margin, want,
                            samples_per_segment, rel_tol, timed)
    reasons += peaks[0]
    return ValidationReport(not reasons, reasons, *peaks[1:])


def _motion_reasons(t, P, V, A, q_now, v_now, limits, vmax, amax, margin, want, n_sub,
                    rel_tol, timed):
    """Limits of the interpolated motion (only bounded when the times are valid):
    (reasons, velocity ratio, acceleration ratio, closest approach to a limit)."""
    reasons: list[str] = []
    lo, hi = limits.lower + margin, limits.upper - margin
    vr = ar = float("nan")
    min_dist = float("nan")
    pos_worst = float(np.max(np.maximum(P - hi, lo - P)))
    if timed:
        vpeak, apeak, excess, (p_min, p_max) = motion_bounds(
            t, P, V, A, q_now, v_now, lo, hi, vmax * (1.0 + rel_tol), n_sub)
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
    return reasons, vr, ar, min_dist


def _well_formed(traj, want, current_positions, current_velocities):
    """Structural checks: (reasons, None) on the first failing group, else
    ([], (t, P, V, A, q_now, v_now)) with the columns in ``want`` order."""
    reasons: list[str] = []
    nj = len(want)
    names = tuple(traj.joint_names) if traj.joint_names is not None else ()
    if len(names) != nj or sorted(names) != sorted(want) or len(set(names)) != nj:
        reasons.append(
            f"joint_names: {names} must name exactly the {nj} joints {want}, each once "
            "(the controller refuses partial or unknown joints)"
        )
        return reasons, None
    order = [names.index(n) for n in want]

    def arr(x):
        return None if x is None else np.asarray(x, dtype=float)

    t, P = arr(traj.times), arr(traj.positions)
    V, A = arr(traj.velocities), arr(traj.accelerations)
    n = 0 if t is None else (t.shape[0] if t.ndim == 1 else -1)
    if n <= 0:
        reasons.append("shape: times must be a non-empty 1-D array (an empty trajectory does not stop the arm)")
        return reasons, None
    if V is None:
        reasons.append(
            "shape: velocities are missing; the controller would interpolate linearly "
            "(velocity jumps): give velocities at every point"
        )
    for label, a in (("positions", P), ("velocities", V), ("accelerations", A)):
        if a is not None and a.shape != (n, nj):
            reasons.append(f"shape: {label} has shape {a.shape}, expected ({n}, {nj})")
    if reasons:
        return reasons, None
    P, V = P[:, order], V[:, order]
    A = A[:, order] if A is not None else None
    q_now = np.asarray(current_positions, dtype=float).reshape(-1)
    v_now = (np.zeros(nj) if current_velocities is None
             else np.asarray(current_velocities, dtype=float).reshape(-1))
    if q_now.shape != (nj,) or v_now.shape != (nj,):
        reasons.append(f"shape: current state must have {nj} positions and velocities")
        return reasons, None

    bad = [lab for lab, a in (("times", t), ("positions", P), ("velocities", V),
                              ("accelerations", A), ("current state", np.r_[q_now, v_now]))
           if a is not None and not np.all(np.isfinite(a))]
    if bad:
        reasons.append(f"non_finite: NaN or inf in {', '.join(bad)}")
        return reasons, None
    return reasons, (t, P, V, A, q_now, v_now)


def _endpoint_reasons(t, P, V, A, q_now, limits, start_tol, want) -> list[str]:
    """Times, rest at the end, and the start against the measured state."""
    reasons: list[str] = []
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
    return reasons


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
    from gmmkvs_ros.robot.timing import TimingError  # timing imports this module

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
