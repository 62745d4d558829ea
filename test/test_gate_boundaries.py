"""Boundary tests of the gate ``validate_joint_trajectory`` (issue 15, Deliver 2).

Every reason code is exercised on both sides of its limit (upper and lower position,
positive and negative velocity and acceleration), with and without accelerations, from an
arm at rest and from a moving arm, by a just-inside (0.999 x) and a just-outside (1.001 x)
case. The limit is scaled to the motion, not the other way round: the motion's true
extremes come from the independent oracle's dense sampling (test/safety_oracle.py
:func:`motion_extremes`), and the scaling / margin / tolerance given to the gate is chosen
so that the extreme is exactly ``ratio`` times the limit.

Documented tolerance of the gate (its docstring): velocity and acceleration are accepted
up to ``1 + rel_tol`` (1e-6) times the scaled limit, positions up to 1e-9 rad beyond
``[lower + margin, upper - margin]``; the sampling error bound the gate adds on flagged
segments is below ``BAND`` for the waypoint periods the planner emits. The property test
asserts acceptance is exactly ``ratio <= 1`` outside that band.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.robot.gate import validate_joint_trajectory
from gmmkvs_ros.robot.timing import JointTrajectory, load_joint_limits
from hypothesis_profiles import examples
from safety_oracle import motion_extremes

LIM = load_joint_limits()
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
INSIDE, OUTSIDE = 0.999, 1.001
#: |ratio - 1| below which the property test does not assert (sampling error bound + rel_tol)
BAND = 1e-4


@dataclasses.dataclass
class Motion:
    """A trajectory as sent plus the measured state it is sent from."""

    traj: JointTrajectory
    q_now: np.ndarray
    v_now: np.ndarray

    def gate(self, **kw):
        kw.setdefault("velocity_scaling", 1.0)
        kw.setdefault("acceleration_scaling", 1.0)
        return validate_joint_trajectory(self.traj, LIM, self.q_now,
                                         current_velocities=self.v_now, **kw)

    def extremes(self):
        tr = self.traj
        return motion_extremes(tr.times, tr.positions, tr.velocities, tr.accelerations,
                               self.q_now, self.v_now)


def min_jerk_motion(start, delta, duration=1.5, period=0.01, with_acc=True, moving=False,
                    vel_noise=0.0, rng=None):
    """Rest-to-rest min-jerk from ``start`` by ``delta`` (6,), sampled exactly every period.

    ``moving``: the arm is measured a quarter into the motion (moving, accelerating) and
    the trajectory is the rest of it; otherwise the arm is at rest at ``start`` and the
    first point is one period later. ``vel_noise`` perturbs the inner waypoint velocities
    (the interpolation then overshoots between waypoints).
    """
    n = int(round(duration / period))
    t = np.arange(n + 1) * period
    s = t / duration
    d = np.asarray(delta, float)[None, :]
    p = start + d * (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    v = d * ((30 * s**2 - 60 * s**3 + 30 * s**4) / duration)[:, None]
    a = d * ((60 * s - 180 * s**2 + 120 * s**3) / duration**2)[:, None]
    v[-1] = a[-1] = 0.0
    if vel_noise:
        v[1:-1] += rng.normal(0.0, vel_noise, v[1:-1].shape)
    k = n // 4 if moving else 0
    q_now, v_now = p[k].copy(), (v[k].copy() if moving else np.zeros(6))
    tr = JointTrajectory(JOINT_NAMES, t[k + 1:] - t[k], p[k + 1:], v[k + 1:],
                         a[k + 1:] if with_acc else None)
    return Motion(tr, q_now, v_now)


def one_joint(j, sign, with_acc, moving, start=None, dist=0.6):
    delta = np.zeros(6)
    delta[j] = sign * dist
    return min_jerk_motion(READY if start is None else start, delta, with_acc=with_acc,
                           moving=moving)


def near_limit_start(j, sign, dist=0.6):
    """A start from which joint j moves ``dist`` towards its limit on side ``sign``."""
    q = READY.copy()
    edge = LIM.upper[j] if sign > 0 else LIM.lower[j]
    q[j] = edge - sign * (LIM.position_margin + dist)
    return q


STATES = [pytest.param(acc, mov, id=f"{'quintic' if acc else 'cubic'}-{'moving' if mov else 'rest'}")
          for acc in (False, True) for mov in (False, True)]
SIDES = [pytest.param(+1, id="upper"), pytest.param(-1, id="lower")]
RATIOS = [pytest.param(INSIDE, id="inside"), pytest.param(OUTSIDE, id="outside")]


def _reported(value, ratio):
    """The gate reports a rigorous upper bound: never below the true ratio, and tight
    (sampled) wherever the cheap enclosure reaches the limit."""
    assert ratio * (1 - 1e-9) <= value <= max(ratio * (1 + 1e-5), 1 + 1e-6), (value, ratio)


def _verdict(rep, ratio, code):
    if ratio < 1:
        assert rep.ok, rep.reasons
    else:
        assert not rep.ok and code in rep.codes, rep.reasons


# ------------------------------------------------------------ velocity / acceleration
@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("sign", SIDES)
@pytest.mark.parametrize("with_acc, moving", STATES)
@pytest.mark.parametrize("code, j", [("velocity_limit", 0), ("velocity_limit", 4),
                                     ("acceleration_limit", 1), ("acceleration_limit", 5)])
def test_velocity_and_acceleration_limit_boundary(code, j, with_acc, moving, sign, ratio):
    m = one_joint(j, sign, with_acc, moving)
    vpeak, apeak, _, _ = m.extremes()
    if code == "velocity_limit":
        kw = dict(velocity_scaling=vpeak[j] / (LIM.velocity[j] * ratio), acceleration_scaling=1.0)
    else:
        kw = dict(velocity_scaling=1.0, acceleration_scaling=apeak[j] / (LIM.acceleration[j] * ratio))
    rep = m.gate(**kw)
    _verdict(rep, ratio, code)
    _reported(rep.max_velocity_ratio if code == "velocity_limit" else rep.max_acceleration_ratio,
              ratio)
    if ratio > 1:
        assert rep.codes == {code}, rep.reasons


@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("sign", SIDES)
def test_cubic_first_segment_checked_when_accelerations_given(sign, ratio):
    """A driver without acceleration state runs the approach as a cubic: a rest-to-rest
    cubic accelerates 6 d / h^2, the quintic 5.77 d / h^2; at 1.001 x only the cubic is out."""
    q = READY.copy()
    p0 = q.copy()
    p0[2] += sign * 0.008
    z = np.zeros((2, 6))
    h = 0.4
    tr = JointTrajectory(JOINT_NAMES, np.array([h, h + 0.5]), np.vstack([p0, p0]), z, z.copy())
    m = Motion(tr, q, np.zeros(6))
    as_ = 6.0 * 0.008 / h**2 / (LIM.acceleration[2] * ratio)
    rep = m.gate(velocity_scaling=1.0, acceleration_scaling=as_)
    _verdict(rep, ratio, "acceleration_limit")
    _reported(rep.max_acceleration_ratio, ratio)


# ------------------------------------------------------------ position
@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("sign", SIDES)
@pytest.mark.parametrize("with_acc, moving", STATES)
@pytest.mark.parametrize("j", [0, 3])
def test_position_limit_boundary(j, with_acc, moving, sign, ratio):
    """ratio = how far the motion goes towards the limit / how far the limit is."""
    m = one_joint(j, sign, with_acc, moving, start=near_limit_start(j, sign))
    _, _, pmin, pmax = m.extremes()
    q0 = m.q_now[j]
    peak = pmax[j] if sign > 0 else pmin[j]
    edge = LIM.upper[j] if sign > 0 else LIM.lower[j]
    margin = sign * (edge - q0) - abs(peak - q0) / ratio
    rep = m.gate(velocity_scaling=1.0, acceleration_scaling=1.0, position_margin=margin)
    _verdict(rep, ratio, "position_limit")
    if ratio > 1:
        assert rep.codes == {"position_limit"}, rep.reasons
    # closest approach to the hard limit, as the gate reports it (conservative, <= true)
    assert rep.min_limit_distance <= margin + abs(peak - q0) * (1 / ratio - 1) + 1e-9


@pytest.mark.parametrize("sign", SIDES)
def test_waypoint_outside_the_margin_is_reported_with_a_times_error(sign):
    """With a times error the motion is not interpolated: the waypoints alone must still
    be checked against both limits."""
    q = READY.copy()
    p = q.copy()
    p[1] = (LIM.upper[1] - 0.5 * LIM.position_margin) if sign > 0 else (LIM.lower[1] + 0.5 * LIM.position_margin)
    z = np.zeros((2, 6))
    tr = JointTrajectory(JOINT_NAMES, np.array([0.0, 1.0]), np.vstack([q, p]), z, z.copy())
    rep = validate_joint_trajectory(tr, LIM, q)
    assert {"times", "position_limit"} <= rep.codes, rep.reasons


# ------------------------------------------------------------ start state
@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("sign", SIDES)
@pytest.mark.parametrize("with_acc, moving", STATES)
def test_start_tolerance_boundary(with_acc, moving, sign, ratio):
    """First point ``ratio`` x start_tolerance from the measured joint 3 (others exact)."""
    m = one_joint(0, +1, with_acc, moving)
    tr = m.traj
    q_now = m.q_now.copy()
    q_now[3] = tr.positions[0, 3] - sign * ratio * LIM.start_tolerance
    # a slow first segment, so the approach itself is well within the limits
    slow = dataclasses.replace(tr, times=tr.times + 0.5)
    rep = validate_joint_trajectory(slow, LIM, q_now, current_velocities=m.v_now,
                                    velocity_scaling=1.0, acceleration_scaling=1.0)
    assert ("start" in rep.codes) == (ratio > 1), rep.reasons
    if not moving:  # from rest the approach is harmless: only the start check can refuse
        _verdict(rep, ratio, "start")


@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("sign", SIDES)
@pytest.mark.parametrize("with_acc, moving", STATES)
def test_measured_state_outside_the_hard_limits(with_acc, moving, sign, ratio):
    """Arm measured at ratio x the hard limit: planning from beyond it is refused."""
    j = 2
    edge = LIM.upper[j] if sign > 0 else LIM.lower[j]
    q = READY.copy()
    q[j] = edge + sign * abs(edge) * (ratio - 1.0)
    v_now = np.zeros(6)
    if moving:
        v_now[j] = -sign * 0.05  # moving back inside
    z = np.zeros((2, 6))
    tr = JointTrajectory(JOINT_NAMES, np.array([0.5, 1.0]), np.vstack([q, q]), z,
                         z.copy() if with_acc else None)
    rep = validate_joint_trajectory(tr, LIM, q, current_velocities=v_now, position_margin=0.0)
    _verdict(rep, ratio, "start")


# ------------------------------------------------------------ ends at rest, times
@pytest.mark.parametrize("eps", [pytest.param(0.0, id="inside"), pytest.param(1e-12, id="outside")])
@pytest.mark.parametrize("sign", SIDES)
@pytest.mark.parametrize("field, with_acc, moving", [
    pytest.param(f, *st_.values, id=f"{f}-{st_.id}") for f in ("velocities", "accelerations")
    for st_ in STATES if f == "velocities" or st_.values[0]])
def test_final_velocity_and_acceleration_must_be_exactly_zero(field, with_acc, moving, sign, eps):
    """The controller rejects a trajectory that does not end at rest: the limit is 0."""
    m = one_joint(4, +1, with_acc, moving)
    arr = getattr(m.traj, field).copy()
    arr[-1, 1] = sign * eps
    rep = dataclasses.replace(m, traj=dataclasses.replace(m.traj, **{field: arr})).gate()
    if eps == 0:
        assert rep.ok, rep.reasons
    else:
        assert rep.codes == {{"velocities": "final_velocity", "accelerations": "final_acceleration"}[field]}, rep.reasons


def _hold(times, with_acc=False):
    n = len(times)
    z = np.zeros((n, 6))
    return JointTrajectory(JOINT_NAMES, np.asarray(times, float), np.repeat(READY[None], n, 0), z,
                           z.copy() if with_acc else None)


@pytest.mark.parametrize("with_acc", [False, True])
def test_times_boundaries(with_acc):
    ok = validate_joint_trajectory(_hold([1e-3, 0.5], with_acc), LIM, READY)
    assert ok.ok, ok.reasons
    for bad in ([0.0, 0.5], [-1e-3, 0.5], [0.5, 0.5], [0.5, 0.5 - 1e-9], [0.2, 0.4, 0.3]):
        rep = validate_joint_trajectory(_hold(bad, with_acc), LIM, READY)
        assert rep.codes == {"times"}, (bad, rep.reasons)
    assert validate_joint_trajectory(_hold([0.5, 0.5 + 1e-9], with_acc), LIM, READY).ok


@pytest.mark.parametrize("field, where", [("times", None), ("positions", (3, 2)),
                                          ("velocities", (1, 0)), ("accelerations", (2, 5)),
                                          ("q_now", 4), ("v_now", 1)])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_anywhere(field, where, value):
    m = one_joint(0, +1, True, True)
    tr, q, v = m.traj, m.q_now.copy(), m.v_now.copy()
    if field == "times":
        t = tr.times.copy()
        t[5] = value
        tr = dataclasses.replace(tr, times=t)
    elif field in ("positions", "velocities", "accelerations"):
        a = getattr(tr, field).copy()
        a[where] = value
        tr = dataclasses.replace(tr, **{field: a})
    elif field == "q_now":
        q[where] = value
    else:
        v[where] = value
    assert m.gate().ok  # the same motion without the bad value passes
    rep = validate_joint_trajectory(tr, LIM, q, current_velocities=v)
    assert rep.codes == {"non_finite"}, rep.reasons


def test_shapes_and_names():
    m = one_joint(0, +1, True, False)
    tr = m.traj
    assert m.gate().ok
    for bad in (dict(positions=tr.positions[:, :5]), dict(velocities=tr.velocities[:-1]),
                dict(accelerations=tr.accelerations[:, :5]), dict(velocities=None),
                dict(times=tr.times[:, None])):
        assert validate_joint_trajectory(dataclasses.replace(tr, **bad), LIM, m.q_now).codes == {"shape"}
    assert validate_joint_trajectory(tr, LIM, m.q_now[:5]).codes == {"shape"}
    assert validate_joint_trajectory(tr, LIM, m.q_now, current_velocities=np.zeros(5)).codes == {"shape"}
    for names in (JOINT_NAMES[:5], JOINT_NAMES[:5] + ("elbow",), JOINT_NAMES[:5] + JOINT_NAMES[:1],
                  None):
        rep = validate_joint_trajectory(dataclasses.replace(tr, joint_names=names), LIM, m.q_now)
        assert rep.codes == {"joint_names"}, names


# ------------------------------------------------------------ property: exact boundary
@settings(max_examples=examples(60))
@given(
    seed=st.integers(0, 2**31 - 1),
    code=st.sampled_from(["velocity_limit", "acceleration_limit", "position_limit"]),
    ratio=st.floats(0.98, 1.02),
    period=st.sampled_from([0.004, 0.008, 0.01, 0.02, 0.05]),
    with_acc=st.booleans(),
    moving=st.booleans(),
    vel_noise=st.sampled_from([0.0, 0.0, 1e-3, 3e-3]),
)
def test_acceptance_is_exactly_ratio_at_most_one(seed, code, ratio, period, with_acc, moving,
                                                 vel_noise):
    """Valid trajectories scaled to ``ratio`` x a limit: accepted iff ratio <= 1 (outside BAND)."""
    rng = np.random.default_rng(seed)
    j = int(rng.integers(0, 6))
    sign = float(rng.choice([-1.0, 1.0]))
    delta = rng.uniform(-0.3, 0.3, 6)
    delta[j] = sign * rng.uniform(0.2, 0.8)
    start = near_limit_start(j, sign, abs(delta[j])) if code == "position_limit" else \
        READY + rng.uniform(-0.3, 0.3, 6)
    m = min_jerk_motion(start, delta, duration=float(rng.uniform(1.5, 3.0)), period=period,
                        with_acc=with_acc, moving=moving, vel_noise=vel_noise * period / 0.05,
                        rng=rng)
    vpeak, apeak, pmin, pmax = m.extremes()
    vr, ar = vpeak / LIM.velocity, apeak / LIM.acceleration
    # a moving arm is a period ahead of its first point: the start check is not tested here
    kw = dict(velocity_scaling=1.0, acceleration_scaling=1.0, start_tolerance=1.0)
    if code == "velocity_limit":
        kw["velocity_scaling"] = float(vr.max() / ratio)
    elif code == "acceleration_limit":
        kw["acceleration_scaling"] = float(ar.max() / ratio)
    else:
        edge = LIM.upper[j] if sign > 0 else LIM.lower[j]
        q0 = m.q_now[j]
        peak = pmax[j] if sign > 0 else pmin[j]
        kw["position_margin"] = float(sign * (edge - q0) - abs(peak - q0) / ratio)
        # every other joint stays clear of that margin on both sides
        others = np.delete(np.arange(6), j)
        assert np.all(pmax[others] < LIM.upper[others] - kw["position_margin"])
        assert np.all(pmin[others] > LIM.lower[others] + kw["position_margin"])
    # scalings are in (0, 1], and the other limit stays clear so that only ``code`` decides
    assume(kw["velocity_scaling"] <= 1.0 and kw["acceleration_scaling"] <= 1.0)
    other = {"velocity_limit": ar.max() / kw["acceleration_scaling"],
             "acceleration_limit": vr.max() / kw["velocity_scaling"]}.get(code)
    if other is None:
        other = max(vr.max(), ar.max())
    assume(other < 1.0 - BAND)
    assume(abs(ratio - 1.0) > BAND)
    rep = m.gate(**kw)
    if ratio < 1.0:
        assert rep.ok, (ratio, rep.reasons)
    else:
        assert not rep.ok and code in rep.codes, (ratio, rep.reasons)


# ------------------------------------------------------------ mutation-found gaps (issue 15.6)
def test_max_abs_quadratic_finds_the_interior_extremum():
    from gmmkvs_ros.robot.gate import _max_abs_quadratic

    rng = np.random.default_rng(3)
    q0, q1, q2 = (rng.normal(0.0, 2.0, (8, 6)) for _ in range(3))
    q1[0, 0], q2[0, 0], q0[0, 0] = -4.0, 2.0, 1.0  # minimum -1 at tau = 1, inside [0, 2]
    h = np.full((8, 1), 2.0)
    tau = np.linspace(0.0, 2.0, 20001)[:, None, None]
    dense = np.abs(q0 + q1 * tau + q2 * tau * tau).max(axis=0)
    got = _max_abs_quadratic(q0, q1, q2, h)
    np.testing.assert_allclose(got, dense, rtol=1e-6, atol=1e-9)
    assert got[0, 0] == pytest.approx(1.0)


def test_min_limit_distance_is_per_joint():
    """Asymmetric limits: the closest approach is joint 2's, 0.3 rad below its upper limit."""
    lim = dataclasses.replace(LIM, lower=np.array([-3.0, -1.0, -2.0, -3.0, -3.0, -3.0]),
                              upper=np.array([3.0, 1.0, 1.2, 3.0, 3.0, 3.0]))
    q = np.array([0.0, 0.5, 0.9, -1.0, 2.0, 0.0])
    z = np.zeros((2, 6))
    hold = JointTrajectory(JOINT_NAMES, np.array([0.5, 1.0]), np.vstack([q, q]), z, z.copy())
    rep = validate_joint_trajectory(hold, lim, q)
    assert rep.ok, rep.reasons
    assert rep.min_limit_distance == pytest.approx(0.3, abs=1e-12)
    q2 = np.array([0.0, -0.9, 0.0, 0.0, 0.0, 0.0])  # now joint 1, 0.1 above its lower limit
    hold2 = dataclasses.replace(hold, positions=np.vstack([q2, q2]))
    rep2 = validate_joint_trajectory(hold2, lim, q2, position_margin=0.05)
    assert rep2.min_limit_distance == pytest.approx(0.1, abs=1e-12)


@pytest.mark.parametrize("with_acc", [False, True])
@pytest.mark.parametrize("sign", SIDES)
def test_position_limit_between_waypoints_inside_the_margin(sign, with_acc):
    """Every waypoint is inside the margin; the interpolation between two of them is not."""
    j = 2
    edge = (LIM.upper[j] - LIM.position_margin) if sign > 0 else (LIM.lower[j] + LIM.position_margin)
    q = READY.copy()
    q[j] = edge - sign * 0.01
    P = np.repeat(q[None], 3, 0)
    V = np.zeros((3, 6))
    V[1, j] = sign * 0.2  # passes the middle waypoint moving outwards: overshoots past it
    A = np.zeros((3, 6)) if with_acc else None
    tr = JointTrajectory(JOINT_NAMES, np.array([0.5, 1.0, 1.5]), P, V, A)
    kw = dict(velocity_scaling=1.0, acceleration_scaling=1.0)
    rep = validate_joint_trajectory(tr, LIM, q, **kw)
    assert rep.codes == {"position_limit"}, rep.reasons  # overshoot 0.2 x 0.5 x 4/27 > 0.01
    small = dataclasses.replace(tr, velocities=V / 4)    # 0.0037 rad: stays inside
    assert validate_joint_trajectory(small, LIM, q, **kw).ok


def test_ratios_are_nan_when_the_times_are_invalid():
    import math

    for times in ([0.0, 0.5], [0.5, 0.4]):
        rep = validate_joint_trajectory(_hold(times, True), LIM, READY)
        assert "times" in rep.codes
        assert math.isnan(rep.max_velocity_ratio) and math.isnan(rep.max_acceleration_ratio)
        assert math.isnan(rep.min_limit_distance)


@pytest.mark.parametrize("code", ["velocity_limit", "acceleration_limit"])
def test_the_reason_names_the_joint_over_its_own_limit(code):
    """Joint 0 (smaller limits) is just over; joint 4 is far faster in rad/s but within its
    larger limits: the reason names joint 0."""
    delta = np.zeros(6)
    delta[0], delta[4] = 0.6, 0.6 * 1.2
    m = min_jerk_motion(READY, delta)
    vpeak, apeak, _, _ = m.extremes()
    velocity = code == "velocity_limit"
    peak, limit = (vpeak, LIM.velocity) if velocity else (apeak, LIM.acceleration)
    # joint 0 at 1.001 x its limit; joint 4 at 1.001 x 1.2 x limit_0 / limit_4 < 1
    scale = peak[0] / limit[0] / 1.001
    assert peak[4] / (limit[4] * scale) < 1.0 < peak[4] * limit[4] / (peak[0] * limit[0])
    kw = {"velocity_scaling": 1.0, "acceleration_scaling": 1.0}
    kw["velocity_scaling" if velocity else "acceleration_scaling"] = scale
    rep = m.gate(**kw)
    assert code in rep.codes
    text = next(r for r in rep.reasons if r.startswith(code))
    assert text.startswith(f"{code}: {JOINT_NAMES[0]} reaches"), text


def test_none_values_read_as_non_finite_not_as_a_crash():
    m = one_joint(0, +1, True, False)
    pos = m.traj.positions.tolist()
    pos[3][2] = None
    rep = validate_joint_trajectory(dataclasses.replace(m.traj, positions=pos), LIM, m.q_now)
    assert rep.codes == {"non_finite"}, rep.reasons
    rep = validate_joint_trajectory(m.traj, LIM, [None] + list(m.q_now[1:]))
    assert rep.codes == {"non_finite"}, rep.reasons


def test_reason_texts_name_the_joint_the_point_and_the_numbers():
    """Users act on the text: each reason names what is wrong where, with its numbers."""
    rep = validate_joint_trajectory(_hold([0.2, 0.4, 0.3, 0.5]), LIM, READY)
    assert rep.reasons == ["times: time_from_start not strictly increasing at point 2"]
    rep = validate_joint_trajectory(_hold([0.0, 0.5]), LIM, READY)
    assert rep.reasons[0].startswith("times: first time_from_start is 0 s; it must be > 0")
    q = READY.copy()
    q[3] = LIM.lower[3] - 0.25  # wrist1 measured below its lower limit
    rep = validate_joint_trajectory(_hold([0.5, 1.0]), LIM, q)
    start = [r for r in rep.reasons if r.startswith("start: measured")]
    assert start == [f"start: measured wrist1_joint = {q[3]:.4f} rad is outside its limits "
                     f"[{LIM.lower[3]}, {LIM.upper[3]}]; move the arm back inside by hand first"]
    q = READY.copy()
    q[1] += 0.004
    q[4] -= 0.03  # the largest deviation, on wrist2
    rep = validate_joint_trajectory(_hold([0.5, 1.0]), LIM, q)
    assert rep.reasons == [f"start: first point is 0.0300 rad from the measured wrist2_joint "
                           f"(tolerance {LIM.start_tolerance}); plan from the measured state or "
                           "add an approach segment"]
    m = one_joint(0, +1, True, False)
    V = m.traj.velocities.copy()
    V[-1, 2] = -0.25
    A = m.traj.accelerations.copy()
    A[-1, 5] = 0.5
    rep = dataclasses.replace(m, traj=dataclasses.replace(m.traj, velocities=V, accelerations=A)).gate()
    assert "final_velocity: last point velocity 0.25 rad/s is not zero (the controller rejects " \
           "it); end the trajectory at rest" in rep.reasons
    assert "final_acceleration: last point acceleration 0.5 rad/s^2 is not zero; end the " \
           "trajectory at rest" in rep.reasons
    P = m.traj.positions.copy()
    P[:, 0] += LIM.upper[0] - LIM.position_margin - P[-1, 0] + 0.125  # 0.125 rad past the margin
    far = dataclasses.replace(m.traj, positions=P)
    rep = validate_joint_trajectory(far, LIM, P[0], velocity_scaling=1.0, acceleration_scaling=1.0)
    assert rep.reasons == [f"position_limit: the motion leaves [lower + {LIM.position_margin}, "
                           f"upper - {LIM.position_margin}] by 0.125 rad; keep the path away "
                           "from the joint limits"]
    names = JOINT_NAMES[:5] + ("elbow",)
    rep = validate_joint_trajectory(dataclasses.replace(m.traj, joint_names=names), LIM, m.q_now)
    assert rep.reasons == [f"joint_names: {names} must name exactly the 6 joints {JOINT_NAMES}, "
                           "each once (the controller refuses partial or unknown joints)"]
    rep = validate_joint_trajectory(dataclasses.replace(m.traj, velocities=m.traj.velocities[:-1]),
                                    LIM, m.q_now)
    n = len(m.traj.times)
    assert rep.reasons == [f"shape: velocities has shape ({n - 1}, 6), expected ({n}, 6)"]
    t = m.traj.times.copy()
    t[2] = np.nan
    P = m.traj.positions.copy()
    P[1, 1] = np.inf
    bad = dataclasses.replace(m.traj, times=t, positions=P)
    rep = validate_joint_trajectory(bad, LIM, m.q_now, current_velocities=np.r_[np.nan, np.zeros(5)])
    assert rep.reasons == ["non_finite: NaN or inf in times, positions, current state"]


def test_repeated_time_later_on_is_named_at_its_point():
    rep = validate_joint_trajectory(_hold([0.2, 0.4, 0.4, 0.5]), LIM, READY)
    assert rep.reasons == ["times: time_from_start not strictly increasing at point 2"]


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_measured_exactly_at_a_hard_limit_is_not_outside_it(side):
    q = READY.copy()
    q[2] = getattr(LIM, side)[2]
    rep = validate_joint_trajectory(_hold([0.5, 1.0]), LIM, q, start_tolerance=5.0)
    assert not [r for r in rep.reasons if r.startswith("start: measured")], rep.reasons


def test_a_start_inside_the_margin_bounds_only_the_first_segment():
    """The arm starts 5 mrad from the upper limit (inside the 20 mrad margin); the segments
    after the first are held to the margin, not to where the arm started."""
    j = 2
    q = READY.copy()
    q[j] = LIM.upper[j] - 0.005
    P = np.repeat(q[None], 3, 0)
    P[:, j] = q[j] - 0.009
    V = np.zeros((3, 6))
    V[1, j] = 0.1  # overshoots to ~6.6 mrad from the limit between the waypoints
    tr = JointTrajectory(JOINT_NAMES, np.array([0.5, 1.0, 1.5]), P, V, None)
    rep = validate_joint_trajectory(tr, LIM, q, velocity_scaling=1.0, acceleration_scaling=1.0)
    text = next(r for r in rep.reasons if r.startswith("position_limit"))
    excess = float(text.split(" by ")[1].split(" rad")[0])
    # the waypoints are 6 mrad past the margin, the overshoot 13.4 mrad, the start 15 mrad
    assert 0.012 < excess < 0.015, text


def test_the_gate_divides_by_no_zero():
    """A quartic segment (quintic term exactly 0) has a linear jerk: no warning, no NaN."""
    import warnings

    q = READY.copy()
    P, V, A = q[None].copy(), np.zeros((1, 6)), np.zeros((1, 6))
    P[0, 0] += 0.5  # from v = 1 over 1 s: c5 = (12 * 0.5 - 6 * 1) / 2 = 0 exactly
    v_now = np.r_[1.0, np.zeros(5)]
    tr = JointTrajectory(JOINT_NAMES, np.array([1.0]), P, V, A)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rep = validate_joint_trajectory(tr, LIM, q, current_velocities=v_now, start_tolerance=1.0)
    assert rep.max_acceleration_ratio == pytest.approx(1.5 / (LIM.acceleration[0] * LIM.acceleration_scaling))
