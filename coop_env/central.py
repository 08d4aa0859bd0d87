"""Centralized single-agent Gymnasium view of the cooperative transport environment.

One learner controls all agents: the action is the concatenation of the per-agent actions
(``8 N``, agent order ``youbot_a, youbot_b, ...``), the observation the concatenation of the
per-agent observations (``N (39 + 4 K)``), the reward the team reward; ``terminated`` and
``truncated`` are those of the (simultaneous) team episode.

``obs_dtype`` (default ``"float32"``, what learners take; ``"float64"`` gives the parallel
environment's values unrounded) is the dtype of the observations and of both spaces; actions of
either float dtype are accepted (the simulation runs in float64).

**Info**: one flat dict, the same keys from ``reset`` to the last step, numbers and numpy
arrays only (so that Gymnasium's vector envs, SB3's ``VecEnv`` and TorchRL's info readers can
stack it): the team's values once (:data:`TEAM_INFO_KEYS`: ``time``, ``end_reason``,
``object_twist``, ``goal_error``, ``reward_<term>``), every other per-agent info of
:class:`~coop_env.transport_env.CoopTransportEnv` stacked over the agents in agent order:

| key | shape | meaning |
|---|---|---|
| grasp_wrench | (N, 6) | each weld's force, torque on the object, world (N, N m) |
| grasp_force | (N,) | ``||f_i||`` (N) |
| internal_force | (N,) | ``||f_i - mean_j f_j||`` (N) |
| clearance | (N,) | each base box to the nearest obstacle surface (m; 100: none) |
| collision | (N,) | bool: agent i touches an obstacle |
| base_cmd_world | (N, 3) | base servo set-points applied, world |
| object_twist | (6,) | the object's twist, world |
| goal_error | (3,) | [dx, dy, dyaw] object to goal |
| time | - | simulated time (s) |
| reward_<term> | - | the team reward's terms |
| end_reason | - | int, index into ``coop_env.transport_env.END_REASONS`` (0: running) |
"""

from __future__ import annotations

import gymnasium
import numpy as np

from coop_env.transport_env import REWARD_TERMS, CoopTransportEnv, check_obs_dtype, real_array

TEAM_INFO_KEYS = ("time", "end_reason", "object_twist", "goal_error",
                  *(f"reward_{t}" for t in REWARD_TERMS))
"""Info keys equal for every agent: given once, not stacked."""


class CentralTransportEnv(gymnasium.Env):
    """Joint action and observation over all agents of :class:`CoopTransportEnv`.

    Copies (pickle, cloudpickle, deepcopy) continue bitwise like the original (those of the
    parallel environment inside). ``render_mode="human"`` without a display raises
    :class:`coop_env.NoDisplayError` at the first render (the first ``reset``).
    """

    metadata = {"render_modes": list(CoopTransportEnv.metadata["render_modes"]),
                "render_fps": CoopTransportEnv.metadata["render_fps"]}

    def __init__(self, scenario: str = "obstacle", render_mode: str | None = None, *,
                 obs_dtype: str = "float32", **kwargs):
        self.obs_dtype = check_obs_dtype(obs_dtype)
        # float64 inside: the parallel env's own default, the joint observation is cast once
        self.par = CoopTransportEnv(scenario, render_mode=render_mode, **kwargs)
        self.metadata = {**type(self).metadata,
                         "render_modes": list(self.par.metadata["render_modes"]),
                         "render_fps": self.par.metadata["render_fps"]}
        self.render_mode = render_mode
        agents = self.par.possible_agents
        lows = [self.par.action_space(a).low for a in agents]
        highs = [self.par.action_space(a).high for a in agents]
        # bounds in the space's dtype (float32: rounded; the env clips to its float64 limits)
        self.action_space = gymnasium.spaces.Box(np.concatenate(lows).astype(self.obs_dtype),
                                                 np.concatenate(highs).astype(self.obs_dtype),
                                                 dtype=self.obs_dtype)
        dim = self.par.obs_dim * len(agents)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), self.obs_dtype)
        self._last_obs = np.zeros(dim, dtype=self.obs_dtype)

    @property
    def model(self):
        return self.par.model

    @property
    def data(self):
        return self.par.data

    def _join(self, obs: dict) -> np.ndarray:
        if obs:
            self._last_obs = np.concatenate([obs[a] for a in self.par.possible_agents]
                                            ).astype(self.obs_dtype, copy=False)
        return self._last_obs.copy()

    def _info(self, infos: dict) -> dict:
        agents = self.par.possible_agents
        first = infos[agents[0]]
        out = {k: first[k] for k in TEAM_INFO_KEYS}
        for k in first:
            if k not in out:
                out[k] = np.array([infos[a][k] for a in agents])  # (N, ...) a new array
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.par.reset(seed=seed, options=options)
        return self._join(obs), self._info(infos)

    def step(self, action):
        try:
            a = real_array(action)  # complex values and strings refused, as per agent
        except TypeError:
            raise ValueError(f"joint action must be real numbers, got {action!r}") from None
        if a.shape != self.action_space.shape:
            raise ValueError(f"joint action must have shape {self.action_space.shape}, "
                             f"got {a.shape}")
        actions = {ag: a[8 * i: 8 * i + 8] for i, ag in enumerate(self.par.possible_agents)}
        obs, rew, term, trunc, infos = self.par.step(actions)
        agent0 = self.par.possible_agents[0]
        return (self._join(obs), float(rew[agent0]), bool(term[agent0]), bool(trunc[agent0]),
                self._info(infos))

    def render(self):
        return self.par.render()

    def close(self):
        self.par.close()
