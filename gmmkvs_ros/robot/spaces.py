"""Learning spaces of a :class:`~gmmkvs_ros.robot.skill.MotionSkill`: where the model lives.

A space maps joint positions into the model's features and a generated model path back
to a joint path, validates a goal given in model coordinates, and measures how far a
joint state ends from a goal. :class:`CartesianSpace` learns the tool position (m, base
frame) and goes back through IK along the path; :class:`JointSpace` learns the six joint
positions (rad) directly. The skill picks one with :func:`make_space` when it is fitted or
loaded and never branches on the space again. Every space also reports tool positions
(forward kinematics) for previews and plots. The workspace / self-collision gate is the
same for both spaces: it checks the timed joint trajectory (robot/collision.py). No ROS.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from gmmkvs_ros.errors import RobotError
from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.robot.timing import JointLimits

__all__ = ["SPACES", "CartesianSpace", "JointSpace", "PlanningError", "check_margin",
           "make_space", "resample_path"]

SPACES = ("cartesian", "joint")


class PlanningError(RobotError, ValueError):
    """No safe trajectory from this start; the message gives the reason (nothing is sent)."""


def check_margin(Q: np.ndarray, limits: JointLimits, margin: float, what: str) -> None:
    """Raise :class:`PlanningError` unless every row of Q (n, 6) keeps ``margin`` (rad)
    from the joint limits; ``what`` names the rows in the message."""
    bad = (Q < limits.lower + margin) | (Q > limits.upper - margin)
    if np.any(bad):
        i, j = map(int, np.argwhere(bad)[0])
        raise PlanningError(
            f"{what} comes within {margin} rad of the {JOINT_NAMES[j]} limit "
            f"({Q[i, j]:.4f} rad at point {i}; limits [{limits.lower[j]}, {limits.upper[j]}]); "
            "start further from the joint limits")


def resample_path(path: np.ndarray, step: float) -> np.ndarray:
    """Points (m, d) at equal arc-length spacing (<= ``step``) along a polyline (n, d), ends
    kept exactly.

    A learned rollout is an Euler polyline whose spacing follows the learned speed: coarse
    where the motion is fast, and micrometre steps where it creeps towards the target. Only
    the geometry matters downstream (timing re-times it), and micrometre steps carrying
    IK-tolerance noise would look like huge curvature to the time parameterisation.
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0.0:
        return path[:1].copy()
    n = max(1, int(math.ceil(s[-1] / step)))
    u = np.linspace(0.0, s[-1], n + 1)
    k = np.clip(np.searchsorted(s, u, side="right") - 1, 0, len(seg) - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(seg[k] > 0, (u - s[k]) / seg[k], 0.0)
    out = path[k] + f[:, None] * (path[k + 1] - path[k])
    out[0], out[-1] = path[0], path[-1]
    return out


def _mean_rotation(Rs: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rotations (n, 3, 3): projection of their sum onto SO(3)."""
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


class _Space:
    """What both spaces share: the arm, its limits and the margin kept from them.

    Parameters
    ----------
    kinematics : ArmKinematics
        The arm (tool frame = the skill's tool point).
    limits : JointLimits
    limit_margin : float
        Distance (rad) a goal's joint solution keeps from the limits.
    """

    name: str
    dim: int
    #: Spacing of the resampled model path handed to IK / timing (m or rad).
    default_path_step: float
    #: What to do when the joint path jumps between consecutive points.
    jump_hint: str
    #: How plots draw model points (app/plots.py): the factor from model units to the
    #: plotted unit, that unit, and the names of the first three model coordinates.
    plot_scale: float
    plot_unit: str
    plot_axes: tuple[str, str, str]

    def __init__(self, kinematics: ArmKinematics, limits: JointLimits, limit_margin: float) -> None:
        self.kinematics = kinematics
        self.limits = limits
        self.limit_margin = float(limit_margin)

    def tool_positions(self, Q: np.ndarray) -> np.ndarray:
        """Tool positions (n, 3) in m of joint positions Q (n, 6) in rad (for reporting)."""
        return np.asarray(self.kinematics.fk_positions(np.asarray(Q, dtype=float)))

    def _goal_vector(self, goal: Any) -> np.ndarray:
        d = self.dim
        try:
            g = np.asarray(goal, dtype=float).reshape(-1)
        except (TypeError, ValueError) as err:
            raise PlanningError(f"goal must be {d} numbers, got {goal!r}") from err
        if g.shape != (d,) or not np.all(np.isfinite(g)):
            raise PlanningError(f"goal must be {d} finite numbers, {self._goal_words}; got {goal!r}")
        return g


class CartesianSpace(_Space):
    """The tool position (m, base frame); the joint path comes from IK along the model path.

    Parameters
    ----------
    kinematics, limits, limit_margin
        See :class:`_Space`.
    orientation : {"demonstrated", "start"}
        Tool orientation along the path: a smooth turn from the start orientation to the
        mean final demonstrated one, or the start orientation held.
    min_manipulability : float
        Smallest Yoshikawa manipulability allowed along the path.
    held_orientation : ndarray (3, 3), optional
        Mean final demonstrated tool orientation (set by :meth:`features` when fitting, or
        from a skill file).
    """

    name, dim, default_path_step = "cartesian", 3, 0.005
    jump_hint = "the IK switched branch near a singularity: start elsewhere"
    plot_scale, plot_unit, plot_axes = 1000.0, "mm", ("x", "y", "z")  # the tool path in mm
    _goal_words = "[x, y, z] in m (base frame)"

    def __init__(self, kinematics: ArmKinematics, limits: JointLimits, limit_margin: float, *,
                 orientation: str = "demonstrated", min_manipulability: float = 2e-3,
                 held_orientation: np.ndarray | None = None) -> None:
        super().__init__(kinematics, limits, limit_margin)
        self.orientation = orientation
        self.min_manipulability = float(min_manipulability)
        self.held_orientation = held_orientation

    def features(self, joint_positions: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Training data (n_i, 3) per demonstration; learns the held orientation."""
        kin = self.kinematics
        finals = np.array([q[-1] for q in joint_positions])
        self.held_orientation = _mean_rotation(kin.fk_poses(finals)[:, :3, :3])
        return [kin.fk_positions(q) for q in joint_positions]

    def to_model(self, q: np.ndarray) -> np.ndarray:
        """Tool position (3,) of a joint vector (6,), or (n, 3) of (n, 6)."""
        q = np.asarray(q, dtype=float)
        return self.kinematics.fk_positions(q) if q.ndim == 2 else self.kinematics.fk(q)[:3, 3]

    def model_to_tool(self, X: np.ndarray) -> np.ndarray:
        """Tool positions (n, 3) of model points (n, 3): the points themselves."""
        return np.asarray(X, dtype=float)

    def _rotation_for(self, q0: np.ndarray) -> np.ndarray:
        if self.orientation == "start" or self.held_orientation is None:
            return self.kinematics.fk(q0)[:3, :3]
        return self.held_orientation

    def check_goal(self, goal: Any, q0: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """A goal position (3,) the tool reaches with the path's final orientation.

        Parameters
        ----------
        goal : array_like (3,)
            m, base frame.
        q0 : ndarray (6,)
            Start joint state (its orientation is held with ``orientation="start"``).
        seed : ndarray (6,)
            IK seed (the mean final demonstrated joint state).

        Raises
        ------
        PlanningError
            Not 3 finite numbers, unreachable, or its joint solution is near a limit.
        """
        g = self._goal_vector(goal)
        res = self.kinematics.ik(g, seed, orientation=self._rotation_for(q0), restarts=2, rng=0)
        if not res.success:
            raise PlanningError(
                f"goal {np.round(g, 4).tolist()} m is outside the arm's reachable workspace "
                f"with the demonstrated final orientation (IK error {res.position_error:.3g} m); "
                "choose a goal the tool can reach")
        check_margin(np.asarray(res.q)[None], self.limits, self.limit_margin,
                     "the goal's joint solution")
        return g

    def _orientations(self, R_start: np.ndarray, path: np.ndarray) -> np.ndarray:
        if self.orientation == "start" or self.held_orientation is None:
            return R_start
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        u = s / s[-1] if s[-1] > 0 else np.ones_like(s)
        w = u * u * (3.0 - 2.0 * u)  # smoothstep: no angular velocity step at either end
        key = Rotation.from_matrix(np.stack([R_start, self.held_orientation]))
        return Slerp([0.0, 1.0], key)(w).as_matrix()

    def from_model(self, path: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint path (n, 6) along a tool path (n, 3) from ``q0``, and the tool path.

        IK at every point, warm-started from the previous solutions, with the orientation
        of :attr:`orientation`; the whole path is refused if one point fails or comes
        below :attr:`min_manipulability` (a singularity).
        """
        kin = self.kinematics
        res = kin.ik_path(path, self._orientations(kin.fk(q0)[:3, :3], path), q0)
        if res.failed_index is not None:
            i = res.failed_index
            last = (f"; manipulability {res.manipulability[-1]:.3g} at the last solved point"
                    if res.manipulability.size else "")
            raise PlanningError(
                f"IK failed at path point {i} of {len(path)} (tool at "
                f"{np.round(path[i], 4).tolist()} m, {100.0 * i / len(path):.0f}% along "
                f"the path; error {res.position_error:.3g} m / {res.orientation_error:.3g} rad"
                f"{last}): the path leaves the reachable workspace or crosses a singularity; "
                "start elsewhere or use space='joint'")
        low = np.nonzero(res.manipulability < self.min_manipulability)[0]
        if low.size:
            i = int(low[0])
            raise PlanningError(
                f"the path comes near a singularity at point {i} of {len(path)} "
                f"(manipulability {res.manipulability[i]:.3g} < {self.min_manipulability:g}); "
                "start away from a stretched elbow or straight wrist, or use space='joint'")
        return res.q, path

    def distance(self, q: np.ndarray, goal: np.ndarray) -> float:
        """Tool distance (m) from joint state q (6,) to a goal position (3,)."""
        return float(np.linalg.norm(self.kinematics.fk(q)[:3, 3] - goal))


class JointSpace(_Space):
    """The six joint positions (rad): model path = joint path."""

    name, dim, default_path_step = "joint", 6, 0.02
    jump_hint = "lower path_step"
    plot_scale, plot_unit = 1.0, "rad"  # the first three joints, as they are
    plot_axes = ("shoulder", "upperArm", "foreArm")
    _goal_words = f"6 joint positions in rad ({JOINT_NAMES})"
    held_orientation = None

    def features(self, joint_positions: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Training data: the joint positions themselves."""
        return list(joint_positions)

    def to_model(self, q: np.ndarray) -> np.ndarray:
        """The joint vector(s) themselves, (6,) or (n, 6)."""
        return np.asarray(q, dtype=float)

    def model_to_tool(self, X: np.ndarray) -> np.ndarray:
        """Tool positions (n, 3) of model points (n, 6) (forward kinematics)."""
        return self.tool_positions(X)

    def check_goal(self, goal: Any, q0: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """A goal joint vector (6,) that keeps the margin from the limits."""
        g = self._goal_vector(goal)
        check_margin(g[None], self.limits, self.limit_margin, "the goal")
        return g

    def from_model(self, path: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, None]:
        """The path is the joint path; there is no learned tool path."""
        return path, None

    def distance(self, q: np.ndarray, goal: np.ndarray) -> float:
        """Joint-space distance (rad) from q (6,) to the goal (6,)."""
        return float(np.linalg.norm(q - goal))


def make_space(name: str, kinematics: ArmKinematics, limits: JointLimits, limit_margin: float,
               **cartesian: Any) -> CartesianSpace | JointSpace:
    """The space called ``name`` (one of :data:`SPACES`); ``cartesian`` keywords
    (orientation, min_manipulability, held_orientation) go to :class:`CartesianSpace`."""
    if name == "cartesian":
        return CartesianSpace(kinematics, limits, limit_margin, **cartesian)
    if name == "joint":
        return JointSpace(kinematics, limits, limit_margin)
    raise ValueError(f"space must be one of {SPACES}, got {name!r}")
