"""The per-episode metrics of the transport scenarios, one definition each.

:class:`EpisodeMetrics` takes every control cycle's diagnostics and infos and gives the
episode's metrics (the dict ``coop-env evaluate --json`` writes per episode, that ``coop-env
compare`` compares and ``coop-env policies`` tabulates); :func:`summarize` averages them over
episodes. The force metrics are the environment's (``coop_env.metrics``: the grasp force
``||f_i||`` and the internal force ``||f_i - mean_j f_j||``, per agent and cycle).

Per episode:

- ``success`` (obstacle: goal reached; teleop: the profile ran to the end without collision,
  broken grasp or cooperation stop), ``collision``, ``grasp_broken`` (a grasp overloaded),
  ``cooperation_stopped`` (an agent stopped: a channel time-out, a peer's stop or its own
  fault monitor), ``end_reason``; ``stops`` (added by
  :func:`~baselines.experiments.episode.run_episode`): by stopped agent, the first ``cause``
  and its ``time_s``;
- ``time_to_goal_s`` (None if not reached), ``duration_s``, ``cycles``;
- ``min_clearance_m``, ``min_manipulability``, ``max_act_manipulability``,
  ``max_act_obstacle``, ``leader_share`` (fraction of cycles in which the agent has the
  largest mu): dicts by agent;
- ``grasp_force_max_N``, ``grasp_force_rms_N``, ``internal_force_max_N``,
  ``internal_force_rms_N``, ``internal_force_mean_N``: over agents and cycles;
- ``tool_velocity_mismatch_max`` and ``_mean``: the largest difference between two agents'
  commanded tool twists (the kinematic constraint of eq. 7) [m/s, rad/s];
- ``path_deviation_max_m``: the object's largest lateral distance from the straight start-goal
  line (obstacle scenario);
- ``xdot_coop_jump_max`` [m/s per cycle] and ``xdot_coop_jump_time_s``: the largest change of
  the cooperative velocity's linear part from one cycle to the next beyond the reference's own
  change, ``||(xdot_coop - xdot_ref)(k) - (xdot_coop - xdot_ref)(k-1)||``, over the pairs of
  cycles in which every agent cooperated (a safe stop's step to zero is not a jump of the
  control law), and when it happened (the continuity of the control output; ``docs/tpik.md``);
- ``fusion_age_mean_cycles``: how old, on average over the cooperating agents and cycles, the
  oldest datagram an agent fused was (0 on an ideal channel; the delay-consistent fusion fuses
  the newest cycle held from every agent, ``controllers.cooperation.agent``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["EpisodeMetrics", "summarize"]


class EpisodeMetrics:
    """Accumulates one episode of the transport environment, cycle by cycle.

    Args:
        agents: the agent names (team order).
        scenario: ``"teleop"`` or ``"obstacle"``.
        start, goal: the object's start position (3) and goal [x, y, yaw] (3).
        dt: the control period [s].
    """

    def __init__(self, agents: Sequence[str], scenario: str, start: np.ndarray,
                 goal: np.ndarray, dt: float) -> None:
        self.agents = list(agents)
        self.scenario = scenario
        self.dt = float(dt)
        n = len(self.agents)
        self.start = np.asarray(start, dtype=np.float64)[:2].copy()
        line = np.asarray(goal, dtype=np.float64)[:2] - self.start
        self._line = line
        self._line_len = float(np.hypot(*line))
        self.min_clear = np.full(n, np.inf)
        self.min_manip = np.full(n, np.inf)
        self.max_am = np.zeros(n)
        self.max_ao = np.zeros(n)
        self.leader = np.zeros(n)
        self.grasp_max = self.grasp_sq = 0.0
        self.internal_max = self.internal_sq = self.internal_sum = 0.0
        self.mismatch_max = self.mismatch_sum = 0.0
        self.dev_max = 0.0
        self.jump_max = 0.0
        self.jump_time: float | None = None
        self._last_dev: np.ndarray | None = None  # xdot_coop - xdot_ref of the last cycle
        self.age_sum = 0.0
        self.age_count = 0
        self.cycles = 0
        self.collision = False

    def add(self, diagnostics, infos: Mapping[str, Mapping], object_pos: np.ndarray) -> None:
        """One cycle: the policy's diagnostics, the env's infos after the step, and the object
        position the cycle started from."""
        grasp = np.array([infos[a]["grasp_force"] for a in self.agents])
        internal = np.array([infos[a]["internal_force"] for a in self.agents])
        clear = np.array([infos[a]["clearance"] for a in self.agents])
        self.grasp_max = max(self.grasp_max, float(grasp.max()))
        self.grasp_sq += float(grasp @ grasp)
        self.internal_max = max(self.internal_max, float(internal.max()))
        self.internal_sq += float(internal @ internal)
        self.internal_sum += float(internal.sum())
        np.minimum(self.min_clear, clear, out=self.min_clear)
        np.minimum(self.min_manip, diagnostics.manipulability, out=self.min_manip)
        np.maximum(self.max_am, diagnostics.act_manipulability, out=self.max_am)
        np.maximum(self.max_ao, diagnostics.act_obstacle, out=self.max_ao)
        mm = float(diagnostics.tool_velocity_mismatch)
        self.mismatch_max = max(self.mismatch_max, mm)
        self.mismatch_sum += mm
        self.leader[int(np.argmax(diagnostics.mu))] += 1
        if self.scenario == "obstacle" and self._line_len > 1e-9:
            rel = np.asarray(object_pos[:2]) - self.start
            L = self._line
            self.dev_max = max(self.dev_max, abs(L[0] * rel[1] - L[1] * rel[0]) / self._line_len)
        self.collision |= any(bool(infos[a]["collision"]) for a in self.agents)
        coop = np.asarray(diagnostics.cooperating, dtype=bool)
        self.age_sum += float(np.asarray(diagnostics.fusion_age)[coop].sum())
        self.age_count += int(coop.sum())
        if bool(np.all(coop)):
            dev = diagnostics.xdot_coop[:3] - diagnostics.xdot_ref[:3]
            if self._last_dev is not None:
                jump = float(np.linalg.norm(dev - self._last_dev))
                if jump > self.jump_max:
                    self.jump_max, self.jump_time = jump, float(diagnostics.time)
            self._last_dev = dev
        else:
            self._last_dev = None
        self.cycles += 1

    def finish(self, end_reason: str, cooperation_stopped: bool, seed: int) -> dict:
        """The episode's metrics (module docstring)."""
        reached = end_reason == "goal"
        grasp_broken = end_reason == "overload"
        if self.scenario == "obstacle":
            success = reached
        else:
            success = end_reason == "max_cycles" and not (self.collision or grasp_broken
                                                          or cooperation_stopped)
        cycles = max(self.cycles, 1)
        n = len(self.agents)

        def by_agent(values) -> dict[str, float]:
            return {a: float(v) for a, v in zip(self.agents, values, strict=True)}

        return {
            "seed": int(seed),
            "success": bool(success),
            "collision": bool(self.collision),
            "grasp_broken": bool(grasp_broken),
            "cooperation_stopped": bool(cooperation_stopped),
            "end_reason": end_reason,
            "time_to_goal_s": cycles * self.dt if reached else None,
            "duration_s": cycles * self.dt,
            "cycles": int(cycles),
            "min_clearance_m": by_agent(self.min_clear),
            "min_manipulability": by_agent(self.min_manip),
            "max_act_manipulability": by_agent(self.max_am),
            "max_act_obstacle": by_agent(self.max_ao),
            "grasp_force_max_N": self.grasp_max,
            "grasp_force_rms_N": math.sqrt(self.grasp_sq / (cycles * n)),
            "internal_force_max_N": self.internal_max,
            "internal_force_rms_N": math.sqrt(self.internal_sq / (cycles * n)),
            "internal_force_mean_N": self.internal_sum / (cycles * n),
            "tool_velocity_mismatch_max": self.mismatch_max,
            "tool_velocity_mismatch_mean": self.mismatch_sum / cycles,
            "leader_share": by_agent(self.leader / cycles),
            "path_deviation_max_m": self.dev_max,
            "xdot_coop_jump_max": self.jump_max,
            "xdot_coop_jump_time_s": self.jump_time,
            "fusion_age_mean_cycles": self.age_sum / max(self.age_count, 1),
        }


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


#: The numeric per-episode metrics :func:`summarize` averages.
MEAN_KEYS = ("duration_s", "grasp_force_max_N", "grasp_force_rms_N", "internal_force_max_N",
             "internal_force_rms_N", "internal_force_mean_N", "tool_velocity_mismatch_max",
             "tool_velocity_mismatch_mean", "path_deviation_max_m", "xdot_coop_jump_max",
             "fusion_age_mean_cycles")


def summarize(episodes: Sequence[dict]) -> dict:
    """Means and rates over episode metrics: rates of the booleans, means of the numbers
    (``time_to_goal_s`` over the episodes that reached it), per-agent means of the dict
    metrics, and the worst case of clearance, manipulability and ``xdot_coop_jump_max``."""
    if not episodes:
        raise ValueError("summarize: no episodes")
    out: dict = {"episodes": len(episodes)}
    for key in ("success", "collision", "grasp_broken", "cooperation_stopped"):
        out[f"{key}_rate"] = float(np.mean([bool(e[key]) for e in episodes]))
    out["time_to_goal_s"] = _mean(e["time_to_goal_s"] for e in episodes)
    # how often each kind of first stop happened, over agents and episodes (the peers named
    # in a cause are left out, so that the counts pool over scenes)
    causes: dict[str, int] = {}
    for e in episodes:
        for stop in e.get("stops", {}).values():
            kind = stop["cause"].split(":")[0]
            if kind == "fault":
                kind = stop["cause"]
            causes[kind] = causes.get(kind, 0) + 1
    if causes:
        out["stop_causes"] = dict(sorted(causes.items()))
    for key in MEAN_KEYS:
        if key in episodes[0]:
            out[key] = _mean(e[key] for e in episodes)
    for key in ("min_clearance_m", "min_manipulability", "leader_share",
                "max_act_manipulability", "max_act_obstacle"):
        agents = list(episodes[0][key])
        out[key] = {a: _mean(e[key][a] for e in episodes) for a in agents}
    out["worst_clearance_m"] = float(min(min(e["min_clearance_m"].values()) for e in episodes))
    out["worst_manipulability"] = float(min(min(e["min_manipulability"].values())
                                            for e in episodes))
    if "xdot_coop_jump_max" in episodes[0]:
        out["worst_xdot_coop_jump"] = float(max(e["xdot_coop_jump_max"] for e in episodes))
    return out
