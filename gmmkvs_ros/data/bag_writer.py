"""Writing rosbag2 bags in MCAP storage, the way ``ros2 bag record`` (Jazzy) lays them out.

This is the project's ONE bag writer: the recorder node writes the raw CDR bytes its
``raw=True`` subscription hands it, and :mod:`gmmkvs_ros.data.demos` writes serialized
``sensor_msgs/msg/JointState`` messages, both through :class:`Rosbag2McapWriter`.

The bag layout and ``metadata.yaml`` are described in :mod:`gmmkvs_ros.data.bag_metadata`.

Flush policy (what a crash can lose)
------------------------------------
Messages are collected in an MCAP chunk in memory.  A chunk is finished and handed to
the operating system when it holds ``chunk_size`` bytes (default 32 KiB, about 0.8 s of
200 Hz JointState) or when its messages span ``max_chunk_duration`` seconds of log time
(default 0.5 s), whichever comes first; with ``fsync=True`` (the default) the file is
also ``fsync``-ed then.  A SIGKILL therefore loses at most the chunk in progress (at most
0.5 s of data at any rate), plus the summary section and ``metadata.yaml``, which
:func:`gmmkvs_ros.data.bag_recovery.recover_bag` rebuilds.  A writer can call
:meth:`Rosbag2McapWriter.flush` itself (e.g. on a timer when messages arrive rarely).
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from mcap.writer import CompressionType, Writer

from gmmkvs_ros.data.bag_metadata import (
    ROS_DISTRO,
    BagError,
    BagWriteError,
    build_metadata,
    dump_yaml,
    message_definition,
    qos_list,
)
from gmmkvs_ros.data.fileio import atomic_write_text

__all__ = ["McapFile", "Rosbag2McapWriter", "DEFAULT_CHUNK_SIZE", "DEFAULT_MAX_CHUNK_DURATION"]

DEFAULT_CHUNK_SIZE = 32 * 1024
DEFAULT_MAX_CHUNK_DURATION = 0.5
_LIBRARY = "gmmkvs_ros (mcap python writer)"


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


class McapFile:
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
        ros_distro: str = ROS_DISTRO,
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
        self._file = McapFile(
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
        qos = qos_list(offered_qos_profiles)
        encoding = "ros2idl" if msgdef.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
        sid = self._file.schema_id(msgtype, encoding, msgdef)
        cid = self._file.channel(
            name,
            sid,
            serialization_format,
            {
                "offered_qos_profiles": dump_yaml(qos).strip() if qos else "",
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
        before = self._file.message_count
        try:
            self._file.write(info.channel_id, data, log_ns, pub_ns, info.sequence)
        except OSError as err:
            # The message can be in the chunk when the chunk end that followed it failed:
            # the topic counts must still sum to the file's count (the metadata of a
            # recovered bag is rebuilt from the file, the summary of a failure from these).
            if self._file.message_count > before:
                self._count(info)
            if isinstance(err, BagWriteError):  # already names the file and the cause
                raise
            raise BagWriteError(f"writing {self.data_path} failed: {err}") from err
        self._count(info)

    @staticmethod
    def _count(info: _TopicInfo) -> None:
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
        except BagWriteError:
            raise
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
                {"serialized_metadata": dump_yaml(info), "ROS_DISTRO": self.ros_distro},
            )
            self._file.finish()  # checks the data file is still ours (check_on_disk)
            if not self.bag_dir.is_dir():  # never re-create a removed bag as metadata only
                raise BagWriteError(f"{self.bag_dir} was removed while the bag was written")
            atomic_write_text(self.bag_dir / "metadata.yaml", dump_yaml(meta), fsync=self.fsync)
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
