"""Tool velocity tracking (non-reactive o4 + o5; paper sections 2.4 and 3.2)."""

from __future__ import annotations

import math

import numpy as np

from controllers.tasks.base import Task, check_positive, saturate


class ToolVelocityTask(Task):
    """Make the tool frame follow a given world twist ``[v; w]`` (teleoperation, cooperative
    tool-velocity tracking of Ac): 6 rows, ``J = `` the 6x8 tool Jacobian (with the
    kinematics' tool offset, e.g. prolonged to the object frame), ``xbar = `` the twist set by
    :meth:`set_reference` (optionally saturated per part), activation 1."""

    name = "tool_velocity"

    def __init__(self, max_linear: float = float("inf"), max_angular: float = float("inf")):
        super().__init__(6)
        self.max_linear = check_positive("max_linear", max_linear, allow_inf=True)
        self.max_angular = check_positive("max_angular", max_angular, allow_inf=True)
        self.twist = np.zeros(6)
        self.activation[:] = 1.0

    def set_reference(self, twist) -> None:
        t = np.asarray(twist, dtype=float)
        if t.shape != (6,) or not np.isfinite(t).all():
            raise ValueError(f"tool twist must be a finite (6,) vector, got {twist!r}")
        self.twist[:] = t

    def update(self, state) -> None:
        self.jacobian[:] = state.tool_jacobian
        self.reference_rate[:] = self.twist
        # unbounded by default: skip the no-op saturations (this runs a few times per cycle)
        if self.max_linear != math.inf:
            saturate(self.reference_rate[:3], self.max_linear)
        if self.max_angular != math.inf:
            saturate(self.reference_rate[3:], self.max_angular)
        self.x[:] = self.reference_rate
