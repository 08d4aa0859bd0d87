"""stable-baselines3 pieces for residual learning of the mu corrections (``docs/learning.md``).

Residual learning (Silver et al. 2018, arXiv 1812.06298) starts from the scripted policy: the
learned action is a correction ``a`` with ``a = 0`` meaning "do what the rule does" (in the
residual environments ``mu_i = mu_i,rule * exp(beta * a_i)``). The classes here make an SB3
agent start *exactly* there and explore only a little around it:

- :class:`ResidualSAC`: SAC whose actor mean layer (``actor.mu``) has zero weights and bias, so
  the deterministic action is ``tanh(0) = 0``; whose initial standard deviation is small; which
  never takes SB3's uniform-random warm-up actions (full-size corrections); which can pre-fill
  its replay buffer with zero-correction transitions (warming the critic on the base
  controller, as DAWN suggests); and which can keep the actor (and the entropy coefficient)
  frozen during a critic burn-in of the first ``burn_in_steps`` gradient steps.
- :class:`ResidualPPO`: PPO with a zero action head and a small ``log_std``.

Where the initial std comes from in SB3 2.9 (read from its source):

- SAC without gSDE: ``log_std = actor.log_std(latent)`` is a *Linear layer* of the latent
  features (then clamped to [-20, 2]); ``log_std_init`` is ignored. We zero its weights and set
  its bias to ``log(initial_std)``, so every state starts at ``std = initial_std`` (before the
  tanh squashing; near 0, ``tanh`` is the identity).
- SAC with gSDE: ``actor.log_std`` is a parameter matrix initialised to ``log_std_init``; the
  noise is ``latent . eps`` with ``eps ~ N(0, exp(log_std)^2)``, so the effective std also scales
  with the latent features; we pass ``log_std_init = log(initial_std)``.
- PPO: ``policy.log_std`` is a state-independent parameter initialised to ``log_std_init``.

LayerNorm in the critic: SB3 2.9's ``ContinuousCritic`` builds its Q networks with
``create_mlp(...)`` without the ``post_linear_modules`` argument and ``policy_kwargs`` has no
option for it, so it is *not* offered here (it would need a custom policy class).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecMonitor,
)
from stable_baselines3.common.vec_env.base_vec_env import tile_images

# ------------------------------------------------------------------------------------------------
# initialisation


def residual_init_sac_actor(actor: th.nn.Module, initial_std: float) -> None:
    """Zero the SAC actor's mean layer and make its initial std ``initial_std`` (no gSDE).

    With gSDE the std is set through ``log_std_init`` at construction (see module docstring);
    only the mean layer is zeroed here.
    """
    if not initial_std > 0.0:
        raise ValueError(f"initial_std: must be > 0, got {initial_std!r}")
    mu = actor.mu
    # With gSDE and clip_mean > 0 SB3 wraps the mean layer as Sequential(Linear, Hardtanh).
    linear = mu[0] if isinstance(mu, th.nn.Sequential) else mu
    with th.no_grad():
        linear.weight.zero_()
        linear.bias.zero_()
        if not actor.use_sde:
            actor.log_std.weight.zero_()
            actor.log_std.bias.fill_(math.log(initial_std))


def residual_init_ppo_policy(policy: th.nn.Module) -> None:
    """Zero PPO's action head so that the mean action is exactly zero in every state."""
    with th.no_grad():
        policy.action_net.weight.zero_()
        policy.action_net.bias.zero_()


def _check_box(env: VecEnv | None) -> None:
    if env is not None and not isinstance(env.action_space, spaces.Box):
        raise ValueError(f"env: residual learning needs a Box action space, got {env.action_space}")


class ResidualSAC(SAC):
    """SAC that starts at the zero correction, explores little and can burn in its critic.

    Extra arguments (all saved with the model):

    - ``initial_std``: initial standard deviation of the (pre-tanh) Gaussian, default 0.05.
    - ``burn_in_steps``: number of gradient steps during which only the critic learns (the actor
      and the entropy coefficient have learning rate 0). SB3's ``train()`` resets every learning
      rate at each call through ``_update_learning_rate``, so the freeze is implemented there.
      The check is made once per ``train()`` call, so with ``gradient_steps = g`` the burn-in
      ends on a multiple of ``g``.
    - ``learning_starts`` keeps its SB3 meaning "gradient steps begin after this many env steps",
      but the actions before it come from the (zero-mean, small-std) policy, not from SB3's
      uniform random warm-up.
    """

    def __init__(
        self,
        *args: Any,
        initial_std: float = 0.05,
        burn_in_steps: int = 0,
        **kwargs: Any,
    ) -> None:
        if not initial_std > 0.0:
            raise ValueError(f"initial_std: must be > 0, got {initial_std!r}")
        if burn_in_steps < 0:
            raise ValueError(f"burn_in_steps: must be >= 0, got {burn_in_steps!r}")
        self.initial_std = float(initial_std)
        self.burn_in_steps = int(burn_in_steps)
        policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
        if kwargs.get("use_sde", False):
            policy_kwargs.setdefault("log_std_init", math.log(initial_std))
        super().__init__(*args, policy_kwargs=policy_kwargs, **kwargs)
        _check_box(self.env)

    def _setup_model(self) -> None:
        super()._setup_model()
        # On load() the saved parameters overwrite this right after; on a fresh model this is
        # the residual starting point.
        residual_init_sac_actor(self.actor, getattr(self, "initial_std", 0.05))

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        # learning_starts=0: never SB3's uniform random warm-up (full-size corrections).
        return super()._sample_action(0, action_noise, n_envs)

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        frozen = self._n_updates < getattr(self, "burn_in_steps", 0)
        self.logger.record("train/actor_frozen", int(frozen))
        if frozen:
            # Adam with lr = 0 leaves the parameters exactly unchanged.
            frozen_opts = [self.actor.optimizer]
            if self.ent_coef_optimizer is not None:
                frozen_opts.append(self.ent_coef_optimizer)
            for opt in frozen_opts:
                for group in opt.param_groups:
                    group["lr"] = 0.0

    def prefill_zero_correction(self, n_steps: int) -> int:
        """Store ``n_steps`` vector steps of zero-correction transitions in the replay buffer.

        These are the scripted policy's own transitions: the critic sees the base controller
        before any correction (``docs/learning.md``, "cold critic"). They do not count as timesteps.
        Returns the number of transitions added (``n_steps * n_envs``).
        """
        if n_steps < 0:
            raise ValueError(f"n_steps: must be >= 0, got {n_steps!r}")
        if n_steps == 0:
            return 0
        env = self.env
        assert env is not None and self.replay_buffer is not None
        zero = np.zeros((env.num_envs, *self.action_space.shape), dtype=np.float32)
        buffer_action = self.policy.scale_action(zero)
        self._last_obs = env.reset()
        for _ in range(n_steps):
            new_obs, rewards, dones, infos = env.step(zero)
            self._store_transition(
                self.replay_buffer, buffer_action, new_obs, rewards, dones, infos
            )
        # learn() resets the env again (a clean episode start for the first real rollout).
        self._last_obs = None
        return n_steps * env.num_envs


class ResidualPPO(PPO):
    """PPO with a zero-initialised action head and ``log_std_init = log(initial_std)``."""

    def __init__(self, *args: Any, initial_std: float = 0.05, **kwargs: Any) -> None:
        if not initial_std > 0.0:
            raise ValueError(f"initial_std: must be > 0, got {initial_std!r}")
        self.initial_std = float(initial_std)
        policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
        policy_kwargs.setdefault("log_std_init", math.log(initial_std))
        super().__init__(*args, policy_kwargs=policy_kwargs, **kwargs)
        _check_box(self.env)

    def _setup_model(self) -> None:
        super()._setup_model()
        residual_init_ppo_policy(self.policy)


ALGORITHMS: dict[str, type[ResidualSAC] | type[ResidualPPO]] = {
    "sac": ResidualSAC,
    "ppo": ResidualPPO,
}


# ------------------------------------------------------------------------------------------------
# environments


def _import_registering_module(env_id: str) -> str:
    """Import the module that registers ``env_id``: the ``module`` of ``"module:EnvId"``, else
    the namespace of a ``namespace/Name-vN`` id not registered yet, when it is an importable
    module. Returns the id without the ``module:`` prefix. Runs in the parent and, for workers
    started with spawn or forkserver (a fresh interpreter, without the parent's imports), in
    each worker before ``gym.make``."""
    import importlib

    module, sep, name = env_id.partition(":")
    if sep:
        importlib.import_module(module)
        return name
    if env_id not in gym.registry and "/" in env_id:
        try:
            importlib.import_module(env_id.split("/", 1)[0])
        except ImportError:
            pass
    return env_id


def ensure_registered(env_id: str) -> None:
    """Make ``env_id`` known to Gymnasium, importing its namespace's module if needed.

    ``coop_env/...`` ids are registered on ``import coop_env``; any ``namespace/Name-vN`` id whose
    namespace is an importable module is handled the same way, and ``"module:EnvId"`` imports
    ``module`` first (as ``gym.make`` does). Raises ValueError naming ``env`` for an unknown id
    (early, in the parent process rather than in a worker).
    """
    try:
        name = _import_registering_module(env_id)
    except ImportError as exc:
        raise ValueError(f"env: unknown Gymnasium id {env_id!r} ({exc})") from exc
    try:
        gym.spec(name)
    except gym.error.Error as exc:
        raise ValueError(f"env: unknown Gymnasium id {env_id!r} ({exc})") from exc


def check_env(env_id: str, env_kwargs: dict[str, Any] | None = None, *,
              what: str = "env_kwargs") -> None:
    """ValueError naming ``what`` when ``env_id`` cannot be built with ``env_kwargs`` (an
    unknown or bad keyword), or naming ``env`` when its action space is not the Box that
    SAC and PPO here need. One env is built here, in the parent: in a SubprocVecEnv worker the
    same mistake ends as a traceback or a broken pipe, after torch has started."""
    kwargs = dict(env_kwargs or {})
    try:
        if pettingzoo_parallel_id(env_id):
            import pettingzoo

            env = pettingzoo.make("parallel", env_id, **kwargs)
            space = env.action_space(env.possible_agents[0])
        else:
            ensure_registered(env_id)
            env = gym.make(_import_registering_module(env_id), **kwargs)
            space = env.action_space
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: {exc}") from None
    env.close()
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"env: {env_id!r} has the action space {space}; SAC and PPO here "
                         "need a Box")


def pettingzoo_parallel_id(env_id: str) -> bool:
    """True when ``env_id`` names a PettingZoo parallel env and no Gymnasium env (importing the
    id's namespace module first, which registers ``coop_env/...`` ids)."""
    from pettingzoo.env_registry.registration import parallel_registry

    if env_id in gym.registry:
        return False
    if env_id not in parallel_registry and "/" in env_id:
        import importlib

        try:
            importlib.import_module(env_id.split("/", 1)[0])
        except ImportError:
            return False
    return env_id in parallel_registry and env_id not in gym.registry


class SuperSuitVecEnv(VecEnv):
    """SuperSuit's vectorized PettingZoo env (``pettingzoo_env_to_vec_env_v1`` +
    ``concat_vec_envs_v1``: one slot per agent and copy, so one policy shared by all agents) as
    an SB3 ``VecEnv``.

    What SuperSuit 3.11's own SB3 wrapper lacks: ``seed()`` (SB3 calls it; the seed goes to the
    next reset, copy ``k`` of the env gets ``seed + k``), and ``TimeLimit.truncated`` in the
    infos of truncated episodes, so that SAC bootstraps through a time limit instead of treating
    it as a terminal state.
    """

    def __init__(self, venv) -> None:
        self.venv = venv
        self._render_mode = getattr(venv, "render_mode", None)
        super().__init__(venv.num_envs, venv.observation_space, venv.action_space)

    def reset(self):
        seed = self._seeds[0]
        obs, infos = self.venv.reset(seed=seed)
        self.reset_infos = list(infos)
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terms, truncs, infos = self.venv.step(self._actions)
        terms = np.asarray(terms, dtype=bool)
        truncs = np.asarray(truncs, dtype=bool)
        for i in np.flatnonzero(truncs & ~terms):
            infos[i]["TimeLimit.truncated"] = True
        return obs, np.asarray(rewards, dtype=np.float32), terms | truncs, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":
            return [self._render_mode] * self.num_envs
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self.venv, method_name)(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _copy_frames(self) -> list[np.ndarray | None]:
        """One frame per copy of the env (SuperSuit's ``concat_vec_envs_v1`` with
        ``num_cpus=0`` keeps them in ``vec_envs``, each one vector env of its agents' slots)."""
        return [env.render() for env in self.venv.vec_envs]

    def get_images(self) -> list[np.ndarray | None]:
        """One frame per slot (SB3's contract; it raised a bare NotImplementedError, so
        ``render()`` and ``VecVideoRecorder`` failed): the agents of one copy share its frame."""
        images: list[np.ndarray | None] = []
        for env, frame in zip(self.venv.vec_envs, self._copy_frames(), strict=True):
            images.extend([frame] * env.num_envs)
        return images

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """SB3's ``render``, but an ``rgb_array`` tiles one frame per copy of the env: per
        slot, every agent of a copy would repeat the same scene."""
        if self.render_mode == "rgb_array" and mode in (None, "rgb_array"):
            return tile_images(self._copy_frames())
        return super().render(mode)

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


class KeepEndInfos(BaseParallelWrapper):
    """A ParallelEnv with empty reset infos: SuperSuit's auto-reset merges the reset's infos
    over the last step's, which would erase how the episode ended (``is_success``,
    ``end_reason``: the reset infos hold the same keys) before SB3's monitor and EvalCallback
    read them."""

    def reset(self, seed=None, options=None):
        obs, _ = self.env.reset(seed=seed, options=options)
        return obs, {a: {} for a in obs}


def make_pettingzoo_vec_env(env_id: str, n_envs: int = 1, *, seed: int | None = None,
                            env_kwargs: dict[str, Any] | None = None) -> VecEnv:
    """``n_envs`` copies of a PettingZoo parallel env, every agent one slot of the vector env
    (``n_envs * n_agents`` slots, one process: SuperSuit's ``num_cpus=0``), wrapped in
    ``VecMonitor``. The policy is called once per vector step for every agent of every copy."""
    import pettingzoo
    import supersuit as ss

    if n_envs < 1:
        raise ValueError(f"n_envs: must be >= 1, got {n_envs!r}")
    par = pettingzoo.make("parallel", env_id, **dict(env_kwargs or {}))
    venv = ss.pettingzoo_env_to_vec_env_v1(KeepEndInfos(par))
    venv = ss.concat_vec_envs_v1(venv, n_envs, num_cpus=0, base_class="gymnasium")
    par.close()  # concat_vec_envs_v1 runs cloudpickled copies of it
    out = SuperSuitVecEnv(venv)
    if seed is not None:
        out.seed(seed)
    return VecMonitor(out)


class TimedVecEnv(VecEnvWrapper):
    """Counts the wall-clock time spent inside the env (``reset``, ``step``), so that one
    training run reports the env's own throughput next to the whole loop's."""

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.env_time = 0.0
        self.env_steps = 0

    def reset(self):
        import time

        t0 = time.perf_counter()
        obs = self.venv.reset()
        self.env_time += time.perf_counter() - t0
        return obs

    def step_wait(self):
        import time

        t0 = time.perf_counter()
        out = self.venv.step_wait()
        self.env_time += time.perf_counter() - t0
        self.env_steps += self.num_envs
        return out


def _env_factory(env_id: str, env_kwargs: dict[str, Any]) -> Callable[[], gym.Env]:
    def make() -> gym.Env:
        # a spawn/forkserver worker has not imported what registered the id in the parent
        return gym.make(_import_registering_module(env_id), **env_kwargs)

    return make


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    *,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    start_method: str | None = None,
) -> VecEnv:
    """``n_envs`` copies of a registered Gymnasium env, in subprocesses when ``n_envs > 1``; for
    a PettingZoo parallel id, :func:`make_pettingzoo_vec_env` (one slot per agent and copy).

    Wrapped in ``VecMonitor`` (episode returns/lengths for the logger and EvalCallback). Env ``i``
    is seeded with ``seed + i`` on its first reset. ``start_method`` defaults to ``"fork"`` where
    available: the workers inherit the parent's Gymnasium registrations (test envs, lazily
    registered ids) and start fast; the workers never run torch. ``env_id`` may also be written
    ``"module:EnvId"`` so that a worker started with spawn/forkserver imports the registering
    module first.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs: must be >= 1, got {n_envs!r}")
    if pettingzoo_parallel_id(env_id):
        return make_pettingzoo_vec_env(env_id, n_envs, seed=seed, env_kwargs=env_kwargs)
    ensure_registered(env_id)
    kwargs = dict(env_kwargs or {})
    fns = [_env_factory(env_id, kwargs) for _ in range(n_envs)]
    if n_envs == 1:
        venv: VecEnv = DummyVecEnv(fns)
    else:
        if start_method is None:
            import multiprocessing as mp

            start_method = "fork" if "fork" in mp.get_all_start_methods() else None
        venv = SubprocVecEnv(fns, start_method=start_method)
    if seed is not None:
        venv.seed(seed)
    return VecMonitor(venv)


# ------------------------------------------------------------------------------------------------
# callbacks


class TqdmCallback(BaseCallback):
    """Progress bar over environment steps (SB3's own needs ``rich``, not installed here)."""

    def __init__(self) -> None:
        super().__init__()
        self._bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        total = int(self.model._total_timesteps)
        self._bar = tqdm(total=total, initial=int(self.model.num_timesteps), unit="step",
                         dynamic_ncols=True, desc="train")

    def _on_step(self) -> bool:
        assert self._bar is not None
        self._bar.update(int(self.model.num_timesteps) - self._bar.n)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.update(int(self.model.num_timesteps) - self._bar.n)
            self._bar.close()


# ------------------------------------------------------------------------------------------------
# loading


def load_model(path: str | Path, *, env: VecEnv | None = None, device: str = "cpu"):
    """Load a model saved by ``coop-env train`` (final model or checkpoint).

    The algorithm is read from ``config.json`` beside the model (or in its parent, for a
    checkpoint under ``checkpoints/``); without one, SAC then PPO are tried.
    """
    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.exists():
        raise ValueError(f"path: no model at {path}")
    algo = None
    for cfg in (path.parent / "config.json", path.parent.parent / "config.json"):
        if cfg.exists():
            import json

            algo = json.loads(cfg.read_text()).get("algo")
            break
    if algo is not None:
        if algo not in ALGORITHMS:
            raise ValueError(f"path: config.json names unknown algo {algo!r}")
        return ALGORITHMS[algo].load(path, env=env, device=device)
    errors = []
    for cls in ALGORITHMS.values():
        try:
            return cls.load(path, env=env, device=device)
        except Exception as exc:  # noqa: BLE001 - try the next algorithm, report all
            errors.append(f"{cls.__name__}: {exc}")
    raise ValueError(f"path: could not load {path} ({'; '.join(errors)})")
