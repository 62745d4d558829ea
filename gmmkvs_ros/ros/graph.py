"""One harness for a real ROS 2 graph on loopback DDS: the demo, the tests and the benches.

* :func:`allocate_domain_id` / :func:`release_domain_id`: a ROS_DOMAIN_ID that no other
  process using this module holds (a lock file per id in the temp dir), never one of the
  :data:`RESERVED_DOMAIN_IDS` (``make demo``'s and the benchmarks' fixed ids);
* :func:`ros_env` (a child's environment) and :func:`use_loopback` (this process's): always
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the domain;
* :class:`NodeProcess`: a node run as ``python -m gmmkvs_ros.ros.nodes.X --ros-args ...``
  with its output captured in a log file; signals, exit status, output;
* :class:`NodeGroup`: the node processes of one graph, started together, waited for
  (services, topics) and always stopped together (SIGTERM, then SIGKILL);
* :class:`GraphNode`: a client node in a private rclpy Context whose executor spins in a
  thread (shut down and joined on close), with bounded waits, collecting subscriptions,
  service calls and remote parameter access;
* :func:`fastdds_shm_clean`: removes Fast DDS shared-memory files of killed processes.

Waits poll a condition with a deadline and raise :class:`TimeoutError` naming what was
awaited; nothing sleeps a fixed time hoping the graph is ready. rclpy is imported only
by :class:`GraphNode` (and :func:`latched_qos`), so the process helpers work before the
environment of this process is set.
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

#: Default deadline (s) of the waits: discovery takes up to ~3 s; CI machines are shared.
DEFAULT_TIMEOUT = 15.0

#: ``make demo``'s ROS_DOMAIN_ID (Makefile DEMO_DOMAIN_ID).
DEMO_DOMAIN_ID = 37
#: Ids :func:`allocate_domain_id` never returns: the demo's and the fixed ids of the graph
#: benchmarks (bench/_common.py BENCH_DOMAIN_IDS), which may run on the same machine.
RESERVED_DOMAIN_IDS = frozenset({DEMO_DOMAIN_ID, 88, 89, 90, 91, 92})

_LOCK_DIR = Path(tempfile.gettempdir()) / "gmmkvs_ros_domains"
_held_locks: dict[int, int] = {}


# --------------------------------------------------------------------------- environment
def allocate_domain_id() -> int:
    """A ROS_DOMAIN_ID in 1..100, not reserved, held (lock file) until release or exit.

    Each call returns a new id, so each test module can have its own graph, and parallel
    runs on one machine (that use this function) never share a domain.
    """
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = os.getpid() % 100
    for i in range(100):
        dom = (start + i) % 100 + 1
        if dom in RESERVED_DOMAIN_IDS or dom in _held_locks:
            continue
        fd = os.open(_LOCK_DIR / f"{dom}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held_locks[dom] = fd
        return dom
    raise RuntimeError("all ROS domain ids 1..100 are held by other processes")


def release_domain_id(domain_id: int) -> None:
    """Give back an id from :func:`allocate_domain_id` (optional; exit releases too)."""
    fd = _held_locks.pop(domain_id, None)
    if fd is not None:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def ros_env(domain_id: int, extra: Mapping[str, str] | None = None,
            base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process that may start rclpy: loopback only, own domain.

    ``base`` (default ``os.environ``) is copied; ``extra`` is applied last.
    """
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; conflicts are logged as warnings
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONUNBUFFERED"] = "1"
    if extra:
        env.update(extra)
    return env


def use_loopback(domain_id: int) -> None:
    """Set the loopback DDS variables in THIS process (before it starts rclpy)."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(int(domain_id))
    os.environ.pop("ROS_LOCALHOST_ONLY", None)


def ros_arg_value(value: Any) -> str:
    """A Python value as the YAML text of a ``-p name:=value`` override."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(ros_arg_value(v) for v in value) + "]"
    return json.dumps(str(value))


def wait_until(predicate: Callable[[], Any], timeout: float = DEFAULT_TIMEOUT,
               what: str = "condition", interval: float = 0.01) -> Any:
    """Poll ``predicate`` until it returns a truthy value; TimeoutError after ``timeout`` s."""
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
    tool = Path(sys.executable).parent / "fastdds"
    if tool.exists():
        subprocess.run([str(tool), "shm", "clean"], capture_output=True, timeout=30, check=False)


def latched_qos(depth: int = 1) -> Any:
    """Reliable, transient-local QoS (what the nodes' latched topics offer)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# --------------------------------------------------------------------------- processes
class NodeProcess:
    """A gmmkvs_ros node (or any module) run as a child process on a private domain.

    The child runs in its own session, so a Ctrl-C in the terminal reaches only the
    parent, which then stops its children in order and checks their exit status.

    Parameters
    ----------
    module : str
        Node module under ``gmmkvs_ros.ros.nodes`` (e.g. ``"sim_arm"``) or a full dotted
        module name.
    domain_id : int
        ROS_DOMAIN_ID of the child.
    params : mapping, optional
        ``-p name:=value`` overrides (after the params file).
    params_file : path, optional
        ``--params-file`` of the child (none by default).
    ros_args : sequence of str
        Extra arguments after ``--ros-args`` (e.g. remaps).
    log_dir : path, optional
        Where the captured output goes (default: a new temp dir).
    log_name : str, optional
        File name of the log (default: unique per process).
    env : mapping, optional
        Extra environment variables of the child.
    cwd : path, optional
        Working directory of the child.
    """

    def __init__(self, module: str, domain_id: int, *, params: Mapping[str, Any] | None = None,
                 params_file: str | os.PathLike | None = None, ros_args: Sequence[str] = (),
                 log_dir: str | os.PathLike | None = None, log_name: str | None = None,
                 env: Mapping[str, str] | None = None, cwd: str | os.PathLike | None = None) -> None:
        self.module = module if "." in module else f"gmmkvs_ros.ros.nodes.{module}"
        self.name = self.module.rsplit(".", 1)[-1]
        self.domain_id = int(domain_id)
        cmd = [sys.executable, "-m", self.module, "--ros-args"]
        if params_file:
            cmd += ["--params-file", str(params_file)]
        for k, v in (params or {}).items():
            cmd += ["-p", f"{k}:={ros_arg_value(v)}"]
        cmd += list(ros_args)
        self.cmd = cmd
        log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="gmmkvs_node_"))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / (log_name or f"{self.name}_{os.getpid()}_{id(self)}.log")
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            cmd, stdout=self._log, stderr=subprocess.STDOUT, env=ros_env(domain_id, env),
            cwd=str(cwd) if cwd else None, start_new_session=True,
        )

    @property
    def pid(self) -> int:
        """Process id of the child."""
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        """Exit status once the child ended, else None."""
        return self.proc.poll()

    def alive(self) -> bool:
        """True while the child runs."""
        return self.proc.poll() is None

    def output(self) -> str:
        """Everything the child printed so far (stdout and stderr)."""
        if not self._log.closed:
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

    def exit_status(self, timeout: float = 60.0) -> tuple[int, str]:
        """Wait for a child that is expected to exit by itself: (status, output); closes it."""
        try:
            rc = self.wait(timeout)
            return rc, self.output()
        finally:
            self.close()

    def signal(self, sig: int, timeout: float = DEFAULT_TIMEOUT) -> int:
        """Send ``sig`` and return the exit status (kills and raises if it hangs)."""
        if self.alive():
            self.proc.send_signal(sig)
        try:
            return self.wait(timeout)
        except TimeoutError:
            self.kill()
            raise

    def terminate(self, timeout: float = DEFAULT_TIMEOUT) -> int:
        """SIGTERM; the exit status (kills and raises if it hangs)."""
        return self.signal(signal.SIGTERM, timeout)

    def interrupt(self, timeout: float = DEFAULT_TIMEOUT) -> int:
        """SIGINT (Ctrl-C); the exit status (kills and raises if it hangs)."""
        return self.signal(signal.SIGINT, timeout)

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


class NodeGroup:
    """The node processes of one graph: started together, stopped together.

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID of every node.
    log_dir : path, optional
        Folder of the logs (one per node).
    params_file : path, optional
        Default ``--params-file`` of the nodes started by :meth:`start`.
    env : mapping, optional
        Extra environment of every node.
    """

    def __init__(self, domain_id: int, *, log_dir: str | os.PathLike | None = None,
                 params_file: str | os.PathLike | None = None,
                 env: Mapping[str, str] | None = None) -> None:
        self.domain_id = int(domain_id)
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="gmmkvs_graph_"))
        self.params_file = params_file
        self.env = dict(env or {})
        self.procs: dict[str, NodeProcess] = {}

    def start(self, module: str, *, key: str | None = None, **kwargs: Any) -> NodeProcess:
        """Start a node (:class:`NodeProcess` keyword arguments); stored under ``key``."""
        key = key or module.rsplit(".", 1)[-1]
        if key in self.procs:
            raise ValueError(f"a node {key!r} is already in this group")
        kwargs.setdefault("params_file", self.params_file)
        kwargs.setdefault("log_dir", self.log_dir)
        kwargs.setdefault("log_name", f"{key}.log")
        kwargs["env"] = {**self.env, **(kwargs.get("env") or {})}
        proc = NodeProcess(module, self.domain_id, **kwargs)
        self.procs[key] = proc
        return proc

    def __getitem__(self, key: str) -> NodeProcess:
        return self.procs[key]

    def outputs(self, tail: int = 4000) -> str:
        """The end of every node's output, headed by its name."""
        return "\n".join(f"--- {k} (pid {p.pid}):\n{p.output()[-tail:]}" for k, p in self.procs.items())

    def check_alive(self) -> None:
        """RuntimeError naming the first node that exited, with its output."""
        for key, proc in self.procs.items():
            if not proc.alive():
                raise RuntimeError(f"{key} exited with status {proc.returncode}:\n"
                                   f"{proc.output()[-2000:]}")

    def wait_ready(self, client: "GraphNode", services: Iterable[str] = (),
                   publishers: Iterable[str] = (), timeout: float = 30.0) -> None:
        """Wait for std_srvs/Trigger ``services`` and topic ``publishers``.

        On a timeout or a node that died the group is stopped and RuntimeError carries
        every node's output (a fixture that fails to start leaves nothing running).
        """
        try:
            client.wait_for_services(services, timeout)
            for topic in publishers:
                client.wait_for_publishers(topic, 1, timeout)
            self.check_alive()
        except (TimeoutError, RuntimeError) as err:
            out = self.outputs()
            self.stop()
            raise RuntimeError(f"nodes did not come up ({err}):\n{out}") from None

    def stop(self, timeout: float = DEFAULT_TIMEOUT, sig: int = signal.SIGTERM) -> dict[str, int | None]:
        """Signal every node at once, then wait for all within ``timeout`` s.

        Returns the exit status per node, None for a node that had to be SIGKILLed.
        """
        for proc in self.procs.values():
            if proc.alive():
                proc.proc.send_signal(sig)
        deadline = time.monotonic() + timeout
        codes: dict[str, int | None] = {}
        killed = False
        for key, proc in self.procs.items():
            try:
                codes[key] = proc.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.proc.kill()
                proc.proc.wait(timeout=10)
                codes[key] = None
                killed = True
            proc._log.close()
        if killed:  # SIGKILL leaves Fast DDS shared-memory files behind
            fastdds_shm_clean()
        return codes

    def __enter__(self) -> "NodeGroup":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_command(argv: Sequence[str], domain_id: int, timeout: float = 60.0,
                env: Mapping[str, str] | None = None,
                module: str = "gmmkvs_ros.cli") -> subprocess.CompletedProcess:
    """Run ``python -m MODULE ARGV`` (default: the ``gmmkvs`` CLI) on the domain."""
    return subprocess.run(
        [sys.executable, "-m", module, *argv], capture_output=True, text=True,
        timeout=timeout, env=ros_env(domain_id, env), check=False,
    )


# --------------------------------------------------------------------------- client node
class Collector:
    """Messages received on one topic (with monotonic receive times), bounded waits."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self.stamps: list[float] = []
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

    def wait_for(self, predicate: Callable[[list[Any]], Any] | int = 1,
                 timeout: float = DEFAULT_TIMEOUT, what: str = "messages") -> Any:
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
                    raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what} "
                                       f"({len(self.messages)} received)")
                self._cond.wait(min(remaining, 0.1))


class GraphNode:
    """A client node in its own rclpy Context, spun by an executor in a thread.

    Parameters
    ----------
    domain_id : int
        Domain of the graph.
    name : str
        Node name.
    threads : int
        1: a SingleThreadedExecutor (the default: rclpy's MultiThreadedExecutor busy-waits
        while a ready message waits for its callback group, and with /joint_states at
        200 Hz it starved collectors to 10-23 Hz on a 2-core machine); more: a
        MultiThreadedExecutor with that many threads (callbacks that block on a service).
    """

    def __init__(self, domain_id: int, name: str = "gmmkvs_graph_client", threads: int = 1) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.domain_id = int(domain_id)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.context)
        self.executor = (SingleThreadedExecutor(context=self.context) if threads <= 1
                         else MultiThreadedExecutor(num_threads=threads, context=self.context))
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

    # -- topics ------------------------------------------------------------------------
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

    # -- services ----------------------------------------------------------------------
    def client(self, srv_type: Any, name: str, timeout: float = DEFAULT_TIMEOUT) -> Any:
        """A service client for ``name`` whose server is available (cached per name).

        The server is waited for at least 5 s, whatever ``timeout`` (discovery of a new
        client's reply path can take seconds on a loaded machine).
        """
        key = (srv_type, name)
        cli = self._clients.get(key)
        if cli is None:
            cli = self.node.create_client(srv_type, name)
            self._clients[key] = cli
        wait = max(5.0, timeout)
        if not cli.wait_for_service(timeout_sec=wait):
            raise TimeoutError(f"service {name} not available after {wait:.1f} s")
        return cli

    def wait_for_services(self, names: Iterable[str], timeout: float = DEFAULT_TIMEOUT) -> None:
        """Wait (one deadline for all) until every std_srvs/Trigger service is served."""
        from std_srvs.srv import Trigger

        deadline = time.monotonic() + timeout
        for name in names:
            self.client(Trigger, name, deadline - time.monotonic())

    def call(self, srv_type: Any, name: str, request: Any = None, timeout: float = DEFAULT_TIMEOUT,
             server_timeout: float | None = None) -> Any:
        """Call service ``name`` and return its response (TimeoutError if none comes).

        ``server_timeout`` (default ``timeout``) bounds the wait for the server.
        """
        cli = self.client(srv_type, name, timeout if server_timeout is None else server_timeout)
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

    def set_parameters(self, node_name: str, values: Mapping[str, Any],
                       timeout: float = DEFAULT_TIMEOUT) -> list:
        """Set parameters of a remote node; returns the SetParametersResult list."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        name = node_name if node_name.startswith("/") else "/" + node_name
        return list(self.call(SetParameters, f"{name}/set_parameters", req, timeout).results)

    def get_parameters(self, node_name: str, names: Iterable[str],
                       timeout: float = DEFAULT_TIMEOUT) -> dict:
        """Values of remote parameters as Python objects."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        names = list(names)
        name = node_name if node_name.startswith("/") else "/" + node_name
        resp = self.call(GetParameters, f"{name}/get_parameters",
                         GetParameters.Request(names=names), timeout)
        return {n: parameter_value_to_python(v) for n, v in zip(names, resp.values)}

    # -- lifetime ----------------------------------------------------------------------
    def close(self) -> None:
        """Stop the executor, join its thread, destroy the node and shut the context down."""
        import rclpy

        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=10.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "GraphNode":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
