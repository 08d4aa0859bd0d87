"""``coop-env train --engine rllib``: PPO with Ray RLlib on a PettingZoo parallel env, one
policy shared by all agents, on this machine or on a Ray cluster.

Needs the ``[ray]`` extra (``pip install -e ".[rl,ray]"``; RLlib pins its own Gymnasium, so a
virtual environment of its own is the safe choice: ``README.md``, "Using it from other RL
libraries"). RLlib's new API stack (RLModule, Learner, EnvRunner); the env is wrapped in
RLlib's own ``ParallelPettingZooEnv``.

- ``--env ID`` is any PettingZoo parallel id (``pettingzoo.make("parallel", ID, **env_kwargs)``;
  ``ns/Name-vN`` imports the module ``ns`` first, which registers it): by default
  ``coop_env/CoopTransport-Obstacle-v0``. Every agent maps to the one policy ``shared``, so the
  agents must have equal observation and action spaces (checked before Ray starts). For
  ``coop_env/...`` ids ``obs_dtype="float32"`` is the default env keyword (RLlib's torch modules
  are float32).
- ``--num-env-runners N``: sampling actors (1 CPU each; 0: sample in this process);
  ``--address``: an existing Ray cluster (``auto``: the one this machine's ``ray start`` joined;
  ``HOST:6379``; ``ray://HOST:10001``); without it a local Ray is started.
- ``--iterations N`` is the *total* number of training iterations: resuming from a checkpoint
  taken after iteration k runs N - k more, continuing the iteration and step counters.

Output directory ``--out DIR``::

    DIR/config.json               the arguments, versions and run facts (throughput, ...)
    DIR/progress.jsonl            one JSON object per iteration (the numbers printed)
    DIR/tb/                       TensorBoard event files: every numeric result of RLlib
    DIR/checkpoints/iter_NNNNNN/  Algorithm.save_to_path every --checkpoint-every iterations
    DIR/checkpoint/               the final algorithm (resume from it or from one above)
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import numbers
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from baselines._cli import check_outputs

ENV_NAME = "coop_env_pettingzoo"
"""The name the env creator is registered under in Ray (``ray.tune.registry``)."""
POLICY = "shared"
_STATE_FILE = "coop_env_train.json"  # counters kept beside RLlib's state in each checkpoint
_INSTALL_HINT = ('coop-env train --engine rllib needs Ray RLlib: pip install -e ".[rl,ray]" '
                 "(a virtual environment of its own: RLlib pins gymnasium)")


@dataclass
class RLlibArgs:
    """Arguments of ``coop-env train --engine rllib`` (each field is a ``--kebab-case``
    option)."""

    env: str = field(default="coop_env/CoopTransport-Obstacle-v0",
                     metadata={"help": "PettingZoo parallel env id"})
    env_kwargs: dict = field(default_factory=dict,
                             metadata={"help": "JSON dict of keyword arguments for the env"})
    iterations: int = field(default=20, metadata={"help": "total training iterations"})
    seed: int = field(default=0, metadata={"help": "seed of RLlib (modules, env runners)"})
    out: str = field(default="runs/rllib", metadata={"help": "output directory"})
    num_env_runners: int = field(default=2, metadata={
        "help": "sampling actors, 1 CPU each (0: sample in the driver)"})
    num_envs_per_env_runner: int = field(default=1, metadata={"help": "envs per env runner"})
    address: str | None = field(default=None, metadata={
        "help": "existing Ray cluster: auto, HOST:PORT or ray://HOST:10001 (default: local)"})
    num_cpus: int | None = field(default=None, metadata={
        "help": "CPUs of the local Ray (default: max(cores, num_env_runners)); not with address"})
    checkpoint_every: int = field(default=10, metadata={
        "help": "checkpoint every N iterations (0: only the final one)"})
    resume: str | None = field(default=None, metadata={
        "help": "checkpoint directory to resume from (continues the counters)"})
    train_batch_size: int = field(default=4000, metadata={
        "help": "env steps per iteration (train_batch_size_per_learner)"})
    minibatch_size: int = field(default=500, metadata={"help": "PPO minibatch size"})
    num_epochs: int = field(default=5, metadata={"help": "PPO epochs per iteration"})
    rollout_fragment_length: int = field(default=0, metadata={
        "help": "steps per env runner sample call (0: RLlib's auto)"})
    learning_rate: float = field(default=3e-4, metadata={"help": "learning rate (Adam)"})
    gamma: float = field(default=0.99, metadata={"help": "discount factor"})
    net_arch: list[int] = field(default_factory=lambda: [256, 256],
                                metadata={"help": "hidden layer sizes (policy and value)"})
    progress: bool = field(default=True, metadata={"help": "print one line per iteration"})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def build_parser():
    from baselines.rl.train import dataclass_parser

    return dataclass_parser(
        RLlibArgs, "coop-env train --engine rllib",
        "PPO with Ray RLlib (new API stack) on a PettingZoo parallel env, one policy shared by "
        "all agents, locally or on a Ray cluster (--address).")


def parse_args(argv: list[str]) -> RLlibArgs:
    return RLlibArgs(**vars(build_parser().parse_args(argv)))


def validate(args: RLlibArgs) -> None:
    """Raise ValueError naming the first unusable argument."""
    for name in ("iterations", "num_envs_per_env_runner", "train_batch_size", "minibatch_size",
                 "num_epochs"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name}: must be >= 1, got {getattr(args, name)}")
    for name in ("num_env_runners", "checkpoint_every", "rollout_fragment_length"):
        if getattr(args, name) < 0:
            raise ValueError(f"{name}: must be >= 0, got {getattr(args, name)}")
    if args.minibatch_size > args.train_batch_size:
        raise ValueError(f"minibatch_size: {args.minibatch_size} exceeds train_batch_size "
                         f"{args.train_batch_size}")
    if not (math.isfinite(args.learning_rate) and args.learning_rate > 0):
        raise ValueError(f"learning_rate: must be > 0, got {args.learning_rate}")
    if not 0 < args.gamma <= 1:
        raise ValueError(f"gamma: must be in (0, 1], got {args.gamma}")
    if not args.net_arch or min(args.net_arch) < 1:
        raise ValueError(f"net_arch: need positive layer sizes, got {args.net_arch}")
    if args.num_cpus is not None and (args.address is not None or args.num_cpus < 1):
        raise ValueError("num_cpus: a positive count, and only for a local Ray (no --address)")
    if args.resume is not None and not (Path(args.resume) / _STATE_FILE).is_file():
        raise ValueError(f"resume: no checkpoint written by this command at {args.resume}")
    check_outputs(dirs={"out": args.out}, error=ValueError)


# ------------------------------------------------------------------------------------------------
# the environment (built in every env runner, on every machine of the cluster)


def env_kwargs_for(env_id: str, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments the env is built with: ``obs_dtype="float32"`` added for
    ``coop_env/`` ids (their learning dtype) unless given."""
    kw = dict(env_kwargs)
    if env_id.startswith("coop_env/"):
        kw.setdefault("obs_dtype", "float32")
    return kw


def make_parallel_env(env_id: str, env_kwargs: dict[str, Any] | None = None):
    """``pettingzoo.make("parallel", env_id, **env_kwargs)``, importing the id's namespace
    module first (``coop_env/...`` registers on import). ValueError for an unknown id."""
    import pettingzoo

    if "/" in env_id:
        try:
            importlib.import_module(env_id.split("/", 1)[0])
        except ImportError:
            pass  # pettingzoo.make names the missing id below
    from pettingzoo.env_registry.exceptions import PettingZooRegistryError

    try:
        return pettingzoo.make("parallel", env_id, **dict(env_kwargs or {}))
    except PettingZooRegistryError:
        raise ValueError(f"env: {env_id!r} is not a registered PettingZoo parallel id") from None
    except TypeError as exc:  # an unknown keyword argument
        raise ValueError(f"env_kwargs: {exc}") from None


def make_rllib_env(env_config: dict[str, Any]):
    """Ray's env creator: RLlib's ``ParallelPettingZooEnv`` around the env of ``env_config``
    (``{"env": id, "env_kwargs": {...}}``; RLlib passes an ``EnvContext``, a dict)."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(make_parallel_env(env_config["env"],
                                                   env_config.get("env_kwargs", {})))


def check_shared_policy_env(env_id: str, env_kwargs: dict[str, Any]) -> list[str]:
    """Build the env once here: the agents, with equal spaces (one shared policy)."""
    env = make_parallel_env(env_id, env_kwargs)
    try:
        agents = list(env.possible_agents)
        obs0, act0 = env.observation_space(agents[0]), env.action_space(agents[0])
        for a in agents[1:]:
            if env.observation_space(a) != obs0 or env.action_space(a) != act0:
                raise ValueError(f"env: agent {a!r} has other spaces than {agents[0]!r}; one "
                                 f"shared policy needs equal spaces")
    finally:
        env.close()
    return agents


# ------------------------------------------------------------------------------------------------
# RLlib


def build_config(args: RLlibArgs, env_kwargs: dict[str, Any]):
    """The ``PPOConfig`` (new API stack) of a run."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    def to_shared(agent_id, *_, **__):  # every agent acts with the one policy
        return POLICY

    runners: dict[str, Any] = dict(num_env_runners=args.num_env_runners,
                                   num_envs_per_env_runner=args.num_envs_per_env_runner)
    if args.rollout_fragment_length:
        runners["rollout_fragment_length"] = args.rollout_fragment_length
    return (
        PPOConfig()
        .framework("torch")
        .environment(ENV_NAME, env_config={"env": args.env, "env_kwargs": env_kwargs})
        .env_runners(**runners)
        .multi_agent(policies={POLICY}, policy_mapping_fn=to_shared)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={POLICY: RLModuleSpec()}),
            model_config=DefaultModelConfig(fcnet_hiddens=list(args.net_arch)),
        )
        .training(train_batch_size_per_learner=args.train_batch_size,
                  minibatch_size=args.minibatch_size, num_epochs=args.num_epochs,
                  lr=args.learning_rate, gamma=args.gamma)
        .debugging(seed=args.seed)
    )


def _init_ray(args: RLlibArgs) -> None:
    import ray

    if ray.is_initialized():
        return
    if args.address is not None:
        ray.init(address=args.address, include_dashboard=False)
        return
    cpus = args.num_cpus or max(os.cpu_count() or 1, args.num_env_runners)
    # "local": a new Ray of its own; a bare ray.init() would join the cluster that `ray start`
    # last started on this machine (and refuse num_cpus)
    ray.init(address="local", num_cpus=cpus, include_dashboard=False)


def _flat_numbers(d: dict, prefix: str = "") -> dict[str, float]:
    """The numeric leaves of RLlib's nested result dict, ``a/b/c`` keys."""
    out: dict[str, float] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat_numbers(v, key + "/"))
        elif isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v):
            out[key] = float(v)  # numpy scalars are numbers.Real too
    return out


def _get(d: dict, *path: str, default: float = float("nan")) -> float:
    for p in path:
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    try:
        return float(d)
    except (TypeError, ValueError):
        return default


def train(args: RLlibArgs) -> dict[str, Any]:
    """One run; returns the run facts (also in ``DIR/config.json``)."""
    validate(args)
    try:
        import ray
        from ray.tune.registry import register_env
    except ImportError:
        raise ValueError(_INSTALL_HINT) from None
    from torch.utils.tensorboard import SummaryWriter

    env_kwargs = env_kwargs_for(args.env, args.env_kwargs)
    agents = check_shared_policy_env(args.env, env_kwargs)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    start_iter, start_steps = 0, 0
    if args.resume is not None:
        state = json.loads((Path(args.resume) / _STATE_FILE).read_text())
        start_iter, start_steps = int(state["iteration"]), int(state["env_steps"])
        if start_iter >= args.iterations:
            raise ValueError(f"iterations: {args.iterations} total but the checkpoint is after "
                             f"iteration {start_iter}")

    _init_ray(args)
    register_env(ENV_NAME, make_rllib_env)
    algo = build_config(args, env_kwargs).build_algo()
    rows: list[dict[str, float]] = []
    writer = SummaryWriter(str(out / "tb"))
    facts: dict[str, Any] = {"status": "running", "agents": agents, "env_kwargs": env_kwargs,
                             "start_iteration": start_iter, "resumed_from": args.resume,
                             "cpu_count": os.cpu_count(), "load_avg_at_start": _load_avg()}
    _write_config(out, args, facts)
    try:
        if args.resume is not None:
            algo.restore_from_path(str(Path(args.resume).resolve()))
        steps = start_steps
        for it in range(start_iter + 1, args.iterations + 1):
            t0 = time.perf_counter()
            result = algo.train()
            wall = time.perf_counter() - t0
            new = int(_get(result, "env_runners", "num_env_steps_sampled", default=0.0))
            steps += new
            row = {
                "iteration": it, "env_steps": steps, "env_steps_this_iter": new,
                "wall_s": wall, "env_steps_per_s": new / wall if wall > 0 else float("nan"),
                "sample_s": _get(result, "timers", "env_runner_sampling_timer"),
                "episode_return_mean": _get(result, "env_runners", "episode_return_mean"),
                "episode_len_mean": _get(result, "env_runners", "episode_len_mean"),
            }
            rows.append(row)
            with (out / "progress.jsonl").open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            for k, v in _flat_numbers(result).items():
                writer.add_scalar(k, v, steps)
            for k in ("env_steps_per_s", "wall_s"):
                writer.add_scalar(f"coop_env/{k}", row[k], steps)
            writer.flush()
            if args.progress:
                print(f"iter {it}/{args.iterations}: {steps} env steps (+{new} in {wall:.1f} s, "
                      f"{row['env_steps_per_s']:.0f} env steps/s), return mean "
                      f"{row['episode_return_mean']:.2f}, episode length "
                      f"{row['episode_len_mean']:.0f}", flush=True)
            if args.checkpoint_every and it % args.checkpoint_every == 0:
                _save(algo, out / "checkpoints" / f"iter_{it:06d}", it, steps)
        final = _save(algo, out / "checkpoint", args.iterations, steps)
    finally:
        writer.close()
        algo.stop()
        if args.address is None:
            ray.shutdown()  # the local Ray this command started; a cluster stays up
    rates = [r["env_steps_per_s"] for r in rows]
    facts.update(
        status="done", iterations=args.iterations, env_steps=steps, checkpoint=str(final),
        load_avg_at_end=_load_avg(),
        per_iteration=rows,
        env_steps_per_s_first=rates[0] if rates else float("nan"),
        env_steps_per_s_rest=(sum(rates[1:]) / len(rates[1:])) if len(rates) > 1 else None,
    )
    _write_config(out, args, facts)
    return facts


def _load_avg() -> list[float] | None:
    """This machine's 1/5/15-minute load averages: throughput on a shared machine depends on
    them, so they are kept with the figures."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # not available on this platform
        return None


def _save(algo, path: Path, iteration: int, env_steps: int) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    algo.save_to_path(str(path))
    (path / _STATE_FILE).write_text(json.dumps({"iteration": iteration,
                                                "env_steps": env_steps}) + "\n")
    return path


def _write_config(out: Path, args: RLlibArgs, facts: dict[str, Any]) -> None:
    import ray

    payload = {"engine": "rllib", "args": args.to_dict(),
               "versions": {"ray": ray.__version__}, **facts}
    (out / "config.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(list(argv or []))
    try:
        facts = train(args)
    except ValueError as exc:
        print(f"coop-env train --engine rllib: error: {exc}", file=sys.stderr)
        return 2
    rest = facts["env_steps_per_s_rest"]
    print(f"trained PPO (RLlib, shared policy) on {args.env}: {facts['iterations']} iterations, "
          f"{facts['env_steps']} env steps; first iteration "
          f"{facts['env_steps_per_s_first']:.0f} env steps/s"
          + (f", later ones {rest:.0f} env steps/s" if rest is not None else "")
          + f" with {args.num_env_runners} env runner(s)")
    print(f"checkpoint: {facts['checkpoint']}  config: {Path(args.out) / 'config.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
