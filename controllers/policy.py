"""Decentralized cooperative agent (paper section 3.2, Algorithm 2) -- DRAFT structure.

One :class:`CooperativeAgent` per robot. It reads only its own observation and what arrives over
the :class:`controllers.channel.Channel`; the kinematic work is injected as two callables, so
this module does not depend on how the task hierarchy is built:

- ``noncoop(obs) -> (ydot, tool_jacobian)``: the agent's TPIK with action Am, as if alone
  (Algorithm 2 line 2), and its 6x8 tool Jacobian prolonged to the object frame (section 3.1);
- ``coop(obs, xtilde) -> ydot``: the coordinated TPIK (Algorithm 1) with action Ac, i.e. the
  constrained tool-velocity tracking of ``xtilde`` on top (line 12).

A control cycle has two phases, run for all agents in turn (the environment's step is the
barrier between cycles)::

    for agent in agents: agent.communicate(obs[agent.name], now)   # lines 1-5: solve Am, send
    actions = {a.name: a.act(now) for a in agents}                  # lines 6-13: receive, fuse

Payload of a datagram: ``(xdot_t,i, H_i, c_i)``, the paper's pair plus the agent's own
log-correction of its weight (0 unless set with :meth:`set_correction`), so that every agent
weights agent i with the same ``mu_i exp(c_i)`` (eq. 19) without a central coordinator.

Safe stop: before an agent has heard from every other agent, and for good once any of them has
been silent for longer than the channel's time-out (section 4), :meth:`act` returns zero
velocities; ``info`` says why.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from controllers.channel import Channel
from controllers.cooperation import CooperativeStep, cooperative_step, motion_space

__all__ = ["CooperativeAgent", "OBS_XDOT_REF"]

#: Slice of ``xdot_ref`` in an agent's observation (docs/architecture.md).
OBS_XDOT_REF = slice(30, 36)

NoncoopSolver = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
CoopSolver = Callable[[np.ndarray, np.ndarray], np.ndarray]


class CooperativeAgent:
    """The cooperative coordination policy of one agent (Algorithm 2), N >= 2 agents.

    Args:
        name: this agent's name (one of ``channel.agents``; their order is the agent order).
        channel: the shared channel (each agent only sends and receives under its own name).
        noncoop, coop: the injected TPIK solvers (module docstring).
        weighting: ``"paper"``, ``"equal"`` or ``"leader"`` (see ``cooperative_step``).
        mu0: eq. 19's ``mu0 > 0``. leader: the leader's name for ``weighting="leader"``.
        obs_index: ``env.unwrapped.obs_index`` (only ``xdot_ref`` is read here).
    """

    def __init__(
        self,
        name: str,
        channel: Channel,
        noncoop: NoncoopSolver,
        coop: CoopSolver,
        *,
        weighting: str = "paper",
        mu0: float = 0.1,
        leader: str | None = None,
        obs_index: Mapping[str, slice] | None = None,
    ) -> None:
        if name not in channel.agents:
            raise ValueError(f"name: {name!r} is not one of the channel's agents "
                             f"{channel.agents}")
        self.name = name
        self.channel = channel
        self.agents: Sequence[str] = channel.agents
        self.index = self.agents.index(name)
        self.noncoop = noncoop
        self.coop = coop
        self.weighting = weighting
        self.mu0 = float(mu0)
        if weighting == "leader":
            if leader not in self.agents:
                raise ValueError(f"leader: expected one of {self.agents}, got {leader!r}")
            self._leader = self.agents.index(leader)
        else:
            self._leader = None
        self._xdot_ref_slice = OBS_XDOT_REF if obs_index is None else obs_index["xdot_ref"]
        self.reset()

    def reset(self) -> None:
        """Start a new episode: cooperating again, no correction, nothing computed."""
        self.correction = 0.0
        self.stopped = False
        self.step_result: CooperativeStep | None = None
        self._obs: np.ndarray | None = None
        self._own: tuple[np.ndarray, np.ndarray] | None = None
        self.info: dict = {}

    def set_correction(self, c: float) -> None:
        """Per-agent log-correction of this agent's weight, ``mu_i * exp(c)`` (residual
        learning sets it every cycle); it travels with the agent's datagrams."""
        c = float(c)
        if not np.isfinite(c):
            raise ValueError(f"c: must be finite, got {c}")
        self.correction = c

    # ------------------------------------------------------------------------- phase 1
    def communicate(self, obs: np.ndarray, now: float) -> None:
        """Lines 1-5: non-cooperative TPIK (Am), ``xdot_t,i = J_t,i ydot_i`` (eq. 16),
        ``H_i`` (eq. 9), and send them."""
        obs = np.asarray(obs, dtype=np.float64)
        self._obs = obs
        ydot, J = self.noncoop(obs)
        xdot = J @ ydot
        H = motion_space(J)
        self._own = (xdot, H)
        self.channel.send(self.name, now, (xdot, H, self.correction))

    # ------------------------------------------------------------------------- phase 2
    def act(self, now: float) -> np.ndarray:
        """Lines 6-13: fuse (eqs. 17, 19), project (eq. 18), coordinated TPIK (Ac).

        Returns the control vector ``ydot`` (8,), zeros while waiting or after a time-out.
        """
        if self._own is None or self._obs is None:
            raise RuntimeError("act() before communicate() in this cycle")
        packets = self.channel.receive(self.name, now)
        lost = self.channel.timed_out_senders(self.name, now)
        if lost:
            self.stopped = True  # the paper stops the cooperation; we do not resume it
        missing = [a for a in self.agents if a != self.name and a not in packets]
        if self.stopped or missing:
            self.info = {"cooperating": False, "stopped": self.stopped,
                         "timed_out": lost, "waiting_for": missing}
            self._own = None
            return np.zeros(8)
        X = np.empty((len(self.agents), 6))
        Hs: list[np.ndarray] = []
        c = np.zeros(len(self.agents))
        for i, a in enumerate(self.agents):
            if a == self.name:
                X[i], H, c[i] = self._own[0], self._own[1], self.correction
            else:
                X[i], H, c[i] = packets[a].payload
            Hs.append(H)
        step = cooperative_step(
            self._obs[self._xdot_ref_slice], X, Hs, weighting=self.weighting, mu0=self.mu0,
            leader=self._leader, correction=c if c.any() else None)
        self.step_result = step
        self.info = {"cooperating": True, "stopped": False, "timed_out": [],
                     "waiting_for": [], "xdot_noncoop": X}
        self._own = None
        return np.asarray(self.coop(self._obs, step.references[self.index]), dtype=np.float64)
