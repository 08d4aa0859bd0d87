"""``coop-env bench env``: control cycles per second of the parallel env vs raw ``mj_step``.

Both loops run the same compiled model with the same number of physics substeps per control
cycle; the env loop sends zero actions through ``env.step`` (validation, command rotation,
observations, infos, rewards), the raw loop calls ``mujoco.mj_step(model, data, nstep)``. The
overhead is ``env_time / raw_time - 1`` (target: <= 25 %). Like the other benchmarks it runs
single-threaded and pinned to one core.
"""

from __future__ import annotations

from baselines.bench import pin_one_core, single_thread

single_thread()  # before numpy/numba load their thread pools

import time  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from baselines._cli import ArgumentParser, check_ranges, one_line_errors  # noqa: E402


def _bench_env(env, cycles: int) -> float:
    env.reset(seed=0)
    zero = {a: np.zeros(8) for a in env.possible_agents}
    t0 = time.perf_counter()
    for _ in range(cycles):
        env.step(zero)
        if not env.agents:
            env.reset()
    return time.perf_counter() - t0


def _bench_raw(env, cycles: int) -> float:
    env.reset(seed=0)
    model, data, nstep = env.unwrapped.model, env.unwrapped.data, env.unwrapped.n_substeps
    t0 = time.perf_counter()
    for _ in range(cycles):
        mujoco.mj_step(model, data, nstep=nstep)
    return time.perf_counter() - t0


@one_line_errors("coop-env bench env")
def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="coop-env bench env", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="obstacle", choices=["teleop", "obstacle"],
                        help="the scene (its physics: teleop has no obstacle)")
    parser.add_argument("--n-agents", type=int, default=2, help="robots (>= 2)")
    parser.add_argument("--cycles", type=int, default=3000, help="control cycles per repeat")
    parser.add_argument("--repeats", type=int, default=12,
                        help="best of this many interleaved repeats (noisy on a shared box)")
    args = parser.parse_args(argv)
    check_ranges(args, {"n_agents": (2, None, False), "cycles": (10, None, False),
                        "repeats": (1, None, False)})
    pin = pin_one_core()

    import coop_env

    env = coop_env.parallel_env(args.scenario, n_agents=args.n_agents,
                                max_cycles=max(args.cycles + 1, 10))
    _bench_env(env, 200)  # warm-up
    _bench_raw(env, 200)
    t_env, t_raw = [], []
    for _ in range(args.repeats):  # interleaved so both see the same machine load
        t_env.append(_bench_env(env, args.cycles))
        t_raw.append(_bench_raw(env, args.cycles))
    env_rate = args.cycles / min(t_env)
    raw_rate = args.cycles / min(t_raw)
    sub = env.unwrapped.n_substeps
    print(f"scenario={args.scenario} n_agents={args.n_agents} substeps={sub} "
          f"(physics {env.unwrapped.physics_hz:g} Hz, control {env.unwrapped.control_hz:g} Hz), "
          f"single thread, {pin}")
    print(f"env  step (zero actions): {env_rate:10.0f} control cycles/s "
          f"({1e6 / env_rate:7.1f} us/cycle)")
    print(f"raw  mj_step x{sub}:        {raw_rate:10.0f} control cycles/s "
          f"({1e6 / raw_rate:7.1f} us/cycle)")
    print(f"ratio env/raw time: {raw_rate / env_rate:.3f}  "
          f"(overhead {100 * (raw_rate / env_rate - 1):.1f} %, target <= 25 %)")
    print(f"real-time factor of the env: {env_rate / env.unwrapped.control_hz:.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
