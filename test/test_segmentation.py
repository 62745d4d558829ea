"""Auto-segmentation by joint speed (data/segmentation.py), without a graph.

The recorder's graph test (test_recorder.py::test_auto_segmentation) checks the node
does what the segmenter answers; here the answers themselves are checked sample by sample.
"""
from __future__ import annotations

import numpy as np
import pytest

from gmmkvs_ros.data.segmentation import DISCARD, FINISH, MotionSegmenter, SegmentationSettings

S = SegmentationSettings(speed_threshold=0.05, still_time=0.6, min_duration=1.0, pre_roll=0.2)
RATE = 100.0


def _stream(seg: MotionSegmenter, speeds: list[float], s: SegmentationSettings = S,
            auto_started: bool = True, fail_open_at: set[int] | None = None):
    """Feed samples i = 0.. at 100 Hz; (events, written sample indices)."""
    events, written, recording = [], [], False
    for i, v in enumerate(speeds):
        t = i / RATE
        if not recording:
            pre = seg.waiting(i, t, v, s)
            if pre is None:
                continue
            if fail_open_at and i in fail_open_at:
                seg.open_failed()
                events.append(("open_failed", i))
                continue
            recording = True
            events.append(("start", i))
            written += pre
            continue
        written.append(i)
        verdict = seg.recording(t, v, s, auto_started)
        if verdict is not None:
            events.append((verdict, i, round(seg.motion_duration, 6)))
            seg.reset()
            recording = False
    return events, written


def test_a_motion_is_one_demonstration_with_its_pre_roll():
    speeds = [0.0] * 100 + [0.5] * 200 + [0.0] * 100
    events, written = _stream(MotionSegmenter(), speeds)
    assert events[0] == ("start", 100)
    # ends still_time after the last moving sample (299): at 299 + 60 (+1 for rounding)
    verdict, end, motion = events[1]
    assert verdict == FINISH and end in (359, 360) and motion == 1.99
    assert written == list(range(80, end + 1))  # 0.2 s pre-roll, then every sample


def test_a_blip_is_discarded_but_a_manual_recording_is_kept():
    speeds = [0.0] * 50 + [0.5] * 30 + [0.0] * 100
    assert _stream(MotionSegmenter(), speeds)[0][1][0] == DISCARD
    assert _stream(MotionSegmenter(), speeds, auto_started=False)[0][1][0] == FINISH


def test_threshold_is_strict_and_short_pauses_do_not_split():
    at = S.speed_threshold
    assert _stream(MotionSegmenter(), [at] * 300)[0] == []  # exactly the threshold: still
    speeds = [0.0] * 10 + [0.5] * 100 + [0.0] * 50 + [0.5] * 100 + [0.0] * 70
    events, _ = _stream(MotionSegmenter(), speeds)
    assert [e[0] for e in events] == ["start", FINISH]  # 0.5 s pause < still_time 0.6 s


def test_failed_open_waits_for_the_arm_to_stand_still():
    speeds = [0.0] * 10 + [0.5] * 150 + [0.0] * 10 + [0.5] * 150 + [0.0] * 70
    events, _ = _stream(MotionSegmenter(), speeds, fail_open_at={10})
    assert events[0] == ("open_failed", 10)
    assert events[1] == ("start", 170)  # not at 11..159: the same motion is not retried


def test_speed_prefers_reported_velocity_then_differences_finite_samples():
    seg = MotionSegmenter()
    q0 = np.zeros(6)
    assert seg.speed(q0, None, 0.0) == 0.0  # no previous sample
    assert seg.speed(q0 + 0.01, None, 0.1) == pytest.approx(0.1)
    v = np.array([0.0, -0.3, 0.1, 0.0, 0.0, 0.0])
    assert seg.speed(q0, v, 0.2) == pytest.approx(0.3)
    bad = q0.copy()
    bad[2] = np.nan
    assert seg.speed(bad, None, 0.3) == 0.0  # non-finite: no speed, not the new reference
    assert seg.speed(q0 + 0.02, None, 0.4) == pytest.approx(0.1)  # against the sample at 0.2
    v[0] = np.inf
    assert seg.speed(q0 + 0.04, v, 0.6) == pytest.approx(0.1)  # non-finite velocity: differences
