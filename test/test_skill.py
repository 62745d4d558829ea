"""Tests of gmmkvs_ros.robot.skill.MotionSkill: both learning spaces, rejections, files."""
from __future__ import annotations

import numpy as np
import pytest

from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.robot.spaces import PlanningError
from gmmkvs_ros.learning.errors import ModelFileError
from gmmkvs_ros.learning.model import TrajectoryModel
from gmmkvs_ros.robot.skill import MotionSkill, SkillInputError
from gmmkvs_ros.robot.timing import load_joint_limits
from gmmkvs_ros.data.paths import config_path
from safety_oracle import check_trajectory, load_oracle_limits

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
PLACE = np.array([0.6, -0.1, 1.5, 0.2, 1.4, 0.3])
KIN = ArmKinematics()
LIM = load_joint_limits()
ORACLE = load_oracle_limits()


def _oracle(plan, q0, vs=0.3, as_=0.3):
    """The independent oracle's verdict on a plan (plan() already ran the project's gate,
    so re-running that gate here would check nothing). 0.3 / 0.3 and the 0.02 rad margin
    are config/joint_limits.yaml's defaults, the ones plan() uses when given none."""
    tr = plan.trajectory
    verdict = check_trajectory(tr.joint_names, tr.times, tr.positions, tr.velocities,
                               tr.accelerations, q0, ORACLE, velocity_scaling=vs,
                               acceleration_scaling=as_, position_margin=0.02)
    assert verdict.ok, verdict.violations
    return verdict


def min_jerk(q0, q1, duration=2.5, rate=50.0):
    t = np.linspace(0.0, duration, int(duration * rate) + 1)
    s = t / duration
    b = 10 * s**3 - 15 * s**4 + 6 * s**5
    return t, q0 + np.outer(b, q1 - q0)


def demos(n=4, seed=0):
    rng = np.random.default_rng(seed)
    times, pos = [], []
    for _ in range(n):
        t, q = min_jerk(READY + rng.normal(0.0, 0.15, 6), PLACE)
        times.append(t)
        pos.append(q + rng.normal(0.0, 2e-4, q.shape))
    return times, pos


@pytest.fixture(scope="module")
def cart() -> MotionSkill:
    return MotionSkill(space="cartesian", n_components=3, random_state=0).fit(*demos())


@pytest.fixture(scope="module")
def joint() -> MotionSkill:
    return MotionSkill(space="joint", n_components=3, random_state=0).fit(*demos())


def test_cartesian_plan_is_validated_and_follows_the_learned_path(cart):
    plan = cart.plan(READY, velocity_scaling=0.5, acceleration_scaling=0.5)
    tr = plan.trajectory
    assert tr.joint_names == JOINT_NAMES
    _oracle(plan, READY, 0.5, 0.5)
    assert plan.validation.ok
    # ends at the learned target (tool position, metres)
    assert plan.final_distance < 1e-4
    np.testing.assert_allclose(KIN.fk(tr.positions[-1])[:3, 3], cart.model_.target_, atol=1e-4)
    # the joint path realises the tool path exactly, with the demonstrated final orientation
    np.testing.assert_allclose(KIN.fk_positions(plan.joint_path), plan.tool_path, atol=1e-5)
    R_end = KIN.fk(plan.joint_path[-1])[:3, :3]
    np.testing.assert_allclose(R_end, cart.held_orientation_, atol=1e-4)
    np.testing.assert_allclose(plan.joint_path[0], READY, atol=1e-9)
    assert set(plan.timings) == {"rollout", "ik", "timing", "validation", "workspace"}
    # the learned target is the demonstrations' mean final tool position
    finals = np.array([KIN.fk(q[-1])[:3, 3] for q in demos()[1]])
    np.testing.assert_allclose(cart.model_.target_, finals.mean(axis=0), atol=1e-3)


def test_cartesian_orientation_start_holds_the_start_orientation():
    skill = MotionSkill(space="cartesian", n_components=3, orientation="start").fit(*demos())
    plan = skill.plan(READY)
    Rs = KIN.fk_poses(plan.joint_path)[:, :3, :3]
    np.testing.assert_allclose(Rs, np.broadcast_to(KIN.fk(READY)[:3, :3], Rs.shape), atol=1e-4)


def test_joint_plan_reaches_target(joint):
    q0 = READY + np.array([0.05, -0.05, 0.02, 0.0, 0.03, -0.04])
    plan = joint.plan(q0)
    assert plan.tool_path is None
    assert plan.final_distance < 1e-6
    np.testing.assert_allclose(plan.trajectory.positions[-1], joint.model_.target_, atol=1e-9)
    np.testing.assert_allclose(plan.trajectory.positions[0], q0)
    _oracle(plan, q0)


@pytest.mark.parametrize("space", ["cartesian", "joint"])
def test_fast_demonstrations_still_give_a_valid_trajectory(space):
    """0.6 rad in 80 ms is far above the limits: the path is kept, the timing is new."""
    times, pos = [], []
    rng = np.random.default_rng(2)
    for _ in range(4):
        t, q = min_jerk(READY + rng.normal(0.0, 0.25, 6), PLACE, duration=0.08, rate=200.0)
        times.append(t)
        pos.append(q + rng.normal(0.0, 2e-4, q.shape))
    skill = MotionSkill(space=space, n_components=2).fit(times, pos)
    plan = skill.plan(READY, velocity_scaling=0.5, acceleration_scaling=0.5)
    _oracle(plan, READY, 0.5, 0.5)
    assert plan.trajectory.duration > 0.5  # re-timed within the limits, not 80 ms
    steps = np.linalg.norm(np.diff(plan.tool_path if space == "cartesian" else plan.joint_path,
                                   axis=0), axis=1)
    assert steps.max() <= (0.005 if space == "cartesian" else 0.02) + 1e-12


def test_kvs_selection_inside_the_skill():
    skill = MotionSkill(space="cartesian", n_components="kvs", k_max=5).fit(*demos(3, seed=4))
    assert skill.model_.selection_ is not None
    assert 1 <= skill.model_.n_components_ <= 5


def _cartesian_model(end: np.ndarray, start: np.ndarray) -> TrajectoryModel:
    """A state-mode TrajectoryModel on straight tool lines start -> end (metres)."""
    rng = np.random.default_rng(1)
    times, pos = [], []
    for _ in range(3):
        t = np.linspace(0.0, 2.0, 101)
        s = t / 2.0
        b = 10 * s**3 - 15 * s**4 + 6 * s**5
        x0 = start + rng.normal(0.0, 0.01, 3)
        times.append(t)
        pos.append(x0 + np.outer(b, end - x0))
    return TrajectoryModel(n_components=2, random_state=0).fit(pos, times)


def test_unreachable_target_is_a_clear_error_not_a_truncated_trajectory(cart):
    skill = MotionSkill(space="cartesian", n_components=3).fit(*demos())
    x_ready = KIN.fk(READY)[:3, 3]
    skill.model_ = _cartesian_model(np.array([1.4, 0.3, 0.4]), x_ready)  # 1.4 m: out of reach
    with pytest.raises(PlanningError, match="IK failed|singularity") as info:
        skill.plan(READY)
    assert "point" in str(info.value)


def test_path_through_a_singularity_is_refused():
    skill = MotionSkill(space="cartesian", n_components=3).fit(*demos())
    # straight up to the fully stretched arm (elbow angle 0): manipulability -> 0
    q_stretched = np.array([0.0, 0.0, 0.0, 0.43, 1.57, 0.0])
    x_end = KIN.fk(q_stretched)[:3, 3]
    skill.model_ = _cartesian_model(x_end, KIN.fk(READY)[:3, 3])
    with pytest.raises(PlanningError, match="singularity") as info:
        skill.plan(READY)
    assert "manipulability" in str(info.value) or "IK failed" in str(info.value)


def test_start_outside_or_near_limits_refused(cart, joint):
    q = READY.copy()
    q[0] = 3.1
    for skill in (cart, joint):
        with pytest.raises(PlanningError, match="outside its limits"):
            skill.plan(q)
    q[0] = 3.05 - 0.01
    with pytest.raises(PlanningError, match="within"):
        joint.plan(q)
    with pytest.raises(PlanningError, match="6 finite"):
        joint.plan(np.full(6, np.nan))


def test_jump_threshold_rejects_whole_path():
    skill = MotionSkill(space="cartesian", n_components=3, max_joint_step=1e-4).fit(*demos())
    with pytest.raises(PlanningError, match="jumps"):
        skill.plan(READY)


def test_tool_offset_changes_the_learned_space():
    offset = (0.0, 0.0, 0.12)
    skill = MotionSkill(space="cartesian", n_components=3, tool_offset=offset).fit(*demos())
    k = ArmKinematics(tool_offset=offset)
    plan = skill.plan(READY)
    np.testing.assert_allclose(k.fk_positions(plan.joint_path), plan.tool_path, atol=1e-5)
    assert np.linalg.norm(skill.model_.target_ - KIN.fk(PLACE)[:3, 3]) > 0.05


def test_save_load_round_trip(cart, tmp_path):
    f = tmp_path / "skill.npz"
    cart.save(f)
    back = MotionSkill.load(f)
    assert back.space == "cartesian" and back.tool_offset == cart.tool_offset
    np.testing.assert_allclose(back.held_orientation_, cart.held_orientation_)
    meta = back.model_.metadata_["skill"]
    assert meta["joint_names"] == list(JOINT_NAMES) and len(meta["urdf"]["sha256"]) == 64
    a, b = cart.plan(READY), back.plan(READY)
    np.testing.assert_allclose(a.trajectory.positions, b.trajectory.positions)
    np.testing.assert_allclose(a.trajectory.times, b.trajectory.times)


def test_load_refuses_other_arm_and_plain_model(cart, tmp_path):
    f = tmp_path / "skill.npz"
    cart.save(f)
    other = config_path("aubo_c5.urdf").read_text().replace('xyz="0.408 0 0"', 'xyz="0.5 0 0"')
    with pytest.raises(ModelFileError, match="different arm"):
        MotionSkill.load(f, urdf=other)
    plain = tmp_path / "plain.npz"
    cart.model_.save(plain, metadata={})
    with pytest.raises(ModelFileError, match="MotionSkill"):
        MotionSkill.load(plain)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(space="task"), "space"),
        (dict(orientation="free"), "orientation"),
        (dict(max_joint_step=0.0), "max_joint_step"),
        (dict(limit_margin=0.001), "limit_margin"),
        (dict(tool_offset=(0.0, 0.1)), "tool_offset"),
        (dict(mode="time"), "mode"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(SkillInputError, match=match):
        MotionSkill(**kwargs).fit(*demos(2))


def test_bad_demonstrations():
    t, q = demos(2)
    with pytest.raises(SkillInputError, match="shape"):
        MotionSkill().fit(t, [x[:, :5] for x in q])
    with pytest.raises(SkillInputError, match="one times array"):
        MotionSkill().fit(t[:1], q)
    with pytest.raises(SkillInputError, match="not fitted"):
        MotionSkill().plan(READY)


def test_sample_demonstrations_plan_from_every_start_in_reasonable_time():
    """The shipped samples (msg_samples/): a plan from each demonstration's start is valid
    and not slowed down by the rollout's slow creep towards the target (regression: the
    micrometre steps of that creep once stretched one motion to 23 s)."""
    from gmmkvs_ros.data.demos import read_demonstrations
    from gmmkvs_ros.data.paths import samples_dir

    demos_ = read_demonstrations(samples_dir() / "demos")
    skill = MotionSkill(space="cartesian", n_components=5).fit(
        [d.times for d in demos_], [d.positions for d in demos_])
    for d in demos_:
        q0 = d.positions[0]
        plan = skill.plan(q0)
        _oracle(plan, q0)
        length = np.linalg.norm(np.diff(plan.tool_path, axis=0), axis=1).sum()
        # ~0.8-1.6 m of tool path at the default 0.3 scalings: a few seconds, not tens
        assert plan.trajectory.duration < 8.0 * length + 2.0, (plan.trajectory.duration, length)
        steps = np.linalg.norm(np.diff(plan.tool_path, axis=0), axis=1)
        assert steps.max() <= 0.005 + 1e-12 and steps.min() > 0.001


def test_default_is_phase_mode_and_state_mode_stays_selectable(cart):
    assert MotionSkill().mode == "phase" and cart.model_.mode == "phase"
    st = MotionSkill(space="cartesian", n_components=3, mode="state").fit(*demos())
    assert st.model_.mode == "state" and st.model_.stabilizer_ is not None
    plan = st.plan(READY)
    assert plan.validation.ok and plan.final_distance < 1e-4


def test_plan_to_a_goal_set_at_run_time(cart):
    base = cart.plan(READY)
    goal = cart.model_.target_ + np.array([0.0, -0.05, 0.03])
    plan = cart.plan(READY, goal=goal)
    assert plan.validation.ok
    np.testing.assert_allclose(KIN.fk(plan.trajectory.positions[-1])[:3, 3], goal, atol=1e-4)
    assert plan.final_distance < 1e-4
    np.testing.assert_allclose(plan.tool_path[-1], goal, atol=1e-12)
    # the motion keeps its shape: the paths differ by at most the shift
    from gmmkvs_ros.experiments.metrics import shape_error
    assert shape_error(base.tool_path, plan.tool_path) < 0.06
    for bad, match in [([0.1, 0.2], "3 finite"), ([np.nan, 0.0, 0.3], "3 finite"),
                       ([1.5, 0.0, 0.3], "outside the arm's reachable workspace")]:
        with pytest.raises(PlanningError, match=match):
            cart.plan(READY, goal=bad)


def test_joint_goal(joint):
    goal = PLACE + 0.05
    plan = joint.plan(READY, goal=goal)
    np.testing.assert_allclose(plan.trajectory.positions[-1], goal, atol=1e-9)
    with pytest.raises(PlanningError, match="6 finite"):
        joint.plan(READY, goal=[0.3, 0.0, 0.3])


def test_version1_skill_file_loads_as_state_mode(tmp_path):
    import json as _json

    st = MotionSkill(space="cartesian", n_components=3, mode="state").fit(*demos())
    f = tmp_path / "skill.npz"
    st.save(f)
    with np.load(f, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = _json.loads(str(data["metadata"]))
    meta["skill"]["version"] = 1
    del meta["skill"]["mode"]
    h = _json.loads(str(data["header"]))
    h["version"] = 1
    del h["params"]["theta_divisor"], h["params"]["offset_blend"]
    data["metadata"] = np.array(_json.dumps(meta))
    data["header"] = np.array(_json.dumps(h))
    old = tmp_path / "v1.npz"
    with open(old, "wb") as fh:
        np.savez(fh, **data)
    back = MotionSkill.load(old)
    assert back.mode == "state"
    np.testing.assert_allclose(back.plan(READY).trajectory.positions,
                               st.plan(READY).trajectory.positions)
