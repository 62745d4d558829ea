"""Convergence of state-mode rollouts: a proven per-step decay of V (docs/stability.md).

The bound is asymptotic: with the learned gamma it can take many demonstration durations
to come within a tolerance (docs/stability.md gives the measured horizon).

The learned field f(x) (GMR of xdot given x) is wrapped in three steps:

1. *Blend* into the stable linear system ``-kappa (x - x*)`` where the data say
   nothing: where the mixture's input density log p(x) falls below every
   demonstrated sample's (``logp_in``; fully linear below ``logp_out``), and inside a
   small ball around the target (so the field vanishes at x*).
2. *Lyapunov correction* in the style of CLF-DM (Khansari-Zadeh & Billard, 2014) with
   the quadratic Lyapunov function V(x) = (x - x*)^T P (x - x*): where the blended field
   decreases V slower than ``dV/dt <= -gamma V`` the minimum-norm change that restores
   the inequality is added (the closed-form solution of the one-constraint QP).
   Elsewhere the field is left exactly as learned.
3. *Discrete safety*: rollouts take Euler sub-steps no longer than the one that keeps
   V(x + h f) <= (1 - h gamma / 2) V(x), so the discrete rollout inherits the decay
   (:meth:`Stabilizer.max_step`; the rollout loops are in :mod:`gmmkvs_ros.learning.rollout`).

P is fitted to the demonstrations (fewest, smallest violations of dV/dt < 0), gamma
and kappa are read off the demonstrations' own decay rates.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
from scipy.optimize import minimize
from gmmkvs_ros.errors import LearningError

__all__ = ["Stabilizer", "fit_stabilizer", "StabilityError", "MAX_SUBSTEPS"]

#: Sub-steps per output step at most (the bound of docs/stability.md is far lower).
MAX_SUBSTEPS = 10000


class StabilityError(LearningError, ValueError):
    """Stabiliser parameters are invalid (not positive definite, not finite...)."""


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
        Proven exponential decay rate of V (1/s); asymptotic, see docs/stability.md.
    kappa : float
        Gain of the linear fallback system -kappa e (1/s); kappa >= gamma / 2.
    logp_in, logp_out : float
        Input log densities where blending into the linear system starts (at or below
        the least likely demonstrated sample) and where it is complete.
    r_target : float
        P-norm radius around x* inside which the field blends into -kappa e (0 disables).
    """

    target: np.ndarray
    P: np.ndarray
    gamma: float
    kappa: float
    logp_in: float
    logp_out: float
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
        for name in ("gamma", "kappa", "logp_in", "logp_out", "r_target"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise StabilityError(f"stabiliser {name} must be finite, got {v}")
        if self.r_target < 0:
            raise StabilityError("stabiliser r_target must be >= 0")
        if self.gamma <= 0 or self.kappa < self.gamma / 2:
            raise StabilityError("stabiliser needs gamma > 0 and kappa >= gamma / 2")
        if self.logp_out >= self.logp_in:
            raise StabilityError("stabiliser needs logp_out < logp_in")
        object.__setattr__(self, "target", t)
        object.__setattr__(self, "P", 0.5 * (P + P.T))

    # ---------------------------------------------------------------- numpy form
    def apply(self, X: np.ndarray, F: np.ndarray, log_density: np.ndarray) -> np.ndarray:
        """Stabilised velocities for many states.

        Parameters
        ----------
        X : ndarray, shape (m, d)
        F : ndarray, shape (m, d)
            Learned (GMR) velocities at X.
        log_density : ndarray, shape (m,)
            log p(x) of the mixture's input marginal at X.

        Returns
        -------
        ndarray, shape (m, d)
        """
        E = np.asarray(X, float) - self.target
        PE = E @ self.P
        V = np.einsum("ij,ij->i", E, PE)
        alpha = self.blend_weight(np.asarray(log_density, float), V)
        Fb = alpha[:, None] * F - (1.0 - alpha)[:, None] * self.kappa * E
        G = 2.0 * PE
        viol = np.einsum("ij,ij->i", G, Fb) + self.gamma * V
        gg = np.einsum("ij,ij->i", G, G)
        mask = (viol > 0) & (gg > 0)
        out = Fb.copy()
        out[mask] -= (viol[mask] / gg[mask])[:, None] * G[mask]
        return out

    def blend_weight(self, log_density: np.ndarray, V: np.ndarray) -> np.ndarray:
        """Weight alpha in [0, 1] of the learned field (1 = untouched by blending).

        Parameters
        ----------
        log_density : ndarray, shape (m,)
        V : ndarray, shape (m,)
            Lyapunov values e^T P e.
        """
        u = np.clip((log_density - self.logp_out) / (self.logp_in - self.logp_out), 0.0, 1.0)
        a = u * u * (3.0 - 2.0 * u)
        rv = np.sqrt(np.maximum(V, 0.0))
        if self.r_target > 0:
            w = np.clip((rv - 0.5 * self.r_target) / (0.5 * self.r_target), 0.0, 1.0)
            a = a * w * w * (3.0 - 2.0 * w)
        return a

    def max_step(self, X: np.ndarray, F: np.ndarray) -> np.ndarray:
        """Longest Euler sub-step that keeps the discrete decay (docs/stability.md).

        With g = 2 P e and the stabilised velocity f, V(x + h f) = V + h g.f + h^2 f^T P f;
        h <= -g.f / (2 f^T P f) keeps V(x + h f) <= V + h g.f / 2 <= (1 - h gamma / 2) V,
        and h <= 1 / gamma keeps the factor positive.

        Parameters
        ----------
        X : ndarray, shape (m, d)
        F : ndarray, shape (m, d)
            Stabilised velocities at X (:meth:`apply`).

        Returns
        -------
        ndarray, shape (m,)
            Sub-step bound in seconds (``1 / gamma`` where V does not bound it).
        """
        E = np.asarray(X, float) - self.target
        gf = 2.0 * np.einsum("ij,ij->i", E @ self.P, F)
        fpf = np.einsum("ij,ij->i", F @ self.P, F)
        h = np.full(gf.shape, 1.0 / self.gamma)
        mask = (gf < 0.0) & (fpf > 0.0)
        h[mask] = np.minimum(h[mask], -gf[mask] / (2.0 * fpf[mask]))
        return h


def fit_stabilizer(
    positions: Sequence[np.ndarray],
    velocities: Sequence[np.ndarray],
    target: np.ndarray,
    log_density: np.ndarray,
    *,
    min_decay_fraction: float = 0.1,
    margin_sigma: float = 2.0,
    target_fraction: float = 0.01,
    max_samples: int = 4000,
    random_state: int | None = 0,
) -> Stabilizer:
    """Fit V = e^T P e to the demonstrations and read gamma, kappa off them.

    Parameters
    ----------
    positions, velocities : sequences of ndarray, shapes (n_i, d)
        The demonstrations the model was fitted to.
    target : ndarray, shape (d,)
    log_density : ndarray, shape (N,)
        Input log density log p(x) of the learned mixture at every demonstrated sample
        (rows of the concatenated positions).
    min_decay_fraction : float in (0, 1]
        gamma = this fraction times the median decay rate -dV/dt / V of the
        demonstrations; samples decaying slower are the only ones corrected.
    margin_sigma : float > 0
        Width of the blending band: logp_in = min(log_density) - 1 and
        logp_out = logp_in - (r0 + margin_sigma)^2 / 2 + r0^2 / 2, r0^2 = chi2_0.999(d),
        i.e. about ``margin_sigma`` standard deviations beyond the least likely sample.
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
    r0 = float(math.sqrt(chi2.ppf(0.999, d)))
    lpd = np.asarray(log_density, float)
    logp_in = float(np.min(lpd)) - 1.0
    logp_out = logp_in - 0.5 * ((r0 + margin_sigma) ** 2 - r0 ** 2)
    starts = np.array([np.asarray(p, float)[0] - target for p in positions])
    vstart = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", starts, P, starts), 0.0))
    r_target = float(target_fraction * np.median(vstart)) if vstart.size else 0.0
    return Stabilizer(target=target, P=P, gamma=float(gamma), kappa=float(kappa),
                      logp_in=logp_in, logp_out=logp_out, r_target=r_target)


def _fit_P(E: np.ndarray, F: np.ndarray, margin: float = 0.05) -> np.ndarray:
    """P = L L^T, trace d, minimising mean(max(0, cos(P e, f) + margin)^2).

    The cosine is taken with Euclidean norms of e and f and trace(P) is fixed, so P
    cannot lower the cost by becoming degenerate; it only rotates and stretches the
    level sets of V to fit the demonstrated directions of motion. The identity (V =
    squared distance) is the start and is kept unless the fit is strictly better.
    """
    d = E.shape[1]
    tril = np.tril_indices(d)
    en = E / np.linalg.norm(E, axis=1, keepdims=True)
    fn = F / np.linalg.norm(F, axis=1, keepdims=True)

    def unpack(theta):
        L = np.zeros((d, d))
        L[tril] = theta
        P = L @ L.T + 1e-9 * np.eye(d)
        return P / np.trace(P) * d

    # cos(P e_i, f_i) = <vec(P), vec(e_i f_i^T)>: one (n, d*d) matrix built once makes each
    # of Powell's tens of thousands of cost evaluations a single mat-vec.
    outer = (en[:, :, None] * fn[:, None, :]).reshape(en.shape[0], d * d)

    def cost(theta):
        c = outer @ unpack(theta).ravel()
        return float(np.mean(np.maximum(c + margin, 0.0) ** 2))

    x0 = np.eye(d)[tril]
    c0 = cost(x0)
    P = unpack(x0)
    if c0 > 0.0:
        res = minimize(cost, x0, method="Powell", options={"maxiter": 3000, "xtol": 1e-4, "ftol": 1e-8})
        if res.fun < c0:
            P = unpack(res.x)
    w, Q = np.linalg.eigh(P)
    w = np.maximum(w, 1e-2 * w.max())  # keep P well conditioned: V must bound |e|^2
    P = (Q * w) @ Q.T
    return 0.5 * (P + P.T)
