"""One demonstration being recorded: the bag writer, the checked time axis and the counts.

ROS-free (the recorder node owns the subscription and the services): :class:`StampClock`
checks header stamps against the receive clock, :class:`Recording` writes raw CDR
messages through :class:`gmmkvs_ros.data.bag_writer.Rosbag2McapWriter` and keeps the statistics
the recorder reports (drops, gaps, refused and flagged messages), and
:func:`close_recording` installs the finished bag (:mod:`gmmkvs_ros.data.demo_store`).
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.data import demo_store
from gmmkvs_ros.data.bag_writer import Rosbag2McapWriter

__all__ = ["REJECT_KINDS", "Recording", "StampClock", "close_recording", "discard_recording",
           "headline", "open_recording"]


#: Kinds of refused messages, in the order reports list them.
REJECT_KINDS = ("oversize", "undecodable", "mismatched", "malformed")


class StampClock:
    """Header stamps checked against the receive clock: the time axis of segmentation.

    A stamp is trusted when it does not go backwards and has not advanced more than
    the receive clock plus ``tolerance`` since the last trusted stamp (stamps may lag:
    a backlog delivered after a stall arrives in a burst). Otherwise it is a *jump*:
    counted, and the time advances by the receive interval instead. A stream whose
    stamps stepped and then go on consistently from the new value (a clock reset) is
    followed from the second message on, so one bad stamp counts one jump.
    """

    def __init__(self, tolerance: float) -> None:
        self.tolerance = tolerance
        self._anchor: tuple[float, float, float] | None = None     # (stamp, recv, t) trusted
        self._candidate: tuple[float, float, float] | None = None  # after a jump
        self._last: tuple[float, float] | None = None               # (recv, t) of the last message

    def _fits(self, ref: tuple[float, float, float], stamp: float, recv: float) -> bool:
        ds, dr = stamp - ref[0], recv - ref[1]
        return 0.0 <= ds <= dr + self.tolerance

    def __call__(self, stamp: float, recv: float) -> tuple[float, bool]:
        """Time (s) of a message stamped ``stamp`` received at ``recv``, and whether it jumped."""
        jumped = False
        if self._anchor is None:
            t = stamp
            self._anchor = (stamp, recv, t)
        elif self._fits(self._anchor, stamp, recv):
            t = self._anchor[2] + (stamp - self._anchor[0])
            self._anchor, self._candidate = (stamp, recv, t), None
        elif self._candidate is not None and self._fits(self._candidate, stamp, recv):
            t = self._candidate[2] + (stamp - self._candidate[0])
            self._anchor, self._candidate = (stamp, recv, t), None
        else:
            last_recv, last_t = self._last
            t = last_t + max(0.0, recv - last_recv)
            self._candidate = (stamp, recv, t)
            jumped = True
        self._last = (recv, t)
        return t, jumped


class Recording:
    """One bag being written plus the statistics the response reports.

    Durations and the drop/gap statistics use the checked time axis of
    :class:`StampClock` (``t``); ``receive_duration`` is what ``max_duration`` limits.
    """

    def __init__(self, name: str, staged: Path, final: Path, writer: Rosbag2McapWriter,
                 topic: str, gap_factor: float, how: str) -> None:
        self.name, self.staged, self.final, self.writer, self.topic = name, staged, final, writer, topic
        self.gap_factor = gap_factor
        self.how = how
        self.count = 0
        self.rejected = dict.fromkeys(REJECT_KINDS, 0)
        self.nonfinite = 0
        self.stamp_jumps = 0
        self.first_recv: int | None = None
        self.last_recv: int | None = None
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.periods: list[float] = []  # first few stamp periods: nominal rate estimate
        self.period: float | None = None
        self.slots = 0      # nominal periods spanned, each interval rounded on its own
        self.intervals = 0  # intervals measured (count - 1 once the period is known)
        self.gaps = 0
        self.max_gap = 0.0
        self.backwards = 0

    def add(self, data: bytes, recv_ns: int, stamp_s: float, t: float | None = None, *,
            nonfinite: bool = False, jumped: bool = False) -> None:
        """Write one message (raw CDR) and update the statistics.

        ``t`` is the message's time on the checked axis (default: its stamp, or the
        receive time when unstamped); ``nonfinite`` / ``jumped`` flag a message with
        NaN/inf positions or a stamp jump (written all the same: a bag is a record).
        """
        stamp_ns = int(round(stamp_s * 1e9)) if stamp_s > 0 else recv_ns
        self.writer.write_raw(self.topic, data, recv_ns, stamp_ns)
        self.count += 1
        self.nonfinite += bool(nonfinite)
        self.stamp_jumps += bool(jumped)
        self.first_recv = recv_ns if self.first_recv is None else self.first_recv
        self.last_recv = recv_ns
        if t is None:
            t = stamp_s if stamp_s > 0 else recv_ns * 1e-9
        if self.last_t is not None:
            dt = t - self.last_t
            if dt <= 0:
                self.backwards += 1
            else:
                self.max_gap = max(self.max_gap, dt)
                if self.period is None:
                    self.periods.append(dt)
                    if len(self.periods) >= 20:
                        self.period = float(np.median(self.periods))
                        for p in self.periods:
                            self._gap(p)
                        self.periods = []
                else:
                    self._gap(dt)
        else:
            self.first_t = t
        self.last_t = max(t, self.last_t or t)

    def _gap(self, dt: float) -> None:
        self.intervals += 1
        self.slots += int(round(dt / self.period))
        if dt > self.gap_factor * self.period:
            self.gaps += 1

    @property
    def drops(self) -> int:
        """Messages missing: nominal periods spanned minus the intervals received.

        Each interval is rounded to whole periods on its own, so a small error of the
        period estimate does not add up over a long recording, and a publisher that
        sends late and then catches up (1.8 + 0.2 periods) loses nothing.
        """
        return max(0, self.slots - self.intervals)

    @property
    def duration(self) -> float:
        """s from the first to the last message on the checked time axis."""
        return 0.0 if self.first_t is None else float(self.last_t - self.first_t)

    @property
    def receive_duration(self) -> float:
        """s from the first to the last message by the recorder's clock."""
        return 0.0 if self.first_recv is None else (self.last_recv - self.first_recv) * 1e-9

    def counters(self) -> dict[str, str]:
        """What was refused or flagged, as metadata.yaml ``custom_data`` strings."""
        out = {"rejected_messages": str(sum(self.rejected.values()))}
        out.update({f"rejected_{k}": str(v) for k, v in self.rejected.items()})
        out["nonfinite_messages"] = str(self.nonfinite)
        out["stamp_jumps"] = str(self.stamp_jumps)
        return out

    def summary(self) -> dict[str, Any]:
        period = self.period or (float(np.median(self.periods)) if self.periods else None)
        return {
            "name": self.name,
            "path": str(self.final),
            "duration": round(self.duration, 6),
            "count": self.count,
            "drops": self.drops,
            "gaps": self.gaps,
            "max_gap": round(self.max_gap, 6),
            "rate": round(1.0 / period, 3) if period else None,
            "out_of_order": self.backwards,
            "rejected": sum(self.rejected.values()),
            "rejected_by_kind": dict(self.rejected),
            "nonfinite": self.nonfinite,
            "stamp_jumps": self.stamp_jumps,
            "receive_duration": round(self.receive_duration, 6),
            "started_by": self.how,
        }


def close_recording(rec: Recording) -> None:
    """Write the counters into metadata.yaml, close the bag and move it into place."""
    rec.writer.update_custom_data(rec.counters())
    rec.writer.close()  # raises if the data file is gone or replaced: never "saved" then
    demo_store.finalize(rec.staged, rec.final)


def headline(verb: str, r: dict[str, Any]) -> str:
    extra = "".join(f", {r[k]} {label}" for k, label in (
        ("rejected", "refused"), ("nonfinite", "non-finite"), ("stamp_jumps", "stamp jumps"))
        if r.get(k))
    return (f"{verb} {r['name']} ({r['duration']:.2f} s, {r['count']} messages, "
            f"{r['drops']} drops{extra})")


MSGTYPE = "sensor_msgs/msg/JointState"


def open_recording(demo_dir: Path, name: str, topic: str, qos: dict[str, Any], *, how: str,
                   gap_factor: float, chunk_size: int, flush_period: float,
                   fsync: bool) -> Recording:
    """A new bag ``demo_dir/name``, written in the staging area until :func:`close_recording`.

    Parameters
    ----------
    demo_dir : Path
        Folder of the demonstrations.
    name : str
        Bag name relative to ``demo_dir`` (checked by :mod:`gmmkvs_ros.data.demo_store`).
    topic : str
        The JointState topic recorded; ``qos`` is the profile offered on it.
    how : {"manual", "auto"}
        What started it (stored in metadata.yaml).
    gap_factor, chunk_size, flush_period, fsync
        As the recorder's parameters (s, bytes, s).

    Raises
    ------
    DemoPathError, BagError, OSError
        The name is taken (bags are never overwritten), a partial bag of that name is
        staged, or the bag cannot be created.
    """
    final = demo_store.resolve_demo_path(demo_dir, name)
    if final.exists():
        raise demo_store.DemoPathError(
            f"{final} exists already; set demo_name to a new name (bags are never overwritten)")
    staged = demo_store.staging_path(demo_dir, name)
    if staged.exists():
        raise demo_store.DemoPathError(
            f"{staged} exists (a partial bag): restart the recorder or run `gmmkvs recover "
            f"{demo_dir}`, or choose another demo_name")
    staged.parent.mkdir(parents=True, exist_ok=True)
    writer = Rosbag2McapWriter(staged, chunk_size=chunk_size, max_chunk_duration=flush_period,
                               fsync=fsync, custom_data={"recorded_by": "gmmkvs_ros recorder",
                                                         "started_by": how})
    writer.add_topic(topic, MSGTYPE, [qos])
    return Recording(name, staged, final, writer, topic, gap_factor, how)


def discard_recording(rec: Recording, demo_dir: Path) -> None:
    """Abort the bag and remove what was staged of it."""
    try:
        rec.writer.abort()
    finally:
        shutil.rmtree(rec.staged, ignore_errors=True)
        demo_store._prune_empty(rec.staged.parent, demo_dir / demo_store.STAGING)
