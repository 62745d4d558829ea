"""The BIC search of select_k runs the same EM as before, without scikit-learn's
discarded k-means initialisation: every EM run and BIC value is unchanged bit for bit.

The data sets include ones where an early stop of the k search would change k
(planted-3: BIC rises twice, then falls by 350; curves-0: rises twice, then falls below
the earlier minimum at k = 7), which is why select_k has none (docs/kselect.md).
"""
import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from gmmkvs_ros.learning import kselect
from gmmkvs_ros.learning.kselect import initialised_mixture, kmeans_init_params, select_k


def _planted(seed):
    """A random full-covariance mixture: 1-6 components in 2-4 dimensions, 400-1200 rows."""
    rng = np.random.default_rng(seed)
    k, d = int(rng.integers(1, 7)), int(rng.integers(2, 5))
    n = int(rng.integers(400, 1201))
    means = rng.normal(scale=rng.uniform(3.0, 8.0), size=(k, d))
    labels = rng.integers(0, k, size=n)
    A = rng.normal(size=(k, d, d)) * rng.uniform(0.3, 1.5, size=(k, 1, 1))
    return means[labels] + np.einsum("nij,nj->ni", A[labels], rng.normal(size=(n, d)))


def _curves(seed):
    """[x, xdot] of noisy spiral demonstrations: BIC keeps falling to large k."""
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(5):
        t = np.linspace(0.0, 4.0, 250)
        r0, ph = rng.uniform(0.5, 1.5), rng.uniform(0, 2 * np.pi)
        x = np.stack([r0 * np.exp(-t) * np.cos(3 * t + ph), r0 * np.exp(-t) * np.sin(3 * t + ph)], 1)
        v = np.gradient(x, t, axis=0)
        rows.append(np.hstack([x, v]) + rng.normal(scale=1e-3, size=(250, 4)))
    return np.concatenate(rows)


def _old_bic(X, k_max, seed):
    """The BIC curve as select_k computed it before: scikit-learn's default init_params."""
    Xs = kselect.standardize(X)[0]
    out = []
    with kselect.limit_threads(1), warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        sse, centers, labels = kselect._kmeans_path(Xs, k_max, seed, 3, 300)
        for lab, c in zip(labels, centers):
            w, m, p = kmeans_init_params(Xs, lab, c, 1e-6)
            gm = GaussianMixture(c.shape[0], covariance_type="full", reg_covar=1e-6, weights_init=w,
                                 means_init=m, precisions_init=p, random_state=seed, max_iter=100)
            out.append(gm.fit(Xs).bic(Xs))
    return np.asarray(out)


@pytest.mark.parametrize("kind,seed", [("planted", 3), ("planted", 13), ("curves", 0)])
def test_bic_curve_and_k_are_unchanged(kind, seed):
    """Skipping the discarded initialisation changes no BIC value, so no chosen k."""
    X = _planted(seed) if kind == "planted" else _curves(seed)
    sel = select_k(X, k_max=10, method="bic", random_state=seed)
    old = _old_bic(X, 10, seed)
    np.testing.assert_array_equal(sel.scores, old)
    assert sel.k == int(np.argmin(old)) + 1


def test_skipping_the_discarded_kmeans_init_leaves_em_unchanged():
    X = kselect.standardize(_planted(5))[0]
    sse, centers, labels = kselect._kmeans_path(X, 6, 0, 3, 300)
    for k in (1, 3, 6):
        w, m, p = kmeans_init_params(X, labels[k - 1], centers[k - 1], 1e-6)
        ours = initialised_mixture(w, m, p, 1e-6, 0, 100).fit(X)
        sk = GaussianMixture(k, covariance_type="full", reg_covar=1e-6, weights_init=w, means_init=m,
                             precisions_init=p, random_state=0, max_iter=100).fit(X)
        assert ours.n_iter_ == sk.n_iter_
        for attr in ("weights_", "means_", "covariances_", "precisions_cholesky_"):
            np.testing.assert_array_equal(getattr(ours, attr), getattr(sk, attr))
