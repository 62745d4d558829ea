"""TrajectoryModel: GMM-KVS learning from demonstrations and GMR generation.

Pipeline of :meth:`TrajectoryModel.fit` (the paper's Algorithm 1):

1. velocities of every demonstration by a Savitzky-Golay derivative
   (:func:`estimate_velocity`), robust to 200 Hz encoder noise;
2. the data the mixture is fitted to: [x, xdot] (mode="state"), [t, x] (mode="time") or
   [s, x] with the phase s = (t - t_0) / (t_end - t_0) in [0, 1] of each demonstration
   (mode="phase");
3. k chosen by :func:`~gmmkvs_ros.learning.kselect.select_k` on exactly these data (or given);
4. a full-covariance ``sklearn.mixture.GaussianMixture`` initialised from the k-means
   clustering with that k (centroids -> means, per-cluster covariances -> precisions,
   cluster fractions -> weights) and refined by EM;
5. GMR precomputed (:class:`~gmmkvs_ros.learning.gmr.GMR`) and, in state mode with
   ``stabilize=True``, the stabiliser of :mod:`gmmkvs_ros.learning.stability` (a proven per-step decay
   bound; the measured horizon is in docs/stability.md).

Columns are z-scored internally (``scale="standard"``); every learned attribute is in
the data's own units.

Generation (:meth:`TrajectoryModel.generate`, every mode): positions every dt seconds from
exactly x0 to exactly the goal.

* "phase" / "time": the GMR mean m(u) of x given the phase (or time) u, over the mean
  demonstrated duration, with the start and goal offsets blended in:

      x(u) = m(u) + (x0 - m(0)) (1 - b(u)) + (goal - m(U)) b(u),   b = offset_blend profile

  so x(0) = x0 and x(U) = goal exactly, and a goal moved by D moves the motion by
  D b(u) (docs/accuracy.md measures how that keeps the shape).
* "state": the rollout of the (stabilised) field translated so that its target is at the
  goal, closed exactly at the goal once it is within ``tol`` (an error if it is not within
  ``max_duration``).
"""
from __future__ import annotations

import copy
import io
import json
import math
import numbers
import os
import warnings
import zipfile
from typing import Any, Sequence

import numpy as np
from scipy.signal import savgol_filter
from sklearn.cluster import KMeans
from sklearn.exceptions import ConvergenceWarning

from gmmkvs_ros.data.fileio import atomic_path, read_regular_file
from gmmkvs_ros.learning.gmr import GMR, GMRError
from gmmkvs_ros.learning.kselect import (
    DEFAULT_THETA_DIVISOR,
    KSelection,
    SelectionInputError,
    initialised_mixture,
    kmeans_init_params,
    limit_threads,
    select_k,
    standardize,
)
from gmmkvs_ros.learning.rollout import build_rollout
from gmmkvs_ros.learning.stability import Stabilizer, StabilityError, fit_stabilizer

__all__ = [
    "TrajectoryModel",
    "ModelFileError",
    "ModelInputError",
    "NotFittedError",
    "estimate_velocity",
    "FILE_FORMAT",
    "FILE_VERSION",
    "DEFAULT_MAX_STEPS",
    "PHASE_THETA_DIVISOR",
    "blend_profile",
]

FILE_FORMAT = "gmmkvs_ros.TrajectoryModel"
#: 2 adds mode="phase" and the theta_divisor / offset_blend hyperparameters; version-1
#: files (state / time modes) still load, with those at their defaults.
FILE_VERSION = 2
_READABLE_VERSIONS = (1, 2)
#: rollout(n_steps=None) stops after this many steps at the latest.
DEFAULT_MAX_STEPS = 100_000
_MODES = ("state", "time", "phase")
_BLENDS = ("minjerk", "linear")
_START_PHASES = ("nearest", "zero")
# start_phase="nearest": phases searched (grid points over [0, max fraction]); a start
# nearest the last 10 % still gets that last 10 % of the motion.
_NEAREST_GRID = 181
_NEAREST_MAX_FRACTION = 0.9
#: theta = SSE(k=1) / divisor for theta="auto" in mode="phase" (None chooses it): a
#: component must buy 1 % of the phase-position data's spread instead of the 10 % of
#: kselect.DEFAULT_THETA_DIVISOR; docs/accuracy.md gives the measurement behind it.
PHASE_THETA_DIVISOR = 100.0
#: generate() in state mode gives up after max_duration = this x duration_ by default.
STATE_HORIZON_FACTOR = 10.0
_K_METHODS = ("kvs", "elbow", "bic")
#: Limits on a model file a reader accepts (a real model is a few kB to a few MB): the
#: file itself, its number of npz entries and their decompressed total. A zip bomb or a
#: planted file is refused before it can exhaust memory or stall a node.
MAX_FILE_BYTES = 64 << 20
MAX_ENTRIES = 64
MAX_UNCOMPRESSED_BYTES = 256 << 20


class ModelInputError(ValueError):
    """Bad hyperparameter or data given to TrajectoryModel; the message says the fix."""


class NotFittedError(ModelInputError):
    """The model was used before fit() or load()."""


class ModelFileError(ValueError):
    """A model file that cannot be read: missing, corrupt, wrong format or version."""


# --------------------------------------------------------------------------- velocity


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


# --------------------------------------------------------------------------- blend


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
    raise ModelInputError(f"offset_blend={kind!r} is not valid; use one of {_BLENDS}")


# --------------------------------------------------------------------------- model


def _check_npz_size(infos: Sequence[zipfile.ZipInfo]) -> None:
    """Refuse an npz whose entries are too many or decompress to too much (a zip bomb)."""
    if len(infos) > MAX_ENTRIES:
        raise ModelFileError(f"{len(infos)} entries (a model has at most {MAX_ENTRIES}); "
                             "this is not a model file")
    total = sum(i.file_size for i in infos)
    if total > MAX_UNCOMPRESSED_BYTES:
        raise ModelFileError(f"entries decompress to {total} bytes (more than the "
                             f"{MAX_UNCOMPRESSED_BYTES} accepted); this is not a model file")


def _refuse_constant(name: str) -> float:
    """json.loads hook: NaN/Infinity in a model file (save() never writes them) is refused,
    whatever the model's mode or stabilize setting."""
    raise ModelFileError(f"header or metadata holds {name}; the file is corrupt, retrain the model")


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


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
        nc = self.n_components
        if isinstance(nc, str):
            if nc not in _K_METHODS:
                raise ModelInputError(
                    f"n_components={nc!r} is not valid; use one of 'kvs', 'elbow', 'bic' or "
                    "a positive integer"
                )
        elif not _is_int(nc) or nc < 1:
            raise ModelInputError(
                f"n_components must be 'kvs', 'elbow', 'bic' or an integer >= 1, got {nc!r}"
            )
        if not _is_int(self.k_max) or self.k_max < 1:
            raise ModelInputError(f"k_max must be an integer >= 1, got {self.k_max!r}")
        if self.mode not in _MODES:
            raise ModelInputError(
                f"mode={self.mode!r} is not valid; use 'phase', 'state' or 'time'")
        td = self.theta_divisor
        if td is not None and (isinstance(td, bool) or not isinstance(td, numbers.Real)
                               or not (math.isfinite(td) and td > 0)):
            raise ModelInputError(f"theta_divisor must be None or a finite number > 0, got {td!r}")
        if self.start_phase not in _START_PHASES:
            raise ModelInputError(
                f"start_phase={self.start_phase!r} is not valid; use one of {_START_PHASES}")
        if self.offset_blend not in _BLENDS:
            raise ModelInputError(
                f"offset_blend={self.offset_blend!r} is not valid; use one of {_BLENDS}")
        if not isinstance(self.stabilize, (bool, np.bool_)):
            raise ModelInputError(f"stabilize must be True or False, got {self.stabilize!r}")
        r = self.reg_covar
        if isinstance(r, bool) or not isinstance(r, numbers.Real) or not (math.isfinite(r) and r >= 0):
            raise ModelInputError(f"reg_covar must be a finite number >= 0, got {r!r}")
        if not _is_int(self.n_init) or self.n_init < 1:
            raise ModelInputError(f"n_init must be an integer >= 1, got {self.n_init!r}")
        if not _is_int(self.max_iter) or self.max_iter < 1:
            raise ModelInputError(f"max_iter must be an integer >= 1, got {self.max_iter!r}")
        w = self.velocity_window
        if isinstance(w, bool) or not isinstance(w, numbers.Real) or not (math.isfinite(w) and w > 0):
            raise ModelInputError(f"velocity_window must be a number of seconds > 0, got {w!r}")
        if not _is_int(self.velocity_polyorder) or not 1 <= self.velocity_polyorder <= 5:
            raise ModelInputError(
                f"velocity_polyorder must be an integer in 1..5, got {self.velocity_polyorder!r}"
            )

    @staticmethod
    def _validate_data(positions: Any, times: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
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
                    "samples and drop duplicates (core.demos.preprocess does)"
                )
            P.append(p)
            T.append(t)
        return P, T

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
        P, T = self._validate_data(positions, times)
        with limit_threads(1):  # see select_k(max_threads=...): small problems, shared cores
            return self._fit(P, T)

    def _fit(self, P: list[np.ndarray], T: list[np.ndarray]) -> "TrajectoryModel":
        d = P[0].shape[1]
        if self.mode == "state":
            vel = [estimate_velocity(t, p, self.velocity_window, self.velocity_polyorder)
                   for t, p in zip(T, P)]
            Z = np.concatenate([np.hstack([p, v]) for p, v in zip(P, vel)])
        elif self.mode == "time":
            Z = np.concatenate([np.hstack([(t - t[0])[:, None], p]) for t, p in zip(T, P)])
        else:
            Z = np.concatenate([np.hstack([((t - t[0]) / (t[-1] - t[0]))[:, None], p])
                                for t, p in zip(T, P)])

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

        gm = initialised_mixture(*kmeans_init_params(Zs, labels, centers, self.reg_covar),
                                 self.reg_covar, self.random_state, self.max_iter)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            try:
                gm.fit(Zs)
            except ValueError as err:
                raise ModelInputError(
                    f"EM failed with k={k}: {err}; lower k_max / n_components or increase "
                    "reg_covar"
                ) from err
        self.converged_ = bool(gm.converged_) and not any(
            issubclass(c.category, ConvergenceWarning) for c in caught)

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
    def _as_points(self, X: Any, name: str, width: int) -> np.ndarray:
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
        X = self._as_points(X, "X", self.n_features_in_)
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
        return self.gmr_.predict(self._as_points(t, "t", 1))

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
        x = self._as_points(x0, "x0", d)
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
        x = self._as_points(x0, "x0", d)
        if x.shape[0] != 1:
            raise ModelInputError(f"x0 must be one position of shape ({d},), got {np.shape(x0)}")
        x = x[0]
        if goal is None:
            g = self.target_.copy()
        else:
            g = self._as_points(goal, "goal", d)
            if g.shape[0] != 1:
                raise ModelInputError(f"goal must be one position of shape ({d},), got {np.shape(goal)}")
            g = g[0]
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not (math.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dt must be a finite number of seconds > 0, got {dt!r}")
        dt = float(dt)
        if self.mode == "state":
            return self._generate_state(x, g, dt, tol, max_duration)
        U = 1.0 if self.mode == "phase" else self.duration_
        u0 = self._start_fraction(x)
        T = self.duration_ * (1.0 - u0)
        n = max(1, int(math.ceil(T / dt - 1e-9)))
        frac = np.minimum(np.arange(n + 1) * dt / T, 1.0)
        frac[-1] = 1.0
        m = self.gmr_.predict(((u0 + (1.0 - u0) * frac) * U)[:, None])
        b = blend_profile(frac, self.offset_blend)[:, None]
        out = m + (x - m[0]) * (1.0 - b) + (g - m[-1]) * b
        out[0], out[-1] = x, g
        return self._check_finite(out)

    def _start_fraction(self, x: np.ndarray) -> float:
        """Fraction of the motion already done at x (start_phase="nearest"), else 0."""
        if self.start_phase == "zero":
            return 0.0
        grid = np.linspace(0.0, _NEAREST_MAX_FRACTION, _NEAREST_GRID)
        if self._phase_grid is None:
            U = 1.0 if self.mode == "phase" else self.duration_
            self._phase_grid = self.gmr_.predict((grid * U)[:, None])
        return float(grid[int(np.argmin(np.linalg.norm(self._phase_grid - x, axis=1)))])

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
        """Write the model atomically (npz without pickles + a JSON header).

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
        st = self.stabilizer_
        header = {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "params": self.get_params(),
            "mode": self.mode,
            "n_components_": self.n_components_,
            "n_features_in_": self.n_features_in_,
            "duration_": self.duration_,
            "converged_": self.converged_,
            "n_samples_": self.n_samples_,
            "n_demonstrations_": self.n_demonstrations_,
            "selection": None if self.selection_ is None else self.selection_.to_dict(),
            "stabilizer": None if st is None else {
                "gamma": st.gamma, "kappa": st.kappa, "logp_in": st.logp_in,
                "logp_out": st.logp_out, "r_target": st.r_target,
            },
        }
        arrays = {
            "header": np.array(json.dumps(header, allow_nan=False)),
            "metadata": np.array(meta_json),
            "weights": self.weights_,
            "means": self.means_,
            "covariances": self.covariances_,
            "target": self.target_,
        }
        if st is not None:
            arrays["stabilizer_P"] = st.P
        with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        self.metadata_ = meta

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TrajectoryModel":
        """Read a file written by :meth:`save`; never unpickles.

        Raises
        ------
        ModelFileError
            Missing/unreadable file, not a model file, unsupported version, or
            inconsistent / non-finite contents.
        """
        path = os.fspath(path)
        try:
            # Regular files only, never blocking (a FIFO would hang the caller) and bounded.
            raw = read_regular_file(path, MAX_FILE_BYTES)
            with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
                _check_npz_size(npz.zip.infolist())
                data = {name: npz[name] for name in npz.files}
        except FileNotFoundError as err:
            raise ModelFileError(f"{path}: no such model file; train one first (gmmkvs train)") from err
        except MemoryError as err:  # an npy header claiming a huge array
            raise ModelFileError(f"{path}: not a readable model file (an entry claims more "
                                 f"memory than is available: {err}); retrain the model") from err
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
            raise ModelFileError(
                f"{path}: not a readable model file ({err}); re-save or retrain the model"
            ) from err
        try:
            return cls._from_arrays(data)
        except ModelFileError as err:
            raise ModelFileError(f"{path}: {err}") from None
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise ModelFileError(f"{path}: inconsistent model file ({err}); retrain the model") from err

    @classmethod
    def _from_arrays(cls, data: dict[str, np.ndarray]) -> "TrajectoryModel":
        for key in ("header", "metadata", "weights", "means", "covariances", "target"):
            if key not in data:
                raise ModelFileError(f"missing entry {key!r}; this is not a {FILE_FORMAT} file")
        if data["header"].dtype.kind != "U" or data["header"].ndim != 0:
            raise ModelFileError("header entry is not a JSON string")
        header = json.loads(str(data["header"]), parse_constant=_refuse_constant)
        if not isinstance(header, dict) or header.get("format") != FILE_FORMAT:
            raise ModelFileError(f"not a {FILE_FORMAT} file")
        version = header.get("version")
        if version not in _READABLE_VERSIONS:
            raise ModelFileError(
                f"file version {version!r} is not supported (this code reads versions "
                f"{', '.join(map(str, _READABLE_VERSIONS))}); retrain the model with this "
                "version of gmmkvs_ros"
            )
        metadata = json.loads(str(data["metadata"]), parse_constant=_refuse_constant)
        if not isinstance(metadata, dict):
            raise ModelFileError("metadata entry is not a JSON object")
        params = header["params"]
        if not isinstance(params, dict) or set(params) - set(cls._PARAMS):
            raise ModelFileError("unknown hyperparameters in header")
        if version == 1 and params.get("mode") not in ("state", "time"):
            raise ModelFileError(f"version-1 file with mode {params.get('mode')!r}")
        model = cls(**params)
        model._validate_params()
        d = header["n_features_in_"]
        k = header["n_components_"]
        if not (_is_int(d) and d >= 1 and _is_int(k) and k >= 1):
            raise ModelFileError("n_features_in_ / n_components_ must be positive integers")
        D = 2 * d if model.mode == "state" else d + 1  # time / phase: [t or s, x]
        expect = {"weights": (k,), "means": (k, D), "covariances": (k, D, D), "target": (d,)}
        for key, shape in expect.items():
            arr = data[key]
            if arr.dtype.kind != "f" or arr.shape != shape:
                raise ModelFileError(f"entry {key!r} has shape {arr.shape} / dtype {arr.dtype}, expected {shape} float")
            if not np.all(np.isfinite(arr)):
                raise ModelFileError(f"entry {key!r} contains NaN or inf")
        cov = data["covariances"]
        scale = np.abs(cov).max(axis=(1, 2), keepdims=True)  # rounding is relative to it
        if np.any(np.abs(cov - np.swapaxes(cov, 1, 2)) > 1e-9 * scale):
            raise ModelFileError("entry 'covariances' holds non-symmetric matrices")
        w = data["weights"]
        if np.any(w <= 0) or abs(w.sum() - 1.0) > 1e-6:
            raise ModelFileError("weights must be positive and sum to 1")
        model.n_components_ = int(k)
        model.n_features_in_ = int(d)
        model.weights_ = data["weights"].astype(float)
        model.means_ = data["means"].astype(float)
        model.covariances_ = data["covariances"].astype(float)
        model.target_ = data["target"].astype(float)
        model.duration_ = float(header["duration_"])
        model.converged_ = bool(header["converged_"])
        model.n_samples_ = int(header["n_samples_"])
        model.n_demonstrations_ = int(header["n_demonstrations_"])
        sel = header.get("selection")
        model.selection_ = None if sel is None else KSelection.from_dict(sel)
        st = header.get("stabilizer")
        model.stabilizer_ = None
        if st is not None:
            if "stabilizer_P" not in data or data["stabilizer_P"].shape != (d, d) \
                    or data["stabilizer_P"].dtype.kind != "f":
                raise ModelFileError("stabilizer_P missing or of wrong shape")
            try:
                model.stabilizer_ = Stabilizer(
                    target=model.target_, P=data["stabilizer_P"].astype(float),
                    gamma=float(st["gamma"]), kappa=float(st["kappa"]),
                    logp_in=float(st["logp_in"]), logp_out=float(st["logp_out"]),
                    r_target=float(st["r_target"]))
            except StabilityError as err:
                raise ModelFileError(str(err)) from err
        elif model.mode == "state" and model.stabilize:
            raise ModelFileError("stabilize=True but the file holds no stabiliser")
        try:
            model._build()
        except GMRError as err:
            raise ModelFileError(str(err)) from err
        model.metadata_ = metadata
        return model
