"""``coop-env bench learn``: agent-steps/s of the learning env (mu correction) vs the plain cycle.

The learning env (``coop_env/MuCorrection-Obstacle-v0``, :class:`baselines.rl.mu_correction.
MuCorrectionEnv`, with the options of ``coop-env train --preset mu-correction``: the hard scene
distribution, ``hold`` = 5) is timed through ``env.step`` with zero corrections, learner step by
learner step, on scenes drawn from ``--seed``. In the same run, on every one of those scenes, from
the same start and for the same control cycles, the plain cooperative cycle is timed: the env's
own scripted policy and transport env (``ScriptedPolicy.act`` + ``CoopTransportEnv.step``, the
scene's conditions and channel applied), which a zero correction is bit for bit (the same
states: the final one is checked, the run fails otherwise), and the raw physics of those cycles
(``mj_step`` x substeps from a copy of each cycle's state, as ``coop-env bench policy``). What the
learning env costs beyond the plain cycle is its own work (features, reward, infos); the rest is
the controller's and the physics'. Resets are not timed; each repeat is one scene (its first
``--steps`` learner steps), the two loops of a repeat run back to back, which one first
alternating between repeats (short repeats, so both see the same machine load), and the medians
over the repeats are printed, the ratio's with its range. Single-threaded and pinned to one
core, as the other benchmarks.
"""

from __future__ import annotations

from baselines.bench import pin_one_core, single_thread

single_thread()  # before numpy/numba load their thread pools

import time  # noqa: E402

from baselines._cli import ArgumentParser, UserError, check_ranges, one_line_errors  # noqa: E402


def _time_plain(env, seed: int, cycles: int, scratch) -> tuple[float, float, int, tuple]:
    """The plain cycle on the scene ``seed`` for ``cycles`` control cycles (or to the episode's
    end): ``(t_cycle, t_raw, cycles run, final state)``."""
    import mujoco

    perf = time.perf_counter
    env.reset(options={"scenario_seed": seed})
    par, policy = env.par, env.team.inner
    model, data, nstep = par.model, par.data, par.n_substeps
    obs = env._obs
    t_cyc = t_raw = 0.0
    k = 0
    while k < cycles and par.agents:
        mujoco.mj_copyData(scratch, model, data)
        t0 = perf()
        obs, _, _, _, _ = par.step(policy.act(obs))
        t1 = perf()
        scratch.ctrl[:] = data.ctrl  # the controls this cycle's step applied
        t2 = perf()
        mujoco.mj_step(model, scratch, nstep)
        t_raw += perf() - t2
        t_cyc += t1 - t0
        k += 1
    return t_cyc, t_raw, k, _state(par)


def _state(par) -> tuple:
    return par.data.time, par.data.qpos.tobytes(), par.data.qvel.tobytes()


def _time_learning(env, seed: int, cycles: int) -> tuple[float, int, int, tuple]:
    """The learning env on the scene ``seed`` for ``cycles`` control cycles (or to the episode's
    end): ``(t, learner steps, cycles run, final state)``."""
    import numpy as np

    perf = time.perf_counter
    env.reset(options={"scenario_seed": seed})
    zero = {a: np.zeros(1, env.obs_dtype) for a in env.possible_agents}
    t, steps = 0.0, 0
    while env._cycles < cycles and env.agents:
        t0 = perf()
        env.step(zero)
        t += perf() - t0
        steps += 1
    return t, steps, env._cycles, _state(env.par)


@one_line_errors("coop-env bench learn")
def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="coop-env bench learn", description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=40,
                        help="learner steps per repeat (each hold control cycles)")
    parser.add_argument("--repeats", type=int, default=15, help="repeats, one scene each")
    parser.add_argument("--warmup", type=int, default=20,
                        help="untimed learner steps first, for the JIT")
    parser.add_argument("--seed", type=int, default=0, help="draws the repeats' scenes")
    parser.add_argument("--no-pin", action="store_true", help="do not pin to one core")
    args = parser.parse_args(argv)
    check_ranges(args, {"steps": (1, None, False), "repeats": (1, None, False),
                        "warmup": (0, None, False), "seed": (0, None, False)})
    pin = "not pinned (--no-pin)" if args.no_pin else pin_one_core()

    t_start = time.perf_counter()
    import mujoco
    import numpy as np

    from baselines.rl import residual as res
    from baselines.rl.mu_correction import MuCorrectionEnv
    from baselines.rl.train import PRESETS

    preset = PRESETS["mu-correction"]
    env = MuCorrectionEnv("obstacle", beta=preset["beta"], **preset["env_kwargs"])
    scratch = mujoco.MjData(env.par.model)
    rng = np.random.default_rng(args.seed)
    seeds = [res.draw_scenario_seed(rng, env.seed_split) for _ in range(args.repeats + 1)]
    cycles = args.steps * env.hold
    _time_plain(env, seeds[0], args.warmup * env.hold, scratch)  # warm-up: JIT, caches
    _time_learning(env, seeds[0], args.warmup * env.hold)
    startup = time.perf_counter() - t_start

    rows = []
    for r, s in enumerate(seeds[1:]):
        if r % 2 == 0:  # alternate which loop runs first: the same share of the machine's drift
            t_cyc, t_raw, k, plain_end = _time_plain(env, s, cycles, scratch)
            t_env, steps, k_env, env_end = _time_learning(env, s, k)
        else:
            t_env, steps, k_env, env_end = _time_learning(env, s, cycles)
            t_cyc, t_raw, k, plain_end = _time_plain(env, s, k_env, scratch)
        if k_env != k or env_end != plain_end:
            raise UserError(f"scene {s}: the learning env with zero corrections left the "
                            f"plain cycle (a bug: a zero correction is the rule bit for bit)")
        rows.append((t_env / k, t_cyc / k, t_raw / k, k, steps))
    ratios = sorted(r[0] / r[1] for r in rows)
    ratio = float(np.median(ratios))
    env_c, plain_c, raw_c = (float(np.median([r[j] for r in rows])) for j in range(3))
    lo, hi = ratios[0], ratios[-1]
    n = env.n
    total_cycles = sum(r[3] for r in rows)
    total_steps = sum(r[4] for r in rows)
    print(f"MuCorrectionEnv obstacle ({env.conditions_name}, hold={env.hold}, {n} agents, "
          f"preset mu-correction), zero corrections, {args.repeats} scenes x up to "
          f"{args.steps} learner steps ({total_steps} steps, {total_cycles} control cycles in "
          f"all; startup + JIT + warm-up {startup:.1f} s), single thread, {pin}")
    learner_rate = 1.0 / (env.hold * env_c)
    print(f"learning env: {n * learner_rate:8.1f} agent-steps/s ({learner_rate:.1f} learner "
          f"steps/s, {1e6 * env_c:7.1f} us per control cycle)")
    print(f"plain cycle (ScriptedPolicy.act + env.step, same scenes and cycles): "
          f"{1e6 * plain_c:7.1f} us/cycle = {n / (env.hold * plain_c):8.1f} agent-steps/s "
          f"equivalent")
    print(f"raw physics (mj_step x{env.par.n_substeps}, same states): {1e6 * raw_c:7.1f} "
          f"us/cycle")
    print(f"ratio learning env / plain cycle: {ratio:.3f} (median of {len(rows)} scenes; range "
          f"{lo:.3f}-{hi:.3f}); learning env / raw physics: {env_c / raw_c:.2f}x")
    own = 1.0 - 1.0 / ratio
    print(f"the learning env's own work (features, reward, infos): {100 * own:.1f} % of its "
          f"step, {1e6 * own * env_c * env.hold:7.1f} us per learner step")
    env.close()
    return 0
