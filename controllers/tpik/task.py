"""The common shape of a control task (paper sections 2.3-2.5; ``docs/tpik.md`` sections 2, 5).

A task relates a variable ``x`` to the control vector ``ydot`` through its Jacobian, and asks
for a reference rate (eq. 1) under an activation (eq. 2). :meth:`Task.update` computes the
task's three rows from a robot state:

- ``activation`` (m,) in [0, 1], the diagonal of ``A``;
- ``jacobian`` (m, n);
- ``reference_rate`` (m,), ``xbar``.

It writes them into the :class:`TaskRows` it is given (a hierarchy hands each task the rows it
owns in its buffer) or into fresh arrays, and returns them. The task itself keeps only its
parameters and its variable ``x`` (for plots and diagnostics); it never holds views into
anybody's buffer. The state type is the robot's (for the YouBot:
:class:`controllers.youbot.YouBotState`); the TPIK library does not care.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = ["Task", "TaskRows", "check_bool", "check_number", "check_positive",
           "check_release_rate", "saturate", "saturate_compiled"]


class TaskRows(NamedTuple):
    """The rows one task contributes to its level (views or fresh arrays)."""

    activation: np.ndarray  # (m,)
    jacobian: np.ndarray  # (m, n)
    reference_rate: np.ndarray  # (m,)

    @classmethod
    def zeros(cls, m: int, n: int) -> TaskRows:
        return cls(np.zeros(m), np.zeros((m, n)), np.zeros(m))


@njit(cache=True)
def saturate_compiled(v, bound):
    """:func:`saturate` for the compiled task kernels (``bound`` may be inf)."""
    m = 0.0
    for i in range(v.shape[0]):
        a = abs(v[i])
        if a > m:
            m = a
    if m > bound:
        k = bound / m
        for i in range(v.shape[0]):
            v[i] *= k


def saturate(v: np.ndarray, bound: float) -> np.ndarray:
    """Scale ``v`` in place, direction preserving, so that ``max |v_i| <= bound`` (the
    saturation of a reference rate, ``docs/tpik.md`` section 2)."""
    if v.size and not math.isinf(bound):
        saturate_compiled(v, bound)
    return v


def check_number(name: str, value) -> float:
    """``float(value)``; ValueError naming ``name`` when it is no number (None, "abc", a
    list). The one conversion every parameter check of the control layer starts with."""
    # float(True) and float("0.2") would pass: a JSON config's true or "0.2" is a mistake
    if isinstance(value, bool | np.bool_ | str | bytes):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number, got {value!r}") from None


def check_bool(name: str, value) -> bool:
    """``value`` as a bool; ValueError naming ``name`` for anything but True/False (numpy's
    too): ``bool("no")`` is True, so a config's ``"no"`` or ``1`` would switch a feature on."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name}: must be true or false, got {value!r}")
    return bool(value)


def check_positive(name: str, value: float, allow_inf: bool = False) -> float:
    """``float(value)`` if it is > 0 (and finite unless ``allow_inf``), else ValueError."""
    value = check_number(name, value)
    if math.isnan(value) or value <= 0.0 or (math.isinf(value) and not allow_inf):
        raise ValueError(f"{name} must be a positive{'' if allow_inf else ' finite'} number, "
                         f"got {value!r}")
    return value


def check_release_rate(value: float | None) -> float:
    """A task's ``release_rate`` [1/s]: > 0; None or inf: no limit (inf returned). Anything
    else raises ValueError naming it."""
    if value is None:
        return math.inf
    return check_positive("release_rate", value, allow_inf=True)


class Task:
    """Base class: a control task of ``dim`` rows over a control vector of size ``n``.

    Subclasses set :attr:`name` and implement :meth:`_fill` (write every entry of the three
    rows: they may be reused buffers). Attributes: ``name``, ``dim`` (m), ``n``, ``x`` (m,):
    the task variable at the last update (reactive tasks; the reference for non-reactive
    ones), ``release_rate`` (per second; inf unless a subclass takes it).
    """

    name: str = "task"
    #: the largest fall of an activation per second (:meth:`TaskHierarchy.update` with ``dt``);
    #: inf: as eq. 2 says
    release_rate: float = math.inf

    def __init__(self, dim: int, n: int, name: str | None = None):
        if int(dim) != dim or dim < 0:
            raise ValueError(f"task dimension must be an integer >= 0, got {dim!r}")
        if int(n) != n or n < 1:
            raise ValueError(f"control dimension n must be a positive integer, got {n!r}")
        self.dim = int(dim)
        self.n = int(n)
        if name is not None:
            self.name = str(name)
        self.x = np.zeros(self.dim)

    def new_rows(self) -> TaskRows:
        """Fresh zero rows of this task's shape."""
        return TaskRows.zeros(self.dim, self.n)

    def update(self, state, out: TaskRows | None = None) -> TaskRows:
        """Compute the rows from ``state`` into ``out`` (fresh arrays when None); return them."""
        rows = self.new_rows() if out is None else out
        if self.dim:
            self._fill(state, rows.activation, rows.jacobian, rows.reference_rate)
        return rows

    def _fill(self, state, activation: np.ndarray, jacobian: np.ndarray,
              reference_rate: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"
