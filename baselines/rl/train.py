"""``coop-env train``: train a residual correction policy with stable-baselines3.

``--engine sb3`` (the default) is this module; ``--engine rllib`` trains PPO on a PettingZoo
parallel env with Ray RLlib, one policy shared by all agents, on one machine or a Ray cluster
(:mod:`baselines.rl.rllib`, options ``coop-env train --engine rllib --help``).

Read top to bottom (CleanRL style): one dataclass of arguments with defaults and help strings,
seeding, environments, model, callbacks, ``learn``, save, throughput. Any Gymnasium id with a
``Box`` action space works; the residual environments are ``coop_env/MuResidual-Obstacle-v0`` and
``coop_env/MuResidual-Teleop-v0``. A PettingZoo parallel id (``coop_env/MuCorrection-Obstacle-v0``,
each agent correcting its own weight: :mod:`baselines.rl.mu_correction`) is vectorized with
SuperSuit, every agent one slot of the vector env, so the one model is shared by all agents
(:func:`baselines.rl.sb3.make_pettingzoo_vec_env`); ``--n-envs`` then counts copies of the team
env (all in this process) and every step count (``--timesteps``, ``--eval-freq``,
``--checkpoint-freq``) counts agent-steps.

``--preset NAME`` (:data:`PRESETS`) sets every option to the configuration that produced a
committed model (``mu-residual``: ``baselines/pretrained/mu_residual_obstacle.zip``;
``mu-correction``: ``baselines/pretrained/mu_correction_obstacle.zip``); options given on the
command line override it. ``--dry-run`` writes ``DIR/config.json`` and exits.

Throughput: ``config.json`` has ``env_steps_per_s`` (the whole loop: env steps per second of
``learn``, gradient steps and evaluations included) and ``env_only_steps_per_s`` (the same
steps over the time spent inside the training env alone, measured in the same run).

Output directory ``--out DIR``::

    DIR/config.json            the full configuration (TrainArgs) + run facts (throughput, ...)
    DIR/model.zip              the final model (load with baselines.rl.sb3.load_model)
    DIR/tb/                    TensorBoard logs
    DIR/eval/                  evaluations.npz and best_model.zip of the periodic evaluation
    DIR/checkpoints/           model_<steps>_steps.zip (+ model_replay_buffer_<steps>_steps.pkl
                               for SAC, so that --resume continues with the same buffer)

``--timesteps N`` is the *total* number of environment steps of the run: resuming from a
checkpoint at step k trains N - k more, continuing the step counter.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from baselines._cli import ArgumentParser, check_outputs, json_object


@dataclass
class TrainArgs:
    """Arguments of ``coop-env train`` (each field is a ``--kebab-case`` option)."""

    env: str = field(
        default="coop_env/MuResidual-Obstacle-v0",
        metadata={"help": "Gymnasium env id (Box action space)"},
    )
    algo: str = field(default="sac", metadata={"help": "sac or ppo", "choices": ("sac", "ppo")})
    timesteps: int = field(default=200_000, metadata={"help": "total environment steps"})
    seed: int = field(default=0, metadata={"help": "seed of torch, SB3 and the training envs"})
    out: str = field(default="runs/residual", metadata={"help": "output directory"})
    n_envs: int = field(
        default=max(1, (os.cpu_count() or 1)),
        metadata={"help": "parallel training envs (SubprocVecEnv when > 1)"},
    )
    env_kwargs: dict = field(
        default_factory=dict, metadata={"help": "JSON dict of keyword arguments for gym.make"}
    )
    eval_env_kwargs: dict = field(
        default_factory=dict,
        metadata={"help": "JSON dict overriding env_kwargs for the evaluation env"},
    )
    beta: float | None = field(
        default=None,
        metadata={"help": "correction gain of mu = mu_rule exp(beta a); sets env_kwargs['beta']"},
    )
    resume: str | None = field(
        default=None, metadata={"help": "checkpoint .zip to resume from (continues the counter)"}
    )
    eval_freq: int = field(
        default=10_000, metadata={"help": "evaluate every N env steps (0: never)"}
    )
    eval_episodes: int = field(default=10, metadata={"help": "episodes per evaluation"})
    eval_seed: int | None = field(
        default=None, metadata={"help": "seed of the evaluation env (default: seed + 1000003)"}
    )
    checkpoint_freq: int = field(
        default=50_000, metadata={"help": "checkpoint every N env steps (0: never)"}
    )
    burn_in: int = field(
        default=0, metadata={"help": "SAC: gradient steps with the actor frozen (critic burn-in)"}
    )
    initial_std: float = field(
        default=0.05, metadata={"help": "initial std of the exploration noise (pre-tanh for SAC)"}
    )
    prefill_steps: int = field(
        default=0,
        metadata={"help": "SAC: vector steps of zero-correction transitions put in the buffer"},
    )
    learning_rate: float = field(default=3e-4, metadata={"help": "learning rate (Adam)"})
    gamma: float = field(default=0.99, metadata={"help": "discount factor"})
    net_arch: list[int] = field(
        default_factory=lambda: [256, 256], metadata={"help": "hidden layer sizes (actor, critic)"}
    )
    batch_size: int = field(default=256, metadata={"help": "SAC/PPO minibatch size"})
    buffer_size: int = field(default=300_000, metadata={"help": "SAC replay buffer size"})
    learning_starts: int = field(
        default=1_000,
        metadata={"help": "SAC: env steps before gradient steps (actions come from the policy)"},
    )
    train_freq: int = field(default=1, metadata={"help": "SAC: vector steps between updates"})
    gradient_steps: int = field(
        default=1,
        metadata={"help": "SAC: gradient steps per update; -1: one per env step (n_envs per "
                  "vector step, update-to-data ratio 1 whatever n_envs)"},
    )
    tau: float = field(default=0.005, metadata={"help": "SAC: target network update rate"})
    ent_coef: str = field(default="auto", metadata={"help": "SAC: entropy coefficient or 'auto'"})
    use_sde: bool = field(default=False, metadata={"help": "SAC/PPO: state-dependent exploration"})
    n_steps: int = field(default=1024, metadata={"help": "PPO: rollout steps per env"})
    n_epochs: int = field(default=10, metadata={"help": "PPO: epochs per rollout"})
    device: str = field(default="cpu", metadata={"help": "torch device"})
    torch_threads: int = field(default=1, metadata={"help": "torch.set_num_threads"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})
    verbose: int = field(default=0, metadata={"help": "SB3 verbosity"})

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainArgs:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"config: unknown keys {sorted(unknown)}")
        return cls(**data)

    @classmethod
    def from_json(cls, text: str) -> TrainArgs:
        data = json.loads(text)
        return cls.from_dict(data.get("args", data))


#: What both committed SAC runs share (their presets below state only what differs). Spelled out
#: rather than taken from TrainArgs' defaults, so that a changed default leaves the presets alone.
_SAC_PRESET_BASE: dict[str, Any] = dict(
    algo="sac", env_kwargs={}, eval_env_kwargs={"seed_split": "eval"}, beta=1.0, resume=None,
    eval_seed=None, burn_in=2000, initial_std=0.1, prefill_steps=500, learning_rate=3e-4,
    gamma=0.98, net_arch=[64, 64], train_freq=1, gradient_steps=1, tau=0.005, ent_coef="auto",
    use_sde=False, n_steps=1024, n_epochs=10, device="cpu", torch_threads=1, progress=True,
    verbose=0)


def _sac_preset(**options: Any) -> dict[str, Any]:
    """:data:`_SAC_PRESET_BASE` with ``options``; the base's lists and dicts are copied, so that
    no two presets share one."""
    return {**copy.deepcopy(_SAC_PRESET_BASE), **options}


#: Named configurations of ``--preset``: every option of the run that produced a committed model
#: (``out`` aside: where to write). ``tests/test_mu_correction.py`` compares what a preset run
#: saves with the committed ``baselines/pretrained/NAME.json``.
PRESETS: dict[str, dict[str, Any]] = {
    # baselines/pretrained/mu_residual_obstacle.zip: seed 3 of scripts/train_mu_residual_obstacle.sh
    "mu-residual": _sac_preset(
        env="coop_env/MuResidual-Obstacle-v0", timesteps=50_000, seed=3,
        out="runs/mu_residual_obstacle/sac_s3", n_envs=2, eval_freq=10_000, eval_episodes=4,
        checkpoint_freq=10_000, batch_size=128, buffer_size=100_000, learning_starts=1000),
    # baselines/pretrained/mu_correction_obstacle.zip: scripts/train_mu_correction_obstacle.sh
    "mu-correction": _sac_preset(
        env="coop_env/MuCorrection-Obstacle-v0", timesteps=125_000, seed=0,
        out="runs/mu_correction_obstacle/sac_s0", n_envs=1, eval_freq=25_000, eval_episodes=8,
        checkpoint_freq=50_000, batch_size=256, buffer_size=200_000, learning_starts=2000),
}


# ------------------------------------------------------------------------------------------------
# argument parsing from the dataclass


ENGINES = ("sb3", "rllib")


def dataclass_parser(cls: type, prog: str, description: str) -> argparse.ArgumentParser:
    """An argparse parser with one ``--kebab-case`` option per field of the dataclass ``cls``
    (help and choices from the field metadata; bool: ``--x/--no-x``; dict: JSON; list: ints)."""
    # baselines._cli's parser: a bad value is one line naming the option, as in every other
    # coop-env command, not the whole usage block
    parser = ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        kw: dict[str, Any] = {"default": default, "help": f.metadata.get("help", "")}
        kw["dest"] = f.name
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        tp = hints[f.name]
        origin = get_origin(tp)
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif tp is dict:
            kw["type"] = json_object
        elif origin is list:
            kw.update(type=int, nargs="+")
        elif origin is not None and type(None) in get_args(tp):  # X | None
            kw["type"] = next(a for a in get_args(tp) if a is not type(None))
        else:
            kw["type"] = tp
        parser.add_argument(flag, **kw)
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = dataclass_parser(
        TrainArgs, "coop-env train",
        "Train a residual correction policy (SAC or PPO, stable-baselines3). With --engine "
        "rllib: PPO on a PettingZoo env with Ray RLlib (coop-env train --engine rllib --help).")
    parser.add_argument("--engine", choices=ENGINES, default="sb3",
                        help="sb3: this command; rllib: baselines.rl.rllib (its own options)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="every option as for a committed model (PRESETS); options given "
                             "here override it")
    parser.add_argument("--dry-run", action="store_true",
                        help="write DIR/config.json with the resolved options and exit")
    return parser


def _split_engine(argv: list[str]) -> tuple[str, list[str]]:
    """``--engine X`` / ``--engine=X`` out of ``argv`` (the engines parse different options)."""
    pre = ArgumentParser(prog="coop-env train", add_help=False, allow_abbrev=False)
    pre.add_argument("--engine", choices=ENGINES, default="sb3")
    known, _ = pre.parse_known_args(argv)
    rest, skip = [], False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a == "--engine" and i + 1 < len(argv):
            skip = True
            continue
        if a.startswith("--engine="):
            continue
        rest.append(a)
    return known.engine, rest


def parse_command(argv: list[str]) -> tuple[TrainArgs, str | None, bool]:
    """``(args, preset, dry_run)``: the preset's values, then the options of ``argv``."""
    pre = ArgumentParser(prog="coop-env train", add_help=False, allow_abbrev=False)
    pre.add_argument("--preset", choices=sorted(PRESETS), default=None)
    preset = pre.parse_known_args(argv)[0].preset
    parser = build_parser()
    if preset is not None:
        parser.set_defaults(**{k: (list(v) if isinstance(v, list) else
                                   dict(v) if isinstance(v, dict) else v)
                               for k, v in PRESETS[preset].items()})
    ns = vars(parser.parse_args(argv))
    ns.pop("engine")
    ns.pop("preset")
    dry_run = ns.pop("dry_run")
    return TrainArgs(**ns), preset, dry_run


def parse_args(argv: list[str]) -> TrainArgs:
    return parse_command(argv)[0]


def preset_args(name: str, **overrides: Any) -> TrainArgs:
    """The TrainArgs of preset ``name`` (:data:`PRESETS`), with ``overrides``."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {sorted(PRESETS)}, got {name!r}")
    return TrainArgs.from_dict({**PRESETS[name], **overrides})


def validate(args: TrainArgs) -> None:
    """Raise ValueError naming the first unusable argument."""
    positive = ("timesteps", "n_envs", "eval_episodes", "batch_size", "buffer_size", "train_freq",
                "n_steps", "n_epochs", "torch_threads")
    for name in positive:
        if getattr(args, name) < 1:
            raise ValueError(f"{name}: must be >= 1, got {getattr(args, name)}")
    for name in ("eval_freq", "checkpoint_freq", "burn_in", "prefill_steps", "learning_starts"):
        if getattr(args, name) < 0:
            raise ValueError(f"{name}: must be >= 0, got {getattr(args, name)}")
    # SB3 seeds numpy's legacy generator: 0 .. 2**32 - 1 (its own message names no option)
    for name in ("seed", "eval_seed"):
        v = getattr(args, name)
        if v is not None and not 0 <= v < 2**32:
            raise ValueError(f"{name}: must be in 0 .. 2**32 - 1, got {v}")
    if args.gradient_steps < 1 and args.gradient_steps != -1:
        raise ValueError(f"gradient_steps: must be >= 1 or -1, got {args.gradient_steps}")
    if not args.initial_std > 0:
        raise ValueError(f"initial_std: must be > 0, got {args.initial_std}")
    # SB3 takes these as they come: a negative learning rate or gamma > 1 trains, silently,
    # towards nothing useful; a zero-width layer fails deep inside torch
    if not (math.isfinite(args.learning_rate) and args.learning_rate > 0):
        raise ValueError(f"learning_rate: must be finite and > 0, got {args.learning_rate}")
    for name in ("gamma", "tau"):
        if not 0 < getattr(args, name) <= 1:
            raise ValueError(f"{name}: must be in (0, 1], got {getattr(args, name)}")
    if any(width < 1 for width in args.net_arch):
        raise ValueError(f"net_arch: layer sizes must be >= 1, got {args.net_arch}")
    if args.algo == "ppo" and (args.burn_in or args.prefill_steps):
        raise ValueError("burn_in/prefill_steps: SAC only (PPO has no replay buffer)")
    if args.beta is not None:
        from baselines.rl.residual import check_beta

        check_beta(args.beta)
    if args.resume is not None and not Path(args.resume).exists():
        raise ValueError(f"resume: no checkpoint at {args.resume}")
    check_outputs(dirs={"out": args.out}, error=ValueError)


# ------------------------------------------------------------------------------------------------
# training


def _replay_buffer_of(checkpoint: Path) -> Path | None:
    """The replay buffer CheckpointCallback saved beside ``checkpoint`` (same step count)."""
    m = re.fullmatch(r"(?P<prefix>.*)_(?P<steps>\d+)_steps\.zip", checkpoint.name)
    if m is not None:
        p = checkpoint.with_name(f"{m['prefix']}_replay_buffer_{m['steps']}_steps.pkl")
        if p.exists():
            return p
    p = checkpoint.with_name("replay_buffer.pkl")
    return p if p.exists() else None


def _model_kwargs(args: TrainArgs) -> dict[str, Any]:
    policy_kwargs = {"net_arch": list(args.net_arch)}
    common = dict(
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        use_sde=args.use_sde,
        initial_std=args.initial_std,
        seed=args.seed,
        device=args.device,
        verbose=args.verbose,
        policy_kwargs=policy_kwargs,
    )
    if args.algo == "sac":
        ent = args.ent_coef if args.ent_coef.startswith("auto") else float(args.ent_coef)
        return dict(
            common,
            buffer_size=args.buffer_size,
            batch_size=args.batch_size,
            learning_starts=args.learning_starts,
            train_freq=args.train_freq,
            gradient_steps=args.gradient_steps,
            tau=args.tau,
            ent_coef=ent,
            burn_in_steps=args.burn_in,
        )
    return dict(common, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs)


def train(args: TrainArgs, *, preset: str | None = None, dry_run: bool = False
          ) -> dict[str, Any]:
    """Run one training; return the run facts (also written to ``DIR/config.json``).
    ``dry_run``: only write ``DIR/config.json`` (status ``dry-run``)."""
    validate(args)
    if dry_run:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        facts = {"status": "dry-run", "preset": preset}
        _write_config(out, args, facts)
        return facts
    import torch as th
    from stable_baselines3.common.callbacks import (
        CallbackList,
        CheckpointCallback,
        EvalCallback,
    )
    from stable_baselines3.common.utils import set_random_seed

    from baselines.rl.sb3 import ALGORITHMS, TimedVecEnv, TqdmCallback, check_env, make_vec_env

    try:
        th.device(args.device)
    except RuntimeError as exc:  # torch's message lists the device types
        raise ValueError(f"device: {exc}") from None
    env_kwargs = dict(args.env_kwargs)
    if args.beta is not None:
        env_kwargs["beta"] = args.beta
    eval_kwargs = {**env_kwargs, **args.eval_env_kwargs}
    eval_seed = args.seed + 1_000_003 if args.eval_seed is None else args.eval_seed
    check_env(args.env, env_kwargs)  # before the run folder: a typo leaves nothing behind
    if args.eval_freq > 0 and eval_kwargs != env_kwargs:
        check_env(args.env, eval_kwargs, what="eval_env_kwargs")
    th.set_num_threads(args.torch_threads)
    set_random_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    venv = TimedVecEnv(make_vec_env(args.env, args.n_envs, seed=args.seed,
                                    env_kwargs=env_kwargs))
    slots = venv.num_envs  # env steps per vector step: n_envs, times the agents for PettingZoo
    eval_env = None
    cls = ALGORITHMS[args.algo]
    try:
        if args.resume:
            resume = Path(args.resume)
            model = cls.load(resume, env=venv, device=args.device)
            buffer = _replay_buffer_of(resume) if args.algo == "sac" else None
            if buffer is not None:
                model.load_replay_buffer(buffer)
        else:
            model = cls("MlpPolicy", venv, **_model_kwargs(args))
        model.set_logger(_logger(out / "tb", args.verbose))
        start_steps = int(model.num_timesteps)
        remaining = args.timesteps - start_steps
        if remaining <= 0:
            raise ValueError(
                f"timesteps: {args.timesteps} total but the checkpoint is at {start_steps} steps"
            )
        prefilled = 0
        if args.algo == "sac" and not args.resume:
            prefilled = model.prefill_zero_correction(args.prefill_steps)

        callbacks = []
        if args.progress:
            callbacks.append(TqdmCallback())
        if args.eval_freq > 0:
            eval_env = TimedVecEnv(make_vec_env(args.env, 1, seed=eval_seed,
                                                env_kwargs=eval_kwargs))
            callbacks.append(
                EvalCallback(
                    eval_env,
                    n_eval_episodes=args.eval_episodes,
                    # EvalCallback counts vector steps: one vector step is `slots` env steps.
                    eval_freq=max(args.eval_freq // slots, 1),
                    log_path=str(out / "eval"),
                    best_model_save_path=str(out / "eval"),
                    deterministic=True,
                    verbose=args.verbose,
                )
            )
        if args.checkpoint_freq > 0:
            callbacks.append(
                CheckpointCallback(
                    save_freq=max(args.checkpoint_freq // slots, 1),
                    save_path=str(out / "checkpoints"),
                    name_prefix="model",
                    save_replay_buffer=args.algo == "sac",
                )
            )

        _write_config(out, args, {"status": "running", "eval_seed": eval_seed,
                                  "preset": preset})
        t0 = time.perf_counter()
        env_t0, env_steps0 = venv.env_time, venv.env_steps
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            reset_num_timesteps=False,
            tb_log_name="run",
        )
        wall = time.perf_counter() - t0
        steps = int(model.num_timesteps) - start_steps
        env_time = venv.env_time - env_t0
        env_steps = venv.env_steps - env_steps0
        model.save(out / "model.zip")
    finally:
        venv.close()
        if eval_env is not None:
            eval_env.close()

    facts = {
        "status": "done",
        "eval_seed": eval_seed,
        "start_timesteps": start_steps,
        "num_timesteps": int(model.num_timesteps),
        "prefilled_transitions": prefilled,
        "wall_s": wall,
        "env_steps_per_s": steps / wall if wall > 0 else float("nan"),
        "env_only_steps_per_s": env_steps / env_time if env_time > 0 else float("nan"),
        "env_time_fraction": env_time / wall if wall > 0 else float("nan"),
        "n_envs": args.n_envs,
        "vector_slots": slots,
        "resumed_from": args.resume,
        "preset": preset,
    }
    _write_config(out, args, facts)
    return facts


def _logger(folder: Path, verbose: int):
    from stable_baselines3.common.logger import configure

    formats = ["tensorboard"] + (["stdout"] if verbose else [])
    return configure(str(folder), formats)


def _write_config(out: Path, args: TrainArgs, facts: dict[str, Any]) -> None:
    import stable_baselines3
    import torch

    payload = {
        "args": dataclasses.asdict(args),
        "algo": args.algo,
        "env": args.env,
        "versions": {"stable_baselines3": stable_baselines3.__version__,
                     "torch": torch.__version__},
        **facts,
    }
    (out / "config.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")


def load_config(path: str | Path) -> TrainArgs:
    """The TrainArgs saved in ``DIR/config.json`` (``path`` is the file or the directory)."""
    path = Path(path)
    if path.is_dir():
        path = path / "config.json"
    return TrainArgs.from_json(path.read_text())


def main(argv: list[str] | None = None) -> int:
    engine, rest = _split_engine(list(argv or []))
    if engine == "rllib":
        from baselines.rl.rllib import main as rllib_main

        return rllib_main(rest)
    args, preset, dry_run = parse_command(rest)
    try:
        facts = train(args, preset=preset, dry_run=dry_run)
    except ValueError as exc:
        print(f"coop-env train: error: {exc}", file=sys.stderr)
        return 2
    if dry_run:
        print(f"dry run{f' (preset {preset})' if preset else ''}: wrote "
              f"{Path(args.out) / 'config.json'}")
        return 0
    print(
        f"trained {args.algo} on {args.env}: {facts['num_timesteps']} steps "
        f"(+{facts['num_timesteps'] - facts['start_timesteps']} this run) in "
        f"{facts['wall_s']:.1f} s"
    )
    print(
        f"throughput: {facts['env_steps_per_s']:.1f} env steps/s with n_envs={args.n_envs} "
        f"({facts['vector_slots']} vector slots; learner wall clock, including gradient steps "
        f"and evaluation); the env "
        f"alone: {facts['env_only_steps_per_s']:.1f} env steps/s "
        f"({100 * facts['env_time_fraction']:.0f} % of the wall clock)"
    )
    print(f"model: {Path(args.out) / 'model.zip'}  config: {Path(args.out) / 'config.json'}")
    return 0
