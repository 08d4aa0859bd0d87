"""``coop-env bench policy``: speed of the full cooperative policy with the environment.

One control cycle = ``ScriptedPolicy.act`` (every agent's own TPIK, the channel, the fusion of
eq. 17, the projection of eq. 18 and the coordinated TPIK, paper Algorithm 2) plus
``env.step`` (the physics substeps, observations, infos). Printed after a warm-up that absorbs
startup and numba JIT compilation: the cost of one cycle as a ratio to the raw physics of the
same cycle (``mj_step`` x substeps on the same model, from a copy of the cycle's state, timed
right after it), the absolute figures, the split between policy and env, and the real-time
factor. The ratio is what carries over between machines; the absolute figures do not.

Single-threaded: the BLAS/OpenMP/numba thread pools are set to one thread before numpy is
imported and the process is pinned to one core where the OS allows it. Episodes that end (goal,
collision) are reset; the reset is not timed.
"""

from __future__ import annotations

from baselines.bench import pin_one_core, single_thread

single_thread()  # before numpy/numba load their thread pools

import time  # noqa: E402

from baselines._cli import ArgumentParser, check_ranges, one_line_errors  # noqa: E402
from baselines.experiments._options import (  # noqa: E402
    CONFIG_HELP,
    add_config_option,
    load_controller_config,
)

POLICIES = ("tpik", "equal", "noncoop", "centralized")
#: The target of ``docs/architecture.md``: a full cycle of 2 agents at most 4x its physics.
TARGET_RATIO = 4.0


def run_cycles(env, policy, cycles: int, obs, *, seed: int, scratch=None):
    """Run ``cycles`` control cycles; return ``(t_policy, t_env, t_raw, episodes_ended, obs)``.

    ``t_raw`` (with ``scratch``, an ``MjData`` of the env's model): the raw physics of the same
    cycles, ``mj_step`` x substeps from a copy of each cycle's state and controls (the copy is
    not timed)."""
    import mujoco

    perf = time.perf_counter
    u = env.unwrapped
    model, data, nstep = u.model, u.data, u.n_substeps
    t_pol = t_env = t_raw = 0.0
    ended = 0
    for _ in range(cycles):
        t0 = perf()
        actions = policy.act(obs)
        t1 = perf()
        if scratch is not None:
            mujoco.mj_copyData(scratch, model, data)
        t2 = perf()
        obs, _, term, trunc, _ = env.step(actions)
        t3 = perf()
        if scratch is not None:
            scratch.ctrl[:] = data.ctrl  # the controls this cycle's env.step applied
            t4 = perf()
            mujoco.mj_step(model, scratch, nstep)
            t_raw += perf() - t4
        t_pol += t1 - t0
        t_env += t3 - t2
        if not env.agents:
            ended += 1
            seed += 1
            obs, _ = env.reset(seed=seed)
            policy.reset(obs, seed=seed)
    return t_pol, t_env, t_raw, ended, obs


@one_line_errors("coop-env bench policy")
def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="coop-env bench policy",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="obstacle", choices=["teleop", "obstacle"],
                        help="the scenario (default: obstacle)")
    parser.add_argument("--policy", default="tpik", choices=POLICIES,
                        help="the scripted policy (default: tpik)")
    parser.add_argument("--n-agents", type=int, default=2, help="robots (default: 2)")
    parser.add_argument("--cycles", type=int, default=1000,
                        help="timed cycles per repeat (default: 1000)")
    parser.add_argument("--warmup", type=int, default=200,
                        help="untimed cycles first, for the JIT (default: 200)")
    parser.add_argument("--repeats", type=int, default=5,
                        help="repeats; the median one is reported (default: 5)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    parser.add_argument("--no-pin", action="store_true", help="do not pin to one core")
    parser.add_argument("--no-arm-agreement", action="store_true",
                        help="the paper's Algorithm 2 as stated (default: the arm agreement)")
    add_config_option(parser, CONFIG_HELP)
    args = parser.parse_args(argv)
    check_ranges(args, {"n_agents": (2, None, False), "cycles": (1, None, False),
                        "warmup": (0, None, False), "repeats": (1, None, False),
                        "seed": (0, None, False)})  # a negative one: Gymnasium's traceback
    pin = "not pinned (--no-pin)" if args.no_pin else pin_one_core()

    t_start = time.perf_counter()
    import mujoco

    import coop_env
    from controllers import ScriptedPolicy

    # long episodes: the obstacle episode reaches its goal in ~20-40 s and is then reset
    env = coop_env.parallel_env(args.scenario, n_agents=args.n_agents, max_cycles=100_000)
    obs, _ = env.reset(seed=args.seed)
    config = load_controller_config(args.config) if args.config else None
    policy = ScriptedPolicy(env, args.policy, seed=args.seed, config=config,
                            arm_agreement=False if args.no_arm_agreement else None)
    policy.reset(obs, seed=args.seed)
    scratch = mujoco.MjData(env.unwrapped.model)
    _, _, _, _, obs = run_cycles(env, policy, args.warmup, obs, seed=args.seed, scratch=scratch)
    startup = time.perf_counter() - t_start

    hz = env.unwrapped.control_hz
    n = args.cycles
    rows, ended = [], 0
    for _ in range(args.repeats):
        t_pol, t_env, t_raw, e, obs = run_cycles(env, policy, n, obs, seed=args.seed + 1000,
                                                 scratch=scratch)
        ended += e
        rows.append((t_pol / n, t_env / n, t_raw / n))
    rows.sort(key=lambda r: (r[0] + r[1]) / r[2])
    pol, stp, raw = rows[len(rows) // 2]  # the median repeat by ratio
    full = pol + stp
    lo, hi = ((r[0] + r[1]) / r[2] for r in (rows[0], rows[-1]))
    agreement = "off" if args.no_arm_agreement else "on"
    print(f"scenario={args.scenario} policy={args.policy} n_agents={args.n_agents} "
          f"arm_agreement={agreement} config={args.config or 'defaults'} control {hz:g} Hz, "
          f"{args.repeats} x {n} timed cycles "
          f"after {args.warmup} warm-up (startup + JIT + warm-up {startup:.1f} s), single "
          f"thread, {pin}")
    print(f"raw physics (mj_step x{env.unwrapped.n_substeps}, same model, same states): "
          f"{1e6 * raw:7.1f} us/cycle")
    print(f"full cycle (policy.act + env.step): {1e6 * full:7.1f} us/cycle = {full / raw:4.2f}x "
          f"raw physics (median of {args.repeats}; range {lo:.2f}-{hi:.2f}x)")
    print(f"  policy.act {1e6 * pol:7.1f} us ({pol / raw:4.2f}x raw), env.step {1e6 * stp:7.1f} "
          f"us ({stp / raw:4.2f}x raw)")
    if args.n_agents == 2 and args.policy == "tpik":
        verdict = "met" if full / raw <= TARGET_RATIO else "NOT met"
        print(f"target: full cycle <= {TARGET_RATIO:g}x raw physics for 2 agents: {verdict}")
    print(f"real-time factor: {1.0 / (full * hz):6.1f}x at {hz:g} Hz (this machine, today)")
    if ended:
        print(f"({ended} episode(s) ended during timing and were reset, untimed)")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
