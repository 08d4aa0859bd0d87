"""The per-cycle trace of one episode (``coop-env evaluate --trace``, the figures' input).

One row per control cycle: ``t`` (T), ``xdot_ref`` (T,6), ``xdot_noncoop`` (T,N,6),
``xdot_coop`` (T,6), ``mu``, ``error_norm``, ``act_manipulability``, ``act_obstacle``,
``act_joint_limits``, ``grasp_force``, ``internal_force``, ``clearance``, ``manipulability``,
``cooperating`` (each T,N), ``tool_twist_cmd`` (T,N,6), ``object_pos`` (T,3), ``base_pose``
(T,N,3), ``grasp_wrench`` (T,N,6), ``tool_velocity_mismatch`` (T), ``xdot_arm`` (T,6: the
twist the arms tracked, the arm agreement's, else ``xdot_coop``); plus ``obstacles`` (K,3),
``goal`` (3), ``agents`` (N). Twists ``[vx vy vz wx wy wz]``, world frame; agent order
``possible_agents``; forces from ``coop_env.metrics``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["TRACE_KEYS", "TraceRecorder"]

#: The per-cycle rows of a trace.
TRACE_KEYS = ("t", "xdot_ref", "xdot_noncoop", "xdot_coop", "mu", "error_norm",
              "act_manipulability", "act_obstacle", "act_joint_limits", "grasp_force",
              "internal_force", "clearance", "object_pos", "manipulability", "cooperating",
              "tool_twist_cmd", "base_pose", "grasp_wrench", "tool_velocity_mismatch",
              "xdot_arm")
_DIAGNOSTIC = ("xdot_ref", "xdot_noncoop", "xdot_coop", "mu", "error_norm", "act_manipulability",
               "act_obstacle", "act_joint_limits", "manipulability", "cooperating",
               "tool_twist_cmd", "xdot_arm")


class TraceRecorder:
    """Collects the trace rows of one episode (module docstring)."""

    def __init__(self, agents: Sequence[str], obs_index: Mapping[str, slice]) -> None:
        self.agents = list(agents)
        self._pose = obs_index["base_pose"]
        self._obj = obs_index["object_pos"]
        self.rows: dict[str, list] = {k: [] for k in TRACE_KEYS}

    def add(self, diagnostics, infos: Mapping[str, Mapping],
            observations: Mapping[str, np.ndarray]) -> None:
        """One cycle: its diagnostics, the infos after the step, and the observations the
        cycle started from."""
        r, d, agents = self.rows, diagnostics, self.agents
        r["t"].append(d.time)
        for k in _DIAGNOSTIC:
            r[k].append(np.array(getattr(d, k)))
        r["tool_velocity_mismatch"].append(float(d.tool_velocity_mismatch))
        r["grasp_force"].append([infos[a]["grasp_force"] for a in agents])
        r["internal_force"].append([infos[a]["internal_force"] for a in agents])
        r["clearance"].append([infos[a]["clearance"] for a in agents])
        r["grasp_wrench"].append(np.stack([infos[a]["grasp_wrench"] for a in agents]))
        r["object_pos"].append(np.array(observations[agents[0]][self._obj]))
        r["base_pose"].append(np.stack([observations[a][self._pose] for a in agents]))

    def arrays(self, obstacles: np.ndarray, goal: np.ndarray) -> dict[str, np.ndarray]:
        """The trace as arrays (``cooperating`` boolean, the rest float64)."""
        out = {k: np.asarray(v, dtype=bool if k == "cooperating" else np.float64)
               for k, v in self.rows.items()}
        out["obstacles"] = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3).copy()
        out["goal"] = np.asarray(goal, dtype=np.float64).copy()
        out["agents"] = np.array(self.agents)
        return out
