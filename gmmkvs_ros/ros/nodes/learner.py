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

The pipeline is :func:`gmmkvs_ros.app.training.train_skill` (the one ``gmmkvs train``
uses). It runs in a worker process at lower priority (``train_in_worker``), waited for in
its own callback group on a MultiThreadedExecutor, so parameter services and diagnostics
keep answering and a recorder on the same machine keeps its CPU while a model is fitted;
a second ~/train waits for the first. A training over ``train_timeout`` is stopped.
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gmmkvs_ros.app.training import TrainingConfig, TrainingError, TrainingReport, jsonable
from gmmkvs_ros.app.worker import Worker, WorkerCrashed, WorkerTimeout
from gmmkvs_ros.ros.conversions import trigger_message
from gmmkvs_ros.ros.nodes._common import (
    OK,
    WARN,
    DiagnosticsPublisher,
    ParameterBinding,
    ParamSpec,
    run_node,
)

NODE_NAME = "learner"
SPACES = ("cartesian", "joint")
K_METHODS = ("kvs", "elbow", "bic", "fixed")


class LearnerConfigError(ValueError):
    """A learner parameter has a value the learner cannot work with."""


# --------------------------------------------------------------------------------------
# Configuration (ROS-free, so it is tested without a graph)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LearnerConfig:
    """Validated learner parameters.

    Attributes
    ----------
    demo_dir : str
        Folder searched (recursively, by ``core.demos.load_training_set``) for demonstration bags.
    bag_paths : tuple of str
        When not empty, exactly these bags/folders are used instead of ``demo_dir``
        (empty strings are ignored).
    topic : str
        Topic holding sensor_msgs/JointState in the bags.
    space : {"cartesian", "joint"}
        Learning space of the skill.
    k_method : {"kvs", "elbow", "bic", "fixed"}
        How the number of mixture components is chosen; "fixed" uses ``n_components``.
    n_components : int
        Number of components when ``k_method == "fixed"``.
    k_max : int
        Largest k considered by the selection methods.
    theta : "auto" or float
        θ of the paper's S_MP criterion ("auto" lets the core resolve it).
    stabilize : bool
        Enforce convergence of rollouts to the target.
    random_state : int
        Seed of k-means / EM.
    reg_covar : float
        Added to the covariance diagonals in EM (raise it when EM reports a singular
        covariance, e.g. for noise-free synthetic demonstrations).
    tool_offset : tuple of 3 float
        Tool point in the flange frame, metres.
    model_path : str
        Where the model file is written (atomically).
    plot_dir : str
        Folder of the PNG plots; empty means the model's folder.
    write_plots : bool
        Write the PNG plots after each training.
    min_demos : int
        Fewer usable demonstrations than this fail the training.
    use_header_stamp : bool
        Prefer JointState header stamps over bag receive times.
    motion_threshold : float
        rad; idle samples at the start and end closer than this to the end poses are trimmed.
    resample_rate : float
        Hz of the common resampling grid; 0 keeps the recorded samples.
    smoothing_window : float
        Seconds of the Savitzky-Golay smoothing window; 0 means no smoothing.
    train_in_worker : bool
        Train in a worker process at lower priority (:class:`gmmkvs_ros.app.worker.Worker`);
        False trains in the node's own thread.
    train_timeout : float
        Seconds after which a training in the worker is stopped and fails.
    diagnostics_period : float
        Seconds between /diagnostics messages.
    """

    demo_dir: str = "~/gmmkvs_demos"
    bag_paths: tuple[str, ...] = ()
    topic: str = "/joint_states"
    space: str = "cartesian"
    k_method: str = "kvs"
    n_components: int = 7
    k_max: int = 15
    theta: Any = "auto"
    stabilize: bool = True
    random_state: int = 0
    reg_covar: float = 1e-6
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    model_path: str = "~/gmmkvs_models/skill.json"
    plot_dir: str = ""
    write_plots: bool = True
    min_demos: int = 1
    use_header_stamp: bool = True
    motion_threshold: float = 0.01
    resample_rate: float = 100.0
    smoothing_window: float = 0.0
    train_in_worker: bool = True
    train_timeout: float = 600.0
    diagnostics_period: float = 1.0

    def validate(self) -> "LearnerConfig":
        """Return self if every field is usable, else raise :class:`LearnerConfigError`."""
        errors: list[str] = []
        if self.space not in SPACES:
            errors.append(f"space={self.space!r} is not one of {', '.join(SPACES)}")
        if self.k_method not in K_METHODS:
            errors.append(f"k_method={self.k_method!r} is not one of {', '.join(K_METHODS)}")
        if not 1 <= int(self.k_max) <= 50:
            errors.append(f"k_max={self.k_max} must be in 1..50")
        if not 1 <= int(self.n_components) <= 50:
            errors.append(f"n_components={self.n_components} must be in 1..50")
        try:
            resolve_theta(self.theta)
        except LearnerConfigError as err:
            errors.append(str(err))
        if not (math.isfinite(self.reg_covar) and 0.0 < self.reg_covar <= 1.0):
            errors.append(f"reg_covar={self.reg_covar} must be in (0, 1]")
        if self.random_state < 0:
            errors.append(f"random_state={self.random_state} must be >= 0")
        if len(self.tool_offset) != 3 or not all(
            math.isfinite(v) and abs(v) <= 1.0 for v in self.tool_offset
        ):
            errors.append(
                f"tool_offset={list(self.tool_offset)} must be 3 finite numbers within 1 m"
            )
        if not self.model_path.strip():
            errors.append("model_path is empty; set it to the model file to write")
        if not self.bag_list and not self.demo_dir.strip():
            errors.append("demo_dir is empty and no bag_paths are given; set one of them")
        if self.min_demos < 1:
            errors.append(f"min_demos={self.min_demos} must be >= 1")
        if not self.topic.startswith("/"):
            errors.append(f"topic={self.topic!r} must be an absolute topic name like /joint_states")
        if not (math.isfinite(self.motion_threshold) and 0.0 < self.motion_threshold <= 0.5):
            errors.append(f"motion_threshold={self.motion_threshold} must be in (0, 0.5] rad")
        if not (math.isfinite(self.resample_rate) and 0.0 <= self.resample_rate <= 10000.0):
            errors.append(f"resample_rate={self.resample_rate} must be in [0, 10000] Hz (0: keep)")
        if not (math.isfinite(self.smoothing_window) and 0.0 <= self.smoothing_window <= 10.0):
            errors.append(f"smoothing_window={self.smoothing_window} must be in [0, 10] s (0: none)")
        if not (math.isfinite(self.train_timeout) and 1.0 <= self.train_timeout <= 86400.0):
            errors.append(f"train_timeout={self.train_timeout} must be in [1, 86400] s")
        if not (math.isfinite(self.diagnostics_period) and 0.05 <= self.diagnostics_period <= 60):
            errors.append(f"diagnostics_period={self.diagnostics_period} must be in [0.05, 60] s")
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

    def training_config(self) -> TrainingConfig:
        """The :class:`~gmmkvs_ros.app.training.TrainingConfig` of these parameters."""
        return TrainingConfig(
            sources=tuple(self.sources()), space=self.space,
            n_components=self.n_components_arg(), k_max=int(self.k_max),
            theta=resolve_theta(self.theta), stabilize=bool(self.stabilize),
            random_state=int(self.random_state), reg_covar=float(self.reg_covar),
            tool_offset=tuple(float(v) for v in self.tool_offset), topic=self.topic,
            use_header_stamp=bool(self.use_header_stamp),
            motion_threshold=float(self.motion_threshold),
            rate=self.resample_rate or None, smoothing_window=self.smoothing_window or None,
            min_demos=int(self.min_demos),
            plot_dir=str(self.plot_folder) if self.write_plots else None)


def resolve_theta(value: Any) -> str | float:
    """θ as the core takes it: "auto" or a positive finite float.

    Raises
    ------
    LearnerConfigError
        For 0, negative, NaN/inf or text that is neither "auto" nor a number.
    """
    if isinstance(value, str):
        text = value.strip().lower()
        if text == "auto":
            return "auto"
        try:
            value = float(text)
        except ValueError:
            raise LearnerConfigError(
                f"theta={value!r} is neither 'auto' nor a number; use 'auto' or a positive value"
            ) from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LearnerConfigError(f"theta={value!r} must be 'auto' or a positive number")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise LearnerConfigError(f"theta={value} must be 'auto' or a positive finite number")
    return value


def train(cfg: LearnerConfig) -> tuple[Any, TrainingReport]:
    """Train in this process as configured and install the model at ``cfg.model_path``.

    :func:`gmmkvs_ros.app.training.train_skill` then
    :func:`~gmmkvs_ros.app.training.install_model` (written beside the old file, read back,
    renamed: a failure at any step leaves the previous model byte-identical). The node
    runs the same two steps in its worker process (``train_in_worker``).

    Raises
    ------
    TrainingError, ValueError
        With the reason (bad demonstrations, k-selection failure, unwritable path...).
    """
    from gmmkvs_ros.app.training import install_model, train_skill

    skill, report = train_skill(cfg.validate().training_config())
    install_model(skill, cfg.model_file, report)
    return skill, report


# --------------------------------------------------------------------------------------
# ROS node
# --------------------------------------------------------------------------------------
def _reason(err: BaseException, cfg: LearnerConfig) -> str:
    """What a failed training answers: the message of errors users act on, else the type too."""
    if isinstance(err, WorkerTimeout):
        return (f"training took longer than train_timeout={cfg.train_timeout:g} s and was "
                "stopped; raise train_timeout or lower k_max")
    if isinstance(err, WorkerCrashed):
        return f"{err}; the next ~/train starts a new worker"
    return str(err) if isinstance(err, (ValueError, TrainingError)) else f"{type(err).__name__}: {err}"


def _theta_check(value: str) -> str | None:
    try:
        resolve_theta(value)
    except LearnerConfigError as err:
        return str(err)
    return None


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("demo_dir", "~/gmmkvs_demos",
              "Folder of demonstration bags (searched recursively); used when bag_paths is empty"),
    ParamSpec("bag_paths", (), "Bags or folders to train from instead of demo_dir", kind="str_list"),
    ParamSpec("topic", "/joint_states", "sensor_msgs/JointState topic inside the bags"),
    ParamSpec("space", "cartesian", "Learning space: cartesian (tool position + IK) or joint",
              choices=SPACES),
    ParamSpec("k_method", "kvs",
              "k selection: kvs (the paper's S_MP), elbow, bic, or fixed (uses n_components)",
              choices=K_METHODS),
    ParamSpec("n_components", 7, "Number of mixture components when k_method is fixed",
              min=1, max=50),
    ParamSpec("k_max", 15, "Largest k tried by the selection (k = 1..k_max)", min=1, max=50),
    ParamSpec("theta", "auto",
              "theta of the S_MP criterion: 'auto' or a positive number written as text, e.g. '0.5'",
              check=_theta_check),
    ParamSpec("stabilize", True, "Guarantee that rollouts converge to the target"),
    ParamSpec("random_state", 0, "Seed of k-means and EM", min=0, max=2**31 - 1),
    ParamSpec("reg_covar", 1e-6,
              "Regularisation added to the covariance diagonals in EM (raise if EM fails)",
              min=1e-12, max=1.0),
    ParamSpec("tool_offset", (0.0, 0.0, 0.0), "Tool point in the flange frame [x, y, z], metres",
              kind="float_list", length=3, min=-1.0, max=1.0),
    ParamSpec("model_path", "~/gmmkvs_models/skill.json",
              "Model file written atomically after each successful training"),
    ParamSpec("plot_dir", "", "Folder of the PNG plots (empty: the model's folder)"),
    ParamSpec("write_plots", True, "Write PNG plots (k-selection curve, rollouts) after training"),
    ParamSpec("min_demos", 1, "Fewest demonstrations a training accepts", min=1, max=10000),
    ParamSpec("use_header_stamp", True,
              "Use JointState header stamps rather than bag receive times"),
    ParamSpec("motion_threshold", 0.01,
              "rad; idle start/end samples closer than this to the end poses are trimmed",
              min=1e-6, max=0.5),
    ParamSpec("resample_rate", 100.0, "Hz of the common resampling grid (0: keep the samples)",
              min=0.0, max=10000.0),
    ParamSpec("smoothing_window", 0.0, "Seconds of Savitzky-Golay smoothing (0: none)",
              min=0.0, max=10.0),
    ParamSpec("train_in_worker", True,
              "Train in a worker process at lower priority (false: in the node's own thread)"),
    ParamSpec("train_timeout", 600.0, "Seconds after which a training is stopped and fails",
              min=1.0, max=86400.0),
    ParamSpec("diagnostics_period", 1.0, "Seconds between /diagnostics messages",
              min=0.05, max=60.0, read_only=True),
)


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
        # Training runs in a worker process at lower priority with one BLAS thread, so a
        # fit does not starve the recorder (or this node's executor) of CPU.
        self._worker = Worker(nice=10, blas_threads=1)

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
        from gmmkvs_ros.app.training import import_stack

        self._warmup_timer.cancel()
        self.destroy_timer(self._warmup_timer)
        t0 = time.perf_counter()
        try:
            if self.config.train_in_worker:
                self._worker.warm_up(import_stack, timeout=self.config.train_timeout)
            else:
                import_stack()
        except Exception as err:  # the first ~/train retries and reports it
            self.get_logger().warning(f"training stack warm-up failed: {err}")
            return
        self.get_logger().debug(f"training stack imported in {time.perf_counter() - t0:.2f} s"
                                + (f" (worker pid {self._worker.pid})"
                                   if self.config.train_in_worker else ""))

    def destroy_node(self) -> None:
        worker = getattr(self, "_worker", None)  # absent if a parameter was refused
        if worker is not None:
            worker.close()
        super().destroy_node()

    def _on_config(self, cfg: LearnerConfig) -> None:
        self.config = cfg  # a change during a training applies to the next one

    # -- training ---------------------------------------------------------------------
    def _on_train(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        cfg = self.config
        with self._lock:
            self._state = "training"
        self.get_logger().info(f"training from {', '.join(cfg.sources())}")
        try:
            if cfg.train_in_worker:
                from gmmkvs_ros.app.training import train_and_install

                result = self._worker.call(train_and_install, cfg.training_config(),
                                           str(cfg.model_file), timeout=cfg.train_timeout)
            else:
                _, result = train(cfg)
        except Exception as err:  # never let a training error kill the node
            reason = _reason(err, cfg)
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
        summary = result.to_dict()
        with self._lock:
            self._state = "idle"
            self._sequence += 1
            self._last = {"result": "ok", **summary}
        self._announce(summary)
        self.get_logger().info(result.message())
        response.success = True
        response.message = trigger_message(result.message(), jsonable(summary))
        return response

    def _announce(self, summary: Mapping[str, Any]) -> None:
        payload = {"sequence": self._sequence, "stamp": time.time(), **summary}
        self._model_pub.publish(String(data=json.dumps(jsonable(payload))))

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
