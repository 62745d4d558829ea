"""Preprocessing of demonstrations: non-finite repair, idle trimming, resampling, smoothing.

:func:`preprocess` is what every training applies to a demonstration read by
:mod:`gmmkvs_ros.data.demos` (:func:`~gmmkvs_ros.data.demos.load_training_set`).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from gmmkvs_ros.data.demonstration import DemoError, Demonstration

__all__ = ["preprocess", "repair_nonfinite"]


def _moving_average(q: np.ndarray, w: int) -> np.ndarray:
    if w <= 1 or q.shape[0] < w:
        return q
    kernel = np.ones(w) / w
    pad = w // 2
    qp = np.pad(q, ((pad, w - 1 - pad), (0, 0)), mode="edge")
    return np.column_stack([np.convolve(qp[:, j], kernel, mode="valid") for j in range(q.shape[1])])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in a 1-D boolean array."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.nonzero(edges == 1)[0].tolist(), (np.nonzero(edges == -1)[0] - 1).tolist()))


def _mark_runs(t: np.ndarray, bad: np.ndarray, keep: np.ndarray, report: dict[str, Any],
               max_bad_gap: float, source: str) -> None:
    """Clear ``keep`` for bad runs at either end; refuse inner runs longer than max_bad_gap."""
    runs = _runs(bad)
    report["runs"] = len(runs)
    for i0, i1 in runs:
        if i0 == 0 or i1 == t.shape[0] - 1:
            keep[i0:i1 + 1] = False
            continue
        gap = float(t[i1 + 1] - t[i0 - 1])
        report["longest_gap_s"] = max(report["longest_gap_s"], gap)
        if gap > max_bad_gap:
            raise DemoError(
                f"{source}: {i1 - i0 + 1} consecutive joint states from {t[i0] - t[0]:.3f} s hold "
                f"NaN or inf positions, a gap of {gap:.3f} s (max_bad_gap {max_bad_gap:g} s): "
                "too long to interpolate; record the demonstration again")


def repair_nonfinite(
    times: np.ndarray,
    positions: np.ndarray,
    *,
    max_bad_fraction: float = 0.05,
    max_bad_gap: float = 0.1,
    source: str = "demonstration",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Repair isolated NaN/inf joint positions, or refuse when too much is bad.

    A sample is *bad* when any of its joint positions is not finite. Bad samples at the
    start or the end are dropped (nothing to interpolate from on one side); inside the
    demonstration the non-finite entries are replaced by linear interpolation, joint by
    joint, between the finite samples around each run of bad samples.

    Parameters
    ----------
    times : ndarray, shape (n,)
        Seconds, strictly increasing.
    positions : ndarray, shape (n, d)
        Joint positions, rad.
    max_bad_fraction : float, default 0.05
        Refuse when more than this fraction of the samples is bad.
    max_bad_gap : float, default 0.1
        s. Refuse when a run of bad samples inside the demonstration leaves a gap longer
        than this between its finite neighbours: interpolation would invent the motion.
        At 100-200 Hz this allows runs of about 10-20 samples; 0.1 s of a hand-guided
        motion is close to a straight line in joint space.
    source : str
        Named in the error and the report.

    Returns
    -------
    (keep, times, positions, report)
        ``keep`` (n,) bool, the samples kept; ``times`` (m,) and ``positions`` (m, d) of
        the kept samples with bad entries repaired; the report (counts, runs, longest gap).

    Raises
    ------
    DemoError
        Too large a fraction of bad samples, a gap longer than ``max_bad_gap``, or no
        finite sample at all.
    """
    t = np.asarray(times, dtype=float)
    q = np.array(positions, dtype=float)
    bad = ~np.isfinite(q).all(axis=1)
    n_bad = int(bad.sum())
    report: dict[str, Any] = {"samples": n_bad, "repaired": 0, "dropped": 0, "runs": 0,
                              "longest_gap_s": 0.0, "max_bad_fraction": max_bad_fraction,
                              "max_bad_gap_s": max_bad_gap}
    keep = np.ones(t.shape[0], dtype=bool)
    if n_bad == 0:
        return keep, t, q, report
    if n_bad == t.shape[0]:
        raise DemoError(f"{source}: every joint state holds NaN or inf positions: the encoder "
                        "stream is broken; record the demonstration again")
    if n_bad > max_bad_fraction * t.shape[0]:
        raise DemoError(
            f"{source}: {n_bad} of {t.shape[0]} joint states ({100 * n_bad / t.shape[0]:.1f} %) "
            f"hold NaN or inf positions, more than max_bad_fraction {100 * max_bad_fraction:g} %: "
            "too much is broken to repair; record the demonstration again")
    _mark_runs(t, bad, keep, report, max_bad_gap, source)
    for j in range(q.shape[1]):
        col = q[:, j]
        fin = np.isfinite(col)
        inner = ~fin & keep
        if inner.any():
            col[inner] = np.interp(t[inner], t[fin], col[fin])
    report["dropped"] = int((~keep).sum())
    report["repaired"] = n_bad - report["dropped"]
    return keep, t[keep], q[keep], report


def preprocess(
    demo: Demonstration,
    *,
    motion_threshold: float = 0.01,
    trim: bool = True,
    rate: float | None = 100.0,
    smoothing_window: float | None = None,
    smoothing_order: int = 3,
    min_duration: float = 0.2,
    max_bad_fraction: float = 0.05,
    max_bad_gap: float = 0.1,
) -> tuple[Demonstration, dict[str, Any]]:
    """Repair isolated non-finite samples, trim idle start/end, resample, optionally smooth.

    Steps (each reported):

    0. **Non-finite samples** (read with ``keep_nonfinite=True``): repaired or refused by
       :func:`repair_nonfinite` with ``max_bad_fraction`` and ``max_bad_gap``;
       the report's ``"nonfinite"`` entry says how many were repaired and dropped.
    1. **Trim** (``trim=True``): the motion starts at the first sample whose largest
       joint displacement from the starting pose exceeds ``motion_threshold`` rad,
       and ends at the last sample farther than that from the final pose.  The
       decision uses a 50 ms moving average so single encoder spikes do not count.
       Idle samples are dropped because a state-based model would learn "do not
       move" at the start pose.
    2. **Resample** (``rate`` Hz, None to keep the samples): linear interpolation on a
       uniform grid from the first kept sample; velocities likewise.
    3. **Smooth** (``smoothing_window`` seconds, None for none): Savitzky-Golay filter
       of order ``smoothing_order`` over positions (velocities are recomputed from the
       smoothed positions when present).

    Parameters
    ----------
    demo : Demonstration
    motion_threshold : float, default 0.01
        rad. About 5 mm at the tool for the AUBO-C5's reach; above tremor and noise.
    trim : bool, default True
    rate : float or None, default 100.0
    smoothing_window : float or None, default None
    smoothing_order : int, default 3
    min_duration : float, default 0.2
        Seconds of motion needed after trimming.
    max_bad_fraction : float, default 0.05
        Largest fraction of samples with NaN/inf positions that is repaired; more refuses
        the demonstration.
    max_bad_gap : float, default 0.1
        s; the longest gap a run of bad samples may leave inside the demonstration.

    Returns
    -------
    (Demonstration, dict)
        The processed demonstration (times from 0) and the report of what was done.

    Raises
    ------
    DemoError
        The arm never moves more than ``motion_threshold`` (standing still), the motion
        is shorter than ``min_duration``, too much is non-finite (see
        :func:`repair_nonfinite`), or a parameter is out of range.
    """
    src = demo.source or "demonstration"
    _check_arguments(motion_threshold, rate, smoothing_window, max_bad_fraction, max_bad_gap)
    report: dict[str, Any] = {"source": demo.source, "input_samples": demo.n_samples,
                              "input_duration_s": demo.duration, "input_rate_hz": demo.rate}
    keep, t, q, report["nonfinite"] = repair_nonfinite(
        demo.times, demo.positions, max_bad_fraction=max_bad_fraction, max_bad_gap=max_bad_gap,
        source=src)
    demo = _with_repaired(demo, keep, t, q, report["nonfinite"]["repaired"])
    t, q, v, report["trim"] = _trimmed(demo, trim, motion_threshold, min_duration, src)
    t, q, v = _resampled_and_smoothed(t, q, v, rate, smoothing_window, smoothing_order, src,
                                      report)
    report["output_duration_s"] = float(t[-1])
    stats = dict(demo.stats)
    stats["preprocess"] = report
    out = replace(demo, times=t, positions=q, velocities=v, stats=stats, stamps_ns=None)
    return out, report


def _with_repaired(demo: Demonstration, keep: np.ndarray, t: np.ndarray, q: np.ndarray,
                   repaired: int) -> Demonstration:
    """``demo`` with the samples of repair_nonfinite (``keep``, repaired ``t``, ``q``)."""
    if not keep.all():  # bad samples dropped at an end: the demonstration starts later
        v = None if demo.velocities is None else demo.velocities[keep]
        return replace(demo, times=t - t[0], positions=q, velocities=v,
                       stamps_ns=None if demo.stamps_ns is None else demo.stamps_ns[keep])
    return replace(demo, positions=q) if repaired else demo


def _trimmed(demo: Demonstration, trim: bool, motion_threshold: float, min_duration: float,
             src: str):
    """times from 0, positions, velocities of the motion, and the trim report."""
    t, q, v = demo.times, demo.positions, demo.velocities
    i0, i1 = _motion_bounds(demo, q, motion_threshold, src) if trim else (0, demo.n_samples - 1)
    report = {
        "enabled": trim,
        "motion_threshold_rad": motion_threshold,
        "removed_start_s": float(t[i0] - t[0]),
        "removed_end_s": float(t[-1] - t[i1]),
        "removed_samples": int(i0 + (demo.n_samples - 1 - i1)),
    }
    if t[i1] - t[i0] < min_duration:
        raise DemoError(
            f"{src}: only {t[i1] - t[i0]:.3f} s of motion after trimming (at least "
            f"{min_duration} s needed): the demonstration is too short"
        )
    return (t[i0:i1 + 1] - t[i0], q[i0:i1 + 1], v[i0:i1 + 1] if v is not None else None,
            report)


def _resampled_and_smoothed(t, q, v, rate: float | None, smoothing_window: float | None,
                            order: int, src: str, report: dict[str, Any]):
    """Steps 2 and 3 of :func:`preprocess` (each optional); reported in ``report``."""
    if rate is not None:
        t, q, v = _resample(t, q, v, rate)
    report["resample"] = {"rate_hz": rate, "samples": int(t.size)}
    report["smoothing"] = None
    if smoothing_window is not None:
        q, v, report["smoothing"] = _smooth(t, q, v, smoothing_window, order, src)
    report["output_samples"] = int(t.size)
    return t, q, v


def _check_arguments(motion_threshold: float, rate: float | None, smoothing_window: float | None,
                     max_bad_fraction: float, max_bad_gap: float) -> None:
    if not (motion_threshold > 0 and math.isfinite(motion_threshold)):
        raise DemoError(f"motion_threshold must be a positive number of rad, got {motion_threshold}")
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise DemoError(f"rate must be a positive number of Hz or None, got {rate}")
    if smoothing_window is not None and not smoothing_window > 0:
        raise DemoError(f"smoothing_window must be positive seconds or None, got {smoothing_window}")
    if not 0.0 <= max_bad_fraction <= 1.0:
        raise DemoError(f"max_bad_fraction must be in [0, 1], got {max_bad_fraction}")
    if not (max_bad_gap >= 0 and math.isfinite(max_bad_gap)):
        raise DemoError(f"max_bad_gap must be a finite number of seconds >= 0, got {max_bad_gap}")


def _motion_bounds(demo: Demonstration, q: np.ndarray, motion_threshold: float,
                   src: str) -> tuple[int, int]:
    """First and last sample index of the motion (one idle sample kept on each side)."""
    w = max(1, int(round(0.05 * demo.rate))) if demo.n_samples > 1 else 1
    qs = _moving_average(q, w)
    d_start = np.abs(qs - qs[0]).max(axis=1)
    d_end = np.abs(qs - qs[-1]).max(axis=1)
    moving_start = np.nonzero(d_start > motion_threshold)[0]
    moving_end = np.nonzero(d_end > motion_threshold)[0]
    if moving_start.size == 0 or moving_end.size == 0:
        raise DemoError(
            f"{src}: the arm never moves more than {motion_threshold} rad from its start "
            "(standing still): nothing to learn; record a demonstration that moves, or "
            "lower motion_threshold"
        )
    return max(0, int(moving_start[0]) - 1), min(demo.n_samples - 1, int(moving_end[-1]) + 1)


def _resample(t: np.ndarray, q: np.ndarray, v: np.ndarray | None, rate: float):
    """Linear interpolation of q (and v) on the grid 0, 1/rate, ... <= t[-1]."""
    n = int(math.floor(t[-1] * rate + 1e-9)) + 1
    tg = np.arange(n) / rate
    q = np.column_stack([np.interp(tg, t, q[:, j]) for j in range(q.shape[1])])
    if v is not None:
        v = np.column_stack([np.interp(tg, t, v[:, j]) for j in range(v.shape[1])])
    return tg, q, v


def _smooth(t: np.ndarray, q: np.ndarray, v: np.ndarray | None, smoothing_window: float,
            order: int, src: str):
    """Savitzky-Golay smoothing of q; v recomputed from the smoothed q when present."""
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(t)))
    win = max(order + 2, int(round(smoothing_window / dt)) | 1)
    if win > t.size:
        raise DemoError(
            f"{src}: smoothing window {smoothing_window} s is longer than the motion; "
            "use a shorter window"
        )
    q = savgol_filter(q, win, order, axis=0, mode="interp")
    if v is not None:
        v = savgol_filter(q, win, order, deriv=1, delta=dt, axis=0, mode="interp")
    return q, v, {"method": "savgol", "window_samples": win, "order": order}
