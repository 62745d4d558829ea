"""Cases for the workspace gate shared by test/test_collision.py and bench/trajectory_safety.py.

:func:`judge_motion` builds a random timed joint motion, asks the gate
(:class:`gmmkvs_ros.robot.collision.WorkspaceGate`) and the independent oracle
(test/workspace_oracle.py) and classifies the pair of verdicts; :func:`judge_plan` checks
a trajectory ``MotionSkill.plan`` returned with the oracle. No ROS here.
"""
from __future__ import annotations

import functools

import numpy as np

import workspace_oracle as wo

#: Keep-in box (m) of the random-motion cases: tighter than the arm's reach, so that
#: random motions leave it through every face.
BOX = (-0.7, -0.7, -0.5, 0.75, 0.7, 0.95)
READY = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
CODES = {"self_collision", "workspace_table", "workspace_box"}


@functools.lru_cache(maxsize=1)
def arm() -> wo.OracleArm:
    return wo.load_arm()


@functools.lru_cache(maxsize=1)
def pairs() -> tuple:
    return tuple(wo.capsule_pairs(arm()))


@functools.lru_cache(maxsize=1)
def _limits():
    from gmmkvs_ros.robot.timing import load_joint_limits

    return load_joint_limits()


@functools.lru_cache(maxsize=32)
def gate(settings):
    from gmmkvs_ros.robot.collision import WorkspaceGate
    from gmmkvs_ros.robot.kinematics import ArmKinematics

    return WorkspaceGate(ArmKinematics(), settings=settings)


def random_motion(seed: int, n_via: int, vs: float):
    """A timed random joint motion through 2-4 random poses inside the limits (the
    project's timing, from rest at the first pose): they often fold the arm, dip below
    the table or leave the box. Returns (JointTrajectory, measured start (6,))."""
    from gmmkvs_ros.robot.timing import time_parameterize

    lim = _limits()
    rng = np.random.default_rng(seed)
    lo, hi = lim.lower + 0.1, lim.upper - 0.1
    pts = [np.clip(READY + rng.normal(0, 0.8, 6), lo, hi)]
    for _ in range(n_via):
        pts.append(np.clip(pts[-1] + rng.normal(0, 0.9, 6), lo, hi))
    path = np.vstack([np.linspace(a, b, 25) for a, b in zip(pts[:-1], pts[1:])])
    return time_parameterize(path, lim, vs, vs, approach_from=path[0]), path[0]


def oracle_verdict(traj, q_now, box, settings) -> wo.WorkspaceVerdict:
    t, Q, fam = wo.dense_samples(traj.times, traj.positions, traj.velocities,
                                 traj.accelerations, q_now)
    return wo.check_motion(arm(), t, Q, fam, box=box, table_height=settings.table_height,
                           table_margin=settings.table_margin,
                           self_collision_margin=settings.self_collision_margin,
                           pairs=list(pairs()), gate_rate=settings.sample_rate,
                           check_workspace=settings.check_workspace,
                           check_self_collision=settings.check_self_collision)


def judge_motion(seed: int, n_via: int, vs: float, table: float, margin: float):
    """(outcome, gate report, oracle verdict) of one random motion.

    outcome: ``accepted`` / ``refused`` (both agree), ``missed`` (the oracle finds a
    violation the gate accepted), ``false_refusal`` (the gate refused a motion the
    oracle finds clear of every limit by more than its tolerance), ``bad_reason`` (a
    refusal without a known code or sample time).
    """
    from gmmkvs_ros.robot.collision import WorkspaceSettings

    s = WorkspaceSettings(workspace_box=BOX, table_height=table, self_collision_margin=margin)
    traj, q_now = random_motion(seed, n_via, vs)
    rep = gate(s).check(traj, q_now)
    v = oracle_verdict(traj, q_now, BOX, s)
    if rep.ok:
        return ("accepted" if v.ok else "missed"), rep, v
    if not all(r.split(":")[0] in CODES and " at t=" in r for r in rep.reasons):
        return "bad_reason", rep, v
    if v.ok and not v.near:
        return "false_refusal", rep, v
    return "refused", rep, v


def judge_plan(demos_positions, plan, q_now, settings=None):
    """Oracle verdict on a planned trajectory, with the box from the demonstrations."""
    from gmmkvs_ros.robot.collision import WorkspaceSettings

    s = settings or WorkspaceSettings()
    box = wo.demonstrated_box(arm(), demos_positions, s.workspace_margin)
    return oracle_verdict(plan.trajectory, q_now, box, s)
