"""o4: tool (end-effector) position control (paper section 2.4, eq. 1)."""

from __future__ import annotations

import numpy as np
from numba import njit

from controllers.tpik import Task, check_positive, saturate_compiled
from controllers.youbot.params import N_DOF


@njit(cache=True)
def _tool_position_kernel(p, tool_J, target, gain, max_rate, x, a, J, xbar):
    for r in range(3):
        x[r] = p[r]
        a[r] = 1.0
        xbar[r] = gain * (target[r] - p[r])
        for c in range(J.shape[1]):
            J[r, c] = tool_J[r, c]
    saturate_compiled(xbar, max_rate)


class ToolPositionTask(Task):
    """Bring the tool frame origin to ``target`` (world): 3 rows, equality objective.

    ``x = p_t``, ``J = `` linear rows of the tool Jacobian, activation 1, reference rate
    (eq. 1) ``gain * (target - p_t)`` saturated at ``max_rate`` [m/s] (direction preserving).
    """

    name = "tool_position"

    def __init__(self, target=None, gain: float = 1.0, max_rate: float = 0.2):
        super().__init__(3, N_DOF)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.target = np.zeros(3)
        if target is not None:
            self.set_target(target)

    def set_target(self, target) -> None:
        t = np.asarray(target, dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"tool position target must be a finite (3,) vector, got {target!r}")
        self.target[:] = t

    @property
    def error(self) -> np.ndarray:
        """``target - p_t`` at the last update."""
        return self.target - self.x

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _tool_position_kernel(state.tool_position, state.tool_jacobian, self.target, self.gain,
                              self.max_rate, self.x, activation, jacobian, reference_rate)
