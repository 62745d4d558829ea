"""Trajectory errors of the paper (eqs. 15-16) and distance to the target.

The paper writes MAE = 1/N sum |y(i) - ŷ(i)| and RMSE = sqrt(1/N sum (y(i) - ŷ(i))^2)
for trajectory points y(i). For d > 1 coordinates this module uses the per-point
Euclidean distance e(i) = ||y(i) - ŷ(i)||_2:

    MAE  = mean_i e(i)
    RMSE = sqrt(mean_i e(i)^2)
    overall = (MAE + RMSE) / 2        (the paper's "overall evaluation value")

so both are in the units of the trajectory and do not depend on how many coordinates
there are; for d = 1 they are exactly eqs. 15-16.
"""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["MetricsError", "point_errors", "mae", "rmse", "final_distance", "evaluate"]


class MetricsError(ValueError):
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
