"""``coop-env tune``: automatic tuning of the kinematic control layer with Optuna.

::

    coop-env tune --trials 60 --scenes 12 --jobs 2 --storage sqlite:///out/tune/study.db \\
        --out out/tune/kcl_tuned.json

Each trial sets the parameters of the declared search space (:mod:`baselines.tune.space`) and
plays the same seeded training scenes of the hard distribution (:mod:`baselines.tune.scenes`:
randomized obstacle layouts, sluggish noisy bases, lossy delayed channels, 2 and 3 robots).

Objective (minimized), one number so that every trial is comparable and pruning works::

    J = 10 (1 - success rate) + mean(T) / 20 s + mean(F) / 5 N + 2 mean(max(0, 1 - c / 0.1 m))

with ``T`` the time to goal (the episode's length when the goal was not reached), ``F`` the
peak internal force and ``c`` the smallest clearance of any base to an obstacle in each scene.
One failed scene in ten costs 1, as much as 20 s of time or 5 N of peak force on every scene:
success first, then time and force, about equally weighted at the defaults' values (about 20 s
and 3-5 N). The clearance term (a scene that passes 5 cm from a cylinder costs 1, a touch 2) is
there because collisions are rare events: a study's dozen training scenes can see none for a
profile that collides in a third of held-out three-robot scenes (the first shipped profile did:
``baselines/pretrained/kcl_tuned.md``), while the margin it leaves is seen on every scene.

Sampler: TPE (multivariate), the default; it handles the search space's mixed continuous,
boolean and categorical parameters and works from a few dozen trials, where CMA-ES needs
continuous parameters and more trials. ``--sampler cmaes`` is there for continuous spaces.
The first trial of a new study is the defaults (the paper's parameters). Pruning: the median
rule on the running objective after each scene (from the fifth trial and the third scene on).
Storage: ``--storage sqlite:///FILE`` (resumable: running the command again adds trials; view
it with ``optuna-dashboard sqlite:///FILE``); ``--jobs N`` runs N worker processes on one study.

Output: ``--out FILE.json``, the best trial's :class:`controllers.ControllerConfig` (what
``coop-env evaluate --config``, ``coop-env compare --config`` and ``ScriptedPolicy(...,
config=load_config(FILE))`` take), and ``FILE.md`` beside it with the command, the seeds, the
objective and the trial's numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from baselines._cli import (
    ArgumentParser,
    UserError,
    check_outputs,
    check_ranges,
    one_line_errors,
    output_path,
)

__all__ = ["build_parser", "evaluate_config", "main", "objective_value", "run_study"]

#: objective weights (module docstring)
FAIL_WEIGHT, TIME_SCALE, FORCE_SCALE = 10.0, 20.0, 5.0
#: clearance term: weight and the margin [m] below which a scene's clearance costs
CLEARANCE_WEIGHT, CLEARANCE_MARGIN = 2.0, 0.1


def objective_value(episodes: Sequence[dict], dt: float) -> tuple[float, dict]:
    """``J`` of the module docstring from per-episode metrics, and its parts."""
    succ = float(np.mean([bool(e["success"]) for e in episodes]))
    times = [e["time_to_goal_s"] if e["time_to_goal_s"] is not None else e["cycles"] * dt
             for e in episodes]
    forces = [e["internal_force_max_N"] for e in episodes]
    clear = [min(e["min_clearance_m"].values()) for e in episodes]
    t, f = float(np.mean(times)), float(np.mean(forces))
    short = float(np.mean([max(0.0, 1.0 - c / CLEARANCE_MARGIN) for c in clear]))
    j = FAIL_WEIGHT * (1.0 - succ) + t / TIME_SCALE + f / FORCE_SCALE + CLEARANCE_WEIGHT * short
    return j, {"success_rate": succ, "time_s": t, "internal_force_max_N": f,
               "min_clearance_m": float(min(clear)), "clearance_shortfall": short}


def scene_list(scenes: int, seed: int, n_agents: Sequence[int]) -> list[tuple[int, int]]:
    """``(seed, n_agents)`` of the training scenes (even seeds from ``seed``)."""
    from baselines.rl.residual import train_seeds

    return [(s, int(n_agents[k % len(n_agents)]))
            for k, s in enumerate(train_seeds(scenes, start=seed))]


class SceneRunner:
    """Plays one config on hard scenes; keeps one environment per robot count."""

    def __init__(self, max_cycles: int) -> None:
        self.max_cycles = int(max_cycles)
        self._envs: dict[int, object] = {}

    def run(self, config, seed: int, n_agents: int) -> dict:
        from baselines.experiments.episode import make_env, run_episode
        from baselines.rl import residual as res
        from baselines.tune.scenes import hard_conditions
        from controllers import ScriptedPolicy

        env = self._envs.get(n_agents)
        if env is None:
            env = self._envs[n_agents] = make_env("obstacle", n_agents=n_agents,
                                                  randomize=True, max_cycles=self.max_cycles)
        cond = hard_conditions(seed)
        res.apply_conditions(env, cond)
        policy = ScriptedPolicy(env, "tpik", config=config, seed=seed,
                                channel_delay=cond["channel_delay"],
                                channel_jitter=cond["channel_jitter"],
                                channel_loss=cond["channel_loss"])
        metrics, _ = run_episode(env, policy, seed=seed)
        return metrics

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def evaluate_config(config, scenes: Sequence[tuple[int, int]], max_cycles: int,
                    report=None) -> tuple[float, dict, list[dict]]:
    """``J`` of ``config`` on ``scenes``; ``report(k, running J)`` after each scene (it may
    raise to stop, e.g. Optuna's pruning)."""
    runner = SceneRunner(max_cycles)
    episodes = []
    try:
        for k, (seed, n) in enumerate(scenes):
            episodes.append(runner.run(config, seed, n))
            if report is not None:
                report(k, objective_value(episodes, 0.01)[0])
    finally:
        runner.close()
    j, parts = objective_value(episodes, 0.01)
    return j, parts, episodes


def _make_study(args, create: bool, stream: int = 0):
    """The study; ``stream`` varies the sampler's seed per worker and per resumed run, so that
    workers on one study do not propose the same points."""
    import optuna

    seed = int(np.random.SeedSequence([args.sampler_seed, stream]).generate_state(1)[0])
    sampler = (optuna.samplers.TPESampler(multivariate=True, seed=seed)
               if args.sampler == "tpe" else optuna.samplers.CmaEsSampler(seed=seed))
    pruner = optuna.pruners.MedianPruner(n_startup_trials=4, n_warmup_steps=2)
    storage = optuna.storages.RDBStorage(args.storage,
                                         engine_kwargs={"connect_args": {"timeout": 60}})
    if create:
        return optuna.create_study(study_name=args.study_name, storage=storage,
                                   sampler=sampler, pruner=pruner, direction="minimize",
                                   load_if_exists=True)
    return optuna.load_study(study_name=args.study_name, storage=storage, sampler=sampler,
                             pruner=pruner)


def _worker(args, n_trials: int, worker: int, start: int) -> None:
    import optuna

    from baselines.tune.space import SPACES, config_from_params

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = _make_study(args, create=False, stream=1000 * start + worker)
    space = SPACES[args.space]
    scenes = scene_list(args.scenes, args.seed, args.n_agents)

    def objective(trial) -> float:
        params = {p.name: p.suggest(trial) for p in space}
        config = config_from_params(params, space)

        def report(k, value):
            trial.report(value, k)
            if trial.should_prune():
                raise optuna.TrialPruned()

        j, parts, _ = evaluate_config(config, scenes, args.max_cycles, report)
        for k, v in parts.items():
            trial.set_user_attr(k, v)
        return j

    def progress(study, trial) -> None:
        if args.no_progress:
            return
        best = study.best_trial if any(t.state.name == "COMPLETE" for t in study.trials) \
            else None
        val = "pruned" if trial.state.name == "PRUNED" else f"J = {trial.value:.3f}"
        print(f"[worker {worker}] trial {trial.number}: {val}"
              + (f"  (best: trial {best.number}, J = {best.value:.3f})" if best else ""),
              file=sys.stderr, flush=True)

    study.optimize(objective, n_trials=n_trials, callbacks=[progress],
                   timeout=args.timeout)


def _objective(args) -> dict:
    """The options that define a study's objective J (JSON values, as Optuna stores them)."""
    return {"scenes": int(args.scenes), "seed": int(args.seed),
            "n_agents": [int(n) for n in args.n_agents], "max_cycles": int(args.max_cycles),
            "space": str(args.space)}


def _flag_value(value) -> str:
    return " ".join(str(v) for v in value) if isinstance(value, list) else str(value)


def run_study(args) -> object:
    """Create or resume the study, enqueue the defaults on a new one, run the workers."""
    import optuna

    from baselines.tune.space import SPACES, default_params

    study = _make_study(args, create=True)
    start = len(study.trials)
    # a resumed study's trials were scored on its first run's scenes, episode length and
    # space: other options would rank trials of two objectives against each other, unsaid
    objective = _objective(args)
    stored = study.user_attrs.get("objective")
    if stored is None and not start:
        study.set_user_attr("objective", objective)
    elif stored is not None and stored != objective:
        changed = [f"--{k.replace('_', '-')} {_flag_value(stored[k])}" for k in sorted(stored)
                   if stored[k] != objective.get(k)]
        raise UserError(f"study {args.study_name!r} in {args.storage} was run with "
                        f"{', '.join(changed)}: its trials' J would not compare with this "
                        "run's; give those options, or another --study-name")
    if not start:
        study.enqueue_trial({k: v for k, v in default_params(SPACES[args.space]).items()})
    jobs = max(1, int(args.jobs))
    share = [args.trials // jobs + (1 if w < args.trials % jobs else 0) for w in range(jobs)]
    if jobs == 1:
        _worker(args, share[0], 0, start)
    else:
        ctx = mp.get_context("spawn")
        procs = [ctx.Process(target=_worker, args=(args, n, w, start))
                 for w, n in enumerate(share) if n > 0]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        if any(p.exitcode for p in procs):
            raise RuntimeError("a tuning worker failed (see its output above)")
    return optuna.load_study(study_name=args.study_name, storage=args.storage)


def _write_outputs(study, args, argv: Sequence[str]) -> Path:
    from baselines.tune.space import SPACES, config_from_params

    # a pruned trial keeps its last intermediate value: count the complete ones
    done = [t for t in study.trials if t.state.name == "COMPLETE"]
    if not done:
        raise ValueError("the study has no finished trial yet")
    best = study.best_trial
    space = SPACES[args.space]
    params = {p.name: best.params[p.name] for p in space if p.name in best.params}
    config = config_from_params(params, space)
    out = output_path(args.out, "coop-env tune")
    out.write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    defaults = study.trials[0]
    n_pruned = sum(t.state.name == "PRUNED" for t in study.trials)
    lines = [
        f"# {out.name}: tuned parameters of the kinematic control layer", "",
        "Produced by:", "", "```", "coop-env tune " + " ".join(argv), "```", "",
        f"- study `{args.study_name}` in `{args.storage}`, search space `{args.space}` "
        f"(`baselines/tune/space.py`), sampler {args.sampler}",
        f"- training scenes: {args.scenes} seeds 2k from k = {args.seed} "
        f"(`baselines.tune.scenes`, hard distribution), robots {list(args.n_agents)}",
        "- objective J = 10 (1 - success) + mean time / 20 s + mean peak internal force / 5 N"
        " + 2 mean(max(0, 1 - clearance / 0.1 m)) (`baselines/tune/__init__.py`)",
        f"- trials: {len(study.trials)} ({len(done)} finished, {n_pruned} pruned)", "",
        "| trial | J | success | time [s] | peak internal force [N] | smallest clearance [m] |",
        "|---|---|---|---|---|---|",
    ]
    for t, label in ((defaults, "defaults (trial 0)"), (best, f"best (trial {best.number})")):
        if t.value is None:
            continue
        a = t.user_attrs
        lines.append(f"| {label} | {t.value:.3f} | {a.get('success_rate', math.nan):.2f} | "
                     f"{a.get('time_s', math.nan):.1f} | "
                     f"{a.get('internal_force_max_N', math.nan):.2f} | "
                     f"{a.get('min_clearance_m', math.nan):.3f} |")
    lines += ["", "Best parameters:", "", "```json", json.dumps(params, indent=2), "```", ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    return out


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-env tune", description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=40, help="trials to add to the study")
    p.add_argument("--scenes", type=int, default=12, help="training scenes per trial")
    p.add_argument("--seed", type=int, default=0,
                   help="first training scene index k (seeds 2k, 2k+2, ...)")
    p.add_argument("--n-agents", type=int, nargs="+", default=[2, 3],
                   help="robot counts, alternating over the scenes")
    p.add_argument("--space", choices=("full", "small"), default="full",
                   help="search space (baselines/tune/space.py)")
    p.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe", help="Optuna sampler")
    p.add_argument("--sampler-seed", type=int, default=0, help="sampler seed")
    p.add_argument("--storage", default="sqlite:///out/tune/study.db",
                   help="Optuna storage URL (resumable)")
    p.add_argument("--study-name", default="kcl", help="study name in the storage")
    p.add_argument("--jobs", type=int, default=1, help="worker processes on the study")
    p.add_argument("--max-cycles", type=int, default=4500,
                   help="episode length limit [control cycles]")
    p.add_argument("--timeout", type=float, default=None,
                   help="stop starting trials after this many seconds")
    p.add_argument("--out", default="out/tune/kcl_tuned.json",
                   help="best parameters (JSON) and a .md beside it")
    p.add_argument("--no-progress", action="store_true", help="no line per trial")
    return p


def _storage_problem(url: str) -> str | None:
    """Why SQLAlchemy (Optuna's RDB storage) cannot use ``url``, or None; its own errors
    would otherwise end the command with a traceback from inside Optuna."""
    import sqlalchemy
    import sqlalchemy.exc

    try:
        parsed = sqlalchemy.engine.make_url(url)
        parsed.get_dialect().import_dbapi()
    except sqlalchemy.exc.NoSuchModuleError:  # (a subclass of ArgumentError)
        return f"{url!r}: unknown database dialect (e.g. sqlite:///out/tune/study.db)"
    except sqlalchemy.exc.ArgumentError:
        return f"{url!r} is not a database URL (e.g. sqlite:///out/tune/study.db)"
    except ImportError as exc:  # the dialect's driver is not installed
        return f"{url!r}: the database driver is not installed ({exc})"
    if parsed.get_backend_name() == "sqlite" and parsed.database in (None, "", ":memory:"):
        # each connection (the study's creation, every worker) would see an empty database
        return f"{url!r}: an in-memory database loses the study; use sqlite:///FILE"
    return None


@one_line_errors("coop-env tune")
def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    # said by the flag's name, not by numpy's or the scene list's message (the seeds); with
    # --timeout <= 0 no trial would ever start
    check_ranges(args, {"trials": (1, None, False), "scenes": (1, None, False),
                        "jobs": (1, None, False), "max_cycles": (1, None, False),
                        "seed": (0, None, False), "sampler_seed": (0, None, False),
                        "timeout": (0, None, True)})
    from coop_env.scene import AGENT_LETTERS

    if any(not 2 <= n <= len(AGENT_LETTERS) for n in args.n_agents):
        # said here: past the upper bound every trial would fail, each with a traceback
        print(f"coop-env tune: error: --n-agents values must be in 2..{len(AGENT_LETTERS)}, "
              f"got {args.n_agents}", file=sys.stderr)
        return 2
    check_outputs({"--out": args.out, "--storage": args.storage[len("sqlite:///"):]
                   if args.storage.startswith("sqlite:///") else None})
    try:
        import optuna  # noqa: F401
    except ImportError:
        print("coop-env tune: error: needs Optuna: pip install -e \".[tune]\"", file=sys.stderr)
        return 2
    storage_problem = _storage_problem(args.storage)
    if storage_problem is not None:
        print(f"coop-env tune: error: --storage: {storage_problem}", file=sys.stderr)
        return 2
    if args.storage.startswith("sqlite:///"):
        output_path(args.storage[len("sqlite:///"):], "coop-env tune")
    t0 = time.perf_counter()
    study = run_study(args)
    out = _write_outputs(study, args, argv)
    print(f"{len(study.trials)} trials in the study ({time.perf_counter() - t0:.0f} s this "
          f"run); best J = {study.best_value:.3f} (trial {study.best_trial.number}); wrote {out} "
          f"and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
