"""The TPIK solver (paper eq. 3): one class, the backend chosen once, and a functional form.

- :class:`TPIKSolver`: a solver for a fixed hierarchy shape (the rows of each level), built
  once and called every control cycle with the stacked activations, Jacobians and reference
  rates of all levels. ``backend="compiled"`` (default) runs the numba kernel of
  :mod:`controllers.tpik._kernels.recursion` in a workspace allocated once;
  ``backend="reference"`` runs the readable numpy recursion of
  :mod:`controllers.tpik.reference` (the documented reference; same results to ~1e-12).
- :func:`solve_tpik`: the same from a list of ``(a, J, xbar[, lam, theta])`` levels; it keeps a
  small cache of compiled solvers per hierarchy shape, so a call costs little more than a
  ``TPIKSolver.solve`` (the target: at most 2x on the action-Am hierarchy, ``coop-env bench
  tpik``).

The algorithm, its parameters and the two conventions of the authors' code (``eta`` and the
final damping level) are in ``docs/tpik.md``.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controllers.tpik._kernels.recursion import STATUS, tpik_kernel, workspace_size
from controllers.tpik.reference import check_regularization, tpik_recursion
from controllers.tpik.task import check_bool, check_number

__all__ = ["BACKENDS", "LevelData", "SolverSettings", "TPIKSolver", "check_levels",
           "solve_tpik"]

BACKENDS = ("compiled", "reference")
_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class SolverSettings:
    """The regularization of one TPIK, as a value (configuration files, the two TPIKs of
    Algorithm 1): ``lam``, ``theta`` (``docs/tpik.md`` section 3), ``eta`` (the
    control-direction term), ``damping_level`` (the final ``(I, I, 0)`` level)."""

    lam: float = 1e-4
    theta: float = 1e-2
    eta: float = 10.0
    damping_level: bool = True

    def __post_init__(self) -> None:
        # check_number, not float(): a config's "lam": true was 1.0, "theta": "1e-3" a number
        check_regularization(check_number("lam", self.lam), check_number("theta", self.theta),
                             check_number("eta", self.eta))
        # bool("no") is True: a config file's "no" would keep the damping level
        check_bool("damping_level", self.damping_level)

    def kwargs(self) -> dict:
        """Keyword arguments of :class:`TPIKSolver` and :func:`solve_tpik`."""
        return {"lam": float(self.lam), "theta": float(self.theta), "eta": float(self.eta),
                "damping_level": bool(self.damping_level)}


class LevelData(NamedTuple):
    """One priority level: stacked activations, Jacobian and reference rate of its tasks.

    ``lam``/``theta`` override the solver-wide regularization for this level (None: use the
    solver's), e.g. the manipulability level uses ``lam=1e-8, theta=1e-4``."""

    activation: np.ndarray  # (m,) diagonal of A_k, entries in [0, 1]
    jacobian: np.ndarray  # (m, n)
    reference_rate: np.ndarray  # (m,) xbar_k
    lam: float | None = None
    theta: float | None = None


def _positive_finite(x, name: str, allow_zero: bool) -> float:
    x = float(x)
    ok = math.isfinite(x) and (x >= 0.0 if allow_zero else x > 0.0)
    if not ok:
        raise ValueError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0, got {x!r}")
    return x


def _check_limits(velocity_limits, n: int) -> np.ndarray | None:
    if velocity_limits is None:
        return None
    lim = np.array(velocity_limits, dtype=np.float64)
    if lim.shape != (n,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0.0):
        raise ValueError(f"velocity_limits must be {n} finite values > 0, got {lim}")
    return lim


def _as_f64(x) -> np.ndarray:
    if type(x) is np.ndarray and x.dtype is _F64 and x.flags.c_contiguous:
        return x  # the per-cycle case: no conversion
    a = np.asarray(x, dtype=np.float64)
    # ascontiguousarray would turn a 0-d array (a scalar activation) into shape (1,)
    return a if a.ndim == 0 or a.flags.c_contiguous else np.ascontiguousarray(a)


def check_levels(levels: Sequence, *, values: bool = True) -> list[LevelData]:
    """Validate ``(a, J, xbar)`` / ``(a, J, xbar, lam, theta)`` / :class:`LevelData` items,
    highest priority first, raising ValueError that names the level; a scalar ``a`` is
    broadcast to the level's rows. ``values=False`` checks the shapes only (the compiled kernel
    checks the values itself)."""
    if isinstance(levels, str | bytes) or not isinstance(levels, Sequence):
        raise ValueError("levels must be a sequence of (a, J, xbar) tuples")
    if len(levels) == 0:
        raise ValueError("levels is empty: at least one level is needed to know n")
    out: list[LevelData] = []
    n = None
    for k, level in enumerate(levels):
        where = f" of level {k}"
        try:
            items = tuple(level)
        except TypeError:
            raise ValueError(f"level {k} must be (a, J, xbar[, lam, theta]), got {level!r}") \
                from None
        if len(items) not in (3, 5):
            raise ValueError(f"level {k} must be (a, J, xbar) or (a, J, xbar, lam, theta), "
                             f"got {len(items)} items")
        a, J, xbar = items[:3]
        lam, theta = (items[3], items[4]) if len(items) == 5 else (None, None)
        J = _as_f64(J)
        if J.ndim != 2 or J.shape[0] == 0 or (n is not None and J.shape[1] != n):
            want = "(m, n)" if n is None else f"(m, {n})"
            raise ValueError(f"jacobian{where} must be a 2-D array of shape {want} with m >= 1, "
                             f"got {J.shape}")
        n = J.shape[1]
        m = J.shape[0]
        a = _as_f64(a)
        if a.ndim == 0:
            a = np.full(m, float(a))
        if a.shape != (m,):
            raise ValueError(f"activation{where} must have shape ({m},), got {a.shape}")
        xbar = _as_f64(xbar)
        if xbar.ndim == 0:
            xbar = xbar.reshape(1)
        if xbar.shape != (m,):
            raise ValueError(f"reference_rate{where} must have shape ({m},), got {xbar.shape}")
        if values:
            if not (np.isfinite(a).all() and (a >= 0.0).all() and (a <= 1.0).all()):
                raise ValueError(f"activation{where} must be finite and lie in [0, 1], got {a}")
            if not np.isfinite(J).all():
                raise ValueError(f"jacobian{where} must be finite")
            if not np.isfinite(xbar).all():
                raise ValueError(f"reference_rate{where} must be finite")
        if lam is not None or theta is not None:
            if lam is None or theta is None:
                raise ValueError(f"level {k}: give both lam and theta, or neither")
            lam, theta = float(lam), float(theta)
            check_regularization(lam, theta, where=where)
        out.append(LevelData(a, J, xbar, lam, theta))
    return out


class TPIKSolver:
    """Solver of paper eq. 3 for a fixed hierarchy shape (``docs/tpik.md`` sections 3-4).

    Args:
        n: number of control variables (8 for one YouBot).
        level_sizes: rows of each level, highest priority first (e.g. ``(5, 1, 1, 3, 3, 5)``).
        lam, theta: regularization of every level without its own value, and of the damping
            level (defaults 1e-4, 1e-2).
        eta: control-direction regularization (10: the authors' MATLAB reference, 1: their C++
            library, 0: off).
        damping_level: run the final ``(I, I, 0)`` level.
        velocity_limits: None or (n,) positive bounds: the ``Sat`` budget.
        level_lams, level_thetas: None or one value per level (None entries: use lam/theta),
            e.g. the manipulability level's ``1e-8`` / ``1e-4``.
        level_eta_weights: None or one weight ``w >= 0`` per level (None entries: 1): the
            levels below a level pay ``eta w^2`` instead of ``eta`` for using the directions it
            takes (the control-direction term, ``docs/tpik.md`` section 3). All 1: eq. 3 as
            the authors write it, to the bit.
        backend: ``"compiled"`` (numba kernel, default) or ``"reference"`` (numpy).

    :meth:`solve` takes the stacked activations ``a`` (R,), Jacobians ``J`` (R, n) and reference
    rates ``xbar`` (R,), R = ``sum(level_sizes)``, and returns ``ydot`` (n,). Shapes are checked
    in Python, finiteness and ``0 <= a <= 1`` in the kernel; a violation raises ValueError. An
    instance owns one workspace: use one solver per thread. The first solve in a fresh checkout
    compiles the kernel (tens of seconds on a slow machine, once: numba caches it on disk).
    """

    def __init__(
        self,
        n: int,
        level_sizes: Sequence[int],
        *,
        lam: float = 1e-4,
        theta: float = 1e-2,
        eta: float = 10.0,
        damping_level: bool = True,
        velocity_limits=None,
        level_lams: Sequence[float | None] | None = None,
        level_thetas: Sequence[float | None] | None = None,
        level_eta_weights: Sequence[float | None] | None = None,
        backend: str = "compiled",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if int(n) != n or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = n = int(n)
        sizes = [int(s) for s in level_sizes]
        if not sizes or any(s < 1 for s in sizes) or any(
            s != s0 for s, s0 in zip(sizes, level_sizes, strict=True)
        ):
            raise ValueError(f"level_sizes must be positive integers, got {level_sizes!r}")
        self.level_sizes = tuple(sizes)
        self.backend = backend
        self.lam = _positive_finite(lam, "lam", True)
        self.theta = _positive_finite(theta, "theta", False)
        self.eta = _positive_finite(eta, "eta", True)
        self.damping_level = bool(damping_level)
        nlev = len(sizes)
        lams = [None] * nlev if level_lams is None else list(level_lams)
        thetas = [None] * nlev if level_thetas is None else list(level_thetas)
        if len(lams) != nlev or len(thetas) != nlev:
            raise ValueError(f"level_lams/level_thetas need {nlev} entries (one per level)")
        self.level_lams = tuple(None if v is None else _positive_finite(v, f"level_lams[{i}]",
                                                                        True)
                                for i, v in enumerate(lams))
        self.level_thetas = tuple(None if v is None else
                                  _positive_finite(v, f"level_thetas[{i}]", False)
                                  for i, v in enumerate(thetas))
        weights = [None] * nlev if level_eta_weights is None else list(level_eta_weights)
        if len(weights) != nlev:
            raise ValueError(f"level_eta_weights needs {nlev} entries (one per level)")
        self.level_eta_weights = tuple(
            1.0 if v is None else _positive_finite(v, f"level_eta_weights[{i}]", True)
            for i, v in enumerate(weights))
        self._etaw = np.array(self.level_eta_weights)
        self._lams = np.array([self.lam if v is None else v for v in self.level_lams])
        self._thetas = np.array([self.theta if v is None else v for v in self.level_thetas])
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.rows_total = int(self.offsets[-1])
        k = max(n, max(sizes))
        self._fws = np.zeros(workspace_size(n, k))
        self._rows = np.zeros(k, dtype=np.int64)
        self._params = np.array([self.lam, self.theta, self.eta])
        self._flags = np.zeros(3, dtype=np.int64)
        self._flags[0] = int(self.damping_level)
        self._flags[2] = int(any(w != 1.0 for w in self.level_eta_weights))
        self.velocity_limits = _check_limits(velocity_limits, n)
        self._limits = np.ones(n) if self.velocity_limits is None else self.velocity_limits
        self._flags[1] = int(self.velocity_limits is not None)

    def set_level_regularization(self, level: int, lam: float, theta: float,
                                 eta_weight: float | None = None) -> None:
        """Give level ``level`` (0: the highest) its own ``lam`` and ``theta``, and
        ``eta_weight`` if given (checked as the constructor's ``level_lams``/``level_thetas``/
        ``level_eta_weights``)."""
        if int(level) != level or not 0 <= level < len(self.level_sizes):
            raise ValueError(f"level: an index in [0, {len(self.level_sizes)}), got {level!r}")
        level = int(level)
        lam = _positive_finite(lam, f"level_lams[{level}]", True)
        theta = _positive_finite(theta, f"level_thetas[{level}]", False)
        self.level_lams = tuple(lam if k == level else v for k, v in enumerate(self.level_lams))
        self.level_thetas = tuple(theta if k == level else v
                                  for k, v in enumerate(self.level_thetas))
        self._lams[level], self._thetas[level] = lam, theta
        if eta_weight is not None:
            w = _positive_finite(eta_weight, f"level_eta_weights[{level}]", True)
            self.level_eta_weights = tuple(w if k == level else v
                                           for k, v in enumerate(self.level_eta_weights))
            self._etaw[level] = w
            self._flags[2] = int(any(v != 1.0 for v in self.level_eta_weights))

    def __repr__(self) -> str:
        return (f"TPIKSolver(n={self.n}, level_sizes={self.level_sizes}, lam={self.lam}, "
                f"theta={self.theta}, eta={self.eta}, damping_level={self.damping_level}, "
                f"backend={self.backend!r})")

    def solve(self, a, J, xbar, out: np.ndarray | None = None) -> np.ndarray:
        """``ydot`` for stacked activations ``a`` (R,), Jacobians ``J`` (R, n) and reference
        rates ``xbar`` (R,). Writes into ``out`` (a contiguous float64 (n,) array) if given and
        returns it."""
        a, J, xbar = _as_f64(a), _as_f64(J), _as_f64(xbar)
        R = self.rows_total
        if a.shape != (R,):
            raise ValueError(f"activation must have shape ({R},), got {a.shape}")
        if J.shape != (R, self.n):
            raise ValueError(f"jacobian must have shape ({R}, {self.n}), got {J.shape}")
        if xbar.shape != (R,):
            raise ValueError(f"reference_rate must have shape ({R},), got {xbar.shape}")
        if out is None:
            out = np.empty(self.n)
        elif not (type(out) is np.ndarray and out.shape == (self.n,) and out.dtype == _F64
                  and out.flags.c_contiguous and out.flags.writeable):
            raise ValueError(f"out must be a writeable contiguous float64 array of shape "
                             f"({self.n},)")
        return self._run(a, J, xbar, out)

    def _run(self, a: np.ndarray, J: np.ndarray, xbar: np.ndarray,
             out: np.ndarray) -> np.ndarray:
        """:meth:`solve` on arrays of the right shapes and type (checked by the caller)."""
        if self.backend == "reference":
            out[:] = self._solve_reference(a, J, xbar)
            return out
        status = tpik_kernel(a, J, xbar, self.offsets, self._lams, self._thetas, self._etaw,
                             self._params, self._limits, self._flags, self._fws, self._rows,
                             out)
        if status:
            raise ValueError(STATUS[status])
        return out

    def _solve_reference(self, a: np.ndarray, J: np.ndarray, xbar: np.ndarray) -> np.ndarray:
        if not (np.isfinite(a).all() and (a >= 0.0).all() and (a <= 1.0).all()):
            raise ValueError(STATUS[1])
        if not np.isfinite(J).all():
            raise ValueError(STATUS[2])
        if not np.isfinite(xbar).all():
            raise ValueError(STATUS[3])
        o = self.offsets
        levels = [(a[o[k]:o[k + 1]], J[o[k]:o[k + 1]], xbar[o[k]:o[k + 1]], self.level_lams[k],
                   self.level_thetas[k]) for k in range(len(self.level_sizes))]
        return tpik_recursion(levels, lam=self.lam, theta=self.theta, eta=self.eta,
                              damping_level=self.damping_level,
                              velocity_limits=self.velocity_limits,
                              eta_weights=self.level_eta_weights)


# ---------------------------------------------------------------------------------------------
# functional form
# ---------------------------------------------------------------------------------------------
_CACHE_SIZE = 32
_cache = threading.local()  # one cache per thread: a solver owns its workspace


def _cached_solver(key: tuple, make) -> TPIKSolver:
    cache = getattr(_cache, "solvers", None)
    if cache is None:
        cache = _cache.solvers = OrderedDict()
    solver = cache.get(key)
    if solver is None:
        solver = cache[key] = make()
        if len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return solver


def _pack(levels: Sequence):
    """The levels' shapes, overrides and stacked arrays in one pass, for well-formed float64
    input (the common case); None when anything needs :func:`check_levels`' conversions or its
    error message."""
    if not isinstance(levels, list | tuple) or not levels:
        return None
    As, Js, Xs, sizes, lams, thetas = [], [], [], [], [], []
    n = None
    for level in levels:
        if not isinstance(level, tuple) or len(level) not in (3, 5):
            return None
        a, J, x = level[0], level[1], level[2]
        if type(J) is not np.ndarray or J.dtype is not _F64 or J.ndim != 2:
            return None
        m, nk = J.shape
        if m == 0 or (n is not None and nk != n):
            return None
        n = nk
        if type(a) is not np.ndarray or a.dtype is not _F64 or a.shape != (m,):
            return None
        if type(x) is not np.ndarray or x.dtype is not _F64 or x.shape != (m,):
            return None
        lam = theta = None
        if len(level) == 5:
            lam, theta = level[3], level[4]
            if lam is None or theta is None:
                return None
            lam, theta = float(lam), float(theta)
            if not (lam >= 0.0 and theta > 0.0 and math.isfinite(lam) and math.isfinite(theta)):
                return None
        As.append(a)
        Js.append(J)
        Xs.append(x)
        sizes.append(m)
        lams.append(lam)
        thetas.append(theta)
    return (n, tuple(sizes), tuple(lams), tuple(thetas), np.concatenate(As),
            np.concatenate(Js), np.concatenate(Xs))


def solve_tpik(
    levels: Sequence,
    *,
    lam: float = 1e-4,
    theta: float = 1e-2,
    eta: float = 10.0,
    damping_level: bool = True,
    velocity_limits=None,
    backend: str = "compiled",
) -> np.ndarray:
    """Task-priority inverse kinematics, paper eq. 3 (``docs/tpik.md`` section 4).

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
            increment is scaled by ``Sat`` against a shrinking budget (never below 10 % of the
            bound) and the final ``ydot`` is rescaled to the bounds once more.
        backend: ``"compiled"`` (default; a cached :class:`TPIKSolver` per shape) or
            ``"reference"`` (the numpy recursion of :mod:`controllers.tpik.reference`).

    Returns:
        ydot, (n,) array.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    lam, theta, eta = float(lam), float(theta), float(eta)
    check_regularization(lam, theta, eta)
    packed = _pack(levels) if backend == "compiled" else None
    if packed is None:
        parsed = check_levels(levels, values=backend == "reference")
        n = parsed[0].jacobian.shape[1]
        limits = _check_limits(velocity_limits, n)
        if backend == "reference":
            return tpik_recursion(parsed, lam=lam, theta=theta, eta=eta,
                                  damping_level=bool(damping_level), velocity_limits=limits)
        packed = (n, tuple(lv.jacobian.shape[0] for lv in parsed),
                  tuple(lv.lam for lv in parsed), tuple(lv.theta for lv in parsed),
                  np.concatenate([lv.activation for lv in parsed]),
                  np.concatenate([lv.jacobian for lv in parsed]),
                  np.concatenate([lv.reference_rate for lv in parsed]))
    n, sizes, lams, thetas, a, J, xbar = packed
    limits = None if velocity_limits is None else _check_limits(velocity_limits, n)
    key = (n, sizes, lams, thetas, lam, theta, eta, bool(damping_level),
           None if limits is None else limits.tobytes())
    solver = _cached_solver(key, lambda: TPIKSolver(
        n, sizes, lam=lam, theta=theta, eta=eta, damping_level=damping_level,
        velocity_limits=limits, level_lams=lams, level_thetas=thetas))
    try:
        return solver._run(a, J, xbar, np.empty(n))  # shapes and types: checked above
    except ValueError:
        check_levels(levels)  # names the level whose values are bad
        raise
