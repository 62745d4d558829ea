"""Points fixed to the arm's links, the link envelopes, and their positions for many
configurations at once.

The workspace checks (:mod:`gmmkvs_ros.robot.collision`) look at the origin of every
moving link, the tool point (:func:`check_points`) and the link envelopes of the collision
URDF (:func:`load_envelopes`) through the end points of their axes with their radii
(:func:`envelope_points`); :class:`_ChainFK` computes those points for a whole sampled
trajectory in one numpy pass. No ROS here.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import Counter
from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin

from gmmkvs_ros.errors import RobotError
from gmmkvs_ros.robot.kinematics import TOOL_FRAME, ArmKinematics

__all__ = ["CollisionModelError", "Envelope", "check_points", "envelope_points",
           "load_envelopes"]


class CollisionModelError(RobotError, ValueError):
    """The URDF's collision geometry cannot be used by the gate (the message says why)."""


def _link_frame(model: pin.Model, j: int) -> int:
    """Frame id of the link carried by joint j (for j = 0: the parent link of the first
    joint, the arm's base), or -1."""
    if j == 0:
        first = next(k for k in range(1, model.njoints) if model.parents[k] == 0)
        for f in model.frames:
            if f.type == pin.FrameType.JOINT and f.parentJoint == first:
                return f.parentFrame
        return -1
    for fid, f in enumerate(model.frames):
        if (f.type == pin.FrameType.BODY and f.parentJoint == j
                and f.placement.isIdentity(1e-12)):
            return fid
    return -1


def _link_name(model: pin.Model, j: int) -> str:
    fid = _link_frame(model, j)
    return model.frames[fid].name if fid >= 0 else model.names[j]


def _root_placement(model: pin.Model) -> pin.SE3:
    """Placement of the arm's base link in the universe frame."""
    fid = _link_frame(model, 0)
    return model.frames[fid].placement if fid >= 0 else pin.SE3.Identity()


def check_points(kin: ArmKinematics) -> list[tuple[str, int, int, pin.SE3]]:
    """The points the table and box checks apply to: (name, parent joint, frame, placement).

    The origin of every moving link (the child frame of each joint) and the tool point;
    ``placement`` is relative to the parent joint.
    """
    model = kin.model
    out = []
    for j in range(1, model.njoints):
        frame = max(_link_frame(model, j), 0)
        out.append((f"{_link_name(model, j)} origin", j, frame, pin.SE3.Identity()))
    tool = model.frames[kin.tool_frame_id]
    out.append((TOOL_FRAME, tool.parentJoint, kin.tool_frame_id, tool.placement))
    return out


class Envelope(NamedTuple):
    """One ``<collision>`` element of the collision URDF, moved onto the arm's model.

    Attributes
    ----------
    link : str
        The arm's name of the link carrying it.
    joint : int
        The arm's joint id it is fixed to (0: the base, fixed to the universe).
    placement : pinocchio.SE3
        Relative to that joint (to the universe for joint 0).
    shape : coal.Cylinder, coal.Sphere or coal.Box
        As written in the URDF (a cylinder is checked as its capsule).
    """

    link: str
    joint: int
    placement: pin.SE3
    shape: object


def _joint_map(model: pin.Model, cmodel: pin.Model) -> tuple[dict[int, int], pin.SE3]:
    """Joint ids of the collision URDF's model -> the arm's, and the base placement change.

    Raises CollisionModelError unless both models have the same joints (by name) with
    the same placements (0.1 mm / 1e-4 rad), i.e. the capsules fit this arm.
    """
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


def load_envelopes(model: pin.Model, xml: str) -> list[Envelope]:
    """The link envelopes of a collision URDF, attached to the arm's ``model`` by joint name.

    Parameters
    ----------
    model : pinocchio.Model
        The arm's (``ArmKinematics.model``); the links may be named differently.
    xml : str
        URDF text whose ``<collision>`` elements are ``<cylinder>``, ``<sphere>`` or
        ``<box>``.

    Raises
    ------
    CollisionModelError
        No usable collision element, an unsupported one, or joints that do not match.
    """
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
            "the collision URDF has no <collision> elements, so the link bodies cannot be "
            "checked (self-collision, table, keep-in box); use the package's "
            "config/aubo_c5.urdf (link capsules) or add <cylinder> collision elements, or "
            "set check_self_collision and check_workspace false (not recommended)")
    joint_of, root = _joint_map(model, cmodel)
    out = []
    for o in links.geometryObjects:
        if not isinstance(o.geometry, (coal.Cylinder, coal.Sphere, coal.Box)):
            raise CollisionModelError(
                f"collision geometry {type(o.geometry).__name__} of {o.name} is not "
                "supported (use <cylinder>, <sphere> or <box>)")
        # the base keeps its place relative to the first joint
        placement = root * o.placement if o.parentJoint == 0 else o.placement
        joint = joint_of[o.parentJoint]
        out.append(Envelope(_link_name(model, joint), joint, placement, o.geometry))
    return out


def envelope_points(envelopes: list[Envelope]) -> tuple[list[tuple[str, int, int, pin.SE3]],
                                                           np.ndarray]:
    """Points and radii whose balls bound each envelope's extent along every axis.

    A capsule is the Minkowski sum of its axis segment and a ball, so its extent along
    any direction is its two end points' extent +- the radius (exact, not a bound); a
    sphere is its centre +- radius, a box its 8 corners (radius 0).

    Returns
    -------
    points : list of (name, joint, frame, placement)
        As :func:`check_points`; ``name`` is ``"<link> body"``, ``frame`` is 0.
    radii : ndarray (len(points),)
        m.
    """
    points, radii = [], []
    for env in envelopes:
        g = env.shape
        if isinstance(g, coal.Cylinder):
            local = [(0.0, 0.0, g.halfLength), (0.0, 0.0, -g.halfLength)]
            r = g.radius
        elif isinstance(g, coal.Sphere):
            local, r = [(0.0, 0.0, 0.0)], g.radius
        else:
            h = np.asarray(g.halfSide, dtype=float)
            local = [tuple(h * s) for s in np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T]
            r = 0.0
        for c in local:
            point = env.placement.act(np.asarray(c, dtype=float))
            points.append((f"{env.link} body", env.joint, 0,
                           pin.SE3(np.eye(3), np.asarray(point, dtype=float))))
            radii.append(float(r))
    return points, np.asarray(radii, dtype=float)


class _ChainFK:
    """Positions of points fixed to the joints, for many configurations in one go.

    Pinocchio's Python API evaluates one configuration per call and every read of
    ``data.oMi`` copies an SE3 (~1.5 us each: ~30 us per sample for the ~20 checked
    points, ~30 ms for a 5 s motion at 200 Hz), so the point positions are computed here
    with numpy from the Pinocchio model's own joint placements and axes (revolute joints
    only), for all samples at once (about a millisecond). test_collision.py checks them against
    ``pinocchio.forwardKinematics``.
    """

    _AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
             "JointModelRZ": (0.0, 0.0, 1.0)}

    def __init__(self, model: pin.Model, points: list[tuple[str, int, int, pin.SE3]],
                 base: pin.SE3 | None = None) -> None:
        # base <- universe: results are in the arm's base frame, as ArmKinematics' are
        self.base = pin.SE3.Identity() if base is None else base
        self.joints = []
        for j in range(1, model.njoints):
            jm = model.joints[j]
            kind = jm.shortname()
            if kind in self._AXES:
                axis = np.array(self._AXES[kind])
            elif kind == "JointModelRevoluteUnaligned":
                axis = np.asarray(jm.extract().axis, dtype=float)
            else:
                raise CollisionModelError(
                    f"joint {model.names[j]} is a {kind}; the workspace check handles "
                    "revolute joints only")
            M = model.jointPlacements[j]
            self.joints.append((model.parents[j], M.rotation.copy(), M.translation.copy(),
                                axis, model.idx_qs[j]))
        # points grouped by joint: one (n*3, 3) @ (3, m) product per joint
        by_joint: dict[int, list[int]] = {}
        for k, (_, j, _, _) in enumerate(points):
            by_joint.setdefault(j, []).append(k)
        self.n_points = len(points)
        self.groups = [(j, np.array(ks), np.stack([points[k][3].translation for k in ks], 1))
                       for j, ks in by_joint.items()]

    def positions(self, Qm: np.ndarray) -> np.ndarray:
        """Points (n, p, 3) in the base frame for model-order configurations Qm (n, nq)."""
        n = Qm.shape[0]

        def times(A, B):  # A (n, 3, 3) @ constant B (3, 3) or (3,): one BLAS call
            return (A.reshape(n * 3, 3) @ B).reshape((n, 3, 3) if B.ndim == 2 else (n, 3))

        R = {0: np.broadcast_to(np.eye(3), (n, 3, 3))}
        T = {0: np.zeros((n, 3))}
        for j, (parent, Mr, Mt, axis, iq) in enumerate(self.joints, start=1):
            K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                          [-axis[1], axis[0], 0.0]])
            A = times(np.ascontiguousarray(R[parent]), Mr)
            th = Qm[:, iq][:, None, None]
            # Rodrigues: A Rot(axis, th) = A + sin(th) A K + (1 - cos(th)) A K^2
            R[j] = A + np.sin(th) * times(A, K) + (1.0 - np.cos(th)) * times(A, K @ K)
            T[j] = T[parent] + times(np.ascontiguousarray(R[parent]), Mt)
        P = np.empty((n, self.n_points, 3))
        for j, ks, offs in self.groups:
            Rj = np.ascontiguousarray(R[j]).reshape(n * 3, 3)
            P[:, ks, :] = T[j][:, None, :] + (Rj @ offs).reshape(n, 3, -1).transpose(0, 2, 1)
        if self.base.isIdentity(1e-15):
            return P
        return P @ self.base.rotation.T + self.base.translation
