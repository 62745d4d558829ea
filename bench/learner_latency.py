"""Learner latency on the real graph: ``~/train`` on the 9 sample demonstrations.

The learner node runs in its own process with ``demo_dir`` = the sample
demonstrations, a temporary ``model_path``, cartesian space, k by KVS, plots off
(plots are a convenience written after the model; their cost is reported once with
``--plots``). This process calls ``/learner/train`` and listens on the latched
``/learner/model`` announcement.

Figures (issue 8 item 2):

* ``learner_train_roundtrip``: request -> response of ``~/train`` (s), >= 5 calls,
  with the node's own split (read / fit / save) from the response;
  ``announce_minus_response_ms``: arrival of the ``~/model`` announcement relative to the response (negative: before it).
* ``learner_peak_rss``: peak RSS of the learner process while training (MiB).

Run: ``.venv/bin/python bench/learner_latency.py [--repeats 5] [--plots]``
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import BENCH_DOMAIN_IDS, base_parser, force_ros_env, log  # noqa: E402

DOMAIN = int(os.environ.get("GMMKVS_BENCH_DOMAIN_ID", BENCH_DOMAIN_IDS["learner_latency"]))
force_ros_env(DOMAIN)

import numpy as np  # noqa: E402

from _common import emit, make_result, make_skipped  # noqa: E402
from _data import sample_demo_dir  # noqa: E402


def run(args) -> list[dict]:
    from std_msgs.msg import String

    from _graph import Collector, GraphClient, NodeProcess, parse_fields

    work = tempfile.mkdtemp(prefix="bench_learn_")
    node = NodeProcess("learner", {
        "demo_dir": sample_demo_dir(), "model_path": os.path.join(work, "model.json"),
        "space": "cartesian", "k_method": "kvs", "write_plots": bool(args.plots),
    }, DOMAIN, work).start()
    client = GraphClient("bench_learner_client", DOMAIN)
    results: list[dict] = []
    try:
        ann = Collector(client, String, "/learner/model", depth=10, latched=True)
        if not client.wait_for_service("/learner/train", timeout=30):
            raise RuntimeError("learner ~/train not available after 30 s; log: " + node.log_tail())
        t_work = time.perf_counter()
        rtt, fields_all, ann_delay, failures = [], [], [], []
        for i in range(args.repeats + 1):  # first call is a warm-up (imports, caches)
            n = len(ann.items)
            ok, msg, dt = client.call_trigger("/learner/train", timeout=120)
            t_resp = time.perf_counter()
            if not ok:
                failures.append(msg[:300])
                continue
            got = ann.wait_count(n + 1, 10)
            if i == 0:
                continue
            rtt.append(dt)
            fields_all.append(parse_fields(msg))
            if got:
                ann_delay.append(ann.items[n][0] - t_resp)
            log(f"learner ~/train {i}: {dt:.2f} s")
        if rtt:
            split = {}
            for key in ("read", "fit", "save", "plots"):
                v = [f.get("timings", {}).get(key) for f in fields_all]
                v = [x for x in v if isinstance(x, (int, float))]
                if v:
                    split[key + "_s_median"] = float(np.median(v))
            f0 = fields_all[-1]
            results.append(make_result(
                "learner_train_roundtrip", "s", rtt,
                description="~/train request -> response on the 9 sample demos (cartesian, KVS, "
                            f"plots {'on' if args.plots else 'off'})",
                extra={"split": split, "k": f0.get("k"), "n_demos": f0.get("n_demos"),
                       "n_points": f0.get("n_points"), "training_time_s_reported": f0.get("training_time"),
                       "announce_minus_response_ms_median":
                           float(np.median(ann_delay) * 1e3) if ann_delay else None,
                       "failures": failures[:3]}))
        else:
            results.append(make_skipped("learner_train_roundtrip", f"no successful ~/train: {failures[:2]}"))
        results.append(make_result(
            "learner_peak_rss", "MiB", [node.peak_rss_mib()],
            description="peak RSS of the learner process over the run (trainings included)",
            extra={"peak_rss_during_training_mib": node.peak_rss_mib(since=t_work)}))
    finally:
        client.close()
        rc = node.stop()
        log(f"learner exited with {rc}")
    for r in results:
        r["extra"]["node_exit_code"] = rc
    return results


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--plots", action="store_true", help="train with write_plots=true")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    try:
        import gmmkvs_ros.robot.skill  # noqa: F401
        import gmmkvs_ros.ros.nodes.learner  # noqa: F401
        results = run(args)
    except ImportError as err:
        results = [make_skipped("learner_train_roundtrip", f"module missing: {err}")]
    except Exception as err:  # a broken node must not hide the other figures: report it
        import traceback
        traceback.print_exc()
        results = [make_skipped("learner_latency", f"failed: {type(err).__name__}: {err}")]
        emit("learner_latency", results, t0, args.out, ros_domain_id=DOMAIN)
        return 1
    emit("learner_latency", results, t0, args.out, ros_domain_id=DOMAIN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
