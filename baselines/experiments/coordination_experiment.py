"""Does vehicle-arm coordination (paper section 2.8, Algorithm 1) matter? The sloppy-base
experiment on the reach scenario.

Same seeded targets, a sloppy base (lagging: servo time constant ``--lag`` s; noisy: Gaussian noise
of std ``--noise`` on the base command), the scripted TPIK policy of
:class:`controllers.youbot.ReachTPIKPolicy` with the coordination (``[qdot2; v1]``) and with the
plain TPIK output (``ydot1``). Episodes run a fixed horizon (``--horizon`` s, no stop at success) so
the two arms of a pair are averaged over the same time. Per episode: tool position error [m] and
attitude error [rad], mean over the horizon and final (mean over its last second). Printed as a
table: means, and the paired difference (coordinated - plain) with a 95 % paired bootstrap CI
(:func:`baselines.experiments.stats.mean_difference`)::

    python -m baselines.experiments.coordination_experiment [--episodes N] [--seed S]
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from baselines._cli import ArgumentParser, output_path

METRICS = ("mean_position_error", "final_position_error", "mean_attitude_error",
           "final_attitude_error")
UNITS = {"position": "m", "attitude": "rad"}


def run_pair_episode(env, policy, seed: int) -> dict:
    """One fixed-horizon episode; the four metrics of :data:`METRICS`."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    u = env.unwrapped
    T = u.max_cycles
    ep = np.zeros(T)
    er = np.zeros(T)
    k = 0
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        ep[k] = info["position_error"]
        er[k] = info["attitude_error"]
        k += 1
        if terminated or truncated:
            break
    ep, er = ep[:k], er[:k]
    last = max(1, int(round(u.control_hz)))
    return {"mean_position_error": float(ep.mean()), "final_position_error":
            float(ep[-last:].mean()), "mean_attitude_error": float(er.mean()),
            "final_attitude_error": float(er[-last:].mean()),
            "collision": bool(info["collision"])}


def run_condition(episodes: int, seed: int, *, base_time_constant: float, base_noise: float,
                  horizon: float = 15.0, progress: bool = True) -> dict[str, list[dict]]:
    """Both policies on the same seeds under one base condition:
    ``{"coordinated": [...], "plain": [...]}``."""
    from tqdm import tqdm

    from controllers.youbot import ReachTPIKPolicy
    from coop_env.reach import YouBotReachEnv

    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not horizon > 0:
        raise ValueError(f"horizon must be > 0, got {horizon!r}")
    env = YouBotReachEnv(base_time_constant=base_time_constant, base_noise=base_noise,
                         terminate_on_success=False, max_cycles=int(round(horizon * 100)))
    out: dict[str, list[dict]] = {}
    for name, coordination in (("coordinated", True), ("plain", False)):
        pol = ReachTPIKPolicy(env.obs_index, coordination=coordination)
        out[name] = [run_pair_episode(env, pol, seed + k) for k in
                     tqdm(range(int(episodes)), desc=f"{name} (tau={base_time_constant}, "
                          f"noise={base_noise})", disable=not progress)]
    env.close()
    return out


def compare(results: dict[str, list[dict]]) -> dict[str, dict]:
    """Per metric: mean of each arm and the paired difference coordinated - plain with its
    95 % bootstrap CI."""
    from baselines.experiments.stats import mean_difference

    table = {}
    for m in METRICS:
        c = np.array([r[m] for r in results["coordinated"]])
        p = np.array([r[m] for r in results["plain"]])
        est = mean_difference(c, p)
        table[m] = {"coordinated": float(c.mean()), "plain": float(p.mean()),
                    "difference": float(est.value), "ci_low": float(est.ci_low),
                    "ci_high": float(est.ci_high)}
    return table


def format_table(rows: dict[str, dict[str, dict]]) -> str:
    """Markdown table, one row per (condition, metric)."""
    lines = ["| base | metric | coordinated | plain TPIK | difference (95% CI) |",
             "|---|---|---|---|---|"]
    for cond, table in rows.items():
        for m, r in table.items():
            unit = UNITS["position" if "position" in m else "attitude"]
            lines.append(f"| {cond} | {m.replace('_', ' ')} [{unit}] | {r['coordinated']:.4f} "
                         f"| {r['plain']:.4f} | {r['difference']:+.4f} "
                         f"[{r['ci_low']:+.4f}, {r['ci_high']:+.4f}] |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = ArgumentParser(prog="python -m baselines.experiments.coordination_experiment",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lag", type=float, default=0.5,
                   help="base servo time constant of the lagging condition [s] (0: skip)")
    p.add_argument("--noise", type=float, default=0.2,
                   help="base command noise std of the noisy condition (0: skip)")
    p.add_argument("--horizon", type=float, default=15.0, help="episode length [s]")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.episodes < 1:
        print("--episodes must be >= 1", file=sys.stderr)
        return 2
    conditions = {}
    if args.lag > 0:
        conditions[f"lagging (tau = {args.lag:g} s)"] = (args.lag, 0.0)
    if args.noise > 0:
        conditions[f"noisy (std {args.noise:g})"] = (0.05, args.noise)
    if not conditions:
        print("nothing to run: --lag and --noise are both 0", file=sys.stderr)
        return 2
    rows, raw = {}, {}
    for cond, (tau, noise) in conditions.items():
        res = run_condition(args.episodes, args.seed, base_time_constant=tau, base_noise=noise,
                            horizon=args.horizon, progress=not args.no_progress)
        raw[cond] = res
        rows[cond] = compare(res)
    print(f"vehicle-arm coordination vs plain TPIK, reach scenario, {args.episodes} paired "
          f"episodes from seed {args.seed}, horizon {args.horizon:g} s")
    print(format_table(rows))
    if args.json is not None:
        output_path(args.json, "coordination_experiment").write_text(
            json.dumps({"table": rows, "episodes": raw}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
