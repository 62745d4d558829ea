"""Builders of good and bad demonstration bags for the bad-input tests.

Bags are written with rosbags' own rosbag2 writer (version 9, MCAP), not with the
project's writer, so the reader under test meets files it did not produce itself.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Sequence

import numpy as np

JOINTS = (
    "shoulder_joint",
    "upperArm_joint",
    "foreArm_joint",
    "wrist1_joint",
    "wrist2_joint",
    "wrist3_joint",
)
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
PLACE = np.array([0.6, -0.1, 1.5, 0.2, 1.4, 0.3])


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def motion(seed: int = 0, duration: float = 3.0, rate: float = 100.0, still: bool = False,
           start: np.ndarray | None = None, noise: float = 2e-4) -> tuple[np.ndarray, np.ndarray]:
    """A min-jerk demonstration towards PLACE: times (n,), positions (n, 6).

    ``noise`` is the standard deviation (rad) of encoder-like noise added to a moving
    demonstration (real joint states are never noise-free).
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration * rate)) + 1
    t = np.linspace(0.0, duration, n)
    q0 = READY + rng.normal(0.0, 0.2, 6) if start is None else np.asarray(start, float)
    if still:
        return t, np.repeat(q0[None, :], n, axis=0) + rng.normal(0.0, 1e-5, (n, 6))
    s = t / duration
    b = 10 * s**3 - 15 * s**4 + 6 * s**5
    return t, q0 + (PLACE - q0) * b[:, None] + rng.normal(0.0, noise, (n, 6))


def write_joint_bag(bag_dir: Path, times: np.ndarray, positions: np.ndarray,
                    names: Sequence[str] = JOINTS, topic: str = "/joint_states",
                    t0_ns: int = 1_700_000_000_000_000_000) -> Path:
    """Write sensor_msgs/JointState messages (header stamp = log time) as a rosbag2 MCAP bag."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = _typestore()
    JointState = ts.types["sensor_msgs/msg/JointState"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    bag_dir = Path(bag_dir)
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, JointState.__msgtype__, typestore=ts)
        for t, q in zip(times, positions):
            ns = t0_ns + int(round(float(t) * 1e9))
            msg = JointState(
                header=Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=""),
                name=list(names),
                position=np.ascontiguousarray(q, dtype=np.float64),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            )
            w.write(conn, ns, ts.serialize_cdr(msg, JointState.__msgtype__))
    return bag_dir


def write_string_bag(bag_dir: Path, topic: str = "/joint_states", n: int = 20) -> Path:
    """A bag whose /joint_states carries std_msgs/String (wrong type)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = _typestore()
    String = ts.types["std_msgs/msg/String"]
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, String.__msgtype__, typestore=ts)
        for i in range(n):
            w.write(conn, 1_700_000_000_000_000_000 + i * 10_000_000,
                    ts.serialize_cdr(String(data=f"hello {i}"), String.__msgtype__))
    return bag_dir


def mcap_of(bag_dir: Path) -> Path:
    files = sorted(Path(bag_dir).glob("*.mcap"))
    assert files, f"no .mcap in {bag_dir}"
    return files[0]


def write_demo_folder(folder: Path, n: int, noise_seed: int, duration: float = 2.5) -> Path:
    """``n`` good demonstrations ``folder/demo_{i}`` (100 Hz, 1e-4 rad encoder noise)."""
    rng = np.random.default_rng(noise_seed)
    for seed in range(n):
        t, q = motion(seed=seed, duration=duration, rate=100.0)
        write_joint_bag(folder / f"demo_{seed}", t, q + rng.normal(0.0, 1e-4, q.shape))
    return folder


def write_corrupt_bag(bag_dir: Path, seed: int = 99) -> Path:
    """A bag whose MCAP bytes after the magic are scrambled: metadata fine, data unreadable."""
    t, q = motion(seed=seed)
    bag = write_joint_bag(bag_dir, t, q)
    f = mcap_of(bag)
    data = bytearray(f.read_bytes())
    data[40:] = bytes((b * 7 + 3) % 256 for b in data[40:])
    f.write_bytes(bytes(data))
    return bag


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under root (relative path -> hex): 'nothing lost or changed'."""
    root = Path(root)
    out = {}
    if not root.exists():
        return out
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def file_digest(path: Path) -> str | None:
    path = Path(path)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def chunk_table(mcap_path: Path) -> list[tuple[int, int, int]]:
    """(start offset, end offset, message count) of every chunk of a complete MCAP file,
    in file order (read with the mcap library, not the project's reader)."""
    from mcap.reader import make_reader

    with open(mcap_path, "rb") as fh:
        reader = make_reader(fh)
        times = [m.log_time for _s, _c, m in reader.iter_messages(log_time_order=False)]
        idx = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
             sum(1 for t in times if c.message_start_time <= t <= c.message_end_time))
            for c in idx]


def messages_before(mcap_path: Path, cut: int) -> int:
    """Messages a recovery of ``mcap_path`` cut to its first ``cut`` bytes must keep: those
    of the chunks that end before the cut (log times increase, so chunks do not overlap)."""
    return sum(n for _start, end, n in chunk_table(mcap_path) if end <= cut)
