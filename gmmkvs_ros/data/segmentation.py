"""Automatic segmentation of a joint-state stream into demonstrations, by joint speed.

ROS-free: the recorder node feeds it one sample at a time and does what it answers (open
a bag and write the pre-roll, keep writing, save, or discard a blip). A demonstration
starts when the largest joint speed exceeds ``speed_threshold`` and ends after
``still_time`` seconds below it; the ``pre_roll`` seconds before the start are kept, and
a motion shorter than ``min_duration`` is a blip (discarded).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FINISH", "DISCARD", "MotionSegmenter", "SegmentationSettings"]

#: :meth:`MotionSegmenter.recording` answers: save the demonstration, or drop it as a blip.
FINISH, DISCARD = "finish", "discard"


@dataclass(frozen=True)
class SegmentationSettings:
    """Thresholds of :class:`MotionSegmenter`.

    Attributes
    ----------
    speed_threshold : float
        rad/s; a largest joint speed above this is motion.
    still_time : float
        s below the threshold that end a demonstration.
    min_duration : float
        s; a shorter motion is a blip.
    pre_roll : float
        s of samples kept from before the motion started.
    """

    speed_threshold: float = 0.05
    still_time: float = 0.6
    min_duration: float = 1.0
    pre_roll: float = 0.2


class MotionSegmenter:
    """The state of the segmentation between samples.

    The caller asks :meth:`speed` for each sample's joint speed, then either
    :meth:`waiting` (no recording open) or :meth:`recording` (one is open), and calls
    :meth:`reset` when a recording ends for any reason.
    """

    def __init__(self) -> None:
        self._pre: deque[tuple[float, Any]] = deque()
        self._blocked = False
        self._prev: tuple[float, np.ndarray] | None = None
        self.motion_start: float | None = None
        self.last_motion: float | None = None

    def speed(self, q: np.ndarray, velocity: np.ndarray | None, t: float) -> float:
        """Largest joint speed (rad/s) of one sample.

        Parameters
        ----------
        q : ndarray, shape (n_joints,)
            Joint positions, rad (non-finite values allowed: they give no speed).
        velocity : ndarray, shape (n_joints,), or None
            Reported joint velocities, rad/s; used when all finite.
        t : float
            Sample time, s.

        Returns
        -------
        float
            max |velocity|, else the finite difference to the previous finite sample,
            else 0.
        """
        speed = math.nan
        if velocity is not None and np.all(np.isfinite(velocity)):
            speed = float(np.max(np.abs(velocity)))
        finite = bool(np.all(np.isfinite(q)))
        if math.isnan(speed) and finite and self._prev is not None and t > self._prev[0]:
            speed = float(np.max(np.abs(q - self._prev[1]))) / (t - self._prev[0])
        if finite:
            self._prev = (t, q)
        return 0.0 if math.isnan(speed) else speed

    def waiting(self, item: Any, t: float, speed: float, s: SegmentationSettings) -> list | None:
        """No recording is open: buffer ``item``; the items to write if a motion starts.

        Returns
        -------
        list or None
            The pre-roll (``item`` last) when a demonstration starts: the caller opens a
            recording and writes them, or calls :meth:`open_failed`. None otherwise.
        """
        self._pre.append((t, item))
        while self._pre and t - self._pre[0][0] > s.pre_roll:
            self._pre.popleft()
        if speed <= s.speed_threshold:
            self._blocked = False
            return None
        if self._blocked:
            return None  # opening failed during this motion: retry once the arm was still
        self.motion_start = self.last_motion = t
        items = [it for _, it in self._pre]
        self._pre.clear()
        return items

    def open_failed(self) -> None:
        """The recording could not be opened: wait for the arm to stand still first."""
        self._blocked = True
        self._pre.clear()
        self.reset()

    def recording(self, t: float, speed: float, s: SegmentationSettings,
                  auto_started: bool = True) -> str | None:
        """A recording is open and this sample was written: does it end here?

        Returns
        -------
        None, FINISH or DISCARD
            DISCARD for an auto-started recording whose motion was shorter than
            ``min_duration`` (see :attr:`motion_duration`).
        """
        if speed > s.speed_threshold:
            self.last_motion = t
            return None
        if self.last_motion is None or t - self.last_motion < s.still_time:
            return None
        return DISCARD if auto_started and self.motion_duration < s.min_duration else FINISH

    @property
    def motion_duration(self) -> float:
        """s from the first to the last moving sample of the current demonstration."""
        if self.last_motion is None:
            return 0.0
        return self.last_motion - (self.motion_start if self.motion_start is not None
                                   else self.last_motion)

    def reset(self) -> None:
        """A recording ended (saved, discarded, failed): forget its motion times."""
        self.motion_start = self.last_motion = None
