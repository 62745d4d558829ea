"""Kinematics and timing speed: FK/IK per call, IK success rate, and the planning tail
(IK along a path + time parameterisation + validation) of a 5 s Cartesian path.

Figures (issue 4 item 7):

* ``plan_tail_5s_path``: IK (``ArmKinematics.ik_path``, orientation held) of a 5 s tool
  path sampled at 100 Hz (501 points, 0.37 m transport with a 5 cm lift), then ``time_parameterize`` (method "spline") and
  ``validate_joint_trajectory``; target <= 50 ms. Competitor: the same chain with
  toppra (method "toppra") for the timing step.
* ``timing_spline_vs_toppra_*``: the timing step alone on two joint paths, with
  accuracy figures for spline (default 0.1 s smoothing), spline unsmoothed and toppra:
  peak |v| / limit and |a| / limit at the samples and on the controller's interpolated
  (quintic) motion BEFORE the uniform slow-down every method gets when needed, the
  largest acceleration step between samples, and the final duration.
* ``fk_single``, ``fk_batch_per_point``, ``ik_pose_warm``, ``ik_position_held``:
  per-call medians (µs).
* ``ik_round_trip``: success rate of full-pose IK over 1000 random reachable poses,
  warm-started 0.3 rad (std) away, and max position error; plus the rate from random
  seeds with 20 restarts over 200 poses.

Run: ``.venv/bin/python bench/kinematics_speed.py [--repeats N] [--quick]``
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _common import Target, base_parser, emit, log, make_result, paired, repeat  # noqa: E402

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
PLACE = np.array([0.6, -0.1, 1.5, 0.2, 1.4, 0.3])


def tool_path(kin, n: int = 501, duration: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """A 5 s transport tool path (m): FK(READY) -> FK(PLACE), min-jerk timing, 5 cm lift.

    Returns the (n, 3) positions and the held orientation (the start's), (3, 3).
    """
    T0 = kin.fk(READY)
    t = np.linspace(0.0, duration, n)
    s = t / duration
    b = 10 * s**3 - 15 * s**4 + 6 * s**5
    chord = kin.fk(PLACE)[:3, 3] - T0[:3, 3]
    X = T0[:3, 3] + np.outer(b, chord) + np.outer(np.sin(np.pi * b), [0.0, 0.0, 0.05])
    return X, T0[:3, :3]


def bench_plan_tail(repeats: int) -> list[dict]:
    from gmmkvs_ros.robot import gate
    from gmmkvs_ros.robot import timing as tm
    from gmmkvs_ros.robot.kinematics import ArmKinematics

    kin = ArmKinematics()
    lim = tm.load_joint_limits()
    X, R = tool_path(kin)
    parts: dict[str, list[float]] = {"ik": [], "timing": [], "validation": []}
    info: dict = {}

    def chain(method: str, record: bool):
        t0 = time.perf_counter()
        res = kin.ik_path(X, R, READY)
        t1 = time.perf_counter()
        if res.failed_index is not None:
            raise RuntimeError(f"bench path not solvable at point {res.failed_index}")
        traj = tm.time_parameterize(res.q, lim, method=method)
        t2 = time.perf_counter()
        rep = gate.validate_joint_trajectory(traj, lim, READY)
        t3 = time.perf_counter()
        if not rep.ok:
            raise RuntimeError(f"bench trajectory rejected: {rep.reasons}")
        if record:
            parts["ik"].append(t1 - t0)
            parts["timing"].append(t2 - t1)
            parts["validation"].append(t3 - t2)
            info.update(points=len(X), ik_iterations=res.iterations,
                        trajectory_points=len(traj), trajectory_duration_s=traj.duration,
                        min_manipulability=float(res.manipulability.min()),
                        max_velocity_ratio=rep.max_velocity_ratio,
                        max_acceleration_ratio=rep.max_acceleration_ratio)
        return traj

    n = max(repeats, 7)
    ours, theirs = paired(lambda: chain("spline", True), lambda: chain("toppra", False),
                          repeats=n, warmup=1)
    breakdown = {f"{k}_ms_median": float(np.median(v[-n:]) * 1e3) for k, v in parts.items()}
    return [make_result(
        "plan_tail_5s_path", "ms", ours, scale=1e3,
        description="IK of a 5 s tool path at 100 Hz (501 points, orientation held) + "
                    "time_parameterize(spline) + validate_joint_trajectory",
        competitor="same chain with time_parameterize(method='toppra')",
        competitor_samples=theirs,
        targets=[Target("value", "<=", 50.0, "issue 4 item 7")],
        extra={**info, **breakdown, "velocity_scaling": lim.velocity_scaling,
               "acceleration_scaling": lim.acceleration_scaling,
               "waypoint_period_s": lim.waypoint_period})]


def _raw_accuracy(method: str, path: np.ndarray, lim, vs: float, as_: float,
                  smoothing: float | None = None) -> dict:
    """Peaks of one method's samples before the uniform slow-down (stretch = 1)."""
    from gmmkvs_ros.robot import timing as tm

    vmax, amax = lim.scaled(vs, as_)
    period = lim.waypoint_period
    if smoothing is None:
        smoothing = max(0.1, 4 * period) if method == "spline" else 0.0
    prof = tm._segment_profile(path, vmax, amax, method)
    t, P, V, A = tm._sample_segment(prof, period, 1.0, smoothing)
    traj = tm.JointTrajectory(lim.joint_names, t + period, P, V, A)
    vr_i, ar_i = tm._interpolated_peaks(traj, P[0], np.zeros(6), vmax, amax)
    # accelerations at the samples, excluding the two forced-to-rest end points
    ar_s = float(np.max(np.abs(A[1:-1]) / amax)) if len(A) > 2 else 0.0
    vr_s = float(np.max(np.abs(V) / vmax))
    final = tm.time_parameterize(path, lim, vs, as_, method=method, smoothing=smoothing)
    return {"smoothing_s": smoothing, "motion_time_before_slowdown_s": float(t[-1]),
            "sample_velocity_ratio": vr_s, "sample_acceleration_ratio": ar_s,
            "interpolated_velocity_ratio": vr_i, "interpolated_acceleration_ratio": ar_i,
            "largest_acceleration_step_ratio": float(np.max(np.abs(np.diff(A, axis=0)) / amax)),
            "final_duration_s": final.duration, "first_point_time_s": float(final.times[0])}


def bench_timing_methods(repeats: int) -> list[dict]:
    from gmmkvs_ros.robot import timing as tm
    from gmmkvs_ros.robot.kinematics import ArmKinematics

    kin = ArmKinematics()
    lim = tm.load_joint_limits()
    X, R = tool_path(kin)
    q_path = kin.ik_path(X, R, READY).q
    rng = np.random.default_rng(3)
    # a second, harder joint path: 5 random waypoints, densely resampled and smoothed
    wps = np.clip(READY + rng.normal(0.0, 0.8, (5, 6)), -2.8, 2.8)
    u = np.linspace(0, 1, 500)
    lin = np.stack([np.interp(u, np.linspace(0, 1, 5), wps[:, j]) for j in range(6)], axis=1)
    ker = np.ones(25) / 25
    pad = np.vstack([np.repeat(lin[:1], 25, 0), lin, np.repeat(lin[-1:], 25, 0)])
    zig = np.stack([np.convolve(pad[:, j], ker, mode="same") for j in range(6)], axis=1)[25:-25]
    out = []
    for label, path in (("ik_path_501", q_path), ("random_5_waypoints_500", zig)):
        for vs, as_ in ((lim.velocity_scaling, lim.acceleration_scaling), (1.0, 1.0)):
            ours, theirs = paired(lambda: tm.time_parameterize(path, lim, vs, as_, method="spline"),
                                  lambda: tm.time_parameterize(path, lim, vs, as_, method="toppra"),
                                  repeats=repeats, warmup=1)
            out.append(make_result(
                f"timing_spline_vs_toppra_{label}_s{vs:g}_{as_:g}", "ms", ours, scale=1e3,
                description=f"time_parameterize of a {len(path)}-point joint path, scalings "
                            f"v={vs:g} a={as_:g}: spline (ours) vs toppra",
                competitor="toppra 0.6 TOPPRA + ParametrizeConstAccel on the same spline",
                competitor_samples=theirs,
                extra={"spline": _raw_accuracy("spline", path, lim, vs, as_),
                       "spline_unsmoothed": _raw_accuracy("spline", path, lim, vs, as_, 0.0),
                       "toppra": _raw_accuracy("toppra", path, lim, vs, as_)}))
    return out


def bench_fk_ik(repeats: int, quick: bool) -> list[dict]:
    from gmmkvs_ros.robot.kinematics import ArmKinematics

    kin = ArmKinematics()
    rng = np.random.default_rng(0)
    Q = kin.random_configurations(200, rng)
    Ts = [kin.fk(q) for q in Q]
    seeds = [np.clip(q + rng.normal(0, 0.3, 6), kin.lower, kin.upper) for q in Q]
    it = iter(range(10**9))

    def fk_one():
        kin.fk(Q[next(it) % 200])

    def ik_one():
        i = next(it) % 200
        kin.ik(Ts[i], seeds[i])

    q0 = READY
    x0 = kin.fk(q0)[:3, 3]
    steps = rng.normal(0, 0.003, (200, 3))  # a 3 mm step, as along a 100 Hz path

    def ik_held():
        i = next(it) % 200
        kin.ik(x0 + steps[i], q0)

    out = [
        make_result("fk_single", "us", repeat(fk_one, repeats, number=2000), scale=1e6,
                    description="ArmKinematics.fk(q) -> (4, 4), one call"),
        make_result("fk_batch_per_point", "us",
                    repeat(lambda: kin.fk_positions(Q), repeats, number=10) / len(Q), scale=1e6,
                    description="ArmKinematics.fk_positions(Q (200, 6)) per point"),
        make_result("ik_pose_warm", "us", repeat(ik_one, repeats, number=200), scale=1e6,
                    description="full-pose IK, seed 0.3 rad (std) from the solution"),
        make_result("ik_position_held", "us", repeat(ik_held, repeats, number=200), scale=1e6,
                    description="position IK with the seed's orientation held, 3 mm step"),
    ]
    n_rt = 200 if quick else 1000
    rng = np.random.default_rng(12345)
    Q = kin.random_configurations(n_rt, rng)
    ok = 0
    worst = 0.0
    t0 = time.perf_counter()
    for q in Q:
        T = kin.fk(q)
        res = kin.ik(T, np.clip(q + rng.normal(0, 0.3, 6), kin.lower, kin.upper))
        if res.success:
            ok += 1
            worst = max(worst, float(np.linalg.norm(kin.fk(res.q)[:3, 3] - T[:3, 3])))
    t_rt = time.perf_counter() - t0
    n_cold = 50 if quick else 200
    cold_ok = 0
    for q in Q[:n_cold]:
        res = kin.ik(kin.fk(q), rng.uniform(kin.lower, kin.upper), restarts=20, rng=1)
        cold_ok += int(res.success)
    out.append(make_result(
        "ik_round_trip", "success_rate", [ok / n_rt],
        description=f"FK -> IK over {n_rt} random reachable poses (full pose, warm start "
                    "0.3 rad std away); one pass, so no spread",
        targets=[Target("value", ">=", 0.99, "issue 4 item 6"),
                 Target("max_position_error_m", "<", 1e-4)],
        extra={"poses": n_rt, "successes": ok, "max_position_error_m": worst,
               "seconds": t_rt, "cold_start_poses": n_cold,
               "cold_start_success_rate_20_restarts": cold_ok / n_cold}))
    return out


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    results: list[dict] = []
    log("kinematics_speed: plan tail")
    results += bench_plan_tail(args.repeats)
    log("kinematics_speed: timing methods")
    results += bench_timing_methods(args.repeats)
    log("kinematics_speed: FK / IK")
    results += bench_fk_ik(args.repeats, args.quick)
    emit("kinematics_speed", results, t0, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
