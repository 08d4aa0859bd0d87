"""Tool velocity tracking (non-reactive o4 + o5; paper sections 2.4 and 3.2)."""

from __future__ import annotations

import numpy as np
from numba import njit

from controllers._linalg import all_finite
from controllers.tpik import Task, check_positive, saturate_compiled
from controllers.youbot.params import N_DOF


@njit(cache=True)
def _tool_velocity_kernel(tool_J, twist, max_linear, max_angular, x, a, J, xbar):
    for r in range(6):
        a[r] = 1.0
        xbar[r] = twist[r]
        for c in range(J.shape[1]):
            J[r, c] = tool_J[r, c]
    saturate_compiled(xbar[:3], max_linear)
    saturate_compiled(xbar[3:], max_angular)
    for r in range(6):
        x[r] = xbar[r]


class ToolVelocityTask(Task):
    """Make the tool frame follow a given world twist ``[v; w]`` (teleoperation, action Am in
    the cooperative phase, the constrained tool-velocity tracking of Ac): 6 rows, ``J = `` the
    6x8 tool Jacobian (with the kinematics' tool offset, e.g. prolonged to the object frame),
    ``xbar = `` the twist set by :meth:`set_reference` (optionally saturated per part),
    activation 1; ``x`` is the reference it tracked."""

    name = "tool_velocity"

    def __init__(self, max_linear: float = float("inf"), max_angular: float = float("inf")):
        super().__init__(6, N_DOF)
        self.max_linear = check_positive("max_linear", max_linear, allow_inf=True)
        self.max_angular = check_positive("max_angular", max_angular, allow_inf=True)
        self.twist = np.zeros(6)

    def set_reference(self, twist) -> None:
        t = np.asarray(twist, dtype=float)
        if t.shape != (6,) or not all_finite(t):
            raise ValueError(f"tool twist must be a finite (6,) vector, got {twist!r}")
        self.twist[:] = t

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _tool_velocity_kernel(state.tool_jacobian, self.twist, self.max_linear,
                              self.max_angular, self.x, activation, jacobian, reference_rate)
