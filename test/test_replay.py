"""`gmmkvs replay`: bad input in-process (no rclpy needed), then playback over a real graph
into a probe and the recorder (bytes end to end, through the `gmmkvs` CLI). The other tests
run the subcommand module alone: the full CLI imports every subcommand's dependencies."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from gmmkvs_ros.cli import replay
from gmmkvs_ros.ros.conversions import joint_state_msg, parse_trigger_message
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

import rosgraph

REPLAY = "gmmkvs_ros.cli.replay"  # the subcommand alone: the full CLI imports much more

READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])


def _bag(path: Path, n: int, period: float = 0.005, t0: float = 50.0, offset: float = 0.0,
         topic: str = "/joint_states") -> list[bytes]:
    """A finished bag of n JointStates (rclpy-serialized, as a recorder stores them)."""
    datas = []
    with Rosbag2McapWriter(path) as w:
        w.add_topic(topic, "sensor_msgs/msg/JointState")
        for i in range(n):
            t = t0 + i * period
            msg = joint_state_msg(READY + offset + 0.001 * i, np.full(6, 0.2), stamp=t)
            data = serialize_message(msg)
            w.write_raw(topic, data, int(t * 1e9))
            datas.append(data)
    return datas


def _bag_bytes(bag: Path) -> list[bytes]:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    out = []
    for rel in meta["relative_file_paths"]:
        with open(bag / rel, "rb") as fh:
            out += [m.data for _s, _c, m in make_reader(fh).iter_messages()]
    return out


# ----------------------------------------------------------------------------- no graph
def test_missing_bag_exits_1(tmp_path, capsys):
    assert replay.main([str(tmp_path / "nope")]) == 1
    assert "no such file or directory" in capsys.readouterr().err


def test_partial_bag_exits_1_and_names_recover(tmp_path, capsys):
    bag = tmp_path / "cut"
    w = Rosbag2McapWriter(bag)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    w.write_raw("/joint_states", serialize_message(joint_state_msg(READY)), 1)
    w.flush()
    w.abort()
    assert replay.main([str(bag)]) == 1
    assert "gmmkvs recover" in capsys.readouterr().err


def test_wrong_topic_exits_1(tmp_path, capsys):
    _bag(tmp_path / "other", 5, topic="/other_states")
    assert replay.main([str(tmp_path / "other")]) == 1
    err = capsys.readouterr().err
    assert "no topic '/joint_states'" in err and "/other_states" in err and "--topic" in err


@pytest.mark.parametrize("opt", ["--rate=0", "--rate=nan", "--wait=-1"])
def test_bad_options_exit_2(opt, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        replay.main([opt, str(tmp_path)])
    assert exc.value.code == 2
    assert "must be a finite number" in capsys.readouterr().err


# ----------------------------------------------------------------------------- graph
@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    dom = rosgraph.allocate_domain_id()
    probe = rosgraph.Probe(dom, "replay_probe")
    try:
        yield {"dom": dom, "probe": probe, "tmp": tmp_path_factory.mktemp("replay")}
    finally:
        probe.close()
        rosgraph.release_domain_id(dom)


def test_no_subscriber_exits_3(graph):
    bag = graph["tmp"] / "lonely"
    _bag(bag, 5)
    res = rosgraph.run_command([str(bag), "--publish-topic", "/nobody_listens", "--wait", "0.5"],
                               graph["dom"], module=REPLAY)
    assert res.returncode == 3, res.stderr
    assert "no subscriber on /nobody_listens" in res.stderr


def test_plays_bags_in_order_at_recorded_rate(graph):
    probe, tmp = graph["probe"], graph["tmp"]
    a, b = tmp / "a", tmp / "b"
    da = _bag(a, 200)               # 0.995 s at 200 Hz
    db = _bag(b, 100, offset=0.5)   # 0.495 s
    col = probe.subscribe(JointState, "/replayed", QoSProfile(depth=5000, reliability=1), raw=True)
    res = rosgraph.run_command([str(a), str(b), "--publish-topic", "/replayed", "--rate", "2",
                                "--gap", "0.2"], graph["dom"], module=REPLAY)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "replayed 300 messages" in res.stdout
    col.wait_for(300, 10, "300 replayed messages")
    assert col.messages == da + db  # the recorded CDR bytes, in order
    rx = np.array(col.stamps)
    span = rx[-1] - rx[0]
    print(f"replay x2 of 0.995 s + 0.2 s gap + 0.495 s: received over {span:.3f} s")
    # paced, not dumped at once: pacing is never ahead of the schedule; a loaded machine
    # delays deliveries, so only a generous upper bound is checked there
    expected = 0.995 / 2 + 0.2 + 0.495 / 2
    assert 0.8 * expected < span < expected + 2.0


def test_restamp_sets_current_time(graph):
    probe, tmp = graph["probe"], graph["tmp"]
    bag = tmp / "old"
    _bag(bag, 20)
    col = probe.subscribe(JointState, "/restamped", 100)
    before = time.time()
    res = rosgraph.run_command([str(bag), "--publish-topic", "/restamped", "--restamp", "--quiet"],
                               graph["dom"], module=REPLAY)
    assert res.returncode == 0, res.stderr
    assert res.stdout == ""
    col.wait_for(20)
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in col.messages]
    assert all(before - 1 < s < time.time() + 1 for s in stamps)
    np.testing.assert_allclose(col.messages[-1].position, READY + 0.019, atol=1e-12)


def test_replay_into_recorder_keeps_the_bytes(graph):
    probe, tmp, dom = graph["probe"], graph["tmp"], graph["dom"]
    src = tmp / "source"
    data = _bag(src, 150)
    demo_dir = tmp / "recorded"
    status = probe.subscribe(String, "/recorder/status",
                             QoSProfile(depth=100, durability=1, reliability=1))
    with rosgraph.NodeProcess("recorder", dom, log_dir=tmp,
                              params={"demo_dir": str(demo_dir), "status_period": 0.05}) as rec:
        r = probe.trigger("/recorder/start")
        assert r.success, r.message
        res = rosgraph.run_command(["replay", str(src), "--rate", "4"], dom)  # via `gmmkvs`
        assert res.returncode == 0, res.stderr
        status.wait_for(lambda ms: ms and (json.loads(ms[-1].data)["current"] or {}).get("count") == 150,
                        10, "150 recorded messages")
        r = probe.trigger("/recorder/stop")
        assert r.success, r.message
        name = parse_trigger_message(r.message)["name"]
        assert rec.interrupt() == 0, rec.output()  # Ctrl-C ends a node with status 0 too
    assert _bag_bytes(demo_dir / name) == data
    np.testing.assert_allclose(deserialize_message(data[-1], JointState).position, READY + 0.149)
