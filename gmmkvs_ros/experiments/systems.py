"""The paper's three 2-D benchmark systems (eqs. 12-14) and the reproduction protocol.

Everything here is fixed by ``docs/reproduction.md`` (the protocol was written before
any test-start error was computed): the dynamics, an accurate integrator of the true
flow, the demonstrations every method learns from, and the 18 test starts numbered
as the paper's Fig 10.

Examples
--------
>>> from gmmkvs_ros.experiments.systems import get_system, demonstrations
>>> sys1 = get_system(1)
>>> times, positions = demonstrations(sys1)   # 8 demos, (161,) and (161, 2) each
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
from scipy.integrate import solve_ivp
from gmmkvs_ros.errors import ExperimentsError

__all__ = [
    "BenchmarkSystem",
    "BenchmarkSystemError",
    "SYSTEMS",
    "get_system",
    "simulate",
    "demonstrations",
    "demonstration_sets",
    "test_starts",
    "collection_box",
    "system1_exact",
    "RTOL",
    "ATOL",
]

#: Tolerances of the true-flow integrator (DOP853). System 1's closed form is matched
#: to better than 1e-8 with these.
RTOL = 1e-10
ATOL = 1e-12


class BenchmarkSystemError(ExperimentsError, ValueError):
    """A benchmark system was asked for with an unknown name or bad arguments."""


def _f1(t: float, x: np.ndarray) -> np.ndarray:
    return np.array([-x[0] + 2.0 * x[0] ** 2 * x[1], -x[1]])


def _f2(t: float, x: np.ndarray) -> np.ndarray:
    return np.array([-x[1], x[0] - x[0] ** 3 - x[1]])


def _f3(t: float, x: np.ndarray) -> np.ndarray:
    return np.array([-x[0], -x[0] + (x[1] - np.pi) * np.sin(x[1])])


def _arc(radius: float, deg_lo: float, deg_hi: float, n: int) -> np.ndarray:
    a = np.deg2rad(np.linspace(deg_lo, deg_hi, n))
    return np.column_stack([radius * np.cos(a), radius * np.sin(a)])


@dataclass(frozen=True)
class BenchmarkSystem:
    """One benchmark system with its part of the protocol.

    Attributes
    ----------
    number : int
        1, 2 or 3 (paper's numbering).
    name : str
        ``"system1"`` ...
    equation : str
        The dynamics in text.
    rhs : callable
        ``rhs(t, x) -> (2,)`` velocity of the true flow.
    window : tuple of 4 floats
        Plotting window ``(x1_min, x1_max, x2_min, x2_max)``.
    duration : float
        Seconds each demonstration and each test trajectory lasts.
    dt : float
        Sample period of true and generated trajectories (s).
    learn_every : int
        Every ``learn_every``-th sample of a demonstration is learned from.
    demo_starts : ndarray, shape (n_demos, 2)
    starts_inside, starts_outside : ndarray, shape (3, 2)
        Test starts inside / outside the collection region.
    first_test_number : int
        Number (1-18, Fig 10) of this system's first test start.
    """

    number: int
    name: str
    equation: str
    rhs: Callable[[float, np.ndarray], np.ndarray] = field(repr=False)
    window: tuple[float, float, float, float]
    duration: float
    dt: float
    learn_every: int
    demo_starts: np.ndarray = field(repr=False)
    starts_inside: np.ndarray = field(repr=False)
    starts_outside: np.ndarray = field(repr=False)
    first_test_number: int

    @property
    def n_samples(self) -> int:
        """Samples of a trajectory at ``dt`` over ``duration`` (both ends included)."""
        return int(round(self.duration / self.dt)) + 1

    @property
    def sample_times(self) -> np.ndarray:
        """Time stamps ``(n_samples,)`` of true and generated trajectories."""
        return np.arange(self.n_samples) * self.dt

    def velocity(self, X: np.ndarray) -> np.ndarray:
        """True velocity at many states.

        Parameters
        ----------
        X : ndarray, shape (m, 2)

        Returns
        -------
        ndarray, shape (m, 2)
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        return np.array([self.rhs(0.0, x) for x in X]).reshape(X.shape)

    def in_window(self, Y: np.ndarray) -> bool:
        """True when every row of ``Y`` (n, 2) lies inside the plotting window."""
        Y = np.atleast_2d(Y)
        x0, x1, y0, y1 = self.window
        return bool(
            np.all(Y[:, 0] >= x0) and np.all(Y[:, 0] <= x1)
            and np.all(Y[:, 1] >= y0) and np.all(Y[:, 1] <= y1)
        )

    def to_dict(self) -> dict:
        """JSON-serialisable description of the system and its protocol."""
        return {
            "number": self.number,
            "name": self.name,
            "equation": self.equation,
            "window": list(self.window),
            "duration_s": self.duration,
            "dt_s": self.dt,
            "learn_every": self.learn_every,
            "demo_starts": self.demo_starts.tolist(),
            "starts_inside": self.starts_inside.tolist(),
            "starts_outside": self.starts_outside.tolist(),
            "first_test_number": self.first_test_number,
        }


_SYSTEM_LIST = (
    BenchmarkSystem(
        number=1,
        name="system1",
        equation="x1' = -x1 + 2 x1^2 x2, x2' = -x2",
        rhs=_f1,
        window=(-2.0, 2.0, -2.0, 2.0),
        duration=8.0,
        dt=0.01,
        learn_every=5,
        demo_starts=np.column_stack([np.linspace(-1.5, 0.5, 8), np.full(8, 1.5)]),
        starts_inside=np.array([[-1.0, 1.2], [0.35, 0.9], [-0.4, 0.6]]),
        starts_outside=np.array([[-1.8, 1.8], [0.9, 0.6], [0.6, -0.5]]),
        first_test_number=1,
    ),
    BenchmarkSystem(
        number=2,
        name="system2",
        equation="x1' = -x2, x2' = x1 - x1^3 - x2",
        rhs=_f2,
        window=(-1.2, 1.2, -1.2, 1.2),
        duration=15.0,
        dt=0.01,
        learn_every=5,
        demo_starts=_arc(0.8, 10.0, 170.0, 8),
        starts_inside=np.array([[0.3, 0.35], [-0.2, 0.55], [-0.55, 0.2]]),
        starts_outside=np.array([[0.95, 0.1], [-0.9, -0.35], [0.2, 1.0]]),
        first_test_number=7,
    ),
    BenchmarkSystem(
        number=3,
        name="system3",
        equation="x1' = -x1, x2' = -x1 + (x2 - pi) sin x2",
        rhs=_f3,
        window=(-3.0, 3.0, -3.5, 3.5),
        duration=8.0,
        dt=0.01,
        learn_every=5,
        demo_starts=_arc(2.5, 10.0, 170.0, 8),
        starts_inside=np.array([[1.2, 1.4], [-0.4, 1.6], [-1.6, 1.0]]),
        starts_outside=np.array([[2.8, 1.0], [-2.8, 1.2], [0.4, 2.9]]),
        first_test_number=13,
    ),
)

#: The three systems by name.
SYSTEMS: dict[str, BenchmarkSystem] = {s.name: s for s in _SYSTEM_LIST}


def get_system(key: int | str | BenchmarkSystem) -> BenchmarkSystem:
    """Look a system up by number (1-3), name (``"system1"``, ``"1"``) or pass one through."""
    if isinstance(key, BenchmarkSystem):
        return key
    k = str(key).strip().lower()
    if k.isdigit():
        k = f"system{int(k)}"
    if k not in SYSTEMS:
        raise BenchmarkSystemError(
            f"unknown benchmark system {key!r}; use one of 1, 2, 3 or {', '.join(SYSTEMS)}"
        )
    return SYSTEMS[k]


def simulate(
    system: int | str | BenchmarkSystem,
    x0: Iterable[float],
    times: np.ndarray | None = None,
) -> np.ndarray:
    """Integrate the true flow from ``x0`` (DOP853, rtol=1e-10, atol=1e-12).

    Parameters
    ----------
    system : int, str or BenchmarkSystem
    x0 : array-like, shape (2,)
    times : ndarray, shape (n,), optional
        Increasing sample times starting at 0; default ``system.sample_times``.

    Returns
    -------
    ndarray, shape (n, 2)
        States at ``times``; row 0 is ``x0``.
    """
    sysm = get_system(system)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (2,) or not np.all(np.isfinite(x0)):
        raise BenchmarkSystemError(f"start must be 2 finite numbers, got {x0!r}")
    t = sysm.sample_times if times is None else np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size < 1 or t[0] != 0.0 or np.any(np.diff(t) <= 0):
        raise BenchmarkSystemError("times must be a 1-D increasing array starting at 0")
    if t.size == 1:
        return x0[None, :].copy()
    sol = solve_ivp(
        sysm.rhs, (0.0, float(t[-1])), x0, method="DOP853", t_eval=t, rtol=RTOL, atol=ATOL
    )
    if not sol.success or sol.y.shape[1] != t.size:
        raise BenchmarkSystemError(
            f"{sysm.name}: integration from {x0.tolist()} failed ({sol.message}); "
            "the start is probably outside the basin of attraction"
        )
    return sol.y.T.copy()


def system1_exact(x0: Iterable[float], times: np.ndarray) -> np.ndarray:
    """Closed-form solution of system 1 (valid while x1(0) x2(0) < 1).

    x2 = x2(0) e^-t and 1/x1 = (1/x1(0) - x2(0)) e^t + x2(0) e^-t (Bernoulli equation).

    Returns
    -------
    ndarray, shape (n, 2)
    """
    a, b = (float(v) for v in np.asarray(x0, dtype=float).reshape(2))
    t = np.asarray(times, dtype=float)
    x2 = b * np.exp(-t)
    if a == 0.0:
        x1 = np.zeros_like(t)
    else:
        x1 = 1.0 / ((1.0 / a - b) * np.exp(t) + b * np.exp(-t))
    return np.column_stack([x1, x2])


def demonstrations(
    system: int | str | BenchmarkSystem, *, learned_only: bool = True
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The protocol's demonstrations of one system.

    Parameters
    ----------
    system : int, str or BenchmarkSystem
    learned_only : bool, default True
        True: only the points learned from (every ``learn_every``-th sample, 0.05 s
        apart). False: every sample at ``dt``.

    Returns
    -------
    times : list of ndarray, each shape (n,)
        Time stamps in seconds from the demonstration's start.
    positions : list of ndarray, each shape (n, 2)
    """
    sysm = get_system(system)
    t = sysm.sample_times
    step = sysm.learn_every if learned_only else 1
    times: list[np.ndarray] = []
    positions: list[np.ndarray] = []
    for x0 in sysm.demo_starts:
        Y = simulate(sysm, x0, t)
        times.append(t[::step].copy())
        positions.append(Y[::step].copy())
    return times, positions


def demonstration_sets(
    systems: Iterable[int | str] = (1, 2, 3), *, learned_only: bool = True
) -> dict[str, tuple[list[np.ndarray], list[np.ndarray]]]:
    """``{name: (times, positions)}`` for several systems (see :func:`demonstrations`)."""
    out = {}
    for key in systems:
        sysm = get_system(key)
        out[sysm.name] = demonstrations(sysm, learned_only=learned_only)
    return out


def collection_box(system: int | str | BenchmarkSystem) -> tuple[np.ndarray, np.ndarray]:
    """Collection region: bounding box (lo (2,), hi (2,)) of all demonstration samples."""
    _, positions = demonstrations(system, learned_only=False)
    allp = np.vstack(positions)
    return allp.min(axis=0), allp.max(axis=0)


def test_starts(system: int | str | BenchmarkSystem) -> list[dict]:
    """The system's six test starts with their Fig-10 numbers.

    Returns
    -------
    list of dict
        ``{"number": int 1-18, "where": "inside" | "outside", "start": ndarray (2,)}``,
        the three inside ones first.
    """
    sysm = get_system(system)
    out = []
    starts = [("inside", s) for s in sysm.starts_inside] + [
        ("outside", s) for s in sysm.starts_outside
    ]
    for i, (where, s) in enumerate(starts):
        out.append({"number": sysm.first_test_number + i, "where": where, "start": s.copy()})
    return out


test_starts.__test__ = False  # not a pytest test despite the name
