"""Residual learning of the cooperation weights: ``mu_i = mu_i,rule * exp(beta * a_i)``.

The scripted cooperative policy (``controllers.ScriptedPolicy(env, "tpik")``, paper
section 3, Algorithm 2) weights the agents' non-cooperative tool velocities with eq. 19,
``mu_i = mu0 + ||xbar_t - xdot_t,i||``, before fusing them (eq. 17) and projecting the result on
the feasible cooperative velocities (eq. 18). A learner here outputs one log-correction per agent
on top of that rule (residual policy learning, Silver et al. 2018); ``a = 0`` *is* the rule, bit
for bit (``ScriptedPolicy.set_mu_correction`` with zeros falls back to the uncorrected path).

:class:`MuResidualEnv` (a Gymnasium env, registered on ``import coop_env`` as
``coop_env/MuResidual-Obstacle-v0`` and ``coop_env/MuResidual-Teleop-v0``)
------------------------------------------------------------------------------------------------
- **Action** ``Box(-1, 1, (N,))``, float32: ``a_i``; the policy's weights become
  ``mu_i,rule exp(beta a_i)``, held for ``hold`` control cycles (default 5: the learner runs at
  20 Hz on top of the 100 Hz kinematic layer). Out-of-range values are clipped; NaN/inf or a wrong
  shape raise ValueError. Only ratios of the mu matter (eq. 17), so one of the N directions is
  redundant; it is left in (a symmetric action space) and the ``correction`` penalty keeps it
  near zero.
- **Observation** ``Box(-10, 10, (9 N + 9,))``, float32 (``obs_dtype="float64"``: the same
  values as float64), every entry O(1) and finite
  (:data:`FEATURE_NAMES`): per agent (agent-major blocks of 9) the tracking error norm
  ``||xbar_t - xdot_t,i||`` / 0.1 m/s, the activations of the manipulability, obstacle and
  joint-limit tasks (0..1), the arm manipulability / 0.005, the clearance of the base box to the
  nearest obstacle surface / 0.5 m (clipped to [-0.5, 2] m), the smallest joint-limit margin /
  0.5 rad, whether the agent still cooperates (0/1, channel time-outs), and its last action
  ``a_i``; then the desired object twist (v / 0.15 m/s, w / 0.2 rad/s) and the object's planar
  pose error to the goal (dx, dy / 2 m, dyaw / 0.5 rad). The diagnostic features are those of the
  policy's last control cycle (at the episode start, before any cycle ran: zeros, and
  cooperating = 1); the clearance
  is computed from the observation (the base box against the observed obstacle rows, the
  environment's own formula), so that a deployed policy (:func:`make_residual_policy`) sees the
  same features from observations alone.
- **Reward** per learner step; each term is in ``info["reward_<term>"]`` (per-cycle terms are
  averaged over the cycles of the step; weights in :data:`DEFAULT_REWARD_WEIGHTS`):

  - ``progress``: ``w 10 (d_prev - d)``, d = object distance to the goal in the plane
    (the env's own progress term; 0 in teleop);
  - ``tracking``: ``-w ||object_twist - xdot_ref||``;
  - ``internal_force``: ``-w mean_i internal_force_i / 10 N`` (the environment's
    ``internal_force``, ``coop_env.metrics``: the part of the grasp forces that squeezes or
    stretches the object rather than carries it);
  - ``clearance``: ``-w max(0, 1 - min_i clearance_i / 0.15 m)``;
  - ``manipulability``: ``-w max_i act_manipulability_i`` (the rule's own activation);
  - ``correction``: ``-w mean_i a_i^2``; ``correction_change``: ``-w mean_i (a_i - a_i,prev)^2``;
  - ``success``: ``+w`` (10) when the goal is reached (teleop: the profile ran to
    ``max_cycles`` without failure);
  - ``failure``: ``-w`` (20) on a robot-obstacle collision or an overloaded grasp.

- **Episode** ends when the underlying ``CoopTransportEnv`` episode ends (goal, collision,
  overload: ``terminated``; ``max_cycles``: ``truncated``).
- **Info**, the same keys from ``reset`` to the last step, numbers and float arrays only (so
  that vector envs and TorchRL's info readers can stack it): ``reward_<term>`` (0 at reset),
  ``cycles`` (control cycles so far), ``scenario_seed``, ``time`` (s), ``mu`` (N, the weights of
  the last cycle; zeros before the first), ``base_time_constant`` and ``base_noise`` (the
  episode's robot imperfections, also in ``env.conditions``), ``is_success`` (bool, False until
  the episode's end; SB3's EvalCallback reads it at the end) and ``end_reason`` (0 while
  running, then an index into ``coop_env.transport_env.END_REASONS``).
- **Copies** (pickle, cloudpickle, deepcopy; fresh or mid-episode) continue bitwise like the
  original, the scripted policy's state included.

Scenario seeds, train / held-out split (disjoint by construction)
------------------------------------------------------------------
Every episode is one *scenario seed* ``s`` of ``CoopTransportEnv.reset(seed=s)`` (goal, obstacle
and arm poses with ``randomize=True``) plus the robot imperfections drawn from ``s``
(:func:`episode_conditions`). ``reset(seed=k)`` of this env seeds a generator that draws the
scenario seeds of the following episodes:

- ``seed_split="train"``: ``s = 2 u``, ``u`` uniform in ``[0, 2^30)``: even seeds only;
- ``seed_split="eval"``: ``s = 2 u + 1``, ``u`` uniform in ``[HELDOUT_BLOCK, 2^30)``: odd seeds
  (for the periodic evaluation during training);
- held-out test seeds (``coop-env compare``, :func:`heldout_seeds`): ``s = 2 k + 1`` with
  ``k < HELDOUT_BLOCK``: odd and below the range the eval split draws from.

The three sets never intersect. ``reset(options={"scenario_seed": s})`` plays one given scenario
(its parity must match the split, else ValueError).

Robot imperfections (``imperfections=``)
-----------------------------------------
A sloppy base, drawn per episode from the scenario seed (a generator separate from the scene's):
the base servo time constant uniform in ``base_time_constant`` (default 0.05-0.25 s; the rule's
nominal robot has 0.05 s) and the base command noise std uniform in ``base_noise`` (default
0-0.03 m/s and rad/s). ``imperfections=None`` turns them off (nominal robot: 0.05 s and no
noise, or the ``base_time_constant`` and ``base_noise`` given to the env; with imperfections
these two are refused, since every episode's draw would replace them). A lossy channel is
the scripted policy's (``channel_loss``, ``channel_delay``, ``channel_jitter``: fixed per env).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controllers.tpik import check_number
from coop_env._display import render_fps
from coop_env.transport_env import END_REASONS, real_array

if TYPE_CHECKING:
    import argparse

__all__ = [
    "DEFAULT_IMPERFECTIONS",
    "DEFAULT_MAX_CYCLES",
    "DEFAULT_REWARD_WEIGHTS",
    "FEATURE_NAMES",
    "HELDOUT_BLOCK",
    "MuResidualEnv",
    "ResidualPolicy",
    "TeamReward",
    "apply_conditions",
    "MAX_BETA",
    "check_beta",
    "check_policy_kwargs",
    "check_reward_weights",
    "check_scenario_seed",
    "draw_scenario_seed",
    "episode_conditions",
    "feature_names",
    "fixed_robot",
    "heldout_seeds",
    "make_residual_policy",
    "observation_features",
    "scenario_seed_split",
    "train_seeds",
]

SPLITS = ("train", "eval")
#: Held-out test scenario seeds are ``2 k + 1`` for ``k < HELDOUT_BLOCK``; the eval split's random
#: draws start above it.
HELDOUT_BLOCK = 1_000_000
_U_MAX = 2**30

#: Default ranges of the per-episode robot imperfections (uniform draws).
DEFAULT_IMPERFECTIONS: dict[str, tuple[float, float]] = {
    "base_time_constant": (0.05, 0.25),
    "base_noise": (0.0, 0.03),
}
#: Largest correction gain: every action in the space [-1, 1] keeps the weights ``mu exp(beta a)``
#: finite and > 0 in float64 (beyond about 350 a valid action overflowed them, up to 2 beta once
#: centred, and the step raised mid-way: "exp(c) overflows or underflows the weights mu").
MAX_BETA = 100.0


def check_beta(beta) -> float:
    """``beta`` as a float in [0, :data:`MAX_BETA`]; ValueError otherwise."""
    v = check_number("beta", beta)  # refuses bools and strings, naming beta
    if not (math.isfinite(v) and 0 <= v <= MAX_BETA):
        raise ValueError(f"beta: must be a number in [0, {MAX_BETA:g}], got {beta!r}")
    return v


#: Nominal values used when ``imperfections=None`` (those of ``CoopTransportEnv``'s defaults).
NOMINAL_CONDITIONS: dict[str, float] = {"base_time_constant": 0.05, "base_noise": 0.0}

#: Episode length limits [control cycles] of the learning envs and of ``coop-env compare``:
#: teleop: the default operator profile lasts 15 s; obstacle: 45 s, since the saturated position
#: loop (0.15 m/s) needs about 30 s for a 4.5 m goal and then converges exponentially to the
#: 5 cm / 0.05 rad tolerance (CoopTransportEnv's own default of 30 s truncates many episodes).
DEFAULT_MAX_CYCLES: dict[str, int] = {"obstacle": 4500, "teleop": 1500}

#: Weights of the reward terms (module docstring).
DEFAULT_REWARD_WEIGHTS: dict[str, float] = {
    "progress": 1.0,
    "tracking": 0.5,
    "internal_force": 0.1,
    "clearance": 0.5,
    "manipulability": 0.02,
    "correction": 0.05,
    "correction_change": 0.05,
    "success": 10.0,
    "failure": 20.0,
}

#: Feature scales (module docstring).
ERR_SCALE, MANIP_SCALE, CLEAR_SCALE, JL_SCALE = 0.1, 0.005, 0.5, 0.5
CLEAR_RANGE = (-0.5, 2.0)
V_SCALE, W_SCALE, POS_SCALE, YAW_SCALE = 0.15, 0.2, 2.0, 0.5
F_INTERNAL_REF = 10.0  # N
CLEARANCE_SAFE = 0.15  # m
OBS_BOUND = 10.0

_REWARD_TERMS = ("progress", "tracking", "internal_force", "clearance", "manipulability",
                 "correction", "correction_change", "success", "failure")
"""The reward terms, in ``info`` as ``reward_<term>`` (module docstring)."""
_PER_AGENT = ("error_norm", "act_manipulability", "act_obstacle", "act_joint_limits",
              "manipulability", "clearance", "joint_limit_margin", "cooperating", "last_action")
_GLOBAL = ("xdot_ref_vx", "xdot_ref_vy", "xdot_ref_vz", "xdot_ref_wx", "xdot_ref_wy",
           "xdot_ref_wz", "goal_dx", "goal_dy", "goal_dyaw")


def feature_names(agents: Sequence[str]) -> list[str]:
    """Names of the observation entries, in order."""
    return [f"{a}/{f}" for a in agents for f in _PER_AGENT] + list(_GLOBAL)


FEATURE_NAMES = feature_names(["youbot_a", "youbot_b"])
"""Observation entries for N = 2 (``feature_names(agents)`` for other N)."""


# ------------------------------------------------------------------------------------------------
# seeds and conditions


def _check_split(seed_split: str) -> None:
    if seed_split not in SPLITS:
        raise ValueError(f"seed_split: expected one of {SPLITS}, got {seed_split!r}")


def scenario_seed_split(seed: int) -> str:
    """``"train"`` for an even scenario seed, ``"eval"`` (held-out) for an odd one."""
    return "train" if int(seed) % 2 == 0 else "eval"


def draw_scenario_seed(rng: np.random.Generator, seed_split: str) -> int:
    """One scenario seed of ``seed_split`` (module docstring) from ``rng``."""
    if seed_split == "train":
        return 2 * int(rng.integers(0, _U_MAX))
    return 2 * int(rng.integers(HELDOUT_BLOCK, _U_MAX)) + 1


def check_scenario_seed(seed, seed_split: str) -> int:
    """``seed`` as an int when it is a whole number >= 0 of ``seed_split`` (parity), else
    ValueError (2.5, "4" or True are not taken for 2, 4 or 1)."""
    try:
        s = int(seed)
        whole = s == seed and not isinstance(seed, bool | np.bool_)
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole:
        raise ValueError(f"options['scenario_seed']: expected a whole number >= 0, got {seed!r}")
    if s < 0 or scenario_seed_split(s) != seed_split:
        raise ValueError(f"options['scenario_seed']: {s} is not a {seed_split!r} "
                         f"seed (train: even >= 0, eval: odd >= 0)")
    return s


def heldout_seeds(n: int, start: int = 0) -> list[int]:
    """The held-out test scenario seeds ``2 k + 1``, ``k = start .. start + n - 1``."""
    if n < 1 or start < 0 or start + n > HELDOUT_BLOCK:
        raise ValueError(f"n, start: need n >= 1, start >= 0, start + n <= {HELDOUT_BLOCK}, "
                         f"got n={n}, start={start}")
    return [2 * k + 1 for k in range(start, start + n)]


def train_seeds(n: int, start: int = 0) -> list[int]:
    """Training scenario seeds ``2 k`` (used by the ``tuned-mu0`` grid search)."""
    if n < 1 or start < 0:
        raise ValueError(f"n, start: need n >= 1 and start >= 0, got n={n}, start={start}")
    return [2 * k for k in range(start, start + n)]


def _check_imperfections(imperfections) -> dict[str, tuple[float, float]] | None:
    if imperfections is None:
        return None
    if not isinstance(imperfections, Mapping):
        raise ValueError(f"imperfections: expected a dict name -> (low, high) or None, got "
                         f"{type(imperfections).__name__}")
    unknown = set(imperfections) - set(DEFAULT_IMPERFECTIONS)
    if unknown:
        raise ValueError(f"imperfections: unknown keys {sorted(unknown)}; known "
                         f"{sorted(DEFAULT_IMPERFECTIONS)}")
    out = dict(DEFAULT_IMPERFECTIONS)
    for key, rng in imperfections.items():
        try:
            lo, hi = (float(v) for v in rng)
        except (TypeError, ValueError):
            raise ValueError(f"imperfections[{key!r}]: expected (low, high), got {rng!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"imperfections[{key!r}]: need finite low <= high, got {rng!r}")
        if key == "base_time_constant" and lo <= 0:
            raise ValueError(f"imperfections['base_time_constant']: must be > 0, got {rng!r}")
        if key == "base_noise" and lo < 0:
            raise ValueError(f"imperfections['base_noise']: must be >= 0, got {rng!r}")
        out[key] = (lo, hi)
    return out


def episode_conditions(scenario_seed: int, imperfections=DEFAULT_IMPERFECTIONS) -> dict:
    """The robot imperfections of one scenario (deterministic in ``scenario_seed``).

    Drawn from a generator of its own (``SeedSequence([seed, 0x1A4F])``), so the scene
    randomization of ``CoopTransportEnv.reset(seed)`` is untouched. ``None``: nominal robot.
    """
    ranges = _check_imperfections(imperfections)
    if ranges is None:
        return dict(NOMINAL_CONDITIONS)
    rng = np.random.default_rng([int(scenario_seed), 0x1A4F])
    return {k: float(rng.uniform(*ranges[k])) for k in sorted(ranges)}


ROBOT_KEYS = tuple(NOMINAL_CONDITIONS)
"""The ``CoopTransportEnv`` arguments that the learning envs set per episode (conditions)."""


def fixed_robot(env_kwargs: Mapping[str, Any], drawn: str | None,
                nominal: str) -> dict[str, float]:
    """The ``base_time_constant`` / ``base_noise`` of ``env_kwargs``, the nominal robot of a
    learning env's episodes. ``drawn``: the option that draws them per episode instead (then
    they are refused: every reset set the drawn values over them, unsaid), None when none
    does; ``nominal``: the option value that asks for the fixed robot (for the message)."""
    given = {k: check_number(k, env_kwargs[k]) for k in ROBOT_KEYS if k in env_kwargs}
    if given and drawn is not None:
        raise ValueError(f"{', '.join(sorted(given))}: {drawn} draws them per episode, over "
                         f"the values given; {nominal} plays a fixed robot with them")
    return given


def check_policy_kwargs(policy_kwargs: Mapping[str, Any] | None,
                        **set_by_env: bool) -> dict[str, Any]:
    """A learning env's ``policy_kwargs`` (its ``ScriptedPolicy``'s), refusing the keys that
    the env's own arguments of the same name set (``set_by_env``: key -> whether the env sets
    it): the env overwrote them, unsaid."""
    if policy_kwargs is not None and not isinstance(policy_kwargs, Mapping):
        raise ValueError(f"policy_kwargs: expected a dict of ScriptedPolicy keyword arguments, "
                         f"got {policy_kwargs!r}")
    pk = dict(policy_kwargs or {})
    clash = sorted(k for k, by_env in set_by_env.items() if by_env and k in pk)
    if clash:
        raise ValueError(f"policy_kwargs: {', '.join(clash)}: set by the env's own argument of "
                         f"the same name, which would replace the value given here; pass it "
                         f"there")
    return pk


def apply_conditions(par_env, conditions: Mapping[str, float]) -> None:
    """Set a ``CoopTransportEnv``'s base servo time constant and base noise (before reset)."""
    from coop_env import robot as rb
    from coop_env import scene as scn

    par = par_env.unwrapped
    tau = float(conditions["base_time_constant"])
    noise = float(conditions["base_noise"])
    try:
        scn.check_base_time_constant(tau, par.physics_hz)
    except ValueError as exc:
        raise ValueError(f"conditions: {exc}") from None
    if not (math.isfinite(noise) and noise >= 0):
        raise ValueError(f"conditions: base_noise must be >= 0, got {noise}")
    rb.set_base_gains(par.model, [f"{a}/" for a in par.possible_agents], tau)
    par.params = dataclasses.replace(par.params, base_time_constant=tau)
    par.base_noise = noise


# ------------------------------------------------------------------------------------------------
# the team reward (one definition, shared with baselines.rl.mu_correction)


def check_reward_weights(reward_weights: Mapping[str, float] | None,
                         defaults: Mapping[str, float]) -> dict[str, float]:
    """``defaults`` with the overrides of ``reward_weights`` (known terms, finite values)."""
    if reward_weights is not None and not isinstance(reward_weights, Mapping):
        raise ValueError(f"reward_weights: expected a dict term -> weight, got "
                         f"{reward_weights!r}")
    weights = dict(defaults)
    for k, v in (reward_weights or {}).items():
        if k not in weights:
            raise ValueError(f"reward_weights: unknown term {k!r}; known {sorted(weights)}")
        w = check_number(f"reward_weights[{k!r}]", v)  # "1" refused, as in the configs
        if not math.isfinite(w):
            raise ValueError(f"reward_weights[{k!r}]: must be finite, got {v!r}")
        weights[k] = w
    return weights


class TeamReward:
    """The team reward of one learner step (module docstring, "Reward"), over its control cycles.

    ``begin()``, then ``add_cycle(infos, act_manipulability_max)`` after every control cycle
    (``infos``: the ``CoopTransportEnv``'s of that cycle), then ``terms(a, a_prev, end_reason)``
    gives the weighted terms and whether the episode succeeded. ``weights`` may hold
    ``correction_common`` too (:mod:`baselines.rl.mu_correction`): then ``terms`` also takes
    the common mode of the correction and adds ``-w common^2``.
    """

    CYCLE_TERMS = ("progress", "tracking", "internal_force", "clearance", "manipulability")

    def __init__(self, scenario: str, weights: Mapping[str, float],
                 agents: Sequence[str]) -> None:
        self.scenario = scenario
        self.weights = dict(weights)
        self.agents = list(agents)
        self.begin()

    def begin(self) -> None:
        self.sums = dict.fromkeys(self.CYCLE_TERMS, 0.0)
        self.cycles = 0

    def add_cycle(self, infos: Mapping[str, Mapping[str, Any]],
                  act_manipulability_max: float) -> None:
        sums, agents = self.sums, self.agents
        info0 = infos[agents[0]]
        clear = min(infos[ag]["clearance"] for ag in agents)
        sums["progress"] += info0["reward_progress"]
        sums["tracking"] += info0["reward_tracking"]
        sums["internal_force"] += float(np.mean(
            [infos[ag]["internal_force"] for ag in agents])) / F_INTERNAL_REF
        sums["clearance"] += max(0.0, 1.0 - clear / CLEARANCE_SAFE)
        sums["manipulability"] += act_manipulability_max
        self.cycles += 1

    def terms(self, a: np.ndarray, a_prev: np.ndarray, end_reason: str | None,
              common: float | None = None) -> tuple[dict[str, float], bool]:
        """The weighted terms of the step (``reward_<term>``) and the success flag;
        ``end_reason`` None while the episode runs."""
        w, sums, k = self.weights, self.sums, self.cycles
        out = {
            "progress": w["progress"] * sums["progress"],
            "tracking": w["tracking"] * sums["tracking"] / k,
            "internal_force": -w["internal_force"] * sums["internal_force"] / k,
            "clearance": -w["clearance"] * sums["clearance"] / k,
            "manipulability": -w["manipulability"] * sums["manipulability"] / k,
            "correction": -w["correction"] * float(np.mean(a**2)),
            "correction_change": -w["correction_change"] * float(np.mean((a - a_prev) ** 2)),
        }
        if "correction_common" in w:
            out["correction_common"] = -w["correction_common"] * float(common or 0.0) ** 2
        out["success"] = 0.0
        out["failure"] = 0.0
        success = False
        if end_reason is not None:
            success = end_reason == ("goal" if self.scenario == "obstacle" else "max_cycles")
            if success:
                out["success"] = w["success"]
            if end_reason in ("collision", "overload"):
                out["failure"] = -w["failure"]
        return out, success


# ------------------------------------------------------------------------------------------------
# features


def _clearance_from_obs(o: np.ndarray, idx: Mapping[str, slice], box_half: np.ndarray) -> float:
    """Base box (oriented) to the nearest observed obstacle surface, as the env computes it."""
    rows = o[idx["obstacles"]].reshape(-1, 4)
    rows = rows[rows[:, 3] > 0.5]
    if rows.size == 0:
        return CLEAR_RANGE[1]
    psi = o[idx["base_pose"]][2]
    c, s = math.cos(psi), math.sin(psi)
    dx, dy, r = rows[:, 0], rows[:, 1], rows[:, 2]
    lx = np.abs(c * dx + s * dy) - box_half[0]
    ly = np.abs(-s * dx + c * dy) - box_half[1]
    out = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0)) + np.minimum(np.maximum(lx, ly), 0.0)
    return float(np.min(out - r))


def _object_yaw_from_quat(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def observation_features(
    observations: Mapping[str, np.ndarray],
    agents: Sequence[str],
    obs_index: Mapping[str, slice],
    diagnostics,
    last_action: np.ndarray,
    dtype=np.float32,
) -> np.ndarray:
    """The learner's observation (module docstring) from the agents' observations and the
    scripted policy's diagnostics of its last cycle (``None``: no cycle yet, zeros), as
    ``dtype`` (rounded to float32 first, so that both dtypes carry the same values).

    Raises ValueError when an input is not finite (nothing is silently replaced).
    """
    from coop_env.robot import BASE_BOX_HALF

    n = len(agents)
    per = np.zeros((n, len(_PER_AGENT)))
    if diagnostics is not None:
        cols = []
        for name, scale in (("error_norm", ERR_SCALE), ("act_manipulability", 1.0),
                            ("act_obstacle", 1.0), ("act_joint_limits", 1.0),
                            ("manipulability", MANIP_SCALE)):
            v = np.asarray(getattr(diagnostics, name), dtype=np.float64)
            if v.shape != (n,) or not np.isfinite(v).all():
                raise ValueError(f"diagnostics.{name}: expected {n} finite values, got {v}")
            cols.append(v / scale)
        per[:, :5] = np.stack(cols, axis=1)
        jl = np.asarray(diagnostics.joint_limit_margin, dtype=np.float64)
        if jl.shape != (n,) or not np.isfinite(jl).all():
            raise ValueError(f"diagnostics.joint_limit_margin: expected {n} finite values")
        per[:, 6] = jl / JL_SCALE
        per[:, 7] = np.asarray(diagnostics.cooperating, dtype=np.float64)
    else:
        per[:, 7] = 1.0
    for i, a in enumerate(agents):
        o = observations[a]
        if not np.isfinite(o).all():
            raise ValueError(f"observations[{a!r}]: contains NaN or inf")
        per[i, 5] = np.clip(_clearance_from_obs(o, obs_index, BASE_BOX_HALF),
                            *CLEAR_RANGE) / CLEAR_SCALE
    last = np.asarray(last_action, dtype=np.float64)
    if last.shape != (n,):
        raise ValueError(f"last_action: expected shape ({n},), got {last.shape}")
    per[:, 8] = last
    o0 = observations[agents[0]]
    xref = o0[obs_index["xdot_ref"]]
    goal = o0[obs_index["goal"]]
    pos = o0[obs_index["object_pos"]]
    yaw = _object_yaw_from_quat(o0[obs_index["object_quat"]])
    dyaw = (goal[2] - yaw + math.pi) % (2 * math.pi) - math.pi
    glob = np.concatenate([xref[:3] / V_SCALE, xref[3:] / W_SCALE,
                           [(goal[0] - pos[0]) / POS_SCALE, (goal[1] - pos[1]) / POS_SCALE,
                            dyaw / YAW_SCALE]])
    feat = np.concatenate([per.ravel(), glob])
    return np.clip(feat, -OBS_BOUND, OBS_BOUND).astype(np.float32).astype(dtype, copy=False)


def _check_action(a, n: int, flat: bool = False, what: str | None = None) -> np.ndarray:
    """``a`` as (n,) floats, finite, clipped to [-1, 1]; ``flat``: any shape of n values
    (``what`` names them in the error)."""
    try:
        arr = real_array(a)  # complex values and strings refused: numpy would cast them
    except TypeError:
        raise ValueError(f"action: not numeric, got {a!r}") from None
    if flat:
        arr = arr.reshape(-1)
    if arr.shape != (n,):
        want = f"{n} values ({what})" if what else f"shape ({n},)"
        raise ValueError(f"action: expected {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"action: contains NaN or inf: {arr}")
    return np.clip(arr, -1.0, 1.0)


def _make_scripted(par, mu0: float | None, policy_kwargs: Mapping[str, Any]):
    from controllers import ScriptedPolicy

    kw = dict(policy_kwargs)
    if mu0 is not None:
        kw["mu0"] = mu0  # as given: the controller config's check refuses "0.01" (float() took it)
    return ScriptedPolicy(par, "tpik", **kw)


# ------------------------------------------------------------------------------------------------
# episode mechanics and the deployed policy's base, shared with baselines.rl.mu_correction (its
# env and policy play the same scenarios, cycles and corrections; one definition keeps them equal)


def _scenario_seed(seed_rng: np.random.Generator, options: Mapping[str, Any] | None,
                   seed_split: str, *, strict: bool) -> int:
    """The scenario seed of the episode a ``reset(options=options)`` starts (module docstring,
    "Scenario seeds"): ``options["scenario_seed"]`` checked against ``seed_split``, else the
    next draw of ``seed_rng``. ``strict``: other option keys raise ValueError (MuResidualEnv);
    otherwise they are ignored (MuCorrectionEnv documents that)."""
    options = dict(options or {})
    if "scenario_seed" in options:
        s = check_scenario_seed(options.pop("scenario_seed"), seed_split)
    else:
        s = draw_scenario_seed(seed_rng, seed_split)
    if strict and options:
        raise ValueError(f"options: unknown keys {sorted(options)}")
    return s


def _run_held_cycles(env, act: Callable[[dict], dict], act_manipulability: Callable[[], float],
                     ) -> tuple[dict, bool, bool, str | None]:
    """One learner step of ``env`` (a MuResidualEnv or MuCorrectionEnv): ``env.hold`` control
    cycles of ``act(observations)`` on ``env.par``, fewer when the transport episode ends (goal,
    collision, overload: terminated; ``max_cycles``: truncated). ``env._reward`` is begun here
    and gets every cycle with ``act_manipulability()``; ``env._obs`` and ``env._cycles`` are
    updated where the envs did it themselves, so that an error mid-step leaves the same state.

    Returns the last cycle's infos, terminated, truncated and the end reason (None while the
    episode runs)."""
    reward, par = env._reward, env.par
    reward.begin()
    a0 = par.possible_agents[0]  # the transport env's agents all end together
    terminated = truncated = False
    end_reason = None
    infos: dict = {}
    while reward.cycles < env.hold:
        obs, _, term, trunc, infos = par.step(act(env._obs))
        env._obs = obs if obs else env._obs
        reward.add_cycle(infos, act_manipulability())
        if term[a0] or trunc[a0]:
            terminated, truncated = bool(term[a0]), bool(trunc[a0])
            end_reason = END_REASONS[infos[a0]["end_reason"]]
            break
    env._cycles += reward.cycles
    return infos, terminated, truncated, end_reason


def _episode_info(reward_terms: Mapping[str, float], cycles: int, scenario_seed: int | None,
                  time: float, is_success: bool, end_reason: int,
                  **extra: Any) -> dict[str, Any]:
    """The info keys both envs report (module docstring, "Info"), in their order:
    ``reward_<term>``, ``cycles``, ``scenario_seed``, ``time``, the env's ``extra`` keys,
    ``is_success``, ``end_reason``."""
    info: dict[str, Any] = {f"reward_{k}": float(v) for k, v in reward_terms.items()}
    info.update(cycles=cycles, scenario_seed=scenario_seed, time=float(time), **extra)
    info.update(is_success=bool(is_success), end_reason=int(end_reason))
    return info


class _CorrectedPolicy:
    """What the deployed corrected policies share (:class:`ResidualPolicy`,
    :class:`baselines.rl.mu_correction.MuCorrectionPolicy`): the scripted policy ``inner`` they
    drive and an external log-correction per agent on top of the learned one. Subclasses set
    ``inner``, ``agents``, ``n`` and ``external`` and define :meth:`reset_state`."""

    inner: Any
    agents: list[str]
    n: int
    external: np.ndarray

    def reset_state(self) -> None:
        raise NotImplementedError

    def reset(self, observations, *, seed: int | None = None) -> None:
        self.inner.reset(observations, seed=seed)
        self.reset_state()
        self.inner.set_mu_correction(self.external.copy())

    def set_mu_correction(self, correction) -> None:
        """An external log-correction per agent on top of the learned one (None: zeros)."""
        if correction is None:
            self.external = np.zeros(self.n)
            return
        if isinstance(correction, Mapping):
            c = np.array([float(correction.get(a, 0.0)) for a in self.agents])
        else:
            c = np.asarray(correction, dtype=np.float64).reshape(-1)
        if c.shape != (self.n,) or not np.isfinite(c).all():
            raise ValueError(f"correction: expected {self.n} finite values, got {correction!r}")
        self.external = c

    @property
    def diagnostics(self):
        return self.inner.diagnostics

    @property
    def stopped(self) -> bool:
        """True once the team has stopped cooperating (channel time-out, fault)."""
        return self.inner.stopped


# ------------------------------------------------------------------------------------------------
# the learning environment


class MuResidualEnv(gym.Env):
    """One learner correcting the cooperation weights of the scripted TPIK policy (module doc).

    Args:
        scenario: ``"obstacle"`` or ``"teleop"``.
        n_agents: number of YouBots (>= 2).
        hold: control cycles per learner step (each learned action is held this long).
        beta: correction gain, ``mu_i = mu_i,rule exp(beta a_i)`` (``beta = 0``: the rule).
        seed_split: ``"train"`` (even scenario seeds) or ``"eval"`` (odd, above the held-out
            block); see the module docstring.
        randomize: ``CoopTransportEnv``'s scene randomization.
        imperfections: per-episode sloppy-base ranges (dict, merged with
            :data:`DEFAULT_IMPERFECTIONS`), or ``None`` for the nominal robot.
        mu0: eq. 19's ``mu0`` of the rule (``None``: the scripted policy's default).
        channel_loss, channel_delay, channel_jitter: the scripted policy's channel.
        reward_weights: overrides of :data:`DEFAULT_REWARD_WEIGHTS`.
        policy_kwargs: extra keyword arguments of ``ScriptedPolicy``.
        obs_dtype: ``"float32"`` (default) or ``"float64"``: the dtype of the observation (and
            of the action space); actions of either dtype are accepted.
        **env_kwargs: passed to ``CoopTransportEnv`` (e.g. ``max_cycles``, default
            :data:`DEFAULT_MAX_CYCLES`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        scenario: str = "obstacle",
        n_agents: int = 2,
        hold: int = 5,
        beta: float = 1.0,
        seed_split: str = "train",
        randomize: bool = True,
        imperfections: Mapping | None = DEFAULT_IMPERFECTIONS,
        mu0: float | None = None,
        channel_loss: float = 0.0,
        channel_delay: float = 0.0,
        channel_jitter: float = 0.0,
        reward_weights: Mapping[str, float] | None = None,
        policy_kwargs: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        obs_dtype: str = "float32",
        **env_kwargs: Any,
    ) -> None:
        from coop_env.transport_env import CoopTransportEnv, check_obs_dtype

        _check_split(seed_split)
        if not isinstance(hold, int | np.integer) or hold < 1:
            raise ValueError(f"hold: must be a positive int, got {hold!r}")
        check_beta(beta)
        weights = check_reward_weights(reward_weights, DEFAULT_REWARD_WEIGHTS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.obs_dtype = check_obs_dtype(obs_dtype)
        self.scenario = scenario
        self.hold = int(hold)
        self.beta = float(beta)
        self.seed_split = seed_split
        self.imperfections = _check_imperfections(imperfections)
        self._robot = fixed_robot(env_kwargs, None if self.imperfections is None else
                                  "imperfections", "imperfections=None")
        self.reward_weights = weights
        env_kwargs.setdefault("max_cycles", DEFAULT_MAX_CYCLES.get(scenario, 3000))
        self.par = CoopTransportEnv(scenario, n_agents=n_agents, randomize=randomize,
                                    render_mode=render_mode, **env_kwargs)
        self.render_mode = render_mode
        # one frame per learner step of `hold` control cycles: videos play in simulated time
        self.metadata = {**type(self).metadata,
                         "render_fps": render_fps(self.par.control_hz, self.hold)}
        self.agents = list(self.par.possible_agents)
        self.n = len(self.agents)
        pk = check_policy_kwargs(policy_kwargs, channel_loss=True, channel_delay=True,
                                 channel_jitter=True, mu0=mu0 is not None)
        pk.update(channel_loss=channel_loss, channel_delay=channel_delay,
                  channel_jitter=channel_jitter)
        self.policy = _make_scripted(self.par, mu0, pk)
        self._reward = TeamReward(scenario, weights, self.agents)
        self.action_space = spaces.Box(-1.0, 1.0, (self.n,), self.obs_dtype)
        dim = len(_PER_AGENT) * self.n + len(_GLOBAL)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (dim,), self.obs_dtype)
        self.feature_names = feature_names(self.agents)
        self._seed_rng = np.random.default_rng()
        self._last_a = np.zeros(self.n)
        self._obs: dict[str, np.ndarray] = {}
        self._acted = False
        self._done = True
        self.scenario_seed: int | None = None
        self.conditions: dict[str, float] = {**NOMINAL_CONDITIONS, **self._robot}

    # ---------------------------------------------------------------------------------------

    def _features(self) -> np.ndarray:
        diag = self.policy.diagnostics if self._acted else None
        return observation_features(self._obs, self.agents, self.par.obs_index, diag,
                                    self._last_a, self.obs_dtype)

    def _info(self, reward_terms: Mapping[str, float], time: float, is_success: bool,
              end_reason: int) -> dict[str, Any]:
        """The info dict: the same keys at reset and every step (module docstring)."""
        return _episode_info(reward_terms, self._cycles, self.scenario_seed, time, is_success,
                             end_reason,
                             mu=np.array(self.policy.diagnostics.mu, dtype=np.float64),
                             base_time_constant=self.conditions["base_time_constant"],
                             base_noise=self.conditions["base_noise"])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
        s = _scenario_seed(self._seed_rng, options, self.seed_split, strict=True)
        self.scenario_seed = s
        self.conditions = {**episode_conditions(s, self.imperfections), **self._robot}
        apply_conditions(self.par, self.conditions)
        obs, _ = self.par.reset(seed=s)
        self.policy.reset(obs, seed=s)
        self.policy.set_mu_correction(np.zeros(self.n))
        self._obs = obs
        self._last_a = np.zeros(self.n)
        self._acted = False
        self._done = False
        self._cycles = 0
        return self._features(), self._info(dict.fromkeys(_REWARD_TERMS, 0.0), 0.0, False, 0)

    def step(self, action):
        if self.scenario_seed is None:  # "after the episode ended" misled here: none began
            raise ValueError("step() called before reset(): call reset() first")
        if self._done:
            raise ValueError("step() called after the episode ended: call reset()")
        a = _check_action(action, self.n)
        self.policy.set_mu_correction(self.beta * a)
        infos, terminated, truncated, end_reason = _run_held_cycles(
            self, self._policy_act,
            lambda: float(np.max(self.policy.diagnostics.act_manipulability)))
        reward_terms, success = self._reward.terms(a, self._last_a, end_reason)
        done = terminated or truncated
        total = float(sum(reward_terms.values()))
        self._last_a = a
        self._done = done
        info = self._info(reward_terms, infos[self.agents[0]]["time"], success,
                          END_REASONS.index(end_reason) if done else 0)
        return self._features(), total, terminated, truncated, info

    def _policy_act(self, observations):
        actions = self.policy.act(observations)
        self._acted = True  # from now on the features read the policy's last cycle
        return actions

    def render(self):
        return self.par.render()

    def close(self) -> None:
        self.par.close()


# ------------------------------------------------------------------------------------------------
# deployed residual policy (the ScriptedPolicy interface)


class _ZeroModel:
    """Stands in for a trained model: always the zero correction (``residual:zero``)."""

    def __init__(self, n: int) -> None:
        self.n = n

    def predict(self, observation, deterministic: bool = True):
        return np.zeros(self.n, dtype=np.float32), None


class ResidualPolicy(_CorrectedPolicy):
    """The scripted ``tpik`` policy with the learned correction, behind ScriptedPolicy's interface.

    Every ``hold`` cycles (the first at the episode's first ``act``), it builds the learner's
    observation exactly as :class:`MuResidualEnv` does, asks the model for ``a`` and sets
    ``mu_i <- mu_i,rule exp(beta a_i)``; :meth:`set_mu_correction` adds an external
    log-correction on top (zero by default).
    """

    def __init__(self, model, env, *, hold: int = 5, beta: float = 1.0, mu0: float | None = None,
                 deterministic: bool = True, **policy_kwargs: Any) -> None:
        if not isinstance(hold, int | np.integer) or hold < 1:
            raise ValueError(f"hold: must be a positive int, got {hold!r}")
        check_beta(beta)
        self.env = env
        self.model = model
        self.hold, self.beta = int(hold), float(beta)
        self.deterministic = deterministic
        self.inner = _make_scripted(env, mu0, policy_kwargs)
        self.agents = list(self.inner.agents)
        self.n = len(self.agents)
        self.obs_index = env.unwrapped.obs_index
        expected = len(_PER_AGENT) * self.n + len(_GLOBAL)
        space = getattr(model, "observation_space", None)
        if space is not None and tuple(space.shape) != (expected,):
            raise ValueError(f"model: observation shape {space.shape} does not match this env's "
                             f"{expected} features ({self.n} agents)")
        self.external = np.zeros(self.n)
        self.reset_state()

    def reset_state(self) -> None:
        self.last_action = np.zeros(self.n)
        self._cycle = 0
        self._acted = False

    def act(self, observations):
        if self._cycle % self.hold == 0:
            diag = self.inner.diagnostics if self._acted else None
            feat = observation_features(observations, self.agents, self.obs_index, diag,
                                        self.last_action)
            raw, _ = self.model.predict(feat, deterministic=self.deterministic)
            a = _check_action(np.asarray(raw, dtype=np.float32).reshape(-1), self.n)
            self.last_action = a
            self.inner.set_mu_correction(self.beta * a + self.external)
        self._cycle += 1
        self._acted = True
        return self.inner.act(observations)


def _read_train_config(path: Path) -> dict:
    for cfg in (path.parent / "config.json", path.parent.parent / "config.json",
                path.with_suffix(".json")):
        if cfg.exists():
            return json.loads(cfg.read_text())
    return {}


def make_residual_policy(path: str | Path, env, **kw: Any) -> ResidualPolicy:
    """A ``ResidualPolicy`` for ``coop-env evaluate --policy residual:PATH``.

    ``path``: a model saved by ``coop-env train`` (``model.zip``, a checkpoint, or the run
    directory), whose ``config.json`` gives ``hold``, ``beta`` and ``mu0`` of the training env
    (explicit keyword arguments win); ``"zero"``: the learning env's path with zero corrections
    (the ``tpik`` results exactly). Other keyword arguments go to ``ScriptedPolicy``.
    """
    import inspect

    n = len(env.unwrapped.possible_agents)
    defaults = {
        k: p.default for k, p in inspect.signature(MuResidualEnv.__init__).parameters.items()
        if k in ("hold", "beta", "mu0", "channel_loss", "channel_delay", "channel_jitter")
    }
    if str(path) == "zero":
        settings = {k: kw.pop(k, defaults[k]) for k in ("hold", "beta", "mu0")}
        return ResidualPolicy(_ZeroModel(n), env, **settings, **kw)
    from baselines.rl.sb3 import load_model

    p = Path(path)
    if p.is_dir():
        p = p / "model.zip"
    cfg = _read_train_config(p)
    env_kw = dict(cfg.get("args", {}).get("env_kwargs", {}))
    if cfg.get("args", {}).get("beta") is not None:
        env_kw["beta"] = cfg["args"]["beta"]
    settings = {k: kw.pop(k, env_kw.get(k, defaults[k])) for k in ("hold", "beta", "mu0")}
    device = kw.pop("device", "cpu")
    deterministic = kw.pop("deterministic", True)
    model = load_model(p, device=device)
    return ResidualPolicy(model, env, deterministic=deterministic, **settings, **kw)


# ------------------------------------------------------------------------------------------------
# benchmark: python -m baselines.rl.residual [--episodes N] [--scenario obstacle]


def _bench_parser(prog: str, description: str, episodes: int) -> argparse.ArgumentParser:
    """The options of both envs' benchmarks (``main`` here and in baselines.rl.mu_correction);
    each adds its own after them."""
    import argparse

    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--scenario", default="obstacle", choices=("obstacle", "teleop"))
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--seed", type=int, default=0)
    return p


def main(argv: list[str] | None = None) -> int:
    """Print the learner-step throughput of :class:`MuResidualEnv` alone (zero corrections)."""
    import time

    p = _bench_parser("python -m baselines.rl.residual",
                      "MuResidualEnv throughput (zero corrections)", episodes=3)
    p.add_argument("--hold", type=int, default=5)
    p.add_argument("--nominal", action="store_true", help="no robot imperfections")
    args = p.parse_args(argv)
    env = MuResidualEnv(args.scenario, hold=args.hold,
                        imperfections=None if args.nominal else DEFAULT_IMPERFECTIONS)
    zero = np.zeros(env.n, np.float32)
    steps, cycles, wall = 0, 0, 0.0
    env.reset(seed=args.seed)
    for ep in range(args.episodes):
        if ep:
            env.reset()
        done, ret, info = False, 0.0, {}
        t0 = time.perf_counter()
        while not done:
            _, r, term, trunc, info = env.step(zero)
            ret += r
            steps += 1
            done = term or trunc
        wall += time.perf_counter() - t0
        cycles += info["cycles"]
        print(f"episode {ep}: scenario seed {env.scenario_seed}, {info['cycles']} cycles, "
              f"end {END_REASONS[info['end_reason']]}, success {info['is_success']}, "
              f"return {ret:.2f}, conditions {env.conditions}")
    print(f"MuResidualEnv {args.scenario} hold={args.hold}: {steps / wall:.1f} learner steps/s "
          f"({cycles / wall:.0f} control cycles/s) over {steps} steps, one process")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
