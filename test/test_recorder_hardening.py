"""Recorder data-loss regressions of issue 14 (items 5-9), over a real rclpy graph.

The recorder runs as a process; the probe publishes /joint_states and calls the
services. Each test feeds the attack the issue describes and checks what reached the
disk, the ~/stop answer, ~/status and metadata.yaml. The learner part (items 6 and 9:
a broken or NaN-holding bag in the folder) trains a learner process on such a folder.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.qos import QoSProfile
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gmmkvs_ros.ros.conversions import joint_state_msg, parse_trigger_message

import rosgraph
from bad_bags import motion, write_joint_bag
from test_recorder import PERIOD, T0, BagContent, Stream


class Attacker(Stream):
    """The synthetic 200 Hz stream, plus single messages broken in one way."""

    def one(self, *, positions=None, names=None, stamp_offset=0.0):
        """Publish one message at the next stamp slot (+ ``stamp_offset`` s), broken as asked."""
        self.k += 1
        msg = joint_state_msg(self.q, np.zeros(6), stamp=T0 + self.k * PERIOD + stamp_offset)
        if positions is not None:
            msg.position = [float(x) for x in positions]
        if names is not None:
            msg.name = list(names)
        self.pub.publish(msg)
        self.sent.append(msg)
        return msg


@pytest.fixture(scope="module")
def g(tmp_path_factory):
    dom = rosgraph.allocate_domain_id()
    logs = tmp_path_factory.mktemp("rec_hardening_logs")
    demo_dir = tmp_path_factory.mktemp("hardened_demos")
    params = {"demo_dir": str(demo_dir), "status_period": 0.05, "flush_period": 0.1,
              "still_time": 0.3, "min_duration": 0.5, "pre_roll": 0.1}
    rec = rosgraph.NodeProcess("recorder", dom, params=params, log_dir=logs)
    probe = rosgraph.Probe(dom, "rec_hardening_probe")
    status = probe.subscribe(String, "/recorder/status",
                             QoSProfile(depth=1000, durability=1, reliability=1))
    stream = Attacker(probe)
    try:
        probe.wait_for_subscribers(stream.pub, 1)
        probe.client(Trigger, "/recorder/start")
        yield {"rec": rec, "probe": probe, "status": status, "stream": stream, "dir": demo_dir,
               "dom": dom, "logs": logs}
    finally:
        probe.close()
        rec.close()
        rosgraph.release_domain_id(dom)


@pytest.fixture(autouse=True)
def _independent(request):
    """Each test starts with no open recording and no backlog, whatever the previous one left."""
    yield
    if "g" in request.fixturenames:
        g = request.getfixturevalue("g")
        sent = len(g["stream"].sent)  # the recorder has handled all of them (no backlog)
        _status(g, lambda s: s["received"] >= sent, f"the recorder to receive all {sent} messages",
                timeout=30.0)
        g["probe"].trigger("/recorder/discard")  # refused (harmless) when nothing is open
        if g["probe"].get_parameters("recorder", ["segmentation"])["segmentation"] != "manual":
            g["probe"].set_parameters("recorder", {"segmentation": "manual"})


def _status(g, pred, what, timeout=15.0):
    g["status"].wait_for(lambda ms: ms and pred(json.loads(ms[-1].data)), timeout, what)
    return json.loads(g["status"].last().data)


def _count(g, n, **extra):
    def ok(s):
        cur = s["current"]
        return cur and cur["count"] >= n and all(cur.get(k, 0) >= v for k, v in extra.items())
    return _status(g, ok, f"{n} messages recorded ({extra})")["current"]


def _start(g):
    r = g["probe"].trigger("/recorder/start")
    assert r.success, r.message
    return parse_trigger_message(r.message)["name"]


def _stop(g):
    r = g["probe"].trigger("/recorder/stop")
    print(f"\n[~/stop] {r.success} {r.message.split(' | ')[0]}")  # observed answers, for the docs
    return r, parse_trigger_message(r.message)


def _custom_data(bag: Path) -> dict:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return meta["custom_data"]


# ------------------------------------------------------------------ item 5: one bad message
def test_one_malformed_message_drops_only_itself_and_blocks_nothing(g):
    stream = g["stream"]
    name = _start(g)
    stream.still(0.2)                       # 40 good
    stream.one(positions=stream.q[:5])      # 6 names, 5 positions
    stream.move(1.0)                        # 200 good, same names as the bad one
    _count(g, 240)
    r, res = _stop(g)
    assert r.success, r.message
    assert res["count"] == 240, res
    assert res["rejected"] == 1 and res["rejected_by_kind"]["malformed"] == 1, res
    assert "1 refused" in r.message
    bag = g["dir"] / name
    assert BagContent(bag).n_samples == 240
    cd = _custom_data(bag)
    assert cd["rejected_messages"] == "1" and cd["rejected_malformed"] == "1", cd
    st = _status(g, lambda s: s["state"] == "idle", "idle")
    assert st["malformed"] >= 1 and st["rejected"] >= 1
    from diagnostic_msgs.msg import DiagnosticArray

    diag = g["probe"].subscribe(DiagnosticArray, "/diagnostics", 50)

    def counted(msgs):
        for m in reversed(msgs):
            for d in m.status:
                if d.name == "gmmkvs_ros: /recorder":
                    return {kv.key: kv.value for kv in d.values}
        return None

    values = diag.wait_for(counted, 15, "recorder diagnostics")
    assert int(values["malformed"]) >= 1 and int(values["rejected"]) >= 1, values
    # later recordings are not blocked
    again = _start(g)
    stream.still(0.05)
    _count(g, 10)
    r, res = _stop(g)
    assert r.success and res["name"] == again and res["rejected"] == 0, r.message


# ------------------------------------------------------------- item 6: the bag disappears
def _delete_bag_dir(staged: Path) -> None:
    shutil.rmtree(staged)


def _replace_data_file(staged: Path) -> None:
    data = next(staged.glob("*.mcap"))
    other = staged / "other.tmp"
    other.write_bytes(b"not the recording")
    os.replace(other, data)


@pytest.mark.parametrize("attack", [_delete_bag_dir, _replace_data_file],
                         ids=["bag_dir_deleted", "data_file_replaced"])
def test_bag_removed_mid_recording_is_detected_and_never_saved(g, attack):
    stream = g["stream"]
    name = _start(g)
    stream.still(0.2)
    _count(g, 40)
    staged = g["dir"] / ".partial" / name
    assert staged.is_dir()
    attack(staged)
    stream.still(0.5)  # messages keep coming: the recorder must notice within a flush period
    st = _status(g, lambda s: s["error"] and s["state"] == "idle", "an error in ~/status")
    print(f"\n[~/status error] {st['error']}")
    assert name in st["error"] and "NOT saved" in st["error"], st["error"]
    assert st["last"]["saved"] is False
    r, res = _stop(g)
    assert not r.success, r.message
    assert "NOT saved" in r.message and name in r.message and "saved " + name not in r.message
    assert not (g["dir"] / name).exists(), "a bag without its data was moved into place"
    # the recorder keeps working
    again = _start(g)
    stream.still(0.1)
    _count(g, 20)
    r, res = _stop(g)
    assert r.success and res["name"] == again, r.message
    assert BagContent(g["dir"] / again).n_samples == res["count"]


# ------------------------------------------------------------ item 7: one huge message
def test_huge_message_is_refused_unread_and_counted(g):
    stream = g["stream"]
    name = _start(g)
    stream.still(0.1)                                  # 20 good
    n = 40_000
    stream.one(names=[f"joint_{i:05d}" for i in range(n)], positions=np.zeros(n))
    stream.still(0.5)                                  # 100 good
    _count(g, 120, rejected=1)
    r, res = _stop(g)
    assert r.success, r.message
    assert res["count"] == 120 and res["rejected_by_kind"]["oversize"] == 1, res
    assert res["drops"] == 1  # its stamp slot is missing from the bag, and says so
    assert _custom_data(g["dir"] / name)["rejected_oversize"] == "1"


# ------------------------------------------------------------ item 8: stamps that jump
def test_future_and_backwards_stamps_never_end_a_recording(g):
    stream = g["stream"]
    name = _start(g)
    stream.still(0.5)                        # 100 good
    stream.one(stamp_offset=3600.0)          # one hour in the future
    stream.still(0.25)                       # 50 good
    stream.one(stamp_offset=-500.0)          # back in time
    stream.still(0.25)                       # 50 good
    _count(g, 202, stamp_jumps=2)
    st = _status(g, lambda s: True, "status")
    assert st["state"] == "recording", st   # max_duration (600 s) was not "reached"
    r, res = _stop(g)
    assert r.success, r.message
    assert res["name"] == name and res["count"] == 202 and res["stamp_jumps"] == 2, res
    assert res["duration"] == pytest.approx(201 * PERIOD, abs=1e-3), res
    assert _custom_data(g["dir"] / name)["stamp_jumps"] == "2"


# ---------------------------------------------------------------- item 9: NaN samples
def test_nonfinite_positions_are_recorded_raw_and_counted(g):
    stream = g["stream"]
    name = _start(g)
    stream.still(0.2)
    q = stream.q.copy()
    q[2] = math.nan
    stream.one(positions=q)
    stream.move(1.5)
    stream.still(0.2)
    _count(g, 381)
    r, res = _stop(g)
    assert r.success, r.message
    assert res["count"] == 381 and res["nonfinite"] == 1, res
    assert "1 non-finite" in r.message
    bag = g["dir"] / name
    content = BagContent(bag)
    assert int(np.sum(~np.isfinite(content.positions).all(axis=1))) == 1  # kept raw
    assert _custom_data(bag)["nonfinite_messages"] == "1"


# ------------------------------------------------ item 8 in auto mode (stamps during still)
def test_future_stamp_does_not_end_an_auto_demonstration(g):
    probe, stream = g["probe"], g["stream"]
    before = {p.name for p in g["dir"].iterdir()}
    st0 = _status(g, lambda s: True, "status")
    assert probe.set_parameters("recorder", {"segmentation": "auto"})[0].successful
    try:
        stream.still(0.5)
        stream.move(1.5)
        stream.still(0.1)
        stream.one(stamp_offset=3600.0)   # mid still_time: must not count as 1 h of stillness
        stream.still(0.6)
        _status(g, lambda s: s["saved"] >= st0["saved"] + 1 and s["state"] == "waiting_for_motion",
                "one auto demonstration")
    finally:
        assert probe.set_parameters("recorder", {"segmentation": "manual"})[0].successful
    new = sorted({p.name for p in g["dir"].iterdir() if not p.name.startswith(".")} - before)
    assert len(new) == 1, new
    res = json.loads(g["status"].last().data)["last"]
    above = 1 - 2 * np.arcsin(0.05 / 0.3) / np.pi
    assert res["stamp_jumps"] == 1
    assert res["duration"] == pytest.approx(0.1 + 1.5 * above + 0.3, abs=0.02), res


# ------------------------------------- items 6 and 9, learner side: the folder still trains
def test_learner_skips_a_broken_bag_and_repairs_an_isolated_nan(g, tmp_path):
    folder = tmp_path / "demos"
    for seed in range(2):
        t, q = motion(seed=seed, duration=2.0, rate=100.0)
        write_joint_bag(folder / f"good_{seed}", t, q)
    t, q = motion(seed=5, duration=2.0, rate=100.0)
    q[77, 2] = math.nan  # one NaN sample, as the recorder stores it (raw)
    write_joint_bag(folder / "one_nan", t, q)
    broken = folder / "broken_0001"  # what the old recorder left: metadata.yaml, no data
    shutil.copytree(folder / "good_0", broken)
    for f in broken.glob("*.mcap"):
        f.unlink()
    learner = rosgraph.NodeProcess(
        "learner", g["dom"], log_dir=g["logs"],
        params={"demo_dir": str(folder), "model_path": str(tmp_path / "model.json"),
                "space": "joint", "k_method": "fixed", "n_components": 3, "write_plots": False},
    )
    try:
        resp = g["probe"].call(Trigger, "/learner/train", timeout=90.0)
        assert resp.success, resp.message + "\n" + learner.output()[-3000:]
        info = parse_trigger_message(resp.message)
        assert info["n_demos"] == 3, info
        assert [Path(s["path"]).name for s in info["skipped"]] == ["broken_0001"], info["skipped"]
        assert "broken_0001" in resp.message and "skipped 1" in resp.message
        assert info["repaired_samples"] == 1 and "repaired 1 non-finite" in resp.message
        assert (tmp_path / "model.json").is_file()
    finally:
        learner.close()


# ------------------------------------------------ the new parameters cannot be abused
NEW_PARAM_ABUSE = [("stamp_tolerance", float("nan")), ("stamp_tolerance", 1e308),
                   ("stamp_tolerance", 0.0), ("stamp_tolerance", -1.0),
                   ("max_message_bytes", 0), ("max_message_bytes", -5), ("max_message_bytes", 2**40),
                   ("max_message_bytes", "big")]


@pytest.mark.parametrize("name,value", NEW_PARAM_ABUSE, ids=[f"{n}={v}" for n, v in NEW_PARAM_ABUSE])
def test_new_parameters_refuse_abuse(g, name, value):
    probe = g["probe"]
    before = probe.get_parameters("recorder", [name])[name]
    (res,) = probe.set_parameters("recorder", {name: value})
    assert not res.successful and res.reason, f"{name}={value!r} accepted"
    assert probe.get_parameters("recorder", [name])[name] == before


# ------------------------------------------------------------------------- no graph
def test_joint_name_check_is_linear_and_its_message_short():
    from gmmkvs_ros.ros.conversions import joint_name_mismatch
    from gmmkvs_ros.data.arm import JOINT_NAMES

    n = 200_000  # quadratic names.count() took minutes here; one pass is instant
    names = [f"j{i}" for i in range(n)] + [JOINT_NAMES[0]] * 2
    msg = joint_name_mismatch(names, JOINT_NAMES)
    assert msg.startswith("joint names do not match the arm: missing upperArm_joint")
    assert f"repeated {JOINT_NAMES[0]}" in msg and f"(+{n - 12} more)" in msg
    assert len(msg) < 2000
    assert joint_name_mismatch(list(JOINT_NAMES) + ["finger_l", "finger_r"], JOINT_NAMES) is None


def test_stamp_clock_flags_jumps_once_and_follows_a_clock_reset():
    from gmmkvs_ros.data.recording import StampClock as _StampClock

    clock = _StampClock(tolerance=1.0)
    out = [clock(100.0 + 0.005 * k, 5.0 + 0.005 * k) for k in range(10)]
    out.append(clock(100.05 + 3600.0, 5.05))                  # one future stamp
    out += [clock(100.0 + 0.005 * k, 5.0 + 0.005 * k) for k in range(11, 20)]
    out += [clock(0.005 * k, 5.0 + 0.005 * k) for k in range(20, 30)]  # the clock reset to 0
    t = np.array([o[0] for o in out])
    assert [i for i, o in enumerate(out) if o[1]] == [10, 20]  # the future stamp, the reset
    assert t[-1] - t[0] == pytest.approx(29 * 0.005, abs=1e-9)
    burst = _StampClock(tolerance=1.0)  # a backlog delivered at once: stamps lag, trusted
    assert not any(burst(1.0 + 0.005 * k, 7.0)[1] for k in range(100))


@pytest.mark.parametrize("attack", [_delete_bag_dir, _replace_data_file],
                         ids=["bag_dir_deleted", "data_file_replaced"])
def test_writer_detects_its_data_file_gone_and_writes_no_metadata(tmp_path, attack):
    from gmmkvs_ros.data.bag_metadata import BagWriteError
    from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
    from rclpy.serialization import serialize_message

    bag = tmp_path / "bag"
    w = Rosbag2McapWriter(bag, fsync=False)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    data = serialize_message(joint_state_msg(np.zeros(6), stamp=1.0))
    w.write_raw("/joint_states", data, 1)
    w.flush()
    attack(bag)
    w.write_raw("/joint_states", data, 2)
    with pytest.raises(BagWriteError, match="deleted|replaced"):
        w.flush()
    with pytest.raises(BagWriteError, match="deleted|replaced|removed"):
        w.close()
    assert not (bag / "metadata.yaml").exists()
