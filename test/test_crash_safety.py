"""Crash safety (issue 7 item 2): SIGKILL the recorder mid-demonstration, the learner mid-training.

Recorder: the demonstration finished before the kill is byte-identical afterwards; the
killed one is found as partial; ``gmmkvs recover DIR`` turns it into a valid bag that
rosbags and our reader read, losing at most the last second of what was published
before the kill; a second kill is recovered automatically by the recorder's next start.
Learner: a kill during training leaves the previous model file byte-identical (or, if
the kill came after the rename, a complete new model), never a torn file.
Fast DDS shared-memory files of killed processes are cleaned (NodeProcess.kill).
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros
pytest.importorskip("rclpy", reason="rclpy (ros extra) is not installed: node tests need a ROS graph")

import rosgraph as rg  # noqa: E402

from bad_bags import JOINTS, READY, motion, tree_digest, write_joint_bag  # noqa: E402

RATE = 200.0


class Streamer:
    """Publishes /joint_states at RATE Hz from a thread; remembers every stamp it sent."""

    def __init__(self, probe: "rg.Probe") -> None:
        from sensor_msgs.msg import JointState

        self._JS = JointState
        self.pub = probe.publisher(JointState, "/joint_states", 100)
        self.clock = probe.node.get_clock()
        self.sent: list[int] = []  # header stamps (ns) in publish order
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        i = 0
        t_next = time.monotonic()
        while not self._stop.is_set():
            i += 1
            msg = self._JS()
            now = self.clock.now()
            msg.header.stamp = now.to_msg()
            msg.name = list(JOINTS)
            phase = 0.5 * np.sin(0.5 * i / RATE)
            msg.position = [float(v) for v in READY + phase]
            msg.velocity = [0.0] * 6
            self.pub.publish(msg)
            with self._lock:
                self.sent.append(now.nanoseconds)
            t_next += 1.0 / RATE
            delay = t_next - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)  # pacing of the stream, not synchronisation

    def mark(self) -> int:
        with self._lock:
            return len(self.sent)

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(5.0)


def _recorder(domain, demo_dir: Path, log_dir: Path, name: str) -> "rg.NodeProcess":
    # A killed process's endpoints stay in DDS discovery until their lease expires, so a
    # restarted node gets a new name: a client must never match the dead server.
    return rg.NodeProcess("recorder", domain, params={"demo_dir": str(demo_dir)}, log_dir=log_dir,
                          ros_args=["-r", f"__node:={name}"])


def _wait_service(probe, name, proc):
    from std_srvs.srv import Trigger

    try:
        probe.client(Trigger, name, timeout=20.0)
    except TimeoutError:
        raise AssertionError(f"{name} not available:\n{proc.output()[-3000:]}")


def _subscriber_nodes(probe) -> set[str]:
    return {i.node_name for i in probe.node.get_subscriptions_info_by_topic("/joint_states")}


def _bag_stamps(bag: Path) -> list[int]:
    """Header stamps of every /joint_states message, read with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    return out


def _entries(d: Path) -> set[str]:
    return {p.name for p in d.iterdir()} if d.exists() else set()


def _complete(d: Path) -> set[str]:
    """Names of the complete bags directly under ``d`` (metadata.yaml present)."""
    return {p.name for p in d.iterdir() if (p / "metadata.yaml").is_file()}


def _finished_digest(d: Path, names: set[str]) -> dict[str, str]:
    return {n: tree_digest(d / n) for n in sorted(names)}


def test_recorder_sigkill_loses_at_most_a_second(domain, probe, tmp_path):
    from gmmkvs_ros.data.bag_metadata import find_partial_bags, is_partial_bag
    from gmmkvs_ros.data.demos import read_demonstration

    demo_dir = tmp_path / "demos"
    demo_dir.mkdir()
    stream = Streamer(probe)
    rec = _recorder(domain, demo_dir, tmp_path / "logs", "rec_crash_a")
    svc = "/rec_crash_a"
    try:
        _wait_service(probe, f"{svc}/start", rec)
        probe.wait_for_subscribers(stream.pub, 1)
        stream.start()
        # 1) a finished demonstration
        r = probe.trigger(f"{svc}/start")
        assert r.success, r.message
        a0 = stream.mark()
        rg.wait_until(lambda: stream.mark() - a0 >= int(1.5 * RATE), 10.0, "1.5 s of data")
        r = probe.trigger(f"{svc}/stop")
        assert r.success, r.message
        finished = _complete(demo_dir)
        assert len(finished) == 1, f"no bag after stop: {_entries(demo_dir)}"
        digest_finished = _finished_digest(demo_dir, finished)

        # 2) a demonstration killed in the middle
        r = probe.trigger(f"{svc}/start")
        assert r.success, r.message
        b0 = stream.mark()
        rg.wait_until(lambda: stream.mark() - b0 >= int(3.2 * RATE), 15.0, "3.2 s of data")
        k = stream.mark()
        kill_stamp = stream.sent[k - 1]
        rec.kill()  # SIGKILL + fastdds shm clean
        sent_before_kill = list(stream.sent[:k])
    finally:
        stream.stop()
        rec.close()
    partials = find_partial_bags(demo_dir)
    assert len(partials) == 1, f"expected one partial bag, found {partials}"
    partial = partials[0]
    assert is_partial_bag(partial)
    from gmmkvs_ros.data import demo_store

    assert [Path(p) for p in demo_store.list_partials(demo_dir)] == [partial], "not listed as partial"
    # the finished demo is untouched by the crash
    assert _finished_digest(demo_dir, finished) == digest_finished

    # 3) recover with the CLI
    proc = rg.run_command(["recover", str(demo_dir)], domain, timeout=120.0)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert partial.name in (proc.stdout + proc.stderr)
    assert not find_partial_bags(demo_dir), "still partial after gmmkvs recover"
    recovered = sorted(_complete(demo_dir) - finished)
    assert len(recovered) == 1, _entries(demo_dir)
    recovered = [demo_dir / recovered[0]]
    bag = recovered[0]
    stamps = _bag_stamps(bag)
    demo = read_demonstration(bag)
    assert len(demo.times) == len(stamps), (len(demo.times), len(stamps))  # our reader sees them all
    got = set(stamps)
    # what the recorder was meant to keep: everything published from its first recorded
    # message (the start answer can come late on a loaded machine) up to the kill
    first_demo = _bag_stamps(demo_dir / next(iter(finished)))
    assert stamps and min(stamps) > max(first_demo), "the partial demo overlaps the finished one"
    published = [s for s in sent_before_kill if s >= min(stamps)]
    lost = [s for s in published if s not in got]
    # everything lost must be from the last second before the kill
    assert all(s >= kill_stamp - 1_000_000_000 for s in lost), (
        f"lost {len(lost)} messages, oldest {(kill_stamp - min(lost)) / 1e9:.2f} s before the kill")
    assert len(stamps) >= len(published) - int(1.0 * RATE) - 5, (len(stamps), len(published))
    # the finished demo is still byte-identical after recovery
    assert _finished_digest(demo_dir, finished) == digest_finished
    print(f"\nrecorder SIGKILL: published {len(published)}, recovered {len(stamps)}, "
          f"lost {len(lost)} ({len(lost) / RATE:.3f} s)")


def test_recorder_start_recovers_automatically(domain, probe, tmp_path):
    from gmmkvs_ros.data.bag_metadata import find_partial_bags

    demo_dir = tmp_path / "demos"
    demo_dir.mkdir()
    stream = Streamer(probe)
    rec = _recorder(domain, demo_dir, tmp_path / "logs", "rec_crash_b")
    try:
        _wait_service(probe, "/rec_crash_b/start", rec)
        probe.wait_for_subscribers(stream.pub, 1)
        stream.start()
        assert probe.trigger("/rec_crash_b/start").success
        b0 = stream.mark()
        rg.wait_until(lambda: stream.mark() - b0 >= int(2.0 * RATE), 15.0, "2 s of data")
        rec.kill()
    finally:
        stream.stop()
        rec.close()
    assert len(find_partial_bags(demo_dir)) == 1
    rec2 = _recorder(domain, demo_dir, tmp_path / "logs2", "rec_crash_c")
    try:
        _wait_service(probe, "/rec_crash_c/start", rec2)
        # recovery renames files as it goes: wait for its end state, not just "no partial"
        rg.wait_until(lambda: not find_partial_bags(demo_dir) and len(_complete(demo_dir)) == 1,
                      20.0, "automatic recovery")
        # the node is fully up (subscribed) before it is asked to stop
        rg.wait_until(lambda: "rec_crash_c" in _subscriber_nodes(probe), 20.0,
                      "recorder subscription")
        bags = [demo_dir / n for n in _complete(demo_dir)]
        assert len(bags) == 1, _entries(demo_dir)
        assert len(_bag_stamps(bags[0])) >= int(1.0 * RATE)
    finally:
        assert rec2.terminate() == 0, rec2.output()[-3000:]


def test_learner_sigkill_during_training_keeps_previous_model(domain, probe, tmp_path):
    from std_srvs.srv import Trigger

    from gmmkvs_ros.robot.skill import MotionSkill

    demos = tmp_path / "demos"
    for seed in range(4):
        t, q = motion(seed=seed, duration=3.0, rate=100.0)
        write_joint_bag(demos / f"demo_{seed}", t, q)
    model = tmp_path / "model.json"
    params = {"demo_dir": str(demos), "model_path": str(model), "write_plots": False,
              "k_max": 15, "space": "cartesian", "diagnostics_period": 0.05}
    from diagnostic_msgs.msg import DiagnosticArray

    diags = probe.subscribe(DiagnosticArray, "/diagnostics", 100)

    def training_seen(node_name):
        def pred(msgs):
            for m in msgs:
                for st in m.status:
                    if st.name.endswith(f"/{node_name}") and any(
                            kv.key == "state" and kv.value == "training" for kv in st.values):
                        return True
            return False
        return pred

    kill_states: list[str] = []
    outcomes = []
    for attempt, delay in enumerate((None, 0.05, 0.5)):  # attempt 0 trains the previous model
        name = f"learner_crash_{attempt}"
        proc = rg.NodeProcess("learner", domain, params=params, log_dir=tmp_path / f"logs{attempt}",
                              ros_args=["-r", f"__node:={name}"])
        try:
            _wait_service(probe, f"/{name}/train", proc)
            if attempt == 0:  # the previous model
                r = probe.trigger(f"/{name}/train", timeout=120.0)
                assert r.success, r.message
                print(f"\nprevious model: {r.message.split(' | ')[0]}")
                continue
            before = model.read_bytes()
            cli = probe.client(Trigger, f"/{name}/train")
            diags.clear()
            fut = cli.call_async(Trigger.Request())
            # the kill must land DURING training: wait for the node to say it is training
            diags.wait_for(training_seen(name), timeout=30.0, what=f"{name} training")
            t0 = time.monotonic()
            while time.monotonic() - t0 < delay and not fut.done():
                time.sleep(0.005)  # the kill's moment is the variable under test
            done_before_kill = fut.done()
            proc.kill()
            kill_states.append("after the answer" if done_before_kill else "during training")
            after = model.read_bytes()
            if after == before:
                outcomes.append("previous kept")
            else:
                MotionSkill.load(str(model))  # a replaced model must be complete
                outcomes.append("new complete")
            MotionSkill.load(str(model))
        finally:
            proc.close()
    rg.fastdds_shm_clean()
    assert outcomes and all(o in ("previous kept", "new complete") for o in outcomes), outcomes
    assert "during training" in kill_states, kill_states
    print(f"\nlearner SIGKILL: {list(zip(kill_states, outcomes))}")
