"""The training pipeline: demonstration bags -> fitted :class:`MotionSkill` + a report.

One implementation for ``gmmkvs train`` and the learner node's ``~/train``: the same read
path (:func:`gmmkvs_ros.data.demos.load_training_set`, so the same bags are skipped), the
same model, the same plots (:func:`gmmkvs_ros.app.plots.plot_training`) and the same
report (:class:`TrainingReport`, rendered as the CLI's text, as JSON, or as the learner's
one-line answer). What differs stays in the adapters: the CLI's exit codes and option
names, the node's parameters and its ``~/model`` announcement.

:func:`install_model` writes a skill atomically and checks it reads back, so a failed
step never replaces a good model; :func:`train_and_install` is both steps in one call,
picklable, for the learner's worker process (:mod:`gmmkvs_ros.app.worker`).
"""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from gmmkvs_ros.data.fileio import atomic_path, jsonable
from gmmkvs_ros.errors import AppError, StorageError

__all__ = ["TrainingConfig", "TrainingError", "TrainingReport", "import_stack", "install_model",
           "train_and_install", "train_skill"]


class TrainingError(AppError, ValueError):
    """Training failed for a reason the user can act on (bad or missing demonstrations...)."""


@dataclass(frozen=True)
class TrainingConfig:
    """What to train from and how.

    Attributes
    ----------
    sources : tuple of str
        Bags (rosbag2 folders, .mcap/.db3/.bag files) and folders searched for bags. A bag
        found in a folder that cannot be used is skipped (and reported); a bag named
        itself must be usable. ``~`` is expanded.
    space : {"cartesian", "joint"}
        Learning space of the skill.
    n_components : "kvs", "elbow", "bic" or int
        How k is chosen, or k itself.
    k_max : int
        Largest k the selection tries.
    theta : "auto" or float
        θ of the KVS criterion S_MP.
    mode : {"phase", "state"}
        Phase-conditioned GMR (default) or the paper's dynamical system.
    stabilize : bool
        State mode: enforce convergence to the target.
    random_state : int
        Seed of k-means / EM.
    reg_covar : float or None
        Added to the covariance diagonals in EM; None keeps TrajectoryModel's default.
    tool_offset : tuple of 3 float
        Tool point in the flange frame, metres.
    topic : str
        sensor_msgs/JointState topic inside the bags.
    use_header_stamp : bool
        Time samples by header.stamp (else by bag receive time).
    motion_threshold : float
        rad; idle start/end samples closer than this to the end poses are trimmed.
    rate : float or None
        Hz of the common resampling grid; None keeps the recorded samples.
    smoothing_window : float or None
        Seconds of Savitzky-Golay smoothing; None for none.
    min_demos : int
        Fewer usable demonstrations than this fail the training.
    plot_dir : str or None
        Folder of the PNG plots; None writes none.
    """

    sources: tuple[str, ...]
    space: str = "cartesian"
    n_components: str | int = "kvs"
    k_max: int = 15
    theta: str | float = "auto"
    mode: str = "phase"
    stabilize: bool = True
    random_state: int = 0
    reg_covar: float | None = None
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    topic: str = "/joint_states"
    use_header_stamp: bool = True
    motion_threshold: float = 0.01
    rate: float | None = 100.0
    smoothing_window: float | None = None
    min_demos: int = 1
    plot_dir: str | None = None

    @property
    def paths(self) -> list[str]:
        return [os.path.expanduser(p) for p in self.sources if str(p).strip()]

    @property
    def k_method(self) -> str:
        return self.n_components if isinstance(self.n_components, str) else "fixed"


@dataclass
class TrainingReport:
    """What one training read, chose and wrote (JSON-serialisable via :meth:`to_dict`).

    Attributes
    ----------
    space, mode : str
    k : int
        Chosen number of components.
    method : {"kvs", "elbow", "bic", "fixed"}
    theta : float or None
        θ the KVS criterion used (None for other methods).
    curve : dict or None
        ``ks``, ``scores`` (the criterion: log S_MP, total SSE or BIC), ``score`` (its
        name) and ``sse_total`` per k tried; None for a fixed k.
    target : list of float
        The learned goal in the learning space (m or rad).
    converged : bool
        EM converged.
    n_demos, n_points : int
        Demonstrations and samples trained on.
    sources : list of str
        The bag of each demonstration.
    skipped : list of dict
        ``{"path", "reason"}`` per bag left out.
    warnings : list of str
        Partly read bags and the like (one line each).
    preprocessing : list of dict
        Per demonstration: source, input/output samples, trim.
    repaired_samples : int
        Non-finite joint states interpolated by preprocessing.
    timings : dict of str to float
        Seconds per step (read, fit, plots; the adapters add save).
    plots : list of str
        PNG files written.
    plot_error : str or None
        Why the plots failed (the model is still good).
    model_path : str or None
        Where the adapter installed the model.
    """

    space: str
    mode: str
    k: int
    method: str
    theta: float | None
    curve: dict[str, Any] | None
    target: list[float]
    converged: bool
    n_demos: int
    n_points: int
    sources: list[str] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    preprocessing: list[dict[str, Any]] = field(default_factory=list)
    repaired_samples: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    plots: list[str] = field(default_factory=list)
    plot_error: str | None = None
    model_path: str | None = None

    @property
    def training_time(self) -> float:
        """Seconds of every step together."""
        return float(sum(self.timings.values()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (``gmmkvs train --json``, the learner's answer)."""
        out = jsonable(asdict(self))
        out["training_time"] = round(self.training_time, 4)
        out["timings"] = {k: round(v, 4) for k, v in self.timings.items()}
        return out

    def message(self) -> str:
        """One line: the learner's ``~/train`` answer and log line."""
        theta = "auto" if self.theta is None else f"{self.theta:.4g}"
        text = (f"trained k={self.k} (method {self.method}, theta {theta}, space {self.space}) "
                f"from {self.n_demos} demonstrations, {self.n_points} points in "
                f"{self.training_time:.2f} s; model {self.model_path}")
        if self.repaired_samples:
            text += f"; repaired {self.repaired_samples} non-finite samples"
        if self.skipped:
            text += (f"; skipped {len(self.skipped)} unusable bag(s): "
                     + "; ".join(f"{s['path']} ({s['reason']})" for s in self.skipped))
        if self.plot_error:
            text += f"; plots failed: {self.plot_error}"
        return text

    def text(self) -> str:
        """Several lines: ``gmmkvs train``'s summary (the k curve, timings, plots)."""
        lines = [f"model: {self.model_path} ({self.space} space, {self.mode} mode, "
                 f"{self.n_demos} demonstrations, {self.n_points} points)"]
        if self.curve:
            c = self.curve
            theta = f", theta = {self.theta:.4g}" if self.theta is not None else ""
            lines.append(f"chosen k = {self.k} by {self.method}{theta}")
            lines.append(f"   k  {c['score']:>14}  {'total SSE':>12}")
            for k, sc, sse in zip(c["ks"], c["scores"], c["sse_total"]):
                mark = "  <- chosen" if k == self.k else ""
                lines.append(f"  {k:2d}  {sc:14.6g}  {sse:12.6g}{mark}")
        else:
            lines.append(f"k = {self.k} (fixed)")
        lines.append("timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in self.timings.items()))
        lines += [f"skipped: {s['path']}: {s['reason']}" for s in self.skipped]
        lines += [f"plot: {p}" for p in self.plots]
        return "\n".join(lines)


def _read(config: TrainingConfig, progress: Callable[[str], None]):
    """The usable demonstrations (load_training_set) and the warnings raised reading them."""
    from gmmkvs_ros.data.demos import load_training_set
    from gmmkvs_ros.data.demonstration import DemoError, DemoWarning

    paths = config.paths
    if not paths:
        raise TrainingError("no demonstrations given; pass bags or a folder of bags")
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise TrainingError(f"bag or folder not found: {', '.join(missing)}; record "
                            "demonstrations first or fix the path")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DemoWarning)
        try:
            loaded = load_training_set(
                paths, skip="found", topic=config.topic,
                use_header_stamp=config.use_header_stamp,
                motion_threshold=config.motion_threshold, rate=config.rate or None,
                smoothing_window=config.smoothing_window or None)
        except DemoError as err:
            raise TrainingError(str(err)) from err
    notes = [str(w.message) for w in caught if issubclass(w.category, DemoWarning)]
    n = len(loaded.bags)
    for i, (b, raw, demo, rep) in enumerate(zip(loaded.bags, loaded.raws, loaded.demos,
                                                loaded.reports), 1):
        fixed = rep["nonfinite"]["repaired"] + rep["nonfinite"]["dropped"]
        progress(f"read {i}/{n} {b}: {raw.n_samples} joint states "
                 f"({raw.duration:.2f} s, {raw.stats['rate_hz']:.0f} Hz), trimmed "
                 f"{rep['trim']['removed_start_s']:.2f} s + {rep['trim']['removed_end_s']:.2f} s, "
                 f"{demo.n_samples} samples kept"
                 + (f", {fixed} non-finite samples repaired or dropped" if fixed else ""))
    if len(loaded.demos) < max(1, config.min_demos):
        why = "".join(f"; skipped {s['path']}: {s['reason']}" for s in loaded.skipped)
        raise TrainingError(
            f"found {len(loaded.demos)} usable demonstration(s) in {', '.join(paths)}, need at "
            f"least {max(1, config.min_demos)}; record more demonstrations{why}")
    return loaded, notes


def _skill(config: TrainingConfig):
    from gmmkvs_ros.robot.skill import MotionSkill

    return MotionSkill(
        space=config.space, n_components=config.n_components, k_max=int(config.k_max),
        theta=config.theta, stabilize=bool(config.stabilize),
        random_state=int(config.random_state),
        tool_offset=tuple(float(v) for v in config.tool_offset), mode=config.mode,
        model_params={} if config.reg_covar is None else {"reg_covar": float(config.reg_covar)})


def _curve(selection: Any) -> dict[str, Any] | None:
    if selection is None:
        return None
    scores = selection.log_scores if selection.log_scores is not None else selection.scores
    name = {"kvs": "log S_MP", "elbow": "total SSE"}.get(selection.method, "BIC")
    return {"ks": [int(k) for k in selection.ks], "scores": [float(s) for s in scores],
            "score": name, "sse_total": [float(s) for s in selection.sse_total]}


def train_skill(config: TrainingConfig, progress: Callable[[str], None] | None = None
                ) -> tuple[Any, TrainingReport]:
    """Read the demonstrations, fit a MotionSkill and draw the plots.

    Parameters
    ----------
    config : TrainingConfig
    progress : callable, optional
        Called with one line per step (bag read, fit started, plots written).

    Returns
    -------
    skill : MotionSkill
        Fitted; not yet written anywhere (see :func:`install_model`).
    report : TrainingReport
        ``model_path`` is None until an adapter installs the model.

    Raises
    ------
    TrainingError
        No usable demonstrations (the message names the bags and why).
    ValueError
        The model cannot be fitted (SkillInputError, ModelInputError, SelectionInputError:
        k_max above the data, singular covariances...).
    """
    progress = progress or (lambda _msg: None)
    t0 = time.perf_counter()
    loaded, notes = _read(config, progress)
    demos = loaded.demos
    n_points = int(sum(d.n_samples for d in demos))
    progress(f"fitting a {config.space}-space {config.mode}-mode model on {len(demos)} "
             f"demonstrations, {n_points} points, k = {config.n_components} (k_max {config.k_max})")
    t_read = time.perf_counter()
    skill = _skill(config)
    skill.fit([d.times for d in demos], [d.positions for d in demos])
    t_fit = time.perf_counter()
    model, sel = skill.model_, skill.model_.selection_
    report = TrainingReport(
        space=config.space, mode=config.mode, k=int(model.n_components_),
        method=sel.method if sel is not None else "fixed",
        theta=None if sel is None or sel.theta is None else float(sel.theta),
        curve=_curve(sel), target=[float(x) for x in model.target_],
        converged=bool(model.converged_), n_demos=len(demos), n_points=n_points,
        sources=[str(b) for b in loaded.bags], skipped=list(loaded.skipped), warnings=notes,
        preprocessing=[jsonable({k: r[k] for k in ("source", "input_samples", "output_samples",
                                                   "trim")}) for r in loaded.reports],
        repaired_samples=sum(int(r["nonfinite"]["repaired"]) for r in loaded.reports),
        timings={"read": t_read - t0, "fit": t_fit - t_read})
    if config.plot_dir is not None:
        from gmmkvs_ros.app.plots import plot_training

        folder = Path(os.path.expanduser(config.plot_dir))
        try:
            report.plots = [str(p) for p in plot_training(skill, demos, folder)]
            progress(f"plots in {folder}")
        except Exception as err:  # plots are a convenience: the model is good, adapters decide
            report.plot_error = f"{type(err).__name__}: {err}"
        report.timings["plots"] = time.perf_counter() - t_fit
    return skill, report


def install_model(skill: Any, path: str | os.PathLike,
                  report: TrainingReport | None = None) -> Path:
    """Write ``skill`` beside ``path`` under a temporary name, check it loads, rename.

    A failure at any step leaves a previous file at ``path`` byte-identical. With
    ``report``, its ``model_path`` and ``timings["save"]`` are filled in.

    Raises
    ------
    TrainingError
        ``path`` cannot be written (a directory, below a file, no permission, disk
        full...): the message names the path, the reason and the fix.
    """
    from gmmkvs_ros.robot.skill import MotionSkill

    t0 = time.perf_counter()
    path = Path(os.path.expanduser(str(path)))
    try:
        with atomic_path(path, suffix=f".tmp{path.suffix}") as tmp:
            skill.save(tmp)
            MotionSkill.load(tmp)  # never install a file that does not read back
    except StorageError:
        raise  # ModelFileError: the file written does not read back; its message says why
    except OSError as err:
        raise _unwritable(path, err) from err
    if report is not None:
        report.model_path = str(path)
        report.timings["save"] = time.perf_counter() - t0
    return path


def _unwritable(path: Path, err: OSError) -> TrainingError:
    """The error of a model file that cannot be written: what is wrong and what to do."""
    if path.is_dir():
        reason = "it is a directory"
    else:
        blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
        reason = (f"{blocking} is a file, not a folder" if blocking is not None
                  else err.strerror or str(err))
    return TrainingError(f"cannot write the model to {path}: {reason}; "
                         "give a writable file path")


def train_and_install(config: TrainingConfig, model_path: str) -> TrainingReport:
    """:func:`train_skill`, then :func:`install_model` at ``model_path``; the report only.

    Module-level and returning plain data, so a worker process can run it
    (:class:`gmmkvs_ros.app.worker.Worker`).
    """
    skill, report = train_skill(config)
    install_model(skill, model_path, report)
    return report


def import_stack() -> None:
    """Import what a training uses (a worker's warm-up, so the first training is not slower)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401

    import gmmkvs_ros.app.plots  # noqa: F401
    import gmmkvs_ros.data.demos  # noqa: F401
    import gmmkvs_ros.robot.skill  # noqa: F401
