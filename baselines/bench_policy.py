"""``coop-env bench policy``: speed of the full cooperative policy with the environment.

One control cycle = ``ScriptedPolicy.act`` (every agent's non-cooperative TPIK, the channel,
the fusion of eq. 17, the projection of eq. 18 and the coordinated TPIK, paper Algorithm 2)
plus ``env.step`` (the physics substeps, observations, infos). Printed after a warm-up that
absorbs startup and numba JIT compilation: control cycles per wall second, the real-time factor
(simulated seconds per wall second, ``cycles/s / control_hz``) and the split of the wall time
between policy and env. Single-threaded: the BLAS/OpenMP/numba thread pools are set to one
thread before numpy is imported and the process is pinned to one core where the OS allows it
(the target, >= 20x real time for two agents at 100 Hz, is per core).

Episodes that end (goal, collision) are reset; the reset is not timed.
"""

from __future__ import annotations

from baselines.bench import pin_one_core, single_thread

single_thread()  # before numpy/numba load their thread pools

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

POLICIES = ("tpik", "equal", "noncoop", "centralized")


def run_cycles(env, policy, cycles: int, obs, *, seed: int):
    """Run ``cycles`` control cycles; return ``(t_policy, t_env, episodes_ended, obs)``."""
    perf = time.perf_counter
    t_pol = t_env = 0.0
    ended = 0
    for _ in range(cycles):
        t0 = perf()
        actions = policy.act(obs)
        t1 = perf()
        obs, _, term, trunc, _ = env.step(actions)
        t2 = perf()
        t_pol += t1 - t0
        t_env += t2 - t1
        if not env.agents:
            ended += 1
            seed += 1
            obs, _ = env.reset(seed=seed)
            policy.reset(obs, seed=seed)
    return t_pol, t_env, ended, obs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="coop-env bench policy",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="obstacle", choices=["teleop", "obstacle"])
    parser.add_argument("--policy", default="tpik", choices=POLICIES)
    parser.add_argument("--n-agents", type=int, default=2)
    parser.add_argument("--cycles", type=int, default=2000, help="timed cycles per repeat")
    parser.add_argument("--warmup", type=int, default=200, help="untimed cycles first (JIT)")
    parser.add_argument("--repeats", type=int, default=3, help="report best and range")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-pin", action="store_true", help="do not pin to one core")
    parser.add_argument("--no-arm-agreement", action="store_true",
                        help="the paper's Algorithm 2 as stated (default: the arm agreement)")
    args = parser.parse_args(argv)
    if args.n_agents < 2:
        parser.error("--n-agents must be >= 2")
    if args.cycles < 1 or args.repeats < 1 or args.warmup < 0:
        parser.error("--cycles and --repeats must be >= 1, --warmup >= 0")
    pin = "not pinned (--no-pin)" if args.no_pin else pin_one_core()

    t_start = time.perf_counter()
    import coop_env
    from controllers.policy import ScriptedPolicy

    # long episodes: the obstacle episode reaches its goal in ~20-40 s and is then reset
    env = coop_env.parallel_env(args.scenario, n_agents=args.n_agents, max_cycles=100_000)
    obs, _ = env.reset(seed=args.seed)
    policy = ScriptedPolicy(env, args.policy, seed=args.seed,
                            arm_agreement=not args.no_arm_agreement)
    policy.reset(obs, seed=args.seed)
    _, _, _, obs = run_cycles(env, policy, args.warmup, obs, seed=args.seed)
    startup = time.perf_counter() - t_start

    hz = env.unwrapped.control_hz
    rates, pol_share, ended = [], [], 0
    for _ in range(args.repeats):
        t_pol, t_env, e, obs = run_cycles(env, policy, args.cycles, obs, seed=args.seed + 1000)
        ended += e
        rates.append(args.cycles / (t_pol + t_env))
        pol_share.append((t_pol, t_env))
    best = int(np.argmax(rates))
    t_pol, t_env = pol_share[best]
    n = args.cycles
    print(f"scenario={args.scenario} policy={args.policy} n_agents={args.n_agents} "
          f"arm_agreement={'off' if args.no_arm_agreement else 'on'} "
          f"control {hz:g} Hz, {args.repeats} x {n} timed cycles after {args.warmup} warm-up "
          f"(startup + JIT + warm-up {startup:.1f} s), single thread, {pin}")
    print(f"full cycle (policy.act + env.step): {rates[best]:8.0f} cycles/s best, "
          f"range {min(rates):.0f}-{max(rates):.0f}")
    print(f"real-time factor: {rates[best] / hz:6.1f}x best, range "
          f"{min(rates) / hz:.1f}-{max(rates) / hz:.1f}x (target >= 20x for 2 agents)")
    print(f"split (best repeat): policy.act {1e6 * t_pol / n:7.1f} us/cycle "
          f"({100 * t_pol / (t_pol + t_env):4.1f} %), env.step {1e6 * t_env / n:7.1f} us/cycle "
          f"({100 * t_env / (t_pol + t_env):4.1f} %)")
    if ended:
        print(f"({ended} episode(s) ended during timing and were reset, untimed)")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
