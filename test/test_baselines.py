"""DMP baseline (movement_primitives) wrapper."""
import numpy as np
import pytest

from gmmkvs_ros.experiments import systems as S
from gmmkvs_ros.experiments.baselines import DMPBaseline, DMPBaselineError


@pytest.fixture(scope="module")
def sys2():
    sysm = S.get_system(2)
    times, positions = S.demonstrations(sysm)
    full_t, full_p = S.demonstrations(sysm, learned_only=False)
    return sysm, times, positions, full_p


def test_reproduces_its_own_demonstrations(sys2):
    sysm, times, positions, full_p = sys2
    dmp = DMPBaseline().fit(times, positions)
    for i in (0, 4, 7):
        assert dmp.teacher_index(positions[i][0]) == i
        y = dmp.rollout(positions[i][0], sysm.dt, sysm.n_samples - 1, goal=np.zeros(2))
        assert y.shape == (sysm.n_samples, 2)
        np.testing.assert_array_equal(y[0], positions[i][0])
        err = np.linalg.norm(y - full_p[i], axis=1)
        assert err.mean() < 0.01 and err.max() < 0.03


def test_starting_at_rest_misses_the_fast_first_phase():
    # System 1's demonstrations start at full speed: the teacher's start velocity matters.
    sysm = S.get_system(1)
    times, positions = S.demonstrations(sysm)
    _, full_p = S.demonstrations(sysm, learned_only=False)
    errs = {}
    for sv in ("teacher", "zero"):
        dmp = DMPBaseline(start_velocity=sv).fit(times, positions)
        y = dmp.rollout(positions[0][0], sysm.dt, sysm.n_samples - 1, goal=np.zeros(2))
        errs[sv] = np.linalg.norm(y - full_p[0], axis=1).mean()
    assert errs["teacher"] < 0.05 < errs["zero"]


def test_new_start_converges_to_goal_and_runs_past_duration(sys2):
    sysm, times, positions, _ = sys2
    dmp = DMPBaseline().fit(times, positions)
    x0 = np.array([0.95, 0.1])
    y = dmp.rollout(x0, 0.01, 2 * (sysm.n_samples - 1), goal=np.zeros(2))
    assert np.all(np.isfinite(y)) and np.linalg.norm(y[-1]) < 1e-2
    # nearest teacher: the demonstration with the closest start
    d = np.linalg.norm(dmp.demo_starts_ - x0, axis=1)
    assert dmp.teacher_index(x0) == int(np.argmin(d))


def test_mean_teacher_and_determinism(sys2):
    sysm, times, positions, _ = sys2
    a = DMPBaseline(teacher="mean").fit(times, positions)
    b = DMPBaseline(teacher="mean").fit(times, positions)
    assert a.teacher_index([0.3, 0.3]) == 0
    ya = a.rollout([0.3, 0.3], 0.01, 300)
    np.testing.assert_array_equal(ya, b.rollout([0.3, 0.3], 0.01, 300))
    np.testing.assert_allclose(a.goal_, np.mean([p[-1] for p in positions], axis=0))


def test_works_in_three_dimensions_with_uneven_time_stamps():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.004, 0.006, size=400))
    t -= t[0]
    s = t / t[-1]
    p = np.column_stack([0.3 * (1 - s), 0.1 * np.sin(np.pi * s), 0.2 * (1 - s) ** 2])
    dmp = DMPBaseline().fit([t], [p])
    y = dmp.rollout(p[0], 0.005, 400, goal=p[-1])
    assert y.shape == (401, 3)
    assert np.linalg.norm(y[-1] - p[-1]) < 0.01


@pytest.mark.parametrize(
    "kwargs, times, positions, match",
    [
        ({}, [], [], "at least one demonstration"),
        ({}, [np.arange(5.0)], [np.zeros((4, 2))], "same n"),
        ({}, [np.arange(2.0)], [np.zeros((2, 2))], "at least 3"),
        ({}, [np.arange(5.0)], [np.full((5, 2), np.nan)], "NaN"),
        ({}, [np.array([0, 1, 1, 2, 3.0])], [np.zeros((5, 2))], "strictly increasing"),
        ({}, [np.arange(5.0)] * 2, [np.zeros((5, 2)), np.zeros((5, 3))], "dimensions"),
        ({"teacher": "best"}, [np.arange(5.0)], [np.zeros((5, 2))], "teacher="),
        ({"start_velocity": "x"}, [np.arange(5.0)], [np.zeros((5, 2))], "start_velocity="),
        ({"n_weights_per_dim": 0}, [np.arange(5.0)], [np.zeros((5, 2))], "n_weights_per_dim"),
    ],
)
def test_bad_input(kwargs, times, positions, match):
    with pytest.raises(DMPBaselineError, match=match):
        DMPBaseline(**kwargs).fit(times, positions)


def test_bad_queries(sys2):
    _, times, positions, _ = sys2
    with pytest.raises(DMPBaselineError, match="not fitted"):
        DMPBaseline().rollout([0, 0], 0.01, 10)
    dmp = DMPBaseline().fit(times, positions)
    with pytest.raises(DMPBaselineError, match="x0 must be 2"):
        dmp.rollout([0, 0, 0], 0.01, 10)
    with pytest.raises(DMPBaselineError, match="dt must be"):
        dmp.rollout([0, 0], 0.0, 10)
    with pytest.raises(DMPBaselineError, match="n_steps"):
        dmp.rollout([0, 0], 0.01, -1)
