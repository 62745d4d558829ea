"""rosbag2 bag format (Jazzy, metadata version 9, MCAP storage): what every bag module shares.

Layout of a bag ``NAME/`` (as ``ros2 bag record`` in Jazzy, rosbag2 metadata version 9)::

    NAME/metadata.yaml     written when the bag is closed (atomically: temp + rename)
    NAME/NAME_0.mcap       MCAP, profile ``ros2``; schemas ``ros2msg``; channels ``cdr``,
                           channel metadata ``offered_qos_profiles`` + ``topic_type_hash``;
                           a ``rosbag2`` metadata record holding the serialized metadata

Message definitions and RIHS01 type hashes come from rosbags' Jazzy typestore.  This
module holds the errors, the typestore, QoS profiles, the ``metadata.yaml`` document and
which files of a folder belong to a bag; :mod:`gmmkvs_ros.data.bag_writer` writes bags
and :mod:`gmmkvs_ros.data.bag_recovery` rebuilds the ones whose writer was killed.
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from gmmkvs_ros.errors import DataError, StorageError

__all__ = [
    "BagError",
    "BagWriteError",
    "bag_data_files",
    "build_metadata",
    "default_qos_profile",
    "dump_yaml",
    "find_partial_bags",
    "is_partial_bag",
    "jazzy_typestore",
    "message_definition",
    "qos_list",
    "METADATA_VERSION",
    "ROS_DISTRO",
]

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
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


def qos_list(offered: str | Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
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


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False, allow_unicode=True)



def build_metadata(
    *,
    files: Sequence[tuple[str, int | None, int | None, int]],
    topics: Sequence[tuple[str, str, str, list[dict[str, Any]], str, int]],
    compression_format: str = "",
    compression_mode: str = "",
    custom_data: Mapping[str, str] | None = None,
    ros_distro: str = ROS_DISTRO,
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
