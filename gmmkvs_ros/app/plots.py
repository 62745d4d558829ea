"""Plots shared by the CLI, the nodes and the experiments (matplotlib, Agg, reproducible PNGs).

Every figure is written atomically and without a software/time stamp, so the same data
give the same bytes.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gmmkvs_ros.data.fileio import atomic_write_bytes


def pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """PNG written atomically, without a software/time stamp (reproducible bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    return atomic_write_bytes(path, buf.getvalue(), fsync=False)


def plot_selection(selection: Any, path: Path, title: str | None = None) -> Path:
    """The k-selection curve(s) with the chosen k marked."""
    plt = pyplot()
    ks = np.asarray(selection.ks)
    fig, ax = plt.subplots(figsize=(6, 4))
    if selection.method == "kvs":
        y = np.asarray(selection.log_scores) if selection.log_scores is not None else np.asarray(selection.scores)
        label = "log S_MP (KVS criterion)"
    elif selection.method == "elbow":
        y, label = np.asarray(selection.sse_total), "total SSE (elbow)"
    else:
        y, label = np.asarray(selection.scores), "BIC"
    ax.plot(ks, y, "o-", color="tab:blue", label=label)
    i = int(np.nonzero(ks == selection.k)[0][0])
    ax.plot([selection.k], [y[i]], "o", color="red", ms=10, label=f"chosen k = {selection.k}")
    ax.set_xlabel("k (number of Gaussian components)")
    ax.set_ylabel(label)
    ax.set_xticks(ks)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or f"k selection ({selection.method}): k = {selection.k}")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_paths_3d(path: Path, demos: Sequence[np.ndarray], generated: dict[str, Sequence[np.ndarray]],
                  title: str, unit: str = "mm", target: np.ndarray | None = None,
                  axis_labels: tuple[str, str, str] = ("x", "y", "z")) -> Path:
    """Demonstrated paths (grey) and generated ones (coloured), 3-D."""
    plt = pyplot()
    colors = {"GMM-KVS": "tab:red", "GMM": "tab:blue", "DMP": "tab:green", "model": "tab:red"}
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    for i, p in enumerate(demos):
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="0.55", lw=1.0,
                label="demonstrated" if i == 0 else None)
        ax.scatter(*p[0], color="0.3", s=12)
    for name, paths in generated.items():
        for i, p in enumerate(paths):
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color=colors.get(name, None), lw=1.6,
                    ls="--" if name == "DMP" else "-", label=name if i == 0 else None)
    if target is not None:
        ax.scatter(*target, color="k", marker="*", s=90, label="target")
    ax.set_xlabel(f"{axis_labels[0]} [{unit}]")
    ax.set_ylabel(f"{axis_labels[1]} [{unit}]")
    ax.set_zlabel(f"{axis_labels[2]} [{unit}]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def plot_training(skill: Any, demos: Sequence[Any], folder: Path) -> list[Path]:
    """The plots of one training: the k-selection curve and the model's reproductions.

    Parameters
    ----------
    skill : MotionSkill
        Fitted.
    demos : sequence of Demonstration
        The preprocessed training demonstrations, positions (n_i, 6) rad.
    folder : Path
        Output folder (created).

    Returns
    -------
    list of Path
        ``k_selection.png`` (when k was selected) and ``reproductions_3d.png``: the
        demonstrations and a rollout from each one's start in model space, drawn as the
        skill's space says (``plot_scale``, ``plot_unit``, ``plot_axes`` of
        :mod:`gmmkvs_ros.robot.spaces`: tool paths in mm, or the first three joints in rad).
    """
    model, space = skill.model_, skill.space_
    out = []
    if model.selection_ is not None:
        out.append(plot_selection(model.selection_, folder / "k_selection.png"))
    paths = [np.asarray(space.to_model(d.positions)) for d in demos]
    scale = space.plot_scale
    # every mode rolls out to the goal from the demonstration's first point
    repro = [model.generate(p[0], dt=0.01, max_duration=60.0)[:, :3] * scale for p in paths]
    out.append(plot_paths_3d(
        folder / "reproductions_3d.png", [p[:, :3] * scale for p in paths], {"model": repro},
        f"demonstrations and reproductions from their starts (k = {model.n_components_})",
        unit=space.plot_unit, target=np.asarray(model.target_[:3]) * scale,
        axis_labels=space.plot_axes))
    return out
