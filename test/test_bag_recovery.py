"""What recovery reports and writes (issue 15, Deliver 3), exact expectations.

* the report of a complete, a cut, a damaged, an empty and a misnamed bag: every field of
  RecoveryReport / FileRecovery, its notes word for word, the rebuilt metadata.yaml;
* recovery's own writes: the rebuilt file is fsync-ed before it replaces the cut one,
  leftovers of an earlier recovery are replaced, the backup is a copy where hard links
  fail, and a failed rebuild leaves the cut original as it was;
* MCAP files written by another writer (the mcap library): complete without
  metadata.yaml, and with a schemaless channel.
"""
from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest
import yaml

from bad_bags import chunk_table, tree_digest
from test_bag_integrity import JS, STR, T0, _open, _read, _stream, _write_all

from gmmkvs_ros.data.bag_metadata import BagError, default_qos_profile, message_definition
from gmmkvs_ros.data.bag_recovery import FileRecovery, recover_bag
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter


def test_complete_bag_is_reported_and_left_untouched(tmp_path):
    stream = _stream(250)
    bag = tmp_path / "b"
    _write_all(bag, stream, fsync=False)
    before = tree_digest(bag)
    report = recover_bag(bag, fsync=False)
    size = (bag / "b_0.mcap").stat().st_size
    assert report.bag_dir == str(bag)
    assert (report.ok, report.action, report.messages, report.notes) == (True, "none", 250, [])
    assert report.files == [FileRecovery(str(bag / "b_0.mcap"), True, 250, size, size)]
    assert report.topics == {"/joint_states": 214, "/note": 36}
    assert (report.start_ns, report.end_ns) == (stream[0][2], stream[-1][2])
    assert tree_digest(bag) == before


def _bare_and_custom(w: Rosbag2McapWriter) -> str:
    """Add a topic with no type hash (as some writers store it) and one with a hash of its
    own; return that hash."""
    msgdef, _ = message_definition(JS)
    custom = "RIHS01_" + "ab" * 32
    w.add_topic("/bare", JS, msgdef=msgdef, type_hash="")
    w.add_topic("/custom", JS, msgdef=msgdef, type_hash=custom)
    return custom


def test_recovery_report_and_metadata_of_a_cut_bag(tmp_path):
    stream = _stream(60)
    bag = tmp_path / "b"
    w = _open(bag, chunk_size=1 << 30, max_chunk_duration=1e6, fsync=False)
    custom = _bare_and_custom(w)
    for topic, data, log, pub in stream[:40]:
        w.write_raw(topic, data, log, pub)
    w.write_raw("/bare", stream[0][1], T0 + 10**9)
    w.write_raw("/custom", stream[0][1], T0 + 10**9 + 1)
    w.flush()
    for topic, data, log, pub in stream[40:]:
        w.write_raw(topic, data, log, pub)
    w.abort()
    size = (bag / "b_0.mcap").stat().st_size
    report = recover_bag(bag, fsync=False)
    path = bag / "b_0.mcap"
    # the file ends after a whole chunk: the reader meets the end of the file (no message)
    assert report.files == [FileRecovery(str(path), False, 42, size, None, "EndOfFile",
                                         True, str(bag / "b_0.mcap.truncated"))]
    assert report.notes == [
        "b_0.mcap: cut short (EndOfFile); kept 42 messages from the finished chunks, the "
        "chunk being written when the writer died is lost"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"] == {"recovered_by": "gmmkvs recover"}
    assert info["message_count"] == 42 and info["relative_file_paths"] == ["b_0.mcap"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 10**9 + 1
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {
        "/joint_states": 34, "/note": 6, "/bare": 1, "/custom": 1}
    hashes = {n: t["topic_metadata"]["type_description_hash"] for n, t in topics.items()}
    # a channel without a hash gets the Jazzy one; a stored hash is kept as it is
    assert hashes["/bare"] == hashes["/joint_states"] == message_definition(JS)[1]
    assert hashes["/custom"] == custom and hashes["/note"] == message_definition(STR)[1]
    assert topics["/note"]["topic_metadata"]["offered_qos_profiles"] == [
        default_qos_profile("best_effort", 5)]
    assert topics["/bare"]["topic_metadata"]["offered_qos_profiles"] == []


def test_each_kind_of_damage_is_named_by_its_exception(tmp_path):
    """The reason of a failed read names the exception: CRC error, end of file, or a
    record cut inside its header (struct.error from the mcap reader)."""
    src = tmp_path / "src"
    _write_all(src, _stream(300), fsync=False)
    raw = (src / "src_0.mcap").read_bytes()
    chunks = chunk_table(src / "src_0.mcap")
    flipped = bytearray(raw)
    flipped[chunks[1][0] + 500] ^= 0x40
    cases = {"crc": bytes(flipped), "one_byte": raw[:1], "record_cut": raw[:18]}
    errors = {}
    for name, data in cases.items():
        bag = tmp_path / name
        bag.mkdir()
        (bag / f"{name}_0.mcap").write_bytes(data)
        report = recover_bag(bag, keep_original=False, fsync=False)
        errors[name] = report.files[0].error
    assert errors["crc"].startswith("CRCValidationError: crc validation failed in Chunk")
    assert errors["one_byte"].startswith("error: unpack requires a buffer of")
    assert errors["record_cut"].startswith("error: unpack requires a buffer of")


def test_a_valid_file_without_channels_is_left_alone(tmp_path):
    from mcap.writer import Writer

    bag = tmp_path / "e"
    bag.mkdir()
    with open(bag / "e_0.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        w.finish()
    before = tree_digest(bag)
    report = recover_bag(bag, fsync=False)
    assert (report.ok, report.action, report.messages) == (False, "failed", 0)
    assert report.notes == [
        "e_0.mcap: no channel or message could be read (empty); the file was left as it is "
        "and is not listed in metadata.yaml",
        "nothing recoverable: no metadata.yaml was written"]
    assert tree_digest(bag) == before


def test_a_folder_without_its_data_file_names_the_expected_file(tmp_path):
    bag = tmp_path / "rec.partial"
    bag.mkdir()
    (bag / "other_0.mcap").write_bytes(b"")  # not this bag's file
    with pytest.raises(BagError, match=r"rec\.partial holds no \.mcap data file of its own "
                                       r"\(expected rec_0\.mcap\): nothing to recover$"):
        recover_bag(bag)
    with pytest.raises(BagError, match="is not a bag directory"):
        recover_bag(bag / "other_0.mcap")


# ---------------------------------------------------------------- recovery's own writes
def _cut_bag(tmp_path, name="b", n=300):
    bag = tmp_path / name
    _write_all(bag, _stream(n), fsync=False)
    path = bag / f"{name}_0.mcap"
    chunks = chunk_table(path)
    raw = path.read_bytes()
    (bag / "metadata.yaml").unlink()
    path.write_bytes(raw[:chunks[1][1] + 10])
    return bag, path, raw[:chunks[1][1] + 10], sum(c[2] for c in chunks[:2])


@pytest.mark.parametrize("fsync", [True, False])
def test_recovery_fsyncs_the_rebuilt_file_and_metadata(tmp_path, monkeypatch, fsync):
    bag, _path, _cut, _n = _cut_bag(tmp_path)
    names = []
    real = os.fsync

    def counting(fd):
        names.append(os.path.basename(os.readlink(f"/proc/self/fd/{fd}")))
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    assert recover_bag(bag, fsync=fsync).ok
    if not fsync:
        assert names == []
        return
    assert names[0] == ".b_0.mcap.recovering"  # the rebuilt file, before it replaces the cut one
    assert any(n.startswith(".metadata.yaml.") for n in names[1:]) and names[-1] == "b", names


def test_recovery_replaces_leftovers_of_an_earlier_recovery(tmp_path):
    bag, path, cut, n = _cut_bag(tmp_path)
    (bag / ".b_0.mcap.recovering").write_bytes(b"half-written by a killed recovery")
    (bag / "b_0.mcap.truncated").write_bytes(b"an older backup")
    report = recover_bag(bag, fsync=False)
    assert report.ok and report.messages == n
    assert (bag / "b_0.mcap.truncated").read_bytes() == cut
    assert not (bag / ".b_0.mcap.recovering").exists()
    assert sorted(os.listdir(bag)) == ["b_0.mcap", "b_0.mcap.truncated", "metadata.yaml"]


def test_recovery_copies_the_original_where_hard_links_fail(tmp_path, monkeypatch):
    bag, path, cut, n = _cut_bag(tmp_path)

    def no_link(*_a, **_k):
        raise OSError(errno.EPERM, "hard links not supported here")

    monkeypatch.setattr(os, "link", no_link)
    report = recover_bag(bag, fsync=False)
    assert report.ok and report.files[0].backup == str(bag / "b_0.mcap.truncated")
    assert (bag / "b_0.mcap.truncated").read_bytes() == cut
    assert os.stat(bag / "b_0.mcap.truncated").st_ino != os.stat(path).st_ino
    assert len(_read(path)) == n


def test_a_failed_rebuild_loses_nothing(tmp_path, monkeypatch):
    """Disk full while the rebuilt file is finished: the cut original stays as it was, no
    temporary file or metadata.yaml is left, and the error reaches the caller."""
    bag, path, cut, _n = _cut_bag(tmp_path)
    import gmmkvs_ros.data.bag_recovery as bag_recovery

    def full(self):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(bag_recovery.McapFile, "finish", full)
    with pytest.raises(OSError, match="No space left on device"):
        recover_bag(bag, fsync=False)
    assert sorted(os.listdir(bag)) == ["b_0.mcap"]
    assert path.read_bytes() == cut


def _raw_mcap(path: Path, *, schema: bool, messages: int, finish: bool) -> None:
    """An MCAP file written with the mcap library: one channel on /raw (with a JointState
    schema, or schemaless), ``messages`` messages, and a summary only if ``finish``."""
    from mcap.writer import Writer

    fh = open(path, "wb")
    w = Writer(fh)
    w.start(profile="ros2", library="test")
    sid = w.register_schema(name=JS, encoding="ros2msg",
                            data=message_definition(JS)[0].encode()) if schema else 0
    cid = w.register_channel(topic="/raw", message_encoding="cdr", schema_id=sid)
    for i in range(messages):
        w.add_message(channel_id=cid, log_time=T0 + i, publish_time=T0 + i, data=b"\0\1\0\0",
                      sequence=i)
    if finish:
        w.finish()
    else:
        w.flush()  # the records so far reach the file as a finished chunk
    fh.close()


@pytest.mark.parametrize("messages", [0, 3])
def test_complete_mcap_without_metadata_gets_metadata_only(tmp_path, messages):
    """The writer died after the MCAP summary, before metadata.yaml: the data file is
    kept as it is (not rewritten) and metadata.yaml is written, also with no message."""
    bag = tmp_path / "m"
    bag.mkdir()
    path = bag / "m_0.mcap"
    _raw_mcap(path, schema=True, messages=messages, finish=True)
    before = path.read_bytes()
    report = recover_bag(bag, fsync=False)
    assert (report.ok, report.action, report.messages) == (True, "rebuilt", messages)
    assert report.files == [FileRecovery(str(path), True, messages, len(before), len(before))]
    assert path.read_bytes() == before and not (bag / "m_0.mcap.truncated").exists()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == messages
    assert info["starting_time"]["nanoseconds_since_epoch"] == (T0 if messages else 0)
    assert info["files"][0]["duration"]["nanoseconds"] == max(messages - 1, 0)
    (topic,) = info["topics_with_message_count"]
    assert topic["message_count"] == messages and topic["topic_metadata"]["type"] == JS


def test_schemaless_channel_recovers_with_an_empty_type(tmp_path):
    bag = tmp_path / "s"
    bag.mkdir()
    _raw_mcap(bag / "s_0.mcap", schema=False, messages=4, finish=False)
    report = recover_bag(bag, fsync=False)
    assert report.ok and report.messages == 4 and report.files[0].rewritten
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (topic,) = info["topics_with_message_count"]
    assert topic["topic_metadata"]["type"] == "" and topic["message_count"] == 4
    assert topic["topic_metadata"]["type_description_hash"] == ""
