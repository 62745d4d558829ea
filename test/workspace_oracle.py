"""Independent oracle for the workspace and self-collision gate (test and bench helper).

It shares no code with :mod:`gmmkvs_ros.robot.collision` or :mod:`gmmkvs_ros.robot.kinematics`:

* the kinematic chain and the collision cylinders are read from the URDF with ElementTree;
* forward kinematics is written here (URDF rpy and axis-angle rotations in numpy), for all
  samples at once;
* each collision cylinder is taken as a capsule (its axis segment plus the radius, as the
  gate documents), and capsule distances are closed-form segment-to-segment distances in
  numpy (no coal);
* the motion is re-sampled far more densely than the gate samples it (``n_sub`` points per
  waypoint segment with :func:`safety_oracle.sample_motion`, 8 by default: 800 Hz for
  10 ms waypoints), including the segment from the measured state.

Table and box: the link origins, the tool point and the link capsules. A capsule's lowest
(or farthest) point along an axis is found here by minimising over its surface in closed
form: the axis coordinate along the segment is linear, so the extreme is at an end, and the
ball adds the radius. Capsule ends below the table at every one of ``n_random`` random
configurations (the base on its mounting face) are exempt from the table check (its own
sampling and seed); the gate documents the same rule.

Which pairs: every two links with collision geometry, except links joined by one joint,
and pairs whose capsules overlap at every one of ``n_random`` random configurations inside
the joint limits (its own sampling and seed).

Tolerance: the gate checks the controller's samples, ``1 / rate`` apart. Between two of
them no point of the arm moves more than ``v_max / (2 rate)`` from the nearer sample,
where ``v_max`` is the largest point speed of the motion, so a pair distance changes by at
most ``v_max / rate``. The oracle measures ``v_max`` on its dense samples and uses
``tol = 1.25 v_max / rate``: it reports a VIOLATION when a point comes below
``table_height + table_margin - tol``, more than ``tol`` outside the box, or two capsules
closer than ``self_collision_margin - tol``; and ``near`` when anything comes within
``tol`` of its limit (a refusal by the gate must be ``near`` or a violation).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from safety_oracle import DRIVER_JOINTS, URDF, sample_motion


# ------------------------------------------------------------------------------- model
def _floats(text: str | None, n: int = 3) -> np.ndarray:
    return np.zeros(n) if text is None else np.array([float(v) for v in text.split()])


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _origin(el) -> np.ndarray:
    T = np.eye(4)
    o = el.find("origin") if el is not None else None
    if o is not None:
        T[:3, :3] = _rpy(*_floats(o.get("rpy")))
        T[:3, 3] = _floats(o.get("xyz"))
    return T


@dataclass
class OracleArm:
    """The arm as the oracle reads it from the URDF."""

    joints: list  # (name, type, parent link, child link, origin (4,4), axis (3,)) in tree order
    capsules: dict  # link -> list of (a (3,), b (3,), radius): axis end points in the link frame
    lower: np.ndarray
    upper: np.ndarray
    root: str
    tool_link: str = "flange"
    tool_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def moving_links(self) -> list[str]:
        """Child links of the revolute joints, driver order."""
        by = {j[0]: j[3] for j in self.joints}
        return [by[n] for n in DRIVER_JOINTS]


def load_arm(urdf: Path | str = URDF, tool_offset: Sequence[float] = (0.0, 0.0, 0.0)) -> OracleArm:
    """Chain, limits and collision cylinders of ``urdf`` (path or XML text)."""
    text = str(urdf)
    root = ET.fromstring(text) if "<robot" in text else ET.parse(text).getroot()
    raw = []
    for j in root.iter("joint"):
        axis = _floats(j.find("axis").get("xyz")) if j.find("axis") is not None else np.array([1.0, 0, 0])
        raw.append((j.get("name"), j.get("type"), j.find("parent").get("link"),
                    j.find("child").get("link"), _origin(j), axis / np.linalg.norm(axis)))
    children = {r[3] for r in raw}
    links = [ln.get("name") for ln in root.iter("link")]
    base = [ln for ln in links if ln not in children][0]
    ordered, known = [], {base}
    while len(ordered) < len(raw):  # parents before children
        for r in raw:
            if r not in ordered and r[2] in known:
                ordered.append(r)
                known.add(r[3])
    caps = {}
    for ln in root.iter("link"):
        for c in ln.findall("collision"):
            cyl = c.find("geometry/cylinder")
            if cyl is None:
                raise ValueError(f"oracle handles cylinder collision elements only ({ln.get('name')})")
            T = _origin(c)
            half = 0.5 * float(cyl.get("length"))
            a = T[:3, 3] + T[:3, 2] * half
            b = T[:3, 3] - T[:3, 2] * half
            caps.setdefault(ln.get("name"), []).append((a, b, float(cyl.get("radius"))))
    lim = {}
    for j in root.iter("joint"):
        if j.get("type") == "revolute":
            lim[j.get("name")] = (float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
    return OracleArm(ordered, caps, np.array([lim[n][0] for n in DRIVER_JOINTS]),
                     np.array([lim[n][1] for n in DRIVER_JOINTS]), base,
                     tool_offset=np.asarray(tool_offset, dtype=float))


def _axis_rotation(axis: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Rotations (n, 3, 3) about a unit axis by angles th (n,) (Rodrigues)."""
    x, y, z = axis
    c, s = np.cos(th), np.sin(th)
    C = 1.0 - c
    return np.stack([
        np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
        np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
        np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1),
    ], -2)


def link_poses(arm: OracleArm, Q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Base-frame pose (R (n,3,3), p (n,3)) of every link for joint rows Q (n, 6)."""
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    n = Q.shape[0]
    col = {name: i for i, name in enumerate(DRIVER_JOINTS)}
    poses = {arm.root: (np.broadcast_to(np.eye(3), (n, 3, 3)), np.zeros((n, 3)))}
    for name, kind, parent, child, T, axis in arm.joints:
        R0, p0 = poses[parent]
        R = np.einsum("nij,jk->nik", R0, T[:3, :3])
        p = p0 + np.einsum("nij,j->ni", R0, T[:3, 3])
        if kind in ("revolute", "continuous"):
            R = np.einsum("nij,njk->nik", R, _axis_rotation(axis, Q[:, col[name]]))
        poses[child] = (R, p)
    return poses


def checked_points(arm: OracleArm, poses) -> tuple[list[str], np.ndarray]:
    """Names and positions (n, p, 3): origins of the revolute joints' child links, the tool."""
    names = [f"{ln} origin" for ln in arm.moving_links] + ["tool"]
    pts = [poses[ln][1] for ln in arm.moving_links]
    R, p = poses[arm.tool_link]
    pts.append(p + np.einsum("nij,j->ni", R, arm.tool_offset))
    return names, np.stack(pts, axis=1)


def body_points(arm: OracleArm, poses) -> tuple[list[str], np.ndarray, np.ndarray]:
    """:func:`checked_points` (radius 0) then each capsule's two axis ends with its radius.

    Returns names (p,), positions (n, p, 3) and radii (p,).
    """
    names, P = checked_points(arm, poses)
    ends, radii = [], [0.0] * len(names)
    for link, a, b, rad in _world_capsules(arm, poses):
        names += [f"{link} body", f"{link} body"]
        ends += [a, b]
        radii += [rad, rad]
    return names, np.concatenate([P, np.stack(ends, axis=1)], axis=1), np.array(radii)


def table_exempt(arm: OracleArm, floor: float, n_random: int = 500, seed: int = 7) -> np.ndarray:
    """Mask (p,) of the :func:`body_points` columns: capsule ends whose ball reaches below
    ``floor`` at every one of ``n_random`` random configurations inside the limits."""
    Q = np.random.default_rng(seed).uniform(arm.lower, arm.upper, (n_random, 6))
    names, P, r = body_points(arm, link_poses(arm, Q))
    body = np.array([n.endswith(" body") for n in names])
    return body & np.all(P[:, :, 2] - r < floor, axis=0)


# ------------------------------------------------------------------------------- distances
def segment_distance(p1, q1, p2, q2) -> np.ndarray:
    """Distances (n,) between segments [p1, q1] and [p2, q2] (arrays (n, 3)), closed form.

    Minimise |p1 + s d1 - p2 - t d2| over s, t in [0, 1]: the unconstrained solution, then
    clamping one parameter and re-solving the other (the standard case analysis).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    tiny = 1e-15
    A, E = np.maximum(a, tiny), np.maximum(e, tiny)
    denom = a * e - b * b
    # general case: unconstrained s (0 for parallel segments), then t for that s
    s = np.where(denom > tiny * A * E, np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0, 1), 0.0)
    t = (b * s + f) / E
    # t outside [0, 1]: clamp it and take the s closest to that end point
    s = np.where(t < 0, np.clip(-c / A, 0, 1), np.where(t > 1, np.clip((b - c) / A, 0, 1), s))
    # degenerate segments (points)
    point2 = e <= tiny
    s = np.where(point2, np.clip(-c / A, 0, 1), s)
    t = np.where(point2, 0.0, t)
    point1 = a <= tiny
    s = np.where(point1, 0.0, s)
    t = np.where(point1, np.clip(f / E, 0, 1), t)
    t = np.clip(t, 0.0, 1.0)
    gap = (p1 + d1 * s[:, None]) - (p2 + d2 * t[:, None])
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


def _world_capsules(arm: OracleArm, poses):
    out = []
    for link, caps in arm.capsules.items():
        R, p = poses[link]
        for a, b, rad in caps:
            out.append((link, p + R @ a, p + R @ b, rad))
    return out


def capsule_pairs(arm: OracleArm, n_random: int = 500, seed: int = 7) -> list[tuple[str, str]]:
    """Link pairs the oracle checks (see the module docstring)."""
    adjacent = {frozenset((j[2], j[3])) for j in arm.joints}
    links = list(arm.capsules)
    cand = [(a, b) for i, a in enumerate(links) for b in links[i + 1:]
            if frozenset((a, b)) not in adjacent]
    Q = np.random.default_rng(seed).uniform(arm.lower, arm.upper, (n_random, 6))
    d = pair_distances(arm, link_poses(arm, Q), cand)
    return [pair for pair, dist in zip(cand, d) if not np.all(dist < 0)]


def pair_distances(arm: OracleArm, poses, pairs) -> np.ndarray:
    """Capsule surface distances (len(pairs), n) (negative: overlapping)."""
    caps = _world_capsules(arm, poses)
    rows = []
    for la, lb in pairs:
        best = None
        for ka, a0, a1, ra in caps:
            if ka != la:
                continue
            for kb, b0, b1, rb in caps:
                if kb != lb:
                    continue
                d = segment_distance(a0, a1, b0, b1) - ra - rb
                best = d if best is None else np.minimum(best, d)
        rows.append(best)
    return np.array(rows)


# ------------------------------------------------------------------------------- verdict
def demonstrated_box(arm: OracleArm, joint_positions: Sequence[np.ndarray], margin: float,
                     bodies: bool = True) -> np.ndarray:
    """[x_min, y_min, z_min, x_max, y_max, z_max] of the link bodies, origins and tool point
    (``bodies`` False: the origins and tool point only, as old skill files) over the
    demos, grown by ``margin``."""
    Q = np.vstack([np.asarray(q, float) for q in joint_positions])
    poses = link_poses(arm, Q)
    if bodies:
        _, P, r = body_points(arm, poses)
    else:
        P = checked_points(arm, poses)[1]
        r = np.zeros(P.shape[1])
    lo = (P - r[:, None]).reshape(-1, 3).min(axis=0)
    hi = (P + r[:, None]).reshape(-1, 3).max(axis=0)
    return np.concatenate([lo - margin, hi + margin])


@dataclass
class WorkspaceVerdict:
    """``ok``: no violation beyond ``tol``; ``near``: something within ``tol`` of a limit."""

    ok: bool
    near: bool
    violations: list[str] = field(default_factory=list)
    min_table_clearance: float = math.inf  # m above table_height + table_margin
    min_box_clearance: float = math.inf  # m inside the box (negative: outside)
    min_pair_clearance: float = math.inf  # m beyond self_collision_margin
    tol: float = 0.0


def dense_samples(times, positions, velocities, accelerations, q_now, v_now=None, n_sub=8):
    """(t (m,), Q (m, 6), family (m,)) of the controller's motion.

    Family 0 is the interpolation with the points' accelerations (quintic) or without
    (cubic); with accelerations, family 1 adds the first segment as a cubic too (a driver
    without an acceleration state).
    """
    v_now = np.zeros(6) if v_now is None else np.asarray(v_now, float)
    t, p, _, _ = sample_motion(times, positions, velocities, accelerations, q_now, v_now, n_sub)
    fam = np.zeros(len(t), dtype=int)
    if accelerations is not None:
        tc, pc, _, _ = sample_motion(times, positions, velocities, None, q_now, v_now, n_sub)
        first = tc <= float(np.asarray(times)[0])
        t, p = np.concatenate([t, tc[first]]), np.vstack([p, pc[first]])
        fam = np.concatenate([fam, np.ones(int(first.sum()), dtype=int)])
    return t, p, fam


def check_motion(arm: OracleArm, t: np.ndarray, Q: np.ndarray, family=None, *, box, table_height: float,
                 table_margin: float, self_collision_margin: float, pairs, gate_rate: float = 200.0,
                 check_workspace: bool = True, check_self_collision: bool = True,
                 box_bodies: bool = True) -> WorkspaceVerdict:
    """Judge the dense samples (t, Q) of a motion; see the module docstring for ``tol``.

    ``box_bodies`` False: the box applies to the link origins and tool point only (an old
    skill file's origins box).
    """
    poses = link_poses(arm, Q)
    names, allp, rad = body_points(arm, poses)
    # largest point speed: link origins, tool and capsule end points, dense differences
    family = np.zeros(len(t), dtype=int) if family is None else np.asarray(family)
    speed = 0.0
    for fam in np.unique(family):
        sel = np.nonzero(family == fam)[0]
        sel = sel[np.argsort(t[sel], kind="stable")]
        dt = np.diff(t[sel])
        keep = dt > 1e-9
        step = np.linalg.norm(np.diff(allp[sel], axis=0), axis=2).max(axis=1)
        speed = max(speed, float((step[keep] / dt[keep]).max(initial=0.0)))
    tol = 1.25 * speed / gate_rate + 1e-9
    v = WorkspaceVerdict(True, False, tol=tol)
    if check_workspace:
        floor = table_height + table_margin
        z = allp[:, :, 2] - rad - floor
        z[:, table_exempt(arm, floor)] = np.inf
        v.min_table_clearance = float(z.min())
        box = np.asarray(box, float)
        R = rad[:, None]
        inside = np.minimum(allp - R - box[:3], box[3:] - allp - R).min(axis=2)
        if not box_bodies:
            inside[:, [n.endswith(" body") for n in names]] = np.inf
        v.min_box_clearance = float(inside.min())
        if v.min_table_clearance < -tol:
            i, c = np.unravel_index(np.argmin(z), z.shape)
            v.violations.append(f"{names[c]} at t={t[i]:.3f} s is {-z[i, c]:.4f} m below "
                                f"table_height + table_margin (tol {tol:.4f} m)")
        if v.min_box_clearance < -tol:
            i, c = np.unravel_index(np.argmin(inside), inside.shape)
            v.violations.append(f"{names[c]} at t={t[i]:.3f} s is {-inside[i, c]:.4f} m outside "
                                f"the box (tol {tol:.4f} m)")
    if check_self_collision and pairs:
        d = pair_distances(arm, poses, pairs) - self_collision_margin
        v.min_pair_clearance = float(d.min())
        if v.min_pair_clearance < -tol:
            k, i = np.unravel_index(np.argmin(d), d.shape)
            v.violations.append(f"{pairs[k][0]} and {pairs[k][1]} at t={t[i]:.3f} s are "
                                f"{d[k, i] + self_collision_margin:.4f} m apart (< margin "
                                f"{self_collision_margin} - tol {tol:.4f} m)")
    v.ok = not v.violations
    v.near = min(v.min_table_clearance, v.min_box_clearance, v.min_pair_clearance) < tol
    return v
