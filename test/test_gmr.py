"""Tests of gmmkvs_ros.learning.gmr: conditioning, the one-point path, agreement with gmr."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gmmkvs_ros.learning.gmr import GMR, GMRError


def random_mixture(rng, k, D):
    w = rng.uniform(0.5, 2.0, size=k)
    w /= w.sum()
    mu = rng.normal(scale=2.0, size=(k, D))
    A = rng.normal(size=(k, D, D))
    cov = A @ np.transpose(A, (0, 2, 1)) + 0.3 * np.eye(D)
    return w, mu, cov


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), d_in=st.integers(1, 3), d_out=st.integers(1, 3))
def test_single_gaussian_is_its_linear_regression(seed, d_in, d_out):
    rng = np.random.default_rng(seed)
    _, mu, cov = random_mixture(rng, 1, d_in + d_out)
    g = GMR(np.ones(1), mu, cov, range(d_in), range(d_in, d_in + d_out))
    X = rng.normal(scale=3.0, size=(20, d_in))
    S_ii, S_oi = cov[0][:d_in, :d_in], cov[0][d_in:, :d_in]
    expected = mu[0, d_in:] + (X - mu[0, :d_in]) @ np.linalg.solve(S_ii, S_oi.T)
    assert np.allclose(g.predict(X), expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("k,d_in,d_out", [(7, 2, 2), (5, 3, 3), (4, 1, 6), (3, 6, 6)])
def test_batch_and_one_point_paths_agree(k, d_in, d_out):
    rng = np.random.default_rng(k * 10 + d_in)
    w, mu, cov = random_mixture(rng, k, d_in + d_out)
    g = GMR(w, mu, cov, range(d_in), range(d_in, d_in + d_out))
    X = rng.normal(scale=3.0, size=(40, d_in))
    Y, mm = g.predict(X, return_log_density=True)
    from scipy.stats import multivariate_normal
    dens = sum(wj * multivariate_normal(mu[j, :d_in], cov[j][:d_in, :d_in]).pdf(X)
               for j, wj in enumerate(w))
    assert np.allclose(mm, np.log(dens), rtol=1e-9)
    for x, y, m in zip(X, Y, mm):
        y1, m1 = g.predict_one(x)
        assert np.allclose(y1, y, rtol=1e-9, atol=1e-12)
        assert m1 == pytest.approx(m, rel=1e-9)


def test_far_query_does_not_overflow():
    rng = np.random.default_rng(3)
    w, mu, cov = random_mixture(rng, 4, 4)
    g = GMR(w, mu, cov, [0, 1], [2, 3])
    X = np.array([[1e6, -1e6], [1e3, 5e2]])
    assert np.all(np.isfinite(g.predict(X)))
    assert np.all(np.isfinite(g.predict_one(np.array([1e6, -1e6]))[0]))


def test_matches_gmr_library():
    gmr = pytest.importorskip("gmr")
    rng = np.random.default_rng(5)
    w, mu, cov = random_mixture(rng, 7, 4)
    ours = GMR(w, mu, cov, [0, 1], [2, 3])
    theirs = gmr.GMM(n_components=7, priors=w, means=mu, covariances=cov)
    X = rng.normal(size=(200, 2))
    assert np.allclose(ours.predict(X), theirs.predict(np.array([0, 1]), X), rtol=1e-8, atol=1e-10)


def test_rejects_non_positive_definite_input_covariance():
    cov = np.array([[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]])
    with pytest.raises(GMRError, match="reg_covar"):
        GMR(np.ones(1), np.zeros((1, 3)), cov, [0, 1], [2])


@pytest.mark.parametrize(
    "w,mu,cov,match",
    [
        (np.ones(2), np.zeros((1, 2)), np.eye(2)[None], "shapes"),
        (np.ones(1), np.full((1, 2), np.nan), np.eye(2)[None], "NaN"),
        (np.zeros(1), np.zeros((1, 2)), np.eye(2)[None], "weights"),
    ],
)
def test_rejects_bad_mixtures(w, mu, cov, match):
    with pytest.raises(GMRError, match=match):
        GMR(w, mu, cov, [0], [1])
