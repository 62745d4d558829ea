"""learner node: trains a GMM-KVS motion skill from recorded demonstrations on request.

Interfaces
----------
~/train : std_srvs/Trigger
    Reads every demonstration bag under ``demo_dir`` (or the bags listed in ``bag_paths``),
    preprocesses them, selects k (``k_method``), fits the model in the configured ``space``
    and writes it atomically to ``model_path`` with PNG plots beside it. The response says
    k, the method, the number of demonstrations and points and the training time. On any
    failure ``success`` is False with the reason and the previous model file is untouched.
~/model : std_msgs/String, reliable, transient-local, depth 1 (latched)
    JSON summary of each new model (path, k, method, space, counts, plots).
/diagnostics : diagnostic_msgs/DiagnosticArray
    State (idle / training / last result) once per ``diagnostics_period``.

Training runs in its own callback group on a MultiThreadedExecutor, so parameter
services and diagnostics keep answering while a model is being fitted.
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gmmkvs_ros.ros.conversions import trigger_message
from gmmkvs_ros.data.fileio import atomic_path
from gmmkvs_ros.learning.params import K_METHODS as MODEL_K_METHODS
from gmmkvs_ros.learning.params import TRAINING_CONSTRAINTS, TRAJECTORY_MODEL_CONSTRAINTS, coerce
from gmmkvs_ros.ros.nodes._common import (
    OK,
    WARN,
    DiagnosticsPublisher,
    ParameterBinding,
    ParamSpec,
    check_settings,
    run_node,
    settings_from,
)
from gmmkvs_ros.errors import RosError, StorageError

NODE_NAME = "learner"
SPACES = ("cartesian", "joint")
#: The model's k selection methods, and "fixed" (use n_components).
K_METHODS = (*MODEL_K_METHODS, "fixed")
_MODEL = TRAJECTORY_MODEL_CONSTRAINTS


class LearnerConfigError(RosError, ValueError):
    """A learner parameter has a value the learner cannot work with."""


class TrainingError(RosError, ValueError):
    """Training failed for a reason the user can act on (bad or missing demonstrations...)."""


# --------------------------------------------------------------------------------------
# Configuration (ROS-free, so it is tested without a graph)
# --------------------------------------------------------------------------------------
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("demo_dir", "~/gmmkvs_demos",
              "Folder of demonstration bags (searched recursively); used when bag_paths is empty"),
    ParamSpec("bag_paths", (), "Bags or folders to train from instead of demo_dir", kind="str_list"),
    ParamSpec("topic", "/joint_states", "sensor_msgs/JointState topic inside the bags",
              check=lambda v: None if v.startswith("/") else
              f"topic={v!r} must be an absolute topic name like /joint_states"),
    ParamSpec("space", "cartesian", "Learning space: cartesian (tool position + IK) or joint",
              choices=SPACES),
    ParamSpec("k_method", "kvs",
              "k selection: kvs (the paper's S_MP), elbow, bic, or fixed (uses n_components)",
              choices=K_METHODS),
    ParamSpec("n_components", 7, "Number of mixture components when k_method is fixed",
              table=_MODEL),
    ParamSpec("k_max", 15, "Largest k tried by the selection (k = 1..k_max)", table=_MODEL),
    ParamSpec("theta", "auto",
              "theta of the S_MP criterion: 'auto' or a positive number written as text, e.g. '0.5'",
              table=_MODEL),
    ParamSpec("stabilize", True, "Guarantee that rollouts converge to the target"),
    ParamSpec("random_state", 0, "Seed of k-means and EM", table=_MODEL),
    ParamSpec("reg_covar", 1e-6,
              "Regularisation added to the covariance diagonals in EM (raise if EM fails)",
              table=_MODEL),
    ParamSpec("tool_offset", (0.0, 0.0, 0.0), "Tool point in the flange frame [x, y, z], metres",
              kind="float_list", length=3, min=-1.0, max=1.0),
    ParamSpec("model_path", "~/gmmkvs_models/skill.json",
              "Model file written atomically after each successful training",
              check=lambda v: None if v.strip() else "model_path is empty; set it to the model file to write"),
    ParamSpec("plot_dir", "", "Folder of the PNG plots (empty: the model's folder)"),
    ParamSpec("write_plots", True, "Write PNG plots (k-selection curve, rollouts) after training"),
    ParamSpec("min_demos", 1, "Fewest demonstrations a training accepts", min=1, max=10000),
    ParamSpec("use_header_stamp", True,
              "Use JointState header stamps rather than bag receive times"),
    ParamSpec("motion_threshold", 0.01,
              "rad; idle start/end samples closer than this to the end poses are trimmed",
              table=TRAINING_CONSTRAINTS),
    ParamSpec("resample_rate", 100.0, "Hz of the common resampling grid (0: keep the samples)",
              table=TRAINING_CONSTRAINTS),
    ParamSpec("smoothing_window", 0.0, "Seconds of Savitzky-Golay smoothing (0: none)",
              table=TRAINING_CONSTRAINTS),
    ParamSpec("diagnostics_period", 1.0, "Seconds between /diagnostics messages",
              min=0.05, max=60.0, read_only=True),
)


@settings_from(PARAMS)
class LearnerConfig:
    """Learner parameters (fields, defaults and meaning: :data:`PARAMS`; k_max, n_components,
    theta, reg_covar and random_state are checked against TrajectoryModel's constraint table).
    """

    def validate(self) -> "LearnerConfig":
        """Return self if every field is usable, else raise :class:`LearnerConfigError`."""
        errors = check_settings(self)
        if not self.bag_list and not self.demo_dir.strip():
            errors.append("demo_dir is empty and no bag_paths are given; set one of them")
        if errors:
            raise LearnerConfigError("invalid learner parameters: " + "; ".join(errors))
        return self

    @property
    def model_file(self) -> Path:
        return Path(os.path.expanduser(self.model_path))

    @property
    def plot_folder(self) -> Path:
        return Path(os.path.expanduser(self.plot_dir)) if self.plot_dir else self.model_file.parent

    @property
    def bag_list(self) -> list[str]:
        """``bag_paths`` without empty entries (``[""]`` is how some tools write "none")."""
        return [p for p in self.bag_paths if p.strip()]

    def sources(self) -> list[str]:
        """Bag paths or folders the training reads."""
        if self.bag_list:
            return [os.path.expanduser(p) for p in self.bag_list]
        return [os.path.expanduser(self.demo_dir)]

    def n_components_arg(self) -> str | int:
        return int(self.n_components) if self.k_method == "fixed" else self.k_method


def resolve_theta(value: Any) -> str | float:
    """θ as the core takes it: "auto" or a positive finite float (text parsed as the CLI does).

    Raises
    ------
    LearnerConfigError
        For 0, negative, NaN/inf or text that is neither "auto" nor a number.
    """
    theta = coerce(_MODEL, "theta", value, LearnerConfigError)
    return theta if theta == "auto" else float(theta)


def _cross_check(values: Mapping[str, Any]) -> str | None:
    try:
        config_from_values(values)
    except LearnerConfigError as err:
        return str(err)
    return None


def config_from_values(values: Mapping[str, Any]) -> LearnerConfig:
    """Build and validate a :class:`LearnerConfig` from parameter values (name -> value)."""
    names = {f.name for f in fields(LearnerConfig)}
    kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items() if k in names}
    try:
        cfg = LearnerConfig(**kwargs)
    except TypeError as err:
        raise LearnerConfigError(f"invalid learner parameters: {err}") from err
    return cfg.validate()


# --------------------------------------------------------------------------------------
# Training (ROS-free)
# --------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What one training produced."""

    model_path: Path
    k: int
    method: str
    theta: float | None
    space: str
    n_demos: int
    n_points: int
    training_time: float
    timings: dict[str, float]
    plots: list[str] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    preprocess_reports: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)  # unusable bags left out: path, reason
    repaired_samples: int = 0  # non-finite joint states interpolated by preprocessing

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable summary (the ~/model announcement)."""
        out = asdict(self)
        out["model_path"] = str(self.model_path)
        out.pop("preprocess_reports")
        return out

    def message(self) -> str:
        theta = "auto" if self.theta is None else f"{self.theta:.4g}"
        text = (
            f"trained k={self.k} (method {self.method}, theta {theta}, space {self.space}) "
            f"from {self.n_demos} demonstrations, {self.n_points} points in "
            f"{self.training_time:.2f} s; model {self.model_path}"
        )
        if self.repaired_samples:
            text += f"; repaired {self.repaired_samples} non-finite samples"
        if self.skipped:
            text += (f"; skipped {len(self.skipped)} unusable bag(s): "
                     + "; ".join(f"{s['path']} ({s['reason']})" for s in self.skipped))
        return text


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    return str(obj)


def _hidden(path: Path, root: Path) -> bool:
    rel = path.relative_to(root).parts if path != root else ()
    return any(part.startswith(".") for part in rel)


def _hidden_bag_dirs(root: Path) -> list[str]:
    """Folders under hidden folders of ``root`` holding bag data (unfinished recordings)."""
    out = []
    for dirpath, _dirs, files in os.walk(root):
        here = Path(dirpath)
        if _hidden(here, root) and any(f.endswith((".mcap", ".db3")) for f in files):
            out.append(str(here))
    return sorted(out)


def load_training_demos(cfg: LearnerConfig, skipped_out: list | None = None
                        ) -> tuple[list, list[dict], list[str]]:
    """Read and preprocess the demonstrations the config points at.

    Unusable bags found in ``demo_dir`` (or in a folder of ``bag_paths``) are skipped
    (:func:`gmmkvs_ros.data.demos.load_training_set`) and appended to ``skipped_out``
    as ``{"path", "reason"}``; a bag listed in ``bag_paths`` itself must be usable.

    Returns
    -------
    demos : list of Demonstration
        Preprocessed demonstrations (times (n_i,), positions (n_i, 6)).
    reports : list of dict
        One preprocessing report per demonstration.
    sources : list of str
        The file each demonstration came from.
    """
    from gmmkvs_ros.data.demos import DemoError, find_bags, load_training_set

    paths = cfg.sources()
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise TrainingError(
            f"demonstration path(s) not found: {', '.join(missing)}; record demonstrations "
            "first or fix demo_dir / bag_paths"
        )
    skipped: list[str] = []
    if not cfg.bag_list:
        # demo_dir: leave out bags under hidden folders, i.e. the recorder's staging area
        # (.partial/) holding a recording in progress or one a crash interrupted.
        root = Path(paths[0])
        try:
            found = find_bags(root)
        except DemoError:
            found = []
        bags = [str(b) for b in found if not _hidden(b, root)]
        skipped = _hidden_bag_dirs(root)
        if not bags:
            raise TrainingError(
                f"found 0 demonstrations in {root}"
                + (f" ({len(skipped)} unfinished recording(s) under hidden folders skipped; "
                   f"`gmmkvs recover {root}` repairs crashed ones)" if skipped else "")
                + "; record demonstrations first"
            )
        paths = bags
    loaded = load_training_set(
        paths, skip="found" if cfg.bag_list else "all",
        topic=cfg.topic, use_header_stamp=cfg.use_header_stamp,
        motion_threshold=cfg.motion_threshold,
        rate=cfg.resample_rate if cfg.resample_rate > 0 else None,
        smoothing_window=cfg.smoothing_window if cfg.smoothing_window > 0 else None,
    )
    if skipped_out is not None:
        skipped_out.extend(loaded.skipped)
    if len(loaded.demos) < cfg.min_demos:
        why = "".join(f"; skipped {s['path']}: {s['reason']}" for s in loaded.skipped)
        raise TrainingError(
            f"found {len(loaded.demos)} usable demonstration(s) in {', '.join(cfg.sources())}, "
            f"need at least {cfg.min_demos}; record more or lower min_demos{why}"
        )
    reports = [_jsonable(r) for r in loaded.reports]
    sources = [str(getattr(d, "source", None) or "") for d in loaded.raws]
    return loaded.demos, reports, sources


def train(cfg: LearnerConfig) -> tuple[Any, TrainResult]:
    """Train a MotionSkill as configured and write it atomically to ``cfg.model_path``.

    The model is first written to a temporary file in the same folder, loaded back
    (so a file that cannot be read is never installed) and then renamed over the old
    one: a failure at any step leaves the previous model byte-identical.

    Returns
    -------
    skill : MotionSkill
        The fitted skill.
    result : TrainResult
        Counts, k, timings and written files.

    Raises
    ------
    TrainingError, ValueError
        With the reason (bad demonstrations, k-selection failure, unwritable path...).
    """
    from gmmkvs_ros.robot.skill import MotionSkill

    cfg.validate()
    t0 = time.perf_counter()
    skipped: list[dict] = []
    demos, reports, sources = load_training_demos(cfg, skipped)
    t_read = time.perf_counter()
    times = [np.asarray(d.times, dtype=float) for d in demos]
    positions = [np.asarray(d.positions, dtype=float) for d in demos]
    skill = MotionSkill(
        space=cfg.space,
        n_components=cfg.n_components_arg(),
        k_max=int(cfg.k_max),
        theta=resolve_theta(cfg.theta),
        stabilize=bool(cfg.stabilize),
        random_state=int(cfg.random_state),
        tool_offset=tuple(float(v) for v in cfg.tool_offset),
        model_params={"reg_covar": float(cfg.reg_covar)},
    )
    skill.fit(times, positions)
    t_fit = time.perf_counter()
    model = skill.model_
    selection = getattr(model, "selection_", None)
    method = selection.method if selection is not None else "fixed"
    theta = getattr(selection, "theta", None) if selection is not None else None
    _save_atomically(skill, cfg.model_file)
    t_save = time.perf_counter()
    result = TrainResult(
        model_path=cfg.model_file,
        k=int(model.n_components_),
        method=str(method),
        theta=None if theta is None else float(theta),
        space=cfg.space,
        n_demos=len(demos),
        n_points=int(sum(len(t) for t in times)),
        training_time=t_save - t0,
        timings={"read": t_read - t0, "fit": t_fit - t_read, "save": t_save - t_fit},
        sources=sources,
        preprocess_reports=reports,
        skipped=skipped,
        repaired_samples=sum(int((r.get("nonfinite") or {}).get("repaired", 0)) for r in reports),
    )
    if cfg.write_plots:
        t_p = time.perf_counter()
        try:
            result.plots = write_plots(skill, demos, cfg.plot_folder)
        except Exception as err:  # plots are a convenience: never fail a good model on them
            result.plots = [f"plotting failed: {err}"]
        result.timings["plots"] = time.perf_counter() - t_p
    return skill, result


def _save_atomically(skill: Any, path: Path) -> None:
    """Write the skill next to ``path`` under a temporary name, check it loads, rename.

    Raises
    ------
    TrainingError
        ``path`` cannot be written (a directory, below a file, no permission, disk
        full...): the message names the path, the reason and the fix.
    """
    from gmmkvs_ros.robot.skill import MotionSkill

    try:
        with atomic_path(path, suffix=f".tmp{path.suffix}") as tmp:
            skill.save(tmp)
            MotionSkill.load(tmp)  # never install a file that does not read back
    except StorageError:
        raise  # ModelFileError: the file written does not read back; its message says why
    except OSError as err:
        raise _unwritable(path, err) from err


def _unwritable(path: Path, err: OSError) -> TrainingError:
    """The error of a model file that cannot be written: what is wrong and what to do."""
    if path.is_dir():
        reason = "it is a directory"
    else:
        blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
        if blocking is not None:
            reason = f"{blocking} is a file, not a folder"
        else:
            reason = err.strerror or str(err)
    return TrainingError(f"cannot write the model to {path}: {reason}; "
                         "set model_path to a writable file path")


def _savefig_atomically(fig: Any, path: Path) -> None:
    with atomic_path(path, suffix=".tmp.png", fsync=False) as tmp:
        fig.savefig(tmp, dpi=90)


def write_plots(skill: Any, demos: Sequence[Any], folder: Path) -> list[str]:
    """Write the k-selection curve and the demonstrations with the learned rollout as PNGs.

    Parameters
    ----------
    skill : MotionSkill
        Fitted skill.
    demos : sequence of Demonstration
        The (preprocessed) training demonstrations, positions (n_i, 6).
    folder : Path
        Output folder (created).

    Returns
    -------
    list of str
        Paths of the files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    model = skill.model_
    sel = getattr(model, "selection_", None)
    if sel is not None:
        fig, ax1 = plt.subplots(figsize=(6, 4))
        ks = np.asarray(sel.ks)
        ax1.plot(ks, np.asarray(sel.sse_total), "o-", color="tab:blue", label="SSE")
        ax1.set_xlabel("k")
        ax1.set_ylabel("total SSE", color="tab:blue")
        ax2 = ax1.twinx()
        scores = np.asarray(sel.scores, dtype=float)
        ax2.plot(ks, scores, "s--", color="tab:red", label=f"{sel.method} score")
        if np.all(np.isfinite(scores)) and np.all(scores > 0):
            ax2.set_yscale("log")  # S_MP spans orders of magnitude
        ax2.set_ylabel(f"{sel.method} criterion", color="tab:red")
        ax1.axvline(sel.k, color="k", lw=0.8)
        ax1.set_title(f"k selection ({sel.method}): k = {sel.k}")
        fig.tight_layout()
        out = folder / "k_selection.png"
        _savefig_atomically(fig, out)
        plt.close(fig)
        written.append(str(out))

    # Training-space view: tool paths (cartesian) or the first three joints (joint space).
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    first_rollout = True
    for demo in demos:
        q = np.asarray(demo.positions, dtype=float)
        pts = skill.space_.to_model(q)
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color="0.6", lw=1)
        try:
            x0 = pts[0]
            dt = float(np.median(np.diff(demo.times))) if len(demo.times) > 1 else 0.01
            roll = np.asarray(model.generate(x0, dt=max(dt, 0.005)))  # every mode
            ax.plot(roll[:, 0], roll[:, 1], roll[:, 2], color="tab:red", lw=1.5,
                    label="generated" if first_rollout else None)
            first_rollout = False
        except Exception:  # a rollout failing is shown by its absence, not fatal to a plot
            pass
    target = np.asarray(getattr(model, "target_", np.zeros(3)))
    ax.scatter(*target[:3], color="k", marker="*", s=80, label="target")
    unit = "m" if getattr(skill, "space", "cartesian") == "cartesian" else "rad"
    ax.set_xlabel(f"x [{unit}]" if unit == "m" else "q1 [rad]")
    ax.set_ylabel(f"y [{unit}]" if unit == "m" else "q2 [rad]")
    ax.set_zlabel(f"z [{unit}]" if unit == "m" else "q3 [rad]")
    ax.set_title(f"demonstrations (grey) and model rollouts, k = {model.n_components_}")
    ax.legend(loc="upper left", fontsize=8)
    out = folder / "model_rollouts.png"
    _savefig_atomically(fig, out)
    plt.close(fig)
    written.append(str(out))
    return written


# --------------------------------------------------------------------------------------
# ROS node
# --------------------------------------------------------------------------------------
class LearnerNode(Node):
    """Trains the motion skill on ``~/train`` and announces it on ``~/model``.

    Parameters
    ----------
    **kwargs
        Forwarded to ``rclpy.node.Node`` (e.g. ``parameter_overrides``, ``context``).

    Raises
    ------
    ParameterError
        A parameter value is rejected (before any interface is created).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._binding = ParameterBinding(self, PARAMS, LearnerConfig, cross_check=_cross_check,
                                         on_change=self._on_config)
        self.config: LearnerConfig = self._binding.settings
        self._lock = threading.Lock()
        self._state = "idle"
        self._last: dict[str, Any] = {"result": "no training yet"}
        self._sequence = 0

        latched = QoSProfile(
            depth=1,
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._model_pub = self.create_publisher(String, "~/model", latched)
        # Training gets its own group: parameter services and diagnostics stay live.
        self._train_group = MutuallyExclusiveCallbackGroup()
        self._train_srv = self.create_service(
            Trigger, "~/train", self._on_train, callback_group=self._train_group
        )
        self._diagnostics = DiagnosticsPublisher(
            self, self._status, period=self.config.diagnostics_period, hardware_id="gmmkvs_learner"
        )
        self._announce_existing()
        # Import the training stack once, in the training group, right after start-up, so
        # the first ~/train does not pay for it (a call arriving meanwhile waits for it).
        self._warmup_timer = self.create_timer(0.01, self._warm_up,
                                               callback_group=self._train_group)
        self.get_logger().info(
            f"learner ready: space={self.config.space} k_method={self.config.k_method} "
            f"model_path={self.config.model_file}"
        )

    def _warm_up(self) -> None:
        self._warmup_timer.cancel()
        self.destroy_timer(self._warmup_timer)
        t0 = time.perf_counter()
        import gmmkvs_ros.data.demos  # noqa: F401
        import gmmkvs_ros.robot.skill  # noqa: F401

        if self.config.write_plots:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot  # noqa: F401
        self.get_logger().debug(f"training stack imported in {time.perf_counter() - t0:.2f} s")

    def _on_config(self, cfg: LearnerConfig) -> None:
        self.config = cfg  # a change during a training applies to the next one

    # -- training ---------------------------------------------------------------------
    def _on_train(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        cfg = self.config
        with self._lock:
            self._state = "training"
        self.get_logger().info(f"training from {', '.join(cfg.sources())}")
        try:
            _, result = train(cfg)
        except Exception as err:  # never let a training error kill the node
            reason = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
            with self._lock:
                self._state = "idle"
                self._last = {"result": "failed", "reason": reason}
            self.get_logger().error(f"training failed, previous model kept: {reason}")
            response.success = False
            response.message = trigger_message(
                f"training failed (previous model kept): {reason}", {"reason": reason}
            )
            return response
        for skipped in result.skipped:
            self.get_logger().warning(f"skipped unusable bag {skipped['path']}: {skipped['reason']}")
        summary = result.summary()
        with self._lock:
            self._state = "idle"
            self._sequence += 1
            self._last = {"result": "ok", **summary}
        self._announce(summary)
        self.get_logger().info(result.message())
        response.success = True
        response.message = trigger_message(result.message(), _jsonable(summary))
        return response

    def _announce(self, summary: Mapping[str, Any]) -> None:
        payload = {"sequence": self._sequence, "stamp": time.time(), **summary}
        self._model_pub.publish(String(data=json.dumps(_jsonable(payload))))

    def _announce_existing(self) -> None:
        """Announce a model already on disk so generators started later find it too."""
        path = self.config.model_file
        if not os.path.isfile(path):
            return
        try:
            from gmmkvs_ros.robot.skill import MotionSkill

            skill = MotionSkill.load(str(path))
        except Exception as err:  # a bad file on disk is reported, not fatal
            self.get_logger().warning(f"existing model {path} not announced: {err}")
            return
        self._announce({"model_path": str(path), "k": int(skill.model_.n_components_),
                        "space": getattr(skill, "space", None), "reason": "startup"})

    # -- diagnostics ------------------------------------------------------------------
    def _status(self) -> tuple[int, str, dict[str, Any]]:
        with self._lock:
            state, last = self._state, dict(self._last)
        failed = last.get("result") == "failed"
        values = {"state": state, "model_path": str(self.config.model_file),
                  "space": self.config.space, "k_method": self.config.k_method,
                  "models_trained": self._sequence}
        for key in ("result", "reason", "k", "method", "n_demos", "n_points", "training_time"):
            if key in last:
                values[f"last_{key}"] = last[key]
        message = f"{state}; last training failed" if failed else state
        return (WARN if failed else OK), message, values


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run gmmkvs_ros learner``; exit 0 on SIGINT/SIGTERM, 2 on bad parameters."""
    return run_node(LearnerNode, args, multithreaded=True, num_threads=3)


if __name__ == "__main__":
    sys.exit(main())
