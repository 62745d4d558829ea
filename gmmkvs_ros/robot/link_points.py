"""Points fixed to the arm's links and their positions for many configurations at once.

The workspace checks (:mod:`gmmkvs_ros.robot.collision`) look at the origin of every
moving link and at the tool point (:func:`check_points`); :class:`_ChainFK` computes those
points for a whole sampled trajectory in one numpy pass. No ROS here.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from gmmkvs_ros.errors import RobotError
from gmmkvs_ros.robot.kinematics import TOOL_FRAME, ArmKinematics

__all__ = ["CollisionModelError", "check_points"]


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


class _ChainFK:
    """Positions of points fixed to the joints, for many configurations in one go.

    Pinocchio's Python API evaluates one configuration per call and every read of
    ``data.oMi`` copies an SE3 (~1.5 us each: ~10 us per sample for the seven checked
    points, ~10 ms for a 5 s motion at 200 Hz), so the point positions are computed here
    with numpy from the Pinocchio model's own joint placements and axes (revolute joints
    only), for all samples at once (~0.3 ms). test_collision.py checks them against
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
        self.points = [(j, pl.translation.copy()) for _, j, _, pl in points]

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
        P = np.stack([T[j] + times(R[j], off) for j, off in self.points], axis=1)
        if self.base.isIdentity(1e-15):
            return P
        return P @ self.base.rotation.T + self.base.translation
