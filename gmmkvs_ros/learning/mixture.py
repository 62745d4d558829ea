"""EM of the model's mixture from a k-means clustering (the paper's initialisation)."""
from __future__ import annotations

import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from gmmkvs_ros.learning.errors import ModelInputError
from gmmkvs_ros.learning.kselect import initialised_mixture, kmeans_init_params

__all__ = ["fit_em"]


def fit_em(Zs: np.ndarray, labels: np.ndarray, centers: np.ndarray, reg_covar: float,
           random_state, max_iter: int) -> tuple[GaussianMixture, bool]:
    """Full-covariance EM started from a clustering of the (scaled) rows.

    Centroids become the means, per-cluster covariances (+ reg_covar) the precisions
    and cluster fractions the weights (:func:`~gmmkvs_ros.learning.kselect.kmeans_init_params`).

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
