"""``coop-env compare``: paired per-episode comparison of policies on the same held-out seeds.

Every policy plays the same held-out scenarios (:func:`baselines.rl.residual.heldout_seeds`: odd
scenario seeds ``2 k + 1``, ``k = --seed .. --seed + --episodes - 1``, never used in training), with
the same per-episode robot imperfections (:func:`baselines.rl.residual.episode_conditions`,
``--imperfect``, the default, as in the training env), so episode ``i`` of every policy is the same
scenario and the statistics are paired (:mod:`baselines.experiments.stats`): the mean difference to
the baseline with a 95 % paired bootstrap confidence interval, the interquartile mean (IQM) and the
probability of improvement (Agarwal et al. 2021).

``--hard``: the per-seed conditions of ``coop-env tune``'s hard distribution instead
(:func:`baselines.tune.scenes.hard_conditions`: the sluggish noisy base and a lossy delayed
channel for every policy).

Policies (``--policies``, comma separated; the first is the baseline unless ``--baseline``):
any spec of ``baselines.experiments.evaluate.make_policy`` (``tpik``, ``equal``, ``residual:PATH``,
``residual:zero``, ...), ``tpik@FILE`` (the rule with the controller parameters of FILE),
``tuned`` (the rule with the shipped tuned parameters, ``baselines/pretrained/kcl_tuned.json``)
and ``tuned-mu0``: the paper's rule (eq. 19) with the ``mu0`` that a grid
search on *training* scenarios picked (``--tune-grid``, default 0.003 0.01 0.03 0.1 0.3 1.0:
steps of about x3 around the controller's default ``mu0`` = 0.01; over ``--tune-episodes``
even training seeds ``2 k`` with their imperfections; criterion: highest success rate, then
lowest mean internal force, then lowest mean time to goal; ties go to the value closest to
the default in log scale). The search result is cached in
``DIR/tuned_mu0.json`` together with its settings and reused when they match.

Outputs in ``--out DIR``: ``table.md`` (the markdown table), ``episodes.json`` (every policy's
per-episode metrics with the seeds and conditions), ``summary.json``, ``paired_<metric>.png``
(per-episode paired differences to the baseline) and ``box_<metric>.png`` (per-policy box plots).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines._cli import (
    ArgumentParser,
    UserError,
    check_outputs,
    check_ranges,
    json_object,
    one_line_errors,
    output_path,
)
from baselines.experiments import stats
from baselines.experiments._options import add_config_option, load_controller_config
from baselines.experiments.episode import config_file
from baselines.rl import residual as res

DEFAULT_GRID = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
#: Metrics the table shows first when the evaluation provides them (others follow).
PREFERRED_METRICS = ("success", "time_to_goal", "mean_internal_force", "max_internal_force",
                     "grasp_force_rms", "max_grasp_force", "min_clearance",
                     "min_manipulability", "collision", "grasp_broken", "tracking_error")
_FORCE_KEYS = ("mean_internal_force", "internal_force", "max_internal_force")

Runner = Callable[[Any, Any, int], Mapping[str, Any]]


# ------------------------------------------------------------------------------------------------
# episodes


def episode_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """The comparison's per-episode metrics from ``run_episode``'s (names of
    :data:`baselines.experiments.stats.DEFAULT_DIRECTIONS` where one exists):

    ``success``, ``collision``, ``grasp_broken`` (flags); ``time_to_goal`` [s] (NaN when the
    goal was not reached: compared on the episodes where both policies reached it);
    ``mean_internal_force``, ``max_internal_force`` [N] (the internal force of
    ``coop_env.metrics``, mean and largest over agents and cycles); ``grasp_force_rms``,
    ``max_grasp_force`` [N] (the whole grasp forces); ``min_clearance`` [m] and
    ``min_manipulability`` (worst agent); ``tool_velocity_mismatch_max`` (kept, not compared).
    """
    ttg = metrics.get("time_to_goal_s")
    return {
        "success": bool(metrics["success"]),
        "collision": bool(metrics["collision"]),
        "grasp_broken": bool(metrics["grasp_broken"]),
        "time_to_goal": float(ttg) if ttg is not None else float("nan"),
        "mean_internal_force": float(metrics["internal_force_mean_N"]),
        "max_internal_force": float(metrics["internal_force_max_N"]),
        "grasp_force_rms": float(metrics["grasp_force_rms_N"]),
        "max_grasp_force": float(metrics["grasp_force_max_N"]),
        "min_clearance": float(min(metrics["min_clearance_m"].values())),
        "min_manipulability": float(min(metrics["min_manipulability"].values())),
        "tool_velocity_mismatch_max": float(metrics["tool_velocity_mismatch_max"]),
        "end_reason": metrics.get("end_reason"),
    }


#: Directions of the metrics :func:`episode_metrics` adds to ``stats.DEFAULT_DIRECTIONS``.
#: (``tool_velocity_mismatch_max`` is kept in episodes.json but not compared: it is the
#: kinematic constraint of eq. 7, zero to round-off for every cooperative policy.)
DIRECTIONS: dict[str, str] = {"grasp_broken": "lower", "grasp_force_rms": "lower",
                              "max_grasp_force": "lower"}


def _default_runner(env, policy, seed: int) -> Mapping[str, Any]:
    from baselines.experiments.episode import run_episode

    metrics, _ = run_episode(env, policy, seed=seed)
    return episode_metrics(metrics)


def _default_factory(spec: str, env, **kw):
    from baselines.experiments.episode import make_policy

    return make_policy(spec, env, **kw)


def _scalar(value) -> float | bool | None:
    """A per-episode metric value as bool/float, or None when it is not a scalar."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | float | np.integer | np.floating):
        return float(value)
    return None


def run_policies(
    make_env: Callable[[], Any],
    specs: Sequence[str],
    seeds: Sequence[int],
    *,
    imperfections=res.DEFAULT_IMPERFECTIONS,
    policy_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
    runner: Runner = _default_runner,
    factory: Callable[..., Any] = _default_factory,
    progress: bool = False,
    conditions: Callable[[int], Mapping[str, float]] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """Every policy on every seed (same env, same conditions per seed); per-episode metrics.

    ``factory(spec, env, **policy_kwargs[spec])`` builds each policy once; ``runner(env,
    policy, seed)`` plays one episode and returns its metrics (default:
    ``baselines.experiments.evaluate.run_episode``). ``conditions(seed)`` replaces the base
    imperfections by other per-seed conditions (``--hard``:
    :func:`baselines.tune.scenes.hard_conditions`, whose channel draws go to every policy's
    channel)."""
    env = make_env()
    policies = {s: factory(s, env, **dict((policy_kwargs or {}).get(s, {}))) for s in specs}
    out: dict[str, list[dict[str, Any]]] = {s: [] for s in specs}
    try:
        for k, seed in enumerate(seeds):
            cond = conditions(seed) if conditions is not None else \
                res.episode_conditions(seed, imperfections)
            for spec, pol in policies.items():
                res.apply_conditions(env, cond)
                channel = getattr(pol, "channel", None)
                if channel is not None and "channel_loss" in cond:
                    channel.configure(loss=cond["channel_loss"], delay=cond["channel_delay"],
                                      jitter=cond["channel_jitter"])
                m = dict(runner(env, pol, int(seed)))
                m["seed"], m["conditions"] = int(seed), cond
                out[spec].append(m)
            if progress:
                print(f"  episode {k + 1}/{len(seeds)} (seed {seed}) done", file=sys.stderr)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    return out


def per_metric(episodes: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Columns of the scalar metrics (bool arrays for flags, float arrays with NaN allowed)."""
    keys = [k for k in episodes[0] if k not in ("seed", "conditions")
            and _scalar(episodes[0][k]) is not None]
    cols: dict[str, np.ndarray] = {}
    for k in keys:
        vals = [_scalar(e.get(k)) for e in episodes]
        if any(v is None for v in vals):
            continue
        if all(isinstance(v, bool) for v in vals):
            cols[k] = np.array(vals, dtype=bool)
        else:
            cols[k] = np.array([float(v) for v in vals])
    return cols


# ------------------------------------------------------------------------------------------------
# tuned-mu0


def _mean_finite(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.inf


def tuning_score(cols: Mapping[str, np.ndarray]) -> tuple[float, float, float]:
    """Sort key of the grid search (smaller is better): -success rate, mean internal force,
    mean time to goal (over the episodes that have one)."""
    if "success" not in cols:
        raise ValueError("tuned-mu0: the evaluation reports no 'success' metric")
    force_key = next((k for k in _FORCE_KEYS if k in cols), None)
    force = _mean_finite(cols[force_key]) if force_key else 0.0
    ttg = _mean_finite(cols["time_to_goal"]) if "time_to_goal" in cols else 0.0
    return (-float(np.mean(cols["success"])), force, ttg)


def tune_mu0(
    make_env: Callable[[], Any],
    grid: Sequence[float],
    seeds: Sequence[int],
    *,
    imperfections=res.DEFAULT_IMPERFECTIONS,
    runner: Runner = _default_runner,
    factory: Callable[..., Any] = _default_factory,
    cache: Path | None = None,
    settings: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Grid search of eq. 19's mu0 on training seeds; returns ``{"mu0": best, ...}``.

    With ``cache``, a previous result with identical ``settings`` (grid, seeds, scenario ...) is
    returned without running anything.
    """
    grid = [float(g) for g in grid]
    if not grid or not all(math.isfinite(g) and g > 0 for g in grid):
        raise ValueError(f"tune grid: need positive finite mu0 values, got {grid}")
    if any(s % 2 for s in seeds):
        raise ValueError("tune seeds: the grid search must use (even) training seeds")
    key = {"grid": grid, "seeds": [int(s) for s in seeds], **dict(settings or {})}
    if cache is not None and cache.exists():
        old = json.loads(cache.read_text())
        if old.get("settings") == key:
            return old
    specs = [f"tpik mu0={g!r}" for g in grid]
    extra = dict(policy_kwargs or {})
    eps = run_policies(make_env, specs, seeds, imperfections=imperfections, runner=runner,
                       factory=lambda spec, env, **kw: factory("tpik", env, **kw),
                       policy_kwargs={s: {**extra, "mu0": g} for s, g in
                                      zip(specs, grid, strict=True)})
    scores = {g: tuning_score(per_metric(eps[s])) for s, g in zip(specs, grid, strict=True)}
    from controllers.cooperation import DEFAULT_CONFIG

    default = DEFAULT_CONFIG.mu0
    best = min(grid, key=lambda g: (scores[g], abs(math.log(g / default))))
    result = {"mu0": best, "settings": key,
              "criterion": "max success rate, then min mean internal force, then min mean "
                           "time to goal (ties: closest to the default mu0 in log scale)",
              "scores": {repr(g): list(scores[g]) for g in grid}}
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(result, indent=2) + "\n")
    return result


# ------------------------------------------------------------------------------------------------
# statistics, table, plots


def ordered_metrics(cols: Mapping[str, np.ndarray],
                    directions: Mapping[str, str] | None = None) -> list[str]:
    """The metrics with a known direction, preferred ones first."""
    known = {**stats.DEFAULT_DIRECTIONS, **DIRECTIONS, **dict(directions or {})}
    names = [m for m in PREFERRED_METRICS if m in cols and m in known]
    names += sorted(m for m in cols if m in known and m not in names)
    return names


def comparison(
    results: Mapping[str, Mapping[str, np.ndarray]],
    baseline: str,
    *,
    directions: Mapping[str, str] | None = None,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[str, dict[str, Any]]:
    """The markdown table (``stats.compare_table``) and a JSON summary of the same numbers."""
    directions = {**DIRECTIONS, **dict(directions or {})}
    metrics, skipped = [], []
    for m in ordered_metrics(results[baseline], directions):
        y = np.isfinite(np.asarray(results[baseline][m], dtype=np.float64))
        if all((np.isfinite(np.asarray(c[m], dtype=np.float64)) & y).any()
               for p, c in results.items() if p != baseline):
            metrics.append(m)
        else:  # e.g. time_to_goal when no episode of a policy reached the goal
            skipped.append(m)
    if not metrics:
        raise ValueError("results: no metric with a known direction to compare")
    table = stats.compare_table(results, baseline, directions=directions, metrics=metrics,
                                drop_nonfinite_pairs=True, n_resamples=n_resamples, seed=seed)
    summary: dict[str, Any] = {"baseline": baseline, "metrics": {},
                               "skipped_metrics (no finite pair)": skipped}
    opts = dict(n_resamples=n_resamples, seed=seed)
    known = {**stats.DEFAULT_DIRECTIONS, **directions}
    for m in metrics:
        higher = known[m] == "higher"
        entry: dict[str, Any] = {"better": known[m]}
        for pol, cols in results.items():
            x = np.asarray(cols[m], dtype=np.float64)
            entry.setdefault("mean", {})[pol] = _mean_finite(x)
            if pol == baseline:
                continue
            y = np.asarray(results[baseline][m], dtype=np.float64)
            keep = np.isfinite(x) & np.isfinite(y)
            if not keep.any():
                continue
            d = stats.mean_difference(x[keep], y[keep], **opts)
            p = stats.probability_of_improvement(x[keep], y[keep], higher_is_better=higher,
                                                 **opts)
            entry.setdefault("difference", {})[pol] = {
                "mean": d.value, "ci": [d.ci_low, d.ci_high], "n": d.n,
                "excludes_zero": d.excludes(0.0),
                "p_improvement": p.value, "p_improvement_ci": [p.ci_low, p.ci_high]}
        summary["metrics"][m] = entry
    return table, summary


#: axis label of each compared metric (the unit in brackets)
UNITS = {"success": "success (1) / failure (0)", "collision": "collision (1) / none (0)",
         "grasp_broken": "broken grasp (1) / none (0)", "time_to_goal": "time to goal [s]",
         "mean_internal_force": "mean internal force [N]",
         "max_internal_force": "peak internal force [N]", "grasp_force_rms": "rms grasp force [N]",
         "max_grasp_force": "peak grasp force [N]", "min_clearance": "smallest clearance [m]",
         "min_manipulability": "smallest manipulability [-]",
         "tracking_error": "tracking error [m/s]"}


def _wrap(label: str, width: int = 14) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(label, width)) or label


def plot_comparison(results: Mapping[str, Mapping[str, np.ndarray]], baseline: str,
                    metrics: Sequence[str], out: Path) -> list[Path]:
    """``paired_<metric>.png``: per-episode differences to the baseline (box + points);
    ``box_<metric>.png``: every policy's per-episode values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    others = [p for p in results if p != baseline]
    for m in metrics:
        fig, ax = plt.subplots(figsize=(2.6 + 1.4 * max(len(others), 1), 3.8))
        diffs, labels = [], []
        for p in others:
            x = np.asarray(results[p][m], np.float64) - np.asarray(results[baseline][m],
                                                                    np.float64)
            diffs.append(x[np.isfinite(x)])
            labels.append(p)
        if diffs and any(d.size for d in diffs):
            ax.boxplot([d if d.size else [np.nan] for d in diffs], showmeans=True)
            ax.set_xticks(range(1, len(labels) + 1), [_wrap(x) for x in labels], fontsize=8)
            g = np.random.default_rng(0)
            for k, d in enumerate(diffs, start=1):
                ax.plot(k + 0.08 * g.standard_normal(d.size), d, ".", alpha=0.5, ms=4)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylabel(f"difference in {UNITS.get(m, m)}", fontsize=8)
        ax.set_title(_wrap(f"{m}: paired difference to {baseline}", 40), fontsize=9)
        fig.tight_layout()
        path = out / f"paired_{m}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

        fig, ax = plt.subplots(figsize=(2.6 + 1.4 * len(results), 3.8))
        vals = [np.asarray(results[p][m], np.float64) for p in results]
        vals = [v[np.isfinite(v)] for v in vals]
        ax.boxplot([v if v.size else [np.nan] for v in vals], showmeans=True)
        ax.set_xticks(range(1, len(results) + 1), [_wrap(x) for x in results], fontsize=8)
        ax.set_ylabel(UNITS.get(m, m), fontsize=8)
        ax.set_title(m, fontsize=9)
        fig.tight_layout()
        path = out / f"box_{m}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# ------------------------------------------------------------------------------------------------
# command line


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-env compare", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="obstacle", choices=("obstacle", "teleop"),
                   help="the scenario (default: obstacle)")
    p.add_argument("--randomize", action=argparse.BooleanOptionalAction, default=True,
                   help="scene randomization of CoopTransportEnv (default: on)")
    p.add_argument("--imperfect", action=argparse.BooleanOptionalAction, default=True,
                   help="per-episode sloppy base (baselines.rl.residual.DEFAULT_IMPERFECTIONS; "
                        "default: on)")
    p.add_argument("--episodes", type=int, default=50, help="held-out episodes")
    p.add_argument("--seed", type=int, default=0,
                   help="first held-out index k (scenario seeds 2k+1)")
    p.add_argument("--policies", default="tpik,tuned-mu0",
                   help="comma-separated policy specs (first = baseline)")
    p.add_argument("--names", default=None,
                   help="comma-separated display names for the table and plots, one per "
                        "policy (default: the specs themselves)")
    p.add_argument("--baseline", default=None, help="baseline policy (default: the first)")
    p.add_argument("--out", default="out/compare", help="output directory")
    p.add_argument("--tune-grid", type=float, nargs="+", default=list(DEFAULT_GRID),
                   help="mu0 values of the tuned-mu0 grid search")
    p.add_argument("--tune-episodes", type=int, default=10,
                   help="training episodes (seeds 0, 2, 4, ...) per grid value")
    p.add_argument("--max-cycles", type=int, default=None,
                   help="episode length limit (default: the learning env's, "
                        "baselines.rl.residual.DEFAULT_MAX_CYCLES)")
    p.add_argument("--n-agents", type=int, default=2, help="robots (>= 2)")
    p.add_argument("--channel-loss", type=float, default=0.0,
                   help="datagram loss probability in [0, 1] of every policy's channel")
    p.add_argument("--hard", action="store_true",
                   help="the hard distribution of coop-env tune: per held-out seed a sluggish "
                        "noisy base and a lossy delayed channel (baselines.tune.scenes)")
    add_config_option(p, "controller parameters of every policy: a JSON file (controllers."
                         "cooperation.load_config) or a profile name (tuned, smooth, "
                         "shared_damping)")
    p.add_argument("--env-kwargs", type=json_object, default={},
                   help="JSON dict of further CoopTransportEnv keyword arguments")
    p.add_argument("--n-resamples", type=int, default=10_000, help="bootstrap resamples")
    p.add_argument("--plots", action=argparse.BooleanOptionalAction, default=True,
                   help="paired-difference and box plots (default: on)")
    return p


#: ranges of the numeric flags (baselines._cli.check_ranges)
RANGES = {"episodes": (1, None, False), "tune_episodes": (1, None, False),
          "n_agents": (2, None, False), "channel_loss": (0.0, 1.0, False),
          "max_cycles": (1, None, False), "n_resamples": (100, None, False),
          "tune_grid": (0.0, None, True), "seed": (0, None, False)}


def _check_specs(specs: Sequence[str], n_agents: int) -> None:
    """ValueError naming the first policy spec that cannot be built (before any work)."""
    from controllers.cooperation.policies import parse_policy

    agents = [f"youbot_{chr(ord('a') + i)}" for i in range(n_agents)]
    for spec in specs:
        if spec in ("tuned-mu0", "tuned") or spec.startswith(("tpik@", "mu-learned:")):
            continue
        if spec.startswith("residual:"):
            path = spec[len("residual:"):]
            if path != "zero" and not (Path(path).is_file() or Path(path + ".zip").is_file()):
                raise ValueError(f"{spec}: no model at {path}")
            continue
        parse_policy(spec, agents)


#: CoopTransportEnv keywords that compare's own flags set (refused in --env-kwargs)
_FLAGGED_ENV_KWARGS = {"n_agents": "--n-agents", "randomize": "--randomize/--no-randomize",
                       "max_cycles": "--max-cycles", "scenario": "--scenario"}


@one_line_errors("coop-env compare")
def main(argv: list[str] | None = None, *, runner: Runner = _default_runner,
         factory: Callable[..., Any] = _default_factory) -> int:
    args = build_parser().parse_args(argv)
    specs = [s.strip() for s in args.policies.split(",") if s.strip()]
    try:
        check_ranges(args, RANGES)
        if len(specs) < 2 or len(set(specs)) != len(specs):
            raise ValueError(f"policies: need at least two distinct policies, got {specs}")
        baseline = args.baseline or specs[0]
        if baseline not in specs:
            raise ValueError(f"baseline: {baseline!r} is not one of {specs}")
        names = specs if args.names is None else [n.strip() for n in args.names.split(",")]
        if len(names) != len(specs) or len(set(names)) != len(names) or not all(names):
            raise ValueError(f"names: need {len(specs)} distinct non-empty names (one per "
                             f"policy), got {names}")
        display = dict(zip(specs, names, strict=True))
        if args.hard and args.channel_loss:  # each seed's draw would replace it, unsaid
            raise ValueError("--channel-loss: --hard draws every held-out seed's channel "
                             "(baselines.tune.scenes.HARD_CHANNEL); give one or the other")
        if args.tune_episodes < 1:
            raise ValueError(f"tune-episodes: must be >= 1, got {args.tune_episodes}")
        seeds = res.heldout_seeds(args.episodes, args.seed)
        check_outputs(dirs={"--out": args.out})
    except (ValueError, UserError) as exc:
        print(f"coop-env compare: error: {exc}", file=sys.stderr)
        return 2
    env_kw = dict(args.env_kwargs)
    try:
        if factory is _default_factory:  # an injected factory knows its own specs
            _check_specs(specs, args.n_agents)
        # the flags set these: a second value in --env-kwargs would be overridden unsaid
        flagged = sorted(set(env_kw) & set(_FLAGGED_ENV_KWARGS))
        if flagged:
            raise ValueError(f"--env-kwargs: {flagged[0]!r} is set by "
                             f"{_FLAGGED_ENV_KWARGS[flagged[0]]}")
        env_kw.update(n_agents=args.n_agents, randomize=args.randomize)
        env_kw["max_cycles"] = (args.max_cycles if args.max_cycles is not None
                                else res.DEFAULT_MAX_CYCLES[args.scenario])
        if args.env_kwargs:  # an unknown or bad keyword: said now, not after the first policy
            from coop_env.transport_env import CoopTransportEnv

            try:
                CoopTransportEnv(args.scenario, **env_kw).close()
            except (TypeError, ValueError) as exc:
                raise ValueError(f"--env-kwargs: {exc}") from None
    except ValueError as exc:
        print(f"coop-env compare: error: {exc}", file=sys.stderr)
        return 2
    imperfections = res.DEFAULT_IMPERFECTIONS if args.imperfect else None

    def make_env():
        from coop_env.transport_env import CoopTransportEnv

        return CoopTransportEnv(args.scenario, **env_kw)

    base_kw: dict[str, Any] = {"channel_loss": args.channel_loss} if args.channel_loss else {}
    if args.config is not None:
        base_kw["config"] = load_controller_config(args.config)
    policy_kwargs = {s: dict(base_kw) for s in specs}
    for spec in specs:  # tpik@FILE and tuned: the rule with other parameters
        if spec == "tuned" or spec.startswith("tpik@"):
            from controllers.cooperation import load_config

            path = config_file("tuned" if spec == "tuned" else spec[len("tpik@"):])
            try:
                policy_kwargs[spec]["config"] = load_config(path)
            except ValueError as exc:
                print(f"coop-env compare: error: {spec}: {exc}", file=sys.stderr)
                return 2
    out = output_path(args.out, "coop-env compare", directory=True)
    conditions = None
    if args.hard:
        from baselines.tune.scenes import hard_conditions

        conditions = hard_conditions
    t0 = time.perf_counter()
    tuned = None
    if "tuned-mu0" in specs:
        settings = {"scenario": args.scenario, "env_kwargs": env_kw,
                    "imperfect": args.imperfect,
                    "policy_kwargs": {k: v.to_dict() if hasattr(v, "to_dict") else v
                                      for k, v in base_kw.items()}}
        tuned = tune_mu0(make_env, args.tune_grid, res.train_seeds(args.tune_episodes),
                         imperfections=imperfections, runner=runner, factory=factory,
                         cache=out / "tuned_mu0.json", settings=settings,
                         policy_kwargs=base_kw)
        print(f"tuned-mu0: mu0 = {tuned['mu0']} (grid {args.tune_grid}, "
              f"{args.tune_episodes} training seeds; cached in {out / 'tuned_mu0.json'})")
        policy_kwargs["tuned-mu0"]["mu0"] = tuned["mu0"]

    def spec_factory(spec, env, **kw):
        rule = spec in ("tuned-mu0", "tuned") or spec.startswith("tpik@")
        return factory("tpik" if rule else spec, env, **kw)

    episodes = run_policies(make_env, specs, seeds, imperfections=imperfections,
                            policy_kwargs=policy_kwargs, runner=runner, factory=spec_factory,
                            conditions=conditions)
    wall = time.perf_counter() - t0
    results = {display[s]: per_metric(episodes[s]) for s in specs}
    try:
        table, summary = comparison(results, display[baseline], n_resamples=args.n_resamples)
    except ValueError as exc:
        print(f"coop-env compare: error: {exc}", file=sys.stderr)
        return 2
    summary.update(seeds=seeds, episodes=args.episodes, policies=specs, names=names,
                   tuned_mu0=tuned["mu0"] if tuned else None, wall_s=wall,
                   command="coop-env compare " + " ".join(argv or []))
    header = (f"Paired comparison on {len(seeds)} held-out {args.scenario} scenarios "
              f"(seeds 2k+1, k = {args.seed}..{args.seed + len(seeds) - 1}; randomize="
              f"{args.randomize}, "
              + ("hard: sluggish noisy bases and lossy delayed channels" if args.hard else
                 f"imperfect={args.imperfect}")
              + f"; {args.n_agents} robots); differences are policy - "
              f"{display[baseline]}, 95% paired bootstrap CIs"
              + (f"; tuned-mu0: mu0 = {tuned['mu0']}" if tuned else "") + ".\n\n")
    (out / "table.md").write_text(header + table + "\n")
    (out / "episodes.json").write_text(json.dumps(episodes, indent=1, default=_json_default)
                                       + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default)
                                      + "\n")
    if args.plots:
        plot_comparison(results, display[baseline], list(summary["metrics"]), out)
    print(header + table)
    print(f"wrote {out / 'table.md'}, episodes.json, summary.json"
          + (", plots" if args.plots else "") + f" ({wall:.1f} s)")
    return 0


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


if __name__ == "__main__":
    raise SystemExit(main())
