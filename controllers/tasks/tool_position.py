"""o4: tool (end-effector) position control (paper section 2.4, eq. 1)."""

from __future__ import annotations

import numpy as np

from controllers.tasks.base import Task, check_positive, saturate


class ToolPositionTask(Task):
    """Bring the tool frame origin to ``target`` (world): 3 rows, equality objective.

    ``x = p_t``, ``J = `` linear rows of the tool Jacobian, activation 1, reference rate
    (eq. 1) ``gain * (target - p_t)`` saturated at ``max_rate`` [m/s] (direction preserving).
    """

    name = "tool_position"

    def __init__(self, target=None, gain: float = 1.0, max_rate: float = 0.2):
        super().__init__(3)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.target = np.zeros(3)
        self.activation[:] = 1.0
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

    def update(self, state) -> None:
        self.x[:] = state.tool_position
        self.jacobian[:] = state.tool_jacobian[:3]
        np.subtract(self.target, self.x, out=self.reference_rate)
        self.reference_rate *= self.gain
        saturate(self.reference_rate, self.max_rate)
