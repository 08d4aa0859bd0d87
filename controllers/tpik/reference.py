"""The readable numpy reference of the regularized pseudo-inverse and of the TPIK recursion.

Paper eq. 3 (the task-priority inverse kinematics, "R-min" sequence) with the regularized
pseudo-inverse ``X^{#,A,Q}`` that the paper leaves out, exactly as ``docs/tpik.md`` (sections 3
and 4) states it. It favours clarity over speed: the compiled solver
(:class:`controllers.tpik.TPIKSolver`, the default everywhere) computes the same ``ydot`` about
30x faster, and the tests compare the two with a tolerance.

Two entry points: :func:`regularized_pinv` (checked) and :func:`tpik_recursion` (on levels
already checked by :func:`controllers.tpik.solver.check_levels`); ``solve_tpik(...,
backend="reference")`` and ``TPIKSolver(..., backend="reference")`` call the latter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controllers._linalg import SINGULAR_VALUE_CUTOFF
from controllers.tpik._kernels.recursion import BUDGET_FLOOR

__all__ = ["regularized_pinv", "tpik_recursion"]


def check_regularization(lam: float, theta: float, eta: float | None = None,
                         where: str = "") -> None:
    """ValueError unless ``lam >= 0``, ``theta > 0`` and ``eta >= 0`` (finite)."""
    if not (math.isfinite(lam) and lam >= 0.0):
        raise ValueError(f"lam must be finite and >= 0{where}, got {lam!r}")
    if not (math.isfinite(theta) and theta > 0.0):
        raise ValueError(f"theta must be finite and > 0{where}, got {theta!r}")
    if eta is not None and not (math.isfinite(eta) and eta >= 0.0):
        raise ValueError(f"eta must be finite and >= 0, got {eta!r}")


def bell(s: np.ndarray, lam: float, theta: float) -> np.ndarray:
    """The bell-shaped damping of the regularized inverse (``docs/tpik.md`` section 3):
    ``lam 0.5 (1 + cos(pi s / theta))`` for ``s <= theta``, 0 above."""
    return np.where(s <= theta, lam * 0.5 * (1.0 + np.cos(np.pi * np.minimum(s / theta, 1.0))),
                    0.0)


def _regularized_inverse(M: np.ndarray, lam: float, theta: float) -> np.ndarray:
    """Singular-value-oriented damped inverse of M (``docs/tpik.md`` section 3, step 2).

    ``s_i+ = s_i / (s_i^2 + p_i)`` with the bell-shaped damping
    ``p_i = lam * 0.5 * (1 + cos(pi * s_i / theta))`` for ``s_i <= theta`` (0 above), and
    ``s_i+ = 0`` for ``s_i <= 1e-8``."""
    U, s, Vt = np.linalg.svd(M)
    p = bell(s, lam, theta)
    keep = s > SINGULAR_VALUE_CUTOFF
    s_plus = np.zeros_like(s)
    s_plus[keep] = s[keep] / (s[keep] ** 2 + p[keep])
    return (Vt.T * s_plus) @ U.T


def _pinv(X: np.ndarray, a: np.ndarray, Q: np.ndarray | None, lam: float, theta: float,
          eta: float, R: np.ndarray | None = None) -> np.ndarray:
    """``X^{#,A,Q}``; ``R`` (given with Q) replaces ``I - Q`` in the control-direction term."""
    XtA = X.T * a  # X^T A
    M = XtA @ X  # X^T A X
    if Q is not None:
        if R is None:
            R = np.eye(X.shape[1]) - Q
        M = M + eta * (R.T @ R)
    return _regularized_inverse(M, lam, theta) @ (XtA * a)  # M+ X^T A A


def regularized_pinv(X, a, Q, *, lam: float = 1e-4, theta: float = 1e-2,
                     eta: float = 10.0) -> np.ndarray:
    """Regularized pseudo-inverse ``X^{#,A,Q}`` (``docs/tpik.md`` section 3; Simetti & Casalino
    2016).

    ``M = X^T A X + eta (I - Q)^T (I - Q)`` is inverted with the bell-shaped singular-value
    damping (``lam``, ``theta``) and ``X^{#,A,Q} = M+ X^T A A``. With ``Q = I`` the
    control-direction term vanishes.

    Args:
        X: (m, n) matrix.
        a: (m,) activation vector (diagonal of A), entries in [0, 1]; a scalar is broadcast.
        Q: (n, n) matrix (the projector-like product of the higher levels).
        lam, theta: damping magnitude and the singular-value threshold where it starts.
        eta: weight of the control-direction regularization.

    Returns:
        (n, m) array.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or not np.isfinite(X).all():
        raise ValueError(f"X must be a finite 2-D array, got shape {X.shape}")
    m, n = X.shape
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(m, float(a))
    if a.shape != (m,) or not np.isfinite(a).all() or (a < 0).any() or (a > 1).any():
        raise ValueError(f"activation must be {m} finite values in [0, 1], got {a}")
    Q = np.asarray(Q, dtype=np.float64)
    if Q.shape != (n, n) or not np.isfinite(Q).all():
        raise ValueError(f"Q must be a finite ({n}, {n}) array, got shape {Q.shape}")
    check_regularization(float(lam), float(theta), float(eta))
    return _pinv(X, a, Q, float(lam), float(theta), float(eta))


def _saturate(d: np.ndarray, budget: np.ndarray) -> np.ndarray:
    """``Sat`` of ``docs/tpik.md`` section 4: one factor for the whole increment (direction
    preserving) so that every component stays inside its remaining budget."""
    mag = np.abs(d)
    over = mag > budget
    if not np.any(over):
        return d
    return d * np.min(budget[over] / mag[over])


def tpik_recursion(levels: Sequence, *, lam: float, theta: float, eta: float,
                   damping_level: bool, velocity_limits: np.ndarray | None,
                   eta_weights: Sequence[float] | None = None) -> np.ndarray:
    """Paper eq. 3 (``docs/tpik.md`` section 4) on checked levels ``(a, J, xbar, lam_k,
    theta_k)`` (``lam_k``/``theta_k`` None: the solver-wide values)::

        rho = 0, Q = I
        for each level k (highest priority first):
            X   = J_k Q
            W   = X X^{#,A_k,Q}
            P   = X^{#,A_k,I}
            rho = rho + Sat(Q P W (xbar_k - J_k rho))
            Q   = Q (I - P X)
        damping level: J = I, A = I, xbar = 0
        ydot = rho

    ``eta_weights`` (one per level, None: all 1): the control-direction term of ``X^{#,A_k,Q}``
    uses ``D = sum_{j<k} w_j (Q_{j-1} - Q_j)`` instead of ``I - Q`` (its value when every
    ``w_j = 1``): a level below level j pays ``eta w_j^2`` for the directions level j takes
    (``docs/tpik.md`` section 3).
    """
    n = levels[0][1].shape[1]
    eye = np.eye(n)
    rho = np.zeros(n)
    Q = eye.copy()
    limits = velocity_limits
    budget = None if limits is None else limits.copy()
    weights = [1.0] * len(levels) if eta_weights is None else [float(w) for w in eta_weights]
    weighted = any(w != 1.0 for w in weights)
    D = np.zeros((n, n)) if weighted else None
    todo = [(lv[0], lv[1], lv[2], lv[3], lv[4], w) for lv, w in zip(levels, weights, strict=True)]
    if damping_level:
        todo.append((np.ones(n), eye, np.zeros(n), None, None, 1.0))
    for a, J, xbar, lam_k, theta_k, w_k in todo:
        if not np.any(a > 0.0):
            continue  # an inactive level changes neither rho nor Q
        lam_k = lam if lam_k is None else lam_k
        theta_k = theta if theta_k is None else theta_k
        X = J @ Q
        W = X @ _pinv(X, a, Q, lam_k, theta_k, eta, D)
        P = _pinv(X, a, None, lam_k, theta_k, eta)
        d = Q @ (P @ (W @ (xbar - J @ rho)))
        if budget is not None:
            d = _saturate(d, budget)
            budget = np.maximum(budget - np.abs(d), BUDGET_FLOOR * limits)
        rho = rho + d
        Q_next = Q @ (eye - P @ X)
        if D is not None:
            D = D + w_k * (Q - Q_next)  # this level's share of I - Q, weighted
        Q = Q_next
    if limits is not None:
        rho = _saturate(rho, limits)
    return rho
