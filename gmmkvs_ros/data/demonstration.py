"""The demonstration record: joint positions over time, and the errors about demonstrations.

Defined apart from the readers (:mod:`gmmkvs_ros.data.demos`) and the preprocessing
(:mod:`gmmkvs_ros.data.preprocess`), which both build on it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gmmkvs_ros.data.fileio import jsonable
from gmmkvs_ros.errors import DataError

__all__ = ["JOINT_STATE_TYPE", "DemoError", "DemoWarning", "Demonstration"]

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"


class DemoError(DataError, ValueError):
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
            "stats": jsonable(self.stats),
        }
