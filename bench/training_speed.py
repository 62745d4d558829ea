"""Training speed: full training (k selection + EM) on the 9 sample demonstrations,
and how the fit time scales with the number of points.

Figures (issue 8 item 2):

* ``training_samples_fit``: ``MotionSkill(space="cartesian", n_components="kvs").fit``
  on the 9 sample demonstrations (msg_samples/demos), read and preprocessed as the
  learner node does (``read_demonstrations`` + ``preprocess``); target <= 1 s.
  Competitor: the naive scikit-learn pipeline on the same z-scored [x, xdot] tool rows
  (KMeans(n_init=10) for k = 1..15, then GaussianMixture(k) with k-means init),
  so the ratio shows what the core's selection saves.
* ``training_samples_read``: reading + preprocessing the 9 bags (no target).
* ``training_samples_fit_joint``: the same in joint space (held to the same 1 s;
  repeated only when one fit takes < 5 s, so a slow fit cannot eat the bench budget);
  ``extra.cpu_s_one_fit`` is the CPU time of one fit, the cost without the waiting a
  loaded machine adds to the wall time.
* ``training_scaling``: ``TrajectoryModel(n_components="kvs")`` fit time on
  1k, 10k and 100k points (d=2 converging demos); the log-log slope is the figure
  (target <= 1.2, "near linear").

Run: ``.venv/bin/python bench/training_speed.py [--repeats N] [--quick]``
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _common import (Target, base_parser, emit, log, loglog_slope, make_result,  # noqa: E402
                     make_skipped, paired, repeat, spread)
from _data import sample_demo_dir, spiral_demos, state_features  # noqa: E402

K_MAX = 15
JOINT = True  # --no-joint: skip the joint-space fit


def _naive_train(X: np.ndarray, seed: int = 0) -> int:
    """The pipeline one writes with plain scikit-learn: KMeans(n_init=10) per k, then EM.

    The k is chosen by the SSE elbow (largest second difference) so the loop costs
    what the core's selection costs; the k itself is not compared here (that is
    kselect_speed's job).
    """
    from sklearn.cluster import KMeans
    from sklearn.mixture import GaussianMixture

    sse = []
    for k in range(1, K_MAX + 1):
        sse.append(KMeans(n_clusters=k, n_init=10, random_state=seed).fit(X).inertia_)
    s = np.asarray(sse)
    k = int(np.argmax(s[:-2] - 2 * s[1:-1] + s[2:]) + 2)
    GaussianMixture(n_components=k, covariance_type="full", reg_covar=1e-6,
                    random_state=seed).fit(X)
    return k


def bench_samples(repeats: int) -> list[dict]:
    from gmmkvs_ros.data.demos import read_demonstrations
    from gmmkvs_ros.data.preprocess import preprocess
    from gmmkvs_ros.robot.skill import MotionSkill

    demo_dir = sample_demo_dir()

    def load():
        raw = read_demonstrations([demo_dir])
        return [preprocess(d)[0] for d in raw]

    demos = load()
    times = [np.asarray(d.times, float) for d in demos]
    qs = [np.asarray(d.positions, float) for d in demos]
    n_points = int(sum(len(t) for t in times))
    info = {"demo_dir": os.path.relpath(demo_dir), "n_demos": len(demos), "n_points": n_points}

    t_read = repeat(load, repeats=repeats, warmup=0)
    out = [make_result("training_samples_read", "s", t_read,
                       description="read_demonstrations + preprocess of the sample bags", extra=info)]

    fitted = {}

    def fit_cart():
        fitted["cart"] = MotionSkill(space="cartesian", n_components="kvs", random_state=0).fit(times, qs)

    # Competitor data: the cartesian skill's own training rows ([x, xdot] of the tool path).
    fit_cart()
    m = fitted["cart"].model_
    try:
        from gmmkvs_ros.robot.kinematics import ArmKinematics
        kin = ArmKinematics(tool_offset=getattr(fitted["cart"], "tool_offset", (0.0, 0.0, 0.0)))
        tool = [kin.fk_positions(q) for q in qs]
    except Exception:  # fall back to joint rows if kinematics is not there
        tool = qs
    # Same column scaling as the core's select_k (z-score), so the naive loop does not pay
    # for badly scaled metres vs m/s columns.
    from gmmkvs_ros.learning.kselect import standardize
    X = standardize(state_features(tool, times))[0]
    t_ours, t_naive = paired(fit_cart, lambda: _naive_train(X), repeats=repeats, warmup=0)
    sel = getattr(m, "selection_", None)
    out.append(make_result(
        "training_samples_fit", "s", t_ours,
        description="MotionSkill(space='cartesian', n_components='kvs').fit on the 9 sample demos "
                    "(select k=1..15 + EM)",
        competitor="naive sklearn: KMeans(n_init=10) per k=1..15 + GaussianMixture(k).fit",
        competitor_samples=t_naive,
        targets=[Target("value", "<=", 1.0, "s")],
        extra={**info, "k": int(m.n_components_), "method": getattr(sel, "method", None),
               "theta": getattr(sel, "theta", None), "rows": int(X.shape[0])}))

    if not JOINT:
        out.append(make_skipped(
            "training_samples_fit_joint", "skipped (--no-joint)"))
        return out

    def fit_joint():
        fitted["joint"] = MotionSkill(space="joint", n_components="kvs", random_state=0).fit(times, qs)

    # One fit first: if it is slow (it took ~50 s here once), do not spend the whole
    # bench budget repeating it; say so in the result instead.
    t_first = repeat(fit_joint, repeats=1, warmup=0)
    n_more = repeats - 1 if t_first[0] < 5.0 else 0
    t_joint = np.concatenate([t_first, repeat(fit_joint, repeats=n_more, warmup=0)]) if n_more else t_first
    # CPU seconds of one more fit: with other work on the cores the wall time above
    # includes waiting; this is what the fit itself costs (single-threaded, see model.fit).
    c0 = time.process_time()
    fit_joint()
    cpu_joint = time.process_time() - c0
    out.append(make_result(
        "training_samples_fit_joint", "s", t_joint,
        description="MotionSkill(space='joint', n_components='kvs').fit on the 9 sample demos",
        targets=[Target("value", "<=", 1.0, "s (the issue's 1 s training target, joint space)")],
        extra={**info, "k": int(fitted["joint"].model_.n_components_),
               "mode": fitted["joint"].mode, "cpu_s_one_fit": cpu_joint,
               "repeats_note": "" if n_more else
               f"only 1 repeat: one fit took {t_first[0]:.1f} s (> 5 s)"}))
    return out


def bench_scaling(repeats: int, quick: bool) -> list[dict]:
    from gmmkvs_ros.learning.model import TrajectoryModel

    sizes = [1_000, 10_000] if quick else [1_000, 10_000, 100_000]
    medians, per_size, ks = [], {}, {}
    for n in sizes:
        n_demos = 10
        pos, times = spiral_demos(2, n_demos=n_demos, n_points=n // n_demos, seed=3)
        # 100k points: fewer repeats would break the >= 5 rule; keep them, report the cost.
        def fit():
            ks[n] = TrajectoryModel(n_components="kvs", random_state=0).fit(pos, times).n_components_
        samples = repeat(fit, repeats=repeats, warmup=0)
        per_size[str(n)] = spread(samples)
        medians.append(per_size[str(n)]["median"])
        log(f"training_scaling n={n}: median {medians[-1]:.3f} s (k={ks[n]})")
    slope = loglog_slope(sizes, medians)
    # Result "value" is the slope; samples are the per-repeat slopes of the medians' neighbours
    # are not independent, so the slope's spread is taken from min/max times per size.
    lo = loglog_slope(sizes, [per_size[str(n)]["min"] for n in sizes])
    hi = loglog_slope(sizes, [per_size[str(n)]["max"] for n in sizes])
    res = make_result(
        "training_scaling", "log-log slope", [slope],
        description="TrajectoryModel(n_components='kvs').fit time vs number of points (d=2)",
        targets=[Target("value", "<=", 1.2, "near linear")],
        extra={"sizes": sizes, "median_s": dict(zip(map(str, sizes), medians)),
               "segment_slopes": [loglog_slope(sizes[i:i + 2], medians[i:i + 2])
                                  for i in range(len(sizes) - 1)],
               "per_size": per_size, "k": {str(k): int(v) for k, v in ks.items()},
               "slope_from_min_times": lo, "slope_from_max_times": hi})
    res["spread"]["note"] = "one slope from the per-size medians; see extra.per_size for the repeats"
    return [res]


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--no-joint", action="store_true", help="skip the joint-space fit")
    args = p.parse_args(argv)
    global JOINT
    JOINT = not args.no_joint
    t0 = time.perf_counter()
    results: list[dict] = []
    interrupted = False
    try:
        try:
            results.extend(bench_samples(args.repeats))
        except ImportError as err:
            results.append(make_skipped("training_samples_fit", f"module missing: {err}"))
        try:
            results.extend(bench_scaling(args.repeats, args.quick))
        except ImportError as err:
            results.append(make_skipped("training_scaling", f"module missing: {err}"))
    except KeyboardInterrupt:  # run_all's timeout: print what is done
        interrupted = True
    emit("training_speed", results, t0, args.out, interrupted=interrupted)
    return 0


if __name__ == "__main__":
    sys.exit(main())
