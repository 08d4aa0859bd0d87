"""How close the arms' joints come to their mechanical limits: docs/results/continuity.md, the
joint-limit level's eta weight.

Plays randomized scenes with the cooperative policy and records, per scene, the smallest margin
``min(q - q_min, q_max - q)`` of each arm joint over every agent and cycle (negative: past the
limit, where the arm's joint range stops it), then prints the median, the 10th percentile and
the smallest margin of each joint over the scenes.

    python scripts/joint_limit_margin.py --episodes 50 --seed 100
    python scripts/joint_limit_margin.py --config docs/results/configs/jl_eta_weight_1.json
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines.experiments.episode import load_named_config, make_env, make_policy


def scene_margins(env, policy, seed: int) -> np.ndarray:
    """The smallest margin of each of the 5 arm joints [rad] over one episode."""
    obs, _ = env.reset(seed=seed)
    policy.reset(obs, seed=seed)
    margin = np.full(5, np.inf)
    while env.agents:
        actions = policy.act(obs)
        for ag in policy.cooperative_agents:
            jl = ag.tpik.hierarchy.tasks["joint_limits"]
            q = jl.x  # the joint positions the agent measured this cycle
            margin = np.minimum(margin, np.minimum(q - jl.lower, jl.upper - q))
        obs, _, term, trunc, _ = env.step(actions)
        if any(term.values()) or any(trunc.values()):
            break
    return margin


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="obstacle", choices=("obstacle", "teleop"))
    ap.add_argument("--config", default=None,
                    help="controller config: a profile name (smooth, tuned) or a JSON file")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=100, help="first scene seed")
    args = ap.parse_args()
    if args.episodes < 1 or args.seed < 0:
        ap.error("--episodes must be >= 1 and --seed >= 0")
    env = make_env(args.scenario, randomize=True)
    kw = {} if args.config is None else {"config": load_named_config(args.config)}
    policy = make_policy("tpik", env, **kw)
    rows = []
    for seed in range(args.seed, args.seed + args.episodes):
        m = scene_margins(env, policy, seed)
        rows.append(m)
        print(f"seed {seed}: " + " ".join(f"{v:+.4f}" for v in m), flush=True)
    m = np.array(rows)
    print("\n| joint | median [rad] | 10th percentile | smallest |")
    print("|---|---|---|---|")
    for j in range(5):
        print(f"| {j + 1} | {np.median(m[:, j]):.4f} | {np.percentile(m[:, j], 10):.4f} | "
              f"{m[:, j].min():+.4f} |")


if __name__ == "__main__":
    main()
