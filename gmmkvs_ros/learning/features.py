"""The data a TrajectoryModel's mixture is fitted to, from demonstrations.

:func:`check_demonstrations` turns user input into lists of float arrays (or a
:class:`~gmmkvs_ros.learning.errors.ModelInputError` that names the fix),
:func:`estimate_velocity` differentiates a demonstration, :func:`mixture_data` stacks
the rows of the chosen mode: [x, xdot] (state), [t, x] (time) or [s, x] with the phase
s = (t - t_0) / (t_end - t_0) (phase).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from gmmkvs_ros.learning.errors import ModelInputError

__all__ = ["estimate_velocity", "check_demonstrations", "mixture_data", "as_points"]


def estimate_velocity(
    t: np.ndarray, x: np.ndarray, window_s: float = 0.1, polyorder: int = 3
) -> np.ndarray:
    """Time derivative of a sampled trajectory.

    Uniformly sampled data (every step within 5% of the median step) get a
    Savitzky-Golay derivative: a degree-``polyorder`` polynomial fitted over a window
    of ``window_s`` seconds (rounded up to an odd number of samples, at least
    ``polyorder + 2``; 21 samples at 200 Hz), which averages encoder noise while
    following motion up to several Hz. Irregular stamps fall back to
    ``numpy.gradient`` with the real stamps (second order).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Strictly increasing times in seconds.
    x : ndarray, shape (n, d)
    window_s : float
    polyorder : int

    Returns
    -------
    ndarray, shape (n, d)
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    n = t.shape[0]
    dts = np.diff(t)
    step = float(np.median(dts))
    uniform = np.all(np.abs(dts - step) <= 0.05 * step)
    min_win = polyorder + 2 + (polyorder + 2 + 1) % 2  # odd, > polyorder
    win = max(int(math.ceil(window_s / step)) | 1, min_win)
    if uniform and n >= win:
        return savgol_filter(x, win, polyorder, deriv=1, delta=step, axis=0, mode="interp")
    return np.gradient(x, t, axis=0, edge_order=2 if n >= 3 else 1)


def check_demonstrations(positions: Any, times: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Demonstrations as lists of float arrays, or a ModelInputError that names the fix.

    Parameters
    ----------
    positions : ndarray (n, d) or sequence of them
    times : ndarray (n,) or sequence of them

    Returns
    -------
    P : list of ndarray, shapes (n_i, d)
    T : list of ndarray, shapes (n_i,)
    """
    if isinstance(positions, np.ndarray) and positions.ndim == 2:
        positions = [positions]
    if isinstance(times, np.ndarray) and times.ndim == 1:
        times = [times]
    try:
        positions = list(positions)
        times = list(times)
    except TypeError as err:
        raise ModelInputError(
            "positions and times must be lists of arrays, one (n_i, d) and one (n_i,) "
            "per demonstration"
        ) from err
    if not positions:
        raise ModelInputError("no demonstrations given; pass at least one (n_i, d) array")
    if len(positions) != len(times):
        raise ModelInputError(
            f"{len(positions)} position arrays but {len(times)} time arrays; give one "
            "time array per demonstration"
        )
    P, T = [], []
    d = None
    for i, (p, t) in enumerate(zip(positions, times)):
        try:
            p = np.asarray(p, dtype=float)
            t = np.asarray(t, dtype=float)
        except (TypeError, ValueError) as err:
            raise ModelInputError(f"demonstration {i}: not numeric ({err})") from err
        if p.ndim == 1:
            p = p[:, None]
        if p.ndim != 2 or p.shape[1] < 1:
            raise ModelInputError(
                f"demonstration {i}: positions must be (n_i, d), got shape {p.shape}"
            )
        if d is None:
            d = p.shape[1]
        elif p.shape[1] != d:
            raise ModelInputError(
                f"demonstration {i} has {p.shape[1]} coordinates, the first has {d}; "
                "all demonstrations must have the same dimension"
            )
        if t.ndim != 1 or t.shape[0] != p.shape[0]:
            raise ModelInputError(
                f"demonstration {i}: {p.shape[0]} positions but times of shape {t.shape}; "
                "give one time stamp per row"
            )
        if p.shape[0] < 3:
            raise ModelInputError(
                f"demonstration {i} has {p.shape[0]} samples; at least 3 are needed to "
                "estimate velocities"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
            raise ModelInputError(
                f"demonstration {i} contains NaN or inf; remove or interpolate those samples"
            )
        if np.any(np.diff(t) <= 0):
            raise ModelInputError(
                f"demonstration {i}: time stamps must be strictly increasing; sort the "
                "samples and drop duplicates (gmmkvs_ros.data.preprocess.preprocess does)"
            )
        P.append(p)
        T.append(t)
    return P, T


def mixture_data(mode: str, P: list[np.ndarray], T: list[np.ndarray], velocity_window: float,
                 velocity_polyorder: int) -> tuple[np.ndarray, list[np.ndarray] | None]:
    """Rows the mixture of ``mode`` is fitted to.

    Parameters
    ----------
    mode : {"state", "time", "phase"}
    P, T : lists of ndarray, shapes (n_i, d) and (n_i,)
        Checked demonstrations (:func:`check_demonstrations`).
    velocity_window, velocity_polyorder
        Of :func:`estimate_velocity` (state mode).

    Returns
    -------
    Z : ndarray, shape (sum n_i, 2 d) in state mode, (sum n_i, 1 + d) otherwise
    velocities : list of ndarray, shapes (n_i, d), or None outside state mode
    """
    if mode == "state":
        vel = [estimate_velocity(t, p, velocity_window, velocity_polyorder) for t, p in zip(T, P)]
        return np.concatenate([np.hstack([p, v]) for p, v in zip(P, vel)]), vel
    if mode == "time":
        return np.concatenate([np.hstack([(t - t[0])[:, None], p]) for t, p in zip(T, P)]), None
    return np.concatenate([np.hstack([((t - t[0]) / (t[-1] - t[0]))[:, None], p])
                           for t, p in zip(T, P)]), None


def as_points(X: Any, name: str, width: int) -> np.ndarray:
    """X as a finite float array of shape (m, width) (a 1-D X is one row, or one column
    when width is 1), or a ModelInputError naming ``name``."""
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as err:
        raise ModelInputError(f"{name} must be numeric: {err}") from err
    if X.ndim == 1 and width == 1:
        X = X[:, None]
    elif X.ndim == 1 and X.shape[0] == width:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != width:
        raise ModelInputError(f"{name} must have shape (m, {width}), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ModelInputError(f"{name} contains NaN or inf")
    return X
