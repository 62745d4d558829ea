"""Trajectory safety properties (issue 7 item 3), CI profile.

1. The independent oracle (test/safety_oracle.py) is itself tested: it passes a motion
   built to be within limits and flags each kind of injected violation, so a green
   property test means something.
2. Hypothesis property: for random trained models (normal and adversarial) and random
   start states, whatever ``MotionSkill.plan`` returns passes the oracle, and every
   refusal is a ``PlanningError`` with a reason. ``validate_joint_trajectory`` is
   checked against the oracle on the same trajectories (the gate must not be laxer).

The CI profile runs a few dozen examples; bench/trajectory_safety.py runs >= 1000.
Set GMMKVS_SAFETY_EXAMPLES to change the CI count.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gmmkvs_ros.robot import gate, timing
from hypothesis_profiles import examples
from safety_cases import ModelSpec, run_case
from safety_oracle import DRIVER_JOINTS, LIMITS_YAML, OracleLimits, check_trajectory, load_oracle_limits

LIM = OracleLimits(
    lower=np.full(6, -3.05),
    upper=np.full(6, 3.05),
    velocity=np.array([2.566, 2.566, 2.566, 3.107, 3.107, 3.107]),
    acceleration=np.full(6, 5.0),
)


def _min_jerk_traj(q0, q1, T, period=0.01):
    """A min-jerk motion sampled with exact velocities and accelerations."""
    t = np.arange(0.0, T + 1e-12, period)
    t[-1] = T
    s = t / T
    d = (q1 - q0)[None, :]
    p = q0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    v = d * ((30 * s**2 - 60 * s**3 + 30 * s**4) / T)[:, None]
    a = d * ((60 * s - 180 * s**2 + 120 * s**3) / T**2)[:, None]
    return t, p, v, a


Q0 = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
Q1 = Q0 + np.array([0.5, 0.3, -0.4, 0.2, -0.1, 0.6])


def _check(t, p, v, a, q_now=Q0, vs=1.0, as_=1.0, margin=0.0, names=DRIVER_JOINTS):
    return check_trajectory(names, t, p, v, a, q_now, LIM, velocity_scaling=vs,
                            acceleration_scaling=as_, position_margin=margin)


# ---------------------------------------------------------------- oracle self-tests
@pytest.mark.parametrize("with_acc", [False, True])
def test_oracle_accepts_a_motion_within_limits(with_acc):
    t, p, v, a = _min_jerk_traj(Q0, Q1, 3.0)
    verdict = _check(t, p, v, a if with_acc else None)
    assert verdict.ok, verdict.violations
    # min-jerk peak speed is 1.875 * distance / T: the oracle must see it
    expected = np.max(1.875 * np.abs(Q1 - Q0) / 3.0 / LIM.velocity)
    assert verdict.max_velocity_ratio == pytest.approx(expected, rel=1e-3)


def test_oracle_flags_too_fast_for_the_scaling():
    t, p, v, a = _min_jerk_traj(Q0, Q1, 3.0)
    verdict = _check(t, p, v, a, vs=0.1)
    assert not verdict.ok and any("velocity" in r for r in verdict.violations)


def test_oracle_flags_acceleration_between_waypoints():
    # waypoints every 0.5 s: positions fine, but the cubic between them accelerates hard
    t, p, v, _ = _min_jerk_traj(Q0, Q1, 0.6, period=0.3)
    verdict = _check(t, p, v, None, as_=0.2)
    assert not verdict.ok and any("acceleration" in r for r in verdict.violations)


def test_oracle_flags_overshoot_between_waypoints():
    # two waypoints just inside the limit with a large velocity: the cubic overshoots it
    q_a = Q0.copy()
    q_a[0] = 2.95
    q_b = q_a.copy()
    q_b[0] = 3.0
    t = np.array([0.0, 1.0, 2.0])
    p = np.vstack([q_a, q_b, q_b])
    v = np.zeros((3, 6))
    v[1, 0] = 0.4  # moving outward at the waypoint 3.0: overshoots 3.05 before stopping
    verdict = _check(t, p, v, None, q_now=q_a, vs=1.0, as_=10.0)
    assert not verdict.ok and any("position leaves" in r for r in verdict.violations)


def test_oracle_flags_the_jump_from_the_current_state():
    t, p, v, a = _min_jerk_traj(Q0, Q1, 3.0)
    far = Q0 + 0.2  # the arm is somewhere else: first point at t=0 is a jump
    verdict = _check(t, p, v, a, q_now=far)
    assert not verdict.ok and any("jump" in r for r in verdict.violations)
    # the same offset reached by an approach segment that is too short: velocity violated
    t2 = t + 0.05
    verdict2 = _check(t2, p, v, a, q_now=far)
    assert not verdict2.ok and any("velocity" in r for r in verdict2.violations)
    # whatever the first time: a slow approach nobody planned is flagged too, from 1.001 x
    # the start tolerance (the gate refuses it with "start:")
    for ratio, flagged in ((0.999, False), (1.001, True)):
        near = Q0.copy()
        near[4] += ratio * 0.01
        slow = _check(t + 2.0, p, v, a, q_now=near)
        assert any("unplanned approach" in r for r in slow.violations) == flagged, slow.violations
        assert slow.ok != flagged, slow.violations


def test_oracle_flags_nonzero_final_velocity_nan_and_names():
    t, p, v, a = _min_jerk_traj(Q0, Q1, 3.0)
    v2 = v.copy()
    v2[-1, 3] = 0.01
    assert any("final velocity" in r for r in _check(t, p, v2, None).violations)
    p2 = p.copy()
    p2[10, 2] = np.nan
    assert any("non-finite" in r for r in _check(t, p2, v, a).violations)
    bad_names = ("a", "b", "c", "d", "e", "f")
    assert not _check(t, p, v, a, names=bad_names).ok
    t3 = t.copy()
    t3[5] = t3[4]
    assert any("strictly increasing" in r for r in _check(t3, p, v, a).violations)


def test_oracle_reorders_joints_by_name():
    t, p, v, a = _min_jerk_traj(Q0, Q1, 3.0)
    perm = [5, 4, 3, 2, 1, 0]
    names = tuple(DRIVER_JOINTS[i] for i in perm)
    verdict = _check(t, p[:, perm], v[:, perm], a[:, perm], names=names)
    assert verdict.ok, verdict.violations


def test_oracle_reads_the_shipped_limits():
    assert LIMITS_YAML.is_file()
    lim = load_oracle_limits()
    assert np.allclose(lim.lower, -3.05) and np.allclose(lim.upper, 3.05)
    assert np.all(lim.velocity <= np.array([2.566] * 3 + [3.107] * 3) + 1e-12)
    assert np.all(lim.acceleration > 0) and np.all(np.isfinite(lim.acceleration))


# ------------------------------------------------------- property over the planner
# One seed in CI: 8 distinct models (4 kinds x 2 spaces), each fitted once and cached. A
# joint-space fit of the "normal" demos takes ~10 s here (the stabiliser's Powell search),
# so more seeds would cost CI minutes; bench/trajectory_safety.py runs 10 seeds x k choices.
MODEL_SEEDS = st.just(0)


@settings(max_examples=examples(int(os.environ.get("GMMKVS_SAFETY_EXAMPLES", "30"))))
@given(
    seed=MODEL_SEEDS,
    kind=st.sampled_from(["normal", "few_points", "fast", "target_near_limit"]),
    space=st.sampled_from(["joint", "cartesian"]),
    start_kind=st.sampled_from(["demo_region", "near_limit", "singular", "anywhere", "outside_limits"]),
    start_seed=st.integers(0, 2**16),
    vs=st.sampled_from([0.1, 0.5, 1.0]),
    as_=st.sampled_from([0.1, 0.5, 1.0]),
)
def test_whatever_the_planner_returns_is_safe(seed, kind, space, start_kind, start_seed, vs, as_):
    spec = ModelSpec(seed=seed, kind=kind, space=space, n_components="kvs")
    res = run_case(spec, start_kind, start_seed, vs, as_)
    assert res.outcome in ("passed", "rejected", "train_rejected"), (spec, start_kind, start_seed, res)
    if start_kind == "outside_limits":
        assert res.outcome != "passed", "a start outside the hard limits must be refused"


def test_gate_is_not_laxer_than_the_oracle():
    """Trajectories the oracle rejects are also rejected by validate_joint_trajectory."""
    limits = timing.load_joint_limits()
    t, p, v, a = _min_jerk_traj(Q0, Q1, 3.0)
    t = t + 0.01  # the gate also refuses a first point at 0 s (stricter than the oracle)
    full = dict(velocity_scaling=1.0, acceleration_scaling=1.0)
    base = timing.JointTrajectory(joint_names=DRIVER_JOINTS, times=t, positions=p, velocities=v,
                                  accelerations=a)
    assert gate.validate_joint_trajectory(base, limits, Q0, **full).ok
    lim = load_oracle_limits()
    bad = []
    v2 = v.copy()
    v2[-1, 0] = 0.05
    bad.append(("final velocity", timing.JointTrajectory(DRIVER_JOINTS, t, p, v2, a)))
    t3, p3, v3, a3 = _min_jerk_traj(Q0, Q1, 0.2)
    bad.append(("too fast", timing.JointTrajectory(DRIVER_JOINTS, t3 + 0.01, p3, v3, a3)))
    bad.append(("jump", timing.JointTrajectory(DRIVER_JOINTS, t - 0.01, p + 0.3, v, a)))
    p4 = p.copy()
    p4[50, 1] = np.inf
    bad.append(("inf", timing.JointTrajectory(DRIVER_JOINTS, t, p4, v, a)))
    # between-waypoint overshoot past the margin (waypoints themselves inside)
    q_a = Q0.copy()
    q_a[0] = 2.95
    q_b = q_a.copy()
    q_b[0] = 3.02
    v5 = np.zeros((3, 6))
    v5[1, 0] = 0.4
    bad.append(("overshoot", timing.JointTrajectory(
        DRIVER_JOINTS, np.array([1.0, 2.0, 3.0]), np.vstack([q_a, q_b, q_b]), v5, None)))
    # too short an approach from a distant current state
    bad.append(("approach", timing.JointTrajectory(DRIVER_JOINTS, t, p + 0.2, v, a)))
    for label, tr in bad:
        q_now = q_a if label == "overshoot" else Q0
        oracle = check_trajectory(tr.joint_names, tr.times, tr.positions, tr.velocities,
                                  tr.accelerations, q_now, lim, velocity_scaling=1.0,
                                  acceleration_scaling=1.0, position_margin=limits.position_margin,
                                  start_tolerance=limits.start_tolerance)
        assert not oracle.ok, f"oracle passed the {label} case"
        rep = gate.validate_joint_trajectory(tr, limits, q_now, **full)
        assert not rep.ok, label
        assert rep.reasons and all(isinstance(r, str) and r for r in rep.reasons), label


@pytest.mark.parametrize("space", ["cartesian", "joint"])
def test_a_normal_request_is_planned_and_passes_the_oracle(space):
    """Control: the property above is not vacuous; an ordinary request yields a trajectory."""
    res = run_case(ModelSpec(seed=0, kind="normal", space=space, n_components="kvs"),
                   "demo_region", 1, 0.5, 0.5)
    assert res.outcome == "passed", res


@settings(max_examples=examples(int(os.environ.get("GMMKVS_GATE_EXAMPLES", "150"))))
@given(
    seed=st.integers(0, 2**31 - 1),
    duration=st.floats(0.3, 5.0),
    period=st.sampled_from([0.005, 0.01, 0.05, 0.2, 0.5]),
    offset=st.sampled_from([0.0, 0.0, 0.003, 0.02]),
    vel_noise=st.sampled_from([0.0, 0.0, 0.0, 1e-3, 0.05]),
    with_acc=st.booleans(),
    near_limit=st.booleans(),
    vs=st.sampled_from([0.1, 0.5, 1.0]),
    as_=st.sampled_from([0.1, 0.5, 1.0]),
)
def test_whatever_the_gate_accepts_the_oracle_accepts(seed, duration, period, offset, vel_noise,
                                                       with_acc, near_limit, vs, as_):
    """validate_joint_trajectory against the oracle on random, often borderline trajectories.

    Min-jerk motions of random length and waypoint period, with noise on the waypoint
    velocities (overshoot between waypoints), a random distance between the measured state
    and the first point, optionally ending next to a limit: if the gate says ok, the
    independent oracle must too. (Out of 3000 such cases drawn outside hypothesis: the gate
    accepted 524, the oracle all of those; the gate refused 52 the oracle would pass.)
    """
    limits = timing.load_joint_limits()
    rng = np.random.default_rng(seed)
    q0 = Q0 + rng.normal(0.0, 0.2, 6)
    q1 = q0 + rng.normal(0.0, 0.3, 6)
    if near_limit:
        j = int(rng.integers(0, 6))
        q1[j] = 3.05 - limits.position_margin - rng.uniform(0.0, 0.01)
    t, p, v, a = _min_jerk_traj(q0, q1, duration, period)
    t = t + max(period, 1e-3)
    v = v + rng.normal(0.0, vel_noise, v.shape) * (np.arange(len(t)) < len(t) - 1)[:, None]
    q_now = q0 + rng.normal(0.0, offset, 6)
    tr = timing.JointTrajectory(DRIVER_JOINTS, t, p, v, a if with_acc else None)
    rep = gate.validate_joint_trajectory(tr, limits, q_now, velocity_scaling=vs,
                                           acceleration_scaling=as_)
    if not rep.ok:
        assert rep.reasons and all(r for r in rep.reasons)
        return
    verdict = check_trajectory(DRIVER_JOINTS, t, p, v, a if with_acc else None, q_now,
                               load_oracle_limits(), velocity_scaling=vs, acceleration_scaling=as_,
                               position_margin=limits.position_margin,
                               start_tolerance=limits.start_tolerance)
    assert verdict.ok, verdict.violations
