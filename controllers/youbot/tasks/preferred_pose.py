"""o6: arm preferred pose (paper section 2.4)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controllers.tpik import Task, check_positive, saturate_compiled
from controllers.youbot.params import N_ARM, N_DOF


@njit(cache=True)
def _preferred_pose_kernel(q, joints, preferred, gain, max_rate, x, a, J, xbar):
    for r in range(joints.shape[0]):
        j = joints[r]
        for c in range(J.shape[1]):
            J[r, c] = 0.0
        J[r, j] = 1.0
        a[r] = 1.0
        x[r] = q[j]
        xbar[r] = gain * (preferred[j] - q[j])
    saturate_compiled(xbar, max_rate)


class PreferredPoseTask(Task):
    """Bring the selected arm joints toward a preferred pose ``q_S``: one row per selected
    joint, ``J = `` those rows of ``[I_5 0]``, activation 1, reference rate
    ``gain * (q_S - q)`` saturated at ``max_rate`` [rad/s].

    Args:
        preferred: q_S (5,); default a folded, well-conditioned pose in front of the base.
        joints: indices of the joints the objective constrains (default all five).
    """

    name = "preferred_pose"
    DEFAULT_POSE = (0.0, 0.8, -1.4, 1.2, 0.0)

    def __init__(self, preferred=None, joints=(0, 1, 2, 3, 4), gain: float = 0.5,
                 max_rate: float = 0.3):
        # the indices as given, before the int cast: np.array(..., dtype=int64) truncated 1.5
        # to 1 without a word and raised OverflowError for inf; bools and strings are mistakes
        try:
            given = np.array(joints, dtype=object).ravel().tolist() \
                if np.ndim(joints) == 1 else None
        except (TypeError, ValueError):
            given = None
        if given is None or not all(
                isinstance(j, int | np.integer | float | np.floating)
                and not isinstance(j, bool | np.bool_) and math.isfinite(j) and int(j) == j
                for j in given):
            raise ValueError(f"joints must be distinct indices in 0..4, got {joints!r}")
        self.joints = np.array([int(j) for j in given], dtype=np.int64)
        if np.any(self.joints < 0) or np.any(self.joints >= N_ARM) \
                or len(set(self.joints.tolist())) != len(self.joints):
            raise ValueError(f"joints must be distinct indices in 0..4, got {joints!r}")
        super().__init__(len(self.joints), N_DOF)
        pref = np.asarray(self.DEFAULT_POSE if preferred is None else preferred, dtype=float)
        if pref.shape != (N_ARM,) or not np.all(np.isfinite(pref)):
            raise ValueError(f"preferred must be a finite (5,) vector, got {preferred!r}")
        self.preferred = pref
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)

    def _fill(self, state, activation, jacobian, reference_rate) -> None:
        _preferred_pose_kernel(state.q, self.joints, self.preferred, self.gain, self.max_rate,
                               self.x, activation, jacobian, reference_rate)
