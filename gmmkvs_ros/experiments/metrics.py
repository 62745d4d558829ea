"""Trajectory errors of the paper (eqs. 15-16) and distance to the target.

The paper writes MAE = 1/N sum |y(i) - ŷ(i)| and RMSE = sqrt(1/N sum (y(i) - ŷ(i))^2)
for trajectory points y(i). For d > 1 coordinates this module uses the per-point
Euclidean distance e(i) = ||y(i) - ŷ(i)||_2:

    MAE  = mean_i e(i)
    RMSE = sqrt(mean_i e(i)^2)
    overall = (MAE + RMSE) / 2        (the paper's "overall evaluation value")

so both are in the units of the trajectory and do not depend on how many coordinates
there are; for d = 1 they are exactly eqs. 15-16.

Accuracy metrics of a generated motion against a demonstration (docs/accuracy.md):

* :func:`shape_error`: both paths resampled at ``n`` points equally spaced by arc length,
  mean Euclidean distance of corresponding points. Pace does not matter, geometry does.
* :func:`swept_error_area` (SEA): both motions sampled at common times (each holds its
  last point after it ends); the area swept by the segment joining corresponding points,
  summed over consecutive quadrilaterals (each split into two triangles, so it is defined
  in any dimension). Pace matters: a motion that lags sweeps area.
* :func:`arrival_time`: first time a sampled motion is within ``tol`` of the goal.
* :func:`peak_error`: difference of the largest value of one coordinate (the lift of a
  carrying motion when the coordinate is the height).
* :func:`nearest_demo_floor`: the error the data themselves set: the nearest *other*
  demonstration, shifted so it starts at the test start, scored like a generated motion.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from gmmkvs_ros.errors import ExperimentsError

__all__ = [
    "MetricsError", "point_errors", "mae", "rmse", "final_distance", "evaluate",
    "resample_arc_length", "shape_error", "resample_time", "swept_error_area",
    "arrival_time", "peak_error", "nearest_demo_floor", "DEFAULT_SHAPE_POINTS",
]

#: Points of the arc-length resampling of :func:`shape_error`.
DEFAULT_SHAPE_POINTS = 200


class MetricsError(ExperimentsError, ValueError):
    """Inputs that cannot be compared point by point."""


def _pair(y: Any, y_hat: Any) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y_hat.ndim == 1:
        y_hat = y_hat[:, None]
    if y.ndim != 2 or y.shape != y_hat.shape:
        raise MetricsError(
            f"trajectories must both be (N, d) with the same shape, got {y.shape} and "
            f"{y_hat.shape}; sample both on the same time stamps"
        )
    if y.shape[0] == 0:
        raise MetricsError("trajectories are empty; need at least one point")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(y_hat))):
        raise MetricsError("trajectories contain NaN or inf")
    return y, y_hat


def point_errors(y: Any, y_hat: Any) -> np.ndarray:
    """Euclidean distance per point.

    Parameters
    ----------
    y, y_hat : array_like, shape (N, d) or (N,)

    Returns
    -------
    ndarray, shape (N,)
    """
    y, y_hat = _pair(y, y_hat)
    return np.linalg.norm(y - y_hat, axis=1)


def mae(y: Any, y_hat: Any) -> float:
    """Mean absolute error (eq. 15) with Euclidean per-point distance."""
    return float(np.mean(point_errors(y, y_hat)))


def rmse(y: Any, y_hat: Any) -> float:
    """Root mean square error (eq. 16) with Euclidean per-point distance."""
    e = point_errors(y, y_hat)
    return float(np.sqrt(np.mean(e * e)))


def final_distance(y_hat: Any, target: Any) -> float:
    """Distance of the last point of a trajectory (N, d) to a target (d,)."""
    y_hat = np.asarray(y_hat, dtype=float)
    if y_hat.ndim == 1:
        y_hat = y_hat[:, None]
    target = np.asarray(target, dtype=float).reshape(-1)
    if y_hat.ndim != 2 or y_hat.shape[0] == 0 or y_hat.shape[1] != target.shape[0]:
        raise MetricsError(
            f"trajectory of shape {y_hat.shape} and target of shape {target.shape} do not match"
        )
    return float(np.linalg.norm(y_hat[-1] - target))


def evaluate(y: Any, y_hat: Any, target: Any | None = None) -> dict[str, float]:
    """All errors of a generated trajectory against a reference.

    Parameters
    ----------
    y : array_like, shape (N, d)
        Reference (true) trajectory.
    y_hat : array_like, shape (N, d)
        Generated trajectory on the same time stamps.
    target : array_like, shape (d,), optional
        Target for ``final_distance``; default the reference's last point.

    Returns
    -------
    dict
        ``mae``, ``rmse``, ``overall`` = (mae + rmse) / 2, ``final_distance``.
    """
    y_arr, yh = _pair(y, y_hat)
    e = np.linalg.norm(y_arr - yh, axis=1)
    m = float(np.mean(e))
    r = float(np.sqrt(np.mean(e * e)))
    tgt = y_arr[-1] if target is None else target
    return {"mae": m, "rmse": r, "overall": 0.5 * (m + r), "final_distance": final_distance(yh, tgt)}


# --------------------------------------------------------------------------- accuracy


def _path(P: Any, name: str) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim == 1:
        P = P[:, None]
    if P.ndim != 2 or P.shape[0] < 1:
        raise MetricsError(f"{name} must be a non-empty (N, d) array, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise MetricsError(f"{name} contains NaN or inf")
    return P


def resample_arc_length(P: Any, n: int = DEFAULT_SHAPE_POINTS) -> np.ndarray:
    """``n`` points equally spaced by arc length along the polyline P, ends kept.

    Parameters
    ----------
    P : array_like, shape (m, d)
    n : int >= 2

    Returns
    -------
    ndarray, shape (n, d)
        Point i is at the fraction i / (n - 1) of the path's length; a path of zero
        length gives n copies of its point.
    """
    P = _path(P, "path")
    if int(n) != n or n < 2:
        raise MetricsError(f"n must be an integer >= 2, got {n!r}")
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0.0:
        return np.repeat(P[:1], int(n), axis=0)
    keep = np.concatenate([[True], seg > 0.0])  # np.interp needs increasing abscissae
    u = np.linspace(0.0, s[-1], int(n))
    return np.column_stack([np.interp(u, s[keep], P[keep, j]) for j in range(P.shape[1])])


def shape_error(y: Any, y_hat: Any, n: int = DEFAULT_SHAPE_POINTS) -> float:
    """Mean distance between two paths resampled by arc length (units of the paths).

    Parameters
    ----------
    y, y_hat : array_like, shapes (m, d) and (m', d)
        Reference and generated paths; any number of points each.
    n : int
        Resampling points.
    """
    a = resample_arc_length(y, n)
    b = resample_arc_length(y_hat, n)
    if a.shape != b.shape:
        raise MetricsError(f"paths of {a.shape[1]} and {b.shape[1]} coordinates")
    return float(np.mean(np.linalg.norm(a - b, axis=1)))


def resample_time(P: Any, dt: float, t_end: float, dt_P: float | None = None) -> np.ndarray:
    """A motion sampled every ``dt_P`` seconds, resampled every ``dt`` up to ``t_end``.

    After its own end (``(m - 1) * dt_P``) the motion holds its last point.

    Parameters
    ----------
    P : array_like, shape (m, d)
        Row i at time i * dt_P.
    dt : float > 0
    t_end : float >= 0
    dt_P : float, optional
        Default ``dt``.

    Returns
    -------
    ndarray, shape (floor(t_end / dt + 1e-9) + 1, d)
    """
    P = _path(P, "motion")
    dt_P = dt if dt_P is None else dt_P
    if not (dt > 0 and dt_P > 0 and t_end >= 0):
        raise MetricsError(f"need dt > 0, dt_P > 0 and t_end >= 0, got {dt}, {dt_P}, {t_end}")
    t = np.arange(int(math.floor(t_end / dt + 1e-9)) + 1) * dt
    tp = np.arange(P.shape[0]) * dt_P
    return np.column_stack([np.interp(t, tp, P[:, j]) for j in range(P.shape[1])])


def _tri_area(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Areas of triangles (a_i, b_i, c_i), any dimension (Lagrange identity)."""
    u, v = b - a, c - a
    uu, vv, uv = (u * u).sum(1), (v * v).sum(1), (u * v).sum(1)
    return 0.5 * np.sqrt(np.maximum(uu * vv - uv * uv, 0.0))


def swept_error_area(y: Any, y_hat: Any, dt: float, dt_hat: float | None = None) -> float:
    """Time-aligned swept-error area (SEA), in squared units of the paths.

    Both motions are put on the common time grid 0, dt, ... up to the later of their two
    ends (the one that ended holds its last point); SEA is the summed area of the
    quadrilaterals (y_i, y_i+1, ŷ_i+1, ŷ_i), each split into two triangles.

    Parameters
    ----------
    y : array_like, shape (m, d)
        Reference, sampled every ``dt`` seconds.
    y_hat : array_like, shape (m', d)
        Generated motion, sampled every ``dt_hat`` seconds (default ``dt``).
    dt, dt_hat : float > 0
    """
    y = _path(y, "y")
    y_hat = _path(y_hat, "y_hat")
    dt_hat = dt if dt_hat is None else dt_hat
    if y.shape[1] != y_hat.shape[1]:
        raise MetricsError(f"motions of {y.shape[1]} and {y_hat.shape[1]} coordinates")
    t_end = max((y.shape[0] - 1) * dt, (y_hat.shape[0] - 1) * dt_hat)
    a = resample_time(y, dt, t_end)
    b = resample_time(y_hat, dt, t_end, dt_hat)
    if a.shape[0] < 2:
        return 0.0
    return float(np.sum(_tri_area(a[:-1], a[1:], b[1:]) + _tri_area(a[:-1], b[1:], b[:-1])))


def arrival_time(y_hat: Any, dt: float, goal: Any, tol: float) -> float:
    """First time (s) the motion (row i at i * dt) is within ``tol`` of ``goal``; inf if never."""
    y_hat = _path(y_hat, "y_hat")
    goal = np.asarray(goal, dtype=float).reshape(-1)
    if goal.shape != (y_hat.shape[1],):
        raise MetricsError(f"goal of shape {goal.shape} for a motion of {y_hat.shape[1]} coordinates")
    inside = np.nonzero(np.linalg.norm(y_hat - goal, axis=1) <= tol)[0]
    return float(inside[0] * dt) if inside.size else math.inf


def peak_error(y: Any, y_hat: Any, axis: int = -1) -> float:
    """|max y[:, axis] - max ŷ[:, axis]|: how much higher or lower the motion peaks."""
    y = _path(y, "y")
    y_hat = _path(y_hat, "y_hat")
    return float(abs(np.max(y[:, axis]) - np.max(y_hat[:, axis])))


def nearest_demo_floor(test: Any, others: Sequence[Any], n: int = DEFAULT_SHAPE_POINTS,
                       adapt: str = "shift") -> tuple[float, int]:
    """Shape error of the nearest other demonstration, moved to start where ``test`` starts.

    The data's own floor for a generated motion from ``test[0]``: no generalisation can be
    expected to beat the closest demonstrated alternative by much.

    Parameters
    ----------
    test : array_like, shape (m, d)
    others : sequence of array_like, shapes (m_i, d)
        The other demonstrations (not ``test``).
    adapt : {"shift", "fade"}
        "shift": the other demonstration translated by D = test[0] - other[0] (it then
        ends D away from its own end); "fade": each point moved by D (1 - lambda), lambda
        its arc-length fraction, so it starts at test[0] and still ends where it ended
        (the stricter floor when every demonstration ends at the same goal).

    Returns
    -------
    floor : float
        min_i shape_error(test, adapted others[i]).
    index : int
        Which of ``others`` attains it.
    """
    if adapt not in ("shift", "fade"):
        raise MetricsError(f"adapt={adapt!r} is not valid; use 'shift' or 'fade'")
    test = _path(test, "test")
    if len(others) == 0:
        raise MetricsError("need at least one other demonstration for the floor")
    errs = []
    for o in others:
        o = _path(o, "other demonstration")
        w = np.ones(len(o))
        if adapt == "fade":
            seg = np.linalg.norm(np.diff(o, axis=0), axis=1)
            s = np.concatenate([[0.0], np.cumsum(seg)])
            w = 1.0 - (s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(o)))
        errs.append(shape_error(test, o + w[:, None] * (test[0] - o[0]), n))
    i = int(np.argmin(errs))
    return float(errs[i]), i
