"""Decentralized learned mu correction: every agent corrects its own weight from what it knows.

The scripted cooperative policy (``controllers.ScriptedPolicy(env, "tpik")``, Algorithm 2)
weights agent i with ``mu_i = mu0 + ||xbar_t - xdot_t,i||`` (eq. 19) and fuses the agents'
non-cooperative twists with eq. 17. Here every agent i runs a learned policy (one set of
parameters shared by all agents) that reads only what agent i's own controller knows and
outputs its own correction ``a_i in [-1, 1]``, held for ``hold`` control cycles (default 5: 20
Hz on the 100 Hz kinematic layer) and applied as the log-correction ``c_i = beta a_i`` of its
own weight through ``CooperativeAgent.set_correction``: ``c_i`` travels in agent i's datagram,
so every agent weights agent i with the same ``mu_i exp(c_i)`` (no coordinator). ``a = 0`` *is*
the rule, bit for bit (a zero log-correction takes the uncorrected path of the fusion kernel).

:class:`MuCorrectionEnv` (a PettingZoo ``ParallelEnv``, registered on ``import coop_env`` as
``coop_env/MuCorrection-Obstacle-v0`` and ``coop_env/MuCorrection-Teleop-v0``, parallel and AEC)
------------------------------------------------------------------------------------------------
- **Agents**: the transport env's (``youbot_a``, ``youbot_b``, ...); all live for the whole
  episode and end together.
- **Action** of each agent: ``Box(-1, 1, (1,))`` (dtype ``obs_dtype``), its ``a_i``.
  Out-of-range values are clipped; NaN/inf, a wrong shape, a missing or unknown agent raise
  ValueError naming the agent (nothing is applied then).
- **Common mode.** Eq. 17 depends only on the ratios of the weights: the fused twist with the
  weights ``mu_j exp(beta a_j)`` is exactly the one with ``mu_j exp(beta (a_j - abar))``, ``abar``
  the mean over the corrections of the fused cycle, which every agent holds (they came in the
  datagrams it fused). So the common mode is removed where it is defined, by the fusion, and
  identically in every agent, with no extra field on the wire and no other agent's private
  state: an agent sends its own ``beta a_i``. What acts is the centred correction
  ``a_i - abar``; it is what each agent observes (``correction_rel``, computed from the
  corrections it received) and what the ``correction`` penalty charges. The common mode itself
  has no effect on the fusion; a separate small penalty (``correction_common``) keeps a shared
  policy from drifting along it into the saturation of [-1, 1], where it would lose range for
  the part that acts. (A parametrization that subtracts the mean before sending would need the
  peers' raw actions, i.e. a new datagram field, and gives the same fusion.)
- **Observation** of each agent ``Box(-10, 10, (25,))`` (dtype ``obs_dtype``, float32 by
  default), every entry O(1), finite (:data:`FEATURE_NAMES`), built by :func:`agent_features`
  from agent i's observation, its own controller record of the last control cycle
  (``CooperativeAgent.record``) and the datagrams it holds (``CooperativeAgent.latest``):

  ==================== ============================================================== ========
  name                 meaning                                                        scale
  ==================== ============================================================== ========
  error_norm           own ``||xbar_t - xdot_t,i||`` of its last fusion (eq. 19)      0.1 m/s
  peer_error_mean/max  the peers' ``||xbar_t - xdot_t,j||``: their datagrams' twists   0.1 m/s
                       against the agent's own ``xbar_t`` (the cycle it fused)
  rule_share           ``N mu_i,rule / sum_j mu_j,rule - 1`` (0: equal weights)       -
  act_manipulability,  the activations of its own manipulability, obstacle and        0..1
  act_obstacle,        joint-limit tasks
  act_joint_limits
  manipulability       its arm's manipulability                                       0.005
  joint_limit_margin   its smallest joint-limit margin                                0.5 rad
  clearance            its base box to the nearest obstacle row of its observation    0.5 m
                       (clipped to [-0.5, 2] m)
  cooperating          1 while it cooperates (0 while waiting or after a stop)        -
  fusion_age           cycles between now and its oldest fused datagram (delays)      10
  peer_silence         longest time since a peer's datagram arrived / its time-out    (<= 2)
  base_lag             ``||v_cmd - v_measured||`` of its own base (last command vs     0.1 m/s
                       now; yaw rate times 0.386 m)
  correction           its own last ``a_i``                                           -
  correction_rel       ``a_i`` minus the mean of its own and the received corrections -
  xdot_ref_*           the desired object twist of its observation                    0.15, 0.2
  goal_dx/dy/dyaw      the object's planar pose error to the goal, own observation    2 m, 0.5
  ==================== ============================================================== ========

  At the episode's start, before any cycle: zeros, cooperating = 1.
- **Reward** (the team's, the same for every agent), per learner step: the terms and weights
  of :class:`baselines.rl.residual.MuResidualEnv` (one definition:
  :class:`baselines.rl.residual.TeamReward`) with the correction terms on the centred
  corrections ``a_i - abar`` (``correction``: ``-w mean_i (a_i - abar)^2``,
  ``correction_change``: the same of its change) and ``correction_common``: ``-w abar^2``
  (:data:`DEFAULT_REWARD_WEIGHTS`). Each term is in ``infos[agent]["reward_<term>"]``.
- **Episodes** (``conditions=``): ``"hard"`` (default), the scene distribution of ``coop-env
  tune`` (:func:`baselines.tune.scenes.hard_conditions`: randomized obstacle layout, sluggish
  noisy base, lossy delayed channel, all drawn from the scenario seed); ``"imperfect"``: the
  residual env's (sloppy base, the channel given by ``channel_*``); ``"nominal"`` (the
  nominal base: 0.05 s and no noise, or the ``base_time_constant`` and ``base_noise`` given to
  the env, which the other two refuse: their draws would replace them). Scenario seeds
  and their splits are the residual env's: ``seed_split="train"`` draws even seeds, ``"eval"``
  odd seeds above the held-out block, the held-out test seeds
  (:func:`baselines.rl.residual.heldout_seeds`, ``coop-env compare``) are never drawn;
  ``reset(seed=k)`` seeds the draws of the following episodes, ``reset(options={"scenario_seed":
  s})`` plays one scenario (its parity must match the split). Other option keys are ignored.
- **Infos** per agent, the same keys from ``reset`` to the last step, Python numbers only:
  ``reward_<term>``, ``cycles``, ``scenario_seed``, ``time``, ``correction`` (its ``c_i``),
  ``mu`` (its own weight in its last fusion, 0 before one), ``cooperating``, the episode's
  ``base_time_constant``, ``base_noise``, ``channel_delay``, ``channel_jitter``,
  ``channel_loss``, ``is_success`` and ``end_reason`` (0 while running, then an index into
  ``coop_env.transport_env.END_REASONS``).
- **Copies** (pickle, cloudpickle, deepcopy) continue like the original (SuperSuit copies the
  env it vectorizes).

The deployed form is :class:`MuCorrectionPolicy` (``coop-env evaluate --policy
mu-learned:PATH``): the same agents, features and corrections, the model called once per
learner step for all agents (one batched forward pass on the ``(N, 25)`` features). The env
drives the same object, so the two are the same controller by construction (a test compares
them cycle by cycle).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from baselines.experiments.episode import load_named_config
from baselines.rl import residual as res
from coop_env._display import render_fps
from coop_env.transport_env import END_REASONS, CoopTransportEnv, real_array

__all__ = [
    "CONDITIONS",
    "DEFAULT_REWARD_WEIGHTS",
    "FEATURE_NAMES",
    "MuCorrectionEnv",
    "MuCorrectionPolicy",
    "agent_features",
    "aec_env",
    "env",
    "make_mu_correction_policy",
    "parallel_env",
    "scene_conditions",
]

#: Episode distributions (module docstring).
CONDITIONS = ("hard", "imperfect", "nominal")

#: The residual env's reward weights plus the common mode of the corrections.
DEFAULT_REWARD_WEIGHTS: dict[str, float] = {**res.DEFAULT_REWARD_WEIGHTS,
                                            "correction_common": 0.05}

AGENT_FEATURES = ("error_norm", "peer_error_mean", "peer_error_max", "rule_share",
                  "act_manipulability", "act_obstacle", "act_joint_limits", "manipulability",
                  "joint_limit_margin", "clearance", "cooperating", "fusion_age",
                  "peer_silence", "base_lag", "correction", "correction_rel")
TASK_FEATURES = ("xdot_ref_vx", "xdot_ref_vy", "xdot_ref_vz", "xdot_ref_wx", "xdot_ref_wy",
                 "xdot_ref_wz", "goal_dx", "goal_dy", "goal_dyaw")
FEATURE_NAMES: tuple[str, ...] = AGENT_FEATURES + TASK_FEATURES
"""Every agent's observation entries, in order (module docstring)."""
N_FEATURES = len(FEATURE_NAMES)

AGE_SCALE = 10.0  # control cycles
SILENCE_MAX = 2.0  # time-outs
LAG_SCALE = 0.1  # m/s
YAW_LEVER = 0.386  # m: half wheelbase plus half track (the mecanum wheels' lever)
_CHANNEL_KEYS = ("channel_delay", "channel_jitter", "channel_loss")


# ------------------------------------------------------------------------------------------------
# conditions


def scene_conditions(scenario_seed: int, conditions: str = "hard",
                     channel: Mapping[str, float] | None = None) -> dict[str, float]:
    """Base and channel conditions of one scene: ``base_time_constant``, ``base_noise``,
    ``channel_delay``, ``channel_jitter``, ``channel_loss`` (module docstring, "Episodes");
    ``channel`` gives the channel of ``"imperfect"`` and ``"nominal"``."""
    if conditions not in CONDITIONS:
        raise ValueError(f"conditions: expected one of {CONDITIONS}, got {conditions!r}")
    if conditions == "hard":
        from baselines.tune.scenes import hard_conditions

        return hard_conditions(int(scenario_seed))
    base = res.episode_conditions(int(scenario_seed), res.DEFAULT_IMPERFECTIONS
                                  if conditions == "imperfect" else None)
    ch = dict(channel or {})
    return {**base, **{k: float(ch.get(k, 0.0)) for k in _CHANNEL_KEYS}}


def set_channel(policy, conditions: Mapping[str, float]) -> None:
    """Give a cooperative policy (``ScriptedPolicy`` or a policy wrapping one as ``inner``) a
    channel with ``conditions``' delay, jitter and loss; its next ``reset(seed=...)`` seeds it,
    so the episode is the one a policy built with those ``channel_*`` arguments plays."""
    from controllers.cooperation import Channel

    target = getattr(policy, "inner", policy)
    if not hasattr(target, "channel"):
        return  # noncoop and centralized references have no channel
    target.channel = Channel(target.agents, loss=conditions["channel_loss"],
                             delay=conditions["channel_delay"],
                             jitter=conditions["channel_jitter"], cycle=target.dt,
                             serialize=target.channel.serialize)


# ------------------------------------------------------------------------------------------------
# features


def agent_features(agent, obs: np.ndarray, ix: Mapping[str, slice], last_action: float,
                   beta: float, out: np.ndarray) -> None:
    """Fill ``out`` (:data:`N_FEATURES`,) with the features of ``agent`` (a
    ``CooperativeAgent``) from its observation ``obs``, its last record, the datagrams it holds
    and its own last action (module docstring). Raises ValueError on a non-finite input."""
    from coop_env.robot import BASE_BOX_HALF

    out[:] = 0.0
    rec = agent.record
    if rec is None:
        out[10] = 1.0
    else:
        step = rec.step
        if step is not None:
            e = step.error_norm
            i = agent.index
            peers = [float(e[j]) for j in range(len(e)) if j != i]
            out[0] = float(e[i]) / res.ERR_SCALE
            out[1] = sum(peers) / len(peers) / res.ERR_SCALE
            out[2] = max(peers) / res.ERR_SCALE
            rule = agent.config.mu0 + e
            out[3] = len(e) * float(rule[i]) / float(rule.sum()) - 1.0
        else:
            d = rec.view.xdot_ref - rec.xdot_noncoop
            out[0] = math.sqrt(float(d @ d)) / res.ERR_SCALE
        out[4], out[5], out[6] = rec.activations
        out[7] = rec.manipulability / res.MANIP_SCALE
        out[8] = rec.joint_limit_margin / res.JL_SCALE
        out[10] = 1.0 if rec.cooperating else 0.0
        out[11] = rec.fusion_age / AGE_SCALE
        arrival = agent.arrival
        silence = max(rec.time - arrival.get(p, 0.0) for p in agent.peers)
        out[12] = min(max(silence / agent.config.timeout, 0.0), SILENCE_MAX)
        cmd, v = rec.command, obs[ix["base_vel"]]
        out[13] = math.sqrt((cmd[5] - v[0]) ** 2 + (cmd[6] - v[1]) ** 2
                            + (YAW_LEVER * (cmd[7] - v[2])) ** 2) / LAG_SCALE
    clear = res._clearance_from_obs(obs, ix, BASE_BOX_HALF)
    out[9] = min(max(clear, res.CLEAR_RANGE[0]), res.CLEAR_RANGE[1]) / res.CLEAR_SCALE
    received = [dg.log_correction for p, dg in agent.latest.items()]
    peer_a = [c / beta for c in received] if beta > 0 else [0.0] * len(received)
    out[14] = last_action
    out[15] = last_action - (last_action + sum(peer_a)) / (1 + len(peer_a))
    xref = obs[ix["xdot_ref"]]
    goal = obs[ix["goal"]]
    pos = obs[ix["object_pos"]]
    yaw = res._object_yaw_from_quat(obs[ix["object_quat"]])
    out[16:19] = xref[:3] / res.V_SCALE
    out[19:22] = xref[3:] / res.W_SCALE
    out[22] = (goal[0] - pos[0]) / res.POS_SCALE
    out[23] = (goal[1] - pos[1]) / res.POS_SCALE
    out[24] = ((goal[2] - yaw + math.pi) % (2 * math.pi) - math.pi) / res.YAW_SCALE
    if not np.isfinite(out).all():
        raise ValueError(f"features of {agent.name!r}: not finite (observation or record "
                         f"contains NaN or inf)")


def _check_actions(a, n: int) -> np.ndarray:
    """``a`` (n,) of every agent, finite, clipped to [-1, 1]."""
    return res._check_action(a, n, flat=True, what="one per agent")


# ------------------------------------------------------------------------------------------------
# the team of corrected agents (the deployed policy; the env drives the same object)


class _ZeroModel:
    """Stands in for a trained model: the zero correction for every agent (``mu-learned:zero``)."""

    observation_space = spaces.Box(-res.OBS_BOUND, res.OBS_BOUND, (N_FEATURES,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def predict(self, observation, deterministic: bool = True):
        return np.zeros((np.asarray(observation).shape[0], 1), dtype=np.float32), None


class MuCorrectionPolicy(res._CorrectedPolicy):
    """The scripted ``tpik`` policy with every agent's learned correction (ScriptedPolicy's
    interface).

    Every ``hold`` cycles (the first at the episode's first ``act``) each agent's features are
    built from its own observation and controller (:func:`agent_features`), the model is asked
    once for all agents (``model.predict`` on the ``(N, 25)`` batch: the shared parameters, one
    forward pass) and agent i's log-correction becomes ``beta a_i``
    (``CooperativeAgent.set_correction``); :meth:`set_mu_correction` adds an external
    log-correction on top (zero by default). ``model=None``: the corrections come from
    :meth:`apply` (what :class:`MuCorrectionEnv` does).
    """

    def __init__(self, model, env, *, hold: int = 5, beta: float = 1.0, mu0: float | None = None,
                 deterministic: bool = True, **policy_kwargs: Any) -> None:
        if not isinstance(hold, int | np.integer) or isinstance(hold, bool) or hold < 1:
            raise ValueError(f"hold: must be a positive int, got {hold!r}")
        res.check_beta(beta)
        self.inner = res._make_scripted(env, mu0, policy_kwargs)
        if not hasattr(self.inner, "cooperative_agents"):
            raise ValueError("the learned correction needs the cooperative policy")
        self.model = model
        self.hold, self.beta = int(hold), float(beta)
        self.deterministic = deterministic
        self.agents = list(self.inner.agents)
        self.n = len(self.agents)
        self.obs_index = dict(env.unwrapped.obs_index)
        if model is not None:
            for what, shape in (("observation", (N_FEATURES,)), ("action", (1,))):
                space = getattr(model, f"{what}_space", None)
                if space is not None and tuple(space.shape) != shape:
                    raise ValueError(f"model: {what} shape {space.shape}, expected {shape} (a "
                                     f"model trained on coop_env/MuCorrection-*)")
        self.external = np.zeros(self.n)
        self._features = np.zeros((self.n, N_FEATURES))
        self.reset_state()

    @property
    def cooperative_agents(self):
        return self.inner.cooperative_agents

    @property
    def channel(self):
        """The inner policy's channel (``coop-env compare --hard`` sets it per scene)."""
        return self.inner.channel

    def reset_state(self) -> None:
        self.last_action = np.zeros(self.n)
        self._cycle = 0

    def features(self, observations: Mapping[str, np.ndarray], dtype=np.float32) -> np.ndarray:
        """``(N, 25)``: row i is agent i's features (its own observation and controller only),
        rounded to float32 first so that both dtypes carry the same values."""
        f, ix = self._features, self.obs_index
        for i, ag in enumerate(self.inner.cooperative_agents):
            agent_features(ag, observations[ag.name], ix, float(self.last_action[i]), self.beta,
                           f[i])
        np.clip(f, -res.OBS_BOUND, res.OBS_BOUND, out=f)
        return f.astype(np.float32).astype(dtype, copy=False)

    def apply(self, a) -> np.ndarray:
        """Set every agent's log-correction ``beta a_i`` (+ the external one); returns ``a``
        as checked and clipped."""
        return self._apply_checked(_check_actions(a, self.n))

    def _apply_checked(self, a: np.ndarray) -> np.ndarray:
        """:meth:`apply` of actions already checked (float64 (n,), finite: the env's
        ``_read_actions``)."""
        a = np.clip(a, -1.0, 1.0)
        self.last_action = a
        self.inner.set_mu_correction(self.beta * a + self.external)
        return a

    def act(self, observations):
        if self._cycle % self.hold == 0:
            if self.model is None:
                raise ValueError("act: this policy has no model (corrections come from apply)")
            raw, _ = self.model.predict(self.features(observations),
                                        deterministic=self.deterministic)
            self.apply(np.asarray(raw, dtype=np.float32))
        self._cycle += 1
        return self.inner.act(observations)


def make_mu_correction_policy(path: str | Path, env, **kw: Any) -> MuCorrectionPolicy:
    """A :class:`MuCorrectionPolicy` for ``--policy mu-learned:PATH`` (``coop-env evaluate``,
    ``coop-env compare``).

    ``path``: a model saved by ``coop-env train`` on a ``coop_env/MuCorrection-*`` id
    (``model.zip``, a checkpoint, the run directory, or ``NAME.zip`` beside ``NAME.json``), whose
    saved config gives ``hold``, ``beta`` and ``mu0`` (explicit keyword arguments win);
    ``"zero"``: every agent's correction zero (the ``tpik`` results exactly). Other keyword
    arguments go to ``ScriptedPolicy`` (``config``, ``channel_*``, ``seed``, ...).
    """
    import inspect

    defaults = {k: p.default for k, p in inspect.signature(MuCorrectionEnv.__init__).parameters
                .items() if k in ("hold", "beta", "mu0")}
    if str(path) == "zero":
        settings = {k: kw.pop(k, defaults[k]) for k in defaults}
        return MuCorrectionPolicy(_ZeroModel(), env, **settings, **kw)
    from baselines.rl.sb3 import load_model

    p = Path(path)
    if p.is_dir():
        p = p / "model.zip"
    cfg = res._read_train_config(p)
    env_kw = dict(cfg.get("args", {}).get("env_kwargs", {}))
    if cfg.get("args", {}).get("beta") is not None:
        env_kw["beta"] = cfg["args"]["beta"]
    settings = {k: kw.pop(k, env_kw.get(k, defaults[k])) for k in defaults}
    if "config" not in kw and env_kw.get("config") is not None:
        kw["config"] = env_kw["config"]
    if kw.get("config") is not None:
        kw["config"] = load_named_config(kw["config"])
    device = kw.pop("device", "cpu")
    deterministic = kw.pop("deterministic", True)
    model = load_model(p, device=device)
    return MuCorrectionPolicy(model, env, deterministic=deterministic, **settings, **kw)


# ------------------------------------------------------------------------------------------------
# the learning environment


_WRAPPER_STREAM = 0x57A9
"""Second word of the seed of :attr:`MuCorrectionEnv.np_random` (``[seed, this]``)."""


class MuCorrectionEnv(ParallelEnv):
    """Every agent learning its own mu correction (module docstring).

    Args:
        scenario: ``"obstacle"`` or ``"teleop"``.
        n_agents: number of YouBots (>= 2; the features do not depend on it).
        hold: control cycles per learner step.
        beta: correction gain, agent i's log-correction is ``beta a_i``.
        seed_split: ``"train"`` or ``"eval"`` (module docstring).
        conditions: ``"hard"``, ``"imperfect"`` or ``"nominal"`` (module docstring).
        randomize: ``CoopTransportEnv``'s scene randomization.
        mu0: eq. 19's ``mu0`` (``None``: the controller config's).
        config: a ``ControllerConfig``, the path of one (JSON) or a profile name (``"tuned"``)
            for every agent.
        channel_loss, channel_delay, channel_jitter: the channel of ``"imperfect"`` and
            ``"nominal"`` (the hard distribution draws its own).
        reward_weights: overrides of :data:`DEFAULT_REWARD_WEIGHTS`.
        policy_kwargs: extra keyword arguments of ``ScriptedPolicy``.
        obs_dtype: ``"float32"`` (default) or ``"float64"``.
        **env_kwargs: passed to ``CoopTransportEnv`` (``max_cycles``, default
            :data:`baselines.rl.residual.DEFAULT_MAX_CYCLES`; control cycles, so an episode
            is at most ``ceil(max_cycles / hold)`` learner steps: PettingZoo's
            ``max_cycles_test``, which counts steps, holds for ``hold=1``).
    """

    # the transport env's modes, which it renders: PettingZoo's render_test builds the env with
    # render_mode="human" first (it refused that), then plays the instance's modes
    metadata = {"name": "mu_correction_v0",
                "render_modes": list(CoopTransportEnv.metadata["render_modes"]), "render_fps": 20,
                "is_parallelizable": True}

    def __init__(
        self,
        scenario: str = "obstacle",
        n_agents: int = 2,
        hold: int = 5,
        beta: float = 1.0,
        seed_split: str = "train",
        conditions: str = "hard",
        randomize: bool = True,
        mu0: float | None = None,
        config=None,
        channel_loss: float = 0.0,
        channel_delay: float = 0.0,
        channel_jitter: float = 0.0,
        reward_weights: Mapping[str, float] | None = None,
        policy_kwargs: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        obs_dtype: str = "float32",
        **env_kwargs: Any,
    ) -> None:
        from coop_env.transport_env import check_obs_dtype

        res._check_split(seed_split)
        if conditions not in CONDITIONS:
            raise ValueError(f"conditions: expected one of {CONDITIONS}, got {conditions!r}")
        channel = {"channel_loss": channel_loss, "channel_delay": channel_delay,
                   "channel_jitter": channel_jitter}
        if conditions == "hard" and any(channel.values()):
            raise ValueError("channel_*: the hard distribution draws the channel per scene; "
                             "use conditions='imperfect' or 'nominal' for a fixed channel")
        self._robot = res.fixed_robot(env_kwargs, None if conditions == "nominal" else
                                      f"conditions={conditions!r}", "conditions='nominal'")
        weights = res.check_reward_weights(reward_weights, DEFAULT_REWARD_WEIGHTS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.obs_dtype = check_obs_dtype(obs_dtype)
        self.scenario = scenario
        self.seed_split = seed_split
        self.conditions_name = conditions
        # as given: the team's ScriptedPolicy (built below, with these) checks them under these
        # names, "0.1" and None refused, ranges too; scene_conditions makes them floats
        self.channel = channel
        self.reward_weights = weights
        env_kwargs.setdefault("max_cycles", res.DEFAULT_MAX_CYCLES.get(scenario, 3000))
        self.par = CoopTransportEnv(scenario, n_agents=n_agents, randomize=randomize,
                                    render_mode=render_mode, **env_kwargs)
        self.render_mode = render_mode
        self.possible_agents = list(self.par.possible_agents)
        self.agents: list[str] = []
        # the channel is the env's (per scene under "hard"), mu0 and config its own arguments'
        # (a mu0 here was a TypeError: "multiple values for keyword argument 'mu0'")
        pk = res.check_policy_kwargs(policy_kwargs, channel_loss=True, channel_delay=True,
                                     channel_jitter=True, mu0=True, config=config is not None)
        if config is not None:
            pk["config"] = load_named_config(config)
        pk.update(self.channel)
        self.team = MuCorrectionPolicy(None, self.par, hold=hold, beta=beta, mu0=mu0, **pk)
        self.hold, self.beta = self.team.hold, self.team.beta
        # one frame per learner step of `hold` control cycles: videos play in simulated time
        self.metadata = {**type(self).metadata,
                         "render_modes": list(self.par.metadata["render_modes"]),  # here
                         "render_fps": render_fps(self.par.control_hz, self.hold)}
        self.n = len(self.possible_agents)
        self._reward = res.TeamReward(scenario, weights, self.possible_agents)
        self._obs_space = spaces.Box(-res.OBS_BOUND, res.OBS_BOUND, (N_FEATURES,),
                                     self.obs_dtype)
        self._act_space = spaces.Box(-1.0, 1.0, (1,), self.obs_dtype)
        # the per-agent dicts as the transport env has them (older wrappers read these)
        self.observation_spaces = dict.fromkeys(self.possible_agents, self._obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self._act_space)
        self.feature_names = FEATURE_NAMES
        self._seed_rng = np.random.default_rng()
        # what wrappers draw from (PettingZoo's and SuperSuit's frame_skip read
        # env.unwrapped.np_random), seeded by reset(seed): a stream of its own, so that using
        # it leaves the scenario draws as they are
        self.np_random = np.random.default_rng()
        self._obs: dict[str, np.ndarray] = {}
        self._cycles = 0
        self.scenario_seed: int | None = None
        self.conditions: dict[str, float] = {}
        self._condition_info: dict[str, float] = {}

    def _check_agent(self, agent: str) -> None:
        if agent not in self.observation_spaces:
            raise KeyError(f"unknown agent {agent!r}; this env's agents are "
                           f"{self.possible_agents}")

    def observation_space(self, agent: str) -> spaces.Box:
        """The same space object for every agent and call (PettingZoo's API asks for one)."""
        self._check_agent(agent)
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        self._check_agent(agent)
        return self._act_space

    @property
    def unwrapped(self):
        return self

    # ---------------------------------------------------------------------------------------
    def _observations(self) -> dict[str, np.ndarray]:
        f = self.team.features(self._obs, self.obs_dtype)
        return {a: f[i].copy() for i, a in enumerate(self.possible_agents)}

    def _infos(self, terms: Mapping[str, float], time: float, success: bool,
               end_reason: int) -> dict[str, dict[str, Any]]:
        team = res._episode_info(terms, self._cycles, self.scenario_seed, time, success,
                                 end_reason, **self._condition_info)
        out = {}
        for ag, a in zip(self.team.cooperative_agents, self.team.last_action, strict=True):
            rec = ag.record
            step = None if rec is None else rec.step
            out[ag.name] = {**team, "correction": float(self.beta * a),
                            "mu": float(step.mu[ag.index]) if step is not None else 0.0,
                            "cooperating": bool(rec.cooperating) if rec is not None else True}
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            # numpy's own errors ("expected non-negative integer", SeedSequence's TypeError for
            # 3.0) name no argument; the Gymnasium envs here refuse these through Gymnasium
            if not isinstance(seed, int | np.integer) or seed < 0:
                raise ValueError(f"seed must be an int >= 0, got {seed!r}")
            self._seed_rng = np.random.default_rng(seed)
            self.np_random = np.random.default_rng([seed, _WRAPPER_STREAM])
        s = res._scenario_seed(self._seed_rng, options, self.seed_split, strict=False)
        self.scenario_seed = s
        self.conditions = {**scene_conditions(s, self.conditions_name, self.channel),
                           **self._robot}  # the nominal robot given (refused otherwise)
        self._condition_info = {k: float(self.conditions[k]) for k in sorted(self.conditions)}
        res.apply_conditions(self.par, self.conditions)
        set_channel(self.team, self.conditions)
        obs, _ = self.par.reset(seed=s)
        self.team.reset(obs, seed=s)
        self._obs = obs
        self._cycles = 0
        self.agents = list(self.possible_agents)
        terms = dict.fromkeys(self._reward_terms(), 0.0)
        return self._observations(), self._infos(terms, 0.0, False, 0)

    def _reward_terms(self) -> list[str]:
        w = self.reward_weights
        return ["progress", "tracking", "internal_force", "clearance", "manipulability",
                "correction", "correction_change"] + (
            ["correction_common"] if "correction_common" in w else []) + ["success", "failure"]

    def _read_actions(self, actions) -> np.ndarray:
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions: expected a dict agent -> action, got "
                             f"{type(actions).__name__}")
        extra = sorted(set(actions) - set(self.possible_agents), key=str)
        if extra:
            raise ValueError(f"actions for unknown agents {extra}")
        a = np.empty(self.n)
        for i, agent in enumerate(self.possible_agents):
            if agent not in actions:
                raise ValueError(f"actions: no action for agent {agent!r}")
            a[i] = self._read_action(agent, actions[agent])
        return a

    @staticmethod
    def _read_action(agent: str, action) -> float:
        """One agent's action as a finite float, raising ValueError naming the agent."""
        try:  # None (numpy: NaN), complex values and strings refused
            v = real_array(action).reshape(-1)
        except TypeError:
            raise ValueError(f"action of agent {agent!r}: not numeric, got {action!r}") from None
        if v.shape != (1,):
            raise ValueError(f"action of agent {agent!r}: expected shape (1,), got "
                             f"{np.shape(action)}")
        if not np.isfinite(v[0]):
            raise ValueError(f"action of agent {agent!r}: contains NaN or inf")
        return float(v[0])

    def check_action(self, agent: str, action) -> None:
        """Raise the ValueError that :meth:`step` would raise for ``agent``'s ``action``;
        change nothing. The AEC form (:mod:`coop_env.aec`) calls it at each agent's step."""
        if agent not in self.observation_spaces:
            raise ValueError(f"actions for unknown agents {[agent]}")
        self._read_action(agent, action)

    def step(self, actions):
        if self.scenario_seed is None:  # "after the episode ended" misled here: none began
            raise ValueError("step() called before reset(): call reset() first")
        if not self.agents:
            raise ValueError("step() called after the episode ended: call reset()")
        a_prev = self.team.last_action
        a = self.team._apply_checked(self._read_actions(actions))
        inner = self.team.inner
        coop = inner.cooperative_agents
        infos, terminated, truncated, end_reason = res._run_held_cycles(
            self, inner.act, lambda: max(ag.record.activations[0] for ag in coop))
        mean, mean_prev = float(a.mean()), float(a_prev.mean())
        terms, success = self._reward.terms(a - mean, a_prev - mean_prev, end_reason,
                                            common=mean)
        total = float(sum(terms.values()))
        done = terminated or truncated
        observations = self._observations()
        out_infos = self._infos(terms, infos[self.possible_agents[0]]["time"], success,
                                END_REASONS.index(end_reason) if done else 0)
        agents = self.agents
        rewards = dict.fromkeys(agents, total)
        terms_d = dict.fromkeys(agents, terminated)
        truncs_d = dict.fromkeys(agents, truncated)
        if done:
            self.agents = []
        return observations, rewards, terms_d, truncs_d, out_infos

    def render(self, *args: Any, **kwargs: Any):
        """The transport env's frame; arguments are ignored (RLlib's ParallelPettingZooEnv
        calls ``render(render_mode)``, a TypeError here before)."""
        return self.par.render()

    def close(self) -> None:
        self.par.close()


def parallel_env(scenario: str = "obstacle", **kwargs) -> MuCorrectionEnv:
    """The ParallelEnv (``pettingzoo.make("parallel", "coop_env/MuCorrection-...-v0")``)."""
    return MuCorrectionEnv(scenario, **kwargs)


def aec_env(scenario: str = "obstacle", **kwargs):
    """Its AEC form (``pettingzoo.utils.parallel_to_aec``'s, each agent's action checked at
    its own step: :mod:`coop_env.aec`)."""
    from coop_env.aec import to_aec

    return to_aec(parallel_env(scenario, **kwargs))


#: PettingZoo's module-level name of the AEC constructor: its module checkers
#: (``pettingzoo.test.max_cycles_test(mod)``) call ``mod.env`` and ``mod.parallel_env``.
env = aec_env


# ------------------------------------------------------------------------------------------------
# benchmark: python -m baselines.rl.mu_correction [--episodes N]


def main(argv: list[str] | None = None) -> int:
    """Print the env's throughput alone (zero corrections, or a model's through the deployed
    policy's batched call) in agent-steps/s."""
    import time

    p = res._bench_parser("python -m baselines.rl.mu_correction", "MuCorrectionEnv throughput",
                          episodes=2)
    p.add_argument("--conditions", default="hard", choices=CONDITIONS)
    p.add_argument("--model", default=None, help="a trained model: its actions (batched)")
    args = p.parse_args(argv)
    env = MuCorrectionEnv(args.scenario, conditions=args.conditions)
    model = None
    if args.model:
        from baselines.rl.sb3 import load_model

        model = load_model(args.model)
    steps, cycles, wall = 0, 0, 0.0
    obs, _ = env.reset(seed=args.seed)
    for ep in range(args.episodes):
        if ep:
            obs, _ = env.reset()
        t0 = time.perf_counter()
        infos: dict = {}
        while env.agents:
            if model is None:
                act = {a: np.zeros(1, np.float32) for a in env.agents}
            else:
                batch = np.stack([obs[a] for a in env.possible_agents])
                raw, _ = model.predict(batch, deterministic=True)
                act = dict(zip(env.possible_agents, raw, strict=True))
            obs, _, _, _, infos = env.step(act)
            steps += env.n
        wall += time.perf_counter() - t0
        info = infos[env.possible_agents[0]]
        cycles += info["cycles"]
        print(f"episode {ep}: scenario seed {env.scenario_seed}, {info['cycles']} cycles, end "
              f"{END_REASONS[info['end_reason']]}, conditions {env.conditions}")
    print(f"MuCorrectionEnv {args.scenario} ({args.conditions}, hold={env.hold}): "
          f"{steps / wall:.1f} agent-steps/s ({cycles / wall:.0f} control cycles/s) over "
          f"{steps} agent-steps, one process")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
