"""Scripted policies for the ``coop_env`` transport environment (paper section 3 and the
references it is compared with).

``ScriptedPolicy(env, spec, ...)`` builds the policy named by ``spec``:

- ``"tpik"`` (= ``"paper"``), ``"equal"``, ``"leader-<agent>"``: :class:`CooperativePolicy`,
  one decentralized :class:`~controllers.cooperation.agent.CooperativeAgent` per robot talking
  over a simulated :class:`~controllers.cooperation.channel.Channel` (the weights of eq. 19,
  equal weights, or one agent imposing its velocity);
- ``"noncoop"``: :class:`NoncoopPolicy`, every agent executes its own Am solution, without
  coordination (what happens without the paper's contribution);
- ``"centralized"``: :class:`CentralizedPolicy`, one TPIK over all robots' stacked velocities
  with the grasp constraint ``G ydot = 0`` (eq. 8) on top, the solution the paper discards for
  its communication cost (it reads every observation).

All of them act on the observations alone (``env.unwrapped.obs_index`` says where things are)
and never import the environment. ``policy.act(observations) -> {agent: ydot}`` per control
cycle; ``policy.diagnostics`` (:class:`~controllers.cooperation.diagnostics.CycleDiagnostics`)
says what the cycle computed.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from controllers.cooperation import _core
from controllers.cooperation.agent import CooperativeAgent, JointHold, solve_alone
from controllers.cooperation.channel import Channel, check_nonneg, check_probability
from controllers.cooperation.config import DEFAULT_CONFIG, ControllerConfig
from controllers.cooperation.diagnostics import CycleDiagnostics, diagnose
from controllers.cooperation.view import ObservationParser
from controllers.tpik import TPIKSolver, check_number
from controllers.youbot import CooperativeYouBotTPIK

__all__ = ["MEASURED_TEAM_SIZES", "POLICIES", "CentralizedPolicy", "CooperativePolicy",
           "NoncoopAgent", "NoncoopPolicy", "ScriptedPolicy", "agent_tpik", "make_agent",
           "parse_policy"]

POLICIES = ("tpik", "paper", "equal", "leader-<agent>", "noncoop", "centralized")
_N_ARM = 5


def parse_policy(policy: str, agents: Sequence[str]) -> tuple[str, str, str | None]:
    """``(kind, weighting, leader)`` of a policy spec; ValueError listing the valid forms."""
    if not isinstance(policy, str):
        raise ValueError(f"policy must be a string, got {policy!r}")
    if policy in ("tpik", "paper"):
        return "cooperative", "paper", None
    if policy == "equal":
        return "cooperative", "equal", None
    if policy in ("noncoop", "centralized"):
        return policy, "paper", None
    if policy.startswith("leader-"):
        leader = policy[len("leader-"):]
        if leader not in agents:
            raise ValueError(f"policy {policy!r}: leader must be one of {list(agents)}")
        return "cooperative", "leader", leader
    raise ValueError(f"unknown policy {policy!r}; choose one of tpik, equal, "
                     + ", ".join(f"leader-{a}" for a in agents) + ", noncoop, centralized")


def agent_tpik(max_obstacles: int, config: ControllerConfig = DEFAULT_CONFIG,
               dt: float = 0.01) -> CooperativeYouBotTPIK:
    """One agent's kinematic layer (its Am solve and Algorithm 1's TPIK 1 and 2) as ``config``
    sets it up, for ``max_obstacles`` obstacle rows of the observation and the control period
    ``dt`` [s]."""
    c = config
    return CooperativeYouBotTPIK(max_obstacles, task_params=c.task_params,
                                 level_regularization=c.level_regularization, am=c.am,
                                 tpik1=c.tpik1, tpik2=c.tpik2, vehicle_period=c.vehicle_period,
                                 tpik2_tool_level=_core.SHARED_DAMPING_TOOL_LEVEL
                                 if c.shared_damping else None, dt=dt)


class NoncoopAgent:
    """One robot executing its own action-Am solution, without coordination: the ``noncoop``
    reference as one agent with :class:`~controllers.cooperation.agent.CooperativeAgent`'s
    two-phase interface (``send`` returns None: there is nothing to exchange)."""

    def __init__(self, name: str, team: Sequence[str], tpik, obs_index: Mapping[str, slice], *,
                 config: ControllerConfig = DEFAULT_CONFIG, dt: float = 0.01) -> None:
        self.name = str(name)
        self.team = tuple(str(a) for a in team)
        if self.name not in self.team:
            raise ValueError(f"name: {name!r} is not one of the team {list(self.team)}")
        self.peers = tuple(a for a in self.team if a != self.name)
        self.tpik = tpik
        self.parser = ObservationParser(obs_index)
        self.config = config
        self.dt = float(dt)
        self.hold = JointHold(config.hold_gain, self.dt)
        self.reset()

    def reset(self, now: float = 0.0) -> None:
        """Start an episode (``now`` is unused: there is no time-out without exchange)."""
        self.stopped = False
        self.dropped = {"foreign": 0, "own": 0, "stale": 0}
        self.record = None
        self.hold.reset()
        self.tpik.reset()

    def send(self, obs, now: float) -> None:
        """Nothing to send."""
        return None

    def act(self, obs, received=(), now: float = 0.0) -> np.ndarray:
        """The agent's own Am solution (Algorithm 2 line 2 alone), through the joint hold."""
        rec, _ = solve_alone(float(now), self.parser.parse(obs, self.name), self.tpik)
        rec.command = rec.ydot_noncoop
        self.record = rec
        return self.hold(rec.command, rec.view.q)


def make_agent(name: str, team: Sequence[str], obs_index: Mapping[str, slice],
               policy: str = "tpik", *, config: ControllerConfig | None = None,
               dt: float = 0.01, latency: float = 0.0) -> CooperativeAgent | NoncoopAgent:
    """One agent of ``policy`` built from what the environment publishes (the team's names in
    fusion order, the observation layout, the control period) and the controller's
    parameters: a :class:`~controllers.cooperation.agent.CooperativeAgent` for ``tpik``,
    ``paper``, ``equal`` and ``leader-<agent>``, a :class:`NoncoopAgent` for ``noncoop``. The
    in-process policies build the same agents; this is what one process per robot calls.
    ``latency`` [s]: the most a datagram takes to arrive, which sizes a cooperative agent's
    fusion history (:func:`~controllers.cooperation.agent.history_cycles`).
    ``centralized`` reads every robot's observation and has no per-agent form (ValueError)."""
    team = [str(a) for a in team]
    kind, weighting, leader = parse_policy(policy, team)
    if kind == "centralized":
        raise ValueError("policy 'centralized' solves one TPIK over every robot's observation: "
                         "it cannot run as one agent per robot")
    cfg = DEFAULT_CONFIG if config is None else config
    if not isinstance(cfg, ControllerConfig):
        raise ValueError(f"config: expected a ControllerConfig, got {type(cfg).__name__}")
    tpik = agent_tpik(ObservationParser(obs_index).max_obstacles, cfg, dt)
    if kind == "noncoop":
        return NoncoopAgent(name, team, tpik, obs_index, config=cfg, dt=dt)
    return CooperativeAgent(name, team, tpik, obs_index, config=cfg, weighting=weighting,
                            leader=leader, dt=dt, latency=latency)


#: The team sizes the scripted controllers are measured for (the stress campaign's agents grid,
#: the paper-claim tests); a larger team gets a warning (:class:`ScriptedPolicy`).
MEASURED_TEAM_SIZES = range(2, 5)


class ScriptedPolicy:
    """A scripted policy for the ``coop_env`` ParallelEnv (module docstring); the class built
    depends on ``policy``.

    Args:
        env: the ParallelEnv (or anything whose ``.unwrapped`` has ``possible_agents``,
            ``obs_index`` and ``control_hz``; its ``arm_limits``, where present, sets the
            joint-limit task's parameter set unless ``config`` names one).
        policy: ``"tpik"``, ``"paper"``, ``"equal"``, ``"leader-<agent>"``, ``"noncoop"`` or
            ``"centralized"``.
        config: :class:`~controllers.cooperation.config.ControllerConfig` (default
            :data:`~controllers.cooperation.config.DEFAULT_CONFIG`).
        mu0, squeeze, hold_gain, arm_agreement, channel_timeout: override those fields of
            ``config`` (``channel_timeout`` is its ``timeout``).
        channel_loss, channel_delay, channel_jitter: the simulated channel (ideal by default).
        seed: seeds the channel's loss and jitter draws.
        serialize: send the datagrams through their byte layout (as a socket would).

    Reference policies ignore the correction (there is no fusion), the eq. 20 request and the
    channel; the arm agreement is a cooperative-policy feature.

    Team sizes: measured for 2-4 robots (:data:`MEASURED_TEAM_SIZES`). Larger teams run, with a
    warning: the internal force of the over-constrained grasp grows with the team (measured:
    the README's environment section, "Team size").
    """

    def __new__(cls, *args, **kwargs):
        if cls is ScriptedPolicy:
            env = args[0] if args else kwargs.get("env")
            spec = args[1] if len(args) > 1 else kwargs.get("policy", "tpik")
            agents = list(getattr(env, "unwrapped", env).possible_agents)
            kind = parse_policy(spec, agents)[0]
            cls = {"cooperative": CooperativePolicy, "noncoop": NoncoopPolicy,
                   "centralized": CentralizedPolicy}[kind]
        return super().__new__(cls)

    def __init__(self, env, policy: str = "tpik", *, config: ControllerConfig | None = None,
                 mu0: float | None = None, squeeze: float | None = None,
                 hold_gain: float | None = None, arm_agreement: bool | None = None,
                 channel_loss: float = 0.0, channel_delay: float = 0.0,
                 channel_jitter: float = 0.0, channel_timeout: float | None = None,
                 seed: int | None = None, serialize: bool = False) -> None:
        u = getattr(env, "unwrapped", env)
        self.agents: list[str] = list(u.possible_agents)
        if len(self.agents) < 2:
            raise ValueError(f"cooperation needs at least 2 agents, got {self.agents}")
        if len(self.agents) > max(MEASURED_TEAM_SIZES):
            warnings.warn(f"ScriptedPolicy: {len(self.agents)} agents; the scripted controllers "
                          f"are measured for {min(MEASURED_TEAM_SIZES)}-"
                          f"{max(MEASURED_TEAM_SIZES)} robots, and larger teams squeeze the "
                          "object hard enough to overload a grasp", UserWarning, stacklevel=2)
        self.obs_index = dict(u.obs_index)
        self.dt = 1.0 / float(u.control_hz)
        self.policy = policy
        self.kind, self.weighting, self.leader = parse_policy(policy, self.agents)
        cfg = DEFAULT_CONFIG if config is None else config
        if not isinstance(cfg, ControllerConfig):
            raise ValueError(f"config: expected a ControllerConfig, got {type(cfg).__name__}")
        # checked here under their own names (every policy kind: a reference policy ignores
        # the channel, but a bad value is a mistake all the same)
        channel_loss = check_probability("channel_loss", channel_loss)
        channel_delay = check_nonneg("channel_delay", channel_delay)
        channel_jitter = check_nonneg("channel_jitter", channel_jitter)
        if channel_timeout is not None:
            t = check_number("channel_timeout", channel_timeout)
            if not t > 0.0:  # inf allowed (never time out); NaN refused
                raise ValueError(f"channel_timeout: must be > 0, got {channel_timeout!r}")
        changes = {k: v for k, v in (("mu0", mu0), ("squeeze", squeeze),
                                     ("hold_gain", hold_gain), ("arm_agreement", arm_agreement),
                                     ("timeout", channel_timeout)) if v is not None}
        cfg = cfg.replace(**changes) if changes else cfg
        # the joint-limit task keeps clear of where the env's arm drivers stop the joints
        self.config = cfg.with_joint_limits(getattr(u, "arm_limits", "mechanical"))
        self.mu0 = self.config.mu0
        self.parser = ObservationParser(self.obs_index)
        self.max_obstacles = self.parser.max_obstacles
        self.tpiks = [agent_tpik(self.max_obstacles, self.config, self.dt) for _ in self.agents]
        self._channel_kw = dict(loss=channel_loss, delay=channel_delay, jitter=channel_jitter,
                                cycle=self.dt, seed=seed, serialize=serialize)
        self._correction = np.zeros(len(self.agents))
        self._clear_diagnostics()
        self._time = 0.0
        self._setup()

    def _setup(self) -> None:  # pragma: no cover - subclasses
        raise NotImplementedError

    # ------------------------------------------------------------------------- diagnostics
    @property
    def diagnostics(self) -> CycleDiagnostics:
        """What the last cycle computed (zeros before the first one). Built from the agents'
        records on first access after a cycle: a caller that never reads it (a benchmark, a
        training loop) does not pay for it."""
        if self._pending is not None:
            records, kind = self._pending
            self._pending = None
            self._diagnostics = diagnose(records, kind, self.mu0)
        return self._diagnostics

    def _clear_diagnostics(self) -> None:
        self._pending: tuple[list, str] | None = None
        self._diagnostics = CycleDiagnostics.empty(len(self.agents))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(policy={self.policy!r}, agents={self.agents})"

    # ------------------------------------------------------------------------- episode
    def reset(self, observations: Mapping[str, np.ndarray] | None = None, *,
              seed: int | None = None) -> None:
        """Start an episode at time 0 (``seed`` re-seeds the channel); the correction is kept.
        ``observations`` (optional) are checked against the layout."""
        for t in self.tpiks:
            t.reset()
        self._time = 0.0
        self._clear_diagnostics()
        self._reset(seed)
        if observations is not None:
            for a, o in zip(self.agents, self._ordered(observations), strict=True):
                self.parser.parse(o, a)

    def _reset(self, seed: int | None) -> None:
        pass

    @property
    def stopped(self) -> bool:
        """True once the team has stopped cooperating (channel time-out)."""
        return False

    def set_mu_correction(self, correction) -> None:
        """Per-agent log-correction ``c_i``: ``mu_i <- mu_i exp(c_i)`` (a mapping agent ->
        float, or an array (N,)); held until changed; None or zeros: the rule exactly. Each
        agent sends its own ``c_i`` in its datagrams. Ignored by noncoop and centralized."""
        n = len(self.agents)
        if correction is None:
            c = np.zeros(n)
        elif isinstance(correction, Mapping):
            unknown = set(correction) - set(self.agents)
            if unknown:
                raise ValueError(f"correction: unknown agents {sorted(unknown)}")
            c = np.array([float(correction.get(a, 0.0)) for a in self.agents])
        else:
            c = np.asarray(correction, dtype=np.float64).reshape(-1)
            if c.shape != (n,):
                raise ValueError(f"correction: expected {n} values, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("correction: values must be finite")
        self._correction = c.copy()
        self._apply_correction(c)

    def _apply_correction(self, c: np.ndarray) -> None:
        pass

    def _ordered(self, observations: Mapping[str, np.ndarray]) -> list:
        try:
            return [observations[a] for a in self.agents]
        except KeyError as exc:
            raise ValueError(f"observations lack agent {exc.args[0]!r}") from None
        except TypeError:
            raise ValueError("observations must be a mapping agent -> array") from None

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One control cycle: ``{agent: ydot (8,)}``; refreshes :attr:`diagnostics`."""
        obs = self._ordered(observations)
        now = self._time
        cmds = self._act(obs, now)
        self._time = now + self.dt
        return dict(zip(self.agents, cmds, strict=True))

    def _act(self, obs: list, now: float) -> list[np.ndarray]:  # pragma: no cover
        raise NotImplementedError


class CooperativePolicy(ScriptedPolicy):
    """The decentralized cooperative policy (Algorithm 2): one agent per robot, a channel."""

    def _setup(self) -> None:
        self.channel = Channel(self.agents, **self._channel_kw)
        latency = self.channel.delay + self.channel.jitter
        self.cooperative_agents = [
            CooperativeAgent(a, self.agents, t, self.obs_index, config=self.config,
                             weighting=self.weighting, leader=self.leader, dt=self.dt,
                             latency=latency)
            for a, t in zip(self.agents, self.tpiks, strict=True)]

    def _reset(self, seed: int | None) -> None:
        self.channel.reset(seed)
        # the channel may have been reconfigured or replaced since the last episode: every
        # agent's fusion history must reach across its latency
        latency = self.channel.delay + self.channel.jitter
        for ag in self.cooperative_agents:
            ag.latency = latency
            ag.reset(0.0)
        self._apply_correction(self._correction)

    def _apply_correction(self, c: np.ndarray) -> None:
        for ag, ci in zip(self.cooperative_agents, c, strict=True):
            ag.set_correction(ci)

    @property
    def stopped(self) -> bool:
        return any(ag.stopped for ag in self.cooperative_agents)

    def _act(self, obs: list, now: float) -> list[np.ndarray]:
        agents, channel = self.cooperative_agents, self.channel
        for ag, o in zip(agents, obs, strict=True):  # phase 1: everyone sends
            channel.send(ag.send(o, now), now)
        cmds = [ag.act(o, channel.receive(ag.name, now), now)  # phase 2
                for ag, o in zip(agents, obs, strict=True)]
        self._pending = ([ag.record for ag in agents], "cooperative")
        return cmds


class NoncoopPolicy(ScriptedPolicy):
    """Every agent executes its own action-Am solution: no coordination."""

    def _setup(self) -> None:
        self.holds = [JointHold(self.config.hold_gain, self.dt) for _ in self.agents]

    def _reset(self, seed: int | None) -> None:
        for h in self.holds:
            h.reset()

    def _act(self, obs: list, now: float) -> list[np.ndarray]:
        records, cmds = [], []
        for a, o, t, hold in zip(self.agents, obs, self.tpiks, self.holds, strict=True):
            rec, _ = solve_alone(now, self.parser.parse(o, a), t)
            rec.command = rec.ydot_noncoop
            records.append(rec)
            cmds.append(hold(rec.command, rec.view.q))
        self._pending = (records, "noncoop")
        return cmds


class CentralizedPolicy(ScriptedPolicy):
    """One TPIK over the stacked control vector ``[ydot_1; ...; ydot_N]`` (8N): the grasp
    constraint ``G ydot = 0`` (eq. 8, equality, a = 1) on top, then, level by level, every
    agent's joint limits, obstacle avoidance, manipulability, tool-velocity tracking of the
    desired object twist and preferred pose (block-diagonal Jacobians: every agent's action-Am
    stack).

    With the vehicle-arm coordination of Algorithm 1 applied to the stacked system: TPIK 1 as
    above gives the bases' velocities; TPIK 2 puts every base's measured velocity (3N rows)
    above the same stack and gives the arms'. Without it the commands would satisfy
    ``G ydot = 0`` exactly but the lagging bases would not, and the grasps would be loaded."""

    def _setup(self) -> None:
        self.holds = [JointHold(self.config.hold_gain, self.dt) for _ in self.agents]
        n = len(self.agents)
        am = self.tpiks[0].am_stack()
        self._levels = list(am.level_names)
        self._rows = [am.level_rows(name) for name in self._levels]
        sizes = [3 * n, 6 * (n - 1)] + [n * (r.stop - r.start) for r in self._rows]
        R = sum(sizes)
        self.a = np.zeros(R)
        self.J = np.zeros((R, 8 * n))
        self.xbar = np.zeros(R)
        self._g0 = 3 * n  # first row of G
        self.a[self._g0: self._g0 + 6 * (n - 1)] = 1.0
        for i in range(n):  # vehicle constrained velocity rows: J = [0 I_3] of agent i
            self.J[3 * i: 3 * i + 3, 8 * i + _N_ARM: 8 * i + 8] = np.eye(3)
        lams = [None, None] + list(am.level_lams)
        thetas = [None, None] + list(am.level_thetas)
        weights = [1.0, 1.0] + list(am.level_eta_weights)
        c = self.config
        self.solver1 = TPIKSolver(8 * n, sizes, level_lams=lams, level_thetas=thetas,
                                  level_eta_weights=weights, **c.tpik1.kwargs())
        self.solver2 = TPIKSolver(8 * n, sizes, level_lams=lams, level_thetas=thetas,
                                  level_eta_weights=weights, **c.tpik2.kwargs())
        self.ydot1 = np.zeros(8 * n)
        self.ydot2 = np.zeros(8 * n)

    def _reset(self, seed: int | None) -> None:
        for h in self.holds:
            h.reset()

    def _solve(self) -> np.ndarray:
        n = len(self.agents)
        g0 = self._g0
        G = self.J[g0: g0 + 6 * (n - 1)]
        for k in range(n - 1):
            G[6 * k: 6 * k + 6, 8 * k: 8 * k + 8] = self.tpiks[k].tool_jacobian
            G[6 * k: 6 * k + 6, 8 * k + 8: 8 * k + 16] = -self.tpiks[k + 1].tool_jacobian
        stacks = [t.am_stack() for t in self.tpiks]
        r = g0 + 6 * (n - 1)
        for rows in self._rows:
            m = rows.stop - rows.start
            for i, s in enumerate(stacks):
                self.a[r: r + m] = s.activation[rows]
                self.J[r: r + m] = 0.0
                self.J[r: r + m, 8 * i: 8 * i + 8] = s.jacobian[rows]
                self.xbar[r: r + m] = s.reference_rate[rows]
                r += m
        self.a[:g0] = 0.0  # TPIK 1: vehicle level off
        self.solver1.solve(self.a, self.J, self.xbar, out=self.ydot1)
        self.a[:g0] = 1.0  # TPIK 2: the bases as measured on top
        for i, t in enumerate(self.tpiks):
            self.xbar[3 * i: 3 * i + 3] = t.state.base_velocity
        self.solver2.solve(self.a, self.J, self.xbar, out=self.ydot2)
        ydot = self.ydot2.copy()
        for i in range(n):
            ydot[8 * i + _N_ARM: 8 * i + 8] = self.ydot1[8 * i + _N_ARM: 8 * i + 8]
        return ydot

    def _act(self, obs: list, now: float) -> list[np.ndarray]:
        records = [solve_alone(now, self.parser.parse(o, a), t)[0]
                   for a, o, t in zip(self.agents, obs, self.tpiks, strict=True)]
        ydot = self._solve()
        cmds = []
        for i, (rec, hold) in enumerate(zip(records, self.holds, strict=True)):
            rec.command = ydot[8 * i: 8 * i + 8].copy()
            cmds.append(hold(rec.command, rec.view.q))
        self._pending = (records, "centralized")
        return cmds
