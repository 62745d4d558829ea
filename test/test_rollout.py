"""Tests of gmmkvs_ros.learning.rollout: every registered variant equals the numpy reference."""
import gc
import linecache
import traceback

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gmmkvs_ros.learning import rollout as R
from gmmkvs_ros.learning.gmr import GMR
from gmmkvs_ros.learning.stability import StabilityError, Stabilizer


def _mixture(rng, k, d):
    """A random full-covariance mixture over [x, xdot] whose GMR field is O(1) on |x| <= 2."""
    D = 2 * d
    w = rng.uniform(0.5, 2.0, size=k)
    mu = rng.normal(scale=1.0, size=(k, D))
    B = rng.normal(scale=0.7, size=(k, D, D))
    cov = B @ np.transpose(B, (0, 2, 1)) + 0.2 * np.eye(D)
    return GMR(w / w.sum(), mu, cov, range(d), range(d, D))


def _stabilizer(rng, gmr, d, r_target, width):
    A = rng.normal(size=(d, d))
    P = A @ A.T + 0.3 * np.eye(d)
    gamma = float(rng.uniform(0.3, 2.0))
    # logp_in at a median density of the state box, so blending is active on part of it
    _, lp = gmr.predict(rng.uniform(-2, 2, size=(64, d)), return_log_density=True)
    logp_in = float(np.median(lp))
    return Stabilizer(target=rng.normal(scale=0.5, size=d), P=P, gamma=gamma,
                      kappa=gamma * float(rng.uniform(0.5, 3.0)), logp_in=logp_in,
                      logp_out=logp_in - width, r_target=r_target)


def _assert_same(fast, ref, rel_tol, name):
    fast, ref = np.asarray(fast, float), np.asarray(ref, float)
    assert fast.shape == ref.shape, name
    scale = 1.0 + np.abs(ref).max()
    assert np.allclose(fast, ref, rtol=0, atol=max(rel_tol, 1e-13) * scale), name


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 100_000),
    k=st.integers(1, 5),
    d=st.integers(1, 3),
    stabilize=st.booleans(),
    r_target=st.sampled_from([0.0, 0.05, 0.5]),
    width=st.floats(0.5, 20.0),
    dt=st.floats(1e-3, 0.05),
    n_steps=st.integers(0, 12),
)
def test_every_variant_equals_the_reference(seed, k, d, stabilize, r_target, width, dt, n_steps):
    """Tolerance: each variant's ``rel_tol`` (1e-9) times 1 + max |x|; the variants only
    order floating-point additions differently."""
    rng = np.random.default_rng(seed)
    gmr = _mixture(rng, k, d)
    S = _stabilizer(rng, gmr, d, r_target, width) if stabilize else None
    target = S.target if S is not None else rng.normal(size=d)
    x0 = rng.uniform(-2.0, 2.0, size=d).tolist()
    ref = R.numpy_rollout(gmr, S, target)(x0, dt, n_steps, 0.0)
    assert len(ref) == n_steps + 1 and ref[0].tolist() == x0
    for v in R.variants():
        _assert_same(v.build(gmr, S, target)(x0, dt, n_steps, 0.0), ref, v.rel_tol, v.name)
    # the stop test: a tol2 halfway between two consecutive squared distances
    d2 = np.sum((np.asarray(ref) - target) ** 2, axis=1)
    gaps = np.nonzero(np.abs(np.diff(d2)) > 1e-6 * (1.0 + d2[1:]))[0]
    if gaps.size:
        j = int(gaps[0]) + 1
        tol2 = float(0.5 * (d2[j] + d2[j - 1])) if d2[j] < d2[j - 1] else float(d2[j] * (1 + 1e-6))
        stopped = R.numpy_rollout(gmr, S, target)(x0, dt, n_steps, tol2)
        for v in R.variants():
            _assert_same(v.build(gmr, S, target)(x0, dt, n_steps, tol2), stopped, v.rel_tol, v.name)


def test_registry_order_and_choice():
    names = [v.name for v in R.variants()]
    assert names[-1] == "numpy" and set(names) == {"straight_line", "one_point", "numpy"}
    assert all(v.rel_tol <= 1e-9 for v in R.variants())
    rng = np.random.default_rng(1)
    small = _mixture(rng, 7, 2)  # 7 * 2 * 4 = 56 multiply-adds
    big = _mixture(rng, 10, 6)  # 10 * 6 * 12 = 720
    assert R.build_rollout(small, None, np.zeros(2))[0] == "straight_line"
    assert R.build_rollout(big, None, np.zeros(6))[0] == "one_point"
    time_mode = GMR(np.ones(1), np.zeros((1, 3)), np.eye(3)[None], [0], [1, 2])
    with pytest.raises(StabilityError, match="d_out == d_in"):
        R.build_rollout(time_mode, None, np.zeros(2))


def test_generated_source_shows_in_tracebacks_and_is_released():
    rng = np.random.default_rng(2)
    gmr = _mixture(rng, 3, 2)
    S = _stabilizer(rng, gmr, 2, 0.05, 5.0)
    fn = R.compiled_rollout(gmr, S, S.target)
    filename = fn.__code__.co_filename
    assert filename.startswith("<gmmkvs_ros rollout") and filename in linecache.cache
    with pytest.raises(TypeError) as info:
        fn([0.1, 0.2], "0.01", 3, 0.0)  # dt of the wrong type fails inside the generated loop
    text = "".join(traceback.format_exception(info.value))
    assert filename in text
    assert "while remaining > 0.0:" in text  # the generated line itself, from linecache
    del fn, info
    gc.collect()
    assert filename not in linecache.cache
    linecache.checkcache()  # entries without a file on disk survive a cache check
    fn2 = R.compiled_rollout(gmr, None, S.target)
    linecache.checkcache()
    assert fn2.__code__.co_filename in linecache.cache


def test_far_start_stays_finite_in_every_stabilised_variant():
    rng = np.random.default_rng(4)
    gmr = _mixture(rng, 4, 3)
    S = _stabilizer(rng, gmr, 3, 0.05, 5.0)
    for v in R.variants():
        out = np.asarray(v.build(gmr, S, S.target)([1e6, -1e6, 3e5], 0.05, 20, 0.0))
        assert np.all(np.isfinite(out)), v.name
        V = np.einsum("ij,jk,ik->i", out - S.target, S.P, out - S.target)
        assert np.all(V[1:] <= V[:-1] * np.exp(-S.gamma * 0.05 / 2) * (1 + 1e-9)), v.name
