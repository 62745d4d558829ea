"""Tests of gmmkvs_ros.learning.model.TrajectoryModel: fit, GMR, rollout, files, bad input."""
import json
import os
import pickle
import zipfile

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gmmkvs_ros.learning.kselect import KSelection
from gmmkvs_ros.learning.errors import ModelFileError, ModelInputError, NotFittedError
from gmmkvs_ros.learning.features import estimate_velocity
from gmmkvs_ros.learning.model import TrajectoryModel


def system1(t, x):
    return [-x[0] + 2 * x[0] ** 2 * x[1], -x[1]]


STARTS = [(0.5, 0.6), (-0.5, 0.6), (0.8, -0.5), (-0.8, -0.5), (0.3, 0.9), (-0.9, 0.1)]
T = np.arange(0.0, 6.0, 0.02)


def demos(starts=STARTS, t=T):
    return [solve_ivp(system1, (t[0], t[-1]), s, t_eval=t, rtol=1e-10, atol=1e-12).y.T
            for s in starts], [t.copy() for _ in starts]


@pytest.fixture(scope="module")
def fitted():
    P, Ts = demos()
    return TrajectoryModel(k_max=10).fit(P, Ts), P, Ts


def test_constructor_only_stores_and_fit_returns_self():
    m = TrajectoryModel(n_components=3, k_max=4)
    assert not [a for a in vars(m) if a.endswith("_")]
    P, Ts = demos()
    assert m.fit(P, Ts) is m
    assert m.n_components_ == 3 and m.selection_ is None


def test_learned_attributes_state_mode(fitted):
    m, P, _ = fitted
    k = m.n_components_
    assert isinstance(m.selection_, KSelection) and m.selection_.k == k
    assert m.weights_.shape == (k,) and m.means_.shape == (k, 4)
    assert m.covariances_.shape == (k, 4, 4) and m.n_features_in_ == 2
    assert np.isclose(m.weights_.sum(), 1.0)
    assert np.allclose(m.target_, np.mean([p[-1] for p in P], axis=0))
    # data units: the mixture mean equals the mean of [x, xdot] of the data
    Z = np.concatenate([np.hstack([p, np.gradient(p, T, axis=0)]) for p in P])
    assert np.allclose(m.weights_ @ m.means_, Z.mean(axis=0), atol=2e-3)


def test_state_mode_reproduces_demonstrated_flow(fitted):
    m, P, Ts = fitted
    x0 = (0.4, 0.5)
    true = solve_ivp(system1, (0, 6), x0, t_eval=T, rtol=1e-10).y.T
    roll = m.rollout(x0, dt=0.02, n_steps=len(T) - 1, tol=0.0)
    assert roll.shape == true.shape and np.array_equal(roll[0], x0)
    assert np.mean(np.linalg.norm(roll - true, axis=1)) < 0.03


def test_rollout_stops_within_tol(fitted):
    m, _, _ = fitted
    r = m.rollout((0.5, 0.5), dt=0.02, tol=1e-2)
    assert np.linalg.norm(r[-1] - m.target_) <= 1e-2
    assert np.linalg.norm(r[-2] - m.target_) > 1e-2
    assert len(m.rollout((0.5, 0.5), dt=0.02, n_steps=5, tol=0)) == 6


def test_predict_velocity_raw_vs_stabilised(fitted):
    m, P, _ = fitted
    X = np.concatenate(P)[::7]
    raw = m.predict_velocity(X, raw=True)
    stab = m.predict_velocity(X)
    assert raw.shape == stab.shape == X.shape
    true = np.array([system1(0, x) for x in X])
    assert np.median(np.linalg.norm(raw - true, axis=1)) < 0.05


def test_time_mode_predicts_mean_demonstration():
    t = np.linspace(0, 2, 200)
    rng = np.random.default_rng(0)
    P = [np.column_stack([np.sin(t) + 0.01 * rng.normal(), np.cos(t)]) for _ in range(4)]
    m = TrajectoryModel(n_components="kvs", k_max=8, mode="time").fit(P, [t] * 4)
    y = m.predict(t)
    assert y.shape == (200, 2)
    assert np.max(np.abs(y - np.mean(P, axis=0))) < 0.05
    assert m.means_.shape == (m.n_components_, 3) and m.stabilizer_ is None
    with pytest.raises(ModelInputError, match="mode='state'"):
        m.rollout((0, 1), 0.01)
    with pytest.raises(ModelInputError, match="mode='state'"):
        m.predict_velocity([[0, 1]])


def test_velocity_estimate_is_robust_to_encoder_noise():
    rng = np.random.default_rng(0)
    t = np.arange(0, 3, 1 / 200)
    x = np.column_stack([np.sin(2 * t), 0.5 * np.cos(3 * t)])
    v_true = np.column_stack([2 * np.cos(2 * t), -1.5 * np.sin(3 * t)])
    noisy = x + rng.normal(scale=2e-4, size=x.shape)
    err_sg = np.abs(estimate_velocity(t, noisy) - v_true)[20:-20].mean()
    err_fd = np.abs(np.gradient(noisy, t, axis=0) - v_true)[20:-20].mean()
    assert err_sg < err_fd / 5
    # irregular stamps fall back to gradient with the real stamps
    ti = np.sort(rng.uniform(0, 3, 300))
    xi = np.column_stack([ti ** 2])
    assert np.allclose(estimate_velocity(ti, xi)[5:-5, 0], 2 * ti[5:-5], atol=1e-6)


def test_save_load_round_trip_identical(tmp_path, fitted):
    m, P, _ = fitted
    path = tmp_path / "model.npz"
    m.save(path, metadata={"space": "joint", "names": ["a", "b"], "n": 3})
    assert sorted(os.listdir(tmp_path)) == ["model.npz"]  # no temp file left
    m2 = TrajectoryModel.load(path)
    assert m2.metadata_ == {"space": "joint", "names": ["a", "b"], "n": 3}
    X = np.concatenate(P)[::5]
    assert np.array_equal(m.predict_velocity(X), m2.predict_velocity(X))
    assert np.array_equal(m.rollout((0.6, -0.2), 0.02), m2.rollout((0.6, -0.2), 0.02))
    assert m2.get_params() == m.get_params()
    assert m2.selection_.k == m.selection_.k
    assert np.array_equal(m2.selection_.log_scores, m.selection_.log_scores)
    assert np.array_equal(m2.selection_.sse_total, m.selection_.sse_total)
    for a in ("weights_", "means_", "covariances_", "target_"):
        assert np.array_equal(getattr(m, a), getattr(m2, a))


def test_time_mode_round_trip(tmp_path):
    t = np.linspace(0, 1, 100)
    P = [np.column_stack([t ** 2, t, np.sin(t)]) + 0.01 * i for i in range(3)]
    m = TrajectoryModel(n_components=4, mode="time").fit(P, [t] * 3)
    m.save(tmp_path / "m")
    assert np.array_equal(TrajectoryModel.load(tmp_path / "m").predict(t), m.predict(t))


def _rewrite(src, dst, change):
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    change(data)
    with open(dst, "wb") as fh:
        np.savez(fh, **data)


class _Boom:
    def __reduce__(self):
        return (open, ("/tmp/gmmkvs_pickle_executed", "w"))


def test_bad_files_raise_model_file_error(tmp_path, fitted):
    m, _, _ = fitted
    good = tmp_path / "good.npz"
    m.save(good)
    bad = tmp_path / "bad.npz"

    def header(fn):
        def change(d):
            h = json.loads(str(d["header"]))
            fn(h)
            d["header"] = np.array(json.dumps(h))
        return change

    cases = {
        "missing": None,
        "text": lambda: bad.write_text("hello"),
        "truncated": lambda: bad.write_bytes(good.read_bytes()[:300]),
        "version": lambda: _rewrite(good, bad, header(lambda h: h.update(version=99))),
        "format": lambda: _rewrite(good, bad, header(lambda h: h.update(format="other"))),
        "shape": lambda: _rewrite(good, bad, lambda d: d.update(means=d["means"][:, :3])),
        "nan": lambda: _rewrite(good, bad, lambda d: d.update(target=np.array([np.nan, 0.0]))),
        "weights": lambda: _rewrite(good, bad, lambda d: d.update(weights=d["weights"] * 2)),
        "no_pd": lambda: _rewrite(good, bad, lambda d: d.update(covariances=-d["covariances"])),
        "params": lambda: _rewrite(good, bad, header(lambda h: h["params"].update(evil=1))),
        "badmode": lambda: _rewrite(good, bad, header(lambda h: h["params"].update(mode="x"))),
        "missing_key": lambda: _rewrite(good, bad, lambda d: d.pop("weights")),
        "stab_P": lambda: _rewrite(good, bad, lambda d: d.update(stabilizer_P=-np.eye(2))),
    }
    for name, make in cases.items():
        if bad.exists():
            bad.unlink()
        if make is not None:
            make()
        with pytest.raises(ModelFileError) as info:
            TrajectoryModel.load(bad)
        assert str(bad) in str(info.value), name
        assert isinstance(info.value, OSError) and not isinstance(info.value, ValueError)


def test_crafted_pickle_is_never_executed(tmp_path):
    marker = "/tmp/gmmkvs_pickle_executed"
    if os.path.exists(marker):
        os.unlink(marker)
    path = tmp_path / "evil.npz"
    with zipfile.ZipFile(path, "w") as zf:
        with zf.open("header.npy", "w") as fh:
            np.lib.format.write_array(fh, np.array([_Boom()], dtype=object), allow_pickle=True)
        zf.writestr("pickled.pkl", pickle.dumps(_Boom()))
    with pytest.raises(ModelFileError):
        TrajectoryModel.load(path)
    assert not os.path.exists(marker)


def test_metadata_must_be_json(tmp_path, fitted):
    m, _, _ = fitted
    with pytest.raises(ModelInputError, match="JSON"):
        m.save(tmp_path / "x.npz", metadata={"a": object()})
    with pytest.raises(ModelInputError, match="JSON"):
        m.save(tmp_path / "x.npz", metadata={"a": float("nan")})
    assert not list(tmp_path.iterdir())


P0, T0 = demos(STARTS[:3], T[:60])


@pytest.mark.parametrize(
    "kwargs,positions,times,match",
    [
        (dict(mode="joint"), P0, T0, "mode"),
        (dict(n_components="aic"), P0, T0, "n_components"),
        (dict(n_components=0), P0, T0, "n_components"),
        (dict(n_components=10_000), P0, T0, "n_components"),
        (dict(k_max=0), P0, T0, "k_max"),
        (dict(k_max=10_000), P0, T0, "k_max"),
        (dict(reg_covar=-1.0), P0, T0, "reg_covar"),
        (dict(theta=0.0), P0, T0, "theta"),
        (dict(velocity_window=0), P0, T0, "velocity_window"),
        (dict(stabilize="yes"), P0, T0, "stabilize"),
        ({}, [], [], "no demonstrations"),
        ({}, P0, T0[:2], "time array"),
        ({}, [P0[0], P0[1][:, :1]], T0[:2], "same dimension"),
        ({}, [P0[0][:2]], [T0[0][:2]], "at least 3"),
        ({}, [np.vstack([P0[0][:-1], [[np.nan, 0]]])], [T0[0]], "NaN"),
        ({}, [P0[0]], [T0[0][::-1]], "strictly increasing"),
        ({}, [P0[0]], [T0[0][:-1]], "one time stamp"),
    ],
)
def test_bad_fit_input(kwargs, positions, times, match):
    with pytest.raises(ModelInputError, match=match) as info:
        TrajectoryModel(**kwargs).fit(positions, times)
    assert isinstance(info.value, ValueError)


def test_bad_rollout_and_predict_input(fitted):
    m, _, _ = fitted
    for args, match in [((np.zeros(3), 0.01), "x0"), (((0, 0), 0.0), "dt"),
                        (((0, 0), float("nan")), "dt"), (((np.nan, 0), 0.01), "NaN")]:
        with pytest.raises(ModelInputError, match=match):
            m.rollout(*args)
    with pytest.raises(ModelInputError, match="n_steps"):
        m.rollout((0, 0), 0.01, n_steps=-1)
    with pytest.raises(ModelInputError, match="tol"):
        m.rollout((0, 0), 0.01, tol=-1)
    with pytest.raises(ModelInputError, match="mode='time'"):
        m.predict([0.0])
    with pytest.raises(ModelInputError, match=r"\(m, 2\)"):
        m.predict_velocity(np.zeros((3, 3)))
    with pytest.raises(NotFittedError, match="fit"):
        TrajectoryModel().rollout((0, 0), 0.01)
    with pytest.raises(NotFittedError):
        TrajectoryModel().save("/tmp/never.npz")


def test_noise_free_joint_demonstrations_fit():
    """Noise-free 6-D demonstrations make nearly singular cluster covariances; the k-means
    initialisation must still hand EM a symmetric positive-definite precision (regression:
    sklearn used to refuse it with "'full precision' should be symmetric, positive-definite")."""
    ready = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
    place = np.array([0.6, -0.1, 1.5, 0.2, 1.4, 0.3])
    times, pos = [], []
    for seed in range(3):
        q0 = ready + np.random.default_rng(10 + seed).normal(0, 0.2, 6)
        t = np.linspace(0, 2.5, 126)
        s = t / 2.5
        b = 10 * s**3 - 15 * s**4 + 6 * s**5
        times.append(t)
        pos.append(q0 + (place - q0) * b[:, None])
    model = TrajectoryModel(n_components=5, stabilize=False).fit(pos, times)
    assert model.n_components_ == 5
    assert np.all(np.isfinite(model.covariances_))
    assert np.all(np.linalg.eigvalsh(model.covariances_) > 0)


def test_spd_inverse_matches_inv_when_well_conditioned():
    from gmmkvs_ros.learning.mixture import _spd_inverse

    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4))
    cov = a @ a.T + np.eye(4)
    np.testing.assert_allclose(_spd_inverse(cov, 1e-6), np.linalg.inv(cov + 1e-6 * np.eye(4)),
                               rtol=1e-10, atol=1e-12)
    near_singular = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    prec = _spd_inverse(near_singular, 1e-6)
    assert np.array_equal(prec, prec.T)
    assert np.all(np.linalg.eigvalsh(prec) > 0)


# ----------------------------------------------------------------- generate / phase mode
from gmmkvs_ros.learning.generation import blend_profile  # noqa: E402
from gmmkvs_ros.learning.model_file import FILE_VERSION  # noqa: E402


def _curved_demos(n=5, seed=0):
    """Demonstrations of one curved 2-D motion at different paces and small offsets."""
    rng = np.random.default_rng(seed)
    P, Ts = [], []
    for i in range(n):
        dur = 2.0 + 0.3 * i
        t = np.linspace(0.0, dur, 200)
        s = t / dur
        x = np.c_[np.cos(np.pi * s), 0.5 * np.sin(np.pi * s)] + rng.normal(0, 0.02, 2) * (1 - s)[:, None]
        P.append(x)
        Ts.append(t)
    return P, Ts


@pytest.fixture(scope="module")
def phase_model():
    P, Ts = _curved_demos()
    return TrajectoryModel(mode="phase").fit(P, Ts), P, Ts


def test_phase_generate_is_exact_at_both_ends_and_follows_the_demonstrations(phase_model):
    from gmmkvs_ros.experiments.metrics import shape_error

    m, P, Ts = phase_model
    assert m.theta_divisor_ == 100.0 and m.n_components_ >= 2
    x0 = np.array([1.05, 0.03])
    out = m.generate(x0, dt=0.01)
    np.testing.assert_array_equal(out[0], x0)
    np.testing.assert_array_equal(out[-1], m.target_)
    # every dt, for the mean demonstrated duration (rounded up to a whole dt)
    assert len(out) - 1 == int(np.ceil(m.duration_ / 0.01 - 1e-9))
    assert m.duration_ == pytest.approx(np.mean([t[-1] for t in Ts]))
    # the shape of the demonstrations (they differ by ~2 cm offsets near the start)
    assert np.mean([shape_error(p, out) for p in P]) < 0.03


def test_phase_goal_moves_the_end_and_keeps_the_shape(phase_model):
    from gmmkvs_ros.experiments.metrics import shape_error

    m, P, _ = phase_model
    base = m.generate(P[0][0], 0.01)
    D = np.array([0.1, -0.2])
    moved = m.generate(P[0][0], 0.01, goal=m.target_ + D)
    np.testing.assert_array_equal(moved[-1], m.target_ + D)
    np.testing.assert_array_equal(moved[0], P[0][0])
    # x(u) moves by D b(u): exactly the blend profile
    b = blend_profile(np.minimum(np.arange(len(base)) * 0.01 / m.duration_, 1.0))
    np.testing.assert_allclose(moved - base, b[:, None] * D[None], atol=1e-12)
    assert shape_error(base, moved) < np.linalg.norm(D)


def test_blend_profile():
    u = np.linspace(0, 1, 101)
    b = blend_profile(u)
    assert b[0] == 0.0 and b[-1] == 1.0 and np.all(np.diff(b) >= 0)
    np.testing.assert_allclose(np.gradient(b, u)[[0, -1]], 0.0, atol=2e-3)  # no velocity step
    np.testing.assert_array_equal(blend_profile(u, "linear"), u)
    with pytest.raises(ModelInputError, match="offset_blend"):
        blend_profile(u, "cubic")


def test_state_and_time_generate_end_exactly_at_the_goal(fitted):
    m, P, Ts = fitted
    out = m.generate(P[0][0], dt=0.02)
    np.testing.assert_array_equal(out[0], P[0][0])
    np.testing.assert_array_equal(out[-1], m.target_)
    assert np.linalg.norm(out[-2] - m.target_) <= 1e-3
    g = m.target_ + np.array([0.3, -0.2])
    shifted = m.generate(P[0][0] + [0.3, -0.2], dt=0.02, goal=g)  # the field translates
    np.testing.assert_allclose(shifted[:-1] - [0.3, -0.2], out[:-1], atol=1e-9)
    np.testing.assert_array_equal(shifted[-1], g)
    with pytest.raises(ModelInputError, match="does not come within"):
        m.generate(P[0][0], dt=0.02, max_duration=0.1)
    tm = TrajectoryModel(mode="time", n_components=4).fit(P, Ts)
    o = tm.generate(P[1][0], dt=0.05, goal=[0.1, 0.1])
    np.testing.assert_array_equal(o[0], P[1][0])
    np.testing.assert_array_equal(o[-1], [0.1, 0.1])


@pytest.mark.parametrize("kwargs, match", [
    ({"x0": [1.0]}, "x0"), ({"x0": [np.nan, 0.0]}, "NaN"), ({"dt": 0.0}, "dt"),
    ({"goal": [1.0, 2.0, 3.0]}, "goal"), ({"goal": [np.inf, 0.0]}, "NaN"),
])
def test_bad_generate_input(phase_model, kwargs, match):
    m = phase_model[0]
    args = {"x0": [1.0, 0.0], **kwargs}
    with pytest.raises(ModelInputError, match=match):
        m.generate(**args)


def test_phase_round_trip_and_file_versions(tmp_path, phase_model):
    m = phase_model[0]
    path = tmp_path / "phase.npz"
    m.save(path)
    m2 = TrajectoryModel.load(path)
    assert m2.mode == "phase" and m2.get_params() == m.get_params()
    np.testing.assert_array_equal(m2.generate([1.0, 0.0]), m.generate([1.0, 0.0]))
    assert FILE_VERSION == 2

    # a version-1 file (written before phase mode: no theta_divisor / offset_blend) loads
    P, Ts = demos()
    old = TrajectoryModel(mode="state", n_components=3).fit(P, Ts)
    old.save(tmp_path / "new.npz")

    def to_v1(data):
        h = json.loads(str(data["header"]))
        h["version"] = 1
        del h["params"]["theta_divisor"], h["params"]["offset_blend"]
        data["header"] = np.array(json.dumps(h))

    _rewrite(tmp_path / "new.npz", tmp_path / "v1.npz", to_v1)
    v1 = TrajectoryModel.load(tmp_path / "v1.npz")
    np.testing.assert_array_equal(v1.rollout(P[0][0], 0.02, 50), old.rollout(P[0][0], 0.02, 50))
    np.testing.assert_array_equal(v1.generate(P[0][0]), old.generate(P[0][0]))

    def to_v3(data):
        h = json.loads(str(data["header"]))
        h["version"] = 3
        data["header"] = np.array(json.dumps(h))

    _rewrite(tmp_path / "new.npz", tmp_path / "v3.npz", to_v3)
    with pytest.raises(ModelFileError, match="version 3 is not supported.*retrain"):
        TrajectoryModel.load(tmp_path / "v3.npz")


def test_without_stabilizer_is_the_same_mixture_with_the_plain_field(fitted):
    m, P, _ = fitted
    plain = m.without_stabilizer()
    assert plain.stabilizer_ is None and m.stabilizer_ is not None
    np.testing.assert_array_equal(plain.means_, m.means_)
    X = np.concatenate(P)[::40]
    np.testing.assert_allclose(plain.predict_velocity(X), m.predict_velocity(X, raw=True))
    with pytest.raises(ModelInputError):
        TrajectoryModel(mode="phase").fit(*_curved_demos()).without_stabilizer()


def test_package_face_exports_the_public_api():
    from gmmkvs_ros.core import TrajectoryModel as TM, select_k

    assert TM is TrajectoryModel and callable(select_k)


def test_start_phase_nearest_continues_from_half_way(phase_model):
    m, P, _ = phase_model
    near = TrajectoryModel(mode="phase", start_phase="nearest").fit(P, phase_model[2])
    mid = near.predict([0.5])[0]
    cont = near.generate(mid, dt=0.01)
    full = m.generate(P[0][0], dt=0.01)
    np.testing.assert_array_equal(cont[0], mid)
    np.testing.assert_array_equal(cont[-1], near.target_)
    assert 0.4 * len(full) < len(cont) < 0.6 * len(full)  # only the remaining half
    assert len(m.generate(mid, dt=0.01)) == len(full)  # "zero": the whole motion again
    with pytest.raises(ModelInputError, match="start_phase"):
        TrajectoryModel(mode="phase", start_phase="middle").fit(P, phase_model[2])
