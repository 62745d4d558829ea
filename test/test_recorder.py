"""recorder over a real graph: manual start/stop/discard, drops, names, mismatches, auto
segmentation, recovery at start-up, bad parameters, SIGTERM saving the open bag."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from gmmkvs_ros.data import demo_store
from gmmkvs_ros.ros.conversions import joint_state_msg, joint_state_to_arrays, parse_trigger_message
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
from gmmkvs_ros.data.arm import JOINT_NAMES

import rosgraph

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
PERIOD = 0.005
T0 = 1_000.0  # header stamps (s) of the synthetic stream


class BagContent:
    """Messages of a finished bag decoded with rclpy (checks metadata.yaml lists the file)."""

    def __init__(self, bag: Path):
        import yaml
        from mcap.reader import make_reader

        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
        self.raw = []
        for rel in meta["relative_file_paths"]:
            with open(bag / rel, "rb") as fh:
                self.raw += [m.data for _s, _c, m in make_reader(fh).iter_messages()]
        assert meta["message_count"] == len(self.raw)
        msgs = [deserialize_message(b, JointState) for b in self.raw]
        self.n_samples = len(msgs)
        self.stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
        arrays = [joint_state_to_arrays(m) for m in msgs]  # the arm's joint order
        self.positions = np.array([a.positions for a in arrays])
        self.velocities = np.array([a.velocities for a in arrays])
        self.duration = float(self.stamps[-1] - self.stamps[0])


# ----------------------------------------------------------------------------- no graph
@pytest.mark.parametrize("name, ok", [
    ("demo_01", True), ("session1/demo_a", True), ("../escape", False), ("/abs/path", False),
    ("~/x", False), ("a/../../b", False), (".hidden", False), ("a//b", False), ("a b", False),
])
def test_demo_names_cannot_escape(name, ok, tmp_path):
    assert (demo_store.check_demo_name(name) is None) == ok
    if ok:
        assert tmp_path in demo_store.resolve_demo_path(tmp_path, name).parents


def test_symlink_out_of_demo_dir_is_refused(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    root = tmp_path / "demos"
    root.mkdir()
    (root / "link").symlink_to(outside)
    with pytest.raises(demo_store.DemoPathError, match="outside demo_dir"):
        demo_store.resolve_demo_path(root, "link/demo")


def test_next_name_counts_finished_and_partial(tmp_path):
    assert demo_store.next_demo_name(tmp_path, "demo") == "demo_0001"
    (tmp_path / "demo_0003").mkdir()
    (tmp_path / ".partial" / "demo_0007").mkdir(parents=True)
    (tmp_path / "other_0100").mkdir()
    assert demo_store.next_demo_name(tmp_path, "demo") == "demo_0008"


def _partial_bag(root: Path, name: str, n: int) -> list[bytes]:
    """A bag killed mid-write: staged, chunks flushed, no summary, no metadata.yaml."""
    staged = demo_store.staging_path(root, name)
    staged.parent.mkdir(parents=True)
    w = Rosbag2McapWriter(staged, chunk_size=2048)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    datas = []
    for i in range(n):
        data = serialize_message(joint_state_msg(READY + 0.001 * i, np.zeros(6), stamp=T0 + i * PERIOD))
        w.write_raw("/joint_states", data, int((T0 + i * PERIOD) * 1e9))
        datas.append(data)
    w.flush()
    w.abort()
    return datas


# ----------------------------------------------------------------------------- graph
class Stream:
    """Synthetic /joint_states published by the probe, with header stamps on a 200 Hz grid."""

    def __init__(self, probe):
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = probe.publisher(JointState, "/joint_states", qos)
        self.k = 0
        self.q = READY.copy()
        self.sent: list[JointState] = []

    def send(self, velocities: np.ndarray, skip: int = 0, names=JOINT_NAMES, order=None):
        """Publish one message per row of ``velocities`` (rad/s), positions integrated."""
        for v in np.atleast_2d(velocities):
            self.k += 1 + skip
            skip = 0
            self.q = self.q + v * PERIOD
            msg = joint_state_msg(self.q, v, stamp=T0 + self.k * PERIOD)
            if order is not None:
                msg.name = [msg.name[i] for i in order]
                msg.position = [msg.position[i] for i in order]
                msg.velocity = [msg.velocity[i] for i in order]
            if names is not JOINT_NAMES:
                msg.name = list(names)
            self.pub.publish(msg)
            self.sent.append(msg)

    def still(self, seconds: float):
        self.send(np.zeros((int(round(seconds / PERIOD)), 6)))

    def move(self, seconds: float, speed: float = 0.3):
        n = int(round(seconds / PERIOD))
        s = np.sin(np.linspace(0, np.pi, n + 2)[1:-1])[:, None]
        self.send(speed * s * np.linspace(1.0, -1.0, 6))


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    dom = rosgraph.allocate_domain_id()
    logs = tmp_path_factory.mktemp("recorder_logs")
    demo_dir = tmp_path_factory.mktemp("demos")
    crashed = _partial_bag(demo_dir, "demo_0005", 120)
    params = {"demo_dir": str(demo_dir), "status_period": 0.05, "still_time": 0.3,
              "min_duration": 0.5, "pre_roll": 0.1, "flush_period": 0.2}
    bad = rosgraph.NodeProcess("recorder", dom, log_dir=logs,
                               params={"demo_dir": str(demo_dir), "segmentation": "sometimes",
                                       "qos_depth": 0},
                               ros_args=["-r", "__node:=recorder_bad"])
    rec = rosgraph.NodeProcess("recorder", dom, params=params, log_dir=logs)
    probe = rosgraph.Probe(dom, "recorder_probe")
    status = probe.subscribe(String, "/recorder/status",
                             QoSProfile(depth=1000, durability=1, reliability=1))
    raw = probe.subscribe(JointState, "/joint_states", QoSProfile(depth=5000, reliability=1), raw=True)
    stream = Stream(probe)
    try:
        yield {"rec": rec, "bad": bad, "probe": probe, "status": status, "stream": stream, "raw": raw,
               "dir": demo_dir, "crashed": crashed}
    finally:
        probe.close()
        rec.close()
        bad.close()
        rosgraph.release_domain_id(dom)


def _status(g):
    return json.loads(g["status"].last().data)


@pytest.fixture(autouse=True)
def _independent(request):
    """Any order (pytest-randomly): no backlog, no open recording, manual mode after a test."""
    yield
    if "graph" not in request.fixturenames:
        return
    g = request.getfixturevalue("graph")
    if not g["rec"].alive():
        return  # the SIGTERM test ended it (it runs last)
    sent = len(g["stream"].sent)
    _wait_status(g, lambda s: s["received"] >= sent, f"the recorder to receive all {sent}", 30.0)
    g["probe"].trigger("/recorder/discard")  # refused (harmless) when nothing is open
    if g["probe"].get_parameters("recorder", ["segmentation"])["segmentation"] != "manual":
        assert g["probe"].set_parameters("recorder", {"segmentation": "manual"})[0].successful


def _wait_status(g, pred, what, timeout=15.0):
    def check(msgs):
        return msgs and pred(json.loads(msgs[-1].data))
    g["status"].wait_for(check, timeout, what)
    return _status(g)


def _wait_count(g, n):
    return _wait_status(g, lambda s: s["current"] and s["current"]["count"] >= n,
                        f"{n} messages in the current recording")


def _ready(g):
    g["probe"].wait_for_subscribers(g["stream"].pub, 2)  # the recorder and the raw probe
    g["probe"].client(__import__("std_srvs.srv", fromlist=["Trigger"]).Trigger, "/recorder/start")


def test_bad_parameters_are_refused_at_startup(graph):
    rc = graph["bad"].wait(30)
    out = graph["bad"].output()
    assert rc == 2, out
    assert "segmentation='sometimes' is not allowed; use one of: manual, auto" in out
    assert "qos_depth" in out


def test_partial_bag_recovered_at_startup(graph):
    st = _wait_status(graph, lambda s: True, "status")
    assert [Path(r["final"]).name for r in st["recovered"]] == ["demo_0005"]
    bag = graph["dir"] / "demo_0005"
    assert (bag / "metadata.yaml").exists()
    assert not (graph["dir"] / ".partial" / "demo_0005").exists()
    content = BagContent(bag)
    assert content.n_samples == st["recovered"][0]["messages"] == 120
    assert content.raw == graph["crashed"]


def test_manual_start_stop_writes_the_raw_bytes(graph):
    from mcap.reader import make_reader

    probe, stream = graph["probe"], graph["stream"]
    _ready(graph)
    r = probe.trigger("/recorder/start")
    assert r.success, r.message
    info = parse_trigger_message(r.message)
    # numbered past every demo there (demo_0005 recovered at startup, others by earlier tests)
    taken = [int(p.name[5:]) for d in (graph["dir"], graph["dir"] / ".partial")
             for p in d.glob("demo_[0-9][0-9][0-9][0-9]") if p.name != info["name"]]
    name = f"demo_{max(taken) + 1:04d}"
    assert info["name"] == name
    again = probe.trigger("/recorder/start")
    assert not again.success and f"already recording {name}" in again.message
    first = len(stream.sent)
    stream.move(1.0)
    stream.send(np.zeros((50, 6)), order=[5, 4, 3, 2, 1, 0])  # another joint order is fine
    n = len(stream.sent) - first
    _wait_count(graph, n)
    r = probe.trigger("/recorder/stop")
    assert r.success, r.message
    res = parse_trigger_message(r.message)
    assert res["name"] == name and res["count"] == n and res["drops"] == 0
    assert res["duration"] == pytest.approx((n - 1) * PERIOD, abs=1e-6)
    assert f"{n} messages, 0 drops" in r.message
    bag = graph["dir"] / name
    assert sorted(p.name for p in bag.iterdir()) == [f"{name}_0.mcap", "metadata.yaml"]
    with open(bag / f"{name}_0.mcap", "rb") as fh:
        stored = [m.data for _s, _c, m in make_reader(fh).iter_messages()]
    # byte-identical to what another raw subscriber received: no decode/re-encode
    # (rclpy leaves CDR padding bytes uninitialised, so a re-serialisation would differ)
    graph["raw"].wait_for(lambda ms: stored[-1] in ms, 10, "the raw probe to have them all")
    raw = graph["raw"].messages
    start = next(i for i, b in enumerate(raw) if b == stored[0])
    assert stored == raw[start:start + n]
    assert [deserialize_message(b, JointState).position for b in stored] == [
        m.position for m in stream.sent[first:]]
    content = BagContent(bag)
    np.testing.assert_allclose(content.positions[-1], stream.q, atol=1e-12)
    # what the learner reads (data.demos; messages without efforts, as rclpy serialises them)
    from gmmkvs_ros.data.demos import read_demonstration

    demo = read_demonstration(bag)
    assert demo.n_samples == n
    np.testing.assert_allclose(demo.positions, content.positions, atol=0)


def test_stop_and_discard_without_recording_are_refused(graph):
    probe = graph["probe"]
    _ready(graph)
    r = probe.trigger("/recorder/stop")
    assert not r.success and "not recording" in r.message
    r = probe.trigger("/recorder/discard")
    assert not r.success and "not recording" in r.message


def test_drops_and_discard(graph):
    probe, stream = graph["probe"], graph["stream"]
    _ready(graph)
    assert probe.trigger("/recorder/start").success
    stream.move(0.3)
    stream.send(np.zeros((1, 6)), skip=10)  # ten messages missing from the stream
    stream.send(np.zeros((5, 6)), skip=3)
    st = _wait_status(graph, lambda s: s["current"] and s["current"]["drops"] == 13, "13 drops")
    assert st["current"]["gaps"] == 2
    name = st["current"]["name"]
    r = probe.trigger("/recorder/discard")
    assert r.success and parse_trigger_message(r.message)["drops"] == 13
    assert not (graph["dir"] / name).exists()
    assert not (graph["dir"] / ".partial" / name).exists()


def test_demo_name_parameter_is_used_once_and_cannot_escape(graph):
    probe, stream = graph["probe"], graph["stream"]
    _ready(graph)
    for bad in ("../outside", "/tmp/abs", "a/../../b"):
        res = probe.set_parameters("recorder", {"demo_name": bad})
        assert not res[0].successful and "demo_name" in res[0].reason
    assert probe.set_parameters("recorder", {"demo_name": "session1/pick"})[0].successful
    assert probe.trigger("/recorder/start").success
    stream.move(0.2)
    _wait_count(graph, 40)
    r = probe.trigger("/recorder/stop")
    assert r.success, r.message
    assert (graph["dir"] / "session1" / "pick" / "metadata.yaml").exists()
    assert probe.get_parameters("recorder", ["demo_name"])["demo_name"] == ""


def test_joint_name_mismatch_is_reported_and_not_recorded(graph):
    probe, stream = graph["probe"], graph["stream"]
    _ready(graph)
    wrong = list(JOINT_NAMES[:5]) + ["elbow_joint"]
    stream.send(np.zeros((3, 6)), names=wrong)
    # ~/start is refused while only refused messages arrive (none good for 0.5 s, or none
    # at all when this test runs first)
    st = _wait_status(graph, lambda s: s["joint_name_mismatch"] and (
        s["last_good_age"] is None or s["last_good_age"] > 0.5),
        "a mismatch report with no good message for 0.5 s")
    assert "missing wrist3_joint" in st["joint_name_mismatch"]
    r = probe.trigger("/recorder/start")
    assert not r.success and "missing wrist3_joint" in r.message
    stream.still(0.05)  # the right arm again
    sent = len(stream.sent)  # all of them handled before ~/start (none may leak into the bag)
    _wait_status(graph, lambda s: s["joint_name_mismatch"] is None and s["received"] >= sent,
                 "mismatch cleared")
    assert probe.trigger("/recorder/start").success
    stream.still(0.1)
    stream.send(np.zeros((4, 6)), names=wrong)
    stream.still(0.1)
    st = _wait_status(graph, lambda s: s["current"] and s["current"]["count"] >= 40
                      and s["mismatched"] >= 7, "40 good messages and 7 mismatched")
    r = probe.trigger("/recorder/stop")
    res = parse_trigger_message(r.message)
    assert res["count"] == 40 and res["mismatched_total"] >= 7


def test_auto_segmentation(graph):
    probe, stream, d = graph["probe"], graph["stream"], graph["dir"]
    _ready(graph)
    before = {p.name for p in d.iterdir() if not p.name.startswith(".")}
    assert probe.set_parameters("recorder", {"segmentation": "auto"})[0].successful
    res = probe.set_parameters("recorder", {"speed_threshold": 0.0})
    assert not res[0].successful and "greater than 0" in res[0].reason
    st0 = _wait_status(graph, lambda s: s["state"] == "waiting_for_motion", "auto mode")
    r = probe.trigger("/recorder/start")
    assert not r.success and "segmentation is auto" in r.message
    stream.still(0.5)
    stream.move(1.5)          # demonstration 1
    stream.still(0.6)
    stream.move(0.2)          # a blip: shorter than min_duration 0.5 s
    stream.still(0.6)
    stream.move(1.0)          # demonstration 2
    stream.still(0.6)
    st = _wait_status(graph, lambda s: s["saved"] >= st0["saved"] + 2 and s["blips"] >= st0["blips"] + 1
                      and s["state"] == "waiting_for_motion", "two auto demos and a blip")
    new = sorted({p.name for p in d.iterdir() if not p.name.startswith(".")} - before)
    assert len(new) == 2, new
    durations = []
    for name in new:
        demo = BagContent(d / name)
        durations.append(demo.duration)
        assert np.max(np.abs(demo.velocities[-1])) <= 0.05  # it ends still
    # pre_roll 0.1 + time above the 0.05 rad/s threshold (speed 0.3 sin(pi s)) + still_time 0.3
    above = 1 - 2 * np.arcsin(0.05 / 0.3) / np.pi
    assert durations[0] == pytest.approx(0.1 + 1.5 * above + 0.3, abs=0.02)
    assert durations[1] == pytest.approx(0.1 + 1.0 * above + 0.3, abs=0.02)
    assert st["blips"] == st0["blips"] + 1
    assert probe.set_parameters("recorder", {"segmentation": "manual"})[0].successful


def test_diagnostics_report_the_recorder_state(graph):
    from diagnostic_msgs.msg import DiagnosticArray

    col = graph["probe"].subscribe(DiagnosticArray, "/diagnostics", 50)

    def rec_status(msgs):
        for m in reversed(msgs):
            for st in m.status:
                if st.name == "gmmkvs_ros: /recorder":
                    return st
        return None

    _ready(graph)
    assert graph["probe"].trigger("/recorder/start").success  # something to count, any order
    graph["stream"].still(0.1)
    graph["stream"].send(np.zeros((2, 6)), names=list(JOINT_NAMES[:5]) + ["elbow_joint"])
    graph["stream"].still(0.05)
    _wait_count(graph, 30)
    assert graph["probe"].trigger("/recorder/stop").success
    st_rec = _wait_status(graph, lambda s: s["state"] == "idle" and s["mismatched"] >= 2, "idle")
    col.clear()
    st = col.wait_for(rec_status, 15, "recorder diagnostics")
    values = {kv.key: kv.value for kv in st.values}
    assert values["state"] == "idle" and values["demo_dir"] == str(graph["dir"].resolve())
    assert int(values["saved"]) == st_rec["saved"] >= 1
    assert int(values["mismatched"]) == st_rec["mismatched"] >= 2


@pytest.mark.ends_module_nodes
def test_sigterm_saves_the_open_recording_and_exits_0(graph):
    probe, stream = graph["probe"], graph["stream"]
    _ready(graph)
    r = probe.trigger("/recorder/start")
    assert r.success, r.message
    name = parse_trigger_message(r.message)["name"]
    stream.move(0.3)
    _wait_count(graph, 50)
    rc = graph["rec"].terminate()
    assert rc == 0, graph["rec"].output()
    bag = graph["dir"] / name
    assert (bag / "metadata.yaml").exists()
    assert BagContent(bag).n_samples >= 50


def test_recovered_bag_whose_name_is_taken_is_renamed_consistently(tmp_path):
    crashed = _partial_bag(tmp_path, "demo_0001", 30)
    (tmp_path / "demo_0001").mkdir()  # a finished bag of that name exists already
    (res,) = demo_store.recover_partials(tmp_path, fsync=False)
    assert res.ok and Path(res.final).name == "demo_0001_recovered"
    bag = tmp_path / "demo_0001_recovered"
    assert sorted(p.name for p in bag.iterdir()) == ["demo_0001_recovered_0.mcap", "metadata.yaml"]
    assert BagContent(bag).raw == crashed
    assert demo_store.list_partials(tmp_path) == []


def test_late_then_catching_up_stamps_are_gaps_not_drops(tmp_path):
    from gmmkvs_ros.data.recording import Recording as _Recording

    class W:  # stands in for the bag writer: only the statistics are under test
        def write_raw(self, *a):
            pass

    rec = _Recording("x", tmp_path, tmp_path, W(), "/joint_states", 1.5, "manual")
    t = list(1.0 + PERIOD * np.arange(100))
    t[50] += 0.8 * PERIOD   # one late send, the next on time: a gap, nothing lost
    t[51] += 0.8 * PERIOD
    for k in (70, 71, 72):  # three messages really missing
        t[k] = None
    for ti in t:
        if ti is not None:
            rec.add(b"\0\1\0\0", int(ti * 1e9), ti)
    s = rec.summary()
    assert s["gaps"] == 2 and s["drops"] == 3 and s["count"] == 97
