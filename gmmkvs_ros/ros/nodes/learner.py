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
import os
import sys
import threading
import time
from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping, Sequence

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gmmkvs_ros.app.training import TrainingConfig, TrainingError, TrainingReport
from gmmkvs_ros.data.fileio import jsonable
from gmmkvs_ros.ros.params import ParameterBinding, ParamSpec, check_settings, settings_from
from gmmkvs_ros.app.worker import Worker, WorkerCrashed, WorkerTimeout
from gmmkvs_ros.ros.conversions import trigger_message
from gmmkvs_ros.learning.params import K_METHODS as MODEL_K_METHODS
from gmmkvs_ros.learning.params import TRAINING_CONSTRAINTS, TRAJECTORY_MODEL_CONSTRAINTS, coerce
from gmmkvs_ros.ros.nodes._common import OK, WARN, DiagnosticsPublisher, run_node
from gmmkvs_ros.errors import RosError

NODE_NAME = "learner"
SPACES = ("cartesian", "joint")
#: The model's k selection methods, and "fixed" (use n_components).
K_METHODS = (*MODEL_K_METHODS, "fixed")
_MODEL = TRAJECTORY_MODEL_CONSTRAINTS


class LearnerConfigError(RosError, ValueError):
    """A learner parameter has a value the learner cannot work with."""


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
    ParamSpec("train_in_worker", True,
              "Train in a worker process at lower priority (false: in the node's own thread)"),
    ParamSpec("train_timeout", 600.0, "Seconds after which a training is stopped and fails",
              min=1.0, max=86400.0),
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
