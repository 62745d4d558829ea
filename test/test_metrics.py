"""Tests of gmmkvs_ros.experiments.metrics (paper eqs. 15-16)."""
import numpy as np
import pytest

from gmmkvs_ros.experiments.metrics import MetricsError, evaluate, final_distance, mae, point_errors, rmse


def test_one_dimensional_is_paper_formula():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    yh = np.array([0.5, 1.0, 1.0, 3.5])
    assert mae(y, yh) == pytest.approx(np.mean(np.abs(y - yh)))
    assert rmse(y, yh) == pytest.approx(np.sqrt(np.mean((y - yh) ** 2)))


def test_multidimensional_uses_euclidean_point_distance():
    y = np.zeros((2, 2))
    yh = np.array([[3.0, 4.0], [0.0, 0.0]])
    assert np.allclose(point_errors(y, yh), [5.0, 0.0])
    assert mae(y, yh) == pytest.approx(2.5)
    assert rmse(y, yh) == pytest.approx(np.sqrt(12.5))


def test_evaluate_overall_and_final_distance():
    rng = np.random.default_rng(1)
    y = rng.normal(size=(50, 3))
    yh = y + rng.normal(scale=0.1, size=y.shape)
    res = evaluate(y, yh, target=np.zeros(3))
    assert res["overall"] == pytest.approx((res["mae"] + res["rmse"]) / 2)
    assert res["final_distance"] == pytest.approx(np.linalg.norm(yh[-1]))
    assert res["rmse"] >= res["mae"]
    # default target: the reference's last point
    assert evaluate(y, yh)["final_distance"] == pytest.approx(np.linalg.norm(yh[-1] - y[-1]))


def test_identical_trajectories_have_zero_error():
    y = np.arange(12.0).reshape(6, 2)
    assert evaluate(y, y.copy())["overall"] == 0.0


@pytest.mark.parametrize(
    "y,yh,match",
    [
        (np.zeros((3, 2)), np.zeros((4, 2)), "same shape"),
        (np.zeros((0, 2)), np.zeros((0, 2)), "empty"),
        (np.array([[np.nan, 0.0]]), np.zeros((1, 2)), "NaN"),
    ],
)
def test_bad_inputs(y, yh, match):
    with pytest.raises(MetricsError, match=match):
        evaluate(y, yh)


def test_final_distance_shape_mismatch():
    with pytest.raises(MetricsError, match="do not match"):
        final_distance(np.zeros((3, 2)), np.zeros(3))


# ----------------------------------------------------------------- accuracy metrics
from gmmkvs_ros.experiments.metrics import (  # noqa: E402
    arrival_time,
    nearest_demo_floor,
    peak_error,
    resample_arc_length,
    shape_error,
    swept_error_area,
)


def _line(n=11):
    return np.c_[np.linspace(0.0, 1.0, n), np.zeros(n)]


def test_shape_error_ignores_pace_but_not_geometry():
    y = _line(11)
    u = np.linspace(0.0, 1.0, 57) ** 2  # same path, different (uneven) sampling
    assert shape_error(y, np.c_[u, np.zeros_like(u)]) == pytest.approx(0.0, abs=1e-12)
    assert shape_error(y, y + [0.0, 0.3]) == pytest.approx(0.3)
    pts = resample_arc_length(np.repeat(y, 3, axis=0), 5)  # duplicate points are harmless
    np.testing.assert_allclose(pts[:, 0], [0, 0.25, 0.5, 0.75, 1.0])


def test_swept_error_area_is_the_area_between_time_aligned_motions():
    y = _line(11)  # 1 x 0.5 rectangle between y and y + 0.5
    assert swept_error_area(y, y + [0.0, 0.5], dt=0.1) == pytest.approx(0.5)
    assert swept_error_area(y, y, 0.1) == 0.0
    # time-aligned: the same arc at half speed sweeps area against the demonstration
    arc = np.c_[np.cos(np.linspace(0, np.pi, 11)), np.sin(np.linspace(0, np.pi, 11))]
    slow = np.c_[np.cos(np.linspace(0, np.pi, 21)), np.sin(np.linspace(0, np.pi, 21))]
    assert shape_error(arc, slow) < 0.01  # same arc (chords of 11 vs 21 vertices)
    assert swept_error_area(arc, slow, 0.1) > 0.5
    # in 3-D the same rectangle has the same area
    y3 = np.c_[y, np.zeros(11)]
    assert swept_error_area(y3, y3 + [0.0, 0.0, 0.5], 0.1) == pytest.approx(0.5)


def test_arrival_peak_and_floor():
    y = _line(11)
    assert arrival_time(y, 0.1, [1.0, 0.0], 0.05) == pytest.approx(1.0)
    assert arrival_time(y, 0.1, [5.0, 0.0], 0.05) == float("inf")
    up = np.c_[y, 0.1 * np.sin(np.linspace(0, np.pi, 11))]
    assert peak_error(up, np.c_[y, np.zeros(11)]) == pytest.approx(0.1)
    # the floor is the nearest other demo after moving it to the test start
    test = up
    near = up + [0.0, 0.0, 0.02]  # same shape, 2 cm higher: shift floor 0
    far = np.c_[y, 0.3 * np.sin(np.linspace(0, np.pi, 11))]
    f, i = nearest_demo_floor(test, [far, near])
    assert i == 1 and f == pytest.approx(0.0, abs=1e-12)
    f_fade, _ = nearest_demo_floor(test, [far, near], adapt="fade")
    assert 0.0 < f_fade < 0.02  # faded: starts at the test start, ends where it ended
    with pytest.raises(MetricsError):
        nearest_demo_floor(test, [])
    with pytest.raises(MetricsError):
        shape_error(y, np.full((3, 2), np.nan))
