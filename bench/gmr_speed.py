"""GMR speed: TrajectoryModel vs gmr on the SAME fitted mixture (k=7, d=2 and d=3).

Figures (issue 2 item 6, issue 8 item 2):

* ``gmr_rollout_step_d{d}``: median wall time per rollout step of
  ``TrajectoryModel.rollout`` (stabilize=True, the product's setting) against an
  Euler rollout driven by gmr's one-point ``GMM.predict(indices, x[None])``;
  targets <= 10 µs/step and >= 100x.
* ``gmr_one_point_d{d}``: one call of ``TrajectoryModel.predict_velocity(x[None])``
  (the public one-point API, stabilize=False) against gmr's one-point predict.
* ``gmr_batch_10k_d{d}``: ``predict_velocity`` on 10,000 points against gmr's
  vectorised ``predict`` on the same points; target >= 2x.

The gmr mixture is built from the fitted model's ``weights_``, ``means_`` and
``covariances_`` and the predictions of both are compared (``max_abs_diff``) so the
ratio is between equal computations.

Run: ``.venv/bin/python bench/gmr_speed.py [--repeats N] [--quick]``
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _common import Target, base_parser, emit, log, make_result, make_skipped, paired  # noqa: E402
from _data import paper_system_demos, spiral_demos  # noqa: E402

K = 7


def _demos(d: int):
    if d == 2:
        got = paper_system_demos(1)
        if got is not None:
            pos, times, meta = got
            return pos, times, meta["source"]
    pos, times = spiral_demos(d, n_demos=8, n_points=400, seed=d)
    return pos, times, f"bench._data.spiral_demos(d={d}, 8 demos x 400 points)"


def _setup(d: int) -> dict:
    """Both fitted models (stabilize True / False), gmr's GMM on the same mixture, the
    query points and the agreement figures common to every result of dimension d."""
    from gmr import GMM
    from gmmkvs_ros.learning.model import TrajectoryModel

    positions, times, source = _demos(d)
    model = TrajectoryModel(n_components=K, mode="state", stabilize=True, random_state=0)
    model.fit(positions, times)
    plain = TrajectoryModel(n_components=K, mode="state", stabilize=False, random_state=0)
    plain.fit(positions, times)
    same_mixture = bool(np.allclose(model.means_, plain.means_) and
                        np.allclose(model.covariances_, plain.covariances_))

    gmm = GMM(n_components=K, priors=np.asarray(plain.weights_), means=np.asarray(plain.means_),
              covariances=np.asarray(plain.covariances_), random_state=0)
    idx = np.arange(d)

    rng = np.random.default_rng(1)
    allx = np.vstack(positions)
    lo, hi = allx.min(axis=0), allx.max(axis=0)
    xb = rng.uniform(lo, hi, size=(10_000, d))

    v_gmr = gmm.predict(idx, xb)
    max_abs_diff = float(np.max(np.abs(plain.predict_velocity(xb) - v_gmr)))
    stab_change = float(np.max(np.abs(model.predict_velocity(xb) - v_gmr)))
    # How much stabilization moves the velocity ON the demonstrated points (should be small).
    v_scale = float(np.max(np.abs(gmm.predict(idx, allx))))
    stab_change_data = float(np.max(np.abs(model.predict_velocity(allx) - gmm.predict(idx, allx))))
    common = {"k": K, "d": d, "data": source, "dt": float(np.median(np.diff(times[0]))),
              "same_mixture_as_gmr": same_mixture,
              "max_abs_diff_vs_gmr_stabilize_false": max_abs_diff,
              "max_abs_diff_vs_gmr_stabilize_true_box": stab_change,
              "max_abs_diff_vs_gmr_stabilize_true_on_demos": stab_change_data,
              "max_abs_velocity_on_demos": v_scale}
    return {"model": model, "plain": plain, "gmm": gmm, "idx": idx, "xb": xb,
            "x0": np.asarray(positions[0][0], float), "common": common}


def _rollout_result(s: dict, d: int, repeats: int, quick: bool) -> dict:
    model, plain, gmm, idx, x0 = s["model"], s["plain"], s["gmm"], s["idx"], s["x0"]
    dt = s["common"]["dt"]
    n_ours = 100 if quick else 500
    n_gmr = 20 if quick else 100

    def gmr_rollout() -> None:
        x = x0.copy()
        for _ in range(n_gmr):
            x = x + dt * gmm.predict(idx, x[None, :])[0]

    steps_done = []

    def ours_rollout() -> None:
        path = model.rollout(x0, dt, n_steps=n_ours)
        steps_done.append(len(path) - 1)

    # Time per repeat, then convert to per-step using the steps actually taken
    # (rollout may stop early once within tol of the target).
    t_ours, t_gmr = paired(ours_rollout, gmr_rollout, repeats=repeats)
    steps = int(np.median(steps_done)) if steps_done else n_ours
    plain_steps = []

    def plain_rollout() -> None:
        plain_steps.append(len(plain.rollout(x0, dt, n_steps=n_ours)) - 1)

    t_plain, _ = paired(plain_rollout, lambda: None, repeats=repeats)
    plain_per_step_us = float(np.median(t_plain) / max(1, int(np.median(plain_steps))) * 1e6)
    if steps <= 0:
        raise RuntimeError("TrajectoryModel.rollout returned only x0; cannot time a step")
    return make_result(
        f"gmr_rollout_step_d{d}", "us/step", t_ours / steps, scale=1e6,
        description=f"TrajectoryModel.rollout per step (stabilize=True) vs Euler rollout "
                    f"with gmr one-point predict, k={K}, d={d}",
        competitor="gmr.GMM.predict(indices, x[None]) + Euler step",
        competitor_samples=t_gmr / n_gmr,
        targets=[Target("value", "<=", 10.0, "µs/step"), Target("ratio", ">=", 100.0)],
        extra={**s["common"], "steps_ours": steps, "steps_gmr": n_gmr,
               "rollout_variant": model._rollout_variant,
               "ours_stabilize_false_us_per_step_median": plain_per_step_us})


def bench_dim(d: int, repeats: int, quick: bool) -> list[dict]:
    s = _setup(d)
    model, plain, gmm, idx, xb = s["model"], s["plain"], s["gmm"], s["idx"], s["xb"]
    out = [_rollout_result(s, d, repeats, quick)]

    x1 = s["x0"][None, :]
    n_calls = 200 if quick else 2000
    n_calls_gmr = 20 if quick else 200
    t1_ours, t1_gmr = paired(lambda: plain.predict_velocity(x1), lambda: gmm.predict(idx, x1),
                             repeats=repeats, number_ours=n_calls, number_theirs=n_calls_gmr)
    out.append(make_result(
        f"gmr_one_point_d{d}", "us/call", t1_ours, scale=1e6,
        description=f"TrajectoryModel.predict_velocity(x[None]) (stabilize=False) vs gmr one-point "
                    f"predict, k={K}, d={d}",
        competitor="gmr.GMM.predict(indices, x[None])", competitor_samples=t1_gmr,
        extra=s["common"]))

    # Headline batch figure: the identical computation (stabilize=False, outputs equal to gmr's
    # within max_abs_diff); the stabilized batch is reported beside it.
    tb_ours, tb_gmr = paired(lambda: plain.predict_velocity(xb), lambda: gmm.predict(idx, xb),
                             repeats=repeats)
    tbs_ours, _ = paired(lambda: model.predict_velocity(xb), lambda: None, repeats=repeats)
    out.append(make_result(
        f"gmr_batch_10k_d{d}", "ms", tb_ours, scale=1e3,
        description=f"TrajectoryModel.predict_velocity on 10,000 points (stabilize=False: same "
                    f"outputs as gmr) vs gmr vectorised predict, k={K}, d={d}",
        competitor="gmr.GMM.predict(indices, X[10000])", competitor_samples=tb_gmr,
        targets=[Target("ratio", ">=", 2.0)],
        extra={**s["common"], "n_points": 10_000,
               "ours_stabilize_true_ms_median": float(np.median(tbs_ours) * 1e3),
               "ratio_stabilize_true": float(np.median(tb_gmr) / np.median(tbs_ours))}))
    return out


def main(argv: list[str] | None = None) -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--dims", default="2,3", help="comma-separated dimensions (default 2,3)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    results: list[dict] = []
    try:
        import gmmkvs_ros.learning.model  # noqa: F401
    except ImportError as err:
        for d in (int(s) for s in args.dims.split(",")):
            for n in ("gmr_rollout_step", "gmr_one_point", "gmr_batch_10k"):
                results.append(make_skipped(f"{n}_d{d}", f"gmmkvs_ros.learning.model not importable: {err}"))
        emit("gmr_speed", results, t0, args.out)
        return 0
    interrupted = False
    try:
        for d in (int(s) for s in args.dims.split(",")):
            log(f"gmr_speed d={d}")
            results.extend(bench_dim(d, args.repeats, args.quick))
    except KeyboardInterrupt:  # run_all's timeout: print what is done
        interrupted = True
    emit("gmr_speed", results, t0, args.out, interrupted=interrupted)
    return 0


if __name__ == "__main__":
    sys.exit(main())
