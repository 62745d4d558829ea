"""Crash recovery of rosbag2 MCAP bags: rebuild a bag whose writer was killed.

A killed :class:`~gmmkvs_ros.data.bag_writer.Rosbag2McapWriter` leaves an MCAP file
without its summary and no ``metadata.yaml``.  :func:`recover_bag` reads every data file
front to back with CRC validation, keeps every record of the finished chunks before a
cut or a corrupted chunk, rewrites the file with a full summary and writes
``metadata.yaml`` from what was read.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader

from gmmkvs_ros.data.bag_metadata import (
    BagError,
    BagWriteError,
    bag_data_files,
    build_metadata,
    dump_yaml,
    message_definition,
    qos_list,
)
from gmmkvs_ros.data.bag_writer import DEFAULT_CHUNK_SIZE, McapFile
from gmmkvs_ros.data.fileio import atomic_write_text

__all__ = ["FileRecovery", "RecoveryReport", "ScanResult", "recover_bag", "scan_mcap"]


@dataclass
class FileRecovery:
    """What :func:`recover_bag` found and did for one MCAP file."""

    path: str
    complete: bool
    messages: int
    bytes_total: int
    bytes_used: int | None
    error: str | None = None
    rewritten: bool = False
    backup: str | None = None


@dataclass
class RecoveryReport:
    """Result of :func:`recover_bag`.

    Attributes
    ----------
    bag_dir : str
    ok : bool
        The bag is now valid (metadata.yaml + readable MCAP with summary).
    action : str
        ``"none"`` (was complete), ``"rebuilt"``, or ``"failed"``.
    messages : int
        Messages in the recovered bag.
    topics : dict of str to int
        Message count per topic.
    start_ns, end_ns : int or None
        Log-time range of the recovered messages.
    files : list of FileRecovery
    notes : list of str
        What was not recoverable, in words.
    """

    bag_dir: str
    ok: bool
    action: str
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    files: list[FileRecovery] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable view."""
        return {
            "bag_dir": self.bag_dir,
            "ok": self.ok,
            "action": self.action,
            "messages": self.messages,
            "topics": dict(self.topics),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": (None if self.start_ns is None or self.end_ns is None
                           else (self.end_ns - self.start_ns) / 1e9),
            "files": [vars(f).copy() for f in self.files],
            "notes": list(self.notes),
        }


@dataclass
class ScanResult:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    complete: bool
    bytes_used: int | None
    error: str | None


def scan_mcap(path: Path) -> ScanResult:
    """Read an MCAP file front to back, keeping every record before a cut or corruption."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete = False
    error = None
    # the size of a complete file; None for a cut one (mcap does not expose the byte
    # position of the last whole record)
    used: int | None = None
    with open(path, "rb", buffering=1 << 16) as raw:
        reader = StreamReader(raw, validate_crcs=True, record_size_limit=1 << 31)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append(rec)
                elif isinstance(rec, Footer):
                    complete = True
            used = path.stat().st_size if complete else None
        except (McapError, EOFError, ValueError, OSError, MemoryError) as err:
            error = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        except Exception as err:  # struct.error and friends from a cut record
            error = f"{type(err).__name__}: {err}"
    return ScanResult(schemas, channels, messages, complete, used, error)


def _channel_qos(ch: Channel) -> list[dict[str, Any]]:
    text = ch.metadata.get("offered_qos_profiles", "")
    try:
        return qos_list(text)
    except BagWriteError:
        return []


def recover_bag(
    bag_dir: str | os.PathLike[str],
    *,
    keep_original: bool = True,
    fsync: bool = True,
) -> RecoveryReport:
    """Rebuild a bag whose writer was killed: truncated MCAP, no ``metadata.yaml``.

    Every MCAP file of the bag is read front to back; what precedes the cut (all
    finished chunks) is kept.  A file without its footer is rewritten with a full
    summary (the cut original is kept as ``<file>.truncated`` unless
    ``keep_original=False``), then ``metadata.yaml`` is written from what was read.
    A complete bag is left untouched.

    Parameters
    ----------
    bag_dir : str or Path
    keep_original : bool, default True
    fsync : bool, default True

    Returns
    -------
    RecoveryReport

    Raises
    ------
    BagError
        ``bag_dir`` is not a directory or holds no ``.mcap`` file.
    """
    bag = Path(bag_dir)
    if not bag.is_dir():
        raise BagError(f"{bag} is not a bag directory; pass the folder that holds the .mcap file")
    data_files = bag_data_files(bag)
    if not data_files:
        raise BagError(
            f"{bag} holds no .mcap data file of its own (expected {bag.name.split('.')[0]}_0.mcap): "
            "nothing to recover"
        )
    report = RecoveryReport(bag_dir=str(bag), ok=False, action="failed")
    scans = [(f, scan_mcap(f)) for f in data_files]
    if (bag / "metadata.yaml").exists() and all(s.complete and s.error is None for _, s in scans):
        return _report_complete(report, scans)

    files_meta = []
    topics: dict[str, list[Any]] = {}
    for f, s in scans:
        size = f.stat().st_size
        fr = FileRecovery(str(f), s.complete and s.error is None, len(s.messages), size,
                          size if s.complete else s.bytes_used, s.error)
        report.files.append(fr)
        if not s.channels and not s.messages:
            report.notes.append(
                f"{f.name}: no channel or message could be read ({s.error or 'empty'}); "
                "the file was left as it is and is not listed in metadata.yaml"
            )
            continue
        if not fr.complete:
            _rewrite(f, s, keep_original, fsync, fr)
            report.notes.append(
                f"{f.name}: cut short ({s.error}); kept {len(s.messages)} messages from the "
                "finished chunks, the chunk being written when the writer died is lost"
            )
        starts = [m.log_time for m in s.messages]
        files_meta.append((f.name, min(starts) if starts else None,
                           max(starts) if starts else None, len(s.messages)))
        _add_topics(topics, s)
        _tally(report, s)
    if not files_meta:
        report.notes.append("nothing recoverable: no metadata.yaml was written")
        return report
    meta = build_metadata(files=files_meta, topics=[tuple(t) for t in topics.values()])
    info = meta["rosbag2_bagfile_information"]
    info["custom_data"] = {"recovered_by": "gmmkvs recover"}
    atomic_write_text(bag / "metadata.yaml", dump_yaml(meta), fsync=fsync)
    report.ok, report.action = True, "rebuilt"
    return report


def _report_complete(report: RecoveryReport, scans: list[tuple[Path, ScanResult]]) -> RecoveryReport:
    """``report`` of a bag that is complete already (left untouched)."""
    report.ok, report.action = True, "none"
    for f, s in scans:
        report.files.append(FileRecovery(str(f), True, len(s.messages), f.stat().st_size,
                                         f.stat().st_size))
        _tally(report, s)
    return report


def _add_topics(topics: dict[str, list[Any]], scan: ScanResult) -> None:
    """Add the channels of ``scan`` and their message counts to ``topics`` (by topic name):
    ``[name, type, serialization format, QoS list, type hash, message count]``."""
    counts: dict[int, int] = {}
    for m in scan.messages:
        counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        msgtype = schema.name if schema else ""
        thash = ch.metadata.get("topic_type_hash", "")
        if not thash and msgtype:
            try:
                thash = message_definition(msgtype)[1]
            except BagWriteError:
                thash = ""
        entry = topics.setdefault(
            ch.topic, [ch.topic, msgtype, ch.message_encoding, _channel_qos(ch), thash, 0]
        )
        entry[5] += counts.get(cid, 0)


def _tally(report: RecoveryReport, scan: ScanResult) -> None:
    for m in scan.messages:
        ch = scan.channels.get(m.channel_id)
        name = ch.topic if ch else f"<channel {m.channel_id}>"
        report.topics[name] = report.topics.get(name, 0) + 1
        report.start_ns = m.log_time if report.start_ns is None else min(report.start_ns, m.log_time)
        report.end_ns = m.log_time if report.end_ns is None else max(report.end_ns, m.log_time)
    report.messages += len(scan.messages)


def _rewrite(path: Path, scan: ScanResult, keep_original: bool, fsync: bool,
             fr: FileRecovery) -> None:
    """Write the readable part of a cut MCAP file as a complete MCAP file in its place."""
    tmp = path.with_name(f".{path.name}.recovering")
    if tmp.exists():
        tmp.unlink()
    out = McapFile(tmp, chunk_size=DEFAULT_CHUNK_SIZE * 32, max_chunk_duration_ns=1 << 62,
                   fsync=False, compression="none")
    try:
        sid_map: dict[int, int] = {}
        for sid, sch in scan.schemas.items():
            sid_map[sid] = out.schema_id(sch.name, sch.encoding, sch.data.decode("utf-8"))
        cid_map: dict[int, int] = {}
        for cid, ch in scan.channels.items():
            cid_map[cid] = out.channel(ch.topic, sid_map.get(ch.schema_id, 0),
                                       ch.message_encoding, dict(ch.metadata))
        for m in scan.messages:
            if m.channel_id in cid_map:
                out.write(cid_map[m.channel_id], m.data, m.log_time, m.publish_time, m.sequence)
        out.finish()
        if fsync:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
    except BaseException:
        out.abort()
        tmp.unlink(missing_ok=True)
        raise
    if keep_original:
        # A hard link keeps the cut bytes without a moment where no data file exists.
        backup = path.with_name(path.name + ".truncated")
        backup.unlink(missing_ok=True)
        try:
            os.link(path, backup)
        except OSError:
            import shutil

            shutil.copy2(path, backup)
        fr.backup = str(backup)
    os.replace(tmp, path)
    fr.rewritten = True
