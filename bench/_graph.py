"""Real-graph plumbing for the node benchmarks: node processes, a client node, load.

The processes and the client node are the library's graph harness
(:mod:`gmmkvs_ros.ros.graph`, also used by ``make demo`` and the tests); this module adds
what only a benchmark measures: RSS and CPU of each node process, a fixed-rate
/joint_states load and bag counting. Every node under test runs as its own process
(``python -m gmmkvs_ros.ros.nodes.NAME --ros-args --params-file ...``), so its CPU and
peak RSS are its own; the benchmark process holds one client node. All processes use
loopback-only DDS and a bench-specific ROS_DOMAIN_ID: create :class:`GraphClient` only
after :func:`_common.force_ros_env`.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
import time
from typing import Any, Callable

import numpy as np

from _common import REPO_ROOT
from gmmkvs_ros.ros import graph

try:
    import psutil
except ImportError:  # pragma: no cover - psutil is in the bench extra
    psutil = None


# --------------------------------------------------------------------------- processes
_STARTED: list["NodeProcess"] = []


def _stop_all_started() -> None:
    for p in list(_STARTED):
        try:
            p.stop(timeout=5)
        except Exception:  # best effort at interpreter exit
            pass


atexit.register(_stop_all_started)


class NodeProcess:
    """One node in its own process (:class:`gmmkvs_ros.ros.graph.NodeProcess`), with its
    RSS and CPU sampled in the background.

    Parameters
    ----------
    module : str
        Node module under ``gmmkvs_ros.ros.nodes`` (e.g. ``"generator"``).
    params : dict
        ROS parameters, written to a params file under the ``/**`` wildcard.
    domain_id : int
        ROS_DOMAIN_ID of the process.
    workdir : str
        Folder for the params file and the process's log.
    sample_period : float
        Seconds between RSS samples.
    """

    def __init__(self, module: str, params: dict[str, Any], domain_id: int, workdir: str,
                 sample_period: float = 0.05) -> None:
        self.module = module
        self.params = params
        self.domain_id = domain_id
        self.workdir = workdir
        self.sample_period = sample_period
        self.node: graph.NodeProcess | None = None
        self.rss_samples: list[tuple[float, int]] = []
        self._stop_sampling = threading.Event()
        self._sampler: threading.Thread | None = None
        self.returncode: int | None = None
        self.log_path = os.path.join(workdir, f"{module}.log")

    @property
    def proc(self):
        """The child's subprocess.Popen (None before :meth:`start`)."""
        return None if self.node is None else self.node.proc

    def start(self) -> "NodeProcess":
        import yaml

        os.makedirs(self.workdir, exist_ok=True)
        pfile = os.path.join(self.workdir, f"{self.module}_params.yaml")
        with open(pfile, "w", encoding="utf-8") as f:
            yaml.safe_dump({"/**": {"ros__parameters": self.params}}, f)
        self.node = graph.NodeProcess(self.module, self.domain_id, params_file=pfile,
                                      log_dir=self.workdir, log_name=f"{self.module}.log",
                                      cwd=REPO_ROOT)
        self._sampler = threading.Thread(target=self._sample, daemon=True)
        self._sampler.start()
        _STARTED.append(self)
        return self

    def _sample(self) -> None:
        if psutil is None or self.proc is None:
            return
        try:
            p = psutil.Process(self.proc.pid)
        except psutil.Error:
            return
        while not self._stop_sampling.is_set():
            try:
                self.rss_samples.append((time.perf_counter(), p.memory_info().rss))
            except psutil.Error:
                return
            self._stop_sampling.wait(self.sample_period)

    def alive(self) -> bool:
        return self.node is not None and self.node.alive()

    def cpu_seconds(self) -> float:
        """User + system CPU seconds used by the process so far."""
        if psutil is None or not self.alive():
            return float("nan")
        t = psutil.Process(self.proc.pid).cpu_times()
        return float(t.user + t.system)

    def rss(self) -> int:
        if psutil is None or not self.alive():
            return 0
        return int(psutil.Process(self.proc.pid).memory_info().rss)

    def peak_rss_mib(self, since: float | None = None) -> float:
        s = [r for (t, r) in self.rss_samples if since is None or t >= since]
        return float(max(s) / 2**20) if s else float("nan")

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait; SIGKILL if it does not exit (and say so in the return code)."""
        if self.node is None:
            return None
        try:
            self.node.signal(signal.SIGINT, timeout)
        except TimeoutError:
            pass  # killed (and shared memory cleaned) by signal()
        self._stop_sampling.set()
        if self._sampler is not None:
            self._sampler.join(2)
        self.returncode = self.node.returncode
        self.node.close()
        if self in _STARTED:
            _STARTED.remove(self)
        return self.returncode

    def log_tail(self, n: int = 1500) -> str:
        try:
            with open(self.log_path, encoding="utf-8", errors="replace") as f:
                return f.read()[-n:]
        except OSError:
            return ""


# --------------------------------------------------------------------------- client
class GraphClient(graph.GraphNode):
    """The benchmark's client node (:class:`gmmkvs_ros.ros.graph.GraphNode`, 3 executor
    threads), with the timing Trigger call the benchmarks report."""

    def __init__(self, name: str = "bench_client", domain_id: int | None = None) -> None:
        if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
            raise RuntimeError("refusing to start rclpy without ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST")
        # The node processes get their domain explicitly; the client must be on the same one.
        if domain_id is not None and os.environ.get("ROS_DOMAIN_ID") != str(int(domain_id)):
            raise RuntimeError(f"client ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} but the nodes "
                               f"run on {domain_id}; call force_ros_env({domain_id}) first")
        super().__init__(int(os.environ["ROS_DOMAIN_ID"]), name, threads=3)

    def wait_for_service(self, service: str, timeout: float = 20.0) -> bool:
        try:
            self.wait_for_services([service], timeout)
        except TimeoutError:
            return False
        return True

    def call_trigger(self, service: str, timeout: float = 60.0) -> tuple[bool, str, float]:
        """Call a std_srvs/Trigger service; returns (success, message, seconds)."""
        t0 = time.perf_counter()
        try:
            res = self.trigger(service, timeout=timeout)
        except TimeoutError as err:
            return False, f"no answer from {service} ({err})", time.perf_counter() - t0
        return bool(res.success), str(res.message), time.perf_counter() - t0


def parse_fields(message: str) -> dict[str, Any]:
    """JSON fields of a Trigger message ("headline | {json}"), {} when there are none."""
    from gmmkvs_ros.ros.conversions import parse_trigger_message

    return parse_trigger_message(message)


# --------------------------------------------------------------------------- load
class JointStatePublisher:
    """Publishes sensor_msgs/JointState at a fixed rate from its own thread.

    Deadlines are absolute (t0 + i / rate), so the average rate holds even when one
    sleep overshoots; ``count`` is the number of messages actually published.

    Parameters
    ----------
    client : GraphClient
    rate : float
        Messages per second.
    positions : callable or ndarray, shape (6,)
        Fixed pose, or ``f(t) -> (6,)`` for a moving one.
    depth : int
        Publisher history depth (reliable); deep so nothing is dropped at the source.
    """

    def __init__(self, client: GraphClient, rate: float, positions: Any, topic: str = "/joint_states",
                 depth: int = 1000, joint_names: tuple[str, ...] | None = None) -> None:
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        if joint_names is None:
            from gmmkvs_ros.data.arm import JOINT_NAMES
            joint_names = tuple(JOINT_NAMES)
        self.client = client
        self.rate = float(rate)
        self.positions = positions
        self.joint_names = list(joint_names)
        qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.pub = client.node.create_publisher(JointState, topic, qos)
        self._msg_type = JointState
        self.count = 0
        self.late = 0
        self.first_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._limit: int | None = None
        self.finished = threading.Event()

    def wait_for_subscribers(self, n: int = 1, timeout: float = 20.0) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.pub.get_subscription_count() >= n:
                return True
            time.sleep(0.05)
        return False

    def start(self, n_messages: int | None = None) -> None:
        self._limit = n_messages
        self._stop.clear()
        self.finished.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.rate
        t0 = time.perf_counter()
        i = 0
        msg = self._msg_type()
        msg.name = self.joint_names
        msg.velocity = [0.0] * len(self.joint_names)
        clock = self.client.node.get_clock()
        while not self._stop.is_set() and (self._limit is None or i < self._limit):
            deadline = t0 + i * period
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            elif now - deadline > period:
                self.late += 1
            t = time.perf_counter() - t0
            q = self.positions(t) if callable(self.positions) else self.positions
            now_t = clock.now()
            msg.header.stamp = now_t.to_msg()
            if i == 0:
                self.first_stamp_ns = now_t.nanoseconds
            self.last_stamp_ns = now_t.nanoseconds
            msg.position = [float(v) for v in q]
            self.pub.publish(msg)
            i += 1
            self.count = i
        self.finished.set()

    def stop(self) -> int:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
        return self.count


class Collector:
    """Subscription that stores (arrival perf_counter time, message) pairs."""

    def __init__(self, client: GraphClient, msg_type: Any, topic: str, depth: int = 100,
                 reliable: bool = True, latched: bool = False) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        self.items: list[tuple[float, Any]] = []
        self._cond = threading.Condition()
        self.sub = client.node.create_subscription(msg_type, topic, self._cb, qos)

    def _cb(self, msg: Any) -> None:
        with self._cond:
            self.items.append((time.perf_counter(), msg))
            self._cond.notify_all()

    def wait_count(self, n: int, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: len(self.items) >= n, timeout)


def summary_ms(samples_s: list[float] | np.ndarray) -> dict[str, float]:
    """Median / p95 / max of latencies given in seconds, in milliseconds."""
    a = np.asarray(samples_s, float) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "min_ms": float(a.min()), "max_ms": float(a.max())}


# --------------------------------------------------------------------------- bags
def _bag_messages(bag_dir: str, topic: str):
    """The mcap Message records on ``topic`` in every .mcap file of a bag directory (or one
    file), by mcap's non-seeking stream reader, so a bag without a summary still reads."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    files = sorted(os.path.join(bag_dir, f) for f in os.listdir(bag_dir) if f.endswith(".mcap")) \
        if os.path.isdir(bag_dir) else [bag_dir]
    for path in files:
        channels: dict[int, str] = {}
        with open(path, "rb") as f:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message) and channels.get(rec.channel_id) == topic:
                    yield rec


def count_bag_messages(bag_dir: str, topic: str = "/joint_states") -> int:
    """Messages on ``topic`` in a bag directory (every .mcap file)."""
    return sum(1 for _ in _bag_messages(bag_dir, topic))


def bag_stamps(bag_dir: str, topic: str = "/joint_states") -> np.ndarray:
    """Header stamps (ns) of the JointState messages of a bag, read from the raw CDR.

    sensor_msgs/JointState CDR starts with the 4-byte encapsulation header, then
    header.stamp (int32 sec, uint32 nanosec, little-endian for CDR_LE).
    """
    import struct

    out = []
    for rec in _bag_messages(bag_dir, topic):
        little = rec.data[1] in (1, 3)  # CDR_LE / PL_CDR_LE
        sec, nsec = struct.unpack_from("<iI" if little else ">iI", rec.data, 4)
        out.append(sec * 1_000_000_000 + nsec)
    return np.asarray(out, dtype=np.int64)


def find_bag(demo_dir: str, fields: dict[str, Any], before: set[str]) -> str | None:
    """The bag a recorder ~/stop answered about: by the path/name in its fields, else the new one."""
    for key in ("path", "bag", "bag_path", "bag_dir"):
        v = fields.get(key)
        if isinstance(v, str) and os.path.exists(os.path.expanduser(v)):
            return os.path.expanduser(v)
    name = fields.get("name")
    if isinstance(name, str) and os.path.isdir(os.path.join(demo_dir, name)):
        return os.path.join(demo_dir, name)
    new = sorted(set(os.listdir(demo_dir)) - before) if os.path.isdir(demo_dir) else []
    new = [n for n in new if os.path.isdir(os.path.join(demo_dir, n)) and not n.startswith(".")]
    return os.path.join(demo_dir, new[-1]) if new else None


def record_once(client: "GraphClient", recorder: NodeProcess, demo_dir: str, rate: float,
                duration: float, drain: float = 2.0,
                during: Callable[[], Any] | None = None) -> dict[str, Any]:
    """One demonstration: ~/start, publish /joint_states at ``rate`` for ``duration`` s, ~/stop.

    ``during`` (optional) is called once the publishing has started (e.g. a ~/train call)
    and its return value is stored under "during".

    Returns
    -------
    dict
        published, recorded, lost, achieved publish rate, recorder CPU % of one core over
        the publishing window, RSS before/after (MiB), the bag path and the service answers.
    """
    before = set(os.listdir(demo_dir)) if os.path.isdir(demo_dir) else set()
    ok, msg, _ = client.call_trigger("/recorder/start", timeout=10)
    if not ok:
        raise RuntimeError(f"recorder ~/start failed: {msg}")
    pub = JointStatePublisher(
        client, rate, lambda t: 0.3 * np.sin(2 * np.pi * 0.2 * t + np.arange(6)) + np.array(
            [0.0, -0.26, 1.74, 0.43, 1.57, 0.0]))
    if not pub.wait_for_subscribers(1, 15):
        raise RuntimeError("recorder did not subscribe /joint_states within 15 s")
    rss0 = recorder.rss()
    cpu0 = recorder.cpu_seconds()
    t0 = time.perf_counter()
    pub.start(n_messages=int(round(rate * duration)))
    during_result = during() if during is not None else None
    pub.finished.wait(duration * 3 + 10)
    published = pub.stop()
    t_pub = time.perf_counter() - t0
    cpu_pub = recorder.cpu_seconds() - cpu0
    time.sleep(drain)  # let the last messages arrive before stopping (reliable, deep queue)
    ok, stop_msg, stop_dt = client.call_trigger("/recorder/stop", timeout=60)
    if not ok:
        raise RuntimeError(f"recorder ~/stop failed: {stop_msg}")
    fields = parse_fields(stop_msg)
    bag = find_bag(demo_dir, fields, before)
    # Count by header stamp: only messages this run published (a previous run's
    # stragglers delivered late are counted apart, not as this run's data).
    stamps = bag_stamps(bag) if bag else np.zeros(0, np.int64)
    mine = ((stamps >= pub.first_stamp_ns) & (stamps <= pub.last_stamp_ns)) if (
        bag and pub.first_stamp_ns is not None) else np.zeros(0, bool)
    recorded = int(np.count_nonzero(mine)) if bag else -1
    client.node.destroy_publisher(pub.pub)
    return {"rate_hz": rate, "duration_s": duration, "published": published, "recorded": recorded,
            "lost": published - recorded if recorded >= 0 else None,
            "messages_in_bag": int(stamps.size), "from_earlier_runs": int(stamps.size - recorded)
            if bag else None, "duplicates": int(stamps[mine].size - np.unique(stamps[mine]).size)
            if bag else None,
            "achieved_rate_hz": published / t_pub if t_pub > 0 else None, "late_sends": pub.late,
            "recorder_cpu_percent": 100.0 * cpu_pub / t_pub if t_pub > 0 else None,
            "rss_before_mib": rss0 / 2**20, "rss_after_mib": recorder.rss() / 2**20,
            "bag": bag, "stop_response": stop_msg[:400], "stop_latency_s": stop_dt,
            "during": during_result}
