"""Vehicle constrained velocity (paper section 2.8, eqs. 5-6)."""

from __future__ import annotations

import numpy as np

from controllers.tasks.base import Task


class VehicleConstrainedVelocityTask(Task):
    """Non-reactive task that pins the base velocities to the measured ones:
    ``J = [0_{3x5} I_3]`` (eq. 6), ``xbar = v`` measured (eq. 5, base frame), activation 1.
    Placed on top of TPIK 2 of the vehicle-arm coordination (Algorithm 1)."""

    name = "vehicle_constrained_velocity"

    def __init__(self):
        super().__init__(3)
        self.jacobian[:, 5:] = np.eye(3)
        self.activation[:] = 1.0

    def update(self, state) -> None:
        self.x[:] = state.base_velocity
        self.reference_rate[:] = state.base_velocity
