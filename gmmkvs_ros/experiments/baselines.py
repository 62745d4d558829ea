"""Baselines the paper compares GMM-KVS with: a DMP over movement_primitives.

The DMP itself is movement_primitives' :class:`movement_primitives.dmp.DMP` (Ijspeert
et al. 2013 formulation); this module only decides *what* it imitates and *how* it is
started, so that it can be run on exactly the same protocol as
:class:`gmmkvs_ros.learning.model.TrajectoryModel` (same start, same time stamps).

A DMP encodes one trajectory. From several demonstrations we use, per query:

* ``teacher="nearest"`` (default): the demonstration whose start is nearest (Euclidean)
  to the query start; ties go to the lower index;
* ``teacher="mean"``: one DMP on the mean demonstration (each demonstration resampled to a
  common normalised time, then averaged point by point).

Start velocity. The benchmark systems and hand-guided demonstrations can start moving
at once; a DMP started at rest from such a demonstration misses the whole fast first
phase (its forcing term was learned under the demonstrated start velocity). With
``start_velocity="teacher"`` (default) the DMP starts with the teacher demonstration's
initial velocity, estimated exactly as movement_primitives' ``imitate`` estimates it
(``numpy.gradient`` over the demonstration); ``"zero"`` starts at rest.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from gmmkvs_ros.errors import ExperimentsError

__all__ = ["DMPBaseline", "DMPBaselineError"]

_TEACHERS = ("nearest", "mean")
_START_VELOCITIES = ("teacher", "zero")


class DMPBaselineError(ExperimentsError, ValueError):
    """Bad demonstrations, options or queries for :class:`DMPBaseline`."""


def _check_demos(
    times: Sequence[np.ndarray], positions: Sequence[np.ndarray]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    if len(times) == 0 or len(times) != len(positions):
        raise DMPBaselineError(
            f"need one time array per demonstration and at least one demonstration, got "
            f"{len(times)} time arrays and {len(positions)} position arrays"
        )
    ts, ps = [], []
    d = None
    for i, (t, p) in enumerate(zip(times, positions)):
        t = np.asarray(t, dtype=float)
        p = np.asarray(p, dtype=float)
        if p.ndim == 1:
            p = p[:, None]
        if t.ndim != 1 or p.ndim != 2 or p.shape[0] != t.shape[0]:
            raise DMPBaselineError(
                f"demonstration {i}: times must be (n,) and positions (n, d) with the same n, "
                f"got {t.shape} and {p.shape}"
            )
        if t.shape[0] < 3:
            raise DMPBaselineError(
                f"demonstration {i} has {t.shape[0]} points; a DMP needs at least 3"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise DMPBaselineError(f"demonstration {i} contains NaN or inf; clean it first")
        if np.any(np.diff(t) <= 0):
            raise DMPBaselineError(
                f"demonstration {i}: time stamps must be strictly increasing "
                "(drop duplicates / sort them first)"
            )
        if d is None:
            d = p.shape[1]
        elif p.shape[1] != d:
            raise DMPBaselineError(
                f"demonstration {i} has {p.shape[1]} dimensions, the first one has {d}"
            )
        ts.append(t - t[0])
        ps.append(p)
    return ts, ps


class DMPBaseline:
    """DMP baseline learned from demonstrations (movement_primitives' DMP).

    Parameters
    ----------
    n_weights_per_dim : int, default 20
        Radial basis functions of the forcing term per dimension.
    teacher : {"nearest", "mean"}, default "nearest"
        Which demonstration a query imitates (see module docstring).
    start_velocity : {"teacher", "zero"}, default "teacher"
        Initial velocity of a rollout.
    alpha_y, beta_y : float
        Transformation-system gains (movement_primitives' defaults).
    int_dt : float, default 0.001
        Internal integration step of movement_primitives (s).
    regularization_coefficient : float, default 0.0
        Ridge term of the weight regression.

    Attributes
    ----------
    n_features_in_ : int
        Dimension d of the demonstrations.
    demo_starts_ : ndarray, shape (n_demos, d)
    goal_ : ndarray, shape (d,)
        Mean end point of the demonstrations (default rollout goal).
    """

    def __init__(
        self,
        n_weights_per_dim: int = 20,
        teacher: str = "nearest",
        start_velocity: str = "teacher",
        alpha_y: float = 25.0,
        beta_y: float = 6.25,
        int_dt: float = 0.001,
        regularization_coefficient: float = 0.0,
    ) -> None:
        self.n_weights_per_dim = n_weights_per_dim
        self.teacher = teacher
        self.start_velocity = start_velocity
        self.alpha_y = alpha_y
        self.beta_y = beta_y
        self.int_dt = int_dt
        self.regularization_coefficient = regularization_coefficient

    # ------------------------------------------------------------------ fitting
    def _validate_params(self) -> None:
        if self.teacher not in _TEACHERS:
            raise DMPBaselineError(
                f"teacher={self.teacher!r} is not one of {', '.join(map(repr, _TEACHERS))}"
            )
        if self.start_velocity not in _START_VELOCITIES:
            raise DMPBaselineError(
                f"start_velocity={self.start_velocity!r} is not one of "
                f"{', '.join(map(repr, _START_VELOCITIES))}"
            )
        if int(self.n_weights_per_dim) != self.n_weights_per_dim or self.n_weights_per_dim < 1:
            raise DMPBaselineError(
                f"n_weights_per_dim must be a positive integer, got {self.n_weights_per_dim!r}"
            )
        if not (np.isfinite(self.int_dt) and self.int_dt > 0):
            raise DMPBaselineError(f"int_dt must be > 0 seconds, got {self.int_dt!r}")

    def _new_dmp(self, n_dims: int, execution_time: float, dt: float):
        from movement_primitives.dmp import DMP  # heavy import only when used

        return DMP(
            n_dims=n_dims,
            execution_time=float(execution_time),
            dt=float(dt),
            n_weights_per_dim=int(self.n_weights_per_dim),
            int_dt=float(self.int_dt),
            alpha_y=self.alpha_y,
            beta_y=self.beta_y,
        )

    def fit(self, times: Sequence[np.ndarray], positions: Sequence[np.ndarray]) -> "DMPBaseline":
        """Learn the DMP(s).

        Parameters
        ----------
        times : list of ndarray, each shape (n_i,)
            Strictly increasing time stamps (s); shifted to start at 0.
        positions : list of ndarray, each shape (n_i, d)

        Returns
        -------
        self
        """
        self._validate_params()
        ts, ps = _check_demos(times, positions)
        d = ps[0].shape[1]
        if self.teacher == "mean":
            n = max(len(t) for t in ts)
            s = np.linspace(0.0, 1.0, n)
            mean_p = np.mean(
                [np.column_stack([np.interp(s, t / t[-1], p[:, j]) for j in range(d)])
                 for t, p in zip(ts, ps)],
                axis=0,
            )
            teach_t = [s * float(np.mean([t[-1] for t in ts]))]
            teach_p = [mean_p]
        else:
            teach_t, teach_p = ts, ps
        self._weights = []
        self._durations = []
        self._start_vel = []
        for t, p in zip(teach_t, teach_p):
            dmp = self._new_dmp(d, t[-1], float(np.median(np.diff(t))))
            dmp.imitate(t, p, regularization_coefficient=self.regularization_coefficient)
            self._weights.append(np.array(dmp.get_weights(), dtype=float))
            self._durations.append(float(t[-1]))
            # same estimate as movement_primitives' imitate (numpy.gradient)
            self._start_vel.append(np.gradient(p, t, axis=0)[0].copy())
        self.n_features_in_ = d
        self.demo_starts_ = np.array([p[0] for p in ps])
        self.goal_ = np.mean([p[-1] for p in ps], axis=0)
        self.teacher_starts_ = np.array([p[0] for p in teach_p])
        return self

    # ------------------------------------------------------------------ queries
    def _check_fitted(self) -> None:
        if not hasattr(self, "_weights"):
            raise DMPBaselineError("this DMPBaseline is not fitted yet; call fit() first")

    def teacher_index(self, x0: np.ndarray) -> int:
        """Index of the demonstration a rollout from ``x0`` imitates (0 for teacher="mean")."""
        self._check_fitted()
        x0 = self._check_x(x0, "x0")
        if len(self._weights) == 1:
            return 0
        dist = np.linalg.norm(self.teacher_starts_ - x0[None, :], axis=1)
        return int(np.argmin(dist))  # argmin returns the lowest index on ties

    def _check_x(self, x: np.ndarray, what: str) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.n_features_in_,) or not np.all(np.isfinite(x)):
            raise DMPBaselineError(
                f"{what} must be {self.n_features_in_} finite numbers, got {x.tolist()}"
            )
        return x

    def rollout(
        self,
        x0: np.ndarray,
        dt: float,
        n_steps: int,
        goal: np.ndarray | None = None,
    ) -> np.ndarray:
        """Run the DMP open loop from ``x0`` to ``goal``.

        Parameters
        ----------
        x0 : ndarray, shape (d,)
            Start.
        dt : float
            Output sample period (s).
        n_steps : int
            Steps after the start; the output has ``n_steps + 1`` rows, row i at i*dt.
            May run past the demonstration's duration: the DMP then settles at the goal.
        goal : ndarray, shape (d,), optional
            Default ``goal_`` (mean end point of the demonstrations).

        Returns
        -------
        ndarray, shape (n_steps + 1, d)
        """
        self._check_fitted()
        x0 = self._check_x(x0, "x0")
        g = self.goal_ if goal is None else self._check_x(goal, "goal")
        if not (np.isfinite(dt) and dt > 0):
            raise DMPBaselineError(f"dt must be > 0 seconds, got {dt!r}")
        if int(n_steps) != n_steps or n_steps < 0:
            raise DMPBaselineError(f"n_steps must be an integer >= 0, got {n_steps!r}")
        i = self.teacher_index(x0)
        dmp = self._new_dmp(self.n_features_in_, self._durations[i], dt)
        dmp.set_weights(self._weights[i])
        yd0 = self._start_vel[i] if self.start_velocity == "teacher" else np.zeros_like(x0)
        dmp.configure(start_y=x0, goal_y=g, start_yd=yd0)
        # DMP.open_loop ignores start_yd; stepping the public API honours it.
        dmp.reset()
        y, yd = x0.copy(), yd0.copy()
        out = np.empty((int(n_steps) + 1, self.n_features_in_))
        out[0] = x0
        for k in range(1, int(n_steps) + 1):
            y, yd = dmp.step(y, yd)
            out[k] = y
        return out
