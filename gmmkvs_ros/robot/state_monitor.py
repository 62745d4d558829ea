"""Which joint state may a plan start from, and which may a stop brake from (no ROS imports).

The generator feeds every ``/joint_states`` message into a :class:`JointStateMonitor`:

* messages that do not carry all the arm's joints (a gripper's own JointState, a common
  setup) are counted and ignored for the arm's state;
* messages that carry them but cannot be used (fewer positions than names, non-finite
  positions, a header stamp far from the node clock) are counted and remembered as the
  newest arm message, which is then bad: a plan is refused until a good one follows, but
  a stop still uses the last GOOD state;
* two streams of the arm's joints (a second driver, a stale replay) are recognised per
  message: the publication sequence numbers or the header stamps of successive arm
  messages go back. That evidence refuses plans for ``conflict_window`` seconds;
* when a message has no velocities (or not one per joint, or non-finite ones) the speed
  is estimated from successive positions and header stamps; with too few states the
  speed is unknown and a plan is refused. A missing velocity is never taken as rest.

Times: ``received`` is a monotonic receive time (s), ``clock`` the node clock (s since
the epoch, the clock header stamps are compared with).
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
from gmmkvs_ros.errors import RobotError

__all__ = ["StateError", "StateSample", "JointStateMonitor", "MotionState"]


class StateError(RobotError, ValueError):
    """No joint state a plan may start from; the message says why and what to do."""


@dataclass(frozen=True)
class StateSample:
    """One usable arm state.

    Attributes
    ----------
    received : float
        Monotonic receive time (s).
    stamp : float
        ``header.stamp`` (s, node clock).
    positions : ndarray (6,)
        rad, finite.
    velocities : ndarray (6,) or None
        rad/s as published; None when absent or malformed (see ``velocity_problem``).
    velocity_problem : str
    """

    received: float
    stamp: float
    positions: np.ndarray
    velocities: np.ndarray | None
    velocity_problem: str = ""


@dataclass(frozen=True)
class MotionState:
    """A checked state to plan or brake from.

    Attributes
    ----------
    sample : StateSample
    velocities : ndarray (6,) or None
        Published velocities, or estimated from positions; None when unknown.
    peak_speed : ndarray (6,) or None
        Largest |velocity| per joint over the estimation window (the published
        |velocities| when given); None when unknown.
    velocity_source : str
        ``"published"``, ``"estimated from N states over T s (reason)"`` or why unknown.
    """

    sample: StateSample
    velocities: np.ndarray | None
    peak_speed: np.ndarray | None
    velocity_source: str


class JointStateMonitor:
    """Judges the arm's joint-state stream; thread-safe (a listener thread feeds it).

    Parameters
    ----------
    topic : str
        Topic name used in messages.
    n_joints : int
    speed_window : float
        Seconds of states (by receive time) used to estimate speeds.
    conflict_window : float
        Seconds a sign of two streams refuses plans.
    history : int
        Largest number of good states kept.
    """

    def __init__(self, topic: str = "/joint_states", n_joints: int = 6, *,
                 speed_window: float = 0.1, conflict_window: float = 10.0,
                 history: int = 256) -> None:
        self.topic = topic
        self.n_joints = n_joints
        self.speed_window = float(speed_window)
        self.conflict_window = float(conflict_window)
        self._lock = threading.Lock()
        self._good: deque[StateSample] = deque(maxlen=history)
        self._newest_bad: tuple[float, str] | None = None  # (received, reason)
        self._prev: tuple[float, int | None] | None = None  # (stamp, sequence) of the last arm msg
        self._conflict: tuple[float, str] | None = None     # (received, what)
        self._last_ignored = ""
        self.counts = {"ignored": 0, "malformed": 0, "stale_stamp": 0, "conflicts": 0,
                       "good": 0, "no_velocity": 0}

    # ------------------------------------------------------------------ feeding
    def ignore(self, reason: str) -> None:
        """A message without (all of) the arm's joints: counted, never the arm's state."""
        with self._lock:
            self.counts["ignored"] += 1
            self._last_ignored = reason

    def malformed(self, reason: str, received: float) -> None:
        """A message with the arm's joints that cannot be used (e.g. fewer positions)."""
        with self._lock:
            self.counts["malformed"] += 1
            self._newest_bad = (received, reason)

    def add(self, received: float, clock: float, stamp: float, positions: np.ndarray,
            velocities: np.ndarray | None, velocity_problem: str = "",
            sequence: int | None = None, *, max_stamp_offset: float = 0.5) -> str | None:
        """Judge one message carrying the arm's joints; returns why it is bad, or None.

        Parameters
        ----------
        received, clock : float
            Monotonic receive time and node clock at reception (s).
        stamp : float
            ``header.stamp`` (s).
        positions : array_like (n_joints,)
        velocities : array_like (n_joints,) or None
        velocity_problem : str
            Why ``velocities`` is None.
        sequence : int or None
            The publisher's sequence number of the message (DDS), when the middleware
            gives one.
        max_stamp_offset : float
            Largest |clock - stamp| (s) of a usable message.
        """
        q = np.asarray(positions, dtype=float).reshape(-1)
        v = None if velocities is None else np.asarray(velocities, dtype=float).reshape(-1)
        if v is not None and not np.all(np.isfinite(v)):
            v, velocity_problem = None, f"non-finite velocities {v.tolist()}"
        seq = int(sequence) if sequence else None  # 0 / None: the middleware gives none
        with self._lock:
            if self._prev is not None:
                prev_stamp, prev_seq = self._prev
                what = None
                if seq is not None and prev_seq is not None and seq <= prev_seq:
                    what = (f"publication sequence numbers went back ({seq} after {prev_seq}): "
                            "more than one publisher sends the arm's joints")
                elif stamp <= prev_stamp:
                    what = (f"header stamps went back ({stamp:.3f} s after {prev_stamp:.3f} s): "
                            "the stamps disagree, or more than one publisher sends the arm's joints")
                if what:
                    self.counts["conflicts"] += 1
                    self._conflict = (received, what)
            self._prev = (stamp, seq)
            reason = None
            if q.shape != (self.n_joints,) or not np.all(np.isfinite(q)):
                reason = f"holds non-finite positions {q.tolist()}"
                self.counts["malformed"] += 1
            elif abs(clock - stamp) > max_stamp_offset:
                off = clock - stamp
                reason = (f"header stamp {stamp:.3f} s is {abs(off):.3f} s "
                          f"{'behind' if off > 0 else 'ahead of'} this node's clock "
                          f"(max {max_stamp_offset} s): a stale or foreign publisher, or "
                          "unsynchronised clocks")
                self.counts["stale_stamp"] += 1
            if reason is not None:
                self._newest_bad = (received, reason)
                return reason
            self._good.append(StateSample(received, stamp, q, v, velocity_problem))
            self.counts["good"] += 1
            if v is None:
                self.counts["no_velocity"] += 1
            return None

    # ------------------------------------------------------------------ reading
    def last_good(self) -> StateSample | None:
        """The newest usable state, whatever came after it."""
        with self._lock:
            return self._good[-1] if self._good else None

    def conflict(self, received_now: float) -> str | None:
        """The latest sign of two streams, if within ``conflict_window``."""
        with self._lock:
            c = self._conflict
        if c is None or received_now - c[0] > self.conflict_window:
            return None
        return f"{c[1]} ({received_now - c[0]:.1f} s ago)"

    def velocities_of(self, sample: StateSample) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """(velocities, peak speed, source) of ``sample``: published, or estimated.

        The estimate takes the finite differences of the good states received within
        ``speed_window`` before ``sample`` (by header stamp): velocities are the newest
        difference, the peak speed the largest |difference| per joint. Fewer than two
        states (or no increasing stamps) gives (None, None, why).
        """
        if sample.velocities is not None:
            return sample.velocities.copy(), np.abs(sample.velocities), "published"
        with self._lock:
            window = [s for s in self._good
                      if sample.received - self.speed_window <= s.received <= sample.received]
        window.sort(key=lambda s: s.stamp)
        diffs = []
        for a, b in zip(window[:-1], window[1:]):
            dt = b.stamp - a.stamp
            if dt > 0:
                diffs.append((b.positions - a.positions) / dt)
        problem = sample.velocity_problem or "no velocities"
        if not diffs:
            return None, None, (
                f"{problem}, and fewer than 2 states with increasing stamps in the last "
                f"{self.speed_window:g} s to estimate the speed from")
        d = np.array(diffs)
        span = window[-1].stamp - window[0].stamp
        return d[-1], np.abs(d).max(axis=0), (
            f"estimated from {len(window)} states over {span:.3f} s ({problem})")

    def motion_state(self, received_now: float, clock_now: float, max_age: float,
                     publishers: str = "") -> MotionState:
        """The state a plan may start from, fully checked.

        Parameters
        ----------
        received_now, clock_now : float
            Monotonic time and node clock now (s).
        max_age : float
            Oldest usable state (s), by receive time and by header stamp.
        publishers : str
            Who publishes on the topic (graph), quoted in a refusal.

        Raises
        ------
        StateError
            No good state, the newest arm message is bad, two streams, too old, or the
            speed cannot be told.
        """
        topic = self.topic
        with self._lock:
            good = self._good[-1] if self._good else None
            bad = self._newest_bad
            ignored, n_ignored = self._last_ignored, self.counts["ignored"]
        if good is None:
            extra = ""
            if n_ignored:
                extra = f"; {n_ignored} messages without the arm's joints ignored (last: {ignored})"
            if bad is not None:
                extra += f"; latest with the arm's joints rejected: {bad[1]}"
            raise StateError(f"no {topic} received yet with the arm's joints{extra}; "
                             "is the arm driver (or sim_arm) running?")
        if bad is not None and bad[0] >= good.received:
            raise StateError(f"latest {topic} rejected: {bad[1]}")
        conflict = self.conflict(received_now)
        if conflict:
            who = f" (publishers: {publishers})" if publishers else ""
            raise StateError(
                f"{topic} is not one consistent stream of the arm's joints{who}: {conflict}; "
                "stop or remap the other publisher, then wait "
                f"{self.conflict_window:g} s and call again")
        age = received_now - good.received
        if age > max_age:
            raise StateError(
                f"latest {topic} is {age:.3f} s old (max_state_age {max_age} s); "
                "check that the driver publishes joint states")
        stamp_age = clock_now - good.stamp
        if abs(stamp_age) > max_age:
            raise StateError(
                f"latest {topic} header stamp is {abs(stamp_age):.3f} s "
                f"{'behind' if stamp_age > 0 else 'ahead of'} this node's clock (max_state_age "
                f"{max_age} s): a stale publisher, or unsynchronised clocks")
        v, peak, source = self.velocities_of(good)
        if v is None:
            raise StateError(
                f"the arm's speed is unknown: latest {topic} has {source}; a missing velocity "
                "is never taken as rest (publish velocities, or states at a steady rate)")
        return MotionState(good, v, peak, source)

    def snapshot(self) -> dict:
        """Counters and the latest reasons, for diagnostics."""
        with self._lock:
            out = {f"joint_states_{k}": v for k, v in self.counts.items()}
            if self._last_ignored:
                out["joint_states_last_ignored"] = self._last_ignored
            if self._newest_bad is not None:
                out["joint_states_last_rejected"] = self._newest_bad[1]
            if self._conflict is not None:
                out["joint_states_last_conflict"] = self._conflict[1]
        return out

    def newest_is_bad(self) -> str:
        """The reason the newest arm message was rejected, or empty when it was good."""
        with self._lock:
            bad, good = self._newest_bad, (self._good[-1] if self._good else None)
        if bad is not None and (good is None or bad[0] >= good.received):
            return bad[1]
        return ""
