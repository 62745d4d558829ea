"""Demonstrations: arrays of joint positions read from and written to bags, and preprocessing.

Reading goes through rosbags' ``AnyReader`` (rosbag2 directories in MCAP or sqlite3
storage, bare ``.mcap``/``.db3`` files and ROS 1 ``.bag`` files).  An MCAP file cut short
by a crash is read chunk by chunk up to the cut (what was lost is reported in
``Demonstration.stats["warnings"]``).  Writing serializes ``sensor_msgs/msg/JointState``
with rosbags' Jazzy typestore and goes through :class:`gmmkvs_ros.data.bag_writer.Rosbag2McapWriter`,
the project's single bag writer.

Every problem with a file raises :class:`DemoError` (a ``ValueError``) whose message
names the file, the problem and what to do.
"""
from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.data.bag_metadata import (
    BagError,
    bag_data_files,
    default_qos_profile,
    jazzy_typestore,
)
from gmmkvs_ros.data.bag_recovery import scan_mcap
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
from gmmkvs_ros.data.arm import JOINT_NAMES

__all__ = [
    "DemoError",
    "DemoWarning",
    "Demonstration",
    "JOINT_STATE_TYPE",
    "TrainingSet",
    "find_bags",
    "load_training_set",
    "preprocess",
    "read_demonstration",
    "read_demonstrations",
    "repair_nonfinite",
    "write_demonstration",
]

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
_BAG_SUFFIXES = (".mcap", ".db3", ".bag")


class DemoError(ValueError):
    """A demonstration file cannot be used; the message names the file and the fix."""


class DemoWarning(UserWarning):
    """A demonstration was read, but not all of it (truncated file, skipped messages)."""


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstration: joint positions over time, in a fixed joint order.

    Attributes
    ----------
    times : ndarray, shape (n,)
        Seconds from the first sample, strictly increasing.
    joint_names : tuple of str, length d
        Column order of ``positions`` / ``velocities`` (the arm's order by default).
    positions : ndarray, shape (n, d)
        Joint positions, rad.
    velocities : ndarray, shape (n, d) or None
        Measured joint velocities, rad/s, when every used message carried them.
    source : str or None
        File the demonstration was read from.
    stats : dict
        What reading/preprocessing saw: message counts, duplicates, out-of-order
        stamps, time source, rate, warnings, ...
    stamps_ns : ndarray of int64, shape (n,), or None
        Absolute time stamps in nanoseconds (kept so that a write/read round trip is exact).
    """

    times: np.ndarray
    joint_names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray | None = None
    source: str | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    stamps_ns: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        q = np.asarray(self.positions, dtype=float)
        names = tuple(str(n) for n in self.joint_names)
        where = f" ({self.source})" if self.source else ""
        if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0] or q.shape[1] != len(names):
            raise DemoError(
                f"Demonstration{where}: times must be (n,), positions (n, {len(names)}); "
                f"got {t.shape} and {q.shape}"
            )
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise DemoError(f"Demonstration{where}: times must be strictly increasing")
        v = None
        if self.velocities is not None:
            v = np.asarray(self.velocities, dtype=float)
            if v.shape != q.shape:
                raise DemoError(
                    f"Demonstration{where}: velocities {v.shape} must match positions {q.shape}"
                )
        s = None
        if self.stamps_ns is not None:
            s = np.asarray(self.stamps_ns, dtype=np.int64)
            if s.shape != t.shape:
                raise DemoError(f"Demonstration{where}: stamps_ns must be shaped like times")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", q)
        object.__setattr__(self, "velocities", v)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "stamps_ns", s)
        object.__setattr__(self, "stats", dict(self.stats))

    @property
    def n_samples(self) -> int:
        """Number of samples n."""
        return int(self.times.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.times[-1] - self.times[0]) if self.n_samples else 0.0

    @property
    def rate(self) -> float:
        """Median sample rate, Hz (nan for fewer than two samples)."""
        if self.n_samples < 2:
            return float("nan")
        return float(1.0 / np.median(np.diff(self.times)))

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable summary (no arrays)."""
        return {
            "source": self.source,
            "joint_names": list(self.joint_names),
            "samples": self.n_samples,
            "duration_s": round(self.duration, 6),
            "rate_hz": round(self.rate, 3) if self.n_samples > 1 else None,
            "start": [round(float(x), 6) for x in self.positions[0]] if self.n_samples else None,
            "end": [round(float(x), 6) for x in self.positions[-1]] if self.n_samples else None,
            "has_velocities": self.velocities is not None,
            "stats": _jsonable(self.stats),
        }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# ---------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------
def _is_bag_dir(p: Path) -> bool:
    return p.is_dir() and (
        (p / "metadata.yaml").exists() or bool(bag_data_files(p)) or bool(bag_data_files(p, ".db3"))
    )


def find_bags(path: str | os.PathLike[str]) -> list[Path]:
    """Bags at or under ``path``: a bag directory, a bag file, or a folder of them.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    list of Path, sorted
        rosbag2 directories and bare ``.mcap`` / ``.db3`` / ``.bag`` files (files that
        belong to a rosbag2 directory are not listed on their own). Hidden folders
        (such as the recorder's ``.partial/`` staging area, where bags are still being
        written or wait for ``gmmkvs recover``) are not searched; pass such a bag's
        path itself to read it.

    Raises
    ------
    DemoError
        ``path`` does not exist or holds no bag.
    """
    p = Path(path)
    if not p.exists():
        raise DemoError(f"{p}: no such file or directory; pass a bag directory, a bag file "
                        "or a folder holding bags")
    if p.is_file():
        return [p]
    if _is_bag_dir(p):
        return [p]
    found: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(p):
        dirnames.sort()
        here = Path(dirpath)
        keep = []
        for d in dirnames:
            if d.startswith("."):  # hidden: e.g. the recorder's .partial/ staging area
                continue
            if _is_bag_dir(here / d):
                found.append(here / d)
            else:
                keep.append(d)
        dirnames[:] = keep  # do not descend into bags
        for f in sorted(filenames):
            if f.endswith(_BAG_SUFFIXES) and not f.startswith("."):
                found.append(here / f)
    if not found:
        raise DemoError(f"{p}: holds no bag (rosbag2 directory, .mcap, .db3 or .bag file)")
    return sorted(found)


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


def read_demonstration(
    path: str | os.PathLike[str],
    topic: str = "/joint_states",
    joint_names: Sequence[str] = JOINT_NAMES,
    use_header_stamp: bool = True,
    *,
    min_samples: int = 10,
    strict: bool = False,
    keep_nonfinite: bool = False,
) -> Demonstration:
    """Read one demonstration (``sensor_msgs/msg/JointState`` on ``topic``) from a bag.

    Parameters
    ----------
    path : str or Path
        rosbag2 directory (MCAP or sqlite3), bare ``.mcap``/``.db3`` file or ROS 1 ``.bag``.
    topic : str, default "/joint_states"
    joint_names : sequence of str, default the AUBO-C5 joints in driver order
        Columns of the result; every message's joints are matched by name and reordered.
        Messages missing one of these joints (e.g. a gripper's own joint_states) are
        skipped and counted.
    use_header_stamp : bool, default True
        Time samples by ``header.stamp``; if False, or when stamps are zero, by the
        time the recorder received them (the bag's log time).
    min_samples : int, default 10
        Fewer usable samples than this is an error.
    strict : bool, default False
        Raise instead of warning when a file was read only in part (truncated/corrupt).
    keep_nonfinite : bool, default False
        Keep samples whose positions hold NaN/inf (a bag is a record: the recorder
        stores them raw) and count them in ``stats["nonfinite_samples"]``, for
        :func:`preprocess` to repair or refuse. By default they are an error, since the
        other readers (replay, evaluation) use the samples as they are.

    Returns
    -------
    Demonstration
        ``times`` (n,) from 0, ``positions`` (n, d), ``velocities`` (n, d) or None.
        Stamps are sorted; out-of-order and duplicate stamps are counted in ``stats``
        (a duplicate keeps its first sample).

    Raises
    ------
    DemoError
        Missing topic, wrong message type, missing joints, empty or too short,
        NaN/inf positions (unless ``keep_nonfinite``), unreadable file.
    """
    p = Path(path)
    names = tuple(joint_names)
    if not p.exists():
        raise DemoError(f"{p}: no such bag; check the path")
    if p.is_file() and p.suffix not in _BAG_SUFFIXES:
        raise DemoError(f"{p}: not a bag file (expected a rosbag2 directory, .mcap, .db3 or .bag)")
    partial = p.is_dir() and not (p / "metadata.yaml").exists()
    notes: list[str] = []
    tally: dict[str, int] = {}
    # rosbags does not check MCAP CRCs: scan (CRC-validated) first, so that a damaged
    # chunk is reported as damage instead of being decoded into garbage.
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
    if topic not in topics:
        raise DemoError(
            f"{p}: no topic {topic!r}; topics in the bag: {topics or 'none'}; pass the joint "
            "states topic with --topic"
        )
    if not items:
        raise DemoError(f"{p}: topic {topic!r} has no messages: the demonstration is empty")
    demo = _assemble(p, items, names, use_header_stamp, min_samples, notes, keep_nonfinite)
    demo.stats["trailing_bytes_trimmed"] = tally.get("trimmed", 0)
    if notes:
        if strict:
            raise DemoError(f"{p}: read only in part: " + "; ".join(notes))
        warnings.warn(f"{p}: " + "; ".join(notes), DemoWarning, stacklevel=2)
    return demo


#: Header stamps that step back by more than this (ns) are a clock step, not reordering:
#: the demonstration is then timed by receive time (when that is monotonic).
STAMP_STEP_BACK_TOLERANCE_NS = 100_000_000


def _largest_step_back(t_ns: Sequence[int]) -> int:
    """Largest drop (ns, >= 0) of a time stamp below the largest one before it."""
    if len(t_ns) < 2:
        return 0
    t = np.asarray(t_ns, dtype=np.int64)
    return int(np.max(np.maximum.accumulate(t) - t))


def _assemble(
    path: Path,
    items: list[tuple[int, Any]],
    names: tuple[str, ...],
    use_header_stamp: bool,
    min_samples: int,
    notes: list[str],
    keep_nonfinite: bool = False,
) -> Demonstration:
    n_msgs = len(items)
    order_cache: dict[tuple[str, ...], np.ndarray | None] = {}
    stamps: list[int] = []
    logs: list[int] = []
    pos_rows: list[np.ndarray] = []
    vel_rows: list[np.ndarray | None] = []
    partial = malformed = 0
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
            partial += 1
            continue
        pos = np.asarray(msg.position, dtype=float)
        if pos.shape[0] != len(key):
            malformed += 1
            continue
        vel = np.asarray(msg.velocity, dtype=float)
        pos_rows.append(pos[idx])
        vel_rows.append(vel[idx] if vel.shape[0] == len(key) else None)
        stamps.append(_stamp_ns(msg))
        logs.append(log_ns)
    if not pos_rows:
        missing = [n for n in names if n not in seen_names]
        raise DemoError(
            f"{path}: joint states lack joints {missing} (found {sorted(seen_names)}); "
            "pass the arm's joint names (joint_names=...) or record the arm's /joint_states"
        )
    if malformed:
        notes.append(f"{malformed} messages had positions not matching their names; skipped")
    time_source = "header"
    back = _largest_step_back(stamps)
    if not use_header_stamp:
        time_source = "receive"
    elif all(s == 0 for s in stamps):
        time_source = "receive"
        notes.append("header stamps are all zero: timed by receive time instead")
    elif back > STAMP_STEP_BACK_TOLERANCE_NS and _largest_step_back(logs) == 0:
        # The publisher's clock stepped back (NTP, a restarted driver): sorting by stamp
        # would interleave the motion after the step with the motion before it.
        time_source = "receive"
        notes.append(f"header stamps step back by {back / 1e9:.3f} s: timed by receive "
                     "time instead")
    t_ns = np.asarray(stamps if time_source == "header" else logs, dtype=np.int64)
    q = np.vstack(pos_rows)
    v = np.vstack(vel_rows) if all(r is not None for r in vel_rows) else None  # type: ignore[arg-type]

    out_of_order = int(np.sum(np.diff(t_ns) < 0)) if t_ns.size > 1 else 0
    order = np.argsort(t_ns, kind="stable")
    t_ns, q = t_ns[order], q[order]
    v = v[order] if v is not None else None
    keep = np.ones(t_ns.size, dtype=bool)
    keep[1:] = np.diff(t_ns) > 0  # equal stamps: keep the first
    duplicates = int(np.sum(~keep))
    t_ns, q = t_ns[keep], q[keep]
    v = v[keep] if v is not None else None

    bad = ~np.isfinite(q).all(axis=1)
    if bad.any() and keep_nonfinite:
        first = int(np.argmax(bad))
        notes.append(f"{int(bad.sum())} of {q.shape[0]} joint states hold NaN or inf positions "
                     f"(first at {(t_ns[first] - t_ns[0]) / 1e9:.3f} s): kept for preprocessing")
    elif bad.any():
        first = int(np.argmax(bad))
        raise DemoError(
            f"{path}: {int(bad.sum())} of {q.shape[0]} joint states hold NaN or inf positions "
            f"(first at {(t_ns[first] - t_ns[0]) / 1e9:.3f} s); the encoder stream is broken: "
            "record the demonstration again"
        )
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
        "messages": n_msgs,
        "samples": int(q.shape[0]),
        "skipped_missing_joints": partial,
        "skipped_malformed": malformed,
        "duplicates": duplicates,
        "out_of_order": out_of_order,
        "time_source": time_source,
        "nonfinite_samples": int(bad.sum()),
        "start_time_ns": int(t_ns[0]),
        "rate_hz": float(1.0 / np.median(dt)),
        "max_gap_s": float(dt.max()),
        "warnings": list(notes),
    }
    return Demonstration(
        times=(t_ns - t_ns[0]) / 1e9,
        joint_names=names,
        positions=q,
        velocities=v,
        source=str(path),
        stats=stats,
        stamps_ns=t_ns,
    )


def read_demonstrations(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
    **kwargs: Any,
) -> list[Demonstration]:
    """Read several demonstrations; directories are expanded to the bags inside them.

    Parameters
    ----------
    paths : path or iterable of paths
    **kwargs
        Passed to :func:`read_demonstration` (topic, joint_names, use_header_stamp, ...).

    Returns
    -------
    list of Demonstration, in sorted path order per argument

    Raises
    ------
    DemoError
        For the first unusable bag (the message names it).
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    bags: list[Path] = []
    for p in paths:
        for b in find_bags(p):
            if b not in bags:
                bags.append(b)
    return [read_demonstration(b, **kwargs) for b in bags]


@dataclass
class TrainingSet:
    """What :func:`load_training_set` read: the usable demonstrations and the skipped bags.

    Attributes
    ----------
    bags : list of Path
        The bag of each usable demonstration.
    raws : list of Demonstration
        As read (non-finite samples kept).
    demos : list of Demonstration
        Preprocessed.
    reports : list of dict
        One :func:`preprocess` report per demonstration.
    skipped : list of dict
        ``{"path": str, "reason": str}`` per bag left out, in path order.
    """

    bags: list[Path] = field(default_factory=list)
    raws: list[Demonstration] = field(default_factory=list)
    demos: list[Demonstration] = field(default_factory=list)
    reports: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)


_READ_KEYS = ("topic", "joint_names", "use_header_stamp", "min_samples")


def load_training_set(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
    *,
    skip: str = "found",
    **kwargs: Any,
) -> TrainingSet:
    """Read and preprocess every bag under ``paths`` for training; skip the unusable ones.

    The one read path of the learner node and ``gmmkvs train``. A bag that cannot be
    used (unreadable, e.g. metadata.yaml without its data; wrong topic; too much
    non-finite; standing still...) is *skipped* with a :class:`DemoWarning` naming it
    and the reason, instead of refusing the whole folder, when ``skip`` allows it:

    * ``"found"``: bags found by searching a folder argument are skipped; a bag given
      by its own path is an error (it was asked for explicitly).
    * ``"all"``: every unusable bag is skipped.
    * ``"none"``: the first unusable bag is an error.

    Parameters
    ----------
    paths : path or iterable of paths
        Bags and folders of bags (searched with :func:`find_bags`).
    skip : {"found", "all", "none"}
    **kwargs
        ``topic``, ``joint_names``, ``use_header_stamp``, ``min_samples`` go to
        :func:`read_demonstration` (always with ``keep_nonfinite=True``: preprocessing
        repairs or refuses non-finite samples); the rest to :func:`preprocess`.

    Returns
    -------
    TrainingSet

    Raises
    ------
    DemoError
        A path holds no bag, or an unusable bag may not be skipped (message names it).
    """
    if skip not in ("found", "all", "none"):
        raise ValueError(f"skip must be 'found', 'all' or 'none', got {skip!r}")
    read_kw = {k: kwargs.pop(k) for k in _READ_KEYS if k in kwargs}
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    bags: list[tuple[Path, bool]] = []
    for p in paths:
        for b in find_bags(p):
            if all(b != seen for seen, _ in bags):
                bags.append((b, Path(p) != b))
    out = TrainingSet()
    for b, found in bags:
        try:
            raw = read_demonstration(b, keep_nonfinite=True, **read_kw)
            demo, report = preprocess(raw, **kwargs)
        except DemoError as err:
            if skip == "none" or (skip == "found" and not found):
                raise
            reason = str(err)
            if reason.startswith(f"{b}: "):  # the path is said once, in front
                reason = reason[len(f"{b}: "):]
            out.skipped.append({"path": str(b), "reason": reason})
            warnings.warn(f"skipped {b}: {reason}", DemoWarning, stacklevel=2)
            continue
        out.bags.append(b)
        out.raws.append(raw)
        out.demos.append(demo)
        out.reports.append(report)
    return out


# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------
def write_demonstration(
    demo: Demonstration,
    bag_dir: str | os.PathLike[str],
    *,
    topic: str = "/joint_states",
    frame_id: str = "",
    start_time_ns: int | None = None,
    log_times_ns: np.ndarray | None = None,
    fsync: bool = True,
) -> Path:
    """Write a demonstration as a rosbag2 MCAP bag of ``sensor_msgs/msg/JointState``.

    Header stamps come from the demonstration; the bag's log (receive) times equal them
    unless ``log_times_ns`` is given.

    Parameters
    ----------
    demo : Demonstration
    bag_dir : str or Path
        Bag directory to create (must not exist).
    topic : str, default "/joint_states"
    frame_id : str, default ""
    start_time_ns : int, optional
        Stamp of the first sample; default ``demo.stamps_ns`` if set, else
        ``demo.stats["start_time_ns"]``, else 0.
    log_times_ns : ndarray of int64, shape (n,), optional
        Receive times to store as the bag's message times (e.g. stamp + latency).
    fsync : bool, default True

    Returns
    -------
    Path
        The bag directory.
    """
    ts = jazzy_typestore()
    T = ts.types
    JointState = T[JOINT_STATE_TYPE]
    Header = T["std_msgs/msg/Header"]
    Time = T["builtin_interfaces/msg/Time"]
    if demo.stamps_ns is not None and start_time_ns is None:
        stamps = demo.stamps_ns
    else:
        t0 = start_time_ns if start_time_ns is not None else int(demo.stats.get("start_time_ns", 0))
        stamps = t0 + np.round(demo.times * 1e9).astype(np.int64)
    if log_times_ns is not None:
        log_times_ns = np.asarray(log_times_ns, dtype=np.int64)
        if log_times_ns.shape != (demo.n_samples,):
            raise DemoError(f"log_times_ns must have shape ({demo.n_samples},), got {log_times_ns.shape}")
    names = list(demo.joint_names)
    empty = np.zeros(0)
    try:
        with Rosbag2McapWriter(bag_dir, fsync=fsync) as writer:
            writer.add_topic(topic, JOINT_STATE_TYPE, [default_qos_profile()])
            for i in range(demo.n_samples):
                s = int(stamps[i])
                msg = JointState(
                    header=Header(stamp=Time(sec=s // 1_000_000_000, nanosec=s % 1_000_000_000),
                                  frame_id=frame_id),
                    name=names,
                    position=demo.positions[i],
                    velocity=demo.velocities[i] if demo.velocities is not None else empty,
                    effort=empty,
                )
                log = s if log_times_ns is None else int(log_times_ns[i])
                writer.write_raw(topic, ts.serialize_cdr(msg, JOINT_STATE_TYPE), log)
    except BagError as err:
        raise DemoError(f"cannot write demonstration to {bag_dir}: {err}") from err
    return Path(bag_dir)


# ---------------------------------------------------------------------------------------
# Preprocessing
# ---------------------------------------------------------------------------------------
def _moving_average(q: np.ndarray, w: int) -> np.ndarray:
    if w <= 1 or q.shape[0] < w:
        return q
    kernel = np.ones(w) / w
    pad = w // 2
    qp = np.pad(q, ((pad, w - 1 - pad), (0, 0)), mode="edge")
    return np.column_stack([np.convolve(qp[:, j], kernel, mode="valid") for j in range(q.shape[1])])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in a 1-D boolean array."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.nonzero(edges == 1)[0].tolist(), (np.nonzero(edges == -1)[0] - 1).tolist()))


def repair_nonfinite(
    times: np.ndarray,
    positions: np.ndarray,
    *,
    max_bad_fraction: float = 0.05,
    max_bad_gap: float = 0.1,
    source: str = "demonstration",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Repair isolated NaN/inf joint positions, or refuse when too much is bad.

    A sample is *bad* when any of its joint positions is not finite. Bad samples at the
    start or the end are dropped (nothing to interpolate from on one side); inside the
    demonstration the non-finite entries are replaced by linear interpolation, joint by
    joint, between the finite samples around each run of bad samples.

    Parameters
    ----------
    times : ndarray, shape (n,)
        Seconds, strictly increasing.
    positions : ndarray, shape (n, d)
        Joint positions, rad.
    max_bad_fraction : float, default 0.05
        Refuse when more than this fraction of the samples is bad.
    max_bad_gap : float, default 0.1
        s. Refuse when a run of bad samples inside the demonstration leaves a gap longer
        than this between its finite neighbours: interpolation would invent the motion.
        At 100-200 Hz this allows runs of about 10-20 samples; 0.1 s of a hand-guided
        motion is close to a straight line in joint space.
    source : str
        Named in the error and the report.

    Returns
    -------
    (keep, times, positions, report)
        ``keep`` (n,) bool, the samples kept; ``times`` (m,) and ``positions`` (m, d) of
        the kept samples with bad entries repaired; the report (counts, runs, longest gap).

    Raises
    ------
    DemoError
        Too large a fraction of bad samples, a gap longer than ``max_bad_gap``, or no
        finite sample at all.
    """
    t = np.asarray(times, dtype=float)
    q = np.array(positions, dtype=float)
    bad = ~np.isfinite(q).all(axis=1)
    n_bad = int(bad.sum())
    report: dict[str, Any] = {"samples": n_bad, "repaired": 0, "dropped": 0, "runs": 0,
                              "longest_gap_s": 0.0, "max_bad_fraction": max_bad_fraction,
                              "max_bad_gap_s": max_bad_gap}
    keep = np.ones(t.shape[0], dtype=bool)
    if n_bad == 0:
        return keep, t, q, report
    if n_bad == t.shape[0]:
        raise DemoError(f"{source}: every joint state holds NaN or inf positions: the encoder "
                        "stream is broken; record the demonstration again")
    if n_bad > max_bad_fraction * t.shape[0]:
        raise DemoError(
            f"{source}: {n_bad} of {t.shape[0]} joint states ({100 * n_bad / t.shape[0]:.1f} %) "
            f"hold NaN or inf positions, more than max_bad_fraction {100 * max_bad_fraction:g} %: "
            "too much is broken to repair; record the demonstration again")
    runs = _runs(bad)
    report["runs"] = len(runs)
    for i0, i1 in runs:
        if i0 == 0 or i1 == t.shape[0] - 1:
            keep[i0:i1 + 1] = False
            continue
        gap = float(t[i1 + 1] - t[i0 - 1])
        report["longest_gap_s"] = max(report["longest_gap_s"], gap)
        if gap > max_bad_gap:
            raise DemoError(
                f"{source}: {i1 - i0 + 1} consecutive joint states from {t[i0] - t[0]:.3f} s hold "
                f"NaN or inf positions, a gap of {gap:.3f} s (max_bad_gap {max_bad_gap:g} s): "
                "too long to interpolate; record the demonstration again")
    for j in range(q.shape[1]):
        col = q[:, j]
        fin = np.isfinite(col)
        inner = ~fin & keep
        if inner.any():
            col[inner] = np.interp(t[inner], t[fin], col[fin])
    report["dropped"] = int((~keep).sum())
    report["repaired"] = n_bad - report["dropped"]
    return keep, t[keep], q[keep], report


def preprocess(
    demo: Demonstration,
    *,
    motion_threshold: float = 0.01,
    trim: bool = True,
    rate: float | None = 100.0,
    smoothing_window: float | None = None,
    smoothing_order: int = 3,
    min_duration: float = 0.2,
    max_bad_fraction: float = 0.05,
    max_bad_gap: float = 0.1,
) -> tuple[Demonstration, dict[str, Any]]:
    """Repair isolated non-finite samples, trim idle start/end, resample, optionally smooth.

    Steps (each reported):

    0. **Non-finite samples** (read with ``keep_nonfinite=True``): repaired or refused by
       :func:`repair_nonfinite` with ``max_bad_fraction`` and ``max_bad_gap``;
       the report's ``"nonfinite"`` entry says how many were repaired and dropped.
    1. **Trim** (``trim=True``): the motion starts at the first sample whose largest
       joint displacement from the starting pose exceeds ``motion_threshold`` rad,
       and ends at the last sample farther than that from the final pose.  The
       decision uses a 50 ms moving average so single encoder spikes do not count.
       Idle samples are dropped because a state-based model would learn "do not
       move" at the start pose.
    2. **Resample** (``rate`` Hz, None to keep the samples): linear interpolation on a
       uniform grid from the first kept sample; velocities likewise.
    3. **Smooth** (``smoothing_window`` seconds, None for none): Savitzky-Golay filter
       of order ``smoothing_order`` over positions (velocities are recomputed from the
       smoothed positions when present).

    Parameters
    ----------
    demo : Demonstration
    motion_threshold : float, default 0.01
        rad. About 5 mm at the tool for the AUBO-C5's reach; above tremor and noise.
    trim : bool, default True
    rate : float or None, default 100.0
    smoothing_window : float or None, default None
    smoothing_order : int, default 3
    min_duration : float, default 0.2
        Seconds of motion needed after trimming.
    max_bad_fraction : float, default 0.05
        Largest fraction of samples with NaN/inf positions that is repaired; more refuses
        the demonstration.
    max_bad_gap : float, default 0.1
        s; the longest gap a run of bad samples may leave inside the demonstration.

    Returns
    -------
    (Demonstration, dict)
        The processed demonstration (times from 0) and the report of what was done.

    Raises
    ------
    DemoError
        The arm never moves more than ``motion_threshold`` (standing still), the motion
        is shorter than ``min_duration``, too much is non-finite (see
        :func:`repair_nonfinite`), or a parameter is out of range.
    """
    src = demo.source or "demonstration"
    if not (motion_threshold > 0 and math.isfinite(motion_threshold)):
        raise DemoError(f"motion_threshold must be a positive number of rad, got {motion_threshold}")
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise DemoError(f"rate must be a positive number of Hz or None, got {rate}")
    if smoothing_window is not None and not smoothing_window > 0:
        raise DemoError(f"smoothing_window must be positive seconds or None, got {smoothing_window}")
    if not 0.0 <= max_bad_fraction <= 1.0:
        raise DemoError(f"max_bad_fraction must be in [0, 1], got {max_bad_fraction}")
    if not (max_bad_gap >= 0 and math.isfinite(max_bad_gap)):
        raise DemoError(f"max_bad_gap must be a finite number of seconds >= 0, got {max_bad_gap}")
    report: dict[str, Any] = {
        "source": demo.source,
        "input_samples": demo.n_samples,
        "input_duration_s": demo.duration,
        "input_rate_hz": demo.rate,
    }
    keep, t, q, report["nonfinite"] = repair_nonfinite(
        demo.times, demo.positions, max_bad_fraction=max_bad_fraction, max_bad_gap=max_bad_gap,
        source=src)
    v = None if demo.velocities is None else demo.velocities[keep]
    if not keep.all():  # bad samples dropped at an end: the demonstration starts later
        demo = replace(demo, times=t - t[0], positions=q, velocities=v,
                       stamps_ns=None if demo.stamps_ns is None else demo.stamps_ns[keep])
        t = demo.times
    elif report["nonfinite"]["repaired"]:
        demo = replace(demo, positions=q)
    i0, i1 = 0, demo.n_samples - 1
    if trim:
        w = max(1, int(round(0.05 * demo.rate))) if demo.n_samples > 1 else 1
        qs = _moving_average(q, w)
        d_start = np.abs(qs - qs[0]).max(axis=1)
        d_end = np.abs(qs - qs[-1]).max(axis=1)
        moving_start = np.nonzero(d_start > motion_threshold)[0]
        moving_end = np.nonzero(d_end > motion_threshold)[0]
        if moving_start.size == 0 or moving_end.size == 0:
            raise DemoError(
                f"{src}: the arm never moves more than {motion_threshold} rad from its start "
                "(standing still): nothing to learn; record a demonstration that moves, or "
                "lower motion_threshold"
            )
        i0 = max(0, int(moving_start[0]) - 1)
        i1 = min(demo.n_samples - 1, int(moving_end[-1]) + 1)
    report["trim"] = {
        "enabled": trim,
        "motion_threshold_rad": motion_threshold,
        "removed_start_s": float(t[i0] - t[0]),
        "removed_end_s": float(t[-1] - t[i1]),
        "removed_samples": int(i0 + (demo.n_samples - 1 - i1)),
    }
    t, q = t[i0:i1 + 1] - t[i0], q[i0:i1 + 1]
    v = v[i0:i1 + 1] if v is not None else None
    if t[-1] - t[0] < min_duration:
        raise DemoError(
            f"{src}: only {t[-1] - t[0]:.3f} s of motion after trimming (at least "
            f"{min_duration} s needed): the demonstration is too short"
        )
    if rate is not None:
        n = int(math.floor(t[-1] * rate + 1e-9)) + 1
        tg = np.arange(n) / rate
        q = np.column_stack([np.interp(tg, t, q[:, j]) for j in range(q.shape[1])])
        if v is not None:
            v = np.column_stack([np.interp(tg, t, v[:, j]) for j in range(v.shape[1])])
        t = tg
    report["resample"] = {"rate_hz": rate, "samples": int(t.size)}
    if smoothing_window is not None:
        from scipy.signal import savgol_filter

        dt = float(np.median(np.diff(t)))
        win = max(smoothing_order + 2, int(round(smoothing_window / dt)) | 1)
        if win > t.size:
            raise DemoError(
                f"{src}: smoothing window {smoothing_window} s is longer than the motion; "
                "use a shorter window"
            )
        q = savgol_filter(q, win, smoothing_order, axis=0, mode="interp")
        if v is not None:
            v = savgol_filter(q, win, smoothing_order, deriv=1, delta=dt, axis=0, mode="interp")
        report["smoothing"] = {"method": "savgol", "window_samples": win, "order": smoothing_order}
    else:
        report["smoothing"] = None
    report["output_samples"] = int(t.size)
    report["output_duration_s"] = float(t[-1])
    stats = dict(demo.stats)
    stats["preprocess"] = report
    out = replace(demo, times=t, positions=q, velocities=v, stats=stats, stamps_ns=None)
    return out, report
