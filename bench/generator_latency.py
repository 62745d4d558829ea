"""Generator latency on the real graph: ``~/generate`` -> trajectory on the controller topic.

Setup: a model trained from the 9 sample demonstrations (MotionSkill, cartesian,
k by KVS) is saved to a temporary file; the generator node runs in its own process
with that ``model_path`` and ``waypoint_period`` 0.01 s (100 Hz waypoints); this
process publishes /joint_states at 200 Hz (the driver's rate) at the start pose
(a pose part-way along sample demonstration 1, chosen so the planned motion lasts
about 5 s, see :func:`pick_start`) and subscribes the controller topic
``/joint_trajectory_controller/joint_trajectory``.

Figures (issue 8 item 2):

* ``generator_generate_roundtrip``: time from sending the ``~/generate`` request to
  the JointTrajectory arriving on the controller topic, over 50 sequential calls:
  median (target <= 100 ms) and p95; split into rollout / IK / timing / validation
  (Plan.timings, reported by the node), final validation + conversion, publish,
  and the rest (service transport, DDS delivery, executor).
* ``generator_peak_rss``: peak RSS of the generator process while it works (MiB).
* ``workspace_gate_cost``: in this process, on the same start: the workspace and
  self-collision gate on the planned trajectory (200 Hz samples), and ``skill.plan`` with
  the gate on and off, interleaved (medians of ``--repeats`` x 10 calls).

Run: ``.venv/bin/python bench/generator_latency.py [--calls 50]``
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import BENCH_DOMAIN_IDS, base_parser, force_ros_env, log  # noqa: E402

DOMAIN = int(os.environ.get("GMMKVS_BENCH_DOMAIN_ID", BENCH_DOMAIN_IDS["generator_latency"]))
force_ros_env(DOMAIN)  # before anything imports rclpy

import numpy as np  # noqa: E402

from _common import Target, emit, make_result, make_skipped, percentile  # noqa: E402
from _data import train_sample_model  # noqa: E402

TRAJ_TOPIC = "/joint_trajectory_controller/joint_trajectory"


def pick_start(skill, demo_q: np.ndarray, want_s: float) -> tuple[np.ndarray, dict]:
    """A start pose on sample demonstration 1 whose planned motion lasts about ``want_s``.

    Issue 8 fixes the workload as a 5 s motion at 100 Hz waypoints; the demonstrations'
    own starts give 11-17 s motions, so the start is taken part-way along the first
    demonstration (fractions 0.30..0.60), the one whose plan is closest to ``want_s``.
    """
    best = None
    for f in np.arange(0.30, 0.601, 0.05):
        q0 = np.asarray(demo_q[int(round(f * (len(demo_q) - 1)))], float)
        try:
            plan = skill.plan(q0, velocity_scaling=0.5, acceleration_scaling=0.5, waypoint_period=0.01)
        except ValueError:
            continue
        dur = float(plan.trajectory.times[-1])
        if best is None or abs(dur - want_s) < abs(best[2] - want_s):
            best = (q0, float(f), dur, len(plan.trajectory.times),
                    None if plan.tool_path is None else len(plan.tool_path))
    if best is None:
        raise RuntimeError("no start along sample demonstration 1 could be planned")
    q0, f, dur, pts, path_pts = best
    return q0, {"demo": 1, "fraction_along_demo": round(f, 2), "planned_duration_s": dur,
                "planned_points": pts, "rollout_path_points": path_pts, "q_start": q0.tolist()}


def gate_cost(skill, q0: np.ndarray, n: int) -> dict:
    """Cost of the workspace gate on the bench's plan, and of plan() with it on / off."""
    from gmmkvs_ros.robot.collision import WorkspaceSettings

    off = WorkspaceSettings(check_workspace=False, check_self_collision=False)
    kw = dict(velocity_scaling=0.5, acceleration_scaling=0.5, waypoint_period=0.01)
    plan = skill.plan(q0, **kw)
    gate = skill.workspace_gate()
    t_gate, t_on, t_off = [], [], []
    for _ in range(n):
        t0 = time.perf_counter()
        rep = gate.check(plan.trajectory, q0)
        t_gate.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        skill.plan(q0, **kw)
        t_on.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        skill.plan(q0, workspace=off, **kw)
        t_off.append(time.perf_counter() - t0)
    return make_result(
        "workspace_gate_cost", "ms", t_gate, scale=1e3,
        description="workspace + self-collision gate on the bench plan (in process)",
        extra={"samples_checked": rep.samples, "trajectory_points": len(plan.trajectory.times),
               "checked_pairs": len(gate.checked_pairs), "ok": rep.ok,
               "plan_with_gate_ms_median": float(np.median(t_on) * 1e3),
               "plan_without_gate_ms_median": float(np.median(t_off) * 1e3),
               "plan_with_gate_ms_min": float(np.min(t_on) * 1e3),
               "plan_without_gate_ms_min": float(np.min(t_off) * 1e3),
               "gate_ms_min": float(np.min(t_gate) * 1e3), "repeats": n})


def run(args) -> list[dict]:
    from trajectory_msgs.msg import JointTrajectory

    from _graph import Collector, GraphClient, JointStatePublisher, NodeProcess, parse_fields

    work = tempfile.mkdtemp(prefix="bench_gen_")
    model_path = os.path.join(work, "model.json")
    t0 = time.perf_counter()
    skill, qs = train_sample_model(model_path)
    log(f"generator_latency: trained sample model (k={skill.model_.n_components_}) in "
        f"{time.perf_counter() - t0:.2f} s")
    q_start, start_info = pick_start(skill, qs[0], args.motion)
    log(f"generator_latency: start {start_info}")
    results: list[dict] = [gate_cost(skill, q_start, 10 * args.repeats)]

    node = NodeProcess("generator", {
        "model_path": model_path, "model_topic": "/bench_gen/model", "dry_run": False,
        "velocity_scaling": 0.5, "acceleration_scaling": 0.5, "waypoint_period": 0.01,
        "max_state_age": 0.5, "execution": "topic",  # measured: plan + publish on the topic
    }, DOMAIN, work).start()
    client = GraphClient("bench_generator_client", DOMAIN)
    try:
        js = JointStatePublisher(client, 200.0, q_start)
        traj = Collector(client, JointTrajectory, TRAJ_TOPIC, depth=100)
        js.start()
        if not client.wait_for_service("/generator/generate", timeout=30):
            raise RuntimeError("generator ~/generate not available after 30 s; log: " + node.log_tail())
        js.wait_for_subscribers(1, 10)
        # Warm-up: first calls pay imports / caches / discovery of the controller subscriber.
        for _ in range(3):
            n = len(traj.items)
            ok, msg, _ = client.call_trigger("/generator/generate", timeout=30)
            if not ok:
                raise RuntimeError(f"~/generate failed at warm-up: {msg}")
            traj.wait_count(n + 1, 5)
        t_work = time.perf_counter()
        cpu0 = node.cpu_seconds()
        rtt, srv, fields_all, failures = [], [], [], []
        for i in range(args.calls):
            n = len(traj.items)
            t_req = time.perf_counter()
            ok, msg, dt = client.call_trigger("/generator/generate", timeout=30)
            if not ok:
                failures.append(msg)
                continue
            if not traj.wait_count(n + 1, 5):
                failures.append("trajectory not seen on the controller topic within 5 s")
                continue
            rtt.append(traj.items[n][0] - t_req)
            srv.append(dt)
            fields_all.append(parse_fields(msg))
        cpu_used = node.cpu_seconds() - cpu0
        wall = time.perf_counter() - t_work
        js.stop()
        last = traj.items[-1][1] if traj.items else None
        dur = (last.points[-1].time_from_start.sec + last.points[-1].time_from_start.nanosec * 1e-9
               if last is not None and last.points else None)
        split_keys = ["rollout", "ik", "timing", "validation", "workspace", "plan",
                      "final_validation", "final_workspace", "preview", "publish"]
        split = {}
        for k in split_keys:
            v = [f.get("timings", {}).get(k) for f in fields_all]
            v = [x for x in v if isinstance(x, (int, float))]
            if v:
                split[k + "_ms_median"] = float(np.median(v) * 1e3)
        totals = [f.get("total_time") for f in fields_all if isinstance(f.get("total_time"), (int, float))]
        if totals and len(totals) == len(srv):
            split["in_callback_total_ms_median"] = float(np.median(totals) * 1e3)
            # Service round trip minus the time inside the callback: request/response
            # transport and executor scheduling (the trajectory itself is published
            # inside the callback, before the response is sent).
            split["service_transport_ms_median"] = float(np.median(np.asarray(srv) - np.asarray(totals)) * 1e3)
        if rtt:
            results.append(make_result(
                "generator_generate_roundtrip", "ms", rtt, scale=1e3,
                description="~/generate request -> JointTrajectory on the controller topic, "
                            f"{len(rtt)} sequential calls, 100 Hz waypoints",
                targets=[Target("value", "<=", 100.0, "median ms")],
                extra={"calls": args.calls, "answered": len(rtt), "failures": failures[:5],
                       "n_failures": len(failures),
                       "p95_ms": percentile(np.asarray(rtt) * 1e3, 95),
                       "service_response_ms_median": float(np.median(srv) * 1e3),
                       "trajectory_duration_s": dur,
                       "trajectory_points": len(last.points) if last is not None else None,
                       "response_fields_example": {k: v for k, v in (fields_all[-1] if fields_all else {}).items()
                                                   if k != "timings"},
                       "split": split,
                       "k": int(skill.model_.n_components_), "start": start_info,
                       "generator_cpu_percent_of_one_core": 100.0 * cpu_used / wall if wall > 0 else None}))
        else:
            results.append(make_skipped("generator_generate_roundtrip",
                                        f"no successful call: {failures[:3]}"))
        peak = node.peak_rss_mib(since=t_work)
        results.append(make_result(
            "generator_peak_rss", "MiB", [node.peak_rss_mib()],
            description="peak RSS of the generator process over the whole run (50 calls)",
            extra={"peak_rss_during_calls_mib": peak,
                   "rss_samples": len(node.rss_samples)}))
    finally:
        client.close()
        rc = node.stop()
        log(f"generator exited with {rc}")
    for r in results:
        r.setdefault("extra", {})["node_exit_code"] = rc
    return results


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=50)
    p.add_argument("--motion", type=float, default=5.0, help="wanted motion duration (s)")
    args = p.parse_args(argv)
    if args.quick:
        args.calls = min(args.calls, 10)
    t0 = time.perf_counter()
    try:
        import gmmkvs_ros.robot.skill  # noqa: F401
        import gmmkvs_ros.ros.nodes.generator  # noqa: F401
        results = run(args)
    except ImportError as err:
        results = [make_skipped("generator_generate_roundtrip", f"module missing: {err}")]
    except Exception as err:  # a broken node must not hide the other figures: report it
        import traceback
        traceback.print_exc()
        results = [make_skipped("generator_latency", f"failed: {type(err).__name__}: {err}")]
        emit("generator_latency", results, t0, args.out, ros_domain_id=DOMAIN)
        return 1
    emit("generator_latency", results, t0, args.out, ros_domain_id=DOMAIN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
