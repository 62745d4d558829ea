"""Demonstrations: arrays of joint positions read from and written to bags; training sets.

Reading goes through rosbags' ``AnyReader`` (rosbag2 directories in MCAP or sqlite3
storage, bare ``.mcap``/``.db3`` files and ROS 1 ``.bag`` files).  An MCAP file cut short
by a crash is read chunk by chunk up to the cut (what was lost is reported in
``Demonstration.stats["warnings"]``).  Writing serializes ``sensor_msgs/msg/JointState``
with rosbags' Jazzy typestore and goes through :class:`gmmkvs_ros.data.bag_writer.Rosbag2McapWriter`,
the project's single bag writer.

Every problem with a file raises :class:`~gmmkvs_ros.data.demonstration.DemoError` (a
``ValueError``) whose message names the file, the problem and what to do.

The record itself is :mod:`gmmkvs_ros.data.demonstration`, message decoding
:mod:`gmmkvs_ros.data.joint_states`, preprocessing :mod:`gmmkvs_ros.data.preprocess`.
"""
from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.data.bag_metadata import (
    BagError,
    bag_data_files,
    default_qos_profile,
    jazzy_typestore,
)
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter
from gmmkvs_ros.data.demonstration import JOINT_STATE_TYPE, DemoError, Demonstration, DemoWarning
from gmmkvs_ros.data.joint_states import _assemble, _read_messages
from gmmkvs_ros.data.preprocess import preprocess

__all__ = [
    "TrainingSet",
    "find_bags",
    "load_training_set",
    "read_demonstration",
    "read_demonstrations",
    "write_demonstration",
]

_BAG_SUFFIXES = (".mcap", ".db3", ".bag")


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
        :func:`~gmmkvs_ros.data.preprocess.preprocess` to repair or refuse. By default
        they are an error, since the other readers (replay, evaluation) use the samples
        as they are.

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
    tally: dict[str, int] = {}
    items, topics, notes = _read_messages(p, topic, tally)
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
        One :func:`~gmmkvs_ros.data.preprocess.preprocess` report per demonstration.
    skipped : list of dict
        ``{"path": str, "reason": str}`` per bag left out, in path order.
    unfinished : list of str
        Recordings under hidden folders (the recorder's ``.partial/``) that were not read.
    """

    bags: list[Path] = field(default_factory=list)
    raws: list[Demonstration] = field(default_factory=list)
    demos: list[Demonstration] = field(default_factory=list)
    reports: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)
    unfinished: list[str] = field(default_factory=list)


_READ_KEYS = ("topic", "joint_names", "use_header_stamp", "min_samples")


def unfinished_recordings(root: Path) -> list[Path]:
    """Folders under hidden folders of ``root`` holding bag data, sorted.

    The recorder stages a recording in ``.partial/`` until it is closed; what is still
    there is a recording in progress or one a crash interrupted (``gmmkvs recover``).
    """
    out = []
    for dirpath, _dirs, files in os.walk(root):
        here = Path(dirpath)
        rel = here.relative_to(root).parts
        if any(part.startswith(".") for part in rel) and any(
                f.endswith((".mcap", ".db3")) for f in files):
            out.append(here)
    return sorted(out)


def _training_bags(p: Path, out: TrainingSet) -> list[Path]:
    """:func:`find_bags` of ``p``; unfinished recordings under a folder are noted in ``out``."""
    staged = unfinished_recordings(p) if p.is_dir() and not _is_bag_dir(p) else []
    out.unfinished.extend(str(s) for s in staged)
    if staged:
        warnings.warn(f"left out {len(staged)} unfinished recording(s) under hidden folders of "
                      f"{p}: {', '.join(str(s) for s in staged)}; `gmmkvs recover {p}` repairs "
                      "crashed ones", DemoWarning, stacklevel=3)
    try:
        return find_bags(p)
    except DemoError:
        if not staged:
            raise
        raise DemoError(f"{p}: found 0 demonstrations ({len(staged)} unfinished recording(s) "
                        f"under hidden folders skipped; `gmmkvs recover {p}` repairs crashed "
                        "ones); record demonstrations first") from None


def load_training_set(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
    *,
    skip: str = "found",
    **kwargs: Any,
) -> TrainingSet:
    """Read and preprocess every bag under ``paths`` for training; skip the unusable ones.

    The one read path of the learner node and ``gmmkvs train``. A bag that cannot be
    used (unreadable, e.g. metadata.yaml without its data; wrong topic; too much
    non-finite; standing still...) is *skipped* with a
    :class:`~gmmkvs_ros.data.demonstration.DemoWarning` naming it and the reason, instead
    of refusing the whole folder, when ``skip`` allows it:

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
        repairs or refuses non-finite samples); the rest to
        :func:`~gmmkvs_ros.data.preprocess.preprocess`.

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
    out = TrainingSet()
    for p in paths:
        for b in _training_bags(Path(p), out):
            if all(b != seen for seen, _ in bags):
                bags.append((b, Path(p) != b))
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


