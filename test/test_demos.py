"""Demonstration reading/writing/preprocessing: formats, joint order, stamps, every bad-bag case."""
from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from gmmkvs_ros.data.bag_metadata import jazzy_typestore
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
from gmmkvs_ros.data.demos import (
    find_bags,
    read_demonstration,
    read_demonstrations,
    write_demonstration,
)
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.data.demonstration import JOINT_STATE_TYPE, DemoError, DemoWarning, Demonstration
from gmmkvs_ros.data.preprocess import preprocess

T0 = 1_700_000_000_000_000_000
DT = 5_000_000  # 200 Hz


def _motion(n: int = 600, pause: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk move between two poses with idle pauses; stamps (n,) ns, q (n, 6)."""
    stamps = T0 + np.arange(n, dtype=np.int64) * DT
    pause = min(pause, n / 200.0 / 4)
    tau = np.clip((np.arange(n) / 200.0 - pause) / (n / 200.0 - 2 * pause), 0, 1)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    q = 0.1 + np.outer(s, [0.5, -0.3, 0.8, 0.2, -0.4, 0.1])
    return stamps, q


def _demo(n: int = 600) -> Demonstration:
    stamps, q = _motion(n)
    v = np.gradient(q, axis=0) * 200.0
    return Demonstration(times=(stamps - stamps[0]) / 1e9, joint_names=JOINT_NAMES,
                         positions=q, velocities=v, stamps_ns=stamps)


def _msg(names, pos, stamp_ns, vel=()):
    t = jazzy_typestore().types
    return t[JOINT_STATE_TYPE](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
            frame_id=""),
        name=list(names), position=np.asarray(pos, float), velocity=np.asarray(vel, float),
        effort=np.zeros(0))


def _raw_bag(path: Path, rows, topic="/joint_states", msgtype=JOINT_STATE_TYPE) -> Path:
    """rows: iterable of (log_ns, message object or serialized bytes)."""
    ts = jazzy_typestore()
    with Rosbag2McapWriter(path, fsync=False) as w:
        w.add_topic(topic, msgtype)
        for log_ns, msg in rows:
            data = msg if isinstance(msg, bytes) else ts.serialize_cdr(msg, msgtype)
            w.write_raw(topic, data, log_ns)
    return path


# -- round trip and formats ---------------------------------------------------------------
def test_round_trip_exact(tmp_path):
    demo = _demo()
    write_demonstration(demo, tmp_path / "d", fsync=False)
    back = read_demonstration(tmp_path / "d")
    assert back.joint_names == JOINT_NAMES
    assert np.array_equal(back.positions, demo.positions)
    assert np.array_equal(back.velocities, demo.velocities)
    assert np.array_equal(back.stamps_ns, demo.stamps_ns)
    assert np.array_equal(back.times, demo.times)
    assert back.stats["time_source"] == "header" and back.stats["duplicates"] == 0
    assert back.stats["rate_hz"] == pytest.approx(200.0)
    # the data file alone (bare .mcap) reads the same
    bare = read_demonstration(tmp_path / "d" / "d_0.mcap")
    assert np.array_equal(bare.positions, demo.positions)


def test_reads_sqlite3_rosbag2(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    stamps, q = _motion(200)
    ts = jazzy_typestore()
    with Writer(tmp_path / "sq", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection("/joint_states", JOINT_STATE_TYPE, typestore=ts)
        for s, row in zip(stamps, q):
            w.write(conn, int(s), ts.serialize_cdr(_msg(JOINT_NAMES, row, int(s)), JOINT_STATE_TYPE))
    demo = read_demonstration(tmp_path / "sq")
    assert np.array_equal(demo.positions, q)


def test_reads_ros1_bag(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    t = ts1.types
    stamps, q = _motion(150)
    with Writer(tmp_path / "old.bag") as w:
        conn = w.add_connection("/joint_states", JOINT_STATE_TYPE, typestore=ts1)
        for i, (s, row) in enumerate(zip(stamps, q)):
            msg = t[JOINT_STATE_TYPE](
                header=t["std_msgs/msg/Header"](
                    seq=i, stamp=t["builtin_interfaces/msg/Time"](sec=int(s) // 10**9,
                                                                  nanosec=int(s) % 10**9),
                    frame_id=""),
                name=list(JOINT_NAMES), position=row, velocity=np.zeros(0), effort=np.zeros(0))
            w.write(conn, int(s), ts1.serialize_ros1(msg, JOINT_STATE_TYPE))
    demo = read_demonstration(tmp_path / "old.bag")
    assert np.array_equal(demo.positions, q) and demo.velocities is None


def test_reads_mcap_ros2_writer_output(tmp_path):
    """A file from another writer (the mcap library's ROS 2 writer) is read by us."""
    from mcap_ros2.writer import Writer

    msgdef, _ = jazzy_typestore().generate_msgdef(JOINT_STATE_TYPE, ros_version=2)
    stamps, q = _motion(120)
    with open(tmp_path / "other.mcap", "wb") as fh:
        w = Writer(fh)
        schema = w.register_msgdef(JOINT_STATE_TYPE, msgdef)
        for s, row in zip(stamps, q):
            s = int(s)
            w.write_message("/joint_states", schema, {
                "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": ""},
                "name": list(JOINT_NAMES), "position": row.tolist(), "velocity": [], "effort": [],
            }, log_time=s, publish_time=s)
        w.finish()
    demo = read_demonstration(tmp_path / "other.mcap")
    assert np.array_equal(demo.positions, q)
    assert np.array_equal(demo.stamps_ns, stamps)


# -- joints, stamps ------------------------------------------------------------------------
def test_joints_reordered_by_name_and_extra_joints(tmp_path):
    stamps, q = _motion(100)
    perm = [3, 0, 5, 1, 4, 2]
    names = [JOINT_NAMES[i] for i in perm] + ["gripper_joint"]
    rows = [(int(s), _msg(names, np.r_[row[perm], 0.02], int(s))) for s, row in zip(stamps, q)]
    # a gripper's own joint_states on the same topic: skipped and counted
    rows.insert(10, (int(stamps[10]) + 1, _msg(["gripper_joint"], [0.0], int(stamps[10]) + 1)))
    demo = read_demonstration(_raw_bag(tmp_path / "b", rows))
    assert np.array_equal(demo.positions, q)
    assert demo.stats["skipped_missing_joints"] == 1


def test_header_vs_receive_time_and_out_of_order(tmp_path):
    stamps, q = _motion(100)
    rows = [(int(s) + 7_000_000, _msg(JOINT_NAMES, row, int(s))) for s, row in zip(stamps, q)]
    # arrived out of order: the later stamp was received first
    rows[20], rows[21] = (rows[20][0], rows[21][1]), (rows[21][0], rows[20][1])
    rows.insert(31, (rows[30][0] + 1, rows[30][1]))  # the same message twice
    bag = _raw_bag(tmp_path / "b", rows)
    demo = read_demonstration(bag)
    assert demo.stats["out_of_order"] == 1 and demo.stats["duplicates"] == 1
    assert np.array_equal(demo.positions, q)
    assert np.array_equal(demo.stamps_ns, stamps)
    by_receive = read_demonstration(bag, use_header_stamp=False)
    assert by_receive.stats["time_source"] == "receive"
    assert by_receive.stamps_ns[0] == stamps[0] + 7_000_000


def test_zero_header_stamps_fall_back_to_receive_time(tmp_path):
    stamps, q = _motion(50)
    rows = [(int(s), _msg(JOINT_NAMES, row, 0)) for s, row in zip(stamps, q)]
    with pytest.warns(DemoWarning, match="stamps are all zero"):
        demo = read_demonstration(_raw_bag(tmp_path / "b", rows))
    assert demo.stats["time_source"] == "receive"
    assert np.array_equal(demo.stamps_ns, stamps)


# -- every bad-bag case --------------------------------------------------------------------
def test_missing_topic(tmp_path):
    write_demonstration(_demo(100), tmp_path / "b", fsync=False, topic="/arm/joint_states")
    with pytest.raises(DemoError, match=r"b: no topic '/joint_states'.*'/arm/joint_states'"):
        read_demonstration(tmp_path / "b")
    assert read_demonstration(tmp_path / "b", topic="/arm/joint_states").n_samples == 100


def test_wrong_message_type(tmp_path):
    t = jazzy_typestore().types
    rows = [(T0 + i, t["std_msgs/msg/String"](data="hi")) for i in range(20)]
    bag = _raw_bag(tmp_path / "b", rows, msgtype="std_msgs/msg/String")
    with pytest.raises(DemoError, match=r"carries std_msgs/msg/String, not sensor_msgs/msg/JointState"):
        read_demonstration(bag)


def test_missing_joints(tmp_path):
    stamps, q = _motion(50)
    rows = [(int(s), _msg(JOINT_NAMES[:5], row[:5], int(s))) for s, row in zip(stamps, q)]
    with pytest.raises(DemoError, match=r"lack joints \['wrist3_joint'\]"):
        read_demonstration(_raw_bag(tmp_path / "b", rows))


def test_wrong_joint_names(tmp_path):
    write_demonstration(_demo(50), tmp_path / "b", fsync=False)
    with pytest.raises(DemoError, match="lack joints"):
        read_demonstration(tmp_path / "b", joint_names=[f"joint_{i}" for i in range(1, 7)])


def test_empty_and_too_short(tmp_path):
    with pytest.raises(DemoError, match="has no messages: the demonstration is empty"):
        read_demonstration(_raw_bag(tmp_path / "empty", []))
    stamps, q = _motion(5)
    rows = [(int(s), _msg(JOINT_NAMES, row, int(s))) for s, row in zip(stamps, q)]
    with pytest.raises(DemoError, match="only 5 usable joint states.*too short"):
        read_demonstration(_raw_bag(tmp_path / "short", rows))


def test_nan_positions(tmp_path):
    stamps, q = _motion(60)
    q[33, 2] = np.nan
    rows = [(int(s), _msg(JOINT_NAMES, row, int(s))) for s, row in zip(stamps, q)]
    with pytest.raises(DemoError, match=r"1 of 60 joint states hold NaN or inf.*0\.165 s"):
        read_demonstration(_raw_bag(tmp_path / "b", rows))


def test_truncated_reads_what_is_readable(tmp_path):
    write_demonstration(_demo(1000), tmp_path / "b", fsync=False)
    f = tmp_path / "b" / "b_0.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(DemoWarning, match=r"truncated or corrupt.*read \d+ messages.*gmmkvs recover"):
        demo = read_demonstration(tmp_path / "b")
    assert 400 < demo.n_samples < 700
    assert np.array_equal(demo.positions, _demo(1000).positions[: demo.n_samples])
    with pytest.raises(DemoError, match="read only in part"):
        read_demonstration(tmp_path / "b", strict=True)
    (tmp_path / "b" / "metadata.yaml").unlink()  # the recorder's partial bag
    with pytest.warns(DemoWarning, match="no metadata.yaml"):
        assert read_demonstration(tmp_path / "b").n_samples == demo.n_samples


def test_corrupt_files(tmp_path):
    write_demonstration(_demo(1000), tmp_path / "b", fsync=False)
    f = tmp_path / "b" / "b_0.mcap"
    from mcap.reader import make_reader

    with open(f, "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[5]
    data = bytearray(f.read_bytes())
    at = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[at: at + 64] = b"\xff" * 64  # garbage inside the sixth chunk
    f.write_bytes(bytes(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        demo = read_demonstration(tmp_path / "b")
    assert 400 < demo.n_samples < 1000
    assert np.array_equal(demo.positions, _demo(1000).positions[: demo.n_samples])
    assert any("truncated or corrupt" in str(w.message) for w in caught)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(DemoError, match=r"junk.mcap: corrupt or truncated and nothing"):
        read_demonstration(junk)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DemoError, match="not a bag file"):
        read_demonstration(tmp_path / "notes.txt")
    with pytest.raises(DemoError, match="no such bag"):
        read_demonstration(tmp_path / "missing")


def test_standing_still(tmp_path):
    stamps = T0 + np.arange(400, dtype=np.int64) * DT
    rng = np.random.default_rng(0)
    q = 0.3 + rng.normal(0, 2e-4, (400, 6))
    demo = Demonstration(times=(stamps - stamps[0]) / 1e9, joint_names=JOINT_NAMES, positions=q)
    with pytest.raises(DemoError, match="standing still"):
        preprocess(demo)


# -- many bags, preprocessing -------------------------------------------------------------
def test_read_demonstrations_expands_directories(tmp_path):
    for i in (2, 1, 3):
        write_demonstration(_demo(100), tmp_path / "set" / f"demo_0{i}", fsync=False)
    shutil.copy(tmp_path / "set" / "demo_01" / "demo_01_0.mcap", tmp_path / "set" / "loose.mcap")
    bags = find_bags(tmp_path / "set")
    assert [b.name for b in bags] == ["demo_01", "demo_02", "demo_03", "loose.mcap"]
    demos = read_demonstrations([tmp_path / "set"])
    assert len(demos) == 4 and demos[0].source.endswith("demo_01")
    (tmp_path / "emptydir").mkdir()
    with pytest.raises(DemoError, match="holds no bag"):
        find_bags(tmp_path / "emptydir")


def test_preprocess_trim_resample_smooth():
    demo = _demo(600)  # 0.5 s idle at each end, 2 s of motion
    out, rep = preprocess(demo, motion_threshold=0.01, rate=100.0, smoothing_window=0.1)
    assert 0.5 < rep["trim"]["removed_start_s"] < 0.9
    assert 0.5 < rep["trim"]["removed_end_s"] < 0.9
    assert np.allclose(np.diff(out.times), 0.01)
    assert out.times[0] == 0.0 and rep["output_samples"] == out.n_samples
    assert rep["smoothing"]["method"] == "savgol"
    assert out.stats["preprocess"] is rep
    # after trimming the first sample already moves away from the start pose
    assert np.abs(out.positions[3] - out.positions[0]).max() > 1e-4
    assert np.allclose(out.positions[-1], demo.positions[-1], atol=0.02)
    same, rep2 = preprocess(demo, trim=False, rate=None)
    assert np.array_equal(same.positions, demo.positions) and rep2["smoothing"] is None
    with pytest.raises(DemoError, match="rate must be"):
        preprocess(demo, rate=-1)


def test_trailing_bytes_as_rclpy_serialize_message_writes(tmp_path):
    """rclpy's serialize_message appends 4 bytes; rosbags alone refuses such messages."""
    ts = jazzy_typestore()
    stamps, q = _motion(40)
    rows = [(int(s), bytes(ts.serialize_cdr(_msg(JOINT_NAMES, row, int(s)), JOINT_STATE_TYPE))
             + b"\0\0\0\0") for s, row in zip(stamps, q)]
    demo = read_demonstration(_raw_bag(tmp_path / "b", rows), strict=True)
    assert np.array_equal(demo.positions, q)
    assert demo.stats["trailing_bytes_trimmed"] == 40


def test_undecodable_messages(tmp_path):
    rows = [(T0 + i, b"\0\1\0\0" + bytes([7]) * 9) for i in range(20)]
    with pytest.raises(DemoError, match="none of the 20 messages.*could be deserialized"):
        read_demonstration(_raw_bag(tmp_path / "b", rows))


def test_find_bags_skips_the_recorders_staging_area(tmp_path):
    write_demonstration(_demo(50), tmp_path / "demo_0001", fsync=False)
    write_demonstration(_demo(50), tmp_path / ".partial" / "demo_0002", fsync=False)
    assert find_bags(tmp_path) == [tmp_path / "demo_0001"]
    assert find_bags(tmp_path / ".partial" / "demo_0002") == [tmp_path / ".partial" / "demo_0002"]


# -- non-finite samples: kept raw when asked, repaired or refused by preprocessing (issue 14.9)
def _nan_bag(path: Path, bad_rows, n: int = 600) -> tuple[Path, np.ndarray]:
    stamps, q = _motion(n)
    q = q.copy()
    for i, j in bad_rows:
        q[i, j] = np.nan if (i + j) % 2 else np.inf
    rows = [(int(s), _msg(JOINT_NAMES, row, int(s))) for s, row in zip(stamps, q)]
    return _raw_bag(path, rows), q


def test_nonfinite_kept_when_asked_and_counted(tmp_path):
    bag, q = _nan_bag(tmp_path / "b", [(300, 2)])
    with pytest.raises(DemoError, match="1 of 600 joint states hold NaN"):
        read_demonstration(bag)  # the default for replay/evaluation: refuse
    with pytest.warns(DemoWarning, match="1 of 600 joint states hold NaN.*kept for preprocessing"):
        demo = read_demonstration(bag, keep_nonfinite=True)
    assert demo.n_samples == 600 and demo.stats["nonfinite_samples"] == 1
    assert not np.isfinite(demo.positions[300, 2])


def test_isolated_nonfinite_samples_are_repaired_by_interpolation(tmp_path):
    bag, q = _nan_bag(tmp_path / "b", [(200, 2), (201, 2), (201, 4), (400, 0)])
    with pytest.warns(DemoWarning):
        demo = read_demonstration(bag, keep_nonfinite=True)
    clean, report = preprocess(demo, rate=None, trim=False)
    nf = report["nonfinite"]
    assert (nf["samples"], nf["repaired"], nf["dropped"], nf["runs"]) == (3, 3, 0, 2)
    assert nf["longest_gap_s"] == pytest.approx(3 * 0.005)
    assert np.all(np.isfinite(clean.positions)) and clean.n_samples == 600
    _, q_true = _motion(600)
    # interpolated values lie on the chord between the neighbours (the motion is smooth)
    np.testing.assert_allclose(clean.positions[[200, 201, 400]], q_true[[200, 201, 400]], atol=1e-4)
    # finite joints of a bad row are kept as measured
    assert clean.positions[200, 0] == q_true[200, 0]


def test_nonfinite_at_the_ends_are_dropped(tmp_path):
    bag, _ = _nan_bag(tmp_path / "b", [(0, 1), (1, 1), (599, 3)])
    with pytest.warns(DemoWarning):
        demo = read_demonstration(bag, keep_nonfinite=True)
    clean, report = preprocess(demo, rate=None, trim=False)
    assert report["nonfinite"]["dropped"] == 3 and report["nonfinite"]["repaired"] == 0
    assert clean.n_samples == 597 and clean.times[0] == 0.0
    assert np.all(np.isfinite(clean.positions))


def test_too_much_nonfinite_is_refused_with_the_threshold(tmp_path):
    scattered = [(i, 1) for i in range(10, 600, 15)]  # 40 isolated of 600 = 6.7 %
    bag, _ = _nan_bag(tmp_path / "b", scattered)
    with pytest.warns(DemoWarning):
        demo = read_demonstration(bag, keep_nonfinite=True)
    with pytest.raises(DemoError, match=r"40 of 600 joint states \(6\.7 %\).*max_bad_fraction 5 %"):
        preprocess(demo)
    clean, report = preprocess(demo, max_bad_fraction=0.1)  # the threshold is the parameter
    assert report["nonfinite"]["repaired"] == 40 and np.all(np.isfinite(clean.positions))


def test_a_long_nonfinite_run_is_refused_with_the_gap_threshold(tmp_path):
    bag, _ = _nan_bag(tmp_path / "b", [(i, 2) for i in range(300, 325)])  # 25 samples: 0.13 s
    with pytest.warns(DemoWarning):
        demo = read_demonstration(bag, keep_nonfinite=True)
    with pytest.raises(DemoError, match=r"25 consecutive joint states from 1\.500 s.*gap of "
                                        r"0\.130 s \(max_bad_gap 0\.1 s\)"):
        preprocess(demo)
    _, report = preprocess(demo, max_bad_gap=0.2)
    assert report["nonfinite"]["repaired"] == 25


def test_preprocess_threshold_parameters_are_checked():
    with pytest.raises(DemoError, match="max_bad_fraction"):
        preprocess(_demo(), max_bad_fraction=1.5)
    with pytest.raises(DemoError, match="max_bad_gap"):
        preprocess(_demo(), max_bad_gap=float("nan"))


# -- the training read path: unusable bags in a folder are skipped and named (issue 14.6)
def test_load_training_set_skips_unusable_bags_found_in_a_folder(tmp_path):
    from gmmkvs_ros.data.demos import load_training_set

    folder = tmp_path / "demos"
    for name in ("a_good", "b_good"):
        write_demonstration(_demo(), folder / name, fsync=False)
    broken = folder / "c_broken"  # metadata.yaml without its data file
    shutil.copytree(folder / "a_good", broken)
    (broken / "a_good_0.mcap").unlink()
    _nan_bag(folder / "d_one_nan", [(300, 1)])
    _nan_bag(folder / "e_mostly_nan", [(i, 0) for i in range(0, 600, 2)])
    with pytest.warns(DemoWarning, match="skipped .*c_broken"):
        ts = load_training_set([folder], rate=None)
    assert [b.name for b in ts.bags] == ["a_good", "b_good", "d_one_nan"]
    assert [Path(s["path"]).name for s in ts.skipped] == ["c_broken", "e_mostly_nan"]
    assert "cannot be read" in ts.skipped[0]["reason"]
    assert "max_bad_fraction" in ts.skipped[1]["reason"]
    assert ts.reports[2]["nonfinite"]["repaired"] == 1
    assert all(np.all(np.isfinite(d.positions)) for d in ts.demos)
    # a bag named by its own path must be usable
    with pytest.raises(DemoError, match="c_broken"):
        load_training_set([folder / "a_good", broken])
    with pytest.warns(DemoWarning, match="skipped"):
        assert len(load_training_set([folder / "a_good", broken], skip="all").skipped) == 1
    with pytest.raises(DemoError, match="c_broken"):
        load_training_set([folder], skip="none")
