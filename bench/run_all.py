"""Run every benchmark in bench/ and gather their JSON into one results file.

``make bench`` runs ``.venv/bin/python bench/run_all.py --out bench/results.json``.

Each ``bench/*.py`` (not ``_*.py``, not this file) is started as its own process,
one after the other (the machine has 2 cores: running them side by side would
distort every figure), with loopback-only DDS and a bench-specific ROS_DOMAIN_ID.
Its stdout must be one JSON document (see ``bench/_common.py``); its results are
copied into ``benchmarks`` with the script's name, and a compact ``summary`` table
lists every figure against its targets.

The long soaks of issue 7 item 4 are NOT run here: ``bench/reliability.py`` runs
its short form by default and its long form only with ``--long``
(``.venv/bin/python bench/reliability.py --long``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import glob
import json
import os
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import BENCH_DOMAIN_IDS, atomic_write_json, machine_info, ros_env  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))

# Order: core figures first (cheap, most important), graph benches after.
PREFERRED_ORDER = ["gmr_speed", "kselect_speed", "training_speed", "kinematics_speed",
                   "bag_io", "generator_latency", "learner_latency", "recorder_throughput",
                   "sim_arm_load", "reliability", "trajectory_safety", "accuracy"]

# Seconds each script may take before it is stopped (the whole run must stay < 10 min).
DEFAULT_TIMEOUTS = {"gmr_speed": 90, "kselect_speed": 180, "training_speed": 180,
                    "kinematics_speed": 90, "bag_io": 90, "generator_latency": 120, "learner_latency": 90,
                    "recorder_throughput": 150, "sim_arm_load": 60, "trajectory_safety": 180, "reliability": 150,
                    "accuracy": 600}


def discover() -> list[str]:
    """Benchmark script names (without .py) in run order."""
    names = [os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(HERE, "*.py"))]
    names = [n for n in names if not n.startswith("_") and n != "run_all"]
    rank = {n: i for i, n in enumerate(PREFERRED_ORDER)}
    return sorted(names, key=lambda n: (rank.get(n, len(rank)), n))


def _signal_group(pgid: int, sig: int) -> bool:
    """Send ``sig`` to the process group ``pgid`` (our own child's); False if it is gone."""
    try:
        os.killpg(pgid, sig)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def run_one(name: str, timeout: float, extra_args: list[str], domain_id: int) -> dict:
    """Run one benchmark script; return its document plus rc / wall time / errors."""
    cmd = [sys.executable, os.path.join(HERE, f"{name}.py"), *extra_args]
    t0 = time.perf_counter()
    rec: dict = {"script": f"bench/{name}.py", "command": " ".join(["python", f"bench/{name}.py", *extra_args]),
                 "ros_domain_id": domain_id}
    # On timeout the script gets SIGINT first: the core benchmarks catch it and print the
    # figures they have so far (marked "interrupted"), so a slow machine loses the tail only.
    # Own process group: on timeout SIGINT goes to the script AND the node processes it
    # started, and whatever is left of the group afterwards is killed (no orphan nodes
    # left on a bench DDS domain to answer the next benchmark's calls).
    proc = subprocess.Popen(cmd, cwd=os.path.dirname(HERE), env=ros_env(domain_id),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
        rec["rc"] = proc.returncode
    except subprocess.TimeoutExpired:
        _signal_group(proc.pid, signal.SIGINT)
        try:
            stdout, stderr = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        rec["rc"] = proc.returncode
        rec["error"] = f"timed out after {timeout:.0f} s (SIGINT sent; partial figures kept)"
    if _signal_group(proc.pid, 0):  # leftovers of this script's group
        rec["leftover_processes_killed"] = True
        _signal_group(proc.pid, signal.SIGTERM)
        time.sleep(2)
        _signal_group(proc.pid, signal.SIGKILL)
    rec["wall_time_s"] = time.perf_counter() - t0
    rec["stderr_tail"] = stderr[-2000:]
    doc = None
    if stdout.strip():
        try:
            doc = json.loads(stdout)
        except json.JSONDecodeError as err:
            rec.setdefault("error", f"stdout is not one JSON document: {err}")
    elif "error" not in rec:
        rec["error"] = "no JSON on stdout"
    if doc is not None:
        rec["document"] = doc
    if rec.get("rc") not in (0, None) and "error" not in rec:
        rec["error"] = f"exit code {rec['rc']}"
    return rec


def summarise(bench: dict) -> dict:
    """One compact row per figure for the summary table."""
    return {"name": bench.get("name"), "script": bench.get("script"), "value": bench.get("value"),
            "unit": bench.get("unit"),
            "spread": None if not bench.get("spread") else
            [bench["spread"]["min"], bench["spread"]["max"]],
            "competitor": None if not bench.get("competitor") else bench["competitor"].get("value"),
            "ratio": bench.get("ratio"),
            "targets": [f"{t['on']} {t['op']} {t['threshold']}: "
                        f"{'met' if t['met'] else ('not met' if t['met'] is False else 'n/a')}"
                        for t in bench.get("targets", [])],
            "met": bench.get("met"), "skipped": bench.get("skipped")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=os.path.join(HERE, "results.json"), help="results file")
    p.add_argument("--only", default="", help="comma-separated benchmark names to run")
    p.add_argument("--skip", default="", help="comma-separated benchmark names to skip")
    p.add_argument("--quick", action="store_true", help="pass --quick to every benchmark (smoke run)")
    p.add_argument("--repeats", type=int, default=None, help="pass --repeats N to every benchmark")
    p.add_argument("--budget", type=float, default=560.0,
                   help="stop starting new benchmarks once this many seconds have passed")
    args = p.parse_args(argv)

    names = discover()
    if args.only:
        wanted = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            p.error(f"unknown benchmark(s) {unknown}; available: {names}")
        names = [n for n in names if n in wanted]
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    names = [n for n in names if n not in skip]

    extra: list[str] = []
    if args.quick:
        extra.append("--quick")
    if args.repeats is not None:
        extra += ["--repeats", str(args.repeats)]

    t_start = time.perf_counter()
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    runs, benchmarks = [], []
    for i, name in enumerate(names):
        elapsed = time.perf_counter() - t_start
        if elapsed > args.budget:
            runs.append({"script": f"bench/{name}.py", "rc": None,
                         "error": f"not started: budget of {args.budget:.0f} s used"})
            continue
        timeout = min(DEFAULT_TIMEOUTS.get(name, 120), max(30.0, args.budget - elapsed + 30))
        domain = BENCH_DOMAIN_IDS.get(name, BENCH_DOMAIN_IDS["other"])
        sys.stderr.write(f"[run_all] {name} (timeout {timeout:.0f} s, domain {domain}) ...\n")
        sys.stderr.flush()
        rec = run_one(name, timeout, extra, domain)
        sys.stderr.write(f"[run_all] {name}: rc={rec.get('rc')} {rec['wall_time_s']:.1f} s"
                         f"{' ERROR ' + rec['error'] if rec.get('error') else ''}\n")
        doc = rec.pop("document", None)
        if doc is not None:
            for r in doc.get("results", []):
                benchmarks.append({"script": rec["script"], **r})
            rec["machine"] = doc.get("machine")
            rec["benchmark"] = doc.get("benchmark")
            rec["notes"] = doc.get("notes")
        runs.append(rec)

    total = time.perf_counter() - t_start
    summary = [summarise(b) for b in benchmarks]
    payload = {
        "generated_at": started,
        "command": "python bench/run_all.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine_info(),
        "total_wall_time_s": total,
        "scripts": runs,
        "summary": summary,
        "benchmarks": benchmarks,
        "counts": {"figures": len(benchmarks),
                   "met": sum(1 for b in benchmarks if b.get("met") is True),
                   "not_met": sum(1 for b in benchmarks if b.get("met") is False),
                   "no_target_or_skipped": sum(1 for b in benchmarks if b.get("met") is None),
                   "scripts_failed": sum(1 for r in runs if r.get("error"))},
    }
    atomic_write_json(args.out, payload)
    for row in summary:
        v = row["value"]
        sys.stderr.write(f"  {row['name']:<36} {('%.4g' % v) if isinstance(v, (int, float)) else '-':>10} "
                         f"{row['unit'] or '':<9} ratio={row['ratio'] if row['ratio'] is None else '%.3g' % row['ratio']}"
                         f" met={row['met']}{' SKIPPED: ' + row['skipped'] if row.get('skipped') else ''}\n")
    sys.stderr.write(f"[run_all] wrote {args.out} in {total:.1f} s\n")
    return 1 if payload["counts"]["scripts_failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
