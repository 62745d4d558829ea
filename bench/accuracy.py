"""Accuracy of generated motions against the demonstrations (issue 11; docs/accuracy.md).

Protocols: :mod:`gmmkvs_ros.experiments.accuracy`. Figures:

* ``lasa_<method>``: the 26 LASA single-pattern shapes, every demonstration's start, all
  7 demonstrations trained; value = mean shape error (mm). Targets for the default
  (phase GMR): mean shape error <= the DMP's, median SEA <= plain GMR's, 100 % within
  1 mm of the goal, every duration <= 1.5x the demonstration's.
* ``lasa_loo_<method>``: the same, each demonstration scored by a model of the other 6.
* ``arm_loo_<method>``: the 9 arm samples leave-one-out; shape error (mm) next to the
  nearest-other-demo floor (both definitions), lift (peak height) error; targets for the
  default: mean shape error <= 1.3x the floor, lift error <= 15 mm.
* ``arm_far_starts_<mode>``: MotionSkill plans from 12 starts 5-10 cm away from every
  demonstration's start; target for the default: 100 % validated and at the goal.
* ``arm_goal_shift``: the default with the goal moved 2.5 / 5 / 10 cm along +-x, +-y,
  +-z, against the demonstration moved the same way; target ratio <= 1.5 at 10 cm.

A table goes to stderr, the JSON document to stdout, and ``--png`` (default
docs/accuracy_lasa.png) gets the grid: demonstrations and the default's motions per
shape. ``--loo-all`` adds the state-mode rows to the leave-one-out LASA run (slow).

Run: ``.venv/bin/python bench/accuracy.py [--quick] [--loo-all] [--out FILE] [--png FILE]``
(about 2-3 min on 2 shared cores).
"""

from __future__ import annotations

import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from _common import Target, base_parser, emit, log, make_result  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_PNG = os.path.join(os.path.dirname(HERE), "docs", "accuracy_lasa.png")


def _fmt(v, nd=2):
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "nan"
    return f"{v:.{nd}f}"


def _table(title: str, summ: dict, labels: dict, cols) -> str:
    lines = [title, "  " + "method".ljust(30) + "".join(c[0].rjust(12) for c in cols)]
    for m, s in summ.items():
        lines.append("  " + labels.get(m, m).ljust(30) +
                     "".join(_fmt(s.get(c[1]), c[2]).rjust(12) for c in cols))
    return "\n".join(lines)


def _lasa_results(prefix: str, summ: dict, rows: list, default_targets: bool) -> list[dict]:
    out = []
    for m, s in summ.items():
        se = [r["shape_error"] for r in rows if r["method"] == m and math.isfinite(r["shape_error"])]
        targets = []
        if m == "default" and default_targets:
            if "dmp" in summ:
                targets.append(Target("mean_shape_error", "<=", summ["dmp"]["mean_shape_error"],
                                      "mean shape error <= the DMP's in the same run"))
            if "plain" in summ:
                targets.append(Target("median_sea", "<=", summ["plain"]["median_sea"],
                                      "median SEA <= plain GMR's in the same run"))
            targets += [Target("at_goal_fraction", ">=", 1.0, "100 % within 1 mm of the goal"),
                        Target("max_duration_ratio", "<=", 1.5, "duration <= 1.5x the demo's")]
        out.append(make_result(
            f"{prefix}_{m}", "mm", se,
            description=f"{prefix}: shape error of {m} (per shape x demonstration); value = median",
            targets=targets, extra=s))
    return out


def _per_shape(rows: list, methods) -> dict:
    shapes = sorted({r["shape"] for r in rows}, key=[r["shape"] for r in rows].index)
    table = {}
    for sh in shapes:
        table[sh] = {}
        for m in methods:
            r = [x for x in rows if x["shape"] == sh and x["method"] == m]
            if r:
                se = np.array([x["shape_error"] for x in r], float)
                table[sh][m] = {"shape_error": float(np.nanmean(se)) if np.isfinite(se).any() else math.nan,
                                "median_sea": float(np.nanmedian([x["sea"] for x in r])),
                                "at_goal": float(np.mean([x["at_goal"] for x in r])),
                                "k": r[0]["k"]}
    return table


def _plot(path: str, keep: dict, shapes) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gmmkvs_ros.data.fileio import atomic_path
    from gmmkvs_ros.experiments.accuracy import load_lasa

    cols = 7
    rows = int(math.ceil(len(shapes) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.2 * rows))
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, name in zip(axes.ravel(), shapes):
        _, P = load_lasa(name)
        for i, p in enumerate(P):
            ax.plot(p[:, 0], p[:, 1], color="0.6", lw=1.6)
            g = keep.get(f"{name}/default/{i}")
            if g is not None:
                ax.plot(g[:, 0], g[:, 1], color="tab:blue", lw=0.9)
            d = keep.get(f"{name}/dmp/{i}")
            if d is not None:
                ax.plot(d[:, 0], d[:, 1], color="tab:orange", lw=0.6, ls="--")
        ax.plot([0], [0], "k*", ms=6)
        ax.set_title(name, fontsize=8)
        ax.set_aspect("equal", "datalim")
    fig.suptitle("LASA: demonstrations (grey), default phase GMR (blue), DMP (orange dashed); "
                 "from every demonstration's start", fontsize=9)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def _divisor_study(args, A, t_start) -> int:
    names, T, X, _ = A.arm_tool_demos()
    results, lines = [], ["theta divisor study (default method): D, mean k LASA, LASA shape mm, "
                          "LASA SEA median, arm shape mm, arm lift mm"]
    for D in args.theta_divisors:
        cfg = A.AccuracyConfig(theta_divisor=D)
        s = A.summarise(A.run_lasa(("default",), cfg=cfg), ("default",))["default"]
        a = A.summarise(A.run_arm_loo(T, X, ("default",), cfg=A.AccuracyConfig(
            goal_tol=1e-3, theta_divisor=D)), ("default",))["default"]
        lines.append(f"  {D:g}: k {s['k_mean']:.1f}, LASA {s['mean_shape_error']:.3f} mm, SEA "
                     f"{s['median_sea']:.1f}, arm {a['mean_shape_error']:.1f} mm (k {a['k_mean']:.1f}), "
                     f"lift {a['mean_lift_error']:.1f} mm")
        log(lines[-1])
        results.append(make_result(f"theta_divisor_{D:g}", "mm", [s["mean_shape_error"]],
                                   extra={"lasa": s, "arm": a}))
    sys.stderr.write("\n".join(lines) + "\n")
    emit("accuracy_theta_divisors", results, t_start, args.out, table="\n".join(lines))
    return 0


def main() -> int:
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--loo-all", action="store_true",
                   help="leave-one-out LASA also for the state-mode rows (several minutes more)")
    p.add_argument("--png", default=DEFAULT_PNG, help="grid figure path ('' = none)")
    p.add_argument("--theta-divisors", type=float, nargs="+", default=None, metavar="D",
                   help="only the sensitivity study: the default with theta = SSE(k=1)/D for "
                        "each D, on LASA (all demonstrations) and the arm leave-one-out")
    args = p.parse_args()
    t_start = time.perf_counter()
    from gmmkvs_ros.experiments import accuracy as A

    if args.theta_divisors:
        return _divisor_study(args, A, t_start)

    shapes = A.LASA_SHAPES[::4] if args.quick else A.LASA_SHAPES
    results: list[dict] = []
    report: dict = {}
    cols = [("shape mm", "mean_shape_error", 2), ("max mm", "max_shape_error", 2),
            ("SEA med", "median_sea", 1), ("at goal", "at_goal_fraction", 3),
            ("dur mean", "mean_duration_ratio", 2), ("dur max", "max_duration_ratio", 2),
            ("failed", "failed", 0), ("k mean", "k_mean", 1)]

    keep: dict = {}
    rows = A.run_lasa(A.METHODS, shapes, progress=log, keep=keep)
    summ = A.summarise(rows, A.METHODS)
    results += _lasa_results("lasa", summ, rows, True)
    report["lasa_per_shape"] = _per_shape(rows, A.METHODS)
    text = [_table(f"LASA, {len(shapes)} shapes x 7 starts, all demonstrations trained", summ,
                   A.LABELS, cols)]

    loo_methods = A.METHODS if args.loo_all else ("default", "dmp")
    rows_loo = A.run_lasa(loo_methods, shapes, loo=True, progress=log)
    summ_loo = A.summarise(rows_loo, loo_methods)
    results += _lasa_results("lasa_loo", summ_loo, rows_loo, False)
    report["lasa_loo_per_shape"] = _per_shape(rows_loo, loo_methods)
    text.append(_table("LASA leave-one-demo-out", summ_loo, A.LABELS, cols))

    names, T, X, Q = A.arm_tool_demos()
    arm_methods = ("default", "state", "dmp")
    rows_arm = A.run_arm_loo(T, X, arm_methods)
    summ_arm = A.summarise(rows_arm, arm_methods)
    for m, s in summ_arm.items():
        se = [r["shape_error"] for r in rows_arm if r["method"] == m and math.isfinite(r["shape_error"])]
        targets = []
        if m == "default":
            targets = [Target("floor_ratio", "<=", 1.3, "shape error <= 1.3x the shift floor"),
                       Target("floor_fade_ratio", "<=", 1.3, "shape error <= 1.3x the fade floor"),
                       Target("mean_lift_error", "<=", 15.0, "lift error <= 15 mm"),
                       Target("at_goal_fraction", ">=", 1.0, "100 % at the goal")]
        results.append(make_result(f"arm_loo_{m}", "mm", se, targets=targets,
                                   description=f"arm samples leave-one-out, {m}", extra=s))
    report["arm_rows"] = [{**r, "name": names[r["demo"]]} for r in rows_arm]
    text.append(_table("Arm samples, leave-one-out (mm)", summ_arm, A.LABELS,
                       [("shape mm", "mean_shape_error", 1), ("max mm", "max_shape_error", 1),
                        ("floor", "mean_floor", 1), ("x floor", "floor_ratio", 2),
                        ("fade floor", "mean_floor_fade", 1), ("x fade", "floor_fade_ratio", 2),
                        ("lift mm", "mean_lift_error", 1), ("at goal", "at_goal_fraction", 2),
                        ("dur max", "max_duration_ratio", 2)]))

    shift = A.run_goal_shift(T, X)
    ratios = [v["ratio"] for v in shift["by_magnitude"].values()]
    results.append(make_result(
        "arm_goal_shift", "ratio", ratios,
        description="default, goal moved by 2.5/5/10 cm (+-x,+-y,+-z): mean shape error / unshifted",
        targets=[Target("ratio_10cm", "<=", 1.5, "within 1.5x of unshifted at 10 cm")],
        extra={**shift, "ratio_10cm": shift["by_magnitude"]["10 cm"]["ratio"]}))
    text.append("Goal shift (default, leave-one-out): unshifted %.1f mm; " % shift[
        "unshifted_mean_shape_error_mm"] + ", ".join(
        f"{k}: {v['mean_shape_error_mm']:.1f} mm ({v['ratio']:.3f}x)"
        for k, v in shift["by_magnitude"].items()))

    far = A.run_far_starts(T, Q)
    for mode in ("phase", "state"):
        results.append(make_result(
            f"arm_far_starts_{mode}", "fraction", [far[mode]["fraction"]],
            description=f"MotionSkill(mode={mode!r}) plans from {far['n_starts']} starts 5-10 cm "
                        "from every demo start: fraction validated and within 1 mm of the goal",
            targets=[Target("value", ">=", 1.0, f"{mode}: 100 % of far starts planned")] if mode == "phase" else [],
            extra=far[mode]))
    text.append(f"Far starts ({far['n_starts']}, 5-10 cm from every demo start), validated plans "
                f"ending within 1 mm: phase {far['phase']['planned']}/{far['n_starts']}, "
                f"state {far['state']['planned']}/{far['n_starts']}")

    missed = [f"{r['name']}: {c['note']} (observed {_fmt(c['observed'], 3)}, target {c['op']} "
              f"{_fmt(c['threshold'], 3)})" for r in results for c in r["targets"] if c["met"] is False]
    text.append("Targets: " + ("all met" if not missed else "MISSED: " + "; ".join(missed)))
    sys.stderr.write("\n" + "\n\n".join(text) + "\n\n")
    if args.png:
        _plot(args.png, keep, shapes)
        log(f"figure: {args.png}")
    emit("accuracy", results, t_start, args.out, config=A.AccuracyConfig().to_dict(),
         report=report, table="\n\n".join(text), quick=bool(args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
