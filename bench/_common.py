"""Shared plumbing for the benchmarks in ``bench/``.

Every benchmark script is runnable on its own (``.venv/bin/python bench/NAME.py``)
and prints ONE JSON document on stdout::

    {"benchmark": NAME, "machine": {...}, "results": [RESULT, ...],
     "wall_time_s": float, "argv": [...]}

where each RESULT is built by :func:`make_result`: the figure and its unit, the
median and spread of >= 5 repeats, the competitor's figure measured in the same
run (interleaved with ours, so machine noise hits both alike), the ratio, the
targets and whether they are met.  ``bench/run_all.py`` gathers those documents
into ``bench/results.json``.

The machine is shared (2 cores, other processes running tests), so absolute
times are noisy; ratios from interleaved repeats are the figures to trust, and
every figure carries its min/max and quartiles so the noise is visible.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

#: Minimum repeats for any figure that goes in results.json (issue 8).
MIN_REPEATS = 5

#: DDS domain ids reserved for the benchmarks (the test suite uses 37): each graph
#: benchmark has its own so that two running at once never see each other.
BENCH_DOMAIN_IDS = {
    "generator_latency": 88,
    "learner_latency": 89,
    "recorder_throughput": 90,
    "reliability": 91,
    "other": 92,  # scripts without their own id (the core benchmarks start no rclpy)
}

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# --------------------------------------------------------------------------- timing
def time_call(fn: Callable[[], Any], number: int = 1) -> float:
    """Seconds per call of ``fn``, averaged over ``number`` back-to-back calls.

    Parameters
    ----------
    fn : callable
        Zero-argument callable to time.
    number : int
        Calls per measurement; use > 1 for sub-millisecond work so the clock's
        resolution and call overhead do not dominate.

    Returns
    -------
    float
        Mean wall time of one call, in seconds (``time.perf_counter``).
    """
    t0 = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - t0) / number


def repeat(fn: Callable[[], Any], repeats: int = MIN_REPEATS, number: int = 1,
           warmup: int = 1) -> np.ndarray:
    """Time ``fn`` ``repeats`` times after ``warmup`` untimed calls.

    Returns
    -------
    numpy.ndarray, shape (repeats,)
        Seconds per call for each repeat.
    """
    for _ in range(warmup):
        fn()
    return np.array([time_call(fn, number) for _ in range(repeats)])


def paired(fn_ours: Callable[[], Any], fn_theirs: Callable[[], Any],
           repeats: int = MIN_REPEATS, number_ours: int = 1, number_theirs: int = 1,
           warmup: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Time two callables in alternation (ours, theirs, ours, theirs, ...).

    Interleaving makes a burst of load from other processes hit both sides of a
    ratio, instead of all of one side.

    Returns
    -------
    ours, theirs : numpy.ndarray, shape (repeats,)
        Seconds per call of each callable, one entry per repeat.
    """
    for _ in range(warmup):
        fn_ours()
        fn_theirs()
    ours, theirs = [], []
    for _ in range(repeats):
        ours.append(time_call(fn_ours, number_ours))
        theirs.append(time_call(fn_theirs, number_theirs))
    return np.array(ours), np.array(theirs)


def spread(samples: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Median and spread of a sample.

    Parameters
    ----------
    samples : array_like, shape (n,)
        Measurements in one unit.

    Returns
    -------
    dict
        ``median, min, max, p25, p75, iqr, n`` and ``rel_iqr`` (IQR / median).
    """
    a = np.asarray(samples, dtype=float).ravel()
    if a.size == 0:
        raise ValueError("spread() needs at least one sample; run the benchmark with repeats >= 1")
    p25, med, p75 = np.percentile(a, [25, 50, 75])
    return {
        "median": float(med),
        "min": float(a.min()),
        "max": float(a.max()),
        "p25": float(p25),
        "p75": float(p75),
        "iqr": float(p75 - p25),
        "rel_iqr": float((p75 - p25) / med) if med else float("nan"),
        "n": int(a.size),
    }


def percentile(samples: Sequence[float] | np.ndarray, q: float) -> float:
    """``q``-th percentile (0-100) of ``samples`` as a float."""
    return float(np.percentile(np.asarray(samples, dtype=float), q))


def loglog_slope(n: Sequence[float], t: Sequence[float]) -> float:
    """Least-squares slope of log(t) against log(n): 1.0 means linear scaling."""
    return float(np.polyfit(np.log(np.asarray(n, float)), np.log(np.asarray(t, float)), 1)[0])


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Target:
    """One target a figure is held to, e.g. ``Target("value", "<=", 10.0)``.

    ``on`` is ``"value"`` (our median), ``"ratio"`` (competitor / ours) or any key
    of the result's ``extra`` dict.
    """

    on: str
    op: str
    threshold: float
    note: str = ""

    def check(self, observed: float | None) -> bool | None:
        if observed is None or (isinstance(observed, float) and math.isnan(observed)):
            return None
        ops = {"<=": observed <= self.threshold, ">=": observed >= self.threshold,
               "==": observed == self.threshold, "<": observed < self.threshold,
               ">": observed > self.threshold}
        if self.op not in ops:
            raise ValueError(f"unknown target operator {self.op!r}; use one of {sorted(ops)}")
        return bool(ops[self.op])


def make_result(name: str, unit: str, samples: Sequence[float] | np.ndarray, *,
                description: str = "",
                competitor: str | None = None,
                competitor_samples: Sequence[float] | np.ndarray | None = None,
                targets: Iterable[Target] = (),
                extra: dict[str, Any] | None = None,
                scale: float = 1.0) -> dict[str, Any]:
    """Build one result object for results.json.

    Parameters
    ----------
    name : str
        Stable identifier, e.g. ``"gmr_rollout_step_d2"``.
    unit : str
        Unit of ``samples`` after ``scale`` (e.g. ``"us/step"``).
    samples : array_like, shape (n,)
        Our measurements (raw, multiplied by ``scale`` here).
    competitor, competitor_samples
        Name and measurements of the reference implementation, same unit and scale.
    targets : iterable of Target
        Targets to check; ``met`` is True only when every target is met.
    extra : dict, optional
        JSON-serialisable details (sizes, chosen k, agreement counts, ...).
    scale : float
        Multiplier applied to both sample sets (e.g. 1e6 for seconds -> µs).

    Returns
    -------
    dict
        The result object (see the module docstring).
    """
    ours = np.asarray(samples, dtype=float) * scale
    res: dict[str, Any] = {"name": name, "description": description, "unit": unit}
    st = spread(ours)
    res["value"] = st["median"]
    res["spread"] = st
    res["samples"] = [float(x) for x in ours]
    ratio = None
    if competitor_samples is not None:
        theirs = np.asarray(competitor_samples, dtype=float) * scale
        cst = spread(theirs)
        res["competitor"] = {"name": competitor, "value": cst["median"], "spread": cst,
                             "samples": [float(x) for x in theirs]}
        ratio = cst["median"] / st["median"] if st["median"] > 0 else float("inf")
        res["ratio"] = ratio
        res["ratio_definition"] = "competitor median / our median (> 1: ours is faster)"
        if ours.size == theirs.size and np.all(ours > 0):
            per_pair = theirs / ours
            res["ratio_spread"] = spread(per_pair)
    else:
        res["competitor"] = None
        res["ratio"] = None
    res["extra"] = extra or {}
    checks = []
    for t in targets:
        if t.on == "value":
            observed = res["value"]
        elif t.on == "ratio":
            observed = ratio
        else:
            observed = res["extra"].get(t.on)
        checks.append({"on": t.on, "op": t.op, "threshold": t.threshold,
                       "observed": observed, "met": t.check(observed), "note": t.note})
    res["targets"] = checks
    res["met"] = (all(c["met"] for c in checks) if checks else None)
    return res


def make_skipped(name: str, reason: str, description: str = "") -> dict[str, Any]:
    """A result object for a benchmark that could not run (e.g. a node not written yet)."""
    return {"name": name, "description": description, "unit": None, "value": None,
            "spread": None, "samples": [], "competitor": None, "ratio": None,
            "extra": {}, "targets": [], "met": None, "skipped": reason}


# --------------------------------------------------------------------------- machine
def machine_info() -> dict[str, Any]:
    """CPU count, load, Python/numpy versions and the BLAS pools (threadpoolctl)."""
    info: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import psutil
        info["memory_total_gib"] = round(psutil.virtual_memory().total / 2**30, 2)
    except ImportError:
        pass
    try:
        from threadpoolctl import threadpool_info
        info["threadpools"] = [
            {k: p.get(k) for k in ("user_api", "internal_api", "num_threads", "version",
                                   "threading_layer", "architecture", "prefix")}
            for p in threadpool_info()
        ]
    except ImportError:
        info["threadpools"] = None
    try:
        import sklearn
        info["scikit_learn"] = sklearn.__version__
    except ImportError:
        pass
    return info


# --------------------------------------------------------------------------- output
def atomic_write_json(path: str, payload: Any) -> None:
    """Write ``payload`` as JSON to ``path`` atomically (temp file + os.replace)."""
    d = os.path.dirname(os.path.abspath(path)) or "."
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=d)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(payload, f, indent=2, allow_nan=True, default=_json_default)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def base_parser(description: str) -> argparse.ArgumentParser:
    """Argument parser with the options every benchmark accepts.

    Also makes SIGINT and SIGTERM raise KeyboardInterrupt even when the shell that
    started us ignores SIGINT (background jobs), so run_all's timeout gets the
    figures done so far. (Graph benchmarks: rclpy installs its own handlers later.)
    """
    import signal
    signal.signal(signal.SIGINT, _raise_interrupt)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--repeats", type=int, default=MIN_REPEATS,
                   help=f"repeats per figure (>= {MIN_REPEATS} for results.json)")
    p.add_argument("--quick", action="store_true",
                   help="smaller sizes, for a smoke run (figures not comparable to targets)")
    p.add_argument("--out", default=None, help="also write the JSON document to this file")
    return p


def emit(benchmark: str, results: list[dict[str, Any]], t_start: float,
         out: str | None = None, **fields: Any) -> dict[str, Any]:
    """Print the benchmark's JSON document on stdout (and to ``out`` if given)."""
    doc = {"benchmark": benchmark, "machine": machine_info(), "results": results,
           "wall_time_s": time.perf_counter() - t_start, "argv": sys.argv[1:]}
    doc.update(fields)
    text = json.dumps(doc, indent=2, allow_nan=True, default=_json_default)
    sys.stdout.write(text + "\n")
    sys.stdout.flush()
    if out:
        atomic_write_json(out, doc)
    return doc


def log(msg: str) -> None:
    """Progress on stderr (stdout carries only the JSON)."""
    sys.stderr.write(f"[bench] {msg}\n")
    sys.stderr.flush()


def ros_env(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a process that starts rclpy: loopback-only DDS on ``domain_id``."""
    from gmmkvs_ros.ros.graph import ros_env as graph_env

    return graph_env(domain_id, base=base)


def force_ros_env(domain_id: int) -> None:
    """Set the loopback DDS variables in THIS process; call before importing rclpy."""
    from gmmkvs_ros.ros.graph import use_loopback

    use_loopback(domain_id)
