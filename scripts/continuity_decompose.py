"""Which task makes the cooperative velocity jump: docs/results/continuity.md, "The mechanism".

Plays one episode of the cooperative policy, finds the cycle with the largest
``xdot_coop_jump_max`` (or the one at ``--time``), takes the agent whose non-cooperative tool
twist (eq. 16, action Am) moved most in it, and re-solves that agent's Am TPIK of the cycle
with one level's activations put back to the previous cycle's: the change of the tool twist
that goes away is that level's share. Then it sweeps the responsible level's activation from 0
to 1 on the cycle's Jacobians and references and prints the tool velocity against it, with the
solver's eta and with that level's damping turned off (the control-direction term and the
regularization's bell: docs/tpik.md section 4.1).

    python scripts/continuity_decompose.py --scenario obstacle
    python scripts/continuity_decompose.py --config docs/results/configs/wide_bands.json
    python scripts/continuity_decompose.py --config smooth --randomize --seed 143
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines.experiments.episode import load_named_config, make_env, make_policy
from controllers.tpik import TPIKSolver


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="obstacle", choices=("obstacle", "teleop"))
    ap.add_argument("--config", default=None,
                    help="controller config: a profile name (smooth, tuned) or a JSON file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--randomize", action="store_true",
                    help="a randomized scene (the seed of `coop-env evaluate --randomize`)")
    ap.add_argument("--time", type=float, default=None,
                    help="cycle to analyse [s] (default: the largest jump's)")
    args = ap.parse_args()

    env = make_env(args.scenario, randomize=args.randomize)
    kw = {} if args.config is None else {"config": load_named_config(args.config)}
    policy = make_policy("tpik", env, **kw)
    agents = policy.cooperative_agents
    obs, _ = env.reset(seed=args.seed)
    policy.reset(obs, seed=args.seed)
    cycles = []  # per cycle: time, deviation from the reference, per agent (a, J, xbar, J_t, X)
    while env.agents:
        actions = policy.act(obs)
        d = policy.diagnostics
        snap = []
        for i, ag in enumerate(agents):
            st = ag.tpik.hierarchy.stack("Am_velocity")
            snap.append((st.activation.copy(), st.jacobian.copy(), st.reference_rate.copy(),
                         ag.tpik.tool_jacobian.copy(), d.xdot_noncoop[i].copy()))
        coop = bool(np.all(d.cooperating))
        cycles.append((float(d.time), (d.xdot_coop - d.xdot_ref)[:3].copy() if coop else None,
                       snap))
        obs, _, term, trunc, _ = env.step(actions)
        if any(term.values()) or any(trunc.values()):
            break

    jumps = [np.linalg.norm(c[1] - p[1]) if c[1] is not None and p[1] is not None else 0.0
             for p, c in zip(cycles[:-1], cycles[1:], strict=True)]
    if args.time is None:
        k = int(np.argmax(jumps)) + 1
    else:
        k = min(range(1, len(cycles)), key=lambda j: abs(cycles[j][0] - args.time))
    t, _, now = cycles[k]
    before = cycles[k - 1][2]
    moves = [np.linalg.norm((now[i][4] - before[i][4])[:3]) for i in range(len(agents))]
    i = int(np.argmax(moves))
    ag = agents[i]
    stack = ag.tpik.hierarchy.stack("Am_velocity")
    solver = ag.tpik.am_solver

    def tool_twist(a, J, xbar, Jt):
        return Jt @ solver.solve(a.copy(), J.copy(), xbar.copy())

    a1, J1, x1, Jt1, _ = now[i]
    a0 = before[i][0]
    base = tool_twist(a1, J1, x1, Jt1)
    print(f"t = {t:.2f} s: jump of xtilde beyond the reference {jumps[k - 1]:.4f} m/s; "
          f"{ag.name}'s non-cooperative tool velocity moved {moves[i]:.4f} m/s "
          f"(others: {', '.join(f'{m:.4f}' for j, m in enumerate(moves) if j != i) or '-'})")
    print("| level | activations (largest) | change this cycle | tool-velocity change "
          "that goes away with it held [m/s] |")
    print("|---|---|---|---|")
    shares = {}
    for L, name in enumerate(stack.level_names):
        r = slice(int(stack.offsets[L]), int(stack.offsets[L + 1]))
        if not (a1[r].any() or a0[r].any()):
            continue
        held = a1.copy()
        held[r] = a0[r]
        shares[name] = float(np.linalg.norm((tool_twist(held, J1, x1, Jt1) - base)[:3]))
        print(f"| {name} | {a1[r].max():.3f} | {np.abs(a1[r] - a0[r]).max():.4f} | "
              f"{shares[name]:.4f} |")
    name = max(shares, key=shares.get)
    r = stack.level_rows(name)
    k = stack.level_names.index(name)
    sv = np.linalg.svd(Jt1, compute_uv=False)
    print(f"\n{ag.name}'s tool Jacobian, singular values: {np.array2string(sv, precision=3)}")

    def variant(eta=None, level_lam=None, eta_weight=None):
        """The Am solver with the solver-wide eta or level ``name``'s lambda or eta weight
        replaced."""
        lams = list(solver.level_lams)
        if level_lam is not None:
            lams[k] = level_lam
        weights = list(solver.level_eta_weights)
        if eta_weight is not None:
            weights[k] = eta_weight
        return TPIKSolver(solver.n, solver.level_sizes, lam=solver.lam, theta=solver.theta,
                          eta=solver.eta if eta is None else eta,
                          damping_level=solver.damping_level,
                          velocity_limits=solver.velocity_limits, level_lams=lams,
                          level_thetas=solver.level_thetas, level_eta_weights=weights)

    w_now = solver.level_eta_weights[k]
    solvers = {f"eta {solver.eta:g}, {name}'s weight {w_now:g} (this config)": solver,
               "eta 1": variant(eta=1.0), "eta 0.1": variant(eta=0.1),
               f"{name}: lambda 1e-14": variant(level_lam=1e-14),
               f"{name}: eta weight {0.3 if w_now != 0.3 else 1.0:g}":
                   variant(eta_weight=0.3 if w_now != 0.3 else 1.0)}
    print(f"\n{ag.name}'s tool velocity vx [m/s] against the activation of level {name!r} "
          f"(this cycle's Jacobians and references; now {a1[r].max():.3f}), and the largest "
          "slope |d(vx, vy, vz)/da| [m/s per unit] in each column:")
    print("| activation | " + " | ".join(solvers) + " |")
    print("|---" * (len(solvers) + 1) + "|")
    grid = np.linspace(0.0, 1.0, 401)  # printed every 0.05; the slopes on the fine grid
    table = np.empty((len(grid), len(solvers), 3))
    for g, av in enumerate(grid):
        a = a1.copy()
        a[r] = np.where(a1[r] > 0, av, 0.0) if a1[r].any() else av
        for c, sol in enumerate(solvers.values()):
            table[g, c] = (Jt1 @ sol.solve(a.copy(), J1.copy(), x1.copy()))[:3]
        if g % 20 == 0:
            print(f"| {av:.2f} | " + " | ".join(f"{v:.4f}" for v in table[g, :, 0]) + " |")
    slopes = np.linalg.norm(np.diff(table, axis=0), axis=2).max(axis=0) / (grid[1] - grid[0])
    print("| largest slope | " + " | ".join(f"{v:.2f}" for v in slopes) + " |")

if __name__ == "__main__":
    main()
