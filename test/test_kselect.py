"""Tests of gmmkvs_ros.learning.kselect: KVS (eq. 7), elbow, BIC, overflow safety, bad input."""
import json

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from gmmkvs_ros.learning.kselect import (
    KSelection,
    SelectionInputError,
    select_k,
    slope_rule,
    slope_rule_log,
    smp_literal,
    smp_log,
)
from hypothesis_profiles import examples


def blobs(k, n_per=60, dim=2, sep=12.0, seed=0):
    """k unit-variance clusters on a well separated grid (3 per row)."""
    rng = np.random.default_rng(seed)
    grid = np.array([[i % 3, i // 3] + [0] * (dim - 2) for i in range(k)], float) * sep
    return np.concatenate([c + rng.normal(size=(n_per, dim)) for c in grid])


def simplex_blobs(k, n_per=60, sep=12.0, seed=0):
    """k clusters at the vertices of a regular simplex: every pair equally far apart,
    so even the plain SSE elbow has one unambiguous answer."""
    rng = np.random.default_rng(seed)
    return np.concatenate([sep * np.eye(k)[i] + rng.normal(size=(n_per, k)) for i in range(k)])


@pytest.mark.parametrize("k", [3, 4, 5, 6])
def test_kvs_recovers_planted_k(k):
    X = simplex_blobs(k, seed=k)
    sel = select_k(X, k_max=10)
    assert sel.k == k
    assert sel.method == "kvs" and sel.rule == "min"
    assert sel.ks.tolist() == list(range(1, 11))
    assert len(sel.sse_per_cluster) == 10
    assert [len(s) for s in sel.sse_per_cluster] == list(range(1, 11))
    assert np.allclose([s.sum() for s in sel.sse_per_cluster], sel.sse_total)
    assert sel.centers.shape == (k, k) and sel.labels.shape == (X.shape[0],)


@pytest.mark.parametrize("method", ["elbow", "bic"])
def test_other_methods_recover_planted_k(method):
    X = simplex_blobs(4, seed=11)
    assert select_k(X, k_max=8, method=method).k == 4


def test_kvs_recovers_planted_k_on_grid_where_elbow_fails():
    # 2 x 2 grid: merging neighbours first makes the SSE elbow read k = 2
    X = blobs(4, seed=11)
    assert select_k(X, k_max=8, method="elbow").k == 2
    assert select_k(X, k_max=8).k == 4


def test_literal_slope_rule_available():
    X = blobs(4, seed=2)
    sel = select_k(X, k_max=8, rule="slope")
    assert sel.rule == "slope"
    assert sel.k == slope_rule(sel.scores) + 1


@settings(max_examples=examples(200))
@given(
    sse=st.lists(st.floats(0.0, 50.0), min_size=3, max_size=12),
    theta=st.floats(0.05, 100.0),
    seed=st.integers(0, 1000),
)
def test_literal_and_log_domain_agree_where_literal_is_finite(sse, theta, seed):
    # A decreasing SSE curve split randomly into k clusters for k = 1..K.
    rng = np.random.default_rng(seed)
    totals = np.sort(np.asarray(sse))[::-1]
    per_k = [rng.dirichlet(np.ones(k)) * totals[k - 1] for k in range(1, len(totals) + 1)]
    literal = np.array([smp_literal(s, theta) for s in per_k])
    assume(np.all(np.isfinite(literal)))
    logs = np.array([smp_log(s, theta) for s in per_k])
    assert np.allclose(logs, np.log(literal), rtol=1e-12, atol=1e-12)
    second = literal[2:] - 2 * literal[1:-1] + literal[:-2]
    top = np.sort(second)[-2:] if second.size > 1 else second
    # exact ties within rounding could legitimately break either way
    assume(second.size == 1 or top[1] - top[0] > 1e-9 * max(1.0, abs(top[1])))
    assert slope_rule(literal) == slope_rule_log(logs)
    assert int(np.argmin(literal)) == int(np.argmin(logs))


def test_real_curves_literal_and_safe_agree_and_overflow_cannot_decide():
    X = blobs(5, seed=4)
    base = select_k(X, k_max=10, scale="none")
    for theta in [0.5, 2.0, 10.0, 50.0, 200.0, 2000.0]:
        literal = np.array([smp_literal(s, theta) for s in base.sse_per_cluster])
        for rule in ("min", "slope"):
            # same clustering, different theta/rule: only the criterion is recomputed
            sel = select_k(X, k_max=10, theta=theta, rule=rule, scale="none")
            assert np.array_equal(sel.sse_total, base.sse_total)
            assert np.all(np.isfinite(sel.log_scores))
            if np.all(np.isfinite(literal)):
                expect = np.argmin(literal) if rule == "min" else slope_rule(literal)
                assert sel.k == expect + 1
    # theta this small overflows exp literally, the log domain still decides
    sel = select_k(X, k_max=10, theta=1e-3, scale="none")
    assert not np.all(np.isfinite([smp_literal(s, 1e-3) for s in sel.sse_per_cluster]))
    assert np.all(np.isfinite(sel.log_scores)) and 1 <= sel.k <= 10


@pytest.mark.parametrize("scale", ["standard", "none"])
@pytest.mark.parametrize("method", ["kvs", "elbow"])
def test_auto_theta_is_scale_invariant(scale, method):
    rng = np.random.default_rng(7)
    X = np.concatenate([blobs(4, seed=7), rng.normal(scale=4.0, size=(30, 2))])
    a = select_k(X, k_max=10, method=method, scale=scale)
    b = select_k(X * 1000.0, k_max=10, method=method, scale=scale)
    assert a.k == b.k
    if method == "kvs":
        assert np.allclose(a.log_scores, b.log_scores, rtol=1e-6)


def test_standard_scaling_ignores_column_units():
    X = blobs(4, seed=9)
    Y = X * np.array([1000.0, 0.01])
    assert select_k(Y, k_max=8).k == select_k(X, k_max=8).k == 4
    assert np.allclose(select_k(Y, k_max=8).centers[:, 0] / 1000.0,
                       select_k(X, k_max=8).centers[:, 0], atol=1e-6)


def test_numeric_theta_is_kept():
    sel = select_k(blobs(3), k_max=6, theta=5.0)
    assert sel.theta == 5.0


def test_auto_theta_resolved():
    X = blobs(3)
    sel = select_k(X, k_max=6, theta_divisor=4.0)
    assert sel.theta == pytest.approx(sel.sse_total[0] / 4.0)


def test_fewer_restarts_choose_same_k_as_naive_loop():
    X = np.concatenate([blobs(5, seed=3), np.random.default_rng(3).normal(scale=6, size=(60, 2))])
    ours = select_k(X, k_max=10, scale="none")
    sse_naive = []
    with threadpool_limits(1):
        for k in range(1, 11):
            km = KMeans(k, n_init=10, random_state=0).fit(X)
            d2 = ((X - km.cluster_centers_[km.labels_]) ** 2).sum(1)
            sse_naive.append(np.bincount(km.labels_, d2, minlength=k))
    naive_k = int(np.argmin([smp_log(s, sse_naive[0].sum() / 8.0) for s in sse_naive])) + 1
    assert ours.k == naive_k


def test_to_dict_is_json_and_round_trips():
    sel = select_k(blobs(3), k_max=6, theta=1e-3, scale="none")
    d = json.loads(json.dumps(sel.to_dict(), allow_nan=False))
    back = KSelection.from_dict(d)
    assert back.k == sel.k and back.theta == sel.theta
    assert np.array_equal(back.log_scores, sel.log_scores)
    assert np.array_equal(back.scores, sel.scores)  # inf where exp overflows
    for a, b in zip(back.sse_per_cluster, sel.sse_per_cluster):
        assert np.array_equal(a, b)


GOOD = np.random.default_rng(0).normal(size=(40, 2))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(X=GOOD[:5], k_max=6), "distinct"),
        (dict(X=np.repeat(GOOD[:3], 5, axis=0), k_max=4), "distinct"),
        (dict(X=np.vstack([GOOD, [[np.nan, 0.0]]])), "NaN or inf"),
        (dict(X=np.vstack([GOOD, [[np.inf, 0.0]]])), "NaN or inf"),
        (dict(X=GOOD[:1], k_max=1), "at least 2"),
        (dict(X=GOOD[:, 0]), "2-D"),
        (dict(X=GOOD, theta=0.0), "theta"),
        (dict(X=GOOD, theta=-1.0), "theta"),
        (dict(X=GOOD, theta=float("nan")), "theta"),
        (dict(X=GOOD, theta="big"), "theta"),
        (dict(X=GOOD, method="silhouette"), "method"),
        (dict(X=GOOD, rule="knee"), "rule"),
        (dict(X=GOOD, scale="minmax"), "scale"),
        (dict(X=GOOD, k_max=0), "k_max"),
        (dict(X=GOOD, k_max=2.5), "k_max"),
        (dict(X=GOOD, k_max=2, rule="slope"), "k_max >= 3"),
        (dict(X=GOOD, k_max=2, method="elbow"), "k_max >= 3"),
        (dict(X=GOOD, theta_divisor="10"), "theta_divisor"),
        (dict(X=GOOD, n_init=0), "n_init"),
        (dict(X=[["a", "b"], ["c", "d"]]), "numeric"),
    ],
)
def test_bad_input_raises_clear_value_error(kwargs, match):
    kwargs = dict(kwargs)  # the parametrize dict is shared: a rerun must find X again
    X = kwargs.pop("X")
    with pytest.raises(SelectionInputError, match=match) as info:
        select_k(X, **kwargs)
    assert isinstance(info.value, ValueError)


def test_prefix_seeded_path_equals_explicit_restarts():
    """The one-fit-per-k path gives what n_init explicit KMeans(init=prefix) fits give."""
    from sklearn.cluster import kmeans_plusplus
    from sklearn.utils import check_random_state

    from gmmkvs_ros.learning.kselect import _kmeans_path

    X = np.concatenate([blobs(5, seed=1), np.random.default_rng(1).normal(scale=5, size=(80, 2))])
    seeds = check_random_state(4).randint(np.iinfo(np.int32).max, size=3)
    inits = [kmeans_plusplus(X, 9, random_state=int(s), n_local_trials=2 + int(np.log(9)))[0]
             for s in seeds]
    with threadpool_limits(1):
        sse, _, _ = _kmeans_path(X, 9, 4, 3, 300)
        for k in range(1, 10):
            best = min(KMeans(k, init=init[:k], n_init=1).fit(X).inertia_ for init in inits)
            assert sse[k - 1].sum() == pytest.approx(best, rel=1e-9)


# ---------------------------------------------------------------- edges (issue 15)
def _planted(units=(1.0, 1.0, 1.0), seed=5):
    """Four clusters far from the origin: X (240, 3), centres (4, 3), noise sd ``units``
    per column; the centres are 12 sd apart (in column 2 only two of them)."""
    rng = np.random.default_rng(seed)
    u = np.asarray(units)
    centres = np.array([[100.0, -2.0, 5e3], [112.0, -2.0, 5e3], [100.0, 10.0, 5e3],
                        [106.0, 4.0, 5e3 + 12.0]])
    centres = centres.mean(axis=0) + (centres - centres.mean(axis=0)) * u  # 12 sd apart
    X = np.concatenate([c + rng.normal(size=(60, 3)) * u for c in centres])
    return X, centres


@pytest.mark.parametrize("scale, units", [("standard", (1.0, 0.05, 40.0)), ("standard", (1.0, 1.0, 1.0)),
                                          ("none", (1.0, 1.0, 1.0))])
def test_centres_are_the_planted_centres_in_data_units(scale, units):
    X, centres = _planted(units)
    sel = select_k(X, k_max=8, scale=scale)
    assert sel.k == 4
    # each found centre is within 4 standard errors (sd / sqrt(60) per axis) of its own
    # planted centre, in the units of X
    z = (sel.centers[:, None, :] - centres[None, :, :]) / np.asarray(units)
    d = np.linalg.norm(z, axis=2)
    assert sorted(np.argmin(d, axis=1).tolist()) == [0, 1, 2, 3]
    assert np.max(np.abs(z[np.arange(4), np.argmin(d, axis=1)])) < 4.0 / np.sqrt(60.0)
    # and the centre of each label is the mean of its points (the clustering's own centres)
    for lab in range(4):
        np.testing.assert_allclose(sel.centers[lab], X[sel.labels == lab].mean(axis=0), atol=1e-6)


def test_k_max_equal_to_the_number_of_distinct_points_is_accepted():
    X = np.repeat(np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0], [5.0, 30.0]]), 8, axis=0)
    sel = select_k(X, k_max=5)
    assert sel.ks.tolist() == [1, 2, 3, 4, 5]
    assert sel.sse_total[-1] == pytest.approx(0.0, abs=1e-9)  # one cluster per distinct point
    with pytest.raises(SelectionInputError, match="k_max=6 exceeds the 5 distinct points"):
        select_k(X, k_max=6)


@pytest.mark.parametrize("scale", ["standard", "none"])
def test_constant_data_uses_the_theta_fallback(scale):
    """Every row identical: SSE(k=1) = 0 makes the auto theta 0; the documented fallback
    theta = 1 keeps the scores finite and k = 1 with the centre at the data."""
    X = np.tile([[3.0, -7.5, 1e4]], (25, 1))
    sel = select_k(X, k_max=1, scale=scale)
    assert sel.k == 1 and sel.theta == 1.0
    assert np.all(np.isfinite(sel.log_scores))
    np.testing.assert_allclose(sel.centers, [[3.0, -7.5, 1e4]])
    with pytest.raises(SelectionInputError, match="k_max=2 exceeds the 1 distinct points"):
        select_k(X, k_max=2, scale=scale)


def test_constant_column_is_kept_in_data_units():
    X, centres = _planted()
    X = np.column_stack([X, np.full(len(X), -42.0)])
    sel = select_k(X, k_max=8)
    assert sel.k == 4
    np.testing.assert_allclose(sel.centers[:, 3], -42.0)


def test_reported_rule_per_method():
    """What KSelection.rule says matches what chose k: kvs with its rule (default "min"),
    the elbow with the slope rule on SSE, BIC with none."""
    X = blobs(3, n_per=20)
    assert select_k(X, k_max=5, method="kvs", random_state=0).rule == "min"
    assert select_k(X, k_max=5, method="elbow", random_state=0).rule == "slope"
    assert select_k(X, k_max=5, method="bic", random_state=0).rule is None


def test_kvs_choose_default_rule_is_min():
    from gmmkvs_ros.learning.kselect import kvs_choose

    sel = select_k(blobs(4, n_per=20), k_max=6, random_state=0)
    k_default, log_default = kvs_choose(sel.sse_per_cluster, sel.theta)
    k_min, log_min = kvs_choose(sel.sse_per_cluster, sel.theta, "min")
    assert k_default == k_min == sel.k == 4
    np.testing.assert_array_equal(log_default, log_min)


def test_input_messages_name_the_problem_exactly():
    X = GOOD.copy()
    X[[3, 7], 1] = np.nan
    X[7, 0] = np.inf  # one row with two bad values counts once
    with pytest.raises(SelectionInputError,
                       match=r"^X contains NaN or inf in 2 row\(s\); remove or interpolate"):
        select_k(X)
    with pytest.raises(SelectionInputError, match=r"^X has no columns; pass at least one feature$"):
        select_k(np.zeros((5, 0)))


def test_standardize_without_columns():
    from gmmkvs_ros.learning.kselect import standardize

    Xs, mean, scale = standardize(np.zeros((4, 0)))
    assert Xs.shape == (4, 0) and mean.shape == scale.shape == (0,)


def test_smallest_accepted_inputs():
    """Two rows are enough for k_max = 1; the slope rules need k_max = 3, not more."""
    assert select_k(GOOD[:2], k_max=1).k == 1
    assert select_k(blobs(2, n_per=20), k_max=3, method="elbow", random_state=0).ks.tolist() == [1, 2, 3]
    assert select_k(blobs(2, n_per=20), k_max=3, rule="slope", random_state=0).rule == "slope"


def test_bic_is_reproducible_with_its_random_state():
    X = blobs(3, n_per=20)
    a = select_k(X, k_max=5, method="bic", random_state=3)
    b = select_k(X, k_max=5, method="bic", random_state=3)
    np.testing.assert_array_equal(a.scores, b.scores)
