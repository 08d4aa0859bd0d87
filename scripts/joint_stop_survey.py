"""Which peaks of the internal force come with an arm joint at its mechanical stop
(``docs/results/joint_stops.md``).

Plays the randomized obstacle scenes with the scripted policy and, per episode, reports the
peak internal force, when it came, and every (agent, joint) that came within ``--margin`` rad of
its mechanical limit, with the first time and the rate the controller commanded there.

    python scripts/joint_stop_survey.py --n-agents 3 --seeds 600-604 [--config FILE]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import coop_env
from controllers import ScriptedPolicy
from controllers.cooperation import load_config
from controllers.youbot.params import JOINT_LIMIT_SETS
from coop_env.transport_env import END_REASONS


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    try:
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST-LAST or one seed, got {text!r}") from None
    if hi < lo or lo < 0:
        raise argparse.ArgumentTypeError(f"expected 0 <= FIRST <= LAST, got {text!r}")
    return list(range(lo, hi + 1))


def survey(seed: int, n_agents: int, config, margin: float,
           max_cycles: int | None = None) -> dict:
    kw = {} if max_cycles is None else {"max_cycles": max_cycles}
    env = coop_env.parallel_env("obstacle", n_agents=n_agents, randomize=True, **kw)
    try:
        obs, _ = env.reset(seed=seed)
        pol = ScriptedPolicy(env, "tpik", seed=seed, config=config)
        pol.reset(obs, seed=seed)
        lo, hi = (np.asarray(x) for x in JOINT_LIMIT_SETS["mechanical"])
        t, peak, peak_t, stops = 0.0, 0.0, 0.0, {}
        infos: dict = {}
        while env.agents:
            act = pol.act(obs)
            obs, _, _, _, infos = env.step(act)
            t += 1.0 / env.unwrapped.control_hz
            f = max(float(infos[a]["internal_force"]) for a in pol.agents)
            if f > peak:
                peak, peak_t = f, t
            for a in pol.agents:
                q = pol.parser.parse(obs[a]).q
                for j in np.flatnonzero(np.minimum(q - lo, hi - q) < margin):
                    stops.setdefault(f"{a}:{j + 1}", {"t": round(t, 2),
                                                     "commanded_rate": round(float(act[a][j]), 3)})
        end = END_REASONS[int(infos[pol.agents[0]]["end_reason"])] if infos else "running"
        return {"seed": seed, "n_agents": n_agents, "peak_internal_force_N": round(peak, 2),
                "peak_t": round(peak_t, 2), "end_reason": end, "joint_stops": stops}
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-agents", type=int, default=3)
    p.add_argument("--seeds", type=_seeds, default=_seeds("600-604"))
    p.add_argument("--config", default=None, help="controller config JSON (load_config)")
    p.add_argument("--margin", type=float, default=0.003, help="rad from the stop [0.003]")
    p.add_argument("--max-cycles", type=int, default=None, help="cap on each episode's length")
    p.add_argument("--json", default=None, help="write the episodes here")
    args = p.parse_args(argv)
    if not 2 <= args.n_agents <= 4:
        p.error(f"--n-agents: 2, 3 or 4, got {args.n_agents}")
    if not args.margin > 0:
        p.error(f"--margin: must be > 0, got {args.margin}")
    if args.max_cycles is not None and args.max_cycles < 1:
        p.error(f"--max-cycles: must be >= 1, got {args.max_cycles}")
    cfg = load_config(args.config) if args.config else None
    out = []
    for k, seed in enumerate(args.seeds):
        r = survey(seed, args.n_agents, cfg, args.margin, args.max_cycles)
        out.append(r)
        hits = ", ".join(f"{key} at {v['t']} s (commanded {v['commanded_rate']} rad/s)"
                         for key, v in r["joint_stops"].items()) or "none"
        print(f"[{k + 1}/{len(args.seeds)}] seed {seed}: peak {r['peak_internal_force_N']} N at "
              f"{r['peak_t']} s, {r['end_reason']}; joints at their stop: {hits}",
              flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
