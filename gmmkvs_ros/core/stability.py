"""Convergence guarantee for state-mode rollouts (see docs/stability.md).

The learned field f(x) (GMR of xdot given x) is wrapped in three steps:

1. *Blend* into the stable linear system ``-kappa (x - x*)`` where the data say
   nothing: away from every mixture component (squared Mahalanobis distance to the
   nearest component above ``r_in**2``, fully linear beyond ``r_out**2``) and inside a
   small ball around the target (so the field vanishes at x*).
2. *Lyapunov correction* in the style of CLF-DM (Khansari-Zadeh & Billard, 2014) with
   the quadratic Lyapunov function V(x) = (x - x*)^T P (x - x*): where the blended field
   decreases V slower than ``dV/dt <= -gamma V`` the minimum-norm change that restores
   the inequality is added (the closed-form solution of the one-constraint QP).
   Elsewhere the field is left exactly as learned.
3. *Discrete safety*: rollouts take Euler sub-steps no longer than the one that keeps
   V(x + h f) <= (1 - h gamma / 2) V(x), so the discrete rollout inherits the decay.

P is fitted to the demonstrations (fewest, smallest violations of dV/dt < 0), gamma
and kappa are read off the demonstrations' own decay rates.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import minimize

__all__ = ["Stabilizer", "fit_stabilizer", "StabilityError"]


class StabilityError(ValueError):
    """Stabiliser parameters are invalid (not positive definite, not finite...)."""


def _smoothstep(u: float) -> float:
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


@dataclasses.dataclass(frozen=True)
class Stabilizer:
    """Parameters of the stabilised field (all in data units).

    Attributes
    ----------
    target : ndarray, shape (d,)
        Attractor x*.
    P : ndarray, shape (d, d)
        Symmetric positive definite matrix of V(x) = e^T P e, e = x - x*.
    gamma : float
        Guaranteed exponential decay rate of V (1/s).
    kappa : float
        Gain of the linear fallback system -kappa e (1/s); kappa >= gamma / 2.
    r_in, r_out : float
        Mahalanobis radii (to the nearest component) where blending into the linear
        system starts and where it is complete.
    r_target : float
        P-norm radius around x* inside which the field blends into -kappa e (0 disables).
    """

    target: np.ndarray
    P: np.ndarray
    gamma: float
    kappa: float
    r_in: float
    r_out: float
    r_target: float

    def __post_init__(self) -> None:
        t = np.asarray(self.target, float)
        P = np.asarray(self.P, float)
        d = t.shape[0] if t.ndim == 1 else -1
        if t.ndim != 1 or P.shape != (d, d):
            raise StabilityError(f"stabiliser shapes inconsistent: target {t.shape}, P {P.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(P))):
            raise StabilityError("stabiliser parameters contain NaN or inf")
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12):
            raise StabilityError("stabiliser P must be symmetric")
        if np.linalg.eigvalsh(P).min() <= 0:
            raise StabilityError("stabiliser P must be positive definite")
        for name in ("gamma", "kappa", "r_in", "r_out", "r_target"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise StabilityError(f"stabiliser {name} must be finite and >= 0, got {v}")
        if self.gamma <= 0 or self.kappa < self.gamma / 2:
            raise StabilityError("stabiliser needs gamma > 0 and kappa >= gamma / 2")
        if self.r_out <= self.r_in:
            raise StabilityError("stabiliser needs r_out > r_in")
        object.__setattr__(self, "target", t)
        object.__setattr__(self, "P", 0.5 * (P + P.T))

    # ---------------------------------------------------------------- numpy form
    def apply(self, X: np.ndarray, F: np.ndarray, min_maha: np.ndarray) -> np.ndarray:
        """Stabilised velocities for many states.

        Parameters
        ----------
        X : ndarray, shape (m, d)
        F : ndarray, shape (m, d)
            Learned (GMR) velocities at X.
        min_maha : ndarray, shape (m,)
            Squared Mahalanobis distance of each X to the nearest component.

        Returns
        -------
        ndarray, shape (m, d)
        """
        E = np.asarray(X, float) - self.target
        PE = E @ self.P
        V = np.einsum("ij,ij->i", E, PE)
        alpha = self._alpha_np(np.sqrt(np.maximum(min_maha, 0.0)), np.sqrt(np.maximum(V, 0.0)))
        Fb = alpha[:, None] * F - (1.0 - alpha)[:, None] * self.kappa * E
        G = 2.0 * PE
        viol = np.einsum("ij,ij->i", G, Fb) + self.gamma * V
        gg = np.einsum("ij,ij->i", G, G)
        mask = (viol > 0) & (gg > 0)
        out = Fb.copy()
        out[mask] -= (viol[mask] / gg[mask])[:, None] * G[mask]
        return out

    def _alpha_np(self, r: np.ndarray, rv: np.ndarray) -> np.ndarray:
        u = np.clip((self.r_out - r) / (self.r_out - self.r_in), 0.0, 1.0)
        a = u * u * (3.0 - 2.0 * u)
        if self.r_target > 0:
            w = np.clip((rv - 0.5 * self.r_target) / (0.5 * self.r_target), 0.0, 1.0)
            a = a * w * w * (3.0 - 2.0 * w)
        return a

    # ---------------------------------------------------------------- scalar form
    def scalar_step(
        self, field: Callable[[Sequence[float]], tuple[list[float], float]]
    ) -> Callable[[list[float], float], list[float]]:
        """Pure-Python stabilised Euler advance ``step(x, dt) -> x_next``.

        Takes as many sub-steps as needed so every one satisfies
        V(x + h f) <= (1 - h gamma / 2) V(x) (docs/stability.md), i.e. the rollout
        state after ``dt`` has V at most V(x) exp(-gamma dt / 2).
        """
        t = self.target.tolist()
        P = self.P.tolist()
        d = len(t)
        gamma, kappa = float(self.gamma), float(self.kappa)
        r_in, r_out, r_t = float(self.r_in), float(self.r_out), float(self.r_target)
        span = r_out - r_in
        rng = range(d)
        max_sub = 10000

        def velocity(x):
            f, mm = field(x)
            e = [x[i] - t[i] for i in rng]
            pe = [sum(P[i][j] * e[j] for j in rng) for i in rng]
            V = sum(e[i] * pe[i] for i in rng)
            a = _smoothstep((r_out - math.sqrt(mm if mm > 0 else 0.0)) / span)
            if r_t > 0:
                a *= _smoothstep((math.sqrt(V if V > 0 else 0.0) - 0.5 * r_t) / (0.5 * r_t))
            if a < 1.0:
                b = (1.0 - a) * kappa
                f = [a * f[i] - b * e[i] for i in rng]
            gf = 2.0 * sum(pe[i] * f[i] for i in rng)
            viol = gf + gamma * V
            if viol > 0:
                gg = 4.0 * sum(v * v for v in pe)
                if gg > 0:
                    c = 2.0 * viol / gg
                    f = [f[i] - c * pe[i] for i in rng]
                    gf = -gamma * V
            return f, pe, V, gf

        def step(x, dt):
            remaining = dt
            n = 0
            while remaining > 0.0:
                f, pe, V, gf = velocity(x)
                fpf = sum(f[i] * sum(P[i][j] * f[j] for j in rng) for i in rng)
                h = remaining
                if fpf > 0.0 and gf < 0.0:
                    h_safe = -gf / (2.0 * fpf)  # keeps V(x + h f) <= V + h gf / 2
                    if h_safe < h:
                        h = h_safe
                if gamma * h > 1.0:
                    h = 1.0 / gamma
                x = [x[i] + h * f[i] for i in rng]
                remaining -= h
                n += 1
                if V == 0.0 or n >= max_sub:
                    break
            return x

        return step


def fit_stabilizer(
    positions: Sequence[np.ndarray],
    velocities: Sequence[np.ndarray],
    target: np.ndarray,
    *,
    min_decay_fraction: float = 0.1,
    r_in: float | None = None,
    r_out: float | None = None,
    target_fraction: float = 0.02,
    d_in: int | None = None,
    max_samples: int = 4000,
    random_state: int | None = 0,
) -> Stabilizer:
    """Fit V = e^T P e to the demonstrations and read gamma, kappa off them.

    Parameters
    ----------
    positions, velocities : sequences of ndarray, shapes (n_i, d)
        The demonstrations the model was fitted to.
    target : ndarray, shape (d,)
    min_decay_fraction : float in (0, 1]
        gamma = this fraction times the median decay rate -dV/dt / V of the
        demonstrations; samples decaying slower are the only ones corrected.
    r_in, r_out : float, optional
        Mahalanobis blending radii; default sqrt(chi2_0.999(d)) and that + 2.
    target_fraction : float >= 0
        r_target = this fraction of the median P-norm distance of the demonstration
        starts to the target.
    max_samples : int
        Subsample size for fitting P.

    Returns
    -------
    Stabilizer
    """
    from scipy.stats import chi2

    target = np.asarray(target, float)
    d = target.shape[0]
    X = np.concatenate([np.asarray(p, float) for p in positions])
    F = np.concatenate([np.asarray(v, float) for v in velocities])
    E = X - target
    en = np.linalg.norm(E, axis=1)
    fn = np.linalg.norm(F, axis=1)
    keep = (en > 1e-3 * max(np.median(en), 1e-300)) & (fn > 0.05 * max(np.median(fn), 1e-300))
    if keep.sum() < d + 1:
        keep = (en > 0) & (fn > 0)
    E, F = E[keep], F[keep]
    if E.shape[0] > max_samples:
        idx = np.random.default_rng(random_state).choice(E.shape[0], max_samples, replace=False)
        E, F = E[idx], F[idx]
    P = _fit_P(E, F) if E.shape[0] else np.eye(d)

    if E.shape[0]:
        V = np.einsum("ij,jk,ik->i", E, P, E)
        rate = -2.0 * np.einsum("ij,jk,ik->i", E, P, F) / V
        pos = rate[rate > 0]
        med = float(np.median(pos)) if pos.size else 1.0
    else:
        med = 1.0
    if not math.isfinite(med) or med <= 0:
        med = 1.0
    gamma = min_decay_fraction * med
    kappa = max(0.5 * med, 0.5 * gamma)
    dd = int(d_in if d_in is not None else d)
    if r_in is None:
        r_in = float(math.sqrt(chi2.ppf(0.999, dd)))
    if r_out is None:
        r_out = r_in + 2.0
    starts = np.array([np.asarray(p, float)[0] - target for p in positions])
    vstart = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", starts, P, starts), 0.0))
    r_target = float(target_fraction * np.median(vstart)) if vstart.size else 0.0
    return Stabilizer(target=target, P=P, gamma=float(gamma), kappa=float(kappa),
                      r_in=float(r_in), r_out=float(r_out), r_target=r_target)


def _fit_P(E: np.ndarray, F: np.ndarray) -> np.ndarray:
    """P = L L^T (trace-normalised) minimising the mean squared positive part of the
    cosine between P e and f, i.e. demonstrations moving *up* the Lyapunov function."""
    d = E.shape[1]
    tril = np.tril_indices(d)
    en = E / np.linalg.norm(E, axis=1, keepdims=True)
    fn = F / np.linalg.norm(F, axis=1, keepdims=True)

    def unpack(theta):
        L = np.zeros((d, d))
        L[tril] = theta
        P = L @ L.T + 1e-6 * np.eye(d)
        return P / np.trace(P) * d

    def cost(theta):
        P = unpack(theta)
        pe = en @ P
        pf = fn @ P
        num = np.einsum("ij,ij->i", pe, fn)
        den = np.sqrt(np.einsum("ij,ij->i", pe, en) * np.einsum("ij,ij->i", pf, fn))
        c = num / den
        return float(np.mean(np.maximum(c + 0.05, 0.0) ** 2))

    x0 = np.eye(d)[tril]
    best = minimize(cost, x0, method="Nelder-Mead" if d <= 2 else "Powell",
                    options={"maxiter": 2000, "xatol": 1e-4, "fatol": 1e-7} if d <= 2 else {"maxiter": 4000})
    P = unpack(best.x) if best.fun <= cost(x0) else unpack(x0)
    w, Q = np.linalg.eigh(P)
    w = np.maximum(w, 1e-3 * w.max())  # keep P well conditioned: V must bound |e|^2
    P = (Q * w) @ Q.T
    return 0.5 * (P + P.T)
