"""Benchmark data sets, seeded, built with scipy / scikit-learn (no files needed).

The paper's systems come from ``gmmkvs_ros.experiments.systems`` when that module is
present; the helpers here only add what the benchmarks need on top (a d-dimensional
family of converging demonstrations and a random Gaussian mixture sample).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from _common import REPO_ROOT


def spiral_demos(d: int, n_demos: int = 8, n_points: int = 400, duration: float = 4.0,
                 seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Demonstrations of a nonlinear d-dimensional flow converging to the origin.

    The flow is ``xdot = A x + 0.3 sin(B x)`` with A a stable spiral (rotation in the
    first two coordinates, contraction everywhere) so the mixture has to bend.

    Returns
    -------
    positions : list of numpy.ndarray, each shape (n_points, d)
    times : list of numpy.ndarray, each shape (n_points,)
    """
    if d < 1:
        raise ValueError(f"d must be >= 1, got {d}")
    rng = np.random.default_rng(seed)
    a = -1.2 * np.eye(d)
    if d >= 2:
        a[0, 1], a[1, 0] = 2.0, -2.0
    b = rng.normal(size=(d, d))

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        return a @ x + 0.3 * np.sin(b @ x) * (np.linalg.norm(x) > 0)

    t = np.linspace(0.0, duration, n_points)
    positions, times = [], []
    for _ in range(n_demos):
        x0 = rng.uniform(-1.0, 1.0, size=d)
        x0 *= 1.0 / max(np.linalg.norm(x0), 1e-9)
        sol = solve_ivp(f, (0.0, duration), x0, t_eval=t, rtol=1e-8, atol=1e-10)
        # Shift so the demos end exactly at the origin (a common target, as recorded demos).
        pos = sol.y.T - sol.y.T[-1]
        positions.append(pos)
        times.append(t.copy())
    return positions, times


def paper_system_demos(system: int = 1, n_demos: int = 8,
                       learned_only: bool = True
                       ) -> tuple[list[np.ndarray], list[np.ndarray], dict[str, Any]] | None:
    """The protocol's demonstrations of the paper's system (``gmmkvs_ros.experiments.systems``).

    Returns
    -------
    (positions, times, meta) or None
        positions: list of (n, 2) arrays; times: list of (n,) arrays; meta["source"]
        says where they came from. None when the reproduction helper's module is
        missing, so the caller can fall back and say so.
    """
    try:
        from gmmkvs_ros.experiments import systems  # noqa: PLC0415
    except ImportError:
        return None
    times, positions = systems.demonstrations(system, learned_only=learned_only)
    return (positions[:n_demos], times[:n_demos],
            {"source": f"gmmkvs_ros.experiments.systems.demonstrations({system}, learned_only={learned_only})"})


def random_mixture(n: int = 5000, d: int = 4, k: int = 6, seed: int = 0,
                   separation: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Sample of a random full-covariance Gaussian mixture with ``k`` components.

    Returns
    -------
    X : numpy.ndarray, shape (n, d)
    labels : numpy.ndarray, shape (n,)
    """
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-separation, separation, size=(k, d))
    weights = rng.dirichlet(np.full(k, 5.0))
    counts = rng.multinomial(n, weights)
    xs, labels = [], []
    for j, c in enumerate(counts):
        l = rng.normal(size=(d, d)) * 0.5
        cov = l @ l.T + 0.2 * np.eye(d)
        xs.append(rng.multivariate_normal(centres[j], cov, size=c))
        labels.append(np.full(c, j))
    x = np.vstack(xs)
    lab = np.concatenate(labels)
    perm = rng.permutation(n)
    return x[perm], lab[perm]


def state_features(positions: list[np.ndarray], times: list[np.ndarray]) -> np.ndarray:
    """Stack [x, xdot] rows (finite-difference velocities) of demonstrations, shape (N, 2d)."""
    rows = []
    for p, t in zip(positions, times):
        v = np.gradient(p, t, axis=0)
        rows.append(np.hstack([p, v]))
    return np.vstack(rows)


def sample_demo_dir() -> str:
    """Directory of the 9 sample demonstrations (msg_samples/demos, demos helper)."""
    try:
        from gmmkvs_ros.data.paths import samples_dir  # noqa: PLC0415
        base = str(samples_dir())
    except Exception:  # data/paths.py is the lead's; fall back to the source tree layout.
        base = os.path.join(REPO_ROOT, "msg_samples")
    demos = os.path.join(base, "demos")
    return demos if os.path.isdir(demos) else base


def train_sample_model(path: str, space: str = "cartesian"):
    """Fit a MotionSkill on the sample demos (as the learner does) and save it to ``path``.

    Returns
    -------
    skill : MotionSkill
    joint_positions : list of numpy.ndarray, each shape (n_i, 6)
        The preprocessed demonstrations' joint positions.
    """
    from gmmkvs_ros.data.demos import read_demonstrations  # noqa: PLC0415
    from gmmkvs_ros.data.preprocess import preprocess  # noqa: PLC0415
    from gmmkvs_ros.robot.skill import MotionSkill  # noqa: PLC0415

    demos = [preprocess(d)[0] for d in read_demonstrations([sample_demo_dir()])]
    times = [np.asarray(d.times, float) for d in demos]
    qs = [np.asarray(d.positions, float) for d in demos]
    skill = MotionSkill(space=space, n_components="kvs", random_state=0).fit(times, qs)
    skill.save(path)
    return skill, qs
