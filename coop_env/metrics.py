"""The force metrics, one definition each (``docs/architecture.md``, "Metrics").

From the grasp wrenches (the force each gripper's weld applies to the object, world frame, N):

- **grasp force** of agent i: ``||f_i||``, the whole force of its grasp; it includes the share
  of the load the agent carries (about 3 N per grasp for the 0.6 kg bar);
- **internal force** of agent i: ``||f_i - mean_j f_j||``, what is left of its grasp force after
  an equal share of the net force on the object (the load, gravity included): the part that
  squeezes or stretches the object rather than carries it. The internal forces of a team sum
  to a zero vector.

The environment reports both per agent in its infos (``grasp_force``, ``internal_force``), the
evaluation's JSON reports their maxima and RMS over agents and cycles
(``grasp_force_max_N``, ``grasp_force_rms_N``, ``internal_force_max_N``,
``internal_force_rms_N``), the comparisons and the learning rewards use them.
"""

from __future__ import annotations

import numpy as np

from coop_env import _kernels as kn

__all__ = ["grasp_and_internal_forces", "grasp_force", "internal_force"]


def grasp_and_internal_forces(grasp_wrench) -> tuple[np.ndarray, np.ndarray]:
    """``(grasp_force (N,), internal_force (N,))`` of the (N, 6) or (N, 3) grasp wrenches (their
    first three entries are the force [N])."""
    w = np.ascontiguousarray(grasp_wrench, dtype=np.float64)
    if w.ndim != 2 or w.shape[0] < 1 or w.shape[1] not in (3, 6):
        raise ValueError(f"grasp_wrench must be (N, 6) or (N, 3), got shape {w.shape}")
    if not np.isfinite(w).all():
        raise ValueError("grasp_wrench contains NaN or inf")
    out = np.empty((2, w.shape[0]))
    kn.grasp_forces(w, out)
    return out[0], out[1]


def grasp_force(grasp_wrench) -> np.ndarray:
    """``||f_i||`` per agent (N,)."""
    return grasp_and_internal_forces(grasp_wrench)[0]


def internal_force(grasp_wrench) -> np.ndarray:
    """``||f_i - mean_j f_j||`` per agent (N,)."""
    return grasp_and_internal_forces(grasp_wrench)[1]
