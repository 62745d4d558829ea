"""EM of full-covariance Gaussian mixtures from a k-means clustering (the paper's initialisation).

Every mixture of the package (the model's, and each candidate of the BIC search in
:mod:`gmmkvs_ros.learning.kselect`) is fitted by scikit-learn's EM: its
``GaussianMixture`` driver does the initialisation checks, the E/M iteration, the
convergence test on the mean log-likelihood (``tol``), ``max_iter``, the warnings, the
final E-step, ``score`` and ``bic``. :class:`BatchedGaussianMixture` replaces only the two
full-covariance kernels that driver calls (``_estimate_log_prob`` and ``_m_step``, the
extension points ``BaseMixture`` declares abstract, plus ``_estimate_log_prob_resp``).

Why hand-written kernels: scikit-learn's full-covariance E- and M-steps loop over the k
components in Python, each with its own pass over the n rows (a product, a square and a
row sum for every Mahalanobis column; a weighted scatter, a Cholesky factor and a
triangular solve for every covariance). For the few features here (d <= 8) the quadratic
form of a component is linear in the quadratic features
phi(x) = [x_i x_j (i <= j), x_i, 1] of the rows, so one matrix product gives every
component's Mahalanobis distance (E-step) and one gives every component's zeroth, first
and second moments (M-step). Measured by bench/kselect_speed.py; equal to scikit-learn's
kernels to ~1e-12 relative on the BIC values and with the same number of EM iterations
(test_mixture.py compares them on random mixtures, curves and degenerate data).
"""
from __future__ import annotations

import functools
import math
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from gmmkvs_ros.learning.errors import ModelInputError

__all__ = ["BatchedGaussianMixture", "fit_em", "initialised_mixture", "kmeans_init_params"]

#: The batched kernels are used up to this many features; above it the number of quadratic
#: features (d (d + 1) / 2) outgrows the saving and scikit-learn's own kernels run.
MAX_BATCHED_FEATURES = 8

_CHOLESKY_FAILED = (
    "Fitting the mixture model failed because some components have ill-defined empirical "
    "covariance (for instance caused by singleton or collapsed samples). Try to decrease "
    "the number of components, increase reg_covar, or scale the input data."
)


def _xp(xp) -> dict:
    """The array-namespace argument for scikit-learn's own kernels: its releases before 1.6
    (Ubuntu 24.04's python3-sklearn is 1.4) take none."""
    return {} if xp is None else {"xp": xp}


@functools.lru_cache(maxsize=None)
def _upper_triangle(d: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(d)


def _quadratic_features(X: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Rows phi(x - center) as columns: shape (d (d + 1) / 2 + d + 1, n).

    Order: the products (x_i x_j, i <= j, in ``np.triu_indices`` order), the d coordinates,
    then a row of ones. Centering on the data mean keeps the moments small, so the
    second moment minus the outer product of the mean (M-step) and the expanded quadratic
    form (E-step) lose no more than ~|x - center|^2 * eps to cancellation.
    """
    d = X.shape[1]
    iu, ju = _upper_triangle(d)
    XT = (X - center).T
    phi = np.empty((iu.size + d + 1, X.shape[0]))
    np.multiply(XT[iu], XT[ju], out=phi[: iu.size])
    phi[iu.size: iu.size + d] = XT
    phi[-1] = 1.0
    return phi


class BatchedGaussianMixture(GaussianMixture):
    """``GaussianMixture`` (full covariance) whose E- and M-step kernels are batched.

    Same parameters, attributes and results as scikit-learn's class (to rounding, see the
    module docstring); only the two kernels are computed over all components at once.
    Falls back to scikit-learn's kernels for other covariance types, non-float64 data or
    more than :data:`MAX_BATCHED_FEATURES` features.
    """

    _features = None  # (X, center, phi) of the data being fitted, only while fit runs

    def fit_predict(self, X, y=None):
        # scikit-learn validates X once and passes that same array, unchanged, to every E-
        # and M-step of the fit: its features are computed once, and dropped afterwards.
        self._features = ()
        try:
            return super().fit_predict(X, y)
        finally:
            self._features = None

    def _batched(self, X) -> bool:
        return (self.covariance_type == "full" and X.dtype == np.float64
                and X.shape[1] <= MAX_BATCHED_FEATURES)

    def _center_and_features(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cached = self._features
        if cached and cached[0] is X:
            return cached[1], cached[2]
        center = X.mean(axis=0)
        phi = _quadratic_features(X, center)
        if cached is not None:  # inside fit_predict
            self._features = (X, center, phi)
        return center, phi

    def _log_prob_by_component(self, X: np.ndarray) -> np.ndarray:
        """log N(x | mu_j, Sigma_j), shape (k, n): one product W @ phi for every component."""
        d = X.shape[1]
        center, phi = self._center_and_features(X)
        iu, ju = _upper_triangle(d)
        chol = self.precisions_cholesky_                      # (k, d, d), precision = L L^T
        k = chol.shape[0]
        prec = chol @ np.swapaxes(chol, 1, 2)
        mu = self.means_ - center
        b = np.einsum("kij,kj->ki", prec, mu)                 # precision @ mu
        c = np.einsum("ki,ki->k", b, mu)                      # mu^T precision mu
        log_det = np.log(chol.reshape(k, d * d)[:, :: d + 1]).sum(axis=1)
        # -0.5 (x - mu)^T P (x - mu) = -0.5 x^T P x + (P mu)^T x - 0.5 mu^T P mu; the
        # off-diagonal products appear twice in x^T P x.
        quad = prec[:, iu, ju] * np.where(iu == ju, -0.5, -1.0)
        const = -0.5 * c + log_det - 0.5 * d * math.log(2.0 * math.pi)
        W = np.hstack([quad, b, const[:, None]])
        return W @ phi

    def _estimate_log_prob(self, X, xp=None):
        if not self._batched(X):
            return super()._estimate_log_prob(X, **_xp(xp))
        return self._log_prob_by_component(X).T

    def _estimate_log_prob_resp(self, X, xp=None):
        if not self._batched(X):
            return super()._estimate_log_prob_resp(X, **_xp(xp))
        # (k, n) layout: the log-sum-exp over components reduces along the first axis,
        # which numpy does as whole-row operations.
        w = self._log_prob_by_component(X)
        w += np.log(self.weights_)[:, None]
        top = w.max(axis=0)
        w -= top
        with np.errstate(under="ignore"):
            log_sum = np.log(np.exp(w).sum(axis=0))
        w -= log_sum
        return log_sum + top, w.T

    def _m_step(self, X, log_resp, xp=None):
        if not self._batched(X):
            return super()._m_step(X, log_resp, **_xp(xp))
        nk, self.means_, self.covariances_, self.precisions_cholesky_ = self._moments(
            X, np.exp(np.asarray(log_resp).T))
        self.weights_ = nk / nk.sum()

    def _initialize(self, X, resp, xp=None):
        # Without given initial parameters scikit-learn's initialisation is one M-step from
        # the initial responsibilities (k-means labels by default), weights nk / n.
        given = (self.weights_init, self.means_init, self.precisions_init)
        if resp is None or not self._batched(X) or any(g is not None for g in given):
            return super()._initialize(X, resp, **_xp(xp))
        nk, self.means_, self.covariances_, self.precisions_cholesky_ = self._moments(
            X, np.asarray(resp, dtype=np.float64).T)
        self.weights_ = nk / X.shape[0]

    def _moments(self, X: np.ndarray, resp: np.ndarray):
        """scikit-learn's full-covariance parameter estimate from responsibilities (k, n).

        Returns nk (k,), means (k, d), covariances (k, d, d) and the upper-triangular
        precision Cholesky factors (L^-1)^T (k, d, d) as scikit-learn stores them.
        """
        d = X.shape[1]
        center, phi = self._center_and_features(X)
        iu, ju = _upper_triangle(d)
        moments = resp @ phi.T                                # (k, m): [sum r x x^T, sum r x, sum r]
        k = moments.shape[0]
        r_sum, s1 = moments[:, -1], moments[:, iu.size: iu.size + d]
        nk = r_sum + 10 * np.finfo(np.float64).eps           # as scikit-learn: never 0
        # scikit-learn's mean sum(r x) / nk and scatter sum(r (x - mean)(x - mean)^T) / nk,
        # from the moments about the center (exact also for an empty component: mean 0)
        means = (s1 + r_sum[:, None] * center) / nk[:, None]
        mu = means - center
        cov = np.empty((k, d, d))
        cov[:, iu, ju] = moments[:, : iu.size]
        cov[:, ju, iu] = cov[:, iu, ju]
        cross = mu[:, :, None] * s1[:, None, :]
        cov -= cross + np.swapaxes(cross, 1, 2)
        cov += r_sum[:, None, None] * mu[:, :, None] * mu[:, None, :]
        cov /= nk[:, None, None]
        cov.reshape(k, d * d)[:, :: d + 1] += self.reg_covar
        try:
            chol = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise ValueError(_CHOLESKY_FAILED) from None
        return nk, means, cov, np.ascontiguousarray(np.swapaxes(np.linalg.inv(chol), 1, 2))


def kmeans_init_params(
    Xs: np.ndarray, labels: np.ndarray, centers: np.ndarray, reg_covar: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GMM initial parameters from a k-means clustering (the paper's initialisation).

    Returns
    -------
    weights : ndarray, shape (k,)
        Cluster fractions.
    means : ndarray, shape (k, p)
        Centroids.
    precisions : ndarray, shape (k, p, p)
        Inverses of the per-cluster covariances (+ reg_covar I).
    """
    k, p = centers.shape
    counts = np.bincount(labels, minlength=k).astype(float)
    weights = np.maximum(counts, 1.0)
    weights /= weights.sum()
    precisions = np.empty((k, p, p))
    fallback = np.cov(Xs, rowvar=False).reshape(p, p) if Xs.shape[0] > 1 else np.eye(p)
    for j in range(k):
        pts = Xs[labels == j]
        if pts.shape[0] > p:
            diff = pts - centers[j]
            cov = diff.T @ diff / pts.shape[0]
        else:  # too few points for a covariance: borrow the global one, shrunk
            cov = fallback / max(k, 1)
        precisions[j] = _spd_inverse(cov, reg_covar)
    return weights, centers.copy(), precisions


def _spd_inverse(cov: np.ndarray, reg_covar: float) -> np.ndarray:
    """Inverse of ``cov + reg_covar I`` that is symmetric positive-definite by construction.

    ``np.linalg.inv`` of a nearly singular covariance (noise-free demonstrations lie on a
    curve, so a cluster's covariance is almost rank one) returns a matrix that is neither
    exactly symmetric nor positive-definite in floating point, and scikit-learn refuses it
    as ``precisions_init``. The eigen-decomposition with eigenvalues floored at
    ``reg_covar`` is the same inverse wherever ``inv`` is well conditioned.
    """
    sym = 0.5 * (cov + cov.T)
    evals, evecs = np.linalg.eigh(sym)
    evals = np.maximum(evals, 0.0) + max(reg_covar, np.finfo(float).tiny)
    prec = (evecs / evals) @ evecs.T
    return 0.5 * (prec + prec.T)


def initialised_mixture(weights: np.ndarray, means: np.ndarray, precisions: np.ndarray,
                        reg_covar: float, random_state, max_iter: int) -> BatchedGaussianMixture:
    """An unfitted full-covariance mixture whose EM starts at the given parameters.

    ``init_params="random_from_data"``: scikit-learn computes initial responsibilities
    before it applies ``weights_init`` / ``means_init`` / ``precisions_init``, and with all
    three given it discards them. Its default ("kmeans") runs one full k-means per fit for
    nothing; "random_from_data" only draws k row indices. The EM run is the same either
    way (test_bic_search.py).
    """
    return BatchedGaussianMixture(
        n_components=means.shape[0], covariance_type="full", reg_covar=reg_covar,
        weights_init=weights, means_init=means, precisions_init=precisions,
        random_state=random_state, max_iter=max_iter, init_params="random_from_data",
    )


def fit_em(Zs: np.ndarray, labels: np.ndarray, centers: np.ndarray, reg_covar: float,
           random_state, max_iter: int) -> tuple[GaussianMixture, bool]:
    """Full-covariance EM started from a clustering of the (scaled) rows.

    Centroids become the means, per-cluster covariances (+ reg_covar) the precisions
    and cluster fractions the weights (:func:`kmeans_init_params`).

    Parameters
    ----------
    Zs : ndarray, shape (n, p)
    labels : ndarray of int, shape (n,)
    centers : ndarray, shape (k, p)
    reg_covar : float
    random_state : int or None
    max_iter : int

    Returns
    -------
    gm : GaussianMixture
        Fitted.
    converged : bool
        EM converged within max_iter (no ConvergenceWarning).

    Raises
    ------
    ModelInputError
        scikit-learn refused the fit (e.g. a covariance that is not positive definite).
    """
    k = centers.shape[0]
    gm = initialised_mixture(*kmeans_init_params(Zs, labels, centers, reg_covar),
                             reg_covar, random_state, max_iter)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        try:
            gm.fit(Zs)
        except ValueError as err:
            raise ModelInputError(
                f"EM failed with k={k}: {err}; lower k_max / n_components or increase "
                "reg_covar"
            ) from err
    converged = bool(gm.converged_) and not any(
        issubclass(c.category, ConvergenceWarning) for c in caught)
    return gm, converged
