"""Vehicle-arm coordination (paper section 2.8, Algorithm 1; ``docs/tpik.md`` section 7).

1. TPIK 1 on the action's hierarchy: keep only the vehicle part ``v1`` of ``ydot1``.
2. TPIK 2 with the non-reactive vehicle constrained velocity task on top (eqs. 5-6:
   ``J = [0 I]`` on the vehicle columns, ``xbar = v`` measured): keep the arm part ``qdot2``,
   which compensates for a vehicle that does not do what it was told.
3. Output ``[qdot2; v1]``.

TPIK 1 and TPIK 2 are two explicit solvers, each with its own regularization (``theta``,
``eta``): TPIK 2 works on the arm alone against the measured vehicle velocity, whose tool-level
singular values are much smaller than the whole robot's, so it may need a smaller ``theta``; and
the Appendix property that Algorithm 1 rests on (TPIK 2 given ``v = v1`` returns TPIK 1's arm
part) holds with partly active tasks only for ``eta = 0`` (``docs/tpik.md`` section 7).

Multi-rate option (end of section 2.8): TPIK 1 every ``vehicle_period``-th call only, TPIK 2
every call (the arm at the higher rate).

The robot-agnostic part: the vehicle's velocities are the columns ``vehicle_columns`` of the
control vector (for the YouBot ``ydot = [qdot_1..5, vx, vy, wz]``: columns 5:8).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controllers._linalg import all_finite
from controllers.tpik.hierarchy import Stack, TaskHierarchy
from controllers.tpik.solver import TPIKSolver, solve_tpik

__all__ = ["VehicleArmCoordination", "coordinated_tpik", "vehicle_constrained_jacobian"]


def vehicle_constrained_jacobian(n: int, vehicle_columns: slice) -> np.ndarray:
    """``J_vcv = [0 I]`` (eq. 6): one row per vehicle velocity, ones on the vehicle columns."""
    cols = range(n)[vehicle_columns]
    J = np.zeros((len(cols), n))
    for r, c in enumerate(cols):
        J[r, c] = 1.0
    return J


def _check_v(base_velocity, size: int) -> np.ndarray:
    v = np.asarray(base_velocity, dtype=np.float64)
    if v.shape != (size,) or not all_finite(v):
        raise ValueError(f"measured vehicle velocity must be a finite ({size},) vector, got "
                         f"{base_velocity!r}")
    return v


def coordinated_tpik(levels: Sequence, base_velocity, *, vehicle_columns: slice,
                     tpik1: dict | None = None, tpik2: dict | None = None,
                     return_parts: bool = False):
    """Algorithm 1 with :func:`controllers.tpik.solve_tpik` (the readable form).

    Args:
        levels: the action's ``(a, J, xbar[, lam, theta])`` levels, highest first.
        base_velocity: measured vehicle velocity ``v`` (the vehicle columns' size).
        vehicle_columns: the vehicle's columns of the control vector.
        tpik1, tpik2: keyword arguments of ``solve_tpik`` for each TPIK (lam, theta, eta,
            damping_level, velocity_limits, backend); TPIK 2 defaults to TPIK 1's.
        return_parts: also return ``ydot1`` and ``ydot2``.

    Returns:
        ``ydot = [qdot2; v1]``, or ``(ydot, ydot1, ydot2)``.
    """
    levels = list(levels)
    n = np.asarray(levels[0][1]).shape[1]
    Jv = vehicle_constrained_jacobian(n, vehicle_columns)
    v = _check_v(base_velocity, Jv.shape[0])
    kw1 = dict(tpik1 or {})
    kw2 = dict(kw1 if tpik2 is None else tpik2)
    ydot1 = solve_tpik(levels, **kw1)
    ydot2 = solve_tpik([(np.ones(len(v)), Jv, v)] + levels, **kw2)
    ydot = ydot2.copy()
    ydot[vehicle_columns] = ydot1[vehicle_columns]
    return (ydot, ydot1, ydot2) if return_parts else ydot


class VehicleArmCoordination:
    """Algorithm 1 over a hierarchy's action, with two explicit solvers, without allocation.

    Args:
        tpik1: the solver of TPIK 1, shaped for the action's stack.
        tpik2: the solver of TPIK 2, shaped for the vehicle constrained velocity level (the
            vehicle columns' size) on top of the same stack.
        vehicle_columns: the vehicle's columns of the control vector.
        vehicle_period: run TPIK 1 every this many calls of :meth:`solve` (1: every call); in
            between the last ``v1`` is kept.

    Build one from a hierarchy with :meth:`for_action`. The stack passed to :meth:`solve`
    (``hierarchy.stack(action, top=n_vehicle)``) reserves the vehicle constrained velocity's
    rows on top. Attributes after a call: ``ydot`` (the output), ``ydot1``, ``ydot2`` (n,) each;
    ``ydot1`` is the last TPIK-1 solution.
    """

    def __init__(self, tpik1: TPIKSolver, tpik2: TPIKSolver, *, vehicle_columns: slice,
                 vehicle_period: int = 1):
        if int(vehicle_period) != vehicle_period or vehicle_period < 1:
            raise ValueError(f"vehicle_period must be a positive integer, got {vehicle_period!r}")
        n = tpik1.n
        if tpik2.n != n:
            raise ValueError("tpik1 and tpik2 must act on the same control vector")
        self.vehicle_columns = vehicle_columns
        self.vcv_jacobian = vehicle_constrained_jacobian(n, vehicle_columns)
        self.n_vehicle = self.vcv_jacobian.shape[0]
        if tpik2.level_sizes != (self.n_vehicle,) + tpik1.level_sizes:
            raise ValueError(f"tpik2 must have the vehicle level ({self.n_vehicle} rows) on top "
                             f"of tpik1's levels {tpik1.level_sizes}, got {tpik2.level_sizes}")
        self.tpik1, self.tpik2 = tpik1, tpik2
        self.vehicle_period = int(vehicle_period)
        self.ydot = np.zeros(n)
        self.ydot1 = np.zeros(n)
        self.ydot2 = np.zeros(n)
        self._calls = 0

    @classmethod
    def for_action(cls, hierarchy: TaskHierarchy, action: str, *, vehicle_columns: slice,
                   tpik1: dict | None = None, tpik2: dict | None = None,
                   vehicle_period: int = 1) -> VehicleArmCoordination:
        """The coordination of ``action`` with solvers built from keyword arguments (lam,
        theta, eta, damping_level, velocity_limits, backend; TPIK 2 defaults to TPIK 1's)."""
        kw1 = dict(tpik1 or {})
        kw2 = dict(kw1 if tpik2 is None else tpik2)
        nv = len(range(hierarchy.n)[vehicle_columns])
        return cls(hierarchy.make_solver(action, **kw1),
                   hierarchy.make_solver(action, top=nv, **kw2),
                   vehicle_columns=vehicle_columns, vehicle_period=vehicle_period)

    def reset(self) -> None:
        """Forget the last TPIK-1 solution (the next :meth:`solve` runs TPIK 1)."""
        self._calls = 0
        self.ydot1[:] = 0.0

    def _check_stack(self, stack: Stack) -> None:
        if stack.top != self.n_vehicle:
            raise ValueError(f"the stack must reserve {self.n_vehicle} top rows for the vehicle "
                             f"constrained velocity, it has {stack.top}")

    def vehicle(self, stack: Stack) -> np.ndarray:
        """Line 1: TPIK 1 on the stack's levels; returns ``ydot1`` (its vehicle part is
        ``v1``)."""
        self.tpik1.solve(stack.activation, stack.jacobian, stack.reference_rate, out=self.ydot1)
        return self.ydot1

    def arm(self, stack: Stack, base_velocity: np.ndarray) -> np.ndarray:
        """Lines 2-4: TPIK 2 with the vehicle constrained velocity ``v`` on top (written into
        the stack's top rows); returns ``ydot2`` (its arm part is ``qdot2``)."""
        self._check_stack(stack)
        nv = self.n_vehicle
        stack.full_activation[:nv] = 1.0
        stack.full_jacobian[:nv] = self.vcv_jacobian
        stack.full_reference_rate[:nv] = base_velocity
        self.tpik2.solve(stack.full_activation, stack.full_jacobian, stack.full_reference_rate,
                         out=self.ydot2)
        return self.ydot2

    def combine(self) -> np.ndarray:
        """Line 5: ``[qdot2; v1]`` from the last :meth:`vehicle` and :meth:`arm`."""
        self.ydot[:] = self.ydot2
        self.ydot[self.vehicle_columns] = self.ydot1[self.vehicle_columns]
        return self.ydot

    def solve(self, stack: Stack, base_velocity,
              arm_reference_rate: np.ndarray | None = None) -> np.ndarray:
        """Algorithm 1: ``[qdot2; v1]`` for the stack and the measured vehicle velocity (TPIK 1
        on the multi-rate schedule). Returns the internal ``ydot`` array (copy it to keep it).

        ``arm_reference_rate`` (optional, the stack's row count): the reference rates TPIK 2
        uses instead of the stack's own (written into the stack after TPIK 1), e.g. another
        tool twist for the arm than for the vehicle (the cooperative policy's arm agreement).
        """
        v = _check_v(base_velocity, self.n_vehicle)
        self._check_stack(stack)
        if self._calls % self.vehicle_period == 0:
            self.vehicle(stack)
        self._calls += 1
        if arm_reference_rate is not None:
            stack.reference_rate[:] = arm_reference_rate
        self.arm(stack, v)
        return self.combine()
