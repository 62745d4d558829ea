"""Kinematics of the AUBO-C5 arm on Pinocchio: forward kinematics, Jacobian, IK, limits.

The model is built once per :class:`ArmKinematics` from ``config/aubo_c5.urdf`` (or any
URDF path / XML string, e.g. the robot's own /robot_description). Poses are expressed in a
chosen ``base_frame`` (a link fixed to the URDF root; default the driver's ``aubo_base``),
and the flange is a chosen ``tool_frame`` link (default the driver's ``wrist3_Link``); a
``tool`` frame is added on top of it with a configurable offset, so a different tool never
needs an edited URDF.

IK (single targets and dense paths) is the one Levenberg-Marquardt solver of
:mod:`gmmkvs_ros.robot.ik`, warm-started from a seed, with an iteration cap, optional
random restarts, an explicit success flag and the remaining residual; this class checks
the arguments and converts frames and joint order. Pure numerics: no ROS imports here.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.errors import RobotError
from gmmkvs_ros.robot import ik as _ik
from gmmkvs_ros.robot.ik import IKResult, PathIKResult

__all__ = [
    "DEFAULT_BASE_FRAME",
    "DEFAULT_TOOL_FRAME",
    "ArmKinematics",
    "KinematicsError",
    "RobotDescription",
    "load_robot_description",
    "read_urdf",
]


FLANGE_FRAME = "flange"
TOOL_FRAME = "tool"
#: Defaults matching the AUBO ROS 2 driver's robot description (and config/aubo_c5.urdf).
DEFAULT_BASE_FRAME = "aubo_base"
DEFAULT_TOOL_FRAME = "wrist3_Link"


#: Joint vectors (rad, :data:`JOINT_NAMES` order) at which :meth:`ArmKinematics.reference_poses`
#: compares two descriptions of the arm: spread over the joint range, none singular.
REFERENCE_Q = np.array([
    [0.0, -0.26, 1.74, 0.43, 1.57, 0.0],
    [0.7, 0.3, 1.2, -0.5, 1.0, 0.4],
    [-1.1, -0.8, 2.0, 1.1, -1.3, -2.0],
    [2.4, 0.9, -1.5, 0.2, 0.6, 1.5],
    [-2.6, -1.4, 0.8, -1.9, 2.2, -0.7],
])


class KinematicsError(RobotError, ValueError):
    """A URDF, frame or argument problem the caller can fix (the message says how)."""


def _as_se3(offset: np.ndarray | Sequence[float]) -> pin.SE3:
    arr = np.asarray(offset, dtype=float)
    if arr.shape == (3,):
        return pin.SE3(np.eye(3), arr)
    if arr.shape == (4, 4):
        rot = arr[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise KinematicsError(
                "tool_offset rotation is not a proper rotation matrix; pass a (3,) "
                "translation or a (4, 4) homogeneous transform with an orthonormal rotation"
            )
        return pin.SE3(rot.copy(), arr[:3, 3].copy())
    raise KinematicsError(
        f"tool_offset must have shape (3,) or (4, 4), got {arr.shape}; pass the tool "
        "point in the flange frame (metres) or a homogeneous transform"
    )


class ArmKinematics:
    """Pinocchio model of the AUBO-C5 with a flange frame and a configurable tool frame.

    Parameters
    ----------
    urdf : str or Path, optional
        Path of a URDF file or the URDF XML itself. Default ``config/aubo_c5.urdf``.
    tool_offset : array_like of shape (3,) or (4, 4), default (0, 0, 0)
        Tool point (metres) or full transform of the tool frame in the flange frame.
    joint_names : sequence of str, default :data:`JOINT_NAMES`
        Joints, in the order used by every ``q`` argument and result. The URDF's movable
        joints must be exactly these (the controller matches joints by name).
    base_frame : str, default :data:`DEFAULT_BASE_FRAME`
        Link every pose, position, Jacobian and IK target is expressed in. It must be fixed
        to the URDF root (no joint between them).
    tool_frame : str, default :data:`DEFAULT_TOOL_FRAME`
        The flange: the link ``frame="flange"`` names and ``tool_offset`` is applied to. It
        must move with all six joints.

    Attributes
    ----------
    joint_names : tuple of str
    base_frame, tool_frame : str
    lower, upper : ndarray of shape (6,)
        Position limits (rad) from the URDF.
    velocity_limits : ndarray of shape (6,)
        Velocity limits (rad/s) from the URDF.
    tool_offset : ndarray of shape (4, 4)
        Transform flange -> tool.
    model, data : pinocchio.Model, pinocchio.Data
        Built once; not thread safe (use one ArmKinematics per thread).
    """

    def __init__(
        self,
        urdf: str | Path | None = None,
        tool_offset: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0),
        joint_names: Sequence[str] = JOINT_NAMES,
        *,
        base_frame: str = DEFAULT_BASE_FRAME,
        tool_frame: str = DEFAULT_TOOL_FRAME,
    ) -> None:
        self.model = self._build_model(urdf)
        self.joint_names = tuple(joint_names)
        in_urdf = list(self.model.names)[1:]  # [0] is Pinocchio's "universe"
        missing = [n for n in self.joint_names if n not in in_urdf]
        extra = [n for n in in_urdf if n not in self.joint_names]
        if missing or extra:
            raise KinematicsError(
                f"the URDF's movable joints {in_urdf} are not the controller's "
                f"{list(self.joint_names)}: missing {missing}, extra {extra}; use a description "
                "of this arm with the driver's joint names (fixed joints may be added freely)"
            )
        idx = []
        for name in self.joint_names:
            jid = self.model.getJointId(name)
            if self.model.nqs[jid] != 1:
                raise KinematicsError(f"joint {name!r} is not a bounded 1-DOF joint")
            idx.append(self.model.idx_qs[jid])
        self._idx = np.asarray(idx, dtype=int)
        # identity order is the normal case: skip the permutation then
        self._identity_order = bool(np.array_equal(self._idx, np.arange(self.model.nq)))

        self.base_frame, self.tool_frame = str(base_frame), str(tool_frame)
        base = self.model.frames[self._link_id(self.base_frame, "base_frame")]
        if base.parentJoint != 0:
            raise KinematicsError(
                f"base_frame {self.base_frame!r} moves with joint "
                f"{self.model.names[base.parentJoint]!r}; choose a link fixed to the URDF root "
                "(the arm's base)"
            )
        # base <- world, applied to every output (skipped when the base is the world)
        self._bMo = base.placement.inverse()
        self._base_is_world = bool(np.array_equal(base.placement.homogeneous, np.eye(4)))
        flange_id = self._link_id(self.tool_frame, "tool_frame")
        flange = self.model.frames[flange_id]
        if list(self.model.supports[flange.parentJoint]) != list(range(self.model.njoints)):
            moved_by = [self.model.names[j] for j in self.model.supports[flange.parentJoint]][1:]
            raise KinematicsError(
                f"tool_frame {self.tool_frame!r} moves only with {moved_by}; choose the flange "
                "link at the end of the chain (the driver's wrist3_Link)"
            )
        self._tool_se3 = _as_se3(tool_offset)
        placement = flange.placement * self._tool_se3
        tool = pin.Frame(
            TOOL_FRAME, flange.parentJoint, flange_id, placement, pin.FrameType.OP_FRAME
        )
        self.flange_frame_id = flange_id
        self.tool_frame_id = self.model.addFrame(tool, False)
        self.data = self.model.createData()

        self.lower = self._from_model(self.model.lowerPositionLimit).copy()
        self.upper = self._from_model(self.model.upperPositionLimit).copy()
        self.velocity_limits = self._from_model(self.model.velocityLimit).copy()
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise KinematicsError("the URDF joints need finite position limits")
        self._lower_m = self._to_model(self.lower)
        self._upper_m = self._to_model(self.upper)

    # ------------------------------------------------------------------ model building
    @staticmethod
    def _build_model(urdf: str | Path | None) -> pin.Model:
        if urdf is None:
            from gmmkvs_ros.data.paths import config_path

            urdf = config_path("aubo_c5.urdf")
        text = str(urdf)
        try:
            if isinstance(urdf, Path) or "<robot" not in text:
                path = Path(text)
                if not path.is_file():
                    raise KinematicsError(
                        f"URDF file {path} does not exist; pass an existing path or the "
                        "URDF XML as a string"
                    )
                return pin.buildModelFromUrdf(str(path))
            return pin.buildModelFromXML(text)
        except KinematicsError:
            raise
        except (RuntimeError, ValueError) as err:
            raise KinematicsError(f"cannot parse the URDF ({err}); check the XML") from err

    def _link_id(self, name: str, what: str) -> int:
        """Frame id of a URDF link (a BODY frame; any frame of that name otherwise)."""
        if self.model.existFrame(name, pin.FrameType.BODY):
            return self.model.getFrameId(name, pin.FrameType.BODY)
        if self.model.existFrame(name):
            return self.model.getFrameId(name)
        links = [f.name for f in self.model.frames if f.type == pin.FrameType.BODY]
        raise KinematicsError(f"{what} {name!r} is not a link of the URDF (links: {links})")

    def _in_base(self, oMf: pin.SE3) -> np.ndarray:
        """(4, 4) pose of a world placement in the base frame."""
        return oMf.homogeneous if self._base_is_world else (self._bMo * oMf).homogeneous

    def _to_world(self, p: np.ndarray, R: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """A base-frame target (position (..., 3), rotation (..., 3, 3) or None) in the world."""
        if self._base_is_world:
            return p, R
        oMb = self._bMo.inverse()
        Rw = None if R is None else oMb.rotation @ R
        return p @ oMb.rotation.T + oMb.translation, Rw

    def _to_model(self, q: np.ndarray) -> np.ndarray:
        if self._identity_order:
            return q
        out = np.empty(self.model.nq)
        out[self._idx] = q
        return out

    def _from_model(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q)[self._idx]

    def _frame(self, frame: str | None) -> int:
        if frame is None or frame == TOOL_FRAME:
            return self.tool_frame_id
        if frame == FLANGE_FRAME:
            return self.flange_frame_id
        if not self.model.existFrame(frame):
            raise KinematicsError(
                f"unknown frame {frame!r}; use 'tool', 'flange' or a link name of the URDF"
            )
        return self.model.getFrameId(frame)

    def _check_q(self, q: np.ndarray | Sequence[float]) -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (6,):
            raise KinematicsError(
                f"joint vector must have shape (6,) in order {self.joint_names}, got {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise KinematicsError("joint vector contains NaN or inf")
        return arr

    def reference_poses(self) -> np.ndarray:
        """Flange poses at :data:`REFERENCE_Q`, shape (5, 4, 4), in the base frame.

        Two descriptions with equal reference poses put the flange in the same place for
        the same joint values (whatever their link names, extra links or comments), so a
        skill learned with one plans correctly with the other.
        """
        return self.fk_poses(REFERENCE_Q, FLANGE_FRAME)

    @property
    def tool_offset(self) -> np.ndarray:
        """Transform flange -> tool, shape (4, 4)."""
        return self._tool_se3.homogeneous.copy()

    # ------------------------------------------------------------------ forward kinematics
    def fk(self, q: np.ndarray | Sequence[float], frame: str | None = None) -> np.ndarray:
        """Pose of a frame (default the tool frame) in the base frame.

        Parameters
        ----------
        q : array_like of shape (6,)
        frame : str, optional
            ``"tool"`` (default), ``"flange"`` or a link name.

        Returns
        -------
        ndarray of shape (4, 4)
        """
        qm = self._to_model(self._check_q(q))
        fid = self._frame(frame)
        pin.forwardKinematics(self.model, self.data, qm)
        return self._in_base(pin.updateFramePlacement(self.model, self.data, fid))

    def fk_positions(self, Q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """Frame positions for many joint vectors.

        Parameters
        ----------
        Q : array_like of shape (n, 6)

        Returns
        -------
        ndarray of shape (n, 3), metres.
        """
        return self.fk_poses(Q, frame)[:, :3, 3].copy()

    def fk_poses(self, Q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """Frame poses for many joint vectors: array of shape (n, 4, 4)."""
        arr = np.asarray(Q, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 6:
            raise KinematicsError(f"Q must have shape (n, 6), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise KinematicsError("Q contains NaN or inf")
        fid = self._frame(frame)
        out = np.empty((arr.shape[0], 4, 4))
        model, data = self.model, self.data
        for i, q in enumerate(arr):
            pin.forwardKinematics(model, data, self._to_model(q))
            out[i] = self._in_base(pin.updateFramePlacement(model, data, fid))
        return out

    def jacobian(self, q: np.ndarray | Sequence[float], frame: str | None = None) -> np.ndarray:
        """Geometric Jacobian of a frame, expressed in the base-aligned frame at its origin.

        Returns
        -------
        ndarray of shape (6, 6)
            Rows: linear velocity (m/s) then angular velocity (rad/s) per joint rate;
            columns in :attr:`joint_names` order.
        """
        qm = self._to_model(self._check_q(q))
        J = pin.computeFrameJacobian(
            self.model, self.data, qm, self._frame(frame), pin.LOCAL_WORLD_ALIGNED
        )
        J = J[:, self._idx] if not self._identity_order else J.copy()
        if not self._base_is_world:  # both halves are world-aligned vectors
            R = self._bMo.rotation
            J[:3], J[3:] = R @ J[:3], R @ J[3:]
        return J

    def manipulability(
        self, q: np.ndarray | Sequence[float], frame: str | None = None, part: str = "full"
    ) -> float:
        """Yoshikawa manipulability ``sqrt(det(J J^T))``; 0 at a singularity.

        Parameters
        ----------
        part : {"full", "position"}
            Whole 6x6 Jacobian, or only its 3 translational rows.
        """
        J = self.jacobian(q, frame)
        if part == "position":
            J = J[:3]
        elif part != "full":
            raise KinematicsError(f"part must be 'full' or 'position', got {part!r}")
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True when every joint is inside ``[lower + margin, upper - margin]``."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower + margin) and np.all(q <= self.upper - margin))

    def random_configurations(
        self, n: int, rng: np.random.Generator | int | None = None, margin: float = 0.0
    ) -> np.ndarray:
        """Uniform random joint vectors inside the limits (minus ``margin``), shape (n, 6)."""
        gen = np.random.default_rng(rng)
        return gen.uniform(self.lower + margin, self.upper - margin, size=(n, 6))

    # ------------------------------------------------------------------ inverse kinematics
    def ik(
        self,
        target: np.ndarray | Sequence[float],
        q_seed: np.ndarray | Sequence[float],
        *,
        orientation: np.ndarray | str | None = None,
        frame: str | None = None,
        max_iterations: int = 100,
        position_tolerance: float = 1e-6,
        orientation_tolerance: float = 1e-5,
        max_step: float = 0.5,
        restarts: int = 0,
        rng: np.random.Generator | int | None = None,
    ) -> IKResult:
        """Joint vector placing a frame at a target.

        Parameters
        ----------
        target : array_like of shape (3,) or (4, 4)
            Position (m) in the base frame, or a full pose (then ``orientation`` is ignored).
        q_seed : array_like of shape (6,)
            Warm start, typically the previous solution along a path.
        orientation : None, "free" or array_like of shape (3, 3)
            For a position target: ``None`` holds the seed's orientation (the default for
            the transport task), a (3, 3) rotation holds that orientation, ``"free"``
            solves for position only.
        frame : str, optional
            ``"tool"`` (default), ``"flange"`` or a link name.
        max_iterations : int
            Cap per attempt.
        position_tolerance, orientation_tolerance : float
            Success thresholds (m, rad).
        max_step : float
            Largest joint change per iteration (rad); keeps steps local.
        restarts : int
            Extra attempts from random configurations when the warm start fails.
        rng : Generator or int, optional
            Source of the restart configurations (deterministic with an int).

        Returns
        -------
        IKResult
        """
        seed = self._check_q(q_seed)
        fid = self._frame(frame)
        tgt = np.asarray(target, dtype=float)
        if not np.all(np.isfinite(tgt)):
            raise KinematicsError("IK target contains NaN or inf")
        if tgt.shape == (4, 4):
            p_des, R_des = tgt[:3, 3].copy(), tgt[:3, :3].copy()
        elif tgt.shape == (3,):
            p_des = tgt.copy()
            if orientation is None:
                R_des = self.fk(seed, frame)[:3, :3].copy()
            elif isinstance(orientation, str):
                if orientation != "free":
                    raise KinematicsError(
                        f"orientation must be None, 'free' or a (3, 3) rotation, got {orientation!r}"
                    )
                R_des = None
            else:
                R_des = np.asarray(orientation, dtype=float)
                if R_des.shape != (3, 3):
                    raise KinematicsError(f"orientation must be (3, 3), got {R_des.shape}")
        else:
            raise KinematicsError(
                f"IK target must be a (3,) position or a (4, 4) pose, got shape {tgt.shape}"
            )
        if max_iterations < 1:
            raise KinematicsError("max_iterations must be >= 1")
        p_des, R_des = self._to_world(p_des, R_des)  # the solver works in Pinocchio's world

        q, ok, res, it, ep, er = _ik.solve_with_restarts(
            self.model, self.data, self._to_model(seed).copy(), fid, p_des, R_des,
            self._lower_m, self._upper_m, max_iterations=max_iterations,
            tol_p=position_tolerance, tol_r=orientation_tolerance, max_step=max_step,
            restarts=restarts, rng=rng)
        return IKResult(self._from_model(q).copy(), ok, res, it, ep, er)

    def ik_path(
        self,
        positions: np.ndarray,
        rotations: np.ndarray,
        q_start: np.ndarray | Sequence[float],
        *,
        frame: str | None = None,
        max_iterations: int = 30,
        position_tolerance: float = 1e-6,
        orientation_tolerance: float = 1e-5,
        max_step: float = 0.5,
    ) -> "PathIKResult":
        """IK along a dense Cartesian path, each point warm-started from the previous ones.

        The seed of point i is the linear extrapolation ``2 q[i-1] - q[i-2]`` (clipped to
        the limits), which on a smooth path leaves an error of second order, so most points
        converge in one iteration. Stops at the first point that fails.

        Parameters
        ----------
        positions : array_like (n, 3)
            Tool positions (m) in the base frame.
        rotations : array_like (n, 3, 3) or (3, 3)
            Tool orientation per point, or one orientation held along the whole path.
        q_start : array_like (6,)
            Seed of the first point (typically the measured joint state).

        Returns
        -------
        PathIKResult
            ``q`` (m, 6) of the points solved, m = n on success; ``failed_index`` is None or
            the first point that did not converge; ``manipulability`` (m,) Yoshikawa measure
            at each solution; ``iterations`` total.
        """
        X = np.asarray(positions, dtype=float)
        R = np.asarray(rotations, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise KinematicsError(f"positions must have shape (n, 3), got {X.shape}")
        if R.shape == (3, 3):
            R = np.broadcast_to(R, (X.shape[0], 3, 3))
        if R.shape != (X.shape[0], 3, 3):
            raise KinematicsError(f"rotations must be (3, 3) or ({X.shape[0]}, 3, 3), got {R.shape}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(R))):
            raise KinematicsError("IK path contains NaN or inf")
        fid = self._frame(frame)
        X, R = self._to_world(X, R)
        Q, failed, manip, total, err = _ik.track_path(
            self.model, self.data, X, R, self._to_model(self._check_q(q_start)).copy(), fid,
            self._lower_m, self._upper_m, max_iterations=max_iterations,
            tol_p=position_tolerance, tol_r=orientation_tolerance, max_step=max_step)
        if not self._identity_order:
            Q = Q[:, self._idx]
        return PathIKResult(Q.copy(), failed, manip.copy(), total, err[0], err[1])


def read_urdf(urdf: str | Path | None) -> tuple[str, str]:
    """The XML of a URDF and where it came from.

    Parameters
    ----------
    urdf : str, Path or None
        A file path, the XML itself (a string containing ``<robot``), or None for the
        package's ``config/aubo_c5.urdf``.

    Returns
    -------
    text : str
    source : str
        The path, or ``"<xml string>"``.

    Raises
    ------
    KinematicsError
        The file cannot be read.
    """
    if urdf is None:
        from gmmkvs_ros.data.paths import config_path

        urdf = config_path("aubo_c5.urdf")
    text = str(urdf)
    if isinstance(urdf, Path) or "<robot" not in text:
        try:
            return Path(text).read_text(), text
        except OSError as err:
            raise KinematicsError(f"cannot read the URDF {urdf}: {err}") from err
    return text, "<xml string>"


@dataclass(frozen=True)
class RobotDescription:
    """A URDF of the arm checked against the controller's joints and the chosen frames.

    Attributes
    ----------
    urdf : str
        The URDF XML.
    source : str
        Where it came from (a file path or a topic name), for messages.
    base_frame, tool_frame : str
        See :class:`ArmKinematics`.
    """

    urdf: str
    source: str
    base_frame: str = DEFAULT_BASE_FRAME
    tool_frame: str = DEFAULT_TOOL_FRAME

    def kinematics(self, tool_offset: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0)) -> ArmKinematics:
        """A new :class:`ArmKinematics` of this description (one per thread)."""
        return ArmKinematics(self.urdf, tool_offset, base_frame=self.base_frame,
                             tool_frame=self.tool_frame)


def load_robot_description(
    urdf: str | Path | None = None,
    *,
    base_frame: str = DEFAULT_BASE_FRAME,
    tool_frame: str = DEFAULT_TOOL_FRAME,
    source: str | None = None,
) -> RobotDescription:
    """Read and check a robot description (a URDF file, or the XML of /robot_description).

    Parameters
    ----------
    urdf : str or Path, optional
        URDF path or XML. Default the package's ``config/aubo_c5.urdf``.
    base_frame, tool_frame : str
        Frames to plan in and to move (see :class:`ArmKinematics`).
    source : str, optional
        Name of the origin for messages (default the path, or "URDF XML").

    Raises
    ------
    KinematicsError
        Unreadable file, XML Pinocchio cannot parse, movable joints that are not the
        controller's six (missing and extra ones named), or a frame that is not a suitable
        link.
    """
    text, name = read_urdf(urdf)
    where = source or (name if name != "<xml string>" else "URDF XML")
    try:
        ArmKinematics(text, base_frame=base_frame, tool_frame=tool_frame)
    except KinematicsError as err:
        raise KinematicsError(f"robot description from {where}: {err}") from err
    return RobotDescription(text, where, base_frame, tool_frame)
