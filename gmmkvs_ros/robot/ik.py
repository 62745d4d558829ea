"""The one inverse-kinematics solver of the package, on a Pinocchio model.

A Levenberg-Marquardt damped least-squares iteration (damping grows with the squared
error, as in Sugihara 2011: Gauss-Newton near the solution, heavily damped far from it or
near a singularity), projected onto the joint limits after every step, with a per-step
cap. :func:`solve` is one attempt from a seed; :func:`solve_with_restarts` adds random
restarts; :func:`track_path` follows a dense Cartesian path warm-started point to point.
:class:`~gmmkvs_ros.robot.kinematics.ArmKinematics` checks the arguments and frames and
calls these; they work in Pinocchio's world frame and joint order. No ROS here.

Pinocchio provides the kinematics and Jacobians but no IK solver, hence this loop. It is
hand-tuned for 6x6 problems: small-matrix numpy calls dominate the cost (Pinocchio itself
takes ~1 us), so LAPACK is called directly and the scalar maths is on Python floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv as _dgesv
from scipy.linalg.lapack import dgetrf as _dgetrf
from scipy.linalg.lapack import dposv as _dposv

__all__ = ["IKResult", "PathIKResult", "solve", "solve_with_restarts", "track_path"]

_LWA = pin.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class IKResult:
    """Outcome of one inverse-kinematics solve.

    Attributes
    ----------
    q : ndarray of shape (6,)
        Best joint vector found (inside the joint limits), in :data:`JOINT_NAMES` order.
        When ``success`` is False this is the closest the solver got; do not command it.
    success : bool
        True when both position and orientation errors are within the tolerances.
    residual : float
        Norm of the remaining 6-D error ``[position (m), orientation (rad)]``
        (orientation part is zero for ``orientation="free"``).
    iterations : int
        Iterations used, summed over restarts.
    position_error : float
        Remaining position error (m).
    orientation_error : float
        Remaining orientation error (rad, angle of the rotation error); 0 when free.
    """

    q: np.ndarray
    success: bool
    residual: float
    iterations: int
    position_error: float
    orientation_error: float


@dataclass(frozen=True)
class PathIKResult:
    """Outcome of :meth:`ArmKinematics.ik_path`.

    Attributes
    ----------
    q : ndarray (m, 6)
        Solutions of the points solved, in order (m = n when ``failed_index`` is None).
    failed_index : int or None
        First path point IK could not solve within the tolerances.
    manipulability : ndarray (m,)
        Yoshikawa manipulability at each solution.
    iterations : int
        Total iterations.
    position_error, orientation_error : float
        Remaining error at ``failed_index`` (0 when all succeeded).
    """

    q: np.ndarray
    failed_index: int | None
    manipulability: np.ndarray
    iterations: int
    position_error: float
    orientation_error: float


def solve(
    model: pin.Model,
    data: pin.Data,
    q: np.ndarray,
    fid: int,
    p_des: np.ndarray,
    R_des: np.ndarray | None,
    lo: np.ndarray,
    hi: np.ndarray,
    max_iterations: int,
    tol_p: float,
    tol_r: float,
    max_step: float,
) -> tuple[np.ndarray, bool, float, float, int, np.ndarray | None]:
    """One Levenberg-Marquardt attempt from ``q`` (model joint order, world frame).

    Parameters
    ----------
    q : ndarray (nq,)
        Seed (rad); clipped to the limits ``[lo, hi]`` first.
    fid : int
        Frame to place at ``p_des`` (m, world) with rotation ``R_des`` (3, 3) (world; None:
        position only).
    max_iterations, tol_p, tol_r, max_step
        Largest number of steps; success thresholds (m, rad); largest joint change per
        step (rad, infinity norm).

    Returns
    -------
    q : ndarray (nq,)
    ok : bool
    position_error, orientation_error : float
        m, rad (0 for a position-only solve).
    iterations : int
        Steps taken.
    J : ndarray (6, nq) or None
        Last Jacobian computed (within one converged step of ``q``), None when no step was
        needed.
    """
    q = np.minimum(np.maximum(q, lo), hi)
    full = R_des is not None
    e = np.zeros(6 if full else 3)
    ep = er = math.inf
    sqrt = math.sqrt
    # The convergence check needs FK only; the Jacobian is computed when a step is needed.
    J = None
    for it in range(max_iterations + 1):
        pin.forwardKinematics(model, data, q)
        oMf = pin.updateFramePlacement(model, data, fid)
        e[:3] = p_des - oMf.translation
        if full:
            # rotation error in the base frame: log(R_des R^T)
            e[3:] = pin.log3(R_des @ oMf.rotation.T)
        el = e.tolist()
        ep2 = el[0] * el[0] + el[1] * el[1] + el[2] * el[2]
        er2 = el[3] * el[3] + el[4] * el[4] + el[5] * el[5] if full else 0.0
        ep, er = sqrt(ep2), sqrt(er2)
        if ep <= tol_p and er <= tol_r:
            return q, True, ep, er, it, J
        if it == max_iterations:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, _LWA)
        lam = ep2 + er2 + 1e-9  # Levenberg-Marquardt damping ~ squared error
        dq = None
        if full and lam < 1e-8:
            # near the solution the damping is negligible: plain Newton (LU, 3x cheaper)
            dq, info = _dgesv(J, e)[2:]
            dq = dq if info == 0 else None
        if dq is None:
            Jr = J if full else J[:3]
            A = Jr.T @ Jr
            A.flat[::7] += lam
            dq, info = _dposv(A, Jr.T @ e)[1:]
            if info != 0:  # not positive definite: only with NaN in the model
                break
        n = max(map(abs, dq.tolist()))
        if n > max_step:
            dq *= max_step / n
        q = np.minimum(np.maximum(q + dq, lo), hi)
    return q, False, ep, er, max_iterations, J


def solve_with_restarts(
    model: pin.Model,
    data: pin.Data,
    seed: np.ndarray,
    fid: int,
    p_des: np.ndarray,
    R_des: np.ndarray | None,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    max_iterations: int,
    tol_p: float,
    tol_r: float,
    max_step: float,
    restarts: int,
    rng: np.random.Generator | int | None,
) -> tuple[np.ndarray, bool, float, int, float, float]:
    """:func:`solve` from ``seed``, then from up to ``restarts`` uniform random configurations.

    Returns
    -------
    q, success, residual, iterations, position_error, orientation_error
        The first converged attempt, else the one with the smallest residual
        (``q`` in model joint order; residual = hypot of the two errors; iterations summed).
    """
    gen = None
    total = 0
    best: tuple[float, np.ndarray, float, float] | None = None
    for attempt in range(restarts + 1):
        if attempt == 0:
            q0 = seed
        else:
            gen = gen if gen is not None else np.random.default_rng(rng)
            q0 = gen.uniform(lo, hi)
        q, ok, ep, er, it, _ = solve(model, data, q0, fid, p_des, R_des, lo, hi,
                                     max_iterations, tol_p, tol_r, max_step)
        total += it
        res = float(np.hypot(ep, er))
        if best is None or res < best[0]:
            best = (res, q, ep, er)
        if ok:
            return q, True, res, total, ep, er
    assert best is not None
    res, q, ep, er = best
    return q, False, res, total, ep, er


def track_path(
    model: pin.Model,
    data: pin.Data,
    X: np.ndarray,
    R: np.ndarray,
    q_start: np.ndarray,
    fid: int,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    max_iterations: int,
    tol_p: float,
    tol_r: float,
    max_step: float,
) -> tuple[np.ndarray, int | None, np.ndarray, int, tuple[float, float]]:
    """IK along a path (world frame, model joint order), stopping at the first failure.

    The seed of point i is the linear extrapolation ``2 q[i-1] - q[i-2]`` (clipped to the
    limits by :func:`solve`), which on a smooth path leaves an error of second order, so
    most points converge in one iteration.

    Parameters
    ----------
    X : ndarray (n, 3)
        Positions (m).
    R : ndarray (n, 3, 3)
        Rotations.
    q_start : ndarray (nq,)
        Seed of the first point.

    Returns
    -------
    Q : ndarray (m, nq)
        Solutions of the points solved (m = n on success).
    failed : int or None
        First point that did not converge.
    manipulability : ndarray (m,)
        ``|det J|`` (= Yoshikawa for a square J) at each solution.
    iterations : int
    error : (float, float)
        Position / orientation error at ``failed`` (zeros on success).
    """
    q_prev, q_prev2 = q_start, None
    out = np.empty((X.shape[0], model.nq))
    manip = np.empty(X.shape[0])
    total = 0
    failed = None
    err = (0.0, 0.0)
    for i in range(X.shape[0]):
        seed = q_prev if q_prev2 is None else 2.0 * q_prev - q_prev2
        q, ok, ep, er, it, J = solve(model, data, seed, fid, X[i], R[i], lo, hi,
                                     max_iterations, tol_p, tol_r, max_step)
        total += it
        if not ok:
            failed, err = i, (ep, er)
            break
        # square J: sqrt(det(J J^T)) = |det J|, from its LU factors; J is the last
        # linearisation (within one converged Newton step of q) or computed here
        if J is None:
            J = pin.computeFrameJacobian(model, data, q, fid, _LWA)
        lu = _dgetrf(J)[0]
        manip[i] = abs(math.prod(lu.diagonal().tolist()))
        out[i] = q
        q_prev2, q_prev = q_prev, q
    m = X.shape[0] if failed is None else failed
    return out[:m], failed, manip[:m], total, err
