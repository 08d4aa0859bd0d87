"""o6: arm preferred pose (paper section 2.4)."""

from __future__ import annotations

import numpy as np

from controllers.tasks.base import Task, check_positive, saturate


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
        self.joints = np.array(joints, dtype=np.int64)
        if self.joints.ndim != 1 or np.any(self.joints < 0) or np.any(self.joints > 4) \
                or len(set(self.joints.tolist())) != len(self.joints):
            raise ValueError(f"joints must be distinct indices in 0..4, got {joints!r}")
        super().__init__(len(self.joints))
        pref = np.asarray(self.DEFAULT_POSE if preferred is None else preferred, dtype=float)
        if pref.shape != (5,) or not np.all(np.isfinite(pref)):
            raise ValueError(f"preferred must be a finite (5,) vector, got {preferred!r}")
        self.preferred = pref
        self.gain = check_positive("gain", gain)
        self.max_rate = check_positive("max_rate", max_rate, allow_inf=True)
        self.activation[:] = 1.0
        self._all_joints = self.joints.tolist() == [0, 1, 2, 3, 4]
        for row, j in enumerate(self.joints):
            self.jacobian[row, j] = 1.0

    def update(self, state) -> None:
        if self._all_joints:  # the default: the same values without two fancy indexings
            self.x[:] = state.q
            np.subtract(self.preferred, self.x, out=self.reference_rate)
        else:
            self.x[:] = state.q[self.joints]
            np.subtract(self.preferred[self.joints], self.x, out=self.reference_rate)
        self.reference_rate *= self.gain
        saturate(self.reference_rate, self.max_rate)
