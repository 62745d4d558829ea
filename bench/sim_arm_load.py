"""sim_arm on the real graph: achieved /joint_states rate, CPU and peak RSS while working.

The simulated arm runs in its own process at its default 200 Hz; this process
subscribes /joint_states and calls ``~/hand_guide`` (plays sample demonstration 1 as
a hand-guided drag, the sim_arm's heaviest work) while counting messages.

Figures (issue 8 item 2, "peak RSS of each node process while working"):

* ``sim_arm_rate``: /joint_states messages per second seen here, >= 5 windows of 1 s;
  target: >= 195 Hz over all windows together (the driver's 200 Hz).
* ``sim_arm_cpu``: CPU of the sim_arm process, % of one core, same windows.
* ``sim_arm_peak_rss``: peak RSS of the process over the run (MiB).

Run: ``.venv/bin/python bench/sim_arm_load.py [--repeats N]``
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import BENCH_DOMAIN_IDS, base_parser, force_ros_env, log  # noqa: E402

DOMAIN = int(os.environ.get("GMMKVS_BENCH_DOMAIN_ID", BENCH_DOMAIN_IDS["other"]))
force_ros_env(DOMAIN)

from _common import Target, emit, make_result, make_skipped  # noqa: E402


def run(args) -> list[dict]:
    from sensor_msgs.msg import JointState

    from _graph import Collector, GraphClient, NodeProcess

    work = tempfile.mkdtemp(prefix="bench_sim_")
    node = NodeProcess("sim_arm", {}, DOMAIN, work).start()
    client = GraphClient("bench_sim_client", DOMAIN)
    results: list[dict] = []
    try:
        js = Collector(client, JointState, "/joint_states", depth=1000)
        if not client.wait_for_service("/sim_arm/hand_guide", timeout=30):
            raise RuntimeError("sim_arm ~/hand_guide not available after 30 s; log: " + node.log_tail())
        if not js.wait_count(50, 20):
            raise RuntimeError("no /joint_states from sim_arm within 20 s")
        answer: dict = {}

        def guide() -> None:  # hand-guided playback runs while we measure
            answer["result"] = client.call_trigger("/sim_arm/hand_guide", timeout=120)

        th = threading.Thread(target=guide, daemon=True)
        th.start()
        rates, cpus = [], []
        n_start, t_start = len(js.items), time.perf_counter()
        for _ in range(args.repeats):
            n0, c0, t0 = len(js.items), node.cpu_seconds(), time.perf_counter()
            time.sleep(1.0)
            dt = time.perf_counter() - t0
            rates.append((len(js.items) - n0) / dt)
            cpus.append(100.0 * (node.cpu_seconds() - c0) / dt)
        overall = (len(js.items) - n_start) / (time.perf_counter() - t_start)
        th.join(120)
        ok, msg, dt = answer.get("result", (False, "no answer", 0.0))
        log(f"sim_arm: {sum(rates) / len(rates):.1f} Hz, hand_guide ok={ok}")
        extra = {"hand_guide_success": ok, "hand_guide_answer": msg[:300], "hand_guide_s": dt,
                 "overall_rate_hz": overall}
        results.append(make_result("sim_arm_rate", "Hz", rates,
                                   description="/joint_states rate from sim_arm during hand-guided playback",
                                   targets=[Target("overall_rate_hz", ">=", 195.0,
                                                   "the driver's 200 Hz, over all windows")],
                                   extra=extra))
        results.append(make_result("sim_arm_cpu", "% of one core", cpus,
                                   description="sim_arm process CPU during hand-guided playback",
                                   extra=extra))
        results.append(make_result("sim_arm_peak_rss", "MiB", [node.peak_rss_mib()],
                                   description="peak RSS of the sim_arm process over the run",
                                   extra={"rss_samples": len(node.rss_samples)}))
    finally:
        client.close()
        rc = node.stop()
        log(f"sim_arm exited with {rc}")
    for r in results:
        r["extra"]["node_exit_code"] = rc
    return results


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        import gmmkvs_ros.ros.nodes.sim_arm  # noqa: F401
        results = run(args)
    except ImportError as err:
        results = [make_skipped("sim_arm_rate", f"module missing: {err}")]
    except Exception as err:  # report, do not hide the other figures
        import traceback
        traceback.print_exc()
        emit("sim_arm_load", [make_skipped("sim_arm_load", f"failed: {type(err).__name__}: {err}")],
             t0, args.out, ros_domain_id=DOMAIN)
        return 1
    emit("sim_arm_load", results, t0, args.out, ros_domain_id=DOMAIN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
