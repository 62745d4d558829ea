"""BatchedGaussianMixture: the batched E/M kernels equal scikit-learn's GaussianMixture.

The kernels are compared one call at a time on random parameters (hypothesis), and whole
EM runs are compared from the same initial parameters: same iteration count, same
convergence flag, parameters and BIC equal to rounding. Degenerate data must fail or pass
exactly as scikit-learn does, and the fall-backs must run scikit-learn's own code.
"""
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from gmmkvs_ros.learning import mixture
from gmmkvs_ros.learning.errors import ModelInputError
from gmmkvs_ros.learning.mixture import (
    MAX_BATCHED_FEATURES,
    BatchedGaussianMixture,
    fit_em,
    initialised_mixture,
    kmeans_init_params,
)

RTOL = 1e-9


def _random_params(rng, k, d, spread=1.0, tight=False):
    means = rng.normal(scale=spread, size=(k, d))
    A = rng.normal(size=(k, d, d)) * (1e-3 if tight else 0.5)
    cov = A @ np.swapaxes(A, 1, 2) + (1e-6 if tight else 1e-2) * np.eye(d)
    w = rng.uniform(0.1, 1.0, size=k)
    return w / w.sum(), means, cov


def _with_params(cls, w, means, cov, reg=1e-6):
    gm = cls(n_components=len(w), covariance_type="full", reg_covar=reg)
    gm.weights_, gm.means_, gm.covariances_ = w, means, cov
    gm.precisions_cholesky_ = np.ascontiguousarray(
        np.swapaxes(np.linalg.inv(np.linalg.cholesky(cov)), 1, 2))
    return gm


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(1, 9), d=st.integers(1, MAX_BATCHED_FEATURES),
       n=st.integers(2, 400), offset=st.sampled_from([0.0, 3.0, 1000.0]),
       tight=st.booleans())
def test_kernels_equal_scikit_learn(seed, k, d, n, offset, tight):
    rng = np.random.default_rng(seed)
    w, means, cov = _random_params(rng, k, d, tight=tight)
    X = means[rng.integers(0, k, n)] + rng.normal(scale=0.3, size=(n, d)) + offset
    means = means + offset
    ours = _with_params(BatchedGaussianMixture, w, means, cov)
    ref = _with_params(GaussianMixture, w, means, cov)

    lp, lp_ref = ours._estimate_log_prob(X), ref._estimate_log_prob(X)
    assert lp.shape == lp_ref.shape == (n, k)
    # the expanded quadratic form loses ~eps * |x - mean|^2 * |precision| absolutely
    scale = 1.0 + np.abs(lp_ref)
    limit = 1e-7 if offset == 1000.0 or tight else 1e-10
    assert np.max(np.abs(lp - lp_ref) / scale) < limit

    norm, log_resp = ours._estimate_log_prob_resp(X)
    norm_ref, log_resp_ref = ref._estimate_log_prob_resp(X)
    np.testing.assert_allclose(norm, norm_ref, rtol=1e-8, atol=1e-8 * (1 + np.abs(norm_ref).max()))
    np.testing.assert_allclose(np.exp(log_resp), np.exp(log_resp_ref), atol=1e-8)
    if not tight:  # tight components can tie to rounding; elsewhere the labels agree
        np.testing.assert_array_equal(np.argmax(log_resp, 1), np.argmax(log_resp_ref, 1))

    # M-step from the same responsibilities
    ours._m_step(X, log_resp_ref)
    ref._m_step(X, log_resp_ref)
    np.testing.assert_allclose(ours.weights_, ref.weights_, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ours.means_, ref.means_, rtol=1e-9, atol=1e-9 * (1 + offset))
    cov_scale = np.abs(ref.covariances_).max(axis=(1, 2))[:, None, None]
    tol = 1e-12 * (1 + offset) ** 2 + 1e-12
    assert np.all(np.abs(ours.covariances_ - ref.covariances_) <= tol * (1 + cov_scale))
    prec, prec_ref = (g.precisions_cholesky_ @ np.swapaxes(g.precisions_cholesky_, 1, 2)
                      for g in (ours, ref))
    # relative to each precision's largest entry: the covariance rounding above, times its
    # condition number (up to ~1e8 here, with components of two points and reg_covar 1e-6)
    prec_scale = np.abs(prec_ref).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs(prec - prec_ref) <= 1e-6 * prec_scale)
    # upper triangular, as scikit-learn stores (L^-1)^T
    assert np.allclose(np.tril(ours.precisions_cholesky_, -1), 0.0)

    # scikit-learn's initialisation from responsibilities (its k-means labels by default)
    resp = np.exp(log_resp_ref)
    ours._initialize(X, resp)
    ref._initialize(X, resp)
    np.testing.assert_allclose(ours.weights_, ref.weights_, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ours.means_, ref.means_, rtol=1e-9, atol=1e-9 * (1 + offset))
    cov_scale = np.abs(ref.covariances_).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs(ours.covariances_ - ref.covariances_) <= tol * (1 + cov_scale))


def _planted(seed, n=600):
    rng = np.random.default_rng(seed)
    k, d = int(rng.integers(2, 6)), int(rng.integers(2, 5))
    means = rng.normal(scale=4.0, size=(k, d))
    A = rng.normal(size=(k, d, d)) * rng.uniform(0.3, 1.5, size=(k, 1, 1))
    lab = rng.integers(0, k, n)
    return means[lab] + np.einsum("nij,nj->ni", A[lab], rng.normal(size=(n, d)))


def _spiral(seed):
    """[x, xdot] of noise-light spirals: nearly degenerate components (variances ~1e-6)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 300)
    rows = []
    for _ in range(3):
        r0, ph = rng.uniform(0.5, 1.5), rng.uniform(0, 2 * np.pi)
        x = np.stack([r0 * np.exp(-t) * np.cos(3 * t + ph), r0 * np.exp(-t) * np.sin(3 * t + ph)], 1)
        rows.append(np.hstack([x, np.gradient(x, t, axis=0)]) + rng.normal(scale=1e-4, size=(300, 4)))
    return np.concatenate(rows)


def _fit_both(X, k, seed, reg=1e-6, max_iter=100):
    from sklearn.cluster import KMeans

    km = KMeans(k, n_init=1, random_state=seed).fit(X)
    w, m, p = kmeans_init_params(X, km.labels_, km.cluster_centers_, reg)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for cls in (BatchedGaussianMixture, GaussianMixture):
            gm = cls(k, covariance_type="full", reg_covar=reg, weights_init=w, means_init=m,
                     precisions_init=p, random_state=seed, max_iter=max_iter,
                     init_params="random_from_data")
            out.append(gm.fit(X))
    return out


@pytest.mark.parametrize("kind,seed,k", [
    ("planted", 0, 3), ("planted", 1, 6), ("planted", 2, 10), ("planted", 7, 1),
    ("spiral", 0, 5), ("spiral", 1, 12), ("offset", 3, 4)])
def test_em_runs_match_scikit_learn(kind, seed, k):
    X = {"planted": lambda: _planted(seed), "spiral": lambda: _spiral(seed),
         "offset": lambda: _planted(seed) * 0.01 + 500.0}[kind]()
    ours, ref = _fit_both(X, k, seed)
    assert ours.n_iter_ == ref.n_iter_
    assert ours.converged_ == ref.converged_
    np.testing.assert_allclose(ours.lower_bound_, ref.lower_bound_, rtol=1e-9)
    np.testing.assert_allclose(ours.bic(X), ref.bic(X), rtol=RTOL)
    np.testing.assert_allclose(ours.weights_, ref.weights_, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ours.means_, ref.means_, rtol=1e-6, atol=1e-6 * np.abs(X).max())
    np.testing.assert_array_equal(ours.predict(X), ref.predict(X))
    np.testing.assert_allclose(ours.precisions_, np.linalg.inv(ours.covariances_), rtol=1e-5)
    np.testing.assert_allclose(ours.score_samples(X), ref.score_samples(X), rtol=1e-8, atol=1e-8)


def test_collapsed_component_fails_like_scikit_learn():
    """Duplicated points and reg_covar 0: both refuse with scikit-learn's message."""
    X = np.repeat(np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]]), 20, axis=0)
    X[:20] += np.random.default_rng(0).normal(scale=0.1, size=(20, 2))
    msgs = []
    for cls in (BatchedGaussianMixture, GaussianMixture):
        gm = cls(3, covariance_type="full", reg_covar=0.0, random_state=0, max_iter=5,
                 means_init=np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]]))
        with pytest.raises(ValueError) as err:
            gm.fit(X)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1]
    assert "ill-defined empirical covariance" in msgs[0]


def test_fit_em_reports_the_failure_as_model_input_error(monkeypatch):
    X = np.repeat(np.array([[0.0, 0.0], [1.0, 1.0]]), 10, axis=0)
    with pytest.raises(ModelInputError, match="EM failed with k=2.*increase reg_covar"):
        fit_em(X, np.repeat([0, 1], 10), np.array([[0.0, 0.0], [1.0, 1.0]]), 0.0, 0, 10)


@pytest.mark.parametrize("case", ["wide", "float32", "diag"])
def test_fall_back_is_scikit_learns_own_code(case):
    """Above MAX_BATCHED_FEATURES, for float32 or another covariance type the kernels are
    scikit-learn's, so the results are equal bit for bit."""
    rng = np.random.default_rng(4)
    d = MAX_BATCHED_FEATURES + 1 if case == "wide" else 3
    X = rng.normal(size=(300, d)) + rng.integers(0, 3, size=(300, 1)) * 4.0
    if case == "float32":
        X = X.astype(np.float32)
    cov_type = "diag" if case == "diag" else "full"
    fits = [cls(3, covariance_type=cov_type, random_state=0).fit(X)
            for cls in (BatchedGaussianMixture, GaussianMixture)]
    assert fits[0].n_iter_ == fits[1].n_iter_
    for attr in ("weights_", "means_", "covariances_", "precisions_cholesky_"):
        np.testing.assert_array_equal(getattr(fits[0], attr), getattr(fits[1], attr))


@pytest.mark.parametrize("d", [None, MAX_BATCHED_FEATURES])
def test_batched_path_is_taken(monkeypatch, d):
    """The property tests above compare the batched kernels only if they run: count them,
    also at the largest batched width."""
    calls = []
    orig = mixture._quadratic_features
    monkeypatch.setattr(mixture, "_quadratic_features", lambda X, c: calls.append(1) or orig(X, c))
    X = _planted(3) if d is None else np.random.default_rng(0).normal(size=(200, d))
    gm = initialised_mixture(*kmeans_init_params(X, np.zeros(len(X), int), X.mean(0, keepdims=True), 1e-6),
                             1e-6, 0, 100)
    assert isinstance(gm, BatchedGaussianMixture)
    gm.fit(X)
    assert gm.n_iter_ >= 1
    assert len(calls) == 1  # the features of the fitted rows, computed once per fit
    assert gm._features is None  # and not kept after it
    gm.score(X)
    assert len(calls) == 2


def test_features_are_not_reused_for_other_data():
    """Outside fit nothing is cached: scoring an array changed in place gives its own
    log-likelihood, as scikit-learn's class does."""
    X = _planted(4)
    fits = [cls(3, covariance_type="full", random_state=0).fit(X)
            for cls in (BatchedGaussianMixture, GaussianMixture)]
    X *= 1.5
    np.testing.assert_allclose(fits[0].score_samples(X), fits[1].score_samples(X), rtol=1e-9)


def test_quadratic_features_layout():
    X = np.array([[1.0, 2.0], [3.0, -1.0]])
    phi = mixture._quadratic_features(X, np.array([1.0, 0.0]))
    # rows: x0^2, x0 x1, x1^2, x0, x1, 1 of (x - center)
    np.testing.assert_array_equal(phi, [[0.0, 4.0], [0.0, -2.0], [4.0, 1.0], [0.0, 2.0],
                                        [2.0, -1.0], [1.0, 1.0]])
