"""PNG figures of the simulation experiment in the spirit of the paper's Figs 4-10.

All figures are drawn with matplotlib's Agg backend (no display needed) from
``results`` and ``trajectories`` as returned by
:func:`gmmkvs_ros.experiments.simulation.run_simulation`, and written atomically.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.data.fileio import atomic_write_bytes

__all__ = ["make_all"]

_COLORS = {
    "true": "black",
    "DMP": "tab:green",
    "GMM": "tab:blue",
    "GMM-KVS": "tab:red",
    "GMM-BIC": "tab:purple",
    "GMM-KVS-unstab": "tab:orange",
}
_STYLES = {"GMM-BIC": ":", "GMM-KVS-unstab": "-."}


def _plotted_methods(results: dict[str, Any]) -> list[str]:
    """The protocol's methods (post-hoc analysis variants stay in the tables only)."""
    from gmmkvs_ros.experiments.simulation import PROTOCOL_METHODS

    chosen = [m for m in results["config"]["methods"] if m in PROTOCOL_METHODS]
    return chosen or list(results["config"]["methods"])


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    return atomic_write_bytes(path, buf.getvalue(), fsync=False)


def _window(ax, so: dict[str, Any]) -> None:
    x0, x1, y0, y1 = so["system"]["window"]
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("$x_1$")
    ax.set_ylabel("$x_2$")
    ax.set_aspect("equal", adjustable="box")
    ax.plot([0], [0], marker="*", color="k", markersize=10, linestyle="none")


def _fig_demos(plt, results, trajs, out: Path) -> Path:
    systems = list(results["systems"])
    fig, axes = plt.subplots(1, len(systems), figsize=(4.6 * len(systems), 4.4), squeeze=False,
                             layout="constrained")
    for ax, name in zip(axes[0], systems):
        so = results["systems"][name]
        i = 0
        while f"{name}/demo{i}" in trajs:
            p = trajs[f"{name}/demo{i}"]
            ax.plot(p[:, 0], p[:, 1], color="0.6", linewidth=0.8)
            ax.plot(p[:, 0], p[:, 1], ".", color="tab:blue", markersize=2.5)
            i += 1
        lo, hi = so["collection_box"]["lo"], so["collection_box"]["hi"]
        ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], fill=False,
                                   linestyle="--", edgecolor="tab:gray"))
        for r in so["starts"]:
            mk = "o" if r["where"] == "inside" else "s"
            ax.plot(*r["start"], marker=mk, color="k", mfc="none", linestyle="none")
            ax.annotate(str(r["number"]), r["start"], textcoords="offset points", xytext=(4, 4),
                        fontsize=8)
        _window(ax, so)
        ax.set_title(f"{name}: {so['n_demonstrations']} demonstrations "
                     f"({so['n_learned_points']} points)", fontsize=9)
    fig.suptitle("Fig 4: demonstrations (dots: learned points; dashed: collection region; "
                 "o/s: test starts inside/outside)", fontsize=9)
    return _save(fig, out / "fig4_demonstrations.png")


def _fig_curve(plt, results, out: Path, method: str, key: str, fname: str, title: str) -> Path | None:
    systems = [n for n in results["systems"]
               if (results["systems"][n]["methods"].get(method) or {}).get("selection")]
    if not systems:
        return None
    fig, axes = plt.subplots(1, len(systems), figsize=(4.4 * len(systems), 3.4), squeeze=False,
                             layout="constrained")
    for ax, name in zip(axes[0], systems):
        sel = results["systems"][name]["methods"][method]["selection"]
        ks = np.asarray(sel["ks"])
        y = np.asarray([np.nan if v is None else v for v in sel[key]], dtype=float)
        ax.plot(ks, y, "o-", color="tab:blue", markersize=4)
        k = sel["k"]
        ax.plot([k], [y[list(ks).index(k)]], "o", color="red", markersize=8)
        ax.annotate(f"k = {k}", (k, y[list(ks).index(k)]), textcoords="offset points",
                    xytext=(6, 6), color="red")
        ax.set_xlabel("k")
        ax.set_ylabel("log $S_{MP}$" if key == "log_scores" else "SSE (standardised data)")
        extra = f", theta = {sel['theta']:.3g}, rule = {sel['rule']}" if sel.get("theta") else ""
        ax.set_title(f"{name}{extra}", fontsize=9)
        ax.set_xticks(ks)
    fig.suptitle(title, fontsize=9)
    return _save(fig, out / fname)


def _fig_traj(plt, results, trajs, out: Path, name: str, fig_no: int) -> Path:
    so = results["systems"][name]
    methods = _plotted_methods(results)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), squeeze=False,
                             layout="constrained")
    for ax, where in zip(axes[0], ("inside", "outside")):
        for i in range(so["n_demonstrations"]):
            p = trajs.get(f"{name}/demo{i}")
            if p is not None:
                ax.plot(p[:, 0], p[:, 1], color="0.85", linewidth=0.8, zorder=0)
        for r in [r for r in so["starts"] if r["where"] == where]:
            base = f"{name}/start{r['number']}"
            for m in ["true", *methods]:
                y = trajs.get(f"{base}/{m}")
                if y is None:
                    continue
                ax.plot(y[:, 0], y[:, 1], color=_COLORS.get(m, "k"),
                        linestyle=_STYLES.get(m, "--" if m == "true" else "-"),
                        linewidth=1.6 if m == "true" else 1.1,
                        label=m if r is [q for q in so["starts"] if q["where"] == where][0] else None)
            ax.plot(*r["start"], "ko", mfc="none")
            ax.annotate(str(r["number"]), r["start"], textcoords="offset points", xytext=(4, 4),
                        fontsize=8)
        _window(ax, so)
        ax.set_title(f"starts {where} the collection region", fontsize=9)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Fig {fig_no}: trajectory comparison, {name} (black dashed: true flow)",
                 fontsize=9)
    return _save(fig, out / f"fig{fig_no}_{name}_trajectories.png")


def _fig_errors(plt, results, out: Path) -> Path:
    rows = [r for so in results["systems"].values() for r in so["starts"]]
    methods = _plotted_methods(results)
    fig, axes = plt.subplots(2, 1, figsize=(max(6, 0.6 * len(rows) + 2), 6.4), squeeze=False,
                             layout="constrained")
    x = np.arange(len(rows))
    width = 0.8 / max(1, len(methods))
    for ax, key, label in zip(axes[:, 0], ("mae", "rmse"), ("MAE", "RMSE")):
        for j, m in enumerate(methods):
            vals = [np.nan if r["errors"][m][key] is None else r["errors"][m][key] for r in rows]
            ax.bar(x + (j - (len(methods) - 1) / 2) * width, vals, width,
                   color=_COLORS.get(m, None), label=m)
        ax.set_xticks(x)
        ax.set_xticklabels([str(r["number"]) for r in rows])
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.legend(fontsize=7, ncol=len(methods))
    axes[-1, 0].set_xlabel("test start (1-6: system 1, 7-12: system 2, 13-18: system 3; "
                           "first three of each inside)")
    fig.suptitle("Fig 10: error per test start (log scale)", fontsize=9)
    return _save(fig, out / "fig10_errors.png")


def make_all(results: dict[str, Any], trajectories: dict[str, np.ndarray], out_dir) -> list[Path]:
    """Draw every figure into ``out_dir``; returns the paths written."""
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [_fig_demos(plt, results, trajectories, out)]
    for args in (("GMM", "sse_total", "fig5_sse_elbow.png",
                  "Fig 5: total SSE vs k (elbow method, red: chosen k)"),
                 ("GMM-KVS", "log_scores", "fig6_smp_kvs.png",
                  "Fig 6: log S_MP vs k (k-value selection, red: chosen k)")):
        p = _fig_curve(plt, results, out, *args)
        if p is not None:
            paths.append(p)
    for name in results["systems"]:
        fig_no = 6 + int(results["systems"][name]["system"]["number"])
        paths.append(_fig_traj(plt, results, trajectories, out, name, fig_no))
    paths.append(_fig_errors(plt, results, out))
    plt.close("all")
    return paths
