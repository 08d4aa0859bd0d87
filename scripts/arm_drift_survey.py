"""Would an integrated (position-level) servo residual catch a stalled arm joint sooner?
docs/results/faults.md, "Arm stall: the weak spot".

The fault monitor (``controllers/cooperation/monitor.py``) flags an arm joint whose velocity
stays outside the band of a healthy servo by 0.1 rad/s for 0.15 s, which misses a stalled joint
that is commanded slowly. This script measures the alternative: per arm joint, the signed
excess of the measured rate over that band, integrated with a leak (time constants 0.5, 1 and
2 s), so that a slow command that the joint does not follow accumulates into a position error.
It prints, per episode, the largest integrated excess over the joints and agents, for healthy
teams (2-4 robots, sloppy bases on a WiFi-like link, and the paper's scenes) and for every
arm-stall fault at t = 5 s of the paper's obstacle run; a detector needs a threshold that the
stalled episodes cross and the healthy ones never reach.

    python scripts/arm_drift_survey.py healthy
    python scripts/arm_drift_survey.py stall
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines.experiments.episode import make_env, make_policy, run_episode
from baselines.experiments.faults import parse_fault
from controllers.cooperation import monitor

LEAKS = (0.5, 1.0, 2.0)  # s
WIFI = {"channel_delay": 0.05, "channel_jitter": 0.01, "channel_loss": 0.3}
_state: dict[int, dict[str, np.ndarray]] = {}
_check = monitor.FaultMonitor.check


def _traced_check(self, qdot, base_vel, raw, last_command, arm_blocked=False):
    """The monitor's check, with the integrated excess of the arm joints recorded first."""
    d = _state.setdefault(id(self), {"drift": np.zeros((len(LEAKS), 5)),
                                     "max": np.zeros((len(LEAKS), 5))})
    m, u = self._model[:5], np.asarray(last_command)[:5]  # the band before this cycle's update
    lo, hi = np.minimum(u, m), np.maximum(u, m)
    excess = np.where(qdot > hi, qdot - hi, np.where(qdot < lo, qdot - lo, 0.0))
    for i, leak in enumerate(LEAKS):
        # the monitor does not check arms that the weld or an end stop holds back
        d["drift"][i] = 0.0 if arm_blocked else \
            d["drift"][i] * (1.0 - self.dt / leak) + excess * self.dt
        d["max"][i] = np.maximum(d["max"][i], np.abs(d["drift"][i]))
    return _check(self, qdot, base_vel, raw, last_command, arm_blocked)


def run(label: str, scenario: str = "obstacle", seed: int = 0, faults=(), channel=None,
        **env_kw) -> None:
    _state.clear()
    env = make_env(scenario, **env_kw)
    policy = make_policy("tpik", env, seed=seed, **(channel or {}))
    agents = list(env.unwrapped.possible_agents)
    m, _ = run_episode(env, policy, seed=seed, faults=[parse_fault(f, agents) for f in faults])
    env.close()
    largest = np.max([d["max"].max(axis=1) for d in _state.values()], axis=0)
    stops = "; ".join(f"{a}: {v['cause']} at {v['time_s']:.2f} s" for a, v in m["stops"].items())
    print(f"{label:32s} integrated excess [rad], leak " + " / ".join(f"{t:g}" for t in LEAKS)
          + ": " + " / ".join(f"{x:.4f}" for x in largest)
          + f"; peak internal force {m['internal_force_max_N']:.1f} N; {stops or 'no stop'}",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", choices=("healthy", "stall"))
    args = ap.parse_args()
    monitor.FaultMonitor.check = _traced_check
    if args.which == "healthy":
        for n in (2, 3, 4):
            for s in range(3):
                run(f"obstacle, {n} robots, seed {300 + s}", n_agents=n, randomize=True,
                    base_time_constant=0.25, base_noise=0.03, seed=300 + s, channel=WIFI)
            run(f"teleop, {n} robots, WiFi", scenario="teleop", n_agents=n, channel=WIFI)
            run(f"paper obstacle, {n} robots", n_agents=n)
    else:
        for j in range(5):
            for a in ("youbot_a", "youbot_b"):
                run(f"arm-stall:{a}:{j}@5", faults=[f"arm-stall:{a}:{j}@5"], max_cycles=1200)


if __name__ == "__main__":
    main()
