"""Choice of the number of Gaussian components: the paper's KVS criterion, elbow and BIC.

The paper (eq. 7, Algorithm 1) scores every k-means clustering with k = 1..k_max by

    S_MP(k) = sum_i exp(SSE_i / theta) + exp(max_i SSE_i / theta)

where SSE_i is the within-cluster sum of squared distances of cluster i, and picks
K_op at "the maximum difference between adjacent slopes" of the S_MP line chart.
``exp`` overflows float64 once SSE_i / theta > 709, so everything here is evaluated in
the log domain (``logsumexp``); a literal evaluation is kept (:func:`smp_literal`) so
tests can show both choose the same k wherever the literal one is finite.

The paper gives neither theta nor the data scaling; both are explicit parameters here
(see docs/kselect.md for the rule, the reasons and a sensitivity study).
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import warnings
from typing import Any, Sequence

import numpy as np
from scipy.special import logsumexp
from sklearn.cluster import KMeans, kmeans_plusplus
from sklearn.exceptions import ConvergenceWarning
from sklearn.utils import check_random_state
from threadpoolctl import threadpool_limits

from gmmkvs_ros.learning.mixture import BatchedGaussianMixture
from gmmkvs_ros.learning.params import K_METHODS, SELECT_K_CONSTRAINTS, validate_params
from gmmkvs_ros.errors import LearningError

__all__ = [
    "KSelection",
    "SelectionInputError",
    "select_k",
    "smp_literal",
    "smp_log",
    "kvs_choose",
    "slope_rule",
    "slope_rule_log",
    "standardize",
    "METHODS",
    "RULES",
    "SCALES",
    "DEFAULT_THETA_DIVISOR",
]

METHODS = K_METHODS
RULES = SELECT_K_CONSTRAINTS["rule"][0].options
SCALES = SELECT_K_CONSTRAINTS["scale"][0].options
#: theta = SSE(k=1) / DEFAULT_THETA_DIVISOR when theta="auto" (see docs/kselect.md).
DEFAULT_THETA_DIVISOR = 10.0


class SelectionInputError(LearningError, ValueError):
    """Bad input to :func:`select_k`; the message names the problem and the fix."""


@dataclasses.dataclass(frozen=True)
class KSelection:
    """Result of :func:`select_k`.

    Attributes
    ----------
    k : int
        The chosen number of components.
    ks : ndarray of int, shape (K,)
        Candidate values 1..k_max.
    scores : ndarray, shape (K,)
        The criterion curve: S_MP (kvs; ``inf`` where it overflows float64, use
        ``log_scores``), total SSE (elbow) or BIC (bic).
    sse_total : ndarray, shape (K,)
        Total k-means SSE for each k, in the scaled space the clustering ran in. For bic:
        of each fitted mixture's hard partition (every row to its most probable
        component), about the centroids of that partition.
    sse_per_cluster : tuple of K ndarrays, shapes (1,), (2,), ..., (k_max,)
        SSE_i of every cluster for each k.
    method : str
        "kvs", "elbow" or "bic".
    theta : float or None
        The resolved theta (kvs only).
    rule : str or None
        "min" or "slope" for kvs, "slope" for elbow, None for bic.
    scale : str
        How columns were scaled before clustering ("standard" or "none").
    log_scores : ndarray, shape (K,) or None
        log S_MP for kvs (always finite), None otherwise.
    centers : ndarray, shape (k, p)
        k-means centres of the chosen clustering, in the units of X (bic: the means of
        the chosen mixture).
    labels : ndarray of int, shape (n,)
        k-means labels of the chosen clustering (bic: the chosen mixture's hard
        partition); not part of :meth:`to_dict`.
    """

    k: int
    ks: np.ndarray
    scores: np.ndarray
    sse_total: np.ndarray
    sse_per_cluster: tuple
    method: str
    theta: float | None
    rule: str | None
    scale: str
    log_scores: np.ndarray | None = None
    centers: np.ndarray | None = dataclasses.field(default=None, repr=False)
    labels: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (non-finite scores become ``None``)."""

        def flist(a):
            return [float(v) if math.isfinite(v) else None for v in np.asarray(a, float)]

        return {
            "k": int(self.k),
            "ks": [int(v) for v in self.ks],
            "scores": flist(self.scores),
            "log_scores": None if self.log_scores is None else flist(self.log_scores),
            "sse_total": flist(self.sse_total),
            "sse_per_cluster": [flist(s) for s in self.sse_per_cluster],
            "method": self.method,
            "theta": None if self.theta is None else float(self.theta),
            "rule": self.rule,
            "scale": self.scale,
            "centers": None if self.centers is None else np.asarray(self.centers).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "KSelection":
        """Inverse of :meth:`to_dict` (labels are not restored)."""
        log_scores = None if d.get("log_scores") is None else np.asarray(d["log_scores"], float)

        def arr(v):
            return np.asarray([np.inf if x is None else x for x in v], float)

        if d["method"] == "kvs" and log_scores is not None:
            with np.errstate(over="ignore"):
                scores = np.exp(log_scores)
        else:
            scores = arr(d["scores"])
        return cls(
            k=int(d["k"]),
            ks=np.asarray(d["ks"], int),
            scores=scores,
            sse_total=arr(d["sse_total"]),
            sse_per_cluster=tuple(arr(s) for s in d["sse_per_cluster"]),
            method=str(d["method"]),
            theta=None if d.get("theta") is None else float(d["theta"]),
            rule=d.get("rule"),
            scale=str(d.get("scale", "standard")),
            log_scores=log_scores,
            centers=None if d.get("centers") is None else np.asarray(d["centers"], float),
        )


# --------------------------------------------------------------------------- criteria


def smp_literal(sse_per_cluster: np.ndarray, theta: float) -> float:
    """S_MP exactly as eq. 7 writes it (overflows to ``inf`` for SSE_i/theta > 709).

    Parameters
    ----------
    sse_per_cluster : ndarray, shape (k,)
    theta : float

    Returns
    -------
    float
    """
    s = np.asarray(sse_per_cluster, float)
    with np.errstate(over="ignore"):
        return float(np.sum(np.exp(s / theta)) + np.exp(np.max(s) / theta))


def smp_log(sse_per_cluster: np.ndarray, theta: float) -> float:
    """log S_MP evaluated with logsumexp: finite for any finite SSE and theta > 0.

    Parameters
    ----------
    sse_per_cluster : ndarray, shape (k,)
    theta : float

    Returns
    -------
    float
    """
    a = np.asarray(sse_per_cluster, float) / theta
    return float(logsumexp(np.append(a, a.max())))


def slope_rule(curve: np.ndarray) -> int:
    """Index of the maximum difference between adjacent slopes (Algorithm 1, line 10).

    With unit spacing the slope of segment j is ``curve[j+1] - curve[j]``; the
    difference between the slopes meeting at point j (1 <= j <= K-2) is
    ``curve[j+1] - 2 curve[j] + curve[j-1]``. The first maximum wins ties.

    Parameters
    ----------
    curve : ndarray, shape (K,), K >= 3, finite

    Returns
    -------
    int
        Index into ``curve`` (so k = index + 1 when the curve starts at k = 1).
    """
    c = np.asarray(curve, float)
    second = c[2:] - 2.0 * c[1:-1] + c[:-2]
    return int(np.argmax(second)) + 1


def slope_rule_log(log_curve: np.ndarray) -> int:
    """:func:`slope_rule` of ``exp(log_curve)`` without overflow.

    The curve is divided by ``exp(max(log_curve))`` first; a positive factor does not
    move the argmax, so the result equals the literal one wherever that is finite.
    """
    lc = np.asarray(log_curve, float)
    return slope_rule(np.exp(lc - lc.max()))


def kvs_choose(sse_per_cluster: Sequence[np.ndarray], theta: float, rule: str = "min") -> tuple[int, np.ndarray]:
    """K_op from the per-cluster SSEs of the clusterings k = 1..K.

    The clusterings do not depend on theta or the rule, so a sensitivity study can
    cluster once and call this for every theta.

    Parameters
    ----------
    sse_per_cluster : sequence of K arrays, shapes (1,), ..., (K,)
    theta : float > 0
    rule : {"min", "slope"}

    Returns
    -------
    k : int
    log_scores : ndarray, shape (K,)
        log S_MP(k).
    """
    log_scores = np.array([smp_log(s, theta) for s in sse_per_cluster])
    idx = int(np.argmin(log_scores)) if rule == "min" else slope_rule_log(log_scores)
    return idx + 1, log_scores


# --------------------------------------------------------------------------- helpers


def standardize(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column z-score; constant columns keep unit scale.

    Returns
    -------
    Xs : ndarray, shape (n, p)
    mean : ndarray, shape (p,)
    scale : ndarray, shape (p,)
    """
    mean = X.mean(axis=0)
    std = X.std(axis=0)
    std = np.where(std > 1e-12 * max(1.0, float(np.abs(mean).max(initial=0.0))), std, 1.0)
    return (X - mean) / std, mean, std


def _validate_X(X: Any, k_max: Any) -> tuple[np.ndarray, int]:
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as err:
        raise SelectionInputError(
            f"X must be a numeric (n_samples, n_features) array, could not convert: {err}"
        ) from err
    if X.ndim != 2:
        raise SelectionInputError(
            f"X must be 2-D (n_samples, n_features), got shape {X.shape}; "
            "reshape a single feature with X.reshape(-1, 1)"
        )
    if X.shape[0] < 2:
        raise SelectionInputError(
            f"X has {X.shape[0]} row(s); k selection needs at least 2 samples, pass more data"
        )
    if X.shape[1] < 1:
        raise SelectionInputError("X has no columns; pass at least one feature")
    if not np.all(np.isfinite(X)):
        bad = int(np.count_nonzero(~np.isfinite(X).all(axis=1)))
        raise SelectionInputError(
            f"X contains NaN or inf in {bad} row(s); remove or interpolate them first"
        )
    k_max = int(k_max)  # an integer in range: select_k checked it against the table
    n_distinct = np.unique(X, axis=0).shape[0]
    if k_max > n_distinct:
        raise SelectionInputError(
            f"k_max={k_max} exceeds the {n_distinct} distinct points in X; "
            f"lower k_max to at most {n_distinct} or provide more distinct data"
        )
    return X, k_max


def _cluster_sse(Xs: np.ndarray, labels: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """SSE_i of every cluster, shape (k,): squared distances of its rows to its centre."""
    diff = Xs - centers[labels]
    return np.bincount(labels, weights=np.einsum("ij,ij->i", diff, diff),
                       minlength=centers.shape[0])


def _kmeans_path(Xs: np.ndarray, k_max: int, random_state, n_init: int, max_iter: int):
    """k-means for k = 1..k_max; returns per-k SSE_i arrays, centres and labels.

    Speed-up over ``KMeans(k, n_init=10)`` per k: each of the ``n_init`` restarts is
    seeded once with greedy k-means++ for k_max centres (``sklearn.cluster.
    kmeans_plusplus``), and the first k of those centres seed the run for k. A
    k-means++ sequence is built one centre at a time, so its prefix of length k is
    itself a k-means++ seeding; this replaces k_max * n_init seedings by n_init.
    Lloyd iterations are sklearn's (``KMeans(init=callable, n_init=n_init)``, which
    keeps the restart of lowest inertia).
    """
    rs = check_random_state(random_state)
    seeds = rs.randint(np.iinfo(np.int32).max, size=n_init)
    n_trials = 2 + int(np.log(k_max))
    inits = [kmeans_plusplus(Xs, k_max, random_state=int(sd), n_local_trials=n_trials)[0]
             for sd in seeds]
    # KMeans.fit centres X on its mean before calling a callable init (and shifts an
    # array init the same way itself): hand out centres in those coordinates.
    x_mean = Xs.mean(axis=0)
    inits = [c - x_mean for c in inits]
    sse, centers, labels = [], [], []
    for k in range(1, k_max + 1):
        # sklearn calls a callable init once per restart: hand out restart r's prefix.
        # One fit per k (with n_init restarts inside) instead of n_init fits saves
        # sklearn's per-fit validation, which costs as much as Lloyd here.
        order = iter(range(n_init))

        def init(X, n_clusters, random_state, _order=order, _k=k):
            # a copy: sklearn's Lloyd loop writes into the centre array it is given
            return inits[next(_order)][:_k].copy()

        best = KMeans(n_clusters=k, init=init, n_init=n_init if k > 1 else 1,
                      max_iter=max_iter, random_state=int(seeds[0]), algorithm="lloyd")
        with warnings.catch_warnings():
            # Duplicate points can leave fewer distinct clusters than k: still a valid SSE.
            warnings.simplefilter("ignore", ConvergenceWarning)
            best.fit(Xs)
        lab = best.labels_
        sse.append(_cluster_sse(Xs, lab, best.cluster_centers_))
        centers.append(best.cluster_centers_)
        labels.append(lab)
    return sse, centers, labels


# --------------------------------------------------------------------------- API


def select_k(
    X: Any,
    k_max: int = 15,
    method: str = "kvs",
    theta: float | str = "auto",
    random_state: int | None = 0,
    *,
    rule: str = "min",
    scale: str = "standard",
    theta_divisor: float = DEFAULT_THETA_DIVISOR,
    n_init: int = 3,
    max_iter: int = 300,
    reg_covar: float = 1e-6,
    max_threads: int | None = 1,
) -> KSelection:
    """Choose the number of mixture components for the rows of X.

    Parameters
    ----------
    X : array_like, shape (n, p)
        Data the mixture will be fitted to (e.g. [x, xdot] in state mode).
    k_max : int
        Candidates are k = 1..k_max; must not exceed the number of distinct rows.
    method : {"kvs", "elbow", "bic"}
        "kvs": the paper's S_MP criterion; "elbow": the slope rule on total SSE;
        "bic": minimum BIC of a full-covariance Gaussian mixture, each k fitted as
        scikit-learn's ``GaussianMixture(k, random_state=random_state)`` fits it
        (:func:`_bic_path`), so the same k as that plain loop.
    theta : "auto" or float > 0
        KVS scaling weight. "auto" = SSE(k=1) / ``theta_divisor`` (in the scaled
        space), which is invariant to the units of X and to the number of points.
    random_state : int or None
        Seed of k-means / EM.
    rule : {"min", "slope"}
        How K_op is read off the S_MP curve (kvs only): "min" = argmin S_MP (the
        default, see docs/kselect.md); "slope" = the literal Algorithm 1 line 10
        (maximum difference between adjacent slopes).
    scale : {"standard", "none"}
        "standard": z-score every column before clustering (the paper does not say;
        this makes positions and velocities comparable); "none": raw units.
    theta_divisor : float > 0
        Used by theta="auto".
    n_init : int >= 1
        (kvs, elbow) k-means restarts per k, each seeded by a prefix of one greedy k-means++
        sequence (see ``_kmeans_path``). The naive loop uses KMeans(n_init=10) per k;
        3 chooses the same k in bench/kselect_speed.py and test_kselect.py.
    max_iter : int
        k-means iteration cap (kvs, elbow; the BIC mixtures use scikit-learn's EM default,
        :data:`BIC_EM_MAX_ITER`).
    reg_covar : float
        Covariance regularisation of the BIC mixtures.
    max_threads : int or None
        OpenMP/BLAS threads while clustering (None: library default). One thread is
        the default because k-means on a few thousand points is dominated by thread
        start-up and, on a loaded 2-core machine, 10-40x slower with more threads.

    Returns
    -------
    KSelection

    Raises
    ------
    SelectionInputError
        For bad X, k_max, theta, method, rule or scale (a ValueError subclass).
    """
    validate_params(SELECT_K_CONSTRAINTS, {
        "method": method, "rule": rule, "scale": scale, "k_max": k_max, "theta": theta,
        "n_init": n_init, "theta_divisor": theta_divisor, "random_state": random_state,
        "max_iter": max_iter, "reg_covar": reg_covar}, SelectionInputError)
    X, k_max = _validate_X(X, k_max)
    theta = theta if theta == "auto" else float(theta)
    uses_slope = method == "elbow" or (method == "kvs" and rule == "slope")
    if uses_slope and k_max < 3:
        raise SelectionInputError(
            f"the slope rule needs k_max >= 3 (two adjacent slopes), got k_max={k_max}; "
            "raise k_max or use rule='min'"
        )

    if scale == "standard":
        Xs, mean, std = standardize(X)
    else:
        Xs, mean, std = X, np.zeros(X.shape[1]), np.ones(X.shape[1])

    with limit_threads(max_threads):
        return _select(X, Xs, mean, std, k_max, method, theta, random_state, rule, scale,
                       theta_divisor, int(n_init), max_iter, reg_covar)


def limit_threads(max_threads: int | None):
    """Context manager capping OpenMP/BLAS threads (no-op for None)."""
    if max_threads is None:
        return contextlib.nullcontext()
    return threadpool_limits(limits=int(max_threads))


def _select(X, Xs, mean, std, k_max, method, theta, random_state, rule, scale,
            theta_divisor, n_init, max_iter, reg_covar) -> KSelection:
    if method == "bic":
        sse, centers, labels, bic = _bic_path(Xs, k_max, random_state, reg_covar)
    else:
        sse, centers, labels = _kmeans_path(Xs, k_max, random_state, n_init, max_iter)
    sse_total = np.array([s.sum() for s in sse])
    ks = np.arange(1, k_max + 1)
    theta_used: float | None = None
    log_scores = None

    if method == "kvs":
        if theta == "auto":
            theta_used = float(sse_total[0] / theta_divisor)
            if theta_used <= 0.0:  # every row identical after scaling: nothing to cluster
                theta_used = 1.0
        else:
            theta_used = float(theta)
        k_op, log_scores = kvs_choose(sse, theta_used, rule)
        with np.errstate(over="ignore"):
            scores = np.exp(log_scores)
        idx = k_op - 1
        used_rule: str | None = rule
    elif method == "elbow":
        scores = sse_total.copy()
        idx = slope_rule(scores)
        used_rule = "slope"
    else:
        scores = bic
        idx = int(np.argmin(scores))
        used_rule = None

    return KSelection(
        k=int(ks[idx]),
        ks=ks,
        scores=scores,
        sse_total=sse_total,
        sse_per_cluster=tuple(sse),
        method=method,
        theta=theta_used,
        rule=used_rule,
        scale=scale,
        log_scores=log_scores,
        centers=centers[idx] * std + mean,
        labels=labels[idx],
    )


#: EM iteration cap of the BIC mixtures: scikit-learn's default, as in the naive loop.
BIC_EM_MAX_ITER = 100


def _bic_path(Xs: np.ndarray, k_max: int, random_state, reg_covar: float):
    """BIC of a full-covariance mixture for k = 1..k_max; per-k SSE, centres, labels, BIC.

    Each k is fitted exactly as ``GaussianMixture(k, covariance_type="full",
    reg_covar=reg_covar, random_state=random_state).fit(Xs)`` fits it (scikit-learn's
    own initialisation: one ``KMeans(k, n_init=1)``, then EM to its default ``tol`` and
    ``max_iter``), so the BIC curve, and the chosen k, are the plain scikit-learn loop's.
    Only the E/M kernels differ (:class:`~gmmkvs_ros.learning.mixture.
    BatchedGaussianMixture`, equal to rounding): that is where the loop spends its time.
    test_bic_search.py compares the curves with the plain loop's.
    """
    sse, centers, labels, bic = [], [], [], np.empty(k_max)
    for k in range(1, k_max + 1):
        gm = BatchedGaussianMixture(n_components=k, covariance_type="full",
                                    reg_covar=reg_covar, random_state=random_state,
                                    max_iter=BIC_EM_MAX_ITER)
        with warnings.catch_warnings():
            # the plain loop's result is what is asked for, converged or not
            warnings.simplefilter("ignore", ConvergenceWarning)
            try:
                lab = gm.fit_predict(Xs)
            except ValueError as err:
                raise SelectionInputError(
                    f"BIC: EM failed with k={k}: {err}; lower k_max or increase reg_covar"
                ) from err
        bic[k - 1] = gm.bic(Xs)
        counts = np.maximum(np.bincount(lab, minlength=k), 1)
        centroids = np.stack([np.bincount(lab, weights=col, minlength=k) for col in Xs.T], 1)
        sse.append(_cluster_sse(Xs, lab, centroids / counts[:, None]))
        centers.append(gm.means_)
        labels.append(lab)
    return sse, centers, labels, bic
