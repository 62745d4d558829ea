"""Utilities for tests over a real rclpy graph on loopback DDS.

* :func:`allocate_domain_id`: a ROS_DOMAIN_ID in 1..100 (never 37, the shared default,
  nor 88-92, the benchmarks' fixed ids)
  that no other process using this module holds (a lock file per id in the temp dir),
* :func:`ros_env`: the environment for child processes, always with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the domain,
* :class:`NodeProcess`: a node run as ``python -m gmmkvs_ros.ros.nodes.X --ros-args ...``
  with its output captured in a file; SIGTERM and the exit status,
* :class:`Probe`: a test node in a private rclpy Context whose executor spins in a
  thread (shut down and joined on close), with bounded waits, subscriptions that
  collect messages, service calls and remote parameter sets,
* :func:`fastdds_shm_clean`: removes Fast DDS shared-memory files of killed processes.

Waits poll a condition with a deadline; nothing sleeps a fixed time hoping the graph
is ready.
"""
from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config" / "gmmkvs.yaml"
VENV_BIN = Path(sys.executable).parent
DEFAULT_TIMEOUT = 15.0  # discovery takes up to ~3 s; CI machines are shared

_LOCK_DIR = Path(tempfile.gettempdir()) / "gmmkvs_ros_domains"
# 37: the Makefile/CI default (make demo); 88-92: fixed ids of the graph benchmarks
# (bench/_common.py BENCH_DOMAIN_IDS), which may run on the same machine.
_RESERVED = frozenset({37, 88, 89, 90, 91, 92})
_held_locks: dict[int, int] = {}


def allocate_domain_id() -> int:
    """A ROS_DOMAIN_ID in 1..100 (not 37 nor the benchmarks' 88-92) held until exit.

    Each call returns a new id, so each test module can have its own graph. The id is
    reserved with an exclusive lock file, so parallel test runs on one machine (that use
    this function) never share a domain.
    """
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = os.getpid() % 100
    for i in range(100):
        dom = (start + i) % 100 + 1
        if dom in _RESERVED or dom in _held_locks:
            continue
        fd = os.open(_LOCK_DIR / f"{dom}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held_locks[dom] = fd
        return dom
    raise RuntimeError("all ROS domain ids 1..100 are held by other test processes")


def release_domain_id(domain_id: int) -> None:
    """Give back an id from :func:`allocate_domain_id` (optional; exit releases too)."""
    fd = _held_locks.pop(domain_id, None)
    if fd is not None:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def ros_env(domain_id: int, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process that may start rclpy: loopback only, own domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; conflicts are logged as warnings
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONUNBUFFERED"] = "1"
    if extra:
        env.update(extra)
    return env


def ros_arg_value(value: Any) -> str:
    """A Python value as the YAML text of a ``-p name:=value`` override."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if ("." in repr(value) or "e" in repr(value) or "n" in repr(value)) else repr(value) + ".0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(ros_arg_value(v) for v in value) + "]"
    return json.dumps(str(value))


def wait_until(
    predicate: Callable[[], Any], timeout: float = DEFAULT_TIMEOUT, what: str = "condition",
    interval: float = 0.01,
) -> Any:
    """Poll ``predicate`` until it returns a truthy value; TimeoutError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        time.sleep(interval)


def fastdds_shm_clean() -> None:
    """Remove Fast DDS shared-memory segments whose owners are gone (after a SIGKILL)."""
    tool = VENV_BIN / "fastdds"
    if tool.exists():
        subprocess.run([str(tool), "shm", "clean"], capture_output=True, timeout=30, check=False)


class NodeProcess:
    """A gmmkvs_ros node (or any module) run as a child process on a private domain.

    Parameters
    ----------
    module : str
        Node module under ``gmmkvs_ros.ros.nodes`` (e.g. ``"sim_arm"``) or a full dotted
        module name.
    domain_id : int
        ROS_DOMAIN_ID of the child.
    params : mapping, optional
        ``-p name:=value`` overrides (after the params file).
    params_file : path or None
        Defaults to ``config/gmmkvs.yaml``; pass ``False`` for none.
    ros_args : sequence of str
        Extra arguments after ``--ros-args`` (e.g. remaps).
    log_dir : path, optional
        Where the captured output goes (default: a temp dir).
    """

    def __init__(
        self,
        module: str,
        domain_id: int,
        *,
        params: Mapping[str, Any] | None = None,
        params_file: str | os.PathLike | bool | None = None,
        ros_args: Sequence[str] = (),
        log_dir: str | os.PathLike | None = None,
        env: Mapping[str, str] | None = None,
        cwd: str | os.PathLike | None = None,
    ) -> None:
        self.module = module if "." in module else f"gmmkvs_ros.ros.nodes.{module}"
        cmd = [sys.executable, "-m", self.module, "--ros-args"]
        if params_file is None:
            params_file = CONFIG
        if params_file:
            cmd += ["--params-file", str(params_file)]
        for k, v in (params or {}).items():
            cmd += ["-p", f"{k}:={ros_arg_value(v)}"]
        cmd += list(ros_args)
        self.cmd = cmd
        log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="gmmkvs_node_"))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{self.module.rsplit('.', 1)[-1]}_{os.getpid()}_{id(self)}.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            cmd, stdout=self._log, stderr=subprocess.STDOUT, env=ros_env(domain_id, env),
            cwd=str(cwd) if cwd else None, start_new_session=True,
        )

    @property
    def pid(self) -> int:
        """Process id of the child."""
        return self.proc.pid

    def alive(self) -> bool:
        """True while the child runs."""
        return self.proc.poll() is None

    def output(self) -> str:
        """Everything the child printed so far (stdout and stderr)."""
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float = DEFAULT_TIMEOUT) -> int:
        """Exit status once the child ends; TimeoutError (with its output) if it does not."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise TimeoutError(
                f"{self.module} still running after {timeout} s; output:\n{self.output()}"
            ) from None

    def terminate(self, timeout: float = DEFAULT_TIMEOUT) -> int:
        """Send SIGTERM and return the exit status (kills and raises if it hangs)."""
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.wait(timeout)
        except TimeoutError:
            self.kill()
            raise

    def interrupt(self, timeout: float = DEFAULT_TIMEOUT) -> int:
        """Send SIGINT (Ctrl-C) and return the exit status (kills and raises if it hangs)."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.wait(timeout)
        except TimeoutError:
            self.kill()
            raise

    def kill(self) -> None:
        """SIGKILL the child and clean the shared-memory files it leaves behind."""
        if self.alive():
            self.proc.kill()
            self.proc.wait(timeout=10)
        fastdds_shm_clean()

    def close(self) -> None:
        """End the child if it still runs (SIGTERM, then SIGKILL) and close the log."""
        try:
            if self.alive():
                self.terminate()
        except TimeoutError:
            pass
        finally:
            self._log.close()

    def __enter__(self) -> "NodeProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_command(
    argv: Sequence[str], domain_id: int, timeout: float = 60.0, env: Mapping[str, str] | None = None,
    module: str = "gmmkvs_ros.cli",
) -> subprocess.CompletedProcess:
    """Run ``python -m MODULE ARGV`` (default: the ``gmmkvs`` CLI) on the domain."""
    return subprocess.run(
        [sys.executable, "-m", module, *argv], capture_output=True, text=True,
        timeout=timeout, env=ros_env(domain_id, env), check=False,
    )


class Collector:
    """Messages received on one topic, with bounded waits. Thread-safe."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self.stamps: list[float] = []  # monotonic receive times
        self._cond = threading.Condition()

    def _add(self, msg: Any) -> None:
        with self._cond:
            self.messages.append(msg)
            self.stamps.append(time.monotonic())
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self.messages)

    def clear(self) -> None:
        """Forget what was received."""
        with self._cond:
            self.messages.clear()
            self.stamps.clear()

    def last(self) -> Any:
        """The newest message (IndexError when none)."""
        with self._cond:
            return self.messages[-1]

    def wait_for(
        self, predicate: Callable[[list[Any]], Any] | int = 1, timeout: float = DEFAULT_TIMEOUT,
        what: str = "messages",
    ) -> Any:
        """Wait until ``predicate(messages)`` is truthy (an int n means ``len >= n``)."""
        if isinstance(predicate, int):
            n = predicate
            predicate = lambda msgs: len(msgs) >= n  # noqa: E731
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate(self.messages)
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(
                        f"timed out after {timeout:.1f} s waiting for {what} "
                        f"({len(self.messages)} received)"
                    )
                self._cond.wait(min(remaining, 0.1))


class Probe:
    """A test node in its own rclpy Context, spun by an executor in a thread.

    Parameters
    ----------
    domain_id : int
        Domain of the graph under test.
    name : str
        Node name of the probe.
    """

    def __init__(self, domain_id: int, name: str = "gmmkvs_test_probe") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(domain_id),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.context)
        # Single-threaded on purpose: rclpy's MultiThreadedExecutor busy-waits while a ready
        # message waits for its callback group, and with /joint_states at 200 Hz it starved
        # the collectors (probe saw 10-23 Hz, large stamp gaps) on this 2-core machine.
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[tuple[Any, str], Any] = {}
        self._thread = threading.Thread(target=self._spin, name=f"{name}-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def subscribe(self, msg_type: Any, topic: str, qos: Any = 100, raw: bool = False) -> Collector:
        """Subscribe ``topic`` and return a :class:`Collector` of what arrives."""
        col = Collector()
        self.node.create_subscription(msg_type, topic, col._add, qos, raw=raw)
        return col

    def publisher(self, msg_type: Any, topic: str, qos: Any = 10) -> Any:
        """A publisher on ``topic`` (reliable, depth ``qos`` unless a QoSProfile is given)."""
        return self.node.create_publisher(msg_type, topic, qos)

    def wait_for_subscribers(self, publisher: Any, n: int = 1, timeout: float = DEFAULT_TIMEOUT) -> None:
        """Wait until ``publisher`` has matched at least ``n`` subscriptions."""
        wait_until(lambda: publisher.get_subscription_count() >= n, timeout,
                   f"{n} subscriber(s) on {publisher.topic_name}")

    def wait_for_publishers(self, topic: str, n: int = 1, timeout: float = DEFAULT_TIMEOUT) -> None:
        """Wait until ``topic`` has at least ``n`` publishers in the graph."""
        wait_until(lambda: self.node.count_publishers(topic) >= n, timeout,
                   f"{n} publisher(s) on {topic}")

    def client(self, srv_type: Any, name: str, timeout: float = DEFAULT_TIMEOUT) -> Any:
        """A service client for ``name`` whose server is available (cached per name)."""
        key = (srv_type, name)
        cli = self._clients.get(key)
        if cli is None:
            cli = self.node.create_client(srv_type, name)
            self._clients[key] = cli
        if not cli.wait_for_service(timeout_sec=max(5.0, timeout)):
            raise TimeoutError(f"service {name} not available after {max(5.0, timeout):.1f} s")
        return cli

    def call(self, srv_type: Any, name: str, request: Any = None, timeout: float = DEFAULT_TIMEOUT) -> Any:
        """Call service ``name`` and return its response (TimeoutError if none comes)."""
        cli = self.client(srv_type, name, timeout)
        done = threading.Event()
        future = cli.call_async(request if request is not None else srv_type.Request())
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            cli.remove_pending_request(future)
            raise TimeoutError(f"service {name} did not answer within {timeout:.1f} s")
        return future.result()

    def trigger(self, name: str, timeout: float = DEFAULT_TIMEOUT) -> Any:
        """Call a std_srvs/Trigger service; returns the response."""
        from std_srvs.srv import Trigger

        return self.call(Trigger, name, timeout=timeout)

    def set_parameters(self, node_name: str, values: Mapping[str, Any], timeout: float = DEFAULT_TIMEOUT) -> list:
        """Set parameters of a remote node; returns the SetParametersResult list."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        name = node_name if node_name.startswith("/") else "/" + node_name
        return list(self.call(SetParameters, f"{name}/set_parameters", req, timeout).results)

    def get_parameters(self, node_name: str, names: Iterable[str], timeout: float = DEFAULT_TIMEOUT) -> dict:
        """Values of remote parameters as Python objects."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        names = list(names)
        name = node_name if node_name.startswith("/") else "/" + node_name
        resp = self.call(GetParameters, f"{name}/get_parameters", GetParameters.Request(names=names), timeout)
        return {n: parameter_value_to_python(v) for n, v in zip(names, resp.values)}

    def close(self) -> None:
        """Stop the executor, join its thread, destroy the node and shut the context down."""
        import rclpy

        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=10.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "Probe":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
