"""Tests of gmmkvs_ros.robot.timing: limits loading, time parameterisation, the validation gate."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.robot.gate import validate_joint_trajectory
from gmmkvs_ros.robot.timing import (
    JointTrajectory,
    TimingError,
    load_joint_limits,
    time_parameterize,
)
from hypothesis_profiles import examples

LIM = load_joint_limits()
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
PROPS = settings(max_examples=examples(30))  # derandomized in CI: test/hypothesis_profiles.py


def smooth_path(waypoints: np.ndarray, n: int) -> np.ndarray:
    """Dense path through waypoints (piecewise linear, then smoothed by a cosine blend)."""
    s = np.linspace(0.0, 1.0, n)
    u = np.linspace(0.0, 1.0, len(waypoints))
    lin = np.stack([np.interp(s, u, waypoints[:, j]) for j in range(6)], axis=1)
    if len(waypoints) < 3:
        return lin
    k = max(3, n // (4 * len(waypoints)))
    ker = np.ones(k) / k
    pad = np.vstack([np.repeat(lin[:1], k, 0), lin, np.repeat(lin[-1:], k, 0)])
    sm = np.stack([np.convolve(pad[:, j], ker, mode="same") for j in range(6)], axis=1)[k:-k]
    sm[0], sm[-1] = waypoints[0], waypoints[-1]
    return sm


def test_limits_loaded_from_yaml_and_urdf():
    assert LIM.joint_names == JOINT_NAMES
    np.testing.assert_allclose(LIM.lower, -3.05)
    np.testing.assert_allclose(LIM.velocity, [2.566] * 3 + [3.107] * 3)
    assert np.all(LIM.acceleration > 0)
    assert 0 < LIM.velocity_scaling <= 1 and 0 < LIM.acceleration_scaling <= 1
    assert LIM.position_margin > 0 and LIM.start_tolerance > 0


def test_bad_limits_file_gives_actionable_error(tmp_path):
    f = tmp_path / "limits.yaml"
    f.write_text("joint_limits:\n  shoulder_joint: {max_velocity: 1.0}\n")
    with pytest.raises(TimingError, match="max_acceleration"):
        load_joint_limits(f)
    f.write_text("joint_limits: [1, 2\n")
    with pytest.raises(TimingError, match="YAML"):
        load_joint_limits(f)


def test_yaml_velocity_only_used_when_stricter(tmp_path):
    import yaml

    from gmmkvs_ros.data.paths import config_path

    doc = yaml.safe_load(config_path("joint_limits.yaml").read_text())
    doc["joint_limits"]["wrist3_joint"]["max_velocity"] = 1.0
    doc["joint_limits"]["shoulder_joint"]["max_velocity"] = 9.0
    f = tmp_path / "l.yaml"
    f.write_text(yaml.safe_dump(doc))
    lim = load_joint_limits(f)
    assert lim.velocity[5] == 1.0 and lim.velocity[0] == pytest.approx(2.566)


def test_trajectory_shape_rest_and_period():
    path = smooth_path(np.vstack([READY, READY + 0.4, READY + [0.6, -0.2, 0.1, 0, 0.3, 0.5]]), 300)
    tr = time_parameterize(path, LIM, 0.5, 0.5, waypoint_period=0.02)
    assert tr.joint_names == JOINT_NAMES
    assert tr.positions.shape == tr.velocities.shape == tr.accelerations.shape == (len(tr), 6)
    np.testing.assert_allclose(np.diff(tr.times), 0.02, atol=1e-12)
    assert tr.times[0] >= 0.02 and tr.times[0] / 0.02 == pytest.approx(round(tr.times[0] / 0.02))
    assert np.all(tr.velocities[-1] == 0.0) and np.all(tr.accelerations[-1] == 0.0)
    assert np.all(tr.velocities[0] == 0.0)
    np.testing.assert_array_equal(tr.positions[0], path[0])
    np.testing.assert_array_equal(tr.positions[-1], path[-1])
    rep = validate_joint_trajectory(tr, LIM, path[0], velocity_scaling=0.5, acceleration_scaling=0.5)
    assert rep.ok, rep.reasons
    # the profile actually uses the limits (time-optimal-ish, not crawling)
    assert max(rep.max_velocity_ratio, rep.max_acceleration_ratio) > 0.9


def test_scaling_slows_down():
    path = smooth_path(np.vstack([READY, READY + 0.8]), 100)
    fast = time_parameterize(path, LIM, 1.0, 1.0)
    slow = time_parameterize(path, LIM, 0.25, 0.25)
    assert slow.duration > 1.8 * fast.duration
    for tr, s in ((fast, 1.0), (slow, 0.25)):
        assert np.all(np.abs(tr.velocities) <= LIM.velocity * s * (1 + 1e-9))


def test_smoothing_makes_acceleration_continuous():
    path = smooth_path(np.vstack([READY, READY + [0.8, -0.5, 0.4, 0.3, -0.6, 0.9]]), 200)
    amax = LIM.acceleration
    smooth = time_parameterize(path, LIM, 1.0, 1.0)  # default window 0.1 s
    raw = time_parameterize(path, LIM, 1.0, 1.0, smoothing=0.0)
    step = lambda tr: float(np.max(np.abs(np.diff(tr.accelerations, axis=0)) / amax))  # noqa: E731
    # a moving average over W changes the path acceleration by <= 2 amax period / W per sample
    assert step(smooth) < 0.3
    assert step(raw) > 0.5  # bang-bang: full steps between samples
    for tr in (smooth, raw):
        assert validate_joint_trajectory(tr, LIM, path[0], velocity_scaling=1.0,
                                         acceleration_scaling=1.0).ok
    with pytest.raises(TimingError, match="smoothing"):
        time_parameterize(path, LIM, smoothing=-1.0)
    with pytest.raises(TimingError, match="smoothing"):
        time_parameterize(path, LIM, method="toppra", smoothing=0.1)


def test_toppra_method_also_valid():
    path = smooth_path(np.vstack([READY, READY + 0.4, READY - 0.2]), 200)
    tr = time_parameterize(path, LIM, 0.5, 0.5, method="toppra")
    assert validate_joint_trajectory(tr, LIM, path[0], velocity_scaling=0.5,
                                     acceleration_scaling=0.5).ok


def test_approach_segment_from_measured_state():
    path = smooth_path(np.vstack([READY, READY + 0.3]), 100)
    q_now = READY + np.array([0.2, -0.1, 0.05, 0.0, 0.1, -0.3])
    plain = time_parameterize(path, LIM)
    rep = validate_joint_trajectory(plain, LIM, q_now)
    assert not rep.ok and "start" in rep.codes
    tr = time_parameterize(path, LIM, approach_from=q_now)
    np.testing.assert_array_equal(tr.positions[0], q_now)
    assert validate_joint_trajectory(tr, LIM, q_now).ok
    # the approach reaches the path start at rest, then follows the path
    i = int(np.argmin(np.linalg.norm(tr.positions - path[0], axis=1)))
    assert np.linalg.norm(tr.positions[i] - path[0]) < 1e-12 and np.all(tr.velocities[i] == 0)


def test_measured_state_drift_within_tolerance_still_passes():
    """Between planning and sending the measured state moves (noise): inside the start
    tolerance the default first-point time still lets the controller close the gap."""
    path = smooth_path(np.vstack([READY, READY + 0.3]), 100)
    tol = LIM.start_tolerance
    rng = np.random.default_rng(0)
    for vs in (0.05, 0.3, 1.0):
        tr = time_parameterize(path, LIM, vs, vs)
        for _ in range(5):
            q_now = path[0] + tol * 0.999 * rng.choice([-1.0, 1.0], 6)
            rep = validate_joint_trajectory(tr, LIM, q_now, velocity_scaling=vs,
                                            acceleration_scaling=vs)
            assert rep.ok, rep.reasons
    # one period is too short to close that gap within the acceleration limit
    short = time_parameterize(path, LIM, start_delay=LIM.waypoint_period)
    rep = validate_joint_trajectory(short, LIM, path[0] + tol * 0.999)
    assert "acceleration_limit" in rep.codes


def test_dense_noisy_creep_does_not_slow_the_motion():
    """Thousands of micrometre steps with tolerance-level noise (a converged rollout creeping
    to its target, IK'd) must not read as curvature: min_spacing thins them out."""
    rng = np.random.default_rng(5)
    main = smooth_path(np.vstack([READY, READY + 0.5]), 100)
    creep = main[-1] + np.linspace(0.0, 0.01, 4000)[:, None] * np.ones(6) / np.sqrt(6)
    creep = creep + rng.normal(0.0, 1e-7, creep.shape)
    path = np.vstack([main, creep])
    fast = time_parameterize(path, LIM)
    slow = time_parameterize(path, LIM, min_spacing=0.0)
    assert fast.duration < 0.6 * slow.duration, (fast.duration, slow.duration)
    assert validate_joint_trajectory(fast, LIM, path[0]).ok
    np.testing.assert_array_equal(fast.positions[-1], path[-1])
    with pytest.raises(TimingError, match="min_spacing"):
        time_parameterize(path, LIM, min_spacing=-1.0)


def test_single_point_path_is_a_hold():
    tr = time_parameterize(READY[None], LIM)
    assert len(tr) == 1 and tr.times[0] > 0
    assert validate_joint_trajectory(tr, LIM, READY).ok


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(velocity_scaling=0.0), "velocity_scaling"),
        (dict(velocity_scaling=1.5), "velocity_scaling"),
        (dict(acceleration_scaling=-1.0), "acceleration_scaling"),
        (dict(waypoint_period=0.0), "waypoint_period"),
        (dict(method="magic"), "method"),
        (dict(start_delay=0.0), "start_delay"),
    ],
)
def test_bad_timing_arguments(kwargs, match):
    with pytest.raises(TimingError, match=match):
        time_parameterize(np.vstack([READY, READY + 0.1]), LIM, **kwargs)


def test_bad_paths_raise():
    with pytest.raises(TimingError, match="NaN"):
        time_parameterize(np.vstack([READY, READY * np.nan]), LIM)
    with pytest.raises(TimingError, match="shape"):
        time_parameterize(np.zeros((5, 5)), LIM)


# ---------------------------------------------------------------- validation details
def _valid() -> tuple[JointTrajectory, np.ndarray]:
    path = smooth_path(np.vstack([READY, READY + [0.5, 0.3, -0.4, 0.2, -0.1, 0.6]]), 200)
    return time_parameterize(path, LIM), path[0]


def test_joint_order_by_name_accepted_but_not_missing_or_duplicated():
    tr, q0 = _valid()
    perm = [5, 4, 3, 2, 1, 0]
    shuffled = JointTrajectory(tuple(JOINT_NAMES[i] for i in perm), tr.times, tr.positions[:, perm],
                               tr.velocities[:, perm], tr.accelerations[:, perm])
    assert validate_joint_trajectory(shuffled, LIM, q0).ok
    dup = dataclasses.replace(tr, joint_names=JOINT_NAMES[:5] + (JOINT_NAMES[0],))
    assert validate_joint_trajectory(dup, LIM, q0).codes == {"joint_names"}
    five = JointTrajectory(JOINT_NAMES[:5], tr.times, tr.positions[:, :5], tr.velocities[:, :5])
    assert "joint_names" in validate_joint_trajectory(five, LIM, q0).codes


def test_missing_velocities_first_time_zero_and_empty_rejected():
    tr, q0 = _valid()
    rep = validate_joint_trajectory(dataclasses.replace(tr, velocities=None), LIM, q0)
    assert "shape" in rep.codes
    rep = validate_joint_trajectory(dataclasses.replace(tr, times=tr.times - tr.times[0]), LIM, q0)
    assert rep.codes == {"times"}
    empty = JointTrajectory(JOINT_NAMES, np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)))
    assert "shape" in validate_joint_trajectory(empty, LIM, q0).codes


def test_start_outside_hard_limits_rejected():
    q = READY.copy()
    q[2] = 3.1
    tr = time_parameterize(q[None], LIM)
    assert "start" in validate_joint_trajectory(tr, LIM, q).codes


def test_overshoot_between_waypoints_detected():
    # two waypoints inside the margin, moving outward at the middle one: cubic overshoots
    qa = READY.copy()
    qa[0] = 2.95
    qb = qa.copy()
    qb[0] = 3.02
    P = np.vstack([qa, qb, qb])
    V = np.zeros((3, 6))
    V[1, 0] = 0.4
    tr = JointTrajectory(JOINT_NAMES, np.array([0.5, 1.5, 2.5]), P, V)
    rep = validate_joint_trajectory(tr, LIM, qa, velocity_scaling=1.0, acceleration_scaling=1.0)
    assert "position_limit" in rep.codes
    assert np.max(P[:, 0]) < LIM.upper[0] - LIM.position_margin  # waypoints alone look fine


def test_acceleration_checked_between_waypoints():
    # sparse waypoints with exact velocities but a large cubic acceleration inside
    t = np.array([0.3, 0.6, 0.9])
    P = np.vstack([READY, READY + 0.2, READY + 0.2])
    V = np.vstack([np.zeros(6), np.full(6, 0.2), np.zeros(6)])
    rep = validate_joint_trajectory(JointTrajectory(JOINT_NAMES, t, P, V), LIM, READY,
                                    velocity_scaling=1.0, acceleration_scaling=0.3)
    assert "acceleration_limit" in rep.codes
    assert np.all(np.abs(V) <= LIM.velocity)


def test_first_segment_from_measured_state_is_checked():
    tr, q0 = _valid()
    # measured state inside the start tolerance, but moving fast: the controller's first
    # segment from that state must be within the limits too
    rep = validate_joint_trajectory(tr, LIM, q0, current_velocities=np.full(6, 2.0))
    assert "velocity_limit" in rep.codes or "acceleration_limit" in rep.codes


def test_all_reasons_reported_together():
    tr, q0 = _valid()
    V = tr.velocities.copy()
    V[-1, 1] = 0.1
    t = tr.times.copy()
    t[3] = t[2]
    rep = validate_joint_trajectory(dataclasses.replace(tr, velocities=V, times=t), LIM, q0 + 0.1)
    assert {"final_velocity", "times", "start"} <= rep.codes
    assert all(r for r in rep.reasons)


# ---------------------------------------------------------------- properties
joint_boxes = st.lists(
    st.lists(st.floats(-2.7, 2.7, allow_nan=False), min_size=6, max_size=6),
    min_size=2, max_size=6,
).map(np.asarray)


@PROPS
@given(
    wps=joint_boxes,
    n=st.integers(20, 400),
    vs=st.floats(0.05, 1.0),
    as_=st.floats(0.05, 1.0),
    period=st.sampled_from([0.004, 0.008, 0.01, 0.02, 0.05]),
    offset=st.one_of(st.none(), st.lists(st.floats(-0.4, 0.4), min_size=6, max_size=6)),
)
def test_timed_random_paths_always_pass_validation(wps, n, vs, as_, period, offset):
    path = smooth_path(wps, n)
    q_now = path[0] if offset is None else np.clip(path[0] + np.asarray(offset), -3.0, 3.0)
    tr = time_parameterize(path, LIM, vs, as_, period,
                           approach_from=None if offset is None else q_now)
    rep = validate_joint_trajectory(tr, LIM, q_now, velocity_scaling=vs, acceleration_scaling=as_)
    assert rep.ok, rep.reasons
    np.testing.assert_allclose(tr.positions[-1], path[-1])
    assert np.all(tr.velocities[-1] == 0.0)


@PROPS
@given(
    wps=joint_boxes,
    kind=st.sampled_from(["jump", "limit", "nan", "final_velocity"]),
    where=st.floats(0.05, 0.95),
    joint=st.integers(0, 5),
    vs=st.sampled_from([0.2, 0.5, 1.0]),
)
def test_injected_violations_rejected_for_the_right_reason(wps, kind, where, joint, vs):
    path = smooth_path(wps, 150)
    tr = time_parameterize(path, LIM, vs, vs)
    assume(len(tr) >= 4)  # a path that moves
    assert validate_joint_trajectory(tr, LIM, path[0], velocity_scaling=vs, acceleration_scaling=vs).ok
    P, V, A = tr.positions.copy(), tr.velocities.copy(), tr.accelerations.copy()
    i = int(np.clip(round(where * (len(tr) - 1)), 1, max(len(tr) - 2, 1)))
    expected = {
        "jump": {"velocity_limit", "acceleration_limit"},
        "limit": {"position_limit"},
        "nan": {"non_finite"},
        "final_velocity": {"final_velocity"},
    }[kind]
    if kind == "jump":
        P[i:, joint] += 0.3 * np.sign(0.1 - P[i, joint])  # a step, staying inside the limits
    elif kind == "limit":
        P[i, joint] = LIM.upper[joint] - LIM.position_margin / 2
    elif kind == "nan":
        V[i, joint] = np.nan
    else:
        V[-1, joint] = 1e-3
    bad = dataclasses.replace(tr, positions=P, velocities=V, accelerations=A)
    rep = validate_joint_trajectory(bad, LIM, path[0], velocity_scaling=vs, acceleration_scaling=vs)
    assert not rep.ok
    assert rep.codes & expected, (kind, rep.reasons)
    if kind in ("nan", "final_velocity"):
        assert rep.codes == expected, rep.reasons


@PROPS
@given(seed=st.integers(0, 10_000), quintic=st.booleans())
def test_segment_bounds_enclose_dense_sampling(seed, quintic):
    """The gate's closed-form/enclosure bounds are never below a 1000-point dense sampling."""
    from gmmkvs_ros.robot import gate as tm

    rng = np.random.default_rng(seed)
    S = 12
    h = rng.uniform(0.005, 0.5, S)
    p0, p1 = rng.normal(0, 1, (S, 6)), rng.normal(0, 1, (S, 6))
    v0, v1 = rng.normal(0, 1, (S, 6)), rng.normal(0, 1, (S, 6))
    if quintic:
        c = tm._quintic_coeffs(p0, v0, rng.normal(0, 3, (S, 6)), p1, v1, rng.normal(0, 3, (S, 6)), h)
    else:
        c = tm._cubic_coeffs(p0, v0, p1, v1, h)
    vb, ab, plo, phi = tm._segment_bounds(c, h, -np.full(6, 0.5), np.full(6, 0.5),
                                          np.full(6, 0.5), 48)
    tau = h[:, None] * np.linspace(0, 1, 1001)[None, :]
    C = [x[:, None, :] for x in c]
    T = tau[:, :, None]
    p, v, a = (tm._polyval(C, T, d) for d in (0, 1, 2))
    assert np.all(ab >= np.abs(a).max(axis=1) - 1e-9)
    assert np.all(ab <= np.abs(a).max(axis=1) * (1 + 1e-3) + 1e-9)  # exact, not loose
    assert np.all(vb >= np.abs(v).max(axis=1) - 1e-9)
    assert np.all(phi >= p.max(axis=1) - 1e-9) and np.all(plo <= p.min(axis=1) + 1e-9)
