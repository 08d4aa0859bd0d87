"""Vehicle constrained velocity (paper section 2.8, eqs. 5-6)."""

from __future__ import annotations

from numba import njit

from controllers.tpik import Task
from controllers.youbot.params import N_ARM, N_DOF


@njit(cache=True)
def _vcv_kernel(v, n_arm, x, a, J, xbar):
    for r in range(3):
        for c in range(J.shape[1]):
            J[r, c] = 1.0 if c == n_arm + r else 0.0
        a[r] = 1.0
        x[r] = v[r]
        xbar[r] = v[r]


class VehicleConstrainedVelocityTask(Task):
    """Non-reactive task that pins the base velocities to the measured ones:
    ``J = [0_{3x5} I_3]`` (eq. 6), ``xbar = v`` measured (eq. 5, base frame), activation 1.
    It is the top level of TPIK 2 in the vehicle-arm coordination (Algorithm 1), which
    :class:`controllers.tpik.VehicleArmCoordination` writes itself; this class states the same
    task for hierarchies built by hand."""

    name = "vehicle_constrained_velocity"

    def __init__(self):
        super().__init__(3, N_DOF)

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _vcv_kernel(state.base_velocity, N_ARM, self.x, activation, jacobian, reference_rate)
