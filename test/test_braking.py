"""~/stop's braking plan (gmmkvs_ros.robot.braking): it always brakes, within the limits.

The motion is judged independently of the module under test: test/safety_oracle.py's
``sample_motion`` re-derives the controller's interpolation (cubic without accelerations,
quintic with), and the limits come from the oracle's own loader.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gmmkvs_ros.robot.braking import (
    DURATION_MARGIN,
    braking_plan,
    check_braking,
    commanded_state,
)
from gmmkvs_ros.robot.timing import JointTrajectory, load_joint_limits
from gmmkvs_ros.robot.gate import validate_joint_trajectory
from hypothesis_profiles import examples
from safety_oracle import load_oracle_limits, sample_motion

LIM = load_joint_limits()
ORACLE = load_oracle_limits()
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])


def _motions(plan, q, v):
    """Oracle samples of what the controller executes: cubic and quintic first segment."""
    tr = plan.trajectory
    out = []
    for acc in (None, tr.accelerations):
        out.append(sample_motion(tr.times, tr.positions, tr.velocities, acc, q, v, n_sub=400))
    return out


def _assert_brakes(plan, q, v, accel_scaling=1.0):
    """Independent check: within the acceleration limits, speed never increases, no joint
    reverses, a joint at rest stays put, at rest at the end."""
    amax = np.asarray(ORACLE.acceleration) * accel_scaling
    for t, p, vel, acc in _motions(plan, q, v):
        assert np.all(np.abs(acc) <= amax * (1 + 1e-6)), np.max(np.abs(acc) / amax)
        speed = np.abs(vel)
        assert np.all(np.diff(speed, axis=0) <= 1e-9 * (1 + np.abs(v))), "a joint speeds up"
        assert np.all(vel * np.sign(v) >= -1e-9), "a joint reverses"
        still = v == 0.0
        assert np.all(np.abs(p[:, still] - q[still]) <= 1e-12), "a joint at rest moves"
        np.testing.assert_allclose(vel[-1], 0.0, atol=1e-12)
        np.testing.assert_allclose(p[-1], plan.stop_positions, atol=1e-12)
    # the last point is at rest and the plan passes its own gate
    assert np.all(plan.trajectory.velocities[-1] == 0.0)
    assert np.all(plan.trajectory.accelerations[-1] == 0.0)
    report = check_braking(plan.trajectory, q, v, LIM, acceleration_scaling=accel_scaling)
    assert report.ok, report.reasons


# ---------------------------------------------------------- the three states issue 15 found refused
def test_at_rest_within_0_02_rad_of_a_limit_holds():
    q = READY.copy()
    q[1] = LIM.upper[1] - 0.015
    plan = braking_plan(q, np.zeros(6), LIM)
    assert plan.mode == "hold" and not plan.notes
    np.testing.assert_array_equal(plan.stop_positions, q)
    np.testing.assert_array_equal(plan.trajectory.positions[0], q)
    assert plan.duration == pytest.approx(0.2 * DURATION_MARGIN)
    _assert_brakes(plan, q, np.zeros(6))
    # the normal gate refuses exactly this hold (position margin): the stop has its own gate
    assert "position_limit" in validate_joint_trajectory(plan.trajectory, LIM, q).codes


def test_at_3_02_moving_toward_the_limit_brakes_and_never_reverses():
    q = READY.copy()
    q[0] = 3.02
    v = np.zeros(6)
    v[0] = 0.3
    plan = braking_plan(q, v, LIM)
    assert plan.mode == "brake"
    assert plan.stop_positions[0] > q[0]  # it keeps going forward while braking: no snap back
    _assert_brakes(plan, q, v)
    # the old stop (hold at q) reverses the joint: the stop's gate says so
    hold = JointTrajectory(plan.trajectory.joint_names, np.array([0.2]), q[None], np.zeros((1, 6)),
                           np.zeros((1, 6)))
    assert "reversal:" in " ".join(check_braking(hold, q, v, LIM).reasons)


def test_1_5_rad_s_over_the_scaled_velocity_limit_brakes():
    q = READY.copy()
    v = np.array([1.5, 0.0, -1.5, 0.0, 0.0, 0.0])  # 1.17 x the limit x velocity_scaling 0.5
    assert np.max(np.abs(v) / (LIM.velocity * 0.5)) > 1.0
    plan = braking_plan(q, v, LIM, acceleration_scaling=0.5)
    # the slowest joint to stop sets the time: 1.5 |v| / a at the scaled limit
    assert plan.duration == pytest.approx(1.5 * 1.5 / (3.0 * 0.5) * DURATION_MARGIN)
    _assert_brakes(plan, q, v, accel_scaling=0.5)
    # all joints stop together, on the line they move along
    d = plan.stop_positions - q
    np.testing.assert_allclose(d / np.linalg.norm(d), v / np.linalg.norm(v), atol=1e-12)


# ------------------------------------------------------------------- boundary and over-speed cases
@pytest.mark.parametrize("side", ["upper", "lower"])
def test_exactly_at_a_limit_at_rest_holds(side):
    q = READY.copy()
    q[3] = getattr(LIM, side)[3]
    plan = braking_plan(q, np.zeros(6), LIM)
    assert plan.mode == "hold" and not plan.notes
    _assert_brakes(plan, q, np.zeros(6))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_beyond_a_limit_moving_outward_still_brakes_and_says_so(sign):
    q = READY.copy()
    q[5] = sign * 3.1  # outside the +-3.05 rad limits
    v = np.zeros(6)
    v[5] = sign * 1.0
    plan = braking_plan(q, v, LIM)
    assert plan.mode == "brake"
    assert any("starts outside its limits" in n for n in plan.notes)
    assert any("past its" in n and "wrist3_joint" in n for n in plan.notes)
    _assert_brakes(plan, q, v)


def test_moving_away_from_a_near_limit_has_no_note():
    q = READY.copy()
    q[2] = LIM.upper[2] - 0.001
    v = np.zeros(6)
    v[2] = -0.5
    plan = braking_plan(q, v, LIM)
    assert not plan.notes and plan.stop_positions[2] < q[2]
    _assert_brakes(plan, q, v)


@pytest.mark.parametrize("factor", [0.999, 1.0, 1.001, 2.0, 5.0])
def test_at_and_over_the_velocity_limit(factor):
    v = LIM.velocity * factor * np.array([1, -1, 1, -1, 1, -1])
    plan = braking_plan(READY, v, LIM)
    need = np.max(1.5 * np.abs(v) / LIM.acceleration)
    assert plan.duration == pytest.approx(need * DURATION_MARGIN)
    ratio = check_braking(plan.trajectory, READY, v, LIM).max_acceleration_ratio
    assert ratio == pytest.approx(1.0 / DURATION_MARGIN, rel=1e-6)
    _assert_brakes(plan, READY, v)


def test_tiny_speed_brakes_over_the_minimum_duration():
    v = np.zeros(6)
    v[0] = 1e-9
    plan = braking_plan(READY, v, LIM, min_duration=0.3)
    assert plan.mode == "brake" and plan.duration == pytest.approx(0.3 * DURATION_MARGIN)
    _assert_brakes(plan, READY, v)


@pytest.mark.parametrize("bad", [
    (np.full(6, np.nan), np.zeros(6)), (READY, np.r_[np.inf, np.zeros(5)]), (READY[:5], np.zeros(5)),
])
def test_non_finite_or_short_state_raises(bad):
    with pytest.raises(ValueError):
        braking_plan(bad[0], bad[1], LIM)


@pytest.mark.parametrize("scaling", [0.0, 1.5])
def test_bad_scaling_raises(scaling):
    with pytest.raises(ValueError, match="acceleration_scaling"):
        braking_plan(READY, np.zeros(6), LIM, acceleration_scaling=scaling)


# ------------------------------------------------------------------------- the stop's own gate
def _one_point(q, t, v_end=None, a_end=None):
    z = np.zeros((1, 6))
    return JointTrajectory(tuple(LIM.joint_names), np.array([t]), np.asarray(q, float)[None],
                           z if v_end is None else np.asarray(v_end, float)[None],
                           z.copy() if a_end is None else np.asarray(a_end, float)[None])


def test_check_rejects_each_kind_of_non_braking_motion():
    v = np.array([1.0, 0, 0, 0, 0, 0])
    good = braking_plan(READY, v, LIM)
    T = good.duration
    assert check_braking(good.trajectory, READY, v, LIM).ok
    cases = {
        # too short: the quintic peak is 1.5 |v| / T
        "acceleration_limit": _one_point(READY + 0.5 * v * T / 3, T / 3),
        # a stop point beyond v T / 2: the cubic first speeds up
        "speed_increase": _one_point(READY + 0.9 * v * T, T),
        # behind the arm: it reverses
        "reversal": _one_point(READY - 0.01 * v, T),
        "final_state": _one_point(good.stop_positions, T, v_end=0.01 * v),
        "drift": _one_point(good.stop_positions + np.r_[0, 0.01, 0, 0, 0, 0], T),
    }
    for code, traj in cases.items():
        report = check_braking(traj, READY, v, LIM)
        assert not report.ok and code in {r.split(":")[0] for r in report.reasons}, (code, report)
    # the tighter scaling rejects what the full limits allow
    assert not check_braking(good.trajectory, READY, v, LIM, acceleration_scaling=0.5).ok
    bad_names = JointTrajectory(tuple(LIM.joint_names[:5]) + ("gripper",), good.trajectory.times,
                                good.trajectory.positions, good.trajectory.velocities)
    assert check_braking(bad_names, READY, v, LIM).reasons[0].startswith("joint_names:")
    nan = _one_point(np.r_[np.nan, READY[1:]], T)
    assert check_braking(nan, READY, v, LIM).reasons[0].startswith("non_finite:")
    zero_t = _one_point(good.stop_positions, 0.0)
    assert check_braking(zero_t, READY, v, LIM).reasons[0].startswith("times:")
    z = np.zeros((2, 6))
    repeated_t = JointTrajectory(tuple(LIM.joint_names), np.array([T, T]),
                                 np.vstack([good.stop_positions] * 2), z, z.copy())
    assert check_braking(repeated_t, READY, v, LIM).reasons[0].startswith("times:")
    no_acc = JointTrajectory(tuple(LIM.joint_names), good.trajectory.times,
                             good.trajectory.positions, good.trajectory.velocities, None)
    assert check_braking(no_acc, READY, v, LIM).ok  # cubic only: constant deceleration


# --------------------------------------------------------------------------- property
@settings(max_examples=examples(200), deadline=None)
@given(
    q_frac=st.lists(st.floats(-0.02, 1.02), min_size=6, max_size=6),
    v_frac=st.lists(st.one_of(st.just(0.0), st.floats(-2.0, 2.0)), min_size=6, max_size=6),
    accel_scaling=st.floats(0.05, 1.0),
    min_duration=st.floats(0.01, 1.0),
)
def test_property_every_state_brakes_within_the_limits(q_frac, v_frac, accel_scaling, min_duration):
    q = LIM.lower + np.asarray(q_frac) * (LIM.upper - LIM.lower)  # includes a little outside
    v = np.asarray(v_frac) * LIM.velocity                           # up to 2x the limit
    plan = braking_plan(q, v, LIM, acceleration_scaling=accel_scaling, min_duration=min_duration)
    assert plan.duration >= min_duration
    assert plan.mode == ("hold" if np.all(v == 0) else "brake")
    _assert_brakes(plan, q, v, accel_scaling)


# --------------------------------------------------------------------------- commanded state
def test_commanded_state_follows_the_controller_interpolation():
    rng = np.random.default_rng(3)
    t = np.array([0.3, 0.7, 1.2])
    P = READY + rng.normal(0, 0.05, (3, 6))
    V = np.vstack([rng.normal(0, 0.1, (2, 6)), np.zeros((1, 6))])
    A = np.vstack([rng.normal(0, 0.1, (2, 6)), np.zeros((1, 6))])
    q0, v0 = READY, rng.normal(0, 0.05, 6)
    for acc in (None, A):
        tr = JointTrajectory(tuple(LIM.joint_names), t, P, V, acc)
        ts, ps, vs, _ = sample_motion(t, P, V, acc, q0, v0, n_sub=10)
        for k in range(0, len(ts), 7):
            q, v = commanded_state(tr, q0, v0, float(ts[k]))
            np.testing.assert_allclose(q, ps[k], atol=1e-9)
            np.testing.assert_allclose(v, vs[k], atol=1e-9)
        q, v = commanded_state(tr, q0, v0, 5.0)
        np.testing.assert_array_equal(q, P[-1]) and np.testing.assert_array_equal(v, 0.0)
        q, v = commanded_state(tr, q0, v0, -1.0)
        np.testing.assert_array_equal(q, q0) and np.testing.assert_array_equal(v, v0)


# ----------------------------------------- the stop's gate against the oracle, segment by segment
def _oracle_codes(tr, q, v, accel_scaling=1.0):
    """Codes the independent oracle finds, or None when a case is too close to call."""
    amax = np.asarray(ORACLE.acceleration) * accel_scaling
    codes = set()
    t, P, V = tr.times, tr.positions, tr.velocities
    # what the controller may execute: quintic throughout when the points carry
    # accelerations, the first segment possibly cubic (a driver without acceleration state)
    runs = ([(t, P, V, None)] if tr.accelerations is None
            else [(t, P, V, tr.accelerations), (t[:1], P[:1], V[:1], None)])
    for run in runs:
        _, p, vel, a = sample_motion(*run, q, v, n_sub=400)
        ratio = float(np.max(np.abs(a) / amax))
        rise = float(np.max(np.diff(np.abs(vel), axis=0)))
        back = float(np.min(vel * np.sign(v)))
        if 0.97 < ratio < 1.03 or 1e-12 < rise < 1e-3 or -1e-3 < back < -1e-12:
            return None
        codes |= {c for c, bad in (("acceleration_limit", ratio > 1.0),
                                   ("speed_increase", rise > 1e-12),
                                   ("reversal", back < -1e-12)) if bad}
    return codes


@pytest.mark.parametrize("with_acc", [True, False], ids=["quintic", "cubic"])
def test_check_agrees_with_the_oracle_on_perturbed_plans(with_acc):
    """One- to four-point near-braking trajectories, cubic (no accelerations) or quintic:
    check_braking's verdict matches the oracle's on every case clear of a boundary."""
    rng = np.random.default_rng(5)
    seen = {"ok": 0, "acceleration_limit": 0, "speed_increase": 0, "reversal": 0}
    compared = 0
    for _ in range(150):
        v = rng.uniform(-1.0, 1.0, 6) * LIM.velocity * (rng.random(6) < 0.7)
        if not np.any(v):
            continue
        ideal = braking_plan(READY, v, LIM)
        T = ideal.duration * rng.uniform(0.5, 1.6)
        c = rng.uniform(0.2, 0.9)  # stop point q + c v T (the plan uses 1/2)
        k = int(rng.integers(0, 4))  # intermediate points on the quartic of that (T, c)
        s = np.sort(rng.uniform(0.1, 0.9, k))
        times = np.r_[s * T, T]
        shape = np.r_[s - s**3 + s**4 / 2, 0.5] * (2 * c)
        P = READY + shape[:, None] * (v * T)[None, :]
        V = np.r_[1 - 3 * s**2 + 2 * s**3, 0.0][:, None] * v[None, :]
        A = np.r_[(-6 * s + 6 * s**2) / T, 0.0][:, None] * v[None, :]
        tr = JointTrajectory(tuple(LIM.joint_names), times, P, V, A if with_acc else None)
        expected = _oracle_codes(tr, READY, v)
        if expected is None:
            continue
        got = {r.split(":")[0] for r in check_braking(tr, READY, v, LIM).reasons}
        assert got == expected, (T / ideal.duration, c, k, got, expected)
        compared += 1
        for code in expected or {"ok"}:
            seen[code] += 1
    # the cases cover every verdict
    assert compared > 60 and all(n > 0 for n in seen.values()), seen


# ------------------------------------------------------------ mutation-found gaps (issue 15.6)
def test_plan_reports_its_peak_deceleration_and_names_bad_inputs():
    v = np.array([1.0, -0.5, 0.0, 0.2, 0.0, -2.0])
    plan = braking_plan(READY, v, LIM)
    np.testing.assert_allclose(plan.peak_deceleration, 1.5 * np.abs(v) / plan.duration, rtol=1e-12)
    assert np.all(plan.peak_deceleration <= LIM.acceleration)
    with pytest.raises(ValueError, match="q and v must have 6 values each"):
        braking_plan(READY[:5], np.zeros(6), LIM)
    with pytest.raises(ValueError, match="q and v must have 6 values each"):
        braking_plan(READY, np.zeros(5), LIM)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="min_duration must be > 0 s"):
            braking_plan(READY, v, LIM, min_duration=bad)


def test_check_refuses_missing_or_misshapen_arrays_and_non_numbers():
    v = np.array([1.0, 0, 0, 0, 0, 0])
    good = braking_plan(READY, v, LIM).trajectory
    names = tuple(LIM.joint_names)
    cases = {
        "shape: velocities missing": JointTrajectory(names, good.times, good.positions, None),
        "shape: positions has shape": JointTrajectory(names, good.times, good.positions[:, :5],
                                                      good.velocities, good.accelerations),
        "shape: accelerations has shape": JointTrajectory(names, good.times, good.positions,
                                                          good.velocities, np.zeros((2, 6))),
        # a None among the values reads as NaN, not as a crash
        "non_finite: NaN or inf in positions": JointTrajectory(
            names, good.times, [[None] + list(good.positions[0, 1:])], good.velocities,
            good.accelerations),
    }
    for want, traj in cases.items():
        report = check_braking(traj, READY, v, LIM)
        assert report.ok is False and report.reasons and report.reasons[0].startswith(want), (want, report)
    # times given as a column are read as the flat list they are (decreasing: refused)
    z = np.zeros((2, 6))
    column = JointTrajectory(names, np.array([[0.5], [0.4]]), np.vstack([READY] * 2), z, z.copy())
    assert check_braking(column, READY, np.zeros(6), LIM).reasons == [
        "times: time_from_start must be finite, > 0 and increasing"]


def test_check_finds_reversal_and_drift_in_the_first_segment_of_several():
    """The later segments hold still: only the first one (from the state) misbehaves."""
    names = tuple(LIM.joint_names)
    v = np.array([0.5, 0, 0, 0, 0, 0])
    behind = READY - np.r_[0.05, 0.0, 0.0, 0.0, 0.0, 0.0]  # behind the moving joint 0
    drifted = READY + np.r_[0.0, 0.01, 0.0, 0.0, 0.0, 0.0]  # joint 1 is at rest in the state
    z = np.zeros((2, 6))
    for stop, code in ((behind, "reversal"), (drifted, "drift")):
        target = stop if code == "reversal" else READY + 0.5 * v * 2.0 + (drifted - READY)
        traj = JointTrajectory(names, np.array([2.0, 2.5]), np.vstack([target] * 2), z, None)
        report = check_braking(traj, READY, v, LIM)
        assert code in {r.split(":")[0] for r in report.reasons}, (code, report.reasons)


def _cubic_speedup_stop(ratio_to_slack):
    """A one-point cubic stop of joint 0 from v = 0.01 rad/s whose largest v * a is
    ``ratio_to_slack`` x the check's rounding slack rel_tol (|v| + v_lim) a_max."""
    from gmmkvs_ros.robot.gate import _cubic_coeffs, _polyval

    v0, T = 0.01, 2.0
    slack = 1e-6 * (v0 + LIM.velocity[0]) * LIM.acceleration[0]
    tau = np.linspace(0.0, T, 201)[:, None]

    def peak(extra):
        p1 = np.array([[READY[0] + 0.5 * v0 * T + extra]])
        c = _cubic_coeffs(np.array([[READY[0]]]), np.array([[v0]]), p1, np.zeros((1, 1)),
                          np.array([T]))
        return float(np.max(_polyval(c, tau, 1) * _polyval(c, tau, 2)))

    lo, hi = 0.0, 0.01  # peak(extra) grows with the stop point moved on by extra
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if peak(mid) < ratio_to_slack * slack else (lo, mid)
    q_stop = READY.copy()
    q_stop[0] += 0.5 * v0 * T + lo
    v = np.r_[v0, np.zeros(5)]
    z = np.zeros((1, 6))
    return JointTrajectory(tuple(LIM.joint_names), np.array([T]), q_stop[None], z, None), v


@pytest.mark.parametrize("ratio, accepted", [(0.5, True), (2.0, False)])
def test_speed_increase_is_judged_against_its_documented_rounding_slack(ratio, accepted):
    traj, v = _cubic_speedup_stop(ratio)
    report = check_braking(traj, READY, v, LIM)
    assert ("speed_increase" not in {r.split(":")[0] for r in report.reasons}) is accepted, report


@pytest.mark.parametrize("sign", [+1, -1])
def test_notes_and_reasons_name_the_joint_side_and_numbers(sign):
    q = READY.copy()
    q[1] = sign * (LIM.upper[1] + 0.01) if sign > 0 else LIM.lower[1] - 0.01  # outside already
    q[4] = (LIM.upper[4] - 0.1) if sign > 0 else (LIM.lower[4] + 0.1)
    v = np.zeros(6)
    v[4] = sign * 2.0  # rests 0.5 * 2 * T past 0.1 rad: beyond the limit
    plan = braking_plan(q, v, LIM)
    stop4 = q[4] + 0.5 * v[4] * plan.duration
    side, lim = ("upper", LIM.upper[4]) if sign > 0 else ("lower", LIM.lower[4])
    assert plan.notes == [
        f"upperArm_joint starts outside its limits at {q[1]:.4f} rad ([{LIM.lower[1]}, {LIM.upper[1]}])",
        f"wrist2_joint comes to rest at {stop4:.4f} rad, {abs(stop4 - lim):.4f} rad past its "
        f"{side} limit {lim}: braking harder would exceed its acceleration limit; the driver's "
        "limits and the emergency stop must catch it"]
    half = plan.duration / 2  # the same profile in half the time: twice the deceleration
    short = _one_point(q + 0.5 * v * half, half)
    report = check_braking(short, q, v, LIM)
    peak = 1.5 * 2.0 / half
    acc = [r for r in report.reasons if r.startswith("acceleration_limit")]
    assert acc and acc[0].startswith(f"acceleration_limit: wrist2_joint reaches {peak:.4g} rad/s^2 = "
                                     f"{peak / LIM.acceleration[4]:.3f} x its limit "
                                     f"{LIM.acceleration[4]:.4g} while braking"), acc
    assert report.max_acceleration_ratio == pytest.approx(peak / LIM.acceleration[4], rel=1e-6)


def test_final_acceleration_alone_is_not_at_rest():
    v = np.array([1.0, 0, 0, 0, 0, 0])
    good = braking_plan(READY, v, LIM)
    a_end = np.zeros(6)
    a_end[3] = 0.01
    report = check_braking(_one_point(good.stop_positions, good.duration, a_end=a_end), READY, v, LIM)
    assert "final_state" in {r.split(":")[0] for r in report.reasons}, report


def test_a_still_joint_drifting_backwards_is_drift_not_reversal():
    v = np.array([1.0, 0, 0, 0, 0, 0])
    good = braking_plan(READY, v, LIM)
    report = check_braking(_one_point(good.stop_positions - np.r_[0, 0.01, 0, 0, 0, 0], good.duration),
                           READY, v, LIM)
    codes = {r.split(":")[0] for r in report.reasons}
    assert "drift" in codes and "reversal" not in codes, report


def test_acceleration_exactly_at_the_limit_is_accepted():
    v = np.array([0.0, 0, 2.0, 0, 0, 0])
    T = 1.5 * 2.0 / LIM.acceleration[2]  # the quartic's peak 1.5 |v| / T is the limit
    for scale, ok in ((1.0 + 1e-9, True), (1.0 / (1.0 + 3e-6), False)):
        report = check_braking(_one_point(READY + 0.5 * v * T * scale, T * scale), READY, v, LIM)
        assert report.ok is ok, (scale, report)


def test_bad_state_and_times_are_reasons_not_crashes():
    v = np.array([1.0, 0, 0, 0, 0, 0])
    good = braking_plan(READY, v, LIM).trajectory
    report = check_braking(good, READY[:5], v, LIM)
    assert not report.ok and report.reasons[0].startswith("shape: q and v must have 6 values")
    no_time = JointTrajectory(good.joint_names, [None], good.positions, good.velocities,
                              good.accelerations)
    assert check_braking(no_time, READY, v, LIM).reasons == [
        "times: time_from_start must be finite, > 0 and increasing"]
