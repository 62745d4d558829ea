"""Tests of gmmkvs_ros.core.metrics (paper eqs. 15-16)."""
import numpy as np
import pytest

from gmmkvs_ros.core.metrics import MetricsError, evaluate, final_distance, mae, point_errors, rmse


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
