"""``coop-env policies``: the six scripted policies side by side, as one markdown table.

Runs :func:`baselines.experiments.evaluate.evaluate` for every policy on the same seeds of each
scenario and prints (and optionally writes) one row per scenario and policy, so the README's
comparison is one command away from being reproduced::

    coop-env policies --scenario teleop obstacle --episodes 1 --seed 0 --out out/policies

``--randomize --episodes 20`` gives the same table averaged over randomized scenes (means over
episodes; time to goal over the episodes that reached it).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from baselines._cli import (
    ArgumentParser,
    UserError,
    check_outputs,
    check_ranges,
    one_line_errors,
    output_path,
)
from baselines.experiments._options import (
    add_config_option,
    add_episode_options,
    load_controller_config,
)
from baselines.experiments.evaluate import evaluate

POLICIES = ("tpik", "equal", "leader-youbot_a", "leader-youbot_b", "noncoop", "centralized")

#: (column title, function of the summary dict -> cell text)
COLUMNS = (
    ("success", lambda s: f"{s['success_rate']:.2f}"),
    ("collision", lambda s: f"{s['collision_rate']:.2f}"),
    ("time to goal [s]", lambda s: _fmt(s.get("time_to_goal_s"), "{:.1f}")),
    ("min clearance [m]", lambda s: _clearance(s.get("worst_clearance_m"))),
    ("min manipulability", lambda s: _fmt(s.get("worst_manipulability"), "{:.4f}")),
    ("grasp force max [N]", lambda s: f"{s['grasp_force_max_N']:.1f}"),
    ("internal force max / rms [N]",
     lambda s: f"{s['internal_force_max_N']:.1f} / {s['internal_force_rms_N']:.2f}"),
    ("tool-velocity mismatch max / mean",
     lambda s: f"{s['tool_velocity_mismatch_max']:.3f} / {s['tool_velocity_mismatch_mean']:.4f}"),
)


def _fmt(value, pattern: str) -> str:
    return "-" if value is None else pattern.format(value)


def _clearance(value) -> str:
    # the env reports NO_OBSTACLE_CLEARANCE (100 m) when a scene has no obstacle
    return "-" if value is None or value >= 99.0 else f"{value:.3f}"


def markdown_table(summaries: dict[tuple[str, str], dict]) -> str:
    """One row per (scenario, policy) from :func:`baselines.experiments.metrics.summarize`
    dicts."""
    head = ["scenario", "policy"] + [title for title, _ in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (scenario, policy), summary in summaries.items():
        cells = [scenario, policy] + [cell(summary) for _, cell in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-env policies", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", nargs="+", default=["teleop", "obstacle"],
                   choices=["teleop", "obstacle"], help="scenarios, one block of rows each")
    p.add_argument("--policies", default=",".join(POLICIES),
                   help="comma-separated policy specs (default: the six scripted policies)")
    add_episode_options(p, episodes_help="episodes per scenario and policy",
                        seed_help="seed of the first episode",
                        randomize_help="randomized scenes (goal, obstacle, arm poses drawn from "
                                       "the seed)")
    add_config_option(p)
    p.add_argument("--out", type=Path, default=None, help="write table.md and summaries.json here")
    p.add_argument("--no-reference-accel", action="store_true",
                   help="the reference's raw steps (the first release's scenarios)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


@one_line_errors("coop-env policies")
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_ranges(args, {"episodes": (1, None, False), "seed": (0, None, False),
                        "n_agents": (2, None, False)})
    check_outputs(dirs={"--out": args.out})
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    if not policies:
        raise UserError(f"--policies: no policy in {args.policies!r}")
    from controllers.cooperation.policies import parse_policy
    from coop_env.scene import agent_names

    agents = agent_names(args.n_agents)  # ValueError past the largest team
    for policy in policies:  # a typo in the last one is said before the first one runs
        if not policy.startswith(("residual:", "mu-learned:")):
            parse_policy(policy, agents)
    kw = {}
    if args.config is not None:
        kw["config"] = load_controller_config(args.config)
    summaries: dict[tuple[str, str], dict] = {}
    for scenario in args.scenario:
        for policy in policies:
            result = evaluate(scenario, policy, args.episodes, args.seed,
                              randomize=args.randomize, n_agents=args.n_agents,
                              progress=not args.no_progress, policy_kwargs=kw,
                              env_kwargs={"reference_accel": None}
                              if args.no_reference_accel else None)
            summaries[(scenario, policy)] = result["summary"]
    table = markdown_table(summaries)
    print(table)
    if args.out is not None:
        output_path(args.out, "coop-env policies", directory=True)
        (args.out / "table.md").write_text(table + "\n")
        (args.out / "summaries.json").write_text(json.dumps(
            {f"{s}/{p}": v for (s, p), v in summaries.items()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
