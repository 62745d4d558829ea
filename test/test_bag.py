"""Rosbag2McapWriter and recover_bag: layout, readers (rosbags, mcap + mcap_ros2), crash loss."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from gmmkvs_ros.data.bag_metadata import (
    BagError,
    BagWriteError,
    default_qos_profile,
    find_partial_bags,
    is_partial_bag,
    jazzy_typestore,
    message_definition,
)
from gmmkvs_ros.data.bag_recovery import recover_bag
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

JS = "sensor_msgs/msg/JointState"
T0 = 1_700_000_000_000_000_000
NAMES = ["shoulder_joint", "upperArm_joint", "foreArm_joint", "wrist1_joint", "wrist2_joint",
         "wrist3_joint"]


def _cdr(i: int, stamp_ns: int) -> bytes:
    ts = jazzy_typestore()
    t = ts.types
    msg = t[JS](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
            frame_id="",
        ),
        name=list(NAMES),
        position=np.linspace(-1, 1, 6) * 0.001 * i,
        velocity=np.full(6, 0.01 * i),
        effort=np.zeros(0),
    )
    return bytes(ts.serialize_cdr(msg, JS))


def _write(bag: Path, n: int = 300, period_ns: int = 5_000_000) -> list[bytes]:
    blobs = []
    with Rosbag2McapWriter(bag, fsync=False) as w:
        w.add_topic("/joint_states", JS, [default_qos_profile()])
        for i in range(n):
            b = _cdr(i, T0 + i * period_ns)
            blobs.append(b)
            w.write_raw("/joint_states", b, T0 + i * period_ns)
    return blobs


def test_layout_matches_ros2_bag_record(tmp_path):
    bag = tmp_path / "demo_01"
    _write(bag, n=50)
    assert sorted(os.listdir(bag)) == ["demo_01_0.mcap", "metadata.yaml"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["demo_01_0.mcap"]
    assert info["message_count"] == 50
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 49 * 5_000_000
    topic = info["topics_with_message_count"][0]
    meta = topic["topic_metadata"]
    assert topic["message_count"] == 50
    assert meta["name"] == "/joint_states" and meta["type"] == JS
    assert meta["serialization_format"] == "cdr"
    assert meta["type_description_hash"] == message_definition(JS)[1]
    assert meta["type_description_hash"].startswith("RIHS01_")
    assert meta["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert info["files"][0]["message_count"] == 50


def test_rosbags_reads_exact_bytes(tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "b"
    blobs = _write(bag, n=120)
    with AnyReader([bag]) as reader:
        got = [(t, raw) for _c, t, raw in reader.messages()]
        conn = reader.connections[0]
        assert conn.msgtype == JS and conn.digest == message_definition(JS)[1]
        last = reader.deserialize(got[-1][1], JS)
    assert [raw for _t, raw in got] == blobs
    assert [t for t, _ in got] == [T0 + i * 5_000_000 for i in range(120)]
    assert list(last.name) == NAMES
    np.testing.assert_array_equal(last.velocity, np.full(6, 0.01 * 119))


def test_mcap_library_reads_and_decodes(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / "b"
    _write(bag, n=80)
    with open(bag / "b_0.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        decoded = list(reader.iter_decoded_messages())
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert len(decoded) == 80
    schema, channel, _msg, last = decoded[-1]
    assert schema.name == JS and schema.encoding == "ros2msg"
    assert channel.message_encoding == "cdr"
    assert channel.metadata["topic_type_hash"] == message_definition(JS)[1]
    assert list(last.name) == NAMES
    assert np.allclose(last.position, np.linspace(-1, 1, 6) * 0.079)
    assert summary.statistics.message_count == 80
    assert "rosbag2" in {m.name for m in summary.metadata_indexes}


def test_chunks_bounded_in_time(tmp_path):
    """Chunks close every max_chunk_duration of log time: what a crash can lose."""
    from mcap.reader import make_reader

    bag = tmp_path / "b"
    _write(bag, n=1000)  # 5 s at 200 Hz
    with open(bag / "b_0.mcap", "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert len(chunks) >= 9
    assert max(spans) <= 0.5 + 1e-9


def test_refuses_existing_bag_and_bad_input(tmp_path):
    bag = tmp_path / "b"
    _write(bag, n=3)
    before = (bag / "b_0.mcap").read_bytes()
    with pytest.raises(BagWriteError, match="exists already"):
        Rosbag2McapWriter(bag)
    assert (bag / "b_0.mcap").read_bytes() == before
    with Rosbag2McapWriter(tmp_path / "c", fsync=False) as w:
        with pytest.raises(BagWriteError, match="add_topic first"):
            w.write_raw("/joint_states", b"\0\1\0\0", 1)
        w.add_topic("/joint_states", JS)
        with pytest.raises(BagWriteError, match="already added"):
            w.add_topic("/joint_states", JS)
        with pytest.raises(BagWriteError, match="encapsulation header"):
            w.write_raw("/joint_states", b"\0", 1)
        with pytest.raises(BagWriteError, match="not a ROS 2 Jazzy type"):
            w.add_topic("/x", "nope_msgs/msg/Nothing")
        with pytest.raises(BagWriteError, match="absolute"):
            w.add_topic("x", JS)
    assert isinstance(BagWriteError("x"), OSError) and not isinstance(BagWriteError("x"), ValueError)


_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    sys.path.insert(0, {testdir!r})
    from test_bag import _cdr, T0, JS
    from gmmkvs_ros.data.bag_metadata import default_qos_profile
    from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
    w = Rosbag2McapWriter({bag!r}, fsync=True)
    w.add_topic("/joint_states", JS, [default_qos_profile()])
    for i in range({n}):
        w.write_raw("/joint_states", _cdr(i, T0 + i * 5_000_000), T0 + i * 5_000_000)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_sigkill_loses_at_most_half_a_second_and_recovers(tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "rec" / "demo_07"
    n = 1000
    code = _CHILD.format(testdir=str(Path(__file__).parent), bag=str(bag), n=n)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    assert not (bag / "metadata.yaml").exists()
    assert is_partial_bag(bag)
    assert find_partial_bags(tmp_path) == [bag]

    report = recover_bag(bag)
    assert report.ok and report.action == "rebuilt"
    lost = n - report.messages
    # chunks close on their 0.5 s log-time span: 101 messages at 200 Hz, 9 chunks finished
    assert lost == n - 9 * 101, report.to_dict()
    assert (bag / "demo_07_0.mcap.truncated").exists()
    with AnyReader([bag]) as reader:
        stamps = [t for _c, t, _raw in reader.messages()]
    assert stamps == [T0 + i * 5_000_000 for i in range(report.messages)]
    assert not is_partial_bag(bag)
    again = recover_bag(bag)
    assert again.ok and again.action == "none" and again.messages == report.messages


def test_recover_truncated_everywhere(tmp_path):
    """Cut the data file at many offsets after the first chunk (schemas live in it)."""
    from rosbags.highlevel import AnyReader

    src = tmp_path / "src"
    _write(src, n=400)
    data = (src / "src_0.mcap").read_bytes()
    for k, cut in enumerate(np.linspace(0.3 * len(data), len(data) - 1, 7).astype(int)):
        bag = tmp_path / f"cut{k}"
        bag.mkdir()
        (bag / f"cut{k}_0.mcap").write_bytes(data[:cut])
        report = recover_bag(bag, keep_original=False, fsync=False)
        assert report.ok, report.to_dict()
        with AnyReader([bag]) as reader:
            assert sum(1 for _ in reader.messages()) == report.messages
        assert report.notes


def test_recover_nothing_readable(tmp_path):
    bag = tmp_path / "junk"
    bag.mkdir()
    (bag / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    report = recover_bag(bag, fsync=False)
    assert not report.ok and report.action == "failed"
    assert not (bag / "metadata.yaml").exists()
    assert "no channel or message" in report.notes[0]
    with pytest.raises(BagError, match="no .mcap data file"):
        recover_bag(tmp_path)


def test_type_hashes_and_cdr_match_real_jazzy():
    """RIHS01 hashes equal what rclpy's graph reports; rosbags' CDR and rclpy's decode each other.

    (Byte equality is not expected: Fast CDR leaves other values in the unspecified
    alignment padding than rosbags, and serialize_message appends 4 bytes.)"""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    ctx = Context()
    rclpy.init(context=ctx)  # conftest keeps discovery on localhost
    try:
        node = rclpy.create_node("gmmkvs_hash_probe", context=ctx)
        try:
            for cls, name in ((JointState, "sensor_msgs/msg/JointState"),
                              (JointTrajectory, "trajectory_msgs/msg/JointTrajectory")):
                topic = f"/gmmkvs_hash_probe/{cls.__name__}"
                node.create_publisher(cls, topic, 10)
                info = node.get_publishers_info_by_topic(topic)
                assert info and str(info[0].topic_type_hash) == message_definition(name)[1]
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 5_000_000
    msg.name = list(NAMES)
    msg.position = [0.1 * i for i in range(6)]
    msg.velocity = [-0.01 * i for i in range(6)]
    theirs = bytes(serialize_message(msg))
    ours = _cdr_from(msg)
    assert theirs[:4] == ours[:4]  # same CDR encapsulation header (little endian)
    back = deserialize_message(ours, JointState)
    assert list(back.name) == NAMES and list(back.position) == list(msg.position)
    assert list(back.velocity) == list(msg.velocity) and back.header.stamp == msg.header.stamp
    # rclpy's serialize_message appends 4 bytes after the message (what a raw=True
    # subscription delivers has no such tail, and rosbags decodes that): compare the body
    decoded = jazzy_typestore().deserialize_cdr(theirs[: len(ours)], JS)
    assert list(decoded.name) == NAMES and decoded.position.tolist() == list(msg.position)


def _cdr_from(msg) -> bytes:
    ts = jazzy_typestore()
    t = ts.types
    ours = t[JS](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=msg.header.stamp.sec,
                                                  nanosec=msg.header.stamp.nanosec),
            frame_id=msg.header.frame_id),
        name=list(msg.name), position=np.asarray(msg.position), velocity=np.asarray(msg.velocity),
        effort=np.asarray(msg.effort, dtype=float))
    return bytes(ts.serialize_cdr(ours, JS))
