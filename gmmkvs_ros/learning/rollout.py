"""State-mode rollouts: one numpy reference and a registry of faster equal variants.

A rollout integrates the learned field from x0 on the output grid i * dt: plain Euler
for the GMR field, or (with a :class:`~gmmkvs_ros.learning.stability.Stabilizer`) the
stabilised field with the Lyapunov-safe sub-steps of docs/stability.md.

:func:`numpy_rollout` is the reference: it is written with the vectorised maths of
:meth:`GMR.predict <gmmkvs_ros.learning.gmr.GMR.predict>`,
:meth:`Stabilizer.apply <gmmkvs_ros.learning.stability.Stabilizer.apply>` and
:meth:`Stabilizer.max_step <gmmkvs_ros.learning.stability.Stabilizer.max_step>`, and is
slow (numpy dispatch on one point, several times per step). Faster variants register
against it with :func:`register` (name, applicability, builder, tolerance);
test_rollout.py asserts with hypothesis, over random mixtures, stabilisers and starts,
that every registered variant's trajectory equals the reference's within the variant's
``rel_tol`` (times 1 + max |x|). :func:`build_rollout` picks the first applicable
variant in registration order.

Every variant has the signature ``rollout(x0, dt, n_steps, tol2) -> rows``: ``x0`` a
list of d floats, at most ``n_steps`` steps, stopping after the first row with
|x - target|^2 <= ``tol2`` (``tol2 = 0``: no early stop); rows[0] is x0.
"""
from __future__ import annotations

import dataclasses
import itertools
import linecache
import math
import weakref
from typing import Callable, Sequence

import numpy as np

from gmmkvs_ros.learning.gmr import GMR
from gmmkvs_ros.learning.stability import MAX_SUBSTEPS, StabilityError, Stabilizer

__all__ = ["RolloutVariant", "register", "variants", "build_rollout", "numpy_rollout",
           "list_stabilized_step", "SOURCE_LIMIT"]

Rollout = Callable[[Sequence[float], float, int, float], Sequence[Sequence[float]]]

#: The straight-line variant is used up to this many multiply-adds per GMR query
#: (k * d_in * (d_in + d_out)); above it the generated source grows past what beats
#: numpy's one-point query.
SOURCE_LIMIT = 600


@dataclasses.dataclass(frozen=True)
class RolloutVariant:
    """A registered rollout implementation.

    Attributes
    ----------
    name : str
    applies : callable (gmr, stabilizer) -> bool
        Whether this variant can integrate this model.
    build : callable (gmr, stabilizer, target) -> rollout
    rel_tol : float
        Largest difference to :func:`numpy_rollout` the tests accept, relative to
        1 + max |x| of the trajectory (only the order of floating-point operations
        differs between variants).
    """

    name: str
    applies: Callable[[GMR, Stabilizer | None], bool]
    build: Callable[[GMR, Stabilizer | None, np.ndarray], Rollout]
    rel_tol: float


_REGISTRY: dict[str, RolloutVariant] = {}


def register(name: str, applies: Callable[[GMR, Stabilizer | None], bool], rel_tol: float):
    """Decorator registering ``build(gmr, stabilizer, target) -> rollout`` as a variant."""
    def deco(build):
        _REGISTRY[name] = RolloutVariant(name, applies, build, float(rel_tol))
        return build
    return deco


def variants() -> tuple[RolloutVariant, ...]:
    """The registered variants in order of preference (the reference is last)."""
    return tuple(_REGISTRY.values())


def build_rollout(gmr: GMR, stabilizer: Stabilizer | None, target: np.ndarray) -> tuple[str, Rollout]:
    """The first applicable registered variant for this model.

    Parameters
    ----------
    gmr : GMR
        Velocity (d_out = d) given position (d_in = d).
    stabilizer : Stabilizer or None
    target : ndarray, shape (d,)
        Point the ``tol2`` stop test measures against.

    Returns
    -------
    name : str
    rollout : callable
    """
    if gmr.d_out != gmr.d_in:
        raise StabilityError("a rollout needs a field with d_out == d_in")
    for v in _REGISTRY.values():
        if v.applies(gmr, stabilizer):
            return v.name, v.build(gmr, stabilizer, np.asarray(target, float))
    raise StabilityError("no rollout variant applies")  # unreachable: the reference always does


def _n_madds(gmr: GMR) -> int:
    return gmr.k * gmr.d_in * (gmr.d_in + gmr.d_out)


# --------------------------------------------------------------------------- straight-line


def _num(v: float) -> str:
    return f"({float(v)!r})"


def _gmr_source(gmr: GMR, inputs: Sequence[str], outputs: Sequence[str], log_density: str) -> list[str]:
    """Straight-line Python computing one GMR query from local float variables.

    Only floats formatted with ``repr`` (exact round trip) and fixed variable names
    enter the source, so no data can inject code. U_j is lower triangular, so only its
    non-zero entries are emitted.
    """
    lines = []
    k, di, do = gmr.k, gmr.d_in, gmr.d_out
    for j in range(k):
        terms = []
        for r in range(di):
            lin = " + ".join(f"{_num(gmr.U[j, r, c])} * {inputs[c]}" for c in range(r + 1))
            lines.append(f"_z{r} = {lin} - {_num(gmr.Umu[j, r])}")
            terms.append(f"_z{r} * _z{r}")
        lines.append(f"_l{j} = {_num(gmr.log_norm[j])} - 0.5 * ({' + '.join(terms)})")
    ls = ", ".join(f"_l{j}" for j in range(k))
    lines.append(f"_best = max({ls})" if k > 1 else "_best = _l0")
    lines += [f"_h{j} = _exp(_l{j} - _best)" for j in range(k)]
    lines.append("_s = " + " + ".join(f"_h{j}" for j in range(k)))
    for i in range(do):
        parts = []
        for j in range(k):
            lin = " + ".join(f"{_num(gmr.A[j, i, c])} * {inputs[c]}" for c in range(di))
            parts.append(f"_h{j} * ({lin} + {_num(gmr.b[j, i])})")
        lines.append(f"{outputs[i]} = ({' + '.join(parts)}) / _s")
    lines.append(f"{log_density} = _best + _log(_s)")
    return lines


def _stabilizer_source(S: Stabilizer, d: int) -> list[str]:
    """One stabilised sub-step (the list form of :func:`list_stabilized_step`) as source."""
    P = S.P
    body = [f"e{i} = x{i} - {_num(S.target[i])}" for i in range(d)]
    body += [f"pe{i} = " + " + ".join(f"{_num(P[i, j])} * e{j}" for j in range(d)) for i in range(d)]
    body.append("V = " + " + ".join(f"e{i} * pe{i}" for i in range(d)))
    body += [
        f"if lp >= {_num(S.logp_in)}:",
        "    alpha = 1.0",
        "else:",
        f"    u = (lp - {_num(S.logp_out)}) / {_num(S.logp_in - S.logp_out)}",
        "    alpha = 0.0 if u <= 0.0 else (1.0 if u >= 1.0 else u * u * (3.0 - 2.0 * u))",
    ]
    if S.r_target > 0:
        half = _num(0.5 * S.r_target)
        body += [
            f"if V < {_num(S.r_target ** 2)}:",
            f"    u = ((_sqrt(V) if V > 0.0 else 0.0) - {half}) / {half}",
            "    alpha *= 0.0 if u <= 0.0 else u * u * (3.0 - 2.0 * u)",
        ]
    body += ["if alpha < 1.0:", f"    b = (1.0 - alpha) * {_num(S.kappa)}"]
    body += [f"    f{i} = alpha * f{i} - b * e{i}" for i in range(d)]
    body.append("gf = 2.0 * (" + " + ".join(f"pe{i} * f{i}" for i in range(d)) + ")")
    body += [
        f"viol = gf + {_num(S.gamma)} * V",
        "if viol > 0.0:",
        "    pp = " + " + ".join(f"pe{i} * pe{i}" for i in range(d)),
        "    if pp > 0.0:",
        "        c = viol / (2.0 * pp)",
    ]
    body += [f"        f{i} = f{i} - c * pe{i}" for i in range(d)]
    body += [f"        gf = -{_num(S.gamma)} * V", "h = remaining", "if gf < 0.0:"]
    body.append("    fpf = " + " + ".join(
        f"f{i} * ({' + '.join(f'{_num(P[i, j])} * f{j}' for j in range(d))})" for i in range(d)))
    body += [
        "    if fpf > 0.0:",
        "        hs = -gf / (2.0 * fpf)",
        "        if hs < h:",
        "            h = hs",
        f"if {_num(S.gamma)} * h > 1.0:",
        f"    h = {_num(1.0 / S.gamma)}",
    ]
    body += [f"x{i} = x{i} + h * f{i}" for i in range(d)]
    body += ["remaining -= h", "nsub += 1", f"if V == 0.0 or nsub >= {MAX_SUBSTEPS}:", "    break"]
    return body


_SOURCE_IDS = itertools.count()


def _compile_registered(src: str, name: str, namespace: dict) -> Callable:
    """exec ``src`` under a unique file name kept in ``linecache`` while the function lives,
    so tracebacks through generated code show its lines."""
    filename = f"<gmmkvs_ros rollout {next(_SOURCE_IDS)}>"
    lines = src.splitlines(keepends=True)
    # mtime None: linecache.checkcache leaves the entry alone (no file to re-stat)
    linecache.cache[filename] = (len(src), None, lines, filename)
    exec(compile(src, filename, "exec"), namespace)  # noqa: S102 - only repr(float) constants
    fn = namespace[name]
    weakref.finalize(fn, linecache.cache.pop, filename, None)
    return fn


def rollout_source(gmr: GMR, stabilizer: Stabilizer | None, target: np.ndarray) -> str:
    """Source of ``_rollout(x, dt, n_steps, tol2)`` with this model's constants inlined."""
    d = gmr.d_in
    xs = [f"x{i}" for i in range(d)]
    body = _gmr_source(gmr, xs, [f"f{i}" for i in range(d)], "lp")
    if stabilizer is not None:
        inner = ["remaining = dt", "nsub = 0", "while remaining > 0.0:"]
        inner += ["    " + ln for ln in body + _stabilizer_source(stabilizer, d)]
    else:
        inner = body + [f"x{i} = x{i} + dt * f{i}" for i in range(d)]
    tgt = [_num(v) for v in np.asarray(target, float)]
    tup = "(" + ", ".join(xs) + ",)"
    # products, not ** (float ** raises OverflowError where * gives inf)
    dist = " + ".join(f"(x{i} - {tgt[i]}) * (x{i} - {tgt[i]})" for i in range(d))
    src = ["def _rollout(x, dt, n_steps, tol2):", f"    {', '.join(xs)}, = x",
           f"    out = [{tup}]", "    append = out.append", "    for _ in range(n_steps):"]
    src += ["        " + ln for ln in inner]
    src += [f"        append({tup})", f"        if tol2 > 0.0 and {dist} <= tol2:",
            "            break", "    return out"]
    return "\n".join(src) + "\n"


@register("straight_line", lambda g, s: _n_madds(g) <= SOURCE_LIMIT, rel_tol=1e-9)
def compiled_rollout(gmr: GMR, stabilizer: Stabilizer | None, target: np.ndarray) -> Rollout:
    """The rollout as generated straight-line Python: no per-step calls, lists or numpy.

    Every number enters the source through ``repr(float)``, so the source holds nothing
    but arithmetic on the model's own constants. Used for small models (k * d_in *
    (d_in + d_out) <= :data:`SOURCE_LIMIT`), which is every model of the paper and the
    arm samples in Cartesian space; about 3 µs per step for k = 7, d = 2.
    """
    namespace = {"_exp": math.exp, "_log": math.log, "_sqrt": math.sqrt,
                 "__builtins__": {"max": max, "range": range}}
    return _compile_registered(rollout_source(gmr, stabilizer, target), "_rollout", namespace)


# --------------------------------------------------------------------------- one point


def list_stabilized_step(
    S: Stabilizer, field: Callable[[Sequence[float]], tuple[Sequence[float], float]]
) -> Callable[[list[float], float], list[float]]:
    """Stabilised Euler advance ``step(x, dt) -> x_next`` on Python floats.

    ``field(x) -> (f, log_density)`` is the learned velocity. The step is split into
    sub-steps h with V(x + h f) <= (1 - h gamma / 2) V(x) each (docs/stability.md), so
    V(step(x, dt)) <= V(x) exp(-gamma dt / 2) whatever the field.
    """
    t, P = S.target.tolist(), S.P.tolist()
    gamma, kappa = float(S.gamma), float(S.kappa)
    lp_in, lp_out, r_t = float(S.logp_in), float(S.logp_out), float(S.r_target)
    span, half_rt = lp_in - lp_out, 0.5 * r_t

    def smooth(u: float) -> float:
        return 0.0 if u <= 0.0 else (1.0 if u >= 1.0 else u * u * (3.0 - 2.0 * u))

    def dot(a, b):
        return sum([p * q for p, q in zip(a, b)])

    def step(x, dt):
        remaining, n = dt, 0
        while remaining > 0.0:
            f, lp = field(x)
            e = [xi - ti for xi, ti in zip(x, t)]
            pe = [dot(row, e) for row in P]
            V = dot(e, pe)
            alpha = 1.0 if lp >= lp_in else smooth((lp - lp_out) / span)
            if r_t > 0.0 and V < r_t * r_t:
                alpha *= smooth(((math.sqrt(V) if V > 0.0 else 0.0) - half_rt) / half_rt)
            if alpha < 1.0:
                b = (1.0 - alpha) * kappa
                f = [alpha * fi - b * ei for fi, ei in zip(f, e)]
            gf = 2.0 * dot(pe, f)  # dV/dt, must be <= -gamma V
            viol = gf + gamma * V
            if viol > 0.0:
                pp = dot(pe, pe)
                if pp > 0.0:
                    c = viol / (2.0 * pp)
                    f = [fi - c * pi for fi, pi in zip(f, pe)]
                    gf = -gamma * V
            h = remaining
            if gf < 0.0:
                fpf = dot(f, [dot(row, f) for row in P])
                if fpf > 0.0 and -gf / (2.0 * fpf) < h:
                    h = -gf / (2.0 * fpf)  # keeps V(x + h f) <= V + h gf / 2
            if gamma * h > 1.0:
                h = 1.0 / gamma
            x = [xi + h * fi for xi, fi in zip(x, f)]
            remaining -= h
            n += 1
            if V == 0.0 or n >= MAX_SUBSTEPS:
                break
        return x

    return step


def _stepping_rollout(step: Callable[[list[float], float], list[float]], target: np.ndarray) -> Rollout:
    tgt = target.tolist()

    def rollout(x0, dt, n_steps, tol2):
        cur = list(x0)
        out = [cur]
        for _ in range(int(n_steps)):
            cur = step(cur, dt)
            out.append(cur)
            if tol2 > 0.0 and sum([(a - b) * (a - b) for a, b in zip(cur, tgt)]) <= tol2:
                break
        return out

    return rollout


@register("one_point", lambda g, s: True, rel_tol=1e-9)
def one_point_rollout(gmr: GMR, stabilizer: Stabilizer | None, target: np.ndarray) -> Rollout:
    """numpy one-point GMR (:meth:`GMR.predict_one`) with the stabiliser on Python floats:
    for models too large for the straight-line variant (e.g. 6 joints, k >= 9)."""
    def field(x, _p=gmr.predict_one, _a=np.asarray):
        y, lp = _p(_a(x, float))
        return y.tolist(), lp

    if stabilizer is not None:
        step = list_stabilized_step(stabilizer, field)
    else:
        def step(x, dt):
            return [xi + dt * fi for xi, fi in zip(x, field(x)[0])]
    return _stepping_rollout(step, target)


# --------------------------------------------------------------------------- reference


def _numpy_step(gmr: GMR, S: Stabilizer | None, x: np.ndarray, dt: float) -> np.ndarray:
    if S is None:
        return x + dt * gmr.predict(x[None])[0]
    remaining, n = dt, 0
    while remaining > 0.0:
        X = x[None]
        F, lp = gmr.predict(X, return_log_density=True)
        f = S.apply(X, F, lp)
        h = min(remaining, float(S.max_step(X, f)[0]))
        e = x - S.target
        V = float(e @ S.P @ e)
        x = x + h * f[0]
        remaining -= h
        n += 1
        if V == 0.0 or n >= MAX_SUBSTEPS:
            break
    return x


@register("numpy", lambda g, s: True, rel_tol=0.0)
def numpy_rollout(gmr: GMR, stabilizer: Stabilizer | None, target: np.ndarray) -> Rollout:
    """The reference: vectorised GMR and stabiliser maths on one point per sub-step."""
    tgt = np.asarray(target, float)

    def rollout(x0, dt, n_steps, tol2):
        x = np.asarray(x0, float)
        out = [x]
        with np.errstate(all="ignore"):  # a diverging plain field becomes inf, as elsewhere
            for _ in range(int(n_steps)):
                x = _numpy_step(gmr, stabilizer, x, dt)
                out.append(x)
                e = x - tgt
                if tol2 > 0.0 and float(e @ e) <= tol2:
                    break
        return out

    return rollout
