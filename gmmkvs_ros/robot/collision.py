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
* **the table**: every link body (the same envelopes, not grown), every link origin and
  the tool point keep ``table_margin`` above the plane ``z = table_height`` (base frame).
  Envelope parts below that at every configuration by construction (the base on its
  mounting face) are exempt from this check only, listed in ``table_exempt``;
* **the keep-in box**: every link body, link origin and the tool point stay inside an
  axis-aligned box (base frame). By default it is the workspace demonstrated at training
  time (the bounding box of the same bodies and points over every demonstration sample,
  stored in the skill file) plus ``workspace_margin``; an explicit box replaces it; a
  skill without a stored workspace gets ``default_workspace_box`` and the report says so;
  a skill file whose box is of the link origins only (written before the bodies were
  included) has its box checked at the origins and the tool point, with a note.

A capsule's extent along an axis is its axis end points' extent +- its radius, so the body
checks are exact comparisons of those (:func:`~gmmkvs_ros.robot.link_points.envelope_points`).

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import coal
import numpy as np
import pinocchio as pin

from gmmkvs_ros.robot.kinematics import ArmKinematics, KinematicsError, read_urdf
from gmmkvs_ros.robot.link_points import (
    CollisionModelError,
    Envelope,
    _ChainFK,
    check_points,
    envelope_points,
    load_envelopes,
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
        Table plane and keep-in box for every link body (the collision URDF's
        envelopes), every link origin and the tool point.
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
        m every link body, link origin and the tool point keep above the table.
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


def demonstrated_workspace(kin: ArmKinematics, joint_positions: Sequence[np.ndarray],
                           collision_urdf: str | Path | None = None,
                           bodies: bool = True) -> dict:
    """Bounding box of the link bodies and the tool point over every demonstration sample.

    The box of what the gate checks against it: the link envelopes (their end points
    +- radius, :func:`~gmmkvs_ros.robot.link_points.envelope_points`), the link origins
    and the tool point, so that replaying a demonstration never leaves the box it defined.

    Parameters
    ----------
    kin : ArmKinematics
        With the skill's tool offset.
    joint_positions : list of ndarray (n_i, 6)
        Demonstrations (rad), ``kin.joint_names`` order.
    collision_urdf : str or Path, optional
        URDF whose ``<collision>`` elements are the link envelopes (default the package's
        ``config/aubo_c5.urdf``, the gate's default).
    bodies : bool
        False: the box of the link origins and the tool point only (as old skill files;
        the gate checks only those against it), for an arm the capsules do not fit.

    Returns
    -------
    dict
        ``{"min": [x, y, z], "max": [x, y, z], "points": [...], "samples": n,
        "envelopes": True}`` (m, base frame), JSON-ready for the skill's metadata.
        Files written before the link bodies were included lack ``"envelopes"``: their
        box is of the link origins and the tool point (see :class:`WorkspaceGate`).
    """
    rows = [np.asarray(Q, dtype=float).reshape(-1, 6) for Q in joint_positions]
    Q = np.vstack(rows) if rows else np.zeros((0, 6))
    if len(Q) == 0:
        raise WorkspaceError("no demonstration samples to take the workspace from")
    ends, radii = envelope_points(load_envelopes(kin.model, _urdf_text(collision_urdf))) \
        if bodies else ([], np.zeros(0))
    pts = check_points(kin) + ends
    r = np.concatenate([np.zeros(len(pts) - len(ends)), radii])[None, :, None]
    Qm = Q if kin._identity_order else np.stack([kin._to_model(q) for q in Q])
    P = _ChainFK(kin.model, pts, kin._bMo).positions(Qm)
    out = {"min": (P - r).min(axis=(0, 1)).tolist(), "max": (P + r).max(axis=(0, 1)).tolist(),
           "points": list(dict.fromkeys(p[0] for p in pts)), "samples": int(len(Q))}
    return {**out, "envelopes": True} if bodies else out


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
        :func:`demonstrated_workspace` of the skill, or None (old skill files). One
        without ``"envelopes"`` (older files) is a box of the link origins and the tool
        point: checked at those only, with a note (the bodies reach past it by construction).

    Attributes
    ----------
    box : tuple of 6 float
        Keep-in box in use (m, base frame).
    box_source : str
    checked_pairs : list of (str, str)
        Link pairs checked for self-collision.
    excluded_pairs : dict of (str, str) to str
        Link pairs not checked, with the reason.
    table_exempt : dict of str to str
        Links whose envelope (some of its end points) is below the table at every
        configuration, so the table check skips those end points, with the reason
        (empty when no link is; their origins and the box check are unaffected).
    notes : list of str
        Repeated in every report (default box, checks switched off).

    Raises
    ------
    CollisionModelError
        A check is on and the URDF has no usable collision geometry.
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
        # an origins-only demonstrated box (old skill files) is checked at the origins only
        self._box_of_bodies = (settings.workspace_box is not None or demonstrated is None
                               or bool(demonstrated.get("envelopes")))
        if settings.check_workspace and not self._box_of_bodies:
            self.notes.append(
                "this skill's demonstrated workspace is the box of the link origins (a file "
                "from before the link bodies were included, or an arm the package's capsules "
                "do not fit): the keep-in box is checked at the link origins and the tool "
                "point only (the table at the link bodies); retrain to check the bodies "
                "against the box too")
        model = kinematics.model
        self._model = model
        geom = pin.GeometryModel()
        self.checked_pairs: list[tuple[str, str]] = []
        self.excluded_pairs: dict[tuple[str, str], str] = {}
        self.table_exempt: dict[str, str] = {}
        self._pair_kind: list[tuple[str, Any, Any]] = []  # per collision pair: its links
        self._links: list[str] = []
        envelopes: list[Envelope] = []
        if settings.check_self_collision or settings.check_workspace:
            source = collision_urdf if collision_urdf is not None else settings.collision_urdf
            envelopes = load_envelopes(model, _urdf_text(source))
        if settings.check_self_collision:
            self._add_links(geom, envelopes)
        self._points: list = []
        if settings.check_workspace:
            self._add_workspace(envelopes)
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

    def _add_links(self, geom: pin.GeometryModel, envelopes: list[Envelope]) -> None:
        model = self._model
        half = 0.5 * self.settings.self_collision_margin
        objs = []
        for env in envelopes:
            g = env.shape
            if isinstance(g, coal.Cylinder):
                shape = coal.Capsule(g.radius + half, 2.0 * g.halfLength)
            elif isinstance(g, coal.Sphere):
                shape = coal.Sphere(g.radius + half)
            else:
                # grown by half the margin per side: contains the box rounded by that much
                shape = coal.Box(*(2.0 * g.halfSide + 2.0 * half))
            objs.append((geom.addGeometryObject(pin.GeometryObject(
                f"{env.link}/{len(objs)}", env.joint, 0, env.placement, shape)),
                env.link, env.joint))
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
        contact = self._always_in_contact(envelopes, objs, cands)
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

    def _random_configurations(self) -> np.ndarray:
        """(_CONTACT_SAMPLES, nq) model-order configurations inside the joint limits, the
        same every time (the exclusions must not change from one start to the next)."""
        model = self._model
        rng = np.random.default_rng(20261216)
        return rng.uniform(model.lowerPositionLimit, model.upperPositionLimit,
                           (_CONTACT_SAMPLES, model.nq))

    def _always_in_contact(self, envelopes, objs, cands) -> list[bool]:
        """Per candidate pair: do the raw envelopes (no margin) overlap at every one of
        ``_CONTACT_SAMPLES`` random configurations inside the joint limits?"""
        if not cands:
            return []
        model = self._model
        Q = np.asfortranarray(self._random_configurations().T)
        raw = pin.GeometryModel()
        for k, env in enumerate(envelopes):
            g = env.shape
            if isinstance(g, coal.Cylinder):
                g = coal.Capsule(g.radius, 2.0 * g.halfLength)
            raw.addGeometryObject(pin.GeometryObject(f"{env.link}/{k}", env.joint, 0,
                                                     env.placement, g))
        first = objs[0][0]  # geometry ids in ``geom`` are offset by the first id
        out = []
        for ia, ib, _ in cands:
            raw.removeAllCollisionPairs()
            raw.addCollisionPair(pin.CollisionPair(ia - first, ib - first))
            pool = pin.GeometryPool(model, raw, 1)
            out.append(bool(np.all(pin.computeCollisionsInParallel(1, pool, Q, True, False))))
        return out

    def _add_workspace(self, envelopes: list[Envelope]) -> None:
        """Checked points: link origins and tool (radius 0), then the envelope end points;
        the table skips end points below it at all the random configurations of the pair
        exclusions (``table_exempt``: they would refuse every motion), never an origin."""
        s = self.settings
        origins = check_points(self.kinematics)
        bodies, radii = envelope_points(envelopes)
        self._points = origins + bodies
        self._radii = np.concatenate([np.zeros(len(origins)), radii])
        self._fk = _ChainFK(self._model, self._points, self.kinematics._bMo)
        body = np.arange(len(self._points)) >= len(origins)
        self._box_cols = np.ones(len(self._points), bool) if self._box_of_bodies else ~body
        floor = s.table_height + s.table_margin
        low = self._fk.positions(self._random_configurations())[:, :, 2] - self._radii < floor
        exempt = body & low.all(axis=0)
        self._table_cols = ~exempt
        names = np.array([p[0] for p in self._points])
        for link in dict.fromkeys(n[:-len(" body")] for n in names[exempt]):
            n_ex = int(np.sum(exempt & (names == f"{link} body")))
            n_all = int(np.sum(names == f"{link} body"))
            self.table_exempt[link] = (
                f"{n_ex} of {n_all} envelope end points below table_height + table_margin "
                f"({floor:g} m) at all {_CONTACT_SAMPLES} random configurations (by "
                "construction: the arm is mounted there); exempt from the table check only, "
                "the link origins are still checked")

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
        """Table and box verdicts on the checked points P (k, points, 3) (m): a point's ball
        reaches ``p -+ r`` along each axis (exact for capsules, see ``envelope_points``)."""
        s = self.settings
        names = [p[0] for p in self._points]
        r = self._radii[:, None]
        floor = s.table_height + s.table_margin
        box = np.asarray(self.box)
        low, high = P.min(axis=0) - r, P.max(axis=0) + r  # (points, 3) over the samples
        if (np.all(low[self._table_cols, 2] >= floor)
                and np.all(low[self._box_cols] >= box[:3])
                and np.all(high[self._box_cols] <= box[3:])):
            return  # the usual case: nothing crosses, no per-sample masks needed
        lo, hi = P - r, P + r  # (k, points, 3): each ball's extent along each axis
        checks = [("table", (lo[:, :, 2] < floor) & self._table_cols, (0, 2, "table"))]
        for k, face in enumerate(_FACES):
            ax = k % 3
            out = lo[:, :, ax] < box[k] if k < 3 else hi[:, :, ax] > box[k]
            checks.append(("box", out & self._box_cols, (k, ax, face)))
        for kind, mask, (k, ax, face) in checks:
            rows = np.nonzero(mask.any(axis=1))[0]
            if rows.size == 0:
                continue
            i, when = self._when(t, rows)
            limit = floor if kind == "table" else box[k]
            worst = float(np.max(limit - lo[:, :, ax][mask] if k < 3 else
                                 hi[:, :, ax][mask] - limit))
            cols = np.nonzero(mask[i])[0]
            pts = ", ".join(dict.fromkeys(names[c] for c in cols))
            ext = lo[i, cols, ax] if k < 3 else hi[i, cols, ax]  # the farthest point: its
            c = int(cols[np.argmin(ext) if k < 3 else np.argmax(ext)])  # ball's extreme
            v = float(lo[i, c, ax] if k < 3 else hi[i, c, ax])
            p = P[i, c].copy()
            p[ax] = v
            where = f"the {names[c]} at [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] m"
            if kind == "table":
                found.append((float(t[i]),
                    f"workspace_table: {when} the {pts} come(s) down to z = {v:.3f} m, "
                    f"{v - s.table_height:.3f} m above the table, {floor - v:.4f} m too low "
                    f"(up to {worst:.3f} m in the motion; table_height {s.table_height:g} m + "
                    f"table_margin {s.table_margin:g} m required; lowest: {where}); the motion "
                    "goes through or too close to the table: start higher, or check table_height"))
            else:
                found.append((float(t[i]),
                    f"workspace_box: {when} the {pts} leave(s) the keep-in box through its "
                    f"{face} face by {abs(v - box[k]):.4f} m (up to {worst:.3f} m in the motion; "
                    f"{'xyz'[ax]} = {v:.3f} m, {face} = "
                    f"{box[k]:.3f} m; farthest: {where}; box from {self.box_source}); keep "
                    "the motion inside the demonstrated region, or widen workspace_box / "
                    "workspace_margin"))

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
