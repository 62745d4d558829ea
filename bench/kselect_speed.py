"""k selection speed: ``select_k`` vs the naive scikit-learn loop, k = 1..15, 5,000 x 4 points.

Figures (issue 8 item 2), on two data sets of 5,000 rows x 4 columns:

* ``system1``: the paper's System 1 demonstrations (``gmmkvs_ros.experiments.systems``),
  [x1, x2, x1dot, x2dot] rows, 5,000 evenly spaced of all samples;
* ``mixture``: a seeded random 6-component full-covariance Gaussian mixture in 4-D.

``kselect_kvs_{set}``: ``select_k(X, 15, "kvs", random_state=s)`` vs the naive loop
``KMeans(n_clusters=k, n_init=10, random_state=s)`` for k = 1..15 followed by the
SAME rule (same column scaling, same θ = "auto" rule, the core's own ``smp_log`` and
min / slope rule). Targets: <= 0.5 s, >= 3x, and the chosen k agrees with the naive
loop's for >= 9 of 10 seeds. The seeds are the repeats: each seed is timed once for
both, interleaved.

``kselect_bic_{set}``: ``select_k(X, 15, "bic")`` vs the naive loop
``GaussianMixture(k, covariance_type="full", random_state=s).fit(Xs).bic(Xs)`` for
k = 1..15 on the same scaled data. select_k fits each k exactly as that loop does, with
the batched E/M kernels of ``learning/mixture.py``: the same k by construction, and the
agreement is measured. Targets: >= 3x, same k for >= 9/10 seeds. The System 1 rows are
slow for the naive loop (EM runs to max_iter at large k, 6-20 s per seed on this
machine under load), so the default run (``make bench``) does 5 seeds on the mixture
set only and lists System 1 as skipped with that reason; ``--full`` runs 10 seeds on
both sets.

``kselect_bic_agreement``: the chosen k of ``select_k(method="bic")`` against the naive
loop's on 30 further data sets (20 random planted mixtures of 1-7 components in 2-5
dimensions, 300-3000 rows; 10 state-feature sets of noisy spiral demonstrations), each
at one seed, with k_max = 10, and the largest relative difference of any BIC value.
Targets: the same k on every set; BIC equal to 1e-9.

Both sides run under ``threadpool_limits(1)`` by default (``--threads default`` for the
libraries' own thread counts): see :data:`THREADS`.

Run: ``.venv/bin/python bench/kselect_speed.py [--seeds N] [--bic-seeds N] [--full] [--threads 1] [--quick]``
"""

from __future__ import annotations

import os
import sys
import time
import warnings

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _common import Target, base_parser, emit, log, make_result, make_skipped  # noqa: E402
from _data import random_mixture, state_features  # noqa: E402

K_MAX = 15
N_ROWS = 5000
#: BLAS/OpenMP threads for both sides ("default": the libraries' own choice). One thread
#: by default: on this shared 2-core machine sklearn's OpenMP threads made single runs of
#: the naive loop 10x slower at random (seen: 0.4 s -> 4.8 s), which flatters the ratio.
THREADS = "1"
INTERRUPTED = False


def datasets(quick: bool) -> dict[str, tuple[np.ndarray, str]]:
    from gmmkvs_ros.experiments import systems

    n = 1000 if quick else N_ROWS
    times, positions = systems.demonstrations(1, learned_only=False)
    X = state_features(positions, times)
    idx = np.linspace(0, len(X) - 1, n).round().astype(int)
    xm, _ = random_mixture(n=n, d=4, k=6, seed=0)
    return {
        "system1": (X[idx], f"paper System 1, 8 demos, [x, xdot] rows, {n} of {len(X)} evenly spaced"),
        "mixture": (xm, f"random 6-component Gaussian mixture, {n} x 4, seed 0"),
    }


def naive_kvs(X: np.ndarray, seed: int, sel_ref) -> int:
    """Plain sklearn loop + the core's own rule (scaling, θ, S_MP in log domain, rule)."""
    from sklearn.cluster import KMeans
    from gmmkvs_ros.learning import kselect

    scale = getattr(sel_ref, "scale", "standard")
    Xs = kselect.standardize(X)[0] if scale == "standard" else X
    sse = []
    for k in range(1, K_MAX + 1):
        km = KMeans(n_clusters=k, n_init=10, random_state=seed).fit(Xs)
        lab = km.labels_
        r = Xs - km.cluster_centers_[lab]
        sse.append(np.bincount(lab, weights=np.einsum("ij,ij->i", r, r), minlength=k))
    # θ="auto" is SSE(k=1) / divisor; SSE(k=1) does not depend on the clustering, so the
    # resolved θ of select_k is the naive loop's θ too.
    theta = sel_ref.theta if getattr(sel_ref, "theta", None) else float(
        sse[0].sum() / getattr(kselect, "DEFAULT_THETA_DIVISOR", 10.0))
    rule = getattr(sel_ref, "rule", "min") or "min"
    if hasattr(kselect, "kvs_choose"):  # the core's own rule code
        return int(kselect.kvs_choose(sse, theta, rule)[0])
    log_scores = np.array([kselect.smp_log(s, theta) for s in sse])
    if rule == "slope":
        return int(kselect.slope_rule_log(log_scores)) + 1
    return int(np.argmin(log_scores)) + 1


def naive_bic_curve(Xs: np.ndarray, seed: int, k_max: int = K_MAX) -> np.ndarray:
    """BIC of the plain scikit-learn loop for k = 1..k_max on the scaled rows Xs."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return np.array([GaussianMixture(n_components=k, covariance_type="full", reg_covar=1e-6,
                                         random_state=seed).fit(Xs).bic(Xs)
                         for k in range(1, k_max + 1)])


def naive_bic(X: np.ndarray, seed: int, sel_ref) -> int:
    from gmmkvs_ros.learning import kselect

    scale = getattr(sel_ref, "scale", "standard")
    Xs = kselect.standardize(X)[0] if scale == "standard" else X
    return int(np.argmin(naive_bic_curve(Xs, seed))) + 1


def compare(method: str, X: np.ndarray, desc: str, set_name: str, seeds: int) -> dict:
    from threadpoolctl import threadpool_limits

    from gmmkvs_ros.learning.kselect import select_k

    global INTERRUPTED
    naive = naive_kvs if method == "kvs" else naive_bic
    t_ours, t_naive, k_ours, k_naive = [], [], [], []
    limit = None if THREADS == "default" else int(THREADS)
    for s in range(seeds):
        try:
            with warnings.catch_warnings(), threadpool_limits(limits=limit):
                warnings.simplefilter("ignore")
                t0 = time.perf_counter()
                sel = select_k(X, k_max=K_MAX, method=method, random_state=s)
                t1 = time.perf_counter()
                kn = naive(X, s, sel)
                t2 = time.perf_counter()
        except KeyboardInterrupt:  # run_all's timeout: keep the seeds done so far
            INTERRUPTED = True
            break
        t_ours.append(t1 - t0)
        t_naive.append(t2 - t1)
        k_ours.append(int(sel.k))
        k_naive.append(kn)
        log(f"kselect {method} {set_name} seed {s}: ours k={sel.k} {t1 - t0:.2f} s, "
            f"naive k={kn} {t2 - t1:.2f} s")
    if not t_ours:
        return make_skipped(f"kselect_{method}_{set_name}", "interrupted before the first seed finished")
    done = len(t_ours)
    agree = int(sum(a == b for a, b in zip(k_ours, k_naive)))
    naive_name = ("sklearn KMeans(n_init=10) per k=1..15 + the same S_MP rule" if method == "kvs"
                  else "sklearn GaussianMixture(k).fit + bic per k=1..15")
    targets = [Target("value", "<=", 0.5, "s"), Target("ratio", ">=", 3.0),
               Target("agreement", ">=", 0.9 * done, "same k as the naive loop for >= 9/10 seeds")]
    return make_result(
        f"kselect_{method}_{set_name}", "s", t_ours,
        description=f"select_k(X, k_max=15, method={method!r}) on {desc}",
        competitor=naive_name, competitor_samples=t_naive, targets=targets,
        extra={"rows": int(X.shape[0]), "cols": int(X.shape[1]), "seeds": done,
               "seeds_planned": seeds, "k_ours": k_ours, "k_naive": k_naive, "agreement": agree,
               "agreement_text": f"{agree}/{done}",
               "theta_rule": "auto", "threads": THREADS,
               "note": "each seed timed once for both (interleaved); seeds are the repeats"})


def agreement_sets(n_planted: int = 20, n_spirals: int = 10) -> list[tuple[str, np.ndarray]]:
    """Seeded data sets for the BIC agreement sweep (see the module docstring)."""
    from _data import spiral_demos

    out = []
    for s in range(n_planted):
        rng = np.random.default_rng(1000 + s)
        k, d, n = int(rng.integers(1, 8)), int(rng.integers(2, 6)), int(rng.integers(300, 3001))
        out.append((f"planted-{s} (k={k}, d={d}, n={n})",
                    random_mixture(n=n, d=d, k=k, seed=1000 + s, separation=4.0)[0]))
    for s in range(n_spirals):
        d = 2 + s % 2
        positions, times = spiral_demos(d, n_demos=5, n_points=200, seed=s)
        X = state_features(positions, times)
        X += np.random.default_rng(s).normal(scale=1e-3, size=X.shape)
        out.append((f"spiral-{s} (d={2 * d}, n={len(X)})", X))
    return out


def agreement_sweep(quick: bool) -> dict:
    """select_k(method="bic") vs the naive loop on :func:`agreement_sets`, one seed each."""
    from threadpoolctl import threadpool_limits

    from gmmkvs_ros.learning import kselect

    k_max = 10
    sets = agreement_sets(6, 3) if quick else agreement_sets()
    t_ours, t_naive, rows, worst = [], [], [], 0.0
    limit = None if THREADS == "default" else int(THREADS)
    for i, (name, X) in enumerate(sets):
        if INTERRUPTED:
            break
        with warnings.catch_warnings(), threadpool_limits(limits=limit):
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            sel = kselect.select_k(X, k_max=k_max, method="bic", random_state=i)
            t1 = time.perf_counter()
            naive = naive_bic_curve(kselect.standardize(X)[0], i, k_max)
            t2 = time.perf_counter()
        rel = float(np.max(np.abs(sel.scores - naive) / np.abs(naive)))
        worst = max(worst, rel)
        kn = int(np.argmin(naive)) + 1
        rows.append({"set": name, "seed": i, "k_ours": int(sel.k), "k_naive": kn,
                     "max_rel_bic_diff": rel})
        t_ours.append(t1 - t0)
        t_naive.append(t2 - t1)
        log(f"kselect bic agreement {name} seed {i}: ours k={sel.k} {t1 - t0:.2f} s, "
            f"naive k={kn} {t2 - t1:.2f} s, max rel BIC diff {rel:.1e}")
    if not rows:
        return make_skipped("kselect_bic_agreement", "interrupted before the first set finished")
    agree = sum(r["k_ours"] == r["k_naive"] for r in rows)
    return make_result(
        "kselect_bic_agreement", "s", t_ours,
        description=f"select_k(X, k_max={k_max}, method='bic') vs the naive loop on "
                    f"{len(rows)} planted-mixture and spiral data sets (one seed each)",
        competitor="sklearn GaussianMixture(k, random_state).fit + bic per k=1..10",
        competitor_samples=t_naive,
        targets=[Target("agreement", ">=", len(rows), "the same k on every data set"),
                 Target("max_rel_bic_diff", "<=", 1e-9, "BIC values equal to rounding")],
        extra={"sets": len(rows), "agreement": agree, "agreement_text": f"{agree}/{len(rows)}",
               "max_rel_bic_diff": worst, "rows": rows, "threads": THREADS,
               "total_ours_s": float(np.sum(t_ours)), "total_naive_s": float(np.sum(t_naive))})


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10, help="seeds for kvs (default 10)")
    p.add_argument("--bic-seeds", type=int, default=5, help="seeds for bic (default 5; 10 with --full)")
    p.add_argument("--full", action="store_true", help="10 seeds for bic as well")
    p.add_argument("--methods", default="kvs,bic")
    p.add_argument("--threads", default="1", help="BLAS/OpenMP threads for both sides: N or 'default'")
    p.add_argument("--bic-sets", default="mixture", help="data sets for bic (default mixture; "
                   "--full: system1,mixture)")
    args = p.parse_args(argv)
    global THREADS
    THREADS = args.threads
    t0 = time.perf_counter()
    results: list[dict] = []
    try:
        import gmmkvs_ros.learning.kselect  # noqa: F401
        sets = datasets(args.quick)
    except ImportError as err:
        emit("kselect_speed", [make_skipped("kselect", f"module missing: {err}")], t0, args.out)
        return 0
    kvs_seeds = 5 if args.quick else args.seeds
    bic_seeds = 10 if args.full else (2 if args.quick else args.bic_seeds)
    bic_sets = set(sets) if args.full else {s.strip() for s in args.bic_sets.split(",") if s.strip()}
    for method in [m.strip() for m in args.methods.split(",") if m.strip()]:
        for name, (X, desc) in sets.items():
            if method == "bic" and name not in bic_sets:
                results.append(make_skipped(
                    f"kselect_bic_{name}", "not in the default run: BIC EM for k=1..15 on these "
                    "5,000 rows takes 6-20 s per seed for the naive loop here; run "
                    "bench/kselect_speed.py --full"))
                continue
            if INTERRUPTED:
                results.append(make_skipped(f"kselect_{method}_{name}", "interrupted (run_all timeout)"))
                continue
            results.append(compare(method, X, desc, name, kvs_seeds if method == "kvs" else bic_seeds))
        if method == "bic":
            results.append(agreement_sweep(args.quick))
    emit("kselect_speed", results, t0, args.out, interrupted=INTERRUPTED)
    return 0


if __name__ == "__main__":
    sys.exit(main())
