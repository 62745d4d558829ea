"""Helpers shared by the offline subcommands (argument types, progress).

Plots live in :mod:`gmmkvs_ros.app.plots`.

Not a subcommand: the CLI skips modules whose name starts with ``_``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gmmkvs_ros.learning.params import TRAINING_CONSTRAINTS, TRAJECTORY_MODEL_CONSTRAINTS, cli_type


def model_arg(name: str) -> Callable[[str], Any]:
    """argparse ``type=`` of TrajectoryModel's hyperparameter ``name``.

    Parsed and checked against :data:`~gmmkvs_ros.learning.params.TRAJECTORY_MODEL_CONSTRAINTS`,
    the table the estimator and the learner node use: same bounds, same error text.
    """
    return cli_type(TRAJECTORY_MODEL_CONSTRAINTS, name, argparse.ArgumentTypeError)


def _training_arg(name: str) -> Callable[[str], Any]:
    """argparse ``type=`` of preprocessing option ``name`` (TRAINING_CONSTRAINTS, as the learner)."""
    return cli_type(TRAINING_CONSTRAINTS, name, argparse.ArgumentTypeError)


#: ``--k``: kvs, elbow, bic or a number of components.
k_choice = model_arg("n_components")
#: ``--theta``: auto or a finite number > 0.
theta_value = model_arg("theta")


def positive_float(name: str, allow_zero: bool = False) -> Callable[[str], float]:
    def parse(value: str) -> float:
        try:
            v = float(value)
        except ValueError:
            v = float("nan")
        if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
            bound = ">= 0" if allow_zero else "> 0"
            raise argparse.ArgumentTypeError(f"{name} must be a finite number {bound}, got {value!r}")
        return v
    return parse


def float_list(value: str, n: int, name: str) -> np.ndarray:
    """Parse ``"a,b,c"`` into n finite floats; ValueError names the option."""
    parts = [p for p in value.replace(" ", ",").split(",") if p != ""]
    if len(parts) != n:
        raise ValueError(f"{name} needs {n} comma-separated numbers, got {len(parts)}: {value!r}")
    try:
        out = np.array([float(p) for p in parts])
    except ValueError:
        raise ValueError(f"{name} must be {n} numbers separated by commas, got {value!r}") from None
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite numbers (no nan/inf), got {value!r}")
    return out


class Progress:
    """Timestamped progress lines on stderr (stdout stays for results)."""

    def __init__(self, quiet: bool = False) -> None:
        self.quiet = quiet
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        if not self.quiet:
            print(f"[{time.perf_counter() - self.t0:6.1f} s] {msg}", file=sys.stderr, flush=True)


def fail(cmd: str, msg: str, code: int = 1) -> int:
    print(f"gmmkvs {cmd}: {msg}", file=sys.stderr)
    return code


def check_output_path(path: Path) -> str | None:
    """Why ``path`` cannot be written (None if it can): its folder must exist."""
    parent = path.expanduser().resolve().parent
    if path.is_dir():
        return f"{path} is a directory; give a file name"
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        return f"cannot write {path}: {probe} is a file, not a folder"
    if not parent.is_dir():
        return f"cannot write {path}: folder {parent} does not exist; create it first"
    if not os.access(parent, os.W_OK):
        return f"cannot write {path}: folder {parent} is not writable"
    return None


def demo_settings(args: Any) -> dict[str, Any]:
    """The reading and preprocessing options as :class:`~gmmkvs_ros.app.training.TrainingConfig`
    fields (``--rate 0`` / ``--smoothing 0``: None, i.e. keep the samples / no smoothing)."""
    return {"topic": args.topic, "use_header_stamp": not args.receive_time,
            "motion_threshold": args.motion_threshold,
            "rate": args.rate if args.rate > 0 else None,
            "smoothing_window": args.smoothing if args.smoothing > 0 else None}


def add_demo_options(parser: argparse.ArgumentParser) -> None:
    """Reading and preprocessing options (same defaults as the learner node)."""
    g = parser.add_argument_group("reading and preprocessing")
    g.add_argument("--topic", default="/joint_states", help="JointState topic (default /joint_states)")
    g.add_argument("--receive-time", action="store_true",
                   help="time samples by receive time instead of header.stamp")
    g.add_argument("--motion-threshold", type=_training_arg("motion_threshold"), default=0.01,
                   help="rad; idle start/end closer than this to the end poses is trimmed (default 0.01)")
    g.add_argument("--rate", type=_training_arg("resample_rate"), default=100.0,
                   help="resample to this rate in Hz, 0 keeps the samples (default 100)")
    g.add_argument("--smoothing", type=_training_arg("smoothing_window"), default=0.0,
                   help="Savitzky-Golay smoothing window in s, 0 for none (default 0)")
