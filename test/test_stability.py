"""Tests of gmmkvs_ros.learning.stability: convergence guarantee of stabilised rollouts."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.integrate import solve_ivp

from gmmkvs_ros.learning.model import TrajectoryModel
from gmmkvs_ros.learning.rollout import compiled_rollout, list_stabilized_step, numpy_rollout, variants
from gmmkvs_ros.learning.stability import Stabilizer, StabilityError


def system3(t, x):
    return [-x[0], -x[0] + (x[1] - np.pi) * np.sin(x[1])]


def spiral3(t, x):
    a = np.array([[-1.2, 2.0, 0.0], [-2.0, -1.2, 0.0], [0.0, 0.0, -1.2]])
    return a @ x + 0.3 * np.sin(x[::-1])


def _demos(f, starts, t):
    P = [solve_ivp(f, (t[0], t[-1]), s, t_eval=t, rtol=1e-9, atol=1e-11).y.T for s in starts]
    return P, [t.copy() for _ in P]


@pytest.fixture(scope="module")
def model2d():
    # System 3 of the paper moves *up* the quadratic Lyapunov function at first, so
    # the correction is exercised, and GMR has no attractor outside the data.
    starts = [(-2.0, 1.0), (-1.5, -1.5), (1.5, 1.8), (2.0, -0.5), (-0.5, 2.2), (1.0, -1.8)]
    P, T = _demos(system3, starts, np.arange(0, 6, 0.03))
    return TrajectoryModel(n_components=6, random_state=0).fit(P, T), P


@pytest.fixture(scope="module")
def model3d():
    rng = np.random.default_rng(3)
    starts = [s / np.linalg.norm(s) for s in rng.normal(size=(6, 3))]
    P, T = _demos(spiral3, starts, np.linspace(0, 4, 200))
    P = [p - p[-1] for p in P]
    return TrajectoryModel(n_components=7, random_state=0).fit(P, T), P


def _V(st_, X):
    E = np.atleast_2d(X) - st_.target
    return np.einsum("ij,jk,ik->i", E, st_.P, E)


def _starts(P, n, seed):
    rng = np.random.default_rng(seed)
    X = np.concatenate(P)
    lo, hi = X.min(0), X.max(0)
    c, ext = (lo + hi) / 2, (hi - lo).max()
    inside = rng.uniform(lo, hi, size=(n // 2, X.shape[1]))
    dirs = rng.normal(size=(n - n // 2, X.shape[1]))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    far = c + dirs * ext * rng.choice([2.0, 10.0, 100.0], size=(len(dirs), 1))
    return np.vstack([inside, far])


@pytest.mark.parametrize("which", ["model2d", "model3d"])
def test_rollouts_converge_from_many_starts_including_far(which, request):
    model, P = request.getfixturevalue(which)
    S = model.stabilizer_
    for x0 in _starts(P, 60, seed=len(which)):
        r = model.rollout(x0, dt=0.05, tol=1e-3, max_steps=20_000)
        assert np.linalg.norm(r[-1] - model.target_) <= 1e-3, x0
        V = _V(S, r)
        # discrete guarantee: V(x_{i+1}) <= V(x_i) exp(-gamma dt / 2)
        assert np.all(V[1:] <= V[:-1] * math.exp(-S.gamma * 0.05 / 2) * (1 + 1e-9) + 1e-300)


def test_unstabilised_gmr_fails_somewhere(model2d):
    """The ablation: plain GMR does not reach the target from every far start."""
    model, P = model2d
    plain = TrajectoryModel(n_components=6, random_state=0, stabilize=False)
    plain.weights_, plain.means_, plain.covariances_ = model.weights_, model.means_, model.covariances_
    plain.target_, plain.n_features_in_, plain.stabilizer_ = model.target_, 2, None
    plain._build()
    failures = 0
    for x0 in _starts(P, 60, seed=8)[30:]:
        try:
            r = plain.rollout(x0, dt=0.05, tol=1e-3, max_steps=2000)
            failures += np.linalg.norm(r[-1] - model.target_) > 1e-3
        except ValueError:  # diverged to inf
            failures += 1
    assert failures > 0


def test_learned_field_is_untouched_where_demonstrations_decrease_v(model2d, model3d):
    for model, P in (model2d, model3d):
        S = model.stabilizer_
        X = np.concatenate(P)
        raw, lp = model.gmr_.predict(X, return_log_density=True)
        stab = model.predict_velocity(X)
        V = _V(S, X)
        alpha = S.blend_weight(lp, V)
        ok = (alpha == 1.0) & (2 * np.einsum("ij,jk,ik->i", X - S.target, S.P, raw) <= -S.gamma * V)
        assert ok.mean() > 0.4
        assert np.array_equal(stab[ok], raw[ok])
        # every demonstrated sample outside the target ball gets the full learned field
        assert np.all(alpha[np.sqrt(V) >= S.r_target] == 1.0)


def test_far_from_data_the_field_is_the_linear_system(model2d):
    model, _ = model2d
    S = model.stabilizer_
    X = np.array([[50.0, -70.0], [1e4, 1e4]])
    assert np.allclose(model.predict_velocity(X), -S.kappa * (X - S.target), rtol=1e-12)


def test_list_step_matches_vectorised_field(model2d):
    model, P = model2d
    S = model.stabilizer_
    def field(x):
        y, lp = model.gmr_.predict_one(np.asarray(x))
        return y.tolist(), lp

    step = list_stabilized_step(S, field)
    X = _starts(P, 20, seed=2)
    h = 1e-7
    F = model.predict_velocity(X)
    for x, f in zip(X, F):
        assert np.allclose((np.array(step(x.tolist(), h)) - x) / h, f, rtol=1e-6, atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    gamma=st.floats(0.01, 5.0),
    push=st.floats(-50.0, 50.0),
    swirl=st.floats(-50.0, 50.0),
    bias=st.floats(-20.0, 20.0),
    dt=st.floats(1e-3, 0.5),
)
def test_guarantee_holds_for_any_field(seed, gamma, push, swirl, bias, dt):
    """Whatever the learned field does (here: pushes away, spins, offsets), each
    stabilised step shrinks V by at least exp(-gamma dt / 2)."""
    rng = np.random.default_rng(seed)
    d = 3
    A = rng.normal(size=(d, d))
    P = A @ A.T + 0.1 * np.eye(d)
    target = rng.normal(size=d)
    S = Stabilizer(target=target, P=P, gamma=gamma, kappa=gamma, logp_in=0.0, logp_out=-5.0,
                   r_target=0.01)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]], float)

    def field(x):
        e = np.asarray(x) - target
        return (push * e + swirl * R @ e + bias).tolist(), float(-0.5 * e @ e)

    step = list_stabilized_step(S, field)
    x = (target + rng.normal(scale=10.0, size=d)).tolist()
    for _ in range(30):
        v0 = _V(S, x)[0]
        x = step(x, dt)
        # slack: x itself is only known to ~1e-16 relative, so V to ~(1e-15 |x|)^2 |P|
        slack = (1e-15 * (1.0 + np.abs(target).max())) ** 2 * np.trace(P)
        assert _V(S, x)[0] <= v0 * math.exp(-gamma * dt / 2) * (1 + 1e-9) + slack


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(P=-np.eye(2)), "positive definite"),
        (dict(P=np.array([[1.0, 2.0], [0.0, 1.0]])), "symmetric"),
        (dict(P=np.eye(3)), "shapes"),
        (dict(gamma=0.0), "gamma"),
        (dict(kappa=0.01), "kappa"),
        (dict(logp_out=1.0), "logp_out"),
        (dict(r_target=-1.0), "r_target"),
        (dict(target=np.array([np.nan, 0.0])), "NaN"),
        (dict(gamma=float("inf")), "finite"),
    ],
)
def test_invalid_stabilizer(change, match):
    args = dict(target=np.zeros(2), P=np.eye(2), gamma=0.5, kappa=1.0, logp_in=0.0,
                logp_out=-3.0, r_target=0.1)
    args.update(change)
    with pytest.raises(StabilityError, match=match):
        Stabilizer(**args)


@pytest.mark.parametrize("which", ["model2d", "model3d"])
@pytest.mark.parametrize("stabilize", [True, False])
def test_every_rollout_variant_equals_the_numpy_reference_on_fitted_models(which, stabilize, request):
    """150 steps from inside and far outside the data: each registered variant follows the
    numpy reference (test_rollout.py checks random mixtures)."""
    model, P = request.getfixturevalue(which)
    S = model.stabilizer_ if stabilize else None
    ref_fn = numpy_rollout(model.gmr_, S, model.target_)
    for x0 in _starts(P, 8, seed=5)[:6]:
        ref = np.asarray(ref_fn(x0.tolist(), 0.05, 150, 0.0))
        if not stabilize and not np.all(np.isfinite(ref)):
            continue
        scale = 1.0 + np.abs(ref).max()
        for v in variants():
            fast = np.asarray(v.build(model.gmr_, S, model.target_)(x0.tolist(), 0.05, 150, 0.0))
            assert fast.shape == ref.shape, v.name
            assert np.allclose(fast, ref, rtol=0, atol=max(v.rel_tol, 1e-12) * scale), v.name


def test_compiled_rollout_survives_overflow(model2d):
    model, _ = model2d
    out = compiled_rollout(model.gmr_, None, model.target_)([1e300, -1e300], 1.0, 5, 1e-6)
    assert len(out) == 6  # no OverflowError; the model turns non-finite rows into an error


def test_large_model_one_point_path_matches_the_reference():
    """Above the straight-line size limit rollouts go through numpy one-point GMR + the
    list-based stabiliser; it integrates the reference's field."""
    rng = np.random.default_rng(6)
    a = -1.0 * np.eye(6)
    a[0, 1], a[1, 0] = 1.5, -1.5
    t = np.linspace(0, 4, 150)
    P = []
    for _ in range(5):
        x0 = rng.uniform(-1, 1, 6)
        P.append(solve_ivp(lambda _t, x: a @ x + 0.2 * np.sin(x[::-1]), (0, 4), x0, t_eval=t,
                           rtol=1e-8).y.T)
    P = [p - p[-1] for p in P]
    model = TrajectoryModel(n_components=10, random_state=0).fit(P, [t] * 5)
    assert model._rollout_variant == "one_point"  # 10 * 6 * 12 multiply-adds
    ref_fn = numpy_rollout(model.gmr_, model.stabilizer_, model.target_)
    for x0 in (P[0][0], P[3][10], np.full(6, 30.0)):
        r = model.rollout(x0, dt=0.02, tol=1e-3, max_steps=5000)
        assert np.linalg.norm(r[-1] - model.target_) <= 1e-3
        ref = np.asarray(ref_fn(list(x0), 0.02, len(r) - 1, 0.0))
        assert np.allclose(r, ref, rtol=0, atol=1e-8 * (1 + np.abs(ref).max()))
