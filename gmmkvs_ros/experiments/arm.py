"""The paper's robotic-arm experiment (section 4.2, Table 2, Figs 12-14) on our demonstrations.

Protocol (fixed before any error was computed): docs/demos.md, "The arm experiment".
In short: tool positions by FK of the AUBO-C5 URDF; three test demonstrations
(1st, middle, last); for each, DMP, GMM (elbow k) and GMM-KVS are fitted on the OTHER
demonstrations (leave-one-out), generate from the test demonstration's start at the
same 100 Hz time stamps, and are scored point by point against it (MAE, RMSE, overall,
in mm). GMM and GMM-KVS are the paper's state-mode dynamical system; GMM-KVS-phase (not
in the paper) is the product's default, TrajectoryModel(mode="phase") with KVS k, run
beside them on the same protocol. Every row also carries the data's floor: the nearest
other demonstration moved to the test start (metrics.nearest_demo_floor, "shift" and
"fade"), scored like the post-hoc path comparison.
"""
from __future__ import annotations

import io
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from gmmkvs_ros.data.fileio import atomic_write_bytes
from gmmkvs_ros.errors import ExperimentsError
from gmmkvs_ros.learning.params import TRAJECTORY_MODEL_CONSTRAINTS, validate_params

__all__ = [
    "ArmConfig",
    "ArmExperimentError",
    "METHODS",
    "PAPER_TABLE2",
    "default_test_indices",
    "run_arm_experiment",
    "table_markdown",
    "write_outputs",
]

METHODS = ("DMP", "GMM", "GMM-KVS", "GMM-KVS-phase")
#: The product's default (TrajectoryModel mode="phase", KVS k): not in the paper.
PHASE_METHOD = "GMM-KVS-phase"
#: The paper's Table 2 (mm): average MAE, average RMSE, overall evaluation value.
PAPER_TABLE2 = {
    "DMP": {"mae": 8.4633, "rmse": 10.0753, "overall": 9.2693},
    "GMM": {"mae": 6.6747, "rmse": 7.7971, "overall": 7.2359},
    "GMM-KVS": {"mae": 5.3859, "rmse": 6.2729, "overall": 5.8294},
}


#: Longest rollout of the post-hoc path comparison (s).
POSTHOC_MAX_S = 60.0
POSTHOC_NOTE = (
    "POST-HOC (added after seeing the protocol's time-aligned errors, not part of the "
    "protocol): the generated path (GMM: the whole rollout until it is within 1 mm of its "
    "target or 60 s; DMP: its rollout) and the demonstrated path are each resampled to N "
    "points evenly spaced by arc length and compared point by point. It measures the "
    "shape of the path, ignoring how fast it is followed."
)


class ArmExperimentError(ExperimentsError, ValueError):
    """The experiment cannot run on these inputs; the message says what to change."""


@dataclass(frozen=True)
class ArmConfig:
    """Settings of the arm experiment (defaults = the protocol in docs/demos.md).

    Attributes
    ----------
    rate : float
        Hz of the preprocessed demonstrations and of the comparison (dt = 1 / rate).
    learn_every : int
        Every n-th sample is learned from (first and last always).
    motion_threshold : float
        rad, idle trimming of :func:`gmmkvs_ros.data.preprocess.preprocess`.
    test : tuple of int or None
        0-based indices of the test demonstrations (None: first, middle, last).
    k_max : int
    theta : "auto" or float
    random_state : int
    methods : tuple of str
    dmp_weights : int
        Weights per dimension of the DMP baseline.
    """

    rate: float = 100.0
    learn_every: int = 5
    motion_threshold: float = 0.01
    test: tuple[int, ...] | None = None
    k_max: int = 15
    theta: float | str = "auto"
    random_state: int = 0
    methods: tuple[str, ...] = METHODS
    dmp_weights: int = 20

    def validate(self) -> "ArmConfig":
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ArmExperimentError(f"rate must be > 0 Hz, got {self.rate}")
        if int(self.learn_every) != self.learn_every or self.learn_every < 1:
            raise ArmExperimentError(f"learn_every must be an integer >= 1, got {self.learn_every}")
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ArmExperimentError(f"methods must be among {METHODS}, got {self.methods}")
        validate_params(TRAJECTORY_MODEL_CONSTRAINTS, {"k_max": self.k_max, "theta": self.theta,
                        "random_state": self.random_state}, ArmExperimentError)
        return self

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["test"] = None if self.test is None else list(self.test)
        d["methods"] = list(self.methods)
        return d


def default_test_indices(n: int) -> tuple[int, ...]:
    """First, middle and last demonstration (0, 4, 8 for nine)."""
    if n < 3:
        raise ArmExperimentError(
            f"the experiment needs at least 3 demonstrations (leave-one-out over three test "
            f"starts), got {n}")
    return tuple(sorted({0, (n - 1) // 2, n - 1}))


def _learn_idx(n: int, every: int) -> np.ndarray:
    idx = np.arange(0, n, every)
    return idx if idx[-1] == n - 1 else np.r_[idx, n - 1]


def _hold(Y: np.ndarray, n: int) -> np.ndarray:
    """A rollout that stopped at its target tolerance holds its last point (the arm stands)."""
    return Y[:n] if Y.shape[0] >= n else np.vstack([Y, np.repeat(Y[-1:], n - Y.shape[0], axis=0)])


def arc_length_resample(P: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length along the polyline P (m, d)."""
    from gmmkvs_ros.experiments.metrics import resample_arc_length

    return resample_arc_length(P, n)


def _selection(sel: Any) -> dict[str, Any] | None:
    if sel is None:
        return None
    return {
        "method": sel.method,
        "k": int(sel.k),
        "theta": sel.theta,
        "ks": [int(k) for k in sel.ks],
        "sse_total": [float(s) for s in sel.sse_total],
        "log_scores": None if sel.log_scores is None else [float(s) for s in sel.log_scores],
    }


def _prepare(demos: Sequence[Any], cfg: ArmConfig):
    """Names, times (n_i,), tool paths (n_i, 3) m and reports of the preprocessed demos."""
    from gmmkvs_ros.data.preprocess import preprocess
    from gmmkvs_ros.robot.kinematics import ArmKinematics

    kin = ArmKinematics()
    names, times, tool, reports = [], [], [], []
    for d in demos:
        clean, rep = preprocess(d, motion_threshold=cfg.motion_threshold, rate=cfg.rate)
        names.append(Path(d.source).name if d.source else f"demo_{len(names) + 1}")
        times.append(clean.times)
        tool.append(kin.fk_positions(clean.positions))
        reports.append({"name": names[-1], "samples": clean.n_samples,
                        "duration_s": float(clean.times[-1]),
                        "trimmed_s": [rep["trim"]["removed_start_s"], rep["trim"]["removed_end_s"]]})
    return names, times, tool, reports


def _fit_gmm(method: str, X, T, cfg: ArmConfig):
    from gmmkvs_ros.learning.model import TrajectoryModel

    return TrajectoryModel(n_components="elbow" if method == "GMM" else "kvs",
                           k_max=cfg.k_max, theta=cfg.theta, stabilize=True,
                           mode="phase" if method == PHASE_METHOD else "state",
                           random_state=cfg.random_state).fit(X, T)


def _reproduce(m: str, X, T, y: np.ndarray, dt: float, cfg: ArmConfig, teacher_names):
    """Method ``m`` learned from (T, X), run from y[0]: (Y (N, 3), the full rollout, notes)."""
    N = y.shape[0]
    if m == "DMP":
        from gmmkvs_ros.experiments.baselines import DMPBaseline

        dmp = DMPBaseline(n_weights_per_dim=cfg.dmp_weights).fit(T, X)
        Y = dmp.rollout(y[0], dt, N - 1)
        # the DMP reaches its goal at the teacher's duration: Y is the whole rollout
        return Y, Y, {"teacher": teacher_names[dmp.teacher_index(y[0])]}
    mod = _fit_gmm(m, X, T, cfg)
    extra = {"k": int(mod.n_components_), "selection": _selection(mod.selection_)}
    if m == PHASE_METHOD:
        full = mod.generate(y[0], dt)  # exactly to the goal at the demonstrated pace
        return _hold(full, N), full, extra
    Y = _hold(mod.rollout(y[0], dt, n_steps=N - 1), N)
    # post-hoc path comparison: the whole rollout, up to 60 s or the target
    full = mod.rollout(y[0], dt, n_steps=int(round(POSTHOC_MAX_S / dt)))
    return Y, full, extra


def _scores(y: np.ndarray, Y: np.ndarray, full: np.ndarray, dt: float) -> dict[str, Any]:
    """Errors of Y against y in time, and of the full rollout's path (mm)."""
    from gmmkvs_ros.experiments.metrics import evaluate, peak_error

    N = y.shape[0]
    e = evaluate(y, Y)
    ep = evaluate(arc_length_resample(y, N), arc_length_resample(full, N))
    return {"mae_mm": e["mae"] * 1000.0, "rmse_mm": e["rmse"] * 1000.0,
            "overall_mm": e["overall"] * 1000.0,
            "final_distance_mm": e["final_distance"] * 1000.0,
            "posthoc_path": {"mae_mm": ep["mae"] * 1000.0, "rmse_mm": ep["rmse"] * 1000.0,
                             "overall_mm": ep["overall"] * 1000.0,
                             "duration_s": (len(full) - 1) * dt,
                             "final_distance_mm": float(np.linalg.norm(full[-1] - y[-1])) * 1000.0,
                             "lift_error_mm": peak_error(y, full) * 1000.0}}


def _summaries(rows: list[dict[str, Any]], methods: Sequence[str]):
    """Per method: the averages of Table 2, and of the post-hoc path comparison."""
    summary: dict[str, Any] = {}
    posthoc: dict[str, Any] = {}
    for m in methods:
        r = [x for x in rows if x["method"] == m]
        mae = float(np.mean([x["mae_mm"] for x in r]))
        rmse = float(np.mean([x["rmse_mm"] for x in r]))
        summary[m] = {"avg_mae_mm": mae, "avg_rmse_mm": rmse, "overall_mm": 0.5 * (mae + rmse)}
        pm = float(np.mean([x["posthoc_path"]["mae_mm"] for x in r]))
        pr = float(np.mean([x["posthoc_path"]["rmse_mm"] for x in r]))
        posthoc[m] = {"avg_mae_mm": pm, "avg_rmse_mm": pr, "overall_mm": 0.5 * (pm + pr),
                      "avg_floor_shift_mm": float(np.mean([x["floor_shift_mm"] for x in r])),
                      "avg_floor_fade_mm": float(np.mean([x["floor_fade_mm"] for x in r])),
                      "avg_lift_error_mm": float(np.mean([x["posthoc_path"]["lift_error_mm"] for x in r]))}
    return summary, posthoc


def _improvements(summary: dict[str, Any]) -> dict[str, Any]:
    improvement = {}
    if "GMM-KVS" in summary:
        kv = summary["GMM-KVS"]["overall_mm"]
        for base in ("GMM", "DMP"):
            if base in summary:
                ours = (summary[base]["overall_mm"] - kv) / summary[base]["overall_mm"]
                paper = (PAPER_TABLE2[base]["overall"] - PAPER_TABLE2["GMM-KVS"]["overall"]) / \
                    PAPER_TABLE2[base]["overall"]
                improvement[f"GMM-KVS vs {base}"] = {"ours": ours, "paper": paper}
    if PHASE_METHOD in summary and "GMM-KVS" in summary:
        ph, st = summary[PHASE_METHOD]["overall_mm"], summary["GMM-KVS"]["overall_mm"]
        improvement[f"{PHASE_METHOD} vs GMM-KVS"] = {"ours": (st - ph) / st, "paper": None}
    return improvement


def _held_out(j: int, ti: int, names, tool, LX, LT, cfg: ArmConfig, trajs, say) -> list[dict]:
    """Test ``j``: every method learned from the other demonstrations, run from ti's start."""
    from gmmkvs_ros.experiments.metrics import nearest_demo_floor

    dt = 1.0 / cfg.rate
    train = [i for i in range(len(tool)) if i != ti]
    X, T = [LX[i] for i in train], [LT[i] for i in train]
    y = tool[ti]
    N = y.shape[0]
    others = [tool[i] for i in train]
    floors = {"floor_shift_mm": nearest_demo_floor(y, others, N)[0] * 1000.0,
              "floor_fade_mm": nearest_demo_floor(y, others, N, adapt="fade")[0] * 1000.0}
    trajs[f"test{j}/reference"] = y * 1000.0
    rows = []
    for m in cfg.methods:
        t0 = time.perf_counter()
        Y, full, extra = _reproduce(m, X, T, y, dt, cfg, [names[i] for i in train])
        wall = time.perf_counter() - t0
        if not np.all(np.isfinite(Y)):
            raise ArmExperimentError(f"{m} diverged from the start of {names[ti]}")
        row = {"test": j, "demonstration": names[ti], "method": m, "n_points": int(N),
               **_scores(y, Y, full, dt), **floors, "wall_time_s": round(wall, 4), **extra}
        rows.append(row)
        trajs[f"test{j}/{m}"] = Y * 1000.0
        trajs[f"test{j}/{m}/full"] = full * 1000.0
        say(f"start {j} ({names[ti]}), {m}: MAE {row['mae_mm']:.3f} mm, RMSE "
            f"{row['rmse_mm']:.3f} mm" + (f", k = {extra['k']}" if "k" in extra else ""))
    return rows


def run_arm_experiment(
    demos: Sequence[Any],
    cfg: ArmConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run the Table 2 protocol.

    Parameters
    ----------
    demos : sequence of Demonstration
        Raw demonstrations (joint positions, JOINT_NAMES order), sorted as wanted.
    cfg : ArmConfig, optional
    progress : callable(str), optional

    Returns
    -------
    results : dict
        JSON-serialisable: config, per-test rows, summary per method, paper's table,
        k-selection curves on all demonstrations, wall times.
    trajectories : dict of str to ndarray
        ``demo/<name>`` (n_i, 3) tool paths in mm; ``test<j>/<method>`` generated (N, 3) mm;
        ``test<j>/reference`` (N, 3) mm.
    """
    cfg = (cfg or ArmConfig()).validate()
    say = progress or (lambda msg: None)
    t_start = time.perf_counter()
    n = len(demos)
    tests = cfg.test if cfg.test is not None else default_test_indices(n)
    if n < 3:
        raise ArmExperimentError(f"need at least 3 demonstrations, got {n}")
    bad = [i for i in tests if not 0 <= i < n]
    if bad or len(set(tests)) != len(tests):
        raise ArmExperimentError(f"test indices {list(tests)} must be distinct and in 0..{n - 1}")
    names, times, tool, reports = _prepare(demos, cfg)
    learn = [_learn_idx(len(t), cfg.learn_every) for t in times]
    LT = [t[i] for t, i in zip(times, learn)]
    LX = [x[i] for x, i in zip(tool, learn)]
    say(f"{n} demonstrations preprocessed ({sum(len(i) for i in learn)} learning points); "
        f"tests: {[names[i] for i in tests]}")
    # Fig 13: both k rules on all demonstrations
    curves = {}
    for m in [m for m in ("GMM", "GMM-KVS", PHASE_METHOD) if m in cfg.methods]:
        mod = _fit_gmm(m, LX, LT, cfg)
        curves[m] = _selection(mod.selection_)
        say(f"all demonstrations: {m} chooses k = {mod.n_components_}")
    trajs: dict[str, np.ndarray] = {f"demo/{nm}": x * 1000.0 for nm, x in zip(names, tool)}
    rows = [row for j, ti in enumerate(tests, 1)
            for row in _held_out(j, ti, names, tool, LX, LT, cfg, trajs, say)]
    summary, posthoc = _summaries(rows, cfg.methods)
    results = {
        "experiment": "arm (paper section 4.2, Table 2)",
        "protocol": "docs/demos.md",
        "config": cfg.to_dict(),
        "demonstrations": reports,
        "tests": [names[i] for i in tests],
        "rows": rows,
        "summary": summary,
        "improvement": _improvements(summary),
        "posthoc_path_summary": posthoc,
        "posthoc_note": POSTHOC_NOTE,
        "paper_table2": PAPER_TABLE2,
        "k_selection_all": curves,
        "wall_time_s": round(time.perf_counter() - t_start, 3),
    }
    return results, trajs


def table_markdown(results: dict[str, Any]) -> str:
    """Our Table 2 next to the paper's, per-start rows, and the relative improvements."""
    s = results["summary"]
    lines = [
        "# Arm experiment (paper section 4.2, Table 2): ours vs the paper",
        "",
        f"Demonstrations: {len(results['demonstrations'])}; test starts: "
        f"{', '.join(results['tests'])} (leave-one-out). Errors in mm, point by point at "
        f"{results['config']['rate']:g} Hz. Protocol: {results['protocol']}.",
        "Our demonstrations are synthesized (msg_samples/README.md) unless other bags were given;",
        "the paper measured a real AUBO-C5, so compare rankings and ratios, not the values.",
        "",
        "| method | avg MAE (ours) | avg RMSE (ours) | overall (ours) | avg MAE (paper) | avg RMSE (paper) | overall (paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, v in s.items():
        p = PAPER_TABLE2.get(m)
        paper = (f"| {p['mae']:.4f} | {p['rmse']:.4f} | {p['overall']:.4f} |" if p
                 else "| - | - | - (not in the paper) |")
        lines.append(f"| {m} | {v['avg_mae_mm']:.4f} | {v['avg_rmse_mm']:.4f} | {v['overall_mm']:.4f} "
                     + paper)
    if results["improvement"]:
        lines += ["", "| overall improvement | ours | paper |", "|---|---|---|"]
        for k, v in results["improvement"].items():
            paper = "-" if v["paper"] is None else f"{100 * v['paper']:.1f} %"
            lines.append(f"| {k} | {100 * v['ours']:.1f} % | {paper} |")
    lines += ["", "Per start:", "",
              "| start | demonstration | method | k | MAE | RMSE | overall | final distance |",
              "|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        lines.append(f"| {r['test']} | {r['demonstration']} | {r['method']} | {r.get('k', '-')} "
                     f"| {r['mae_mm']:.4f} | {r['rmse_mm']:.4f} | {r['overall_mm']:.4f} "
                     f"| {r['final_distance_mm']:.3f} |")
    curves = results.get("k_selection_all") or {}
    if curves:
        lines += ["", "k chosen on all demonstrations: " + ", ".join(
            f"{m} k = {c['k']}" for m, c in curves.items())]
    ph = results.get("posthoc_path_summary") or {}
    if ph:
        lines += ["", "## Post-hoc: path shape (arc-length resampled), not the protocol", "",
                  results["posthoc_note"], "",
                  "Floor: the nearest other demonstration moved to the test start, 'shift' "
                  "(translated) and 'fade' (offset faded out along its length, so it ends "
                  "where it ended); lift: |peak height of the path - the demonstration's|.", "",
                  "| method | avg MAE | avg RMSE | overall | floor shift | floor fade | lift error |",
                  "|---|---|---|---|---|---|---|"]
        for m, v in ph.items():
            lines.append(f"| {m} | {v['avg_mae_mm']:.4f} | {v['avg_rmse_mm']:.4f} | {v['overall_mm']:.4f} "
                         f"| {v['avg_floor_shift_mm']:.2f} | {v['avg_floor_fade_mm']:.2f} "
                         f"| {v['avg_lift_error_mm']:.2f} |")
        lines += ["", "| start | method | path MAE | path RMSE | generated duration s | end to demo end mm |",
                  "|---|---|---|---|---|---|"]
        for r in results["rows"]:
            p = r["posthoc_path"]
            lines.append(f"| {r['test']} | {r['method']} | {p['mae_mm']:.4f} | {p['rmse_mm']:.4f} "
                         f"| {p['duration_s']:.2f} | {p['final_distance_mm']:.3f} |")
    return "\n".join(lines) + "\n"


def _figures(results: dict[str, Any], trajs: dict[str, np.ndarray], out: Path) -> list[Path]:
    from gmmkvs_ros.app.plots import pyplot, save_figure

    plt = pyplot()
    colors = {"DMP": "tab:green", "GMM": "tab:blue", "GMM-KVS": "tab:red"}
    written = []
    # Fig 12: the demonstrations
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    for k, v in trajs.items():
        if k.startswith("demo/"):
            ax.plot(v[:, 0], v[:, 1], v[:, 2], lw=1.2, label=k[5:])
            ax.scatter(*v[0], s=10, color="0.3")
    ax.set_xlabel("x [mm]"), ax.set_ylabel("y [mm]"), ax.set_zlabel("z [mm]")
    ax.set_title("Fig 12 (ours): collected demonstration trajectories (tool)")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    written.append(save_figure(fig, out / "fig12_demonstrations.png"))
    plt.close(fig)
    # Fig 13: elbow (A) and KVS (B) curves on all demonstrations
    curves = results.get("k_selection_all") or {}
    if curves:
        fig, axes = plt.subplots(1, len(curves), figsize=(5.2 * len(curves), 4), squeeze=False)
        for ax, (m, c) in zip(axes[0], curves.items()):
            ks = np.asarray(c["ks"])
            if c["method"] == "kvs":
                y, lab = np.asarray(c["log_scores"]), "log S_MP"
            else:
                y, lab = np.asarray(c["sse_total"]), "total SSE"
            ax.plot(ks, y, "o-", color="tab:blue")
            i = int(np.nonzero(ks == c["k"])[0][0])
            ax.plot([c["k"]], [y[i]], "o", color="red", ms=10, label=f"k = {c['k']}")
            ax.set_xlabel("k")
            ax.set_ylabel(lab)
            ax.set_xticks(ks)
            ax.grid(alpha=0.3)
            ax.legend()
            ax.set_title(("(A) elbow method" if c["method"] == "elbow" else
                          "(B) k-value selection (KVS)"))
        fig.suptitle("Fig 13 (ours): k selection on all demonstrations")
        fig.tight_layout()
        written.append(save_figure(fig, out / "fig13_k_selection.png"))
        plt.close(fig)
    # Fig 14: one panel per test start
    tests = results["tests"]
    fig = plt.figure(figsize=(5.2 * len(tests), 4.8))
    for j, name in enumerate(tests, 1):
        ax = fig.add_subplot(1, len(tests), j, projection="3d")
        ref = trajs[f"test{j}/reference"]
        ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], color="black", lw=2.0, label=f"{name} (demonstrated)")
        for m in results["config"]["methods"]:
            Y = trajs.get(f"test{j}/{m}/full", trajs.get(f"test{j}/{m}"))
            if Y is not None:
                ax.plot(Y[:, 0], Y[:, 1], Y[:, 2], color=colors[m], lw=1.4,
                        ls="--" if m == "DMP" else "-", label=m)
                # where the generated trajectory is when the demonstration ends
                k = min(len(ref), len(Y)) - 1
                ax.scatter(*Y[k], color=colors[m], marker="x", s=30)
        ax.scatter(*ref[0], color="k", s=15)
        ax.set_xlabel("x [mm]"), ax.set_ylabel("y [mm]"), ax.set_zlabel("z [mm]")
        ax.set_title(f"({'ABC'[j - 1] if j <= 3 else j}) starting point {j}")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Fig 14 (ours): generated vs demonstrated, leave-one-out "
                 "(x: where each is when the demonstration ends)")
    fig.tight_layout()
    written.append(save_figure(fig, out / "fig14_comparison.png"))
    plt.close(fig)
    return written


def write_outputs(results: dict[str, Any], trajs: dict[str, np.ndarray], out_dir: str | os.PathLike,
                  figures: bool = True) -> list[Path]:
    """results.json, table.md, trajectories.npz (no pickles) and Figs 12-14 (PNG)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        atomic_write_bytes(out / "results.json", (json.dumps(results, indent=1) + "\n").encode()),
        atomic_write_bytes(out / "table.md", table_markdown(results).encode()),
    ]
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k.replace("/", "__"): v for k, v in trajs.items()})
    written.append(atomic_write_bytes(out / "trajectories.npz", buf.getvalue()))
    if figures:
        written += _figures(results, trajs, out)
    return written
