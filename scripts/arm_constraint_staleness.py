"""Which part of the fused arm constraints' age costs internal force over a delayed link.

The arm agreement (``controllers/cooperation/arm_agreement.py``) solves for the twist nearest
to the cooperative velocity that every arm can produce, ``N_i x = c_i``, from the datagrams of
the fused cycle. Over a delayed link that cycle is several cycles old. This script replaces,
in every agent's agreement, the constraints it uses by others, and plays the same seeded
scenes with each replacement:

- ``measured``: the fused cycle's constraints as sent (``base_prediction`` off);
- ``predicted``: the default, the offsets predicted over the fused cycle's age
  (``controllers/cooperation/base_response.py``);
- ``oracle``: every arm's constraint of the current cycle (no agent can know its peers'; this
  is the bound a perfect prediction reaches);
- ``oracle-normals``: the current normals ``N_i`` with the fused cycle's offsets;
- ``oracle-offsets``: the fused cycle's normals with the current offsets ``c_i``;
- ``own-fresh``: each agent's own current constraint with its peers' fused ones (the agents
  then agree on different twists);
- ``own-fresh-predicted``: each agent's own current constraint with its peers' predicted ones
  (different twists again, but every row as near the present as the agent can know it);
- ``fixed-L=X``: the prediction with every base's response fixed at X per cycle instead of
  the online estimate (1: each base at its last set-point);
- ``horizon+=H``: the prediction H cycles further than the fused cycle's age (the arm's
  command acts over the next cycle).

::

    python scripts/arm_constraint_staleness.py --n-agents 3 --episodes 6 \\
        --modes measured predicted oracle oracle-normals oracle-offsets own-fresh fixed-L=1
    python scripts/arm_constraint_staleness.py --n-agents 3 --episodes 6 --base-time-constant 0.25

Prints, per mode, every episode's peak internal force and the means of the peak and of the
mean internal force, and, where the agents estimate their bases' response, each agent's median
estimate after its first 50 cycles (``--delay 0 --jitter 0 --loss 0 --episodes 1 --modes
predicted --base-time-constant T [--base-noise S]`` gives the figures of
docs/cooperation.md). A diagnostic: it patches the agreement's inputs from outside the agent.
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines.experiments.evaluate import evaluate
from controllers.cooperation import ControllerConfig, _core
from controllers.cooperation import agent as agent_mod
from controllers.cooperation.base_response import predict_offset

MODES = ("measured", "predicted", "oracle", "oracle-normals", "oracle-offsets", "own-fresh",
         "own-fresh-predicted")


class Patch:
    """Replaces the constraints of every agreement by what ``mode`` asks for."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        self.current: dict[str, object] = {}  # agent -> its datagram of the current cycle
        self.agent = None
        self.fixed_L = float(mode.split("=")[1]) if mode.startswith("fixed-L=") else None
        self._send = agent_mod.CooperativeAgent.send
        self._act = agent_mod.CooperativeAgent.act
        self._agree = _core.agree
        self._fusion_set = agent_mod.CooperativeAgent._fusion_set
        self.fused: int | None = None  # the cycle the acting agent fuses
        self.responses: dict[str, list[float]] = {}  # agent -> its estimate, cycle by cycle

    def __enter__(self):
        patch = self

        def send(ag, obs, now):
            dg = patch._send(ag, obs, now)
            patch.current[ag.name] = dg
            if dg.base_response is not None:
                patch.responses.setdefault(ag.name, []).append(dg.base_response[1])
            return dg

        def act(ag, obs, received, now):
            patch.agent = ag
            return patch._act(ag, obs, received, now)

        def fusion_set(ag, own, rec):
            out = patch._fusion_set(ag, own, rec)
            patch.fused = rec.fusion_cycle
            return out

        agent_mod.CooperativeAgent.send = send
        agent_mod.CooperativeAgent.act = act
        agent_mod.CooperativeAgent._fusion_set = fusion_set
        _core.agree = self.agree
        return self

    def __exit__(self, *exc):
        agent_mod.CooperativeAgent.send = self._send
        agent_mod.CooperativeAgent.act = self._act
        agent_mod.CooperativeAgent._fusion_set = self._fusion_set
        _core.agree = self._agree

    def repredict(self, ag, own_cycle: int, arms, response: float | None = None,
                  horizon: float = 0.0):
        """The fused cycle's offsets predicted again (the agent's own prediction used the
        online response and no extra horizon), with ``response`` instead of each sender's
        estimate and ``horizon`` cycles beyond the age; ``arms`` where no common cycle was
        fused (the agent then fell back to the latest datagrams)."""
        fused = self.fused
        team = [ag.history[a].get(fused) for a in ag.team] if fused is not None else []
        if not team or any(dg is None or dg.base_response is None for dg in team):
            return arms
        return [(dg.arm_constraint[0],
                 predict_offset(dg.arm_constraint[1], dg.base_response[0],
                                dg.base_response[1] if response is None else response,
                                own_cycle - dg.cycle + horizon)) for dg in team]

    def agree(self, x, arms, *args, **kw):
        ag, mode = self.agent, self.mode
        if mode in ("measured", "predicted") or ag is None:
            return self._agree(x, arms, *args, **kw)
        if mode == "own-fresh-predicted":  # the agent predicted its peers' rows already
            arms = list(arms)
            arms[ag.index] = self.current[ag.name].arm_constraint
        now = [self.current[a] for a in ag.team]
        cur = [dg.arm_constraint for dg in now]
        if mode == "oracle":
            arms = cur
        elif mode == "oracle-normals":
            arms = [(Nc, c) for (_, c), (Nc, _) in zip(arms, cur, strict=True)]
        elif mode == "oracle-offsets":
            arms = [(N, cc) for (N, _), (_, cc) in zip(arms, cur, strict=True)]
        elif mode == "own-fresh":
            arms = list(arms)
            arms[ag.index] = cur[ag.index]
        elif mode.startswith("horizon+="):
            arms = self.repredict(ag, now[ag.index].cycle, arms,
                                  horizon=float(mode.split("=")[1]))
        elif self.fixed_L is not None:
            arms = self.repredict(ag, now[ag.index].cycle, arms, response=self.fixed_L)
        return self._agree(x, arms, *args, **kw)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--modes", nargs="+", default=list(MODES),
                   help=f"of {', '.join(MODES)}, fixed-L=X, horizon+=H")
    p.add_argument("--n-agents", type=int, default=3)
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--seed", type=int, default=300)
    p.add_argument("--delay", type=float, default=0.05, help="channel delay [s]")
    p.add_argument("--jitter", type=float, default=0.01)
    p.add_argument("--loss", type=float, default=0.3)
    p.add_argument("--base-time-constant", type=float, default=None)
    p.add_argument("--base-noise", type=float, default=None)
    args = p.parse_args(argv)
    for mode in args.modes:
        if mode not in MODES and not mode.startswith(("fixed-L=", "horizon+=")):
            p.error(f"unknown mode {mode!r}")
        # the oracles replace the measured constraints; the prediction needs the field sent
        cfg = ControllerConfig(base_prediction=mode not in ("measured", "oracle",
                                                            "oracle-normals",
                                                            "oracle-offsets", "own-fresh"))
        with Patch(mode) as patch:
            res = evaluate("obstacle", "tpik", args.episodes, args.seed, randomize=True,
                           n_agents=args.n_agents, progress=False,
                           channel_delay=args.delay, channel_jitter=args.jitter,
                           channel_loss=args.loss, base_time_constant=args.base_time_constant,
                           base_noise=args.base_noise,
                           policy_kwargs={"config": cfg})
        eps = res["episodes"]
        peak = [e["internal_force_max_N"] for e in eps]
        mean = [e["internal_force_mean_N"] for e in eps]
        print(f"{mode:15s} peak [N] {' '.join(f'{f:5.1f}' for f in peak)} | mean of peaks "
              f"{np.mean(peak):5.2f} | mean force {np.mean(mean):4.2f} | success "
              f"{res['summary']['success_rate']:.2f}", flush=True)
        if patch.responses:  # the estimate restarts at its prior every episode: skip 50 cycles
            print(" " * 16 + "base response, median after 50 cycles: " + ", ".join(
                f"{a} {np.median(r[50:]):.3f}" for a, r in patch.responses.items()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
