"""``coop-env bench tpik``: median time of one TPIK solve of the action-Am hierarchy (the
compiled solver, the functional ``solve_tpik`` and the numpy reference), and of one full
coordinated control cycle of one YouBot.

The hierarchy has the paper's action Am shape (section 2.4, ``docs/tpik.md`` section 5): n = 8
and levels
of 5 (arm joint limits), 1 (obstacle), 1 (manipulability, lam = 1e-8, theta = 1e-4), 3 (tool
position), 3 (tool attitude) and 5 (preferred pose) rows, plus the damping level. Jacobians
and references are random but seeded, with a few fractional activations (two joint limits in
their band, the obstacle half active) as in a real control cycle.

Timings run on one core: the process pins itself to one CPU (``os.sched_setaffinity``) and sets
the numba/OpenMP/BLAS thread counts to 1 before numpy is imported.
"""

from __future__ import annotations

from baselines.bench import pin_one_core, single_thread

single_thread()  # before numpy/numba load their thread pools

import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from baselines._cli import ArgumentParser, check_ranges, one_line_errors  # noqa: E402

AM_SIZES = (5, 1, 1, 3, 3, 5)
AM_LAMS = (None, None, 1e-8, None, None, None)
AM_THETAS = (None, None, 1e-4, None, None, None)
N = 8


def am_hierarchy(seed: int = 0):
    """Seeded stacked (a, J, xbar) of the action-Am shape, with a few fractional activations."""
    rng = np.random.default_rng(seed)
    R = sum(AM_SIZES)
    J = np.zeros((R, N))
    J[0:5, 0:5] = np.eye(5)  # joint limits: rows of [I_5 0]
    J[5, 5:7] = rng.standard_normal(2)  # obstacle: base linear columns
    J[6, 0:5] = rng.standard_normal(5)  # manipulability gradient: arm columns
    J[7:13] = rng.standard_normal((6, N))  # tool position and attitude: full 6x8
    J[13:18, 0:5] = np.eye(5)  # preferred pose
    a = np.ones(R)
    a[0:5] = [0.0, 0.35, 0.0, 0.0, 0.8]  # two joints inside their band
    a[5] = 0.5  # obstacle half active
    a[6] = 0.2  # manipulability slightly active
    xbar = rng.standard_normal(R) * 0.2
    xbar[0:5] *= a[0:5] > 0  # an inactive reactive task has a zero reference
    return a, J, xbar


def _levels(a, J, xbar):
    off = np.concatenate([[0], np.cumsum(AM_SIZES)])
    levels = []
    for k in range(len(AM_SIZES)):
        s = slice(off[k], off[k + 1])
        lv = (a[s], J[s], xbar[s])
        if AM_LAMS[k] is not None:
            lv = lv + (AM_LAMS[k], AM_THETAS[k])
        levels.append(lv)
    return levels


def interleaved_medians(fns: dict[str, Callable[[], object]], reps: int, warmup: int,
                        blocks: int = 20) -> dict[str, float]:
    """Median wall time of one call of each function, in seconds, timed in alternating blocks
    (so that a shared machine's slow phases hit every function alike)."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    per = max(reps // blocks, 1)
    times: dict[str, list[float]] = {k: [] for k in fns}
    clock = time.perf_counter
    for _ in range(blocks):
        for name, fn in fns.items():
            for _ in range(per):
                t0 = clock()
                fn()
                times[name].append(clock() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def median_time(fn: Callable[[], object], reps: int, warmup: int) -> float:
    """Median wall time of one call of fn, in seconds."""
    for _ in range(warmup):
        fn()
    times = np.empty(reps)
    clock = time.perf_counter
    for i in range(reps):
        t0 = clock()
        fn()
        times[i] = clock() - t0
    return float(np.median(times))


def coordinated_cycle(seed: int = 0) -> Callable[[], object]:
    """One full coordinated control cycle on a seeded realistic single-YouBot state, as a
    zero-argument callable: kinematic model (tool pose, 6x8 tool Jacobian, manipulability and
    its gradient), every task of action Am, then Algorithm 1 (two compiled TPIKs, the second
    with the vehicle constrained velocity on top). The base lags its command, so TPIK 2
    differs from TPIK 1."""
    from controllers import VehicleArmCoordination, YouBotKinematics, YouBotState, make_action_am
    from controllers.youbot.params import BASE_COLUMNS, JOINT_LOWER, JOINT_UPPER

    rng = np.random.default_rng(seed)
    hierarchy = make_action_am(max_obstacles=1)
    state = YouBotState(YouBotKinematics(), max_obstacles=1)
    # arm inside its range, one joint inside its limit band, an obstacle near the base
    q = 0.5 * (JOINT_LOWER + JOINT_UPPER) + rng.uniform(-0.4, 0.4, size=5)
    q[1] = JOINT_UPPER[1] - 0.1
    eta = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)])
    obstacles = np.array([[eta[0] + 0.7, eta[1] + 0.2, 0.15]])
    v = rng.uniform(-0.1, 0.1, size=3)
    state.update(q, eta, base_velocity=v, obstacles=obstacles)
    hierarchy.tasks["tool_position"].set_target(state.tool_position + rng.uniform(-0.3, 0.3, 3))
    hierarchy.tasks["tool_attitude"].set_target(state.tool_rotation)
    coordination = VehicleArmCoordination.for_action(hierarchy, "Am",
                                                     vehicle_columns=BASE_COLUMNS)

    def cycle():
        state.kinematics.update_state(state)
        hierarchy.update(state)
        return coordination.solve(hierarchy.stack("Am", top=3), v)

    return cycle


@one_line_errors("coop-env bench tpik")
def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="coop-env bench tpik", description=__doc__.split("\n")[0])
    parser.add_argument("--reps", type=int, default=2000, help="timed repetitions per figure")
    parser.add_argument("--warmup", type=int, default=200, help="untimed calls before timing")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random hierarchy")
    args = parser.parse_args(argv)
    # a negative seed: numpy's "expected non-negative integer", which names no flag
    check_ranges(args, {"reps": (1, None, False), "warmup": (0, None, False),
                        "seed": (0, None, False)})

    pin = pin_one_core()
    t0 = time.perf_counter()
    from controllers import TPIKSolver, solve_tpik  # numba cache load / first compile

    solver = TPIKSolver(N, AM_SIZES, level_lams=AM_LAMS, level_thetas=AM_THETAS)
    a, J, xbar = am_hierarchy(args.seed)
    out = np.empty(N)
    solver.solve(a, J, xbar, out)
    jit_s = time.perf_counter() - t0

    levels = _levels(a, J, xbar)
    ref = solve_tpik(levels, backend="reference")
    diff = float(np.abs(solver.solve(a, J, xbar) - ref).max())

    t = interleaved_medians({"solver": lambda: solver.solve(a, J, xbar, out),
                             "functional": lambda: solve_tpik(levels),
                             "cycle": coordinated_cycle(args.seed)}, args.reps, args.warmup)
    t_solver, t_fn, t_coord = t["solver"], t["functional"], t["cycle"]
    t_ref = median_time(lambda: solve_tpik(levels, backend="reference"),
                        max(args.reps // 10, 1), args.warmup // 10)

    print("TPIK solve, action-Am hierarchy: n = 8, levels 5,1,1,3,3,5 rows + damping level")
    print(f"  machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; {pin};"
          " NUMBA/OMP/MKL/OPENBLAS threads = 1")
    print(f"  median over {args.reps} calls each, timed in 20 interleaved blocks, after "
          f"{args.warmup} warm-up calls")
    print(f"  import + JIT (cache load or compile) + first solve: {jit_s:.2f} s")
    print(f"  compiled  TPIKSolver.solve(a, J, xbar)          : {t_solver * 1e6:8.1f} us")
    print(f"  compiled  solve_tpik(levels)                    : {t_fn * 1e6:8.1f} us"
          f"   ({t_fn / t_solver:.2f}x TPIKSolver.solve; target <= 2x)")
    print(f"  numpy     solve_tpik(levels, backend='reference'): {t_ref * 1e6:8.1f} us"
          f"   ({t_ref / t_solver:.0f}x TPIKSolver.solve)")
    print(f"  max |compiled - reference| on this hierarchy: {diff:.1e}")
    print(f"  coordinated cycle of one YouBot (kinematics, tasks, Algorithm 1): "
          f"{t_coord * 1e6:8.1f} us ({t_coord / t_solver:.1f}x one solve)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
