"""The accuracy protocols of gmmkvs_ros.experiments.accuracy on real data (small parts)."""
from __future__ import annotations

import numpy as np
import pytest

from gmmkvs_ros.experiments import accuracy as A


def test_lasa_loader_gives_the_bundled_demonstrations():
    T, P = A.load_lasa("Angle")
    assert len(P) == 7 and all(p.shape == (1000, 2) for p in P)
    assert all(t[0] == 0.0 and np.all(np.diff(t) > 0) for t in T)
    np.testing.assert_allclose([p[-1] for p in P], 0.0, atol=1e-9)  # goal at the origin
    with pytest.raises(ValueError, match="unknown LASA shape"):
        A.load_lasa("Multi_Models_1")


def test_default_follows_lasa_demonstrations_and_ends_at_the_goal():
    keep = {}
    rows = A.run_lasa(("default", "dmp"), ("Sine", "Worm"), keep=keep)
    s = A.summarise(rows, ("default", "dmp"))
    d = s["default"]
    assert d["n"] == 14 and d["failed"] == 0 and d["at_goal_fraction"] == 1.0
    assert d["max_duration_ratio"] <= 1.5
    # within 25 % of the DMP's error on these two shapes (the full run: docs/accuracy.md)
    assert d["mean_shape_error"] <= 1.25 * s["dmp"]["mean_shape_error"]
    assert d["mean_shape_error"] < 2.0  # mm; the shapes are ~45 mm wide
    out = keep["Sine/default/0"]
    T, P = A.load_lasa("Sine")
    np.testing.assert_array_equal(out[0], P[0][0])


def test_arm_leave_one_out_reports_floors_and_lift():
    names, T, X, _ = A.arm_tool_demos()
    assert len(X) == 9
    sub = [0, 2, 4, 6, 8]
    rows = A.run_arm_loo([T[i] for i in sub], [X[i] for i in sub], ("default",))
    s = A.summarise(rows, ("default",))["default"]
    assert s["at_goal_fraction"] == 1.0
    assert s["mean_floor_fade"] < s["mean_floor"]  # the faded floor is the stricter one
    assert s["mean_shape_error"] < 2.5 * s["mean_floor_fade"]
    assert 0.0 <= s["mean_lift_error"] < 60.0
