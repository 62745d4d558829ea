"""TrajectoryModel: GMM-KVS learning from demonstrations and GMR generation.

Pipeline of :meth:`TrajectoryModel.fit` (the paper's Algorithm 1):

1-2. the data the mixture is fitted to (learning/features.py): [x, xdot] with
   Savitzky-Golay velocities (mode="state"), [t, x] (mode="time") or [s, x] with the
   phase s in [0, 1] of each demonstration (mode="phase");
3. k chosen by :func:`~gmmkvs_ros.learning.kselect.select_k` on exactly these data (or given);
4. a full-covariance ``sklearn.mixture.GaussianMixture`` initialised from the k-means
   clustering with that k (centroids -> means, per-cluster covariances -> precisions,
   cluster fractions -> weights) and refined by EM;
5. GMR precomputed (:class:`~gmmkvs_ros.learning.gmr.GMR`) and, in state mode with
   ``stabilize=True``, the stabiliser of :mod:`gmmkvs_ros.learning.stability` (a proven per-step decay
   bound; the measured horizon is in docs/stability.md).

Columns are z-scored internally (``scale="standard"``); every learned attribute is in
the data's own units. Files: learning/model_file.py; rollouts: learning/rollout.py.

Generation (:meth:`TrajectoryModel.generate`, every mode): positions every dt seconds from
exactly x0 to exactly the goal.

* "phase" / "time": the GMR mean of x given the phase (or time) over the mean
  demonstrated duration, with the start and goal offsets blended in
  (learning/generation.py).
* "state": the rollout of the (stabilised) field translated so that its target is at the
  goal, closed exactly at the goal once it is within ``tol`` (an error if it is not within
  ``max_duration``).
"""
from __future__ import annotations

import copy
import json
import math
import numbers
import os
from typing import Any, Sequence

import numpy as np
from sklearn.cluster import KMeans

from gmmkvs_ros.learning.errors import ModelInputError, NotFittedError
from gmmkvs_ros.learning.features import as_points, check_demonstrations, mixture_data
from gmmkvs_ros.learning.generation import blended_path, nearest_grid, nearest_start_fraction
from gmmkvs_ros.learning.gmr import GMR
from gmmkvs_ros.learning.kselect import (
    DEFAULT_THETA_DIVISOR,
    KSelection,
    SelectionInputError,
    limit_threads,
    select_k,
    standardize,
)
from gmmkvs_ros.learning.mixture import fit_em
from gmmkvs_ros.learning.params import TRAJECTORY_MODEL_CONSTRAINTS, validate_params
from gmmkvs_ros.learning.model_file import _is_int, read_model, write_model
from gmmkvs_ros.learning.rollout import build_rollout
from gmmkvs_ros.learning.stability import fit_stabilizer

__all__ = ["TrajectoryModel", "DEFAULT_MAX_STEPS", "PHASE_THETA_DIVISOR", "STATE_HORIZON_FACTOR"]

#: rollout(n_steps=None) stops after this many steps at the latest.
DEFAULT_MAX_STEPS = 100_000
#: theta = SSE(k=1) / divisor for theta="auto" in mode="phase" (None chooses it): a
#: component must buy 1 % of the phase-position data's spread instead of the 10 % of
#: kselect.DEFAULT_THETA_DIVISOR; docs/accuracy.md gives the measurement behind it.
PHASE_THETA_DIVISOR = 100.0
#: generate() in state mode gives up after max_duration = this x duration_ by default.
STATE_HORIZON_FACTOR = 10.0

class TrajectoryModel:
    """GMM over demonstrations with GMR generation (the paper's GMM-KVS).

    Parameters
    ----------
    n_components : {"kvs", "elbow", "bic"} or int
        How the number of components is chosen, or the number itself.
    k_max : int
        Largest k tried by the selection.
    theta : "auto" or float
        KVS scaling weight (see :func:`~gmmkvs_ros.learning.kselect.select_k`).
    mode : {"state", "time", "phase"}
        "state": GMR of xdot given x (the paper's autonomous system); "time": GMR of x
        given t (s from the start); "phase": GMR of x given the phase s in [0, 1] of
        each demonstration (the motion's shape independent of each demonstration's
        pace). All three generate with :meth:`generate`.
    stabilize : bool
        State mode: stabilise the field so that V decays by a proven factor per step
        (asymptotic convergence to ``target_``; the measured horizon: docs/stability.md).
    reg_covar : float
        Added to covariance diagonals in the standardised space.
    random_state : int or None
    rule : {"min", "slope"}
        KVS rule (docs/kselect.md).
    scale : {"standard", "none"}
        Scaling of the columns before k selection.
    n_init : int
        k-means restarts per k.
    velocity_window : float
        Savitzky-Golay window in seconds (:func:`estimate_velocity`).
    velocity_polyorder : int
    max_iter : int
        EM iteration cap.
    theta_divisor : float or None
        theta = SSE(k=1) / theta_divisor when ``theta="auto"``. None: the mode's default,
        :data:`PHASE_THETA_DIVISOR` (100) in phase mode and
        :data:`~gmmkvs_ros.learning.kselect.DEFAULT_THETA_DIVISOR` (10, the paper
        reproduction's) otherwise.
    offset_blend : {"minjerk", "linear"}
        Profile b(u) with which phase / time generation fades the start offset out and
        the goal offset in (:func:`blend_profile`).
    start_phase : {"nearest", "zero"}
        Phase / time mode: where along the learned motion a generation from x0 starts.
        "zero" (default): always at u0 = 0, the whole motion with the start offset faded
        out. "nearest": at the phase u0 in [0, 0.9] whose GMR mean is nearest to x0, for
        the remaining (1 - u0) of the duration, so an arm stopped half-way continues
        instead of repeating the whole motion from where it stands; from the
        demonstrations' own starts it is worse (arm samples, leave-one-out: 63.3 mm
        shape error against 39.8 mm, docs/accuracy.md), hence not the default.

    Attributes
    ----------
    n_components_ : int
    selection_ : KSelection or None
        None when ``n_components`` is an int.
    weights_ : ndarray, shape (k,)
    means_ : ndarray, shape (k, 2d) in state mode, (k, 1 + d) in time / phase mode
    covariances_ : ndarray, shape (k, D, D)
    target_ : ndarray, shape (d,)
        Mean of the demonstrations' last positions.
    n_features_in_ : int
        d.
    stabilizer_ : Stabilizer or None
    duration_ : float
        Mean demonstration duration (s).
    converged_ : bool
        Whether EM converged.
    metadata_ : dict
        User metadata given to :meth:`save` (empty after fit).
    """

    def __init__(
        self,
        n_components: str | int = "kvs",
        k_max: int = 15,
        theta: float | str = "auto",
        mode: str = "state",
        stabilize: bool = True,
        reg_covar: float = 1e-6,
        random_state: int | None = 0,
        *,
        rule: str = "min",
        scale: str = "standard",
        n_init: int = 3,
        velocity_window: float = 0.1,
        velocity_polyorder: int = 3,
        max_iter: int = 200,
        theta_divisor: float | None = None,
        offset_blend: str = "minjerk",
        start_phase: str = "zero",
    ) -> None:
        self.n_components = n_components
        self.k_max = k_max
        self.theta = theta
        self.mode = mode
        self.stabilize = stabilize
        self.reg_covar = reg_covar
        self.random_state = random_state
        self.rule = rule
        self.scale = scale
        self.n_init = n_init
        self.velocity_window = velocity_window
        self.velocity_polyorder = velocity_polyorder
        self.max_iter = max_iter
        self.theta_divisor = theta_divisor
        self.offset_blend = offset_blend
        self.start_phase = start_phase

    #: Accepted hyperparameter values (the one table the CLI and the learner node share).
    _parameter_constraints = TRAJECTORY_MODEL_CONSTRAINTS

    _PARAMS = ("n_components", "k_max", "theta", "mode", "stabilize", "reg_covar",
               "random_state", "rule", "scale", "n_init", "velocity_window",
               "velocity_polyorder", "max_iter", "theta_divisor", "offset_blend",
               "start_phase")

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as a dict (JSON-serialisable)."""
        return {p: getattr(self, p) for p in self._PARAMS}

    def __repr__(self) -> str:
        args = ", ".join(f"{p}={getattr(self, p)!r}" for p in self._PARAMS)
        return f"TrajectoryModel({args})"

    # ------------------------------------------------------------------ validation
    def _validate_params(self) -> None:
        validate_params(self._parameter_constraints, self.get_params(), ModelInputError)

    @property
    def theta_divisor_(self) -> float:
        """The theta divisor in force (``theta_divisor`` or the mode's default)."""
        if self.theta_divisor is not None:
            return float(self.theta_divisor)
        return PHASE_THETA_DIVISOR if self.mode == "phase" else DEFAULT_THETA_DIVISOR

    def _check_fitted(self) -> None:
        if not hasattr(self, "gmr_"):
            raise NotFittedError(
                "this TrajectoryModel is not fitted yet; call fit(positions, times) or "
                "TrajectoryModel.load(path) first"
            )

    # ------------------------------------------------------------------ fit
    def fit(self, positions: Sequence[np.ndarray], times: Sequence[np.ndarray]) -> "TrajectoryModel":
        """Learn the mixture from demonstrations.

        Parameters
        ----------
        positions : list of ndarray, shapes (n_i, d)
            One array per demonstration (a single 2-D array is one demonstration).
        times : list of ndarray, shapes (n_i,)
            Strictly increasing time stamps in seconds.

        Returns
        -------
        self

        Raises
        ------
        ModelInputError
            Bad hyperparameters or data (ValueError subclass).
        """
        self._validate_params()
        P, T = check_demonstrations(positions, times)
        with limit_threads(1):  # see select_k(max_threads=...): small problems, shared cores
            return self._fit(P, T)

    def _fit(self, P: list[np.ndarray], T: list[np.ndarray]) -> "TrajectoryModel":
        d = P[0].shape[1]
        Z, vel = mixture_data(self.mode, P, T, self.velocity_window, self.velocity_polyorder)

        if self.scale == "standard":
            Zs, zmean, zstd = standardize(Z)
        elif self.scale == "none":
            Zs, zmean, zstd = Z, np.zeros(Z.shape[1]), np.ones(Z.shape[1])
        else:
            raise ModelInputError(f"scale={self.scale!r} is not valid; use 'standard' or 'none'")

        selection: KSelection | None = None
        try:
            if isinstance(self.n_components, str):
                selection = select_k(
                    Z, k_max=self.k_max, method=self.n_components, theta=self.theta,
                    random_state=self.random_state, rule=self.rule, scale=self.scale,
                    n_init=self.n_init, reg_covar=self.reg_covar,
                    theta_divisor=self.theta_divisor_,
                )
                k = selection.k
                labels = selection.labels
                centers = (selection.centers - zmean) / zstd
            else:
                k = int(self.n_components)
                n_distinct = np.unique(Z, axis=0).shape[0]
                if k > n_distinct:
                    raise ModelInputError(
                        f"n_components={k} exceeds the {n_distinct} distinct samples; "
                        "lower n_components or give more data"
                    )
                km = KMeans(k, n_init=self.n_init, random_state=self.random_state).fit(Zs)
                labels, centers = km.labels_, km.cluster_centers_
        except SelectionInputError as err:
            raise ModelInputError(str(err)) from err

        gm, self.converged_ = fit_em(Zs, labels, centers, self.reg_covar, self.random_state,
                                     self.max_iter)

        self.n_components_ = k
        self.selection_ = selection
        self.n_features_in_ = d
        self.weights_ = gm.weights_.copy()
        self.means_ = gm.means_ * zstd + zmean
        self.covariances_ = gm.covariances_ * np.outer(zstd, zstd)
        self.target_ = np.mean([p[-1] for p in P], axis=0)
        self.duration_ = float(np.mean([t[-1] - t[0] for t in T]))
        self.n_samples_ = int(Z.shape[0])
        self.n_demonstrations_ = len(P)
        self.stabilizer_ = None
        self.metadata_ = {}
        self._build()
        if self.mode == "state" and self.stabilize:
            _, logp = self.gmr_.predict(np.concatenate(P), return_log_density=True)
            self.stabilizer_ = fit_stabilizer(P, vel, self.target_, logp,
                                              random_state=self.random_state)
            self._build()
        return self

    def _build(self) -> None:
        """Precompute GMR and (state mode) the rollout from the learned mixture."""
        d = self.n_features_in_
        if self.mode == "state":
            ii, oo = range(d), range(d, 2 * d)
        else:
            ii, oo = [0], range(1, d + 1)
        self.gmr_ = GMR(self.weights_, self.means_, self.covariances_, list(ii), list(oo))
        self._phase_grid = None  # start_phase="nearest" search grid, filled on first use
        # the fastest registered rollout variant for this mixture (learning/rollout.py)
        self._rollout_variant, self._rollout_fn = (
            build_rollout(self.gmr_, self.stabilizer_, self.target_) if self.mode == "state"
            else (None, None))

    # ------------------------------------------------------------------ prediction
    def predict_velocity(self, X: Any, raw: bool = False) -> np.ndarray:
        """Velocity field at positions X (state mode).

        Parameters
        ----------
        X : array_like, shape (m, d)
        raw : bool
            True: plain GMR; False: the field rollouts integrate (stabilised when
            ``stabilize=True``).

        Returns
        -------
        ndarray, shape (m, d)
        """
        self._check_fitted()
        if self.mode != "state":
            raise ModelInputError(f"predict_velocity needs mode='state'; this model is "
                                  f"mode={self.mode!r}, use predict(t) or generate(x0, dt)")
        X = as_points(X, "X", self.n_features_in_)
        F, lp = self.gmr_.predict(X, return_log_density=True)
        if raw or self.stabilizer_ is None:
            return F
        return self.stabilizer_.apply(X, F, lp)

    def predict(self, t: Any) -> np.ndarray:
        """Plain GMR mean positions (time / phase mode), without start or goal adaptation.

        Parameters
        ----------
        t : array_like, shape (m,)
            Seconds from the start of the motion (time mode) or phases in [0, 1]
            (phase mode).

        Returns
        -------
        ndarray, shape (m, d)
        """
        self._check_fitted()
        if self.mode == "state":
            raise ModelInputError("predict(t) needs mode='time' or 'phase'; this model is "
                                  "mode='state', use generate(x0, dt) or rollout(x0, dt)")
        t = np.asarray(t, dtype=float).reshape(-1)
        return self.gmr_.predict(as_points(t, "t", 1))

    def rollout(
        self,
        x0: Any,
        dt: float,
        n_steps: int | None = None,
        tol: float = 1e-3,
        max_steps: int = DEFAULT_MAX_STEPS,
    ) -> np.ndarray:
        """Integrate the learned field from x0 (state mode).

        Explicit Euler on the time grid i * dt. With ``stabilize=True`` each step is
        split into the sub-steps the Lyapunov bound needs (usually one), so
        V(x_{i+1}) <= V(x_i) exp(-gamma dt / 2) (docs/stability.md).

        Parameters
        ----------
        x0 : array_like, shape (d,)
        dt : float > 0
            Output time step (s).
        n_steps : int or None
            Steps to take at most; None = ``max_steps``.
        tol : float >= 0
            Stop as soon as |x - target_| <= tol (0: only n_steps / max_steps stop).
        max_steps : int

        Returns
        -------
        ndarray, shape (n, d)
            Row 0 is x0, row i is the state at time i * dt; n <= n_steps + 1.
        """
        self._check_fitted()
        if self.mode != "state":
            raise ModelInputError(f"rollout needs mode='state'; this model is mode={self.mode!r}, "
                                  "use generate(x0, dt)")
        d = self.n_features_in_
        x = as_points(x0, "x0", d)
        if x.shape[0] != 1:
            raise ModelInputError(f"x0 must be one state of shape ({d},), got {np.shape(x0)}")
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not (math.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dt must be a finite number of seconds > 0, got {dt!r}")
        if n_steps is None:
            n_steps = max_steps
        if not _is_int(n_steps) or n_steps < 0:
            raise ModelInputError(f"n_steps must be an integer >= 0 or None, got {n_steps!r}")
        if isinstance(tol, bool) or not isinstance(tol, numbers.Real) or not (tol >= 0 and math.isfinite(tol)):
            raise ModelInputError(f"tol must be a finite number >= 0, got {tol!r}")
        traj = self._rollout_fn(x[0].tolist(), float(dt), int(n_steps), float(tol) ** 2)
        return self._check_finite(np.asarray(traj, float))

    def generate(
        self,
        x0: Any,
        dt: float = 0.01,
        goal: Any | None = None,
        *,
        tol: float = 1e-3,
        max_duration: float | None = None,
    ) -> np.ndarray:
        """The motion from x0 to the goal, sampled every dt seconds (every mode).

        Phase / time mode: the GMR mean over the mean demonstrated duration
        ``duration_`` with the start and goal offsets blended in (module docstring),
        at the demonstrated pace. State mode: the rollout of the learned field,
        translated so that its target is at ``goal``, until it is within ``tol`` of the
        goal, then closed at the goal.

        Parameters
        ----------
        x0 : array_like, shape (d,)
            Start (data units).
        dt : float > 0
            Sample period (s).
        goal : array_like, shape (d,), optional
            End point; default the learned target ``target_``.
        tol : float > 0
            State mode: distance to the goal at which the rollout is closed.
        max_duration : float > 0, optional
            State mode: longest rollout (s); default ``STATE_HORIZON_FACTOR`` (10) x
            ``duration_``.

        Returns
        -------
        ndarray, shape (n, d)
            Row i is the position at time i * dt; row 0 is exactly x0, row n - 1 exactly
            the goal. Phase / time mode: n - 1 = ceil(duration_ / dt) (the last row is
            the goal, reached at the demonstrated duration, rounded up to a whole dt).

        Raises
        ------
        ModelInputError
            Bad arguments, or (state mode) the rollout does not come within ``tol`` of
            the goal within ``max_duration``.
        """
        self._check_fitted()
        d = self.n_features_in_
        x = as_points(x0, "x0", d)
        if x.shape[0] != 1:
            raise ModelInputError(f"x0 must be one position of shape ({d},), got {np.shape(x0)}")
        x = x[0]
        if goal is None:
            g = self.target_.copy()
        else:
            g = as_points(goal, "goal", d)
            if g.shape[0] != 1:
                raise ModelInputError(f"goal must be one position of shape ({d},), got {np.shape(goal)}")
            g = g[0]
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not (math.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dt must be a finite number of seconds > 0, got {dt!r}")
        dt = float(dt)
        if self.mode == "state":
            return self._generate_state(x, g, dt, tol, max_duration)
        U = 1.0 if self.mode == "phase" else self.duration_
        u0 = 0.0
        if self.start_phase == "nearest":
            if self._phase_grid is None:
                self._phase_grid = nearest_grid(self.gmr_, U)
            u0 = nearest_start_fraction(self._phase_grid, x)
        return self._check_finite(blended_path(self.gmr_, x, g, dt, self.duration_, U, u0,
                                               self.offset_blend))

    def _generate_state(self, x: np.ndarray, g: np.ndarray, dt: float, tol: float,
                        max_duration: float | None) -> np.ndarray:
        if isinstance(tol, bool) or not isinstance(tol, numbers.Real) or not (math.isfinite(tol) and tol > 0):
            raise ModelInputError(f"tol must be a finite number > 0, got {tol!r}")
        if max_duration is None:
            max_duration = STATE_HORIZON_FACTOR * self.duration_
        if isinstance(max_duration, bool) or not isinstance(max_duration, numbers.Real) \
                or not (math.isfinite(max_duration) and max_duration > 0):
            raise ModelInputError(f"max_duration must be a finite number of seconds > 0, got {max_duration!r}")
        shift = g - self.target_
        n_max = int(math.ceil(max_duration / dt))
        path = self.rollout(x - shift, dt, n_steps=n_max, tol=float(tol)) + shift
        gap = float(np.linalg.norm(path[-1] - g))
        if gap > tol:
            raise ModelInputError(
                f"the state-mode rollout does not come within tol={tol:g} of the goal in "
                f"{max_duration:g} s (still {gap:.4g} away); raise max_duration, start closer "
                "to the demonstrations or use mode='phase'")
        if gap > 0:
            path = np.vstack([path, g])
        path[0] = x
        return path

    def without_stabilizer(self) -> "TrajectoryModel":
        """A copy with the same mixture whose field is plain GMR (state mode).

        For comparisons on the same mixture (bench/accuracy.py's "plain GMR" row); its
        rollouts may stop short of the target or diverge.
        """
        self._check_fitted()
        if self.mode != "state":
            raise ModelInputError("without_stabilizer needs mode='state'")
        other = copy.copy(self)
        other.stabilize = False
        other.stabilizer_ = None
        other._build()
        return other

    @staticmethod
    def _check_finite(traj: np.ndarray) -> np.ndarray:
        if not np.all(np.isfinite(traj)):
            raise ModelInputError(
                "rollout diverged to inf/NaN (stabilize=False lets GMR extrapolate); use "
                "stabilize=True, a smaller dt or a start closer to the demonstrations"
            )
        return traj

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike, metadata: dict | None = None) -> None:
        """Write the model atomically (learning/model_file.py: npz without pickles + a
        JSON header).

        Parameters
        ----------
        path : path-like
            Destination (any name; ``.npz`` is conventional).
        metadata : dict, optional
            JSON-serialisable user data stored in the file (returned as ``metadata_``).
        """
        self._check_fitted()
        meta = dict(self.metadata_ if metadata is None else metadata)
        try:
            meta_json = json.dumps(meta, allow_nan=False)
        except (TypeError, ValueError) as err:
            raise ModelInputError(
                f"metadata must be JSON-serialisable (str/number/bool/None/list/dict, finite "
                f"floats): {err}"
            ) from err
        write_model(self, path, meta_json)
        self.metadata_ = meta

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TrajectoryModel":
        """Read a file written by :meth:`save`; never unpickles (learning/model_file.py).

        Raises
        ------
        ModelFileError
            Missing/unreadable file, not a model file, unsupported version, or
            inconsistent / non-finite contents.
        """
        return read_model(cls, path)
