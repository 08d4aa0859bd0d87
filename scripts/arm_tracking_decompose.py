"""Where the arms' commanded tool twists leave the agreed twist (docs/results/shared_damping.md).

Runs the cooperative policy on the paper's scene and, every cycle, takes each agent's TPIK-2
solution apart: its error against the twist it was asked to track (the arm agreement's),
written in the left singular vectors of that agent's arm Jacobian (five range directions,
strongest first, then the one direction the arm cannot produce). Prints the cycles around the
peak internal force and the mean error per direction.

    python scripts/arm_tracking_decompose.py --n-agents 4 [--scenario obstacle] [--config C]
"""

from __future__ import annotations

import argparse

import numpy as np

import coop_env
from baselines.experiments.episode import load_named_config
from controllers import ScriptedPolicy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-agents", type=int, default=4)
    ap.add_argument("--scenario", default="obstacle", choices=("obstacle", "teleop"))
    ap.add_argument("--config", default=None, help="a profile name or a JSON file")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    env = coop_env.parallel_env(args.scenario, n_agents=args.n_agents)
    policy = ScriptedPolicy(env, config=load_named_config(args.config))
    errors: list[np.ndarray] = []  # this cycle's (agent, direction) components

    for agent in policy.cooperative_agents:
        tpik = agent.tpik
        solve = tpik.solve_ac

        def traced(xtilde, xtilde_arm=None, tpik=tpik, solve=solve):
            ydot = solve(xtilde, xtilde_arm)
            J, v = tpik.tool_jacobian, tpik.state.base_velocity
            target = xtilde if xtilde_arm is None else xtilde_arm
            U = np.linalg.svd(J[:, :5], full_matrices=True)[0]
            errors.append(U.T @ (J[:, :5] @ ydot[:5] + J[:, 5:] @ v - target))
            return ydot

        tpik.solve_ac = traced  # a read-only tap: the solution is returned unchanged

    obs, _ = env.reset(seed=args.seed)
    policy.reset(obs, seed=args.seed)
    force, comps = [], []
    while True:
        errors.clear()
        obs, _, term, trunc, infos = env.step(policy.act(obs))
        force.append(max(i["internal_force"] for i in infos.values()))
        comps.append(np.array(errors) if len(errors) == args.n_agents else None)
        if any(term.values()) or any(trunc.values()):
            break
    peak = int(np.argmax(force))
    print(f"peak internal force {force[peak]:.1f} N at t = {(peak + 1) / 100:.2f} s")
    for k in range(max(0, peak - 40), peak + 1, 10):
        if comps[k] is not None:
            print(f"t = {(k + 1) / 100:5.2f} s  F = {force[k]:5.1f} N  error per agent "
                  f"(weakest range direction, missing direction) [m/s]:",
                  " ".join(f"{c[4]:+.4f}/{c[5]:+.4f}" for c in comps[k]))
    mean = np.mean([np.abs(c).mean(axis=0) for c in comps if c is not None], axis=0)
    print("mean |error| per direction (strongest ... weakest, missing):", np.round(mean, 5))


if __name__ == "__main__":
    main()
