"""Centralized single-agent Gymnasium view of the cooperative transport environment.

One learner controls all agents: the action is the concatenation of the per-agent actions
(``8 N``, agent order ``youbot_a, youbot_b, ...``), the observation the concatenation of the
per-agent observations (``N (39 + 4 K)``), the reward the team reward; ``terminated`` and
``truncated`` are those of the (simultaneous) team episode. ``info`` holds the per-agent infos
under ``info["agents"]``.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from coop_env.transport_env import CoopTransportEnv


class CentralTransportEnv(gymnasium.Env):
    """Joint action and observation over all agents of :class:`CoopTransportEnv`."""

    def __init__(self, scenario: str = "obstacle", render_mode: str | None = None, **kwargs):
        self.par = CoopTransportEnv(scenario, render_mode=render_mode, **kwargs)
        self.metadata = dict(self.par.metadata)
        self.render_mode = render_mode
        agents = self.par.possible_agents
        lows = [self.par.action_space(a).low for a in agents]
        highs = [self.par.action_space(a).high for a in agents]
        self.action_space = gymnasium.spaces.Box(np.concatenate(lows), np.concatenate(highs),
                                                 dtype=np.float64)
        dim = self.par.obs_dim * len(agents)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float64)
        self._last_obs = np.zeros(dim)

    @property
    def model(self):
        return self.par.model

    @property
    def data(self):
        return self.par.data

    def _join(self, obs: dict) -> np.ndarray:
        if obs:
            self._last_obs = np.concatenate([obs[a] for a in self.par.possible_agents])
        return self._last_obs.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.par.reset(seed=seed, options=options)
        return self._join(obs), {"agents": infos}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"joint action must have shape {self.action_space.shape}, "
                             f"got {a.shape}")
        actions = {ag: a[8 * i: 8 * i + 8] for i, ag in enumerate(self.par.possible_agents)}
        obs, rew, term, trunc, infos = self.par.step(actions)
        agent0 = self.par.possible_agents[0]
        return (self._join(obs), float(rew[agent0]), bool(term[agent0]), bool(trunc[agent0]),
                {"agents": infos})

    def render(self):
        return self.par.render()

    def close(self):
        self.par.close()
