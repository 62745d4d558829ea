"""robot/spaces.py: the two learning spaces behind one interface, chosen once by MotionSkill."""
from __future__ import annotations

import numpy as np
import pytest

from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.robot.skill import MotionSkill
from gmmkvs_ros.robot.spaces import (
    CartesianSpace,
    JointSpace,
    PlanningError,
    make_space,
    resample_path,
)
from gmmkvs_ros.robot.timing import load_joint_limits

KIN = ArmKinematics(tool_offset=(0.0, 0.0, 0.1))
LIM = load_joint_limits(kinematics=KIN)
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])


def _demos(n=3, m=120, seed=0):
    rng = np.random.default_rng(seed)
    end = READY + np.array([0.3, 0.1, -0.2, 0.1, 0.0, 0.2])
    times, qs = [], []
    for i in range(n):
        start = READY + rng.normal(0.0, 0.03, 6)
        s = np.linspace(0.0, 1.0, m)[:, None]
        w = s * s * (3 - 2 * s)
        times.append(np.linspace(0.0, 2.0, m))
        qs.append(start + w * (end - start))
    return times, qs


@pytest.mark.parametrize("name, cls, dim", [("cartesian", CartesianSpace, 3), ("joint", JointSpace, 6)])
def test_make_space_picks_the_class_and_the_width(name, cls, dim):
    sp = make_space(name, KIN, LIM, 0.05)
    assert isinstance(sp, cls) and sp.name == name and sp.dim == dim
    Q = KIN.random_configurations(4, rng=1, margin=0.3)
    X = sp.to_model(Q)
    assert X.shape == (4, dim)
    np.testing.assert_allclose(sp.to_model(Q[0]), X[0])
    # reporting: tool positions by FK whatever the space
    np.testing.assert_allclose(sp.tool_positions(Q), KIN.fk_positions(Q))
    np.testing.assert_allclose(sp.model_to_tool(X), KIN.fk_positions(Q), atol=1e-12)
    with pytest.raises(ValueError, match="space must be one of"):
        make_space("polar", KIN, LIM, 0.05)


def test_cartesian_round_trip_through_ik():
    sp = make_space("cartesian", KIN, LIM, 0.05, orientation="start")
    q0 = READY
    p0 = sp.to_model(q0)
    path = p0 + np.linspace(0.0, 1.0, 40)[:, None] * np.array([0.05, -0.03, 0.04])
    Q, tool = sp.from_model(path, q0)
    assert tool is path and Q.shape == (40, 6)
    np.testing.assert_allclose(KIN.fk_positions(Q), path, atol=1e-5)
    # the start orientation is held along the path
    R0 = KIN.fk(q0)[:3, :3]
    for q in Q[::13]:
        np.testing.assert_allclose(KIN.fk(q)[:3, :3], R0, atol=1e-4)
    assert sp.distance(Q[-1], path[-1]) < 1e-5


def test_cartesian_refuses_an_unreachable_path_and_goal():
    sp = make_space("cartesian", KIN, LIM, 0.05)
    far = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, 3.1]])
    with pytest.raises(PlanningError, match="IK failed at path point 0"):
        sp.from_model(far, READY)
    with pytest.raises(PlanningError, match="outside the arm's reachable workspace"):
        sp.check_goal([0.0, 0.0, 3.0], READY, READY)
    with pytest.raises(PlanningError, match=r"3 finite numbers, \[x, y, z\]"):
        sp.check_goal([0.1, 0.2], READY, READY)


def test_joint_space_is_the_identity_and_checks_the_goal_margin():
    sp = make_space("joint", KIN, LIM, 0.05)
    path = np.linspace(READY, READY + 0.2, 11)
    Q, tool = sp.from_model(path, READY)
    assert Q is path and tool is None
    assert sp.distance(READY, READY + np.array([0.3, 0.4, 0, 0, 0, 0])) == pytest.approx(0.5)
    near = LIM.upper - 0.01
    with pytest.raises(PlanningError, match="the goal comes within 0.05 rad"):
        sp.check_goal(near, READY, READY)
    with pytest.raises(PlanningError, match="6 finite numbers"):
        sp.check_goal([0.0] * 5, READY, READY)


def test_resample_path_keeps_the_ends_and_the_spacing():
    rng = np.random.default_rng(3)
    P = np.cumsum(rng.uniform(0.0, 0.01, (50, 3)), axis=0)
    R = resample_path(P, 0.004)
    np.testing.assert_array_equal(R[0], P[0])
    np.testing.assert_array_equal(R[-1], P[-1])
    assert np.linalg.norm(np.diff(R, axis=0), axis=1).max() <= 0.004 + 1e-12


@pytest.mark.parametrize("space", ["cartesian", "joint"])
def test_the_skill_uses_its_space_and_a_loaded_skill_gets_the_same_one(space, tmp_path):
    T, Q = _demos()
    skill = MotionSkill(space=space, n_components=2, tool_offset=(0.0, 0.0, 0.1)).fit(T, Q)
    assert skill.space_.name == space
    # the model was fitted on the space's features
    np.testing.assert_allclose(skill.model_.target_,
                               np.mean([skill.space_.to_model(q[-1]) for q in Q], axis=0))
    skill.save(tmp_path / "s.npz")
    back = MotionSkill.load(tmp_path / "s.npz")
    assert type(back.space_) is type(skill.space_)
    if space == "cartesian":
        np.testing.assert_allclose(back.space_.held_orientation, skill.held_orientation_)
    else:
        assert back.held_orientation_ is None
    a, b = skill.plan(Q[0][0]), back.plan(Q[0][0])
    np.testing.assert_array_equal(a.trajectory.positions, b.trajectory.positions)


@pytest.mark.parametrize("space, unit, axes, scale", [
    ("cartesian", "mm", ("x", "y", "z"), 1000.0),
    ("joint", "rad", ("shoulder", "upperArm", "foreArm"), 1.0),
])
def test_the_training_plot_draws_what_the_space_says(space, unit, axes, scale, tmp_path, monkeypatch):
    """app/plots.py takes units, axes and scale from the space (it has no space branch):
    tool paths in mm, or the first three joints in rad."""
    from gmmkvs_ros.app import plots
    from gmmkvs_ros.data.arm import JOINT_NAMES
    from gmmkvs_ros.data.demonstration import Demonstration

    T, Q = _demos()
    skill = MotionSkill(space=space, n_components=2, tool_offset=(0.0, 0.0, 0.1)).fit(T, Q)
    assert (skill.space_.plot_unit, skill.space_.plot_axes, skill.space_.plot_scale) == (unit, axes, scale)
    figures = {}
    real_save = plots.save_figure

    def keep(fig, path):  # the real save, keeping the figure to read its axes
        figures[path.name] = fig
        return real_save(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    demos = [Demonstration(times=t, joint_names=JOINT_NAMES, positions=q) for t, q in zip(T, Q)]
    written = plots.plot_training(skill, demos, tmp_path)
    assert [p.name for p in written] == ["reproductions_3d.png"] and written[0].stat().st_size > 0
    ax = figures["reproductions_3d.png"].axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == tuple(f"{a} [{unit}]" for a in axes)
    first = ax.lines[0]  # the first demonstration, grey
    expected = skill.space_.to_model(Q[0])[:, :3] * scale
    np.testing.assert_allclose(first.get_data_3d()[0], expected[:, 0])
    np.testing.assert_allclose(first.get_data_3d()[2], expected[:, 2])
