"""Workspace and self-collision checks of the validation gate (Pinocchio + coal, no ROS).

Every trajectory that reaches the controller is sampled as the controller interpolates it
(:func:`gmmkvs_ros.robot.gate.sample_trajectory`, 200 Hz by default, the approach segment
from the measured state included) and each sample is checked for

* **self-collision**: the ``<collision>`` cylinders of the collision URDF (default the
  package's ``config/aubo_c5.urdf``; its geometry is attached to the arm's model by joint
  name, so a robot description with other link names or mesh shells still gets the
  capsules, after a check that both describe the same kinematics), checked as capsules (the
  cylinder plus hemispherical caps: never smaller, and capsule distance is closed-form
  in coal), must keep ``self_collision_margin`` from each other. Pairs of adjacent links
  are not checked (they touch at their common joint), nor pairs whose envelopes overlap
  at every configuration by construction (found once per model on random configurations
  inside the joint limits, without the margin, so raising the margin never drops a pair);
* **the table**: every link origin and the tool point keep ``table_margin`` above the
  plane ``z = table_height`` (base frame);
* **the keep-in box**: every link origin and the tool point stay inside an axis-aligned
  box (base frame). By default it is the workspace demonstrated at training time (the
  bounding box of the same points over every demonstration sample, stored in the skill
  file) plus ``workspace_margin``; an explicit box replaces it; a skill without a stored
  workspace gets ``default_workspace_box`` and the report says so.

Self-collision runs as one batch of coal queries over all samples
(``pinocchio.computeCollisionsInParallel`` on a :class:`pinocchio.GeometryPool`, capsules
inflated by half the margin, so "in collision" means "closer than the margin"); the
table and box are plain comparisons of the point positions, computed for all samples at
once. Only a refused trajectory is looked at sample by sample, to name the first sample
time, the links and the plane or box face.
"""
from __future__ import annotations

import math
import numbers
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import coal
import numpy as np
import pinocchio as pin

from gmmkvs_ros.robot.kinematics import ArmKinematics, KinematicsError, read_urdf
from gmmkvs_ros.robot.link_points import (
    CollisionModelError,
    _ChainFK,
    _link_name,
    _root_placement,
    check_points,
)
from gmmkvs_ros.robot.timing import JointTrajectory
from gmmkvs_ros.robot.gate import sample_trajectory
from gmmkvs_ros.errors import RobotError

__all__ = [
    "WorkspaceError",
    "WorkspaceGate",
    "WorkspaceReport",
    "WorkspaceSettings",
    "demonstrated_workspace",
]

#: Box of the arm's reach (m, base frame) used when a skill stores no demonstrated
#: workspace: the links add up to about 0.9 m from the shoulder; the flange is 1.01 m high at zero.
DEFAULT_BOX = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.25)
#: Random configurations used to find the link pairs in contact at every configuration.
_CONTACT_SAMPLES = 256
_FACES = ("x_min", "y_min", "z_min", "x_max", "y_max", "z_max")


class WorkspaceError(RobotError, ValueError):
    """Bad workspace or collision settings (the message names the setting and the fix)."""


def _finite(name: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise WorkspaceError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise WorkspaceError(f"{name} must be in [{lo}, {hi}], got {value!r}")
    return float(value)


def _box(name: str, value: Any) -> tuple[float, ...] | None:
    if value is None or (isinstance(value, (list, tuple, np.ndarray)) and len(value) == 0):
        return None
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise WorkspaceError(f"{name} must be 6 numbers [x_min, y_min, z_min, x_max, y_max, "
                             f"z_max] (m, base frame), got {value!r}") from None
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise WorkspaceError(f"{name} must be 6 finite numbers [x_min, y_min, z_min, x_max, "
                             f"y_max, z_max] (m, base frame), got {value!r}")
    if np.any(arr[:3] >= arr[3:]):
        raise WorkspaceError(f"{name}: every minimum must be below its maximum, got "
                             f"{arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class WorkspaceSettings:
    """What the workspace gate checks; the defaults are the safe ones.

    Attributes
    ----------
    check_workspace : bool
        Table plane and keep-in box for every link origin and the tool point.
    check_self_collision : bool
        Link capsules against each other.
    workspace_box : tuple of 6 float or None
        Explicit keep-in box ``(x_min, y_min, z_min, x_max, y_max, z_max)`` (m, base
        frame); None: the skill's demonstrated workspace grown by ``workspace_margin``.
    workspace_margin : float
        m added on every side of the demonstrated workspace.
    default_workspace_box : tuple of 6 float
        Keep-in box for skills that store no demonstrated workspace.
    table_height : float
        z (m, base frame) of the table surface; the base frame is the mounting face.
    table_margin : float
        m every checked point keeps above the table.
    self_collision_margin : float
        m every pair of checked link capsules keeps from each other.
    sample_rate : float
        Hz at which the interpolated motion is checked (the controller's update rate).
    collision_urdf : str or None
        URDF path whose ``<collision>`` elements are the link envelopes; None: the
        package's ``config/aubo_c5.urdf``.
    """

    check_workspace: bool = True
    check_self_collision: bool = True
    workspace_box: tuple[float, ...] | None = None
    workspace_margin: float = 0.10
    default_workspace_box: tuple[float, ...] = DEFAULT_BOX
    table_height: float = 0.0
    table_margin: float = 0.03
    self_collision_margin: float = 0.005
    sample_rate: float = 200.0
    collision_urdf: str | None = None

    def __post_init__(self) -> None:
        for name in ("check_workspace", "check_self_collision"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise WorkspaceError(f"{name} must be true or false, got {getattr(self, name)!r}")
        object.__setattr__(self, "workspace_box", _box("workspace_box", self.workspace_box))
        default = _box("default_workspace_box", self.default_workspace_box)
        if default is None:
            raise WorkspaceError("default_workspace_box must be 6 numbers; it is used for "
                                 "skills without a demonstrated workspace")
        object.__setattr__(self, "default_workspace_box", default)
        _finite("workspace_margin", self.workspace_margin, 0.0, 2.0)
        _finite("table_height", self.table_height, -2.0, 2.0)
        _finite("table_margin", self.table_margin, 0.0, 1.0)
        _finite("self_collision_margin", self.self_collision_margin, 0.0, 0.2)
        _finite("sample_rate", self.sample_rate, 10.0, 10000.0)
        if self.collision_urdf is not None and not isinstance(self.collision_urdf, str):
            raise WorkspaceError(f"collision_urdf must be a path or None, got {self.collision_urdf!r}")
        if self.collision_urdf == "":
            object.__setattr__(self, "collision_urdf", None)

    @property
    def disabled(self) -> list[str]:
        """Names of the checks switched off (empty when every check runs)."""
        return [n for n in ("check_workspace", "check_self_collision") if not getattr(self, n)]


@dataclass
class WorkspaceReport:
    """Verdict of :meth:`WorkspaceGate.check`.

    Attributes
    ----------
    ok : bool
    reasons : list of str
        Each starts with a code: ``self_collision:``, ``workspace_table:``,
        ``workspace_box:``, then the first sample time, the links or plane / face, the
        distances (m) and what to do.
    notes : list of str
        What the caller must be told even when ``ok`` (a default box, a check switched off).
    samples : int
        Samples checked.
    box : tuple of 6 float or None
        Keep-in box used (m, base frame).
    box_source : str
    first_violation_time : float or None
        Time (s) of the earliest refused sample.
    """

    ok: bool
    reasons: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    samples: int = 0
    box: tuple[float, ...] | None = None
    box_source: str = ""
    first_violation_time: float | None = None

    @property
    def codes(self) -> set[str]:
        """The set of reason codes (text before the first colon)."""
        return {r.split(":", 1)[0] for r in self.reasons}

    def __bool__(self) -> bool:
        return self.ok


def _urdf_text(urdf: str | Path | None) -> str:
    try:
        return read_urdf(urdf)[0]
    except KinematicsError as err:
        raise CollisionModelError(str(err)) from err


def demonstrated_workspace(kin: ArmKinematics, joint_positions: Sequence[np.ndarray]) -> dict:
    """Bounding box of the checked points over every demonstration sample.

    Parameters
    ----------
    kin : ArmKinematics
        With the skill's tool offset.
    joint_positions : list of ndarray (n_i, 6)
        Demonstrations (rad), ``kin.joint_names`` order.

    Returns
    -------
    dict
        ``{"min": [x, y, z], "max": [x, y, z], "points": [...], "samples": n}`` (m, base
        frame), JSON-ready for the skill's metadata.
    """
    pts = check_points(kin)
    rows = [np.asarray(Q, dtype=float).reshape(-1, 6) for Q in joint_positions]
    Q = np.vstack(rows) if rows else np.zeros((0, 6))
    if len(Q) == 0:
        raise WorkspaceError("no demonstration samples to take the workspace from")
    Qm = Q if kin._identity_order else np.stack([kin._to_model(q) for q in Q])
    P = _ChainFK(kin.model, pts, kin._bMo).positions(Qm).reshape(-1, 3)
    return {"min": P.min(axis=0).tolist(), "max": P.max(axis=0).tolist(),
            "points": [p[0] for p in pts], "samples": int(len(Q))}


# ---------------------------------------------------------------------------- gate
class WorkspaceGate:
    """Self-collision, table and keep-in box checks on sampled trajectories.

    Parameters
    ----------
    kinematics : ArmKinematics
        The skill's (its tool frame is the checked tool point).
    collision_urdf : str or Path, optional
        URDF path or XML whose ``<collision>`` elements are the link envelopes (default
        ``settings.collision_urdf``, else the package's ``config/aubo_c5.urdf``). Its joints must match ``kinematics`` (same
        names, placements within 0.1 mm / 1e-4 rad); the links may be named differently.
    settings : WorkspaceSettings, optional
    demonstrated : dict, optional
        :func:`demonstrated_workspace` of the skill, or None (old skill files).

    Attributes
    ----------
    box : tuple of 6 float
        Keep-in box in use (m, base frame).
    box_source : str
    checked_pairs : list of (str, str)
        Link pairs checked for self-collision.
    excluded_pairs : dict of (str, str) to str
        Link pairs not checked, with the reason.
    notes : list of str
        Repeated in every report (default box, checks switched off).

    Raises
    ------
    CollisionModelError
        Self-collision checking is on and the URDF has no usable collision geometry.
    """

    def __init__(self, kinematics: ArmKinematics, collision_urdf: str | Path | None = None,
                 settings: WorkspaceSettings | None = None,
                 demonstrated: dict | None = None) -> None:
        self.settings = settings = settings or WorkspaceSettings()
        self.kinematics = kinematics
        self.notes: list[str] = []
        for name in settings.disabled:
            self.notes.append(f"{name} is false: that check is OFF for this motion")
        self.box, self.box_source = self._resolve_box(settings, demonstrated)
        model = kinematics.model
        self._model = model
        geom = pin.GeometryModel()
        self.checked_pairs: list[tuple[str, str]] = []
        self.excluded_pairs: dict[tuple[str, str], str] = {}
        self._pair_kind: list[tuple[str, Any, Any]] = []  # per collision pair: its links
        self._links: list[str] = []
        if settings.check_self_collision:
            source = collision_urdf if collision_urdf is not None else settings.collision_urdf
            self._add_links(geom, _urdf_text(source))
        self._points: list = []
        if settings.check_workspace:
            self._add_workspace()
        self._geom = geom
        self._gdata = geom.createData()
        self._data = model.createData()
        self._pool = pin.GeometryPool(model, geom, 1) if len(geom.collisionPairs) else None

    # ---------------------------------------------------------------- building
    @staticmethod
    def _resolve_box(s: WorkspaceSettings, demonstrated: dict | None):
        if s.workspace_box is not None:
            return s.workspace_box, "the configured workspace_box"
        if demonstrated is not None:
            try:
                lo = np.asarray(demonstrated["min"], dtype=float) - s.workspace_margin
                hi = np.asarray(demonstrated["max"], dtype=float) + s.workspace_margin
            except (KeyError, TypeError, ValueError) as err:
                raise WorkspaceError(f"the skill's demonstrated workspace is unreadable "
                                     f"({err}); retrain the skill") from err
            if lo.shape == (3,) and hi.shape == (3,) and np.all(np.isfinite(lo + hi)):
                box = tuple(float(v) for v in np.concatenate([lo, hi]))
                return box, (f"the demonstrated workspace + workspace_margin "
                             f"{s.workspace_margin:g} m")
            raise WorkspaceError("the skill's demonstrated workspace is not 2 x 3 finite "
                                 "numbers; retrain the skill")
        return s.default_workspace_box, "default_workspace_box"

    def _add_links(self, geom: pin.GeometryModel, xml: str) -> None:
        try:
            cmodel = pin.buildModelFromXML(xml)
            links = pin.buildGeomFromUrdfString(cmodel, xml, pin.GeometryType.COLLISION)
        except (RuntimeError, ValueError) as err:
            raise CollisionModelError(
                f"the collision URDF cannot be loaded ({err}); the gate needs <cylinder>, "
                "<sphere> or <box> collision elements (no meshes)") from err
        expected = Counter()
        for link in ET.fromstring(xml).iter("link"):
            expected[link.get("name")] += len(link.findall("collision"))
        got = Counter(cmodel.frames[o.parentFrame].name for o in links.geometryObjects)
        missing = sorted(n for n, c in expected.items() if got[n] < c)
        if missing:
            raise CollisionModelError(
                f"collision elements of {missing} could not be loaded (URDF has no capsule "
                "element; use <cylinder>, <sphere> or <box>, no meshes)")
        if not links.geometryObjects:
            raise CollisionModelError(
                "the collision URDF has no <collision> elements, so self-collision cannot be "
                "checked; use the package's config/aubo_c5.urdf (link capsules) or add "
                "<cylinder> collision elements, or set check_self_collision false (not "
                "recommended)")
        model = self._model
        joint_of, root = self._joint_map(cmodel)
        for o in links.geometryObjects:  # onto the arm's model, by joint name
            if o.parentJoint == 0:  # the base: keep its place relative to the first joint
                o.placement = root * o.placement
            o.parentJoint = joint_of[o.parentJoint]
            o.parentFrame = 0
        half = 0.5 * self.settings.self_collision_margin
        objs = []
        for o in links.geometryObjects:
            g = o.geometry
            if isinstance(g, coal.Cylinder):
                shape = coal.Capsule(g.radius + half, 2.0 * g.halfLength)
            elif isinstance(g, coal.Sphere):
                shape = coal.Sphere(g.radius + half)
            elif isinstance(g, coal.Box):
                # grown by half the margin per side: contains the box rounded by that much
                shape = coal.Box(*(2.0 * g.halfSide + 2.0 * half))
            else:
                raise CollisionModelError(
                    f"collision geometry {type(g).__name__} of {o.name} is not supported "
                    "(use <cylinder>, <sphere> or <box>)")
            link = _link_name(model, o.parentJoint)  # the arm's own link names
            objs.append((geom.addGeometryObject(pin.GeometryObject(
                f"{link}/{len(objs)}", o.parentJoint, o.parentFrame, o.placement, shape)),
                link, o.parentJoint))
        # adjacent: the same joint or a parent-child joint pair
        cands = []
        for a in range(len(objs)):
            for b in range(a + 1, len(objs)):
                (ia, la, ja), (ib, lb, jb) = objs[a], objs[b]
                key = (la, lb)
                if la == lb:
                    continue
                if ja == jb or model.parents[jb] == ja or model.parents[ja] == jb:
                    self.excluded_pairs[key] = "adjacent links"
                    continue
                cands.append((ia, ib, key))
        contact = self._always_in_contact(links, objs, cands)
        for (ia, ib, key), always in zip(cands, contact):
            if always:
                self.excluded_pairs[key] = (
                    f"in contact at all {_CONTACT_SAMPLES} random configurations "
                    "(by construction)")
                continue
            geom.addCollisionPair(pin.CollisionPair(ia, ib))
            self._pair_kind.append(("self", key, None))
            if key not in self.checked_pairs:
                self.checked_pairs.append(key)
        self._links = [o[1] for o in objs]

    def _joint_map(self, cmodel: pin.Model) -> tuple[dict[int, int], pin.SE3]:
        """Joint ids of the collision URDF -> the arm's, and the base placement change.

        Raises CollisionModelError unless both models have the same joints (by name) with
        the same placements (0.1 mm / 1e-4 rad), i.e. the capsules fit this arm.
        """
        model = self._model
        out = {}
        for jc in range(1, cmodel.njoints):
            name = cmodel.names[jc]
            if not model.existJointName(name):
                raise CollisionModelError(
                    f"the collision URDF has joint {name!r}, the arm has not "
                    f"({list(model.names)[1:]}); point collision_urdf at this arm's capsules")
            out[jc] = model.getJointId(name)
        if len(out) != model.njoints - 1:
            raise CollisionModelError("the collision URDF and the arm have different joints")
        root_c = _root_placement(cmodel)
        root_k = _root_placement(model)
        for jc, jk in out.items():
            Mc, Mk = cmodel.jointPlacements[jc], model.jointPlacements[jk]
            if cmodel.parents[jc] == 0:
                Mc, Mk = root_c.inverse() * Mc, root_k.inverse() * Mk
            elif out[cmodel.parents[jc]] != model.parents[jk]:
                raise CollisionModelError(f"joint {cmodel.names[jc]} has another parent in "
                                          "the collision URDF than in the arm's")
            dp = float(np.linalg.norm(Mc.translation - Mk.translation))
            dr = float(np.linalg.norm(pin.log3(Mc.rotation.T @ Mk.rotation)))
            if dp > 1e-4 or dr > 1e-4:
                raise CollisionModelError(
                    f"joint {cmodel.names[jc]} sits {dp * 1e3:.2f} mm / {dr:.2g} rad elsewhere "
                    "in the collision URDF than in the arm's: its capsules were made for "
                    "another arm; point collision_urdf at this arm's")
        out[0] = 0
        return out, root_k * root_c.inverse()

    def _always_in_contact(self, links, objs, cands) -> list[bool]:
        """Per candidate pair: do the raw envelopes (no margin) overlap at every one of
        ``_CONTACT_SAMPLES`` random configurations inside the joint limits?"""
        if not cands:
            return []
        model = self._model
        rng = np.random.default_rng(20261216)
        lo, hi = model.lowerPositionLimit, model.upperPositionLimit
        Q = np.asfortranarray(rng.uniform(lo, hi, (_CONTACT_SAMPLES, model.nq)).T)
        raw = pin.GeometryModel()
        for o in links.geometryObjects:
            g = o.geometry
            if isinstance(g, coal.Cylinder):
                g = coal.Capsule(g.radius, 2.0 * g.halfLength)
            raw.addGeometryObject(pin.GeometryObject(o.name, o.parentJoint, o.parentFrame,
                                                     o.placement, g))
        first = objs[0][0]  # geometry ids in ``geom`` are offset by the first id
        out = []
        for ia, ib, _ in cands:
            raw.removeAllCollisionPairs()
            raw.addCollisionPair(pin.CollisionPair(ia - first, ib - first))
            pool = pin.GeometryPool(model, raw, 1)
            out.append(bool(np.all(pin.computeCollisionsInParallel(1, pool, Q, True, False))))
        return out

    def _add_workspace(self) -> None:
        self._points = check_points(self.kinematics)
        self._fk = _ChainFK(self._model, self._points, self.kinematics._bMo)

    # ---------------------------------------------------------------- checking
    def check(self, traj: JointTrajectory, current_positions: np.ndarray,
              current_velocities: np.ndarray | None = None) -> WorkspaceReport:
        """Check the motion the controller executes from the measured state.

        Parameters
        ----------
        traj : JointTrajectory
            A trajectory that passed :func:`~gmmkvs_ros.robot.gate.validate_joint_trajectory`.
        current_positions, current_velocities : array_like (6,)
            Measured state (``kinematics.joint_names`` order).
        """
        t, Q = sample_trajectory(traj, current_positions, current_velocities,
                                 rate=self.settings.sample_rate,
                                 joint_names=self.kinematics.joint_names)
        return self.check_samples(t, Q)

    def check_samples(self, t: np.ndarray, Q: np.ndarray) -> WorkspaceReport:
        """Check joint configurations Q (k, 6) reached at times t (k,) (s)."""
        t = np.asarray(t, dtype=float)
        Q = np.asarray(Q, dtype=float)
        rep = WorkspaceReport(True, notes=list(self.notes), samples=int(len(t)),
                              box=self.box if self.settings.check_workspace else None,
                              box_source=self.box_source)
        if self.box_source == "default_workspace_box" and self.settings.check_workspace:
            rep.notes.append(
                "this skill stores no demonstrated workspace (trained before it was recorded): "
                f"the keep-in box is default_workspace_box {list(self.box)}; retrain to get "
                "the demonstrated one")
        if len(t) == 0:
            return rep
        found: list[tuple[float, str]] = []  # (first refused time, reason)
        kin = self.kinematics
        Qm = Q if kin._identity_order else np.stack([kin._to_model(q) for q in Q])
        if self._points:
            P = self._fk.positions(Qm)  # (k, points, 3)
            self._workspace_reasons(found, t, P)
        if self._pool is not None:
            hit = pin.computeCollisionsInParallel(1, self._pool, np.asfortranarray(Qm.T),
                                                  True, False)
            if np.any(hit):
                self._self_collision_reasons(found, t, Qm, np.nonzero(hit)[0])
        if found:
            found.sort()
            rep.reasons = [text for _, text in found]
            rep.first_violation_time = found[0][0]
            rep.ok = False
        return rep

    @staticmethod
    def _when(t: np.ndarray, bad: np.ndarray) -> tuple[int, str]:
        """Earliest refused sample and a text with its time, count and last time."""
        tb = t[bad]
        i = int(bad[np.argmin(tb)])
        start = " (the measured start state: jog the arm back first)" if t[i] <= 0.0 else ""
        return i, (f"at t={t[i]:.3f} s{start} ({len(bad)} of {len(t)} samples refused, the "
                   f"last at t={tb.max():.3f} s)")

    def _workspace_reasons(self, found: list, t: np.ndarray, P: np.ndarray) -> None:
        s = self.settings
        names = [p[0] for p in self._points]
        floor = s.table_height + s.table_margin
        low = P[:, :, 2] < floor
        box = np.asarray(self.box)
        checks = [("table", low, None)]
        for k, face in enumerate(_FACES):
            ax = k % 3
            out = P[:, :, ax] < box[k] if k < 3 else P[:, :, ax] > box[k]
            checks.append(("box", out, (k, ax, face)))
        for kind, mask, extra in checks:
            rows = np.nonzero(mask.any(axis=1))[0]
            if rows.size == 0:
                continue
            i, when = self._when(t, rows)
            which = [names[c] for c in np.nonzero(mask[i])[0]]
            c = int(np.nonzero(mask[i])[0][0])
            p = P[i, c]
            where = f"[{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] m"
            pts = ", ".join(which)
            if kind == "table":
                z = float(P[i, mask[i], 2].min())
                found.append((float(t[i]),
                    f"workspace_table: {when} the {pts} come(s) down to z = {z:.3f} m, "
                    f"{z - s.table_height:.3f} m above the table (table_height "
                    f"{s.table_height:g} m + table_margin {s.table_margin:g} m required; "
                    f"{which[0]} at {where}); the motion goes through or too close to the "
                    "table: start higher, or check table_height"))
            else:
                k, ax, face = extra
                vals = P[i, mask[i], ax]
                v = float(vals.min() if k < 3 else vals.max())
                found.append((float(t[i]),
                    f"workspace_box: {when} the {pts} leave(s) the keep-in box through its "
                    f"{face} face ({'xyz'[ax]} = {v:.3f} m, {face} = {box[k]:.3f} m; "
                    f"{which[0]} at {where}; box from {self.box_source}); keep the motion "
                    "inside the demonstrated region, or widen workspace_box / workspace_margin"))

    def _self_collision_reasons(self, found: list, t, Qm, bad) -> None:
        """Name the links of each colliding pair at its first refused sample."""
        model, data, geom, gdata = self._model, self._data, self._geom, self._gdata
        s = self.settings
        per_pair: dict[tuple[str, str], list[int]] = {}
        for i in bad:
            pin.computeCollisions(model, data, geom, gdata, Qm[i], False)
            for k, res in enumerate(gdata.collisionResults):
                if res.isCollision():
                    per_pair.setdefault(self._pair_kind[k][1], []).append(int(i))
        firsts = []
        for key, rows in per_pair.items():
            i, when = self._when(t, np.asarray(rows))
            firsts.append((t[i], i, key, when))
        for _, i, key, when in sorted(firsts):
            pin.computeCollisions(model, data, geom, gdata, Qm[i], False)
            k = next(k for k, kind in enumerate(self._pair_kind) if kind[1] == key
                     and gdata.collisionResults[k].isCollision())
            d = pin.computeDistance(geom, gdata, k).min_distance + s.self_collision_margin
            found.append((float(t[i]),
                f"self_collision: {when} {key[0]} and {key[1]} come within "
                f"{s.self_collision_margin:g} m of each other (capsule distance {d:.3f} m"
                f"{', overlapping' if d < 0 else ''}); the motion folds the arm into itself: "
                "start from another pose, or use a skill that avoids it"))
