"""How large the learned mu corrections are: docs/results/mu_correction.md.

Plays ``mu-learned:MODEL`` on randomized obstacle scenes (seeds 1, 3, 5, ...) and prints the
mean magnitude of the agents' log-corrections, their mean per agent and how much the agents'
corrections differ (the weight ratio of eq. 17 moves by exp of that difference).

    python scripts/mu_correction_actions.py baselines/pretrained/mu_correction_obstacle.zip
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines.experiments.episode import make_env, make_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", help="mu correction models (.zip)")
    ap.add_argument("--scenes", type=int, default=5)
    args = ap.parse_args()
    print("| model | mean abs correction | mean per agent | mean abs difference a - b | max abs |")
    print("|---|---|---|---|---|")
    for path in args.models:
        rows = []
        for k in range(args.scenes):
            seed = 2 * k + 1
            env = make_env("obstacle", randomize=True)
            try:
                policy = make_policy(f"mu-learned:{path}", env)
                obs, _ = env.reset(seed=seed)
                policy.reset(obs, seed=seed)
                while env.agents:
                    actions = policy.act(obs)
                    rows.append(np.asarray(policy.last_action, dtype=float).ravel())
                    obs, _, term, trunc, _ = env.step(actions)
                    if any(term.values()) or any(trunc.values()):
                        break
            finally:
                env.close()
        a = np.array(rows)
        per_agent = ", ".join(f"{m:+.3f}" for m in a.mean(axis=0))
        print(f"| {path} | {np.abs(a).mean():.3f} | {per_agent} | "
              f"{np.abs(a[:, 0] - a[:, 1]).mean():.3f} | {np.abs(a).max():.3f} |")


if __name__ == "__main__":
    main()
