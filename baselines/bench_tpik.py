"""``coop-env bench tpik``: median time of one TPIK solve of the action-Am hierarchy, and of one
full coordinated cycle (when ``controllers.coordination`` provides it).

The hierarchy has the paper's action Am shape (section 2.4, TPIK.md section 5): n = 8 and levels
of 5 (arm joint limits), 1 (obstacle), 1 (manipulability, lam = 1e-6, theta = 1e-4), 3 (tool
position), 3 (tool attitude) and 5 (preferred pose) rows, plus the damping level. Jacobians
and references are random but seeded, with a few fractional activations (two joint limits in
their band, the obstacle half active) as in a real control cycle.

Timings run on one core: the process pins itself to one CPU (``os.sched_setaffinity``) and sets
the numba/OpenMP/BLAS thread counts to 1 before numpy is imported.
"""

from __future__ import annotations

from baselines.bench import pin_one_core, single_thread

single_thread()  # before numpy/numba load their thread pools

import argparse  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

AM_SIZES = (5, 1, 1, 3, 3, 5)
AM_LAMS = (None, None, 1e-6, None, None, None)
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


def bench_coordinated_cycle(reps: int, warmup: int, seed: int) -> float | None:
    """HOOK for the vehicle-arm coordination (Algorithm 1): median time of one full
    coordinated cycle, or None while ``controllers.coordination`` does not provide it.

    Contract: ``controllers.coordination.benchmark_case(seed) -> Callable[[], object]`` returns
    a zero-argument callable that runs one complete coordinated control cycle (kinematic model,
    task updates, both TPIKs) on a seeded realistic state. Until that exists, nothing is timed
    and nothing is reported.
    """
    try:
        from controllers import coordination  # type: ignore[attr-defined]
    except ImportError:
        return None
    make_case = getattr(coordination, "benchmark_case", None)
    if make_case is None:
        return None
    return median_time(make_case(seed), reps, warmup)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="coop-env bench tpik", description=__doc__.split("\n")[0])
    parser.add_argument("--reps", type=int, default=2000, help="timed repetitions per figure")
    parser.add_argument("--warmup", type=int, default=200, help="untimed calls before timing")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random hierarchy")
    args = parser.parse_args(argv)
    if args.reps < 1 or args.warmup < 0:
        parser.error("--reps must be >= 1 and --warmup >= 0")

    pin = pin_one_core()
    t0 = time.perf_counter()
    from controllers import TPIKSolver, solve_tpik  # numba cache load / first compile

    solver = TPIKSolver(N, AM_SIZES, level_lams=AM_LAMS, level_thetas=AM_THETAS)
    a, J, xbar = am_hierarchy(args.seed)
    out = np.empty(N)
    solver.solve(a, J, xbar, out)
    jit_s = time.perf_counter() - t0

    levels = _levels(a, J, xbar)
    ref = solve_tpik(levels)
    diff = float(np.abs(solver.solve(a, J, xbar) - ref).max())

    t_ref = median_time(lambda: solve_tpik(levels), args.reps, args.warmup)
    t_fast = median_time(lambda: solver.solve(a, J, xbar, out), args.reps, args.warmup)
    t_fn = median_time(lambda: solve_tpik(levels, backend="fast"), args.reps, args.warmup)
    t_coord = bench_coordinated_cycle(args.reps, args.warmup, args.seed)

    print("TPIK solve, action-Am hierarchy: n = 8, levels 5,1,1,3,3,5 rows + damping level")
    print(f"  machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; {pin};"
          " NUMBA/OMP/MKL/OPENBLAS threads = 1")
    print(f"  median over {args.reps} solves after {args.warmup} warm-up calls")
    print(f"  import + JIT (cache load or compile) + first solve: {jit_s:.2f} s")
    print(f"  numpy reference  solve_tpik(levels)              : {t_ref * 1e6:9.1f} us")
    print(f"  compiled         TPIKSolver.solve(a, J, xbar)     : {t_fast * 1e6:9.1f} us"
          f"   ({t_ref / t_fast:.0f}x; target <= 50 us)")
    print(f"  compiled         solve_tpik(levels, backend='fast'): {t_fn * 1e6:9.1f} us"
          "   (packs and validates per call)")
    print(f"  max |fast - reference| on this hierarchy: {diff:.1e}")
    if t_coord is None:
        print("  coordinated cycle (Algorithm 1): not available "
              "(controllers.coordination.benchmark_case not provided yet)")
    else:
        print(f"  coordinated cycle (Algorithm 1): {t_coord * 1e6:9.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
