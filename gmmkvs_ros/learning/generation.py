"""Phase / time mode generation: the GMR mean with the start and goal offsets blended in.

    x(u) = m(u) + (x0 - m(u0)) (1 - b(u)) + (goal - m(U)) b(u),   b = offset_blend profile

so x starts exactly at x0 and ends exactly at the goal, and a goal moved by D moves the
motion by D b(u) (docs/accuracy.md measures how that keeps the shape).
"""
from __future__ import annotations

import math

import numpy as np

from gmmkvs_ros.learning.errors import ModelInputError
from gmmkvs_ros.learning.gmr import GMR
from gmmkvs_ros.learning.params import TRAJECTORY_MODEL_CONSTRAINTS, constraint_message

__all__ = ["blend_profile", "blended_path", "nearest_start_fraction", "BLENDS", "START_PHASES"]

BLENDS = TRAJECTORY_MODEL_CONSTRAINTS["offset_blend"][0].options          # minjerk, linear
START_PHASES = TRAJECTORY_MODEL_CONSTRAINTS["start_phase"][0].options     # nearest, zero
# start_phase="nearest": phases searched (grid points over [0, max fraction]); a start
# nearest the last 10 % still gets that last 10 % of the motion.
_NEAREST_GRID = 181
_NEAREST_MAX_FRACTION = 0.9


def blend_profile(u: np.ndarray, kind: str = "minjerk") -> np.ndarray:
    """Weight b(u) of the goal offset (1 - b of the start offset) at phase fractions u.

    "minjerk": 10u^3 - 15u^4 + 6u^5 (zero velocity and acceleration at both ends, so the
    offsets add no velocity step to the start or the end); "linear": u.

    Parameters
    ----------
    u : ndarray
        Fractions in [0, 1] (clipped).
    kind : {"minjerk", "linear"}
    """
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    if kind == "minjerk":
        return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    if kind == "linear":
        return u
    raise ModelInputError(constraint_message("offset_blend", kind,
                                             TRAJECTORY_MODEL_CONSTRAINTS["offset_blend"]))


def nearest_grid(gmr: GMR, U: float) -> tuple[np.ndarray, np.ndarray]:
    """Fractions searched by :func:`nearest_start_fraction` and the GMR means there.

    Returns
    -------
    fractions : ndarray, shape (g,)
    means : ndarray, shape (g, d)
    """
    grid = np.linspace(0.0, _NEAREST_MAX_FRACTION, _NEAREST_GRID)
    return grid, gmr.predict((grid * U)[:, None])


def nearest_start_fraction(grid: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> float:
    """Fraction of the motion whose GMR mean is nearest to x (of :func:`nearest_grid`)."""
    fractions, means = grid
    return float(fractions[int(np.argmin(np.linalg.norm(means - x, axis=1)))])


def blended_path(gmr: GMR, x: np.ndarray, g: np.ndarray, dt: float, duration: float, U: float,
                 u0: float, kind: str) -> np.ndarray:
    """The motion from x to g over the remaining (1 - u0) of ``duration``, every dt.

    Parameters
    ----------
    gmr : GMR
        Positions given the phase (U = 1) or time (U = duration).
    x, g : ndarray, shape (d,)
        Start and goal.
    dt, duration : float
        Sample period and demonstrated duration (s).
    U : float
        Input value at the end of the motion.
    u0 : float
        Fraction of the motion already done at the start.
    kind : {"minjerk", "linear"}
        :func:`blend_profile`.

    Returns
    -------
    ndarray, shape (n + 1, d)
        n = ceil(duration (1 - u0) / dt); row 0 is exactly x, row n exactly g.
    """
    T = duration * (1.0 - u0)
    n = max(1, int(math.ceil(T / dt - 1e-9)))
    frac = np.minimum(np.arange(n + 1) * dt / T, 1.0)
    frac[-1] = 1.0
    m = gmr.predict(((u0 + (1.0 - u0) * frac) * U)[:, None])
    b = blend_profile(frac, kind)[:, None]
    out = m + (x - m[0]) * (1.0 - b) + (g - m[-1]) * b
    out[0], out[-1] = x, g
    return out
