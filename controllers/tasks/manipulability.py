"""o3: arm manipulability (paper section 2.4; TPIK.md section 5)."""

from __future__ import annotations

from controllers.tasks.base import Task, check_positive, dec_bell_scalar


class ManipulabilityTask(Task):
    """Keep the arm's manipulability above ``mu_min``: one row.

    ``x = mu`` = product of the singular values of the 6x5 arm Jacobian of the ``tool`` site
    (computed once per cycle in the state), ``J = [dmu/dq, 0, 0, 0]`` with
    ``dmu/dq_j = mu trace(J^# dJ/dq_j)``.

    Activation (eq. 2, keep above): ``dec_bell(mu; mu_min, mu_min + delta)``. Reference rate
    (eq. 1): ``gain * (mu_min + delta - mu)`` where positive, else 0, capped at ``max_rate``.
    Its level should use smaller regularization (``lam=1e-6, theta=1e-4``, TPIK.md section 4):
    the gradient row is small.

    Args: mu_min, delta (defaults 0.003, 0.003: mu is ~0.01-0.02 in comfortable poses and
        0 at the candle pose), gain [1/s], max_rate [1/s].
    """

    name = "manipulability"

    def __init__(self, mu_min: float = 0.003, delta: float = 0.003, gain: float = 1.0,
                 max_rate: float = 0.01):
        super().__init__(1)
        self.mu_min = float(mu_min)
        if not self.mu_min >= 0.0:
            raise ValueError(f"mu_min must be >= 0, got {mu_min!r}")
        self.delta = check_positive("delta", delta)
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)

    def update(self, state) -> None:
        mu = state.mu
        self.x[0] = mu
        self.jacobian[0, :5] = state.mu_gradient
        target = self.mu_min + self.delta
        self.activation[0] = dec_bell_scalar(mu, self.mu_min, target)
        self.reference_rate[0] = min(self.gain * (target - mu), self.max_rate) if mu < target \
            else 0.0
