"""Load and soak runs on the real graph (issue 7 item 4), printing JSON.

Recorder, learner and generator run as separate processes (loopback DDS, ROS_DOMAIN_ID
91 unless GMMKVS_BENCH_DOMAIN_ID is set); this process publishes /joint_states and
calls the services. Every message count is published vs found in the bag by the
mcap library's reader.

=========================  ======================  ===========================
run                        default (make bench)    ``--long`` (issue 7 item 4)
=========================  ======================  ===========================
1 kHz flood, recorder      10 s                    60 s
500 Hz, 3 demos in a row   3 x 6 s                 3 x 200 s (10 minutes)
~/generate back to back    100 calls               100 calls
~/generate concurrent      10 calls, 5 clients     10 calls, 5 clients
~/train during 1 kHz flood 1 training, 8 s flood   3 trainings, 30 s flood
~/train during 200 Hz      1 training, 8 s         3 trainings, 30 s
=========================  ======================  ===========================

Targets: 0 lost everywhere; RSS growth of the recorder over the three demonstrations
< 5 MiB; every ~/generate answered (back to back: successfully; concurrent: planned or
refused as busy, nothing else).

Run: ``.venv/bin/python bench/reliability.py [--long]``  (the long form takes ~13 minutes
and is NOT part of ``make bench``).

``--only train`` runs just the two ~/train-during-a-stream figures; ``--train-modes
worker,thread`` measures them for each way the learner trains (its ``train_in_worker``
parameter: a lower-priority worker process, the default, or the node's own thread), one
fresh learner per mode, in one session; figures of a mode other than ``worker`` get the
suffix ``_<mode>``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import BENCH_DOMAIN_IDS, base_parser, force_ros_env, log  # noqa: E402

DOMAIN = int(os.environ.get("GMMKVS_BENCH_DOMAIN_ID", BENCH_DOMAIN_IDS["reliability"]))
force_ros_env(DOMAIN)

import numpy as np  # noqa: E402

from _common import Target, emit, make_result, make_skipped, percentile  # noqa: E402
from _data import sample_demo_dir  # noqa: E402


def flood(client, rec, demo_dir: str, rate: float, duration: float) -> dict:
    from _graph import record_once

    r = record_once(client, rec, demo_dir, rate, duration)
    r.pop("during", None)
    return r


def soak(client, rec, demo_dir: str, rate: float, per_demo: float, n_demos: int = 3) -> dict:
    from _graph import record_once

    runs = []
    # RSS baseline after one short warm-up demo (first-use allocations are not growth).
    record_once(client, rec, demo_dir, rate, 2.0)
    time.sleep(0.5)
    rss0 = rec.rss() / 2**20
    t0 = time.perf_counter()
    for i in range(n_demos):
        r = record_once(client, rec, demo_dir, rate, per_demo)
        r.pop("during", None)
        runs.append(r)
        log(f"soak demo {i + 1}: published {r['published']} recorded {r['recorded']} "
            f"rss {r['rss_after_mib']:.1f} MiB")
    time.sleep(0.5)
    rss1 = rec.rss() / 2**20
    return {"runs": runs, "rss_baseline_mib": rss0, "rss_end_mib": rss1, "growth_mib": rss1 - rss0,
            "peak_rss_mib": rec.peak_rss_mib(since=t0),
            "lost_total": int(sum((r["lost"] if r["lost"] is not None else 10**9) for r in runs))}


def train_during_flood(client, rec, demo_dir: str, rate: float, duration: float,
                       trainings: int) -> dict:
    from _graph import record_once

    train_results = []

    def during():
        # Trainings start while /joint_states floods; they run in this thread.
        for _ in range(trainings):
            ok, msg, dt = client.call_trigger("/learner/train", timeout=120)
            train_results.append({"success": ok, "seconds": dt, "message": msg[:200]})
        return None

    th = threading.Thread(target=during, daemon=True)

    def start_training():
        th.start()

    r = record_once(client, rec, demo_dir, rate, duration, during=start_training)
    th.join(180)
    r.pop("during", None)
    r["trainings"] = train_results
    return r


def generate_load(clients, n_back_to_back: int, n_concurrent: int) -> dict:
    main = clients[0]
    lat, fails = [], []
    for _ in range(n_back_to_back):
        ok, msg, dt = main.call_trigger("/generator/generate", timeout=30)
        (lat if ok else fails).append(dt if ok else msg[:200])
    # Concurrent: n_concurrent calls fired at once, spread over the client nodes.
    conc_lat: list[float] = []
    conc_fail: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(n_concurrent)

    def one(c):
        barrier.wait()
        ok, msg, dt = c.call_trigger("/generator/generate", timeout=60)
        with lock:
            (conc_lat if ok else conc_fail).append(dt if ok else msg[:200])

    threads = [threading.Thread(target=one, args=(clients[i % len(clients)],)) for i in range(n_concurrent)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(90)
    return {"back_to_back_s": lat, "back_to_back_failures": fails,
            "concurrent_s": conc_lat, "concurrent_failures": conc_fail}


def _recorder_figures(c, rec, demo_dir: str, L: bool) -> list[dict]:
    """The 1 kHz flood and the 500 Hz soak of the recorder alone."""
    results: list[dict] = []
    d = 60.0 if L else 10.0
    r = flood(c, rec, demo_dir, 1000.0, d)
    log(f"1 kHz flood {d:.0f} s: published {r['published']} recorded {r['recorded']}")
    results.append(make_result(
        "reliability_flood_1khz_lost", "messages", [r["lost"] if r["lost"] is not None else np.nan],
        description=f"recorder fed /joint_states at 1 kHz for {d:.0f} s: published - recorded",
        targets=[Target("value", "==", 0.0, "0 lost")], extra=r))

    per = 200.0 if L else 6.0
    s = soak(c, rec, demo_dir, 500.0, per)
    results.append(make_result(
        "reliability_soak_500hz_rss_growth", "MiB", [s["growth_mib"]],
        description=f"recorder RSS growth over 3 demonstrations of {per:.0f} s at 500 Hz "
                    "(after a warm-up demo)",
        targets=[Target("value", "<", 5.0, "MiB"), Target("lost_total", "==", 0.0, "0 lost")],
        extra={**s, "lost_total": s["lost_total"]}))
    return results


def _train_figures(c, rec, demo_dir: str, fd: float, trainings: int, suffix: str,
                   mode: str) -> list[dict]:
    """~/train during a 1 kHz and a 200 Hz /joint_states stream: messages lost by the recorder."""
    results = []
    # 1 kHz, then the driver's real rate (200 Hz): shows whether a loss is rate-bound.
    for name, rate in (("flood", 1000.0), ("200hz", 200.0)):
        tr = train_during_flood(c, rec, demo_dir, rate, fd, trainings)
        ok = sum(1 for t in tr["trainings"] if t["success"])
        log(f"~/train ({mode}) during {rate:.0f} Hz: published {tr['published']} recorded "
            f"{tr['recorded']} lost {tr['lost']}; trainings ok {ok}/{len(tr['trainings'])}")
        results.append(make_result(
            f"reliability_train_during_{name}_lost{suffix}", "messages",
            [tr["lost"] if tr["lost"] is not None else np.nan],
            description=f"~/train on the learner (training in the {mode}) while the recorder "
                        f"records {rate:.0f} Hz for {fd:.0f} s",
            targets=[Target("value", "==", 0.0, "0 lost"),
                     Target("trainings_ok", "==", float(len(tr["trainings"])),
                            "every training succeeds")],
            extra={**tr, "trainings_ok": ok, "train_mode": mode}))
    return results


def _start_learner(mode: str, work: str):
    from _graph import NodeProcess

    return NodeProcess("learner", {"demo_dir": sample_demo_dir(),
                                   "model_path": os.path.join(work, f"learned_{mode}.json"),
                                   "write_plots": False, "train_in_worker": mode == "worker"},
                       DOMAIN, work).start()


def _restart_learner(procs: dict, learner, mode: str, work: str, client):
    """A fresh learner training in ``mode`` (the previous one stopped), its ~/train up."""
    if learner is not None:
        learner.stop()
    learner = procs["learner"] = _start_learner(mode, work)
    if not client.wait_for_service("/learner/train", timeout=60):
        raise RuntimeError(f"learner ({mode}) ~/train not available after 60 s; log: "
                           f"{learner.log_tail(600)}")
    time.sleep(1.0)  # the worker's warm-up (imports) is not part of the figure
    return learner


def run(args) -> list[dict]:
    from _graph import Collector, GraphClient, JointStatePublisher, NodeProcess
    from _data import train_sample_model

    work = tempfile.mkdtemp(prefix="bench_rel_")
    demo_dir = os.path.join(work, "demos")
    os.makedirs(demo_dir)
    model_path = os.path.join(work, "gen_model.json")
    skill, qs = train_sample_model(model_path)
    q_start = np.asarray(qs[0][0], float)

    rec = NodeProcess("recorder", {"demo_dir": demo_dir, "segmentation": "manual",
                                   "recover_on_start": False}, DOMAIN, work).start()
    learner = _start_learner(args.train_modes[0], work)
    gen = NodeProcess("generator", {"model_path": model_path, "model_topic": "/bench_rel/none",
                                    "waypoint_period": 0.01, "execution": "topic"},
                      DOMAIN, work).start()
    procs = {"recorder": rec, "learner": learner, "generator": gen}
    clients = [GraphClient("bench_rel_client", DOMAIN)]
    results: list[dict] = []
    L = args.long
    try:
        for svc, proc in (("/recorder/start", rec), ("/learner/train", learner),
                          ("/generator/generate", gen)):
            t_w = time.perf_counter()
            if not clients[0].wait_for_service(svc, timeout=60):
                raise RuntimeError(f"{svc} not available after 60 s (process alive: {proc.alive()}); "
                                   f"log: {proc.log_tail(600)}")
            log(f"{svc} available after {time.perf_counter() - t_w:.1f} s")
        c = clients[0]

        if args.only != "train":
            results += _recorder_figures(c, rec, demo_dir, L)
        fd = 30.0 if L else 8.0
        for i, mode in enumerate(args.train_modes):
            if i:
                learner = _restart_learner(procs, learner, mode, work, c)
            results += _train_figures(c, rec, demo_dir, fd, 3 if L else 1,
                                      "" if mode == "worker" else f"_{mode}", mode)
        if args.only == "train":
            return results

        # Generator load: a fixed measured state at 200 Hz, as the driver publishes.
        js = JointStatePublisher(c, 200.0, q_start)
        js.start()
        js.wait_for_subscribers(1, 10)
        # stands in for the controller: the generator refuses a topic nobody subscribes to
        from trajectory_msgs.msg import JointTrajectory

        Collector(c, JointTrajectory, "/joint_trajectory_controller/joint_trajectory", depth=10)
        time.sleep(0.5)
        # The floods above were other /joint_states publishers: the generator refuses to plan
        # for state_conflict_window (10 s) after it saw a second stream of the arm's joints
        # (docs/nodes.md). A driver is one stream; wait that window out before measuring.
        settle = time.monotonic() + 30.0
        while time.monotonic() < settle:
            ok, _msg, _dt = c.call_trigger("/generator/generate", timeout=30)
            if ok:
                break
            time.sleep(1.0)
        clients += [GraphClient(f"bench_rel_client_{i}", DOMAIN) for i in range(1, 5)]
        for cl in clients[1:]:
            cl.wait_for_service("/generator/generate", timeout=30)
        g = generate_load(clients, 100, 10)
        js.stop()
        b2b = g["back_to_back_s"]
        results.append(make_result(
            "reliability_generate_back_to_back", "ms", b2b if b2b else [np.nan], scale=1e3,
            description="100 ~/generate calls back to back (service round trip)",
            targets=[Target("answered", "==", 100.0, "all answered successfully")],
            extra={"answered": len(b2b), "failures": g["back_to_back_failures"][:5],
                   "p95_ms": percentile(np.asarray(b2b) * 1e3, 95) if b2b else None}))
        cc = g["concurrent_s"]
        # ~/generate refuses a request while another is served ("busy", issue 14): with ten
        # calls at once, a busy refusal is an answer; any other failure is not.
        busy = [m for m in g["concurrent_failures"] if "busy:" in m]
        other = [m for m in g["concurrent_failures"] if "busy:" not in m]
        results.append(make_result(
            "reliability_generate_concurrent", "ms", cc if cc else [np.nan], scale=1e3,
            description="10 ~/generate calls fired at once from 5 client nodes (service round "
                        "trip of the successful ones; the others must be busy refusals)",
            targets=[Target("answered", "==", 10.0, "all answered: planned or refused as busy"),
                     Target("other_failures", "==", 0.0, "no failure but busy")],
            extra={"answered": len(cc) + len(busy), "succeeded": len(cc), "busy": len(busy),
                   "other_failures": len(other), "clients": len(clients), "failures": other[:5],
                   "p95_ms": percentile(np.asarray(cc) * 1e3, 95) if cc else None}))
        for name, p in procs.items():
            results.append(make_result(
                f"reliability_peak_rss_{name}", "MiB", [p.peak_rss_mib()],
                description=f"peak RSS of the {name} process over the whole reliability run",
                extra={"alive_at_end": p.alive()}))
    finally:
        for cl in clients:
            cl.close()
        codes = {n: p.stop() for n, p in procs.items()}
        log(f"exit codes {codes}")
    for r in results:
        r["extra"]["node_exit_codes"] = codes
    return results


def _modes(text: str) -> list[str]:
    import argparse

    modes = [m.strip() for m in text.split(",") if m.strip()]
    if not modes or any(m not in ("worker", "thread") for m in modes):
        raise argparse.ArgumentTypeError(f"--train-modes takes worker and/or thread, got {text!r}")
    return modes


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--long", action="store_true", help="the full-length soaks of issue 7 item 4 (~13 min)")
    p.add_argument("--only", choices=("all", "train"), default="all",
                   help="train: only the ~/train-during-a-stream figures (default all)")
    p.add_argument("--train-modes", type=_modes, default=["worker"], metavar="MODE[,MODE]",
                   help="how the learner trains for those figures: worker (default), thread, "
                        "or both in one session, e.g. thread,worker")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        import gmmkvs_ros.robot.skill  # noqa: F401
        import gmmkvs_ros.ros.nodes.generator  # noqa: F401
        import gmmkvs_ros.ros.nodes.learner  # noqa: F401
        import gmmkvs_ros.ros.nodes.recorder  # noqa: F401
        results = run(args)
    except ImportError as err:
        results = [make_skipped("reliability", f"module missing: {err}")]
    except Exception as err:  # a broken node must not hide the other figures: report it
        import traceback
        traceback.print_exc()
        results = [make_skipped("reliability", f"failed: {type(err).__name__}: {err}")]
        emit("reliability", results, t0, args.out, ros_domain_id=DOMAIN)
        return 1
    emit("reliability", results, t0, args.out, ros_domain_id=DOMAIN, mode="long" if args.long else "short")
    return 0


if __name__ == "__main__":
    sys.exit(main())
