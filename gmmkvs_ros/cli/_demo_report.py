"""What ``gmmkvs demo`` reports: path errors, the printed table, the trial plot, results.json.

ROS-free: the demo's graph side (gmmkvs_ros/cli/demo.py) hands over plain numbers and
arrays.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np


def resample_by_arc_length(points: np.ndarray, n: int = 200) -> np.ndarray:
    """Resample a path (m, 3) at ``n`` points equally spaced along its length.

    Generated and demonstrated motions have different speed profiles, so they are
    compared as paths: point i of each is at the same fraction of its own length.
    """
    from gmmkvs_ros.experiments.metrics import resample_arc_length

    return resample_arc_length(points, n)


def compare_paths(reference: np.ndarray, executed: np.ndarray, target: np.ndarray,
                  n: int = 200) -> dict[str, float]:
    """MAE / RMSE / overall (mm) between two tool paths resampled by arc length, and the
    distance (mm) of the executed end point to ``target``."""
    from gmmkvs_ros.experiments.metrics import evaluate

    ref = resample_by_arc_length(reference, n)
    exe = resample_by_arc_length(executed, n)
    scores = evaluate(ref, exe, target=np.asarray(target, float))
    return {key: float(value) * 1000.0 for key, value in scores.items()}


def fmt(value: Any) -> str:
    """A number with 4 significant digits, anything else as text."""
    return f"{value:.4g}" if isinstance(value, (int, float)) else str(value)


def print_table(k: Any, summary: dict, trials: list[dict]) -> None:
    """Print the per-trial errors (mm), durations and their mean (``trials`` as in results.json)."""
    print()
    print(f"k = {k} (method {summary.get('method')}, theta {fmt(summary.get('theta'))}), "
          f"trained on {summary.get('n_demos')} demonstrations / {summary.get('n_points')} points")
    print(f"{'held-out':<10} {'MAE mm':>8} {'RMSE mm':>8} {'overall':>8} {'floor':>7} "
          f"{'fade fl.':>8} {'lift mm':>8} {'final mm':>9} {'pred. mm':>9} {'dur. s':>7} {'points':>7}")

    def num(v: Any, w: int, nd: int) -> str:
        return f"{v:{w}.{nd}f}" if isinstance(v, (int, float)) else "n/a".rjust(w)

    for t in trials:
        pred = t["predicted_final_distance_mm"]
        print(f"{t['held_out']:<10} {t['mae_mm']:8.2f} {t['rmse_mm']:8.2f} {t['overall_mm']:8.2f} "
              f"{num(t.get('floor_shift_mm'), 7, 2)} {num(t.get('floor_fade_mm'), 8, 2)} "
              f"{num(t.get('lift_error_mm'), 8, 2)} {t['final_distance_to_target_mm']:9.3f} "
              f"{num(pred, 9, 3)} {float(t['duration_s'] or float('nan')):7.2f} {t['points']!s:>7}")
    if trials:
        keys = ("mae_mm", "rmse_mm", "overall_mm", "floor_shift_mm", "floor_fade_mm",
                "lift_error_mm", "final_distance_to_target_mm")
        mean = {key: (float(np.mean([t[key] for t in trials]))
                      if all(isinstance(t.get(key), (int, float)) for t in trials) else None)
                for key in keys}
        print(f"{'mean':<10} {mean['mae_mm']:8.2f} {mean['rmse_mm']:8.2f} {mean['overall_mm']:8.2f} "
              f"{num(mean['floor_shift_mm'], 7, 2)} {num(mean['floor_fade_mm'], 8, 2)} "
              f"{num(mean['lift_error_mm'], 8, 2)} {mean['final_distance_to_target_mm']:9.3f}")
    print("(errors: executed tool path vs the held-out demonstration, both resampled by arc "
          "length; floor: the nearest training demonstration moved to the held-out start, "
          "translated / its offset faded out along its length; lift: peak-height error; "
          "final: executed end point to the model's target)")
    print(flush=True)


def plot_trials(path: Path, trials: list[dict], recorded: list[dict], held: list[int],
                target: np.ndarray) -> str | None:
    """Top and side view of the executed vs demonstrated held-out paths; the PNG path, or
    None without matplotlib. Written atomically."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for t, color in zip(trials, ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")):
        d = np.asarray(t["demo_xyz"])
        e = np.asarray(t["executed_xyz"])
        for ax, (a, b) in zip(axes, ((0, 1), (0, 2))):
            ax.plot(d[:, a], d[:, b], "--", color=color, lw=1, label=f"{t['held_out']} demonstrated")
            ax.plot(e[:, a], e[:, b], "-", color=color, lw=2, label=f"{t['held_out']} generated")
    for ax, (a, b), lab in zip(axes, ((0, 1), (0, 2)), (("x", "y"), ("x", "z"))):
        ax.plot(target[a], target[b], "k*", ms=12, label="target")
        ax.set_xlabel(f"{lab[0]} [m]")
        ax.set_ylabel(f"{lab[1]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_title("top view")
    axes[1].set_title("side view")
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle("held-out starts: executed GMM-KVS trajectories (solid) vs demonstrations (dashed)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return str(path)


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as JSON atomically (numpy values as numbers, NaN / inf as null, paths
    and anything else as text: :func:`~gmmkvs_ros.data.fileio.jsonable`)."""
    from gmmkvs_ros.data.fileio import atomic_write_text, jsonable

    atomic_write_text(path, json.dumps(jsonable(data), indent=2, allow_nan=False), fsync=False)
