"""The benchmark systems and the protocol's fixed demonstrations and test starts."""
import numpy as np
import pytest

from gmmkvs_ros.experiments import systems as S


def test_system1_integrator_matches_closed_form():
    sysm = S.get_system(1)
    for x0 in ([0.5, 1.5], [-1.5, 1.5], [0.9, 0.6]):
        num = S.simulate(sysm, x0)
        exact = S.system1_exact(x0, sysm.sample_times)
        assert np.max(np.abs(num - exact)) < 1e-8


@pytest.mark.parametrize("name", list(S.SYSTEMS))
def test_rhs_matches_paper_equations(name):
    sysm = S.get_system(name)
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, size=(20, 2))
    x1, x2 = X.T
    expected = {
        "system1": np.column_stack([-x1 + 2 * x1**2 * x2, -x2]),
        "system2": np.column_stack([-x2, x1 - x1**3 - x2]),
        "system3": np.column_stack([-x1, -x1 + (x2 - np.pi) * np.sin(x2)]),
    }[name]
    np.testing.assert_allclose(sysm.velocity(X), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sysm.velocity([[0.0, 0.0]]), [[0.0, 0.0]], atol=1e-15)


@pytest.mark.parametrize("name", list(S.SYSTEMS))
def test_demonstrations_follow_the_protocol(name):
    sysm = S.get_system(name)
    times, positions = S.demonstrations(sysm)
    assert len(times) == len(positions) == 8
    n_learn = (sysm.n_samples - 1) // sysm.learn_every + 1
    for t, p, x0 in zip(times, positions, sysm.demo_starts):
        assert t.shape == (n_learn,) and p.shape == (n_learn, 2)
        np.testing.assert_allclose(np.diff(t), sysm.dt * sysm.learn_every)
        np.testing.assert_array_equal(p[0], x0)
        assert sysm.in_window(p)
        assert np.linalg.norm(p[-1]) < 2e-3  # converged to the origin by T
    t_all, p_all = S.demonstrations(sysm, learned_only=False)
    np.testing.assert_array_equal(p_all[0][:: sysm.learn_every], positions[0])
    # deterministic: same arrays on a second call
    _, again = S.demonstrations(sysm)
    for a, b in zip(positions, again):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", list(S.SYSTEMS))
def test_test_starts_inside_outside_and_converging(name):
    sysm = S.get_system(name)
    lo, hi = S.collection_box(sysm)
    starts = S.test_starts(sysm)
    assert [s["number"] for s in starts] == list(
        range(sysm.first_test_number, sysm.first_test_number + 6)
    )
    _, demos = S.demonstrations(sysm, learned_only=False)
    samples = np.vstack(demos)
    for s in starts:
        # "not on a demonstration": at least 0.02 from every demonstrated sample
        assert np.linalg.norm(samples - s["start"], axis=1).min() > 0.02, s
        inside = bool(np.all((s["start"] >= lo) & (s["start"] <= hi)))
        assert inside == (s["where"] == "inside"), s
        y = S.simulate(sysm, s["start"])
        assert sysm.in_window(y)
        assert np.linalg.norm(y[-1]) < 2e-3


def test_numbers_cover_1_to_18():
    nums = [s["number"] for name in S.SYSTEMS for s in S.test_starts(name)]
    assert sorted(nums) == list(range(1, 19))


def test_demonstration_sets_and_lookup():
    sets = S.demonstration_sets([1, "system2", "3"])
    assert list(sets) == ["system1", "system2", "system3"]
    assert S.get_system("2") is S.SYSTEMS["system2"]
    assert S.get_system(S.SYSTEMS["system3"]) is S.SYSTEMS["system3"]
    d = S.get_system(1).to_dict()
    assert d["number"] == 1 and len(d["demo_starts"]) == 8


def test_bad_input_raises_clear_errors():
    with pytest.raises(S.BenchmarkSystemError, match="unknown benchmark system"):
        S.get_system(4)
    with pytest.raises(S.BenchmarkSystemError, match="2 finite numbers"):
        S.simulate(1, [np.nan, 0.0])
    with pytest.raises(S.BenchmarkSystemError, match="increasing"):
        S.simulate(1, [0.1, 0.1], times=np.array([0.0, 0.2, 0.1]))
    with pytest.raises(ValueError, match="basin"):
        S.simulate(1, [1.5, 1.5])  # x1 x2 > 1: finite escape time
