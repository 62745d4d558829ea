"""Integrity of the bag writer and of recovery (issue 15, Deliver 3), exact expectations.

* every finished chunk is fsync-ed before the writer goes on (os.fsync counted, and the
  file size at each fsync is exactly the end of a chunk);
* recovery returns exactly the prefix of what was written: the same bytes, log and
  publish times, sequence numbers and topics, for every message of every finished chunk,
  and nothing after a cut;
* a flipped byte inside a chunk is detected by its CRC: recovery stops before that chunk;
* a full disk (OSError ENOSPC from the file, simulated: no root, no tmpfs) gives an error
  that says so, and what reached the disk recovers as an exact prefix;
* the writer's edges: chunks end exactly at the time span and byte size, a deleted or
  replaced data file is named, a closed writer refuses writes, times and sequence numbers
  are stored as given (test_bag_recovery.py: what recovery reports and writes).
"""
from __future__ import annotations

import errno
import io
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from bad_bags import chunk_table

import gmmkvs_ros.data.bag_writer as bag_writer
from gmmkvs_ros.data.bag_metadata import (
    BagWriteError,
    default_qos_profile,
    jazzy_typestore,
)
from gmmkvs_ros.data.bag_recovery import recover_bag
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

JS = "sensor_msgs/msg/JointState"
STR = "std_msgs/msg/String"
T0 = 1_700_000_000_000_000_000
PERIOD = 5_000_000  # 200 Hz


def _joint_state(i: int) -> bytes:
    ts = jazzy_typestore()
    t = ts.types
    stamp = T0 + i * PERIOD
    msg = t[JS](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
            frame_id=""),
        name=[f"j{k}" for k in range(6)], position=np.arange(6) * 1e-3 * i,
        velocity=np.full(6, 0.01 * i), effort=np.zeros(0))
    return bytes(ts.serialize_cdr(msg, JS))


def _text(i: int) -> bytes:
    ts = jazzy_typestore()
    return bytes(ts.serialize_cdr(ts.types[STR](data="x" * (i % 37)), STR))


def _stream(n: int) -> list[tuple[str, bytes, int, int]]:
    """n messages on two topics: (topic, cdr, log_ns, publish_ns); every 7th is a String."""
    out = []
    for i in range(n):
        topic, data = ("/note", _text(i)) if i % 7 == 3 else ("/joint_states", _joint_state(i))
        out.append((topic, data, T0 + i * PERIOD, T0 + i * PERIOD - 1000 * i))
    return out


def _open(bag: Path, **kw) -> Rosbag2McapWriter:
    w = Rosbag2McapWriter(bag, **kw)
    w.add_topic("/joint_states", JS, [default_qos_profile()])
    w.add_topic("/note", STR, [default_qos_profile("best_effort", 5)])
    return w


def _read(mcap_path: Path) -> list[tuple[str, bytes, int, int, int]]:
    """Every message of a complete MCAP file: (topic, data, log, publish, sequence)."""
    with open(mcap_path, "rb") as fh:
        r = make_reader(fh)
        return [(ch.topic, bytes(m.data), m.log_time, m.publish_time, m.sequence)
                for _s, ch, m in r.iter_messages(log_time_order=False)]


def _expected(stream, upto: int) -> list[tuple[str, bytes, int, int, int]]:
    """The first ``upto`` messages of ``stream`` as a reader must return them."""
    seq: dict[str, int] = {}
    out = []
    for topic, data, log, pub in stream[:upto]:
        out.append((topic, data, log, pub, seq.get(topic, 0)))
        seq[topic] = seq.get(topic, 0) + 1
    return out


def _write_all(bag: Path, stream, **kw) -> None:
    with _open(bag, **kw) as w:
        for topic, data, log, pub in stream:
            w.write_raw(topic, data, log, pub)


# ---------------------------------------------------------------- fsync
@pytest.mark.parametrize("fsync", [True, False])
def test_every_finished_chunk_is_fsynced_at_its_end(tmp_path, monkeypatch, fsync):
    calls: list[tuple[str, int]] = []
    real = os.fsync

    def counting(fd):
        path = os.readlink(f"/proc/self/fd/{fd}")
        calls.append((os.path.basename(path), os.fstat(fd).st_size))
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    stream = _stream(700)  # 3.5 s at 200 Hz: chunks close on the 0.5 s span
    bag = tmp_path / "b"
    _write_all(bag, stream, fsync=fsync)
    data = [size for name, size in calls if name == "b_0.mcap"]
    if not fsync:
        assert calls == []
        return
    chunks = chunk_table(bag / "b_0.mcap")
    assert len(chunks) == 7 and sum(c[2] for c in chunks) == 700
    # one fsync per chunk closed while writing, exactly when the file ends where the next
    # chunk starts (the last chunk follows the rosbag2 metadata record close() adds), then
    # one on close (whole file)
    assert len(data) == len(chunks)
    assert data[:-2] == [c[0] for c in chunks[1:-1]]
    assert chunks[-2][1] < data[-2] < chunks[-1][0]
    assert data[-1] == (bag / "b_0.mcap").stat().st_size
    # metadata.yaml: written to a temporary file, fsync-ed, then renamed
    meta = [name for name, _ in calls if name != "b_0.mcap"]
    assert any(n.startswith(".metadata.yaml.") for n in meta), calls
    assert meta[-1] == "b", calls  # and the folder entry made durable last


def test_explicit_flush_is_fsynced(tmp_path, monkeypatch):
    sizes = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (sizes.append(os.fstat(fd).st_size), real(fd)))
    w = _open(tmp_path / "b", chunk_size=1 << 30, max_chunk_duration=1e6)
    stream = _stream(50)
    for topic, data, log, pub in stream[:20]:
        w.write_raw(topic, data, log, pub)
    assert sizes == []  # no chunk is due yet
    w.flush()
    assert len(sizes) == 1 and sizes[0] == (tmp_path / "b" / "b_0.mcap").stat().st_size
    w.abort()


# ---------------------------------------------------------------- exact prefix
@pytest.mark.parametrize("flush_at", [[1], [13, 14], [5, 40, 41, 99], [120]])
def test_recovery_returns_exactly_what_was_flushed(tmp_path, flush_at):
    """Chunks end only at explicit flushes; the writer then dies (abort = no summary, no
    metadata): recovery returns exactly the messages before the last flush."""
    stream = _stream(120)
    bag = tmp_path / "b"
    w = _open(bag, chunk_size=1 << 30, max_chunk_duration=1e6, fsync=False)
    for i, (topic, data, log, pub) in enumerate(stream, start=1):
        w.write_raw(topic, data, log, pub)
        if i in flush_at:
            w.flush()
    w.abort()
    report = recover_bag(bag, fsync=False)
    last = max(flush_at)
    assert report.ok and report.action == "rebuilt", report.to_dict()
    assert report.messages == last
    got = _read(bag / "b_0.mcap")
    assert got == _expected(stream, last)
    want = _expected(stream, last)
    assert report.topics == {t: sum(1 for m in want if m[0] == t) for t in {m[0] for m in want}}
    assert report.start_ns == stream[0][2] and report.end_ns == stream[last - 1][2]
    assert (bag / "b_0.mcap.truncated").exists()


def test_recovery_of_a_cut_at_every_chunk_boundary_and_inside(tmp_path):
    """Cutting a complete file anywhere keeps exactly the chunks that end before the cut."""
    stream = _stream(600)
    src = tmp_path / "src"
    _write_all(src, stream, fsync=False)
    raw = (src / "src_0.mcap").read_bytes()
    chunks = chunk_table(src / "src_0.mcap")
    cuts = sorted({c[1] for c in chunks[:-1]} | {c[1] + 1 for c in chunks[:-1]}
                  | {c[1] - 1 for c in chunks[1:-1]} | {(c[0] + c[1]) // 2 for c in chunks})
    for k, cut in enumerate(cuts):
        bag = tmp_path / f"c{k}"
        bag.mkdir()
        (bag / f"c{k}_0.mcap").write_bytes(raw[:cut])
        report = recover_bag(bag, keep_original=False, fsync=False)
        n = sum(c[2] for c in chunks if c[1] <= cut)
        assert report.messages == n, (cut, report.to_dict())
        if n == 0:  # the schemas and channels live in the first chunk: nothing to rebuild
            assert not report.ok and not (bag / "metadata.yaml").exists()
            continue
        assert report.ok, report.to_dict()
        assert _read(bag / f"c{k}_0.mcap") == _expected(stream, n), cut


_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    sys.path.insert(0, {testdir!r})
    from test_bag_integrity import _open, _stream
    from pathlib import Path
    flushed = []
    real = os.fsync
    w = None
    def counting(fd):
        real(fd)
        flushed.append(w.message_count)
    os.fsync = counting
    w = _open(Path({bag!r}), fsync=True)
    for topic, data, log, pub in _stream({n}):
        w.write_raw(topic, data, log, pub)
    print(flushed[-1], flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_sigkill_then_recovery_is_the_exact_fsynced_prefix(tmp_path):
    n = 1000
    bag = tmp_path / "k"
    code = _CHILD.format(testdir=str(Path(__file__).parent), bag=str(bag), n=n)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    durable = int(proc.stdout.split()[-1])
    # the 0.5 s chunk span at 200 Hz: 101 messages per chunk, 9 chunks done, 91 lost
    assert durable == 909
    report = recover_bag(bag, fsync=False)
    assert report.ok and report.messages == durable, report.to_dict()
    assert _read(bag / "k_0.mcap") == _expected(_stream(n), durable)


# ---------------------------------------------------------------- CRC
def test_flipped_byte_inside_a_chunk_is_caught_by_its_crc(tmp_path):
    stream = _stream(600)
    bag = tmp_path / "b"
    _write_all(bag, stream, fsync=False)
    path = bag / "b_0.mcap"
    chunks = chunk_table(path)
    raw = bytearray(path.read_bytes())
    # a payload byte of a message in the 4th chunk: the records still parse, only the
    # chunk CRC can tell
    target = sum(c[2] for c in chunks[:3]) + 5
    blob = stream[target][1]
    at = raw.find(blob, chunks[3][0])
    assert chunks[3][0] < at < chunks[3][1]
    raw[at + len(blob) - 3] ^= 0x40
    path.write_bytes(bytes(raw))
    report = recover_bag(bag, fsync=False)
    kept = sum(c[2] for c in chunks[:3])
    assert report.ok and report.action == "rebuilt", report.to_dict()
    assert report.messages == kept
    assert any("crc" in note.lower() for note in report.notes), report.notes
    assert _read(path) == _expected(stream, kept)
    assert (bag / "b_0.mcap.truncated").read_bytes() == bytes(raw)


# ---------------------------------------------------------------- disk full
class _FullDisk(io.FileIO):
    """A file on a disk with ``budget`` free bytes: short write, then ENOSPC."""

    budget = 0

    def write(self, b):
        left = type(self).budget - self.tell()
        if left <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(bytes(b)[:left])


@pytest.mark.parametrize("chunk_in_flight", [False, True])
def test_disk_full_is_reported_and_the_written_prefix_recovers(tmp_path, monkeypatch, chunk_in_flight):
    stream = _stream(900)
    ref = tmp_path / "ref"
    _write_all(ref, stream, fsync=False)
    chunks = chunk_table(ref / "ref_0.mcap")
    # free space ends exactly at a chunk end, or in the middle of the next chunk
    budget = chunks[4][1] + ((chunks[5][1] - chunks[5][0]) // 2 if chunk_in_flight else 0)
    _FullDisk.budget = budget
    real_open = open

    def full_open(path, mode="r", *a, **kw):
        if "x" in mode and "b" in mode:
            return io.BufferedWriter(_FullDisk(path, "x"))
        return real_open(path, mode, *a, **kw)

    monkeypatch.setattr(bag_writer, "open", full_open, raising=False)
    bag = tmp_path / "full"
    w = _open(bag, fsync=False)
    with pytest.raises(BagWriteError, match="No space left on device") as info:
        for topic, data, log, pub in stream:
            w.write_raw(topic, data, log, pub)
    assert "full_0.mcap" in str(info.value)
    assert (bag / "full_0.mcap").stat().st_size <= budget
    with pytest.raises(BagWriteError, match=r"gmmkvs recover"):
        w.close()
    monkeypatch.undo()
    report = recover_bag(bag, fsync=False)
    n = sum(c[2] for c in chunks if c[1] <= budget)
    assert n == sum(c[2] for c in chunks[:5])
    assert report.ok and report.messages == n, report.to_dict()
    assert _read(bag / "full_0.mcap") == _expected(stream, n)


# ---------------------------------------------------------------- writer edges
@pytest.mark.parametrize("what", ["deleted", "replaced"])
def test_data_file_gone_or_replaced_is_named(tmp_path, what):
    bag = tmp_path / "b"
    w = _open(bag, fsync=False)
    topic, data, log, pub = _stream(1)[0]
    w.write_raw(topic, data, log, pub)
    path = bag / "b_0.mcap"
    if what == "deleted":
        path.unlink()
        match = r"b_0\.mcap was deleted \(or its folder was\) while it was being written"
    else:
        other = tmp_path / "other"
        other.write_bytes(b"x")
        os.replace(other, path)
        match = r"b_0\.mcap was replaced by another file while it was being written"
    with pytest.raises(BagWriteError, match=match):
        w.flush()
    w.abort()


@pytest.mark.parametrize("cause", ["deleted", "disk full"])
def test_failed_chunk_end_inside_a_write_is_reported_once_and_counted(tmp_path, monkeypatch, cause):
    """A chunk end that fails inside write_raw (the message is already in the chunk): the
    error names the cause once (no "writing ... failed: writing ... failed" chain), and
    the topic counts still add up to the file's message count."""
    bag = tmp_path / "b"
    w = _open(bag, fsync=False, chunk_size=1 << 30, max_chunk_duration=0.05)
    stream = _stream(40)
    for topic, data, log, pub in stream[:5]:  # 5 x 5 ms: the chunk is still open
        w.write_raw(topic, data, log, pub)
    if cause == "deleted":
        (bag / "b_0.mcap").unlink()
        match = r"^b_0\.mcap was deleted \(or its folder was\) while it was being written"
    else:
        def no_space(*a, **kw):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(w._file._writer, "flush", no_space)
        match = r"^writing .*b_0\.mcap failed: \[Errno 28\] No space left on device$"
    with pytest.raises(BagWriteError) as info:
        for topic, data, log, pub in stream[5:]:
            w.write_raw(topic, data, log, pub)
    msg = str(info.value).replace(str(bag) + os.sep, "")
    assert re.search(match, msg), msg
    assert msg.count("failed") <= 1
    meta = w._metadata()["rosbag2_bagfile_information"]
    assert w.message_count == 11  # the 11th message ended the 50 ms chunk
    assert sum(t["message_count"] for t in meta["topics_with_message_count"]) == w.message_count
    w.abort()


def test_closed_writer_refuses_writes_and_closes_once(tmp_path):
    bag = tmp_path / "b"
    stream = _stream(30)
    w = _open(bag, fsync=False)
    for topic, data, log, pub in stream:
        w.write_raw(topic, data, log, pub)
    w.close()
    meta = (bag / "metadata.yaml").read_bytes()
    data_file = (bag / "b_0.mcap").read_bytes()
    w.close()  # a second close does nothing
    with pytest.raises(BagWriteError, match=r"bag .*b is closed"):
        w.write_raw(*stream[0])
    with pytest.raises(BagWriteError, match="is closed"):
        w.flush()
    assert (bag / "metadata.yaml").read_bytes() == meta
    assert (bag / "b_0.mcap").read_bytes() == data_file
    assert _read(bag / "b_0.mcap") == _expected(stream, 30)


def test_only_the_writer_policy_ends_chunks(tmp_path):
    """mcap's own chunk limit (1 MiB by default) never splits a chunk: with a 1 GiB chunk
    size and no time limit, 1.5 MiB of messages make exactly one chunk."""
    ts = jazzy_typestore()
    blob = bytes(ts.serialize_cdr(ts.types[STR](data="y" * 10_000), STR))
    bag = tmp_path / "b"
    with Rosbag2McapWriter(bag, chunk_size=1 << 30, max_chunk_duration=1e6, fsync=False) as w:
        w.add_topic("/note", STR)
        for i in range(150):
            w.write_raw("/note", blob, T0 + i)
    chunks = chunk_table(bag / "b_0.mcap")
    assert len(chunks) == 1 and chunks[0][2] == 150


def test_chunks_end_exactly_at_the_time_span(tmp_path):
    """A chunk ends with the message whose log time is max_chunk_duration after its first:
    0.5 s at 200 Hz is 101 messages."""
    bag = tmp_path / "b"
    _write_all(bag, _stream(700), fsync=False)
    assert [c[2] for c in chunk_table(bag / "b_0.mcap")] == [101] * 6 + [94]


@pytest.mark.parametrize("extra, per_chunk", [(0, 5), (1, 6)])
def test_chunks_end_exactly_at_the_byte_size(tmp_path, extra, per_chunk):
    """A chunk ends once its Message records (payload + 31 bytes: opcode 1, length 8,
    channel 2, sequence 4, log and publish time 8 + 8) reach chunk_size."""
    ts = jazzy_typestore()
    blob = bytes(ts.serialize_cdr(ts.types[STR](data="z" * 200), STR))
    bag = tmp_path / "b"
    with Rosbag2McapWriter(bag, chunk_size=5 * (len(blob) + 31) + extra,
                           max_chunk_duration=1e6, fsync=False) as w:
        w.add_topic("/note", STR)
        for i in range(60):
            w.write_raw("/note", blob, T0 + i)
    counts = [c[2] for c in chunk_table(bag / "b_0.mcap")]
    assert counts == [per_chunk] * (60 // per_chunk)


def test_times_sequences_and_metadata_span_out_of_order_writes(tmp_path):
    """publish time defaults to the log time; sequence numbers count per topic and wrap
    at 2**32; metadata spans the earliest to the latest log time, in any write order."""
    bag = tmp_path / "b"
    w = _open(bag, fsync=False)
    data = _stream(1)[0][1]
    w._topics["/note"].sequence = 0xFFFFFFFF
    logs = [T0 + 5, T0 + 3, T0 + 9, T0 + 7]
    for log in logs:
        w.write_raw("/joint_states", data, log)
    w.write_raw("/note", data, 0, 11)  # time 0 is a valid time
    w.write_raw("/note", data, T0)
    with pytest.raises(BagWriteError, match="log_time_ns must be >= 0, got -1"):
        w.write_raw("/note", data, -1)
    assert w.message_count == 6
    w.close()
    got = _read(bag / "b_0.mcap")
    assert [(t, lg, p, s) for t, _d, lg, p, s in got] == [
        ("/joint_states", T0 + 5, T0 + 5, 0), ("/joint_states", T0 + 3, T0 + 3, 1),
        ("/joint_states", T0 + 9, T0 + 9, 2), ("/joint_states", T0 + 7, T0 + 7, 3),
        ("/note", 0, 11, 0xFFFFFFFF), ("/note", T0, T0, 0)]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert info["duration"]["nanoseconds"] == T0 + 9
    assert info["files"][0]["duration"]["nanoseconds"] == T0 + 9


def test_data_file_unlinked_under_its_name_is_named(tmp_path, monkeypatch):
    """The path still leads to the file but its last link went between the two checks (a
    race): the link count of the open file tells."""
    bag = tmp_path / "b"
    w = _open(bag, fsync=False)
    fd = w._file._fh.fileno()
    real = os.fstat

    def unlinked(n):
        st = real(n)
        if n != fd:
            return st
        return os.stat_result((st.st_mode, st.st_ino, st.st_dev, 0, *tuple(st)[4:10]))

    monkeypatch.setattr(os, "fstat", unlinked)
    with pytest.raises(BagWriteError, match=r"b_0\.mcap was deleted while it was being written$"):
        w.check_on_disk()
    monkeypatch.undo()
    w.abort()


def test_a_finished_data_file_ignores_flush_and_finish(tmp_path):
    from gmmkvs_ros.data.bag_writer import McapFile

    path = tmp_path / "f.mcap"
    f = McapFile(path, chunk_size=1 << 20, max_chunk_duration_ns=10**9, fsync=False,
                 compression="none")
    f.finish()
    data = path.read_bytes()
    assert f.closed is True
    f.flush()
    f.finish()
    f.abort()
    assert path.read_bytes() == data


def test_writer_header_compression_and_embedded_metadata(tmp_path):
    """The MCAP header names the writer; zstd chunks read back; the rosbag2 metadata
    record holds the same document as metadata.yaml; a closed-by-abort writer refuses."""
    bag = tmp_path / "z"
    stream = _stream(40)
    _write_all(bag, stream, fsync=False, compression="zstd")
    with open(bag / "z_0.mcap", "rb") as fh:
        r = make_reader(fh)
        assert r.get_header().library == "gmmkvs_ros (mcap python writer)"
        (record,) = [m for m in r.iter_metadata() if m.name == "rosbag2"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert yaml.safe_load(record.metadata["serialized_metadata"]) == info
    assert record.metadata["ROS_DISTRO"] == "jazzy" and info["compression_format"] == "zstd"
    assert _read(bag / "z_0.mcap") == _expected(stream, 40)
    with pytest.raises(BagWriteError, match=r"^unknown compression 'brotli'; use one of 'none', "
                                            r"'zstd', 'lz4'$"):
        Rosbag2McapWriter(tmp_path / "br", compression="brotli")
    w = _open(tmp_path / "a", fsync=False)
    w.abort()
    with pytest.raises(BagWriteError, match="is closed"):
        w.write_raw(*stream[0])
    with pytest.raises(BagWriteError, match=r"is 3 bytes: serialized CDR has at least the "
                                            r"4-byte encapsulation header$"):
        _open(tmp_path / "c", fsync=False).write_raw("/note", b"abc", T0)


def test_scan_of_a_complete_file_gives_its_size(tmp_path):
    from gmmkvs_ros.data.bag_recovery import scan_mcap

    _write_all(tmp_path / "b", _stream(20), fsync=False)
    path = tmp_path / "b" / "b_0.mcap"
    scan = scan_mcap(path)
    assert (scan.complete, scan.error, scan.bytes_used) == (True, None, path.stat().st_size)
    assert len(scan.messages) == 20 and len(scan.channels) == 2
