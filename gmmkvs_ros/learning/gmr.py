"""Gaussian Mixture Regression with everything a query needs precomputed once.

For a mixture over z = [z_in, z_out] with components (w_j, mu_j, Sigma_j), GMR is the
conditional mean

    E[z_out | z_in = x] = sum_j h_j(x) (A_j x + b_j),
    A_j = Sigma_j[out, in] Sigma_j[in, in]^-1,   b_j = mu_j[out] - A_j mu_j[in],
    h_j(x) ∝ w_j N(x; mu_j[in], Sigma_j[in, in]).

``GMR`` factors Sigma_j[in, in] = L_j L_j^T once and keeps U_j = L_j^-1, so the
Mahalanobis distance of a query is |U_j x - U_j mu_j|^2: one stacked matrix-vector
product per query, no solves. :meth:`GMR.predict` is the reference (batch) form;
:meth:`GMR.predict_one` saves numpy's batch overhead for one point, and
:mod:`gmmkvs_ros.learning.rollout` generates straight-line source from ``U``, ``Umu``,
``A``, ``b`` and ``log_norm`` for rollouts of small mixtures.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy.linalg import solve_triangular
from gmmkvs_ros.errors import LearningError

__all__ = ["GMR", "GMRError"]

_LOG_2PI = math.log(2.0 * math.pi)


class GMRError(LearningError, ValueError):
    """A mixture that cannot be conditioned (bad shapes, not positive definite)."""


class GMR:
    """Conditional mean of a full-covariance Gaussian mixture.

    Parameters
    ----------
    weights : ndarray, shape (k,)
    means : ndarray, shape (k, D)
    covariances : ndarray, shape (k, D, D)
    in_idx, out_idx : sequence of int
        Columns conditioned on and predicted.

    Attributes
    ----------
    A : ndarray, shape (k, d_out, d_in)
    b : ndarray, shape (k, d_out)
    U : ndarray, shape (k, d_in, d_in)
        Inverse lower Cholesky factors of the input covariances.
    Umu : ndarray, shape (k, d_in)
        U_j mu_j[in].
    log_norm : ndarray, shape (k,)
        log w_j - d_in/2 log 2 pi - log det L_j.
    """

    def __init__(
        self,
        weights: np.ndarray,
        means: np.ndarray,
        covariances: np.ndarray,
        in_idx: Sequence[int],
        out_idx: Sequence[int],
    ) -> None:
        w = np.asarray(weights, float)
        mu = np.asarray(means, float)
        cov = np.asarray(covariances, float)
        if mu.ndim != 2 or cov.shape != (mu.shape[0], mu.shape[1], mu.shape[1]) or w.shape != (mu.shape[0],):
            raise GMRError(
                f"inconsistent mixture shapes: weights {w.shape}, means {mu.shape}, "
                f"covariances {cov.shape}; expected (k,), (k, D), (k, D, D)"
            )
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(cov))):
            raise GMRError("mixture parameters contain NaN or inf; refit the model")
        if np.any(w <= 0):
            raise GMRError("mixture weights must be > 0; refit the model")
        self.in_idx = np.asarray(in_idx, int)
        self.out_idx = np.asarray(out_idx, int)
        k = mu.shape[0]
        di, do = self.in_idx.size, self.out_idx.size
        self.k, self.d_in, self.d_out = k, di, do
        self.A = np.empty((k, do, di))
        self.b = np.empty((k, do))
        self.U = np.empty((k, di, di))
        self.Umu = np.empty((k, di))
        self.log_norm = np.empty(k)
        logw = np.log(w / w.sum())
        eye = np.eye(di)
        for j in range(k):
            s_ii = cov[j][np.ix_(self.in_idx, self.in_idx)]
            s_oi = cov[j][np.ix_(self.out_idx, self.in_idx)]
            try:
                L = np.linalg.cholesky(s_ii)
            except np.linalg.LinAlgError as err:
                raise GMRError(
                    f"component {j}: input covariance is not positive definite; increase "
                    "reg_covar or remove duplicated data"
                ) from err
            U = solve_triangular(L, eye, lower=True)
            self.U[j] = U
            self.Umu[j] = U @ mu[j, self.in_idx]
            # A = S_oi S_ii^-1 = S_oi U^T U
            self.A[j] = (s_oi @ U.T) @ U
            self.b[j] = mu[j, self.out_idx] - self.A[j] @ mu[j, self.in_idx]
            self.log_norm[j] = logw[j] - 0.5 * di * _LOG_2PI - np.log(np.diag(L)).sum()
        # Stacked single-point form: v = M x + off gives [U_j x - U_j mu_j ..., A_j x + b_j ...].
        self._M = np.concatenate([self.U.reshape(k * di, di), self.A.reshape(k * do, di)])
        self._off = np.concatenate([-self.Umu.ravel(), self.b.ravel()])

    # ------------------------------------------------------------------ batch
    def predict(self, X: np.ndarray, return_log_density: bool = False):
        """Conditional mean for many queries.

        Parameters
        ----------
        X : ndarray, shape (m, d_in)
        return_log_density : bool
            Also return log p(x) of the input marginal of the mixture.

        Returns
        -------
        Y : ndarray, shape (m, d_out)
        log_density : ndarray, shape (m,), only if requested
        """
        X = np.asarray(X, float)
        m, k = X.shape[0], self.k
        # One matmul for all components: [U_j x - U_j mu_j]_j and [A_j x + b_j]_j.
        V = X @ self._M.T
        V += self._off
        Z = V[:, : k * self.d_in].reshape(m, k, self.d_in)
        maha = np.einsum("mki,mki->mk", Z, Z)
        logit = self.log_norm - 0.5 * maha
        top = logit.max(axis=1, keepdims=True)
        h = np.exp(logit - top)
        tot = h.sum(axis=1, keepdims=True)
        cond = V[:, k * self.d_in:].reshape(m, k, self.d_out)
        Y = np.einsum("mk,mki->mi", h, cond)
        Y /= tot
        if return_log_density:
            return Y, (top + np.log(tot))[:, 0]
        return Y

    def predict_one(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Conditional mean of one query (numpy path).

        Parameters
        ----------
        x : ndarray, shape (d_in,)

        Returns
        -------
        y : ndarray, shape (d_out,)
        log_density : float
            log p(x) of the input marginal.
        """
        v = self._M @ x + self._off
        kd = self.k * self.d_in
        z = v[:kd]
        maha = (z * z).reshape(self.k, self.d_in).sum(axis=1)
        logit = self.log_norm - 0.5 * maha
        top = logit.max()
        h = np.exp(logit - top)
        tot = h.sum()
        y = h @ v[kd:].reshape(self.k, self.d_out) / tot
        return y, float(top + math.log(tot))
