"""Recorder throughput on the real graph: highest /joint_states rate recorded with 0 lost.

The recorder node runs in its own process (manual segmentation, its default reliable
deep-queue subscription); this process publishes sensor_msgs/JointState (reliable,
depth 1000) at each rate for ``--duration`` seconds between ``~/start`` and
``~/stop``, then counts the messages in the bag with the mcap library's own reader.

Figures (issue 8 item 2):

* ``recorder_max_rate_lossless``: highest tried rate (Hz) with published == recorded
  (the rates tried and every count are in ``extra``). Issue 8 asks for 30 s per
  rate; the default here is 6 s per rate so ``make bench`` stays under 10 minutes
  (``--duration 30`` for the full length).
* ``recorder_cpu_200hz`` / ``recorder_cpu_1khz``: recorder CPU (% of one core) while
  recording at 200 Hz and 1 kHz, over >= 5 windows.
* ``recorder_peak_rss``: peak RSS of the recorder process (MiB).

Run: ``.venv/bin/python bench/recorder_throughput.py [--duration 30] [--rates 200,500,1000,2000]``
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import BENCH_DOMAIN_IDS, base_parser, force_ros_env, log  # noqa: E402

DOMAIN = int(os.environ.get("GMMKVS_BENCH_DOMAIN_ID", BENCH_DOMAIN_IDS["recorder_throughput"]))
force_ros_env(DOMAIN)

import numpy as np  # noqa: E402

from _common import Target, emit, make_result, make_skipped  # noqa: E402


def recorder_params(demo_dir: str) -> dict:
    return {"demo_dir": demo_dir, "segmentation": "manual", "recover_on_start": False}


def cpu_windows(client, recorder, rate: float, n_windows: int, window: float) -> list[float]:
    """Recorder CPU % of one core in ``n_windows`` windows of ``window`` s at ``rate``."""
    from _graph import JointStatePublisher

    ok, msg, _ = client.call_trigger("/recorder/start", timeout=10)
    if not ok:
        raise RuntimeError(f"recorder ~/start failed: {msg}")
    pub = JointStatePublisher(client, rate, np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0]))
    pub.wait_for_subscribers(1, 15)
    pub.start()
    time.sleep(0.5)
    out = []
    for _ in range(n_windows):
        c0, t0 = recorder.cpu_seconds(), time.perf_counter()
        time.sleep(window)
        out.append(100.0 * (recorder.cpu_seconds() - c0) / (time.perf_counter() - t0))
    pub.stop()
    client.node.destroy_publisher(pub.pub)
    time.sleep(0.5)
    client.call_trigger("/recorder/stop", timeout=60)
    return out


def run(args) -> list[dict]:
    from _graph import GraphClient, NodeProcess, record_once

    work = tempfile.mkdtemp(prefix="bench_rec_")
    demo_dir = os.path.join(work, "demos")
    os.makedirs(demo_dir)
    rec = NodeProcess("recorder", recorder_params(demo_dir), DOMAIN, work).start()
    client = GraphClient("bench_recorder_client", DOMAIN)
    results: list[dict] = []
    try:
        if not client.wait_for_service("/recorder/start", timeout=30):
            raise RuntimeError("recorder ~/start not available after 30 s; log: " + rec.log_tail())
        rates = [float(r) for r in args.rates.split(",")]
        runs = []
        for rate in rates:
            r = record_once(client, rec, demo_dir, rate, args.duration)
            log(f"recorder {rate:.0f} Hz x {args.duration:.0f} s: published {r['published']} "
                f"recorded {r['recorded']} lost {r['lost']} cpu {r['recorder_cpu_percent']:.1f}%")
            runs.append({k: v for k, v in r.items() if k not in ("during",)})
        lossless = [r["rate_hz"] for r in runs if r["lost"] == 0]
        # "Highest with 0 lost" only counts if every lower rate was lossless too.
        best = 0.0
        for r in runs:
            if r["lost"] == 0:
                best = r["rate_hz"]
            else:
                break
        results.append(make_result(
            "recorder_max_rate_lossless", "Hz", [best],
            description=f"highest /joint_states rate with 0 lost over {args.duration:.0f} s "
                        f"(rates tried: {', '.join(f'{x:.0f}' for x in rates)})",
            targets=[Target("value", ">=", 1000.0, "1 kHz lossless (issue 7 item 4)")],
            extra={"runs": runs, "lossless_rates": lossless, "duration_per_rate_s": args.duration,
                   "note": "30 s per rate in issue 8; shortened by default to keep make bench "
                           "under 10 minutes (--duration 30 for the full length)"
                   if args.duration < 30 else ""}))
        for rate, name in ((200.0, "recorder_cpu_200hz"), (1000.0, "recorder_cpu_1khz")):
            w = cpu_windows(client, rec, rate, n_windows=args.repeats, window=args.cpu_window)
            results.append(make_result(
                name, "% of one core", w,
                description=f"recorder process CPU while recording {rate:.0f} Hz JointState "
                            f"({args.repeats} windows of {args.cpu_window:.0f} s)",
                extra={"rate_hz": rate}))
        results.append(make_result(
            "recorder_peak_rss", "MiB", [rec.peak_rss_mib()],
            description="peak RSS of the recorder process over the whole run",
            extra={"rss_samples": len(rec.rss_samples)}))
    finally:
        client.close()
        rc = rec.stop()
        log(f"recorder exited with {rc}")
    for r in results:
        r["extra"]["node_exit_code"] = rc
    return results


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=6.0, help="seconds per rate (issue: 30)")
    p.add_argument("--rates", default="200,500,1000,2000")
    p.add_argument("--cpu-window", type=float, default=1.0)
    args = p.parse_args(argv)
    if args.quick:
        args.duration, args.rates, args.cpu_window = 3.0, "200,1000", 1.0
    t0 = time.perf_counter()
    try:
        import gmmkvs_ros.ros.nodes.recorder  # noqa: F401
        results = run(args)
    except ImportError as err:
        results = [make_skipped("recorder_max_rate_lossless", f"module missing: {err}")]
    except Exception as err:  # a broken node must not hide the other figures: report it
        import traceback
        traceback.print_exc()
        results = [make_skipped("recorder_throughput", f"failed: {type(err).__name__}: {err}")]
        emit("recorder_throughput", results, t0, args.out, ros_domain_id=DOMAIN)
        return 1
    emit("recorder_throughput", results, t0, args.out, ros_domain_id=DOMAIN)
    return 0


if __name__ == "__main__":
    sys.exit(main())
