"""select_k vs the naive loop KMeans(n_init=10) per k, both single-threaded (docs/kselect.md).

Wall and CPU (process_time) seconds are both reported: the machine is shared, and CPU
time of a single-threaded process is the less load-dependent of the two. Both sides
run under threadpool_limits(1): on this shared 2-core machine sklearn's
default OpenMP threads made the naive loop 10-100x slower and noisy, which would flatter
the ratio. Same scaling, same theta rule, same S_MP code (kvs_choose) on both sides;
only the clustering differs. Seeds are interleaved.

Run: .venv/bin/python docs/kselect_speed_check.py [--seeds N] [--n ROWS]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "bench"))

from gmmkvs_ros.learning import kselect  # noqa: E402
from gmmkvs_ros.experiments import systems  # noqa: E402
from gmmkvs_ros.learning.features import estimate_velocity  # noqa: E402

K_MAX = 15


def system1_rows(n: int) -> np.ndarray:
    times, positions = systems.demonstrations(1, learned_only=False)
    X = np.concatenate([np.hstack([p, estimate_velocity(t, p)]) for t, p in zip(times, positions)])
    return X[np.linspace(0, len(X) - 1, n).round().astype(int)]


def mixture_rows(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k, d = 6, 4
    means = rng.normal(scale=6.0, size=(k, d))
    lab = rng.integers(0, k, size=n)
    A = rng.normal(size=(k, d, d)) * 0.7
    return means[lab] + np.einsum("nij,nj->ni", A[lab], rng.normal(size=(n, d)))


def naive(X: np.ndarray, seed: int) -> int:
    Xs = kselect.standardize(X)[0]
    sse = []
    for k in range(1, K_MAX + 1):
        km = KMeans(n_clusters=k, n_init=10, random_state=seed).fit(Xs)
        r = Xs - km.cluster_centers_[km.labels_]
        sse.append(np.bincount(km.labels_, weights=np.einsum("ij,ij->i", r, r), minlength=k))
    return kselect.kvs_choose(sse, sse[0].sum() / kselect.DEFAULT_THETA_DIVISOR, "min")[0]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--n", type=int, default=5000)
    args = ap.parse_args()
    out = {}
    for name, X in (("system1", system1_rows(args.n)), ("mixture", mixture_rows(args.n))):
        ours_t, naive_t, ours_cpu, naive_cpu, agree, ks = [], [], [], [], 0, []
        with threadpool_limits(1):
            for s in range(args.seeds):
                t0, c0 = time.perf_counter(), time.process_time()
                k1 = kselect.select_k(X, K_MAX, "kvs", random_state=s).k
                t1, c1 = time.perf_counter(), time.process_time()
                k2 = naive(X, s)
                t2, c2 = time.perf_counter(), time.process_time()
                ours_t.append(t1 - t0)
                naive_t.append(t2 - t1)
                ours_cpu.append(c1 - c0)
                naive_cpu.append(c2 - c1)
                agree += k1 == k2
                ks.append((k1, k2))
        ratios = np.array(naive_t) / np.array(ours_t)
        out[name] = {
            "rows": list(X.shape), "ours_median_s": float(np.median(ours_t)),
            "ours_max_s": float(np.max(ours_t)), "naive_median_s": float(np.median(naive_t)),
            "ratio_median": float(np.median(ratios)), "ratio_min": float(ratios.min()),
            "ours_cpu_median_s": float(np.median(ours_cpu)),
            "naive_cpu_median_s": float(np.median(naive_cpu)),
            "cpu_ratio_of_medians": float(np.median(naive_cpu) / np.median(ours_cpu)),
            "k_agree": f"{agree}/{args.seeds}", "k_ours_naive": " ".join(f"{a}/{b}" for a, b in ks),
        }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
