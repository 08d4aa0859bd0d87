"""o3: arm manipulability (paper section 2.4; ``docs/tpik.md`` section 5)."""

from __future__ import annotations

import math

from numba import njit

from controllers.tpik import Task, check_number, check_positive, check_release_rate
from controllers.youbot.params import N_DOF


@njit(cache=True)
def _manipulability_kernel(mu, grad, mu_min, delta, gain, max_rate, x, a, J, xbar):
    x[0] = mu
    for c in range(J.shape[1]):
        J[0, c] = grad[c] if c < grad.shape[0] else 0.0
    target = mu_min + delta
    if mu <= mu_min:
        a[0] = 1.0
    elif mu >= target:
        a[0] = 0.0
    else:  # dec_bell(mu; mu_min, mu_min + delta)
        a[0] = 0.5 * (1.0 + math.cos(math.pi * (mu - mu_min) / delta))
    xbar[0] = min(gain * (target - mu), max_rate) if mu < target else 0.0


class ManipulabilityTask(Task):
    """Keep the arm's manipulability above ``mu_min``: one row.

    ``x = mu`` = product of the singular values of the 6x5 arm Jacobian of the ``tool`` site
    (computed once per cycle in the state), ``J = [dmu/dq, 0, 0, 0]`` with
    ``dmu/dq_j = mu trace(J^# dJ/dq_j)``.

    Activation (eq. 2, keep above): ``dec_bell(mu; mu_min, mu_min + delta)``. Reference rate
    (eq. 1): ``gain * (mu_min + delta - mu)`` below the band's upper edge, else 0, at most
    ``max_rate``.

    Args:
        mu_min: threshold (the YouBot's mu is ~0.01-0.02 in comfortable poses and 0 at the
            candle pose), delta: band width, gain [1/s], max_rate [1/s].
        release_rate: the largest fall of the activation per second
            (:meth:`controllers.tpik.TaskHierarchy.update`); None: no limit, eq. 2's activation.
    """

    name = "manipulability"

    def __init__(self, mu_min: float = 0.003, delta: float = 0.003, gain: float = 1.0,
                 max_rate: float = 0.01, release_rate: float | None = None):
        super().__init__(1, N_DOF)
        self.mu_min = check_number("mu_min", mu_min)
        if not self.mu_min >= 0.0:
            raise ValueError(f"mu_min must be >= 0, got {mu_min!r}")
        self.delta = check_positive("delta", delta)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.release_rate = check_release_rate(release_rate)

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _manipulability_kernel(state.mu, state.mu_gradient, self.mu_min, self.delta, self.gain,
                               self.max_rate, self.x, activation, jacobian, reference_rate)
