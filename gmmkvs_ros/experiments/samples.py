"""Synthesis of the sample demonstrations in ``msg_samples/`` (seeded, byte-for-byte reproducible).

The samples stand in for the paper's arm experiment (section 4.2): a person drags the
AUBO-C5 by its end effector, carrying an object from one of nine start poses to a
single place pose.  They are SYNTHESIZED, not recorded.  How each one is built:

1. **Cartesian design** (flange position, base frame): start -> via 1 (lifted above the
   start) -> an arc point (the load swings around the base) -> via 2 (hovering above
   the place pose) -> place.  The via points, lift and hover heights vary from
   demonstration to demonstration (seeded).
2. **Path and timing**: a chord-length cubic spline through the five points, traversed
   by arc length with a minimum-jerk profile, so the tool speed is bell shaped and zero
   at both ends; a pause (0.6-1.0 s) before and (0.5-0.9 s) after the motion.
3. **Orientation**: the tool points down (object held level); it tilts by up to about
   1.5 degrees during the move and returns.
4. **Hand tremor**: about 1 mm at 6-10 Hz (two sinusoids per axis, slowly modulated),
   during the pauses too.
5. **Joint path**: Pinocchio IK (:class:`gmmkvs_ros.robot.kinematics.ArmKinematics`) at
   every 200 Hz sample, warm-started along the path; every pose is checked to stay
   0.5 rad inside the joint limits and away from singularities.
6. **Driver stream**: 200 Hz ``sensor_msgs/msg/JointState`` stamps with 20 us jitter,
   encoder quantisation (2^20 steps per turn) and noise, velocities as the driver
   estimates them, receive times 0.3-1 ms after the stamps, all from fixed epochs (no
   wall clock anywhere), written with :func:`gmmkvs_ros.data.demos.write_demonstration`.

The same seed and library versions give identical bytes (``gmmkvs make-samples``).
"""
from __future__ import annotations

import hashlib
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gmmkvs_ros.data.demos import write_demonstration
from gmmkvs_ros.data.arm import JOINT_NAMES
from gmmkvs_ros.data.demonstration import Demonstration
from gmmkvs_ros.data.msg_yaml import joint_state_yaml, joint_trajectory_yaml
from gmmkvs_ros.robot.kinematics import ArmKinematics
from gmmkvs_ros.errors import ExperimentsError

__all__ = [
    "DEFAULT_SEED",
    "N_DEMOS",
    "PLACE_POSITION",
    "READY_Q",
    "SAMPLE_RATE",
    "SampleDesign",
    "SampleError",
    "design_demonstrations",
    "make_samples",
    "synthesize_demonstration",
]

DEFAULT_SEED = 20250214
N_DEMOS = 9
SAMPLE_RATE = 200.0
#: A ready pose, tool (flange) pointing down, elbow up: the IK warm start.
READY_Q = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
#: Where every demonstration ends (flange position, m, base frame).
PLACE_POSITION = np.array([0.10, 0.50, 0.22])
#: Start of the first demonstration's stamps: 2025-02-14T09:30:00Z.
EPOCH_NS = 1_739_525_400_000_000_000
#: Seconds between the first stamps of consecutive demonstrations.
DEMO_SPACING_S = 95
LIMIT_MARGIN = 0.5
MIN_MANIPULABILITY = 0.03
ENCODER_STEP = 2 * math.pi / 2**20
_STATE_COMMENT = (
    "sensor_msgs/msg/JointState: the AUBO-C5 at the start pose of demo_01.\n"
    "ros2 topic pub --once /joint_states sensor_msgs/msg/JointState \"$(cat joint_state.yaml)\"")
_TRAJECTORY_COMMENT = (
    "trajectory_msgs/msg/JointTrajectory: demo_01's path, 10 waypoints a second,\n"
    "last velocity zero, header stamp zero (= start now). The controller reaches the\n"
    "first point in its time_from_start (3 s) from wherever the arm is, WITHOUT checking\n"
    "velocity limits: on a real arm, move it to demo_01's start first (joint_state.yaml).\n"
    "ros2 topic pub --once /joint_trajectory_controller/joint_trajectory \\\n"
    "  trajectory_msgs/msg/JointTrajectory \"$(cat joint_trajectory.yaml)\"")


class SampleError(ExperimentsError, ValueError):
    """The sample design cannot be realised (IK failure, limit, singularity)."""


@dataclass(frozen=True)
class SampleDesign:
    """Cartesian design of one sample demonstration.

    Attributes
    ----------
    index : int
        1-based number (demo_01 ...).
    waypoints : ndarray, shape (5, 3)
        start, via 1, arc point, via 2, place (flange positions, m).
    move_duration, pause_start, pause_end : float
        Seconds.
    tilt_axis : ndarray, shape (3,)
        Horizontal unit axis of the small orientation wobble.
    tilt_max : float
        rad.
    tremor_freqs, tremor_amps, tremor_phases : ndarray, shape (3, 2)
        Per axis, two sinusoids (Hz, m, rad).
    """

    index: int
    waypoints: np.ndarray
    move_duration: float
    pause_start: float
    pause_end: float
    tilt_axis: np.ndarray
    tilt_max: float
    tremor_freqs: np.ndarray
    tremor_amps: np.ndarray
    tremor_phases: np.ndarray
    seed: int


def design_demonstrations(seed: int = DEFAULT_SEED, n: int = N_DEMOS) -> list[SampleDesign]:
    """Seeded designs of ``n`` carrying demonstrations from spread starts to one place.

    Starts lie on a 3 x 3 grid (bearing -40..0 deg, reach 0.45..0.60 m) with jitter.

    Parameters
    ----------
    seed : int
    n : int, 1..9

    Returns
    -------
    list of SampleDesign
    """
    if not 1 <= n <= 9:
        raise SampleError(f"n must be between 1 and 9 demonstrations, got {n}")
    children = np.random.SeedSequence(seed).spawn(n)
    designs = []
    for i in range(n):
        rng = np.random.default_rng(children[i])
        row, col = divmod(i, 3)
        bearing = math.radians(-40.0 + 20.0 * col + rng.uniform(-4, 4))
        reach = 0.45 + 0.075 * row + rng.uniform(-0.02, 0.02)
        z0 = rng.uniform(0.16, 0.28)
        start = np.array([reach * math.cos(bearing), reach * math.sin(bearing), z0])
        place = PLACE_POSITION
        lift = rng.uniform(0.12, 0.18)
        hover = rng.uniform(0.10, 0.15)
        to_place = (place - start)[:2] / np.linalg.norm((place - start)[:2])
        via1 = start + np.r_[to_place * rng.uniform(0.02, 0.06), lift] + np.r_[rng.normal(0, 0.01, 2), 0]
        via2 = place + np.r_[-to_place * rng.uniform(0.02, 0.06), hover] + np.r_[rng.normal(0, 0.01, 2), 0]
        # people swing the load around the arm's base, not across it: an arc point halfway
        b1, b2 = math.atan2(via1[1], via1[0]), math.atan2(via2[1], via2[0])
        r_mid = 0.5 * (np.hypot(*via1[:2]) + np.hypot(*via2[:2])) + rng.uniform(0.0, 0.04)
        b_mid = 0.5 * (b1 + b2) + rng.normal(0, 0.03)
        mid = np.array([r_mid * math.cos(b_mid), r_mid * math.sin(b_mid),
                        0.5 * (via1[2] + via2[2]) + rng.uniform(0.0, 0.04)])
        wps = np.vstack([start, via1, mid, via2, place])
        length = float(np.linalg.norm(np.diff(wps, axis=0), axis=1).sum())
        # peak tool speed of a min-jerk move is 1.875 L / T; people carry at ~0.3-0.45 m/s
        v_peak = rng.uniform(0.30, 0.45)
        axis = rng.normal(size=2)
        axis /= np.linalg.norm(axis)
        designs.append(SampleDesign(
            index=i + 1,
            waypoints=wps,
            move_duration=float(1.875 * length / v_peak),
            pause_start=float(rng.uniform(0.6, 1.0)),
            pause_end=float(rng.uniform(0.5, 0.9)),
            tilt_axis=np.r_[axis, 0.0],
            tilt_max=float(math.radians(rng.uniform(0.8, 1.5))),
            tremor_freqs=rng.uniform(6.0, 10.0, (3, 2)),
            tremor_amps=rng.uniform(0.25e-3, 0.40e-3, (3, 2)),
            tremor_phases=rng.uniform(0, 2 * math.pi, (3, 2)),
            seed=int(children[i].generate_state(1)[0]),
        ))
    return designs


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _cartesian(design: SampleDesign, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flange positions (n, 3) with tremor, and path phase s in [0, 1] (n,)."""
    from scipy.interpolate import CubicSpline

    wp = design.waypoints
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
    spline = CubicSpline(chord / chord[-1], wp, bc_type="natural")
    u = np.linspace(0.0, 1.0, 4001)
    dense = spline(u)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    s = _min_jerk((t - design.pause_start) / design.move_duration)
    p = spline(np.interp(s * arc[-1], arc, u))
    envelope = 1.0 + 0.3 * np.sin(2 * math.pi * 0.4 * t + design.tremor_phases[0, 0])
    tremor = np.zeros_like(p)
    for ax in range(3):
        for k in range(2):
            tremor[:, ax] += design.tremor_amps[ax, k] * np.sin(
                2 * math.pi * design.tremor_freqs[ax, k] * t + design.tremor_phases[ax, k])
    return p + tremor * envelope[:, None], s


def _solve_joints(design: SampleDesign, kin: ArmKinematics, pos: np.ndarray, s: np.ndarray,
                  t: np.ndarray) -> tuple[np.ndarray, float]:
    """Joint path (n, 6) placing the flange at ``pos`` (n, 3) pointing down with the design's
    tilt at phase ``s`` (n,), IK warm-started sample to sample; and the largest residual."""
    R_down = kin.fk(READY_Q)[:3, :3]
    q = np.empty((len(pos), 6))
    seed_q = READY_Q.copy()
    worst_res = 0.0
    for i in range(len(pos)):
        T = np.eye(4)
        T[:3, :3] = _rotation(design.tilt_axis, design.tilt_max * math.sin(math.pi * s[i])) @ R_down
        T[:3, 3] = pos[i]
        res = kin.ik(T, seed_q, max_iterations=200 if i == 0 else 50)
        if not res.success:
            raise SampleError(
                f"demo_{design.index:02d}: IK failed at t={t[i]:.3f} s (residual {res.residual:.2e}); "
                "change the seed or the design"
            )
        worst_res = max(worst_res, res.residual)
        q[i] = res.q
        seed_q = res.q
    return q, worst_res


def _check_joint_path(design: SampleDesign, kin: ArmKinematics, q: np.ndarray) -> tuple[float, float]:
    """Smallest distance to a joint limit (rad) and manipulability of a joint path (n, 6);
    SampleError if it jumps, comes near a limit or near a singularity."""
    step = np.abs(np.diff(q, axis=0)).max()
    if step > 0.02:
        raise SampleError(f"demo_{design.index:02d}: IK jumped {step:.3f} rad between samples")
    lim_gap = float(min((q - kin.lower).min(), (kin.upper - q).min()))
    if lim_gap < LIMIT_MARGIN:
        raise SampleError(f"demo_{design.index:02d}: comes {lim_gap:.3f} rad from a joint limit")
    manip = min(kin.manipulability(q[i]) for i in range(0, len(q), 10))
    if manip < MIN_MANIPULABILITY:
        raise SampleError(f"demo_{design.index:02d}: manipulability {manip:.4f} (near a singularity)")
    return lim_gap, manip


def synthesize_demonstration(
    design: SampleDesign,
    kin: ArmKinematics | None = None,
    *,
    rate: float = SAMPLE_RATE,
) -> tuple[Demonstration, np.ndarray, dict[str, Any]]:
    """Joint-space demonstration of one design as the driver would stream it.

    Parameters
    ----------
    design : SampleDesign
    kin : ArmKinematics, optional
    rate : float, default 200

    Returns
    -------
    demo : Demonstration
        ``stamps_ns`` (n,) header stamps, ``positions``/``velocities`` (n, 6).
    log_times_ns : ndarray of int64, shape (n,)
        Receive times (stamp + latency) to store as the bag's message times.
    info : dict
        Checks: max IK residual, min manipulability, min distance to limits, ...

    Raises
    ------
    SampleError
        IK failed, a pose is too close to a limit or a singularity.
    """
    kin = kin or ArmKinematics()
    rng = np.random.default_rng(design.seed)
    total = design.pause_start + design.move_duration + design.pause_end
    n = int(round(total * rate)) + 1
    period_ns = int(round(1e9 / rate))
    t0 = EPOCH_NS + (design.index - 1) * DEMO_SPACING_S * 1_000_000_000
    jitter = np.round(rng.normal(0.0, 20e3, n)).astype(np.int64)
    jitter[0] = 0
    stamps = t0 + np.arange(n, dtype=np.int64) * period_ns + jitter
    t = (stamps - stamps[0]) / 1e9
    pos, s = _cartesian(design, t)
    q, worst_res = _solve_joints(design, kin, pos, s, t)
    lim_gap, manip = _check_joint_path(design, kin, q)
    # driver stream: encoder quantisation + noise; velocity as a finite difference of the
    # clean path (the driver differentiates its encoder) plus noise
    q_meas = np.round((q + rng.normal(0.0, 1.5e-5, q.shape)) / ENCODER_STEP) * ENCODER_STEP
    v = np.gradient(q, t, axis=0) + rng.normal(0.0, 2e-3, q.shape)
    latency = np.round((0.3e-3 + rng.exponential(0.25e-3, n).clip(0, 0.7e-3)) * 1e9).astype(np.int64)
    demo = Demonstration(
        times=t,
        joint_names=JOINT_NAMES,
        positions=q_meas,
        velocities=np.round(v, 6),
        source=None,
        stats={"synthesized": True, "design": design.index},
        stamps_ns=stamps,
    )
    speed = np.linalg.norm(np.gradient(pos, t, axis=0), axis=1)
    info = {
        "samples": n,
        "duration_s": round(float(t[-1]), 3),
        "path_length_m": round(float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()), 3),
        "peak_tool_speed_mps": round(float(speed.max()), 3),
        "max_ik_residual": float(worst_res),
        "min_limit_gap_rad": round(lim_gap, 3),
        "min_manipulability": round(float(manip), 4),
        "start_q": [round(float(x), 4) for x in q[0]],
        "end_q": [round(float(x), 4) for x in q[-1]],
    }
    return demo, stamps + latency, info


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def make_samples(
    out_dir: str | os.PathLike[str],
    *,
    seed: int = DEFAULT_SEED,
    n: int = N_DEMOS,
    overwrite: bool = False,
    progress: Any = None,
) -> dict[str, Any]:
    """Generate the sample demonstrations and message YAMLs into ``out_dir``.

    Writes ``out_dir/demos/demo_01 .. demo_0n`` (rosbag2 MCAP bags) and
    ``out_dir/joint_state.yaml``, ``out_dir/joint_trajectory.yaml``.  Everything is
    built in a temporary folder next to ``out_dir`` and moved into place at the end,
    so an interrupted run leaves the old samples intact.

    Parameters
    ----------
    out_dir : str or Path
    seed : int
    n : int
    overwrite : bool, default False
        Replace existing ``demos/`` and YAML files.
    progress : callable(str), optional
        Called with a line per finished demonstration.

    Returns
    -------
    dict
        Per-demonstration checks and the SHA-256 of every file written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    targets = [out / "demos", out / "joint_state.yaml", out / "joint_trajectory.yaml"]
    existing = [p for p in targets if p.exists()]
    if existing and not overwrite:
        raise SampleError(
            f"{', '.join(map(str, existing))} exist already; pass overwrite=True "
            "(gmmkvs make-samples --force) to regenerate them"
        )
    kin = ArmKinematics()
    designs = design_demonstrations(seed, n)
    tmp = Path(tempfile.mkdtemp(prefix=".make-samples-", dir=out))
    report: dict[str, Any] = {"seed": seed, "demos": [], "files": {}}
    try:
        first = None
        for d in designs:
            demo, log_ns, info = synthesize_demonstration(d, kin)
            name = f"demo_{d.index:02d}"
            write_demonstration(demo, tmp / "demos" / name, log_times_ns=log_ns, fsync=False)
            info["bag"] = f"demos/{name}"
            report["demos"].append(info)
            if first is None:
                first = demo
            if progress:
                progress(f"{name}: {info['samples']} joint states, {info['duration_s']} s, "
                         f"peak {info['peak_tool_speed_mps']} m/s")
        assert first is not None
        (tmp / "joint_state.yaml").write_text(
            joint_state_yaml(first.joint_names, first.positions[0], _STATE_COMMENT),
            encoding="utf-8")
        every = int(round(SAMPLE_RATE / 10))
        idx = np.r_[np.arange(0, first.n_samples - 1, every), first.n_samples - 1]
        vel = first.velocities[idx].copy()
        vel[-1] = 0.0
        (tmp / "joint_trajectory.yaml").write_text(
            joint_trajectory_yaml(first.joint_names, first.times[idx] + 3.0,
                                  first.positions[idx], vel, comment=_TRAJECTORY_COMMENT),
            encoding="utf-8")
        for p in targets:
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
            os.replace(tmp / p.name, p)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for f in sorted(out.rglob("*")):
        if f.is_file() and (f.parent == out and f.suffix == ".yaml" or "demos" in f.parts):
            report["files"][str(f.relative_to(out))] = _sha256(f)
    return report
