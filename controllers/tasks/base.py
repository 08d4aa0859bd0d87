"""Common shape of a control task (paper sections 2.3-2.5; TPIK.md sections 2 and 5).

A task owns its variable ``x``, its Jacobian ``J`` (m x 8, columns ``[qdot_1..5, vx, vy, wz]``),
its activation ``a`` (m,) in [0, 1] (eq. 2) and its reference rate ``xbar`` (m,) (eq. 1).
:meth:`Task.update` recomputes them from a :class:`controllers.youbot.YouBotState` into
preallocated arrays; :meth:`Task.compute` returns ``(activation, jacobian, reference_rate)``.
The arrays are overwritten every update: copy them to keep them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

N_DOF = 8


@njit(cache=True)
def _saturate_kernel(v, bound):
    m = 0.0
    for i in range(v.shape[0]):
        a = abs(v[i])
        if a > m:
            m = a
    if m > bound:
        k = bound / m
        for i in range(v.shape[0]):
            v[i] *= k


def dec_bell_scalar(x: float, x0: float, x1: float) -> float:
    """Scalar ``dec_bell(x; x0, x1)`` (eq. 2) for the hot loop; equals
    :func:`controllers.activations.dec_bell` (tests check)."""
    if x <= x0:
        return 1.0
    if x >= x1:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * (x - x0) / (x1 - x0)))


def inc_bell_scalar(x: float, x0: float, x1: float) -> float:
    """Scalar ``inc_bell(x; x0, x1) = 1 - dec_bell(x; x0, x1)`` (eq. 2)."""
    return 1.0 - dec_bell_scalar(x, x0, x1)


def saturate(v: np.ndarray, bound: float) -> np.ndarray:
    """Scale ``v`` in place, direction preserving, so that ``max |v_i| <= bound``."""
    if v.size and not math.isinf(bound):
        _saturate_kernel(v, bound)
    return v


def check_positive(name: str, value: float, allow_inf: bool = False) -> float:
    value = float(value)
    if math.isnan(value) or value <= 0.0 or (math.isinf(value) and not allow_inf):
        raise ValueError(f"{name} must be a positive{'' if allow_inf else ' finite'} number, "
                         f"got {value!r}")
    return value


class Task:
    """Base class: a control task of ``dim`` rows over ``ydot`` (n = 8).

    Attributes:
        name: label used in plots and by levels.
        dim: number of rows m.
        x: current value of the task variable (m,) (reactive tasks; zeros otherwise).
        activation (m,), jacobian (m, 8), reference_rate (m,): the task's contribution to
            its level, filled by :meth:`update`.
    """

    name: str = "task"

    def __init__(self, dim: int, name: str | None = None):
        if dim < 0:
            raise ValueError(f"task dimension must be >= 0, got {dim}")
        self.dim = int(dim)
        if name is not None:
            self.name = name
        self.x = np.zeros(self.dim)
        self.activation = np.zeros(self.dim)
        self.jacobian = np.zeros((self.dim, N_DOF))
        self.reference_rate = np.zeros(self.dim)

    def update(self, state) -> None:  # pragma: no cover - interface
        """Recompute x, activation, jacobian and reference_rate from ``state``."""
        raise NotImplementedError

    def compute(self, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``update(state)`` then ``(activation, jacobian, reference_rate)`` (views)."""
        self.update(state)
        return self.activation, self.jacobian, self.reference_rate

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"
