"""Regularized pseudo-inverse and the TPIK solver: the readable pure-numpy reference.

Implements paper eq. 3 (the task-priority inverse kinematics, "R-min" sequence) with the
regularized pseudo-inverse ``X^{#,A,Q}`` that the paper leaves out, exactly as stated in
``TPIK.md`` sections 3-4. This module favours clarity over speed; :mod:`controllers._fast`
holds the compiled path (:class:`controllers.TPIKSolver`), which the tests compare against
this one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

__all__ = [
    "LevelData",
    "SINGULAR_VALUE_CUTOFF",
    "BUDGET_FLOOR",
    "regularized_pinv",
    "solve_tpik",
]

#: singular values of M at or below this count as zero (their s+ is 0)
SINGULAR_VALUE_CUTOFF = 1e-8
#: the velocity budget never shrinks below this fraction of the original bound (Sat)
BUDGET_FLOOR = 0.1


class LevelData(NamedTuple):
    """One priority level: stacked activations, Jacobian and reference rate of its tasks.

    ``lam``/``theta`` override the solver-wide regularization for this level (None: use the
    solver's), e.g. the manipulability level uses ``lam=1e-6, theta=1e-4``."""

    activation: np.ndarray  # (m,) diagonal of A_k, entries in [0, 1]
    jacobian: np.ndarray  # (m, n)
    reference_rate: np.ndarray  # (m,) xbar_k
    lam: float | None = None
    theta: float | None = None


def _check_reg(lam: float, theta: float, eta: float | None = None, where: str = "") -> None:
    if not (math.isfinite(lam) and lam >= 0.0):
        raise ValueError(f"lam must be finite and >= 0{where}, got {lam!r}")
    if not (math.isfinite(theta) and theta > 0.0):
        raise ValueError(f"theta must be finite and > 0{where}, got {theta!r}")
    if eta is not None and not (math.isfinite(eta) and eta >= 0.0):
        raise ValueError(f"eta must be finite and >= 0, got {eta!r}")


def _check_activation(a, m: int, where: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise ValueError(f"activation{where} must have shape ({m},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"activation{where} must be finite")
    if np.any(arr < 0.0) or np.any(arr > 1.0):
        raise ValueError(f"activation{where} must lie in [0, 1], got {arr}")
    return arr


def _check_matrix(x, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    bad = arr.ndim != 2 or any(
        s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)
    )
    if bad:
        want = "(" + ", ".join("m" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must be a 2-D array of shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _regularized_inverse(M: np.ndarray, lam: float, theta: float) -> np.ndarray:
    """Singular-value-oriented damped inverse of M (TPIK.md section 3, step 2).

    ``s_i+ = s_i / (s_i^2 + p_i)`` with the bell-shaped damping
    ``p_i = lam * 0.5 * (1 + cos(pi * s_i / theta))`` for ``s_i <= theta`` (0 above), and
    ``s_i+ = 0`` for ``s_i <= 1e-8``."""
    U, s, Vt = np.linalg.svd(M)
    p = np.where(s <= theta, lam * 0.5 * (1.0 + np.cos(np.pi * np.minimum(s / theta, 1.0))), 0.0)
    keep = s > SINGULAR_VALUE_CUTOFF
    s_plus = np.zeros_like(s)
    s_plus[keep] = s[keep] / (s[keep] ** 2 + p[keep])
    return (Vt.T * s_plus) @ U.T


def _pinv_unchecked(
    X: np.ndarray, a: np.ndarray, Q: np.ndarray | None, lam: float, theta: float, eta: float
) -> np.ndarray:
    XtA = X.T * a  # X^T A
    M = XtA @ X  # X^T A X
    if Q is not None:
        R = np.eye(X.shape[1]) - Q
        M = M + eta * (R.T @ R)
    return _regularized_inverse(M, lam, theta) @ (XtA * a)  # M+ X^T A A


def regularized_pinv(
    X,
    a,
    Q,
    *,
    lam: float = 1e-4,
    theta: float = 1e-2,
    eta: float = 10.0,
) -> np.ndarray:
    """Regularized pseudo-inverse ``X^{#,A,Q}`` (TPIK.md section 3; Simetti & Casalino 2016).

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
    X = _check_matrix(X, "X", (None, None))
    m, n = X.shape
    a = _check_activation(a, m, "")
    Q = _check_matrix(Q, "Q", (n, n))
    _check_reg(float(lam), float(theta), float(eta))
    return _pinv_unchecked(X, a, Q, float(lam), float(theta), float(eta))


def _as_level(level, k: int, n: int | None) -> tuple[LevelData, int]:
    where = f" of level {k}"
    try:
        items = tuple(level)
    except TypeError:
        raise ValueError(f"level {k} must be (a, J, xbar[, lam, theta]), got {level!r}") from None
    if len(items) not in (3, 5):
        raise ValueError(
            f"level {k} must be (a, J, xbar) or (a, J, xbar, lam, theta), got {len(items)} items"
        )
    a, J, xbar = items[:3]
    lam, theta = (items[3], items[4]) if len(items) == 5 else (None, None)
    J = _check_matrix(J, "jacobian" + where, (None, n))
    m = J.shape[0]
    if m == 0:
        raise ValueError(f"jacobian{where} has no rows")
    a = _check_activation(a, m, where)
    xbar = np.atleast_1d(np.asarray(xbar, dtype=np.float64))
    if xbar.shape != (m,):
        raise ValueError(f"reference_rate{where} must have shape ({m},), got {xbar.shape}")
    if not np.all(np.isfinite(xbar)):
        raise ValueError(f"reference_rate{where} must be finite")
    if lam is not None or theta is not None:
        if lam is None or theta is None:
            raise ValueError(f"level {k}: give both lam and theta, or neither")
        lam, theta = float(lam), float(theta)
        _check_reg(lam, theta, where=where)
    return LevelData(a, J, xbar, lam, theta), J.shape[1]


def _check_limits(velocity_limits, n: int) -> np.ndarray | None:
    if velocity_limits is None:
        return None
    lim = np.asarray(velocity_limits, dtype=np.float64)
    if lim.shape != (n,):
        raise ValueError(f"velocity_limits must have shape ({n},), got {lim.shape}")
    if not np.all(np.isfinite(lim)) or np.any(lim <= 0.0):
        raise ValueError(f"velocity_limits must be finite and > 0, got {lim}")
    return lim


def _saturate(d: np.ndarray, budget: np.ndarray) -> np.ndarray:
    """``Sat`` of TPIK.md section 4: one factor for the whole increment (direction preserving)
    so that every component stays inside its remaining budget."""
    mag = np.abs(d)
    over = mag > budget
    if not np.any(over):
        return d
    return d * np.min(budget[over] / mag[over])


def solve_tpik(
    levels: Sequence,
    *,
    lam: float = 1e-4,
    theta: float = 1e-2,
    eta: float = 10.0,
    damping_level: bool = True,
    velocity_limits=None,
    backend: str = "numpy",
) -> np.ndarray:
    """Task-priority inverse kinematics, paper eq. 3 (TPIK.md section 4).

    ::

        rho = 0, Q = I
        for each level k (highest priority first):
            X   = J_k Q
            W   = X X^{#,A_k,Q}
            P   = X^{#,A_k,I}
            rho = rho + Sat(Q P W (xbar_k - J_k rho))
            Q   = Q (I - P X)
        damping level: J = I, A = I, xbar = 0
        ydot = rho

    Args:
        levels: sequence of ``(a, J, xbar)`` or ``(a, J, xbar, lam, theta)`` (or
            :class:`LevelData`), from highest to lowest priority; ``a`` (m_k,) in [0, 1] (a
            scalar is broadcast), ``J`` (m_k, n), ``xbar`` (m_k,). All-zero-activation levels
            are skipped (they change nothing).
        lam, theta: singular-value regularization of every level without its own values, and
            of the damping level.
        eta: control-direction regularization weight (10: the authors' MATLAB reference,
            1: their C++ library).
        damping_level: run the final ``(I, I, 0)`` level (MATLAB reference: True; the C++
            library never runs it: False).
        velocity_limits: None (no saturation) or (n,) positive bounds on ``|ydot|``; then every
            increment is scaled by ``Sat`` against a shrinking budget (never below 10% of the
            bound) and the final ``ydot`` is rescaled to the bounds once more.
        backend: "numpy" (this readable reference) or "fast" (the compiled path,
            :class:`controllers.TPIKSolver`; same arguments and results to ~1e-12).

    Returns:
        ydot, (n,) array.
    """
    if backend not in ("numpy", "fast"):
        raise ValueError(f"backend must be 'numpy' or 'fast', got {backend!r}")
    lam, theta, eta = float(lam), float(theta), float(eta)
    _check_reg(lam, theta, eta)
    if isinstance(levels, (str, bytes)) or not isinstance(levels, Sequence):
        raise ValueError("levels must be a sequence of (a, J, xbar) tuples")
    if len(levels) == 0:
        raise ValueError("levels is empty: at least one level is needed to know n")
    parsed: list[LevelData] = []
    n = None
    for k, level in enumerate(levels):
        lv, n = _as_level(level, k, n)
        parsed.append(lv)
    limits = _check_limits(velocity_limits, n)

    if backend == "fast":
        from controllers._fast import solve_levels_fast

        return solve_levels_fast(parsed, lam, theta, eta, damping_level, limits)

    eye = np.eye(n)
    rho = np.zeros(n)
    Q = eye.copy()
    budget = None if limits is None else limits.copy()
    todo = [(lv.activation, lv.jacobian, lv.reference_rate, lv.lam, lv.theta) for lv in parsed]
    if damping_level:
        todo.append((np.ones(n), eye, np.zeros(n), None, None))
    for a, J, xbar, lam_k, theta_k in todo:
        if not np.any(a > 0.0):
            continue  # an inactive level changes neither rho nor Q
        lam_k = lam if lam_k is None else lam_k
        theta_k = theta if theta_k is None else theta_k
        X = J @ Q
        W = X @ _pinv_unchecked(X, a, Q, lam_k, theta_k, eta)
        P = _pinv_unchecked(X, a, None, lam_k, theta_k, eta)
        d = Q @ (P @ (W @ (xbar - J @ rho)))
        if budget is not None:
            d = _saturate(d, budget)
            budget = np.maximum(budget - np.abs(d), BUDGET_FLOOR * limits)
        rho = rho + d
        Q = Q @ (eye - P @ X)
    if limits is not None:
        rho = _saturate(rho, limits)
    return rho
