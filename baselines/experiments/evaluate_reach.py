"""Evaluate a policy on the single-robot reach scenario (``coop_env/YouBotReach-v0``).

``coop-env evaluate --scenario reach ...`` delegates here; also ``python -m
baselines.experiments.evaluate_reach``::

    python -m baselines.experiments.evaluate_reach --policy tpik --episodes 50 --seed 0 \\
        --json reach.json --plots plots/ [--no-coordination] [--base-time-constant S] \\
        [--base-noise X]

Per episode (seed ``S + k``): success, final position and attitude error, min clearance (base
box to obstacle surface), collision, min manipulability, max joint-limit activation, min joint
margin (distance to the nearest hard joint limit), time. The JSON holds them and their summary
(success rate, collision count, means). ``--plots DIR`` draws the task errors and activations
over time of the first episode and of every failed one (``reach_episode_<seed>.png``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from baselines._cli import (
    ArgumentParser,
    check_outputs,
    check_ranges,
    one_line_errors,
    output_path,
)

POLICIES = ("tpik",)
MU_MIN = 0.003
"""The manipulability threshold of the policy's o3 (``ManipulabilityTask`` default)."""


def make_policy(name: str, env, *, coordination: bool = True, eta: float = 0.0):
    if name != "tpik":
        raise ValueError(f"unknown policy {name!r}; choose one of {POLICIES}")
    from controllers.youbot import ReachTPIKPolicy

    u = env.unwrapped
    return ReachTPIKPolicy(u.obs_index, coordination=coordination, eta=eta)


def run_episode(env, policy, seed: int, *, trace: bool = False) -> tuple[dict, dict | None]:
    """One episode; returns (metrics, per-cycle trace or None)."""
    from controllers.youbot.params import JOINT_LOWER, JOINT_UPPER
    from coop_env.reach import END_REASONS as REACH_END_REASONS

    obs, info = env.reset(seed=seed)
    policy.reset()
    u = env.unwrapped
    q_ix = u.obs_index["q"]
    min_clear, min_mu, max_jl, min_margin = info["clearance"], np.inf, 0.0, np.inf
    collided = False
    pos_err, att_err = [], []
    rows: dict[str, list] = {k: [] for k in (
        "t", "position_error", "attitude_error", "mu", "act_joint_limits", "act_obstacle",
        "act_manipulability", "clearance")} if trace else {}
    while True:
        action = policy(obs)
        dg = policy.diagnostics()
        obs, _, terminated, truncated, info = env.step(action)
        q = obs[q_ix]
        min_margin = min(min_margin, float(np.min(np.minimum(q - JOINT_LOWER, JOINT_UPPER - q))))
        min_clear = min(min_clear, info["clearance"])
        min_mu = min(min_mu, dg["mu"])
        max_jl = max(max_jl, dg["act_joint_limits"])
        collided |= info["collision"]
        pos_err.append(info["position_error"])
        att_err.append(info["attitude_error"])
        if trace:
            rows["t"].append(info["time"])
            rows["position_error"].append(info["position_error"])
            rows["attitude_error"].append(info["attitude_error"])
            rows["clearance"].append(info["clearance"])
            for k in ("mu", "act_joint_limits", "act_obstacle", "act_manipulability"):
                rows[k].append(dg[k])
        if terminated or truncated:
            break
    metrics = {
        "seed": int(seed), "success": bool(info["success"]),
        "end_reason": REACH_END_REASONS[info["end_reason"]],
        "final_position_error": float(info["position_error"]),
        "final_attitude_error": float(info["attitude_error"]),
        "mean_position_error": float(np.mean(pos_err)),
        "mean_attitude_error": float(np.mean(att_err)),
        "min_clearance": float(min_clear), "collision": bool(collided),
        "min_manipulability": float(min_mu), "max_joint_limit_activation": float(max_jl),
        "min_joint_margin": float(min_margin), "time": float(info["time"]),
    }
    return metrics, ({k: np.asarray(v) for k, v in rows.items()} if trace else None)


def summarize(episodes: Sequence[dict]) -> dict:
    """Success rate, collision count, means and extremes over episodes."""
    if not episodes:
        raise ValueError("no episodes to summarize")

    def col(k):
        return np.array([e[k] for e in episodes], dtype=float)

    return {
        "episodes": len(episodes),
        "success_rate": float(col("success").mean()),
        "collisions": int(col("collision").sum()),
        "mean_final_position_error": float(col("final_position_error").mean()),
        "mean_final_attitude_error": float(col("final_attitude_error").mean()),
        "min_clearance": float(col("min_clearance").min()),
        "min_manipulability": float(col("min_manipulability").min()),
        "manipulability_below_threshold": int((col("min_manipulability") < MU_MIN).sum()),
        "max_joint_limit_activation": float(col("max_joint_limit_activation").max()),
        "min_joint_margin": float(col("min_joint_margin").min()),
        "mean_time": float(col("time").mean()),
    }


def plot_episode(tr: dict, path: Path, title: str) -> Path:
    """Task errors (top) and activations with the manipulability (bottom) over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t = tr["t"]
    ax0.plot(t, tr["position_error"], label="tool position error [m]")
    ax0.plot(t, tr["attitude_error"], label="tool attitude error [rad]")
    ax0.plot(t, tr["clearance"], "--", label="base clearance [m]")
    ax0.set_yscale("symlog", linthresh=1e-2)
    ax0.set_ylabel("error")
    ax0.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)  # off the curves
    ax0.set_title(title)
    ax0.grid(alpha=0.3)
    ax1.plot(t, tr["act_joint_limits"], label="o1 joint limits (max)")
    ax1.plot(t, tr["act_obstacle"], label="o2 obstacle avoidance")
    ax1.plot(t, tr["act_manipulability"], label="o3 manipulability")
    ax1.set_ylabel("activation")
    ax1.set_ylim(-0.05, 1.05)
    ax1.set_xlabel("time [s]")
    ax1.grid(alpha=0.3)
    ax2 = ax1.twinx()
    ax2.plot(t, tr["mu"], "k:", label="mu")
    ax2.axhline(MU_MIN, color="k", lw=0.5)
    ax2.set_ylabel("manipulability mu")
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, loc="upper left", bbox_to_anchor=(1.09, 1.0), fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")  # the legends sit outside the axes
    plt.close(fig)
    return path


def evaluate(policy: str = "tpik", episodes: int = 50, seed: int = 0, *,
             coordination: bool = True, eta: float = 0.0, base_time_constant: float = 0.05,
             base_noise: float = 0.0, plots: str | Path | None = None,
             progress: bool = True, env_kwargs: dict | None = None) -> dict:
    """Run ``episodes`` seeded episodes; returns ``{"config", "episodes", "summary",
    "plots"}``."""
    from tqdm import tqdm

    from coop_env.reach import YouBotReachEnv

    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    env = YouBotReachEnv(base_time_constant=base_time_constant, base_noise=base_noise,
                         **(env_kwargs or {}))
    pol = make_policy(policy, env, coordination=coordination, eta=eta)
    results, plot_paths = [], []
    for k in tqdm(range(int(episodes)), desc="reach episodes", disable=not progress):
        metrics, tr = run_episode(env, pol, seed + k, trace=plots is not None)
        results.append(metrics)
        if tr is not None and (k == 0 or not metrics["success"]):
            name = f"reach_episode_{seed + k}.png"
            title = (f"reach, seed {seed + k}, {'coordinated' if coordination else 'plain'} "
                     f"TPIK: {metrics['end_reason']} at {metrics['time']:.2f} s")
            plot_paths.append(str(plot_episode(tr, Path(plots) / name, title)))
    env.close()
    return {"config": {"policy": policy, "episodes": int(episodes), "seed": int(seed),
                       "coordination": bool(coordination), "eta": float(eta),
                       "base_time_constant": float(base_time_constant),
                       "base_noise": float(base_noise)},
            "episodes": results, "summary": summarize(results), "plots": plot_paths}


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-env evaluate --scenario reach",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="reach", choices=["reach"], help=argparse.SUPPRESS)
    p.add_argument("--policy", default="tpik", choices=POLICIES, help="the reach policy")
    p.add_argument("--episodes", type=int, default=50, help="episodes (seeds S, S + 1, ...)")
    p.add_argument("--seed", type=int, default=0, help="seed S of the first episode")
    p.add_argument("--json", type=Path, default=None, help="write metrics and summary here")
    p.add_argument("--plots", type=Path, default=None,
                   help="write PNG plots (first episode, failed ones) into this folder")
    p.add_argument("--no-coordination", action="store_true",
                   help="send the plain TPIK output instead of Algorithm 1's")
    p.add_argument("--eta", type=float, default=0.0,
                   help="the solver's control-direction weight (default 0: docs/tpik.md, "
                        "section 7)")
    p.add_argument("--base-time-constant", type=float, default=0.05,
                   help="base servo time constant [s] (larger: a lagging base)")
    p.add_argument("--base-noise", type=float, default=0.0,
                   help="std of the noise added to the base command (m/s, rad/s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


@one_line_errors("coop-env evaluate")
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    check_ranges(args, {"episodes": (1, None, False), "seed": (0, None, False),
                        "eta": (0.0, None, False),
                        "base_time_constant": (0.0, None, True),
                        "base_noise": (0.0, None, False)})
    check_outputs({"--json": args.json}, {"--plots": args.plots})
    try:
        out = evaluate(args.policy, args.episodes, args.seed,
                       coordination=not args.no_coordination, eta=args.eta,
                       base_time_constant=args.base_time_constant, base_noise=args.base_noise,
                       plots=args.plots, progress=not args.no_progress)
    except ValueError as exc:
        print(f"coop-env evaluate: error: {exc}", file=sys.stderr)
        return 2
    s = out["summary"]
    print(f"reach / {args.policy} ({'coordinated' if not args.no_coordination else 'plain'}), "
          f"{s['episodes']} episodes from seed {args.seed}:")
    for k, v in s.items():
        print(f"  {k:32s} {v:.4g}" if isinstance(v, float) else f"  {k:32s} {v}")
    if args.json is not None:
        output_path(args.json, "coop-env evaluate").write_text(json.dumps(out, indent=2))
        print(f"wrote {args.json}")
    for p in out["plots"]:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
