"""JointState messages of a bag -> one :class:`~gmmkvs_ros.data.demonstration.Demonstration`.

The decoding half of :func:`gmmkvs_ros.data.demos.read_demonstration`: messages are read
through rosbags' ``AnyReader``, or, for an MCAP file cut short or corrupt, from the
CRC-checked scan of :mod:`gmmkvs_ros.data.bag_recovery` up to the damage; then matched to the
arm's joints by name, timed (header stamps, or receive times when the stamps cannot be
trusted), sorted and de-duplicated.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gmmkvs_ros.data.bag_metadata import bag_data_files, jazzy_typestore
from gmmkvs_ros.data.bag_recovery import scan_mcap
from gmmkvs_ros.data.demonstration import JOINT_STATE_TYPE, DemoError, Demonstration


class _Decoder:
    """CDR -> message, tolerating the 4 bytes rclpy's ``serialize_message`` appends.

    Bags written with ``rosbag2_py``/rclpy ``serialize_message`` carry a few bytes after
    the message; ``ros2 bag play`` ignores them, rosbags refuses them ("size mismatch").
    On that error the decode is retried without up to 8 trailing bytes.
    """

    def __init__(self, decode) -> None:
        self.decode = decode
        self.trimmed = 0
        self.failed = 0

    def __call__(self, raw: bytes) -> Any | None:
        try:
            return self.decode(raw)
        except Exception:
            pass
        for k in range(1, 9):
            if len(raw) - k < 4:
                break
            try:
                msg = self.decode(raw[:-k])
            except Exception:
                continue
            self.trimmed += 1
            return msg
        self.failed += 1
        return None

    def notes(self, where: str = "") -> list[str]:
        """Warnings (data lost); the harmless trimming is counted in stats instead."""
        out = []
        if self.failed:
            out.append(f"{where}{self.failed} messages could not be deserialized and were skipped")
        return out


def _stamp_ns(msg: Any) -> int:
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _read_anyreader(
    path: Path, topic: str, tally: dict[str, int]
) -> tuple[list[tuple[int, Any]], list[str], list[str]]:
    """(log_ns, msg) on ``topic`` via rosbags; also the bag's topics and our notes."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    notes: list[str] = []
    ts = jazzy_typestore()
    try:
        with AnyReader([path], default_typestore=ts) as reader:
            topics = sorted({c.topic for c in reader.connections})
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                return [], topics, notes
            types = sorted({c.msgtype for c in conns})
            if types != [JOINT_STATE_TYPE]:
                raise DemoError(
                    f"{path}: topic {topic!r} carries {', '.join(types)}, not "
                    f"{JOINT_STATE_TYPE}; pass the topic of the joint states with --topic"
                )
            out: list[tuple[int, Any]] = []
            # one bad message must not lose the rest
            dec = _Decoder(lambda raw: reader.deserialize(raw, JOINT_STATE_TYPE))
            for conn, log_ns, raw in reader.messages(connections=conns):
                msg = dec(raw)
                if msg is not None:
                    out.append((int(log_ns), msg))
            notes.extend(dec.notes())
            tally["trimmed"] = tally.get("trimmed", 0) + dec.trimmed
            if dec.failed and not out:
                raise DemoError(
                    f"{path}: none of the {dec.failed} messages on {topic!r} could be "
                    "deserialized as sensor_msgs/msg/JointState: the bag is corrupt"
                )
            return out, topics, notes
    except DemoError:
        raise
    except (AnyReaderError, FileNotFoundError, OSError, Exception) as err:
        raise _ReadFailed(f"{type(err).__name__}: {err}") from err


class _ReadFailed(Exception):
    pass


def _mcap_files(path: Path) -> list[Path]:
    if path.is_file() and path.suffix == ".mcap":
        return [path]
    if path.is_dir():
        return bag_data_files(path)
    return []


def _read_mcap_scan(
    path: Path, topic: str, tally: dict[str, int], scans: dict[Path, Any] | None = None
) -> tuple[list[tuple[int, Any]], list[str], list[str]]:
    """Fallback for MCAP cut short or corrupt: records up to the damage, decoded by rosbags."""
    files = _mcap_files(path)
    ts = jazzy_typestore()
    out: list[tuple[int, Any]] = []
    topics: set[str] = set()
    notes: list[str] = []
    for f in files:
        scan = scans[f] if scans and f in scans else scan_mcap(f)
        ids = {}
        for cid, ch in scan.channels.items():
            topics.add(ch.topic)
            if ch.topic == topic:
                sch = scan.schemas.get(ch.schema_id)
                ids[cid] = sch.name if sch else ""
        bad_types = sorted({t for t in ids.values() if t != JOINT_STATE_TYPE})
        if bad_types:
            raise DemoError(
                f"{f}: topic {topic!r} carries {', '.join(bad_types)}, not {JOINT_STATE_TYPE}; "
                "pass the topic of the joint states with --topic"
            )
        dec = _Decoder(lambda raw: ts.deserialize_cdr(raw, JOINT_STATE_TYPE))
        for m in scan.messages:
            if m.channel_id in ids:
                msg = dec(m.data)
                if msg is not None:
                    out.append((int(m.log_time), msg))
        if not scan.complete or scan.error:
            notes.append(
                f"{f.name} is truncated or corrupt ({scan.error or 'no footer'}): read "
                f"{len(scan.messages)} messages up to the damage, the rest is lost; run "
                f"`gmmkvs recover {path}` to repair the bag"
            )
        notes.extend(dec.notes(f"{f.name}: "))
        tally["trimmed"] = tally.get("trimmed", 0) + dec.trimmed
    return out, sorted(topics), notes


#: Header stamps that step back by more than this (ns) are a clock step, not reordering:
#: the demonstration is then timed by receive time (when that is monotonic).
STAMP_STEP_BACK_TOLERANCE_NS = 100_000_000


def _largest_step_back(t_ns: Sequence[int]) -> int:
    """Largest drop (ns, >= 0) of a time stamp below the largest one before it."""
    if len(t_ns) < 2:
        return 0
    t = np.asarray(t_ns, dtype=np.int64)
    return int(np.max(np.maximum.accumulate(t) - t))


def _collect(path: Path, items: list[tuple[int, Any]], names: tuple[str, ...]) -> dict[str, Any]:
    """Rows of the messages carrying every joint of ``names``, in that column order."""
    order_cache: dict[tuple[str, ...], np.ndarray | None] = {}
    out: dict[str, Any] = {"stamps": [], "logs": [], "pos": [], "vel": [], "partial": 0,
                           "malformed": 0}
    seen_names: set[str] = set()
    for log_ns, msg in items:
        key = tuple(msg.name)
        idx = order_cache.get(key, ...)
        if idx is ...:
            seen_names.update(key)
            where = {n: i for i, n in enumerate(key)}
            idx = np.array([where[n] for n in names]) if all(n in where for n in names) else None
            order_cache[key] = idx
        if idx is None:
            out["partial"] += 1
            continue
        pos = np.asarray(msg.position, dtype=float)
        if pos.shape[0] != len(key):
            out["malformed"] += 1
            continue
        vel = np.asarray(msg.velocity, dtype=float)
        out["pos"].append(pos[idx])
        out["vel"].append(vel[idx] if vel.shape[0] == len(key) else None)
        out["stamps"].append(_stamp_ns(msg))
        out["logs"].append(log_ns)
    if not out["pos"]:
        missing = [n for n in names if n not in seen_names]
        raise DemoError(
            f"{path}: joint states lack joints {missing} (found {sorted(seen_names)}); "
            "pass the arm's joint names (joint_names=...) or record the arm's /joint_states"
        )
    return out


def _time_source(stamps: list[int], logs: list[int], use_header_stamp: bool,
                 notes: list[str]) -> str:
    """"header" or "receive": which clock times the samples (the reason goes to ``notes``)."""
    back = _largest_step_back(stamps)
    if not use_header_stamp:
        return "receive"
    if all(s == 0 for s in stamps):
        notes.append("header stamps are all zero: timed by receive time instead")
        return "receive"
    if back > STAMP_STEP_BACK_TOLERANCE_NS and _largest_step_back(logs) == 0:
        # The publisher's clock stepped back (NTP, a restarted driver): sorting by stamp
        # would interleave the motion after the step with the motion before it.
        notes.append(f"header stamps step back by {back / 1e9:.3f} s: timed by receive "
                     "time instead")
        return "receive"
    return "header"


def _check_finite(path: Path, t_ns: np.ndarray, q: np.ndarray, keep_nonfinite: bool,
                  notes: list[str]) -> np.ndarray:
    """Rows (n,) holding NaN/inf positions: noted if kept, else DemoError."""
    bad = ~np.isfinite(q).all(axis=1)
    if not bad.any():
        return bad
    first = int(np.argmax(bad))
    where = (f"{int(bad.sum())} of {q.shape[0]} joint states hold NaN or inf positions "
             f"(first at {(t_ns[first] - t_ns[0]) / 1e9:.3f} s)")
    if not keep_nonfinite:
        raise DemoError(f"{path}: {where}; the encoder stream is broken: record the "
                        "demonstration again")
    notes.append(f"{where}: kept for preprocessing")
    return bad


def _assemble(
    path: Path,
    items: list[tuple[int, Any]],
    names: tuple[str, ...],
    use_header_stamp: bool,
    min_samples: int,
    notes: list[str],
    keep_nonfinite: bool = False,
) -> Demonstration:
    """The demonstration of ``items`` ((log_ns, JointState) pairs), sorted and de-duplicated."""
    rows = _collect(path, items, names)
    if rows["malformed"]:
        notes.append(f"{rows['malformed']} messages had positions not matching their names; "
                     "skipped")
    time_source = _time_source(rows["stamps"], rows["logs"], use_header_stamp, notes)
    t_ns = np.asarray(rows["stamps"] if time_source == "header" else rows["logs"], dtype=np.int64)
    q = np.vstack(rows["pos"])
    v = np.vstack(rows["vel"]) if all(r is not None for r in rows["vel"]) else None

    out_of_order = int(np.sum(np.diff(t_ns) < 0)) if t_ns.size > 1 else 0
    order = np.argsort(t_ns, kind="stable")
    keep = np.ones(t_ns.size, dtype=bool)
    keep[1:] = np.diff(t_ns[order]) > 0  # equal stamps: keep the first
    order = order[keep]
    t_ns, q = t_ns[order], q[order]
    v = v[order] if v is not None else None

    bad = _check_finite(path, t_ns, q, keep_nonfinite, notes)
    if v is not None and not np.isfinite(v).all():
        v = None
        notes.append("velocities contain NaN/inf: velocities dropped, positions kept")
    if q.shape[0] < min_samples:
        raise DemoError(
            f"{path}: only {q.shape[0]} usable joint states on the topic (at least "
            f"{min_samples} needed): the demonstration is too short; record a longer one"
        )
    dt = np.diff(t_ns) / 1e9
    stats = {
        "messages": len(items),
        "samples": int(q.shape[0]),
        "skipped_missing_joints": rows["partial"],
        "skipped_malformed": rows["malformed"],
        "duplicates": int(np.sum(~keep)),
        "out_of_order": out_of_order,
        "time_source": time_source,
        "nonfinite_samples": int(bad.sum()),
        "start_time_ns": int(t_ns[0]),
        "rate_hz": float(1.0 / np.median(dt)),
        "max_gap_s": float(dt.max()),
        "warnings": list(notes),
    }
    return Demonstration(times=(t_ns - t_ns[0]) / 1e9, joint_names=names, positions=q,
                         velocities=v, source=str(path), stats=stats, stamps_ns=t_ns)


def _read_messages(p: Path, topic: str, tally: dict[str, int]
                   ) -> tuple[list[tuple[int, Any]], list[str], list[str]]:
    """(log_ns, msg) on ``topic``, the bag's topics and notes: rosbags, or the MCAP scan.

    rosbags does not check MCAP CRCs: the files are scanned (CRC-validated) first, so that
    a damaged chunk is reported as damage instead of being decoded into garbage; a bag
    without metadata.yaml or with damage is read from the scan, up to the damage.
    """
    partial = p.is_dir() and not (p / "metadata.yaml").exists()
    notes: list[str] = []
    scans = {f: scan_mcap(f) for f in _mcap_files(p)}
    damaged = [f for f, s in scans.items() if not s.complete or s.error]
    try:
        if partial:
            raise _ReadFailed("no metadata.yaml (the recorder was interrupted)")
        if damaged:
            raise _ReadFailed(f"{damaged[0].name}: {scans[damaged[0]].error or 'no footer'}")
        items, topics, notes = _read_anyreader(p, topic, tally)
    except _ReadFailed as err:
        if not scans:
            raise DemoError(
                f"{p}: cannot be read ({err}); the file is corrupt or not a bag"
            ) from None
        tally.clear()
        items, topics, notes = _read_mcap_scan(p, topic, tally, scans)
        if partial:
            notes.insert(0, f"{p} has no metadata.yaml: read its MCAP data directly")
        if not items and not topics:
            raise DemoError(
                f"{p}: corrupt or truncated and nothing on it is readable ({err}); "
                "the demonstration must be recorded again"
            ) from None
    return items, topics, notes
