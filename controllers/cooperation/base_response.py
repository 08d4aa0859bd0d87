"""Each agent's online model of how its base answers its velocity commands, for the arm
agreement under delay.

Over a delayed link the team fuses a control cycle that is ``a`` cycles old (the consistent
fusion, :mod:`~controllers.cooperation.agent`). The fused arm constraints ``N_i x = c_i``
(:func:`~controllers.cooperation.arm_agreement.arm_constraint`) are that old too, and their
offsets ``c_i = N_i J_b,i v_i`` move with the bases' velocities, which change fastest: with the
measured ``v_i`` of the fused cycle, the agreed twist is one the arms could have produced ``a``
cycles ago. With ``ControllerConfig(base_prediction=True)`` every agent sends, with its arm
constraint, the offset ``c_u,i = N_i J_b,i u_i`` of the base set-point ``u_i`` it commanded
last, and its base's per-cycle response ``L_i``. Every agent then predicts each offset ``a``
cycles ahead with the first-order model ``v_{k+1} = v_k + L (u - v_k)`` under a held command::

    c_i(a) = c_u,i + (1 - L_i)^a (c_i - c_u,i)           (exactly c_i for a = 0)

from the fused cycle's datagrams alone, so agents that fuse the same cycle at the same cycle
count agree on the same constraints, hence on the same arm twist (docs/cooperation.md).

``L_i`` is estimated online by each agent from its own base (:class:`BaseResponseEstimator`):
the bases are coupled through the rigid grasp and can be sluggish, so the nominal servo's value
(``1 - exp(-dt / tau)``, 0.18 for tau = 0.05 s) is only its prior.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PRIOR_RESPONSE", "BaseResponseEstimator", "predict_offset"]

#: The prior of the per-cycle response: the nominal base servo (time constant 0.05 s) at
#: 100 Hz, ``1 - exp(-0.01 / 0.05)``.
PRIOR_RESPONSE = 1.0 - math.exp(-0.2)
#: The prior's weight, in squared velocity error [(m/s)^2] (about ten cycles of a 5 cm/s
#: error): the estimate follows the data once the base has been commanded away from where it
#: was for a few cycles, and stays at the prior while it is not.
PRIOR_WEIGHT = 10 * 0.05**2
#: Forgetting factor per cycle: a memory of about one second (100 cycles).
FORGETTING = 0.99


class BaseResponseEstimator:
    """Recursive least squares for the per-cycle first-order response ``L`` of one base:
    ``v_k - v_{k-1} = L (u_{k-1} - v_{k-1})`` (``u_{k-1}``: the set-point sent in cycle
    ``k-1``), over the three base axes, exponentially forgotten, with a prior. The estimate is
    kept in [0, 1]: 0 is a base that does not answer (then the prediction holds the measured
    velocity), 1 one that reaches its set-point within a cycle."""

    def __init__(self, prior: float = PRIOR_RESPONSE, prior_weight: float = PRIOR_WEIGHT,
                 forgetting: float = FORGETTING) -> None:
        if not (math.isfinite(prior) and 0.0 <= prior <= 1.0):
            raise ValueError(f"prior: must lie in [0, 1], got {prior!r}")
        if not (math.isfinite(prior_weight) and prior_weight > 0.0):
            raise ValueError(f"prior_weight: must be > 0, got {prior_weight!r}")
        if not (math.isfinite(forgetting) and 0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting: must lie in (0, 1], got {forgetting!r}")
        self.prior, self.prior_weight, self.forgetting = float(prior), float(prior_weight), \
            float(forgetting)
        self.reset()

    def reset(self) -> None:
        self._see = 0.0  # sum of forgotten e.e, e = u_{k-1} - v_{k-1}
        self._sde = 0.0  # sum of forgotten (v_k - v_{k-1}).e
        self._v_prev: np.ndarray | None = None
        self.response = self.prior

    def update(self, v: np.ndarray, u_prev: np.ndarray) -> float:
        """Take in the measured base velocity ``v`` of this cycle and the set-point ``u_prev``
        sent last cycle (what the base answered to since then); returns the estimate."""
        v = np.asarray(v, dtype=float)
        if self._v_prev is not None:
            # numpy's dot products, not plain floats: they fix the rounding of every recorded
            # delayed-link result (docs/results), which a re-run reproduces bit for bit
            e = np.asarray(u_prev, dtype=float) - self._v_prev
            f = self.forgetting
            self._see = f * self._see + float(e @ e)
            self._sde = f * self._sde + float((v - self._v_prev) @ e)
            L = (self._sde + self.prior_weight * self.prior) / (self._see + self.prior_weight)
            self.response = min(1.0, max(0.0, L))
        self._v_prev = v.copy()
        return self.response


def predict_offset(c: np.ndarray, c_command: np.ndarray, response: float, age: int
                   ) -> np.ndarray:
    """The arm constraint's offset ``age`` cycles after it was sent: ``c_u + (1 - L)^age (c -
    c_u)``, the base closing in on its held set-point; ``c`` itself for ``age`` 0."""
    if age <= 0:
        return c
    return c_command + (1.0 - response) ** age * (c - c_command)
