"""Sensitivity of the chosen k to theta, the KVS rule and random_state (docs/kselect.md).

Data: the reproduction protocol's demonstrations of the paper's three systems
(gmmkvs_ros.experiments.systems.demonstrations, the points learned from), turned into the
[x, xdot] rows TrajectoryModel(mode="state") clusters, velocities by
gmmkvs_ros.learning.features.estimate_velocity. Nothing here looks at trajectory errors.

Run: .venv/bin/python docs/kselect_sensitivity.py   (prints JSON and markdown tables)
"""
from __future__ import annotations

import json
import sys

import numpy as np

from gmmkvs_ros.experiments import systems
from gmmkvs_ros.learning.kselect import kvs_choose, select_k
from gmmkvs_ros.learning.features import estimate_velocity

DIVISORS = [1, 2, 3, 5, 8, 10, 15, 20, 50, 100]
SEEDS = list(range(10))


def state_rows(system: int) -> np.ndarray:
    times, positions = systems.demonstrations(system)
    return np.concatenate([np.hstack([p, estimate_velocity(t, p)]) for t, p in zip(times, positions)])


def main() -> int:
    out: dict = {}
    for s in (1, 2, 3):
        X = state_rows(s)
        row: dict = {"n": int(X.shape[0])}
        # The k-means path does not depend on theta or the rule: cluster once per seed.
        paths = {r: select_k(X, 15, "kvs", random_state=r) for r in SEEDS}
        for rule in ("min", "slope"):
            sse = paths[0].sse_per_cluster
            row[f"kvs_{rule}_vs_divisor"] = {
                c: kvs_choose(sse, paths[0].sse_total[0] / c, rule)[0] for c in DIVISORS}
            row[f"kvs_{rule}_vs_seed"] = [
                kvs_choose(p.sse_per_cluster, p.theta, rule)[0] for p in paths.values()]
            row[f"kvs_{rule}_vs_divisor_and_seed"] = {
                c: [kvs_choose(p.sse_per_cluster, p.sse_total[0] / c, rule)[0]
                    for p in paths.values()] for c in DIVISORS}
        row["kvs_min_raw_units"] = select_k(X, 15, "kvs", scale="none").k
        row["elbow_vs_seed"] = [select_k(X, 15, "elbow", random_state=r).k for r in SEEDS]
        row["bic_vs_seed"] = [select_k(X, 15, "bic", random_state=r).k for r in SEEDS]
        sel = select_k(X, 15, "kvs")
        row["sse_total"] = sel.sse_total.round(3).tolist()
        row["log_smp_default"] = sel.log_scores.round(3).tolist()
        out[f"system{s}"] = row
    json.dump(out, sys.stdout, indent=1)
    print()
    print("\n| rule | system | " + " | ".join(f"SSE1/{c}" for c in DIVISORS) + " |")
    print("|---|---|" + "---|" * len(DIVISORS))
    for rule in ("min", "slope"):
        for s in (1, 2, 3):
            ks = out[f"system{s}"][f"kvs_{rule}_vs_divisor"]
            print(f"| {rule} | {s} | " + " | ".join(str(ks[c]) for c in DIVISORS) + " |")
    print("\n| method | system | k for random_state 0..9 |")
    print("|---|---|---|")
    for key, label in (("kvs_min_vs_seed", "kvs (min)"), ("kvs_slope_vs_seed", "kvs (slope)"),
                       ("elbow_vs_seed", "elbow"), ("bic_vs_seed", "bic")):
        for s in (1, 2, 3):
            print(f"| {label} | {s} | {' '.join(map(str, out[f'system{s}'][key]))} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
