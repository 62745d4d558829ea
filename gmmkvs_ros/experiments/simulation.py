"""The paper's simulation experiment (section 4.1, Table 1, Figs 4-10) on our protocol.

The protocol (systems, demonstrations, 18 test starts, comparison) is fixed in
``docs/reproduction.md`` and :mod:`gmmkvs_ros.experiments.systems`; this module only runs it:

1. learn every method from each system's demonstrations;
2. generate from each test start at the true trajectory's time stamps;
3. score with :func:`gmmkvs_ros.experiments.metrics.evaluate`, average over the starts, 95 %
   t-intervals of the means;
4. write ``results.json``, ``table.md``, ``trajectories.npz`` and the PNG figures.

Everything is seeded; all wall-clock figures live under the single top-level key
``"wall_time_s"`` of results.json, so two runs compare equal once it is dropped.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from gmmkvs_ros.experiments import systems as S
from gmmkvs_ros.experiments.baselines import DMPBaseline
from gmmkvs_ros.errors import ExperimentsError

__all__ = [
    "METHODS",
    "PAPER_TABLE1",
    "PAPER_CI95",
    "SimulationConfig",
    "ExperimentError",
    "run_simulation",
    "mean_ci95",
    "strip_wall_times",
    "seed_study",
    "RESULTS_FORMAT",
]

RESULTS_FORMAT = "gmmkvs-reproduce/1"

#: Methods compared, in table order: TrajectoryModel arguments (None = the DMP).
#: ``n_components="paper"`` means the paper's KVS k for the system (7, 6, 6).
METHODS: dict[str, dict[str, Any] | None] = {
    "DMP": None,
    "GMM": {"n_components": "elbow", "stabilize": True},
    "GMM-KVS": {"n_components": "kvs", "stabilize": True},
    "GMM-BIC": {"n_components": "bic", "stabilize": True},
    "GMM-KVS-unstab": {"n_components": "kvs", "stabilize": False},
    # Added after the first full run, as analysis (docs/reproduction.md says so): the
    # literal Algorithm-1 slope rule on S_MP, and the paper's own k values.
    "GMM-KVS-slope": {"n_components": "kvs", "stabilize": True, "rule": "slope"},
    "GMM-paper-k": {"n_components": "paper", "stabilize": True},
    # Added with issue 11: the product's default generation (TrajectoryModel
    # mode="phase", KVS k), beside the paper's state-mode rows; not in the paper.
    "GMM-KVS-phase": {"n_components": "kvs", "stabilize": False, "mode": "phase"},
}
#: Methods fixed by the protocol before any test error was seen.
PROTOCOL_METHODS = ("DMP", "GMM", "GMM-KVS", "GMM-BIC", "GMM-KVS-unstab")
#: The three methods of the paper's Table 1 / Fig 10.
PAPER_METHODS = ("DMP", "GMM", "GMM-KVS")

#: Paper's Table 1 (simulation): average MAE, average RMSE, overall evaluation value.
PAPER_TABLE1 = {
    "DMP": {"mae": 0.0570, "rmse": 0.0679, "overall": 0.0625},
    "GMM": {"mae": 0.0242, "rmse": 0.0274, "overall": 0.0258},
    "GMM-KVS": {"mae": 0.0159, "rmse": 0.0184, "overall": 0.0171},
}
#: Paper's 95 % confidence intervals (section 4.1 text).
PAPER_CI95 = {
    "DMP": {"mae": (0.0436, 0.0705), "rmse": (0.0515, 0.0843)},
    "GMM": {"mae": (0.0157, 0.0327), "rmse": (0.0174, 0.0374)},
    "GMM-KVS": {"mae": (0.0097, 0.0221), "rmse": (0.0107, 0.0261)},
}
#: Paper's chosen k (KVS) per system.
PAPER_K_KVS = {"system1": 7, "system2": 6, "system3": 6}


class ExperimentError(ExperimentsError, ValueError):
    """Bad experiment configuration (unknown method/system, empty start list, ...)."""


@dataclass(frozen=True)
class SimulationConfig:
    """What to run.

    Attributes
    ----------
    systems : tuple of int
        Benchmark systems (1-3).
    methods : tuple of str
        Keys of :data:`METHODS`.
    starts_per_side : int or None
        Use only the first ``n`` inside and first ``n`` outside starts of each system
        (None: all three of each, the protocol).
    k_max, theta, random_state : as TrajectoryModel (protocol: 15, "auto", 0).
    dmp_n_weights : int
        Forcing-term weights per dimension of the DMP (protocol: 20).
    dmp_teacher : str
        "nearest" (protocol) or "mean".
    """

    systems: tuple[int, ...] = (1, 2, 3)
    methods: tuple[str, ...] = tuple(METHODS)
    starts_per_side: int | None = None
    k_max: int = 15
    theta: float | str = "auto"
    random_state: int = 0
    dmp_n_weights: int = 20
    dmp_teacher: str = "nearest"

    def validate(self) -> "SimulationConfig":
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ExperimentError(
                f"unknown or no methods {unknown or list(self.methods)}; choose from "
                f"{', '.join(METHODS)}"
            )
        if not self.systems:
            raise ExperimentError("no systems given; choose from 1, 2, 3")
        for s in self.systems:
            S.get_system(s)  # raises BenchmarkSystemError (a ValueError) naming the choices
        if self.starts_per_side is not None and not (1 <= int(self.starts_per_side) <= 3):
            raise ExperimentError(
                f"starts_per_side must be 1, 2 or 3 (or None for all), got {self.starts_per_side!r}"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        return {
            "systems": [int(s) for s in self.systems],
            "methods": list(self.methods),
            "starts_per_side": self.starts_per_side,
            "k_max": int(self.k_max),
            "theta": self.theta,
            "random_state": int(self.random_state),
            "dmp_n_weights": int(self.dmp_n_weights),
            "dmp_teacher": self.dmp_teacher,
        }


# ----------------------------------------------------------------------------- helpers


def mean_ci95(values: Sequence[float]) -> dict[str, Any]:
    """Mean and its 95 % confidence interval with the t-distribution.

    Parameters
    ----------
    values : sequence of float, length n

    Returns
    -------
    dict
        ``{"n", "mean", "std", "ci95": [lo, hi] or None (n < 2)}``.
    """
    v = np.asarray(values, dtype=float)
    n = int(v.size)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None}
    mean = float(v.mean())
    if n < 2:
        return {"n": n, "mean": mean, "std": None, "ci95": None}
    sd = float(v.std(ddof=1))
    from scipy import stats  # here, not at import: `gmmkvs --help` loads this module

    half = float(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n))
    return {"n": n, "mean": mean, "std": sd, "ci95": [mean - half, mean + half]}


def strip_wall_times(results: dict) -> dict:
    """Copy of ``results`` without its ``"wall_time_s"`` key (for determinism checks)."""
    return {k: v for k, v in results.items() if k != "wall_time_s"}


def _hold_to_length(Y: np.ndarray, n: int) -> np.ndarray:
    """Pad a rollout that stopped early by holding its last point (the arm stands there)."""
    Y = np.asarray(Y, dtype=float)
    if Y.shape[0] >= n:
        return Y[:n]
    return np.vstack([Y, np.repeat(Y[-1:], n - Y.shape[0], axis=0)])


def _score(y_true: np.ndarray, y_gen: np.ndarray | None) -> dict[str, Any]:
    """Errors of one generated trajectory; all None (and diverged=True) if it blew up."""
    from gmmkvs_ros.experiments.metrics import evaluate

    if y_gen is None or not np.all(np.isfinite(y_gen)):
        return {"mae": None, "rmse": None, "overall": None, "final_distance_to_origin": None,
                "n_points": int(y_true.shape[0]), "diverged": True}
    m = evaluate(y_true, y_gen, target=np.zeros(y_true.shape[1]))
    return {
        "mae": m["mae"],
        "rmse": m["rmse"],
        "overall": m["overall"],
        "final_distance_to_origin": m["final_distance"],
        "n_points": int(y_true.shape[0]),
        "diverged": False,
    }


def _selection_dict(sel: Any) -> dict[str, Any] | None:
    if sel is None:
        return None
    d = sel.to_dict() if hasattr(sel, "to_dict") else dict(sel)
    d.pop("centers", None)  # large and not needed to read the curves
    return d


# ----------------------------------------------------------------------------- the run


def _fit_gmm(args: dict[str, Any], cfg: SimulationConfig, system_name: str, times, positions):
    from gmmkvs_ros.learning.model import TrajectoryModel

    nc = args["n_components"]
    if nc == "paper":
        nc = PAPER_K_KVS[system_name]
    extra = {"rule": args["rule"]} if "rule" in args else {}
    model = TrajectoryModel(
        n_components=nc,
        k_max=cfg.k_max,
        theta=cfg.theta,
        mode=args.get("mode", "state"),
        stabilize=args["stabilize"],
        random_state=cfg.random_state,
        **extra,
    )
    return model.fit(positions, times)


def run_simulation(
    config: SimulationConfig | None = None,
    progress: Callable[[str], None] | None = None,
    keep_trajectories: bool = True,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run the experiment.

    Parameters
    ----------
    config : SimulationConfig, optional
        Default: the full protocol (3 systems, 18 starts, all methods).
    progress : callable, optional
        Called with one line of text per step.
    keep_trajectories : bool
        Also return every true and generated trajectory (for figures / npz).

    Returns
    -------
    results : dict
        JSON-serialisable (see module docstring and docs/reproduction.md).
    trajectories : dict of str -> ndarray
        ``"<system>/demo<i>"`` (n, 2) learned points, ``"<system>/start<no>/<method>"``
        (N, 2) and ``".../true"``; empty when ``keep_trajectories`` is False.
    """
    cfg = (config or SimulationConfig()).validate()
    # One BLAS/OpenMP thread: on a shared 2-core machine spinning worker threads cost
    # more than they give, and single-threaded reductions keep runs bit-identical.
    from threadpoolctl import threadpool_limits  # a scikit-learn dependency

    with threadpool_limits(limits=1):
        return _run(cfg, progress, keep_trajectories)


def _fit_method(name: str, cfg: SimulationConfig, sysm: Any, times, positions,
                say: Callable[[str], None]) -> tuple[Any, dict[str, Any]]:
    """One method fitted to one system's demonstrations: (model, what results.json says)."""
    if METHODS[name] is None:
        model = DMPBaseline(n_weights_per_dim=cfg.dmp_n_weights, teacher=cfg.dmp_teacher
                            ).fit(times, positions)
        say(f"[{sysm.name}] {name}: {len(positions)} DMPs learned (teacher={cfg.dmp_teacher})")
        return model, {"kind": "dmp", "library": "movement_primitives.dmp.DMP",
                       "n_weights_per_dim": cfg.dmp_n_weights, "teacher": cfg.dmp_teacher,
                       "start_velocity": "teacher", "k": None}
    m = _fit_gmm(METHODS[name], cfg, sysm.name, times, positions)
    say(f"[{sysm.name}] {name}: k = {int(m.n_components_)}")
    return m, {
        "kind": "gmm",
        "n_components": METHODS[name]["n_components"],
        "stabilize": METHODS[name]["stabilize"],
        "rule": METHODS[name].get("rule", "default"),
        "post_hoc": name not in PROTOCOL_METHODS,
        "k": int(m.n_components_),
        "selection": _selection_dict(getattr(m, "selection_", None)),
        "target": [float(v) for v in np.asarray(m.target_).reshape(-1)],
    }


def _generate(name: str, model: Any, x0: np.ndarray, sysm: Any,
              n_pts: int) -> tuple[np.ndarray | None, dict[str, Any]]:
    """One method's reproduction from ``x0``, n_pts rows (None if it diverged), and notes."""
    if METHODS[name] is None:
        y = model.rollout(x0, sysm.dt, n_pts - 1, goal=np.zeros(2))
        return y, {"teacher_demo": model.teacher_index(x0)}
    if METHODS[name].get("mode") == "phase":
        raw = model.generate(x0, sysm.dt)  # exactly to the learned target
        return _hold_to_length(raw, n_pts), {"rollout_rows": int(raw.shape[0])}
    try:
        # tol=0: run every step, so the rollout has the true time stamps
        raw = model.rollout(x0, sysm.dt, n_steps=n_pts - 1, tol=0.0)
    except ValueError as err:  # ModelInputError: the rollout diverged
        return None, {"rollout_error": str(err)}
    return _hold_to_length(raw, n_pts), {"rollout_rows": int(np.asarray(raw).shape[0])}


def _test_starts(sysm: Any, cfg: SimulationConfig) -> list[dict[str, Any]]:
    starts_all = S.test_starts(sysm)
    if cfg.starts_per_side is None:
        return starts_all
    n = int(cfg.starts_per_side)
    return ([s for s in starts_all if s["where"] == "inside"][:n]
            + [s for s in starts_all if s["where"] == "outside"][:n])


def _run_start(st: dict[str, Any], sysm: Any, cfg: SimulationConfig, models: dict[str, Any],
               w: dict[str, float], trajs: dict[str, np.ndarray] | None) -> dict[str, Any]:
    """Every method from one test start, scored against the true system's trajectory."""
    x0, t_eval = st["start"], sysm.sample_times
    t0 = time.perf_counter()
    y_true = S.simulate(sysm, x0, t_eval)
    w[f"truth/{st['number']}"] = time.perf_counter() - t0
    if trajs is not None:
        trajs[f"{sysm.name}/start{st['number']}/true"] = y_true
    errors: dict[str, Any] = {}
    for name in cfg.methods:
        t0 = time.perf_counter()
        y, extra = _generate(name, models[name], x0, sysm, t_eval.size)
        w[f"generate/{st['number']}/{name}"] = time.perf_counter() - t0
        errors[name] = {**_score(y_true, y), **extra}
        if trajs is not None and y is not None:
            trajs[f"{sysm.name}/start{st['number']}/{name}"] = y
    return {"number": int(st["number"]), "system": sysm.name, "where": st["where"],
            "start": [float(v) for v in x0], "errors": errors}


def _run_system(key: Any, cfg: SimulationConfig, say: Callable[[str], None],
                trajs: dict[str, np.ndarray] | None) -> tuple[dict[str, Any], dict[str, float]]:
    """One system: demonstrations, every method fitted and run from every test start."""
    sysm = S.get_system(key)
    w: dict[str, float] = {}
    t0 = time.perf_counter()
    times, positions = S.demonstrations(sysm)
    lo, hi = S.collection_box(sysm)
    w["demonstrations"] = time.perf_counter() - t0
    if trajs is not None:
        for i, p in enumerate(positions):
            trajs[f"{sysm.name}/demo{i}"] = p
    say(f"[{sysm.name}] {len(positions)} demonstrations, "
        f"{sum(len(p) for p in positions)} points learned from")
    models: dict[str, Any] = {}
    method_info: dict[str, Any] = {}
    for name in cfg.methods:
        t0 = time.perf_counter()
        models[name], method_info[name] = _fit_method(name, cfg, sysm, times, positions, say)
        w[f"fit/{name}"] = time.perf_counter() - t0
    start_rows = []
    for st in _test_starts(sysm, cfg):
        row = _run_start(st, sysm, cfg, models, w, trajs)
        start_rows.append(row)
        errors = row["errors"]
        say(f"[{sysm.name}] start {st['number']:2d} ({st['where']}): " + ", ".join(
            f"{name} {errors[name]['overall']:.4f}" if errors[name]["overall"] is not None
            else f"{name} nan" for name in cfg.methods))
    return {
        "system": sysm.to_dict(),
        "collection_box": {"lo": lo.tolist(), "hi": hi.tolist()},
        "n_demonstrations": len(positions),
        "n_learned_points": int(sum(len(p) for p in positions)),
        "methods": method_info,
        "paper_k_kvs": PAPER_K_KVS[sysm.name],
        "starts": start_rows,
        "summary": _summarise(start_rows, cfg.methods),
    }, w


def _run(
    cfg: SimulationConfig,
    progress: Callable[[str], None] | None,
    keep_trajectories: bool,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    say = progress or (lambda msg: None)
    t_all = time.perf_counter()
    wall: dict[str, Any] = {}
    trajs: dict[str, np.ndarray] = {}
    sys_out: dict[str, Any] = {}
    for key in cfg.systems:
        out, w = _run_system(key, cfg, say, trajs if keep_trajectories else None)
        name = out["system"]["name"]
        sys_out[name] = out
        wall[name] = w
    per_start_rows = [row for so in sys_out.values() for row in so["starts"]]
    summary = _summarise(per_start_rows, cfg.methods)
    results: dict[str, Any] = {
        "format": RESULTS_FORMAT,
        "protocol": "docs/reproduction.md",
        "config": cfg.to_dict(),
        "systems": sys_out,
        "summary": summary,
        "relative_improvement": _improvements(summary),
        "paper": {
            "table1": PAPER_TABLE1,
            "ci95": {m: {k: list(v) for k, v in d.items()} for m, d in PAPER_CI95.items()},
            "k_kvs": PAPER_K_KVS,
        },
        "claims": _claims(summary),
    }
    wall["total"] = time.perf_counter() - t_all
    results["wall_time_s"] = wall
    return results, trajs


def _summarise(rows: list[dict[str, Any]], methods: Iterable[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in methods:
        entry: dict[str, Any] = {}
        for subset in ("all", "inside", "outside"):
            sel = [r for r in rows if subset == "all" or r["where"] == subset]
            vals = {
                k: [r["errors"][name][k] for r in sel]
                for k in ("mae", "rmse", "final_distance_to_origin")
            }
            if any(v is None for vs in vals.values() for v in vs):
                # a diverged rollout: report it instead of averaging a NaN away
                entry[subset] = {"n_starts": len(sel), "diverged": True}
                continue
            mae = mean_ci95(vals["mae"])
            rmse = mean_ci95(vals["rmse"])
            entry[subset] = {
                "n_starts": len(sel),
                "mae_mean": mae["mean"],
                "mae_ci95": mae["ci95"],
                "rmse_mean": rmse["mean"],
                "rmse_ci95": rmse["ci95"],
                "overall": None if mae["mean"] is None else (mae["mean"] + rmse["mean"]) / 2.0,
                "final_distance_mean": mean_ci95(vals["final_distance_to_origin"])["mean"],
                "final_distance_max": max(vals["final_distance_to_origin"], default=None),
            }
        out[name] = entry
    return out


def _rel(a: float | None, b: float | None) -> float | None:
    """Relative reduction of b with respect to a: (a - b) / a."""
    if a is None or b is None or a == 0:
        return None
    return (a - b) / a


def _improvements(summary: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    base = summary.get("GMM-KVS", {}).get("all", {})
    for ref in ("GMM", "DMP", "GMM-BIC", "GMM-KVS-unstab", "GMM-KVS-slope", "GMM-paper-k"):
        other = summary.get(ref, {}).get("all", {})
        if not other or not base:
            continue
        out[f"GMM-KVS_vs_{ref}"] = {
            k: _rel(other.get(f"{k}_mean" if k != "overall" else k),
                    base.get(f"{k}_mean" if k != "overall" else k))
            for k in ("mae", "rmse", "overall")
        }
    return out


def _claims(summary: dict[str, Any]) -> dict[str, Any]:
    imp = _improvements(summary)
    kvs_gmm = imp.get("GMM-KVS_vs_GMM", {}).get("overall")
    kvs_dmp = imp.get("GMM-KVS_vs_DMP", {}).get("overall")
    return {
        "kvs_at_least_15pct_below_gmm": None if kvs_gmm is None else bool(kvs_gmm >= 0.15),
        "kvs_below_dmp": None if kvs_dmp is None else bool(kvs_dmp > 0.0),
    }


def seed_study(
    config: SimulationConfig,
    seeds: Sequence[int],
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Rerun the experiment with other seeds of k-means / EM (robustness, not tuning).

    Parameters
    ----------
    config : SimulationConfig
        Everything but ``random_state`` is kept.
    seeds : sequence of int

    Returns
    -------
    dict
        ``{"seeds": [...], "runs": [{"random_state", "k": {method: {system: k}},
        "overall": {method: value or None}, "improvement_kvs_vs_gmm": ...}],
        "improvement_kvs_vs_gmm": {"min", "max", "mean"}, "wall_time_s": float}``
    """
    from dataclasses import replace

    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    runs = []
    for seed in seeds:
        res, _ = run_simulation(replace(config, random_state=int(seed)), keep_trajectories=False)
        k = {m: {n: so["methods"][m]["k"] for n, so in res["systems"].items()}
             for m in config.methods if METHODS[m] is not None}
        overall = {m: res["summary"][m]["all"].get("overall") for m in config.methods}
        imp = res["relative_improvement"].get("GMM-KVS_vs_GMM", {}).get("overall")
        runs.append({"random_state": int(seed), "k": k, "overall": overall,
                     "improvement_kvs_vs_gmm": imp})
        say(f"seed {seed}: " + ", ".join(
            f"{m} {v:.4f}" if v is not None else f"{m} diverged" for m, v in overall.items()))
    imps = [r["improvement_kvs_vs_gmm"] for r in runs if r["improvement_kvs_vs_gmm"] is not None]
    return {
        "seeds": [int(s) for s in seeds],
        "runs": runs,
        "improvement_kvs_vs_gmm": None if not imps else
        {"min": min(imps), "max": max(imps), "mean": float(np.mean(imps))},
        "wall_time_s": time.perf_counter() - t0,
    }
