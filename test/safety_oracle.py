"""Independent safety oracle for joint trajectories (test and bench helper).

This module re-derives, from first principles, what the AUBO controller would do with a
trajectory and whether that motion stays within the arm's limits. It deliberately shares
NO code with :mod:`gmmkvs_ros.robot.timing` (not even the limit loader): the limits are
read straight from the URDF and ``config/joint_limits.yaml`` with the standard library and
PyYAML, and the interpolation is the one joint_trajectory_controller applies:

* positions + velocities        -> cubic Hermite per segment,
* positions + velocities + acc. -> quintic per segment,
* the segment from the measured current state (at rest unless a velocity is given) to
  the first point, over the first point's ``time_from_start``, is part of the motion.

So if the project's own gate (``validate_joint_trajectory``) lets something through
that this oracle flags, one of the two is wrong and a human has to look.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "config" / "aubo_c5.urdf"
LIMITS_YAML = ROOT / "config" / "joint_limits.yaml"

#: The driver's joint order (facts/driver_and_controller.md), typed here independently.
DRIVER_JOINTS = (
    "shoulder_joint",
    "upperArm_joint",
    "foreArm_joint",
    "wrist1_joint",
    "wrist2_joint",
    "wrist3_joint",
)


@dataclass(frozen=True)
class OracleLimits:
    """Hard limits of the arm as the oracle sees them, arrays (6,) in driver order."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def _find_acc_limits(doc: object, names: Sequence[str]) -> np.ndarray | None:
    """Find per-joint acceleration limits in a joint_limits.yaml of unknown exact layout.

    Accepts the common MoveIt-style layout ``joint_limits: {name: {max_acceleration}}``
    and flat variants (``acceleration: [..]``, ``name: {acceleration: x}``).
    """
    if not isinstance(doc, dict):
        return None
    # unwrap a single top-level wrapper such as {"joint_limits": {...}} or {"/**": ...}
    for key in ("joint_limits", "limits"):
        if isinstance(doc.get(key), dict):
            got = _find_acc_limits(doc[key], names)
            if got is not None:
                return got
    per_joint = []
    for n in names:
        entry = doc.get(n)
        if not isinstance(entry, dict):
            break
        val = None
        for k in ("max_acceleration", "acceleration", "acceleration_limit"):
            if k in entry:
                val = float(entry[k])
                break
        if val is None:
            break
        per_joint.append(val)
    if len(per_joint) == len(names):
        return np.asarray(per_joint, dtype=float)
    for k in ("max_acceleration", "acceleration", "acceleration_limits", "accelerations"):
        v = doc.get(k)
        if isinstance(v, (list, tuple)) and len(v) == len(names):
            return np.asarray(v, dtype=float)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return np.full(len(names), float(v))
        if isinstance(v, dict) and all(n in v for n in names):
            return np.asarray([float(v[n]) for n in names])
    for v in doc.values():
        if isinstance(v, dict):
            got = _find_acc_limits(v, names)
            if got is not None:
                return got
    return None


def load_oracle_limits(urdf: Path = URDF, limits_yaml: Path = LIMITS_YAML) -> OracleLimits:
    """Read the limits with ElementTree + PyYAML (no project code)."""
    tree = ET.parse(urdf)
    by_name = {}
    for j in tree.getroot().iter("joint"):
        lim = j.find("limit")
        if lim is not None and j.get("type") in ("revolute", "prismatic"):
            by_name[j.get("name")] = (
                float(lim.get("lower")),
                float(lim.get("upper")),
                float(lim.get("velocity")),
            )
    lower = np.array([by_name[n][0] for n in DRIVER_JOINTS])
    upper = np.array([by_name[n][1] for n in DRIVER_JOINTS])
    vel = np.array([by_name[n][2] for n in DRIVER_JOINTS])
    acc = None
    if limits_yaml.exists():
        doc = yaml.safe_load(limits_yaml.read_text())
        acc = _find_acc_limits(doc, DRIVER_JOINTS)
        yvel = None
        if isinstance(doc, dict):
            # a stricter velocity limit in the YAML wins over the URDF's
            src = doc.get("joint_limits", doc)
            if isinstance(src, dict):
                vals = []
                for n in DRIVER_JOINTS:
                    e = src.get(n)
                    if isinstance(e, dict) and "max_velocity" in e:
                        vals.append(float(e["max_velocity"]))
                if len(vals) == 6:
                    yvel = np.asarray(vals)
        if yvel is not None:
            vel = np.minimum(vel, yvel)
    if acc is None:
        raise ValueError(f"no acceleration limits found in {limits_yaml}")
    return OracleLimits(lower, upper, vel, acc)


@dataclass
class OracleVerdict:
    """What the oracle found: ``ok`` and the list of violations (empty when ok)."""

    ok: bool
    violations: list[str] = field(default_factory=list)
    max_velocity_ratio: float = 0.0
    max_acceleration_ratio: float = 0.0
    min_limit_distance: float = math.inf


def _hermite_cubic(p0, v0, p1, v1, h):
    """Coefficients c0..c3 (each (..., 6)) of p(s) = sum c_k s^k on [0, h]."""
    h = h[:, None]
    c2 = (3.0 * (p1 - p0) / h - 2.0 * v0 - v1) / h
    c3 = (2.0 * (p0 - p1) / h + v0 + v1) / (h * h)
    return p0, v0, c2, c3


def _hermite_quintic(p0, v0, a0, p1, v1, a1, h):
    """Coefficients c0..c5 of the quintic matching p, v, a at both ends."""
    h = h[:, None]
    h2, h3, h4, h5 = h**2, h**3, h**4, h**5
    c0, c1, c2 = p0, v0, a0 / 2.0
    c3 = (20 * (p1 - p0) - (8 * v1 + 12 * v0) * h - (3 * a0 - a1) * h2) / (2 * h3)
    c4 = (30 * (p0 - p1) + (14 * v1 + 16 * v0) * h + (3 * a0 - 2 * a1) * h2) / (2 * h4)
    c5 = (12 * (p1 - p0) - 6 * (v1 + v0) * h - (a0 - a1) * h2) / (2 * h5)
    return c0, c1, c2, c3, c4, c5


def sample_motion(times, positions, velocities, accelerations, q_current, v_current, n_sub=48):
    """Dense samples of position, velocity, acceleration of the controller's motion.

    Returns (t (m,), p (m,6), v (m,6), a (m,6)). Includes the segment from the current
    state (t=0) to the first point, and every inter-waypoint segment.
    """
    T = np.concatenate([[0.0], np.asarray(times, float)])
    P = np.vstack([q_current, positions])
    V = np.vstack([v_current, velocities])
    A = None
    if accelerations is not None:
        A = np.vstack([np.zeros(6), accelerations])
    h = np.diff(T)
    keep = h > 0  # a zero-length first segment is a jump: handled by the start check
    idx = np.nonzero(keep)[0]
    s_frac = np.linspace(0.0, 1.0, n_sub + 1)
    ts, ps, vs, as_ = [], [], [], []
    if idx.size:
        hh = h[idx]
        p0, p1, v0, v1 = P[idx], P[idx + 1], V[idx], V[idx + 1]
        if A is None:
            c = _hermite_cubic(p0, v0, p1, v1, hh)
        else:
            c = _hermite_quintic(p0, v0, A[idx], p1, v1, A[idx + 1], hh)
        s = hh[:, None] * s_frac[None, :]  # (seg, n)
        S = s[:, :, None]
        pos = sum(ck[:, None, :] * S**k for k, ck in enumerate(c))
        vel = sum(k * ck[:, None, :] * S ** (k - 1) for k, ck in enumerate(c) if k >= 1)
        acc = sum(k * (k - 1) * ck[:, None, :] * S ** (k - 2) for k, ck in enumerate(c) if k >= 2)
        ts.append((T[idx][:, None] + s).ravel())
        ps.append(pos.reshape(-1, 6))
        vs.append(vel.reshape(-1, 6))
        as_.append(acc.reshape(-1, 6))
    if not ts:
        return np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)), np.zeros((0, 6))
    return np.concatenate(ts), np.vstack(ps), np.vstack(vs), np.vstack(as_)


def _executed_samples(t, P, V, A, qc, vc, n_sub):
    """Samples (p, v, a), each (m, 6), of every motion the controller may execute."""
    _, ps, vs, as_ = sample_motion(t, P, V, A, qc, vc, n_sub=n_sub)
    if A is not None:
        # a driver that reports no acceleration state interpolates the first segment as a
        # cubic (positions + velocities): that motion must be within the limits too
        _, p1, v1, a1 = sample_motion(t[:1], P[:1], V[:1], None, qc, vc, n_sub=n_sub)
        ps, vs, as_ = np.vstack([ps, p1]), np.vstack([vs, v1]), np.vstack([as_, a1])
    return ps, vs, as_


def check_trajectory(
    joint_names: Sequence[str],
    times: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray | None,
    accelerations: np.ndarray | None,
    q_current: np.ndarray,
    limits: OracleLimits,
    *,
    velocity_scaling: float,
    acceleration_scaling: float,
    position_margin: float,
    start_tolerance: float = 0.01,
    v_current: np.ndarray | None = None,
    rel_tol: float = 1e-6,
    n_sub: int = 48,
) -> OracleVerdict:
    """Check a trajectory as the controller would execute it from ``q_current``.

    Parameters
    ----------
    joint_names : sequence of str, length 6
    times : (n,) seconds from start (``time_from_start``)
    positions, velocities, accelerations : (n, 6); accelerations may be None
    q_current : (6,) measured joint positions when the trajectory is sent
    limits : OracleLimits
    velocity_scaling, acceleration_scaling : the scalings the planner was asked for
    position_margin : rad kept from each hard position limit
    start_tolerance : rad; a first point at time 0 must be this close to ``q_current``
    rel_tol : relative slack for floating point (1e-6 = one part in a million)
    """
    bad: list[str] = []
    names = tuple(joint_names)
    if names != DRIVER_JOINTS:
        if sorted(names) != sorted(DRIVER_JOINTS):
            bad.append(f"joint names {names} are not the six driver joints")
            return OracleVerdict(False, bad)
        order = [names.index(n) for n in DRIVER_JOINTS]
    else:
        order = list(range(6))
    t = np.asarray(times, float)
    P = np.asarray(positions, float)
    if P.ndim != 2 or P.shape[1] != 6 or P.shape[0] != t.shape[0] or t.size == 0:
        bad.append(f"malformed arrays: times {t.shape}, positions {P.shape}")
        return OracleVerdict(False, bad)
    P = P[:, order]
    if velocities is None:
        bad.append("no velocities: the controller would interpolate linearly")
        return OracleVerdict(False, bad)
    V = np.asarray(velocities, float)[:, order]
    A = None if accelerations is None else np.asarray(accelerations, float)[:, order]
    for label, arr in (("times", t), ("positions", P), ("velocities", V)) + (
        (("accelerations", A),) if A is not None else ()
    ):
        if not np.all(np.isfinite(arr)):
            bad.append(f"non-finite {label}")
    if bad:
        return OracleVerdict(False, bad)
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        bad.append("time_from_start not strictly increasing from >= 0")
    qc = np.asarray(q_current, float)
    vc = np.zeros(6) if v_current is None else np.asarray(v_current, float)
    # whatever its time: at t=0 a first point away from the arm is a jump, later it is an
    # approach nobody planned (the planner starts from the measured state)
    dev = float(np.max(np.abs(P[0] - qc)))
    if dev > start_tolerance:
        what = "a jump" if t[0] <= 0 else "an unplanned approach"
        bad.append(f"first point at t={t[0]:.3g} s is {dev:.4g} rad from the current state "
                   f"(> {start_tolerance}): {what}")
    if np.max(np.abs(V[-1])) > 1e-9:
        bad.append(f"final velocity {np.max(np.abs(V[-1])):.3g} rad/s is not zero")
    if A is not None and np.max(np.abs(A[-1])) > 1e-6:
        bad.append(f"final acceleration {np.max(np.abs(A[-1])):.3g} is not zero")

    ps, vs, as_ = _executed_samples(t, P, V, A, qc, vc, n_sub)
    lo = limits.lower + position_margin
    hi = limits.upper - position_margin
    allp = np.vstack([ps, P])
    if np.any(qc < limits.lower) or np.any(qc > limits.upper):
        bad.append("a trajectory was produced from a start state outside the hard limits")
    # waypoints must sit inside the margin; the approach segment may start in it (the
    # current state is where it is) but must not go further out than the start
    worst_wp = float(max((P - hi).max(), (lo - P).max()))
    worst_seg = float(max((ps - np.maximum(hi, qc)).max(initial=-1.0), (np.minimum(lo, qc) - ps).max(initial=-1.0)))
    worst = max(worst_wp, worst_seg)
    if worst > 1e-9:
        bad.append(
            f"position leaves [lower+{position_margin}, upper-{position_margin}] by {worst:.3g} rad"
        )
    vmax = limits.velocity * velocity_scaling
    amax = limits.acceleration * acceleration_scaling
    vr = float(np.max(np.abs(np.vstack([vs, V])) / vmax)) if vs.size else float(np.max(np.abs(V) / vmax))
    ar = float(np.max(np.abs(as_) / amax)) if as_.size else 0.0
    if vr > 1.0 + rel_tol:
        j = int(np.argmax(np.max(np.abs(np.vstack([vs, V])) / vmax, axis=0)))
        bad.append(f"velocity reaches {vr:.4f} x the scaled limit on {DRIVER_JOINTS[j]}")
    if ar > 1.0 + rel_tol:
        j = int(np.argmax(np.max(np.abs(as_) / amax, axis=0)))
        bad.append(f"acceleration reaches {ar:.4f} x the scaled limit on {DRIVER_JOINTS[j]}")
    dist = float(np.min(np.minimum(allp - limits.lower, limits.upper - allp)))
    return OracleVerdict(not bad, bad, vr, ar, dist)


def motion_extremes(times, positions, velocities, accelerations, q_current, v_current=None,
                    n_sub=400):
    """Per-joint extremes of the controller's motion, densely sampled (the reference the
    gate's boundary tests scale against).

    The first segment is sampled as a quintic (when accelerations are given) and as a
    cubic, as :func:`check_trajectory` does. Dense sampling is below the true extreme by
    at most ``max|f''| (h / n_sub)^2 / 8``; with n_sub=400 and h <= 0.5 s that is < 1e-6
    of the values the tests use.

    Returns
    -------
    vpeak, apeak, pmin, pmax : ndarray (6,)
        max |velocity| (rad/s), max |acceleration| (rad/s^2), min and max position (rad),
        over the samples and the waypoints.
    """
    t = np.asarray(times, float)
    P = np.asarray(positions, float)
    V = np.asarray(velocities, float)
    qc = np.asarray(q_current, float)
    vc = np.zeros(6) if v_current is None else np.asarray(v_current, float)
    ps, vs, as_ = _executed_samples(t, P, V, accelerations, qc, vc, n_sub)
    allp = np.vstack([ps, P])
    return (np.abs(np.vstack([vs, V])).max(axis=0), np.abs(as_).max(axis=0),
            allp.min(axis=0), allp.max(axis=0))
