"""o1: arm joint limits (paper section 2.4; ``docs/tpik.md`` section 5)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controllers.tpik import Task, check_positive, check_release_rate, saturate_compiled
from controllers.youbot.params import JOINT_LIMIT_SETS, N_ARM, N_DOF

#: The default band widths [rad], joint 1 to 5. The wrist pitch (joint 4) has 0.4 rad, the
#: others 0.25: the tool's weak direction near the arm's singular poses runs mostly through
#: that joint, so the tool-velocity level hands it over while its activation rises, and the
#: cooperative velocity moves by the slope of that hand-over times how fast the activation
#: moves. A wider band moves the activation more slowly for the same joint rate
#: (``docs/tpik.md`` section 4.1, ``docs/results/continuity.md``).
DEFAULT_DELTA = (0.25, 0.25, 0.25, 0.4, 0.25)


@njit(cache=True)
def _joint_limits_kernel(q, lower, lo_in, hi_in, upper, gain, max_rate, x, a, J, xbar):
    for j in range(q.shape[0]):
        for c in range(J.shape[1]):
            J[j, c] = 0.0
        J[j, j] = 1.0
        qj = q[j]
        x[j] = qj
        if qj < lo_in[j]:
            phase = min(max((qj - lower[j]) / (lo_in[j] - lower[j]), 0.0), 1.0)
            a[j] = 0.5 * (1.0 + math.cos(math.pi * phase))
            xbar[j] = gain * (lo_in[j] - qj)
        elif qj > hi_in[j]:
            phase = min(max((qj - hi_in[j]) / (upper[j] - hi_in[j]), 0.0), 1.0)
            a[j] = 0.5 * (1.0 - math.cos(math.pi * phase))
            xbar[j] = gain * (hi_in[j] - qj)
        else:
            a[j] = 0.0
            xbar[j] = 0.0
    saturate_compiled(xbar, max_rate)


class JointLimitsTask(Task):
    """Keep every arm joint inside ``[q_min, q_max]``: one row per joint, ``x = q_j``,
    ``J = row j of [I_5 0]``.

    Activation (eq. 2, two-sided): ``dec_bell(q; q_min, q_min + delta) +
    inc_bell(q; q_max - delta, q_max)``. Reference rate (eq. 1): ``gain * (x* - q)`` toward the
    inner edge of the band it is in (``q_min + delta`` or ``q_max - delta``), 0 outside both
    bands; saturated at ``max_rate`` (direction preserving).

    Args:
        limits: the parameter set of :data:`~controllers.youbot.params.JOINT_LIMIT_SETS`:
            ``"mechanical"`` (default, the URDF's ranges) or ``"driver"`` (the KUKA driver's
            soft limits, slightly inside; use it with ``CoopTransportEnv(arm_limits="driver")``,
            where the driver stops a joint there).
        lower, upper: explicit limits (5,), each overriding the set's.
        delta: band width [rad] (scalar or (5,)), default :data:`DEFAULT_DELTA`
            (0.25, the wrist pitch 0.4).
        gain [1/s], max_rate [rad/s].
        release_rate: the largest fall of a joint's activation per second
            (:meth:`controllers.tpik.TaskHierarchy.update`); None: no limit, eq. 2's activation.
    """

    name = "joint_limits"

    def __init__(self, lower=None, upper=None, delta=DEFAULT_DELTA, gain: float = 1.0,
                 max_rate: float = 0.5, limits: str = "mechanical",
                 release_rate: float | None = None):
        super().__init__(N_ARM, N_DOF)
        if limits not in JOINT_LIMIT_SETS:
            raise ValueError(f"limits: expected one of {sorted(JOINT_LIMIT_SETS)}, got {limits!r}")
        self.limits = limits
        set_lower, set_upper = JOINT_LIMIT_SETS[limits]
        self.lower = np.array(set_lower if lower is None else lower, dtype=float)
        self.upper = np.array(set_upper if upper is None else upper, dtype=float)
        if np.asarray(delta).dtype.kind in "bUSO":  # true is 1 rad, "0.4" a number: mistakes
            raise ValueError(f"delta: must be a number or 5 numbers [rad], got {delta!r}")
        self.delta = np.broadcast_to(np.asarray(delta, dtype=float), (N_ARM,)).copy()
        if self.lower.shape != (N_ARM,) or self.upper.shape != (N_ARM,):
            raise ValueError("lower and upper must have shape (5,)")
        # NaN fails every comparison: the band check below passed it, and the kernel then
        # left that joint's activation at 0, the limit unguarded without a word (an infinite
        # limit stays what it says: no band on that side)
        for key, value in (("lower", self.lower), ("upper", self.upper), ("delta", self.delta)):
            if np.any(np.isnan(value)):
                raise ValueError(f"{key} must not be NaN, got {value.tolist()!r}")
        if np.any(self.delta <= 0) or np.any(self.lower + self.delta > self.upper - self.delta):
            raise ValueError("delta must be > 0 and the two bands of a joint must not overlap")
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.release_rate = check_release_rate(release_rate)
        self._lo_in = self.lower + self.delta
        self._hi_in = self.upper - self.delta

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _joint_limits_kernel(state.q, self.lower, self._lo_in, self._hi_in, self.upper,
                             self.gain, self.max_rate, self.x, activation, jacobian,
                             reference_rate)
