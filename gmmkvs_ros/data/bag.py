"""rosbag2 bags in MCAP storage, written the way ``ros2 bag record`` (Jazzy) lays them out.

This is the project's ONE bag writer: the recorder node writes the raw CDR bytes its
``raw=True`` subscription hands it, and :mod:`gmmkvs_ros.data.demos` writes serialized
``sensor_msgs/msg/JointState`` messages, both through :class:`Rosbag2McapWriter`.

Layout of a bag ``NAME/`` (as ``ros2 bag record`` in Jazzy, rosbag2 metadata version 9)::

    NAME/metadata.yaml     written when the bag is closed (atomically: temp + rename)
    NAME/NAME_0.mcap       MCAP, profile ``ros2``; schemas ``ros2msg``; channels ``cdr``,
                           channel metadata ``offered_qos_profiles`` + ``topic_type_hash``;
                           a ``rosbag2`` metadata record holding the serialized metadata

Message definitions and RIHS01 type hashes come from rosbags' Jazzy typestore.

Flush policy (what a crash can lose)
------------------------------------
Messages are collected in an MCAP chunk in memory.  A chunk is finished and handed to
the operating system when it holds ``chunk_size`` bytes (default 32 KiB, about 0.8 s of
200 Hz JointState) or when its messages span ``max_chunk_duration`` seconds of log time
(default 0.5 s), whichever comes first; with ``fsync=True`` (the default) the file is
also ``fsync``-ed then.  A SIGKILL therefore loses at most the chunk in progress (at most
0.5 s of data at any rate), plus the summary section and ``metadata.yaml``, which
:func:`recover_bag` rebuilds.  A writer can call :meth:`Rosbag2McapWriter.flush` itself
(e.g. on a timer when messages arrive rarely).
"""
from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from gmmkvs_ros.data.fileio import atomic_write_text
from gmmkvs_ros.errors import DataError, StorageError

__all__ = [
    "BagError",
    "BagWriteError",
    "RecoveryReport",
    "Rosbag2McapWriter",
    "find_partial_bags",
    "is_partial_bag",
    "bag_data_files",
    "jazzy_typestore",
    "message_definition",
    "default_qos_profile",
    "build_metadata",
    "recover_bag",
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_MAX_CHUNK_DURATION",
    "METADATA_VERSION",
]

METADATA_VERSION = 9
DEFAULT_CHUNK_SIZE = 32 * 1024
DEFAULT_MAX_CHUNK_DURATION = 0.5
_LIBRARY = "gmmkvs_ros (mcap python writer)"
_ROS_DISTRO = "jazzy"
#: QoS duration meaning "infinite" as rclpy/rmw report it (2**63 - 1 ns split in sec/nsec).
_INFINITE = {"sec": 9223372036, "nsec": 854775807}

_TYPESTORE = None


class BagError(DataError, StorageError):
    """A bag cannot be written, read or recovered; the message names the path and the fix."""


class BagWriteError(BagError):
    """Writing a bag failed (path exists, unknown topic, I/O error, ...)."""


def jazzy_typestore():
    """rosbags' ROS 2 Jazzy typestore (created once).

    Returns
    -------
    rosbags.typesys.store.Typestore
    """
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def message_definition(msgtype: str) -> tuple[str, str]:
    """ros2msg definition text (with dependencies) and RIHS01 hash of a Jazzy message type.

    Parameters
    ----------
    msgtype : str
        e.g. ``"sensor_msgs/msg/JointState"``.

    Returns
    -------
    (msgdef, rihs01) : tuple of str

    Raises
    ------
    BagWriteError
        The type is not in the Jazzy typestore.
    """
    ts = jazzy_typestore()
    if msgtype not in ts.fielddefs:
        raise BagWriteError(
            f"message type {msgtype!r} is not a ROS 2 Jazzy type known to rosbags; pass "
            "msgdef= and type_hash= to add_topic, or use a standard type such as "
            "'sensor_msgs/msg/JointState'"
        )
    msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
    return msgdef, ts.hash_rihs01(msgtype)


def _qos_list(offered: str | Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    """Offered QoS profiles as the list metadata.yaml v9 stores (YAML text or dicts accepted)."""
    if offered is None or (isinstance(offered, str) and not offered.strip()):
        return []
    if isinstance(offered, str):
        try:
            loaded = yaml.safe_load(offered)
        except yaml.YAMLError as err:
            raise BagWriteError(
                f"offered_qos_profiles is not valid YAML ({err}); pass the YAML list that "
                "rosbag2 stores, a list of dicts, or an empty string"
            ) from err
        if loaded is None:
            return []
        offered = loaded
    if not isinstance(offered, (list, tuple)) or not all(isinstance(q, Mapping) for q in offered):
        raise BagWriteError(
            "offered_qos_profiles must be a list of QoS dicts (history, depth, reliability, "
            "durability, deadline, lifespan, liveliness, ...) or their YAML text"
        )
    return [dict(q) for q in offered]


def default_qos_profile(reliability: str = "reliable", depth: int = 10) -> dict[str, Any]:
    """A QoS profile dict in rosbag2 v9 form (keep_last, volatile, infinite durations).

    Parameters
    ----------
    reliability : {"reliable", "best_effort"}
    depth : int
    """
    return {
        "history": "keep_last",
        "depth": int(depth),
        "reliability": reliability,
        "durability": "volatile",
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


def _dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False, allow_unicode=True)


@dataclass
class _TopicInfo:
    name: str
    msgtype: str
    channel_id: int
    serialization_format: str
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0
    sequence: int = 0


class _McapFile:
    """One MCAP data file of a rosbag2 bag, with the chunk/flush policy of the module."""

    def __init__(
        self,
        path: Path,
        *,
        chunk_size: int,
        max_chunk_duration_ns: int,
        fsync: bool,
        compression: str,
    ) -> None:
        comp = {"none": CompressionType.NONE, "": CompressionType.NONE,
                "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
        if compression not in comp:
            raise BagWriteError(
                f"unknown compression {compression!r}; use one of 'none', 'zstd', 'lz4'"
            )
        self.path = path
        self.fsync = fsync
        self.chunk_size = int(chunk_size)
        self.max_chunk_duration_ns = int(max_chunk_duration_ns)
        try:
            self._fh = open(path, "xb")
        except FileExistsError as err:
            raise BagWriteError(f"{path} exists already; choose another bag name") from err
        except OSError as err:
            raise BagWriteError(f"cannot create {path}: {err}") from err
        st = os.fstat(self._fh.fileno())
        self._identity = (st.st_dev, st.st_ino)
        # The chunk limit inside mcap's Writer is set far away: this class decides when a
        # chunk ends (bytes OR log-time span), so the crash loss is bounded in time too.
        self._writer = Writer(
            self._fh,
            chunk_size=1 << 40,
            compression=comp[compression],
            enable_crcs=True,
        )
        self._writer.start(profile="ros2", library=_LIBRARY)
        self._schemas: dict[str, int] = {}
        self._pending_bytes = 0
        self._pending_start: int | None = None
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False

    def schema_id(self, msgtype: str, encoding: str, msgdef: str) -> int:
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding=encoding, data=msgdef.encode("utf-8")
            )
        return self._schemas[msgtype]

    def channel(self, topic: str, schema_id: int, encoding: str, metadata: dict[str, str]) -> int:
        return self._writer.register_channel(
            topic=topic, message_encoding=encoding, schema_id=schema_id, metadata=metadata
        )

    def write(self, channel_id: int, data: bytes, log_ns: int, pub_ns: int, seq: int) -> None:
        self._writer.add_message(
            channel_id=channel_id, log_time=log_ns, data=data, publish_time=pub_ns, sequence=seq
        )
        self.message_count += 1
        self.start_ns = log_ns if self.start_ns is None else min(self.start_ns, log_ns)
        self.end_ns = log_ns if self.end_ns is None else max(self.end_ns, log_ns)
        self._pending_bytes += len(data) + 31  # record overhead of a Message in a chunk
        if self._pending_start is None:
            self._pending_start = log_ns
        if (
            self._pending_bytes >= self.chunk_size
            or log_ns - self._pending_start >= self.max_chunk_duration_ns
        ):
            self.flush()

    def flush(self) -> None:
        """Finish the chunk in progress and hand it to the OS (and the disk if fsync).

        Raises
        ------
        BagWriteError
            The data file is no longer at its path (see :meth:`check_on_disk`).
        """
        if self.closed:
            return
        self._writer.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())
        self._pending_bytes = 0
        self._pending_start = None
        self.check_on_disk()

    def check_on_disk(self) -> None:
        """Raise :class:`BagWriteError` unless ``path`` is still the file being written.

        Writes to a file that was deleted (or whose folder was deleted, or that was
        replaced by another file) succeed without error on POSIX: they go to an inode no
        path leads to, and are lost when it is closed.  So the identity (device, inode)
        of the open file is compared with what the path holds now, and the link count
        must be positive.
        """
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            st = None
        except OSError as err:
            raise BagWriteError(f"cannot check {self.path}: {err}") from err
        if st is None or (st.st_dev, st.st_ino) != self._identity:
            what = ("was deleted (or its folder was)" if st is None
                    else "was replaced by another file")
            raise BagWriteError(
                f"{self.path} {what} while it was being written: the data written to it "
                "is not on disk"
            )
        if os.fstat(self._fh.fileno()).st_nlink < 1:
            raise BagWriteError(f"{self.path} was deleted while it was being written")

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def finish(self) -> None:
        if self.closed:
            return
        self._writer.finish()
        self._fh.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())
        self.check_on_disk()
        self._fh.close()
        self.closed = True

    def abort(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self._fh.close()
            except OSError:
                pass


class Rosbag2McapWriter:
    """Write a rosbag2 bag (metadata v9, MCAP storage) exactly as ``ros2 bag record`` does.

    Parameters
    ----------
    bag_dir : str or Path
        The bag directory to create. It must not exist, or be an empty directory.
        The data file is ``bag_dir/<bag_dir.name>_0.mcap``.
    chunk_size : int, default 32 KiB
        Finish an MCAP chunk once it holds this many bytes.
    max_chunk_duration : float, default 0.5
        ... or once its messages span this many seconds of log time.
    fsync : bool, default True
        ``fsync`` the data file after each finished chunk and on close (survives power
        loss, not only a killed process).
    compression : {"none", "zstd", "lz4"}, default "none"
        Chunk compression (``ros2 bag record`` default is none).
    ros_distro : str, default "jazzy"
    custom_data : dict of str to str, optional
        Stored in metadata.yaml ``custom_data`` (as ``ros2 bag record --custom-data``).

    Examples
    --------
    >>> with Rosbag2McapWriter("/tmp/demo_01") as w:          # doctest: +SKIP
    ...     w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    ...     w.write_raw("/joint_states", cdr_bytes, log_time_ns)
    """

    def __init__(
        self,
        bag_dir: str | os.PathLike[str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_chunk_duration: float = DEFAULT_MAX_CHUNK_DURATION,
        fsync: bool = True,
        compression: str = "none",
        ros_distro: str = _ROS_DISTRO,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        if chunk_size <= 0 or not (max_chunk_duration > 0):
            raise BagWriteError(
                f"chunk_size ({chunk_size}) and max_chunk_duration ({max_chunk_duration}) "
                "must be positive"
            )
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists():
            if not self.bag_dir.is_dir() or any(self.bag_dir.iterdir()):
                raise BagWriteError(
                    f"{self.bag_dir} exists already; ros2 bags are never overwritten: choose "
                    "another output name or remove the old bag"
                )
        else:
            try:
                self.bag_dir.mkdir(parents=True)
            except OSError as err:
                raise BagWriteError(f"cannot create bag directory {self.bag_dir}: {err}") from err
        self.ros_distro = ros_distro
        self.custom_data = dict(custom_data) if custom_data else None
        if self.custom_data and not all(
            isinstance(k, str) and isinstance(v, str) for k, v in self.custom_data.items()
        ):
            raise BagWriteError("custom_data keys and values must all be strings")
        self.fsync = fsync
        self.data_path = self.bag_dir / f"{self.bag_dir.name}_0.mcap"
        self._file = _McapFile(
            self.data_path,
            chunk_size=chunk_size,
            max_chunk_duration_ns=int(round(max_chunk_duration * 1e9)),
            fsync=fsync,
            compression=compression,
        )
        self.compression = "" if compression in ("none", "") else compression
        self._topics: dict[str, _TopicInfo] = {}
        self.closed = False

    # -- writing -------------------------------------------------------------------------
    def add_topic(
        self,
        name: str,
        msgtype: str,
        offered_qos_profiles: str | Sequence[Mapping[str, Any]] = "",
        *,
        msgdef: str | None = None,
        type_hash: str | None = None,
        serialization_format: str = "cdr",
    ) -> None:
        """Declare a topic before writing to it.

        Parameters
        ----------
        name : str
            Topic name, e.g. ``"/joint_states"``.
        msgtype : str
            e.g. ``"sensor_msgs/msg/JointState"``.
        offered_qos_profiles : str or list of dict
            The publishers' QoS as rosbag2 v9 stores it (YAML text or list of dicts);
            empty means unknown.
        msgdef, type_hash : str, optional
            For types outside the Jazzy typestore: ros2msg text and RIHS01 hash.
        serialization_format : str, default "cdr"
        """
        self._check_open()
        if not name.startswith("/"):
            raise BagWriteError(f"topic name {name!r} must be absolute (start with '/')")
        if name in self._topics:
            raise BagWriteError(f"topic {name!r} was already added to {self.bag_dir}")
        if msgdef is None or type_hash is None:
            msgdef, type_hash = message_definition(msgtype)
        qos = _qos_list(offered_qos_profiles)
        encoding = "ros2idl" if msgdef.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
        sid = self._file.schema_id(msgtype, encoding, msgdef)
        cid = self._file.channel(
            name,
            sid,
            serialization_format,
            {
                "offered_qos_profiles": _dump_yaml(qos).strip() if qos else "",
                "topic_type_hash": type_hash,
            },
        )
        self._topics[name] = _TopicInfo(name, msgtype, cid, serialization_format, qos, type_hash)

    def write_raw(
        self,
        topic: str,
        cdr_bytes: bytes | bytearray | memoryview,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Append one serialized message.

        Parameters
        ----------
        topic : str
            A topic declared with :meth:`add_topic`.
        cdr_bytes : bytes
            The serialized message including the 4-byte CDR encapsulation header (as an
            rclpy ``raw=True`` subscription delivers it).
        log_time_ns : int
            Receive time, nanoseconds (rosbag2 stores it as the message time stamp).
        publish_time_ns : int, optional
            Defaults to ``log_time_ns``.
        """
        self._check_open()
        info = self._topics.get(topic)
        if info is None:
            raise BagWriteError(
                f"topic {topic!r} was not added to {self.bag_dir}; call add_topic first "
                f"(known: {sorted(self._topics)})"
            )
        data = bytes(cdr_bytes)
        if len(data) < 4:
            raise BagWriteError(
                f"message for {topic!r} is {len(data)} bytes: serialized CDR has at least the "
                "4-byte encapsulation header"
            )
        log_ns = int(log_time_ns)
        if log_ns < 0:
            raise BagWriteError(f"log_time_ns must be >= 0, got {log_ns}")
        pub_ns = log_ns if publish_time_ns is None else int(publish_time_ns)
        try:
            self._file.write(info.channel_id, data, log_ns, pub_ns, info.sequence)
        except OSError as err:
            raise BagWriteError(f"writing {self.data_path} failed: {err}") from err
        info.sequence = (info.sequence + 1) & 0xFFFFFFFF
        info.count += 1

    def flush(self) -> None:
        """Finish the current chunk and hand it to the OS (fsync if enabled).

        Raises
        ------
        BagWriteError
            Writing failed, or the data file is gone or replaced (see
            :meth:`check_on_disk`).
        """
        self._check_open()
        try:
            self._file.flush()
        except OSError as err:
            raise BagWriteError(f"flushing {self.data_path} failed: {err}") from err

    def check_on_disk(self) -> None:
        """Raise :class:`BagWriteError` unless the data file being written is still at its path.

        Called by :meth:`flush` and :meth:`close`; a writer that flushes on a timer
        learns within one period that its bag directory was deleted or its file replaced.
        """
        self._check_open()
        self._file.check_on_disk()

    def update_custom_data(self, values: Mapping[str, str]) -> None:
        """Add or replace ``custom_data`` entries written to metadata.yaml at :meth:`close`.

        For what is only known at the end of a recording (e.g. counts of messages the
        recorder refused).  Keys and values must be strings, as rosbag2 stores them.
        """
        self._check_open()
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in values.items()):
            raise BagWriteError("custom_data keys and values must all be strings")
        self.custom_data = {**(self.custom_data or {}), **values}

    @property
    def message_count(self) -> int:
        """Messages written so far (all topics)."""
        return self._file.message_count

    # -- closing -------------------------------------------------------------------------
    def _metadata(self) -> dict[str, Any]:
        return build_metadata(
            files=[(self.data_path.name, self._file.start_ns, self._file.end_ns,
                    self._file.message_count)],
            topics=[
                (t.name, t.msgtype, t.serialization_format, t.qos, t.type_hash, t.count)
                for t in self._topics.values()
            ],
            compression_format=self.compression,
            compression_mode="",
            custom_data=self.custom_data,
            ros_distro=self.ros_distro,
        )

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml``. Safe to call twice."""
        if self.closed:
            return
        meta = self._metadata()
        info = meta["rosbag2_bagfile_information"]
        try:
            self._file.add_metadata(
                "rosbag2",
                {"serialized_metadata": _dump_yaml(info), "ROS_DISTRO": self.ros_distro},
            )
            self._file.finish()  # checks the data file is still ours (check_on_disk)
            if not self.bag_dir.is_dir():  # never re-create a removed bag as metadata only
                raise BagWriteError(f"{self.bag_dir} was removed while the bag was written")
            atomic_write_text(self.bag_dir / "metadata.yaml", _dump_yaml(meta), fsync=self.fsync)
        except BagWriteError:
            self._file.abort()
            self.closed = True
            raise
        except OSError as err:
            self._file.abort()
            self.closed = True
            raise BagWriteError(
                f"closing {self.bag_dir} failed: {err}; the data written so far can be "
                f"restored with `gmmkvs recover {self.bag_dir}`"
            ) from err
        self.closed = True

    def abort(self) -> None:
        """Close the file without summary or metadata.yaml (what a crash leaves)."""
        self._file.abort()
        self.closed = True

    def _check_open(self) -> None:
        if self.closed:
            raise BagWriteError(f"bag {self.bag_dir} is closed")

    def __enter__(self) -> Rosbag2McapWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Keep what was written even when the caller failed: a demonstration is precious.
        try:
            self.close()
        except BagError:
            if exc_type is None:
                raise


def build_metadata(
    *,
    files: Sequence[tuple[str, int | None, int | None, int]],
    topics: Sequence[tuple[str, str, str, list[dict[str, Any]], str, int]],
    compression_format: str = "",
    compression_mode: str = "",
    custom_data: Mapping[str, str] | None = None,
    ros_distro: str = _ROS_DISTRO,
) -> dict[str, Any]:
    """The ``metadata.yaml`` document of a rosbag2 v9 MCAP bag, keys in rosbag2's order.

    Parameters
    ----------
    files : list of (relative_path, start_ns or None, end_ns or None, message_count)
    topics : list of (name, type, serialization_format, qos list, type hash, message_count)
    """
    starts = [f[1] for f in files if f[1] is not None]
    ends = [f[2] for f in files if f[2] is not None]
    start = min(starts) if starts else 0
    end = max(ends) if ends else start
    total = sum(f[3] for f in files)
    return {
        "rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": int(end - start)},
            "starting_time": {"nanoseconds_since_epoch": int(start)},
            "message_count": int(total),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": name,
                        "type": msgtype,
                        "serialization_format": fmt,
                        "offered_qos_profiles": qos,
                        "type_description_hash": thash,
                    },
                    "message_count": int(count),
                }
                for name, msgtype, fmt, qos, thash, count in topics
            ],
            "compression_format": compression_format,
            "compression_mode": compression_mode,
            "relative_file_paths": [f[0] for f in files],
            "files": [
                {
                    "path": path,
                    "starting_time": {"nanoseconds_since_epoch": int(s if s is not None else 0)},
                    "duration": {
                        "nanoseconds": int((e - s) if (s is not None and e is not None) else 0)
                    },
                    "message_count": int(n),
                }
                for path, s, e, n in files
            ],
            "custom_data": dict(custom_data) if custom_data else None,
            "ros_distro": ros_distro,
        }
    }


# ---------------------------------------------------------------------------------------
# Crash recovery
# ---------------------------------------------------------------------------------------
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


class _CountingReader(io.RawIOBase):
    """Read-only file wrapper that tracks how far the MCAP stream reader got."""

    def __init__(self, fh: io.BufferedReader) -> None:
        self._fh = fh
        self.pos = 0

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # type: ignore[override]
        n = self._fh.readinto(b)
        self.pos += n or 0
        return n or 0


@dataclass
class _ScanResult:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[Message]
    complete: bool
    bytes_used: int | None
    error: str | None


def _scan_mcap(path: Path) -> _ScanResult:
    """Read an MCAP file front to back, keeping every record before a cut or corruption."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    complete = False
    error = None
    used: int | None = 0
    with open(path, "rb") as raw:
        counter = _CountingReader(raw)
        reader = StreamReader(io.BufferedReader(counter, buffer_size=1 << 16),
                              validate_crcs=True, record_size_limit=1 << 31)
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
    if used is None or error is not None:
        used = None  # the byte position of the last whole record is not exposed by mcap
    return _ScanResult(schemas, channels, messages, complete, used, error)


def bag_data_files(bag_dir: str | os.PathLike[str], suffix: str = ".mcap") -> list[Path]:
    """Data files that belong to the bag directory ``bag_dir`` (sorted).

    A rosbag2 data file is named after its directory: ``NAME_0.mcap`` (ros2 bag) or
    ``NAME.mcap`` (rosbags).  A temporary directory name such as ``NAME.partial`` is
    matched by its part before the first dot.  Loose ``.mcap`` files with other names
    in a folder of bags are not part of a bag.
    """
    p = Path(bag_dir)
    if not p.is_dir():
        return []
    meta = p / "metadata.yaml"
    if meta.is_file():  # a complete bag says which files are its own (renamed bags too)
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            listed = [p / f for f in info.get("relative_file_paths") or []]
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            listed = []
        listed = [f for f in listed if f.name.endswith(suffix) and f.is_file()]
        if listed:
            return listed
    stem = p.name.split(".")[0]
    out = []
    for f in sorted(p.glob(f"*{suffix}")):
        base = f.name[: -len(suffix)]
        if base == stem or base.split(".")[0] == stem or (
            base.startswith(stem + "_") and base[len(stem) + 1:].isdigit()
        ):
            out.append(f)
    return out


def is_partial_bag(bag_dir: str | os.PathLike[str]) -> bool:
    """True if ``bag_dir`` holds its MCAP data but no ``metadata.yaml`` (a writer was killed).

    Parameters
    ----------
    bag_dir : str or Path
    """
    p = Path(bag_dir)
    return p.is_dir() and not (p / "metadata.yaml").exists() and bool(bag_data_files(p))


def find_partial_bags(root: str | os.PathLike[str]) -> list[Path]:
    """Every partial bag (see :func:`is_partial_bag`) at or below ``root``, sorted."""
    root = Path(root)
    found = []
    if is_partial_bag(root):
        found.append(root)
    for dirpath, dirnames, _files in os.walk(root):
        dirnames.sort()
        for d in dirnames:
            cand = Path(dirpath) / d
            if is_partial_bag(cand):
                found.append(cand)
    return sorted(set(found))


def _channel_qos(ch: Channel) -> list[dict[str, Any]]:
    text = ch.metadata.get("offered_qos_profiles", "")
    try:
        return _qos_list(text)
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
    scans = [(f, _scan_mcap(f)) for f in data_files]
    if (bag / "metadata.yaml").exists() and all(s.complete and s.error is None for _, s in scans):
        report.ok, report.action = True, "none"
        for f, s in scans:
            report.files.append(FileRecovery(str(f), True, len(s.messages), f.stat().st_size,
                                             f.stat().st_size))
            _tally(report, s)
        return report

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
        counts: dict[int, int] = {}
        for m in s.messages:
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
        for cid, ch in s.channels.items():
            schema = s.schemas.get(ch.schema_id)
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
        _tally(report, s)
    if not files_meta:
        report.notes.append("nothing recoverable: no metadata.yaml was written")
        return report
    meta = build_metadata(files=files_meta, topics=[tuple(t) for t in topics.values()])
    info = meta["rosbag2_bagfile_information"]
    info["custom_data"] = {"recovered_by": "gmmkvs recover"}
    atomic_write_text(bag / "metadata.yaml", _dump_yaml(meta), fsync=fsync)
    report.ok, report.action = True, "rebuilt"
    return report


def _tally(report: RecoveryReport, scan: _ScanResult) -> None:
    for m in scan.messages:
        ch = scan.channels.get(m.channel_id)
        name = ch.topic if ch else f"<channel {m.channel_id}>"
        report.topics[name] = report.topics.get(name, 0) + 1
        report.start_ns = m.log_time if report.start_ns is None else min(report.start_ns, m.log_time)
        report.end_ns = m.log_time if report.end_ns is None else max(report.end_ns, m.log_time)
    report.messages += len(scan.messages)


def _rewrite(path: Path, scan: _ScanResult, keep_original: bool, fsync: bool,
             fr: FileRecovery) -> None:
    """Write the readable part of a cut MCAP file as a complete MCAP file in its place."""
    tmp = path.with_name(f".{path.name}.recovering")
    if tmp.exists():
        tmp.unlink()
    out = _McapFile(tmp, chunk_size=DEFAULT_CHUNK_SIZE * 32, max_chunk_duration_ns=1 << 62,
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
