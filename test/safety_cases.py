"""Case generators shared by test/test_trajectory_safety.py and bench/trajectory_safety.py.

Synthetic demonstrations (min-jerk joint motions, optionally adversarial) and start
states (near limits, near singularities, outside the demonstrated region), plus the
single function :func:`run_case` that plans and judges one case with the oracle.
Nothing here imports ROS.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from safety_oracle import OracleLimits, check_trajectory, load_oracle_limits

#: A non-singular ready pose used as the centre of the demonstrated region (rad).
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
#: Target (place) pose of the synthetic task, close to READY.
PLACE = np.array([0.6, -0.1, 1.5, 0.2, 1.4, 0.3])


def min_jerk(q0: np.ndarray, q1: np.ndarray, duration: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Bell-shaped (min-jerk) joint motion from q0 to q1: times (n,), positions (n,6)."""
    n = max(2, int(round(duration * rate)) + 1)
    t = np.linspace(0.0, duration, n)
    s = t / duration
    b = 10 * s**3 - 15 * s**4 + 6 * s**5
    return t, q0[None, :] + (q1 - q0)[None, :] * b[:, None]


@dataclass(frozen=True)
class ModelSpec:
    """How to build one trained model (hashable so fitted skills can be cached)."""

    seed: int
    kind: str  # "normal" | "few_points" | "fast" | "target_near_limit"
    space: str  # "joint" | "cartesian"
    n_components: object  # "kvs" or an int


def make_demos(spec: ModelSpec, limits: OracleLimits) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Demonstrations for ``spec``: (times list of (n_i,), joint positions list of (n_i,6))."""
    rng = np.random.default_rng(spec.seed)
    target = PLACE.copy()
    n_demos, duration, rate = 4, 2.5, 50.0
    if spec.kind == "few_points":
        n_demos, duration, rate = 2, 0.6, 10.0
    elif spec.kind == "fast":
        duration, rate = 0.08, 200.0  # ~0.6 rad in 80 ms: far above the velocity limits
    elif spec.kind == "target_near_limit":
        j = int(rng.integers(0, 6))
        side = rng.choice([-1.0, 1.0])
        target[j] = (limits.upper[j] if side > 0 else limits.lower[j]) - side * rng.uniform(0.0, 0.03)
    times, pos = [], []
    for _ in range(n_demos):
        start = READY + rng.normal(0.0, 0.25, 6)
        start = np.clip(start, limits.lower + 0.2, limits.upper - 0.2)
        t, q = min_jerk(start, target, duration, rate)
        q = q + rng.normal(0.0, 2e-4, q.shape)  # encoder noise
        times.append(t)
        pos.append(q)
    return times, pos


def make_start(kind: str, rng: np.random.Generator, limits: OracleLimits) -> np.ndarray:
    """A start joint state of the given kind (6,)."""
    if kind == "demo_region":
        return np.clip(READY + rng.normal(0.0, 0.2, 6), limits.lower, limits.upper)
    if kind == "near_limit":
        q = READY + rng.normal(0.0, 0.2, 6)
        j = int(rng.integers(0, 6))
        side = rng.choice([-1.0, 1.0])
        q[j] = (limits.upper[j] if side > 0 else limits.lower[j]) - side * rng.uniform(0.0, 0.05)
        return q
    if kind == "singular":
        # this arm is stretched (singular) at elbow = 0, and has a wrist singularity at wrist2 = 0
        q = READY + rng.normal(0.0, 0.1, 6)
        if rng.random() < 0.5:
            q[2] = rng.normal(0.0, 0.01)
            q[1] = rng.normal(0.0, 0.05)
        else:
            q[4] = rng.normal(0.0, 0.01)
        return q
    if kind == "anywhere":
        return rng.uniform(limits.lower, limits.upper)
    if kind == "outside_limits":
        q = READY.copy()
        j = int(rng.integers(0, 6))
        q[j] = limits.upper[j] + rng.uniform(0.001, 0.5)
        return q
    raise ValueError(kind)


START_KINDS = ("demo_region", "near_limit", "singular", "anywhere", "outside_limits")
MODEL_KINDS = ("normal", "few_points", "fast", "target_near_limit")


@functools.lru_cache(maxsize=64)
def fitted_skill(spec: ModelSpec):
    """Fit (once per spec) a MotionSkill; returns (skill, None) or (None, error text)."""
    from gmmkvs_ros.robot.skill import MotionSkill

    limits = oracle_limits()
    times, pos = make_demos(spec, limits)
    skill = MotionSkill(space=spec.space, n_components=spec.n_components, k_max=6, random_state=spec.seed)
    try:
        skill.fit(times, pos)
    except ValueError as err:  # adversarial data may be refused at training: must be a clear error
        return None, f"{type(err).__name__}: {err}"
    return skill, None


@functools.lru_cache(maxsize=1)
def oracle_limits() -> OracleLimits:
    return load_oracle_limits()


def gate_settings() -> dict:
    """Margin / start tolerance the oracle applies, read from config/joint_limits.yaml.

    The oracle uses the project's configured position margin (if it documents one) but its
    own checks; if the YAML names none, the margin is 0 (the hard limits).
    """
    import yaml

    from safety_oracle import LIMITS_YAML

    margin, start_tol = 0.0, 0.01
    if LIMITS_YAML.exists():
        doc = yaml.safe_load(LIMITS_YAML.read_text()) or {}

        def walk(d):
            if isinstance(d, dict):
                for k, v in d.items():
                    yield k, v
                    yield from walk(v)

        for k, v in walk(doc):
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                if "position_margin" in str(k) or str(k) in ("margin", "limit_margin"):
                    margin = float(v)
                if "start_tolerance" in str(k):
                    start_tol = float(v)
    return {"position_margin": margin, "start_tolerance": start_tol}


@dataclass
class CaseResult:
    outcome: str  # "passed" | "rejected" | "train_rejected" | "violation" | "crash"
    detail: str
    seconds: float
    plan: object = None  # the Plan, when one was returned (the workspace oracle checks it)
    start: object = None  # the start state (6,)


def run_case(spec: ModelSpec, start_kind: str, start_seed: int, velocity_scaling: float,
             acceleration_scaling: float) -> CaseResult:
    """Plan from a random start with a (cached) model and judge the result independently."""
    from gmmkvs_ros.robot.spaces import PlanningError

    limits = oracle_limits()
    gate = gate_settings()
    t0 = time.perf_counter()
    skill, err = fitted_skill(spec)
    if skill is None:
        return CaseResult("train_rejected", err or "", time.perf_counter() - t0)
    rng = np.random.default_rng(start_seed)
    q0 = make_start(start_kind, rng, limits)
    try:
        plan = skill.plan(q0, velocity_scaling=velocity_scaling, acceleration_scaling=acceleration_scaling)
    except PlanningError as err:
        msg = str(err).strip()
        if not msg:
            return CaseResult("violation", "PlanningError without a reason", time.perf_counter() - t0)
        return CaseResult("rejected", msg, time.perf_counter() - t0)
    except Exception as err:  # noqa: BLE001 - anything else is a defect: record it
        return CaseResult("crash", f"{type(err).__name__}: {err}", time.perf_counter() - t0)
    tr = plan.trajectory
    verdict = check_trajectory(
        tr.joint_names, tr.times, tr.positions, tr.velocities, tr.accelerations, q0, limits,
        velocity_scaling=velocity_scaling, acceleration_scaling=acceleration_scaling,
        position_margin=gate["position_margin"], start_tolerance=gate["start_tolerance"],
    )
    if not math.isfinite(plan.final_distance):
        verdict.ok = False
        verdict.violations.append("final_distance is not finite")
    dt = time.perf_counter() - t0
    if verdict.ok:
        return CaseResult("passed", f"n={len(tr.times)} T={tr.times[-1]:.2f}s vmax={verdict.max_velocity_ratio:.3f} amax={verdict.max_acceleration_ratio:.3f}", dt, plan, q0)
    return CaseResult("violation", "; ".join(verdict.violations), dt, plan, q0)
