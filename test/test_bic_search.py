"""select_k(method="bic") is the plain scikit-learn loop, faster: for every k the mixture is
fitted as ``GaussianMixture(k, covariance_type="full", reg_covar=1e-6,
random_state=seed).fit(Xs)`` fits it (its own k-means initialisation, its EM), with the
batched kernels of learning/mixture.py. Every BIC value equals the plain loop's to
rounding, so the chosen k is the plain loop's.

The data sets include ones where an early stop of the k search would change k
(planted-3: BIC rises twice, then falls; curves-0: rises twice, then falls below the
earlier minimum), which is why select_k has none (docs/kselect.md).
"""
import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from gmmkvs_ros.learning import kselect
from gmmkvs_ros.learning.kselect import SelectionInputError, select_k
from gmmkvs_ros.learning.mixture import BatchedGaussianMixture, initialised_mixture, kmeans_init_params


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


def _plain_loop(X, k_max, seed):
    """The naive loop of bench/kselect_speed.py: scikit-learn's own class and kernels."""
    Xs = kselect.standardize(X)[0]
    with kselect.limit_threads(1), warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return np.array([GaussianMixture(k, covariance_type="full", reg_covar=1e-6,
                                         random_state=seed).fit(Xs).bic(Xs)
                         for k in range(1, k_max + 1)])


CASES = [("planted", 3), ("planted", 13), ("planted", 19), ("curves", 0), ("curves", 3)]


@pytest.mark.parametrize("kind,seed", CASES)
def test_bic_curve_and_k_are_the_plain_loops(kind, seed):
    X = _planted(seed) if kind == "planted" else _curves(seed)
    sel = select_k(X, k_max=10, method="bic", random_state=seed)
    plain = _plain_loop(X, 10, seed)
    np.testing.assert_allclose(sel.scores, plain, rtol=1e-9)
    assert sel.k == int(np.argmin(plain)) + 1
    # the minimum is not a near tie that rounding could flip
    assert np.partition(plain, 1)[1] - plain.min() > 1e-6 * abs(plain.min())


def test_bic_selection_records_the_chosen_mixture():
    """centers are the chosen mixture's means (units of X), labels its hard partition,
    and the SSE fields are of those partitions."""
    X = _planted(3)
    sel = select_k(X, k_max=8, method="bic", random_state=0)
    Xs, mean, std = kselect.standardize(X)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gm = GaussianMixture(sel.k, covariance_type="full", reg_covar=1e-6, random_state=0).fit(Xs)
    np.testing.assert_allclose(sel.centers, gm.means_ * std + mean, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(sel.labels, gm.predict(Xs))
    for k, per_cluster in zip(sel.ks, sel.sse_per_cluster):
        assert per_cluster.shape == (k,)
    lab = sel.labels
    expected = sum(((Xs[lab == j] - Xs[lab == j].mean(0)) ** 2).sum() for j in np.unique(lab))
    np.testing.assert_allclose(sel.sse_total[sel.k - 1], expected, rtol=1e-10)


def test_bic_em_failure_is_a_selection_input_error():
    """reg_covar so small that a collapsed component has no Cholesky factor: the error
    names k and the fix instead of scikit-learn's bare message."""
    X = np.repeat(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), 30, axis=0)
    X[:3] += 1e-3 * np.arange(6).reshape(3, 2)
    with pytest.raises(SelectionInputError, match=r"EM failed with k=\d+.*increase reg_covar"):
        select_k(X, k_max=6, method="bic", reg_covar=1e-300, random_state=0)


def test_skipping_the_discarded_kmeans_init_leaves_em_unchanged():
    """The model's EM (learning/mixture.py) starts from given parameters with
    init_params="random_from_data": the same run, bit for bit, as the default init that
    scikit-learn computes and then discards."""
    X = kselect.standardize(_planted(5))[0]
    sse, centers, labels = kselect._kmeans_path(X, 6, 0, 3, 300)
    for k in (1, 3, 6):
        w, m, p = kmeans_init_params(X, labels[k - 1], centers[k - 1], 1e-6)
        ours = initialised_mixture(w, m, p, 1e-6, 0, 100).fit(X)
        sk = BatchedGaussianMixture(k, covariance_type="full", reg_covar=1e-6, weights_init=w,
                                    means_init=m, precisions_init=p, random_state=0,
                                    max_iter=100).fit(X)
        assert ours.n_iter_ == sk.n_iter_
        for attr in ("weights_", "means_", "covariances_", "precisions_cholesky_"):
            np.testing.assert_array_equal(getattr(ours, attr), getattr(sk, attr))
